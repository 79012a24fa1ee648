"""The residuals of the estimation problem: stylus, keypoints, motion, joint limits.

Every analytic Jacobian is checked against central finite differences, every numpy residual
against its CasADi trace, and the noise values against the paper's numbers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from graphpose.model.camera import Camera
from graphpose.model.geometry import Transform
from graphpose.model.joints import LIMIT_STD, LOWER, N_JOINTS, UPPER, limit_residual
from graphpose.model.keypoints import BODY_25, BODY_25B, COCO_18, OBSERVED_LANDMARKS
from graphpose.model.kinematics import LANDMARKS, BodyModel, forward_kinematics, stylus_twist
from graphpose.model.motion import STATE_SIZE, MotionModel, motion_residual
from graphpose.model.noise import (
    PAPER_SIGMA_K,
    PAPER_SIGMA_P_PX2,
    PAPER_SIGMA_V_DEG2_S2,
    PAPER_STEP_S,
    paper_acceleration_psd,
    paper_keypoint_std_px,
    paper_stylus_std,
)
from graphpose.model.observations import (
    KeypointSensor,
    StylusMeasurement,
    StylusSensor,
    keypoint_residual,
    stylus_residual,
)
from graphpose.model.problem import Problem

SEEDS = st.integers(min_value=0, max_value=2**32 - 1)

BODY = BodyModel(T_grasp_stylus=Transform(Rotation.from_rotvec([0.2, -0.4, 0.9]).as_matrix(),
                                          np.array([0.01, -0.03, 0.06])))
STYLUS = StylusSensor(T_world_robot=Transform(Rotation.from_rotvec([0.0, 0.0, 2.5]).as_matrix(),
                                              np.array([0.7, -0.2, 0.75])))


def facing_camera(n_distortion: int = 5) -> Camera:
    """A camera 2 m in front of the subject (who faces +x), looking back at it."""
    R_world_camera = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns x, y, z
    R_world_camera = R_world_camera @ Rotation.from_rotvec([0.05, -0.1, 0.02]).as_matrix()
    T_world_camera = Transform(R_world_camera, np.array([2.0, -0.3, 0.9]))
    distortion = [-0.05, 0.02, 1e-3, -5e-4, 0.01, 0.02, 0.01, 0.005][:n_distortion]
    K = np.array([[1400.0, 0.0, 960.0], [0.0, 1390.0, 540.0], [0.0, 0.0, 1.0]])
    return Camera(K, np.array(distortion), (1920, 1080), T_world_camera.inverse())


KEYPOINTS = KeypointSensor(facing_camera())


def random_state(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    q = rng.uniform(LOWER, UPPER)
    return q, rng.normal(scale=0.8, size=N_JOINTS)


def predicted_measurement(body: BodyModel, sensor: StylusSensor, q: np.ndarray, qdot: np.ndarray) -> StylusMeasurement:
    """The stylus reading that the model predicts, robot frame."""
    k = forward_kinematics(body, q, jacobians=True)
    twist = stylus_twist(k, qdot)
    T = sensor.T_world_robot.inverse()
    return StylusMeasurement(T.apply(k.stylus_position), T.rotation @ k.stylus_rotation,
                             T.rotation @ twist[..., :3], T.rotation @ twist[..., 3:])


def perturbed(rng: np.random.Generator, m: StylusMeasurement, rotation_error: np.ndarray) -> StylusMeasurement:
    """A measurement off the prediction; ``R_meas = R_pred Exp(-rotation_error)`` so that the
    residual's rotation entries are ``rotation_error / std``."""
    return StylusMeasurement(m.position + rng.normal(scale=0.02, size=3),
                             m.rotation @ Rotation.from_rotvec(-rotation_error).as_matrix(),
                             m.linear_velocity + rng.normal(scale=0.05, size=3),
                             m.angular_velocity + rng.normal(scale=0.3, size=3))


def stylus_value(q, qdot, measured, body=BODY, sensor=STYLUS) -> np.ndarray:
    return stylus_residual(sensor, forward_kinematics(body, q), qdot, measured).value


def central_difference(f, x: np.ndarray, h: float) -> np.ndarray:
    columns = []
    for i in range(x.size):
        step = np.zeros_like(x)
        step[i] = h
        columns.append((f(x + step) - f(x - step)) / (2 * h))
    return np.stack(columns, axis=-1)


def assert_jacobian_close(analytic, numeric, rtol=1e-6):
    scale = max(np.abs(numeric).max(), 1.0)
    np.testing.assert_allclose(analytic, numeric, rtol=0, atol=rtol * scale)


def unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


# Stylus


def check_stylus_jacobians(q, qdot, measured):
    r = stylus_residual(STYLUS, forward_kinematics(BODY, q, jacobians=True), qdot, measured, jacobians=True)
    d_q, d_qdot = r.jacobians()
    assert r.value.shape == (12,) and d_q.shape == (12, N_JOINTS) and d_qdot.shape == (12, N_JOINTS)
    assert_jacobian_close(d_q, central_difference(lambda x: stylus_value(x, qdot, measured), q, 1e-6))
    assert_jacobian_close(d_qdot, central_difference(lambda x: stylus_value(q, x, measured), qdot, 1e-6))
    return r


@settings(max_examples=20, deadline=None)
@given(seed=SEEDS)
def test_stylus_residual_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    q, qdot = random_state(rng)
    measured = perturbed(rng, predicted_measurement(BODY, STYLUS, q, qdot), unit(rng) * rng.uniform(0.0, 1.0))
    check_stylus_jacobians(q, qdot, measured)


def test_stylus_residual_is_zero_at_the_prediction_and_its_jacobians_hold_there():
    rng = np.random.default_rng(20)
    for _ in range(5):
        q, qdot = random_state(rng)
        measured = predicted_measurement(BODY, STYLUS, q, qdot)
        r = check_stylus_jacobians(q, qdot, measured)
        np.testing.assert_allclose(r.value, 0.0, atol=1e-10)


@pytest.mark.parametrize("angle", [np.pi / 2 - 1e-3, np.pi / 2, np.pi / 2 + 1e-3, 2.5])
def test_stylus_residual_jacobians_at_a_large_rotation_error(angle):
    rng = np.random.default_rng(21)
    q, qdot = random_state(rng)
    phi = unit(rng) * angle
    measured = perturbed(rng, predicted_measurement(BODY, STYLUS, q, qdot), phi)
    r = check_stylus_jacobians(q, qdot, measured)
    np.testing.assert_allclose(r.value[3:6] * np.array(STYLUS.std[3:6]), phi, atol=1e-12)


def test_stylus_residual_conventions():
    """Predicted minus measured, whitened by the 12 deviations; rotation Log(R_meas^T R_pred)."""
    rng = np.random.default_rng(22)
    q, qdot = random_state(rng)
    exact = predicted_measurement(BODY, STYLUS, q, qdot)
    dp, dv, dw, phi = np.array([0.01, -0.02, 0.03]), np.array([0.1, 0.0, -0.1]), np.array([0.5, 0.2, 0.0]), \
        np.array([0.05, -0.02, 0.1])
    measured = StylusMeasurement(exact.position - dp, exact.rotation @ Rotation.from_rotvec(-phi).as_matrix(),
                                 exact.linear_velocity - dv, exact.angular_velocity - dw)
    value = stylus_value(q, qdot, measured)
    np.testing.assert_allclose(value * np.array(STYLUS.std), np.concatenate([dp, phi, dv, dw]), atol=1e-12)


def test_stylus_residual_broadcasts_one_measurement_over_particles():
    rng = np.random.default_rng(23)
    q = rng.uniform(LOWER, UPPER, size=(4, 3, N_JOINTS))
    qdot = rng.normal(size=(4, 3, N_JOINTS))
    measured = perturbed(rng, predicted_measurement(BODY, STYLUS, q[0, 0], qdot[0, 0]), np.array([0.1, 0.2, 0.3]))
    r = stylus_residual(STYLUS, forward_kinematics(BODY, q, jacobians=True), qdot, measured, jacobians=True)
    d_q, d_qdot = r.jacobians()
    assert r.value.shape == (4, 3, 12) and d_q.shape == (4, 3, 12, N_JOINTS)
    one = stylus_residual(STYLUS, forward_kinematics(BODY, q[2, 1], jacobians=True), qdot[2, 1], measured,
                          jacobians=True)
    np.testing.assert_allclose(r.value[2, 1], one.value, atol=1e-12)
    np.testing.assert_allclose(d_q[2, 1], one.jacobians()[0], atol=1e-12)
    np.testing.assert_allclose(d_qdot[2, 1], one.jacobians()[1], atol=1e-12)


def test_stylus_jacobians_need_the_kinematics_jacobians():
    q = np.zeros(N_JOINTS)
    measured = predicted_measurement(BODY, STYLUS, q, q)
    with pytest.raises(ValueError, match=r"stylus Jacobians need forward_kinematics\(\.\.\., jacobians=True\)"):
        stylus_residual(STYLUS, forward_kinematics(BODY, q), q, measured, jacobians=True)


# Keypoints


def keypoint_value(q, pixels, confidence, sensor=KEYPOINTS):
    return keypoint_residual(sensor, forward_kinematics(BODY, q), pixels, confidence).value


def detections(rng: np.random.Generator, q: np.ndarray, sensor=KEYPOINTS, noise_px: float = 5.0):
    points = forward_kinematics(BODY, q).landmarks[list(sensor.landmark_indices)]
    uv, in_front = sensor.camera.project(points)
    assert np.all(in_front)
    return uv + rng.normal(scale=noise_px, size=uv.shape), rng.uniform(0.4, 1.0, size=len(sensor.landmarks))


@settings(max_examples=20, deadline=None)
@given(seed=SEEDS)
def test_keypoint_residual_jacobian_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    q, _ = random_state(rng)
    pixels, confidence = detections(rng, q)
    r = keypoint_residual(KEYPOINTS, forward_kinematics(BODY, q, jacobians=True), pixels, confidence, jacobians=True)
    K = len(KEYPOINTS.landmarks)
    assert r.value.shape == (K, 2) and r.jacobian().shape == (K, 2, N_JOINTS) and r.weight.shape == (K,)
    assert np.all(r.in_front)
    numeric = central_difference(lambda x: keypoint_value(x, pixels, confidence), q, 1e-6)
    assert_jacobian_close(r.d_q, numeric)


def test_keypoint_residual_is_the_weighted_whitened_reprojection_error():
    rng = np.random.default_rng(24)
    q, _ = random_state(rng)
    pixels, confidence = detections(rng, q)
    value = keypoint_value(q, pixels, confidence)
    points = forward_kinematics(BODY, q).landmarks[[LANDMARKS.index(n) for n in OBSERVED_LANDMARKS]]
    projected, _ = KEYPOINTS.camera.project(points)
    expected = (projected - pixels) * (np.sqrt(confidence) / np.array(KEYPOINTS.std_px))[:, None]
    np.testing.assert_allclose(value, expected, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("mode", ["weight", "mask"])
def test_missing_and_low_confidence_keypoints_have_weight_zero_and_residual_exactly_zero(mode):
    sensor = KeypointSensor(facing_camera(), confidence_weighting=mode)
    rng = np.random.default_rng(25)
    q, _ = random_state(rng)
    pixels, _ = detections(rng, q, sensor)
    #            Neck  RShoulder  RElbow   RWrist          MidHip
    confidence = np.array([0.0, 0.9, 0.29999, 0.3, 0.8])
    pixels[4] = [np.nan, 100.0]  # MidHip not found by OpenPose, but with a confidence
    r = keypoint_residual(sensor, forward_kinematics(BODY, q, jacobians=True), pixels, confidence, jacobians=True)
    present = np.array([False, True, False, True, False])
    expected_weight = np.where(present, np.sqrt(confidence) if mode == "weight" else 1.0, 0.0)
    np.testing.assert_allclose(r.weight, expected_weight, rtol=1e-15)
    for k in np.flatnonzero(~present):
        assert np.all(r.value[k] == 0.0), (k, r.value[k])
        assert np.all(r.jacobian()[k] == 0.0), k
    assert np.all(np.isfinite(r.value)) and np.all(np.isfinite(r.jacobian()))
    assert np.all(r.value[present] != 0.0)


def test_keypoint_weights():
    sensor = KeypointSensor(facing_camera(), confidence_threshold=0.3)
    pixels = np.ones((5, 2))
    pixels[2, 1] = np.nan
    confidence = np.array([0.64, 0.0, 0.9, np.nan, 0.1])
    np.testing.assert_allclose(sensor.weights(pixels, confidence), [0.8, 0.0, 0.0, 0.0, 0.0], rtol=1e-15)
    mask = KeypointSensor(facing_camera(), confidence_weighting="mask", confidence_threshold=0.0)
    np.testing.assert_array_equal(mask.weights(pixels, confidence), [1.0, 0.0, 0.0, 0.0, 1.0])
    everything = KeypointSensor(facing_camera(), confidence_threshold=0.0)
    np.testing.assert_allclose(everything.weights(pixels, confidence), [0.8, 0.0, 0.0, 0.0, np.sqrt(0.1)])


def test_keypoint_residual_rejects_wrong_pixel_shape():
    q = np.zeros(N_JOINTS)
    with pytest.raises(ValueError, match=r"keypoint pixels: expected shape \(\.\.\., 5, 2\) for Neck, RShoulder"):
        keypoint_residual(KEYPOINTS, forward_kinematics(BODY, q), np.zeros((4, 2)), np.ones(4))


def test_keypoint_sensor_validation():
    intrinsic_only = Camera(np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]), np.zeros(0))
    with pytest.raises(ValueError, match=r"KeypointSensor needs a Camera with extrinsics"):
        KeypointSensor(intrinsic_only)
    with pytest.raises(ValueError, match="unknown landmark 'LEar'"):
        KeypointSensor(facing_camera(), landmarks=("Neck", "LEar"))
    with pytest.raises(ValueError, match="KeypointSensor.std_px: expected 5 positive finite deviations"):
        KeypointSensor(facing_camera(), std_px=(1.0, 1.0))
    with pytest.raises(ValueError, match=r"confidence_threshold must be in \[0, 1\]"):
        KeypointSensor(facing_camera(), confidence_threshold=1.5)
    with pytest.raises(ValueError, match="confidence_weighting must be 'weight' or 'mask'"):
        KeypointSensor(facing_camera(), confidence_weighting="soft")   # pyright: ignore[reportArgumentType]  (deliberately invalid)
    with pytest.raises(ValueError, match="StylusSensor.std: expected 12 positive finite deviations"):
        StylusSensor(std=(0.01,) * 11)
    with pytest.raises(ValueError, match="StylusSensor.std"):
        StylusSensor(std=(0.01,) * 11 + (0.0,))


def test_observed_landmarks_are_the_papers_body_25_keypoints():
    """The paper observes BODY_25 keypoints 1, 2, 3, 4 and 8."""
    assert [BODY_25.sources(name) for name in OBSERVED_LANDMARKS] == [(1,), (2,), (3,), (4,), (8,)]
    assert BODY_25.size == 25 and COCO_18.size == 18 and BODY_25B.size == 25
    assert COCO_18.sources("MidHip") == (COCO_18.names.index("RHip"), COCO_18.names.index("LHip")) == (8, 11)
    assert BODY_25B.sources("Neck") == (17,) and BODY_25B.sources("RWrist") == (10,)
    assert BODY_25B.sources("MidHip") == (12, 11)
    with pytest.raises(ValueError, match="keypoint layout BODY_25 has no 'Grasp'"):
        BODY_25.sources("Grasp")


# Motion


MOTION = MotionModel()


@pytest.mark.parametrize("dt", [1 / 30, 0.01, 0.2])
def test_motion_residual_jacobians_match_finite_differences(dt):
    rng = np.random.default_rng(26)
    x0, x1 = rng.normal(size=STATE_SIZE), rng.normal(size=STATE_SIZE)
    r = motion_residual(MOTION, x0, x1, dt)
    assert r.value.shape == (STATE_SIZE,) and r.d_x0.shape == r.d_x1.shape == (STATE_SIZE, STATE_SIZE)
    assert_jacobian_close(r.d_x0, central_difference(lambda x: motion_residual(MOTION, x, x1, dt).value, x0, 1e-4))
    assert_jacobian_close(r.d_x1, central_difference(lambda x: motion_residual(MOTION, x0, x, dt).value, x1, 1e-4))
    # The residual is linear: value = d_x1 x1 + d_x0 x0.
    np.testing.assert_allclose(r.value, r.d_x1 @ x1 + r.d_x0 @ x0, rtol=1e-10, atol=1e-8)
    # Whitening: d_x1 = L^-1 with L L^T = Q.
    np.testing.assert_allclose(r.d_x1.T @ r.d_x1, np.linalg.inv(MOTION.covariance(dt)), rtol=1e-9)


def test_motion_residual_is_zero_for_noise_free_constant_velocity():
    rng = np.random.default_rng(27)
    x0 = rng.normal(size=(6, STATE_SIZE))
    dt = 0.05
    x1 = x0 @ MOTION.transition(dt).T
    np.testing.assert_allclose(motion_residual(MOTION, x0, x1, dt).value, 0.0, atol=1e-9)


@pytest.mark.parametrize("dt", [1 / 30, 0.25])
def test_motion_residual_whitens_the_sampled_noise(dt):
    rng = np.random.default_rng(28)
    n = 40000
    x0 = rng.normal(scale=[1.0] * N_JOINTS + [2.0] * N_JOINTS, size=(n, STATE_SIZE))
    x1 = MOTION.sample(rng, x0, dt)
    e = motion_residual(MOTION, x0, x1, dt).value
    assert e.shape == (n, STATE_SIZE)
    # Monte-Carlo error of a covariance entry of standard normals: about 1/sqrt(n) = 0.005.
    np.testing.assert_allclose(e.mean(axis=0), 0.0, atol=5 / np.sqrt(n))
    np.testing.assert_allclose(np.cov(e, rowvar=False), np.eye(STATE_SIZE), atol=6 / np.sqrt(n))


def test_motion_covariance_is_the_documented_white_acceleration_model():
    qc = np.arange(1.0, N_JOINTS + 1.0)
    model = MotionModel(acceleration_psd=tuple(qc))
    dt = 0.1
    Q = model.covariance(dt)
    i = np.arange(N_JOINTS)
    np.testing.assert_allclose(Q[i, i], qc * dt**3 / 3)
    np.testing.assert_allclose(Q[i, i + N_JOINTS], qc * dt**2 / 2)
    np.testing.assert_allclose(Q[i + N_JOINTS, i], qc * dt**2 / 2)
    np.testing.assert_allclose(Q[i + N_JOINTS, i + N_JOINTS], qc * dt)
    assert np.count_nonzero(Q) == 4 * N_JOINTS
    F = model.transition(dt)
    np.testing.assert_array_equal(F, np.block([[np.eye(10), dt * np.eye(10)], [np.zeros((10, 10)), np.eye(10)]]))


def test_motion_model_validation():
    with pytest.raises(ValueError, match="time step must be positive and finite"):
        motion_residual(MOTION, np.zeros(STATE_SIZE), np.zeros(STATE_SIZE), 0.0)
    with pytest.raises(ValueError, match="time step must be positive"):
        MOTION.covariance(np.nan)
    with pytest.raises(ValueError, match=r"states must have shape \(\.\.\., 20\)"):
        motion_residual(MOTION, np.zeros(10), np.zeros(STATE_SIZE), 0.1)
    with pytest.raises(ValueError, match="acceleration_psd: expected 10 values, got 3"):
        MotionModel(acceleration_psd=(1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="acceleration_psd: every value must be positive and finite"):
        MotionModel(acceleration_psd=(1.0,) * 9 + (-1.0,))


# Joint limits


def test_limit_residual_is_zero_inside_and_has_slope_one_over_std_outside():
    std = 0.02
    mid = (LOWER + UPPER) / 2
    value, slope = limit_residual(mid, std)
    np.testing.assert_array_equal(value, 0.0)
    np.testing.assert_array_equal(slope, 0.0)
    np.testing.assert_array_equal(limit_residual(LOWER, std)[0], 0.0)
    np.testing.assert_array_equal(limit_residual(UPPER, std)[0], 0.0)
    for j in range(N_JOINTS):
        for excess in (1e-3, 0.1):
            above, below = mid.copy(), mid.copy()
            above[j], below[j] = UPPER[j] + excess, LOWER[j] - excess
            v, d = limit_residual(above, std)
            np.testing.assert_allclose(v[j], excess / std, rtol=1e-9)
            assert d[j] == 1 / std and np.count_nonzero(v) == 1 and np.count_nonzero(d) == 1
            v, d = limit_residual(below, std)
            np.testing.assert_allclose(v[j], -excess / std, rtol=1e-9)
            assert d[j] == 1 / std and np.count_nonzero(v) == 1 and np.count_nonzero(d) == 1
            numeric = (limit_residual(above + 1e-7 * np.eye(N_JOINTS)[j], std)[0]
                       - limit_residual(above - 1e-7 * np.eye(N_JOINTS)[j], std)[0]) / 2e-7
            np.testing.assert_allclose(numeric[j], 1 / std, rtol=1e-6)


def test_limit_residual_default_std_and_batches():
    q = np.stack([LOWER - 0.01, UPPER + 0.01, (LOWER + UPPER) / 2])
    value, slope = limit_residual(q)
    assert value.shape == slope.shape == (3, N_JOINTS)
    np.testing.assert_allclose(value[0], -0.01 / LIMIT_STD, rtol=1e-9)
    np.testing.assert_allclose(value[1], 0.01 / LIMIT_STD, rtol=1e-9)
    np.testing.assert_array_equal(value[2], 0.0)
    np.testing.assert_array_equal(slope, [[1 / LIMIT_STD] * N_JOINTS] * 2 + [[0.0] * N_JOINTS])


# numpy and CasADi evaluate the same residuals


@pytest.fixture(scope="module")
def symbolic():
    from graphpose.model.symbolic import (
        keypoint_residual_function,
        limit_residual_function,
        motion_residual_function,
        stylus_residual_function,
    )

    return {"stylus": stylus_residual_function(BODY, STYLUS), "keypoint": keypoint_residual_function(BODY, KEYPOINTS),
            "motion": motion_residual_function(MOTION), "limit": limit_residual_function(0.02)}


def assert_same(numpy_value, casadi_value):
    numpy_value = np.ravel(numpy_value)
    casadi_value = np.array(casadi_value).ravel()
    scale = max(np.abs(numpy_value).max(), 1.0)
    np.testing.assert_allclose(casadi_value, numpy_value, rtol=0, atol=1e-9 * scale)


@settings(max_examples=20, deadline=None)
@given(seed=SEEDS, angle=st.sampled_from([0.0, 1e-6, 0.3, np.pi / 2, 3.0]))
def test_stylus_residual_numpy_equals_casadi(symbolic, seed, angle):
    rng = np.random.default_rng(seed)
    q, qdot = random_state(rng)
    measured = predicted_measurement(BODY, STYLUS, q, qdot)
    if angle:
        measured = perturbed(rng, measured, unit(rng) * angle)
    value = stylus_value(q, qdot, measured)
    out = symbolic["stylus"](q, qdot, BODY.lengths.as_array(), *measured)
    assert_same(value, out)


def test_stylus_residual_casadi_jacobian_equals_numpy_at_zero_error():
    import casadi as ca

    from graphpose.model.symbolic import stylus_residual_function

    f = stylus_residual_function(BODY, STYLUS)
    q_sym, qdot_sym = ca.SX.sym("q", N_JOINTS), ca.SX.sym("qdot", N_JOINTS)
    rng = np.random.default_rng(29)
    q, qdot = random_state(rng)
    for measured in (predicted_measurement(BODY, STYLUS, q, qdot),
                     perturbed(rng, predicted_measurement(BODY, STYLUS, q, qdot), np.array([0.0, 1.2, -0.4]))):
        out = f(q_sym, qdot_sym, BODY.lengths.as_array(), *[ca.DM(np.asarray(m)) for m in measured])
        jac = ca.Function("stylus_jacobians", [q_sym, qdot_sym], [ca.jacobian(out, q_sym), ca.jacobian(out, qdot_sym)])
        d_q, d_qdot = (np.array(x) for x in jac(q, qdot))
        r = stylus_residual(STYLUS, forward_kinematics(BODY, q, jacobians=True), qdot, measured, jacobians=True)
        assert np.all(np.isfinite(d_q))
        assert_same(r.d_q, d_q)
        assert_same(r.d_qdot, d_qdot)


@settings(max_examples=20, deadline=None)
@given(seed=SEEDS)
def test_keypoint_residual_numpy_equals_casadi(symbolic, seed):
    rng = np.random.default_rng(seed)
    q, _ = random_state(rng)
    pixels, confidence = detections(rng, q)
    confidence[rng.integers(5)] = 0.0
    weights = KEYPOINTS.weights(pixels, confidence)
    value = keypoint_value(q, pixels, confidence)
    out = symbolic["keypoint"](q, BODY.lengths.as_array(), pixels.ravel(), weights)
    assert_same(value, out)


def test_keypoint_residual_casadi_jacobian_equals_numpy():
    import casadi as ca

    from graphpose.model.symbolic import keypoint_residual_function

    f = keypoint_residual_function(BODY, KEYPOINTS)
    q_sym = ca.SX.sym("q", N_JOINTS)
    rng = np.random.default_rng(30)
    q, _ = random_state(rng)
    pixels, confidence = detections(rng, q)
    out = f(q_sym, BODY.lengths.as_array(), pixels.ravel(), KEYPOINTS.weights(pixels, confidence))
    d_q = np.array(ca.Function("keypoint_jacobian", [q_sym], [ca.jacobian(out, q_sym)])(q))
    r = keypoint_residual(KEYPOINTS, forward_kinematics(BODY, q, jacobians=True), pixels, confidence, jacobians=True)
    assert_same(r.jacobian().reshape(-1, N_JOINTS), d_q)


@settings(max_examples=20, deadline=None)
@given(seed=SEEDS, dt=st.sampled_from([1 / 30, 0.01, 0.5]))
def test_motion_residual_numpy_equals_casadi(symbolic, seed, dt):
    rng = np.random.default_rng(seed)
    x0, x1 = rng.normal(size=STATE_SIZE), rng.normal(size=STATE_SIZE)
    assert_same(motion_residual(MOTION, x0, x1, dt).value, symbolic["motion"](x0, x1, dt))


@settings(max_examples=20, deadline=None)
@given(seed=SEEDS)
def test_limit_residual_numpy_equals_casadi(symbolic, seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(LOWER - 0.3, UPPER + 0.3)
    value, _ = limit_residual(q, 0.02)
    assert_same(value, symbolic["limit"](q))


# The paper's noise values


def test_paper_noise_values():
    np.testing.assert_allclose(paper_stylus_std()[0:3], 0.01, rtol=1e-12)               # position, m
    np.testing.assert_allclose(paper_stylus_std()[3:6], [0.01, 0.01, np.sqrt(5e-4)], rtol=1e-12)  # rad
    np.testing.assert_allclose(paper_stylus_std()[6:9], np.sqrt(1e-3), rtol=1e-12)      # m/s
    np.testing.assert_allclose(paper_stylus_std()[9:12], np.sqrt(0.1), rtol=1e-12)      # rad/s
    np.testing.assert_allclose(np.rad2deg(paper_stylus_std()[5]), 1.28, atol=0.005)     # "1.28 deg"
    np.testing.assert_allclose(paper_keypoint_std_px(), [np.sqrt(0.03)] * 5, rtol=1e-12)
    np.testing.assert_allclose(PAPER_SIGMA_K, 0.01 * np.array([0.01] * 5 + [0.05] + [0.1] * 3 + [10.0] * 3))
    np.testing.assert_allclose(PAPER_SIGMA_P_PX2, [0.03] * 5)
    assert PAPER_SIGMA_V_DEG2_S2 == (2.0, 2.0, 2.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0)
    assert PAPER_STEP_S == 1 / 30


def test_paper_acceleration_psd_is_sigma_v_in_rad_squared_over_the_step():
    expected = np.array([2.0, 2.0, 2.0] + [5.0] * 7) * (np.pi / 180) ** 2 / (1 / 30)
    np.testing.assert_allclose(paper_acceleration_psd(), expected, rtol=1e-12)
    np.testing.assert_allclose(MotionModel().acceleration_psd, expected, rtol=1e-12)
    np.testing.assert_allclose(paper_acceleration_psd(0.1), expected * (1 / 30) / 0.1, rtol=1e-12)
    # over one 30 Hz step the velocity variance is the paper's Sigma_v
    Q = MotionModel().covariance(1 / 30)
    np.testing.assert_allclose(np.diag(Q)[N_JOINTS:], np.deg2rad(1.0) ** 2 * np.array(PAPER_SIGMA_V_DEG2_S2),
                               rtol=1e-12)
    with pytest.raises(ValueError, match="step must be positive seconds"):
        paper_acceleration_psd(0.0)


def test_sensors_default_to_the_paper_noise():
    assert StylusSensor().std == paper_stylus_std()
    assert KeypointSensor(facing_camera()).std_px == paper_keypoint_std_px()


# Problem


def test_problem_modes_need_their_sensors():
    stylus, keypoints = StylusSensor(), KeypointSensor(facing_camera())
    with pytest.raises(ValueError, match="mode 'robot' needs the robot's StylusSensor"):
        Problem(mode="robot")
    with pytest.raises(ValueError, match="mode 'robot' needs the robot's StylusSensor"):
        Problem(mode="robot", keypoints=keypoints)
    with pytest.raises(ValueError, match="mode 'camera' needs the camera's KeypointSensor"):
        Problem(mode="camera", stylus=stylus)
    with pytest.raises(ValueError, match="mode 'fused' needs the robot's StylusSensor"):
        Problem(mode="fused", keypoints=keypoints)
    with pytest.raises(ValueError, match="mode 'fused' needs the camera's KeypointSensor"):
        Problem(mode="fused", stylus=stylus)
    with pytest.raises(ValueError, match="mode 'fused' needs"):
        Problem()
    with pytest.raises(ValueError, match="mode must be one of robot, camera, fused, got 'both'"):
        Problem(mode="both", stylus=stylus, keypoints=keypoints)   # pyright: ignore[reportArgumentType]  (deliberately invalid)
    with pytest.raises(ValueError, match="limit_std must be positive"):
        Problem(mode="robot", stylus=stylus, limit_std=0.0)


def test_problem_modes_use_the_documented_sensors():
    stylus, keypoints = StylusSensor(), KeypointSensor(facing_camera())
    robot = Problem(mode="robot", stylus=stylus)
    camera = Problem(mode="camera", keypoints=keypoints)
    fused = Problem(mode="fused", stylus=stylus, keypoints=keypoints)
    assert (robot.uses_stylus, robot.uses_keypoints) == (True, False)
    assert (camera.uses_stylus, camera.uses_keypoints) == (False, True)
    assert (fused.uses_stylus, fused.uses_keypoints) == (True, True)
    assert fused.limit_std == LIMIT_STD

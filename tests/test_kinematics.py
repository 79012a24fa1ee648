"""Forward kinematics of the 10-DOF chain: geometry, the documented conventions, Jacobians, and
the agreement of the numpy and CasADi evaluations of the one definition."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from graphpose.model.geometry import Transform
from graphpose.model.joints import (
    JOINTS,
    LOWER,
    N_JOINTS,
    UPPER,
    joint_by_name,
    sample_uniform,
    within_limits,
)
from graphpose.model.kinematics import (
    LANDMARK_BLOCK,
    LANDMARKS,
    SEGMENTS,
    BodyModel,
    SegmentLengths,
    forward_kinematics,
    grasp_from_stylus,
    landmark_positions,
    landmark_track,
    stylus_twist,
    stylus_twist_jacobian,
    wrist_from_grasp,
    zero_posture_landmarks,
)

SEEDS = st.integers(min_value=0, max_value=2**32 - 1)
AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}
DEFAULT = BodyModel()
# A body placed and holding the stylus in a general way, so that no test relies on identities.
GENERAL = BodyModel(
    T_world_pelvis=Transform(Rotation.from_rotvec([0.3, -1.2, 0.5]).as_matrix(), np.array([0.4, -0.3, 0.6])),
    T_grasp_stylus=Transform(Rotation.from_rotvec([-0.7, 0.2, 1.1]).as_matrix(), np.array([0.02, -0.05, 0.08])),
)


def index(name: str) -> int:
    return LANDMARKS.index(name)


def random_postures(rng: np.random.Generator, shape=()) -> np.ndarray:
    """Postures over the whole circle (forward kinematics does not care about the limits)."""
    return rng.uniform(-np.pi, np.pi, size=tuple(shape) + (N_JOINTS,))


def random_lengths(rng: np.random.Generator) -> SegmentLengths:
    return SegmentLengths(*rng.uniform(0.05, 0.6, size=len(SEGMENTS)))


def with_lengths(body: BodyModel, lengths: SegmentLengths) -> BodyModel:
    return BodyModel(lengths=lengths, T_world_pelvis=body.T_world_pelvis, T_grasp_stylus=body.T_grasp_stylus)


def in_pelvis(body: BodyModel, points_world: np.ndarray) -> np.ndarray:
    return body.T_world_pelvis.inverse().apply(points_world)


def rotation_in_pelvis(body: BodyModel, R_world: np.ndarray) -> np.ndarray:
    return body.T_world_pelvis.rotation.T @ R_world


def log(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_rotvec()


def posture(**angles_deg: float) -> np.ndarray:
    q = np.zeros(N_JOINTS)
    for name, value in angles_deg.items():
        q[joint_by_name(name).index] = np.deg2rad(value)
    return q


def pelvis_landmarks(q: np.ndarray, body: BodyModel = DEFAULT) -> dict[str, np.ndarray]:
    k = forward_kinematics(body, q)
    P = in_pelvis(body, k.landmarks)
    return {name: P[i] for i, name in enumerate(LANDMARKS)}


def hand_axes_in_pelvis(q: np.ndarray) -> np.ndarray:
    """Columns: the hand frame's x (thumb), y, z in the pelvis frame (DEFAULT holds the stylus
    with the identity, so the stylus frame is the hand frame)."""
    return rotation_in_pelvis(DEFAULT, forward_kinematics(DEFAULT, q).stylus_rotation)


@pytest.fixture(scope="module")
def symbolic():
    """CasADi functions of GENERAL's chain (segment lengths are inputs), built once."""
    import casadi as ca

    from graphpose.model.symbolic import forward_kinematics_function, stylus_twist_function, symbolic_chain

    q, qdot, lengths = ca.SX.sym("q", N_JOINTS), ca.SX.sym("qdot", N_JOINTS), ca.SX.sym("lengths", len(SEGMENTS))
    fk = forward_kinematics_function(GENERAL)
    landmarks, position, rotation = fk(q, lengths)
    twist = stylus_twist_function(GENERAL)(q, qdot, lengths)
    frames = symbolic_chain(GENERAL, q, lengths)
    return {
        "fk": fk,
        "twist": stylus_twist_function(GENERAL),
        "landmark_jacobian": ca.Function("landmark_jacobian", [q, lengths], [ca.jacobian(ca.vec(landmarks), q)]),
        "position_jacobian": ca.Function("position_jacobian", [q, lengths], [ca.jacobian(position, q)]),
        "rotation_jacobian": ca.Function("rotation_jacobian", [q, lengths], [ca.jacobian(ca.vec(rotation), q)]),
        "twist_jacobian": ca.Function("twist_jacobian", [q, qdot, lengths], [ca.jacobian(twist, q)]),
        "chain_grasp": ca.Function("chain_grasp", [q, lengths], [ca.vertcat(*frames.landmarks[-1])]),
    }


# (a) segment lengths


@settings(max_examples=25, deadline=None)
@given(seed=SEEDS)
def test_segment_lengths_are_preserved_by_any_posture(seed):
    rng = np.random.default_rng(seed)
    lengths = random_lengths(rng)
    body = with_lengths(GENERAL, lengths)
    q = random_postures(rng, (4, 6))
    L = forward_kinematics(body, q).landmarks
    pairs = [("MidHip", "Neck", "torso"), ("Neck", "RShoulder", "shoulder"), ("RShoulder", "RElbow", "upper_arm"),
             ("RElbow", "RWrist", "lower_arm"), ("RWrist", "Grasp", "hand")]
    for a, b, segment in pairs:
        distance = np.linalg.norm(L[..., index(a), :] - L[..., index(b), :], axis=-1)
        np.testing.assert_allclose(distance, getattr(lengths, segment), rtol=1e-12, err_msg=segment)


@settings(max_examples=25, deadline=None)
@given(seed=SEEDS)
def test_midhip_is_fixed_at_the_pelvis_origin(seed):
    rng = np.random.default_rng(seed)
    L = forward_kinematics(GENERAL, random_postures(rng, (5,))).landmarks
    np.testing.assert_allclose(L[:, index("MidHip")], np.broadcast_to(GENERAL.T_world_pelvis.translation, (5, 3)),
                               atol=1e-15)


@settings(max_examples=25, deadline=None)
@given(seed=SEEDS)
def test_stylus_pose_is_the_hand_pose_times_the_grasp_offset(seed):
    rng = np.random.default_rng(seed)
    q = random_postures(rng, (3,))
    hand = BodyModel(T_world_pelvis=GENERAL.T_world_pelvis)  # identity grasp: stylus frame = hand frame
    k_hand, k = forward_kinematics(hand, q), forward_kinematics(GENERAL, q)
    R_hand = k_hand.stylus_rotation
    np.testing.assert_allclose(k_hand.stylus_position, k_hand.landmarks[:, index("Grasp")], atol=1e-15)
    np.testing.assert_allclose(k.stylus_rotation, R_hand @ GENERAL.T_grasp_stylus.rotation, atol=1e-14)
    np.testing.assert_allclose(k.stylus_position, k_hand.landmarks[:, index("Grasp")]
                               + R_hand @ GENERAL.T_grasp_stylus.translation, atol=1e-14)
    # proper rotations
    np.testing.assert_allclose(k.stylus_rotation @ np.swapaxes(k.stylus_rotation, -1, -2),
                               np.broadcast_to(np.eye(3), (3, 3, 3)), atol=1e-13)
    np.testing.assert_allclose(np.linalg.det(k.stylus_rotation), 1.0, atol=1e-13)


# (b) limits


@settings(max_examples=25, deadline=None)
@given(seed=SEEDS)
def test_sample_uniform_respects_the_limits_and_within_limits_agrees(seed):
    rng = np.random.default_rng(seed)
    q = sample_uniform(rng, (50, 3))
    assert q.shape == (50, 3, N_JOINTS)
    assert np.all(q >= LOWER) and np.all(q <= UPPER)
    assert within_limits(q).shape == (50, 3)
    assert np.all(within_limits(q))
    j = int(rng.integers(N_JOINTS))
    outside = q.copy()
    outside[..., j] = UPPER[j] + rng.uniform(1e-9, 1.0, size=(50, 3))
    assert not np.any(within_limits(outside))
    outside[..., j] = LOWER[j] - rng.uniform(1e-9, 1.0, size=(50, 3))
    assert not np.any(within_limits(outside))


def test_sample_uniform_covers_the_whole_box():
    rng = np.random.default_rng(9)
    q = sample_uniform(rng, 20000)
    assert q.shape == (20000, N_JOINTS)
    span = UPPER - LOWER
    np.testing.assert_allclose(q.min(axis=0), LOWER, atol=0.002 * span.max())
    np.testing.assert_allclose(q.max(axis=0), UPPER, atol=0.002 * span.max())
    np.testing.assert_allclose(q.mean(axis=0), (LOWER + UPPER) / 2, atol=0.02 * span.max())


def test_within_limits_includes_the_bounds():
    assert within_limits(LOWER) and within_limits(UPPER)
    assert within_limits(np.stack([LOWER, UPPER])).tolist() == [True, True]


def test_limits_are_the_joint_table_in_radians_and_read_only():
    np.testing.assert_allclose(LOWER, np.deg2rad([j.lower_deg for j in JOINTS]))
    np.testing.assert_allclose(UPPER, np.deg2rad([j.upper_deg for j in JOINTS]))
    assert np.all(LOWER < UPPER)
    assert [j.index for j in JOINTS] == list(range(N_JOINTS))
    assert [j.paper_symbol for j in JOINTS] == [f"q{i + 1}" for i in range(N_JOINTS)]
    with pytest.raises(ValueError):
        LOWER[0] = 0.0


# (c) the zero posture


def test_zero_posture_matches_zero_posture_landmarks_through_the_pelvis_transform():
    for body in (DEFAULT, GENERAL, with_lengths(GENERAL, SegmentLengths(0.5, 0.2, 0.3, 0.25, 0.1))):
        L = forward_kinematics(body, np.zeros(N_JOINTS)).landmarks
        np.testing.assert_allclose(L, body.T_world_pelvis.apply(zero_posture_landmarks(body.lengths)), atol=1e-15)


def test_zero_posture_documented_positions_for_the_default_lengths():
    # kinematics.py's docstring, with torso 0.4925, shoulder 0.2215, upper arm 0.3181,
    # lower arm 0.2497, hand 0.0923 (pelvis frame: x anterior, y up, z to the right).
    expected = {
        "MidHip": (0.0, 0.0, 0.0),
        "Neck": (0.0, 0.4925, 0.0),
        "RShoulder": (0.0, 0.4925, 0.2215),
        "RElbow": (0.0, 0.1744, 0.2215),     # torso - upper_arm
        "RWrist": (0.0, -0.0753, 0.2215),    # torso - upper_arm - lower_arm
        "Grasp": (0.0, -0.1676, 0.2215),     # torso - upper_arm - lower_arm - hand
    }
    got = pelvis_landmarks(np.zeros(N_JOINTS))
    for name, position in expected.items():
        np.testing.assert_allclose(got[name], position, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(zero_posture_landmarks(SegmentLengths()), [expected[n] for n in LANDMARKS],
                               atol=1e-12)


def test_default_world_places_the_subject_facing_plus_x_with_z_up():
    # World: z up, the subject faces +x, its right is -y, MidHip 0.55 m above the floor.
    L = forward_kinematics(DEFAULT, np.zeros(N_JOINTS)).landmarks
    np.testing.assert_allclose(L[index("MidHip")], [0.0, 0.0, 0.55], atol=1e-15)
    np.testing.assert_allclose(L[index("Neck")], [0.0, 0.0, 0.55 + 0.4925], atol=1e-15)
    np.testing.assert_allclose(L[index("RShoulder")], [0.0, -0.2215, 0.55 + 0.4925], atol=1e-15)
    flexed = forward_kinematics(DEFAULT, posture(torso_flexion=90)).landmarks
    np.testing.assert_allclose(flexed[index("Neck")], [0.4925, 0.0, 0.55], atol=1e-15)


def test_zero_posture_hand_frame_is_aligned_with_the_pelvis():
    """At q = 0 every segment frame is aligned with the pelvis frame; the thumb (x) points forward."""
    np.testing.assert_allclose(hand_axes_in_pelvis(np.zeros(N_JOINTS)), np.eye(3), atol=1e-15)


def test_zero_posture_joint_axes_are_the_table_axes_and_signs():
    k = forward_kinematics(GENERAL, np.zeros(N_JOINTS))
    axes = k.joint_axes @ GENERAL.T_world_pelvis.rotation  # rows: R^T a
    for joint in JOINTS:
        np.testing.assert_allclose(axes[joint.index], joint.sign * AXES[joint.axis], atol=1e-15, err_msg=joint.name)


@settings(max_examples=25, deadline=None)
@given(seed=SEEDS)
def test_joint_axes_are_unit_vectors_through_their_joint_centre(seed):
    rng = np.random.default_rng(seed)
    k = forward_kinematics(GENERAL, random_postures(rng, (4,)))
    np.testing.assert_allclose(np.linalg.norm(k.joint_axes, axis=-1), 1.0, atol=1e-13)
    centre = {0: "MidHip", 1: "MidHip", 2: "MidHip", 3: "RShoulder", 4: "RShoulder", 5: "RShoulder",
              6: "RElbow", 7: "RElbow", 8: "RWrist", 9: "RWrist"}
    for joint, landmark in centre.items():
        np.testing.assert_allclose(k.joint_origins[:, joint], k.landmarks[:, index(landmark)], atol=1e-14)


def test_segment_lengths_defaults_are_the_stature_ratios_at_1_71_m():
    np.testing.assert_allclose(SegmentLengths.from_stature(1.71).as_array(), SegmentLengths().as_array(), atol=1e-4)
    with pytest.raises(ValueError, match="stature must be in metres between 1.0 and 2.5"):
        SegmentLengths.from_stature(171.0)
    with pytest.raises(ValueError, match="stature must be in metres"):
        SegmentLengths.from_stature(float("nan"))


# (d), (e), (f): numpy against CasADi and finite differences


@settings(max_examples=20, deadline=None)
@given(seed=SEEDS)
def test_numpy_forward_kinematics_matches_casadi(symbolic, seed):
    rng = np.random.default_rng(seed)
    lengths = random_lengths(rng)
    body = with_lengths(GENERAL, lengths)
    q = random_postures(rng)
    k = forward_kinematics(body, q)
    landmarks, position, rotation = (np.array(x) for x in symbolic["fk"](q, lengths.as_array()))
    np.testing.assert_allclose(k.landmarks, landmarks.T, rtol=0, atol=1e-9)
    np.testing.assert_allclose(k.stylus_position, position.ravel(), rtol=0, atol=1e-9)
    np.testing.assert_allclose(k.stylus_rotation, rotation, rtol=0, atol=1e-9)


def numeric_jacobians(body: BodyModel, q: np.ndarray, h: float = 1e-6):
    """Central differences: landmarks (6, 3, 10) and the stylus geometric Jacobian (6, 10)."""
    L = np.empty((len(LANDMARKS), 3, N_JOINTS))
    S = np.empty((6, N_JOINTS))
    for i in range(N_JOINTS):
        step = np.zeros(N_JOINTS)
        step[i] = h
        plus, minus = forward_kinematics(body, q + step), forward_kinematics(body, q - step)
        L[..., i] = (plus.landmarks - minus.landmarks) / (2 * h)
        S[:3, i] = (plus.stylus_position - minus.stylus_position) / (2 * h)
        S[3:, i] = log(plus.stylus_rotation @ minus.stylus_rotation.T) / (2 * h)
    return L, S


def vee_of_derivative(dR: np.ndarray, R: np.ndarray) -> np.ndarray:
    """World angular velocity w from dR/dt = [w] R."""
    W = dR @ R.T
    return np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) / 2


@settings(max_examples=15, deadline=None)
@given(seed=SEEDS)
def test_jacobians_match_casadi_and_finite_differences(symbolic, seed):
    rng = np.random.default_rng(seed)
    lengths = random_lengths(rng)
    body = with_lengths(GENERAL, lengths)
    q = random_postures(rng)
    k = forward_kinematics(body, q, jacobians=True)
    assert k.landmark_jacobian is not None and k.stylus_jacobian is not None
    assert k.landmark_jacobian.shape == (6, 3, N_JOINTS) and k.stylus_jacobian.shape == (6, N_JOINTS)

    ell = lengths.as_array()
    L_ca = np.array(symbolic["landmark_jacobian"](q, ell)).reshape(len(LANDMARKS), 3, N_JOINTS)
    np.testing.assert_allclose(k.landmark_jacobian, L_ca, rtol=0, atol=1e-9)
    np.testing.assert_allclose(k.stylus_jacobian[:3], np.array(symbolic["position_jacobian"](q, ell)),
                               rtol=0, atol=1e-9)
    dR = np.array(symbolic["rotation_jacobian"](q, ell))  # d vec(R) / dq, column-major vec
    R = np.array(symbolic["fk"](q, ell)[2])
    omega = np.stack([vee_of_derivative(dR[:, i].reshape(3, 3, order="F"), R) for i in range(N_JOINTS)], axis=-1)
    np.testing.assert_allclose(k.stylus_jacobian[3:], omega, rtol=0, atol=1e-9)

    L_fd, S_fd = numeric_jacobians(body, q)
    np.testing.assert_allclose(k.landmark_jacobian, L_fd, rtol=0, atol=1e-6)
    np.testing.assert_allclose(k.stylus_jacobian, S_fd, rtol=0, atol=1e-6)


def test_jacobians_at_the_zero_posture_and_the_joint_structure():
    k = forward_kinematics(DEFAULT, np.zeros(N_JOINTS), jacobians=True)
    assert k.landmark_jacobian is not None and k.stylus_jacobian is not None
    L_fd, S_fd = numeric_jacobians(DEFAULT, np.zeros(N_JOINTS))
    np.testing.assert_allclose(k.landmark_jacobian, L_fd, atol=1e-6)
    np.testing.assert_allclose(k.stylus_jacobian, S_fd, atol=1e-6)
    # Joints downstream of a landmark do not move it.
    moved_by = {"MidHip": 0, "Neck": 3, "RShoulder": 3, "RElbow": 6, "RWrist": 8, "Grasp": 10}
    for name, n in moved_by.items():
        assert np.all(k.landmark_jacobian[index(name), :, n:] == 0.0), name


@settings(max_examples=15, deadline=None)
@given(seed=SEEDS)
def test_stylus_twist_matches_casadi_and_the_motion_of_the_stylus_pose(symbolic, seed):
    rng = np.random.default_rng(seed)
    lengths = random_lengths(rng)
    body = with_lengths(GENERAL, lengths)
    q, qdot = random_postures(rng), rng.normal(size=N_JOINTS)
    twist = stylus_twist(forward_kinematics(body, q, jacobians=True), qdot)
    assert twist.shape == (6,)
    np.testing.assert_allclose(twist, np.array(symbolic["twist"](q, qdot, lengths.as_array())).ravel(),
                               rtol=0, atol=1e-9)
    h = 1e-5
    plus, minus = forward_kinematics(body, q + h * qdot), forward_kinematics(body, q - h * qdot)
    v = (plus.stylus_position - minus.stylus_position) / (2 * h)
    w = log(plus.stylus_rotation @ minus.stylus_rotation.T) / (2 * h)
    np.testing.assert_allclose(twist[:3], v, rtol=0, atol=1e-6)
    np.testing.assert_allclose(twist[3:], w, rtol=0, atol=1e-6)


@settings(max_examples=15, deadline=None)
@given(seed=SEEDS)
def test_stylus_twist_jacobian_matches_finite_differences_and_casadi(symbolic, seed):
    rng = np.random.default_rng(seed)
    lengths = random_lengths(rng)
    body = with_lengths(GENERAL, lengths)
    q, qdot = random_postures(rng), rng.normal(size=N_JOINTS)
    dtwist = stylus_twist_jacobian(forward_kinematics(body, q, jacobians=True), qdot)
    assert dtwist.shape == (6, N_JOINTS)
    np.testing.assert_allclose(dtwist, np.array(symbolic["twist_jacobian"](q, qdot, lengths.as_array())),
                               rtol=0, atol=1e-9)
    h = 1e-6
    numeric = np.empty((6, N_JOINTS))
    for i in range(N_JOINTS):
        step = np.zeros(N_JOINTS)
        step[i] = h
        plus = stylus_twist(forward_kinematics(body, q + step, jacobians=True), qdot)
        minus = stylus_twist(forward_kinematics(body, q - step, jacobians=True), qdot)
        numeric[:, i] = (plus - minus) / (2 * h)
    np.testing.assert_allclose(dtwist, numeric, rtol=0, atol=1e-6)


def test_stylus_twist_needs_the_jacobians():
    k = forward_kinematics(DEFAULT, np.zeros(N_JOINTS))
    with pytest.raises(ValueError, match=r"needs the Jacobians: call forward_kinematics\(\.\.\., jacobians=True\)"):
        stylus_twist(k, np.zeros(N_JOINTS))
    with pytest.raises(ValueError, match="needs the Jacobians"):
        stylus_twist_jacobian(k, np.zeros(N_JOINTS))


# (g) batch shapes


@pytest.mark.parametrize("shape", [(), (7,), (3, 4)])
def test_batched_results_equal_one_posture_at_a_time(shape):
    rng = np.random.default_rng(10)
    q = random_postures(rng, shape)
    qdot = rng.normal(size=shape + (N_JOINTS,))
    k = forward_kinematics(GENERAL, q, jacobians=True)
    assert k.landmark_jacobian is not None and k.stylus_jacobian is not None
    twist, dtwist = stylus_twist(k, qdot), stylus_twist_jacobian(k, qdot)
    assert k.landmarks.shape == shape + (6, 3)
    assert k.stylus_position.shape == shape + (3,)
    assert k.stylus_rotation.shape == shape + (3, 3)
    assert k.joint_axes.shape == shape + (N_JOINTS, 3) and k.joint_origins.shape == shape + (N_JOINTS, 3)
    assert k.landmark_jacobian.shape == shape + (6, 3, N_JOINTS)
    assert k.stylus_jacobian.shape == shape + (6, N_JOINTS)
    assert twist.shape == shape + (6,) and dtwist.shape == shape + (6, N_JOINTS)
    for idx in np.ndindex(*shape):
        one = forward_kinematics(GENERAL, q[idx], jacobians=True)
        assert one.landmark_jacobian is not None and one.stylus_jacobian is not None
        np.testing.assert_allclose(k.landmarks[idx], one.landmarks, rtol=0, atol=1e-15)
        np.testing.assert_allclose(k.stylus_position[idx], one.stylus_position, rtol=0, atol=1e-15)
        np.testing.assert_allclose(k.stylus_rotation[idx], one.stylus_rotation, rtol=0, atol=1e-15)
        np.testing.assert_allclose(k.landmark_jacobian[idx], one.landmark_jacobian, rtol=0, atol=1e-15)
        np.testing.assert_allclose(k.stylus_jacobian[idx], one.stylus_jacobian, rtol=0, atol=1e-15)
        np.testing.assert_allclose(twist[idx], stylus_twist(one, qdot[idx]), rtol=0, atol=1e-14)
        np.testing.assert_allclose(dtwist[idx], stylus_twist_jacobian(one, qdot[idx]), rtol=0, atol=1e-14)


@pytest.mark.parametrize("shape", [(), (1,), (1, 1), (7,), (3, 4)])
def test_landmark_positions_are_the_forward_kinematics_landmarks(shape):
    # a single posture walks the chain on Python floats: the same numbers
    q = random_postures(np.random.default_rng(12), shape)
    np.testing.assert_array_equal(landmark_positions(GENERAL, q), forward_kinematics(GENERAL, q).landmarks)
    with pytest.raises(ValueError, match="q"):
        landmark_positions(GENERAL, np.full(shape + (N_JOINTS,), np.nan))


def test_a_single_posture_twist_broadcasts_over_a_batch_of_rates():
    rng = np.random.default_rng(11)
    q = random_postures(rng)
    qdot = rng.normal(size=(5, N_JOINTS))
    k = forward_kinematics(GENERAL, q, jacobians=True)
    assert k.landmark_jacobian is not None and k.stylus_jacobian is not None
    np.testing.assert_allclose(stylus_twist(k, qdot), qdot @ k.stylus_jacobian.T, atol=1e-14)


# (h) sign conventions of the joint table


def moves(q_from: np.ndarray, q_to: np.ndarray, landmark: str) -> np.ndarray:
    return pelvis_landmarks(q_to)[landmark] - pelvis_landmarks(q_from)[landmark]


def assert_moves_along(q_from, q_to, landmark, direction):
    """The landmark moves mostly along ``direction`` (pelvis frame)."""
    d = moves(q_from, q_to, landmark)
    along = float(d @ direction)
    assert along > 0.9 * np.linalg.norm(d) > 0, (landmark, d, direction)


X, Y, Z = AXES["x"], AXES["y"], AXES["z"]
ELBOW_90 = dict(elbow_flexion=90)

# (joint, posture it starts from, landmark, documented direction of a small positive movement)
SIGNS = [
    ("torso_flexion", {}, "Neck", X),                     # trunk leans forward
    ("torso_lateral_bending", {}, "Neck", Z),             # bending to the right
    ("torso_axial_rotation", {}, "RShoulder", -X),        # rotation to the right: right shoulder goes back
    ("shoulder_abduction", {}, "RElbow", Z),              # arm away from the body's side
    ("shoulder_flexion", {}, "RElbow", X),                # arm raised forward
    ("shoulder_rotation", ELBOW_90, "RWrist", -Z),        # internal (medial) rotation
    ("elbow_flexion", {}, "RWrist", X),                   # flexion of the hanging arm
    ("wrist_flexion", {}, "Grasp", -Z),                   # palm-ward: the palm faces the thigh at q = 0
    ("wrist_deviation", {}, "Grasp", X),                  # radial (thumb-ward): the thumb points forward
]


@pytest.mark.parametrize("name, start, landmark, direction", SIGNS, ids=[s[0] for s in SIGNS])
def test_positive_angle_is_the_documented_movement(name, start, landmark, direction):
    q0 = posture(**start)
    q1 = q0.copy()
    q1[joint_by_name(name).index] += np.deg2rad(10)
    assert_moves_along(q0, q1, landmark, direction)
    # and the negative angle the opposite movement
    q1[joint_by_name(name).index] -= np.deg2rad(20)
    assert_moves_along(q0, q1, landmark, -direction)


def test_torso_axial_rotation_to_the_right_turns_the_chest_to_the_right():
    # the thorax's anterior axis (= the thumb at q_arm = 0) turns from +x towards +z (right)
    axes = hand_axes_in_pelvis(posture(torso_axial_rotation=90))
    np.testing.assert_allclose(axes[:, 0], Z, atol=1e-15)
    np.testing.assert_allclose(pelvis_landmarks(posture(torso_axial_rotation=90))["RShoulder"],
                               [-0.2215, 0.4925, 0.0], atol=1e-15)


def test_forearm_pronation_turns_the_thumb_medially_and_the_palm_down():
    # elbow at 90 deg: forearm forward, thumb up, palm facing medially (-z)
    axes = hand_axes_in_pelvis(posture(elbow_flexion=90))
    np.testing.assert_allclose(axes[:, 0], Y, atol=1e-15)     # thumb up
    np.testing.assert_allclose(-axes[:, 2], -Z, atol=1e-15)   # palm normal (-z of the hand) medial
    small = hand_axes_in_pelvis(posture(elbow_flexion=90, forearm_pronation=10))
    assert small[:, 0] @ -Z > 0.1                              # thumb towards -z
    axes = hand_axes_in_pelvis(posture(elbow_flexion=90, forearm_pronation=90))
    np.testing.assert_allclose(axes[:, 0], -Z, atol=1e-15)    # thumb medial
    np.testing.assert_allclose(-axes[:, 2], -Y, atol=1e-15)   # palm down
    axes = hand_axes_in_pelvis(posture(elbow_flexion=90, forearm_pronation=-90))
    np.testing.assert_allclose(-axes[:, 2], Y, atol=1e-15)    # supination: palm up


def test_right_angle_positions_follow_the_joint_table():
    """Each joint at 90 deg from the zero posture (default lengths, pelvis frame)."""
    lt, ls, lu, ll, lh = SegmentLengths().as_array()
    shoulder = np.array([0.0, lt, ls])
    elbow = shoulder - [0.0, lu, 0.0]
    wrist = elbow - [0.0, ll, 0.0]
    cases = [
        ({"torso_flexion": 90}, "Neck", [lt, 0.0, 0.0]),
        ({"torso_flexion": 90}, "RShoulder", [lt, 0.0, ls]),
        ({"torso_lateral_bending": 90}, "Neck", [0.0, 0.0, lt]),
        ({"shoulder_abduction": 90}, "RElbow", shoulder + [0.0, 0.0, lu]),
        ({"shoulder_flexion": 90}, "RElbow", shoulder + [lu, 0.0, 0.0]),
        ({"shoulder_flexion": -60}, "RElbow", shoulder + lu * np.array([-np.sin(np.pi / 3), -0.5, 0.0])),
        ({"elbow_flexion": 90}, "RWrist", elbow + [ll, 0.0, 0.0]),
        ({"elbow_flexion": 90, "shoulder_rotation": 90}, "RWrist", elbow + [0.0, 0.0, -ll]),
        ({"elbow_flexion": 90, "shoulder_rotation": -90}, "RWrist", elbow + [0.0, 0.0, ll]),
        ({"wrist_flexion": 90}, "Grasp", wrist + [0.0, 0.0, -lh]),
        ({"wrist_deviation": 90}, "Grasp", wrist + [lh, 0.0, 0.0]),
        ({"forearm_pronation": 90, "wrist_flexion": 90}, "Grasp", wrist + [-lh, 0.0, 0.0]),
    ]
    for angles, landmark, expected in cases:
        np.testing.assert_allclose(pelvis_landmarks(posture(**angles))[landmark], expected, atol=1e-14,
                                   err_msg=f"{angles} {landmark}")


def test_shoulder_sequence_is_singular_only_at_ninety_degrees_of_flexion():
    """X-Z-Y: the abduction and rotation axes align at +-90 deg flexion, not at the zero posture."""
    for flexion, singular in ((0, False), (45, False), (90, True), (-90, True), (30, False)):
        k = forward_kinematics(DEFAULT, posture(shoulder_flexion=flexion, shoulder_abduction=20))
        alignment = np.linalg.norm(np.cross(k.joint_axes[3], k.joint_axes[5]))
        assert (alignment < 1e-12) == singular, (flexion, alignment)


def test_landmark_track_in_blocks_is_forward_kinematics_bit_for_bit(rng):
    q = rng.uniform(-1.0, 1.0, (2 * LANDMARK_BLOCK + 7, 10))
    np.testing.assert_array_equal(landmark_track(GENERAL, q), forward_kinematics(GENERAL, q).landmarks)
    assert landmark_track(GENERAL, q[:0]).shape == (0, len(LANDMARKS), 3)
    with pytest.raises(ValueError, match=r"expected postures of shape \(T, 10\)"):
        landmark_track(GENERAL, q[0])


def test_the_grasp_and_the_wrist_walked_back_from_the_stylus_are_the_chains():
    q = np.random.default_rng(5).uniform(np.deg2rad(-40.0), np.deg2rad(40.0), size=(50, 10))
    kin = forward_kinematics(GENERAL, q)
    grasp, R_hand = grasp_from_stylus(kin.stylus_position, kin.stylus_rotation, GENERAL.T_grasp_stylus)
    np.testing.assert_allclose(grasp, kin.landmarks[:, LANDMARKS.index("Grasp")], atol=1e-12)
    wrist = wrist_from_grasp(grasp, R_hand, GENERAL.lengths.hand)
    np.testing.assert_allclose(wrist, kin.landmarks[:, LANDMARKS.index("RWrist")], atol=1e-12)

"""The particle filter: exact on a linear-Gaussian problem, sound numerics, the paper's ordering.

Sensor resetting and its gate are in test_pf_reset.py, the compiled path against numpy in
test_pf_compiled_matches_numpy.py; the session they share is conftest's ``session``."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from graphpose.app.metrics import joint_deviation_deg, summarise
from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.motion import MotionModel
from graphpose.model.problem import problem_for_session
from solvers.numerics.normals import ColumnNormals, Float32Normals
from solvers.numerics.resampling import SCHEMES
from solvers.pf.filter import ParticleFilter, ParticleFilterConfig, run_particle_filter


def _kalman(m0, P0, F, Q, H, R, zs):
    m, P = m0, P0
    for z in zs:
        m, P = F @ m, F @ P @ F.T + Q
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        m, P = m + K @ (z - H @ m), (np.eye(len(m)) - K @ H) @ P
    return m, P


def test_matches_a_kalman_filter_on_a_linear_gaussian_problem(session):
    """The filter's machinery (motion model, weighting, resampling) against the exact answer:
    joint angles observed directly with Gaussian noise."""
    rng = np.random.default_rng(5)
    # Slow enough that no particle comes near a joint limit (the filter truncates there, the
    # Kalman filter does not).
    motion = MotionModel(acceleration_psd=(0.02,) * N_JOINTS)
    problem = problem_for_session(session, "fused", motion=motion)
    n = 40_000
    # Importance weighting without resampling here: its Monte-Carlo error is ~ 1 / sqrt(ESS)
    # (resampling then adds the duplicates' error, which small process noise cannot undo).
    pf = ParticleFilter(problem, ParticleFilterConfig(n_particles=n, ess_threshold=1e-3), rng, 0.0)
    centre = 0.5 * (LOWER + UPPER)
    m0 = np.concatenate([centre, np.zeros(N_JOINTS)])
    P0 = np.diag(np.concatenate([np.full(N_JOINTS, np.deg2rad(3.0) ** 2), np.full(N_JOINTS, 0.05**2)]))
    pf.x = rng.multivariate_normal(m0, P0, size=n)
    H = np.hstack([np.eye(N_JOINTS), np.zeros((N_JOINTS, N_JOINTS))])
    sigma = np.deg2rad(10.0)
    dt = 0.05
    truth = m0.copy()
    zs = []
    for k in range(1, 6):
        truth = motion.transition(dt) @ truth
        z = H @ truth + rng.normal(0.0, sigma, N_JOINTS)
        zs.append(z)
        pf.update_likelihood(k * dt, lambda x, z=z: -0.5 * np.sum(((x @ H.T) - z) ** 2, axis=1) / sigma**2)
    m, P = _kalman(m0, P0, motion.transition(dt), motion.covariance(dt), H, np.eye(N_JOINTS) * sigma**2, zs)
    w = np.exp(pf.log_w)
    mean = w @ pf.x
    cov = (pf.x - mean).T @ ((pf.x - mean) * w[:, None])
    sd = np.sqrt(np.diag(P))
    # Monte-Carlo error: the weakest update had this many effective particles.
    ess = pf.diagnostics()["ess_min"]
    assert ess > 2_000
    assert np.all(np.abs(mean - m) < 5.0 * sd / np.sqrt(ess))
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), sd, rtol=0.06)


@pytest.mark.parametrize("scheme", sorted(SCHEMES))
def test_resampling_keeps_each_particle_in_proportion_to_its_weight(scheme):
    rng = np.random.default_rng(1)
    w = rng.random(50) ** 3
    w /= w.sum()
    counts = np.zeros(50)
    for _ in range(2000):
        counts += np.bincount(SCHEMES[scheme](w, rng), minlength=50)
    np.testing.assert_allclose(counts / 2000, 50 * w, atol=0.15)


def test_a_collapse_is_recovered_and_reported_never_nan(session):
    problem = problem_for_session(session, "fused")
    pf = ParticleFilter(problem, ParticleFilterConfig(n_particles=100), np.random.default_rng(0), 0.0)
    state = pf.update_likelihood(0.1, lambda x: np.full(len(x), -np.inf))
    assert pf.diagnostics()["collapses"] == 1
    assert np.all(np.isfinite(state.q)) and np.all(np.isfinite(pf.x))
    assert np.all((pf.x[:, :N_JOINTS] >= LOWER) & (pf.x[:, :N_JOINTS] <= UPPER))


def test_observations_out_of_time_order_are_refused(session):
    problem = problem_for_session(session, "fused")
    pf = ParticleFilter(problem, ParticleFilterConfig(n_particles=10), np.random.default_rng(0), 1.0)
    with pytest.raises(ValueError, match="time order"):
        pf.predict(0.5)


def test_a_frame_without_keypoints_carries_no_information(session):
    problem = problem_for_session(session, "camera")
    pf = ParticleFilter(problem, ParticleFilterConfig(n_particles=50), np.random.default_rng(0), 0.0)
    before = pf.log_w.copy()
    pf.update_camera(0.0, np.full((5, 2), np.nan), np.zeros(5))
    np.testing.assert_array_equal(pf.log_w, before)


def test_a_seed_reproduces_the_estimate(session):
    problem = problem_for_session(session, "fused")
    config = ParticleFilterConfig.recommended(n_particles=100)
    a, b = (run_particle_filter(session, problem, config, 3) for _ in range(2))
    np.testing.assert_array_equal(a.q, b.q)
    assert a.q.shape == (len(session.keypoints), N_JOINTS)


def _median_deviation(session, mode, config):
    estimate = run_particle_filter(session, problem_for_session(session, mode), config, 1)
    deviation = joint_deviation_deg(estimate.t, estimate.q, session.reference.t, session.reference.q)
    return summarise(deviation[len(deviation) // 4:]).median, estimate


def test_fusion_beats_either_sensor_alone(session):
    config = ParticleFilterConfig.recommended(n_particles=300)
    fused, estimate = _median_deviation(session, "fused", config)
    robot, _ = _median_deviation(session, "robot", config)
    camera, _ = _median_deviation(session, "camera", config)
    assert fused < robot and fused < camera
    # The simulated study gives about 3 deg (bench/study_particle_filter.py); one short session
    # with 300 particles is noisier.
    assert fused < 8.0
    assert estimate.q_std is not None and np.all(np.isfinite(estimate.q_std))
    assert estimate.diagnostics["collapses"] == 0


def test_the_paper_filter_runs_and_stays_finite(session):
    _, estimate = _median_deviation(session, "fused", ParticleFilterConfig.paper())
    assert np.all(np.isfinite(estimate.q)) and estimate.diagnostics["resamplings"] > 0


def test_the_posture_validity_weights_the_particles(session):
    problem = problem_for_session(session, "fused")
    config = ParticleFilterConfig(n_particles=200, use_validity=True, ess_threshold=1e-6)  # no resampling
    pf = ParticleFilter(problem, config, np.random.default_rng(2), 0.0)
    pf.update_likelihood(0.01, lambda x: np.zeros(len(x)))   # only the validity speaks
    assert pf.validity is not None
    valid = pf.validity(pf.x[:, :N_JOINTS])
    inside = np.all((pf.x[:, :N_JOINTS] >= LOWER) & (pf.x[:, :N_JOINTS] <= UPPER), axis=1)
    expected = np.where(inside, valid, 0.0)
    np.testing.assert_allclose(np.exp(pf.log_w), expected / expected.sum(), rtol=1e-4, atol=1e-12)


def test_the_particles_are_stored_coordinate_major(session):
    pf = ParticleFilter(problem_for_session(session, "fused"), ParticleFilterConfig(n_particles=50),
                        np.random.default_rng(0), 0.0)
    assert pf.x.flags.f_contiguous
    pf.x = np.zeros((50, 2 * N_JOINTS))            # a C-ordered assignment is stored Fortran-ordered
    assert pf.x.flags.f_contiguous
    pf.update_robot(0.01, session.robot.measurement(0))
    assert pf.x.flags.f_contiguous


def test_float32_normals_are_standard_normal():
    z = Float32Normals(np.random.default_rng(0)).standard_normal((200_001, 3))
    assert z.shape == (200_001, 3) and z.dtype == np.float32 and z.flags.f_contiguous
    assert abs(float(z.mean())) < 0.01 and abs(float(z.std()) - 1.0) < 0.01
    assert abs(float(np.mean(z.astype(float) ** 4)) - 3.0) < 0.05           # Gaussian kurtosis
    assert abs(float(np.corrcoef(z[:-1, 0], z[1:, 0])[0, 1])) < 0.01
    c = ColumnNormals(np.random.default_rng(0)).standard_normal((7, 3))
    assert c.shape == (7, 3) and c.flags.f_contiguous


def test_float32_precision_runs_and_is_refused_when_misspelt(session):
    config = dataclasses.replace(ParticleFilterConfig.recommended(n_particles=200), precision="float32")
    estimate = run_particle_filter(session, problem_for_session(session, "fused"), config, 2)
    assert np.all(np.isfinite(estimate.q)) and estimate.diagnostics["collapses"] == 0
    with pytest.raises(ValueError, match="precision"):
        ParticleFilterConfig(precision="float16")   # pyright: ignore[reportArgumentType]  (deliberately invalid)


@pytest.mark.parametrize("compiled", [False, True], ids=["numpy", "compiled-if-present"])
def test_roughening_spares_the_joints_whose_keypoint_is_hidden(session, compiled):
    """roughening_unobserved = 0: with the elbow hidden, the shoulder's joints (whose nearest
    keypoint down the chain is the elbow) and their rates are resampled without jitter; the
    other coordinates are roughened as before."""
    problem = problem_for_session(session, "camera")
    config = ParticleFilterConfig(n_particles=400, roughening=0.2, ess_threshold=1e-9, roughening_unobserved=0.0,
                                  compiled=compiled)
    pf = ParticleFilter(problem, config, np.random.default_rng(0), 0.0)
    elbow = problem.require_keypoints().landmarks.index("RElbow")
    pixels, confidence = session.keypoints.pixels[3].copy(), session.keypoints.confidence[3].copy()
    pixels[elbow] = np.nan
    pf.update_camera(0.0, pixels, confidence)
    shoulder = [3, 4, 5]
    expected = np.ones(2 * N_JOINTS)
    expected[shoulder] = expected[[j + N_JOINTS for j in shoulder]] = 0.0
    np.testing.assert_array_equal(pf.roughening_scale, expected)
    before = pf.x.copy()
    pf._resample(np.full(400, 1 / 400))
    spared = shoulder + [j + N_JOINTS for j in shoulder]
    others = [j for j in range(N_JOINTS) if j not in spared]     # (the rates start at 0: no spread)
    assert all(np.isin(pf.x[:, j], before[:, j]).all() for j in spared)
    assert not any(np.isin(pf.x[:, j], before[:, j]).any() for j in others)
    # a frame that shows the elbow again restores full roughening
    pf.update_camera(0.0, session.keypoints.pixels[3], session.keypoints.confidence[3])
    np.testing.assert_array_equal(pf.roughening_scale, np.ones(2 * N_JOINTS))


def test_gordon_roughening_is_the_configs_default_and_the_fraction_is_checked(session):
    problem = problem_for_session(session, "camera")
    pf = ParticleFilter(problem, ParticleFilterConfig(n_particles=50, roughening=0.2), np.random.default_rng(0), 0.0)
    pixels = session.keypoints.pixels[3].copy()
    pixels[:4] = np.nan
    pf.update_camera(0.0, pixels, session.keypoints.confidence[3])
    np.testing.assert_array_equal(pf.roughening_scale, np.ones(2 * N_JOINTS))
    assert not pf.preserved.any()
    assert ParticleFilterConfig.recommended().unobserved_kernel == "preserve"      # chosen on the study
    with pytest.raises(ValueError, match="roughening_unobserved"):
        ParticleFilterConfig(roughening_unobserved=1.5)


def test_the_preserving_kernel_keeps_the_hidden_joints_mean_and_spread(session):
    """unobserved_kernel = "preserve": after resampling, the coordinates whose keypoint is
    hidden have the weighted mean and sd they had before (Liu & West); Gordon's roughening
    widens them."""
    problem = problem_for_session(session, "camera")
    elbow = problem.require_keypoints().landmarks.index("RElbow")
    pixels = session.keypoints.pixels[3].copy()
    pixels[elbow] = np.nan
    n, rng = 40_000, np.random.default_rng(7)
    x = np.concatenate([rng.normal(0.5 * (LOWER + UPPER), np.deg2rad(4.0), (n, N_JOINTS)),
                        rng.normal(0.0, 0.1, (n, N_JOINTS))], axis=1)
    w = rng.random(n) ** 2
    w /= w.sum()
    mean = w @ x
    sd = np.sqrt(w @ (x - mean) ** 2)
    spreads = {}
    for kernel in ("preserve", "scaled"):
        config = ParticleFilterConfig(n_particles=n, roughening=0.3, ess_threshold=1e-9, unobserved_kernel=kernel)
        pf = ParticleFilter(problem, config, np.random.default_rng(1), 0.0)
        pf.update_camera(0.0, pixels, session.keypoints.confidence[3])
        pf.x = x
        pf._resample(w)
        shoulder = [3, 4, 5, 13, 14, 15]
        if kernel == "preserve":
            np.testing.assert_array_equal(pf.preserved, np.isin(np.arange(2 * N_JOINTS), shoulder))
            np.testing.assert_allclose(pf.x[:, shoulder].mean(axis=0), mean[shoulder], atol=0.03 * sd[shoulder].max())
        spreads[kernel] = pf.x[:, shoulder].std(axis=0) / sd[shoulder]
    np.testing.assert_allclose(spreads["preserve"], 1.0, atol=0.03)
    assert np.all(spreads["scaled"] > 1.2)


def test_the_filters_limit_check_is_the_closed_ranges():
    """The coordinate-by-coordinate limit check the filter uses (graphpose.model.joints.within_limits)
    gives the booleans of the closed ranges compared along the last axis (NaN, infinities and the
    limits themselves included, both memory orders, any batch shape)."""
    from graphpose.model.joints import within_limits

    rng = np.random.default_rng(8)
    q = rng.uniform(LOWER - 0.2, UPPER + 0.2, (200, N_JOINTS))
    q[0, 0], q[1, 1], q[2, 2], q[3, 3], q[4, 4] = np.nan, np.inf, -np.inf, LOWER[3], UPPER[4]
    for a in (q, np.asfortranarray(q), q.reshape(20, 10, N_JOINTS), q[7]):
        np.testing.assert_array_equal(within_limits(a), np.all((a >= LOWER) & (a <= UPPER), axis=-1))


@pytest.mark.parametrize("field, value, message", [("n_particles", 1, "n_particles must be at least 2"),
                                                   ("manifold_iterations", 0, "manifold_iterations must be at least 1"),
                                                   ("precision", "float16", "precision must be")])
def test_a_configuration_that_cannot_run_is_refused(field, value, message):
    with pytest.raises(ValueError, match=message):
        ParticleFilterConfig(**{field: value})

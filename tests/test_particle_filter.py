"""The particle filter: exact on a linear-Gaussian problem, sound numerics, the paper's ordering."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from graphpose.app.metrics import joint_deviation_deg, summarise
from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.kinematics import forward_kinematics
from graphpose.model.motion import MotionModel
from graphpose.model.observations import keypoint_inputs, keypoint_residual, stylus_residual
from graphpose.model.parameters import measurement_vector
from graphpose.model.problem import problem_for_session
from graphpose.sim.simulate import SimulationSettings, simulate_session
from solvers.numerics.batched import trig_columns
from solvers.numerics.normals import ColumnNormals, Float32Normals
from solvers.numerics.resampling import SCHEMES
from solvers.pf.compiled import compiled_model
from solvers.pf.filter import ParticleFilter, ParticleFilterConfig, run_particle_filter


@pytest.fixture(scope="module")
def session():
    return simulate_session(2, "c", 21, SimulationSettings(duration=6.0)).session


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


@pytest.mark.parametrize("mode", ["fused", "robot", "camera"])
@pytest.mark.parametrize("make", [lambda: ParticleFilterConfig(n_particles=200),
                                  lambda: ParticleFilterConfig.recommended(n_particles=200)],
                         ids=["bootstrap", "manifold"])
@pytest.mark.needs_compiler
def test_the_compiled_path_gives_the_numpy_filter(session, mode, make):
    """Same seed, same model: the compiled C and numpy give the same estimates to round-off."""
    problem = problem_for_session(session, mode)
    config = make()
    assert compiled_model(problem.require_keypoints().landmark_indices) is not None
    assert ParticleFilter(problem, config, np.random.default_rng(0), 0.0).fast is not None
    a = run_particle_filter(session, problem, dataclasses.replace(config, compiled=False), 4)
    b = run_particle_filter(session, problem, dataclasses.replace(config, compiled=True), 4)
    # Round-off differences can, rarely, flip one resampling draw, after which the two runs are
    # different samples of the same filter (here that happened after 173 of 178 frames): the
    # first quarter must agree to round-off.
    first = len(a.t) // 4
    np.testing.assert_allclose(b.q[:first], a.q[:first], rtol=0, atol=1e-9)
    assert a.q_std is not None and b.q_std is not None
    np.testing.assert_allclose(b.q_std[:first], a.q_std[:first], rtol=0, atol=1e-9)


def test_without_the_compiled_functions_the_filter_runs_numpy(session, monkeypatch):
    """Where CasADi or a C compiler is missing (compiled_model gives None) the filter falls back
    to numpy: the estimates of ``compiled=False``, bit for bit."""
    import solvers.pf.filter as pf_module

    problem = problem_for_session(session, "fused")
    config = ParticleFilterConfig.recommended(n_particles=100)
    plain = run_particle_filter(session, problem, dataclasses.replace(config, compiled=False), 4)
    monkeypatch.setattr(pf_module, "compiled_model", lambda landmark_indices: None)
    assert ParticleFilter(problem, ParticleFilterConfig(), np.random.default_rng(0), 0.0).fast is None
    fallback = run_particle_filter(session, problem, dataclasses.replace(config, compiled=True), 4)
    assert fallback.q_std is not None and plain.q_std is not None
    assert np.array_equal(fallback.q, plain.q) and np.array_equal(fallback.q_std, plain.q_std)


@pytest.mark.needs_compiler
def test_the_compiled_functions_match_the_shared_residuals(session):
    model = compiled_model(problem_for_session(session, "fused").require_keypoints().landmark_indices)
    assert model is not None
    problem = problem_for_session(session, "fused")
    pf = ParticleFilter(problem, ParticleFilterConfig.recommended(n_particles=300), np.random.default_rng(3), 0.0)
    pf.x[:, N_JOINTS:] = np.random.default_rng(4).normal(0.0, 0.5, (300, N_JOINTS))
    trig = trig_columns(pf.x[:, :N_JOINTS])
    measurement = session.robot.measurement(10)
    kin = forward_kinematics(problem.body, pf.x[:, :N_JOINTS])
    r = stylus_residual(problem.require_stylus(), kin, pf.x[:, N_JOINTS:], measurement).value
    ss = model.stylus_sum_of_squares(trig, pf.x, pf._body, pf._robot, measurement_vector(measurement))
    np.testing.assert_allclose(ss, np.sum(r * r, axis=1), rtol=1e-12)
    pixels, confidence = session.keypoints.pixels[5], session.keypoints.confidence[5]
    k = keypoint_residual(problem.require_keypoints(), kin, pixels, confidence).value
    observed, weight = keypoint_inputs(problem.require_keypoints(), pixels, confidence)
    kss = model.keypoint_sum_of_squares(trig, pf._body, pf._camera, np.ascontiguousarray(observed.ravel()),
                                        weight)
    np.testing.assert_allclose(kss, np.sum(k * k, axis=(1, 2)), rtol=1e-12)
    # the manifold step, in both memory orders
    x_numpy = ParticleFilter(problem, dataclasses.replace(pf.config, compiled=False), np.random.default_rng(0), 0.0)
    x_numpy.x, x_numpy.projected = pf.x.copy(), True
    left = x_numpy._project(measurement)
    for x in (pf.x, np.ascontiguousarray(pf.x)):
        x_new, squares = model.project(trig, x, pf._body, pf._robot, measurement_vector(measurement))
        np.testing.assert_allclose(x_new, x_numpy.x, rtol=0, atol=1e-10)
        np.testing.assert_allclose(squares, left, rtol=1e-6, atol=1e-12)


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


# Sensor resetting (solvers/pf_reset.py).


def _log_normal(x, mean, cov):
    d = x - mean
    _, logdet = np.linalg.slogdet(cov)
    return -0.5 * (logdet + len(mean) * np.log(2 * np.pi) + np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d))


def test_the_mixture_weights_give_the_exact_posterior_of_a_model_with_resets(session):
    """inject(): a linear-Gaussian model whose state is, with probability eps, redrawn from
    r = N(mu_r, P_r); a fraction beta of the particles drawn from another Gaussian g. The
    weighted particles must give the exact posterior: a two-component Gaussian mixture (two
    Kalman updates, mixed by their evidence), in the reset's posterior probability and the mean."""
    rng = np.random.default_rng(11)
    motion = MotionModel(acceleration_psd=(0.02,) * N_JOINTS)
    problem = problem_for_session(session, "fused", motion=motion)
    n, eps, beta, dt = 40_000, 0.05, 0.3, 0.05
    pf = ParticleFilter(problem, ParticleFilterConfig(n_particles=n, ess_threshold=1e-3, reset_probability=eps),
                        rng, 0.0)
    centre = 0.5 * (LOWER + UPPER)
    m0 = np.concatenate([centre, np.zeros(N_JOINTS)])
    P0 = np.diag(np.concatenate([np.full(N_JOINTS, np.deg2rad(3.0) ** 2), np.full(N_JOINTS, 0.05**2)]))
    mu_r = m0 + np.concatenate([np.full(N_JOINTS, np.deg2rad(6.0)), np.zeros(N_JOINTS)])
    P_r = np.diag(np.concatenate([np.full(N_JOINTS, np.deg2rad(4.0) ** 2), np.full(N_JOINTS, 0.05**2)]))
    widen = np.concatenate([np.full(N_JOINTS, 1.15), np.ones(N_JOINTS)])
    mu_g, P_g = mu_r + np.deg2rad(0.5), P_r * np.outer(widen, widen)    # the proposal: off-centre, wider
    pf.x = rng.multivariate_normal(m0, P0, size=n)
    pf.predict(dt)
    rows = np.sort(rng.choice(n, int(beta * n), replace=False))
    drawn = rng.multivariate_normal(mu_g, P_g, size=len(rows))
    pf.inject(rows, drawn, _log_normal(drawn, mu_r, P_r) - _log_normal(drawn, mu_g, P_g))
    H = np.hstack([np.eye(N_JOINTS), np.zeros((N_JOINTS, N_JOINTS))])
    sigma = np.deg2rad(10.0)
    R = np.eye(N_JOINTS) * sigma**2
    z = H @ (0.5 * (m0 + mu_r)) + rng.normal(0.0, sigma, N_JOINTS)
    pf.update_likelihood(dt, lambda x: -0.5 * np.sum(((x @ H.T) - z) ** 2, axis=1) / sigma**2)

    F, Q = motion.transition(dt), motion.covariance(dt)
    components = []
    for prior, mean, cov in ((1 - eps, F @ m0, F @ P0 @ F.T + Q), (eps, mu_r, P_r)):
        S = H @ cov @ H.T + R
        K = cov @ H.T @ np.linalg.inv(S)
        evidence = np.exp(_log_normal((z - H @ mean)[None], np.zeros(N_JOINTS), S)[0])
        components.append((prior * evidence, mean + K @ (z - H @ mean)))
    p_reset = components[1][0] / (components[0][0] + components[1][0])
    exact_mean = (1 - p_reset) * components[0][1] + p_reset * components[1][1]
    assert 0.1 < p_reset < 0.9              # both components matter: the test can tell
    w = np.exp(pf.log_w)
    ess = 1.0 / np.sum(w * w)
    assert ess > 1_000
    assert abs(np.sum(w[rows]) - p_reset) < 4.0 * np.sqrt(p_reset * (1 - p_reset) / ess)
    sd = np.sqrt(np.diag(H @ np.diag(np.diag(P_r)) @ H.T))
    np.testing.assert_array_less(np.abs(H @ (w @ pf.x) - H @ exact_mean), 5.0 * sd / np.sqrt(ess))


def _filter_with_a_wrong_cloud(session, config, frame, seed=1, steps=7):
    """Filter the session, replacing the cloud at camera frame ``frame`` by one concentrated on
    another posture that holds the stylus (a walk along the stylus manifold: shoulder rotation
    in ``steps`` steps of 10 deg, each put back on the measured pose); returns the deviation per
    camera frame (deg, mean over joints) and the filter."""
    problem = problem_for_session(session, "fused")
    times, kinds, index = session.observations()
    pf = ParticleFilter(problem, config, np.random.default_rng(seed), float(times[0]))
    q = np.zeros((len(session.keypoints), N_JOINTS))
    measurement = None
    for t, kind, i in zip(times, kinds, index):
        if kind == 0:
            measurement = session.robot.measurement(i)
            pf.update_robot(float(t), measurement)
            continue
        if i == frame:
            # walk along the stylus manifold: shoulder rotation in steps, each put back on the pose
            x = np.asfortranarray(np.concatenate([pf.state.q, pf.state.qdot])[None])
            assert measurement is not None, "the session starts with a robot sample"
            for _ in range(steps):
                x[:, 5] = np.clip(x[:, 5] + np.deg2rad(10.0), LOWER[5], UPPER[5])
                x, _ = pf._manifold_steps(x, measurement, 4)
            x = np.tile(x, (len(pf.x), 1))
            x[:, :N_JOINTS] += np.random.default_rng(0).normal(0.0, np.deg2rad(0.2), (len(x), N_JOINTS))
            pf.x, _ = pf._manifold_steps(np.asfortranarray(x), measurement, 4)
            pf.log_w = np.full(len(x), -np.log(len(x)))
        q[i] = pf.update_camera(float(t), session.keypoints.pixels[i], session.keypoints.confidence[i]).q
    deviation = joint_deviation_deg(session.keypoints.t, q, session.reference.t, session.reference.q)
    return deviation.mean(axis=1), pf


@pytest.mark.parametrize("gate", [0.0, 10.0], ids=["ungated", "gated"])
def test_the_reset_recovers_a_cloud_on_a_wrong_branch(session, gate):
    """After the cloud is moved onto a wrong arm posture that still holds the stylus, the reset
    (with or without its gate: the wrong cloud's keypoints open it) brings the estimate back
    within 10 camera frames; without it the filter stays lost for far longer. (Without the reset
    the cloud sometimes finds its way back after tens of frames, depending on the random stream
    and on the compiled filter's SIMD path: on an AVX2 machine, seed 1 after 36 frames, which
    failed this test's earlier single-seed form; hence three filter seeds and the frames spent
    lost.)"""
    frame, k = 60, 10
    base = dataclasses.replace(ParticleFilterConfig.recommended(n_particles=300), reset_fraction=0.0,
                               reset_gate_nats=gate)
    lost_frames = reset_frames = 0
    for seed in (1, 2, 3):
        lost, _ = _filter_with_a_wrong_cloud(session, base, frame, seed)
        reset, pf = _filter_with_a_wrong_cloud(session, dataclasses.replace(base, reset_fraction=0.1), frame, seed)
        before = np.median(reset[frame // 2:frame])
        assert lost[frame] > 10.0                                  # the wrong cloud is wrong
        assert np.sum(reset[frame:] > 10.0) <= k                   # back within k frames ...
        assert np.median(reset[frame + k:]) < max(1.5 * before, before + 2.0)    # ... and as good as before
        lost_frames += int(np.sum(lost[frame:] > 10.0))
        reset_frames += int(np.sum(reset[frame:] > 10.0))
        d = pf.diagnostics()
        assert d["resets"] > 0 and d["reset_takeovers"] >= 1 and d["collapses"] == 0
        assert (d["reset_gated"] > d["resets"]) if gate else d["reset_gated"] == 0     # the gate drew where needed
    assert lost_frames > 5 * reset_frames


def test_reset_off_leaves_the_filter_unchanged_and_on_is_reproducible(session):
    problem = problem_for_session(session, "fused")
    config = dataclasses.replace(ParticleFilterConfig.recommended(n_particles=100), reset_fraction=0.0)
    assert ParticleFilterConfig.paper().reset_fraction == 0.0                     # the paper's filter: none
    assert ParticleFilterConfig.recommended().reset_fraction == 0.1               # chosen on the study
    assert ParticleFilterConfig.recommended().reset_gate_nats == 0.0   # the gate: not as good occluded (study)
    assert ParticleFilter(problem, config, np.random.default_rng(0), 0.0).reset is None
    with_reset = dataclasses.replace(config, reset_fraction=0.1)
    a, b = (run_particle_filter(session, problem, with_reset, 3) for _ in range(2))
    np.testing.assert_array_equal(a.q, b.q)
    assert a.q_std is not None and np.all(np.isfinite(a.q_std))
    assert np.all(np.isfinite(a.q)) and a.diagnostics["resets"] > 0
    # the numpy path (no compiler) resets too, and as accurately
    c = run_particle_filter(session, problem, dataclasses.replace(with_reset, compiled=False), 3)
    assert c.diagnostics["resets"] == a.diagnostics["resets"] and np.all(np.isfinite(c.q))
    deviation = [summarise(joint_deviation_deg(e.t, e.q, session.reference.t, session.reference.q)[len(e.t) // 4:])
                 .median for e in (a, c)]
    assert deviation[1] < 1.5 * deviation[0] + 1.0
    # robot alone: nothing to reset from; camera alone: the keypoints alone, drawing the joints they observe
    camera_only = ParticleFilter(problem_for_session(session, "camera"), with_reset, np.random.default_rng(0), 0.0)
    assert camera_only.reset is not None and camera_only.reset.free.tolist() == list(range(7))
    for bad in (dict(reset_fraction=1.0), dict(reset_fraction=0.1, proposal="bootstrap"),
                dict(reset_fraction=0.1, reset_probability=0.0), dict(reset_fraction=0.1, reset_hypotheses=1),
                dict(reset_gate_nats=-1.0), dict(reset_gate_nats=float("nan"))):
        with pytest.raises(ValueError, match="reset"):
            dataclasses.replace(config, **bad)


@pytest.mark.needs_compiler
def test_the_compiled_ik_step_matches_numpy(session):
    from graphpose.model.inverse_kinematics import ik_step
    from solvers.pf.reset import IK_DAMPING, IK_STYLUS_WEIGHT

    problem = problem_for_session(session, "fused")
    model = compiled_model(problem.require_keypoints().landmark_indices)
    pf = ParticleFilter(problem, ParticleFilterConfig.recommended(n_particles=20), np.random.default_rng(0), 0.0)
    assert model is not None and pf.fast is not None
    q = np.random.default_rng(5).uniform(LOWER, UPPER, (16, N_JOINTS))
    measurement = session.robot.measurement(10)
    pixels, confidence = session.keypoints.pixels[5].copy(), session.keypoints.confidence[5].copy()
    confidence[2] = 0.0                                   # one keypoint not detected
    scales = np.array([IK_STYLUS_WEIGHT, 30.0, IK_DAMPING])
    expected = ik_step(problem, q, measurement, pixels, confidence, scales)
    observed, weight = keypoint_inputs(problem.require_keypoints(), pixels, confidence)
    trig = np.concatenate([np.cos(q), np.sin(q)], axis=1)
    got = model.ik_step(q, trig, pf._body, pf._robot, measurement_vector(measurement), pf._camera,
                        np.ascontiguousarray(observed.ravel()), weight, scales)
    for a, b in zip(got, expected):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)     # a damped solve from random starts: round-off
    # the step lowers the cost it measures (damped Gauss-Newton from these starts)
    after = ik_step(problem, expected[0], measurement, pixels, confidence, scales)[1]
    assert np.median(after / expected[1]) < 0.9


def test_a_reset_without_a_finite_inverse_kinematics_is_skipped():
    """A frame whose inverse kinematics gives no finite cost or Jacobian draws nothing, and the
    hypotheses are restarted inside the limits."""
    from solvers.pf.reset import SensorReset

    reset = SensorReset(np.random.default_rng(0), 4, 1, 1.5, 30.0)

    def broken(q, scales):
        nan = np.full(len(q), np.nan)
        return q * np.nan, nan, np.full((len(q), 6, N_JOINTS), np.nan), np.full((len(q), 10, N_JOINTS), np.nan)

    assert reset.refine(0.5 * (LOWER + UPPER), broken) is None
    assert np.all(np.isfinite(reset.q)) and np.all((reset.q >= LOWER) & (reset.q <= UPPER))


def test_the_smoothers_warm_start_is_the_recommended_filter_without_resetting():
    warm, default = ParticleFilterConfig.warm_start(300), ParticleFilterConfig.recommended(300)
    assert warm.reset_fraction == 0.0 and default.reset_fraction > 0.0
    assert dataclasses.replace(warm, reset_fraction=default.reset_fraction) == default


# The reset's gate (ParticleFilterConfig.reset_gate_nats, solvers/pf_reset.py evidence_gap).

GATE = 10.0
"""The gate's margin the tests use, nats (the study's choice at seed 11, see
ParticleFilterConfig.reset_gate_nats; not the default, which is 0)."""


class _UngatedBeforeTheGate(ParticleFilter):
    """The camera update as it was before the gate existed: the reset (inverse kinematics and
    draw) at every frame with detections, then the keypoint likelihood of the whole cloud."""

    def update_camera(self, t, pixels, confidence):
        self.predict(t)
        observed, weight = keypoint_inputs(self.problem.require_keypoints(), pixels, confidence)
        if np.any(weight) and self.reset is not None and self._measurement is not None:
            refined = self._refine(pixels, confidence, observed, weight)
            if refined is not None:
                self._draw(refined)
        if not np.any(weight):
            return self._record()
        self._note_detections(weight)
        squares = self._keypoint_squares(self.x, pixels, confidence)
        return self._reweight(-0.5 * squares / self.config.likelihood_inflation**2)


def _camera_estimates(session, filter_type, config, seed=3):
    problem = problem_for_session(session, "fused")
    times, kinds, index = session.observations()
    pf = filter_type(problem, config, np.random.default_rng(seed), float(times[0]))
    q = np.zeros((len(session.keypoints), N_JOINTS))
    for t, kind, i in zip(times, kinds, index):
        if kind == 0:
            pf.update_robot(float(t), session.robot.measurement(i))
        else:
            q[i] = pf.update_camera(float(t), session.keypoints.pixels[i], session.keypoints.confidence[i]).q
    return q, pf


@pytest.mark.parametrize("compiled", [False, True], ids=["numpy", "compiled-if-present"])
def test_gate_zero_is_the_ungated_reset_and_an_open_gate_draws_the_same(session, compiled, monkeypatch):
    """reset_gate_nats = 0 (the field's default) is the reset before the gate, bit for bit; a
    gate that opens at every frame gives the same filter too (the gated path draws the same
    particles with the same weights: only the order of the likelihood and the draw differs)."""
    import solvers.pf.filter as pf_module

    assert ParticleFilterConfig().reset_gate_nats == 0.0
    config = dataclasses.replace(ParticleFilterConfig.recommended(n_particles=150), reset_gate_nats=0.0,
                                 compiled=compiled)
    before, pf_before = _camera_estimates(session, _UngatedBeforeTheGate, config)
    gate_zero, pf_zero = _camera_estimates(session, ParticleFilter, config)
    np.testing.assert_array_equal(gate_zero, before)
    np.testing.assert_array_equal(pf_zero.log_w, pf_before.log_w)
    assert pf_zero.diagnostics()["reset_gated"] == 0 and pf_zero.diagnostics()["resets"] > 100
    monkeypatch.setattr(pf_module, "evidence_gap", lambda *args: np.inf)
    always_open, pf_open = _camera_estimates(session, ParticleFilter, dataclasses.replace(config, reset_gate_nats=5.0))
    np.testing.assert_allclose(always_open, before, rtol=0, atol=1e-12)
    assert pf_open.diagnostics()["resets"] == pf_zero.diagnostics()["resets"]
    assert pf_open.diagnostics()["reset_gated"] == 0


@pytest.mark.parametrize(("margin", "most"), [(GATE, 0.15), (30.0, 0.03)])
def test_the_gate_stays_shut_for_a_cloud_at_the_truth(session, margin, most):
    """A cloud put at the true posture (0.5 deg spread, on the stylus pose) before every camera
    frame: the keypoints do not contradict it, so few frames draw (the ungated reset draws at
    every one). Not none at 10 nats: the inverse kinematics fits the keypoints' noise too (its
    4 free coordinates), and the frame's gap at the truth exceeded 10 nats at about 1 frame in
    10 here; at 30 nats (almost) none. (A cloud on a wrong branch opens the gate: the
    recovery test above.)"""
    problem = problem_for_session(session, "fused")
    config = dataclasses.replace(ParticleFilterConfig.recommended(n_particles=200), reset_gate_nats=margin)
    times, kinds, index = session.observations()
    pf = ParticleFilter(problem, config, np.random.default_rng(1), float(times[0]))
    measurement, frames = None, 0
    for t, kind, i in zip(times, kinds, index):
        if kind == 0:
            measurement = session.robot.measurement(i)
            pf.update_robot(float(t), measurement)
            continue
        if i >= 5:                        # a few frames for the hypotheses to converge
            q = np.array([np.interp(t, session.reference.t, session.reference.q[:, j]) for j in range(N_JOINTS)])
            x = np.tile(np.concatenate([q, np.zeros(N_JOINTS)]), (len(pf.x), 1))
            x[:, :N_JOINTS] += np.random.default_rng(i).normal(0.0, np.deg2rad(0.5), (len(x), N_JOINTS))
            assert measurement is not None, "the session starts with a robot sample"
            pf.x, _ = pf._manifold_steps(np.asfortranarray(x), measurement, 4)
            pf.log_w = np.full(len(x), -np.log(len(x)))
            frames += 1
            if i == 5:
                before = dict(pf.stats)
        pf.update_camera(float(t), session.keypoints.pixels[i], session.keypoints.confidence[i])
    drawn = pf.stats["resets"] - before["resets"]
    gated = pf.stats["reset_gated"] - before["reset_gated"]
    assert drawn + gated == frames > 100
    assert drawn <= most * frames


def test_a_shut_gate_drops_no_more_than_its_bound_of_the_reset_posterior():
    """The gate's soundness (solvers/pf_reset.py evidence_gap) on a linear-Gaussian model with
    resets, where everything is exact: the state (d = 4, the null space's size) is, with
    probability eps, redrawn from a broad prior r; the cloud is a weighted sample of the
    predicted Gaussian. At any observation the exact posterior probability of the reset
    component is at most eps e^gap / (1 - eps + eps e^gap) (the bound the gate's docstring
    states), from the gap computed on the particles; near the cloud that bound is small and the
    gate shuts, far from it the gap is large and the gate opens. (When the gate opens, the
    particles' weights are inject()'s: the exact-posterior test above and the always-open test
    cover them; when it shuts, the frame's filter is the exact one for the model without the
    reset component at that frame, and this bounds what it leaves out.)"""
    from solvers.pf.reset import evidence_gap

    rng = np.random.default_rng(3)
    d, n, eps, sigma = 4, 20_000, 1e-3, 0.05
    mean, cov = np.zeros(d), np.diag(np.full(d, 0.03**2))
    prior_sd = 0.8                                              # r: broad, as the joint limits
    x = rng.multivariate_normal(mean, cov, size=n)
    log_w = np.log(rng.random(n) + 0.5)
    log_w -= np.log(np.sum(np.exp(log_w)))
    shut = opened = 0
    for distance in (0.0, 0.02, 0.05, 0.1, 0.2, 0.4, 0.8):
        z = mean + distance / np.sqrt(d) + rng.normal(0.0, sigma, d)
        log_likelihood = -0.5 * np.sum((x - z) ** 2, axis=1) / sigma**2
        gap = evidence_gap(log_w, log_likelihood, 0.0)          # the likelihood's maximum, at x = z
        # exact evidences (log, up to the same constant as the likelihood's)
        def log_evidence(m, c, z=z):
            S = c + np.eye(d) * sigma**2
            return (-0.5 * (z - m) @ np.linalg.solve(S, z - m) - 0.5 * np.linalg.slogdet(S)[1]
                    + d * np.log(sigma))
        log_cloud = np.log(np.exp(log_w) @ np.exp(log_likelihood))     # the particles' predictive
        log_reset = log_evidence(np.zeros(d), np.eye(d) * prior_sd**2)
        p_reset = 1.0 / (1.0 + (1 - eps) / eps * np.exp(log_cloud - log_reset))
        bound = eps * np.exp(gap) / (1 - eps + eps * np.exp(gap))
        assert p_reset <= bound
        assert abs(log_cloud - log_evidence(mean, cov)) < 0.5 + 0.1 * abs(log_cloud)   # the particles are sound
        if gap <= GATE:
            shut += 1
            assert p_reset < 1e-3
        else:
            opened += 1
    assert shut >= 2 and opened >= 2


def _compiled_and_numpy(problem, config):
    """The same filter twice from the same seed, compiled and numpy; in float32 both draw with
    numpy's Box-Muller (the compiled one has its own test)."""
    fast = ParticleFilter(problem, config, np.random.default_rng(3), 0.0)
    assert fast.fast is not None, "the compiled path did not build"
    slow = ParticleFilter(problem, dataclasses.replace(config, compiled=False), np.random.default_rng(3), 0.0)
    if config.precision == "float32":
        assert isinstance(fast.normals, Float32Normals)
        fast.normals.model = None
    return fast, slow


@pytest.mark.needs_compiler
@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("make", [ParticleFilterConfig, ParticleFilterConfig.recommended],
                         ids=["bootstrap", "manifold"])
def test_the_compiled_prediction_is_bit_identical_to_numpys(session, precision, make):
    """The compiled prediction (motion model and, for the manifold proposal, the clip to the
    limits, in one C loop without fused multiply-adds) gives numpy's states bit for bit, NaN,
    infinities and signed zeros included, from the same random stream (left in the same state),
    in one chunk and several (PREDICT_CHUNK)."""
    from solvers.pf.filter import PREDICT_CHUNK

    problem = problem_for_session(session, "fused")
    for n in (13, PREDICT_CHUNK + 5):
        fast, slow = _compiled_and_numpy(problem, dataclasses.replace(make(n_particles=n), precision=precision))
        x0 = np.random.default_rng(5).normal(0.0, 2.0, (n, 2 * N_JOINTS))
        x0[0, 0], x0[1, 3], x0[2, 11], x0[3, 4], x0[4, 1] = np.nan, -0.0, np.inf, -np.inf, LOWER[1]
        fast.x, slow.x = x0, x0
        for t in (0.004, 0.011, 0.0305):
            fast.predict(t)
            slow.predict(t)
            assert fast.x.flags.f_contiguous
            assert np.array_equal(fast.x, slow.x, equal_nan=True)
            assert np.array_equal(np.signbit(fast.x), np.signbit(slow.x))
        assert fast.rng.random() == slow.rng.random()


@pytest.mark.needs_compiler
@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("kernel", ["preserve", "scaled"])
def test_the_compiled_resampling_with_roughening_is_bit_identical_to_numpys(session, precision, kernel):
    """Resampling with Gordon's roughening, the scaled fraction or the spread-preserving kernel
    and the clip, in one compiled pass: numpy's states bit for bit from the same draws (NaN and
    infinities included; the random stream left in the same state)."""
    problem = problem_for_session(session, "fused")
    n = 301
    config = dataclasses.replace(ParticleFilterConfig.recommended(n_particles=n), precision=precision,
                                 unobserved_kernel=kernel, roughening_unobserved=0.3)
    fast, slow = _compiled_and_numpy(problem, config)
    x0 = np.random.default_rng(5).normal(0.0, 2.0, (n, 2 * N_JOINTS))
    x0[:, 7] = -0.0
    x0[0, 15], x0[1, 16] = np.nan, np.inf
    w = np.random.default_rng(6).random(n)
    w /= w.sum()
    for weight in (np.array([1.0, 0.0, 1.0, 0.0, 1.0]), np.ones(5)):
        for pf in (fast, slow):
            pf.x = x0
            pf._note_detections(weight)
            with np.errstate(invalid="ignore"):          # the infinite coordinate's moments and range
                pf._resample(w)
        assert fast.x.flags.f_contiguous
        assert np.array_equal(fast.x, slow.x, equal_nan=True)
        assert np.array_equal(np.signbit(fast.x), np.signbit(slow.x))
        assert fast.rng.random() == slow.rng.random()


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


@pytest.mark.needs_compiler
def test_the_compiled_systematic_resampling_is_the_shared_one(session):
    """The compiled systematic resampling (one merge): solvers.numerics.resampling.systematic's
    ancestors from the same draw."""
    rng = np.random.default_rng(8)
    rng.uniform(size=(200, N_JOINTS))      # the weights drawn after the limit check's postures, as ever
    model = compiled_model(problem_for_session(session, "fused").require_keypoints().landmark_indices)
    assert model is not None
    for n in (1, 2, 7, 500, 5001):
        for trial in range(10):
            w = rng.random(n) ** rng.integers(1, 30)
            w[rng.random(n) < 0.3 * (trial % 2)] = 0.0
            w[0] += 1e-300 if not w.sum() else 0.0
            w /= w.sum()
            expected = SCHEMES["systematic"](w, np.random.default_rng(trial))
            np.testing.assert_array_equal(model.systematic(w, np.random.default_rng(trial).random()), expected)


@pytest.mark.needs_compiler
def test_the_compiled_float32_normals_are_numpys_to_a_few_ulp(session):
    """Float32Normals.fill with the compiled transform (precision="float32" on the compiled path):
    the same uniforms, numpy's float32 Box-Muller to a few float32 ulp (glibc's vector log / cos /
    sin against numpy's), the random stream left in the same state, odd sizes included."""
    model = compiled_model(problem_for_session(session, "fused").require_keypoints().landmark_indices)
    assert model is not None
    for shape in ((1, 1), (3, 5), (10, 4097)):
        a, b = np.empty(shape), np.empty(shape)
        slow, fast = Float32Normals(np.random.default_rng(1)), Float32Normals(np.random.default_rng(1), model)
        slow.fill(a)
        fast.fill(b)
        assert a.dtype == b.dtype == np.float64 and np.all(np.isfinite(b))
        ulp = np.abs(a.astype(np.float32).view(np.int32).astype(np.int64)
                     - b.astype(np.float32).view(np.int32).astype(np.int64))
        assert ulp.max() <= 8, ulp.max()
        np.testing.assert_array_equal(b, b.astype(np.float32))        # float32 values
        assert slow.rng.random() == fast.rng.random()


@pytest.mark.parametrize("field, value, message", [("n_particles", 1, "n_particles must be at least 2"),
                                                   ("manifold_iterations", 0, "manifold_iterations must be at least 1"),
                                                   ("precision", "float16", "precision must be")])
def test_a_configuration_that_cannot_run_is_refused(field, value, message):
    with pytest.raises(ValueError, match=message):
        ParticleFilterConfig(**{field: value})

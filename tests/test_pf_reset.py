"""The particle filter's sensor resetting (solvers/pf/reset.py): the mixture weights give the exact
posterior of a model with resets, a cloud on a wrong branch is recovered, the reset's settings;
and its gate (ParticleFilterConfig.reset_gate_nats): gate 0 is the ungated reset, the gate stays
shut for a cloud at the truth, and a shut gate drops no more than its bound."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from graphpose.app.metrics import joint_deviation_deg, summarise
from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.motion import MotionModel
from graphpose.model.observations import keypoint_inputs
from graphpose.model.problem import problem_for_session
from solvers.pf.filter import ParticleFilter, ParticleFilterConfig, run_particle_filter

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

"""The online fixed-lag smoother (solvers/fixed_lag).

- linear-Gaussian: every update's filtered estimate equals the Kalman filter and its estimate
  at the lag equals the Rauch-Tung-Striebel smoother of the data received so far (the exact
  fixed-lag answer); at the end the window equals the batch smoother;
- a short simulated session replays end to end through the online API;
- a smoother whose estimate runs past the joint ranges is restarted from the warm-up filter.

The window's linearisation (batched, compiled, square-root form, the offsets' columns) is in
test_fixed_lag_rows.py.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from conftest import linear_case, rts
from graphpose.model.joints import N_JOINTS
from graphpose.model.motion import STATE_SIZE
from graphpose.model.smoothing import LinearObservations, SmoothingProblem
from solvers.fixed_lag.config import FixedLagConfig
from solvers.fixed_lag.smoother import FixedLagSmoother
from solvers.registry import online_smoother
from solvers.registry import replay_fixed_lag as replay


@pytest.mark.parametrize("band", [None, 1])
def test_linear_gaussian_fixed_lag_equals_rts_at_the_lag(rng, band):
    """Also with the older interval factors frozen as linear factors (exact on a linear problem)."""
    knots, motion, obs, m0, P0 = linear_case(rng, T=50)
    keep = obs.t > knots[0]
    obs = LinearObservations(obs.t[keep], obs.y[keep], obs.H, obs.std)
    problem = SmoothingProblem.linear_problem(knots, motion, obs, m0, P0).problem
    config = FixedLagConfig(lag_s=0.3, relinearize_band=band, marginals=True)
    fls = FixedLagSmoother(problem, config, knots[0], m0, np.linalg.inv(np.linalg.cholesky(P0)))
    checked = 0
    for k in range(1, len(knots)):
        at = np.isclose(obs.t, knots[k])
        s = fls.update_linear(knots[k], LinearObservations(obs.t[at], obs.y[at], obs.H, obs.std))
        if k % 7 and k != len(knots) - 1:
            continue
        seen = obs.t <= knots[k] + 1e-12
        ms, _, mf, _ = rts(knots[:k + 1], motion, LinearObservations(obs.t[seen], obs.y[seen], obs.H, obs.std), m0, P0)
        j = int(np.argmin(np.abs(knots - s.t_lag)))
        assert knots[k] - s.t_lag <= config.lag_s + 1e-9
        assert np.allclose(np.r_[s.q, s.qdot], mf[k], atol=1e-7)
        assert np.allclose(np.r_[s.q_lag, s.qdot_lag], ms[j], atol=1e-7)
        # the lag's marginal deviations: RTS's on the data seen so far
        _, Ps, _, _ = rts(knots[:k + 1], motion, LinearObservations(obs.t[seen], obs.y[seen], obs.H, obs.std), m0, P0)
        assert s.q_std_lag is not None
        assert np.allclose(s.q_std_lag, np.sqrt(np.diag(Ps[j])[:N_JOINTS]), rtol=1e-6, atol=1e-9)
        checked += 1
    assert checked >= 5
    window, window_std = fls.window(), fls.window_std()
    ms, Ps, _, _ = rts(knots, motion, obs, m0, P0)
    assert window.keys() == window_std.keys()
    for j, x in window.items():
        assert np.allclose(x, ms[j], atol=1e-7)
        assert np.allclose(window_std[j], np.sqrt(np.diag(Ps[j])[:N_JOINTS]), rtol=1e-6, atol=1e-9)
    assert len(fls.marginal_times) == len(knots) - 1


def test_replay_of_a_simulated_session():
    from graphpose.app.metrics import joint_deviation_deg
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import SimulationSettings, simulate_session

    sim = simulate_session(4, "a", 2, SimulationSettings(duration=1.2))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    lagged, filtered = replay(sim.session, problem, FixedLagConfig(lag_s=0.3, warmup_s=0.2))
    assert lagged.q.shape == filtered.q.shape == (len(sim.session.keypoints.t), N_JOINTS)
    frozen, _ = replay(sim.session, problem, FixedLagConfig(lag_s=0.3, warmup_s=0.2, relinearize_band=2))
    assert np.all(np.isfinite(frozen.q)) and frozen.diagnostics["updates"] == lagged.diagnostics["updates"]
    assert lagged.diagnostics["updates"] >= 25 and lagged.diagnostics["update_ms_median"] > 0
    after = lagged.t > 0.25
    dev = joint_deviation_deg(lagged.t[after], lagged.q[after], sim.truth.t, sim.truth.q)
    assert np.all(np.isfinite(dev))


def test_the_online_smoother_holds_the_window_not_the_session():
    """Memory independent of the session's length: the factors of marginalised intervals go."""
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import SimulationSettings, simulate_session

    session = simulate_session(4, "a", 2, SimulationSettings(duration=3.0)).session
    problem = problem_for_session(session, "fused", keypoint_std_px=(10.0,) * 5)
    config = FixedLagConfig(lag_s=0.3, warmup_s=0.2)
    online = online_smoother(problem, config, 0, float(session.robot.t[0]))
    times, kinds, index = session.observations()
    held = []
    for t, kind, i in zip(times.tolist(), kinds, index):
        if kind == 0:
            online.update_robot(t, session.robot.measurement(i))
        else:
            online.update_camera(t, session.keypoints.pixels[i], session.keypoints.confidence[i])
            if online.smoother is not None:
                held.append(online.smoother.intervals_held)
    window = int(np.ceil(config.lag_s * 30)) + 2          # the camera's 30 Hz knots within the lag
    assert len(held) > 60 and max(held) <= window and max(held[len(held) // 2:]) <= max(held[:len(held) // 2])


def _held_over_a_feed(duration: float, offsets: bool) -> tuple[dict[str, int], int, int]:
    """Feed a simulated session of ``duration`` s to the online smoother: the largest of each
    held size over the second half of the feed, the knots fed and the restarts."""
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import SimulationSettings, simulate_session

    session = simulate_session(4, "a", 2, SimulationSettings(duration=duration)).session
    problem = problem_for_session(session, "fused", keypoint_std_px=(10.0,) * 5)
    config = FixedLagConfig(lag_s=0.3, warmup_s=0.2, keypoint_offset_std_m=0.009 if offsets else 0.0,
                            relinearize_band=2)
    online = online_smoother(problem, config, 0, float(session.robot.t[0]))
    times, kinds, index = session.observations()
    most: dict[str, int] = {}
    frames = int(np.sum(kinds == 1))
    for t, kind, i in zip(times.tolist(), kinds, index):
        if kind == 0:
            online.update_robot(t, session.robot.measurement(i))
            continue
        online.update_camera(t, session.keypoints.pixels[i], session.keypoints.confidence[i])
        if online.smoother is not None and online.smoother.knots > frames // 2:
            for name, size in online.smoother.held().items():
                most[name] = max(most.get(name, 0), size)
    assert online.smoother is not None
    return most, online.smoother.knots, len(online.restarts)


@pytest.mark.parametrize("offsets", [False, True])
def test_the_held_state_does_not_grow_with_the_steps_fed(offsets):
    """Every size the smoother holds (interval factors, window linearisations, knot times, iSAM2's
    values, factors and timestamps, buffers) is the window's: a feed four times as long holds no
    more of any."""
    short, short_knots, restarts = _held_over_a_feed(1.5, offsets)
    long, long_knots, long_restarts = _held_over_a_feed(6.0, offsets)
    assert restarts == long_restarts == 0 and long_knots > 3.5 * short_knots
    assert short.keys() == long.keys() and {"intervals", "isam2_factors", "knot_times"} <= set(long)
    window = int(np.ceil(0.3 * 30)) + 2                    # the camera's 30 Hz knots within the lag
    assert long["isam2_values"] <= window + offsets and long["knot_times"] <= window
    grown = {name: (short[name], long[name]) for name in long if long[name] > short[name]}
    assert not grown, grown


def test_online_errors():
    with pytest.raises(ValueError, match="lag_s"):
        FixedLagConfig(lag_s=0.0)
    with pytest.raises(ValueError, match="relinearize_band"):
        FixedLagConfig(relinearize_band=-1)
    with pytest.raises(ValueError, match="compile"):
        FixedLagConfig(compile="yes")   # pyright: ignore[reportArgumentType]  (deliberately invalid)
    with pytest.raises(ValueError, match="relinearize_skip"):
        FixedLagConfig(relinearize_skip=0)
    knots, motion, obs, m0, P0 = linear_case(np.random.default_rng(0), T=5)
    problem = SmoothingProblem.linear_problem(knots, motion, obs, m0, P0).problem
    fls = FixedLagSmoother(problem, FixedLagConfig(), 1.0, np.zeros(STATE_SIZE))
    with pytest.raises(ValueError, match="not after the last knot"):
        fls.update_linear(0.5, LinearObservations(np.zeros(0), np.zeros((0, N_JOINTS)), obs.H, obs.std))
    with pytest.raises(ValueError, match="x0"):
        FixedLagSmoother(problem, FixedLagConfig(), 0.0, np.zeros(3))


def test_velocity_relinearisation_threshold(rng):
    with pytest.raises(ValueError, match="relinearize_threshold_velocity"):
        FixedLagConfig(relinearize_threshold_velocity=0.0)
    knots, motion, obs, m0, P0 = linear_case(rng, T=12)
    keep = obs.t > knots[0]
    obs = LinearObservations(obs.t[keep], obs.y[keep], obs.H, obs.std)
    problem = SmoothingProblem.linear_problem(knots, motion, obs, m0, P0).problem
    fls = FixedLagSmoother(problem, FixedLagConfig(lag_s=0.3, relinearize_threshold_velocity=0.5), knots[0], m0,
                           np.linalg.inv(np.linalg.cholesky(P0)))
    for k in range(1, len(knots)):
        at = np.isclose(obs.t, knots[k])
        s = fls.update_linear(knots[k], LinearObservations(obs.t[at], obs.y[at], obs.H, obs.std))
    _, _, mf, _ = rts(knots, motion, obs, m0, P0)
    assert np.allclose(np.r_[s.q, s.qdot], mf[-1], atol=1e-7)   # linear: thresholds do not matter


def test_with_the_offsets_estimated_the_knots_relinearise_at_their_own_threshold():
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import SimulationSettings, simulate_session

    with pytest.raises(ValueError, match="relinearize_threshold_offsets"):
        FixedLagConfig(relinearize_threshold_offsets=0.0)
    sim = simulate_session(4, "a", 2, SimulationSettings(duration=1.5))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    base = FixedLagConfig(lag_s=0.5, warmup_s=0.2, keypoint_offset_std_m=0.009, relinearize_threshold_velocity=1e3)

    def linearisations(config):
        return replay(sim.session, problem, config)[0].diagnostics["interval_linearisations"]

    tight, loose = (linearisations(replace(base, relinearize_threshold_offsets=v)) for v in (1e-4, 1e3))
    assert tight > loose
    # the plain threshold is not the one used with the offsets ...
    assert linearisations(replace(base, relinearize_threshold_offsets=1e3, relinearize_threshold=1e-4)) == loose
    # ... and is without them
    plain = replace(base, keypoint_offset_std_m=0.0)
    assert linearisations(replace(plain, relinearize_threshold=1e-4, relinearize_threshold_offsets=1e3)) > \
        linearisations(replace(plain, relinearize_threshold=1e3, relinearize_threshold_offsets=1e-4))


@pytest.mark.parametrize("offset_std_m", [0.0, 0.009])
def test_lagged_estimate_within_ten_percent_of_the_batch_smoother(offset_std_m):
    """Issue 5: the lagged estimate's median deviation at most 1.1x the batch smoother's on the
    same frames (from the particle filter, as by default), both ignoring the detector's keypoint
    offsets or both estimating them."""
    from graphpose.app.metrics import joint_deviation_deg, summarise
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import SimulationSettings, simulate_session
    from solvers.factor_graph.config import SmootherConfig
    from solvers.registry import run_smoother

    sim = simulate_session(3, "c", 7, SimulationSettings(duration=8.0))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    lagged, _ = replay(sim.session, problem, FixedLagConfig(lag_s=1.0, keypoint_offset_std_m=offset_std_m))
    batch = run_smoother(sim.session, problem, SmootherConfig(marginals=False, keypoint_offset_std_m=offset_std_m), 0)
    assert ("keypoint_offsets_m" in lagged.diagnostics) == (offset_std_m > 0)
    start = lagged.t[0] + 1.0
    a, b = lagged.t > start, batch.t > start
    dev_lagged = summarise(joint_deviation_deg(lagged.t[a], lagged.q[a], sim.truth.t, sim.truth.q)).median
    dev_batch = summarise(joint_deviation_deg(batch.t[b], batch.q[b], sim.truth.t, sim.truth.q)).median
    assert dev_lagged <= 1.1 * dev_batch, (dev_lagged, dev_batch)


def test_divergence_is_a_posture_beyond_the_joint_ranges_by_the_margin():
    from graphpose.model.joints import LOWER, UPPER
    from solvers.fixed_lag.online import RESTART_BEYOND_LIMITS_RAD, diverged

    inside = 0.5 * (LOWER + UPPER)
    assert not diverged(inside) and not diverged(UPPER + 0.9 * RESTART_BEYOND_LIMITS_RAD)
    for j in (0, 6, 9):
        q = inside.copy()
        q[j] = UPPER[j] + 1.1 * RESTART_BEYOND_LIMITS_RAD
        assert diverged(q)
        q[j] = LOWER[j] - 1.1 * RESTART_BEYOND_LIMITS_RAD
        assert diverged(q)
    assert diverged(np.r_[inside[:-1], np.nan])


@pytest.mark.parametrize("frame", [20, 25])
def test_a_restart_hands_back_to_the_warm_up_filter_and_every_frame_keeps_an_estimate(monkeypatch, frame):
    """A restart forced at one frame: that smoother's window keeps its filtered estimates as the
    frames' lagged ones, the warm-up filter reports the next ones, a new smoother takes over
    after its warm-up, and the update times and restarts count both smoothers. (At frame 25 the
    lag moves on by two knots: the one passed over leaves the window in the restarting step.)"""
    import solvers.fixed_lag.online as fixed_lag
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import SimulationSettings, simulate_session

    sim = simulate_session(4, "a", 2, SimulationSettings(duration=1.5))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    config = FixedLagConfig(lag_s=0.3, warmup_s=0.2)
    plain, plain_filtered = replay(sim.session, problem, config)
    t_restart = float(sim.session.keypoints.t[frame])
    calls = []

    def forced(q, _t=iter(sim.session.keypoints.t[7:])):   # the smoother's frames from the 8th on
        calls.append(next(_t))
        return abs(calls[-1] - t_restart) < 1e-9

    monkeypatch.setattr(fixed_lag, "diverged", forced)
    lagged, filtered = replay(sim.session, problem, config)
    d = lagged.diagnostics
    assert d["restarts"] == [pytest.approx(t_restart)]
    assert np.all(np.isfinite(lagged.q)) and np.all(np.isfinite(filtered.q))
    before = lagged.t < t_restart - config.lag_s - 0.05
    np.testing.assert_allclose(lagged.q[before], plain.q[before], rtol=0, atol=1e-9)   # unchanged before
    # the dropped window's frames keep their filtered estimates; the restart frame is the new filter's
    window = (lagged.t > t_restart - config.lag_s + 0.05) & (lagged.t <= t_restart)
    assert window.sum() >= 8 and np.array_equal(lagged.q[window], filtered.q[window])
    np.testing.assert_allclose(filtered.q[window][:-1], plain_filtered.q[window][:-1], rtol=0, atol=1e-9)
    # the frames of the new warm-up: the filter's (its mean), reported as lagged and filtered alike
    rewarm = (lagged.t > t_restart) & (lagged.t < t_restart + 0.19)
    assert rewarm.sum() >= 4 and np.array_equal(lagged.q[rewarm], filtered.q[rewarm])
    # The filter's frames are not updates of a smoother, nor is the frame that starts the new one
    # (its first knot, whose lagged estimate the new smoother gives): the rest are, across both.
    after = np.flatnonzero(lagged.t > t_restart)
    n_filter = int(np.argmax(np.any(lagged.q[after] != filtered.q[after], axis=1)))
    assert n_filter >= 5
    assert d["updates"] == plain.diagnostics["updates"] - n_filter - 1 and d["knots"] == d["updates"] + 2


def test_a_restart_where_the_replay_starts_a_new_smoother_at_once(monkeypatch):
    """A restart at the frame where the replay ends the warm-up at once (the last but one): the
    new smoother's first knot is that frame, and the dropped window's frames keep their own
    filtered estimates and deviations (none takes the new smoother's)."""
    import solvers.fixed_lag.online as fixed_lag
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import SimulationSettings, simulate_session

    sim = simulate_session(4, "a", 2, SimulationSettings(duration=1.5))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    config = FixedLagConfig(lag_s=0.3, warmup_s=0.2, keypoint_offset_std_m=0.009, marginals=True)
    t = sim.session.keypoints.t
    plain, _ = replay(sim.session, problem, config)
    monkeypatch.setattr(fixed_lag, "diverged", lambda q, _t=iter(t[7:]): abs(next(_t) - t[-2]) < 1e-9)
    lagged, filtered = replay(sim.session, problem, config)
    assert lagged.diagnostics["restarts"] == [pytest.approx(t[-2])]
    before = lagged.t < t[-2] - config.lag_s - 0.05      # reached the lag before the restart: unchanged
    np.testing.assert_allclose(lagged.q[before], plain.q[before], rtol=0, atol=1e-9)
    assert lagged.q_std is not None and plain.q_std is not None and filtered.q_std is not None
    np.testing.assert_allclose(lagged.q_std[before], plain.q_std[before], rtol=0, atol=1e-12)
    window = (lagged.t > t[-2] - config.lag_s + 0.05) & (lagged.t < t[-2])
    assert window.sum() >= 5
    assert np.array_equal(lagged.q[window], filtered.q[window])
    assert np.array_equal(lagged.q_std[window], filtered.q_std[window])


@pytest.mark.parametrize("restart", [False, True])
def test_the_lagged_only_run_is_the_replays_lagged_estimate(monkeypatch, restart):
    """run_fixed_lag holds the filtered estimates of the window's frames only (not the session's):
    its lagged estimate is the replay's bit for bit, through a restart too (where the dropped
    window's frames take their filtered estimates and deviations)."""
    import solvers.fixed_lag.online as fixed_lag
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import SimulationSettings, simulate_session
    from solvers.registry import run_fixed_lag

    sim = simulate_session(4, "a", 2, SimulationSettings(duration=1.5))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    config = FixedLagConfig(lag_s=0.3, warmup_s=0.2, keypoint_offset_std_m=0.009, marginals=True)
    t_restart = float(sim.session.keypoints.t[25])
    runs = []
    for run in (lambda: replay(sim.session, problem, config)[0], lambda: run_fixed_lag(sim.session, problem, config)):
        if restart:
            monkeypatch.setattr(fixed_lag, "diverged",
                                lambda q, _t=iter(sim.session.keypoints.t[7:]): abs(next(_t) - t_restart) < 1e-9)
        runs.append(run())
    full, lagged_only = runs
    assert full.diagnostics["restarts"] == ([pytest.approx(t_restart)] if restart else [])
    assert lagged_only.diagnostics["restarts"] == full.diagnostics["restarts"]
    assert full.q_std is not None and lagged_only.q_std is not None
    for name in ("t", "q", "qdot", "q_std"):
        assert np.array_equal(getattr(lagged_only, name), getattr(full, name)), name


def test_the_online_smoother_recovers_from_a_diverging_step():
    """On this simulated session a Gauss-Newton step soon after the start sends the estimate
    past the joint ranges (OnlineSmoother); restarted, it is back with the truth (here 2.1 deg
    median after 2.5 s; 8.5 without the restart)."""
    from graphpose.app.metrics import joint_deviation_deg
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import SimulationSettings, simulate_session
    from solvers.registry import smoothers_problem

    sim = simulate_session(8, "d", 300, SimulationSettings(duration=6.0))
    problem = smoothers_problem(problem_for_session(sim.session, "fused"))
    lagged, _ = replay(sim.session, problem, FixedLagConfig())
    assert np.all(np.isfinite(lagged.q))      # every frame has its lagged estimate
    later = lagged.t > 2.5
    dev = joint_deviation_deg(lagged.t[later], lagged.q[later], sim.truth.t, sim.truth.q)
    assert np.median(dev) < 4.5, lagged.diagnostics["restarts"]


def test_camera_alone_the_online_smoother_keeps_going_where_the_wrist_is_seen_by_nothing():
    """No keypoint sees the forearm's pronation or the wrist: with Cholesky elimination iSAM2
    stopped on this session after 5 s ("indeterminate linear system"); ``auto`` takes QR."""
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import SimulationSettings, simulate_session
    from solvers.registry import smoothers_problem

    sim = simulate_session(1, "a", 1, SimulationSettings(duration=8.0))
    problem = smoothers_problem(problem_for_session(sim.session, "camera"))
    lagged, _ = replay(sim.session, problem, FixedLagConfig())
    assert np.all(np.isfinite(lagged.q)) and lagged.diagnostics["updates"] > 200
    with pytest.raises(ValueError, match="factorization"):
        FixedLagConfig(factorization="lu")   # pyright: ignore[reportArgumentType]  (deliberately invalid)


def test_offsets_estimated_online():
    """Fused, with the offsets' prior: the offsets stay in the window the whole session (their
    estimate reported), the compiled and numpy rows give the same estimates, and frozen bands
    (3-key linear factors) run through."""
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import SimulationSettings, simulate_session

    with pytest.raises(ValueError, match="keypoint_offset_std_m"):
        FixedLagConfig(keypoint_offset_std_m=-1.0)
    with pytest.raises(ValueError, match="offsets_motion_psd_scale"):
        FixedLagConfig(offsets_motion_psd_scale=0.0)
    sim = simulate_session(4, "a", 2, SimulationSettings(duration=2.5))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    config = FixedLagConfig(lag_s=0.5, warmup_s=0.2, keypoint_offset_std_m=0.009, marginals=True)
    lagged, filtered = replay(sim.session, problem, config)
    # every frame's deviations (the warm-up's the filter's spread), the smoothed below the filtered
    assert lagged.q_std is not None and filtered.q_std is not None
    assert np.all(lagged.q_std > 0) and np.all(filtered.q_std > 0)
    smoothing = lagged.t >= lagged.diagnostics["first_knot_s"] + 0.1
    assert np.median(lagged.q_std[smoothing] / filtered.q_std[smoothing]) < 1.0
    assert lagged.diagnostics["marginals_ms_median"] > 0
    offsets = np.array(lagged.diagnostics["keypoint_offsets_m"])
    assert offsets.shape == (5, 2) and np.all(np.isfinite(offsets)) and np.any(offsets != 0)
    assert np.all(np.isfinite(lagged.q)) and np.all(np.isfinite(filtered.q))
    numpy, _ = replay(sim.session, problem, replace(config, compile="none"))
    if lagged.diagnostics["compiled"]:
        assert np.max(np.abs(numpy.q - lagged.q)) < 1e-7
        assert np.allclose(numpy.diagnostics["keypoint_offsets_m"], offsets, rtol=0, atol=1e-9)
    frozen, _ = replay(sim.session, problem, replace(config, relinearize_band=3))
    assert np.all(np.isfinite(frozen.q)) and "keypoint_offsets_m" in frozen.diagnostics
    robot_only = problem_for_session(sim.session, "robot")
    assert "keypoint_offsets_m" not in replay(sim.session, robot_only, config)[0].diagnostics


def test_the_offsets_prior_mean_is_where_their_estimate_starts_and_stays_under_a_tight_prior():
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import SimulationSettings, simulate_session

    with pytest.raises(ValueError, match="keypoint_offset_std_m > 0"):
        FixedLagConfig(keypoint_offsets_prior_m=(0.0,) * 10)
    with pytest.raises(ValueError, match="finite"):
        FixedLagConfig(keypoint_offset_std_m=0.009, keypoint_offsets_prior_m=(float("nan"),) * 10)
    sim = simulate_session(4, "a", 2, SimulationSettings(duration=1.5))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    with pytest.raises(ValueError, match="expected 10 offsets"):    # when the online smoother is made
        online_smoother(problem, FixedLagConfig(keypoint_offset_std_m=0.009, keypoint_offsets_prior_m=(0.0,) * 4))
    mean = np.linspace(-0.01, 0.01, 10)
    config = FixedLagConfig(lag_s=0.5, warmup_s=0.2, keypoint_offset_std_m=1e-5, keypoint_offsets_prior_m=tuple(mean))
    lagged, _ = replay(sim.session, problem, config)
    np.testing.assert_allclose(np.ravel(lagged.diagnostics["keypoint_offsets_m"]), mean, atol=1e-6)
    # loose, the data move them off the prior mean; zero-mean, they end elsewhere
    loose, _ = replay(sim.session, problem, replace(config, keypoint_offset_std_m=0.009))
    zero, _ = replay(sim.session, problem, replace(config, keypoint_offset_std_m=0.009, keypoint_offsets_prior_m=None))
    moved = np.ravel(loose.diagnostics["keypoint_offsets_m"])
    assert np.max(np.abs(moved - mean)) > 1e-4
    assert np.max(np.abs(moved - np.ravel(zero.diagnostics["keypoint_offsets_m"]))) > 1e-4

"""The fixed-lag smoother behind an online API: its warm-up filter, its restarts, and the replay
of a recorded session (the ``fixed-lag`` backend)."""

from __future__ import annotations

import time
from dataclasses import asdict

import numpy as np

from graphpose.model.estimate import Estimate
from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.observations import StylusMeasurement
from graphpose.model.problem import Problem
from solvers.fixed_lag.config import FixedLagConfig, FixedLagState, offsets_prior_mean
from solvers.fixed_lag.smoother import FixedLagSmoother, update_times_summary
from solvers.protocol import OnlineEstimator, OnlineEstimatorFactory, Progress

RESTART_BEYOND_LIMITS_RAD = 0.5
""":class:`OnlineSmoother` restarts when the newest knot has a joint this far beyond its range."""


class OnlineSmoother:
    """The fixed-lag smoother behind the particle filter's online API.

    Feed robot samples and camera frames in time order (:meth:`update_robot`,
    :meth:`update_camera`). The warm-up filter (an online estimator, the registry's: the
    particle filter with ``ParticleFilterConfig.warm_start()``) runs until ``config.warmup_s``
    of camera frames have passed; the fixed-lag smoother then starts from its estimate and takes
    every later observation.

    iSAM2 takes plain Gauss-Newton steps, which nothing rejects: on a simulated session a step
    shortly after the start moved the torso's rotation and the shoulder along the arm's
    redundancy, the keypoints then too far off for the robust loss to pull back, and the
    estimate ran far past the joint ranges and stayed wrong for the whole session. iSAM2's
    Dogleg steps prevent it, at about twice the update time. So the estimate is checked instead:
    when a joint of the newest knot lies more than
    :data:`RESTART_BEYOND_LIMITS_RAD` beyond its range (no posture the hinge allows), the
    smoother is dropped and the warm-up filter started afresh (:attr:`restarts` records when)."""

    def __init__(self, problem: Problem, config: FixedLagConfig = FixedLagConfig(), seed: int = 0, t0: float = 0.0,
                 *, warmup: OnlineEstimatorFactory):
        """``warmup`` makes the warm-up filter (:func:`solvers.registry.online_smoother` passes the
        particle filter with ``ParticleFilterConfig.warm_start()``), from ``seed``."""
        offsets_prior_mean(problem, config)     # a wrong length refused now, not after the warm-up
        self.problem, self.config, self.seed, self.warmup = problem, config, seed, warmup
        self.restarts: list[float] = []
        """Times of the restarts, s."""
        self.previous: list[FixedLagSmoother] = []
        """The smoothers dropped at a restart, oldest first."""
        self.filter = self._filter(float(t0))
        # Built now, so that a first compile on this machine does not stall the frame that ends the warm-up.
        self._rows = FixedLagSmoother.compiled_rows_for(problem, config)
        self.smoother: FixedLagSmoother | None = None
        self._first_frame: float | None = None

    def _filter(self, t0: float) -> OnlineEstimator:
        rng = np.random.default_rng(self.seed if not self.restarts else [self.seed, len(self.restarts)])
        return self.warmup(self.problem, rng, t0)

    def update_robot(self, t: float, measurement: StylusMeasurement) -> None:
        if self.smoother is None:
            self.filter.update_robot(t, measurement)
        else:
            self.smoother.update_robot(t, measurement)

    def update_camera(self, t: float, pixels: np.ndarray, confidence: np.ndarray, *,
                      start: bool = False) -> FixedLagState:
        """The estimate after this frame; ``start`` ends the warm-up now (e.g. near a replay's end)."""
        if self.smoother is not None:
            state = self.smoother.update_camera(t, pixels, confidence)
            if not diverged(state.q):
                return state
            # dropped; the frame goes to the new warm-up filter, which reports it
            self.restarts.append(float(t))
            self.previous.append(self.smoother)
            self.smoother, self._first_frame = None, None
            self.filter = self._filter(float(t))
        state = self.filter.update_camera(t, pixels, confidence)
        self._first_frame = t if self._first_frame is None else self._first_frame
        if t - self._first_frame >= self.config.warmup_s or start:
            self.smoother = FixedLagSmoother(self.problem, self.config, t, np.concatenate([state.mean, state.qdot]),
                                             compiled_rows=self._rows)
        return FixedLagState(t, state.mean, state.qdot, t, state.mean, state.qdot, False, q_std_lag=state.std,
                             q_std=state.std)

    def diagnostics(self) -> dict:
        """The smoothers' update times over every one of them (restarts included), and the restarts."""
        smoothers = self.previous + ([self.smoother] if self.smoother is not None else [])
        out = {"restarts": list(self.restarts)}
        if not smoothers:
            return out
        parts = [f.diagnostics() for f in smoothers]
        counts = ("batched_evaluations", "interval_linearisations")
        return parts[-1] | {key: sum(p[key] for p in parts) for key in counts} \
            | update_times_summary([u for f in smoothers for u in f.update_times],
                                   [u for f in smoothers for u in f.update_cpu_times]) | out


def diverged(q: np.ndarray) -> bool:
    """Whether the joint angles ``q`` (10,) are not finite or lie more than
    :data:`RESTART_BEYOND_LIMITS_RAD` beyond the joint ranges."""
    q = np.asarray(q, dtype=float)
    return not (np.all(np.isfinite(q)) and np.all(q >= LOWER - RESTART_BEYOND_LIMITS_RAD)
                and np.all(q <= UPPER + RESTART_BEYOND_LIMITS_RAD))


class _Filtered:
    """The filtered estimate (q, qdot, std) of each camera frame of a replay: every frame's (to
    return), or only those of the frames the window still holds (a lagged estimate falls back
    to its frame's filtered one), so a lagged-only replay holds nothing of the session's length
    for them."""

    def __init__(self, frames: int, every_frame: bool):
        self.every_frame = every_frame
        self.q, self.qdot, self.std = (np.full((frames if every_frame else 0, N_JOINTS), np.nan) for _ in range(3))
        self._rows: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def set(self, i: int, q: np.ndarray, qdot: np.ndarray, std: np.ndarray | None) -> None:
        if self.every_frame:
            self.q[i], self.qdot[i] = q, qdot
            if std is not None:
                self.std[i] = std
        else:
            self._rows[i] = (np.array(q, dtype=float), np.array(qdot, dtype=float),
                             np.full(N_JOINTS, np.nan) if std is None else np.array(std, dtype=float))

    def get(self, f: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (self.q[f], self.qdot[f], self.std[f]) if self.every_frame else self._rows[f]

    def keep(self, frames) -> None:
        """Forget every frame but ``frames`` (those the window holds), unless every frame is kept."""
        if not self.every_frame:
            self._rows = {f: self._rows[f] for f in frames}


def replay(session, problem: Problem, config: FixedLagConfig = FixedLagConfig(), seed: int = 0,
           progress: Progress | None = None, *, warmup: OnlineEstimatorFactory) -> tuple[Estimate, Estimate]:
    """Replay a recorded session online: (lagged, filtered) estimates at the camera frames.

    The lagged estimate of a frame is the smoothed one when the frame reached the lag (frames
    within the last ``lag_s`` take the final window's estimates)."""
    lagged, filtered = _replay(session, problem, config, seed, progress, warmup, every_filtered=True)
    assert filtered is not None
    return lagged, filtered


def _replay(session, problem: Problem, config: FixedLagConfig, seed: int, progress: Progress | None,
            warmup: OnlineEstimatorFactory, every_filtered: bool) -> tuple[Estimate, Estimate | None]:
    """:func:`replay`; the filtered estimate None unless ``every_filtered`` (without it the
    filtered estimates are held for the window's frames only)."""
    started = time.perf_counter()
    robot, camera = session.robot, session.keypoints
    if len(camera.t) < 2:
        raise ValueError(f"session {session.name}: the online smoother needs at least two camera frames")
    F, total = len(camera.t), session.n_observations
    # NaN until written: every frame gets a lagged estimate (a zero posture would look like one)
    q_l, v_l, s_l = (np.full((F, N_JOINTS), np.nan) for _ in range(3))
    filtered = _Filtered(F, every_filtered)
    frame_of_knot: dict[int, int] = {}
    online = OnlineSmoother(problem, config, seed, session.start, warmup=warmup)
    # one event at a time: arrays of every event would be the session's length
    for step, (t, kind, i) in enumerate(session.events()):
        if kind == 0:
            online.update_robot(t, robot.measurement(i))
            continue
        warming, restarts = online.smoother is None, len(online.restarts)
        s = online.update_camera(t, camera.pixels[i], camera.confidence[i], start=i == F - 2)
        fls = online.smoother
        filtered.set(i, s.q, s.qdot, s.q_std)
        if len(online.restarts) > restarts:
            # The dropped smoother's window ran off with the step that diverged: its frames keep
            # their filtered estimates (each from when it was the newest knot), as does any of its
            # frames that left the window in that step; this one is the new warm-up filter's.
            window = online.previous[-1].window()
            for j, f in frame_of_knot.items():
                if j in window or np.isnan(q_l[f, 0]):
                    q_l[f], v_l[f], s_l[f] = filtered.get(f)
            q_l[i], v_l[i], s_l[i] = s.q_lag, s.qdot_lag, s.q_std_lag
            # the dropped smoother's knots are gone; a new one may start at this very frame
            frame_of_knot = {0: i} if fls is not None else {}
        elif warming:
            q_l[i], v_l[i], s_l[i] = s.q_lag, s.qdot_lag, s.q_std_lag
            if fls is not None:
                frame_of_knot = {0: i}
        else:
            assert fls is not None          # neither warming up nor restarted: the same smoother
            frame_of_knot[fls.knots - 1] = i
            lagged = (fls.lag_knot, np.r_[s.q_lag, s.qdot_lag], s.q_std_lag)
            for j, x, std in s.passed + (lagged,):
                f = frame_of_knot[j]   # (a knot passed over without a marginal: its filtered one, wider)
                q_l[f], v_l[f], s_l[f] = x[:N_JOINTS], x[N_JOINTS:], filtered.get(f)[2] if std is None else std
            for j in [j for j in frame_of_knot if j < fls.lag_knot]:
                del frame_of_knot[j]    # written: the map holds the window's frames, not the session's
        filtered.keep(frame_of_knot.values())
        if progress is not None and step % 200 == 0:
            progress(step / total)
    fls = online.smoother
    if fls is not None:      # the frames that have not reached the lag: the window's current estimates
        for j, x in fls.window().items():
            q_l[frame_of_knot[j]], v_l[frame_of_knot[j]] = x[:N_JOINTS], x[N_JOINTS:]
        if config.marginals:
            for j, std in fls.window_std().items():
                s_l[frame_of_knot[j]] = std
    smoothers = online.previous + ([fls] if fls is not None else [])
    diagnostics = online.diagnostics() | {"wall_time_s": time.perf_counter() - started,
                                          "knots": sum(f.knots for f in smoothers),
                                          "first_knot_s": smoothers[0].t0, "config": asdict(config), "seed": seed}
    t = camera.t.copy()
    lagged_estimate = Estimate(t, q_l, v_l, s_l if config.marginals else None, None, "fixed-lag", problem.mode,
                               diagnostics)
    if not every_filtered:
        return lagged_estimate, None
    return lagged_estimate, Estimate(t, filtered.q, filtered.qdot, filtered.std if config.marginals else None, None,
                                     "fixed-lag-filtered", problem.mode, diagnostics)


def run_fixed_lag(session, problem: Problem, config: FixedLagConfig = FixedLagConfig(), seed: int = 0,
                  progress: Progress | None = None, *, warmup: OnlineEstimatorFactory) -> Estimate:
    """The lagged (smoothed at ``lag_s``) estimates of an online replay, one per camera frame
    (:func:`replay`'s first; the filtered ones are not kept)."""
    return _replay(session, problem, config, seed, progress, warmup, every_filtered=False)[0]

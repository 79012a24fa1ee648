"""The online factor-graph smoother: GTSAM's IncrementalFixedLagSmoother over the knot chain.

One knot per camera frame. Robot samples are buffered; when a camera frame arrives, one
``gtsam.CustomFactor`` on the previous and the new knot carries the motion residual, every
buffered robot sample (through the GP interpolation of :mod:`graphpose.model.smoothing`), the
frame's keypoints (robust, IRLS-weighted) and the new knot's joint-limit hinge, all evaluated
in one batched call of the shared residuals. iSAM2 updates the window; knots older than the
lag are marginalised. Each update returns the filtered estimate (the newest knot) and the
smoothed estimate at the lag.

Speed: iSAM2 relinearises every factor of the knots whose update exceeds the threshold, one
Python callback each (on a 1 s window at 0.005 rad, ~18 of the ~30 intervals per frame). So
the factors share one :class:`solvers.fixed_lag.window_rows.WindowLinearisation`: the first callback of
an iSAM2 pass that finds its factor's knots moved linearises every window interval whose knots
moved, in ONE batched evaluation (all of them sit on the same ``Values``, iSAM2's
linearisation point), and caches each result; the other callbacks of the pass, and any repeat
at the same point, are lookups. That evaluation is, by default, the NLP's traced factor types
compiled to C (:class:`solvers.fixed_lag.window_rows.CompiledRows`, ``FixedLagConfig.compile``): the
numpy residuals cost ~1.7 ms a call whatever the number of intervals, the compiled ones ~0.4 ms
for the moved intervals of a 1 s window. Each linearisation is handed to iSAM2 in square-root
form (41 rows instead of ~120, ``FixedLagConfig.square_root``), because iSAM2 re-eliminates the
cached linear factors of the whole affected window at every update and pays per row. Estimates
unchanged by all three (1e-11 rad on the bench session). Per frame on the 20 s bench session
(one core, CPU time): compiled rows ~0.5 ms, their Gram matrices and Cholesky factors ~0.6 ms,
other row assembly ~0.3 ms, iSAM2 ~0.95 ms (~0.45 of it without any relinearisation),
callbacks and bookkeeping ~0.3 ms, the new interval's attachment ~0.3 ms: 2.7 ms median
against 5.9 ms for the numpy evaluation with full rows in the same run
(``python bench/bench_smoother.py --durations --online 20 --fixed-lag-baseline``; with the
keypoint offsets estimated, the fused backend's default, 2.9-3.6 ms median on the same
session: 51 columns per interval instead of 41, the offsets in every clique of iSAM2's tree, and
per update, on average, compiled rows ~1.6 ms with their Gram matrices and factors, iSAM2 ~1.0,
the other callbacks ~0.3, the frame's pixels per metre ~0.2, its attachment ~0.2).
Optionally (``FixedLagConfig.relinearize_band``) the interval
factors older than the newest few are frozen at their last linearisation as native
``LinearContainerFactor`` s, which bounds the Python callbacks per frame (not exact, see there).

Keypoint offsets (``FixedLagConfig.keypoint_offset_std_m``; the ``fixed-lag`` backend's default
in fused mode): the detector's constant per-keypoint offsets are most of what separated the
fixed-lag smoother from the batch smoother, which estimates them (:mod:`solvers.factor_graph.keypoint_offsets`).
Here they are one more iSAM2 variable on which every frame's factor depends, kept in the window
for the whole session, so that the marginalised frames' information on them stays in the
window's prior: an online version of the batch smoother's joint estimate, under the same
loosened motion prior.

Initialiser: the online particle filter runs for ``warmup_s`` (robot samples and frames until
then); its estimate seeds the first knot with the weak prior of the smoothing config. Frames
before that are reported from the particle filter.
"""

from __future__ import annotations

import bisect
import time
from dataclasses import asdict, dataclass, field
from typing import Literal, NamedTuple

import numpy as np

from graphpose.model.estimate import Estimate
from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.motion import STATE_SIZE
from graphpose.model.observations import STYLUS_RESIDUAL_SIZE, StylusMeasurement
from graphpose.model.problem import Problem
from graphpose.model.smoothing import (
    Attachment,
    LinearObservations,
    SmoothingConfig,
    SmoothingProblem,
    attach,
)
from solvers.factor_graph.smoother import _gtsam
from solvers.fixed_lag.window_rows import (
    SQUARE_ROOT_ROWS,
    CompiledRows,
    IntervalData,
    IntervalFactor,
    WindowLinearisation,
)


@dataclass(frozen=True)
class FixedLagConfig:
    """Settings of the online smoother."""

    lag_s: float = 1.0
    """Window length, s."""
    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    relinearize_threshold: float = 0.005
    """iSAM2 relinearises a knot whose joint angles' update exceeds this (rad) ...

    With the window linearised in one batched evaluation, relinearising more knots costs
    little: on the 20 s bench session (bench/bench_smoother.py) 0.05 rad gave a lagged median
    deviation 1.24x the batch smoother's, 0.01 1.10x, 0.005 1.08x, 0.002 1.07x."""
    relinearize_threshold_offsets: float = 0.02
    """... in its place while the keypoint offsets are estimated (``keypoint_offset_std_m``), rad.
    There the knots' relinearisation mattered less than the spread between runs: on 3 x 8
    simulated 20 s sessions (``bench/study_fixed_lag_threshold.py --seed 500 / 600 / 700``, rates
    at 0.05 rad/s) the lagged medians were 2.03 / 1.79 / 2.77 deg at 0.005 and 1.85 / 1.85 / 2.72
    at 0.02 (single sessions' medians moving both ways by up to 1.1 deg: the offsets and the
    posture trade along a direction the data hardly fix), at a median update time of 5.4 / 4.3 /
    4.3 against 4.0 / 3.3 / 3.4 ms (0.02 with the rates at 0.1: 2.05 / 2.02 / 2.88 deg, 3.4 /
    2.9 / 2.9 ms). Without the offsets 0.02 cost accuracy (the 20 s bench session: 1.41x the
    batch smoother's median against 1.23x)."""
    relinearize_threshold_velocity: float | None = 0.05
    """... or whose joint rates' update exceeds this (rad/s; None: the angles' threshold;
    0.05 and 0.5 gave the same estimates there)."""
    relinearize_skip: int = 1
    """iSAM2 checks the relinearisation thresholds every this many updates (see below)."""
    partial_relinearization_check: bool = False
    """iSAM2's partial check: descend the Bayes tree from its root only through cliques whose
    knots exceed the threshold (cheaper; may skip a deeper knot that exceeds it). Not exact:
    on four simulated 10 s sessions (3c7, 4a2, 1b3, 2d5) it relinearised ~8 % fewer intervals
    and took ~12 % less CPU per update, the lagged median deviation going from 1.083, 1.050,
    1.068, 0.901x the batch smoother's to 1.083, 1.052, 1.079, 0.993x; off by default. (Checking
    only every other update, ``relinearize_skip=2``, left each new knot's factor at its motion
    guess for a frame: 4.4x the batch's deviation.)"""
    extra_iterations: int = 0
    """Further iSAM2 iterations after each new frame."""
    warmup_s: float = 0.5
    """Particle-filter warm-up before the first knot, s."""
    relinearize_band: int | None = None
    """How many of the newest knot intervals keep a nonlinear factor (which iSAM2 relinearises,
    each time through a Python callback); older ones are frozen at their last linearisation
    as a native ``LinearContainerFactor``, so a frame costs at most ``1 + relinearize_band``
    callbacks. None (default): never freeze, every window factor stays nonlinear. Freezing is
    not exact: on a simulated 10 s session, band 2 or 5 cut the update time 2-3x but raised the
    lagged median deviation from 3.6 to 4.4 deg (iSAM2 keeps relinearising the whole window)."""
    compile: Literal["auto", "jit", "none"] = "auto"
    """Evaluate the robot, keypoint and motion rows of the window through the NLP's traced
    factor types compiled to C (:class:`solvers.numerics.traced_factors.TracedFactors`; ``auto``: when a C
    compiler is found, ``jit``: required) instead of the batched numpy residuals of
    :meth:`graphpose.model.smoothing.SmoothingProblem.evaluate` (``none``). The same scalar
    definitions, so the same rows to round-off; the numpy evaluation's fixed overhead (~1.7 ms
    a call however few intervals) is what it saves."""

    square_root: bool = True
    """Hand iSAM2 each interval's linearisation in square-root form, 41 rows instead of ~120
    (:func:`solvers.fixed_lag.window_rows.square_root_form`): the same normal equations, so the same
    estimates to round-off, but iSAM2 re-eliminates every factor of the affected window at each
    update and pays per row."""

    factorization: Literal["auto", "cholesky", "qr"] = "auto"
    """iSAM2's elimination. Camera alone, the forearm's pronation and the wrist are seen by no
    keypoint: their information is the motion prior's alone, and Cholesky on the normal
    equations (which squares the condition number) stopped every simulated camera-only session
    of the study after about 5 s ("indeterminate linear system"); QR on the rows goes on, but
    took 1.5-1.75x the update time on the fused bench session. ``auto``: QR unless the stylus
    is used."""

    keypoint_offset_std_m: float = 0.0
    """Fused: estimate the detector's constant keypoint offsets online, as the batch smoother
    does (:mod:`solvers.factor_graph.keypoint_offsets`: 2 per keypoint, m at the subject, zero-mean prior of
    this deviation; OpenPose's is about 0.009); 0: not estimated. They are one more iSAM2
    variable, kept in the window for the whole session (its timestamp renewed at every update,
    so what the marginalised frames said of them stays in the window's prior), and every
    frame's factor depends on them. Their scale to pixels is held at the depths of the frame's
    first guess (the batch smoother takes it at each evaluation: a relative effect of ~1e-3)."""
    keypoint_offsets_prior_m: tuple[float, ...] | None = None
    """The offsets' prior mean (2 per keypoint: keypoint ``j // 2``, image axis ``j % 2``, m at
    the subject), e.g. a batch smoother's estimate on this session or on one recorded in the
    same set-up (``summary.json``'s ``diagnostics.keypoint_offsets_m``); None: zero. Online, the
    offsets are known only from the frames so far: on the 20 s sessions of
    ``bench/study_fixed_lag_offsets.py`` given the batch smoother's offsets the fixed-lag
    smoother's lagged deviations equal the batch's, and most of its gap to the batch comes from
    its own online estimate of them."""
    offsets_motion_psd_scale: float = 100.0
    """The motion prior's spectral density x this while the offsets are estimated (as
    ``SmootherConfig.offsets_motion_psd_scale``, see :mod:`solvers.factor_graph.keypoint_offsets`). Online too
    x100 did best: on 2 x 8 simulated 20 s sessions (``bench/study_fixed_lag_offsets.py --seed 500``
    / ``600 --online-psd-scale S``) the lagged median was 1.21x / 1.20x the batch smoother's,
    against 1.31-1.50x at x10 and x30, 1.26-1.60x at x300 and x1000."""
    offsets_relinearize_threshold_m: float = 1e-3
    """iSAM2 relinearises the factors on the offsets when their update exceeds this, m: in the
    first ``lag_s`` only, because iSAM2 then fixes the linearisation point of every variable of
    its marginal factors, which the offsets are in from the first marginalisation on. The rows
    are linear in them, so only the IRLS weights stay at those early offsets (0.96-1.04x the
    weights at the current estimate on a 2.5 s session, review, scratch)."""
    marginals: bool = False
    """After every update, the marginal covariances of the knot at the lag, of the two after it
    (which a lag jump may pass over) and of the newest (iSAM2's, of the window's posterior: with
    the offsets estimated, their uncertainty is in it): the standard deviations of the lagged and
    the filtered estimates, ``FixedLagState.q_std_lag`` and ``q_std`` (outside the update times,
    ``diagnostics.marginals_ms_median``; the ``fixed-lag`` backend's replay turns them on in fused
    mode with the offsets estimated, where they are about right: bench/nees_fixed_lag.py)."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.keypoint_offset_std_m) and self.keypoint_offset_std_m >= 0):
            raise ValueError(f"keypoint_offset_std_m must be finite and non-negative, got {self.keypoint_offset_std_m}")
        if not (np.isfinite(self.offsets_motion_psd_scale) and self.offsets_motion_psd_scale > 0):
            raise ValueError(f"offsets_motion_psd_scale must be positive, got {self.offsets_motion_psd_scale}")
        if self.keypoint_offsets_prior_m is not None:
            prior = np.asarray(self.keypoint_offsets_prior_m, dtype=float)
            if prior.ndim != 1 or not np.all(np.isfinite(prior)):
                raise ValueError("keypoint_offsets_prior_m must be a flat sequence of finite offsets (m), "
                                 f"got {self.keypoint_offsets_prior_m!r}")
            if not self.keypoint_offset_std_m > 0:
                raise ValueError("keypoint_offsets_prior_m needs keypoint_offset_std_m > 0 (the offsets estimated)")
            object.__setattr__(self, "keypoint_offsets_prior_m", tuple(float(v) for v in prior))
        if not self.offsets_relinearize_threshold_m > 0:
            raise ValueError(f"offsets_relinearize_threshold_m must be positive, got {self.offsets_relinearize_threshold_m}")
        if self.factorization not in ("auto", "cholesky", "qr"):
            raise ValueError(f"factorization must be 'auto', 'cholesky' or 'qr', got {self.factorization!r}")
        if not self.lag_s > 0:
            raise ValueError(f"lag_s must be positive, got {self.lag_s}")
        if not self.relinearize_threshold > 0:
            raise ValueError(f"relinearize_threshold must be positive, got {self.relinearize_threshold}")
        if not self.relinearize_threshold_offsets > 0:
            raise ValueError(f"relinearize_threshold_offsets must be positive, got {self.relinearize_threshold_offsets}")
        if self.relinearize_threshold_velocity is not None and not self.relinearize_threshold_velocity > 0:
            raise ValueError(f"relinearize_threshold_velocity must be positive, got {self.relinearize_threshold_velocity}")
        if self.relinearize_skip < 1:
            raise ValueError(f"relinearize_skip must be at least 1, got {self.relinearize_skip}")
        if self.extra_iterations < 0:
            raise ValueError(f"extra_iterations must be non-negative, got {self.extra_iterations}")
        if self.warmup_s < 0:
            raise ValueError(f"warmup_s must be non-negative, got {self.warmup_s}")
        if self.relinearize_band is not None and self.relinearize_band < 0:
            raise ValueError(f"relinearize_band must be non-negative or None, got {self.relinearize_band}")
        if self.compile not in ("auto", "jit", "none"):
            raise ValueError(f"compile must be 'auto', 'jit' or 'none', got {self.compile!r}")


class FixedLagState(NamedTuple):
    """What an update returns."""

    t: float
    q: np.ndarray
    """(10,) filtered: the newest knot."""
    qdot: np.ndarray
    t_lag: float
    """Time of the knot at the lag (the oldest knot not older than ``t - lag``)."""
    q_lag: np.ndarray
    """(10,) smoothed estimate at the lag."""
    qdot_lag: np.ndarray
    smoothing: bool = True
    """False while :class:`OnlineSmoother` still runs its particle-filter warm-up (``q`` and
    ``q_lag`` are then the filter's mean)."""
    passed: tuple = ()
    """``(knot, state (20,), joint deviations (10,) or None)`` of the knots that left the window
    in this update without being the one at the lag (the lag moved on by more than one knot:
    camera stamps a hair off their period): their estimates one update earlier, one knot short
    of the lag (deviations with ``FixedLagConfig.marginals``, None for a knot more than two past
    the lag)."""
    q_std_lag: np.ndarray | None = None
    """(10,) the lagged joint angles' marginal standard deviations (``FixedLagConfig.marginals``;
    in the warm-up, the particle filter's spread)."""
    q_std: np.ndarray | None = None
    """(10,) the same of the filtered joint angles (the newest knot)."""


def _residual_rows(sp: SmoothingProblem) -> int:
    """Number of binary residual rows of a one-interval problem (what ``sp.evaluate`` stacks)."""
    rows = STATE_SIZE                                                    # motion
    if sp.problem.motion.velocity_smoothness_std is not None:
        rows += N_JOINTS
    if sp.robot_attachment is not None:
        rows += STYLUS_RESIDUAL_SIZE * len(sp.robot_attachment.interval)
    if sp.camera_attachment is not None:
        rows += 2 * len(sp.problem.keypoints.landmarks) * len(sp.camera_attachment.interval)
    if sp.linear_attachment is not None:
        rows += sp.linear.H.shape[0] * len(sp.linear_attachment.interval)
    if sp.config.validity_weight > 0:                                    # one per interval
        rows += 1
    return rows


class FixedLagSmoother:
    """Online smoother: feed robot samples and camera frames in time order."""

    def __init__(self, problem: Problem, config: FixedLagConfig, t0: float, x0: np.ndarray,
                 x0_sqrt_information: np.ndarray | None = None, compiled_rows: "CompiledRows | None | str" = "build"):
        """``x0``: the first knot's prior mean at ``t0`` (default deviations: the smoothing
        config's ``prior_std``; or give its whitening matrix). ``compiled_rows``: built here per
        ``config.compile`` (``"build"``; the first build on a machine compiles C for tens of
        seconds), or given (from :meth:`compiled_rows_for`; None: the numpy evaluation)."""
        gtsam = self.gtsam = _gtsam()
        self.problem, self.config = problem, config
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (STATE_SIZE,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 must be a finite state of shape ({STATE_SIZE},)")
        params = gtsam.ISAM2Params()
        self.offsets = gtsam.symbol("b", 0) if estimates_offsets(problem, config) else None
        """The keypoint offsets' key (None: not estimated)."""
        angle = config.relinearize_threshold if self.offsets is None else config.relinearize_threshold_offsets
        if config.relinearize_threshold_velocity is None and self.offsets is None:
            params.setRelinearizeThreshold(angle)
        else:   # one threshold per entry, for the knots (plain integer keys: symbol 0) and the offsets
            thresholds = gtsam.ISAM2ThresholdMap()
            velocity = config.relinearize_threshold_velocity or angle
            thresholds.insert(("\x00", np.r_[np.full(N_JOINTS, angle), np.full(N_JOINTS, velocity)]))
            if self.offsets is not None:
                thresholds.insert(("b", np.full(2 * len(problem.keypoints.landmarks),
                                                config.offsets_relinearize_threshold_m)))
            params.setRelinearizeThreshold(thresholds)
        params.relinearizeSkip = config.relinearize_skip
        qr = config.factorization == "qr" or (config.factorization == "auto" and not problem.uses_stylus)
        params.setFactorization("QR" if qr else "CHOLESKY")
        params.enablePartialRelinearizationCheck = config.partial_relinearization_check
        self.smoother = gtsam.IncrementalFixedLagSmoother(config.lag_s, params)
        self.t = [float(t0)]
        self.x = {0: x0.copy()}
        std = np.repeat(np.asarray(config.smoothing.prior_std, dtype=float), N_JOINTS)
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        noise = gtsam.noiseModel.Diagonal.Sigmas(std) if x0_sqrt_information is None else \
            gtsam.noiseModel.Gaussian.SqrtInformation(np.asarray(x0_sqrt_information, dtype=float))
        graph.add(gtsam.PriorFactorVector(0, x0, noise))
        values.insert(0, x0)
        stamps = {0: float(t0)}
        if self.offsets is not None:
            mean = offsets_prior_mean(problem, config)
            graph.add(gtsam.PriorFactorVector(self.offsets, mean,
                                              gtsam.noiseModel.Isotropic.Sigma(len(mean), config.keypoint_offset_std_m)))
            values.insert(self.offsets, mean)
            stamps[self.offsets] = float(t0)
        self.smoother.update(graph, values, stamps)
        self.interval_problem = interval_problem(problem, config)
        """The problem of each interval (the motion prior loosened while the offsets are estimated)."""
        if isinstance(compiled_rows, str):
            compiled_rows = self.compiled_rows_for(problem, config)
        self._window = WindowLinearisation(compiled_rows, config.square_root)
        self._oldest = 0
        self._estimate = None
        """iSAM2's estimate after the last update (the passed knots' values)."""
        self._models: dict[int, object] = {}
        self._band: list[tuple[int, IntervalFactor, int]] = []
        """(knot, factor, iSAM2 factor index) of the nonlinear interval factors, oldest first."""
        self._robot_t: list[float] = []
        self._robot: list[StylusMeasurement] = []
        self.update_times: list[float] = []
        """Wall time of each update, s."""
        self.update_cpu_times: list[float] = []
        """This thread's CPU time of each update, s: on a shared machine, what the update
        would take on a quiet one, less disturbed by the other jobs than the wall time."""
        self.marginal_times: list[float] = []
        """Wall time of each update's marginals (``config.marginals``), s."""
        self._std: dict[int, np.ndarray] = {}
        """The joint deviations of the last update's lag knot, the two after it and the newest."""

    @staticmethod
    def compiled_rows_for(problem: Problem, config: FixedLagConfig) -> CompiledRows | None:
        """The compiled rows per ``config.compile`` (None: the numpy evaluation, also whenever
        the validity prior is on: the traced factor types have no validity term)."""
        if config.compile == "none" or config.smoothing.validity_weight > 0:
            if config.compile == "jit" and config.smoothing.validity_weight > 0:
                raise ValueError("compile='jit' cannot evaluate the validity prior; use compile='auto' or 'none'")
            return None
        try:
            rows = CompiledRows(interval_problem(problem, config), config.smoothing, config.compile,
                                 estimates_offsets(problem, config))
        except ImportError:   # no CasADi
            if config.compile == "jit":
                raise
            return None
        return rows if rows.compiled else None   # CasADi's virtual machine is slower than numpy here

    def update_robot(self, t: float, measurement: StylusMeasurement) -> None:
        """Buffer a robot sample until the next camera frame."""
        if t < self.t[-1]:
            raise ValueError(f"robot sample at {t} s is older than the last knot at {self.t[-1]} s")
        if self.problem.uses_stylus:
            self._robot_t.append(float(t))
            self._robot.append(measurement)

    def update_camera(self, t: float, pixels: np.ndarray, confidence: np.ndarray) -> FixedLagState:
        """Add a knot at the frame with its interval's factor (motion, buffered robot samples,
        the keypoints, the limits) and update the window."""
        sp, camera = self._interval(t, self.problem.uses_keypoints)
        if camera is not None:
            object.__setattr__(sp, "pixels", np.asarray(pixels, dtype=float)[None])
            object.__setattr__(sp, "confidence", np.asarray(confidence, dtype=float)[None])
            object.__setattr__(sp, "camera_attachment", camera)
        return self._add_knot(sp)

    def update_linear(self, t: float, observation: LinearObservations) -> FixedLagState:
        """Add a knot at ``t`` with generic linear observations inside its interval (tests)."""
        sp, _ = self._interval(t)
        object.__setattr__(sp, "linear", observation)
        object.__setattr__(sp, "linear_attachment", attach(sp.knots, observation.t))
        return self._add_knot(sp)

    def _interval(self, t: float, frame: bool = False) -> tuple[SmoothingProblem, Attachment | None]:
        """The new interval's problem with its buffered robot samples, and with ``frame`` the
        attachment of a camera frame at ``t`` (one :func:`attach` for both)."""
        self._start, self._start_cpu = time.perf_counter(), time.thread_time()
        t = float(t)
        if not t > self.t[-1]:
            raise ValueError(f"observation at {t} s is not after the last knot at {self.t[-1]} s")
        knots = np.array([self.t[-1], t])
        sp = SmoothingProblem(self.interval_problem, knots, None, None, None, None, None, self.config.smoothing)
        n = len(self._robot)
        camera = None
        if n or frame:
            att = attach(knots, np.array(self._robot_t + [t] if frame else self._robot_t))
            if frame:
                camera = Attachment(att.interval[n:], att.lam[n:], att.psi[n:])
            att = Attachment(att.interval[:n], att.lam[:n], att.psi[:n])
        if n:
            m = StylusMeasurement(*(np.array([getattr(r, f) for r in self._robot], dtype=float)
                                    for f in StylusMeasurement._fields))
            object.__setattr__(sp, "robot", m)
            object.__setattr__(sp, "robot_attachment", att)
        self._robot_t, self._robot = [], []
        return sp, camera

    def _add_knot(self, sp: SmoothingProblem) -> FixedLagState:
        gtsam = self.gtsam
        t, k = float(sp.knots[1]), len(self.t)
        guess = self.problem.motion.transition(t - self.t[-1]) @ self.x[k - 1]
        scale, n_b = None, 0
        if self.offsets is not None:
            n_b = 2 * len(self.problem.keypoints.landmarks)
            if sp.camera_attachment is not None:   # the frame's pixels per metre, at its first guess
                from solvers.numerics.consider import pixels_per_metre

                scale = pixels_per_metre(sp, np.array((self.x[k - 1], guess)))
        rows = SQUARE_ROOT_ROWS + n_b - N_JOINTS if self.config.square_root else _residual_rows(sp)
        interval = IntervalFactor(sp, k, self._window,
                                   None if self._window.compiled is None else IntervalData.of(sp, scale),
                                   self.config.square_root, self.offsets, scale)
        self._window.add(interval)
        model = self._models.get(rows)
        if model is None:
            model = self._models[rows] = gtsam.noiseModel.Unit.Create(rows + N_JOINTS)
        factor = gtsam.CustomFactor(model, [k - 1, k] + ([] if self.offsets is None else [self.offsets]), interval)
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        graph.add(factor)
        remove = self._freeze(graph)
        values.insert(k, guess)
        self.t.append(t)
        stamps = {k: t} if self.offsets is None else {k: t, self.offsets: t}   # the offsets stay in the window
        self.smoother.update(graph, values, stamps, remove)
        self._band.append((k, interval, int(self.smoother.getISAM2Result().getNewFactorsIndices()[0])))
        for _ in range(self.config.extra_iterations):
            self.smoother.update()
        estimate = self.smoother.calculateEstimate()
        reported, passed = self._oldest, []
        while not estimate.exists(self._oldest):   # the window's knots: self._oldest .. k
            self._oldest += 1
            if reported < self._oldest - 1 and self._estimate is not None:
                j = self._oldest - 1
                passed.append((j, self._estimate.atVector(j), self._std.get(j)))
        lag = self._oldest
        self._estimate = estimate
        self.x = {k: estimate.atVector(k), lag: estimate.atVector(lag)}   # what the next guess and the answer use
        self._window.drop_before(lag)
        self.update_times.append(time.perf_counter() - self._start)
        self.update_cpu_times.append(time.thread_time() - self._start_cpu)
        if self.config.marginals:   # the lag's, the next two (which a lag jump passes over), the newest's
            start = time.perf_counter()
            self._std = {j: self.joint_std(j) for j in {lag, min(lag + 1, k), min(lag + 2, k), k}}
            self.marginal_times.append(time.perf_counter() - start)
        x, xl = self.x[k], self.x[lag]
        return FixedLagState(t, x[:N_JOINTS], x[N_JOINTS:], self.t[lag], xl[:N_JOINTS], xl[N_JOINTS:],
                             passed=tuple(passed), q_std_lag=self._std.get(lag), q_std=self._std.get(k))

    def joint_std(self, knot: int) -> np.ndarray:
        """(10,) the marginal standard deviations of a window knot's joint angles, rad."""
        return np.sqrt(np.maximum(np.diag(self.smoother.marginalCovariance(knot))[:N_JOINTS], 0.0))

    def _freeze(self, graph) -> list[int]:
        """Replace the interval factors older than the band by their last linearisation (native
        linear factors, added to ``graph``); returns the iSAM2 indices of the factors to remove."""
        band, gtsam, remove = self.config.relinearize_band, self.gtsam, []
        if band is None:
            return remove
        point = self.smoother.getLinearizationPoint()
        while len(self._band) > band:
            k, interval, index = self._band.pop(0)
            lin = interval.linearisation
            if lin is None or not (point.exists(k - 1) and point.exists(k)):
                continue   # marginalised already: the smoother has removed the factor itself
            X, jacobians, error = lin
            keys = [k - 1, k] + ([] if self.offsets is None else [self.offsets])
            blocks = [a for key, J in zip(keys, jacobians) for a in (key, J)]
            linear = gtsam.JacobianFactor(*blocks, -error, gtsam.noiseModel.Unit.Create(len(error)))
            at = gtsam.Values()
            at.insert(k - 1, X[0])
            at.insert(k, X[1])
            if self.offsets is not None:   # where this linearisation was taken, as the knots'
                at.insert(self.offsets, interval.linearised_offsets)
            graph.add(gtsam.LinearContainerFactor(linear, at))
            remove.append(index)
        return remove

    def window(self) -> dict[int, np.ndarray]:
        """Current estimates of the knots in the window, by knot index."""
        estimate = self.smoother.calculateEstimate()
        return {j: estimate.atVector(j) for j in range(len(self.t)) if estimate.exists(j)}

    def window_std(self) -> dict[int, np.ndarray]:
        """The joint deviations (10,) of the knots in the window, by knot index."""
        return {j: self.joint_std(j) for j in self.window()}

    def keypoint_offsets(self) -> np.ndarray | None:
        """(K, 2) the current estimate of the keypoint offsets, m at the subject (None: not estimated)."""
        if self.offsets is None:
            return None
        return self.smoother.calculateEstimate().atVector(self.offsets).reshape(-1, 2)

    def _offsets_diagnostics(self, offsets: np.ndarray) -> dict:
        """The offsets' estimate (K, 2), their marginal deviations and their prior's, m."""
        out = {"keypoint_offsets_m": offsets.tolist(), "keypoint_offset_std_m": self.config.keypoint_offset_std_m}
        try:
            std = np.sqrt(np.maximum(np.diag(self.smoother.marginalCovariance(self.offsets)), 0.0))
        except RuntimeError:   # a window that ran off (a smoother dropped at a restart) may not factor
            return out
        return out | {"keypoint_offsets_std_m": std.reshape(-1, 2).tolist()}

    def diagnostics(self) -> dict:
        offsets = self.keypoint_offsets()
        return update_times_summary(self.update_times, self.update_cpu_times) | {
            "batched_evaluations": self._window.evaluations, "interval_linearisations": self._window.linearised,
            "compiled": self._window.compiled is not None} | (
            {} if offsets is None else self._offsets_diagnostics(offsets)) | (
            {} if not self.marginal_times else {"marginals_ms_median": 1e3 * float(np.median(self.marginal_times))})


def estimates_offsets(problem: Problem, config: FixedLagConfig) -> bool:
    """Whether the fixed-lag smoother estimates the keypoint offsets: fused, with a prior deviation."""
    return config.keypoint_offset_std_m > 0 and problem.uses_stylus and problem.uses_keypoints


def offsets_prior_mean(problem: Problem, config: FixedLagConfig) -> np.ndarray | None:
    """The offsets' prior mean (2 per keypoint; ``config.keypoint_offsets_prior_m`` or zero),
    None when they are not estimated; ValueError when the given mean has the wrong length."""
    if not estimates_offsets(problem, config):
        return None
    n = 2 * len(problem.keypoints.landmarks)
    if config.keypoint_offsets_prior_m is None:
        return np.zeros(n)
    mean = np.asarray(config.keypoint_offsets_prior_m, dtype=float)
    if mean.shape != (n,):
        raise ValueError(f"keypoint_offsets_prior_m: expected {n} offsets (2 per keypoint of "
                         f"{', '.join(problem.keypoints.landmarks)}), got {mean.size}")
    return mean


def interval_problem(problem: Problem, config: FixedLagConfig) -> Problem:
    """The problem of the fixed-lag smoother's intervals: its motion prior loosened by
    ``config.offsets_motion_psd_scale`` while the offsets are estimated."""
    if not estimates_offsets(problem, config):
        return problem
    from solvers.factor_graph.keypoint_offsets import loosened_problem

    return loosened_problem(problem, config.offsets_motion_psd_scale)


def update_times_summary(wall_s: list[float], cpu_s: list[float]) -> dict:
    """Median, p95 and maximum of updates' wall and CPU times, ms."""
    u, c = np.array(wall_s) * 1e3, np.array(cpu_s) * 1e3
    return {"updates": len(u), "update_ms_median": float(np.median(u)) if len(u) else None,
            "update_ms_p95": float(np.percentile(u, 95)) if len(u) else None,
            "update_ms_max": float(u.max()) if len(u) else None,
            "update_cpu_ms_median": float(np.median(c)) if len(c) else None,
            "update_cpu_ms_p95": float(np.percentile(c, 95)) if len(c) else None}


RESTART_BEYOND_LIMITS_RAD = 0.5
""":class:`OnlineSmoother` restarts when the newest knot has a joint this far beyond its range."""


class OnlineSmoother:
    """The fixed-lag smoother behind the particle filter's online API.

    Feed robot samples and camera frames in time order (:meth:`update_robot`,
    :meth:`update_camera`). The warm-start particle filter (``ParticleFilterConfig.warm_start``)
    runs until ``config.warmup_s`` of camera frames have passed; the fixed-lag smoother then
    starts from its estimate and takes every later observation.

    iSAM2 takes plain Gauss-Newton steps, which nothing rejects: on one simulated session of 24
    (seed 300, S08_d) a step 0.25 s after the start moved the torso's rotation and the shoulder
    by 30-40 deg along the arm's redundancy, the keypoints then too far off for the robust loss
    to pull back, and within 0.15 s the estimate ran hundreds of degrees past the joint ranges
    and stayed wrong for the whole session (29 deg median). iSAM2's Dogleg steps prevent it, at
    twice the update time (7-11 ms on the bench session against 3.3-3.6). So the estimate is
    checked instead: when a joint of the newest knot lies more than
    :data:`RESTART_BEYOND_LIMITS_RAD` beyond its range (no posture the hinge allows), the
    smoother is dropped and the warm-up filter started afresh (:attr:`restarts` records when)."""

    def __init__(self, problem: Problem, config: FixedLagConfig = FixedLagConfig(), seed: int = 0, t0: float = 0.0):
        offsets_prior_mean(problem, config)     # a wrong length refused now, not after the warm-up
        self.problem, self.config, self.seed = problem, config, seed
        self.restarts: list[float] = []
        """Times of the restarts, s."""
        self.previous: list[FixedLagSmoother] = []
        """The smoothers dropped at a restart, oldest first."""
        self.filter = self._filter(float(t0))
        # Built now, so that a first compile on this machine does not stall the frame that ends the warm-up.
        self._rows = FixedLagSmoother.compiled_rows_for(problem, config)
        self.smoother: FixedLagSmoother | None = None
        self._first_frame: float | None = None

    def _filter(self, t0: float):
        from solvers.pf.filter import ParticleFilter, ParticleFilterConfig

        rng = np.random.default_rng(self.seed if not self.restarts else [self.seed, len(self.restarts)])
        return ParticleFilter(self.problem, ParticleFilterConfig.warm_start(), rng, t0)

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
        return parts[-1] | {key: sum(p[key] for p in parts) for key in ("batched_evaluations", "interval_linearisations")} \
            | update_times_summary([u for f in smoothers for u in f.update_times],
                                   [u for f in smoothers for u in f.update_cpu_times]) | out


def diverged(q: np.ndarray) -> bool:
    """Whether the joint angles ``q`` (10,) are not finite or lie more than
    :data:`RESTART_BEYOND_LIMITS_RAD` beyond the joint ranges."""
    q = np.asarray(q, dtype=float)
    return not (np.all(np.isfinite(q)) and np.all(q >= LOWER - RESTART_BEYOND_LIMITS_RAD)
                and np.all(q <= UPPER + RESTART_BEYOND_LIMITS_RAD))


def replay(session, problem: Problem, config: FixedLagConfig = FixedLagConfig(), seed: int = 0,
           progress=None) -> tuple[Estimate, Estimate]:
    """Replay a recorded session online: (lagged, filtered) estimates at the camera frames.

    The lagged estimate of a frame is the smoothed one when the frame reached the lag (frames
    within the last ``lag_s`` take the final window's estimates)."""
    started = time.perf_counter()
    robot, camera = session.robot, session.keypoints
    times, kinds, index = session.observations()
    if len(camera.t) < 2:
        raise ValueError(f"session {session.name}: the online smoother needs at least two camera frames")
    F = len(camera.t)
    # NaN until written: every frame gets a lagged estimate (a zero posture would look like one)
    q_f, v_f, q_l, v_l, s_f, s_l = (np.full((F, N_JOINTS), np.nan) for _ in range(6))
    frame_of_knot: dict[int, int] = {}
    online = OnlineSmoother(problem, config, seed, float(times[0]))
    for step, (t, kind, i) in enumerate(zip(times.tolist(), kinds, index)):
        if kind == 0:
            online.update_robot(t, robot.measurement(i))
            continue
        warming, restarts = online.smoother is None, len(online.restarts)
        s = online.update_camera(t, camera.pixels[i], camera.confidence[i], start=i == F - 2)
        fls = online.smoother
        q_f[i], v_f[i] = s.q, s.qdot
        if s.q_std is not None:
            s_f[i] = s.q_std
        if len(online.restarts) > restarts:
            # The dropped smoother's window ran off with the step that diverged: its frames keep
            # their filtered estimates (each from when it was the newest knot), as does any of its
            # frames that left the window in that step; this one is the new warm-up filter's.
            window = online.previous[-1].window()
            for j, f in frame_of_knot.items():
                if j in window or np.isnan(q_l[f, 0]):
                    q_l[f], v_l[f], s_l[f] = q_f[f], v_f[f], s_f[f]
            q_l[i], v_l[i], s_l[i] = s.q_lag, s.qdot_lag, s.q_std_lag
            # the dropped smoother's knots are gone; a new one may start at this very frame
            frame_of_knot = {0: i} if fls is not None else {}
        elif warming:
            q_l[i], v_l[i], s_l[i] = s.q_lag, s.qdot_lag, s.q_std_lag
            if fls is not None:
                frame_of_knot = {0: i}
        else:
            frame_of_knot[len(fls.t) - 1] = i
            for j, x, std in s.passed + ((bisect.bisect_left(fls.t, s.t_lag), np.r_[s.q_lag, s.qdot_lag], s.q_std_lag),):
                f = frame_of_knot[j]   # (a knot passed over without a marginal: its filtered one, wider)
                q_l[f], v_l[f], s_l[f] = x[:N_JOINTS], x[N_JOINTS:], s_f[f] if std is None else std
        if progress is not None and step % 200 == 0:
            progress(step / len(times))
    fls = online.smoother
    if fls is not None:      # the frames that have not reached the lag: the window's current estimates
        for j, x in fls.window().items():
            q_l[frame_of_knot[j]], v_l[frame_of_knot[j]] = x[:N_JOINTS], x[N_JOINTS:]
        if config.marginals:
            for j, std in fls.window_std().items():
                s_l[frame_of_knot[j]] = std
    smoothers = online.previous + ([fls] if fls is not None else [])
    diagnostics = online.diagnostics() | {"wall_time_s": time.perf_counter() - started,
                                          "knots": sum(len(f.t) for f in smoothers),
                                          "first_knot_s": smoothers[0].t[0], "config": asdict(config), "seed": seed}
    t = camera.t.copy()
    return (Estimate(t, q_l, v_l, s_l if config.marginals else None, None, "fixed-lag", problem.mode, diagnostics),
            Estimate(t, q_f, v_f, s_f if config.marginals else None, None, "fixed-lag-filtered", problem.mode,
                     diagnostics))


def run_fixed_lag(session, problem: Problem, config: FixedLagConfig = FixedLagConfig(), seed: int = 0,
                  progress=None) -> Estimate:
    """The lagged (smoothed at ``lag_s``) estimates of an online replay, one per camera frame."""
    return replay(session, problem, config, seed, progress)[0]

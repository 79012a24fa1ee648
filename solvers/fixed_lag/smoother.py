"""The online factor-graph smoother: GTSAM's IncrementalFixedLagSmoother over the knot chain.

One knot per camera frame. Robot samples are buffered; when a camera frame arrives, one
``gtsam.CustomFactor`` on the previous and the new knot carries the motion residual, every
buffered robot sample (through the GP interpolation of :mod:`graphpose.model.smoothing`), the
frame's keypoints (robust, IRLS-weighted) and the new knot's joint-limit hinge, all evaluated
in one batched call of the shared residuals. iSAM2 updates the window; knots older than the
lag are marginalised. Each update returns the filtered estimate (the newest knot) and the
smoothed estimate at the lag.

Speed: iSAM2 relinearises every factor of the knots whose update exceeds the threshold, one
Python callback each. So the factors share one :class:`solvers.fixed_lag.window_rows.WindowLinearisation`:
the first callback of an iSAM2 pass that finds its factor's knots moved linearises every window
interval whose knots moved, in ONE batched evaluation (all of them sit on the same ``Values``,
iSAM2's linearisation point), and caches each result; the other callbacks of the pass, and any
repeat at the same point, are lookups. That evaluation is, by default, the traced factor types
compiled to C (``FixedLagConfig.compile``), and each linearisation goes to iSAM2 in square-root
form (``FixedLagConfig.square_root``), because iSAM2 re-eliminates the cached linear factors of
the whole affected window at every update and pays per row; neither changes the estimates
beyond round-off. Optionally (``FixedLagConfig.relinearize_band``) the interval factors older
than the newest few are frozen at their last linearisation as native ``LinearContainerFactor``
s, which bounds the Python callbacks per frame (not exact, see there).

Keypoint offsets (``FixedLagConfig.keypoint_offset_std_m``; the ``fixed-lag`` backend's default
in fused mode): the detector's constant per-keypoint offsets are most of what separated the
fixed-lag smoother from the batch smoother, which estimates them. Here they are one more iSAM2
variable on which every frame's factor depends, kept in the window for the whole session, so
that the marginalised frames' information on them stays in the window's prior: an online
version of the batch smoother's joint estimate, under the same loosened motion prior.

The warm-up filter, the restarts and the replay of a recorded session: :mod:`solvers.fixed_lag.online`.
"""

from __future__ import annotations

import time
from array import array
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from graphpose.model.joints import N_JOINTS
from graphpose.model.keypoint_offsets import pixels_per_metre
from graphpose.model.motion import STATE_SIZE
from graphpose.model.observations import STYLUS_RESIDUAL_SIZE, StylusMeasurement
from graphpose.model.problem import Problem
from graphpose.model.smoothing import Attachment, LinearObservations, SmoothingProblem, attach
from solvers.fixed_lag.config import (
    FixedLagConfig,
    FixedLagState,
    estimates_offsets,
    interval_problem,
    offsets_prior_mean,
)
from solvers.fixed_lag.window_rows import SQUARE_ROOT_ROWS, IntervalFactor, WindowLinearisation
from solvers.numerics.gtsam_graphs import load_gtsam
from solvers.numerics.interval_rows import CompiledRows, IntervalData

if TYPE_CHECKING:
    from gtsam.noiseModel import Base as NoiseModel


def residual_rows(sp: SmoothingProblem) -> int:
    """Number of binary residual rows of a one-interval problem (what ``sp.evaluate`` stacks)."""
    rows = STATE_SIZE                                                    # motion
    if sp.problem.motion.velocity_smoothness_std is not None:
        rows += N_JOINTS
    if sp.robot_attachment is not None:
        rows += STYLUS_RESIDUAL_SIZE * len(sp.robot_attachment.interval)
    if sp.camera_attachment is not None:
        rows += 2 * len(sp.problem.require_keypoints().landmarks) * len(sp.camera_attachment.interval)
    if sp.linear is not None and sp.linear_attachment is not None:
        rows += sp.linear.H.shape[0] * len(sp.linear_attachment.interval)
    if sp.config.validity_weight > 0:                                    # one per interval
        rows += 1
    return rows


class FixedLagSmoother:
    """Online smoother: feed robot samples and camera frames in time order."""

    def __init__(self, problem: Problem, config: FixedLagConfig, t0: float, x0: np.ndarray,
                 x0_sqrt_information: np.ndarray | None = None, compiled_rows: CompiledRows | None | str = "build"):
        """``x0``: the first knot's prior mean at ``t0`` (default deviations: the smoothing
        config's ``prior_std``; or give its whitening matrix). ``compiled_rows``: built here per
        ``config.compile`` (``"build"``; the first build on a machine compiles C for tens of
        seconds), or given (from :meth:`compiled_rows_for`; None: the numpy evaluation)."""
        gtsam = self.gtsam = load_gtsam()
        self.problem, self.config = problem, config
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (STATE_SIZE,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 must be a finite state of shape ({STATE_SIZE},)")
        params = gtsam.ISAM2Params()
        params.findUnusedFactorSlots = True     # a removed factor's slot is reused: memory stays the window's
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
                thresholds.insert(("b", np.full(2 * len(problem.require_keypoints().landmarks),
                                                config.offsets_relinearize_threshold_m)))
            params.setRelinearizeThreshold(thresholds)
        params.relinearizeSkip = config.relinearize_skip
        qr = config.factorization == "qr" or (config.factorization == "auto" and not problem.uses_stylus)
        params.setFactorization("QR" if qr else "CHOLESKY")
        params.enablePartialRelinearizationCheck = config.partial_relinearization_check
        self.smoother = gtsam.IncrementalFixedLagSmoother(config.lag_s, params)
        self.t0 = float(t0)
        """The first knot's time, s."""
        self.knots = 1
        """Knots added so far (their indices are 0 .. knots - 1)."""
        self._times = {0: float(t0)}
        """The window's knot times by knot index, s (the marginalised knots' are dropped)."""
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
            assert mean is not None                     # the offsets are estimated
            noise = gtsam.noiseModel.Isotropic.Sigma(len(mean), config.keypoint_offset_std_m)
            graph.add(gtsam.PriorFactorVector(self.offsets, mean, noise))
            values.insert(self.offsets, mean)
            stamps[self.offsets] = float(t0)
        # gtsam's stub keys the stamps by a protocol, which an (invariant) dict[int, float] does not match
        self.smoother.update(graph, values, stamps)  # pyright: ignore[reportArgumentType]
        self.interval_problem = interval_problem(problem, config)
        """The problem of each interval (the motion prior loosened while the offsets are estimated)."""
        if isinstance(compiled_rows, str):
            compiled_rows = self.compiled_rows_for(problem, config)
        self._window = WindowLinearisation(compiled_rows, config.square_root)
        self._oldest = 0
        self._estimate = None
        """iSAM2's estimate after the last update (the passed knots' values)."""
        self._models: dict[int, NoiseModel] = {}
        self._band: list[tuple[int, IntervalFactor, int]] = []
        """(knot, factor, iSAM2 factor index) of the nonlinear interval factors, oldest first."""
        self._robot_t: list[float] = []
        self._robot: list[StylusMeasurement] = []
        self.update_times = array("d")
        """Wall time of each update, s."""
        self.update_cpu_times = array("d")
        """This thread's CPU time of each update, s: on a shared machine, what the update
        would take on a quiet one, less disturbed by the other jobs than the wall time."""
        self.marginal_times = array("d")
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
        if t < self.t_last:
            raise ValueError(f"robot sample at {t} s is older than the last knot at {self.t_last} s")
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
        if not t > self.t_last:
            raise ValueError(f"observation at {t} s is not after the last knot at {self.t_last} s")
        knots = np.array([self.t_last, t])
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
        t, k = float(sp.knots[1]), self.knots
        guess = self.problem.motion.transition(t - self.t_last) @ self.x[k - 1]
        scale, n_b = None, 0
        if self.offsets is not None:
            n_b = 2 * len(self.problem.require_keypoints().landmarks)
            if sp.camera_attachment is not None:   # the frame's pixels per metre, at its first guess
                scale = pixels_per_metre(sp, np.array((self.x[k - 1], guess)))
        rows = SQUARE_ROOT_ROWS + n_b - N_JOINTS if self.config.square_root else residual_rows(sp)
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
        self._times[k] = t
        self.knots += 1
        stamps = {k: t} if self.offsets is None else {k: t, self.offsets: t}   # the offsets stay in the window
        self.smoother.update(graph, values, stamps, remove)  # pyright: ignore[reportArgumentType] (as above)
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
        for j in [j for j in self._times if j < lag]:
            del self._times[j]
        # the marginalised intervals' factors go too (each holds its linearisation): memory stays
        # that of the window, however long the session
        self._band = [entry for entry in self._band if entry[0] - 1 >= lag]
        self.update_times.append(time.perf_counter() - self._start)
        self.update_cpu_times.append(time.thread_time() - self._start_cpu)
        if self.config.marginals:   # the lag's, the next two (which a lag jump passes over), the newest's
            start = time.perf_counter()
            self._std = {j: self.joint_std(j) for j in {lag, min(lag + 1, k), min(lag + 2, k), k}}
            self.marginal_times.append(time.perf_counter() - start)
        x, xl = self.x[k], self.x[lag]
        return FixedLagState(t, x[:N_JOINTS], x[N_JOINTS:], self._times[lag], xl[:N_JOINTS], xl[N_JOINTS:],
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

    @property
    def t_last(self) -> float:
        """The newest knot's time, s."""
        return self._times[self.knots - 1]

    @property
    def lag_knot(self) -> int:
        """The index of the oldest knot in the window (the last update's lag)."""
        return self._oldest

    def held(self) -> dict[str, int]:
        """The sizes of everything this smoother holds that could grow with the knots fed: each
        is the window's, however long the session (iSAM2's factor slots too: a removed factor's
        slot is reused). Not counted: the update timings (one float each, compact arrays: the
        diagnostics' record)."""
        factors = self.smoother.getFactors()
        return {"intervals": len(self._band), "window_factors": len(self._window.factors),
                "knot_times": len(self._times), "estimates": len(self.x), "deviations": len(self._std),
                "noise_models": len(self._models), "robot_buffer": len(self._robot),
                "isam2_values": self.smoother.getLinearizationPoint().size(),
                "isam2_factors": factors.nrFactors(), "isam2_factor_slots": factors.size(),
                "isam2_timestamps": len(self.smoother.timestamps())}

    @property
    def intervals_held(self) -> int:
        """Interval factors this smoother holds (with their linearisations): the window's, not
        the session's."""
        return len(self._band)

    def window(self) -> dict[int, np.ndarray]:
        """Current estimates of the knots in the window, by knot index."""
        estimate = self.smoother.calculateEstimate()
        return {j: estimate.atVector(j) for j in range(self._oldest, self.knots) if estimate.exists(j)}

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
        if self.offsets is None:
            raise ValueError("the keypoint offsets are not estimated by this smoother")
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


def update_times_summary(wall_s: Sequence[float], cpu_s: Sequence[float]) -> dict:
    """Median, p95 and maximum of updates' wall and CPU times, ms."""
    u, c = np.array(wall_s) * 1e3, np.array(cpu_s) * 1e3
    return {"updates": len(u), "update_ms_median": float(np.median(u)) if len(u) else None,
            "update_ms_p95": float(np.percentile(u, 95)) if len(u) else None,
            "update_ms_max": float(u.max()) if len(u) else None,
            "update_cpu_ms_median": float(np.median(c)) if len(c) else None,
            "update_cpu_ms_p95": float(np.percentile(c, 95)) if len(c) else None}

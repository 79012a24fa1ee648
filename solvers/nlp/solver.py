"""The NLP backend: the paper's constrained argmin solved by IPOPT, with hard joint limits.

The problem is the factor graph's (:class:`graphpose.model.smoothing.SmoothingProblem`: same knots,
same Gaussian-process attachment of every robot sample and camera frame, same whitened
residuals, same robust loss on the keypoints, same weak prior on the first knot, same
knot-by-knot refinement of the warm start), but the joint limits are the paper's
``q_min <= q <= q_max`` as IPOPT bounds instead of hinge factors. Every residual type is traced
on CasADi ``SX`` symbols from the shared scalar definitions (:func:`graphpose.model.kinematics.evaluate_chain`,
:mod:`graphpose.model.observations`, :mod:`graphpose.model.motion`) and ``map`` ped over its factors, so the
NLP has exact sparse first derivatives (reverse AD of the objective). The Hessian of the
Lagrangian is the Gauss-Newton matrix ``J^T W J`` (``W`` the robust loss's second derivative
per keypoint, clipped to be positive semi-definite, :func:`robust_row_weights`), assembled
from the mapped per-factor Jacobians in numpy (:func:`gauss_newton_hessian`) and passed as
IPOPT's ``hess_lag``: a Gauss-Newton Hessian was 4x faster than CasADi's exact one of a mapped
graph (/work/shared/MEASUREMENTS.md), and CasADi's own Jacobian of the whole graph 10x slower
than the per-factor one. The session's constants are inputs of the traced functions, so they
are compiled to C once per machine and cached (:attr:`NlpConfig.compile`).

Extra unknowns a factor graph handles awkwardly are decision variables shared by the whole
session: the subject's five segment lengths (the paper's psi, its Eqs. 9-10), with a Gaussian
prior centred on the session's lengths (the stature or CPA estimate) and physiological
bounds; a correction of the camera's extrinsic pose (:attr:`NlpConfig.estimate_camera`); the
detector's constant keypoint offsets (:attr:`NlpConfig.estimate_keypoint_offsets`, the model
of :mod:`solvers.factor_graph.keypoint_offsets`); and the camera-robot time offset
(:attr:`NlpConfig.estimate_time_offset`): the camera frame stamped ``t`` was taken at
``t + tau`` on the robot's clock. Each frame stays attached to one knot interval while
``tau`` moves within a trust region of half a knot interval, its interpolation coefficients
traced as functions of ``tau`` (the cubic extrapolated at most half an interval
beyond); when the solve ends on the trust region's edge the frames are re-attached at the new
``tau`` and the NLP solved again from there, up to ``|tau| <=`` :attr:`NlpConfig.time_offset_bound_s`.

Long sessions are solved in overlapping windows (:attr:`NlpConfig.window_s`); each window keeps
the knots of its core and its margins absorb the boundary effect.

A solve that IPOPT does not report as successful falls back to the warm start, with the
status in the diagnostics and a :class:`NlpWarning`.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import asdict, dataclass, field, replace
from typing import Literal, NamedTuple

import numpy as np

from graphpose.model.estimate import Estimate
from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.kinematics import SEGMENTS, SegmentLengths
from graphpose.model.motion import STATE_SIZE
from graphpose.model.problem import Problem
from graphpose.model.smoothing import (
    Attachment,
    SmoothingConfig,
    SmoothingProblem,
    initial_trajectory,
    interpolation_coefficients,
)
from solvers.numerics.knot_init import KnotRefinement, refine_knots
from solvers.nlp.hessian import gauss_newton_hessian, unknowns_covariance
from solvers.numerics.traced_factors import (
    TracedFactors,
    keypoint_data,
    load_casadi,
    robot_data,
    robust_terms,
)

SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
"""IPOPT return statuses whose solution is kept."""

CAMERA_BOUNDS = (0.5, 0.5)
"""Largest camera correction the NLP may estimate: rotation parameter (rad) and translation (m)
per axis; beyond that the calibration is not spoilt but wrong, and should be redone."""

LENGTH_BOUNDS = (0.75, 1.25)
"""Physiological bounds of each segment length, as fractions of its prior mean: Drillis and
Contini's segment-to-stature ratios vary by about 5-10 % between adults (Winter, *Biomechanics
and Motor Control of Human Movement*, Table 4.1), and statures between 1.50 and 1.92 m cover
the paper's participants; 25 % keeps every plausible adult inside without admitting a collapsed
or doubled segment."""


class NlpWarning(UserWarning):
    """IPOPT did not converge; the warm start is returned instead."""


@dataclass(frozen=True)
class NlpConfig:
    """Settings of the NLP backend."""

    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    """Knots, robust loss and first-knot prior: the factor graph's."""
    estimate_lengths: bool = False
    """Estimate the five segment lengths jointly with the trajectory."""
    length_prior_std: float = 0.05
    """Deviation of the lengths' prior, as a fraction of each prior mean (the session's lengths):
    stature-based regressions of segment lengths are good to about 5 %."""
    estimate_camera: bool = False
    """Estimate a correction of the camera's extrinsic pose jointly with the trajectory: a
    rotation ``a`` (3, rad to first order) and a translation ``d`` (3, m) with
    ``T_camera_world' = (Cay(a / 2), d) T_camera_world`` (``Cay`` the Cayley map,
    :func:`graphpose.model.geometry.cayley_rotation`)."""
    camera_prior_std: tuple[float, float] = (0.05, 0.05)
    """Deviations of the camera correction's zero-mean prior: rotation (rad, about 3 deg) and
    translation (m): an extrinsic calibration that a bumped tripod or a re-placed camera spoils."""
    estimate_time_offset: bool = False
    """Estimate the camera-robot time offset ``tau`` (s), one for the session, jointly with the
    trajectory. Sign: the camera frame stamped ``t`` shows the operator at ``t + tau`` on the
    robot's clock (``tau > 0``: the frames are stamped ``tau`` too early, e.g. stamped when
    the exposure was triggered but taken later)."""
    time_offset_prior_std: float = 0.02
    """Deviation of the time offset's zero-mean prior, s: a camera and a robot stamped by one
    PC's clock but through different drivers (USB capture, exposure, network) differ by tens of
    milliseconds."""
    time_offset_bound_s: float = 0.1
    """Largest ``|tau|`` the NLP estimates, s (three frames at 30 Hz); a larger offset is a
    synchronisation fault to fix at the source."""
    window_s: float | None = 60.0
    """Sessions longer than this are solved in overlapping windows of this length; None: one NLP."""
    overlap_s: float = 4.0
    """Margin on each side of a window's core, s; its knots are solved but not kept."""
    max_iterations: int = 200
    tolerance: float = 1e-6
    """IPOPT's ``tol`` (scaled NLP error)."""
    acceptable_tolerance: float = 1e-4
    """IPOPT's ``acceptable_tol``: after 10 iterations in a row below it (a stall, e.g. on a
    session whose model is wrong: its Gauss-Newton steps then shrink only linearly) the solve
    ends as ``Solved_To_Acceptable_Level``, which is kept."""
    linear_solver: Literal["mumps", "spral"] = "mumps"
    """IPOPT's sparse symmetric solver (the HSL solvers are not shipped with CasADi's IPOPT)."""
    compile: Literal["auto", "jit", "none"] = "auto"
    """Compile the traced residuals and Jacobians to C (``auto``: when a C compiler is found;
    ``jit``: required). The library is cached on disk (``GRAPHPOSE_CACHE`` or
    ``~/.cache/graphpose``) and serves every session, since the session's constants are inputs;
    the first compile takes tens of seconds once per machine. ``none``: CasADi's virtual machine."""
    warm_start: Literal["pf", "smoother"] = "pf"
    """Initialiser when none is given: the particle filter, or the factor graph (itself started
    from the particle filter)."""
    refine_start: KnotRefinement | None = field(default_factory=KnotRefinement)
    """Refine the warm start knot by knot first, as the factor graph does
    (:func:`solvers.numerics.knot_init.refine_knots`); None: start from it as it is."""
    marginals: bool = True
    """Joint-angle deviations (``Estimate.q_std``) from the factor graph's marginals at the optimum."""
    keypoint_offset_std_m: float = 0.0
    """The detector's constant keypoint offsets considered in those deviations, m per image axis
    at the subject (``SmootherConfig.keypoint_offset_std_m``, :mod:`solvers.numerics.consider`); 0 = off.
    With :attr:`estimate_keypoint_offsets`, their zero-mean prior's deviation."""
    estimate_keypoint_offsets: bool = False
    """Fused: estimate the detector's constant keypoint offsets (two per keypoint, m per image
    axis at the subject, :mod:`solvers.factor_graph.keypoint_offsets`' model: the pixel scale held at the warm
    start, then the solve repeated once with it at the solution) jointly with the trajectory and
    the other unknowns, those of the keypoints detected
    in at least :attr:`offsets_min_visible` of the frames (the others stay zero and are
    considered in the deviations). The offsets move the keypoints as the segment lengths do, so
    they matter most with :attr:`estimate_lengths` (``bench/study_nlp_calibration.py``)."""
    offsets_min_visible: float = 0.8
    """:attr:`estimate_keypoint_offsets`: the fraction of frames a keypoint must be detected in
    (``SmootherConfig.offsets_min_visible``)."""
    print_level: int = 0
    """IPOPT's own iteration log (0: silent, 5: one line per iteration)."""
    mu_init: float = 1e-4
    """Initial barrier parameter: small, because the warm start is already near the optimum and
    the default 0.1 would first push every joint away from its limits."""

    def __post_init__(self) -> None:
        if self.smoothing.validity_weight > 0:  # the traced factor types have no validity term
            raise ValueError("the NLP does not use the posture validity prior (smoothing.validity_weight); "
                             "set it to 0 or use the factor-graph smoother")
        if len(self.camera_prior_std) != 2 or not all(s > 0 for s in self.camera_prior_std):
            raise ValueError(f"camera_prior_std must be two positive deviations, got {self.camera_prior_std}")
        if not self.time_offset_prior_std > 0:
            raise ValueError(f"time_offset_prior_std must be positive (s), got {self.time_offset_prior_std}")
        if not (np.isfinite(self.time_offset_bound_s) and self.time_offset_bound_s > 0):
            raise ValueError(f"time_offset_bound_s must be positive and finite (s), got {self.time_offset_bound_s}")
        if not self.length_prior_std > 0:
            raise ValueError(f"length_prior_std must be positive, got {self.length_prior_std}")
        if not (np.isfinite(self.keypoint_offset_std_m) and self.keypoint_offset_std_m >= 0):
            raise ValueError(f"keypoint_offset_std_m must be finite and non-negative, got {self.keypoint_offset_std_m}")
        if self.estimate_keypoint_offsets and not self.keypoint_offset_std_m > 0:
            raise ValueError("estimate_keypoint_offsets needs the offsets' prior deviation keypoint_offset_std_m > 0")
        if not 0 < self.offsets_min_visible <= 1:
            raise ValueError(f"offsets_min_visible must be in (0, 1], got {self.offsets_min_visible}")
        if self.window_s is not None and not self.window_s > 0:
            raise ValueError(f"window_s must be positive or None, got {self.window_s}")
        if not self.overlap_s >= 0:
            raise ValueError(f"overlap_s must be non-negative, got {self.overlap_s}")
        if self.window_s is not None and not self.window_s > 2 * self.overlap_s:
            raise ValueError(f"window_s ({self.window_s}) must exceed twice overlap_s ({self.overlap_s})")
        if self.compile not in ("auto", "jit", "none"):
            raise ValueError(f"compile must be 'auto', 'jit' or 'none', got {self.compile!r}")
        if self.warm_start not in ("pf", "smoother"):
            raise ValueError(f"warm_start must be 'pf' or 'smoother', got {self.warm_start!r}")
        if self.linear_solver not in ("mumps", "spral"):
            raise ValueError(f"linear_solver must be 'mumps' or 'spral', got {self.linear_solver!r}")
        if self.max_iterations < 1 or not self.tolerance > 0 or not self.mu_init > 0 \
                or not self.acceptable_tolerance >= self.tolerance:
            raise ValueError("max_iterations, tolerance and mu_init must be positive, and acceptable_tolerance "
                             "at least tolerance")


@dataclass(frozen=True)
class LengthPrior:
    """Gaussian prior and bounds of the five segment lengths (SEGMENTS order), m."""

    mean: np.ndarray
    std: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @classmethod
    def around(cls, lengths: SegmentLengths, relative_std: float) -> "LengthPrior":
        mean = lengths.as_array()
        return cls(mean, relative_std * mean, LENGTH_BOUNDS[0] * mean, LENGTH_BOUNDS[1] * mean)


@dataclass(frozen=True)
class CameraPrior:
    """Zero-mean Gaussian prior and bounds of the camera correction ``[a (3), d (3)]``."""

    std: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @classmethod
    def of(cls, std: tuple[float, float]) -> "CameraPrior":
        bound = np.repeat(CAMERA_BOUNDS, 3)
        return cls(np.repeat(np.asarray(std, dtype=float), 3), -bound, bound)


@dataclass(frozen=True)
class TimeOffsetPrior:
    """Zero-mean Gaussian prior of the camera time offset, s, and the bounds of one solve."""

    std: float
    lower: float
    upper: float


@dataclass(frozen=True)
class KeypointOffsetsPrior:
    """Zero-mean Gaussian prior and bounds of the keypoint offsets (2 K,), m; the offsets not
    estimated are bounded to zero."""

    std: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @classmethod
    def of(cls, estimated: np.ndarray, std: float, bound_sds: float = 6.0) -> "KeypointOffsetsPrior":
        bound = np.where(np.asarray(estimated, dtype=bool), bound_sds * std, 0.0)
        return cls(np.full(len(bound), float(std)), -bound, bound)

    @property
    def estimated(self) -> np.ndarray:
        return self.upper > self.lower


def _fused(sp: SmoothingProblem) -> bool:
    """Whether ``sp`` has camera frames and the stylus: the keypoint offsets are estimated only
    then (without the stylus they trade freely against the posture)."""
    return sp.camera_attachment is not None and len(sp.camera_attachment.interval) > 0 and sp.problem.uses_stylus


def _offsets_prior(sp: SmoothingProblem, config: "NlpConfig") -> KeypointOffsetsPrior | None:
    """The keypoint offsets' prior when ``config`` estimates them on ``sp`` (fused): those of the
    keypoints detected in at least ``config.offsets_min_visible`` of the frames free."""
    if not (config.estimate_keypoint_offsets and _fused(sp)):
        return None
    from solvers.factor_graph.keypoint_offsets import well_seen

    return KeypointOffsetsPrior.of(well_seen(sp, config.offsets_min_visible), config.keypoint_offset_std_m)


def shifted_camera(sp: SmoothingProblem, offset: float, reach: float = 0.0) -> SmoothingProblem:
    """``sp`` with its camera frames re-attached at their stamps plus ``offset`` (s), the
    instants they show on the robot's clock (:attr:`NlpConfig.estimate_time_offset`).

    Frames whose instant leaves the knots are dropped, and so, with ``reach`` > 0, are frames
    that would move more than half their interval beyond it while the offset moves by up to
    ``reach`` (the extrapolated cubic is only trusted that far); a frame on a knot goes to
    whichever of its two intervals allows that (the end of the earlier one when the later is
    too short). ``sp`` 's camera attachment must hold the frames' times in their intervals
    (:attr:`graphpose.model.smoothing.Attachment.tau`)."""
    att = sp.camera_attachment
    if att is None:
        return sp
    if att.tau is None:
        raise ValueError("the camera attachment has no in-interval times (Attachment.tau); build it with "
                         "graphpose.model.smoothing.attach")
    knots = sp.knots
    eps = 1e-9 * (knots[-1] - knots[0])
    t = np.clip(knots[att.interval] + att.tau + offset, knots[0] - 2 * eps, knots[-1] + 2 * eps)
    k = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(knots) - 2)
    dt = knots[k + 1] - knots[k]
    s = np.clip(t - knots[k], 0.0, dt)

    def reachable(s, dt):
        return (s - reach >= -0.5 * dt - eps) & (s + reach <= 1.5 * dt + eps)

    earlier = ~reachable(s, dt) & (s <= eps) & (k > 0)
    k = np.where(earlier, k - 1, k)
    dt = knots[k + 1] - knots[k]
    s = np.where(earlier, dt, s)
    keep = np.flatnonzero((t >= knots[0] - eps) & (t <= knots[-1] + eps) & reachable(s, dt))
    lam, psi = interpolation_coefficients(s[keep], dt[keep])
    return replace(sp, pixels=sp.pixels[keep], confidence=sp.confidence[keep],
                   camera_attachment=Attachment(k[keep], lam, psi, s[keep]))


def corrected_extrinsics(T_camera_world, correction: np.ndarray):
    """``T_camera_world`` with the correction ``[a, d]`` applied (see :attr:`NlpConfig.estimate_camera`)."""
    from graphpose.model.geometry import Transform, array_from_columns, cayley_rotation

    a, d = np.asarray(correction[:3], dtype=float), np.asarray(correction[3:], dtype=float)
    C = array_from_columns(cayley_rotation(tuple(0.5 * a)))
    return Transform(C @ T_camera_world.rotation, C @ T_camera_world.translation + d)


class NlpSolution(NamedTuple):
    X: np.ndarray
    """(T, 20) knot states."""
    lengths: np.ndarray
    """(5,) segment lengths used or estimated, m."""
    diagnostics: dict
    camera: np.ndarray | None = None
    """(6,) the estimated camera correction ``[a, d]``, when estimated."""
    time_offset: float | None = None
    """The estimated camera time offset, s, when estimated."""
    keypoint_offsets: np.ndarray | None = None
    """(2 K,) the estimated keypoint offsets, m (keypoint ``j // 2``, image axis ``j % 2``), when estimated."""
    keypoint_offsets_estimated: np.ndarray | None = None
    """(2 K,) which of them were free (the others held at zero)."""
    keypoint_offsets_covariance: np.ndarray | None = None
    """The free offsets' Laplace covariance (the trajectory and the other unknowns marginalised)."""


class _Nlp:
    """The CasADi NLP of one smoothing problem: decision variables
    ``[vec(X), lengths?, camera?, keypoint offsets?, time offset?]``.

    The objective is traced through the mapped residual functions (its gradient by reverse AD);
    the Gauss-Newton Hessian ``J^T W J`` comes from the mapped per-factor Jacobians, multiplied
    and summed per knot interval in numpy (:func:`gauss_newton_hessian`): CasADi's own
    Jacobian of the whole mapped graph colours it into hundreds of directions (0.5 s per
    evaluation on a 10 s session) and its sparse ``J^T J`` costs as much again."""

    def __init__(self, sp: SmoothingProblem, lengths: np.ndarray, prior: "LengthPrior | None", types: "TracedFactors",
                 camera_prior: CameraPrior | None = None, camera: np.ndarray | None = None,
                 offset_prior: TimeOffsetPrior | None = None, offset: float = 0.0,
                 keypoint_offsets_prior: KeypointOffsetsPrior | None = None, scale_at: np.ndarray | None = None):
        """``sp`` 's camera frames are attached at their instants with the time offset
        ``offset`` (:func:`shifted_camera`); with ``offset_prior`` the offset is estimated from
        there, each frame kept on its interval. With ``keypoint_offsets_prior`` the keypoint
        offsets are estimated, their pixel scale at the knot states ``scale_at`` (the warm start)."""
        ca = load_casadi()
        started = time.perf_counter()
        T = sp.n_knots
        self.T, self.estimate_lengths, self.estimate_camera = T, prior is not None, camera_prior is not None
        self.estimate_time_offset = offset_prior is not None
        if T < 2:
            raise ValueError("the NLP needs at least two knots")
        if types.estimate_lengths != (prior is not None) or types.estimate_camera != (camera_prior is not None) \
                or types.estimate_time_offset != (offset_prior is not None) \
                or (types.n_keypoint_offsets > 0) != (keypoint_offsets_prior is not None):
            raise ValueError("the traced factors and the priors of the session-wide unknowns disagree")
        n_b = types.n_keypoint_offsets
        self.estimate_keypoint_offsets = n_b > 0
        if n_b and scale_at is None:
            raise ValueError("estimating the keypoint offsets needs the knot states of their pixel scale (scale_at)")
        self.camera0 = np.zeros(6) if camera is None else np.asarray(camera, dtype=float)
        self.offset0 = float(offset)
        n_lengths = len(SEGMENTS) if prior is not None else 0
        n_camera = 6 if camera_prior is not None else 0
        n_w = STATE_SIZE * T + types.n_globals
        w = ca.MX.sym("w", n_w)
        X = ca.reshape(w[:STATE_SIZE * T], STATE_SIZE, T)
        L = w[STATE_SIZE * T:STATE_SIZE * T + n_lengths] if prior is not None else ca.DM(lengths)
        Cam = w[STATE_SIZE * T + n_lengths:STATE_SIZE * T + n_lengths + n_camera] if camera_prior is not None \
            else ca.DM(self.camera0)
        Off = w[-1] if offset_prior is not None else ca.DM(self.offset0)
        first_b = STATE_SIZE * T + n_lengths + n_camera
        self.offsets_at = slice(first_b, first_b + n_b)
        Kp = w[self.offsets_at] if n_b else ca.DM.zeros(types.n_keypoint_inputs, 1)
        blocks = [("motion", np.arange(T - 1), np.diff(sp.knots)[None, :])]
        if sp.robot_attachment is not None and len(sp.robot_attachment.interval):
            blocks.append(("robot", sp.robot_attachment.interval, robot_data(sp.robot_attachment, sp.robot).T))
        if sp.camera_attachment is not None and len(sp.camera_attachment.interval):
            att, where = sp.camera_attachment, None
            if offset_prior is not None:       # the frame's stamp in its interval and the interval's length
                if att.tau is None:
                    raise ValueError("estimating the time offset needs the camera attachment's in-interval times")
                where = np.column_stack([att.tau - self.offset0, np.diff(sp.knots)[att.interval]])
            scale = None
            if n_b:
                from solvers.numerics.consider import pixels_per_metre

                scale = pixels_per_metre(sp, np.asarray(scale_at, dtype=float))
            blocks.append(("keypoint", att.interval, keypoint_data(sp, where, scale).T))
        for name, interval, _ in blocks:
            if np.any(np.diff(interval) < 0):
                raise ValueError(f"{name} observations must be in time order")
        f = 0
        for name, interval, data in blocks:
            args = (X[:, interval.tolist()], X[:, (interval + 1).tolist()], L, Cam, Off, ca.DM(data),
                    ca.DM(types.types[name].values), Kp)
            value = ca.vec(types.residual[name].map(len(interval))(*args))
            if name == "keypoint":
                rho, _ = robust_terms(ca, sp.config.robust, value[0::2] ** 2 + value[1::2] ** 2, sp.config.robust_scale)
                f = f + ca.sum1(rho)
            else:
                f = f + 0.5 * ca.sumsqr(value)
        if sp.prior_mean is not None:
            f = f + 0.5 * ca.sumsqr(ca.mtimes(ca.DM(sp.prior_sqrt_information), X[:, 0] - ca.DM(sp.prior_mean)))
        if prior is not None:
            f = f + 0.5 * ca.sumsqr((L - ca.DM(prior.mean)) / ca.DM(prior.std))
        if camera_prior is not None:
            f = f + 0.5 * ca.sumsqr(Cam / ca.DM(camera_prior.std))
        if n_b:
            f = f + 0.5 * ca.sumsqr(Kp / ca.DM(keypoint_offsets_prior.std))
        if offset_prior is not None:
            f = f + 0.5 * (Off / offset_prior.std) ** 2
        self.compiled = types.compiled
        information = np.diag(np.concatenate([[] if prior is None else 1.0 / prior.std**2,
                                              [] if camera_prior is None else 1.0 / camera_prior.std**2,
                                              [] if not n_b else 1.0 / keypoint_offsets_prior.std**2,
                                              [] if offset_prior is None else [1.0 / offset_prior.std**2]]))
        self.hess_lag = gauss_newton_hessian(sp, types, blocks, lengths, self.camera0, information, self.offset0)
        self.nlp = {"x": w, "f": f}
        lower = np.tile(np.concatenate([LOWER, np.full(N_JOINTS, -np.inf)]), T)
        upper = np.tile(np.concatenate([UPPER, np.full(N_JOINTS, np.inf)]), T)
        if prior is not None:
            lower, upper = np.concatenate([lower, prior.lower]), np.concatenate([upper, prior.upper])
        if camera_prior is not None:
            lower, upper = np.concatenate([lower, camera_prior.lower]), np.concatenate([upper, camera_prior.upper])
        if n_b:
            lower = np.concatenate([lower, keypoint_offsets_prior.lower])
            upper = np.concatenate([upper, keypoint_offsets_prior.upper])
        if offset_prior is not None:
            lower, upper = np.append(lower, offset_prior.lower), np.append(upper, offset_prior.upper)
        self.lower, self.upper = lower, upper
        self.fixed_unknowns = (lower == upper)[STATE_SIZE * T:]
        """Session-wide unknowns held by their bounds (the offsets not estimated)."""
        self.build_s = time.perf_counter() - started

    def solve(self, X0: np.ndarray, lengths0: np.ndarray, config: NlpConfig,
              keypoint_offsets0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
        ca = load_casadi()
        started = time.perf_counter()
        self.camera, self.offset = self.camera0, self.offset0      # unless IPOPT returns better
        self.keypoint_offsets = None
        options = {"hess_lag": self.hess_lag, "print_time": False,
                   "ipopt.print_level": config.print_level, "ipopt.sb": "yes", "ipopt.tol": config.tolerance,
                   "ipopt.max_iter": config.max_iterations, "ipopt.linear_solver": config.linear_solver,
                   "ipopt.mu_init": config.mu_init, "ipopt.mu_strategy": "adaptive", "error_on_fail": False,
                   # IPOPT relaxes every bound by 1e-8 while it works; the answer must honour them.
                   "ipopt.honor_original_bounds": "yes", "ipopt.acceptable_tol": config.acceptable_tolerance,
                   "ipopt.acceptable_iter": 10}
        solver = ca.nlpsol("graphpose_nlp", "ipopt", self.nlp, options)
        setup_s = time.perf_counter() - started
        x0 = np.asarray(X0, dtype=float).copy()
        margin = 1e-6 * (UPPER - LOWER)
        x0[:, :N_JOINTS] = np.clip(x0[:, :N_JOINTS], LOWER + margin, UPPER - margin)
        w0 = np.concatenate([x0.ravel()] + ([np.asarray(lengths0, dtype=float)] if self.estimate_lengths else [])
                            + ([self.camera0] if self.estimate_camera else [])
                            + ([np.clip(np.zeros(self.offsets_at.stop - self.offsets_at.start)
                                        if keypoint_offsets0 is None else keypoint_offsets0,
                                        self.lower[self.offsets_at], self.upper[self.offsets_at])]
                               if self.estimate_keypoint_offsets else [])
                            + ([[np.clip(self.offset0, self.lower[-1], self.upper[-1])]]
                               if self.estimate_time_offset else []))
        started = time.perf_counter()
        try:
            solution = solver(x0=w0, lbx=self.lower, ubx=self.upper)
        except RuntimeError as error:          # an evaluation error inside IPOPT: reported, not raised
            return x0, np.asarray(lengths0, dtype=float), {
                "status": f"error: {str(error).splitlines()[0][:200]}", "iterations": -1, "success": False,
                "final_cost": float("nan"), "build_s": self.build_s, "setup_s": setup_s,
                "solve_s": time.perf_counter() - started}
        solve_s = time.perf_counter() - started
        stats = solver.stats()
        w = np.asarray(solution["x"]).ravel()
        X = w[:STATE_SIZE * self.T].reshape(self.T, STATE_SIZE)
        n_lengths = len(SEGMENTS) if self.estimate_lengths else 0
        lengths = w[STATE_SIZE * self.T:STATE_SIZE * self.T + n_lengths] if self.estimate_lengths \
            else np.asarray(lengths0, dtype=float)
        self.camera = w[STATE_SIZE * self.T + n_lengths:STATE_SIZE * self.T + n_lengths + 6] \
            if self.estimate_camera else self.camera0
        self.offset = float(w[-1]) if self.estimate_time_offset else self.offset0
        self.keypoint_offsets = w[self.offsets_at].copy() if self.estimate_keypoint_offsets else None
        self.solution = w
        status = str(stats.get("return_status", "unknown"))
        return X, lengths, {"status": status, "iterations": int(stats.get("iter_count", -1)),
                            "success": status in SUCCESS, "final_cost": float(solution["f"]),
                            "build_s": self.build_s, "setup_s": setup_s, "solve_s": solve_s}


# Windows, the whole session, the backend.


def windows(knots: np.ndarray, window_s: float | None, overlap_s: float) -> list[tuple[int, int, int, int]]:
    """Overlapping knot windows ``(start, stop, keep_start, keep_stop)`` covering the session:
    each solves knots ``[start, stop)`` and keeps ``[keep_start, keep_stop)``, its core; the
    cores tile the session and every core has ``overlap_s`` of solved margin on each inner side."""
    T = len(knots)
    if window_s is None or knots[-1] - knots[0] <= window_s:
        return [(0, T, 0, T)]
    core = window_s - 2 * overlap_s
    edges = knots[0] + core * np.arange(1, int(np.ceil((knots[-1] - knots[0]) / core)))
    cuts = [0] + np.searchsorted(knots, edges).tolist() + [T]
    cuts = sorted(set(cuts))
    out = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        start = int(np.searchsorted(knots, knots[a] - overlap_s))
        stop = int(np.searchsorted(knots, knots[b - 1] + overlap_s, side="right"))
        out.append((start, max(stop, min(start + 2, T)), a, b))
    return out


def restrict(sp: SmoothingProblem, start: int, stop: int) -> SmoothingProblem:
    """The problem on knots ``[start, stop)``: the observations attached to its intervals
    (:meth:`SmoothingProblem.segment`), no prior."""
    if sp.linear is not None:
        raise ValueError("the NLP backend does not take generic linear observations")
    return replace(sp.segment(start, stop), prior_mean=None, prior_sqrt_information=None)


def solve(sp: SmoothingProblem, X0: np.ndarray, config: NlpConfig = NlpConfig(), progress=None) -> NlpSolution:
    """Solve ``sp`` from the warm start ``X0`` (T, 20), window by window.

    The first window keeps ``sp`` 's prior on the first knot; each later window has the same
    weak prior (``config.smoothing.prior_std``) on its first knot, centred on the previous
    window's solution there. Segment lengths, the camera correction, the keypoint offsets and the
    time offset, when estimated, come from the first window and are then held for the others
    (the time offset by re-attaching their camera frames, :func:`shifted_camera`; the keypoint
    offsets by correcting their detections, :func:`solvers.factor_graph.keypoint_offsets.corrected`). A
    window that IPOPT does not solve keeps its warm start.
    """
    X0 = np.asarray(X0, dtype=float)
    if X0.shape != (sp.n_knots, STATE_SIZE):
        raise ValueError(f"warm start: expected shape ({sp.n_knots}, {STATE_SIZE}), got {X0.shape}")
    if not np.all(np.isfinite(X0)):
        raise ValueError("warm start contains non-finite values")
    body = sp.problem.body
    lengths = body.lengths.as_array()
    has_camera = sp.camera_attachment is not None and len(sp.camera_attachment.interval) > 0
    prior = LengthPrior.around(body.lengths, config.length_prior_std) if config.estimate_lengths else None
    camera_prior = CameraPrior.of(config.camera_prior_std) \
        if config.estimate_camera and sp.camera_attachment is not None else None
    estimate_offset = config.estimate_time_offset and has_camera
    if estimate_offset and sp.camera_attachment.tau is None:
        raise ValueError("estimating the time offset needs the camera attachment's in-interval times "
                         "(graphpose.model.smoothing.attach sets them)")
    offsets_prior = _offsets_prior(sp, config)
    camera, offset, unknowns_std, offset_solves, keypoint_offsets = np.zeros(6), 0.0, None, 0, None
    unknowns_cov = offsets_cov = lengths_considered = None
    X = X0.copy()
    reports = []
    plan = windows(sp.knots, config.window_s, config.overlap_s)
    started = time.perf_counter()
    first = (prior is not None, camera_prior is not None, estimate_offset, offsets_prior is not None)
    none = (False, False, False, False)
    traced = {first: TracedFactors.of(sp.problem, sp.config, first[0], config.compile, first[1], first[2],
                                      first[3])}
    if len(plan) > 1 and first != none:
        traced[none] = TracedFactors.of(sp.problem, sp.config, False, config.compile)
    trace_s = time.perf_counter() - started
    held = sp                          # the problem the later windows see (frames at the estimated offset)
    for number, (start, stop, keep_start, keep_stop) in enumerate(plan):
        unknowns = first if number == 0 else none

        def window(at: SmoothingProblem) -> SmoothingProblem:
            part = restrict(at, start, stop)
            if start == 0 and sp.prior_mean is not None:
                return part.with_prior(sp.prior_mean, sp.prior_sqrt_information)
            return part.with_prior(X[start]) if start > 0 else part

        offsets = offsets_prior if unknowns[3] else None
        if unknowns[2]:
            Xw, Lw, report, nlp, offset_solves = _solve_with_offset(window, sp, X[start:stop], lengths, prior,
                                                                  camera_prior, traced[unknowns], config, offsets)
        else:
            def solved(scale_at, X_start, lengths_start, camera_start, offsets_start=None):
                nlp = _Nlp(window(held), lengths, prior if unknowns[0] else None, traced[unknowns],
                           camera_prior if unknowns[1] else None, camera_start, keypoint_offsets_prior=offsets,
                           scale_at=scale_at)
                return nlp, *nlp.solve(X_start, lengths_start, config, offsets_start)

            nlp, Xw, Lw, report = solved(X[start:stop], X[start:stop], lengths, camera)
            if offsets is not None and report["success"]:
                # The offsets' pixel scale at the solution, solved once more from there: the
                # optimum of :mod:`solvers.factor_graph.keypoint_offsets`' model (scale at the estimate).
                again, Xa, La, second = solved(Xw, Xw, Lw, nlp.camera, nlp.keypoint_offsets)
                if second["success"]:
                    totals = {key: report[key] + second[key] for key in ("iterations", "build_s", "setup_s",
                                                                         "solve_s")}
                    nlp, Xw, Lw, report = again, Xa, La, second | totals | {"scale_solves": 2}
        report |= {"window": number, "t_start": float(sp.knots[start]), "t_stop": float(sp.knots[stop - 1]),
                   "knots": stop - start, "compiled": nlp.compiled}
        if report["success"]:
            X[keep_start:keep_stop] = Xw[keep_start - start:keep_stop - start]
            if keep_stop < stop:     # the next window starts from this one's margin
                X[keep_stop:stop] = Xw[keep_stop - start:]
            if number == 0:
                lengths, camera, offset, keypoint_offsets = Lw, nlp.camera, nlp.offset, nlp.keypoint_offsets
                if estimate_offset:
                    held = shifted_camera(sp, offset)
                if keypoint_offsets is not None and len(plan) > 1:
                    from solvers.factor_graph.keypoint_offsets import corrected

                    held = corrected(held, X, keypoint_offsets)
                if first != none:
                    try:
                        unknowns_cov = unknowns_covariance(nlp.hess_lag.blocks(nlp.solution), nlp.fixed_unknowns)
                        unknowns_std = np.sqrt(np.diag(unknowns_cov))
                    except np.linalg.LinAlgError:
                        unknowns_cov = unknowns_std = None
                if prior is not None and offsets_prior is None and config.keypoint_offset_std_m > 0 \
                        and _fused(sp) and camera_prior is None and not estimate_offset:
                    try:
                        lengths_considered = np.sqrt(np.diag(lengths_covariance_considering_offsets(
                            window(held), Xw, Lw, config)))
                    except np.linalg.LinAlgError:
                        pass
        else:
            warnings.warn(f"NLP window {number} ({report['t_start']:.2f}-{report['t_stop']:.2f} s): IPOPT "
                          f"returned {report['status']}; keeping the warm start there", NlpWarning, stacklevel=2)
        reports.append(report)
        if progress is not None:
            progress((number + 1) / len(plan))
    diagnostics = {
        "status": "Solve_Succeeded" if all(r["success"] for r in reports) else "failed windows kept their warm start",
        "windows": reports, "iterations": int(sum(max(r["iterations"], 0) for r in reports)),
        "failed_windows": [r["window"] for r in reports if not r["success"]],
        "trace_compile_s": trace_s,
        "build_s": float(sum(r["build_s"] for r in reports)),
        "solve_s": float(sum(r["setup_s"] + r["solve_s"] for r in reports)),
        "active_bounds": int(np.sum(np.isclose(X[:, :N_JOINTS], LOWER, atol=1e-6, rtol=0)
                                    | np.isclose(X[:, :N_JOINTS], UPPER, atol=1e-6, rtol=0))),
        "within_limits": bool(np.all((X[:, :N_JOINTS] >= LOWER - 1e-9) & (X[:, :N_JOINTS] <= UPPER + 1e-9))),
    }
    n_lengths = len(SEGMENTS) if prior is not None else 0
    if prior is not None:
        diagnostics["segment_lengths_m"] = dict(zip(SEGMENTS, map(float, lengths)))
        diagnostics["segment_lengths_prior_m"] = dict(zip(SEGMENTS, map(float, prior.mean)))
        if unknowns_std is not None:
            diagnostics["segment_lengths_std_m"] = dict(zip(SEGMENTS, map(float, unknowns_std[:n_lengths])))
        if lengths_considered is not None:     # the reported sd, the one without kept beside it
            diagnostics["segment_lengths_std_white_m"] = diagnostics.get("segment_lengths_std_m")
            diagnostics["segment_lengths_std_m"] = dict(zip(SEGMENTS, map(float, lengths_considered)))
            diagnostics["segment_lengths_offsets_considered_m"] = config.keypoint_offset_std_m
        diagnostics["lengths_estimated"] = bool(reports[0]["success"])
    if camera_prior is not None:
        from graphpose.model.geometry import (
            array_from_columns,
            cayley_rotation,
            rotvec_from_rotation,
        )

        rotation = rotvec_from_rotation(array_from_columns(cayley_rotation(tuple(0.5 * camera[:3]))))
        diagnostics["camera_correction"] = {
            "rotation_vector_deg": np.rad2deg(rotation).tolist(),
            "angle_deg": float(np.rad2deg(np.linalg.norm(rotation))),
            "translation_m": camera[3:].tolist(), "estimated": bool(reports[0]["success"])}
        if unknowns_std is not None:     # first order: the parameter a is the rotation vector
            std = unknowns_std[n_lengths:n_lengths + 6]
            diagnostics["camera_correction"] |= {"rotation_std_deg": np.rad2deg(std[:3]).tolist(),
                                                 "translation_std_m": std[3:].tolist()}
    if estimate_offset:
        diagnostics["time_offset"] = {
            "offset_s": float(offset), "estimated": bool(reports[0]["success"]),
            "prior_std_s": config.time_offset_prior_std, "bound_s": config.time_offset_bound_s,
            "solves": offset_solves, "frames": int(len(held.camera_attachment.interval)),
            "convention": "the camera frame stamped t was taken at t + offset_s on the robot's clock"}
        if unknowns_std is not None:
            diagnostics["time_offset"]["std_s"] = float(unknowns_std[-1])
    if offsets_prior is not None:
        K = len(offsets_prior.std) // 2
        estimated = offsets_prior.estimated
        b = np.zeros(2 * K) if keypoint_offsets is None else keypoint_offsets
        diagnostics |= {"keypoint_offsets_m": b.reshape(K, 2).tolist(),
                        "keypoint_offsets_estimated": estimated[::2].tolist(),
                        "keypoint_offset_std_m": config.keypoint_offset_std_m}
        if unknowns_std is not None:
            at = n_lengths + (6 if camera_prior is not None else 0)
            std = np.where(estimated, unknowns_std[at:at + 2 * K], config.keypoint_offset_std_m)
            diagnostics["keypoint_offsets_std_m"] = std.reshape(K, 2).tolist()
            offsets_cov = unknowns_cov[at:at + 2 * K, at:at + 2 * K][np.ix_(estimated, estimated)]
    return NlpSolution(X, lengths, diagnostics, camera if camera_prior is not None else None,
                       float(offset) if estimate_offset else None, keypoint_offsets,
                       None if offsets_prior is None else offsets_prior.estimated, offsets_cov)


def unknowns_covariance_at(sp: SmoothingProblem, X: np.ndarray, config: NlpConfig,
                           keypoint_offsets: np.ndarray | None = None,
                           lengths: np.ndarray | None = None) -> np.ndarray:
    """The Gauss-Newton (Laplace) covariance of the session-wide unknowns ``config`` estimates
    (lengths, keypoint offsets; ``[lengths?, keypoint offsets?]``, in :func:`solve` 's order) at
    the knot states ``X`` and the segment ``lengths`` (default ``sp`` 's own, also the prior's
    centre), with the offsets at ``keypoint_offsets`` (default zero): their priors'
    information plus what the whole session's residuals carry
    once the trajectory is marginalised. At the simulated truth, with the lengths' prior centred
    there, it is the Bayesian Cramer-Rao bound of the linearised, Gaussian model: the spread of
    an efficient estimator of these data (``bench/study_nlp_calibration.py --bound``). Raises ``numpy.linalg.LinAlgError`` when the
    information is singular."""
    if config.estimate_camera or config.estimate_time_offset:
        raise ValueError("unknowns_covariance_at covers the lengths and the keypoint offsets only")
    X = np.asarray(X, dtype=float)
    if X.shape != (sp.n_knots, STATE_SIZE):
        raise ValueError(f"X: expected shape ({sp.n_knots}, {STATE_SIZE}), got {X.shape}")
    body = sp.problem.body
    lengths = body.lengths.as_array() if lengths is None else np.asarray(lengths, dtype=float)
    prior = LengthPrior.around(body.lengths, config.length_prior_std) if config.estimate_lengths else None
    offsets_prior = _offsets_prior(sp, config)
    if prior is None and offsets_prior is None:
        raise ValueError("config estimates neither the lengths nor the keypoint offsets")
    traced = TracedFactors.of(sp.problem, sp.config, prior is not None, config.compile,
                              estimate_keypoint_offsets=offsets_prior is not None)
    nlp = _Nlp(sp, lengths, prior, traced, keypoint_offsets_prior=offsets_prior, scale_at=X)
    parts = [X.ravel()] + ([lengths] if prior is not None else [])
    if offsets_prior is not None:
        K2 = len(offsets_prior.std)
        parts.append(np.zeros(K2) if keypoint_offsets is None else np.asarray(keypoint_offsets, dtype=float))
    return unknowns_covariance(nlp.hess_lag.blocks(np.concatenate(parts)), nlp.fixed_unknowns)


def lengths_offset_sensitivity(sp: SmoothingProblem, X: np.ndarray, lengths: np.ndarray,
                               config: NlpConfig) -> tuple[np.ndarray, np.ndarray]:
    """At the optimum ``(X, lengths)`` of the lengths estimated without the detector's keypoint
    offsets: their covariance given the offsets (5, 5) and ``A`` (5, 2 K), the lengths' shift
    per metre of each offset of the detector (its detections moved by it: ``S_LL^-1 S_Lb``, ``b``
    the model's correction of the detections), from the Schur complement ``S`` over
    ``[lengths, offsets]`` of the trajectory (:func:`unknowns_covariance_at`, without the
    offsets' prior). Offsets of keypoints never detected get zero columns."""
    sigma = max(config.keypoint_offset_std_m, 1e-3)     # a prior to take off again: any scale serves
    both = replace(config, estimate_lengths=True, estimate_keypoint_offsets=True, offsets_min_visible=1e-9,
                   keypoint_offset_std_m=sigma)
    n = len(SEGMENTS)
    full = unknowns_covariance_at(sp, X, both, lengths=lengths)
    free = np.concatenate([np.ones(n, dtype=bool), np.diag(full)[n:] > 0])
    information = np.linalg.inv(full[np.ix_(free, free)])
    information[n:, n:] -= np.eye(len(information) - n) / sigma**2            # the offsets not estimated
    conditional = np.linalg.inv(information[:n, :n])
    A = np.zeros((n, len(free) - n))
    A[:, free[n:]] = conditional @ information[:n, n:]
    return conditional, A


def lengths_covariance_considering_offsets(sp: SmoothingProblem, X: np.ndarray, lengths: np.ndarray,
                                           config: NlpConfig) -> np.ndarray:
    """(5, 5) the estimated lengths' covariance at the optimum ``(X, lengths)`` with the
    detector's constant keypoint offsets (deviation ``config.keypoint_offset_std_m``, not
    estimated) considered: ``C + sigma^2 A A^T`` from :func:`lengths_offset_sensitivity`. The
    offsets move the keypoints as the lengths do; leaving them out made the reported sd
    0.1-0.4 cm against errors up to 3.4 cm (``bench/study_nlp_calibration.py``)."""
    conditional, A = lengths_offset_sensitivity(sp, X, lengths, config)
    return conditional + config.keypoint_offset_std_m**2 * A @ A.T


def _solve_with_offset(window, sp: SmoothingProblem, X0: np.ndarray, lengths: np.ndarray,
                       prior: LengthPrior | None, camera_prior: CameraPrior | None, traced: TracedFactors,
                       config: NlpConfig, keypoint_offsets_prior: KeypointOffsetsPrior | None = None):
    """The first window's NLP with the time offset estimated: each solve keeps every camera
    frame on the interval of its instant at the current offset ``ref`` and lets the offset move
    within ``ref +- r`` (``r`` half the window's median knot interval, so the interpolation's
    cubic is never extrapolated more than half an interval); a solve that ends on that trust
    region's edge is repeated with the frames re-attached there. ``window(problem)`` restricts a
    problem to the window. Returns the last solve's ``(X, lengths, report, nlp)`` and the
    number of solves; the report's iterations and times are summed over the solves."""
    bound = config.time_offset_bound_s
    reach = 0.5 * float(np.median(np.diff(window(sp).knots)))
    ref, camera, offsets0 = 0.0, np.zeros(6), None
    # With the keypoint offsets estimated, a solve that ends inside the trust region is repeated
    # once with their pixel scale at its solution (as :func:`solve` does without a time offset).
    rescaled = keypoint_offsets_prior is None
    totals = {"iterations": 0, "build_s": 0.0, "setup_s": 0.0, "solve_s": 0.0}
    for solves in range(1, int(np.ceil(2 * bound / reach)) + 4):
        offset_prior = TimeOffsetPrior(config.time_offset_prior_std, max(-bound, ref - reach), min(bound, ref + reach))
        nlp = _Nlp(window(shifted_camera(sp, ref, reach)), lengths, prior, traced, camera_prior, camera,
                   offset_prior, ref, keypoint_offsets_prior, X0)
        Xw, Lw, report = nlp.solve(X0, lengths, config, offsets0)
        for key in totals:
            totals[key] += max(report[key], 0)
        if not report["success"]:
            break
        tau, edge = nlp.offset, 1e-3 * reach
        on_edge = (tau - offset_prior.lower < edge and offset_prior.lower > -bound) \
            or (offset_prior.upper - tau < edge and offset_prior.upper < bound)
        if not on_edge:
            if rescaled:
                break
            rescaled = True
        # Re-attach at the new offset and start from this solve's trajectory and unknowns.
        ref, X0, lengths, camera, offsets0 = tau, Xw, Lw, nlp.camera, nlp.keypoint_offsets
    return Xw, Lw, report | totals | {"time_offset_solves": solves}, nlp, solves


def run_nlp(session, problem: Problem, config: NlpConfig = NlpConfig(), seed: int = 0, progress=None,
            initial: Estimate | None = None) -> Estimate:
    """Solve a recorded session's NLP; one estimate per knot (default: the camera frames).

    ``initial`` is the warm start; by default the particle filter
    (``ParticleFilterConfig.warm_start()``, ``seed``) is run first and its posterior mean used,
    or the factor-graph smoother when ``config.warm_start == "smoother"``.
    """
    started = time.perf_counter()
    sp = SmoothingProblem.from_session(session, problem, config.smoothing)
    warm_s = 0.0
    if initial is None:
        warm_start = time.perf_counter()
        share = None if progress is None else (lambda f: progress(0.7 * f))
        if config.warm_start == "smoother":
            from solvers.factor_graph.smoother import SmootherConfig, run_smoother

            initial = run_smoother(session, problem, SmootherConfig(smoothing=config.smoothing, marginals=False),
                                   seed, share)
        else:
            from solvers.pf.filter import (
                ParticleFilterConfig,
                run_particle_filter,
            )

            initial = run_particle_filter(session, problem, ParticleFilterConfig.warm_start(), seed, share)
        warm_s = time.perf_counter() - warm_start
    start_q = initial.mean if initial.mean is not None else initial.q
    qdot = initial.qdot if initial.backend in ("smoother", "nlp") else None
    X0 = initial_trajectory(sp.knots, initial.t, start_q, qdot)
    refinement = {}
    if config.refine_start is not None and qdot is None:      # a smoother's optimum needs no refining
        refine_started = time.perf_counter()
        X0, refinement = refine_knots(sp, X0, config.refine_start)
        refinement["refine_s"] = time.perf_counter() - refine_started
    sp = sp.with_prior(X0[0])
    solution = solve(sp, X0, config, None if progress is None else (lambda f: progress(0.7 + 0.3 * f)))
    X, diagnostics = solution.X, solution.diagnostics
    q_std = None
    if solution.camera is not None:
        corrected = corrected_extrinsics(problem.keypoints.camera.T_camera_world, solution.camera)
        diagnostics["camera_correction"]["T_camera_world"] = {"rotation": corrected.rotation.tolist(),
                                                              "translation_m": corrected.translation.tolist()}
    if config.marginals:
        q_std = _marginal_std(sp, X, solution.lengths, solution.camera, solution.time_offset,
                              config.keypoint_offset_std_m, solution)
    diagnostics |= refinement | {"warm_start": initial.backend or "given", "warm_start_s": warm_s, "knots": sp.n_knots,
                    "wall_time_s": time.perf_counter() - started, "config": asdict(config), "seed": seed}
    return Estimate(sp.knots.copy(), X[:, :N_JOINTS], X[:, N_JOINTS:], q_std, None, "nlp", problem.mode, diagnostics)


def _marginal_std(sp: SmoothingProblem, X: np.ndarray, lengths: np.ndarray,
                  camera: np.ndarray | None = None, offset: float | None = None,
                  keypoint_offset_std_m: float = 0.0, solution: NlpSolution | None = None) -> np.ndarray | None:
    """Joint-angle deviations from the factor graph's marginals at the NLP's optimum (given the
    lengths, the camera correction and the time offset: their own uncertainty is not
    propagated; with the detector's keypoint offsets considered as the smoother's, see
    :attr:`NlpConfig.keypoint_offset_std_m`; when ``solution`` holds estimated offsets, the
    detections corrected by them, their remaining uncertainty propagated and the others'
    considered); None when they cannot be computed."""
    from solvers.factor_graph.smoother import marginal_covariances

    problem = sp.problem
    if not np.allclose(lengths, problem.body.lengths.as_array()):
        problem = replace(problem, body=replace(problem.body, lengths=SegmentLengths(*map(float, lengths))))
    if camera is not None:
        sensor = problem.keypoints
        T = corrected_extrinsics(sensor.camera.T_camera_world, camera)
        problem = replace(problem, keypoints=replace(sensor, camera=sensor.camera.with_extrinsics(T)))
    if problem is not sp.problem:
        sp = replace(sp, problem=problem)
    if offset is not None:
        sp = shifted_camera(sp, offset)
    estimated = None if solution is None else solution.keypoint_offsets_estimated
    if solution is not None and solution.keypoint_offsets is not None:
        from solvers.factor_graph.keypoint_offsets import corrected

        sp = corrected(sp, X, solution.keypoint_offsets)
    try:
        ev = sp.evaluate(X)
        P = marginal_covariances(sp, ev)
        if keypoint_offset_std_m > 0:
            from solvers.numerics.consider import offset_sensitivities, with_offsets_estimated
            from solvers.factor_graph.smoother import _NormalEquations

            D, B, _ = _NormalEquations(sp).build(ev)
            S = offset_sensitivities(sp, X, D, B)
            covariance = None if solution is None else solution.keypoint_offsets_covariance
            P = with_offsets_estimated(P, S, np.zeros(len(S), dtype=bool) if estimated is None else estimated,
                                       covariance, keypoint_offset_std_m)
    except (RuntimeError, np.linalg.LinAlgError, ValueError):
        return None
    return np.sqrt(np.maximum(np.diagonal(P, axis1=1, axis2=2)[:, :N_JOINTS], 0.0))


__all__ = ["CAMERA_BOUNDS", "CameraPrior", "corrected_extrinsics", "KeypointOffsetsPrior", "LENGTH_BOUNDS",
           "LengthPrior", "NlpConfig", "NlpSolution", "NlpWarning", "SUCCESS", "TimeOffsetPrior",
           "lengths_covariance_considering_offsets", "lengths_offset_sensitivity", "restrict", "run_nlp",
           "shifted_camera", "solve", "unknowns_covariance_at", "windows"]

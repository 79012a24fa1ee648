"""The NLP backend's settings and the priors and bounds of its session-wide unknowns."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from graphpose.model.keypoint_offsets import well_seen
from graphpose.model.kinematics import SegmentLengths
from graphpose.model.smoothing import SmoothingConfig, SmoothingProblem
from solvers.numerics.knot_init import KnotRefinement
from solvers.protocol import check_fields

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
        if not (np.isfinite(self.time_offset_bound_s) and self.time_offset_bound_s > 0):
            raise ValueError(f"time_offset_bound_s must be positive and finite (s), got {self.time_offset_bound_s}")
        check_fields(self, positive=("time_offset_prior_std", "length_prior_std", "window_s", "tolerance", "mu_init"),
                     non_negative=("overlap_s",), finite_non_negative=("keypoint_offset_std_m",),
                     at_least={"max_iterations": 1}, within={"offsets_min_visible": "(0, 1]"},
                     choices={"compile": ("auto", "jit", "none"), "warm_start": ("pf", "smoother"),
                              "linear_solver": ("mumps", "spral")}, optional=("window_s",))
        if self.estimate_keypoint_offsets and not self.keypoint_offset_std_m > 0:
            raise ValueError("estimate_keypoint_offsets needs the offsets' prior deviation keypoint_offset_std_m > 0")
        if self.window_s is not None and not self.window_s > 2 * self.overlap_s:
            raise ValueError(f"window_s ({self.window_s}) must exceed twice overlap_s ({self.overlap_s})")
        if not self.acceptable_tolerance >= self.tolerance:
            raise ValueError(f"acceptable_tolerance must be at least tolerance ({self.tolerance}), "
                             f"got {self.acceptable_tolerance}")


@dataclass(frozen=True)
class LengthPrior:
    """Gaussian prior and bounds of the five segment lengths (SEGMENTS order), m."""

    mean: np.ndarray
    std: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @classmethod
    def around(cls, lengths: SegmentLengths, relative_std: float) -> LengthPrior:
        mean = lengths.as_array()
        return cls(mean, relative_std * mean, LENGTH_BOUNDS[0] * mean, LENGTH_BOUNDS[1] * mean)


@dataclass(frozen=True)
class CameraPrior:
    """Zero-mean Gaussian prior and bounds of the camera correction ``[a (3), d (3)]``."""

    std: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @classmethod
    def of(cls, std: tuple[float, float]) -> CameraPrior:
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
    def of(cls, estimated: np.ndarray, std: float, bound_sds: float = 6.0) -> KeypointOffsetsPrior:
        bound = np.where(np.asarray(estimated, dtype=bool), bound_sds * std, 0.0)
        return cls(np.full(len(bound), float(std)), -bound, bound)

    @property
    def estimated(self) -> np.ndarray:
        return self.upper > self.lower



def fused(sp: SmoothingProblem) -> bool:
    """Whether ``sp`` has camera frames and the stylus: the keypoint offsets are estimated only
    then (without the stylus they trade freely against the posture)."""
    return sp.camera_attachment is not None and len(sp.camera_attachment.interval) > 0 and sp.problem.uses_stylus


def estimated_offsets_prior(sp: SmoothingProblem, config: NlpConfig) -> KeypointOffsetsPrior | None:
    """The keypoint offsets' prior when ``config`` estimates them on ``sp`` (fused): those of the
    keypoints detected in at least ``config.offsets_min_visible`` of the frames free."""
    if not (config.estimate_keypoint_offsets and fused(sp)):
        return None
    return KeypointOffsetsPrior.of(well_seen(sp, config.offsets_min_visible), config.keypoint_offset_std_m)


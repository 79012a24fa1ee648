"""The batch smoother's settings."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from graphpose.model.smoothing import SmoothingConfig
from solvers.numerics.knot_init import KnotRefinement


@dataclass(frozen=True)
class SmootherConfig:
    """Settings of the batch smoother."""

    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    max_iterations: int = 50
    """Accepted plus rejected LM steps."""
    relative_tolerance: float = 1e-6
    """Converged when an accepted step lowers the cost by less than this fraction."""
    step_tolerance: float = 1e-6
    """... or moves no state entry by more than this (rad, rad/s)."""
    initial_lambda: float = 10.0
    """Damping of the first step (``lambda I``), the one that took the fewest steps from the
    particle filter's start on the bench sessions; the optimum does not depend on it."""
    max_lambda: float = 1e8
    marginals: bool = True
    """Compute the per-knot marginal covariances (``Estimate.q_std``)."""
    keypoint_offset_std_m: float = 0.0
    """Consider the detector's constant per-keypoint offsets in the marginals
    (:mod:`solvers.numerics.consider`): their deviation per image axis at the subject, m
    (:mod:`graphpose.model.keypoint_offsets`); 0 = off (the marginals assume white detection
    errors). In fused mode :func:`solvers.factor_graph.smoother.run_smoother` estimates them
    instead (``estimate_keypoint_offsets``), with this as their prior deviation."""
    estimate_keypoint_offsets: bool = True
    """Fused, with ``keypoint_offset_std_m > 0``: estimate the offsets jointly with the trajectory
    (:mod:`solvers.factor_graph.keypoint_offsets`), the motion prior loosened by
    ``offsets_motion_psd_scale``."""
    offsets_motion_psd_scale: float = 100.0
    """The motion prior's spectral density x this while the offsets are estimated (see
    :func:`graphpose.model.keypoint_offsets.loosened`: the paper's prior moved the posture to
    configurations it prefers and let the offsets absorb the difference)."""
    motion_psd: Literal["prior", "em"] = "prior"
    """The motion prior's spectral density: the problem's (``"prior"``), or estimated per joint
    from the session itself (``"em"``, :mod:`solvers.factor_graph.motion_em`: expectation-
    maximisation over the smoother's own Laplace posterior, started from the problem's)."""
    motion_em_iterations: int = 12
    """At most this many EM steps (each a warm-started LM and one M-step)."""
    motion_em_tolerance: float = 0.1
    """EM stops when no joint's spectral density changes by more than this fraction."""
    motion_psd_range: tuple[float, float] = (1e-2, 1e5)
    """The estimated spectral density stays within these multiples of the problem's."""
    offsets_min_visible: float = 0.8
    """Only the offsets of keypoints detected in at least this fraction of the camera frames are
    estimated; the others stay at zero, considered in the deviations (a keypoint hidden most of
    the session, as the elbow behind the occluder, had its offset estimated far off)."""
    offsets_start_tolerance: float | None = 1e-2
    """Before the joint LM, smooth with the offsets at zero under the paper's prior until a step
    lowers the cost by less than this fraction, and start the joint LM there (at that LM's
    damping); None: the joint LM from the start itself. The loosened prior holds badly started
    knots more weakly, and from the refined particle filter's start the joint LM crawled; from
    this start it takes fewer iterations to the same optimum
    (see :mod:`solvers.factor_graph.keypoint_offsets`)."""
    linear_solver: Literal["numpy", "gtsam"] = "numpy"
    """``"numpy"``: the block-tridiagonal normal equations built in numpy and solved by block
    cyclic reduction (:func:`solvers.numerics.block_tridiagonal.block_tridiagonal_solve`);
    ``"gtsam"``: one JacobianFactor per interval eliminated by ``GaussianFactorGraph.optimize``
    (the first implementation)."""
    min_lambda_factor: float = 1.0 / 3.0
    """Nielsen's schedule: the largest decrease of lambda after one step (his 1/3; a faster
    decrease, and Marquardt's ``lambda diag(H)`` damping, took more steps)."""
    damping: Literal["nielsen", "tenfold"] = "nielsen"
    """``"nielsen"``: lambda scaled by ``max(min_lambda_factor, 1 - (2 rho - 1)^3)`` after an accepted step
    (``rho``: actual over predicted decrease), by ``nu`` (doubling) after a rejected one;
    ``"tenfold"``: lambda / 10 on acceptance, x 10 on rejection."""

    refine_start: KnotRefinement | None = field(default_factory=KnotRefinement)
    """Refine the start knot by knot before LM (:mod:`solvers.numerics.knot_init`); None: start
    from the given estimate itself. From the particle filter's estimate it saves LM iterations,
    the more the longer the session."""

    compile: Literal["auto", "jit", "none"] = "auto"
    """Evaluate the robot samples' and camera frames' rows through the traced factor types
    compiled to C (:class:`solvers.numerics.mapped_factors.CompiledObservationRows`; ``auto``:
    when a C compiler is found, ``jit``: required) instead of the numpy functions (``none``).
    The same scalar definitions, so the same rows to round-off, in a fraction of the time."""

    def __post_init__(self) -> None:
        if self.compile not in ("auto", "jit", "none"):
            raise ValueError(f"compile must be 'auto', 'jit' or 'none', got {self.compile!r}")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be at least 1, got {self.max_iterations}")
        for name in ("relative_tolerance", "step_tolerance", "initial_lambda", "max_lambda"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if not 0 < self.min_lambda_factor < 1:
            raise ValueError(f"min_lambda_factor must be in (0, 1), got {self.min_lambda_factor}")
        if self.linear_solver not in ("numpy", "gtsam"):
            raise ValueError(f"linear_solver must be 'numpy' or 'gtsam', got {self.linear_solver!r}")
        if self.damping not in ("nielsen", "tenfold"):
            raise ValueError(f"damping must be 'nielsen' or 'tenfold', got {self.damping!r}")
        if not (np.isfinite(self.keypoint_offset_std_m) and self.keypoint_offset_std_m >= 0):
            raise ValueError(f"keypoint_offset_std_m must be finite and non-negative, got {self.keypoint_offset_std_m}")
        if not 0.0 <= self.offsets_min_visible <= 1.0:
            raise ValueError(f"offsets_min_visible must be in [0, 1], got {self.offsets_min_visible}")
        if self.offsets_start_tolerance is not None and not (
                np.isfinite(self.offsets_start_tolerance) and self.offsets_start_tolerance > 0):
            raise ValueError(f"offsets_start_tolerance must be positive or None, got {self.offsets_start_tolerance}")
        if self.motion_psd not in ("prior", "em"):
            raise ValueError(f"motion_psd must be 'prior' or 'em', got {self.motion_psd!r}")
        if self.motion_em_iterations < 1 or not self.motion_em_tolerance > 0:
            raise ValueError("motion_em_iterations must be at least 1 and motion_em_tolerance positive")
        low, high = self.motion_psd_range
        if not 0 < low <= 1 <= high < np.inf:
            raise ValueError(f"motion_psd_range must hold 1 within positive finite bounds, got {self.motion_psd_range}")
        if not (np.isfinite(self.offsets_motion_psd_scale) and self.offsets_motion_psd_scale > 0):
            raise ValueError("offsets_motion_psd_scale must be finite and positive, "
                             f"got {self.offsets_motion_psd_scale}")

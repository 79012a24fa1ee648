"""The fixed-lag smoother's settings, what an update returns, and what the settings imply for a problem."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np

from graphpose.model.keypoint_offsets import loosened_problem
from graphpose.model.problem import Problem
from graphpose.model.smoothing import SmoothingConfig
from solvers.protocol import check_fields


@dataclass(frozen=True)
class FixedLagConfig:
    """Settings of the online smoother."""

    lag_s: float = 1.0
    """Window length, s."""
    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    relinearize_threshold: float = 0.005
    """iSAM2 relinearises a knot whose joint angles' update exceeds this (rad) ...

    With the window linearised in one batched evaluation, relinearising more knots costs little,
    and a lower threshold brought the lagged estimates closer to the batch smoother's."""
    relinearize_threshold_offsets: float = 0.02
    """... in its place while the keypoint offsets are estimated (``keypoint_offset_std_m``), rad.
    There the knots' relinearisation mattered less than the spread between sessions (the offsets
    and the posture trade along a direction the data hardly fix), and this threshold took less
    time per update; without the offsets it cost accuracy."""
    relinearize_threshold_velocity: float | None = 0.05
    """... or whose joint rates' update exceeds this (rad/s; None: the angles' threshold)."""
    relinearize_skip: int = 1
    """iSAM2 checks the relinearisation thresholds every this many updates (checking only every
    other update leaves each new knot's factor at its motion guess for a frame)."""
    partial_relinearization_check: bool = False
    """iSAM2's partial check: descend the Bayes tree from its root only through cliques whose
    knots exceed the threshold (cheaper; may skip a deeper knot that exceeds it). Not exact:
    fewer intervals relinearised and a little less time per update, at some accuracy; off by
    default."""
    extra_iterations: int = 0
    """Further iSAM2 iterations after each new frame."""
    warmup_s: float = 0.5
    """Particle-filter warm-up before the first knot, s."""
    relinearize_band: int | None = None
    """How many of the newest knot intervals keep a nonlinear factor (which iSAM2 relinearises,
    each time through a Python callback); older ones are frozen at their last linearisation
    as a native ``LinearContainerFactor``, so a frame costs at most ``1 + relinearize_band``
    callbacks. None (default): never freeze, every window factor stays nonlinear. Freezing is
    not exact: it cuts the update time but the lagged estimates are worse (iSAM2 keeps
    relinearising the whole window)."""
    compile: Literal["auto", "jit", "none"] = "auto"
    """Evaluate the robot, keypoint and motion rows of the window through the traced factor
    types compiled to C (:class:`solvers.numerics.traced_factors.TracedFactors`; ``auto``: when
    a C compiler is found, ``jit``: required) instead of the batched numpy residuals of
    :meth:`graphpose.model.smoothing.SmoothingProblem.evaluate` (``none``). The same scalar
    definitions, so the same rows to round-off; the numpy evaluation's fixed overhead per call,
    however few intervals, is what it saves."""

    square_root: bool = True
    """Hand iSAM2 each interval's linearisation in square-root form, as many rows as columns
    (:func:`solvers.numerics.square_root.square_root_form`): the same normal equations, so the
    same estimates to round-off, but iSAM2 re-eliminates every factor of the affected window at
    each update and pays per row."""

    factorization: Literal["auto", "cholesky", "qr"] = "auto"
    """iSAM2's elimination. Camera alone, the forearm's pronation and the wrist are seen by no
    keypoint: their information is the motion prior's alone, and Cholesky on the normal
    equations (which squares the condition number) stopped simulated camera-only sessions after
    a few seconds ("indeterminate linear system"); QR on the rows goes on, but takes longer per
    update. ``auto``: QR unless the stylus is used."""

    keypoint_offset_std_m: float = 0.0
    """Fused: estimate the detector's constant keypoint offsets online, as the batch smoother
    does (:mod:`graphpose.model.keypoint_offsets`: 2 per keypoint, m at the subject, zero-mean
    prior of this deviation); 0: not estimated. They are one more iSAM2 variable, kept in the
    window for the whole session (its timestamp renewed at every update, so what the
    marginalised frames said of them stays in the window's prior), and every frame's factor
    depends on them. Their scale to pixels is held at the depths of the frame's first guess
    (the batch smoother takes it at each evaluation: a small relative effect)."""
    keypoint_offsets_prior_m: tuple[float, ...] | None = None
    """The offsets' prior mean (2 per keypoint: keypoint ``j // 2``, image axis ``j % 2``, m at
    the subject), e.g. a batch smoother's estimate on this session or on one recorded in the
    same set-up (``summary.json``'s ``diagnostics.keypoint_offsets_m``); None: zero. Online, the
    offsets are known only from the frames so far, and most of the fixed-lag smoother's gap to
    the batch smoother comes from its own online estimate of them."""
    offsets_motion_psd_scale: float = 100.0
    """The motion prior's spectral density x this while the offsets are estimated (as
    ``SmootherConfig.offsets_motion_psd_scale``, see :func:`graphpose.model.keypoint_offsets.loosened`);
    online too the batch smoother's scale did best."""
    offsets_relinearize_threshold_m: float = 1e-3
    """iSAM2 relinearises the factors on the offsets when their update exceeds this, m: in the
    first ``lag_s`` only, because iSAM2 then fixes the linearisation point of every variable of
    its marginal factors, which the offsets are in from the first marginalisation on. The rows
    are linear in them, so only the IRLS weights stay at those early offsets (close to the
    weights at the current estimate)."""
    marginals: bool = False
    """After every update, the marginal covariances of the knot at the lag, of the two after it
    (which a lag jump may pass over) and of the newest (iSAM2's, of the window's posterior: with
    the offsets estimated, their uncertainty is in it): the standard deviations of the lagged and
    the filtered estimates, ``FixedLagState.q_std_lag`` and ``q_std`` (outside the update times,
    ``diagnostics.marginals_ms_median``; the ``fixed-lag`` backend turns them on in fused mode
    with the offsets estimated, where they are about right)."""

    def __post_init__(self) -> None:
        check_fields(self, positive=("lag_s", "relinearize_threshold", "relinearize_threshold_offsets",
                                     "relinearize_threshold_velocity", "offsets_motion_psd_scale",
                                     "offsets_relinearize_threshold_m"),
                     non_negative=("extra_iterations", "warmup_s", "relinearize_band"),
                     finite_non_negative=("keypoint_offset_std_m",), at_least={"relinearize_skip": 1},
                     choices={"factorization": ("auto", "cholesky", "qr"), "compile": ("auto", "jit", "none")},
                     optional=("relinearize_threshold_velocity", "relinearize_band"))
        if not np.isfinite(self.offsets_motion_psd_scale):
            raise ValueError(f"offsets_motion_psd_scale must be positive, got {self.offsets_motion_psd_scale}")
        if self.keypoint_offsets_prior_m is not None:
            prior = np.asarray(self.keypoint_offsets_prior_m, dtype=float)
            if prior.ndim != 1 or not np.all(np.isfinite(prior)):
                raise ValueError("keypoint_offsets_prior_m must be a flat sequence of finite offsets (m), "
                                 f"got {self.keypoint_offsets_prior_m!r}")
            if not self.keypoint_offset_std_m > 0:
                raise ValueError("keypoint_offsets_prior_m needs keypoint_offset_std_m > 0 (the offsets estimated)")
            object.__setattr__(self, "keypoint_offsets_prior_m", tuple(float(v) for v in prior))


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


def estimates_offsets(problem: Problem, config: FixedLagConfig) -> bool:
    """Whether the fixed-lag smoother estimates the keypoint offsets: fused, with a prior deviation."""
    return config.keypoint_offset_std_m > 0 and problem.uses_stylus and problem.uses_keypoints


def offsets_prior_mean(problem: Problem, config: FixedLagConfig) -> np.ndarray | None:
    """The offsets' prior mean (2 per keypoint; ``config.keypoint_offsets_prior_m`` or zero),
    None when they are not estimated; ValueError when the given mean has the wrong length."""
    if not estimates_offsets(problem, config):
        return None
    n = 2 * len(problem.require_keypoints().landmarks)
    if config.keypoint_offsets_prior_m is None:
        return np.zeros(n)
    mean = np.asarray(config.keypoint_offsets_prior_m, dtype=float)
    if mean.shape != (n,):
        raise ValueError(f"keypoint_offsets_prior_m: expected {n} offsets (2 per keypoint of "
                         f"{', '.join(problem.require_keypoints().landmarks)}), got {mean.size}")
    return mean


def interval_problem(problem: Problem, config: FixedLagConfig) -> Problem:
    """The problem of the fixed-lag smoother's intervals: its motion prior loosened by
    ``config.offsets_motion_psd_scale`` while the offsets are estimated."""
    if not estimates_offsets(problem, config):
        return problem
    return loosened_problem(problem, config.offsets_motion_psd_scale)


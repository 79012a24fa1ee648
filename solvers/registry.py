"""The backends graphpose can run, by name, and the starts composed for them.

Each entry of :data:`BACKENDS` runs one recorded session in one sensor mode with the command
line's settings (:class:`BackendOptions`, mapped onto each backend's own typed config in one
place below) and returns a :class:`graphpose.model.estimate.Estimate`. The backends never run one
another: the starts they need are composed here (:func:`run_smoother`, :func:`run_nlp`,
:func:`online_smoother`, :func:`replay_fixed_lag`, :func:`run_fixed_lag`), which is also what a
caller without a start of its own uses. Each backend is imported when first used (its solver
library is heavy and optional); one whose solver library is missing fails with an ImportError
that names the extra to install.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import numpy as np

from graphpose.io.session import session_until, thinned_robot
from graphpose.model.estimate import Estimate
from graphpose.model.problem import Problem
from graphpose.model.smoothing import SmoothingConfig
from solvers.depth_branches import BRANCHES, choose_branch, mirrored_start, with_mirror_spread
from solvers.protocol import OnlineEstimator, OnlineEstimatorFactory, Progress, WarmStart
from solvers.shoulder_branch import with_other_shoulder_branch

if TYPE_CHECKING:
    from solvers.factor_graph.config import SmootherConfig
    from solvers.fixed_lag.config import FixedLagConfig
    from solvers.fixed_lag.online import OnlineSmoother
    from solvers.nlp.config import NlpConfig
    from solvers.pf.filter import ParticleFilterConfig


@dataclass(frozen=True)
class BackendOptions:
    """Settings shared by the command line and the comparison runs."""

    seed: int = 0
    particles: int = 500
    """Particle-filter population."""
    precision: str = "float64"
    """The particle filters' arithmetic for noise and trigonometry, ``"float64"`` or ``"float32"``
    (``ParticleFilterConfig.precision``)."""
    validity: bool = False
    """Use the posture validity v_p: the particle filters weigh particles by it, the smoother and
    the fixed-lag smoother add ``-log v_p`` on every knot (the nlp backend refuses it)."""
    keypoint_std_px: float = 10.0
    """Keypoint deviation the smoothers assume, px (OpenPose-level, as the simulator's data;
    the paper's 0.17 px is far below real detections). The particle filters keep the problem's."""
    keypoint_offset_std_m: float = 0.009
    """The detector's constant per-keypoint offsets, m per image axis at the subject (OpenPose's
    level, graphpose.sim.detector_noise). The smoother estimates them in fused mode (their prior
    deviation, :mod:`solvers.factor_graph.keypoint_offsets`); otherwise, and in the NLP, they are
    considered in the reported deviations (:mod:`solvers.numerics.consider`), which are far too
    small without them. 0: off, white detection errors only. The fixed-lag smoother estimates
    them online in fused mode (and reports deviations only then)."""
    keypoint_offsets_prior_m: tuple[float, ...] | None = None
    """The fixed-lag smoother, fused, the offsets estimated: their prior mean (2 per keypoint, m;
    ``FixedLagConfig.keypoint_offsets_prior_m``), e.g. from a smoother's ``summary.json``
    (:func:`graphpose.model.estimate.keypoint_offsets_from_summary`); None: zero. The other backends
    refuse it."""
    estimate_keypoint_offsets: bool | None = None
    """The smoother and the fixed-lag smoother, fused: estimate the offsets jointly with the
    posture (False: the smoother only considers them, the fixed-lag ignores them). None: each
    backend's default: the fixed-lag smoother estimates them; the smoother with the density
    estimated (``motion_psd="em"``) considers them (estimated, they absorbed the mismatch of a
    real body and its rigid model), with the problem's density estimates them."""
    motion_psd: str = "em"
    """The motion prior's density for the batch smoother and the NLP: estimated from the session
    by EM (``"em"``, ``SmootherConfig.motion_psd``; the NLP takes the smoother's, which is then its
    start) or the problem's, the paper's (``"prior"``)."""

    motion_psd_given: tuple[float, ...] | None = None
    """A motion density to use (10 values, rad^2/s^3, e.g. a smoother's ``summary.json``
    ``diagnostics.motion_psd`` from a recording in the same set-up): the problem's prior replaced
    by it for every backend but the particle filters (the smoother's EM then starts from it, the
    fixed-lag smoother needs no calibration)."""
    calibration_s: float = 2.0
    """The fixed-lag smoother with ``motion_psd="em"`` and no density given: its warm-up filter
    runs this long, then the density is estimated by the batch smoother's EM on what was seen
    until then (causal: nothing later is used), the frames until then get that smoother's
    estimates (reported then, later than the lag), and the fixed-lag smoother starts from it
    under that density."""

    @property
    def smoother_offsets(self) -> bool:
        """Whether the batch smoother estimates the keypoint offsets (see ``estimate_keypoint_offsets``)."""
        return self.motion_psd != "em" if self.estimate_keypoint_offsets is None else self.estimate_keypoint_offsets

    @property
    def fixed_lag_offsets(self) -> bool:
        """Whether the fixed-lag smoother estimates the keypoint offsets (by default it does: its
        deviations hold only with them)."""
        return True if self.estimate_keypoint_offsets is None else self.estimate_keypoint_offsets
    lag_s: float = 1.0
    """Window of the fixed-lag smoother, s."""
    estimate_lengths: bool = False
    """NLP: estimate the five segment lengths jointly with the posture."""
    estimate_camera: bool = False
    """NLP: estimate a correction of the camera's extrinsic pose jointly with the posture."""
    estimate_time_offset: bool = False
    """NLP: estimate the camera-robot time offset jointly with the posture."""

    @property
    def session_unknowns(self) -> bool:
        """Whether any session-wide unknown (only the nlp backend's) is asked for."""
        return self.estimate_lengths or self.estimate_camera or self.estimate_time_offset


OFFSETS_PRIOR_REFUSED = ("only the fixed-lag backend, fused and estimating the keypoint offsets, takes their prior "
                         "mean (--keypoint-offsets-from)")
SESSION_UNKNOWNS_REFUSED = ("only the nlp backend estimates segment lengths, the camera or its time offset; drop "
                            "--estimate-lengths / --estimate-camera / --estimate-time-offset")


def smoothers_problem(problem: Problem, options: BackendOptions = BackendOptions()) -> Problem:
    """``problem`` with the keypoint deviation the smoothers assume (``options.keypoint_std_px``)."""
    if problem.keypoints is None:
        return problem
    K = len(problem.keypoints.landmarks)
    return replace(problem, keypoints=replace(problem.keypoints, std_px=(options.keypoint_std_px,) * K))


# The backends with the starts they need. The backends are imported inside these functions:
# each loads its solver library (GTSAM, CasADi, compiled kernels) only when it is used.


def filter_warm_start(session, problem: Problem, seed: int, progress: Progress | None) -> Estimate:
    """The smoothers' own warm start: the particle filter with :func:`warm_start_config`."""
    from solvers.pf.filter import run_particle_filter

    return run_particle_filter(session, problem, warm_start_config(problem), seed, progress)


def warmup_filter(problem: Problem, rng: np.random.Generator, t0: float) -> OnlineEstimator:
    """The fixed-lag smoother's warm-up: the online particle filter with :func:`warm_start_config`."""
    from solvers.pf.filter import ParticleFilter

    return ParticleFilter(problem, warm_start_config(problem), rng, t0)


def warm_start_config(problem: Problem) -> ParticleFilterConfig:
    """The smoothers' warm-start filter: ``ParticleFilterConfig.warm_start()``, camera alone
    ``camera_warm_start()``."""
    from solvers.pf.filter import ParticleFilterConfig

    if problem.uses_keypoints and not problem.uses_stylus:
        return ParticleFilterConfig.camera_warm_start()
    return ParticleFilterConfig.warm_start()


def run_smoother(session, problem: Problem, config: SmootherConfig | None = None, seed: int = 0,
                 progress: Progress | None = None, initial: Estimate | None = None) -> Estimate:
    """The batch smoother (default config) from ``initial``, or from :func:`filter_warm_start`,
    which also gives the second start of a start that fits poorly."""
    from solvers.factor_graph import smoother
    from solvers.factor_graph.config import SmootherConfig

    return smoother.run_smoother(session, problem, SmootherConfig() if config is None else config, seed, progress,
                                 initial, warm_start=filter_warm_start)


def nlp_warm_start(config: NlpConfig) -> WarmStart:
    """The NLP's start when none is given (``NlpConfig.warm_start``): the particle filter, or the
    batch smoother on the NLP's smoothing settings without marginals (itself from the filter)."""
    if config.warm_start != "smoother":
        return filter_warm_start
    from solvers.factor_graph.config import SmootherConfig

    smoothing = SmootherConfig(smoothing=config.smoothing, marginals=False)

    def smoothed(session, problem: Problem, seed: int, progress: Progress | None) -> Estimate:
        return run_smoother(session, problem, smoothing, seed, progress)

    return smoothed


def run_nlp(session, problem: Problem, config: NlpConfig | None = None, seed: int = 0,
            progress: Progress | None = None, initial: Estimate | None = None) -> Estimate:
    """The NLP (default config) from ``initial``, or from :func:`nlp_warm_start`."""
    from solvers.nlp import solver
    from solvers.nlp.config import NlpConfig

    config = NlpConfig() if config is None else config
    return solver.run_nlp(session, problem, config, seed, progress, initial, warm_start=nlp_warm_start(config))


ONLINE = ("pf", "pf-paper", "fixed-lag")
"""The backends with an online estimator (:func:`online_estimator`)."""


def online_estimator(name: str, problem: Problem, options: BackendOptions, t0: float
                     ) -> OnlineEstimator | OnlineSmoother:
    """A backend's online estimator (``update_robot``, ``update_camera`` in time order): the
    ``pf`` backend's particle filter, the paper's, or the fixed-lag smoother under the problem's
    own motion density (the online stream has no past to calibrate on)."""
    if name not in ONLINE:
        raise ValueError(f"no online estimator for backend {name!r}; online: {', '.join(ONLINE)}")
    if name == "fixed-lag":
        smoothing = smoothers_problem(problem, options)
        return online_smoother(smoothing, fixed_lag_config(options, smoothing), options.seed, t0)
    from solvers.pf.filter import ParticleFilter

    config = particle_filter_config(options, "recommended" if name == "pf" else "paper")
    return ParticleFilter(problem, config, np.random.default_rng(options.seed), t0)


def online_smoother(problem: Problem, config: FixedLagConfig | None = None, seed: int = 0,
                    t0: float = 0.0) -> OnlineSmoother:
    """The fixed-lag smoother's online API (default config) with :func:`warmup_filter` as its warm-up."""
    from solvers.fixed_lag.config import FixedLagConfig
    from solvers.fixed_lag.online import OnlineSmoother

    return OnlineSmoother(problem, FixedLagConfig() if config is None else config, seed, t0, warmup=warmup_filter)


def replay_fixed_lag(session, problem: Problem, config: FixedLagConfig | None = None, seed: int = 0,
                     progress: Progress | None = None, warmup: OnlineEstimatorFactory | None = None
                     ) -> tuple[Estimate, Estimate]:
    """The fixed-lag smoother's replay of a recorded session (lagged, filtered), its warm-up
    ``warmup`` (default :func:`warmup_filter`)."""
    from solvers.fixed_lag.config import FixedLagConfig
    from solvers.fixed_lag.online import replay

    return replay(session, problem, FixedLagConfig() if config is None else config, seed, progress,
                  warmup=warmup_filter if warmup is None else warmup)


def run_fixed_lag(session, problem: Problem, config: FixedLagConfig | None = None, seed: int = 0,
                  progress: Progress | None = None, warmup: OnlineEstimatorFactory | None = None) -> Estimate:
    """The lagged estimates of :func:`replay_fixed_lag` (the filtered ones not kept)."""
    from solvers.fixed_lag.config import FixedLagConfig
    from solvers.fixed_lag.online import run_fixed_lag as run

    return run(session, problem, FixedLagConfig() if config is None else config, seed, progress,
               warmup=warmup_filter if warmup is None else warmup)


class _Reported(NamedTuple):
    mean: np.ndarray
    qdot: np.ndarray
    std: np.ndarray


class _ReplayedEstimate:
    """An online estimator that reports a batch estimate computed from the data up to its end
    (the fixed-lag smoother's calibration, :func:`_calibrated_density`)."""

    def __init__(self, estimate: Estimate):
        self.estimate = estimate

    def update_robot(self, t: float, measurement) -> None:
        return None

    def update_camera(self, t: float, pixels: np.ndarray, confidence: np.ndarray) -> _Reported:
        e = self.estimate

        def at(values: np.ndarray) -> np.ndarray:
            return np.array([np.interp(t, e.t, values[:, j]) for j in range(values.shape[1])])

        std = at(e.q_std) if e.q_std is not None else np.full(len(e.q[0]), np.nan)
        return _Reported(at(e.q), at(e.qdot), std)


def _calibration_then_filter(estimate: Estimate) -> OnlineEstimatorFactory:
    """The fixed-lag smoother's warm-up after a calibration: until the calibration's end, its
    smoothed estimate (reported when the calibration ends); after it (a restart), the particle
    filter of :func:`warmup_filter`."""
    end = float(estimate.t[-1])

    def make(problem: Problem, rng: np.random.Generator, t0: float) -> OnlineEstimator:
        return _ReplayedEstimate(estimate) if t0 < end else warmup_filter(problem, rng, t0)

    return make


# BackendOptions onto each backend's own config: the one place that reads them.


def particle_filter_config(options: BackendOptions, variant: str) -> ParticleFilterConfig:
    """The ``pf`` (``"recommended"``) or ``pf-paper`` (``"paper"``) backend's filter."""
    from solvers.pf.filter import ParticleFilterConfig

    base = ParticleFilterConfig.recommended(options.particles) if variant == "recommended" else \
        ParticleFilterConfig(n_particles=options.particles)
    return ParticleFilterConfig(**{**base.__dict__, "use_validity": options.validity, "precision": options.precision})


def smoothing_config(options: BackendOptions) -> SmoothingConfig:
    """The smoothers' problem settings: v_p as the soft prior -log v_p on every knot, weighted
    as the paper's filter weighs it."""
    return SmoothingConfig(validity_weight=1.0 if options.validity else 0.0)


def smoother_config(options: BackendOptions) -> SmootherConfig:
    from solvers.factor_graph.config import SmootherConfig

    return SmootherConfig(smoothing=smoothing_config(options), keypoint_offset_std_m=options.keypoint_offset_std_m,
                          estimate_keypoint_offsets=options.smoother_offsets,
                          motion_psd=options.motion_psd)  # type: ignore[arg-type]


def fixed_lag_config(options: BackendOptions, problem: Problem) -> FixedLagConfig:
    """Fused with the offsets estimated, the lagged estimates' deviations too: there they are
    about right; robot or camera alone (the arm's redundancy or the wrist unseen), or fused
    with the offsets ignored, they would be far too small."""
    from solvers.fixed_lag.config import FixedLagConfig

    offsets = options.keypoint_offset_std_m if options.fixed_lag_offsets else 0.0
    fused = problem.uses_stylus and problem.uses_keypoints
    return FixedLagConfig(lag_s=options.lag_s, smoothing=smoothing_config(options), keypoint_offset_std_m=offsets,
                          keypoint_offsets_prior_m=options.keypoint_offsets_prior_m, marginals=fused and offsets > 0)


def nlp_config(options: BackendOptions) -> NlpConfig:
    from solvers.nlp.config import NlpConfig

    return NlpConfig(estimate_lengths=options.estimate_lengths, estimate_camera=options.estimate_camera,
                     estimate_time_offset=options.estimate_time_offset,
                     keypoint_offset_std_m=options.keypoint_offset_std_m)


# The command line's backends.


def _particle_filter(variant: str) -> Callable[..., Estimate]:
    def run(session, problem: Problem, options: BackendOptions, progress: Progress | None = None) -> Estimate:
        from solvers.pf.filter import run_particle_filter

        if options.session_unknowns:
            raise ValueError(SESSION_UNKNOWNS_REFUSED)
        if options.keypoint_offsets_prior_m is not None:
            raise ValueError(OFFSETS_PRIOR_REFUSED)
        estimate = run_particle_filter(session, problem, particle_filter_config(options, variant), options.seed,
                                       progress)
        return Estimate(estimate.t, estimate.q, estimate.qdot, estimate.q_std, estimate.mean,
                        "pf" if variant == "recommended" else "pf-paper", estimate.mode, estimate.diagnostics)

    return run


def filter_start(session, problem: Problem, options: BackendOptions = BackendOptions(),
                 progress: Progress | None = None) -> Estimate:
    """The batch smoothers' start in fused mode: the ``pf`` backend's estimate of ``session`` on ``problem`` (the
    session's own, with the filter's keypoint deviations) with the same options and seed, the robot
    thinned to at most :data:`START_ROBOT_RATE_HZ` (a start only has to lie in the right basin, and
    the filter's time goes with the robot's rate)."""
    plain = replace(options, estimate_lengths=False, estimate_camera=False, estimate_time_offset=False,
                    keypoint_offsets_prior_m=None)
    return BACKENDS["pf"].run(thinned_robot(session, START_ROBOT_RATE_HZ), problem, plain, progress)


START_ROBOT_RATE_HZ = 100.0
"""The robot rate the fused smoothers' starting filter sees at most."""


def _scaled(progress: Progress | None, start: float, stop: float) -> Progress | None:
    """``progress`` (a callable of a fraction, or None) mapped onto ``[start, stop]``."""
    return None if progress is None else (lambda f: progress(start + (stop - start) * f))


def _started(start: Callable[[Progress | None], Estimate] | None, progress: Progress | None
             ) -> tuple[Estimate | None, float, Progress | None]:
    """The start (None: none) on the first 0.7 of ``progress``: the estimate, its seconds and
    the progress left for the backend."""
    if start is None:
        return None, 0.0, progress
    started = time.perf_counter()
    initial = start(_scaled(progress, 0.0, 0.7))
    return initial, time.perf_counter() - started, _scaled(progress, 0.7, 1.0)


def _timed_start(estimate: Estimate, key: str, start_s: float) -> Estimate:
    """``estimate`` with the time of the start it was given counted in its wall time."""
    if start_s:
        estimate.diagnostics[key] = start_s
        estimate.diagnostics["wall_time_s"] = estimate.diagnostics.get("wall_time_s", 0.0) + start_s
    return estimate


def _given_density(problem: Problem, options: BackendOptions) -> Problem:
    """``problem`` with ``options.motion_psd_given`` as its motion prior's density, when given."""
    if options.motion_psd_given is None:
        return problem
    return replace(problem, motion=replace(problem.motion, acceleration_psd=tuple(options.motion_psd_given)))


def _smoother(session, problem: Problem, options: BackendOptions, progress: Progress | None = None) -> Estimate:
    if options.session_unknowns:
        raise ValueError(SESSION_UNKNOWNS_REFUSED)
    if options.keypoint_offsets_prior_m is not None:
        raise ValueError(OFFSETS_PRIOR_REFUSED)
    start = None
    if problem.uses_stylus and problem.uses_keypoints:
        # Fused, from the pf backend's own estimate (its filter on the session's own problem,
        # sensor resetting included): under occlusion the weaker warm-start filter left LM in
        # worse local optima. Camera alone, that filter's tight keypoint deviations make it a
        # poorer start than the warm-start filter at the smoothers' deviation; robot alone the
        # two filters are the same.
        start = lambda fraction: filter_start(session, problem, options, fraction)  # noqa: E731
    elif problem.uses_keypoints:
        # Camera alone, from the fixed-lag smoother's estimate: it follows the depth-ambiguous
        # arm causally from its warm-up and keeps to one branch, where the filter's start left
        # LM in far worse optima.
        start = lambda fraction: BACKENDS["fixed-lag"].run(session, problem, options, fraction)  # noqa: E731
    initial, start_s, progress = _started(start, progress)
    smoothing_problem = _given_density(smoothers_problem(problem, options), options)
    estimate = run_smoother(session, smoothing_problem, smoother_config(options), options.seed, progress,
                            initial=initial)
    if initial is not None and problem.uses_keypoints and not problem.uses_stylus:
        estimate = _both_depth_branches(session, smoothing_problem, options, estimate)
    elif initial is not None and problem.uses_keypoints:
        estimate = with_other_shoulder_branch(estimate, lambda start: _smoothed_again(session, problem, options,
                                                                                      estimate, start))
    return _timed_start(estimate, "initialiser_s", start_s)


def _smoothed_again(session, problem: Problem, options: BackendOptions, first: Estimate, start: Estimate
                    ) -> Estimate:
    """The batch smoother from ``start`` under ``first``'s motion prior (its EM density, not
    estimated again, so that the two fits' costs compare) and offset handling."""
    psd = first.diagnostics.get("motion_psd")
    if psd is not None:
        options = replace(options, motion_psd="prior", motion_psd_given=tuple(psd),
                          estimate_keypoint_offsets=options.smoother_offsets)
    smoothing_problem = _given_density(smoothers_problem(problem, options), options)
    estimate = run_smoother(session, smoothing_problem, smoother_config(options), options.seed, initial=start)
    if psd is not None:
        estimate.diagnostics["motion_psd"] = psd
    return estimate


def _both_depth_branches(session, problem: Problem, options: BackendOptions, estimate: Estimate) -> Estimate:
    """Camera alone: the smoother from the other depth branches of its estimate too (each arm
    segment flipped in depth), the best fit kept, with deviations that hold the others whose fits tie
    (:mod:`solvers.depth_branches`). The other branches are fitted under the first fit's motion
    density (:func:`_smoothed_again`): the costs compared are then of one problem."""
    started = time.perf_counter()
    starts = [mirrored_start(estimate, problem.body, session.camera, elbow, wrist) for elbow, wrist in BRANCHES]
    others = [_smoothed_again(session, problem, options, estimate, start) for start in starts]
    rows = int(np.isfinite(session.keypoints.pixels).sum()) + 2 * len(estimate.q[0]) * max(len(estimate.t) - 1, 1)
    chosen = choose_branch(estimate, *others, rows=rows)
    # the first fit kept (its very array): its mirrors are the starts already made
    chosen = with_mirror_spread(chosen, problem.body, session.camera, starts if chosen.q is estimate.q else None)
    chosen.diagnostics["depth_branches"]["seconds"] = time.perf_counter() - started
    return chosen


def _fixed_lag(session, problem: Problem, options: BackendOptions, progress: Progress | None = None) -> Estimate:
    if options.session_unknowns:
        raise ValueError(SESSION_UNKNOWNS_REFUSED)
    if options.keypoint_offsets_prior_m is not None and not (
            options.fixed_lag_offsets and problem.uses_stylus and problem.uses_keypoints):
        raise ValueError(OFFSETS_PRIOR_REFUSED)
    psd, calibration = options.motion_psd_given, {}
    if psd is None and options.motion_psd == "em":     # the smoother backend's, on the session's problem
        psd, calibration, progress = _calibrated_density(session, problem, options, progress)
    problem = smoothers_problem(problem, options)
    config = fixed_lag_config(options, problem)
    if psd is not None:
        problem = replace(problem, motion=replace(problem.motion, acceleration_psd=tuple(psd)))
        config = replace(config, offsets_motion_psd_scale=1.0,
                         warmup_s=max(config.warmup_s, calibration.get("calibration_s", 0.0)))
    warmup = None
    if calibration.get("estimate") is not None:
        warmup = _calibration_then_filter(calibration.pop("estimate"))
    estimate = run_fixed_lag(session, problem, config, options.seed, progress, warmup)
    if psd is not None:
        estimate.diagnostics.update({"motion_psd": list(psd), **calibration})
    return estimate


def _calibrated_density(session, problem: Problem, options: BackendOptions, progress: Progress | None
                        ) -> tuple[tuple[float, ...] | None, dict, Progress | None]:
    """The fixed-lag smoother's density from its first ``options.calibration_s`` of data (the
    batch smoother's EM on them; ``BackendOptions.calibration_s``), with that smoother's estimate
    of them (``"estimate"``: the warm-up, reported at the calibration's end); None when the
    session is too short to leave anything after it."""
    start = min(s.t[0] for s in (session.keypoints, session.robot) if len(s))
    if session.duration < options.calibration_s + options.lag_s:
        return None, {}, progress
    started = time.perf_counter()
    prefix = session_until(session, start + options.calibration_s)
    plain = replace(options, motion_psd_given=None)
    smoothed = BACKENDS["smoother"].run(prefix, problem, plain, _scaled(progress, 0.0, 0.3))
    psd = smoothed.diagnostics.get("motion_psd")
    info = {"calibration_s": options.calibration_s, "calibration_wall_s": time.perf_counter() - started,
            "estimate": smoothed}
    return (None if psd is None else tuple(psd)), info, _scaled(progress, 0.3, 1.0)


def _nlp(session, problem: Problem, options: BackendOptions, progress: Progress | None = None) -> Estimate:
    if options.keypoint_offsets_prior_m is not None:
        raise ValueError(OFFSETS_PRIOR_REFUSED)
    if options.validity:
        raise ValueError("the nlp backend does not use the posture validity v_p yet; drop --validity "
                         "or use the smoother")
    # Fused, from the pf backend's estimate as the smoother; otherwise its own warm-start filter
    # (its hard joint limits keep the arm from the start it has: the fixed-lag's start gained
    # nothing camera alone).
    start = None
    if options.motion_psd == "em":
        # The motion prior's density estimated by the batch smoother (EM), whose estimate is
        # then the start: the NLP solves the same argmin under the same density (the session-wide
        # unknowns are the NLP's alone).
        plain = replace(options, estimate_lengths=False, estimate_camera=False, estimate_time_offset=False)
        start = lambda fraction: BACKENDS["smoother"].run(session, problem, plain, fraction)  # noqa: E731
    elif problem.uses_stylus and problem.uses_keypoints:
        start = lambda fraction: filter_start(session, problem, options, fraction)  # noqa: E731
    initial, start_s, progress = _started(start, progress)
    nlp_problem = _given_density(smoothers_problem(problem, options), options)
    psd = None if initial is None else initial.diagnostics.get("motion_psd")
    if psd is not None:
        nlp_problem = replace(nlp_problem, motion=replace(nlp_problem.motion, acceleration_psd=tuple(psd)))
    estimate = run_nlp(session, nlp_problem, nlp_config(options), options.seed, progress, initial=initial)
    if psd is not None:
        estimate.diagnostics["motion_psd"] = psd
    if problem.uses_keypoints and not problem.uses_stylus and estimate.q_std is not None:
        estimate = with_mirror_spread(estimate, nlp_problem.body, session.camera)
    return _timed_start(estimate, "warm_start_s", start_s)


class BackendRun(Protocol):
    """A backend's entry point: ``run(session, problem, options, progress=None)``."""

    def __call__(self, session: Any, problem: Problem, options: BackendOptions,
                 progress: Progress | None = None, /) -> Estimate: ...


@dataclass(frozen=True)
class Backend:
    name: str
    description: str
    run: BackendRun


BACKENDS: dict[str, Backend] = {
    "pf": Backend("pf", "particle filter with the robot-informed (manifold) proposal and sensor resetting "
                  "(graphpose's default)",
                  _particle_filter("recommended")),
    "pf-paper": Backend("pf-paper", "the paper's bootstrap particle filter, as published", _particle_filter("paper")),
    "smoother": Backend("smoother", "batch factor-graph smoother (GTSAM, Levenberg-Marquardt from the particle "
                        "filter; camera alone, from the fixed-lag smoother), its motion density per joint "
                        "estimated from the session (EM), with marginal standard deviations that count OpenPose's "
                        "constant keypoint offsets", _smoother),
    "fixed-lag": Backend("fixed-lag", "online fixed-lag factor-graph smoother (GTSAM iSAM2), estimate at the lag; "
                         "fused, it estimates the keypoint offsets online and gives marginal standard deviations",
                         _fixed_lag),
    "nlp": Backend("nlp", "whole-session NLP (CasADi + IPOPT) with hard joint limits, from the particle filter, "
                   "with marginal standard deviations; optionally estimates the segment lengths and a camera "
                   "correction", _nlp),
}


def backend(name: str) -> Backend:
    """The backend called ``name``; ValueError lists the known ones."""
    try:
        return BACKENDS[name]
    except KeyError:
        raise ValueError(f"unknown backend {name!r}; available: {', '.join(BACKENDS)}") from None

"""The backends graphpose can run, by name, imported only when used.

Each entry runs one recorded session in one sensor mode and returns a
:class:`graphpose.model.estimate.Estimate`. A backend whose solver library is missing fails with an
ImportError that names the extra to install.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

from graphpose.model.estimate import Estimate
from graphpose.model.problem import Problem


@dataclass(frozen=True)
class BackendOptions:
    """Settings shared by the command line and the comparison runs."""

    seed: int = 0
    particles: int = 500
    """Particle-filter population."""
    precision: str = "float64"
    """The particle filters' arithmetic for noise and trigonometry, ``"float64"`` or ``"float32"``
    (``ParticleFilterConfig.precision``; the smoothers' starting filter follows it)."""
    validity: bool = False
    """Use the posture validity v_p: the particle filters weigh particles by it, the smoother and
    the fixed-lag smoother add ``-log v_p`` on every knot (the nlp backend refuses it)."""
    keypoint_std_px: float = 10.0
    """Keypoint deviation the smoothers assume, px (OpenPose-level, as the simulator's data;
    the paper's 0.17 px is far below real detections). The particle filters keep the problem's."""
    keypoint_offset_std_m: float = 0.009
    """The detector's constant per-keypoint offsets, m per image axis at the subject (OpenPose's
    level, graphpose.sim.detector_noise). The smoother estimates them in fused mode (their prior
    deviation, :mod:`solvers.factor_graph.keypoint_offsets`); otherwise, and in the NLP, they are considered
    in the reported deviations (:mod:`solvers.numerics.consider`): without them those deviations were
    3.8x too small on the simulated study (bench/nees_smoother.py). 0: off, white detection
    errors only. The fixed-lag smoother estimates them online in fused mode (and reports
    deviations only then)."""
    keypoint_offsets_prior_m: tuple[float, ...] | None = None
    """The fixed-lag smoother, fused, the offsets estimated: their prior mean (2 per keypoint, m;
    ``FixedLagConfig.keypoint_offsets_prior_m``), e.g. from a smoother's ``summary.json``
    (:func:`graphpose.model.estimate.keypoint_offsets_from_summary`); None: zero. The other backends
    refuse it."""
    estimate_keypoint_offsets: bool = True
    """The smoother and the fixed-lag smoother, fused: estimate the offsets jointly with the
    posture (False: the smoother only considers them, the fixed-lag ignores them)."""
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


def smoothers_problem(problem: Problem, options: BackendOptions = BackendOptions()) -> Problem:
    """``problem`` with the keypoint deviation the smoothers assume (``options.keypoint_std_px``)."""
    from dataclasses import replace

    if problem.keypoints is None:
        return problem
    K = len(problem.keypoints.landmarks)
    return replace(problem, keypoints=replace(problem.keypoints, std_px=(options.keypoint_std_px,) * K))


def _particle_filter(variant: str) -> Callable[..., Estimate]:
    def run(session, problem: Problem, options: BackendOptions, progress=None) -> Estimate:
        from solvers.pf.filter import ParticleFilterConfig, run_particle_filter

        if options.session_unknowns:
            raise ValueError("only the nlp backend estimates segment lengths, the camera or its time offset; drop "
                             "--estimate-lengths / --estimate-camera / --estimate-time-offset")
        if options.keypoint_offsets_prior_m is not None:
            raise ValueError(OFFSETS_PRIOR_REFUSED)

        base = ParticleFilterConfig.recommended(options.particles) if variant == "recommended" else \
            ParticleFilterConfig(n_particles=options.particles)
        config = ParticleFilterConfig(**{**base.__dict__, "use_validity": options.validity,
                                         "precision": options.precision})
        estimate = run_particle_filter(session, problem, config, options.seed, progress)
        return Estimate(estimate.t, estimate.q, estimate.qdot, estimate.q_std, estimate.mean,
                        "pf" if variant == "recommended" else "pf-paper", estimate.mode, estimate.diagnostics)

    return run


def filter_start(session, problem: Problem, options: BackendOptions = BackendOptions(), progress=None) -> Estimate:
    """The batch smoothers' start in fused mode: the ``pf`` backend's estimate of ``session`` on ``problem`` (the
    session's own, with the filter's keypoint deviations), i.e. what ``graphpose estimate
    --backend pf`` gives with the same options and seed."""
    from dataclasses import replace

    plain = replace(options, estimate_lengths=False, estimate_camera=False, estimate_time_offset=False,
                    keypoint_offsets_prior_m=None)
    return BACKENDS["pf"].run(session, problem, plain, progress)


def _scaled(progress, start: float, stop: float):
    """``progress`` (a callable of a fraction, or None) mapped onto ``[start, stop]``."""
    return None if progress is None else (lambda f: progress(start + (stop - start) * f))


def _timed_start(estimate: Estimate, key: str, start_s: float) -> Estimate:
    """``estimate`` with the time of the start it was given counted in its wall time."""
    if start_s:
        estimate.diagnostics[key] = start_s
        estimate.diagnostics["wall_time_s"] = estimate.diagnostics.get("wall_time_s", 0.0) + start_s
    return estimate


def _smoother(online: bool | str) -> Callable[..., Estimate]:
    def run(session, problem: Problem, options: BackendOptions, progress=None) -> Estimate:
        if options.session_unknowns and online != "nlp":
            raise ValueError("only the nlp backend estimates segment lengths, the camera or its time offset; drop "
                             "--estimate-lengths / --estimate-camera / --estimate-time-offset")
        if options.keypoint_offsets_prior_m is not None and (online is not True or not options.estimate_keypoint_offsets
                                                             or not (problem.uses_stylus and problem.uses_keypoints)):
            raise ValueError(OFFSETS_PRIOR_REFUSED)
        if options.validity and online == "nlp":
            raise ValueError("the nlp backend does not use the posture validity v_p yet; drop --validity "
                             "or use the smoother")
        initial, start_s, start = None, 0.0, None
        if online is not True and problem.uses_stylus and problem.uses_keypoints:
            # Fused, the batch smoothers start from the pf backend's own estimate (its filter on
            # the session's own problem, sensor resetting included): under occlusion the
            # smoothers' weaker warm-start filter left LM in worse local optima
            # (bench/study_warm_start.py). Camera alone, that filter's tight keypoint deviations
            # make it a poorer start than the warm-start filter at the smoothers' 10 px (the
            # smoother's occluded camera-only median 26.7 -> 34.0 deg from it, bench/bench_study.py);
            # robot alone the two filters are the same.
            start = lambda fraction: filter_start(session, problem, options, fraction)  # noqa: E731
        elif online is False and problem.uses_keypoints and not problem.uses_stylus:
            # Camera alone, the smoother from the fixed-lag smoother's estimate: that follows the
            # depth-ambiguous arm causally from its warm-up and keeps to one branch, where the
            # filter's start left LM in far worse optima (8 simulated 20 s sessions, seed 300:
            # 25.09 / 56.18 / 129.98 deg from its warm-start filter, 7.99 / 22.67 / 53.44 from the
            # fixed-lag's estimate, which is 9.78 / 25.01 / 58.31 itself). The NLP, whose hard
            # joint limits keep the arm from the start it has, gained nothing from it there
            # (5.94 / 14.67 / 33.70 against 6.05 / 14.29 / 32.75) and keeps its own filter.
            start = lambda fraction: BACKENDS["fixed-lag"].run(session, problem, options, fraction)  # noqa: E731
        if start is not None:
            started = time.perf_counter()
            initial = start(_scaled(progress, 0.0, 0.7))
            start_s = time.perf_counter() - started
            progress = _scaled(progress, 0.7, 1.0)
        problem = smoothers_problem(problem, options)
        from graphpose.model.smoothing import SmoothingConfig

        # v_p as the soft prior -log v_p on every knot, weighted as the paper's filter weighs it
        smoothing = SmoothingConfig(validity_weight=1.0 if options.validity else 0.0)
        if online == "nlp":
            from solvers.nlp.solver import NlpConfig, run_nlp

            config = NlpConfig(estimate_lengths=options.estimate_lengths, estimate_camera=options.estimate_camera,
                               estimate_time_offset=options.estimate_time_offset,
                               keypoint_offset_std_m=options.keypoint_offset_std_m)
            return _timed_start(run_nlp(session, problem, config, options.seed, progress, initial=initial),
                                "warm_start_s", start_s)
        if online:
            from solvers.fixed_lag.smoother import FixedLagConfig, run_fixed_lag

            offsets = options.keypoint_offset_std_m if options.estimate_keypoint_offsets else 0.0
            # Deviations fused with the offsets estimated only: there the lagged estimates' e^2 /
            # sigma^2 is about its expectation (1.33 pooled, bench/nees_fixed_lag.py); robot or
            # camera alone, where the arm's redundancy or the wrist goes unseen, 1,099 and 63; fused
            # with the offsets ignored 2.2-7.2 on two sessions (review, scratch).
            fused = problem.uses_stylus and problem.uses_keypoints
            config = FixedLagConfig(lag_s=options.lag_s, smoothing=smoothing, keypoint_offset_std_m=offsets,
                                    keypoint_offsets_prior_m=options.keypoint_offsets_prior_m,
                                    marginals=fused and offsets > 0)
            return run_fixed_lag(session, problem, config, options.seed, progress)
        from solvers.factor_graph.smoother import SmootherConfig, run_smoother

        config = SmootherConfig(smoothing=smoothing, keypoint_offset_std_m=options.keypoint_offset_std_m,
                                estimate_keypoint_offsets=options.estimate_keypoint_offsets)
        return _timed_start(run_smoother(session, problem, config, options.seed, progress, initial=initial),
                            "initialiser_s", start_s)

    return run


@dataclass(frozen=True)
class Backend:
    name: str
    description: str
    run: Callable[..., Estimate]


BACKENDS: dict[str, Backend] = {
    "pf": Backend("pf", "particle filter with the robot-informed (manifold) proposal and sensor resetting "
                  "(graphpose's default)",
                  _particle_filter("recommended")),
    "pf-paper": Backend("pf-paper", "the paper's bootstrap particle filter, as published", _particle_filter("paper")),
    "smoother": Backend("smoother", "batch factor-graph smoother (GTSAM, Levenberg-Marquardt from the particle "
                        "filter; camera alone, from the fixed-lag smoother), with marginal standard deviations; "
                        "fused, it estimates OpenPose's constant keypoint offsets with the posture", _smoother(False)),
    "fixed-lag": Backend("fixed-lag", "online fixed-lag factor-graph smoother (GTSAM iSAM2), estimate at the lag; "
                         "fused, it estimates the keypoint offsets online and gives marginal standard deviations",
                         _smoother(True)),
    "nlp": Backend("nlp", "whole-session NLP (CasADi + IPOPT) with hard joint limits, from the particle filter, "
                   "with marginal standard deviations; optionally estimates the segment lengths and a camera "
                   "correction", _smoother("nlp")),
}


def backend(name: str) -> Backend:
    """The backend called ``name``; ValueError lists the known ones."""
    try:
        return BACKENDS[name]
    except KeyError:
        raise ValueError(f"unknown backend {name!r}; available: {', '.join(BACKENDS)}") from None

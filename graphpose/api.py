"""graphpose's public Python API: a recorded session in, a posture estimate and its RULA scores out.

    import graphpose as gp
    session = gp.read_session("my_session")
    estimate = gp.estimate(session, backend="smoother", sensors="fused")
    measurements, scores = gp.rula(estimate, session.body)

The backends live in the ``solvers`` package and are loaded only when one is asked for, so a user
without GTSAM or CasADi still runs the particle filter.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, Literal, cast, overload

import numpy as np

from graphpose.calibrate.chair import with_estimated_chair
from graphpose.ergonomics import RulaProfile, RulaThresholds, grand_score_distribution, score_postures
from graphpose.ergonomics.posture import Measurements
from graphpose.ergonomics.worksheet import WorksheetScores
from graphpose.io.posture_file import PostureFile
from graphpose.io.session import PostureTrack, Session
from graphpose.io.session_folder import read_session
from graphpose.model.estimate import DeviationSummary, Estimate, joint_deviation_deg, summarise
from graphpose.model.kinematics import BodyModel
from graphpose.model.problem import SensorMode, problem_for_session

if TYPE_CHECKING:   # the backends' online classes, for the annotations only (they load when used)
    from solvers.fixed_lag.online import OnlineSmoother
    from solvers.pf.filter import ParticleFilter

__all__ = ["DeviationSummary", "Estimate", "deviation", "estimate", "online_estimator", "read_session", "rula",
           "rula_distribution"]


def estimate(session: Session, *, backend: str = "pf", sensors: SensorMode = "fused", seed: int = 0,
             progress=None, **options) -> Estimate:
    """Estimate the posture trajectory of ``session`` with one backend in one sensor mode.

    Args:
        session: a recorded or simulated session (:func:`read_session`).
        backend: ``pf``, ``pf-paper``, ``smoother``, ``fixed-lag`` or ``nlp`` (``graphpose estimate
            --help`` describes each).
        sensors: ``fused`` (robot and camera), ``robot`` or ``camera``.
        seed: every random choice of the run follows from it.
        progress: a callable of the fraction done, or None.
        **options: fields of :class:`solvers.registry.BackendOptions` (e.g. ``particles=500``,
            ``validity=True``, ``keypoint_offset_std_m=0.009``); an unknown name is a TypeError.

    A camera-only estimate of a session whose chair nobody measured (session.toml lists
    ``geometry.world_pelvis`` as unknown) first estimates the chair from the keypoints
    (:func:`graphpose.calibrate.chair.estimate_chair`; ``diagnostics["chair_estimate"]``).

    Raises:
        ValueError: an unknown backend or sensor mode, or options the backend refuses.
        ImportError: the backend's solver library is missing (the message names the extra).
    """
    from solvers.registry import BackendOptions  # backends load when used
    from solvers.registry import backend as backend_named

    chosen = backend_named(backend)
    settings = replace(BackendOptions(seed=seed), **options)
    session, chair = with_estimated_chair(session, sensors, settings.keypoint_std_px,
                                          settings.keypoint_offset_std_m)
    problem = problem_for_session(session, sensors)
    result = chosen.run(session, problem, settings, progress)
    if chair is not None:
        result.diagnostics["chair_estimate"] = chair.summary()
    return result


@overload
def online_estimator(session: Session, *, backend: Literal["fixed-lag"], sensors: SensorMode = "fused",
                     seed: int = 0, t0: float | None = None, **options) -> OnlineSmoother: ...


@overload
def online_estimator(session: Session, *, backend: Literal["pf", "pf-paper"] = "pf", sensors: SensorMode = "fused",
                     seed: int = 0, t0: float | None = None, **options) -> ParticleFilter: ...


def online_estimator(session: Session, *, backend: str = "pf", sensors: SensorMode = "fused", seed: int = 0,
                     t0: float | None = None, **options) -> ParticleFilter | OnlineSmoother:
    """An online estimator for live data in the set-up of ``session`` (its subject, camera and
    robot base; the session's streams are not used): call ``update_robot(t, measurement)`` and
    ``update_camera(t, pixels, confidence)`` in time order; the second returns the current
    estimate (``.q``; the particle filter's ``.std`` and ``.ess``, the fixed-lag smoother's
    ``.q_lag`` at ``.t_lag``). ``backend``: ``pf``, ``pf-paper`` or ``fixed-lag``; ``t0``
    (default: the session's first sample) is when the stream starts; ``**options`` as for
    :func:`estimate`."""
    from solvers.registry import BackendOptions
    from solvers.registry import online_estimator as registry_online  # backends load when used

    if t0 is None:
        t0 = min(float(s.t[0]) for s in (session.robot, session.keypoints) if len(s))
    problem = problem_for_session(session, sensors)
    online = registry_online(backend, problem, replace(BackendOptions(seed=seed), **options), t0)
    return cast("ParticleFilter | OnlineSmoother", online)     # the registry's, by the backend's name


def rula(estimate: Estimate | PostureFile, body: BodyModel, profile: RulaProfile = RulaProfile(),
         thresholds: RulaThresholds = RulaThresholds()) -> tuple[Measurements, WorksheetScores]:
    """The RULA worksheet of every time step of ``estimate`` (an :class:`Estimate`, or a posture
    file read by :func:`graphpose.io.posture_file.read_posture_file`) for the subject ``body``: the
    measurements taken from the posture and every worksheet score (McAtamney & Corlett 1993)."""
    return score_postures(body, estimate.q, profile, thresholds)


RULA_SAMPLES = 200
"""Posterior draws per step for :func:`rula_distribution`'s default."""


def rula_distribution(estimate: Estimate | PostureFile, body: BodyModel, *, samples: int = RULA_SAMPLES,
                      seed: int = 0, profile: RulaProfile = RulaProfile(),
                      thresholds: RulaThresholds = RulaThresholds()):
    """(T, 7) probability of each grand score per step, the posture drawn from N(q, q_std^2)
    (independent joints, centred on the estimate as written), or None when ``estimate`` has no
    standard deviations (``q_std``)."""
    if estimate.q_std is None:
        return None
    return grand_score_distribution(body, estimate.q, estimate.q_std, samples, seed, profile, thresholds)


def deviation(estimate: Estimate | PostureFile, reference: PostureTrack | PostureFile) -> DeviationSummary:
    """How far ``estimate`` is from ``reference`` (a session's ``reference``: MoCap re-targeted, or
    the simulator's truth), as the paper reports it: the absolute joint-angle deviation, degrees,
    pooled over the joints and the estimate's steps that the reference covers (interpolated
    linearly), as the median, the 75th percentile and the upper whisker of its box plot.

    Raises:
        ValueError: the reference covers none of the estimate's steps.
    """
    d = joint_deviation_deg(np.asarray(estimate.t), np.asarray(estimate.q), np.asarray(reference.t),
                            np.asarray(reference.q))
    if d.size == 0:
        span = f"{reference.t[0]:.2f}-{reference.t[-1]:.2f} s" if len(reference.t) else "empty"
        raise ValueError(f"the reference ({span}) covers none of the estimate's {len(estimate.t)} steps")
    return summarise(d)

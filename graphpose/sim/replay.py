"""Sessions that replay recorded motion instead of the task generator's.

A posture trajectory (for example motion capture re-targeted onto the model, ``graphpose
retarget``) drives the same simulated stylus and camera as :func:`~graphpose.sim.simulate.simulate_session`:
the robot records the stylus of the model's chain in that posture, the camera sees OpenPose-like
detections. When the recording's own landmarks are given (the MoCap's joint centres in the
pelvis frame), the camera sees *them*, not the model's, and they are the truth the estimate's
landmarks are scored against: the estimators then meet a body that is not their rigid chain
and motion that no task generator made.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphpose.io.session import PostureTrack, Session, Subject
from graphpose.model.geometry import Transform
from graphpose.model.joints import JOINTS, N_JOINTS
from graphpose.model.kinematics import LANDMARKS, BodyModel, SegmentLengths, forward_kinematics
from graphpose.sim.simulate import (
    SimulatedSession,
    SimulationSettings,
    camera_stream,
    default_camera,
    robot_base,
    simulated_robot_stream,
)

MIN_DURATION_S = 1.0
"""A recording shorter than this makes no session worth estimating."""


@dataclass(frozen=True, eq=False)
class RecordedMotion:
    """A posture trajectory to replay, with the body that made it."""

    name: str
    t: np.ndarray
    """(N,) s, strictly increasing."""
    q: np.ndarray
    """(N, 10) rad, model joint order."""
    lengths: SegmentLengths
    stature: float | None = None
    """m, when known."""
    landmarks: np.ndarray | None = None
    """(N, 6, 3) the recording's own landmarks (:data:`LANDMARKS` order) in the pelvis frame, m,
    NaN where it lacks one; None: the model's landmarks of :attr:`q` are the truth."""
    source: str = ""
    """Where the motion came from (file, re-targeting, frame rate), for the truth file."""

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=float)
        q = np.asarray(self.q, dtype=float)
        where = f"recorded motion {self.name!r}"
        if t.ndim != 1 or q.shape != (len(t), N_JOINTS):
            raise ValueError(f"{where}: expected t (N,) and q (N, {N_JOINTS}), got {t.shape} and {q.shape}")
        if len(t) < 4 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise ValueError(f"{where}: needs at least 4 samples at strictly increasing finite times")
        if not np.all(np.isfinite(q)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(q), axis=1))[0])
            raise ValueError(f"{where}: posture at sample {bad} (t = {t[bad]:.3f} s) is not finite")
        if t[-1] - t[0] < MIN_DURATION_S:
            raise ValueError(f"{where}: lasts {t[-1] - t[0]:.2f} s; at least {MIN_DURATION_S:g} s is needed")
        if self.landmarks is not None and np.shape(self.landmarks) != (len(t), len(LANDMARKS), 3):
            raise ValueError(f"{where}: landmarks must be (N, {len(LANDMARKS)}, 3), got {np.shape(self.landmarks)}")
        object.__setattr__(self, "t", t - t[0])
        object.__setattr__(self, "q", q)

    @property
    def duration(self) -> float:
        return float(self.t[-1])


def _spline(t: np.ndarray, y: np.ndarray):
    """A C2 cubic spline through the samples (natural ends), evaluated with its derivative."""
    from scipy.interpolate import CubicSpline  # loaded when motion is replayed, not with every command

    return CubicSpline(t, y, axis=0, bc_type="natural")


def _landmarks_at(motion: RecordedMotion, t: np.ndarray, body: BodyModel) -> np.ndarray:
    """(F, 6, 3) world-frame truth landmarks at ``t``: the recording's own where it has them,
    else the model's of the replayed posture."""
    model = forward_kinematics(body, _spline(motion.t, motion.q)(t)).landmarks
    if motion.landmarks is None:
        return model
    own = np.empty((len(t), len(LANDMARKS), 3))
    for i in range(len(LANDMARKS)):
        for a in range(3):
            own[:, i, a] = np.interp(t, motion.t, motion.landmarks[:, i, a])
    world = body.T_world_pelvis.apply(own)
    return np.where(np.isfinite(world), world, model)


def simulate_replay(motion: RecordedMotion, seed: int,
                    settings: SimulationSettings = SimulationSettings(),
                    T_world_pelvis: Transform | None = None) -> SimulatedSession:
    """One session of ``motion`` (its whole length; ``settings.duration`` is not used), with the
    simulator's camera, robot, detector and noise, reproducible from ``seed``."""
    body = BodyModel(motion.lengths) if T_world_pelvis is None else BodyModel(motion.lengths, T_world_pelvis)
    rng = np.random.default_rng([seed, 0x5E9, len(motion.t)])
    q_work = np.median(motion.q, axis=0)
    spline = _spline(motion.t, motion.q)
    rate = spline.derivative()

    duration = motion.duration
    camera_t = np.arange(0.0, duration, 1.0 / settings.camera_rate)
    robot_t = np.arange(0.0, duration, 1.0 / settings.robot_rate)
    q_rob = np.clip(spline(robot_t), [j.lower for j in JOINTS], [j.upper for j in JOINTS])
    T_world_robot = robot_base(body, q_work)
    robot = simulated_robot_stream(body, T_world_robot, robot_t, q_rob, rate(robot_t), settings.robot, rng)

    camera = default_camera(body, q_work, settings)
    landmarks = _landmarks_at(motion, camera_t, body)
    stature = motion.stature or _stature_from(motion.lengths)
    detections, occluded, kept, keypoints = camera_stream(camera, body, landmarks, stature, camera_t, rng, settings)
    frames = np.flatnonzero(kept)

    q_cam = spline(camera_t)
    session = Session(
        name=motion.name + ("_occluded" if settings.occlusion else ""),
        subject=Subject(motion.name, motion.lengths, stature, None),
        camera=camera, keypoints=keypoints, robot=robot,
        T_world_pelvis=body.T_world_pelvis, T_world_robot=T_world_robot, task=None,
        reference=PostureTrack(camera_t[kept], q_cam[kept]),
    )
    return SimulatedSession(session, [detections[i][None] for i in frames], PostureTrack(camera_t[kept], q_cam[kept]),
                            landmarks[kept], occluded[kept], None, seed, settings, motion.source)


def _stature_from(lengths: SegmentLengths) -> float:
    """Stature by the same Drillis & Contini ratios as :meth:`SegmentLengths.from_stature`,
    from the arm and trunk segments (the head and legs the camera's extra keypoints need)."""
    nominal = SegmentLengths.from_stature(1.0).as_array()
    return float(np.clip(np.median(lengths.as_array()[:4] / nominal[:4]), 1.0, 2.5))

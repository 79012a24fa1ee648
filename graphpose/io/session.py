"""A recorded (or simulated) session in memory: typed, validated arrays, each stream on its own clock.

The on-disk layout (README, "Recorded sessions") is read by :mod:`graphpose.io.session_folder`.
Camera frames and robot samples keep their own time stamps (one clock, seconds); backends
consume them as they are, in time order.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from graphpose.model.camera import Camera
from graphpose.model.geometry import Transform
from graphpose.model.joints import N_JOINTS
from graphpose.model.keypoints import OBSERVED_LANDMARKS
from graphpose.model.kinematics import BodyModel, SegmentLengths
from graphpose.model.observations import StylusMeasurement

SESSION_FORMAT = "graphpose-session/1"


def _frozen(a, dtype: npt.DTypeLike = float) -> np.ndarray:
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class KeypointStream:
    """The operator's OpenPose keypoints, one row per camera frame that was written."""

    t: np.ndarray
    """(F,) frame times, s, strictly increasing."""
    frame: np.ndarray
    """(F,) frame numbers, from the JSON file names."""
    pixels: np.ndarray
    """(F, K, 2) detections of ``landmarks``, px; NaN where OpenPose found nothing."""
    confidence: np.ndarray
    """(F, K) OpenPose confidence in [0, 1]; 0 where nothing was found."""
    landmarks: tuple[str, ...] = OBSERVED_LANDMARKS
    """Model landmarks in the order of the K axis."""
    layout: str = "BODY_25"
    """The OpenPose model the JSON came from."""
    ambiguous_frames: tuple[int, ...] = ()
    """Frame numbers where several people could have been the operator."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", _frozen(self.t))
        object.__setattr__(self, "frame", _frozen(self.frame, np.int64))
        object.__setattr__(self, "pixels", _frozen(self.pixels))
        object.__setattr__(self, "confidence", _frozen(self.confidence))
        F, K = len(self.t), len(self.landmarks)
        if self.frame.shape != (F,) or self.pixels.shape != (F, K, 2) or self.confidence.shape != (F, K):
            raise ValueError(f"keypoint stream shapes disagree: t {self.t.shape}, frame {self.frame.shape}, "
                             f"pixels {self.pixels.shape}, confidence {self.confidence.shape}, {K} landmarks")
        if F and (not np.all(np.isfinite(self.t)) or np.any(np.diff(self.t) <= 0)):
            raise ValueError("keypoint frame times must be finite and strictly increasing")

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class RobotStream:
    """The leader robot's stylus trajectory, robot base frame, at the robot's own rate."""

    t: np.ndarray
    """(R,) sample times, s, strictly increasing."""
    position: np.ndarray
    """(R, 3) stylus point, m."""
    rotation: np.ndarray
    """(R, 3, 3) ``R_robot_stylus``."""
    linear_velocity: np.ndarray
    """(R, 3) m/s."""
    angular_velocity: np.ndarray
    """(R, 3) rad/s."""

    def __post_init__(self) -> None:
        for name in ("t", "position", "rotation", "linear_velocity", "angular_velocity"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        R = len(self.t)
        shapes = {"position": (R, 3), "rotation": (R, 3, 3), "linear_velocity": (R, 3), "angular_velocity": (R, 3)}
        for name, shape in shapes.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"robot stream {name}: expected shape {shape}, got {getattr(self, name).shape}")
        if R and (not np.all(np.isfinite(self.t)) or np.any(np.diff(self.t) <= 0)):
            raise ValueError("robot sample times must be finite and strictly increasing")

    def __len__(self) -> int:
        return len(self.t)

    def measurement(self, index: int | slice | np.ndarray = slice(None)) -> StylusMeasurement:
        """Samples as a (batched) stylus measurement."""
        return StylusMeasurement(self.position[index], self.rotation[index],
                                 self.linear_velocity[index], self.angular_velocity[index])


@dataclass(frozen=True, eq=False)
class PostureTrack:
    """A posture over time: a reference (MoCap re-targeted, or the simulator's truth) or an estimate."""

    t: np.ndarray
    """(T,) s."""
    q: np.ndarray
    """(T, 10) joint angles, rad, model order."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", _frozen(self.t))
        object.__setattr__(self, "q", _frozen(self.q))
        if self.q.shape != (len(self.t), N_JOINTS):
            raise ValueError(f"posture track: expected q of shape ({len(self.t)}, {N_JOINTS}), got {self.q.shape}")


@dataclass(frozen=True, eq=False)
class Subject:
    """Who sits on the chair."""

    name: str
    lengths: SegmentLengths = field(default_factory=SegmentLengths)
    stature: float | None = None
    """m, when known."""
    sex: str | None = None
    """"female" or "male", when known."""


@dataclass(frozen=True, eq=False)
class Session:
    """Everything one trial recorded, plus the fixed geometry needed to interpret it."""

    name: str
    subject: Subject
    camera: Camera
    """Calibrated camera with extrinsics."""
    keypoints: KeypointStream
    robot: RobotStream
    T_world_pelvis: Transform
    """The chair: pelvis (MidHip) frame in the world."""
    T_world_robot: Transform
    """Robot base frame in the world."""
    T_grasp_stylus: Transform = field(default_factory=Transform.identity)
    """Stylus frame in the hand frame at the grasp point."""
    task: str | None = None
    reference: PostureTrack | None = None
    """Reference posture for evaluation, when recorded."""
    path: Path | None = None
    """Folder the session was read from."""
    unknown: tuple[str, ...] = ()
    """The geometry and subject values that are placeholders, not measurements (session.toml's
    ``unknown``), e.g. ``geometry.world_pelvis`` when nobody measured the chair."""

    def __post_init__(self) -> None:
        if self.camera.T_camera_world is None:
            raise ValueError(f"session {self.name}: the camera has no extrinsics (rvec/tvec)")

    @property
    def body(self) -> BodyModel:
        return BodyModel(self.subject.lengths, self.T_world_pelvis, self.T_grasp_stylus)

    def observations(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every robot sample and camera frame in time order (robot first at equal times):
        times, kinds (0 robot, 1 camera) and each one's index in its stream."""
        times = np.concatenate([self.robot.t, self.keypoints.t])
        kinds = np.concatenate([np.zeros(len(self.robot), int), np.ones(len(self.keypoints), int)])
        index = np.concatenate([np.arange(len(self.robot)), np.arange(len(self.keypoints))])
        order = np.lexsort((kinds, times))
        return times[order], kinds[order], index[order]

    def events(self) -> Iterator[tuple[float, int, int]]:
        """:meth:`observations` one at a time, in the same order, without arrays of the session's
        length: (time, kind, index in its stream)."""
        robot_t, camera_t = self.robot.t, self.keypoints.t
        before = np.searchsorted(robot_t, camera_t, side="right")   # robot samples up to each frame's time
        r = 0
        for i in range(len(camera_t)):
            n = int(before[i])
            while r < n:
                yield float(robot_t[r]), 0, r
                r += 1
            yield float(camera_t[i]), 1, i
        for rest in range(r, len(robot_t)):
            yield float(robot_t[rest]), 0, rest

    @property
    def n_observations(self) -> int:
        """Robot samples and camera frames: the length of :meth:`events`."""
        return len(self.robot) + len(self.keypoints)

    @property
    def start(self) -> float | None:
        """The first robot sample's or camera frame's time, s (None when the session has neither)."""
        starts = [float(s.t[0]) for s in (self.keypoints, self.robot) if len(s)]
        return min(starts) if starts else None

    @property
    def duration(self) -> float:
        starts = [s.t[0] for s in (self.keypoints, self.robot) if len(s)]
        ends = [s.t[-1] for s in (self.keypoints, self.robot) if len(s)]
        return float(max(ends) - min(starts)) if starts else 0.0


def thinned_robot(session: Session, max_rate_hz: float) -> Session:
    """``session`` with every k-th robot sample only, k the smallest that brings the robot's median
    rate to at most ``max_rate_hz`` (the session itself when it already is)."""
    if not max_rate_hz > 0:
        raise ValueError(f"max_rate_hz must be positive, got {max_rate_hz}")
    rb = session.robot
    if len(rb.t) < 2:
        return session
    rate = 1.0 / float(np.median(np.diff(rb.t)))
    k = max(1, math.ceil(rate / max_rate_hz - 1e-9))
    if k == 1:
        return session
    robot = RobotStream(rb.t[::k], rb.position[::k], rb.rotation[::k], rb.linear_velocity[::k],
                        rb.angular_velocity[::k])
    return replace(session, robot=robot)


def session_until(session: Session, t_end: float) -> Session:
    """The part of ``session`` up to ``t_end`` (inclusive): what an online estimator has seen by
    then (both streams and the reference cut there)."""
    kp, rb = session.keypoints, session.robot
    k, r = kp.t <= t_end, rb.t <= t_end
    keypoints = replace(kp, t=kp.t[k], frame=kp.frame[k], pixels=kp.pixels[k], confidence=kp.confidence[k])
    robot = RobotStream(rb.t[r], rb.position[r], rb.rotation[r], rb.linear_velocity[r], rb.angular_velocity[r])
    reference = None
    if session.reference is not None:
        keep = session.reference.t <= t_end
        reference = PostureTrack(session.reference.t[keep], session.reference.q[keep]) if keep.any() else None
    return replace(session, keypoints=keypoints, robot=robot, reference=reference)

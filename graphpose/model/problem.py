"""The estimation problem every backend solves: the paper's Eqs. 2, 4 and 5 as one description.

A :class:`Problem` names the body, the motion model, the sensors in use and the joint limits.
The residuals themselves live beside their models (:mod:`graphpose.model.observations`,
:mod:`graphpose.model.motion`, :mod:`graphpose.model.joints`); a backend sums their squares:

- ``camera`` (Eq. 2): keypoint residuals + motion residuals, subject to the joint limits;
- ``robot`` (Eq. 4): stylus residuals + motion residuals (+ the optional velocity-smoothness
  term), subject to the joint limits;
- ``fused`` (Eq. 5): both sensors' residuals + motion residuals, subject to the joint limits.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from graphpose.model.joints import LIMIT_STD
from graphpose.model.kinematics import BodyModel
from graphpose.model.motion import MotionModel
from graphpose.model.observations import KeypointSensor, StylusSensor

SensorMode = Literal["robot", "camera", "fused"]
SENSOR_MODES: tuple[SensorMode, ...] = ("robot", "camera", "fused")


@dataclass(frozen=True, eq=False)
class Problem:
    """What to estimate and from what."""

    body: BodyModel = field(default_factory=BodyModel)
    motion: MotionModel = field(default_factory=MotionModel)
    stylus: StylusSensor | None = None
    """The robot sensor; needed by the ``robot`` and ``fused`` modes."""
    keypoints: KeypointSensor | None = None
    """The camera sensor; needed by the ``camera`` and ``fused`` modes."""
    mode: SensorMode = "fused"
    limit_std: float = LIMIT_STD
    """Softness of the joint-limit hinge for backends without hard bounds, rad."""

    def __post_init__(self) -> None:
        if self.mode not in SENSOR_MODES:
            raise ValueError(f"mode must be one of {', '.join(SENSOR_MODES)}, got {self.mode!r}")
        if self.uses_stylus and self.stylus is None:
            raise ValueError(f"mode {self.mode!r} needs the robot's StylusSensor")
        if self.uses_keypoints and self.keypoints is None:
            raise ValueError(f"mode {self.mode!r} needs the camera's KeypointSensor")
        if not self.limit_std > 0:
            raise ValueError(f"limit_std must be positive, got {self.limit_std}")

    @property
    def uses_stylus(self) -> bool:
        return self.mode in ("robot", "fused")

    @property
    def uses_keypoints(self) -> bool:
        return self.mode in ("camera", "fused")

    def require_stylus(self) -> StylusSensor:
        """The robot sensor, for code that uses it (a clear error if this problem has none)."""
        if self.stylus is None:
            raise ValueError(f"this {self.mode!r} problem has no robot StylusSensor")
        return self.stylus

    def require_keypoints(self) -> KeypointSensor:
        """The camera sensor, for code that uses it (a clear error if this problem has none)."""
        if self.keypoints is None:
            raise ValueError(f"this {self.mode!r} problem has no camera KeypointSensor")
        return self.keypoints


def problem_for_session(session, mode: SensorMode = "fused", *, motion: MotionModel | None = None,
                        stylus_std: tuple[float, ...] | None = None,
                        keypoint_std_px: tuple[float, ...] | None = None,
                        confidence_threshold: float = 0.3) -> Problem:
    """The problem of one recorded session (:class:`graphpose.io.session.Session`) in ``mode``;
    noise defaults are the paper's."""
    stylus = (StylusSensor(session.T_world_robot) if stylus_std is None
              else StylusSensor(session.T_world_robot, stylus_std))
    landmarks = session.keypoints.landmarks
    keypoints = KeypointSensor(session.camera, landmarks, confidence_threshold=confidence_threshold) \
        if keypoint_std_px is None else KeypointSensor(session.camera, landmarks, keypoint_std_px,
                                                       confidence_threshold=confidence_threshold)
    return Problem(session.body, motion or MotionModel(), stylus, keypoints, mode)

"""The mapping of a motion-capture file's point names onto the model's landmarks (and, for BVH,
the hand's orientation)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from graphpose.io.mocap.trajectories import MarkerTrajectories, frozen_array
from graphpose.model.kinematics import LANDMARKS

Alternatives = tuple[tuple[str, ...], ...]

HAND_FRAME_CMU = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
"""``R_joint_hand`` for the CMU/MotionBuilder ``RightHand`` joint: in the BVH rest pose (T-pose,
right arm along -x, thumb forward +z, palm down) the model's hand frame (x = thumb direction,
y = from the fingers to the wrist, z = back of the hand) is (z, x, y) of the joint's frame, and
that rest pose is the model's neutral forearm (mid-position) and wrist."""


@dataclass(frozen=True, eq=False)
class LandmarkMapping:
    """How to compute the model's landmarks (and the hips, for the pelvis axis) from named points.

    Each entry lists alternatives in order of preference; an alternative is a tuple of point
    names whose mean is the landmark. The first alternative whose names all exist in the file
    is used. Names match case-insensitively, ignoring a ``prefix:`` (C3D subject, Mixamo).
    """

    points: Mapping[str, Alternatives]
    """Keys: landmarks of :data:`LANDMARKS` plus ``RHip`` and ``LHip``."""
    hand: tuple[tuple[str, np.ndarray], ...] = ()
    """Alternatives for the hand orientation: (joint name, ``R_joint_hand``) of a BVH joint."""

    def replaced(self, points: Mapping[str, Sequence[str]]) -> LandmarkMapping:
        """A copy in which each landmark named in ``points`` is the mean of exactly those names.

        Raises:
            ValueError: a key is not a landmark (nor RHip/LHip) or has no names.
        """
        known = LANDMARKS + ("RHip", "LHip")
        new = dict(self.points)
        for key, names in points.items():
            if key not in known:
                raise ValueError(f"unknown landmark {key!r}; the landmarks are {', '.join(known)}")
            names = tuple(n.strip() for n in names if n.strip())
            if not names:
                raise ValueError(f"landmark {key!r}: no point names given")
            new[key] = (names,)
        return LandmarkMapping(new, self.hand)


DEFAULT_MAPPING = LandmarkMapping({
    # MidHip: mid-point of the hip joint centres (BVH UpLeg joints, BODY_25 keypoints, hip
    # joint centres); with Plug-in-Gait pelvis markers only, the centroid of the four (a few cm
    # above and in front of the hip centres).
    "MidHip": (("MidHip",), ("LeftUpLeg", "RightUpLeg"), ("RHip", "LHip"), ("RHJC", "LHJC"),
               ("RASI", "LASI", "RPSI", "LPSI")),
    "RHip": (("RightUpLeg",), ("RHip",), ("RHJC",), ("RASI", "RPSI")),
    "LHip": (("LeftUpLeg",), ("LHip",), ("LHJC",), ("LASI", "LPSI")),
    # Neck: the model's is the mid-point of the shoulder joints, so that first; then a neck
    # point the source defines, then the mid-point of C7 and the sternal notch (ISB thorax).
    "Neck": (("RightArm", "LeftArm"), ("RShoulder", "LShoulder"), ("AcromionR", "AcromionL"),
             ("RSHO", "LSHO"), ("Neck",), ("C7", "CLAV")),
    # RShoulder: the shoulder joint centre, or the acromion as given (it lies 3-5 cm above and
    # lateral of the glenohumeral centre; the upper arm length absorbs most of it).
    "RShoulder": (("RShoulder",), ("RightArm",), ("RGHJC",), ("AcromionR",), ("RSHO",)),
    # RElbow: the joint centre, or the mid-point of the epicondyles, or the lateral one as given.
    "RElbow": (("RElbow",), ("RightForeArm",), ("RElbowJC",), ("MedialEpicondyleR", "LateralEpicondyleR"),
               ("RMEL", "RELB"), ("RELB",)),
    # RWrist: the joint centre, or the mid-point of the radial and ulnar styloids (Plug-in-Gait
    # RWRA/RWRB).
    "RWrist": (("RWrist",), ("RightHand",), ("RWristJC",), ("RadialStyloidR", "UlnarStyloidR"),
               ("RWRA", "RWRB")),
    "Grasp": (("Grasp",),),
}, hand=(("RightHand", HAND_FRAME_CMU),))
"""Names of the CMU/MotionBuilder BVH skeleton, OpenPose BODY_25/BODY_25B (Pose2Sim TRC),
graphpose's own CSV, anatomical landmarks (Kinetics Toolkit C3D) and Plug-in-Gait markers."""


@dataclass(frozen=True, eq=False)
class ModelLandmarks:
    """Motion capture expressed as the model's landmarks, world frame, m; NaN where unobserved."""

    t: np.ndarray
    """(T,) s."""
    frame: np.ndarray
    """(T,) the file's frame numbers."""
    points: np.ndarray
    """(T, 6, 3) in :data:`LANDMARKS` order."""
    hips: np.ndarray
    """(T, 2, 3) right and left hip, for the pelvis axis."""
    hand_rotation: np.ndarray | None
    """(T, 3, 3) ``R_world_hand`` in the model's hand-frame convention, when the source has it."""
    sources: Mapping[str, str]
    """What each landmark (and ``RHip``, ``LHip``, ``hand``) was computed from ("" = not available)."""
    source: str = ""
    rate: float | None = None
    notes: tuple[str, ...] = ()

    def observed(self) -> np.ndarray:
        """(T, 6) bool: the landmark is finite in that frame."""
        return np.all(np.isfinite(self.points), axis=-1)


def _normalise(name: str) -> str:
    return name.rsplit(":", 1)[-1].strip().lower()


def model_landmarks(trajectories: MarkerTrajectories, mapping: LandmarkMapping = DEFAULT_MAPPING,
                    *, require: Sequence[str] = ("RShoulder", "RElbow", "RWrist")) -> ModelLandmarks:
    """The model's landmarks from a file's named points, by ``mapping``.

    Raises:
        ValueError: a landmark in ``require`` cannot be computed (the message lists what the
            file has), or two names of the file normalise to the same one.
    """
    by_name: dict[str, int] = {}
    for i, name in enumerate(trajectories.names):
        by_name.setdefault(_normalise(name), i)
    T = len(trajectories)
    points = {}
    sources = {}
    for key in LANDMARKS + ("RHip", "LHip"):
        value = np.full((T, 3), np.nan)
        sources[key] = ""
        for alternative in mapping.points.get(key, ()):
            found = [by_name.get(_normalise(n)) for n in alternative]
            idx = [i for i in found if i is not None]
            if len(idx) == len(found):
                value = trajectories.positions[:, idx].mean(axis=1)  # NaN if any is a gap
                sources[key] = " + ".join(trajectories.names[i] for i in idx)
                if len(idx) > 1:
                    sources[key] = f"mean({sources[key]})"
                break
        points[key] = value
    missing = [k for k in require if not sources.get(k)]
    if missing:
        where = trajectories.source + (f":{trajectories.names_line}" if trajectories.names_line else "")
        looked_for = "; ".join("/".join("+".join(a) for a in mapping.points.get(k, ())) for k in missing)
        raise ValueError(f"{where}: cannot find the landmark(s) {', '.join(missing)} "
                         f"(looked for {looked_for}); "
                         f"the file has {', '.join(trajectories.names)}")
    hand_rotation = None
    sources["hand"] = ""
    orientations = {_normalise(k): v for k, v in trajectories.orientations.items()}
    for joint, R_joint_hand in mapping.hand:
        if _normalise(joint) in orientations:
            hand_rotation = orientations[_normalise(joint)] @ np.asarray(R_joint_hand, dtype=float)
            sources["hand"] = f"orientation of {joint}"
            break
    notes = list(trajectories.notes)
    for key in LANDMARKS + ("RHip", "LHip"):
        if sources[key]:
            gaps = float(np.mean(np.isnan(points[key][:, 0])))
            if gaps:
                notes.append(f"{key}: {100 * gaps:.1f}% of frames missing")
    return ModelLandmarks(
        frozen_array(trajectories.t), frozen_array(trajectories.frame, np.int64),
        frozen_array(np.stack([points[k] for k in LANDMARKS], axis=1)),
        frozen_array(np.stack([points["RHip"], points["LHip"]], axis=1)),
        None if hand_rotation is None else frozen_array(hand_rotation),
        sources, trajectories.source, trajectories.rate, tuple(notes))

"""OpenPose keypoint layouts, declared once as data, and which of them the model observes.

A layout lists the keypoint names in OpenPose's output order. The model's landmarks
(:data:`graphpose.model.kinematics.LANDMARKS`) are read from a layout by name; a landmark that a
layout does not output is the mean of named keypoints (COCO-18 has no MidHip: it is the mean
of RHip and LHip, as OpenPose's BODY_25 defines it).
"""

from __future__ import annotations

from dataclasses import dataclass

from graphpose.model.kinematics import LANDMARKS


@dataclass(frozen=True)
class KeypointLayout:
    """One OpenPose pose model's output."""

    name: str
    names: tuple[str, ...]
    """Keypoint names in output order (index = position in OpenPose's ``pose_keypoints_2d``)."""
    derived: tuple[tuple[str, tuple[str, ...]], ...] = ()
    """Landmarks this layout lacks, each as the mean of the keypoints named."""

    @property
    def size(self) -> int:
        return len(self.names)

    def sources(self, landmark: str) -> tuple[int, ...]:
        """Indices whose mean gives ``landmark`` in this layout.

        Raises:
            ValueError: the layout cannot provide the landmark.
        """
        if landmark in self.names:
            return (self.names.index(landmark),)
        for name, parts in self.derived:
            if name == landmark:
                return tuple(self.names.index(p) for p in parts)
        raise ValueError(f"keypoint layout {self.name} has no {landmark!r} (it has {', '.join(self.names)})")


BODY_25 = KeypointLayout("BODY_25", (
    "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "MidHip",
    "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar",
    "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel",
))
"""OpenPose's default model (doc/02_output.md, pose_keypoints_2d order)."""

COCO_18 = KeypointLayout("COCO_18", (
    "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist",
    "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar",
), derived=(("MidHip", ("RHip", "LHip")),))
"""OpenPose's COCO model (18 keypoints, no MidHip)."""

BODY_25B = KeypointLayout("BODY_25B", (
    "Nose", "LEye", "REye", "LEar", "REar", "LShoulder", "RShoulder", "LElbow", "RElbow",
    "LWrist", "RWrist", "LHip", "RHip", "LKnee", "RKnee", "LAnkle", "RAnkle", "Neck", "HeadTop",
    "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel",
), derived=(("MidHip", ("RHip", "LHip")),))
"""OpenPose's experimental BODY_25B model (COCO-like order, Neck at 17)."""

COCO_17 = KeypointLayout("COCO_17", (
    "Nose", "LEye", "REye", "LEar", "REar", "LShoulder", "RShoulder", "LElbow", "RElbow",
    "LWrist", "RWrist", "LHip", "RHip", "LKnee", "RKnee", "LAnkle", "RAnkle",
), derived=(("Neck", ("RShoulder", "LShoulder")), ("MidHip", ("RHip", "LHip"))))
"""The COCO keypoints (MS COCO's 17, as RTMPose / rtmlib and Pose2Sim write them in OpenPose-style
JSON): no Neck and no MidHip, each the mean of the two shoulders or hips."""

HALPE_26 = KeypointLayout("HALPE_26", COCO_17.names + (
    "Head", "Neck", "Hip", "LBigToe", "RBigToe", "LSmallToe", "RSmallToe", "LHeel", "RHeel",
), derived=(("MidHip", ("Hip",)),))
"""Halpe's 26 keypoints (Pose2Sim's default with RTMPose): COCO's 17, then Head, Neck, Hip (the
hips' midpoint, the model's MidHip) and the feet."""

LAYOUTS: dict[str, KeypointLayout] = {layout.name: layout
                                      for layout in (BODY_25, COCO_18, BODY_25B, COCO_17, HALPE_26)}

OBSERVED_LANDMARKS: tuple[str, ...] = ("Neck", "RShoulder", "RElbow", "RWrist", "MidHip")
"""What the paper observes: BODY_25 keypoints 1, 2, 3, 4 and 8 (the torso and the right arm)."""


def landmark_index(name: str) -> int:
    """Position of a model landmark in :data:`graphpose.model.kinematics.LANDMARKS`."""
    if name not in LANDMARKS:
        raise ValueError(f"unknown landmark {name!r}; the model's landmarks are {', '.join(LANDMARKS)}")
    return LANDMARKS.index(name)

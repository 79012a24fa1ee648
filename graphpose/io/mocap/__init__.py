"""Reference motion capture: readers for joint-centre and marker trajectories, and the mapping
of their names onto the model's landmarks.

Every reader returns :class:`MarkerTrajectories` (:mod:`~graphpose.io.mocap.trajectories`):
named points over time in metres, in graphpose's world frame (z up). One module per format:

- **BVH** (:func:`read_bvh`, :mod:`~graphpose.io.mocap.bvh`): joint positions and orientations
  by the BVH skeleton's own forward kinematics.
- **TRC** (:func:`read_trc`, :mod:`~graphpose.io.mocap.trc`): the OpenSim/Pose2Sim marker file.
- **C3D** (:func:`read_c3d`, :mod:`~graphpose.io.mocap.c3d`, optional extra ``c3d``: ezc3d).
- **CSV** (:func:`read_points_csv`, :mod:`~graphpose.io.mocap.points_csv`): graphpose's own
  ``t,<name>_x_m,<name>_y_m,<name>_z_m,...``.

:func:`read_mocap` reads any of them; :func:`model_landmarks` (:mod:`~graphpose.io.mocap.landmarks`)
maps the names onto the model's landmarks (:data:`DEFAULT_MAPPING`, documented there) and, for
BVH, reads the hand's orientation.
"""

from graphpose.io.mocap.bvh import BvhClip, BvhJoint, bvh_forward_kinematics, parse_bvh, read_bvh
from graphpose.io.mocap.c3d import read_c3d
from graphpose.io.mocap.formats import FORMATS, read_mocap
from graphpose.io.mocap.landmarks import (
    DEFAULT_MAPPING,
    HAND_FRAME_CMU,
    LandmarkMapping,
    ModelLandmarks,
    model_landmarks,
)
from graphpose.io.mocap.points_csv import read_points_csv
from graphpose.io.mocap.trajectories import CMU_UNIT_M, LENGTH_UNITS_M, Y_UP_TO_Z_UP, MarkerTrajectories
from graphpose.io.mocap.trc import read_trc

__all__ = [
    "CMU_UNIT_M", "Y_UP_TO_Z_UP", "LENGTH_UNITS_M", "MarkerTrajectories", "BvhJoint", "BvhClip", "parse_bvh",
    "bvh_forward_kinematics", "read_bvh", "read_trc", "read_c3d", "read_points_csv", "read_mocap", "FORMATS",
    "HAND_FRAME_CMU", "LandmarkMapping", "DEFAULT_MAPPING", "ModelLandmarks", "model_landmarks",
]

"""The model's constants packed into flat vectors, the inputs of its traced (CasADi) functions.

One compiled function then serves every subject, session and camera: the segment lengths, the
chair and stylus transforms, the robot base, the camera and the deviations are inputs. Each
vector has one :class:`Layout`, its named fields in order with their sizes, from which both the
packing (numpy) and the reading of the traced functions' symbols take their offsets.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Union

import numpy as np

from graphpose.model.camera import CameraParameters
from graphpose.model.kinematics import SEGMENTS, BodyModel, ChainFrames, evaluate_chain
from graphpose.model.observations import (
    STYLUS_RESIDUAL_SIZE,
    KeypointSensor,
    StylusSensor,
    stylus_residual_values,
)

Size = Union[int, "Layout"]


@dataclass(frozen=True)
class Layout:
    """A flat vector's named fields, in order, each of a fixed size (a field may be a layout)."""

    fields: tuple[tuple[str, Size], ...]

    @property
    def size(self) -> int:
        return sum(_size(size) for _, size in self.fields)

    def slice(self, name: str) -> slice:
        """Where field ``name`` lies in the vector."""
        start = 0
        for field, size in self.fields:
            if field == name:
                return slice(start, start + _size(size))
            start += _size(size)
        raise KeyError(f"no field {name!r} in {[f for f, _ in self.fields]}")

    def part(self, v, name: str):
        """Field ``name`` of ``v`` (a numpy or CasADi vector, or (..., size) rows)."""
        return v[..., self.slice(name)] if isinstance(v, np.ndarray) else v[self.slice(name)]

    def entries(self, v, name: str) -> list:
        """The entries of field ``name`` of ``v``, one by one."""
        where = self.slice(name)
        return [v[i] for i in range(where.start, where.stop)]

    def triple(self, v, name: str) -> tuple:
        """A 3-vector field of ``v``."""
        o = self._offset(name, 3)
        return (v[o], v[o + 1], v[o + 2])

    def columns(self, v, name: str, stored_by: str = "rows") -> tuple:
        """A rotation field of ``v`` as its three columns; its nine entries stored row by row
        (row-major) or column by column (``stored_by="columns"``)."""
        o = self._offset(name, 9)
        if stored_by == "rows":
            return tuple(tuple(v[o + 3 * i + j] for i in range(3)) for j in range(3))
        if stored_by == "columns":
            return tuple(tuple(v[o + 3 * j + i] for i in range(3)) for j in range(3))
        raise ValueError(f"stored_by must be 'rows' or 'columns', got {stored_by!r}")

    def pack(self, values: Mapping[str, object], rows: int | None = None) -> np.ndarray:
        """The vector of every field's value, given by name (a layout field packed already),
        checked against the sizes; with ``rows``, (rows, size): one vector per row, each value
        then (rows, its size) or reshapeable to it."""
        if set(values) != {name for name, _ in self.fields}:
            raise ValueError(f"pack needs the fields {[f for f, _ in self.fields]}, got {sorted(values)}")
        parts = []
        for name, size in self.fields:
            n = _size(size)
            value = np.asarray(values[name])
            if value.size != n * (1 if rows is None else rows):
                raise ValueError(f"field {name!r} has {n} entries per vector, got an array of shape {value.shape}")
            parts.append(value.ravel() if rows is None else value.reshape(rows, n))
        return np.concatenate(parts, axis=-1)

    def _offset(self, name: str, size: int) -> int:
        where = self.slice(name)
        if where.stop - where.start != size:
            raise ValueError(f"field {name!r} has {where.stop - where.start} entries, not {size}")
        return where.start


def _size(size: Size) -> int:
    return size if isinstance(size, int) else size.size


BODY_FRAMES = Layout((("R_world_pelvis", 9), ("t_world_pelvis", 3), ("R_grasp_stylus", 9), ("t_grasp_stylus", 3)))
"""The body's two fixed transforms (rotations row-major), :func:`body_frames_arguments`."""
BODY = Layout((("lengths", len(SEGMENTS)), ("frames", BODY_FRAMES)))
"""A body: its segment lengths and fixed transforms (:func:`body_parameters`)."""
ROBOT = Layout((("R_robot_world", 9), ("t_robot_world", 3), ("std", STYLUS_RESIDUAL_SIZE)))
"""The robot base and the stylus residual's 12 deviations (:func:`robot_parameters`)."""
MEASUREMENT = Layout((("position", 3), ("rotation", 9), ("linear_velocity", 3), ("angular_velocity", 3)))
"""A robot sample, the stylus rotation row-major (:func:`measurement_vector`)."""


def camera_layout(n_keypoints: int) -> Layout:
    """A camera and its keypoints' deviations (:func:`camera_parameters`)."""
    return Layout((("intrinsics", 4), ("distortion", 12), ("R_camera_world", 9), ("t_camera_world", 3),
                   ("std_px", n_keypoints)))


def camera_arguments(v, layout: Layout) -> CameraParameters:
    """The camera of a :func:`camera_layout` vector as the shared formulas take it."""
    fx, fy, cx, cy = layout.entries(v, "intrinsics")
    return CameraParameters(fx, fy, cx, cy, tuple(layout.entries(v, "distortion")),
                            layout.columns(v, "R_camera_world"), layout.triple(v, "t_camera_world"))


def body_frames_arguments(frames) -> tuple:
    """The fixed transforms of a :data:`BODY_FRAMES` vector as
    :func:`graphpose.model.kinematics.evaluate_chain` takes them."""
    return (BODY_FRAMES.columns(frames, "R_world_pelvis"), BODY_FRAMES.triple(frames, "t_world_pelvis"),
            BODY_FRAMES.columns(frames, "R_grasp_stylus"), BODY_FRAMES.triple(frames, "t_grasp_stylus"))


def packed_chain(cos, sin, lengths, frames) -> ChainFrames:
    """:func:`graphpose.model.kinematics.evaluate_chain` with the fixed transforms as a
    :data:`BODY_FRAMES` vector (the joint angles' ``cos`` and ``sin`` and the ``lengths`` entry by entry)."""
    return evaluate_chain(cos, sin, lengths, *body_frames_arguments(frames))


def packed_stylus_residual(ops, frames: ChainFrames, qdot, robot, measurement, stored_by: str = "rows") -> list:
    """:func:`graphpose.model.observations.stylus_residual_values` with the robot base and the
    deviations as a :data:`ROBOT` vector and the sample as a :data:`MEASUREMENT` vector (its
    rotation stored by rows or, ``stored_by="columns"``, by columns)."""
    measured = (MEASUREMENT.triple(measurement, "position"), MEASUREMENT.columns(measurement, "rotation", stored_by),
                MEASUREMENT.triple(measurement, "linear_velocity"), MEASUREMENT.triple(measurement, "angular_velocity"))
    return stylus_residual_values(ops, frames, qdot, ROBOT.columns(robot, "R_robot_world"),
                                  ROBOT.triple(robot, "t_robot_world"), measured, ROBOT.entries(robot, "std"))


def body_parameters(body: BodyModel) -> np.ndarray:
    """A body as its :data:`BODY` vector."""
    frames = BODY_FRAMES.pack({"R_world_pelvis": body.T_world_pelvis.rotation,
                               "t_world_pelvis": body.T_world_pelvis.translation,
                               "R_grasp_stylus": body.T_grasp_stylus.rotation,
                               "t_grasp_stylus": body.T_grasp_stylus.translation})
    return BODY.pack({"lengths": body.lengths.as_array(), "frames": frames})


def robot_parameters(sensor: StylusSensor) -> np.ndarray:
    """The stylus sensor as its :data:`ROBOT` vector (``T_robot_world``, the deviations)."""
    T = sensor.T_world_robot.inverse()
    return ROBOT.pack({"R_robot_world": T.rotation, "t_robot_world": T.translation, "std": sensor.std})


def camera_parameters(sensor: KeypointSensor) -> np.ndarray:
    """The keypoint sensor as its :func:`camera_layout` vector."""
    p = sensor.camera.parameters()
    return camera_layout(len(sensor.std_px)).pack({
        "intrinsics": [p.fx, p.fy, p.cx, p.cy], "distortion": p.distortion,
        "R_camera_world": np.array(p.R_camera_world).T,      # columns -> matrix
        "t_camera_world": p.t_camera_world, "std_px": sensor.std_px})


def measurement_vector(measurement) -> np.ndarray:
    """A robot sample as its :data:`MEASUREMENT` vector."""
    return MEASUREMENT.pack({"position": measurement.position, "rotation": measurement.rotation,
                             "linear_velocity": measurement.linear_velocity,
                             "angular_velocity": measurement.angular_velocity})

"""The model's constants packed into flat vectors, the inputs of its traced (CasADi) functions.

One compiled function then serves every subject, session and camera: the segment lengths, the
chair and stylus transforms, the robot base, the camera and the deviations are inputs.
"""

from __future__ import annotations

import numpy as np

from graphpose.model.kinematics import BodyModel
from graphpose.model.observations import KeypointSensor, StylusSensor


def columns_from_flat(v, offset: int) -> tuple:
    """Nine entries of a flat vector as a rotation's columns (row-major matrix entries); with
    :func:`triple_from_flat`, how a traced function reads the parameter vectors packed by
    :func:`body_parameters`, :func:`robot_parameters` and :func:`camera_parameters`."""
    return tuple(tuple(v[offset + 3 * i + j] for i in range(3)) for j in range(3))


def triple_from_flat(v, offset: int) -> tuple:
    return (v[offset], v[offset + 1], v[offset + 2])


def body_parameters(body: BodyModel) -> np.ndarray:
    """Lengths, ``T_world_pelvis`` and ``T_grasp_stylus`` as one vector (the ``body`` input)."""
    return np.concatenate([body.lengths.as_array(), body.T_world_pelvis.rotation.ravel(),
                           body.T_world_pelvis.translation, body.T_grasp_stylus.rotation.ravel(),
                           body.T_grasp_stylus.translation])


def robot_parameters(sensor: StylusSensor) -> np.ndarray:
    """``T_robot_world`` and the 12 deviations (the ``robot`` input)."""
    T = sensor.T_world_robot.inverse()
    return np.concatenate([T.rotation.ravel(), T.translation, sensor.std])


def camera_parameters(sensor: KeypointSensor) -> np.ndarray:
    """fx, fy, cx, cy, 12 distortion coefficients, ``T_camera_world``, the K deviations."""
    p = sensor.camera.parameters()
    R = np.array(p.R_camera_world).T      # columns -> matrix
    return np.concatenate([[p.fx, p.fy, p.cx, p.cy], p.distortion, R.ravel(), p.t_camera_world, sensor.std_px])


def measurement_vector(measurement) -> np.ndarray:
    return np.concatenate([np.ravel(measurement.position), np.ravel(measurement.rotation),
                           np.ravel(measurement.linear_velocity), np.ravel(measurement.angular_velocity)])

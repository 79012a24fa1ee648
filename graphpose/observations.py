"""The two sensors and their residuals: the robot's stylus (pose and twist) and the camera's keypoints.

Each residual is defined once on scalars (``*_values``), whitened by its noise, and evaluated
by every backend; the numpy functions add the analytic Jacobians. Conventions:

- stylus, 12 entries: position error ``p_pred - p_meas`` (robot frame, m); orientation error
  ``Log(R_meas^T R_pred)`` (rotation vector in the measured stylus frame, rad); linear
  velocity of the stylus point and angular velocity, predicted minus measured (robot frame,
  m/s and rad/s). The predicted twist is ``J(q) qdot``.
- keypoints, 2 per observed landmark: projected minus detected pixel, divided by the
  keypoint's deviation and multiplied by its weight. A keypoint that OpenPose did not find
  (confidence 0, or NaN coordinates) or found with a confidence below the threshold gets
  weight 0 and a residual of exactly 0: missing keypoints are data, not errors. Above the
  threshold the weight is ``sqrt(confidence)`` (``"weight"``: the information scales with the
  confidence) or 1 (``"mask"``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, NamedTuple, Sequence

import numpy as np

from graphpose.camera import Camera, CameraParameters, project_point
from graphpose.geometry import (
    Transform,
    array_from_columns,
    columns_of,
    so3_log,
    so3_right_jacobian_inverse,
)
from graphpose.joints import N_JOINTS, check_posture
from graphpose.keypoints import OBSERVED_LANDMARKS, landmark_index
from graphpose.kinematics import (
    ChainFrames,
    Kinematics,
    stylus_twist_jacobian,
    stylus_twist_of,
)
from graphpose.noise import paper_keypoint_std_px, paper_stylus_std
from graphpose.ops import (
    NUMPY,
    Mat3,
    Ops,
    Scalar,
    Vec3,
    add,
    columns_from_array,
    matmul,
    matTmat,
    matvec,
    vec_from_array,
)

ConfidenceWeighting = Literal["weight", "mask"]
STYLUS_RESIDUAL_SIZE = 12


def _std_tuple(values: Sequence[float], size: int, name: str) -> tuple[float, ...]:
    values = tuple(float(v) for v in np.ravel(np.asarray(values, dtype=float)))
    if len(values) != size or not all(np.isfinite(v) and v > 0 for v in values):
        raise ValueError(f"{name}: expected {size} positive finite deviations, got {values}")
    return values


@dataclass(frozen=True, eq=False)
class StylusSensor:
    """The leader robot: the stylus pose and twist in the robot base frame."""

    T_world_robot: Transform = field(default_factory=Transform.identity)
    """Robot base frame in the world frame."""
    std: tuple[float, ...] = paper_stylus_std()
    """Deviations of the 12 residual entries (default: the paper's Sigma_K)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "std", _std_tuple(self.std, STYLUS_RESIDUAL_SIZE, "StylusSensor.std"))


@dataclass(frozen=True, eq=False)
class KeypointSensor:
    """The camera and the OpenPose keypoints it observes."""

    camera: Camera
    """Calibrated camera with extrinsics."""
    landmarks: tuple[str, ...] = OBSERVED_LANDMARKS
    """Model landmarks observed, in the order of the measurement arrays."""
    std_px: tuple[float, ...] = paper_keypoint_std_px()
    """Deviation of each coordinate of each observed keypoint, px (default: the paper's Sigma_P)."""
    confidence_threshold: float = 0.3
    """Keypoints below this OpenPose confidence are dropped (Pose2Sim's default likelihood
    threshold; the paper gives none)."""
    confidence_weighting: ConfidenceWeighting = "weight"

    def __post_init__(self) -> None:
        if not isinstance(self.camera, Camera) or self.camera.T_camera_world is None:
            raise ValueError("KeypointSensor needs a Camera with extrinsics (T_camera_world)")
        object.__setattr__(self, "landmarks", tuple(self.landmarks))
        for name in self.landmarks:
            landmark_index(name)
        object.__setattr__(self, "std_px", _std_tuple(self.std_px, len(self.landmarks), "KeypointSensor.std_px"))
        if not 0.0 <= self.confidence_threshold <= 1.0:
            raise ValueError(f"confidence_threshold must be in [0, 1], got {self.confidence_threshold}")
        if self.confidence_weighting not in ("weight", "mask"):
            raise ValueError(f"confidence_weighting must be 'weight' or 'mask', got {self.confidence_weighting!r}")

    @property
    def landmark_indices(self) -> tuple[int, ...]:
        return tuple(landmark_index(name) for name in self.landmarks)

    def weights(self, pixels: np.ndarray, confidence: np.ndarray) -> np.ndarray:
        """(..., K) weights of detections; 0 for missing or low-confidence keypoints."""
        confidence = np.asarray(confidence, dtype=float)
        present = (np.all(np.isfinite(pixels), axis=-1) & np.isfinite(confidence)
                   & (confidence > 0.0) & (confidence >= self.confidence_threshold))
        if self.confidence_weighting == "mask":
            return present.astype(float)
        return np.where(present, np.sqrt(np.where(present, confidence, 0.0)), 0.0)


class StylusMeasurement(NamedTuple):
    """One (or a batch of) robot samples, robot base frame."""

    position: np.ndarray
    """(..., 3) stylus point, m."""
    rotation: np.ndarray
    """(..., 3, 3) ``R_robot_stylus``."""
    linear_velocity: np.ndarray
    """(..., 3) m/s."""
    angular_velocity: np.ndarray
    """(..., 3) rad/s."""


# The residuals on scalars: one definition for every backend.


def stylus_prediction_values(frames: ChainFrames, qdot: Sequence[Scalar], R_robot_world: Mat3,
                             t_robot_world: Vec3) -> tuple[Vec3, Mat3, Vec3, Vec3]:
    """Predicted stylus position, rotation, linear and angular velocity in the robot frame."""
    v_world, w_world = stylus_twist_of(frames, qdot)
    return (add(matvec(R_robot_world, frames.stylus_position), t_robot_world),
            matmul(R_robot_world, frames.R_world_stylus),
            matvec(R_robot_world, v_world), matvec(R_robot_world, w_world))


def stylus_residual_values(ops: Ops, frames: ChainFrames, qdot: Sequence[Scalar], R_robot_world: Mat3,
                           t_robot_world: Vec3, measured: tuple[Vec3, Mat3, Vec3, Vec3],
                           std: Sequence[Scalar]) -> list[Scalar]:
    """The 12 whitened stylus residual entries (see the module docstring)."""
    p, R, v, w = stylus_prediction_values(frames, qdot, R_robot_world, t_robot_world)
    p_m, R_m, v_m, w_m = measured
    rotation_error = so3_log(ops, matTmat(R_m, R))
    raw = [p[i] - p_m[i] for i in range(3)] + list(rotation_error) \
        + [v[i] - v_m[i] for i in range(3)] + [w[i] - w_m[i] for i in range(3)]
    return [r / s for r, s in zip(raw, std)]


def keypoint_residual_values(ops: Ops, frames: ChainFrames, camera: CameraParameters,
                             landmark_indices: Sequence[int], pixels: Sequence[tuple[Scalar, Scalar]],
                             weights: Sequence[Scalar], std_px: Sequence[Scalar]) -> list[Scalar]:
    """Whitened keypoint residuals, ``2 K`` entries (u then v of each keypoint).

    ``pixels`` of a keypoint with weight 0 must still be finite (any value): the residual is
    multiplied by the weight.
    """
    out = []
    for index, (u_m, v_m), weight, std in zip(landmark_indices, pixels, weights, std_px):
        u, v, _ = project_point(ops, camera, frames.landmarks[index])
        out += [(u - u_m) * (weight / std), (v - v_m) * (weight / std)]
    return out


# Batched numpy evaluation with analytic Jacobians.


class StylusResidual(NamedTuple):
    value: np.ndarray
    """(..., 12) whitened."""
    d_q: np.ndarray | None
    """(..., 12, 10)."""
    d_qdot: np.ndarray | None
    """(..., 12, 10)."""


class KeypointResidual(NamedTuple):
    value: np.ndarray
    """(..., K, 2) whitened and weighted."""
    weight: np.ndarray
    """(..., K) the weights applied (0 = not observed)."""
    in_front: np.ndarray
    """(..., K) whether the predicted landmark lies in front of the camera."""
    d_q: np.ndarray | None
    """(..., K, 2, 10)."""


def _triple(a: np.ndarray) -> Vec3:
    return (a[..., 0], a[..., 1], a[..., 2])


def stylus_residual(sensor: StylusSensor, kinematics: Kinematics, qdot: object,
                    measured: StylusMeasurement, *, jacobians: bool = False,
                    twist_jacobian: bool = True) -> StylusResidual:
    """Whitened stylus residual for a batch of states (and its Jacobians).

    ``kinematics`` comes from ``forward_kinematics(body, q, jacobians=jacobians)``; the
    measurement broadcasts against the batch (one robot sample for every particle).
    ``twist_jacobian=False`` leaves ``d_q`` of the twist rows zero (their second-order part,
    the costliest), for callers that only correct the pose in q.
    """
    qdot = check_posture(qdot, "qdot")
    frames = kinematics.frames
    T_robot_world = sensor.T_world_robot.inverse()
    R_rw = columns_from_array(T_robot_world.rotation)
    measured_scalars = (_triple(np.asarray(measured.position, dtype=float)),
                        columns_of(np.asarray(measured.rotation, dtype=float)),
                        _triple(np.asarray(measured.linear_velocity, dtype=float)),
                        _triple(np.asarray(measured.angular_velocity, dtype=float)))
    values = stylus_residual_values(NUMPY, frames, np.moveaxis(qdot, -1, 0), R_rw,
                                    vec_from_array(T_robot_world.translation), measured_scalars, sensor.std)
    value = np.stack(np.broadcast_arrays(*values), axis=-1)
    if not jacobians:
        return StylusResidual(value, None, None)

    J = kinematics.stylus_jacobian
    if J is None:
        raise ValueError("stylus Jacobians need forward_kinematics(..., jacobians=True)")
    batch = value.shape[:-1]
    Rrw = T_robot_world.rotation
    rotation_error = value[..., 3:6] * np.asarray(sensor.std[3:6])
    Jr_inv = array_from_columns(so3_right_jacobian_inverse(NUMPY, _triple(rotation_error)))
    R_ws_T = np.swapaxes(kinematics.stylus_rotation, -1, -2)
    d_q = np.zeros(batch + (STYLUS_RESIDUAL_SIZE, N_JOINTS))
    d_qdot = np.zeros(batch + (STYLUS_RESIDUAL_SIZE, N_JOINTS))
    d_q[..., 0:3, :] = Rrw @ J[..., :3, :]
    d_q[..., 3:6, :] = Jr_inv @ (R_ws_T @ J[..., 3:, :])
    if twist_jacobian:
        dtwist_dq = stylus_twist_jacobian(kinematics, qdot)
        d_q[..., 6:9, :] = Rrw @ dtwist_dq[..., :3, :]
        d_q[..., 9:12, :] = Rrw @ dtwist_dq[..., 3:, :]
    d_qdot[..., 6:9, :] = Rrw @ J[..., :3, :]
    d_qdot[..., 9:12, :] = Rrw @ J[..., 3:, :]
    inv_std = 1.0 / np.asarray(sensor.std)[:, None]
    return StylusResidual(value, d_q * inv_std, d_qdot * inv_std)


def keypoint_inputs(sensor: KeypointSensor, pixels: np.ndarray, confidence: object) -> tuple[np.ndarray, np.ndarray]:
    """What the keypoint residual formula takes: pixels with undetected (NaN) ones set to 0,
    and the weights (0 for a keypoint not detected or below the confidence threshold)."""
    pixels = np.asarray(pixels, dtype=float)
    return np.where(np.isfinite(pixels), pixels, 0.0), sensor.weights(pixels, confidence)


def keypoint_residual(sensor: KeypointSensor, kinematics: Kinematics, pixels: object,
                      confidence: object, *, jacobians: bool = False) -> KeypointResidual:
    """Whitened keypoint residuals for a batch of postures against detections.

    ``pixels`` (..., K, 2) and ``confidence`` (..., K) follow ``sensor.landmarks``; NaN
    pixels or zero confidence mean "not detected". They broadcast against the batch.
    """
    pixels = np.asarray(pixels, dtype=float)
    K = len(sensor.landmarks)
    if pixels.shape[-2:] != (K, 2):
        raise ValueError(f"keypoint pixels: expected shape (..., {K}, 2) for {', '.join(sensor.landmarks)}, "
                         f"got {pixels.shape}")
    observed, weight = keypoint_inputs(sensor, pixels, confidence)
    values = keypoint_residual_values(
        NUMPY, kinematics.frames, sensor.camera.parameters(), sensor.landmark_indices,
        [(observed[..., k, 0], observed[..., k, 1]) for k in range(K)],
        [weight[..., k] for k in range(K)], sensor.std_px)
    value = np.stack(np.broadcast_arrays(*values), axis=-1)
    value = value.reshape(value.shape[:-1] + (K, 2))
    points = kinematics.landmarks[..., list(sensor.landmark_indices), :]      # (..., K, 3)
    d_q = None
    if jacobians:
        if kinematics.landmark_jacobian is None:
            raise ValueError("keypoint Jacobians need forward_kinematics(..., jacobians=True)")
        _, in_front, d_uv = sensor.camera.project_with_jacobian(points)
        J_points = kinematics.landmark_jacobian[..., list(sensor.landmark_indices), :, :]  # (..., K, 3, 10)
        scale = (weight / np.asarray(sensor.std_px))[..., None, None]
        d_q = (d_uv @ J_points) * scale
    else:
        _, in_front = sensor.camera.project(points)
    return KeypointResidual(value, np.broadcast_to(weight, value.shape[:-1]), in_front, d_q)

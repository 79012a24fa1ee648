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

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from graphpose.model.camera import (
    Camera,
    CameraParameters,
    project_point,
    project_point_jacobian,
)
from graphpose.model.geometry import (
    Transform,
    array_from_columns,
    columns_of,
    so3_log,
    so3_right_jacobian_inverse,
)
from graphpose.model.joints import N_JOINTS, check_posture
from graphpose.model.keypoints import OBSERVED_LANDMARKS, landmark_index
from graphpose.model.kinematics import (
    ChainFrames,
    Kinematics,
    point_jacobian,
    stylus_twist_jacobian,
    stylus_twist_of,
)
from graphpose.model.noise import paper_keypoint_std_px, paper_stylus_std
from graphpose.model.ops import (
    NUMPY,
    Mat3,
    Ops,
    Scalar,
    Scalars,
    Vec3,
    add,
    columns_from_array,
    dot,
    matmul,
    matTmat,
    matTvec,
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

    def weights(self, pixels: np.ndarray, confidence: npt.ArrayLike) -> np.ndarray:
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


def stylus_prediction_values(frames: ChainFrames, qdot: Scalars, R_robot_world: Mat3,
                             t_robot_world: Vec3) -> tuple[Vec3, Mat3, Vec3, Vec3]:
    """Predicted stylus position, rotation, linear and angular velocity in the robot frame."""
    v_world, w_world = stylus_twist_of(frames, qdot)
    return (add(matvec(R_robot_world, frames.stylus_position), t_robot_world),
            matmul(R_robot_world, frames.R_world_stylus),
            matvec(R_robot_world, v_world), matvec(R_robot_world, w_world))


def stylus_residual_values(ops: Ops, frames: ChainFrames, qdot: Scalars, R_robot_world: Mat3,
                           t_robot_world: Vec3, measured: tuple[Vec3, Mat3, Vec3, Vec3],
                           std: Scalars) -> list[Scalar]:
    """The 12 whitened stylus residual entries (see the module docstring)."""
    p, R, v, w = stylus_prediction_values(frames, qdot, R_robot_world, t_robot_world)
    p_m, R_m, v_m, w_m = measured
    rotation_error = so3_log(ops, matTmat(R_m, R))
    raw = [p[i] - p_m[i] for i in range(3)] + list(rotation_error) \
        + [v[i] - v_m[i] for i in range(3)] + [w[i] - w_m[i] for i in range(3)]
    return [r / s for r, s in zip(raw, std)]


def keypoint_residual_values(ops: Ops, frames: ChainFrames, camera: CameraParameters,
                             landmark_indices: Sequence[int], pixels: Sequence[tuple[Scalar, Scalar]],
                             weights: Scalars, std_px: Scalars) -> list[Scalar]:
    """Whitened keypoint residuals, ``2 K`` entries (u then v of each keypoint).

    ``pixels`` of a keypoint with weight 0 must still be finite (any value): the residual is
    multiplied by the weight.
    """
    out = []
    for index, (u_m, v_m), weight, std in zip(landmark_indices, pixels, weights, std_px):
        u, v, _ = project_point(ops, camera, frames.landmarks[index])
        out += [(u - u_m) * (weight / std), (v - v_m) * (weight / std)]
    return out


def stylus_jacobian_values(ops: Ops, frames: ChainFrames, R_robot_world: Mat3, rotation_error: Vec3,
                           inverse_std: Scalars) -> tuple[list[list[Scalar]], list[list[Scalar]]]:
    """The whitened stylus residual's analytic Jacobians on scalars, ``(d_pose, d_twist)``: for
    each joint ``i`` (10 columns), ``d_pose[i]`` the 6 entries ``d (pose rows) / d q_i`` and
    ``d_twist[i]`` the 6 entries ``d (twist rows) / d qdot_i``.

    The formulas of :func:`stylus_residual` (``jacobians=True, twist_jacobian=False``), from the
    geometric Jacobian of the stylus (linear columns :func:`graphpose.model.kinematics.point_jacobian`
    of the stylus point, angular columns ``frames.axes``): pose rows ``[R_rw J_pos ;
    Jr^-1(rotation_error) R_ws^T J_rot] / std``, twist rows ``[R_rw J_pos ; R_rw J_rot] / std``.
    ``rotation_error`` is the unwhitened orientation error ``Log(R_meas^T R_pred)`` (the residual's
    entries 3:6 times their deviations); ``inverse_std`` the reciprocals of the 12 deviations (as
    :func:`stylus_residual` multiplies by them). The twist rows' ``d / d q`` (second order) is not
    here.
    """
    inv_std = list(inverse_std)
    Jr_inv = so3_right_jacobian_inverse(ops, rotation_error)
    d_pose, d_twist = [], []
    for linear, axis in zip(point_jacobian(frames, frames.stylus_position, N_JOINTS), frames.axes):
        v, w = matvec(R_robot_world, linear), matvec(R_robot_world, axis)  # type: ignore[arg-type]
        rotation = matvec(Jr_inv, matTvec(frames.R_world_stylus, axis))
        d_pose.append([x * k for x, k in zip(v + rotation, inv_std[:6])])
        d_twist.append([x * k for x, k in zip(v + w, inv_std[6:])])
    return d_pose, d_twist


def keypoint_jacobian_values(ops: Ops, frames: ChainFrames, camera: CameraParameters,
                             landmark_indices: Sequence[int], weights: Scalars,
                             std_px: Scalars) -> list[list[Scalar]]:
    """The analytic Jacobian ``d / d q`` of :func:`keypoint_residual_values` on scalars: ``2 K``
    rows (u then v of each keypoint) of 10 entries, 0.0 for the joints that do not move the
    landmark.

    The formula of :func:`keypoint_residual` (``jacobians=True``): the projection's derivative
    with respect to the world point (:func:`graphpose.model.camera.project_point_jacobian`, 2x3) times
    the landmark's :func:`graphpose.model.kinematics.point_jacobian`, times ``weight / std``.
    """
    rows = []
    for index, weight, std in zip(landmark_indices, weights, std_px):
        point = frames.landmarks[index]
        _, _, _, d_uv = project_point_jacobian(ops, camera, point)
        columns = point_jacobian(frames, point, frames.upstream[index])
        scale = weight / std
        for d in d_uv:
            rows.append([0.0 if column is None else dot(d, column) * scale for column in columns])
    return rows


# Batched numpy evaluation with analytic Jacobians.


class StylusResidual(NamedTuple):
    value: np.ndarray
    """(..., 12) whitened."""
    d_q: np.ndarray | None
    """(..., 12, 10)."""
    d_qdot: np.ndarray | None
    """(..., 12, 10)."""

    def jacobians(self) -> tuple[np.ndarray, np.ndarray]:
        """``(d_q, d_qdot)``, for a residual evaluated with ``jacobians=True`` (a clear error otherwise)."""
        if self.d_q is None or self.d_qdot is None:
            raise ValueError("this stylus residual was evaluated without its Jacobians (jacobians=True)")
        return self.d_q, self.d_qdot


class KeypointResidual(NamedTuple):
    value: np.ndarray
    """(..., K, 2) whitened and weighted."""
    weight: np.ndarray
    """(..., K) the weights applied (0 = not observed)."""
    in_front: np.ndarray
    """(..., K) whether the predicted landmark lies in front of the camera."""
    d_q: np.ndarray | None
    """(..., K, 2, 10)."""

    def jacobian(self) -> np.ndarray:
        """``d_q``, for a residual evaluated with ``jacobians=True`` (a clear error otherwise)."""
        if self.d_q is None:
            raise ValueError("this keypoint residual was evaluated without its Jacobian (jacobians=True)")
        return self.d_q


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
    frames = kinematics.scalar_frames()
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


def keypoint_inputs(sensor: KeypointSensor, pixels: npt.ArrayLike, confidence: npt.ArrayLike
                    ) -> tuple[np.ndarray, np.ndarray]:
    """What the keypoint residual formula takes: pixels with undetected (NaN) ones set to 0,
    and the weights (0 for a keypoint not detected or below the confidence threshold)."""
    pixels = np.asarray(pixels, dtype=float)
    return np.where(np.isfinite(pixels), pixels, 0.0), sensor.weights(pixels, confidence)


def keypoint_residual(sensor: KeypointSensor, kinematics: Kinematics, pixels: npt.ArrayLike,
                      confidence: npt.ArrayLike, *, jacobians: bool = False) -> KeypointResidual:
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
        NUMPY, kinematics.scalar_frames(), sensor.camera.parameters(), sensor.landmark_indices,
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

"""The camera: a pinhole with OpenCV's distortion model.

Projection follows ``cv2.projectPoints`` exactly (radial k1-k6 in the rational form,
tangential p1 p2, thin prism s1-s4; 4, 5, 8 or 12 coefficients). It is written once on
scalars (:func:`project_point`) so that the numpy batch and the CasADi graph are the same
formula; the numpy Jacobian with respect to the 3D point is its analytic derivative.

Extrinsics are ``T_camera_world`` (OpenCV's rvec/tvec: world -> camera). Image axes: ``u``
to the right, ``v`` down, pixel centres at integer coordinates, as in OpenCV. Its file (OpenCV
FileStorage YAML) is read and written by :mod:`graphpose.io.camera_file`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from graphpose.model.geometry import Transform, array_from_columns, cayley_rotation
from graphpose.model.ops import (
    NUMPY,
    Mat3,
    Ops,
    Scalar,
    Vec3,
    add,
    columns_from_array,
    matvec,
    vec_from_array,
)

DISTORTION_NAMES: tuple[str, ...] = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4")
SUPPORTED_DISTORTION_LENGTHS = (0, 4, 5, 8, 12)
MIN_DEPTH = 1e-6
"""Points closer to the image plane than this (metres, camera z) are flagged as not visible."""


class CameraParameters(NamedTuple):
    """The camera as scalars of one namespace (see :mod:`graphpose.model.ops`)."""

    fx: Scalar
    fy: Scalar
    cx: Scalar
    cy: Scalar
    distortion: tuple[Scalar, ...]
    """12 coefficients in :data:`DISTORTION_NAMES` order."""
    R_camera_world: Mat3
    t_camera_world: Vec3


def _term(coefficient: Scalar, value: Scalar) -> Scalar:
    """``coefficient * value``, dropped when the coefficient is a literal zero."""
    if isinstance(coefficient, float) and coefficient == 0.0:
        return 0.0
    return coefficient * value


def distort(params: CameraParameters, x: Scalar, y: Scalar) -> tuple[Scalar, Scalar]:
    """OpenCV's distortion of normalised image coordinates."""
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = params.distortion
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    numerator = 1.0 + _term(k1, r2) + _term(k2, r4) + _term(k3, r6)
    denominator = 1.0 + _term(k4, r2) + _term(k5, r4) + _term(k6, r6)
    radial = numerator / denominator
    xy = x * y
    xd = x * radial + _term(2.0 * p1, xy) + _term(p2, r2 + 2.0 * x * x) + _term(s1, r2) + _term(s2, r4)
    yd = y * radial + _term(p1, r2 + 2.0 * y * y) + _term(2.0 * p2, xy) + _term(s3, r2) + _term(s4, r4)
    return xd, yd


def project_point(ops: Ops, params: CameraParameters, point_world: Vec3) -> tuple[Scalar, Scalar, Scalar]:
    """Pixel coordinates ``(u, v)`` of a world point, and its depth in the camera frame.

    A point at depth <= :data:`MIN_DEPTH` is projected as if at that depth (finite values,
    finite derivatives); callers use the depth to mask it.
    """
    X, Y, Z = add(matvec(params.R_camera_world, point_world), params.t_camera_world)
    Z_safe = ops.where(Z > MIN_DEPTH, Z, MIN_DEPTH)
    xd, yd = distort(params, X / Z_safe, Y / Z_safe)
    return params.fx * xd + params.cx, params.fy * yd + params.cy, Z


def project_point_jacobian(ops: Ops, params: CameraParameters,
                           point_world: Vec3) -> tuple[Scalar, Scalar, Scalar, tuple[Vec3, Vec3]]:
    """:func:`project_point` and its derivative: rows ``d u / d point_world``, ``d v / d point_world``."""
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = params.distortion
    X, Y, Z = add(matvec(params.R_camera_world, point_world), params.t_camera_world)
    Z_safe = ops.where(Z > MIN_DEPTH, Z, MIN_DEPTH)
    inv_z = 1.0 / Z_safe
    x, y = X * inv_z, Y * inv_z
    r2 = x * x + y * y
    r4 = r2 * r2
    numerator = 1.0 + k1 * r2 + k2 * r4 + k3 * r4 * r2
    denominator = 1.0 + k4 * r2 + k5 * r4 + k6 * r4 * r2
    radial = numerator / denominator
    d_radial = ((k1 + 2.0 * k2 * r2 + 3.0 * k3 * r4) * denominator
                - numerator * (k4 + 2.0 * k5 * r2 + 3.0 * k6 * r4)) / (denominator * denominator)
    prism_x = s1 + 2.0 * s2 * r2
    prism_y = s3 + 2.0 * s4 * r2
    xd, yd = distort(params, x, y)
    dxd_dx = radial + 2.0 * x * x * d_radial + 2.0 * p1 * y + 6.0 * p2 * x + 2.0 * x * prism_x
    dxd_dy = 2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y + 2.0 * y * prism_x
    dyd_dx = 2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y + 2.0 * x * prism_y
    dyd_dy = radial + 2.0 * y * y * d_radial + 6.0 * p1 * y + 2.0 * p2 * x + 2.0 * y * prism_y
    # d(x, y)/d(X, Y, Z) = [[1/Z, 0, -x/Z], [0, 1/Z, -y/Z]]
    du_camera = (params.fx * dxd_dx * inv_z, params.fx * dxd_dy * inv_z,
                 -params.fx * (dxd_dx * x + dxd_dy * y) * inv_z)
    dv_camera = (params.fy * dyd_dx * inv_z, params.fy * dyd_dy * inv_z,
                 -params.fy * (dyd_dx * x + dyd_dy * y) * inv_z)
    # Chain through X_camera = R_camera_world X_world: row @ R.
    R = params.R_camera_world
    du = tuple(du_camera[0] * R[j][0] + du_camera[1] * R[j][1] + du_camera[2] * R[j][2] for j in range(3))
    dv = tuple(dv_camera[0] * R[j][0] + dv_camera[1] * R[j][1] + dv_camera[2] * R[j][2] for j in range(3))
    u = params.fx * xd + params.cx
    v = params.fy * yd + params.cy
    return u, v, Z, (du, dv)  # type: ignore[return-value]


def check_camera_matrix(K: object, name: str = "camera_matrix") -> np.ndarray:
    """Return a valid OpenCV camera matrix as (3, 3) floats, or raise ``ValueError``."""
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3):
        raise ValueError(f"{name}: expected a 3x3 camera matrix, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError(f"{name}: non-finite entries {K.tolist()}")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"{name}: focal lengths fx = {K[0, 0]}, fy = {K[1, 1]} must be positive")
    if abs(K[0, 1]) > 1e-9:
        raise ValueError(f"{name}: skew K[0,1] = {K[0, 1]} is not supported (OpenCV's calibration never estimates it)")
    if np.any(np.abs(K[[1, 2, 2], [0, 0, 1]]) > 1e-12) or abs(K[2, 2] - 1.0) > 1e-12:
        raise ValueError(f"{name}: expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    return K


def check_distortion(d: object, name: str = "distortion_coefficients") -> np.ndarray:
    """Return OpenCV distortion coefficients (4, 5, 8 or 12 of them, or none) as floats."""
    d = np.asarray(d if d is not None else [], dtype=float).ravel()
    if d.size == 14:
        raise ValueError(f"{name}: the 14-coefficient tilted-sensor model is not supported (use 4, 5, 8 or 12)")
    if d.size not in SUPPORTED_DISTORTION_LENGTHS:
        raise ValueError(f"{name}: expected 4, 5, 8 or 12 coefficients (OpenCV order "
                         f"{', '.join(DISTORTION_NAMES)}), got {d.size}")
    if not np.all(np.isfinite(d)):
        raise ValueError(f"{name}: non-finite coefficient in {d.tolist()}")
    return d


@dataclass(frozen=True, eq=False)
class Camera:
    """A calibrated camera: intrinsics, distortion, image size and (optionally) extrinsics."""

    camera_matrix: np.ndarray
    """(3, 3) ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``, pixels."""
    distortion: np.ndarray
    """OpenCV distortion coefficients, 0, 4, 5, 8 or 12 of them."""
    image_size: tuple[int, int] | None = None
    """(width, height) in pixels, when known."""
    T_camera_world: Transform | None = None
    """Extrinsics (world -> camera); None for an intrinsic-only calibration."""

    def __post_init__(self) -> None:
        K = check_camera_matrix(self.camera_matrix)
        K.setflags(write=False)
        d = check_distortion(self.distortion)
        d.setflags(write=False)
        object.__setattr__(self, "camera_matrix", K)
        object.__setattr__(self, "distortion", d)
        if self.image_size is not None:
            w, h = self.image_size
            if int(w) != w or int(h) != h or w <= 0 or h <= 0:
                raise ValueError(f"image_size must be two positive integers (width, height), got {self.image_size}")
            object.__setattr__(self, "image_size", (int(w), int(h)))
        if self.T_camera_world is not None and not isinstance(self.T_camera_world, Transform):
            raise ValueError("T_camera_world must be a graphpose Transform")

    @property
    def fx(self) -> float:
        return float(self.camera_matrix[0, 0])

    @property
    def fy(self) -> float:
        return float(self.camera_matrix[1, 1])

    @property
    def cx(self) -> float:
        return float(self.camera_matrix[0, 2])

    @property
    def cy(self) -> float:
        return float(self.camera_matrix[1, 2])

    def with_extrinsics(self, T_camera_world: Transform) -> Camera:
        return Camera(self.camera_matrix, self.distortion, self.image_size, T_camera_world)

    def require_extrinsics(self) -> Transform:
        """:attr:`T_camera_world`, for code that needs the extrinsics (a clear error if there are none)."""
        if self.T_camera_world is None:
            raise ValueError("this camera has no extrinsics (T_camera_world); calibrate them first "
                             "(graphpose calibrate points / aruco)")
        return self.T_camera_world

    def parameters(self) -> CameraParameters:
        """The camera as float scalars, for the shared formulas."""
        T = self.require_extrinsics()
        d = np.zeros(12)
        d[: self.distortion.size] = self.distortion
        return CameraParameters(self.fx, self.fy, self.cx, self.cy, tuple(float(c) for c in d),
                                columns_from_array(T.rotation), vec_from_array(T.translation))

    def project(self, points_world: object) -> tuple[np.ndarray, np.ndarray]:
        """Project world points (..., 3): pixels (..., 2) and a (...,) mask of points in front."""
        P = _points(points_world)
        u, v, z = project_point(NUMPY, self.parameters(), (P[..., 0], P[..., 1], P[..., 2]))
        return np.stack(np.broadcast_arrays(u, v), axis=-1), np.asarray(z > MIN_DEPTH)

    def project_with_jacobian(self, points_world: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels (..., 2), the in-front mask (...,) and ``d pixel / d point_world`` (..., 2, 3)."""
        P = _points(points_world)
        u, v, z, (du, dv) = project_point_jacobian(NUMPY, self.parameters(), (P[..., 0], P[..., 1], P[..., 2]))
        J = np.empty(P.shape[:-1] + (2, 3))
        for j in range(3):
            J[..., 0, j] = du[j]
            J[..., 1, j] = dv[j]
        return np.stack(np.broadcast_arrays(u, v), axis=-1), np.asarray(z > MIN_DEPTH), J


def _points(points: object) -> np.ndarray:
    P = np.asarray(points, dtype=float)
    if P.ndim == 0 or P.shape[-1] != 3:
        raise ValueError(f"expected points of shape (..., 3), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError("points to project contain non-finite coordinates")
    return P


def camera_pose_looking_at(position: Sequence[float], target: Sequence[float],
                           up: Sequence[float] = (0.0, 0.0, 1.0)) -> Transform:
    """``T_world_camera`` of a camera at ``position`` whose optical axis points at ``target``,
    image ``v`` axis (down) opposite to ``up`` (OpenCV: x right, y down, z forward)."""
    p, target_, up_ = (np.asarray(a, dtype=float) for a in (position, target, up))
    forward = target_ - p
    if np.linalg.norm(forward) < 1e-9:
        raise ValueError("camera position and target coincide")
    z = forward / np.linalg.norm(forward)
    x = np.cross(z, up_)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("the optical axis is parallel to 'up'; choose another up direction")
    x /= np.linalg.norm(x)
    return Transform(np.column_stack([x, np.cross(z, x), z]), p)


def corrected_extrinsics(T_camera_world, correction: np.ndarray) -> Transform:
    """``T_camera_world`` with a small correction ``[a, d]`` (6) applied on the camera's side: the
    rotation ``cayley(a / 2)`` and the translation ``d`` (the NLP estimates it, ``estimate_camera``)."""
    a, d = np.asarray(correction[:3], dtype=float), np.asarray(correction[3:], dtype=float)
    C = array_from_columns(cayley_rotation(tuple(0.5 * a)))
    return Transform(C @ T_camera_world.rotation, C @ T_camera_world.translation + d)

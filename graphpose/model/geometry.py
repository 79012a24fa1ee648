"""Rigid transforms, rotation checks and the SO(3) logarithm.

Naming: ``T_a_b`` maps coordinates in frame ``b`` to frame ``a`` (``x_a = R_a_b x_b + t_a_b``),
so ``T_a_c = T_a_b @ T_b_c``. Rotations are proper orthonormal 3x3 matrices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from graphpose.model.ops import NUMPY, Mat3, Ops, Vec3, cross, dot, mat3, scale

ROTATION_TOLERANCE = 1e-6
"""Largest accepted entry of ``|R^T R - I|`` and of ``|det R - 1|``."""


def check_rotation_matrix(R: object, name: str = "rotation",
                          tolerance: float = ROTATION_TOLERANCE) -> np.ndarray:
    """Return ``R`` as a float (3, 3) array, or raise ``ValueError`` saying what is wrong.

    Raises:
        ValueError: wrong shape, non-finite entries, not orthonormal, or a reflection.
    """
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"{name}: expected a rotation matrix of shape (3, 3), got shape {R.shape}")
    if not np.all(np.isfinite(R)):
        raise ValueError(f"{name}: rotation matrix has non-finite entries: {R.tolist()}")
    orthogonality = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if orthogonality > tolerance:
        raise ValueError(
            f"{name} is not a rotation matrix: max |R^T R - I| = {orthogonality:.3g} "
            f"(tolerance {tolerance:g})"
        )
    determinant = float(np.linalg.det(R))
    if abs(determinant - 1.0) > tolerance:
        raise ValueError(
            f"{name} is not a rotation matrix: determinant {determinant:.6g} "
            "(a reflection has -1)"
        )
    return R


def check_finite_vector(v: object, size: int, name: str) -> np.ndarray:
    """Return ``v`` as a float array of shape (size,), or raise ``ValueError``."""
    v = np.asarray(v, dtype=float)
    if v.shape != (size,):
        raise ValueError(f"{name}: expected shape ({size},), got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: non-finite value in {v.tolist()}")
    return v


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Transform:
    """A rigid transform ``T_a_b``: ``x_a = rotation @ x_b + translation`` (metres)."""

    rotation: np.ndarray
    """(3, 3) proper rotation matrix ``R_a_b``."""
    translation: np.ndarray
    """(3,) position of frame b's origin in frame a, metres."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "rotation", _frozen(check_rotation_matrix(self.rotation, "Transform.rotation")))
        object.__setattr__(self, "translation",
                           _frozen(check_finite_vector(self.translation, 3, "Transform.translation")))

    @classmethod
    def identity(cls) -> Transform:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_matrix(cls, T: object, name: str = "transform") -> Transform:
        """From a 4x4 homogeneous matrix whose last row is (0, 0, 0, 1)."""
        T = np.asarray(T, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f"{name}: expected a 4x4 homogeneous matrix, got shape {T.shape}")
        if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]):
            raise ValueError(f"{name}: last row must be (0, 0, 0, 1), got {T[3].tolist()}")
        return cls(check_rotation_matrix(T[:3, :3], f"{name} rotation"),
                   check_finite_vector(T[:3, 3], 3, f"{name} translation"))

    @classmethod
    def from_rvec_tvec(cls, rvec: npt.ArrayLike, tvec: npt.ArrayLike) -> Transform:
        """From OpenCV's rotation vector and translation (as returned by ``cv2.solvePnP``)."""
        return cls(rotation_from_rotvec(check_finite_vector(np.ravel(rvec), 3, "rvec")),
                   check_finite_vector(np.ravel(tvec), 3, "tvec"))

    @property
    def matrix(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.translation
        return T

    @property
    def rvec(self) -> np.ndarray:
        """Rotation vector (axis times angle, radians) of :attr:`rotation`."""
        return rotvec_from_rotation(self.rotation)

    def inverse(self) -> Transform:
        Rt = self.rotation.T
        return Transform(Rt, -Rt @ self.translation)

    def __matmul__(self, other: Transform) -> Transform:
        return Transform(self.rotation @ other.rotation,
                         self.rotation @ other.translation + self.translation)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map points of shape (..., 3) from frame b to frame a."""
        return np.asarray(points, dtype=float) @ self.rotation.T + self.translation

    def __repr__(self) -> str:
        return (f"Transform(rotation={self.rotation.tolist()}, "
                f"translation={self.translation.tolist()})")


def rotation_about(axis: str, angle: object) -> np.ndarray:
    """Elementary right-hand rotation about ``'x'``, ``'y'`` or ``'z'`` by ``angle`` radians,
    batched over the angle's shape: (...,) -> (..., 3, 3)."""
    if axis not in ("x", "y", "z"):
        raise ValueError(f"axis must be 'x', 'y' or 'z', got {axis!r}")
    angle = np.asarray(angle, dtype=float)
    i = "xyz".index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3))
    R[..., i, i] = 1.0
    R[..., j, j] = c
    R[..., k, k] = c
    R[..., j, k] = -s
    R[..., k, j] = s
    return R


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices of vectors of shape (..., 3), shape (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    S = np.zeros(v.shape + (3,))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def rotation_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula, batched over leading axes: (..., 3) -> (..., 3, 3)."""
    rotvec = np.asarray(rotvec, dtype=float)
    theta = np.linalg.norm(rotvec, axis=-1)[..., None, None]
    K = skew(rotvec)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def cayley_rotation(b: Vec3) -> Mat3:
    """The Cayley map of ``b`` (scalars of any namespace), as columns:
    ``R = I + 2 / (1 + |b|^2) ([b]x + [b]x^2)``, a rotation by ``2 atan|b|`` about ``b``.
    Rational, so its derivatives are exact everywhere (no special case at zero, unlike
    Rodrigues' formula): the parametrisation of small rotations that an optimiser estimates."""
    n = b[0] * b[0] + b[1] * b[1] + b[2] * b[2]
    s = 2.0 / (1.0 + n)
    S = ((0.0, b[2], -b[1]), (-b[2], 0.0, b[0]), (b[1], -b[0], 0.0))      # columns of [b]x
    return mat3(lambda i, j: (1.0 if i == j else 0.0) + s * (S[j][i] + b[i] * b[j] - (n if i == j else 0.0)))


def rotation_from_quaternion(quaternion: object, *, scalar_first: bool = True,
                             tolerance: float = 1e-3, name: str = "quaternion") -> np.ndarray:
    """Rotation matrices from quaternions of shape (..., 4).

    ``scalar_first`` selects (w, x, y, z) (default) or (x, y, z, w). The norm must be within
    ``tolerance`` of 1 (a recorder's rounding); the quaternion is then normalised.

    Raises:
        ValueError: wrong shape, non-finite entries, or a norm away from 1.
    """
    q = np.asarray(quaternion, dtype=float)
    if q.shape[-1:] != (4,):
        raise ValueError(f"{name}: expected shape (..., 4), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{name}: non-finite entries")
    norm = np.linalg.norm(q, axis=-1)
    bad = np.abs(norm - 1.0) > tolerance
    if np.any(bad):
        first = np.argwhere(np.atleast_1d(bad))[0]
        raise ValueError(f"{name}: not a unit quaternion at index {tuple(int(i) for i in first)}: "
                         f"norm {float(np.atleast_1d(norm)[tuple(first)]):.6g}")
    q = q / norm[..., None]
    w, x, y, z = (q[..., 0], q[..., 1], q[..., 2], q[..., 3]) if scalar_first else \
        (q[..., 3], q[..., 0], q[..., 1], q[..., 2])
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


# The SO(3) logarithm on scalar columns, for every namespace.

_SMALL = 1e-10
"""Below this sin^2(theta), the series of theta / sin(theta) is used (error < 1e-16)."""
_NEAR_PI_COS = -0.9
"""Below this cos(theta) (theta > 154 deg) the axis is read from the symmetric part."""


def so3_log(ops: Ops, R: Mat3) -> Vec3:
    """Rotation vector ``phi`` with ``Exp(phi) = R``, ``|phi|`` in [0, pi].

    Safe for automatic differentiation at the identity and correct up to a half turn (a
    rotation by pi gets magnitude pi, not the zero that ``vee(R - R^T)`` would give).
    """
    c0, c1, c2 = R
    # R[i, j] is column j, row i.
    s = ((c1[2] - c2[1]) * 0.5, (c2[0] - c0[2]) * 0.5, (c0[1] - c1[0]) * 0.5)  # sin(theta) * axis
    cos_theta = (c0[0] + c1[1] + c2[2] - 1.0) * 0.5
    s2 = dot(s, s)
    s2_safe = ops.where(s2 > _SMALL, s2, _SMALL)
    sin_theta = ops.sqrt(s2_safe)
    theta = ops.atan2(sin_theta, cos_theta)
    # theta / sin(theta) = asin(s)/s near the identity: 1 + s^2/6 + 3 s^4/40.
    factor = ops.where(s2 > _SMALL, theta / sin_theta, 1.0 + s2 / 6.0 + 0.075 * s2 * s2)
    regular = scale(factor, s)

    # Near a half turn: (R + R^T)/2 - cos(theta) I = (1 - cos(theta)) a a^T. Take its largest
    # column, normalise it and give it the sign of sin(theta) * a.
    d0, d1, d2 = c0[0] - cos_theta, c1[1] - cos_theta, c2[2] - cos_theta
    b0 = (d0, (c0[1] + c1[0]) * 0.5, (c0[2] + c2[0]) * 0.5)
    b1 = ((c0[1] + c1[0]) * 0.5, d1, (c1[2] + c2[1]) * 0.5)
    b2 = ((c0[2] + c2[0]) * 0.5, (c1[2] + c2[1]) * 0.5, d2)
    use0 = (d0 >= d1) * (d0 >= d2)
    use1 = (d1 > d0) * (d1 >= d2)
    col = tuple(ops.where(use0, b0[i], ops.where(use1, b1[i], b2[i])) for i in range(3))
    n2 = dot(col, col)
    n2_safe = ops.where(n2 > _SMALL, n2, _SMALL)
    sign = ops.where(dot(col, s) < 0.0, -1.0, 1.0)
    # Here theta needs the unclamped sin(theta) (the clamp above would cost 1e-5 rad near pi);
    # the 1e-300 floor only keeps sqrt's derivative finite at exactly a half turn.
    theta_pi = ops.atan2(ops.sqrt(ops.fmax(s2, 1e-300)), cos_theta)
    half_turn = scale(sign * theta_pi / ops.sqrt(n2_safe), col)

    near_pi = cos_theta < _NEAR_PI_COS
    return tuple(ops.where(near_pi, half_turn[i], regular[i]) for i in range(3))  # type: ignore[return-value]


def so3_right_jacobian_inverse(ops: Ops, phi: Vec3) -> Mat3:
    """``J_r^{-1}(phi) = I + [phi]/2 + beta [phi]^2`` as columns; ``Log(Exp(phi) Exp(d)) ~ phi +
    J_r^{-1}(phi) d`` for a small ``d``. ``beta = 1/theta^2 - cot(theta/2) / (2 theta)``."""
    t2 = dot(phi, phi)
    t2_safe = ops.where(t2 > 1e-8, t2, 1e-8)
    theta = ops.sqrt(t2_safe)
    half = 0.5 * theta
    beta = ops.where(t2 > 1e-8,
                     1.0 / t2_safe - ops.cos(half) / (ops.sin(half) * 2.0 * theta),
                     1.0 / 12.0 + t2 / 720.0)
    columns = []
    for e in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)):
        pe = cross(phi, e)            # [phi] e_j
        ppe = cross(phi, pe)          # [phi]^2 e_j
        columns.append(tuple(e[i] + 0.5 * pe[i] + beta * ppe[i] for i in range(3)))
    return tuple(columns)  # type: ignore[return-value]


def rotvec_from_rotation(R: np.ndarray) -> np.ndarray:
    """Batched numpy :func:`so3_log`: (..., 3, 3) -> (..., 3)."""
    R = np.asarray(R, dtype=float)
    return np.stack(np.broadcast_arrays(*so3_log(NUMPY, mat3(lambda i, j: R[..., i, j]))), axis=-1)


def columns_of(R: np.ndarray) -> Mat3:
    """Columns of batched numpy rotations (..., 3, 3) as scalar triples."""
    return tuple(tuple(R[..., i, j] for i in range(3)) for j in range(3))  # type: ignore[return-value]


def array_from_columns(R: Mat3) -> np.ndarray:
    """Inverse of :func:`columns_of`: scalar columns -> (..., 3, 3)."""
    rows = [[R[j][i] for j in range(3)] for i in range(3)]
    flat = np.broadcast_arrays(*[x for row in rows for x in row])
    out = np.stack(flat, axis=-1)
    return out.reshape(out.shape[:-1] + (3, 3))



def quaternion_from_rotation(R: np.ndarray, *, scalar_first: bool = True) -> np.ndarray:
    """Unit quaternions (..., 4) with a non-negative scalar part, from rotations (..., 3, 3)."""
    phi = rotvec_from_rotation(R)
    theta = np.linalg.norm(phi, axis=-1, keepdims=True)
    half = 0.5 * theta
    # sin(theta/2)/theta, with its limit 1/2 at theta = 0
    factor = np.where(theta > 1e-8, np.sin(half) / np.where(theta > 1e-8, theta, 1.0), 0.5 - theta**2 / 48.0)
    w, xyz = np.cos(half), phi * factor
    return np.concatenate([w, xyz] if scalar_first else [xyz, w], axis=-1)

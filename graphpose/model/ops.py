"""The arithmetic namespaces that the one model definition is evaluated in.

Every model function in graphpose (forward kinematics, projection, rotation error) is written
once, on *scalars*: ``+ - * /`` plus the few functions below. A scalar is a float, a numpy
array of any batch shape (particles x time steps, evaluated element-wise) or a CasADi
``SX``/``MX`` expression. Passing :data:`NUMPY` or :func:`casadi_ops` selects the evaluation;
the formulas never change.

Vectors are tuples of three scalars and rotation matrices tuples of three *columns*, so that
nothing here depends on how a backend lays out its arrays.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

Scalar = Any
"""A float, a numpy array (element-wise) or a CasADi symbolic scalar."""
Scalars = Sequence[Scalar] | np.ndarray
"""An indexable run of scalars: a tuple or list of them, or a numpy array (its leading axis)."""
Vec3 = tuple[Scalar, Scalar, Scalar]
Mat3 = tuple[Vec3, Vec3, Vec3]
"""A rotation matrix stored as its three columns."""


@dataclass(frozen=True)
class Ops:
    """The elementary functions of one evaluation backend."""

    name: str
    cos: Callable[[Scalar], Scalar]
    sin: Callable[[Scalar], Scalar]
    sqrt: Callable[[Scalar], Scalar]
    atan2: Callable[[Scalar, Scalar], Scalar]
    where: Callable[[Scalar, Scalar, Scalar], Scalar]
    """``where(condition, if_true, if_false)``; both branches are evaluated, so each must be
    finite (and have finite derivatives) wherever it is not selected."""
    fmax: Callable[[Scalar, Scalar], Scalar]
    log1p: Callable[[Scalar], Scalar]


NUMPY = Ops(
    name="numpy",
    cos=np.cos,
    sin=np.sin,
    sqrt=np.sqrt,
    atan2=np.arctan2,
    where=np.where,
    fmax=np.maximum,
    log1p=np.log1p,
)


def casadi_ops() -> Ops:
    """The CasADi namespace (CasADi is imported here, not when graphpose is imported)."""
    try:
        import casadi as ca
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            "the symbolic model needs CasADi: pip install 'graphpose[casadi]'"
        ) from exc
    return Ops(
        name="casadi",
        cos=ca.cos,
        sin=ca.sin,
        sqrt=ca.sqrt,
        atan2=ca.atan2,
        where=ca.if_else,
        fmax=ca.fmax,
        log1p=ca.log1p,
    )


# Vector algebra on scalar triples: the same code serves every namespace.


def add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(s: Scalar, a: Vec3) -> Vec3:
    return (s * a[0], s * a[1], s * a[2])


def dot(a: Vec3, b: Vec3) -> Scalar:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a: Vec3, b: Vec3) -> Vec3:
    return (
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    )


def matvec(R: Mat3, v: Vec3) -> Vec3:
    """``R @ v`` for R given by columns."""
    c0, c1, c2 = R
    return (
        c0[0] * v[0] + c1[0] * v[1] + c2[0] * v[2],
        c0[1] * v[0] + c1[1] * v[1] + c2[1] * v[2],
        c0[2] * v[0] + c1[2] * v[1] + c2[2] * v[2],
    )


def matTvec(R: Mat3, v: Vec3) -> Vec3:
    """``R.T @ v`` for R given by columns."""
    return (dot(R[0], v), dot(R[1], v), dot(R[2], v))


def matmul(A: Mat3, B: Mat3) -> Mat3:
    """``A @ B``; column j of the product is ``A @ B[:, j]``."""
    return (matvec(A, B[0]), matvec(A, B[1]), matvec(A, B[2]))


def matTmat(A: Mat3, B: Mat3) -> Mat3:
    """``A.T @ B``."""
    return (matTvec(A, B[0]), matTvec(A, B[1]), matTvec(A, B[2]))


def columns_from_array(R: np.ndarray) -> Mat3:
    """Columns of a constant (3, 3) matrix as plain floats."""
    R = np.asarray(R, dtype=float)
    return tuple(tuple(float(R[i, j]) for i in range(3)) for j in range(3))  # type: ignore[return-value]


def mat3(entry: Callable[[int, int], Scalar]) -> Mat3:
    """The matrix whose row ``i``, column ``j`` is ``entry(i, j)``, as its columns."""
    c0, c1, c2 = ((entry(0, j), entry(1, j), entry(2, j)) for j in range(3))
    return (c0, c1, c2)


def vec_from_array(v: np.ndarray) -> Vec3:
    v = np.asarray(v, dtype=float).reshape(3)
    return (float(v[0]), float(v[1]), float(v[2]))

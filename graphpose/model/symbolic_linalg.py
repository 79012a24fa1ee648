"""Small dense linear algebra on CasADi ``SX`` entries, written out so that the generated C is
straight-line code (a Cholesky factorisation and solve, a damped minimum-norm step), and
CasADi's common-subexpression elimination. CasADi is imported where it is used: it is optional
(without it the particle filter runs in numpy)."""

from __future__ import annotations

from typing import Any, cast


def cse(expressions: list) -> list:
    """``casadi.cse`` of the SX ``expressions`` (their common subexpressions shared); casadi's
    stubs type its result as a DM, it is the list of SX expressions."""
    import casadi as ca

    return cast(list, ca.cse(expressions))


def from_columns(columns):
    """An SX matrix from a list of columns (lists of SX entries or floats)."""
    import casadi as ca

    return ca.horzcat(*[ca.vertcat(*column) for column in columns])


def min_norm(J, r, damping: float):
    """``J^T (J J^T + damping I)^-1 r`` on SX, by Cholesky (the matrix is symmetric positive
    definite): the smallest damped step ``x`` with ``J x = r``."""
    import casadi as ca

    m = J.shape[0]
    rows = [J[i, :] for i in range(m)]
    A = [[None] * m for _ in range(m)]
    for i in range(m):
        for j in range(i + 1):
            A[i][j] = ca.dot(rows[i], rows[j]) + (damping if i == j else 0.0)
    return J.T @ cholesky_solve(A, r)


def solve_spd(A, b):
    """``A^-1 b`` on SX for a symmetric positive definite ``A`` (its lower triangle is read)."""
    m = A.shape[0]
    return cholesky_solve([[A[i, j] for j in range(i + 1)] for i in range(m)], b)


def cholesky_solve(A, r):
    """``A^-1 r`` by Cholesky; ``A`` given as its lower triangle (a list of rows of SX entries)."""
    import casadi as ca

    m = len(A)
    L: list[list[Any]] = [[None] * m for _ in range(m)]       # A = L L^T (SX entries)
    inv: list[Any] = [None] * m                         # 1 / L[j][j], as sqrt(1 / a): CasADi would turn
    for i in range(m):                       # x * (1 / d) back into a division, x * sqrt(1 / a) it keeps
        for j in range(i + 1):
            acc = A[i][j] - sum((L[i][k] * L[j][k] for k in range(j)), ca.SX(0))
            if i == j:
                inv[j] = ca.sqrt(1.0 / acc)
            else:
                L[i][j] = acc * inv[j]
    y: list[Any] = [None] * m
    for i in range(m):
        y[i] = (r[i] - sum((L[i][k] * y[k] for k in range(i)), ca.SX(0))) * inv[i]
    z: list[Any] = [None] * m
    for i in reversed(range(m)):
        z[i] = (y[i] - sum((L[k][i] * z[k] for k in range(i + 1, m)), ca.SX(0))) * inv[i]
    return ca.vertcat(*z)


__all__ = ["cholesky_solve", "cse", "from_columns", "min_norm", "solve_spd"]

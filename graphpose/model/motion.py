"""The constant-velocity motion model (the paper's Eq. 1), discretised exactly.

State ``x = [q, qdot]`` (20 numbers, joints in model order then their rates). Between two
instants ``dt`` apart, ``q' = q + dt qdot`` and ``qdot' = qdot`` plus the integral of white
acceleration noise of spectral density ``q_c`` (per joint, rad^2/s^3), whose covariance is,
per joint::

    Q(dt) = q_c [[dt^3/3, dt^2/2],
                 [dt^2/2, dt    ]]

The paper's Eq. 1 keeps only the velocity entry ``q_c dt`` (= its Sigma_v); the others are
O(dt^2) and O(dt^3) smaller and make Q invertible, so the same model serves the particle
filter (sampling) and the smoothers (whitened residuals), and estimates do not depend on the
step or knot rate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

from graphpose.model.joints import N_JOINTS
from graphpose.model.noise import paper_acceleration_psd
from graphpose.model.ops import Scalar, Scalars

STATE_SIZE = 2 * N_JOINTS


class NormalSource(Protocol):
    """What :meth:`MotionModel.sample` draws from: a numpy Generator, or a stand-in drawing the
    same way (the particle filter's :mod:`solvers.numerics.normals`)."""

    def standard_normal(self, size: tuple[int, ...]) -> np.ndarray: ...


def _positive_tuple(values: Sequence[float], size: int, name: str) -> tuple[float, ...]:
    values = tuple(float(v) for v in np.ravel(np.asarray(values, dtype=float)))
    if len(values) != size:
        raise ValueError(f"{name}: expected {size} values, got {len(values)}")
    if not all(np.isfinite(v) and v > 0 for v in values):
        raise ValueError(f"{name}: every value must be positive and finite, got {values}")
    return values


@dataclass(frozen=True)
class MotionModel:
    """Constant joint velocity driven by white acceleration noise."""

    acceleration_psd: tuple[float, ...] = paper_acceleration_psd()
    """Spectral density ``q_c`` per joint, rad^2/s^3 (default: the paper's Sigma_v)."""
    velocity_smoothness_std: tuple[float, ...] | None = None
    """Optional extra deviation on ``qdot_t - qdot_{t-1}`` (the paper's Sigma_4), rad/s."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "acceleration_psd",
                           _positive_tuple(self.acceleration_psd, N_JOINTS, "acceleration_psd"))
        if self.velocity_smoothness_std is not None:
            object.__setattr__(self, "velocity_smoothness_std",
                               _positive_tuple(self.velocity_smoothness_std, N_JOINTS, "velocity_smoothness_std"))

    def transition(self, dt: float) -> np.ndarray:
        """(20, 20) matrix F with ``x' = F x`` in the absence of noise."""
        _check_dt(dt)
        F = np.eye(STATE_SIZE)
        F[:N_JOINTS, N_JOINTS:] = dt * np.eye(N_JOINTS)
        return F

    def covariance(self, dt: float) -> np.ndarray:
        """(20, 20) process noise covariance ``Q(dt)``."""
        _check_dt(dt)
        qc = np.asarray(self.acceleration_psd)
        Q = np.zeros((STATE_SIZE, STATE_SIZE))
        i = np.arange(N_JOINTS)
        Q[i, i] = qc * dt**3 / 3.0
        Q[i, i + N_JOINTS] = Q[i + N_JOINTS, i] = qc * dt**2 / 2.0
        Q[i + N_JOINTS, i + N_JOINTS] = qc * dt
        return Q

    def sample(self, rng: NormalSource, x: np.ndarray, dt: float) -> np.ndarray:
        """Draw ``x'`` for every state in ``x`` (..., 20): the particle filter's prediction."""
        x = np.asarray(x, dtype=float)
        a, b, c = _cholesky_entries(np.asarray(self.acceleration_psd), dt)
        n1 = rng.standard_normal(x.shape[:-1] + (N_JOINTS,))
        n2 = rng.standard_normal(x.shape[:-1] + (N_JOINTS,))
        q, qdot = x[..., :N_JOINTS], x[..., N_JOINTS:]
        return np.concatenate([q + dt * qdot + a * n1, qdot + b * n1 + c * n2], axis=-1)

    def sample_factors(self, dt: float) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """What :meth:`sample` applies, for a compiled loop that applies the same: ``(dt, a, b,
        c)``, the transition's rate coupling (``F = [[I, dt I], [0, I]]``) and per joint the
        entries (10,) of the Cholesky factor ``[[a, 0], [b, c]]`` of ``Q(dt)``, so that ``q' = q
        + dt qdot + a n1`` and ``qdot' = qdot + b n1 + c n2`` for standard normals ``n1``, ``n2``
        (drawn in that order)."""
        _check_dt(dt)
        a, b, c = _cholesky_entries(np.asarray(self.acceleration_psd), dt)
        return float(dt), a, b, c


def _check_dt(dt: float) -> None:
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"time step must be positive and finite, got {dt!r} s")


def _cholesky_entries(qc, dt):
    """Per joint ``Q = L L^T`` with ``L = [[a, 0], [b, c]]``."""
    a = (qc * dt**3 / 3.0) ** 0.5
    b = (qc * dt**2 / 2.0) / a
    c = (qc * dt) ** 0.5 * 0.5  # sqrt(q_c dt - b^2) = sqrt(q_c dt / 4)
    return a, b, c


class MotionResidual(NamedTuple):
    value: np.ndarray
    """(..., 20) whitened ``L^{-1} (x1 - F x0)``; entries 0-9 position rows, 10-19 velocity rows."""
    d_x0: np.ndarray
    """(20, 20)."""
    d_x1: np.ndarray
    """(20, 20)."""


def motion_residual_values(x0: Scalars, x1: Scalars, dt: Scalar,
                           acceleration_psd: Sequence[float] | np.ndarray) -> list[Scalar]:
    """The whitened motion residual on scalars of any namespace (20 entries, position rows
    first): the one definition that every backend evaluates."""
    out_q, out_v = [], []
    for j in range(N_JOINTS):
        a, b, c = _cholesky_entries(acceleration_psd[j], dt)
        e_q = x1[j] - x0[j] - dt * x0[N_JOINTS + j]
        e_v = x1[N_JOINTS + j] - x0[N_JOINTS + j]
        w_q = e_q / a
        out_q.append(w_q)
        out_v.append((e_v - b * w_q) / c)
    return out_q + out_v


def motion_residual(model: MotionModel, x0: object, x1: object, dt: float) -> MotionResidual:
    """Whitened motion residual between consecutive states (..., 20) and its (constant) Jacobians."""
    _check_dt(dt)
    x0 = np.asarray(x0, dtype=float)
    x1 = np.asarray(x1, dtype=float)
    if x0.shape[-1:] != (STATE_SIZE,) or x1.shape[-1:] != (STATE_SIZE,):
        raise ValueError(f"states must have shape (..., {STATE_SIZE}), got {x0.shape} and {x1.shape}")
    qc = np.asarray(model.acceleration_psd)
    value = np.stack(np.broadcast_arrays(*motion_residual_values(
        np.moveaxis(x0, -1, 0), np.moveaxis(x1, -1, 0), dt, qc)), axis=-1)
    W = np.linalg.inv(np.linalg.cholesky(model.covariance(dt)))
    return MotionResidual(value, -W @ model.transition(dt), W)


def fitted_acceleration_psd(t: object, q: object, qdot: object | None = None) -> np.ndarray:
    """(10,) the spectral density ``q_c`` per joint that makes a reference trajectory most likely
    under this motion model (rad^2/s^3): e.g. of motion capture retargeted to the model, to
    compare a session's motion with the prior's (``MotionModel.acceleration_psd``).

    The whitened residual of :func:`motion_residual_values` scales as ``q_c^-1/2``, so the
    maximum-likelihood ``q_c`` of joint ``j`` is the mean over intervals of its two squared
    residuals at unit density, halved. ``qdot`` defaults to central differences of ``q``
    (``numpy.gradient``), which smooth the velocity and bias the fit low on coarse samples;
    give the true rates where they are known. ``t`` (T,) s, strictly increasing; ``q``, ``qdot`` (T, 10).
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    if t.ndim != 1 or len(t) < 2 or q.shape != (len(t), N_JOINTS):
        raise ValueError(f"expected t (T,) with T >= 2 and q (T, {N_JOINTS}), got {t.shape} and {q.shape}")
    dt = np.diff(t)
    if not np.all(np.isfinite(dt) & (dt > 0)):
        raise ValueError("times must be finite and strictly increasing")
    qdot = np.asarray(np.gradient(q, t, axis=0) if qdot is None else qdot, dtype=float)
    if qdot.shape != q.shape:
        raise ValueError(f"qdot must have the shape of q {q.shape}, got {qdot.shape}")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qdot))):
        raise ValueError("the trajectory contains non-finite values")
    x = np.concatenate([q, qdot], axis=1)
    w = np.stack(motion_residual_values(x[:-1].T, x[1:].T, dt, np.ones(N_JOINTS)), axis=-1)
    return 0.5 * np.mean(w[:, :N_JOINTS] ** 2 + w[:, N_JOINTS:] ** 2, axis=0)


def velocity_smoothness_values(x0: Scalars, x1: Scalars,
                               std: Sequence[float] | np.ndarray) -> list[Scalar]:
    """The paper's Sigma_4 term, whitened: ``(qdot_1 - qdot_0) / std`` (10 entries)."""
    return [(x1[N_JOINTS + j] - x0[N_JOINTS + j]) / std[j] for j in range(N_JOINTS)]


def expected_acceleration_psd(t: object, X: object, Sigma: object, C: object) -> np.ndarray:
    """(10,) the spectral density ``q_c`` per joint that maximises the expected log-likelihood of
    the motion prior under a Gaussian posterior of the knot states (the M-step of EM): knot
    states ``X`` (T, 20) at times ``t`` (T,), their marginal covariances ``Sigma`` (T, 20, 20)
    and lag-one covariances ``C[k] = Cov(x_k, x_{k+1})`` (T-1, 20, 20).

    Per joint and interval the motion residual ``r = [q' - q - dt qdot, qdot' - qdot]`` has
    covariance ``q_c Qbar(dt)``; ``q_c = sum_k tr(Qbar_k^-1 E[r_k r_k^T]) / (2 (T-1))`` with
    ``E[r r^T] = r r^T + Cov(r)`` (the residual at the mean plus what the posterior leaves
    uncertain). :func:`fitted_acceleration_psd` is the same with the covariances zero."""
    t = np.asarray(t, dtype=float)
    X = np.asarray(X, dtype=float)
    Sigma = np.asarray(Sigma, dtype=float)
    C = np.asarray(C, dtype=float)
    T = len(t)
    if T < 2 or X.shape != (T, STATE_SIZE) or Sigma.shape != (T, STATE_SIZE, STATE_SIZE) \
            or C.shape != (T - 1, STATE_SIZE, STATE_SIZE):
        raise ValueError(f"expected t (T,), X (T, {STATE_SIZE}), Sigma (T, {STATE_SIZE}, {STATE_SIZE}) and "
                         f"C (T-1, {STATE_SIZE}, {STATE_SIZE}) with T >= 2, got {t.shape}, {X.shape}, "
                         f"{Sigma.shape}, {C.shape}")
    dt = np.diff(t)
    if not np.all(np.isfinite(dt) & (dt > 0)):
        raise ValueError("knot times must be finite and strictly increasing")
    j = np.arange(N_JOINTS)
    q0, v0, q1, v1 = X[:-1, :N_JOINTS], X[:-1, N_JOINTS:], X[1:, :N_JOINTS], X[1:, N_JOINTS:]
    r1 = q1 - q0 - dt[:, None] * v0
    r2 = v1 - v0

    def cov(a, b, lag):
        """Cov(u_a, w_b) per interval and joint, u from knot k, w from knot k + lag."""
        if lag == 0:
            return Sigma[:-1, a, b]
        return C[:, a, b]

    def cov1(a, b):
        return Sigma[1:, a, b]

    iq, iv = j, j + N_JOINTS
    h = dt[:, None]
    # Var(r1), Var(r2), Cov(r1, r2) with r1 = q1 - q0 - h v0, r2 = v1 - v0
    var_r1 = (cov1(iq, iq) + cov(iq, iq, 0) + h**2 * cov(iv, iv, 0)
              - 2 * cov(iq, iq, 1) - 2 * h * cov(iv, iq, 1) + 2 * h * cov(iq, iv, 0))
    var_r2 = cov1(iv, iv) + cov(iv, iv, 0) - 2 * cov(iv, iv, 1)
    cov_r12 = (cov1(iq, iv) - cov(iv, iq, 1) - cov(iq, iv, 1) + cov(iq, iv, 0)
               - h * cov(iv, iv, 1) + h * cov(iv, iv, 0))
    e11, e22, e12 = r1**2 + var_r1, r2**2 + var_r2, r1 * r2 + cov_r12
    # Qbar^-1 = 12 / h^4 [[h, -h^2 / 2], [-h^2 / 2, h^3 / 3]]
    trace = 12.0 / h**4 * (h * e11 - h**2 * e12 + h**3 / 3.0 * e22)
    return 0.5 * np.mean(trace, axis=0)

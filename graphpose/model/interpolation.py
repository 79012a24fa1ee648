"""Gaussian-process interpolation of the white-noise-acceleration prior between two knots.

The state ``x = [q, qdot]`` (20) is estimated at knots; an observation between two knots is
attached to its interval through the exact interpolation of the prior (Barfoot, Tong & Sarkka
2014; Anderson et al. 2015)::

    x(tau) = Lambda(tau) x_k + Psi(tau) x_{k+1},
    Psi    = Q(tau) Phi(dt - tau)^T Q(dt)^-1,    Lambda = Phi(tau) - Psi Phi(dt),

the posterior mean of ``x(tau)`` given the two knots. With one white-acceleration density per
joint the 2x2 per-joint blocks do not depend on ``q_c``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from graphpose.model.joints import N_JOINTS
from graphpose.model.motion import STATE_SIZE


def interpolation_coefficient_values(tau, dt):
    """The per-joint 2x2 blocks ``Lambda(tau)``, ``Psi(tau)`` as nested ``((a, b), (c, d))`` of
    scalars of any namespace that multiplies and adds (floats, numpy arrays, CasADi symbols):
    the one definition of the interpolation coefficients.

    With one white-acceleration density per joint, ``Psi = Q(tau) Phi(dt - tau)^T Q(dt)^-1`` and
    ``Lambda = Phi(tau) - Psi Phi(dt)`` reduce (``q_c`` cancels) to the cubic Hermite basis in
    ``u = tau / dt``: ``q(tau)`` is the cubic matching both knots' angles and rates, ``qdot(tau)``
    its derivative. Written in that form it is better conditioned than the matrix products
    (tests/test_smoother.py checks it against motion.MotionModel's matrices). It is a polynomial
    in ``tau``: outside ``[0, dt]`` it extrapolates the cubic (the NLP's camera time offset uses
    it up to half an interval beyond, solvers.nlp.solver); :func:`interpolation_coefficients` checks
    the range."""
    u = tau / dt
    u2 = u * u
    u3 = u2 * u
    lam = ((1 - 3 * u2 + 2 * u3, dt * (u - 2 * u2 + u3)), (6 * (u2 - u) / dt, 1 - 4 * u + 3 * u2))
    psi = ((3 * u2 - 2 * u3, dt * (u3 - u2)), (6 * (u - u2) / dt, 3 * u2 - 2 * u))
    return lam, psi


def interpolation_coefficients(tau: object, dt: object) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint 2x2 blocks (..., 2, 2) of ``Lambda(tau)`` and ``Psi(tau)`` for ``0 <= tau <= dt``
    (:func:`interpolation_coefficient_values` on arrays).

    ``x(tau)`` of one joint, ``[q, qdot]``, is ``Lambda @ [q_k, qdot_k] + Psi @ [q_k1, qdot_k1]``.
    """
    tau = np.asarray(tau, dtype=float)
    dt = np.broadcast_to(np.asarray(dt, dtype=float), tau.shape)
    if np.any(~np.isfinite(dt)) or np.any(dt <= 0):
        raise ValueError("knot intervals must be positive and finite")
    if np.any(tau < -1e-9 * dt) or np.any(tau > dt * (1 + 1e-9)):
        raise ValueError("interpolation instants must lie inside their knot interval")
    tau = np.clip(tau, 0.0, dt)
    out = []
    for m in interpolation_coefficient_values(tau, dt):
        # assigned entry by entry: faster than stacking the broadcast entries, which matters for
        # the few robot samples the fixed-lag smoother attaches per camera frame
        block = np.empty(tau.shape + (2, 2))
        (block[..., 0, 0], block[..., 0, 1]), (block[..., 1, 0], block[..., 1, 1]) = m
        out.append(block)
    return tuple(out)


class Attachment(NamedTuple):
    """Where observations sit on the knot grid."""

    interval: np.ndarray
    """(n,) index k of the interval [t_k, t_{k+1}] (0 <= k <= T-2); 0 when there is one knot."""
    lam: np.ndarray
    """(n, 2, 2) per-joint block on x_k."""
    psi: np.ndarray
    """(n, 2, 2) per-joint block on x_{k+1}."""
    tau: np.ndarray | None = None
    """(n,) s, each instant's time from its interval's first knot, ``t - t_k`` (set by
    :func:`attach`; None in attachments assembled without it). The NLP's camera time offset
    re-attaches the frames from it."""


def attach(knots: np.ndarray, t: object) -> Attachment:
    """Attach observation times ``t`` to the knot grid (times must lie within the knots)."""
    knots = np.asarray(knots, dtype=float)
    t = np.asarray(t, dtype=float)
    if len(knots) < 2:
        raise ValueError("the smoothing problem needs at least two knots")
    span = knots[-1] - knots[0]
    if t.size and (t.min() < knots[0] - 1e-9 * span or t.max() > knots[-1] + 1e-9 * span):
        raise ValueError(f"observation times [{t.min():.4f}, {t.max():.4f}] s lie outside the knots "
                         f"[{knots[0]:.4f}, {knots[-1]:.4f}] s")
    k = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(knots) - 2)
    dt = knots[k + 1] - knots[k]
    tau = np.clip(t - knots[k], 0.0, dt)
    lam, psi = interpolation_coefficients(tau, dt)
    return Attachment(k, lam, psi, tau)


def interpolated_values(lam, psi, qa, va, qb, vb):
    """``(q(tau), qdot(tau))`` from the per-joint 2x2 blocks ``lam``, ``psi`` (nested
    ``((a, b), (c, d))``) and the two knots' angles and rates, in any namespace that multiplies
    and adds (numpy arrays, CasADi vectors): the one definition of applying the interpolation."""
    q = lam[0][0] * qa + lam[0][1] * va + psi[0][0] * qb + psi[0][1] * vb
    v = lam[1][0] * qa + lam[1][1] * va + psi[1][0] * qb + psi[1][1] * vb
    return q, v


def interpolate(X: np.ndarray, att: Attachment) -> np.ndarray:
    """States (n, 20) at the attached instants from the knot states ``X`` (T, 20)."""
    a, b = X[att.interval], X[att.interval + 1]
    blocks = [tuple(tuple(m[:, i, j, None] for j in range(2)) for i in range(2)) for m in (att.lam, att.psi)]
    q, v = interpolated_values(blocks[0], blocks[1], a[:, :N_JOINTS], a[:, N_JOINTS:], b[:, :N_JOINTS], b[:, N_JOINTS:])
    return np.concatenate([q, v], axis=1)


def chain_rule(J: np.ndarray, att: Attachment) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians (n, m, 20) with respect to ``x_k`` and ``x_{k+1}`` from one (n, m, 20) with
    respect to the interpolated state (views into one (n, m, 40) array ``[d_k | d_k1]``)."""
    out = stacked_chain_rule(J, att)
    return out[..., :STATE_SIZE], out[..., STATE_SIZE:]


def stacked_chain_rule(J: np.ndarray, att: Attachment) -> np.ndarray:
    """:func:`chain_rule` as one (n, m, 40) array ``[d_k | d_k1]``."""
    n, m = J.shape[:2]
    # The per-joint 2x2 blocks are the same for every joint: one (4, 2) map per observation
    # from d/d[q, qdot](tau) to d/d[q_k, qdot_k, q_k1, qdot_k1], applied joint by joint.
    M = np.swapaxes(np.concatenate([att.lam, att.psi], axis=2), 1, 2)[:, None]   # (n, 1, 4, 2)
    return np.matmul(M, J.reshape(n, m, 2, N_JOINTS)).reshape(n, m, 2 * STATE_SIZE)

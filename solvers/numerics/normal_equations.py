"""The Gauss-Newton normal equations of a smoothing problem, built in numpy.

Every residual touches at most two consecutive knots, so ``H`` is block tridiagonal with
20x20 blocks: :class:`NormalEquations` stacks the rows of every factor of an interval and
multiplies them in one batched product (the limit hinges and the prior on the diagonal);
:func:`solvers.numerics.block_tridiagonal.block_tridiagonal_solve` solves the damped system.
:func:`binary_rows` gives the same rows stacked per interval, for the callers that hand them to
GTSAM.
"""

from __future__ import annotations

import numpy as np

from graphpose.model.joints import N_JOINTS
from graphpose.model.motion import STATE_SIZE
from graphpose.model.smoothing import Evaluation, SmoothingProblem
from solvers.numerics.block_tridiagonal import block_tridiagonal_solve


def binary_rows(ev: Evaluation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every binary row of ``ev`` (A (N, 40), rhs (N,)) sorted by interval, and each interval's first row."""
    A = np.concatenate([b.jacobian().reshape(-1, 2 * STATE_SIZE) for b in ev.binary])
    rhs = np.concatenate([-b.value.reshape(-1) for b in ev.binary])
    rows = np.concatenate([np.repeat(b.interval, b.value.shape[1]) for b in ev.binary])
    order = np.argsort(rows, kind="stable")
    return A[order], rhs[order], np.searchsorted(rows[order], np.arange(len(ev.limit)))


class NormalEquations:
    """The Gauss-Newton normal equations ``H dx = -g`` of an :class:`Evaluation`, built in numpy.

    Every residual touches at most two consecutive knots, so ``H`` is block tridiagonal with
    20x20 blocks: per interval, the rows of every factor in it are stacked (zero-padded to the
    interval with the most) and multiplied in one batched product; :func:`block_tridiagonal_solve`
    solves the damped system. No per-factor Python object is built.
    """

    def __init__(self, sp: SmoothingProblem):
        self.sp, self.T = sp, sp.n_knots
        self._layouts: dict[int, tuple] = {}

    def _layout(self, interval: np.ndarray) -> tuple:
        """How a residual type's factors are stacked per interval: ``(order, dest, S, overflow)``.

        Factor ``order[i]`` goes to row block ``dest[i]`` of a (R, m, 40) array whose first
        ``(T-1) S`` blocks are the zero-padded (T-1, S, m, 40) stack of the intervals
        (``order`` None: factor k is interval k's only one). The few factors beyond ``S`` in
        an interval (e.g. robot samples in a camera gap) go to the blocks after it, in groups
        ``(blocks, intervals)`` with no interval repeated within a group."""
        hit = self._layouts.get(id(interval))
        if hit is not None and hit[0] is interval:
            return hit[1]
        T = self.T
        if len(interval) == T - 1 and np.array_equal(interval, np.arange(T - 1)):
            out = (None, None, 1, [])
        else:
            order = np.argsort(interval, kind="stable")
            iv = interval[order]
            counts = np.bincount(iv, minlength=T - 1)
            slot = np.arange(len(iv)) - (np.cumsum(counts) - counts)[iv]
            S = max(1, int(np.ceil(np.percentile(counts, 98))))
            dest = iv * S + slot
            over = np.flatnonzero(slot >= S)
            dest[over] = (T - 1) * S + np.arange(len(over))
            overflow = [(np.flatnonzero(slot[over] == s), iv[over][slot[over] == s])
                        for s in range(S, int(counts.max()))]
            if np.array_equal(order, np.arange(len(order))):
                order = slice(None)
            out = (order, dest, S, overflow)
        self._layouts[id(interval)] = (interval, out)
        return out

    def build(self, ev: Evaluation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Diagonal blocks ``D`` (T, 20, 20), upper blocks ``B`` (T-1, 20, 20) of ``H`` (undamped)
        and the gradient ``g`` (T, 20) at ``ev``."""
        n, T = STATE_SIZE, self.T
        Hi, gi = self.intervals(ev)
        D = np.zeros((T, n, n))
        D[:-1] += Hi[:, :n, :n]
        D[1:] += Hi[:, n:, n:]
        g = np.zeros((T, n))
        g[:-1] += gi[:, :n, 0]
        g[1:] += gi[:, n:, 0]
        j = np.arange(N_JOINTS)
        limit_d = ev.limit_jacobian()
        D[:, j, j] += limit_d**2
        g[:, :N_JOINTS] += limit_d * ev.limit
        if self.sp.prior_sqrt_information is not None:     # given with the prior mean
            L = self.sp.prior_sqrt_information
            D[0] += L.T @ L
            g[0] += L.T @ ev.prior
        return D, Hi[:, :n, n:].copy(), g

    def intervals(self, ev: Evaluation) -> tuple[np.ndarray, np.ndarray]:
        """Each interval's Gauss-Newton information (T-1, 40, 40) on ``[x_k, x_k+1]`` and
        gradient (T-1, 40, 1) from its binary rows (no limit hinge, no prior)."""
        n, T = STATE_SIZE, self.T
        Hi = np.zeros((T - 1, 2 * n, 2 * n))
        gi = np.zeros((T - 1, 2 * n, 1))
        for blk in ev.binary:
            m = blk.value.shape[1]
            if not len(blk.interval) or m == 0:
                continue
            d = blk.jacobian()
            order, dest, S, overflow = self._layout(blk.interval)
            if order is None:
                P, r = d, blk.value
            else:
                rows = (T - 1) * S
                Pall = np.zeros((rows + sum(len(g) for g, _ in overflow), m, 2 * n))
                rall = np.zeros((len(Pall), m))
                Pall[dest] = d[order]
                rall[dest] = blk.value[order]
                P, r = Pall[:rows].reshape(T - 1, S * m, 2 * n), rall[:rows].reshape(T - 1, S * m)
                for blocks, at in overflow:   # distinct intervals within a group: the fancy += is exact
                    Q = Pall[rows + blocks]
                    QT = np.swapaxes(Q, 1, 2)
                    Hi[at] += QT @ Q
                    gi[at] += QT @ rall[rows + blocks][..., None]
            PT = np.swapaxes(P, 1, 2)
            Hi += PT @ P
            gi += PT @ r[..., None]
        return Hi, gi

    @staticmethod
    def solve(D: np.ndarray, B: np.ndarray, g: np.ndarray, lam: float) -> np.ndarray | None:
        """The step ``-(H + lam I)^-1 g`` (T, 20); None when not positive definite."""
        try:
            return block_tridiagonal_solve(D, B, -g, shift=lam)
        except np.linalg.LinAlgError:
            return None

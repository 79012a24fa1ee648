"""A Gauss-Newton matrix that is block tridiagonal over the knots (20x20 blocks, each factor on
two consecutive knots) with an arrow of session-wide unknowns last: its upper triangle's
compressed-column layout, and the per-interval sums of the factors' ``J^T J`` in batched numpy."""

from __future__ import annotations

import numpy as np

from graphpose.model.motion import STATE_SIZE


def hessian_layout(T: int, n_lengths: int):
    """The upper triangle of the block-tridiagonal Gauss-Newton matrix, with the arrow of the
    ``n_lengths`` session-wide unknowns (lengths, camera, keypoint offsets, time offset) last, as compressed columns:
    ``(colind, row, source)`` with ``source`` indexing the concatenation
    ``[D (T, 20, 20), B (T-1, 20, 20), H_xL (T, 20, L), H_LL (L, L)]`` raveled."""
    n = STATE_SIZE
    k, r, c = np.meshgrid(np.arange(T), np.arange(n), np.arange(n), indexing="ij")
    upper = r <= c
    cols = [(n * k + c)[upper]]
    rows = [(n * k + r)[upper]]
    src = [(k * n * n + r * n + c)[upper]]
    offset = T * n * n
    if T > 1:                                           # B_k couples x_k (rows) and x_{k+1} (columns)
        cols.append((n * (k[:-1] + 1) + c[:-1]).ravel())
        rows.append((n * k[:-1] + r[:-1]).ravel())
        src.append((offset + k[:-1] * n * n + r[:-1] * n + c[:-1]).ravel())
    offset += (T - 1) * n * n
    if n_lengths:
        kk, rr, ll = np.meshgrid(np.arange(T), np.arange(n), np.arange(n_lengths), indexing="ij")
        cols.append((n * T + ll).ravel())
        rows.append((n * kk + rr).ravel())
        src.append((offset + kk * n * n_lengths + rr * n_lengths + ll).ravel())
        offset += T * n * n_lengths
        a, b = np.triu_indices(n_lengths)
        cols.append(n * T + b)
        rows.append(n * T + a)
        src.append(offset + a * n_lengths + b)
    cols, rows, src = (np.concatenate(x) for x in (cols, rows, src))
    order = np.lexsort((rows, cols))
    colind = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=n * T + n_lengths))])
    return colind, rows[order], src[order]


class Stacking:
    """How one residual type's per-factor Jacobians ``J^T`` (n, width, rows) become per-interval
    products ``sum J^T J``: the factors of an interval side by side in a zero-padded
    (T-1, width, S rows) stack, one batched product for all intervals; the few factors beyond
    ``S`` in an interval (robot samples in a camera gap) in extra rounds, one factor per
    interval per round, so that the fancy ``+=`` of the caller is exact."""

    def __init__(self, interval: np.ndarray, T: int):
        self.interval = interval
        counts = np.bincount(interval, minlength=T - 1)
        self.slot = np.arange(len(interval)) - (np.cumsum(counts) - counts)[interval]
        self.S = max(1, int(np.ceil(np.percentile(counts, 98))))
        self.stacked = np.flatnonzero(self.slot < self.S)
        self.rounds = [np.flatnonzero(self.slot == s) for s in range(self.S, int(counts.max(initial=0)))]
        self.T = T

    def products(self, Jt: np.ndarray):
        """``(intervals, sum_i J_i^T J_i)`` pairs with distinct intervals within each pair."""
        m, width, rows = Jt.shape
        P = np.zeros((self.T - 1, width, self.S, rows))
        i = self.stacked
        P[self.interval[i], :, self.slot[i], :] = Jt[i]
        P = P.reshape(self.T - 1, width, self.S * rows)
        yield np.arange(self.T - 1), P @ np.swapaxes(P, 1, 2)
        for i in self.rounds:
            yield self.interval[i], Jt[i] @ np.swapaxes(Jt[i], 1, 2)


__all__ = ["Stacking", "hessian_layout"]

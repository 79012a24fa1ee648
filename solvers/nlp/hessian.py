"""The NLP's Hessian: the Gauss-Newton matrix assembled from the per-factor Jacobians in numpy.

IPOPT's ``hess_lag`` is ``lam_f J^T W J``. Every factor touches two consecutive knots and,
possibly, the session-wide unknowns, so the matrix is block tridiagonal (20x20 blocks) with an
arrow of the unknowns last. :func:`gauss_newton_hessian` evaluates the mapped per-factor
Jacobians of :mod:`solvers.numerics.traced_factors` through CasADi buffers (no copies), multiplies them per
knot interval in batched numpy (:class:`Stacking`) and writes the upper triangle straight into
IPOPT's buffer (:func:`hessian_layout`), much faster than CasADi's own Jacobian of the whole mapped graph
and its sparse ``J^T J``.
"""

from __future__ import annotations

import numpy as np

from graphpose.model.motion import STATE_SIZE
from graphpose.model.smoothing import SmoothingProblem
from solvers.numerics.traced_factors import TracedFactors, load_casadi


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


def gauss_newton_hessian(sp: SmoothingProblem, types: TracedFactors, blocks: list, lengths: np.ndarray,
                         camera: np.ndarray, unknowns_information: np.ndarray, offset: float = 0.0):
    """IPOPT's ``hess_lag`` (a casadi Callback): ``lam_f J^T W J`` from the mapped per-factor
    Jacobians, the products batched in numpy and summed per knot interval (block tridiagonal),
    with the session-wide unknowns ``[lengths?, camera correction?, keypoint offsets?, time offset?]``
    as the arrow's last rows.

    ``blocks``: ``(factor type, interval (n,), data (d, n))`` per residual type; ``lengths``,
    ``camera`` and ``offset``: the values of the unknowns that are not estimated (the keypoint
    offsets, when not estimated, are zero);
    ``unknowns_information``: the information matrix of the unknowns' priors (n_unknowns square)."""
    ca = load_casadi()
    T, n = sp.n_knots, STATE_SIZE
    n_g = types.n_globals
    n_b = types.n_keypoint_offsets
    n_lengths = n_g - 6 * types.estimate_camera - n_b - types.estimate_time_offset
    camera_at = slice(n * T + n_lengths, n * T + n_lengths + 6 * types.estimate_camera)
    offsets_at = slice(camera_at.stop, camera_at.stop + n_b)
    n_w = n * T + n_g
    colind, row, source = hessian_layout(T, n_g)
    sparsity = ca.Sparsity(n_w, n_w, colind.tolist(), row.tolist())
    camera = np.asarray(camera, dtype=float)
    evaluations, keep_alive = [], []
    for name, interval, data in blocks:
        ft, m = types.types[name], len(interval)
        mapped = types.jacobian[name].map(m)
        buffer, run = mapped.buffer()
        arrays = [np.zeros((m, n)), np.zeros((m, n)), np.tile(np.asarray(lengths, dtype=float), (m, 1)),
                  np.tile(camera, (m, 1)), np.full((m, 1), float(offset)), np.ascontiguousarray(data.T),
                  np.tile(ft.values, (m, 1)), np.zeros((m, types.n_keypoint_inputs)),
                  np.zeros((m, 2 * n + len(ft.globals), ft.rows))]
        for i, a in enumerate(arrays[:8]):
            buffer.set_arg(i, memoryview(a))
        buffer.set_res(0, memoryview(arrays[8]))
        evaluations.append((run, arrays, Stacking(interval, T), ft.globals))
        keep_alive.append((mapped, buffer))   # the buffer points into them
    prior_block = None if sp.prior_sqrt_information is None else sp.prior_sqrt_information.T @ sp.prior_sqrt_information
    global_block = np.asarray(unknowns_information, dtype=float).reshape(n_g, n_g)
    rows_of_state = np.arange(n)[None, :, None]

    def knot_blocks(w: np.ndarray):
        """``(D, B, H_xU, H_UU)`` of ``J^T W J`` at ``w``: diagonal (T, 20, 20) and upper
        (T-1, 20, 20) knot blocks, the knots' coupling to the unknowns (T, 20, U) and theirs."""
        X = w[:n * T].reshape(T, n)
        D, B = np.zeros((T, n, n)), np.zeros((max(T - 1, 0), n, n))
        HxG, HGG = np.zeros((T, n, n_g)), global_block.copy()
        for run, arrays, stacking, columns in evaluations:
            arrays[0][...] = X[stacking.interval]
            arrays[1][...] = X[stacking.interval + 1]
            if n_lengths:
                arrays[2][...] = w[n * T:n * T + n_lengths]   # every factor's copy of the unknowns
            if types.estimate_camera:
                arrays[3][...] = w[camera_at]
            if types.estimate_time_offset:
                arrays[4][...] = w[-1]
            if n_b:
                arrays[7][...] = w[offsets_at]
            run()
            for at, G in stacking.products(arrays[8]):
                D[at] += G[:, :n, :n]
                D[at + 1] += G[:, n:2 * n, n:2 * n]
                B[at] += G[:, :n, n:2 * n]
                if len(columns):                              # distinct knots and columns: exact
                    HxG[at[:, None, None], rows_of_state, columns] += G[:, :n, 2 * n:]
                    HxG[at[:, None, None] + 1, rows_of_state, columns] += G[:, n:2 * n, 2 * n:]
                    HGG[np.ix_(columns, columns)] += G[:, 2 * n:, 2 * n:].sum(axis=0)
        if prior_block is not None:
            D[0] += prior_block
        return D, B, HxG, HGG

    class GaussNewtonHessian(ca.Callback):
        def __init__(self):
            ca.Callback.__init__(self)
            self.construct("gauss_newton_hessian", {})
            self.keep_alive = keep_alive
            self.blocks = knot_blocks

        def get_n_in(self):
            return 4

        def get_n_out(self):
            return 1

        def get_name_in(self, i):
            return ("x", "p", "lam_f", "lam_g")[i]

        def get_name_out(self, i):
            return "triu_hess_gamma_x_x"

        def get_sparsity_in(self, i):
            return (ca.Sparsity.dense(n_w, 1), ca.Sparsity(0, 1), ca.Sparsity.dense(1, 1), ca.Sparsity(0, 1))[i]

        def get_sparsity_out(self, i):
            return sparsity

        def has_eval_buffer(self):
            return True

        def eval_buffer(self, arg, res):
            D, B, HxG, HGG = knot_blocks(np.frombuffer(arg[0], dtype=np.float64))
            out = np.frombuffer(res[0], dtype=np.float64)
            np.take(np.concatenate([D.ravel(), B.ravel(), HxG.ravel(), HGG.ravel()]), source, out=out)
            out *= np.frombuffer(arg[2], dtype=np.float64)[0]
            return 0

    return GaussNewtonHessian()

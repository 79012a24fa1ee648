"""The NLP's Hessian: the Gauss-Newton matrix assembled from the per-factor Jacobians in numpy.

IPOPT's ``hess_lag`` is ``lam_f J^T W J``, block tridiagonal with an arrow of the session-wide
unknowns last (:mod:`solvers.numerics.block_arrow`). :func:`gauss_newton_hessian` evaluates the
mapped per-factor Jacobians of :mod:`solvers.numerics.traced_factors` through CasADi buffers (no
copies), sums their products per knot interval in batched numpy and writes the upper triangle
straight into IPOPT's buffer: much faster than CasADi's own Jacobian of the whole mapped graph
and its sparse ``J^T J``.
"""

from __future__ import annotations

import numpy as np

from graphpose.model.motion import STATE_SIZE
from graphpose.model.smoothing import SmoothingProblem
from solvers.numerics.block_arrow import Stacking, hessian_layout
from solvers.numerics.traced_factors import TracedFactors, load_casadi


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

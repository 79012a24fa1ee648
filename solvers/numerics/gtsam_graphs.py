"""The smoothers' Gauss-Newton systems as GTSAM Gaussian factor graphs: the reference linear
solver and the knots' marginal covariances.

GTSAM is an optional dependency, imported when first used (:func:`load_gtsam`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from graphpose.model.joints import N_JOINTS
from graphpose.model.motion import STATE_SIZE
from graphpose.model.smoothing import Evaluation, SmoothingProblem
from solvers.numerics.block_tridiagonal import selected_inverse_or_shifted
from solvers.numerics.normal_equations import NormalEquations, binary_rows


def load_gtsam():
    """The ``gtsam`` module; ImportError with the install hint when it is missing."""
    try:
        import gtsam  # optional and heavy: imported by the factor-graph backends only
    except ImportError as error:  # pragma: no cover - gtsam is a declared dependency
        raise ImportError("the factor-graph backends need GTSAM: pip install gtsam") from error
    return gtsam


class GtsamAssembler:
    """Turns an :class:`Evaluation` into GTSAM factors (one per interval, one per knot): the
    batch smoother's reference linear solver and the marginals from the stacked rows."""

    def __init__(self, sp: SmoothingProblem):
        self.gtsam = load_gtsam()
        self.sp = sp
        self.T = sp.n_knots
        self._models: dict[int, Any] = {}     # gtsam noise models

    def _unit(self, m: int):
        model = self._models.get(m)
        if model is None:
            model = self._models[m] = self.gtsam.noiseModel.Unit.Create(m)
        return model

    def binary(self, ev: Evaluation) -> list:
        """One JacobianFactor per knot interval stacking every row on (x_k, x_{k+1})."""
        A, rhs, bounds = binary_rows(ev)
        JF, factors = self.gtsam.JacobianFactor, []
        for k in range(self.T - 1):
            s, e = bounds[k], bounds[k + 1]
            factors.append(JF(k, A[s:e, :STATE_SIZE], k + 1, A[s:e, STATE_SIZE:], rhs[s:e], self._unit(e - s)))
        return factors

    def unary(self, ev: Evaluation, lam: float) -> list:
        """Per knot: the limit hinge rows and the damping rows; the prior on knot 0."""
        T, n = self.T, N_JOINTS
        m = n + (STATE_SIZE if lam > 0 else 0)
        U = np.zeros((T, m, STATE_SIZE))
        b = np.zeros((T, m))
        idx = np.arange(n)
        U[:, idx, idx] = ev.limit_jacobian()
        b[:, :n] = -ev.limit
        if lam > 0:
            j = np.arange(STATE_SIZE)
            U[:, n + j, j] = np.sqrt(lam)
        JF, model = self.gtsam.JacobianFactor, self._unit(m)
        factors = [JF(k, U[k], b[k], model) for k in range(T)]
        if self.sp.prior_sqrt_information is not None:     # given with the prior mean
            factors.append(JF(0, self.sp.prior_sqrt_information, -ev.prior, self._unit(STATE_SIZE)))
        return factors

    def graph(self, factors: list):
        g = self.gtsam.GaussianFactorGraph()
        for f in factors:
            g.push_back(f)
        return g


UNOBSERVED_REGULARISATION = 1e-2
"""Hessian damping (whitened units: a prior of 10 rad and 10 rad/s on every knot) used for the
marginals only when the Gauss-Newton system is singular even to the block-tridiagonal inverse
(:func:`marginals_or_regularised`). Such directions then report tens of degrees (the weak priors
of all knots add up along the motion model): read them as unknown; diagnostics say when this was
needed."""


def information_graph(sp: SmoothingProblem, ev: Evaluation, regularisation: float):
    """The Gauss-Newton information at ``ev`` as one ``gtsam.HessianFactor`` per interval (its
    rows' ``J^T J`` from :class:`NormalEquations` in numpy, the knots' limit hinges, the prior
    and the regularisation folded into the diagonal blocks): 40x40 per interval instead of the
    stacked rows, and no Python work per row."""
    gtsam = load_gtsam()
    n, T = STATE_SIZE, sp.n_knots
    Hi, _ = NormalEquations(sp).intervals(ev)
    U = np.zeros((T, n, n))
    j = np.arange(N_JOINTS)
    U[:, j, j] = ev.limit_jacobian()**2
    U[:, np.arange(n), np.arange(n)] += regularisation
    if sp.prior_sqrt_information is not None:     # given with the prior mean
        L = sp.prior_sqrt_information
        U[0] += L.T @ L
    Hi[:, :n, :n] += U[:-1]
    Hi[-1, n:, n:] += U[-1]
    zero = np.zeros(n)
    graph = gtsam.GaussianFactorGraph()
    for k in range(T - 1):
        H = Hi[k]
        graph.push_back(gtsam.HessianFactor(k, k + 1, H[:n, :n], H[:n, n:], zero, H[n:, n:], zero, 0.0))
    return graph


def blocks_graph(D: np.ndarray, B: np.ndarray, regularisation: float):
    """The block-tridiagonal information ``H`` (diagonal blocks ``D``, upper blocks ``B``, plus
    ``regularisation * I`` on the diagonal) as one ``gtsam.HessianFactor`` per interval: the
    interval's upper block and its first knot's diagonal block (the last interval both knots'),
    so that the factors add up to ``H`` exactly (the parts need not be positive definite on
    their own; every pivot of the elimination is a Schur complement of ``H``)."""
    gtsam = load_gtsam()
    n, T = STATE_SIZE, len(D)
    U = D.copy()
    U[:, np.arange(n), np.arange(n)] += regularisation
    zero, Z = np.zeros(n), np.zeros((n, n))
    graph = gtsam.GaussianFactorGraph()
    for k in range(T - 1):
        graph.push_back(gtsam.HessianFactor(k, k + 1, U[k], B[k], zero, U[k + 1] if k == T - 2 else Z, zero, 0.0))
    return graph


def knot_marginals(graph, T: int) -> np.ndarray:
    """(T, 20, 20) the marginal covariance of each of the ``T`` knots of a Gaussian factor graph."""
    gtsam = load_gtsam()
    zero = gtsam.VectorValues()
    for k in range(T):
        zero.insert(k, np.zeros(STATE_SIZE))
    marginals = gtsam.Marginals(graph, zero)
    return np.stack([marginals.marginalCovariance(k) for k in range(T)])


def marginal_covariances(sp: SmoothingProblem, ev: Evaluation, regularisation: float = 0.0,
                         hessian: bool = True) -> np.ndarray:
    """(T, 20, 20) marginal covariance of every knot from the Gauss-Newton graph at ``ev``
    (plus ``regularisation * I`` on every knot's information, when asked): by default from its
    information per interval (:func:`information_graph`); ``hessian=False``: from the stacked
    rows, one ``JacobianFactor`` per interval (the first implementation)."""
    if hessian:
        g = information_graph(sp, ev, regularisation)
    else:
        asm = GtsamAssembler(sp)
        g = asm.graph(asm.binary(ev) + asm.unary(ev, regularisation))
    return knot_marginals(g, sp.n_knots)


def marginals_or_regularised(marginals, diagnostics: dict, blocks=None) -> tuple[np.ndarray, float]:
    """``marginals(0.0)`` (a callable of the regularisation) and the regularisation used.

    GTSAM refuses a definite system whose dense Cholesky it judges nearly indeterminate
    (IndeterminateSystemException): camera alone, forearm pronation and the wrist move no
    landmark and only the first knot's prior and the motion prior hold them, so their
    information is orders of magnitude below the observed joints' and falls further with the
    knot rate. Then, given ``blocks`` (a callable returning the same information as the
    diagonal and upper blocks ``D``, ``B``), the marginals are the diagonal blocks of its
    block-tridiagonal inverse
    (:func:`solvers.numerics.block_tridiagonal.selected_inverse_or_shifted`, the smallest shift
    that makes it definite), ``diagnostics["marginals_from"] = "block-tridiagonal"``; when that
    too fails, or without ``blocks``, ``marginals`` with :data:`UNOBSERVED_REGULARISATION`. A
    regularisation used is noted in ``diagnostics["marginals_regularised"]``."""
    try:
        return marginals(0.0), 0.0
    except RuntimeError as exc:
        if "Indeterminate" not in str(exc):
            raise
    if blocks is not None:
        try:
            Sigma, _, shift = selected_inverse_or_shifted(*blocks())
        except np.linalg.LinAlgError:
            pass
        else:
            diagnostics["marginals_from"] = "block-tridiagonal"
            if shift:
                diagnostics["marginals_regularised"] = shift
            return Sigma, shift
    diagnostics["marginals_regularised"] = UNOBSERVED_REGULARISATION
    return marginals(UNOBSERVED_REGULARISATION), UNOBSERVED_REGULARISATION

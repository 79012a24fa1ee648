"""The NLP backend's Gauss-Newton Hessian (solvers/nlp): the ``hess_lag`` callback equals
``J^T W J`` built independently from the shared numpy model (graphpose.model.smoothing's knot
Jacobians, central differences for the lengths, the robust loss's positive semi-definite
curvature per keypoint), with and without estimated lengths, for every robust loss; the
objective and its gradient are the shared model's; the CasADi robust losses are
graphpose.model.smoothing's.

The NLP's optimum, windows, lengths and command are in test_nlp.py.
"""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.kinematics import SEGMENTS, SegmentLengths
from graphpose.model.motion import STATE_SIZE
from graphpose.model.robust import RobustLoss
from graphpose.model.smoothing import (
    ROBUST_LOSSES,
    SmoothingConfig,
    SmoothingProblem,
    attach,
    initial_trajectory,
    robust_loss,
)
from solvers.nlp.solver import LengthPrior, SessionNlp
from solvers.numerics.traced_factors import TracedFactors, robust_terms

# The Gauss-Newton Hessian, the objective and the robust losses.


def _tiny(fused, robust: RobustLoss) -> SmoothingProblem:
    """About 10 knots of the fused session, one interval three frames wide (so that one interval
    holds more robot samples than the stacking's usual width), with a prior on the first knot."""
    sim, problem, _, X0 = fused
    session = sim.session
    knots = np.delete(session.keypoints.t[:12], [4, 5])
    r = np.flatnonzero(session.robot.t <= knots[-1])
    c = np.flatnonzero(session.keypoints.t <= knots[-1])
    sp = SmoothingProblem(problem, knots, session.robot.measurement(r), attach(knots, session.robot.t[r]),
                          np.asarray(session.keypoints.pixels, dtype=float)[c],
                          np.asarray(session.keypoints.confidence, dtype=float)[c],
                          attach(knots, session.keypoints.t[c]), SmoothingConfig(robust=robust))
    return sp.with_prior(X0[0] + 0.01)


def _perturbed(rng, sp: SmoothingProblem, truth) -> np.ndarray:
    """Knot states off the truth enough that many keypoints lie beyond the robust loss's scale."""
    X = initial_trajectory(sp.knots, truth.t, truth.q) + np.r_[np.full(N_JOINTS, 0.04), np.full(N_JOINTS, 0.2)] \
        * rng.standard_normal((sp.n_knots, STATE_SIZE))
    X[:, :N_JOINTS] = np.clip(X[:, :N_JOINTS], LOWER + 0.01, UPPER - 0.01)
    return X


def _hessian(nlp: SessionNlp, w: np.ndarray, lam_f: float = 1.0) -> np.ndarray:
    """The callback's output (upper triangle, compressed column) as a dense matrix."""
    out = nlp.hess_lag(ca.DM(w), ca.DM.zeros(0, 1), lam_f, ca.DM.zeros(0, 1))
    return np.asarray(ca.DM(out).full())


def _weight_and_slope(kind: RobustLoss, s2: np.ndarray, c: float) -> tuple[np.ndarray, np.ndarray]:
    """The IRLS weight ``w(s^2)`` (graphpose.model.smoothing.robust_loss) and its derivative ``dw/ds^2``."""
    _, w = robust_loss(kind, s2, c)
    if kind == "none":
        return w, np.zeros_like(s2)
    if kind == "huber":
        return w, np.where(np.sqrt(s2) <= c, 0.0, -0.5 * c / np.maximum(s2, 1e-12) ** 1.5)
    if kind == "cauchy":
        return w, -1.0 / (c * c) / (1.0 + s2 / (c * c)) ** 2
    return w, -2.0 * c**4 / (c * c + s2) ** 3                                    # geman-mcclure


def _keypoint_curvature(kind: RobustLoss, r: np.ndarray, c: float) -> np.ndarray:
    """(K, 2, 2) Gauss-Newton curvature of ``rho(|r|^2)`` in each keypoint's 2-vector ``r`` (K, 2):
    the robust loss's own Hessian ``w I + 2 w' r r^T`` made positive semi-definite, i.e. ``w``
    across ``r`` and ``max(w + 2 w' s^2, 0)`` along it (Triggs et al. 2000, Ceres's correction;
    solvers/nlp.py's ``_robust_row_weights``)."""
    s2 = np.sum(r**2, axis=-1)
    w, slope = _weight_and_slope(kind, s2, c)
    u = r / np.sqrt(np.maximum(s2, 1e-300))[:, None]
    P = u[:, :, None] * u[:, None, :]
    along = np.maximum(w + 2 * slope * s2, 0.0)
    M = w[:, None, None] * (np.eye(2) - P) + along[:, None, None] * P
    return np.where((s2 > 1e-24)[:, None, None], M, w[:, None, None] * np.eye(2))


def _stacked(sp: SmoothingProblem, X: np.ndarray, jacobians: bool = True):
    """Every residual row of ``sp`` (robust loss off) at ``X`` from graphpose.model.smoothing's numpy
    model, its Jacobian on the knots (dense) and which rows are keypoints."""
    plain = replace(sp, config=replace(sp.config, robust="none"))
    ev = plain.evaluate(X, jacobians)
    assert ev.parts["limits"] == 0.0
    T, n = sp.n_knots, STATE_SIZE
    values, rows, keypoint = [], [], []
    camera = len(ev.binary) - 1           # motion [, smoothness], robot, camera
    for number, block in enumerate(ev.binary):
        values.append(block.value.ravel())
        keypoint.append(np.full(block.value.size, number == camera))
        if jacobians:
            m = block.value.shape[1]
            J = np.zeros((len(block.interval), m, T * n))
            d = block.jacobian()
            for i, k in enumerate(block.interval):
                J[i, :, k * n:(k + 2) * n] = d[i]
            rows.append(J.reshape(-1, T * n))
    return np.concatenate(values), (np.concatenate(rows) if jacobians else None), np.concatenate(keypoint)


def _with_lengths(sp: SmoothingProblem, lengths: np.ndarray) -> SmoothingProblem:
    body = sp.problem.body
    return replace(sp, problem=replace(sp.problem, body=replace(body, lengths=SegmentLengths(*map(float, lengths)))))


def _reference(sp: SmoothingProblem, X: np.ndarray, lengths: np.ndarray, prior: LengthPrior | None):
    """Cost, gradient and Gauss-Newton matrix of the NLP at ``[X, lengths]`` built from the numpy
    model alone: knot Jacobians analytic (graphpose.model.smoothing), length Jacobians by central
    differences, the robust loss's curvature per keypoint (:func:`_keypoint_curvature`)."""
    at = _with_lengths(sp, lengths)
    r, J, keypoint = _stacked(at, X)
    assert J is not None
    if prior is not None:
        h = 1e-6
        columns = []
        for j in range(len(SEGMENTS)):
            step = h * np.eye(len(SEGMENTS))[j]
            up, down = (_stacked(_with_lengths(sp, lengths + s), X, jacobians=False)[0] for s in (step, -step))
            columns.append((up - down) / (2 * h))
        J = np.concatenate([J, np.stack(columns, axis=1)], axis=1)
    kind, c = sp.config.robust, sp.config.robust_scale
    pairs = r[keypoint].reshape(-1, 2)
    rho, w = robust_loss(kind, np.sum(pairs**2, axis=1), c)
    M = np.eye(len(r))
    rows = np.flatnonzero(keypoint).reshape(-1, 2)
    blocks = _keypoint_curvature(kind, pairs, c)
    for (a, b), block in zip(rows, blocks):
        M[np.ix_([a, b], [a, b])] = block
    W = np.ones_like(r)
    W[keypoint] = np.repeat(w, 2)
    H, g = J.T @ M @ J, J.T @ (W * r)
    cost = 0.5 * np.sum(r[~keypoint] ** 2) + np.sum(rho)
    n = STATE_SIZE
    S = sp.prior_sqrt_information
    assert S is not None and sp.prior_mean is not None
    e = S @ (X[0] - sp.prior_mean)
    H[:n, :n] += S.T @ S
    g[:n] += S.T @ e
    cost += 0.5 * e @ e
    if prior is not None:
        z = (lengths - prior.mean) / prior.std
        H[-len(SEGMENTS):, -len(SEGMENTS):] += np.diag(1.0 / prior.std**2)
        g[-len(SEGMENTS):] += z / prior.std
        cost += 0.5 * z @ z
    return cost, g, H, np.sum(pairs**2, axis=1)


@pytest.mark.parametrize("robust", ROBUST_LOSSES)
@pytest.mark.parametrize("estimate_lengths", [False, True])
def test_gauss_newton_hessian_objective_and_gradient_equal_an_independent_reference(fused, rng, robust,
                                                                                 estimate_lengths):
    sim, problem, _, _ = fused
    sp = _tiny(fused, robust)
    assert 8 <= sp.n_knots <= 12
    lengths = problem.body.lengths.as_array()
    prior = LengthPrior.around(problem.body.lengths, 0.05) if estimate_lengths else None
    nlp = SessionNlp(sp, lengths, prior, TracedFactors.of(problem, sp.config, estimate_lengths, "none"))
    X = _perturbed(rng, sp, sim.truth)
    at = lengths * np.array([1.04, 0.97, 1.02, 1.05, 0.96]) if estimate_lengths else lengths  # off the prior's mean
    w = np.r_[X.ravel(), at] if estimate_lengths else X.ravel()
    cost, g, H, s2 = _reference(sp, X, at, prior)
    beyond = np.mean(s2 > sp.config.robust_scale**2)
    assert 0.1 < beyond < 0.9, "the test point must put keypoints on both sides of the robust loss's scale"

    x = nlp.nlp["x"]
    f, gradient = (np.asarray(v.full()).ravel() for v in
                   ca.Function("fg", [x], [nlp.nlp["f"], ca.gradient(nlp.nlp["f"], x)])(w))
    assert f[0] == pytest.approx(cost, rel=1e-10)
    assert np.allclose(gradient, g, rtol=1e-6, atol=1e-7 * np.abs(g).max())

    got = _hessian(nlp, w)
    assert got.shape == H.shape == (len(w), len(w))
    assert np.all(np.tril(got, -1) == 0), "hess_lag is the upper triangle"
    m = STATE_SIZE * sp.n_knots
    scale = np.abs(H).max()
    assert np.max(np.abs(got[:m, :m] - np.triu(H[:m, :m]))) < 1e-9 * scale
    if estimate_lengths:            # the lengths' arrow (central differences: 1e-6)
        arrow = np.abs(H[:, m:]).max()
        assert np.abs(got[:m, m:]).max() > 1e-3 * arrow
        assert np.max(np.abs(got[:, m:] - np.triu(H)[:, m:])) < 1e-6 * arrow
    assert np.allclose(_hessian(nlp, w, 2.5), 2.5 * got, rtol=1e-12, atol=0)   # times IPOPT's lam_f


@pytest.mark.parametrize("kind", ROBUST_LOSSES)
def test_casadi_robust_terms_equal_the_numpy_losses(kind):
    c = 2.0
    s2 = np.r_[0.0, 1e-10, 0.5, c * c * (1 - 1e-6), c * c, c * c * (1 + 1e-6), 5.0, 30.0, 1e3, 1e6]
    rho, weight = robust_terms(ca, kind, ca.DM(s2), c)
    expected_rho, expected_weight = robust_loss(kind, s2, c)
    assert np.allclose(np.asarray(ca.DM(rho).full()).ravel(), expected_rho, rtol=1e-12, atol=1e-15)
    weight = np.ones_like(s2) if weight is None else np.asarray(ca.DM(weight).full()).ravel()
    assert np.allclose(weight, expected_weight, rtol=1e-12, atol=1e-15)
    if kind == "huber":     # both sides of the threshold are exercised
        assert weight[3] == 1.0 and weight[5] < 1.0
    with pytest.raises(ValueError, match="robust loss"):
        robust_terms(ca, "tukey", ca.DM(s2), c)  # pyright: ignore[reportArgumentType]  (deliberately invalid)

"""The batch factor-graph smoother (solvers/factor_graph.py) and its problem (graphpose/smoothing.py).

- the GP interpolation equals the motion model's own formula, and knots are reproduced;
- the stacked GTSAM factors carry the exact Jacobians (against GTSAM's numerical derivatives);
- on a linear-Gaussian problem the smoother equals the Rauch-Tung-Striebel smoother (means
  and covariances) and does not depend on the knot rate;
- Monte-Carlo consistency: on data drawn from the model itself (noise levels that match the
  data), the normalised estimation error squared lies within its chi-square bounds;
- a simulated session end to end: the same optimum from the truth and from an 8 deg offset.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from conftest import linear_case, model_session, rts
from graphpose.model.joints import N_JOINTS
from graphpose.model.motion import STATE_SIZE, MotionModel
from graphpose.model.smoothing import (
    SmoothingConfig,
    SmoothingProblem,
    attach,
    interpolate,
    interpolation_coefficients,
    robust_loss,
)
from graphpose.sim.simulate import SimulationSettings
from solvers.factor_graph.config import SmootherConfig
from solvers.factor_graph.smoother import smooth
from solvers.numerics.gtsam_graphs import GtsamAssembler

# The interpolation.


def test_interpolation_matches_the_motion_model_and_the_knots(rng):
    motion = MotionModel()
    dt, tau = 0.04, rng.uniform(0, 0.04, 5)
    lam, psi = interpolation_coefficients(tau, dt)
    for i, s in enumerate(tau):
        Q, F = motion.covariance, motion.transition
        Psi = Q(s) @ F(dt - s).T @ np.linalg.inv(Q(dt))
        Lam = F(s) - Psi @ F(dt)
        blocks = lambda M: M[np.ix_([3, 13], [3, 13])]  # noqa: E731  (one joint's 2x2 block)
        assert np.allclose(blocks(Psi), psi[i], atol=1e-9)
        assert np.allclose(blocks(Lam), lam[i], atol=1e-9)
    knots = np.array([0.0, 0.03, 0.07])
    X = rng.normal(size=(3, STATE_SIZE))
    assert np.allclose(interpolate(X, attach(knots, knots)), X, atol=1e-12)
    with pytest.raises(ValueError, match="outside the knots"):
        attach(knots, [0.08])


def test_robust_losses_are_quadratic_near_zero_and_bounded_weights():
    s2 = np.array([1e-8, 1.0, 100.0])
    for kind in ("huber", "cauchy", "geman-mcclure"):
        rho, w = robust_loss(kind, s2, 2.0)
        assert rho[0] == pytest.approx(0.5e-8, rel=1e-6) and w[0] == pytest.approx(1.0, rel=1e-6)
        assert w[2] < 0.5 and rho[2] < 50.0
    with pytest.raises(ValueError, match="robust loss"):
        robust_loss("tukey", s2, 1.0)   # pyright: ignore[reportArgumentType]  (deliberately invalid)
    with pytest.raises(ValueError, match="robust"):
        SmoothingConfig(robust="l1")   # pyright: ignore[reportArgumentType]  (deliberately invalid)


# A small problem drawn from the shared model itself.


def test_stacked_factors_carry_the_exact_jacobians(rng):
    from gtsam.utils.numerical_derivative import numericalDerivative11

    from solvers.numerics.normal_equations import binary_rows

    sp, X_true = model_session(rng, duration=0.2)
    sp = sp.with_prior(X_true[0])
    X = X_true + rng.normal(0, 0.02, X_true.shape)
    asm = GtsamAssembler(sp)
    ev = sp.evaluate(X)
    factors = asm.binary(ev)
    _, _, bounds = binary_rows(ev)
    for k in (0, len(factors) - 1):
        A_gtsam, b_gtsam = factors[k].jacobian()

        def rows(pair, k=k):
            Y = X.copy()
            Y[k], Y[k + 1] = pair[:STATE_SIZE], pair[STATE_SIZE:]
            return -binary_rows(sp.evaluate(Y))[1][bounds[k]:bounds[k + 1]]

        numeric = numericalDerivative11(rows, np.r_[X[k], X[k + 1]], 1e-6)
        assert np.allclose(b_gtsam, -rows(np.r_[X[k], X[k + 1]]), atol=1e-9)
        scale = np.maximum(1.0, np.abs(numeric).max(axis=1, keepdims=True))
        assert np.max(np.abs(A_gtsam - numeric) / scale) < 1e-5


# Linear-Gaussian: the Rauch-Tung-Striebel answer.


def test_linear_gaussian_smoother_equals_rts(rng):
    knots, motion, obs, m0, P0 = linear_case(rng)
    sp = SmoothingProblem.linear_problem(knots, motion, obs, m0, P0)
    # The damped first steps stop short of the exact optimum by the relative tolerance: tighten it.
    X, P, diagnostics = smooth(sp, np.zeros((len(knots), STATE_SIZE)), SmootherConfig(relative_tolerance=1e-12))
    ms, Ps, _, _ = rts(knots, motion, obs, m0, P0)
    assert diagnostics["converged"]
    assert np.max(np.abs(X - ms)) < 1e-7 * max(1.0, np.abs(ms).max())
    assert np.max(np.abs(P - Ps)) < 1e-8 * max(1.0, np.abs(Ps).max())


def test_result_does_not_depend_on_the_knot_rate(rng):
    """Observations off the knot grid enter through the GP interpolation: halving the knots
    (every other observation now between two knots) keeps the smoothed states at the kept knots."""
    knots, motion, obs, m0, P0 = linear_case(rng, T=41, irregular=False)
    fine = SmoothingProblem.linear_problem(knots, motion, obs, m0, P0)
    coarse = SmoothingProblem.linear_problem(knots[::2], motion, obs, m0, P0)
    X_fine, _, _ = smooth(fine, np.zeros((41, STATE_SIZE)), SmootherConfig(marginals=False))
    X_coarse, _, _ = smooth(coarse, np.zeros((21, STATE_SIZE)), SmootherConfig(marginals=False))
    err = np.abs(X_fine[::2] - X_coarse)[:, :N_JOINTS]
    spread = np.abs(X_fine[:, :N_JOINTS]).max()
    assert np.max(err) < 0.02 * spread


def test_configuration_errors():
    with pytest.raises(ValueError, match="knot_rate"):
        SmoothingConfig(knot_rate=0.0)
    with pytest.raises(ValueError, match="max_iterations"):
        SmootherConfig(max_iterations=0)
    with pytest.raises(ValueError, match="at least two knots"):
        attach(np.array([0.0]), [0.0])


# Monte-Carlo consistency on the nonlinear fused problem.


def test_nees_within_chi_square_bounds(rng):
    """Data drawn from the model's own assumptions (motion from the white-noise-acceleration
    prior, robot samples and keypoints with white Gaussian noise at the sensors' deviations, the
    first knot's prior): the joint angles' NEES per knot, summed over the Monte-Carlo runs, is
    chi-square with 10 M degrees of freedom."""
    runs, eps = 12, []
    prior_std = np.repeat(SmoothingConfig().prior_std, N_JOINTS)
    for _ in range(runs):
        sp, X_true = model_session(rng, duration=1.5)
        sp = sp.with_prior(X_true[0] + rng.normal(0, prior_std))
        X, P, diagnostics = smooth(sp, X_true.copy(), SmootherConfig())
        assert diagnostics["converged"] and P is not None
        e = (X - X_true)[:, :N_JOINTS]
        eps.append(np.einsum("ti,tij,tj->t", e, np.linalg.inv(P[:, :N_JOINTS, :N_JOINTS]), e))
    eps = np.array(eps)                                                     # (runs, knots)
    dof = N_JOINTS * runs
    # Per knot: inside the two-sided 99 % region of chi2(10 M) / M for most knots. The knots of
    # one run are correlated and one poor run lifts them all, so the fraction scatters far more
    # than a binomial's: 0.67-1.0 over seeds 0-5 (bench/nees_smoother.py prints it).
    lo99, hi99 = stats.chi2.ppf([0.005, 0.995], dof) / runs
    per_knot = eps.mean(axis=0)
    inside = np.mean((per_knot > lo99) & (per_knot < hi99))
    assert inside >= 0.6, (inside, per_knot.min(), per_knot.max())
    # Over all knots and runs: each run's knot-averaged NEES varies less than one chi2(10)
    # draw, so the chi2(10 M) bounds of its mean are conservative. (Its value, 10.3-12.0 over
    # seeds 0-5, is a little above 10: the Gauss-Newton covariance at the optimum is mildly
    # overconfident on the nonlinear problem.)
    lo, hi = stats.chi2.ppf([0.005, 0.995], dof) / runs
    assert lo < eps.mean() < hi, (eps.mean(), lo, hi)
    # The test has power: a covariance 2x too small (overconfident) or too large fails it.
    assert not lo < 2 * eps.mean() < hi and not lo < 0.5 * eps.mean() < hi


# A simulated session, end to end.


def test_smoother_on_a_simulated_session_reaches_the_same_optimum_from_a_poor_start():
    from graphpose.model.estimate import Estimate
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import simulate_session
    from solvers.registry import run_smoother

    sim = simulate_session(2, "b", 4, SimulationSettings(duration=3.0))
    truth = sim.truth
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    runs = [run_smoother(sim.session, problem, SmootherConfig(),
                         initial=Estimate(truth.t, q, np.zeros_like(q), backend="start"))
            for q in (truth.q, truth.q + np.deg2rad(8.0))]
    for est in runs:
        d = est.diagnostics
        assert d["converged"] and d["final_cost"] < 1e-3 * d["initial_cost"] + 1e3
        assert est.q_std is not None and np.all(est.q_std > 0) and est.backend == "smoother"
    assert runs[1].diagnostics["final_cost"] == pytest.approx(runs[0].diagnostics["final_cost"], rel=1e-3)
    assert np.max(np.abs(runs[1].q - runs[0].q)) < np.deg2rad(0.5)


def test_a_start_that_leaves_lm_far_from_fitting_its_data_is_retried_from_the_warm_start_filter():
    from graphpose.model.estimate import Estimate
    from graphpose.model.joints import LOWER, UPPER
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import simulate_session
    from solvers.registry import run_smoother

    sim = simulate_session(2, "b", 4, SimulationSettings(duration=1.5))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    config = SmootherConfig(max_iterations=3, marginals=False)
    sp = SmoothingProblem.from_session(sim.session, problem)
    assert sp.pixels is not None and sp.confidence is not None
    weights = problem.require_keypoints().weights(sp.pixels, sp.confidence)
    assert sp.data_rows() == ((sp.n_knots - 1) * STATE_SIZE + 12 * len(sim.session.robot.t)
                              + 2 * int(np.count_nonzero(weights)))
    rng = np.random.default_rng(0)
    t = sim.truth.t
    jumping = rng.uniform(LOWER, UPPER, size=(len(t), N_JOINTS))      # a posture drawn anew every frame
    retried = run_smoother(sim.session, problem, config, initial=Estimate(t, jumping, np.zeros_like(jumping),
                                                                          backend="jumps"))
    assert retried.diagnostics["poor_fit_start"] == "jumps"
    assert retried.diagnostics["poor_fit_cost"] > retried.diagnostics["data_rows"] > retried.diagnostics["final_cost"]
    assert retried.diagnostics["initialiser"] != "jumps"
    good = run_smoother(sim.session, problem, config, initial=Estimate(t, sim.truth.q, np.zeros_like(sim.truth.q)))
    assert "poor_fit_start" not in good.diagnostics


# The numpy normal equations and the faster LM against the first implementation.


def test_block_tridiagonal_solve_matches_a_dense_solve(rng):
    from solvers.numerics.block_tridiagonal import block_tridiagonal_solve

    n = 4
    for T in (1, 2, 3, 4, 7, 8, 13):
        A = rng.normal(size=(max(T - 1, 0), 9, 2 * n))
        H = np.zeros((T * n, T * n))
        for k in range(T - 1):
            H[k * n:(k + 2) * n, k * n:(k + 2) * n] += A[k].T @ A[k]
        H += 0.1 * np.eye(T * n)
        D = np.stack([H[k * n:(k + 1) * n, k * n:(k + 1) * n] for k in range(T)])
        B = np.stack([H[k * n:(k + 1) * n, (k + 1) * n:(k + 2) * n] for k in range(T - 1)]) if T > 1 \
            else np.zeros((0, n, n))
        b = rng.normal(size=(T, n))
        x = block_tridiagonal_solve(D, B, b)
        assert np.allclose(x.ravel(), np.linalg.solve(H, b.ravel()), atol=1e-10)
        for chunk in (1, 2, 3):   # the odd blocks eliminated a few at a time: the same answer
            assert np.allclose(block_tridiagonal_solve(D, B, b, chunk), x, rtol=0, atol=1e-12)
        # several right-hand sides at once (the offsets' columns): each column as solved alone
        many = rng.normal(size=(T, n, 3))
        X = block_tridiagonal_solve(D, B, many, 2)
        assert X.shape == (T, n, 3)
        for j in range(3):
            assert np.allclose(X[..., j], block_tridiagonal_solve(D, B, many[..., j], 2), rtol=0, atol=1e-12)
        # The shift (LM's damping) applied as the blocks are read: the same bits as a shifted
        # copy of D, and the inputs left as they were.
        shifted = D.copy()
        shifted[:, np.arange(n), np.arange(n)] += 0.7
        kept = D.copy(), B.copy(), b.copy()
        for chunk in (1, 2, None):
            assert np.array_equal(block_tridiagonal_solve(D, B, b, chunk, shift=0.7),
                                  block_tridiagonal_solve(shifted, B, b, chunk))
        assert all(np.array_equal(u, v) for u, v in zip((D, B, b), kept))
    with pytest.raises(np.linalg.LinAlgError):
        block_tridiagonal_solve(-D, -B, b)
    with pytest.raises(np.linalg.LinAlgError):
        block_tridiagonal_solve(D, B, b, shift=-10.0 * np.abs(D).max())


def test_numpy_normal_equations_equal_the_gtsam_graph(rng):
    from solvers.numerics.normal_equations import NormalEquations

    sp, X_true = model_session(rng, duration=0.5)
    # Drop two knots: one interval then holds 3 camera frames and ~20 robot samples (the
    # stacking's overflow path).
    t_cam, keep = sp.knots, np.r_[0:4, 6:len(sp.knots)]
    t_rob = np.arange(0.0, t_cam[-1] + 1e-9, 1 / 200)
    knots = t_cam[keep]
    sp = SmoothingProblem(sp.problem, knots, sp.robot, attach(knots, t_rob), sp.pixels, sp.confidence,
                          attach(knots, t_cam), sp.config).with_prior(X_true[0])
    X = X_true[keep] + rng.normal(0, 0.02, (len(keep), STATE_SIZE))
    ev = sp.evaluate(X)
    asm = GtsamAssembler(sp)
    H_gtsam, eta = asm.graph(asm.binary(ev) + asm.unary(ev, 0.0)).hessian()
    D, B, g = NormalEquations(sp).build(ev)
    n, T = STATE_SIZE, sp.n_knots
    H = np.zeros((T * n, T * n))
    for k in range(T):
        H[k * n:(k + 1) * n, k * n:(k + 1) * n] = D[k]
    for k in range(T - 1):
        H[k * n:(k + 1) * n, (k + 1) * n:(k + 2) * n] = B[k]
        H[(k + 1) * n:(k + 2) * n, k * n:(k + 1) * n] = B[k].T
    scale = np.abs(H_gtsam).max()
    assert np.max(np.abs(H - H_gtsam)) < 1e-10 * scale
    assert np.allclose(-g.ravel(), eta, rtol=1e-9, atol=1e-9 * np.abs(eta).max())


def test_fast_lm_reaches_the_optimum_of_the_first_implementation():
    """Nielsen damping + numpy normal equations against the first cut (tenfold damping from
    1e-4, GTSAM elimination, relative tolerance 1e-7): same cost and posture, no more steps
    (within one: the count moves by one with the platform's floating point, 7 against the first
    implementation's 6 on an AVX2 machine)."""
    from graphpose.model.estimate import Estimate
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import simulate_session
    from solvers.registry import run_smoother

    sim = simulate_session(3, "c", 7, SimulationSettings(duration=4.0))
    truth = sim.truth
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    start = Estimate(truth.t, truth.q + np.deg2rad(8.0), np.zeros_like(truth.q), backend="start")
    # The same start for both (no knot-by-knot refinement): this compares the two LMs.
    reference = SmootherConfig(linear_solver="gtsam", damping="tenfold", initial_lambda=1e-4, relative_tolerance=1e-7,
                               refine_start=None)
    old, new = (run_smoother(sim.session, problem, c, initial=start)
                for c in (reference, SmootherConfig(refine_start=None)))
    assert old.diagnostics["converged"] and new.diagnostics["converged"]
    assert old.q_std is not None and new.q_std is not None
    assert new.diagnostics["final_cost"] == pytest.approx(old.diagnostics["final_cost"], rel=1e-6)
    # Both stop within their tolerances of the optimum: well inside its deviations (0.006 here).
    assert np.max(np.abs(new.q - old.q) / old.q_std) < 0.02
    assert np.max(np.abs(new.q_std - old.q_std) / old.q_std) < 1e-3
    assert new.diagnostics["iterations"] <= old.diagnostics["iterations"] + 1


def test_robot_samples_evaluated_in_chunks_give_the_same_residuals(rng, monkeypatch):
    import graphpose.model.smoothing as smoothing

    sp, X_true = model_session(rng, duration=0.3)
    X = X_true + rng.normal(0, 0.02, X_true.shape)
    whole = sp.evaluate(X)
    monkeypatch.setattr(smoothing, "ROBOT_CHUNK", 7)
    chunked = sp.evaluate(X)
    assert chunked.cost == pytest.approx(whole.cost, rel=1e-12)
    for a, b in zip(whole.binary, chunked.binary):
        assert np.allclose(a.value, b.value, atol=1e-12) and np.allclose(a.jacobian(), b.jacobian(), atol=1e-12)
        assert np.array_equal(a.interval, b.interval)


def test_camera_only_marginals_survive_the_unobserved_wrist():
    """Regression (full simulated study): camera-only smoothing raised gtsam's
    IndeterminateSystemException in the marginals, since no factor observes the wrist there; the
    marginals are then the block-tridiagonal inverse's, unregularised."""
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import SimulationSettings, simulate_session
    from solvers.registry import run_smoother

    session = simulate_session(1, "a", 2026, SimulationSettings(duration=6.0)).session   # singular at 6 s
    estimate = run_smoother(session, problem_for_session(session, "camera", keypoint_std_px=(10.0,) * 5),
                            SmootherConfig(), seed=0)
    assert estimate.q_std is not None and np.all(np.isfinite(estimate.q_std))
    wrist = [7, 8, 9]   # forearm pronation, wrist flexion and deviation: no keypoint sees them
    observed = [0, 3, 4, 6]
    assert np.median(estimate.q_std[:, wrist]) > 10 * np.median(estimate.q_std[:, observed])
    assert estimate.diagnostics["marginals_from"] == "block-tridiagonal"
    assert "marginals_regularised" not in estimate.diagnostics


def test_a_segment_holds_its_intervals_observations(rng):
    sp, X_true = model_session(rng, duration=0.5)
    sp = sp.with_prior(X_true[0])
    X = X_true + rng.normal(0, 0.02, X_true.shape)
    whole = sp.evaluate(X)
    a, b = 4, 11
    for first, stop in ((0, a + 1), (a, b), (b - 1, sp.n_knots)):
        part = sp.segment(first, stop).evaluate(X[first:stop])
        assert (part.prior @ part.prior > 0) == (first == 0)
        for w, p in zip(whole.binary, part.binary):
            mine = (w.interval >= first) & (w.interval < stop - 1)
            assert np.array_equal(w.interval[mine] - first, p.interval)
            assert np.allclose(w.value[mine], p.value, atol=1e-12)
            assert np.allclose(w.jacobian()[mine], p.jacobian(), atol=1e-12)
        assert np.allclose(part.limit, whole.limit[first:stop])
    with pytest.raises(ValueError, match="segment"):
        sp.segment(3, 4)


def test_a_segment_of_observations_out_of_time_order_holds_the_same_ones(rng):
    """segment() bisects time-ordered attachments; observations in any other order take the
    general path and give the same segment, their in-interval times (tau) carried along."""
    from dataclasses import replace

    sp, X_true = model_session(rng, duration=0.5)
    att, robot = sp.robot_attachment, sp.robot
    assert att is not None and robot is not None and sp.camera_attachment is not None
    order = rng.permutation(len(att.interval))
    shuffled = replace(sp, robot=type(robot)(*(f[order] for f in robot)),
                       robot_attachment=att._replace(tau=None if att.tau is None else att.tau[order],
                                                     **{k: getattr(att, k)[order] for k in ("interval", "lam", "psi")}))
    for first, stop in ((0, 5), (4, 11), (10, sp.n_knots)):
        a, b = sp.segment(first, stop), shuffled.segment(first, stop)
        assert a.robot_attachment is not None and b.robot_attachment is not None and a.robot is not None
        assert b.robot is not None and a.camera_attachment is not None
        assert a.robot_attachment.tau is not None and b.robot_attachment.tau is not None
        assert sp.camera_attachment.tau is not None and a.camera_attachment.tau is not None
        back = np.lexsort((b.robot_attachment.tau, b.robot_attachment.interval))   # time order
        assert np.array_equal(a.robot_attachment.interval, b.robot_attachment.interval[back])
        assert np.array_equal(a.robot_attachment.tau, b.robot_attachment.tau[back])
        assert np.array_equal(a.robot.position, b.robot.position[back])
        assert np.array_equal(a.camera_attachment.tau, sp.camera_attachment.tau[
            (sp.camera_attachment.interval >= first) & (sp.camera_attachment.interval < stop - 1)])
        assert np.isclose(a.evaluate(X_true[first:stop], jacobians=False).cost,
                          b.evaluate(X_true[first:stop], jacobians=False).cost, rtol=1e-12)


def test_segment_by_segment_evaluation_and_assembly_equal_the_whole(rng):
    from solvers.factor_graph.segments import Segments
    from solvers.numerics.normal_equations import NormalEquations

    sp, X_true = model_session(rng, duration=0.6)
    sp = sp.with_prior(X_true[0])
    X = X_true + rng.normal(0, 0.02, X_true.shape)
    X[:, 6] += 3.0   # elbow flexion beyond its range: the limit hinges are active
    whole = sp.evaluate(X)
    D, B, g = NormalEquations(sp).build(whole)
    for size in (2, 5, 7):
        seg = Segments(sp, size)
        sev = seg.evaluate(X)
        assert sev.cost == pytest.approx(whole.cost, rel=1e-12)
        assert sev.parts.keys() == whole.parts.keys()
        assert all(sev.parts[k] == pytest.approx(whole.parts[k], rel=1e-12) for k in whole.parts)
        Ds, Bs, gs = seg.build(sev)
        scale = np.abs(D).max()
        assert np.max(np.abs(Ds - D)) < 1e-12 * scale and np.max(np.abs(Bs - B)) < 1e-12 * scale
        assert np.allclose(gs, g, rtol=1e-12, atol=1e-12 * np.abs(g).max())
        merged = seg.merge(sev)
        assert np.array_equal(merged.limit, whole.limit) and np.array_equal(merged.prior, whole.prior)
        for a, b in zip(whole.binary, merged.binary):
            order = np.argsort(b.interval, kind="stable")
            assert np.array_equal(a.interval, b.interval[order])
            assert np.allclose(a.value, b.value[order], atol=1e-12)
            assert np.allclose(a.jacobian(), b.jacobian()[order], atol=1e-12)


def test_small_problems_share_one_kinematics_call_with_the_same_residuals(rng, monkeypatch):
    import graphpose.model.smoothing as smoothing

    sp, X_true = model_session(rng, duration=0.2)
    X = X_true + rng.normal(0, 0.02, X_true.shape)
    assert sp._shared_kinematics(X, True) is not None
    calls = []
    original = smoothing.forward_kinematics
    monkeypatch.setattr(smoothing, "forward_kinematics", lambda *a, **k: calls.append(1) or original(*a, **k))
    shared = sp.evaluate(X)
    assert len(calls) == 1
    monkeypatch.setattr(smoothing, "SHARED_KINEMATICS_MAX", 0)
    apart = sp.evaluate(X)
    assert len(calls) == 3
    assert shared.cost == pytest.approx(apart.cost, rel=1e-13)
    for a, b in zip(shared.binary, apart.binary):
        assert np.allclose(a.value, b.value, rtol=0, atol=1e-12)
        assert np.allclose(a.jacobian(), b.jacobian(), rtol=0, atol=1e-12)


def test_marginals_from_the_interval_information_equal_those_from_the_stacked_rows(rng):
    from solvers.numerics.gtsam_graphs import marginal_covariances

    sp, X_true = model_session(rng, duration=0.5)
    sp = sp.with_prior(X_true[0])
    X = X_true + rng.normal(0, 0.02, X_true.shape)
    X[:, 6] += 3.0   # an active limit hinge
    ev = sp.evaluate(X)
    for regularisation in (0.0, 1e-2):
        P = marginal_covariances(sp, ev, regularisation)
        P_rows = marginal_covariances(sp, ev, regularisation, hessian=False)
        assert np.max(np.abs(P - P_rows)) < 1e-9 * np.abs(P_rows).max()


def test_motion_residual_with_one_dt_per_interval_equals_the_grouped_evaluation(rng, monkeypatch):
    import graphpose.model.smoothing as smoothing

    knots, motion, obs, m0, P0 = linear_case(rng, T=30)   # every interval its own length
    sp = SmoothingProblem.linear_problem(knots, motion, obs, m0, P0)
    X = rng.normal(size=(30, STATE_SIZE))
    monkeypatch.setattr(smoothing, "MOTION_GROUPS_MAX", 10**6)
    grouped = sp.evaluate(X).binary[0]
    monkeypatch.setattr(smoothing, "MOTION_GROUPS_MAX", 0)
    at_once = sp.evaluate(X).binary[0]
    assert np.allclose(at_once.value, grouped.value, rtol=1e-12, atol=1e-12)
    assert np.allclose(at_once.jacobian(), grouped.jacobian(), rtol=1e-12, atol=1e-9)


def test_fused_segment_linearisation_equals_evaluation_then_assembly(rng):
    from solvers.factor_graph.segments import Segments

    sp, X_true = model_session(rng, duration=0.6)
    sp = sp.with_prior(X_true[0])
    X = X_true + rng.normal(0, 0.02, X_true.shape)
    X[:, 6] += 3.0   # active limit hinges, on the knots the segments share too
    for size in (2, 5, 7):
        seg = Segments(sp, size)
        sev = seg.evaluate(X)
        D, B, g = seg.build(sev)
        timing = {"evaluate_s": 0.0, "assemble_s": 0.0}
        lin = seg.linearise(X, timing)
        assert lin.cost == sev.cost and lin.parts == sev.parts   # the same sums in the same order
        assert np.array_equal(lin.D, D) and np.array_equal(lin.B, B) and np.array_equal(lin.g, g)
        assert timing["evaluate_s"] > 0 and timing["assemble_s"] > 0


def test_segmented_smoothing_equals_the_whole(rng, monkeypatch):
    """LM on segments (evaluation and assembly fused per segment, marginals from the normal
    equations LM built) against the same problem in one piece: same steps, same result."""
    import solvers.factor_graph.segments as segments
    from solvers.factor_graph.levenberg_marquardt import levenberg_marquardt

    sp, X_true = model_session(rng, duration=2.0)
    sp = sp.with_prior(X_true[0])
    X0 = X_true + rng.normal(0, 0.01, X_true.shape)
    X0[:, 6] += 3.0
    _, _, ev_whole = levenberg_marquardt(sp, X0, SmootherConfig())   # 60 knots: in one piece
    assert sp.n_knots > 3 * 16 and len(segments.Segments(sp, 16).spans) >= 4
    for damping in ("nielsen", "tenfold"):
        monkeypatch.setattr(segments, "SEGMENT_KNOTS", 10**6)
        X_ref, P_ref, d_ref = smooth(sp, X0, SmootherConfig(damping=damping))
        monkeypatch.setattr(segments, "SEGMENT_KNOTS", 16)
        X, P, d = smooth(sp, X0, SmootherConfig(damping=damping))
        assert d["iterations"] == d_ref["iterations"] and d["stop_reason"] == d_ref["stop_reason"]
        # Round-off only (the segments' sums are in another order): 1e-12 in the cost, 1e-11 in X.
        assert d["final_cost"] == pytest.approx(d_ref["final_cost"], rel=1e-10)
        assert np.allclose(X, X_ref, rtol=0, atol=1e-9)
        assert P is not None and P_ref is not None
        assert np.max(np.abs(P - P_ref)) < 1e-8 * np.abs(P_ref).max()
    # The public LM still returns the whole problem's evaluation.
    X, _, ev = levenberg_marquardt(sp, X0, SmootherConfig())
    assert ev.cost == pytest.approx(ev_whole.cost, rel=1e-12) and np.allclose(ev.limit, ev_whole.limit)
    assert sum(len(b.interval) for b in ev.binary) == sum(len(b.interval) for b in ev_whole.binary)


def test_segmented_marginals_from_the_band_when_a_direction_is_unobserved(monkeypatch):
    """The camera-only case of test_camera_only_marginals_survive_the_unobserved_wrist on
    segments: the normal equations' marginals fall back to the same block-tridiagonal inverse."""
    import solvers.factor_graph.segments as segments
    from graphpose.model.estimate import Estimate
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import simulate_session
    from solvers.registry import run_smoother

    sim = simulate_session(1, "a", 2026, SimulationSettings(duration=6.0))
    problem = problem_for_session(sim.session, "camera", keypoint_std_px=(10.0,) * 5)
    start = Estimate(sim.truth.t, sim.truth.q, np.zeros_like(sim.truth.q), backend="truth")
    whole = run_smoother(sim.session, problem, SmootherConfig(), initial=start)
    monkeypatch.setattr(segments, "SEGMENT_KNOTS", 64)
    segmented = run_smoother(sim.session, problem, SmootherConfig(), initial=start)
    assert len(whole.t) > 64
    for est in (whole, segmented):
        assert est.diagnostics["marginals_from"] == "block-tridiagonal"
        assert "marginals_regularised" not in est.diagnostics
    assert np.allclose(segmented.q, whole.q, rtol=0, atol=1e-9)
    assert segmented.q_std is not None and whole.q_std is not None
    assert np.allclose(segmented.q_std, whole.q_std, rtol=1e-6)


def test_the_marginals_leave_out_the_limit_hinges_curvature(rng):
    """An optimum pressing on a joint limit reports the data's deviation there, not the hinge's
    stiffness; inside the limits nothing changes."""
    from solvers.factor_graph.segments import Segments
    from solvers.factor_graph.smoother import without_limit_curvature
    from solvers.numerics.gtsam_graphs import marginal_covariances

    sp, X_true = model_session(rng, duration=0.5)
    sp = sp.with_prior(X_true[0])
    limit_std = sp.problem.limit_std
    inside = sp.evaluate(X_true)
    assert without_limit_curvature(inside, X_true, limit_std) is inside
    X = X_true.copy()
    X[:, 6] = -1e-3                                   # elbow just past its lower limit (0), at every knot
    ev = sp.evaluate(X)
    free = without_limit_curvature(ev, X, limit_std)
    assert np.all(ev.limit_jacobian()[:, 6] > 0) and not free.limit_jacobian().any()
    with_hinge = np.sqrt(marginal_covariances(sp, ev)[:, 6, 6])
    data_only = np.sqrt(marginal_covariances(sp, free)[:, 6, 6])
    assert np.all(with_hinge < 1.01 * limit_std) and np.all(data_only > 3 * with_hinge)
    # the same on the segmented problem's assembled blocks
    linearised = Segments(sp, 8).linearise(X)
    blocks = without_limit_curvature(linearised, X, limit_std)
    j = np.arange(N_JOINTS)
    np.testing.assert_allclose(linearised.D[:, j, j] - blocks.D[:, j, j], ev.limit_jacobian() ** 2)

"""The NLP backend estimating the detector's constant keypoint offsets (NlpConfig.estimate_keypoint_offsets)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from conftest import OFFSET_SIGMA, session_with_offsets
from graphpose.model.joints import N_JOINTS
from graphpose.model.keypoint_offsets import corrected
from graphpose.model.problem import problem_for_session
from graphpose.model.smoothing import SmoothingProblem, initial_trajectory
from graphpose.sim.simulate import SimulationSettings, simulate_session
from solvers.factor_graph.config import SmootherConfig
from solvers.factor_graph.keypoint_offsets import smooth_estimating_offsets, smooth_with_offsets
from solvers.nlp.solver import (
    KeypointOffsetsPrior,
    NlpConfig,
    solve,
    unknowns_covariance_at,
)
from solvers.registry import run_nlp

ESTIMATING = NlpConfig(estimate_keypoint_offsets=True, keypoint_offset_std_m=OFFSET_SIGMA, marginals=False,
                       window_s=None)


def test_the_nlp_and_the_smoother_reach_the_same_joint_optimum_of_trajectory_and_offsets():
    # The paper's prior (not loosened) on the model's own data: one model, two solvers.
    config = SmootherConfig(marginals=True, keypoint_offset_std_m=OFFSET_SIGMA, offsets_motion_psd_scale=1.0,
                            relative_tolerance=1e-12)
    for seed in (0, 1, 2):
        sp, X_true, b_true = session_with_offsets(np.random.default_rng(seed))
        X, b = smooth_with_offsets(sp, X_true, OFFSET_SIGMA, config)[:2]
        _, _, smoothed = smooth_estimating_offsets(sp, X_true, config)
        solution = solve(sp, X_true, replace(ESTIMATING, smoothing=sp.config))
        assert solution.diagnostics["status"] == "Solve_Succeeded"
        assert solution.diagnostics["active_bounds"] == 0 and solution.keypoint_offsets is not None
        assert np.rad2deg(np.max(np.abs(solution.X - X)[:, :N_JOINTS])) < 0.1
        assert np.max(np.abs(solution.keypoint_offsets - b)) < 1e-4                      # 0.1 mm
        np.testing.assert_allclose(np.ravel(solution.diagnostics["keypoint_offsets_m"]), solution.keypoint_offsets)
        # the same posterior deviations: the NLP's Laplace covariance of its unknowns and the
        # smoother's offsets' posterior at the joint optimum
        np.testing.assert_allclose(np.ravel(solution.diagnostics["keypoint_offsets_std_m"]),
                                   np.ravel(smoothed["keypoint_offsets_std_m"]), rtol=0.05)
        assert np.all(np.abs(solution.keypoint_offsets - b_true)
                      < 4.0 * np.ravel(solution.diagnostics["keypoint_offsets_std_m"]))


def test_the_offsets_of_keypoints_hidden_most_of_the_session_stay_zero_and_out_of_the_covariance(rng):
    sp, X_true, _ = session_with_offsets(rng, duration=2.0)
    assert sp.confidence is not None
    confidence = sp.confidence.copy()
    confidence[: int(0.7 * len(confidence)), 2] = 0.0                 # the elbow missed in 70 % of the frames
    sp = replace(sp, confidence=confidence)
    solution = solve(sp, X_true, replace(ESTIMATING, smoothing=sp.config))
    d = solution.diagnostics
    assert solution.keypoint_offsets is not None and solution.keypoint_offsets_covariance is not None
    assert d["keypoint_offsets_estimated"] == [True, True, False, True, True]
    assert np.all(solution.keypoint_offsets[4:6] == 0.0)
    assert np.all(solution.keypoint_offsets[[0, 1, 2, 3, 6, 7, 8, 9]] != 0.0)
    # the hidden ones are reported at their prior deviation, the others below it
    std = np.array(d["keypoint_offsets_std_m"])
    np.testing.assert_allclose(std[2], OFFSET_SIGMA)
    assert np.all(std[[0, 1, 3, 4]] < OFFSET_SIGMA)
    assert solution.keypoint_offsets_covariance.shape == (8, 8)


def test_run_nlp_estimates_them_fused_only_and_propagates_their_uncertainty():
    sim = simulate_session(1, "a", 4, SimulationSettings(duration=2.0))
    fused = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    config = replace(ESTIMATING, marginals=True)
    estimated = run_nlp(sim.session, fused, config, seed=4)
    considered = run_nlp(sim.session, fused, replace(config, estimate_keypoint_offsets=False), seed=4)
    d = estimated.diagnostics
    assert np.array(d["keypoint_offsets_m"]).shape == (5, 2) and all(d["keypoint_offsets_estimated"])
    assert "keypoint_offsets_m" not in considered.diagnostics
    assert estimated.q_std is not None and considered.q_std is not None
    assert np.all(np.isfinite(estimated.q_std)) and np.all(estimated.q_std > 0)
    # the estimated offsets' remaining uncertainty is smaller than their prior's, so are the deviations
    assert np.mean(estimated.q_std) < np.mean(considered.q_std)
    camera = problem_for_session(sim.session, "camera", keypoint_std_px=(10.0,) * 5)
    alone = run_nlp(sim.session, camera, replace(config, marginals=False), seed=4)
    assert "keypoint_offsets_m" not in alone.diagnostics        # without the stylus they trade with the posture


def test_a_missing_offsets_prior_is_refused():
    with pytest.raises(ValueError, match="keypoint_offset_std_m"):
        NlpConfig(estimate_keypoint_offsets=True)
    with pytest.raises(ValueError, match="offsets_min_visible"):
        NlpConfig(offsets_min_visible=0.0)


def test_the_bound_is_the_laplace_covariance_at_the_point_and_estimating_the_offsets_widens_it():
    sp, X_true, b_true = session_with_offsets(np.random.default_rng(0), duration=2.0)
    lengths = NlpConfig(estimate_lengths=True)
    known = unknowns_covariance_at(corrected(sp, X_true, b_true), X_true, lengths)
    both = unknowns_covariance_at(sp, X_true, replace(lengths, estimate_keypoint_offsets=True,
                                                      keypoint_offset_std_m=OFFSET_SIGMA), b_true)
    assert known.shape == (5, 5) and both.shape == (15, 15)
    np.testing.assert_allclose(known, known.T, atol=1e-15)
    # marginalising more unknowns can only widen the lengths' deviations
    assert np.all(np.diag(both)[:5] >= np.diag(known)[:5] * (1 - 1e-9))
    # the prior bounds them: no length is less certain than its prior (5 % of its length)
    prior_var = (lengths.length_prior_std * sp.problem.body.lengths.as_array()) ** 2
    assert np.all(np.diag(both)[:5] <= prior_var)
    offsets = unknowns_covariance_at(sp, X_true, replace(ESTIMATING), b_true)
    assert offsets.shape == (10, 10) and np.all(np.diag(offsets) < OFFSET_SIGMA**2)
    with pytest.raises(ValueError, match="neither"):
        unknowns_covariance_at(sp, X_true, NlpConfig())


def test_keypoint_offsets_prior_bounds_the_hidden_ones_to_zero():
    prior = KeypointOffsetsPrior.of(np.array([True, False, True]), 0.01)
    np.testing.assert_array_equal(prior.estimated, [True, False, True])
    np.testing.assert_allclose(prior.upper, [0.06, 0.0, 0.06])
    np.testing.assert_allclose(prior.lower, -prior.upper)


def test_the_lengths_reported_deviations_consider_the_offsets_through_their_sensitivity():
    from graphpose.model.keypoint_offsets import pixels_per_metre
    from graphpose.model.kinematics import SEGMENTS
    from solvers.nlp.solver import lengths_offset_sensitivity

    sp, X_true, b_true = session_with_offsets(np.random.default_rng(1), duration=2.0)
    sp = corrected(sp, X_true, b_true)                          # detections without offsets
    config = NlpConfig(estimate_lengths=True, keypoint_offset_std_m=OFFSET_SIGMA, marginals=False, window_s=None,
                       smoothing=sp.config)
    solution = solve(sp, X_true, config)
    d = solution.diagnostics
    considered = np.array([d["segment_lengths_std_m"][s] for s in SEGMENTS])
    white = np.array([d["segment_lengths_std_white_m"][s] for s in SEGMENTS])
    assert np.all(considered > white) and d["segment_lengths_offsets_considered_m"] == OFFSET_SIGMA
    conditional, A = lengths_offset_sensitivity(sp, solution.X, solution.lengths, config)
    np.testing.assert_allclose(np.sqrt(np.diag(conditional)), white, rtol=1e-3)
    np.testing.assert_allclose(considered, np.sqrt(np.diag(conditional + OFFSET_SIGMA**2 * A @ A.T)), rtol=1e-9)
    # A is the lengths' first-order response: detections moved by 3 mm offsets, solved again
    shift = np.zeros(10)
    shift[[1, 2, 4]] = (0.003, -0.003, 0.003)                   # neck v, shoulder u, elbow u
    assert sp.pixels is not None
    moved = replace(sp, pixels=sp.pixels + shift.reshape(-1, 2)[None] * pixels_per_metre(sp, solution.X)[..., None])
    again = solve(moved, solution.X, config)
    predicted = A @ shift
    assert np.max(np.abs(predicted)) > 1e-3                     # the offsets do move the lengths (mm)
    np.testing.assert_allclose(again.lengths - solution.lengths, predicted, atol=0.15 * np.max(np.abs(predicted)))


def test_with_every_unknown_the_offsets_columns_are_the_exact_hessians_and_held_ones_are_conditioned_on():
    """Lengths, camera, offsets (two held at zero) and time offset at once: the Gauss-Newton
    matrix's offset columns equal CasADi's exact Hessian (the offsets enter the residual
    linearly, without a robust loss), and the unknowns' covariance equals the dense inverse of
    the matrix without the held ones."""
    import casadi as ca

    from graphpose.model.smoothing import SmoothingConfig
    from solvers.nlp.solver import (
        CameraPrior,
        LengthPrior,
        SessionNlp,
        TimeOffsetPrior,
        shifted_camera,
    )
    from solvers.numerics.block_tridiagonal import unknowns_covariance
    from solvers.numerics.traced_factors import TracedFactors

    sim = simulate_session(1, "c", 3, SimulationSettings(duration=0.4))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    sp = SmoothingProblem.from_session(sim.session, problem, SmoothingConfig(robust="none"))
    X = initial_trajectory(sp.knots, sim.truth.t, sim.truth.q)
    sp = sp.with_prior(X[0] + 0.01)
    reach = 0.5 * float(np.median(np.diff(sp.knots)))
    lengths = problem.body.lengths.as_array()
    free = np.ones(10, dtype=bool)
    free[4:6] = False                                            # the elbow's held at zero
    traced = TracedFactors.of(problem, sp.config, True, "none", True, True, True)
    nlp = SessionNlp(shifted_camera(sp, 0.0, reach), lengths, LengthPrior.around(problem.body.lengths, 0.05), traced,
               CameraPrior.of((0.05, 0.05)), None, TimeOffsetPrior(0.02, -reach, reach), 0.0,
               KeypointOffsetsPrior.of(free, OFFSET_SIGMA), X)
    b = np.where(free, np.linspace(-0.01, 0.01, 10), 0.0)
    w = np.concatenate([X.ravel(), 1.01 * lengths, np.full(6, 0.002), b, [0.003]])
    assert len(w) == nlp.nlp["x"].numel() == len(nlp.lower)
    np.testing.assert_array_equal(np.flatnonzero(nlp.fixed_unknowns), [11 + 4, 11 + 5])
    H = np.array(ca.densify(nlp.hess_lag(w, [], 1.0, [])))
    H = H + np.triu(H, 1).T
    exact = np.array(ca.Function("h", [nlp.nlp["x"]], [ca.hessian(nlp.nlp["f"], nlp.nlp["x"])[0]])(w))
    n = 20 * sp.n_knots
    offsets = slice(n + 11, n + 21)
    np.testing.assert_allclose(H[:, offsets], exact[:, offsets], atol=1e-9 * np.abs(exact[:, offsets]).max())
    covariance = unknowns_covariance(nlp.hess_lag.blocks(w), nlp.fixed_unknowns)
    keep = np.concatenate([np.ones(n, dtype=bool), ~nlp.fixed_unknowns])
    dense = np.zeros((22, 22))
    dense[np.ix_(~nlp.fixed_unknowns, ~nlp.fixed_unknowns)] = np.linalg.inv(H[np.ix_(keep, keep)])[n:, n:]
    np.testing.assert_allclose(covariance, dense, rtol=1e-6, atol=1e-9 * np.abs(dense).max())


def test_the_covariance_at_a_point_is_the_solves_own_at_its_optimum():
    # (the solve's pixel scale is its first solution's, this one's the final's: 1e-5 apart)
    sp, X_true, _ = session_with_offsets(np.random.default_rng(2), duration=2.0)
    config = replace(ESTIMATING, estimate_lengths=True, smoothing=sp.config)
    solution = solve(sp, X_true, config)
    at = unknowns_covariance_at(sp, solution.X, config, solution.keypoint_offsets, solution.lengths)
    assert solution.keypoint_offsets_covariance is not None
    np.testing.assert_allclose(at[5:, 5:], solution.keypoint_offsets_covariance, rtol=1e-3,
                               atol=1e-3 * np.abs(at[5:, 5:]).max())
    from graphpose.model.kinematics import SEGMENTS

    reported = [solution.diagnostics["segment_lengths_std_m"][s] for s in SEGMENTS]
    np.testing.assert_allclose(np.sqrt(np.diag(at)[:5]), reported, rtol=1e-3)


def test_later_windows_see_the_detections_corrected_by_the_first_windows_offsets(monkeypatch):
    import graphpose.model.keypoint_offsets as keypoint_offsets

    sp, X_true, b_true = session_with_offsets(np.random.default_rng(0), duration=3.0)
    config = replace(ESTIMATING, smoothing=sp.config, window_s=1.0, overlap_s=0.3)
    windowed = solve(sp, X_true, config)
    assert len(windowed.diagnostics["windows"]) > 2 and windowed.diagnostics["status"] == "Solve_Succeeded"
    monkeypatch.setattr(keypoint_offsets, "corrected", lambda problem, X, b: problem)
    uncorrected = solve(sp, X_true, config)
    assert uncorrected.keypoint_offsets is not None and windowed.keypoint_offsets is not None
    np.testing.assert_allclose(uncorrected.keypoint_offsets, windowed.keypoint_offsets)    # the first window's
    first = windowed.diagnostics["windows"][0]
    core = sp.knots < first["t_stop"] - config.overlap_s
    np.testing.assert_array_equal(uncorrected.X[core], windowed.X[core])
    # the later windows solved on the corrected detections: their knots move with the correction
    assert np.rad2deg(np.max(np.abs(uncorrected.X[~core] - windowed.X[~core])[:, :N_JOINTS])) > 0.01

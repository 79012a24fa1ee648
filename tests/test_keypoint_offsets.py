"""The detector's constant keypoint offsets estimated jointly with the trajectory
(solvers.factor_graph.keypoint_offsets)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from conftest import OFFSET_SIGMA, model_session, session_with_offsets
from graphpose.model.keypoint_offsets import corrected, loosened, pixels_per_metre, well_seen
from graphpose.model.problem import problem_for_session
from graphpose.model.smoothing import SmoothingProblem, initial_trajectory
from graphpose.sim.simulate import SimulationSettings, simulate_session
from solvers.factor_graph.config import SmootherConfig
from solvers.factor_graph.keypoint_offsets import smooth_estimating_offsets, smooth_with_offsets
from solvers.factor_graph.levenberg_marquardt import levenberg_marquardt_linearised
from solvers.factor_graph.smoother import smooth
from solvers.registry import run_smoother, smoothers_problem


def test_corrected_detections_move_by_the_offsets_in_pixels_at_the_landmarks_depth(rng):
    sp, X_true = model_session(rng, duration=0.4)
    b = np.arange(10) * 1e-3
    moved = corrected(sp, X_true, b)
    per_metre = pixels_per_metre(sp, X_true)
    assert np.all((per_metre > 100) & (per_metre < 5000))              # fx / depth, px per m
    assert sp.pixels is not None and moved.pixels is not None
    np.testing.assert_allclose(sp.pixels - moved.pixels, b.reshape(5, 2)[None] * per_metre[..., None])
    assert moved.camera_attachment is sp.camera_attachment             # the same problem otherwise


def test_loosened_scales_only_the_motion_priors_spectral_density(rng):
    sp, _ = model_session(rng, duration=0.4)
    loose = loosened(sp, 100.0)
    np.testing.assert_allclose(loose.problem.motion.acceleration_psd,
                               100.0 * np.asarray(sp.problem.motion.acceleration_psd))
    assert loose.problem.keypoints is sp.problem.keypoints and loose.knots is sp.knots
    assert loosened(sp, 1.0) is sp


def test_on_the_models_own_data_the_offsets_come_back_within_their_reported_deviations():
    # States from the motion prior itself: the paper's prior is right here, so it is not loosened.
    # Three fixed sessions in the linear regime (the model's random walk can end near a
    # singularity, where even the plain smoother's errors are hundreds of times its variances).
    config = SmootherConfig(marginals=False, keypoint_offset_std_m=OFFSET_SIGMA, offsets_motion_psd_scale=1.0,
                            offsets_start_tolerance=None)
    ratios = []
    for seed in (0, 1, 2):
        sp, X_true, b_true = session_with_offsets(np.random.default_rng(seed))
        X, b, diagnostics = smooth_with_offsets(sp, X_true, OFFSET_SIGMA, config)[:3]
        assert diagnostics["converged"] and b.shape == (10,)
        X_reported, P, reported = smooth_estimating_offsets(sp, X_true, replace(config, marginals=True))
        assert P is not None
        np.testing.assert_array_equal(X_reported, X)
        np.testing.assert_allclose(np.ravel(reported["keypoint_offsets_m"]), b)
        std = np.ravel(reported["keypoint_offsets_std_m"])
        error = np.abs(b - b_true)
        # within their own reported deviations
        assert np.all(error < 4.0 * std), (seed, error / std)
        ratios.append((X - X_true)[:, :10] ** 2 / np.diagonal(P, axis1=1, axis2=2)[:, :10])
        # the joint optimum: the trajectory is the smoother's optimum given the offsets ...
        X_given, _, _ = smooth(corrected(sp, X, b), X, replace(config, relative_tolerance=1e-12))
        assert np.max(np.abs(X_given - X)[:, :10]) < 1e-3

        # ... and no single offset lowers the joint cost from it
        def joint_cost(bb, sp=sp, X=X):
            return corrected(sp, X, bb).evaluate(X, False).cost + 0.5 * np.sum((bb / OFFSET_SIGMA) ** 2)

        best = joint_cost(b)
        for j in range(10):
            for h in (-2e-4, 2e-4):
                assert joint_cost(b + h * np.eye(10)[j]) >= best - 1e-6 * best
    # the posture's errors as wide as its reported deviations (the offsets' uncertainty in them)
    assert 0.4 < np.mean(ratios) < 2.5


def test_the_joint_lm_started_from_the_paper_priors_basin_reaches_the_same_optimum(rng):
    sp, X_true, _ = session_with_offsets(rng)
    X0 = X_true + rng.normal(0.0, 0.05, X_true.shape) * np.r_[np.ones(10), np.zeros(10)]
    config = SmootherConfig(marginals=False, keypoint_offset_std_m=OFFSET_SIGMA, relative_tolerance=1e-10)
    direct, _, plain = smooth_estimating_offsets(sp, X0, replace(config, offsets_start_tolerance=None))
    started, _, warm = smooth_estimating_offsets(sp, X0, config)
    assert "start_iterations" not in plain and warm["start_iterations"] >= 1
    assert warm["start_initial_cost"] > warm["start_final_cost"]
    joint = smooth_with_offsets(loosened(sp, config.offsets_motion_psd_scale), X0, OFFSET_SIGMA, config)[2]
    assert plain["iterations"] == joint["iterations"]
    # the start's LM and the joint one from where it stopped, at its damping, counted together
    X1, first, _ = levenberg_marquardt_linearised(sp, X0,
                                                  replace(config, relative_tolerance=config.offsets_start_tolerance))
    second = smooth_with_offsets(loosened(sp, config.offsets_motion_psd_scale), X1, OFFSET_SIGMA,
                                 replace(config, initial_lambda=min(first["final_lambda"], config.initial_lambda)))[2]
    for key in ("iterations", "accepted", "rejected"):
        assert warm[key] == first[key] + second[key]
    assert warm["start_iterations"] == first["iterations"] and warm["start_converged"] == first["converged"]
    assert warm["iterations"] <= config.max_iterations
    assert warm["converged"] and plain["converged"]
    np.testing.assert_allclose(warm["final_cost"], plain["final_cost"], rtol=1e-7)
    # (the valley the offsets and the posture share is flat: the same cost, angles within 0.03 deg)
    np.testing.assert_allclose(started[:, :10], direct[:, :10], atol=5e-4)
    np.testing.assert_allclose(warm["keypoint_offsets_m"], plain["keypoint_offsets_m"], atol=2e-5)
    with pytest.raises(ValueError, match="offsets_start_tolerance"):
        SmootherConfig(offsets_start_tolerance=0.0)


def test_a_bad_offset_deviation_or_a_problem_without_camera_frames_is_refused(rng):
    sp, X_true = model_session(rng, duration=0.4)
    for bad in (0.0, -0.01, float("nan")):
        with pytest.raises(ValueError, match="deviation"):
            smooth_with_offsets(sp, X_true, bad, SmootherConfig())
    with pytest.raises(ValueError, match="camera frames"):
        smooth_with_offsets(replace(sp, camera_attachment=None, pixels=None, confidence=None), X_true, OFFSET_SIGMA,
                            SmootherConfig())
    with pytest.raises(ValueError, match="offsets_motion_psd_scale"):
        SmootherConfig(offsets_motion_psd_scale=0.0)


def test_run_smoother_estimates_them_fused_only_and_reports_them():
    sim = simulate_session(3, "c", 4, SimulationSettings(duration=4.0))
    config = SmootherConfig(keypoint_offset_std_m=OFFSET_SIGMA)
    # the keypoint deviation the smoother backend assumes (under the paper's, 0.17 px, the joint
    # LM crawls here for 40-50 iterations: see solvers.factor_graph.keypoint_offsets)
    fused = run_smoother(sim.session, smoothers_problem(problem_for_session(sim.session, "fused")), config, seed=1)
    d = fused.diagnostics
    assert np.array(d["keypoint_offsets_m"]).shape == (5, 2) and d["offsets_motion_psd_scale"] == 100.0
    assert fused.q_std is not None and np.all(np.isfinite(fused.q_std)) and d["converged"]
    off = run_smoother(sim.session, problem_for_session(sim.session, "fused"),
                       replace(config, estimate_keypoint_offsets=False), seed=1)
    assert "keypoint_offsets_m" not in off.diagnostics
    camera = run_smoother(sim.session, problem_for_session(sim.session, "camera"), config, seed=1)
    assert "keypoint_offsets_m" not in camera.diagnostics     # without the stylus they trade against the posture
    # fused, but the camera saw nothing: the plain smoother, not an error (from a given start:
    # the particle filter reports at the camera frames)
    kp = sim.session.keypoints
    blind = replace(sim.session, keypoints=replace(kp, t=kp.t[:0], frame=kp.frame[:0], pixels=kp.pixels[:0],
                                                    confidence=kp.confidence[:0]))
    robot_only = run_smoother(blind, problem_for_session(blind, "fused"), config, seed=1, initial=fused)
    assert "keypoint_offsets_m" not in robot_only.diagnostics and np.all(np.isfinite(robot_only.q))


def test_long_sessions_are_evaluated_segment_by_segment_to_the_same_optimum(monkeypatch):
    import solvers.factor_graph.segments as factor_graph

    sim = simulate_session(2, "b", 5, SimulationSettings(duration=3.0))
    problem = problem_for_session(sim.session, "fused")
    sp = SmoothingProblem.from_session(sim.session, problem)
    X0 = initial_trajectory(sp.knots, sim.truth.t, sim.truth.q)
    sp = loosened(sp.with_prior(X0[0]), 100.0)
    config = SmootherConfig(max_iterations=8)
    whole = smooth_with_offsets(sp, X0, OFFSET_SIGMA, config)
    monkeypatch.setattr(factor_graph, "SEGMENT_KNOTS", 32)       # 91 knots: three segments
    parts = smooth_with_offsets(sp, X0, OFFSET_SIGMA, config)
    np.testing.assert_allclose(parts.X, whole.X, atol=1e-9)
    np.testing.assert_allclose(parts.b, whole.b, atol=1e-10)
    np.testing.assert_allclose(parts.diagnostics["cost_history"], whole.diagnostics["cost_history"], rtol=1e-9)
    np.testing.assert_allclose(parts.D, whole.D, rtol=1e-9, atol=1e-9 * np.abs(whole.D).max())
    np.testing.assert_allclose(parts.B, whole.B, rtol=1e-9, atol=1e-9 * np.abs(whole.B).max())


def test_the_offsets_of_keypoints_hidden_most_of_the_session_are_not_estimated_but_considered():
    sim = simulate_session(3, "c", 4, SimulationSettings(duration=4.0, occlusion=True))
    problem = problem_for_session(sim.session, "fused")
    sp = SmoothingProblem.from_session(sim.session, problem)
    assert sp.pixels is not None and sp.confidence is not None
    seen = well_seen(sp, 0.8)
    visible = np.mean(problem.require_keypoints().weights(sp.pixels, sp.confidence) > 0, axis=0)
    np.testing.assert_array_equal(seen, np.repeat(visible >= 0.8, 2))
    assert seen.any() and not seen.all()                     # the occluder hides the elbow (and wrist)
    config = SmootherConfig(keypoint_offset_std_m=OFFSET_SIGMA)
    est = run_smoother(sim.session, problem, config, seed=1)
    d = est.diagnostics
    assert d["keypoint_offsets_estimated"] == list(seen[::2])
    assert d["resmoothed"]                                   # the trajectory again under the paper's prior
    assert d["final_cost"] != d["joint_final_cost"] and d["resmoothing_iterations"] >= 1
    # converged only when both stages did (graphpose estimate names the stage that did not)
    assert d["converged"] == (d["joint_converged"] and d["resmoothing_converged"])
    short = run_smoother(sim.session, problem, replace(config, max_iterations=2, marginals=False), seed=1)
    assert short.diagnostics["joint_converged"] is False and short.diagnostics["converged"] is False
    b, std = np.ravel(d["keypoint_offsets_m"]), np.ravel(d["keypoint_offsets_std_m"])
    assert np.all(b[~seen] == 0.0) and np.all(std[~seen] == OFFSET_SIGMA)      # left at the prior ...
    assert np.any(b[seen] != 0.0) and np.all(std[seen] < OFFSET_SIGMA)
    everything = run_smoother(sim.session, problem, replace(config, offsets_min_visible=0.0), seed=1)
    assert all(everything.diagnostics["keypoint_offsets_estimated"]) and not everything.diagnostics["resmoothed"]
    # ... and counted in the deviations: wider than had they been estimated too
    assert est.q_std is not None and everything.q_std is not None
    assert np.median(est.q_std / everything.q_std) > 1.0
    with pytest.raises(ValueError, match="offsets_min_visible"):
        SmootherConfig(offsets_min_visible=1.5)
    with pytest.raises(ValueError, match="estimated"):
        smooth_with_offsets(sp.with_prior(np.zeros(20)), np.zeros((sp.n_knots, 20)), OFFSET_SIGMA, config,
                            estimated=np.ones(3, dtype=bool))

"""The smoother's marginals with the detector's constant keypoint offsets considered (solvers.numerics.consider)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from conftest import model_session
from graphpose.model.kinematics import forward_kinematics
from graphpose.model.noise import paper_stylus_std
from graphpose.model.smoothing import interpolate
from solvers.factor_graph.config import SmootherConfig
from solvers.factor_graph.levenberg_marquardt import levenberg_marquardt
from solvers.factor_graph.smoother import smooth
from solvers.numerics.consider import (
    consider_covariance,
    estimated_offsets_covariance,
    offset_columns,
    offset_information,
    offset_sensitivities,
)
from solvers.numerics.normal_equations import NormalEquations


def _optimum(sp, X0):
    config = SmootherConfig(relative_tolerance=1e-14, step_tolerance=1e-12, max_iterations=100)
    X, _, ev = levenberg_marquardt(sp, X0, config)
    return X, config


def test_the_sensitivities_are_how_the_optimum_moves_when_a_keypoint_is_offset(rng):
    # The Gauss-Newton sensitivity is the derivative of the optimum up to the residuals' own
    # curvature, which the marginals leave out too: it scales with the noise (measured here:
    # 16-21 % of the largest entry at 10 px and the paper's stylus deviations, 2-3 % at a tenth
    # of them), so the check runs at a tenth, without a robust loss (its weights' change is
    # left out the same way).
    stylus_std = tuple(0.1 * np.asarray(paper_stylus_std()))
    sp, X_true = model_session(rng, duration=0.4, keypoint_std=1.0, stylus_std=stylus_std)
    sp = replace(sp, config=replace(sp.config, robust="none")).with_prior(X_true[0])
    X, config = _optimum(sp, X_true)
    D, B, _ = NormalEquations(sp).build(sp.evaluate(X))
    S = offset_sensitivities(sp, X, D, B)
    assert sp.pixels is not None and sp.camera_attachment is not None
    K = sp.pixels.shape[1]
    assert S.shape == (2 * K, sp.n_knots, 20)
    keypoints = sp.problem.require_keypoints()
    camera = keypoints.camera
    landmarks = forward_kinematics(sp.problem.body, interpolate(X, sp.camera_attachment)[:, :10]).landmarks
    depth = camera.require_extrinsics().apply(landmarks[:, list(keypoints.landmark_indices)])[..., 2]
    b = 1e-4                                          # m at the subject: ~0.1 px
    moving = 0
    for j in range(2 * K):
        k, a = divmod(j, 2)
        pixels = sp.pixels.copy()
        pixels[:, k, a] += b * camera.fx / depth[:, k]
        moved, _ = _optimum(replace(sp, pixels=pixels), X)
        fd = (moved - X) / b
        scale = np.max(np.abs(fd))
        if scale == 0:                                 # a keypoint never detected moves nothing
            assert np.all(S[j] == 0)
            continue
        moving += 1
        np.testing.assert_allclose(S[j], fd, atol=0.05 * scale)
    assert moving >= 6


def test_the_considered_marginals_add_the_offsets_spread_and_nothing_at_zero(rng):
    sp, X_true = model_session(rng, duration=0.4)
    sp = sp.with_prior(X_true[0])
    _, P, _ = smooth(sp, X_true, SmootherConfig())
    _, P0, _ = smooth(sp, X_true, SmootherConfig(keypoint_offset_std_m=0.0))
    np.testing.assert_array_equal(P, P0)
    X, P9, diagnostics = smooth(sp, X_true, SmootherConfig(keypoint_offset_std_m=0.009))
    assert P is not None and P9 is not None
    assert diagnostics["keypoint_offset_std_m"] == 0.009
    D, B, _ = NormalEquations(sp).build(sp.evaluate(X))
    np.testing.assert_allclose(P9 - P, consider_covariance(offset_sensitivities(sp, X, D, B), 0.009),
                               rtol=1e-9, atol=1e-12 * np.max(np.abs(P)))
    added = np.diagonal(P9 - P, axis1=1, axis2=2)[:, :10]
    assert np.all(added >= 0) and np.max(added) > 0
    # quadratic in the deviation
    np.testing.assert_allclose(consider_covariance(np.ones((2, 3, 20)), 0.02),
                               4.0 * consider_covariance(np.ones((2, 3, 20)), 0.01))


def test_estimating_the_offsets_gives_the_augmented_informations_inverse_below_the_consider_covariance(rng):
    # The bound's definition: the trajectory block of the inverse of the Gauss-Newton information
    # of trajectory and offsets together, the offsets with their zero-mean prior (dense here).
    sp, X_true = model_session(rng, duration=0.4)
    sp = sp.with_prior(X_true[0])
    X, P, _ = smooth(sp, X_true, SmootherConfig())
    assert P is not None
    D, B, _ = NormalEquations(sp).build(sp.evaluate(X))
    columns = offset_columns(sp, X)
    S = offset_sensitivities(sp, X, D, B, columns=columns)
    T, n, J = sp.n_knots, 20, S.shape[0]
    H = np.zeros((T * n + J, T * n + J))
    for k in range(T):
        H[k * n:(k + 1) * n, k * n:(k + 1) * n] = D[k]
    for k in range(T - 1):
        H[k * n:(k + 1) * n, (k + 1) * n:(k + 2) * n] = B[k]
        H[(k + 1) * n:(k + 2) * n, k * n:(k + 1) * n] = B[k].T
    sigma = 0.009
    G = columns.g.reshape(J, T * n).T                   # the rows' coupling: H_xb = G
    H[:T * n, T * n:], H[T * n:, :T * n] = G, G.T
    H[T * n:, T * n:] = np.diag(np.sum(columns.c**2, axis=0)) + np.eye(J) / sigma**2
    inverse = np.linalg.inv(H)[:T * n, :T * n]
    dense = np.stack([inverse[k * n:(k + 1) * n, k * n:(k + 1) * n] for k in range(T)])
    information = offset_information(columns, S)
    bound = P + estimated_offsets_covariance(S, information, sigma)
    np.testing.assert_allclose(bound, dense, rtol=1e-6, atol=1e-9 * np.max(np.abs(dense)))
    np.testing.assert_allclose(information, information.T, atol=1e-9 * np.max(np.abs(information)))
    assert np.min(np.linalg.eigvalsh(information)) > -1e-9 * np.max(np.abs(information))
    # never above the consider covariance (the offsets ignored), per knot in the Loewner order,
    # and strictly below it where the data see an offset
    gap = consider_covariance(S, sigma) - estimated_offsets_covariance(S, information, sigma)
    assert np.min(np.linalg.eigvalsh(gap)) > -1e-12 * np.max(np.abs(P))
    assert np.max(np.diagonal(gap, axis1=1, axis2=2)) > 0


def test_a_negative_or_infinite_offset_deviation_is_refused():
    for bad in (-0.001, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="keypoint_offset_std_m"):
            SmootherConfig(keypoint_offset_std_m=bad)


@pytest.mark.parametrize("name", ["smoother", "nlp"])
def test_the_smoothing_backends_report_deviations_with_the_offsets_considered(name):
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import SimulationSettings, simulate_session
    from solvers.registry import BackendOptions, backend

    sim = simulate_session(2, "b", 3, SimulationSettings(duration=1.5))
    problem = problem_for_session(sim.session, "fused")
    white = backend(name).run(sim.session, problem, BackendOptions(particles=100, keypoint_offset_std_m=0.0))
    # (the smoother estimates them, fused, unless told not to: tests/test_keypoint_offsets.py)
    considered = backend(name).run(sim.session, problem, BackendOptions(particles=100, estimate_keypoint_offsets=False))
    assert BackendOptions().keypoint_offset_std_m == 0.009
    np.testing.assert_allclose(considered.q, white.q)          # the estimate itself is unchanged
    assert considered.q_std is not None and white.q_std is not None
    assert np.all(considered.q_std >= white.q_std - 1e-12) and np.median(considered.q_std / white.q_std) > 1.2


@pytest.mark.parametrize("knot_rate", [None, 12.0])
def test_offset_columns_from_an_evaluations_camera_block_equal_those_of_the_problem(knot_rate):
    """What the joint LM takes from each evaluation (the camera block, its IRLS weights, the
    depths of the correction) gives :func:`offset_columns`' columns, with the rows computed in
    numpy or compiled, one frame per interval (knots at the frames) or several (12 Hz knots)."""
    from graphpose.model.keypoint_offsets import corrected, offset_derivatives, pixels_per_metre
    from graphpose.model.problem import problem_for_session
    from graphpose.model.smoothing import (
        SmoothingConfig,
        SmoothingProblem,
        initial_trajectory,
    )
    from graphpose.sim.simulate import SimulationSettings, simulate_session
    from solvers.numerics.consider import columns_of
    from solvers.numerics.mapped_factors import CompiledObservationRows

    sim = simulate_session(3, "c", 4, SimulationSettings(duration=1.5))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    sp = SmoothingProblem.from_session(sim.session, problem, SmoothingConfig(knot_rate=knot_rate, robust_scale=1.0))
    assert sp.pixels is not None and sp.camera_attachment is not None
    pixels = sp.pixels.copy()
    pixels[5, 2] = np.nan
    sp = replace(sp, pixels=pixels)
    X = initial_trajectory(sp.knots, sim.truth.t, sim.truth.q + np.deg2rad(3.0))
    b = np.linspace(-0.012, 0.01, 10)
    scale = pixels_per_metre(sp, X)
    moved = corrected(sp, X, b, scale)
    expected = offset_columns(moved, X)
    assert sp.camera_attachment is not None
    interval = sp.camera_attachment.interval
    assert (len(np.unique(interval)) < len(interval)) == (knot_rate is not None)
    rows = CompiledObservationRows.for_problem(problem, "auto")
    for evaluator in [None] + ([rows] if rows is not None else []):
        ev = replace(moved, observation_rows=evaluator).evaluate(X)
        assert ev.camera is not None and ev.camera_sqrt_weight is not None
        got = columns_of(ev.camera, offset_derivatives(moved, scale, ev.camera_sqrt_weight), sp.n_knots)
        for a, e in zip(got, expected):
            np.testing.assert_allclose(a, e, rtol=1e-9, atol=1e-9 * np.abs(e).max())

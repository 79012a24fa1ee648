"""The motion prior's density estimated from the data: the selected inverse, the M-step and EM."""

from __future__ import annotations

import numpy as np
import pytest

from graphpose.model.joints import N_JOINTS
from graphpose.model.motion import (
    STATE_SIZE,
    MotionModel,
    expected_acceleration_psd,
    fitted_acceleration_psd,
    motion_residual_values,
)
from graphpose.model.smoothing import LinearObservations, SmoothingProblem
from solvers.factor_graph.config import SmootherConfig
from solvers.factor_graph.motion_em import fit_motion_psd
from solvers.numerics.block_tridiagonal import block_tridiagonal_selected_inverse


def _band(M: np.ndarray, T: int, n: int):
    D = np.stack([M[k * n:(k + 1) * n, k * n:(k + 1) * n] for k in range(T)])
    B = np.stack([M[k * n:(k + 1) * n, (k + 1) * n:(k + 2) * n] for k in range(T - 1)])
    return D, B


def test_the_selected_inverse_is_the_band_of_the_dense_inverse(rng):
    T, n = 7, 4
    J = rng.standard_normal((3 * T * n, T * n))
    H = J.T @ J
    mask = np.kron(np.abs(np.subtract.outer(np.arange(T), np.arange(T))) <= 1, np.ones((n, n)))
    H = H * mask + 5.0 * np.eye(T * n)
    D, B = _band(H, T, n)
    Sigma, C = block_tridiagonal_selected_inverse(D, B)
    inverse_D, inverse_B = _band(np.linalg.inv(H), T, n)
    np.testing.assert_allclose(Sigma, inverse_D, atol=1e-12)
    np.testing.assert_allclose(C, inverse_B, atol=1e-12)
    with pytest.raises(np.linalg.LinAlgError):
        block_tridiagonal_selected_inverse(D, B, shift=-1e3)


def test_the_m_step_is_the_expected_fit_of_the_posterior(rng):
    """Without covariances it is the fit of the mean; with them, the Monte-Carlo mean of the fit
    of trajectories drawn from that Gaussian."""
    T = 5
    t = np.cumsum(rng.uniform(0.02, 0.05, T))
    mean = rng.standard_normal((T, STATE_SIZE))
    zero = expected_acceleration_psd(t, mean, np.zeros((T, STATE_SIZE, STATE_SIZE)),
                                     np.zeros((T - 1, STATE_SIZE, STATE_SIZE)))
    np.testing.assert_allclose(zero, fitted_acceleration_psd(t, mean[:, :N_JOINTS], mean[:, N_JOINTS:]))
    A = 0.1 * rng.standard_normal((T * STATE_SIZE, T * STATE_SIZE))
    P = A @ A.T + 0.01 * np.eye(T * STATE_SIZE)
    Sigma, C = _band(P, T, STATE_SIZE)
    draws = rng.multivariate_normal(mean.ravel(), P, size=100_000).reshape(-1, T, STATE_SIZE)
    w = np.stack(motion_residual_values(np.moveaxis(draws[:, :-1], -1, 0), np.moveaxis(draws[:, 1:], -1, 0),
                                        np.diff(t)[None, :], np.ones(N_JOINTS)), axis=-1)
    monte_carlo = 0.5 * np.mean(w[..., :N_JOINTS] ** 2 + w[..., N_JOINTS:] ** 2, axis=(0, 1))
    np.testing.assert_allclose(expected_acceleration_psd(t, mean, Sigma, C), monte_carlo, rtol=0.02)
    with pytest.raises(ValueError, match="expected t"):
        expected_acceleration_psd(t, mean[:-1], Sigma, C)


def test_em_recovers_the_density_that_made_the_data_from_a_prior_far_off(rng):
    """Linear-Gaussian data drawn with densities 30-3000x the prior's, every joint's position
    observed with noise: EM finds each joint's density within 25 % (the sampling spread of 1000
    intervals is about 7 %), where the mean's own fit (hard EM) is further off."""
    T = 1000
    truth = np.geomspace(0.5, 50.0, N_JOINTS)
    prior = MotionModel(tuple(truth / rng.uniform(30, 3000, N_JOINTS)))
    made = MotionModel(tuple(truth))
    dts = np.full(T - 1, 1 / 30)
    knots = np.concatenate([[0.0], np.cumsum(dts)])
    x = np.zeros((T, STATE_SIZE))
    for k in range(1, T):
        x[k] = made.transition(dts[k - 1]) @ x[k - 1] + rng.multivariate_normal(
            np.zeros(STATE_SIZE), made.covariance(dts[k - 1]))
    H = np.zeros((N_JOINTS, STATE_SIZE))
    H[:, :N_JOINTS] = np.eye(N_JOINTS)
    std = np.full(N_JOINTS, 0.01)
    obs = LinearObservations(knots, x @ H.T + rng.normal(0, std, (T, N_JOINTS)), H, std)
    P0 = np.diag(np.r_[np.full(N_JOINTS, 1.0), np.full(N_JOINTS, 10.0)])
    sp = SmoothingProblem.linear_problem(knots, prior, obs, np.zeros(STATE_SIZE), P0)
    config = SmootherConfig(motion_psd="em", motion_em_iterations=200, motion_em_tolerance=0.001,
                            relative_tolerance=1e-10, marginals=False)
    fitted, X, diagnostics = fit_motion_psd(sp, np.zeros((T, STATE_SIZE)), config)
    psd = np.asarray(diagnostics["motion_psd"])
    assert diagnostics["em_converged"] and diagnostics["em_iterations"] > 1
    np.testing.assert_allclose(psd, truth, rtol=0.25)
    assert fitted.problem.motion.acceleration_psd == tuple(psd)
    hard = fitted_acceleration_psd(knots, X[:, :N_JOINTS], X[:, N_JOINTS:])
    assert np.max(np.abs(np.log(psd / truth))) < np.max(np.abs(np.log(hard / truth)))


def test_em_keeps_the_density_within_its_range(rng):
    knots = np.arange(40) / 30
    H = np.zeros((N_JOINTS, STATE_SIZE))
    H[:, :N_JOINTS] = np.eye(N_JOINTS)
    y = rng.normal(0, 0.3, (40, N_JOINTS))          # white jumps: far more motion than the prior's
    obs = LinearObservations(knots, y, H, np.full(N_JOINTS, 1e-3))
    sp = SmoothingProblem.linear_problem(knots, MotionModel(), obs, np.zeros(STATE_SIZE), np.eye(STATE_SIZE))
    config = SmootherConfig(motion_psd="em", motion_psd_range=(0.5, 10.0), marginals=False)
    _, _, diagnostics = fit_motion_psd(sp, np.zeros((40, STATE_SIZE)), config)
    assert np.allclose(diagnostics["motion_psd_ratio"], 10.0)
    with pytest.raises(ValueError, match="motion_psd_range"):
        SmootherConfig(motion_psd_range=(2.0, 10.0))
    with pytest.raises(ValueError, match="motion_psd must"):
        SmootherConfig(motion_psd="fitted")  # type: ignore[arg-type]

"""The posture validity v_p as the smoothers' soft prior -log v_p (issue 5): its exact
gradient, its residual rows in the smoothing problem, and its effect on the batch smoother."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.motion import STATE_SIZE
from graphpose.model.problem import problem_for_session
from graphpose.model.smoothing import SmoothingConfig, SmoothingProblem
from graphpose.model.validity import SEAM_BLEND, PostureValidity
from graphpose.sim.simulate import SimulationSettings, simulate_session


@pytest.fixture(scope="module")
def validity():
    return PostureValidity.from_package()


def _postures(rng, n):
    q = rng.uniform(LOWER, UPPER, (n, N_JOINTS))
    # a third across the branch seam (external rotation 60 deg), where two representations blend
    q[: n // 3, 5] = np.deg2rad(-60.0) + rng.uniform(-1.5, 1.5, n // 3) * SEAM_BLEND
    return q


def test_log_validity_gradient_is_casadis_derivative(validity, rng):
    import casadi as ca

    q = ca.MX.sym("q", N_JOINTS)
    _, log_v = validity.casadi_expressions(q)
    reference = ca.Function("g", [q], [log_v, ca.jacobian(log_v, q)])
    Q = _postures(rng, 600)
    log_v, gradient = validity.log_validity_and_gradient(Q)
    ref_value, ref_gradient = (np.array(a) for a in reference(Q.T))
    assert np.allclose(log_v, validity.log_validity(Q), rtol=0, atol=1e-12)
    assert np.allclose(log_v, ref_value.ravel(), rtol=0, atol=1e-10)
    scale = np.maximum(1.0, np.abs(ref_gradient).max())
    assert np.max(np.abs(gradient - ref_gradient.reshape(-1, N_JOINTS))) < 1e-9 * scale
    assert np.all(gradient[:, [0, 1, 2, 7, 8, 9]] == 0.0)      # v_p sees the shoulder and elbow only
    assert validity.log_validity_and_gradient(Q.reshape(2, 300, N_JOINTS))[1].shape == (2, 300, N_JOINTS)


def _short_session(duration=2.0, occlusion=False):
    sim = simulate_session(3, "a", 5, SimulationSettings(duration=duration, occlusion=occlusion))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    return sim, problem


def test_validity_rows_are_minus_log_v_on_every_knot_but_the_last(validity, rng):
    sim, problem = _short_session(1.0)
    plain = SmoothingProblem.from_session(sim.session, problem)
    sp = SmoothingProblem.from_session(sim.session, problem, SmoothingConfig(validity_weight=2.5))
    T = sp.n_knots
    X = np.zeros((T, STATE_SIZE))
    X[:, :N_JOINTS] = _postures(rng, T)
    ev, ev0 = sp.evaluate(X), plain.evaluate(X)
    assert "validity" not in ev0.parts
    assert ev.parts["validity"] == pytest.approx(-2.5 * validity.log_validity(X[:-1, :N_JOINTS]).sum(), rel=1e-12)
    assert ev.cost == pytest.approx(ev0.cost + ev.parts["validity"], rel=1e-12)
    block = ev.binary[-1]
    assert block.value.shape == (T - 1, 1) and np.array_equal(block.interval, np.arange(T - 1))
    assert np.all(block.d_k1 == 0.0)
    # the Jacobian on each knot against central differences of the residual
    h = 1e-6
    for j in range(N_JOINTS):
        step = np.zeros_like(X)
        step[:, j] = h
        numeric = (sp.evaluate(X + step, jacobians=False).binary[-1].value
                   - sp.evaluate(X - step, jacobians=False).binary[-1].value)[:, 0] / (2 * h)
        assert np.allclose(block.jacobian()[:, 0, j], numeric, rtol=1e-5, atol=1e-6)


def test_validity_weight_is_checked():
    for bad in (-1.0, np.inf, np.nan):
        with pytest.raises(ValueError, match="validity_weight"):
            SmoothingConfig(validity_weight=bad)


def test_the_smoother_with_the_prior_moves_toward_valid_postures(validity):
    from solvers.factor_graph.config import SmootherConfig
    from solvers.registry import run_smoother

    # occluded: the elbow is mostly hidden, so the arm's swivel is left to the prior
    sim, problem = _short_session(3.0, occlusion=True)
    runs = {w: run_smoother(sim.session, problem, SmootherConfig(smoothing=SmoothingConfig(validity_weight=w)))
            for w in (0.0, 20.0)}
    invalidity = {w: -validity.log_validity(est.q).mean() for w, est in runs.items()}
    assert invalidity[20.0] < invalidity[0.0]
    assert "validity" in runs[20.0].diagnostics["cost_parts"] and "validity" not in runs[0.0].diagnostics["cost_parts"]


def test_backends_take_the_validity_option():
    from solvers.registry import BACKENDS, BackendOptions

    sim, problem = _short_session(1.0)
    est = BACKENDS["smoother"].run(sim.session, problem, BackendOptions(validity=True))
    assert est.diagnostics["cost_parts"]["validity"] > 0.0
    with pytest.raises(ValueError, match="nlp backend does not use the posture validity"):
        BACKENDS["nlp"].run(sim.session, problem, replace(BackendOptions(), validity=True))
    from solvers.nlp.config import NlpConfig

    with pytest.raises(ValueError, match="does not use the posture validity prior"):
        NlpConfig(smoothing=SmoothingConfig(validity_weight=1.0))


def test_the_fixed_lag_smoother_adds_the_prior(validity):
    from solvers.fixed_lag.config import FixedLagConfig
    from solvers.fixed_lag.smoother import FixedLagSmoother
    from solvers.registry import run_fixed_lag

    sim, problem = _short_session(2.0, occlusion=True)
    with_prior = FixedLagConfig(smoothing=SmoothingConfig(validity_weight=20.0))
    assert FixedLagSmoother.compiled_rows_for(problem, with_prior) is None      # numpy rows: they hold v_p
    with pytest.raises(ValueError, match="validity prior"):
        FixedLagSmoother.compiled_rows_for(problem, replace(with_prior, compile="jit"))
    runs = {w: run_fixed_lag(sim.session, problem, FixedLagConfig(smoothing=SmoothingConfig(validity_weight=w)))
            for w in (0.0, 20.0)}
    assert not np.allclose(runs[0.0].q, runs[20.0].q)
    assert -validity.log_validity(runs[20.0].q).mean() < -validity.log_validity(runs[0.0].q).mean()

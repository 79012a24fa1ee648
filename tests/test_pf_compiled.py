"""The compiled particle-filter functions' Jacobians: the analytic (geometric) ones of the numpy
path, equal to CasADi's automatic differentiation of the same residuals."""

from __future__ import annotations

import numpy as np
import pytest

from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.kinematics import forward_kinematics
from graphpose.model.observations import (
    keypoint_inputs,
    keypoint_jacobian_values,
    keypoint_residual,
    stylus_jacobian_values,
    stylus_residual,
)
from graphpose.model.ops import NUMPY, columns_from_array
from graphpose.model.parameters import measurement_vector
from graphpose.model.problem import problem_for_session
from graphpose.sim.simulate import SimulationSettings, simulate_session
from solvers.numerics.batched import trig_columns
from solvers.pf.compiled import compiled_model
from solvers.pf.filter import ParticleFilter, ParticleFilterConfig
from solvers.pf.reset import IK_DAMPING, IK_STYLUS_WEIGHT

RTOL = 1e-9


@pytest.fixture(scope="module")
def simulated():
    return simulate_session(2, "c", 21, SimulationSettings(duration=2.0))


def _postures(simulated, rng, n):
    """Postures near the truth of a robot sample (moderate orientation errors) and uniform ones."""
    near = simulated.truth.q[len(simulated.truth.q) // 2] + rng.normal(0.0, 0.3, (n, N_JOINTS))
    return np.concatenate([np.clip(near, LOWER, UPPER), rng.uniform(LOWER, UPPER, (n, N_JOINTS))])


def _close(a, b):
    """Equal to ~1e-9 of the Jacobian's scale (entries that are exactly 0 in one need not be in both)."""
    np.testing.assert_allclose(a, b, rtol=RTOL, atol=RTOL * np.max(np.abs(b)))


def _automatic(problem, measurement, pixels, weight, q, qdot):
    """CasADi's automatic differentiation of the shared residuals (graphpose.model.symbolic) at each posture:
    d pose rows / dq, d twist rows / d qdot, d keypoints / dq."""
    import casadi as ca

    from graphpose.model.symbolic import keypoint_residual_function, stylus_residual_function

    stylus = stylus_residual_function(problem.body, problem.stylus)
    keypoints = keypoint_residual_function(problem.body, problem.keypoints)
    qs, qdots = ca.SX.sym("q", N_JOINTS), ca.SX.sym("qdot", N_JOINTS)
    lengths = problem.body.lengths.as_array()
    r = stylus(qs, qdots, lengths, measurement.position, measurement.rotation, measurement.linear_velocity,
               measurement.angular_velocity)
    k = keypoints(qs, lengths, pixels, weight)
    f = ca.Function("jacobians", [qs, qdots], [ca.jacobian(r[0:6], qs), ca.jacobian(r[6:12], qdots),
                                               ca.jacobian(k, qs)])
    out = [f(a, b) for a, b in zip(q, qdot)]
    return [np.array([np.array(o[i]) for o in out]) for i in range(3)]


def test_the_analytic_jacobians_equal_automatic_differentiation_and_numpy(simulated):
    """The scalar Jacobians the compiled manifold and IK steps are traced from, evaluated on numpy:
    equal to the numpy path's (stylus_residual / keypoint_residual with jacobians=True) and to
    CasADi's automatic differentiation of the residuals, to ~1e-9 relative."""
    session = simulated.session
    problem = problem_for_session(session, "fused")
    stylus, keypoints = problem.require_stylus(), problem.require_keypoints()
    rng = np.random.default_rng(11)
    q = _postures(simulated, rng, 12)
    qdot = rng.normal(0.0, 0.5, q.shape)
    measurement = session.robot.measurement(len(session.robot.t) // 2)
    pixels, confidence = session.keypoints.pixels[5].copy(), session.keypoints.confidence[5].copy()
    confidence[1] = 0.0                                   # one keypoint not detected
    observed, weight = keypoint_inputs(keypoints, pixels, confidence)

    kin = forward_kinematics(problem.body, q, jacobians=True)
    rs = stylus_residual(stylus, kin, qdot, measurement, jacobians=True, twist_jacobian=False)
    rk = keypoint_residual(keypoints, kin, pixels, confidence, jacobians=True)
    assert np.all(rk.in_front)
    std = np.asarray(stylus.std)
    d_pose, d_twist = stylus_jacobian_values(
        NUMPY, kin.scalar_frames(), columns_from_array(stylus.T_world_robot.inverse().rotation),
        tuple(rs.value[:, 3 + i] * std[3 + i] for i in range(3)), 1.0 / std)
    d_pose, d_twist = (np.moveaxis(np.array(np.broadcast_arrays(*[x for c in d for x in c])).reshape(
        N_JOINTS, 6, len(q)), -1, 0).swapaxes(1, 2) for d in (d_pose, d_twist))
    rows = keypoint_jacobian_values(NUMPY, kin.scalar_frames(), keypoints.camera.parameters(),
                                    keypoints.landmark_indices, list(weight), keypoints.std_px)
    d_keypoints = np.stack([np.stack(np.broadcast_arrays(*[np.zeros(len(q)) + x for x in row]), -1)
                            for row in rows], axis=1)
    _close(d_pose, rs.jacobians()[0][:, :6])
    _close(d_twist, rs.jacobians()[1][:, 6:])
    _close(d_keypoints, rk.jacobian().reshape(len(q), -1, N_JOINTS))
    assert np.all(d_keypoints[:, 2:4] == 0.0)             # the undetected keypoint's rows

    ad_pose, ad_twist, ad_keypoints = _automatic(problem, measurement, observed.ravel(), weight, q, qdot)
    _close(d_pose, ad_pose)
    _close(d_twist, ad_twist)
    _close(d_keypoints, ad_keypoints)


@pytest.mark.needs_compiler
def test_the_compiled_ik_jacobians_equal_automatic_differentiation_and_numpy(simulated):
    """The compiled IK step's Jacobians (the same expressions as the manifold step's pose rows)
    against the numpy path's and CasADi's automatic differentiation at random postures."""
    session = simulated.session
    problem = problem_for_session(session, "fused")
    stylus, keypoints = problem.require_stylus(), problem.require_keypoints()
    model = compiled_model(keypoints.landmark_indices)
    pf = ParticleFilter(problem, ParticleFilterConfig.recommended(n_particles=20), np.random.default_rng(0), 0.0)
    assert model is not None and pf.fast is model
    rng = np.random.default_rng(12)
    q = _postures(simulated, rng, 12)
    measurement = session.robot.measurement(len(session.robot.t) // 2)
    pixels, confidence = session.keypoints.pixels[5].copy(), session.keypoints.confidence[5].copy()
    confidence[3] = 0.0
    observed, weight = keypoint_inputs(keypoints, pixels, confidence)
    scales = np.array([IK_STYLUS_WEIGHT, 30.0, IK_DAMPING])
    trig = np.concatenate([np.cos(q), np.sin(q)], axis=1)
    _, _, J_pose, J_k = model.ik_step(q, trig, pf._body, pf._robot, measurement_vector(measurement), pf._camera,
                                      np.ascontiguousarray(observed.ravel()), weight, scales)
    kin = forward_kinematics(problem.body, q, jacobians=True)
    rs = stylus_residual(stylus, kin, np.zeros_like(q), measurement, jacobians=True, twist_jacobian=False)
    rk = keypoint_residual(keypoints, kin, pixels, confidence, jacobians=True)
    _close(J_pose, rs.jacobians()[0][:, :6])
    _close(J_k, rk.jacobian().reshape(len(q), -1, N_JOINTS))
    ad_pose, _, ad_keypoints = _automatic(problem, measurement, observed.ravel(), weight, q, np.zeros_like(q))
    _close(J_pose, ad_pose)
    _close(J_k, ad_keypoints)


def _libraries(functions):
    """The same functions compiled with and without the SIMD loop."""
    from solvers.numerics.codegen import compile_cached, compiler
    from solvers.pf.compiled import CompiledModel, library_source

    cc = compiler()
    assert cc is not None, "needs_compiler: the marker skips this test without a C compiler"
    return tuple(CompiledModel(compile_cached(library_source(functions, vectorise), cc), functions)
                 for vectorise in (True, False))


@pytest.mark.needs_compiler
def test_the_simd_loop_gives_the_scalar_functions_results(simulated):
    """Every compiled function, on a batch that is not a multiple of the SIMD width (the rest
    goes through the scalar code), in both memory orders: the vector lanes give the scalar
    code's results to round-off (fused multiply-adds may be placed differently)."""
    pytest.importorskip("casadi")
    from solvers.pf.compiled import traced_functions

    session = simulated.session
    problem = problem_for_session(session, "fused")
    keypoints = problem.require_keypoints()
    vector, scalar = _libraries(traced_functions(keypoints.landmark_indices))
    pf = ParticleFilter(problem, ParticleFilterConfig.recommended(n_particles=13), np.random.default_rng(1), 0.0)
    pf.x[:, N_JOINTS:] = np.random.default_rng(2).normal(0.0, 0.5, (13, N_JOINTS))
    m = measurement_vector(session.robot.measurement(10))
    observed, weight = keypoint_inputs(keypoints, session.keypoints.pixels[5], session.keypoints.confidence[5])
    pixels = np.ascontiguousarray(observed.ravel())
    scales = np.array([IK_STYLUS_WEIGHT, 30.0, IK_DAMPING])
    for x in (pf.x, np.ascontiguousarray(pf.x)):
        trig = trig_columns(x[:, :N_JOINTS], pf.config.precision == "float32")
        q = x[:, :N_JOINTS]
        got, expected = ([model.stylus_sum_of_squares(trig, x, pf._body, pf._robot, m),
                          model.keypoint_sum_of_squares(trig, pf._body, pf._camera, pixels, weight),
                          *model.project(trig, x, pf._body, pf._robot, m),
                          *model.ik_step(q, trig, pf._body, pf._robot, m, pf._camera, pixels, weight, scales)[1:]]
                         for model in (vector, scalar))
        for a, b in zip(got, expected):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(b)))
        # the IK's new postures: a damped solve from random starts amplifies round-off
        a = vector.ik_step(q, trig, pf._body, pf._robot, m, pf._camera, pixels, weight, scales)[0]
        b = scalar.ik_step(q, trig, pf._body, pf._robot, m, pf._camera, pixels, weight, scales)[0]
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-8)


@pytest.mark.needs_compiler
def test_the_simd_rewriting_keeps_c_semantics_nan_included():
    """Selects, comparisons, logic, fmin / fmax and the libm functions, lane by lane, equal the
    scalar C bit for bit, NaN and infinities included; a construct the rewriting does not know
    leaves the library scalar."""
    ca = pytest.importorskip("casadi")
    from solvers.numerics.batched import NotVectorisable, vector_expression
    from solvers.pf.compiled import library_source

    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    outputs = [ca.if_else(x < y, x, y), ca.if_else(x, y, 2.0), ca.fmax(x, y), ca.fmin(x, y), ca.fmax(x, 1e-300),
               x <= y, x == y, x != y, ca.logic_not(x), ca.logic_and(x, y), ca.logic_or(x, y),
               ca.atan2(x, y), ca.sqrt(x), ca.sin(x), ca.cos(y), -x, x / y, x * x]
    f = ca.Function("gp_test_semantics", [x, y], [ca.vertcat(*outputs)])
    libraries = _libraries([f])
    values = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 1.0, -2.5, 1e-300, 3.0])
    grid = np.array([(a, b) for a in values for b in values])
    results = []
    for model in libraries:
        out = np.empty((len(grid), len(outputs)))
        model.call("gp_test_semantics", len(grid), [(grid, 0), (grid, 1)], [(out, 0)])
        results.append(out)
    vector, scalar = results
    same = (vector == scalar) | (np.isnan(vector) & np.isnan(scalar))
    assert np.all(same), grid[~np.all(same, axis=1)]
    assert "gp_vec" in library_source([f], True) and "gp_vec" not in library_source([f], False)
    with pytest.raises(NotVectorisable):
        vector_expression("erfinv(a1)")


@pytest.mark.needs_compiler
def test_the_loops_trig_gives_the_given_cosines_and_sines_results(simulated):
    """The compiled loops computing the joint angles' cosines and sines themselves (``trig=None``:
    libm per particle, glibc's vector functions over the SIMD lanes) give the results of the
    cosines and sines numpy computes (``solvers.numerics.batched.trig_columns``) to round-off, on a batch that is
    not a multiple of the SIMD width, in both memory orders, with and without libmvec; in
    float32 (``single``), those of numpy's float32 trig to float32 round-off."""
    pytest.importorskip("casadi")
    from solvers.numerics.codegen import compile_cached, compiler
    from solvers.pf.compiled import CompiledModel, library_source, traced_functions

    cc = compiler()
    assert cc is not None, "needs_compiler: the marker skips this test without a C compiler"
    session = simulated.session
    problem = problem_for_session(session, "fused")
    keypoints = problem.require_keypoints()
    functions = traced_functions(keypoints.landmark_indices)
    models = [CompiledModel(compile_cached(library_source(functions, True, False), cc), functions)]
    try:
        models.append(CompiledModel(compile_cached(library_source(functions, True, True), cc, ("-lmvec",)), functions))
    except Exception:            # no libmvec here: libm per lane only
        pass
    n = 21
    pf = ParticleFilter(problem, ParticleFilterConfig.recommended(n_particles=n), np.random.default_rng(1), 0.0)
    pf.x[:, N_JOINTS:] = np.random.default_rng(2).normal(0.0, 0.5, (n, N_JOINTS))
    m = measurement_vector(session.robot.measurement(10))
    observed, weight = keypoint_inputs(keypoints, session.keypoints.pixels[5], session.keypoints.confidence[5])
    pixels = np.ascontiguousarray(observed.ravel())
    scales = np.array([IK_STYLUS_WEIGHT, 30.0, IK_DAMPING])
    for model in models:
        for x in (pf.x, np.ascontiguousarray(pf.x)):
            q = x[:, :N_JOINTS]
            for single, rtol in ((False, 1e-12), (True, 1e-5)):
                qs = q.astype(np.float32) if single else q
                trig = np.concatenate([np.cos(qs), np.sin(qs)], axis=1).astype(float)
                got, expected = ([model.stylus_sum_of_squares(t, x, pf._body, pf._robot, m, single),
                                  model.keypoint_sum_of_squares(t, pf._body, pf._camera, pixels, weight, q=x,
                                                                single=single),
                                  *model.project(t, x, pf._body, pf._robot, m, single)]
                                 for t in (None, trig))
                for a, b in zip(got, expected):
                    np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * np.max(np.abs(b)))
            trig = trig_columns(x[:, :N_JOINTS], pf.config.precision == "float32")
            got, expected = (model.ik_step(q, t, pf._body, pf._robot, m, pf._camera, pixels, weight, scales)
                             for t in (None, trig))
            # the step solves a damped system, which amplifies the vector trig's last-ulp
            # differences (libmvec's are within 4 ulp): 7.5e-8 rad seen on an AVX2 machine
            np.testing.assert_allclose(got[0], expected[0], rtol=0, atol=1e-6)
            for a, b in zip(got[1:], expected[1:]):
                np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(b)))

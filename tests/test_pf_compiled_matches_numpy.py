"""The particle filter's compiled path (solvers/pf/compiled.py) against numpy: the same estimates
to round-off, numpy where the compiled functions are missing, the shared residuals, the inverse
kinematics step, and the prediction, resampling and float32 normals bit for bit (or to a few ulp)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.kinematics import forward_kinematics
from graphpose.model.observations import keypoint_inputs, keypoint_residual, stylus_residual
from graphpose.model.parameters import measurement_vector
from graphpose.model.problem import problem_for_session
from solvers.numerics.batched import trig_columns
from solvers.numerics.normals import Float32Normals
from solvers.numerics.resampling import SCHEMES
from solvers.pf.compiled import compiled_model
from solvers.pf.filter import ParticleFilter, ParticleFilterConfig, run_particle_filter


@pytest.mark.parametrize("mode", ["fused", "robot", "camera"])
@pytest.mark.parametrize("make", [lambda: ParticleFilterConfig(n_particles=200),
                                  lambda: ParticleFilterConfig.recommended(n_particles=200)],
                         ids=["bootstrap", "manifold"])
@pytest.mark.needs_compiler
def test_the_compiled_path_gives_the_numpy_filter(session, mode, make):
    """Same seed, same model: the compiled C and numpy give the same estimates to round-off."""
    problem = problem_for_session(session, mode)
    config = make()
    assert compiled_model(problem.require_keypoints().landmark_indices) is not None
    assert ParticleFilter(problem, config, np.random.default_rng(0), 0.0).fast is not None
    a = run_particle_filter(session, problem, dataclasses.replace(config, compiled=False), 4)
    b = run_particle_filter(session, problem, dataclasses.replace(config, compiled=True), 4)
    # Round-off differences can, rarely, flip one resampling draw, after which the two runs are
    # different samples of the same filter (here that happened after 173 of 178 frames): the
    # first quarter must agree to round-off.
    first = len(a.t) // 4
    np.testing.assert_allclose(b.q[:first], a.q[:first], rtol=0, atol=1e-9)
    assert a.q_std is not None and b.q_std is not None
    np.testing.assert_allclose(b.q_std[:first], a.q_std[:first], rtol=0, atol=1e-9)


def test_without_the_compiled_functions_the_filter_runs_numpy(session, monkeypatch):
    """Where CasADi or a C compiler is missing (compiled_model gives None) the filter falls back
    to numpy: the estimates of ``compiled=False``, bit for bit."""
    import solvers.pf.filter as pf_module

    problem = problem_for_session(session, "fused")
    config = ParticleFilterConfig.recommended(n_particles=100)
    plain = run_particle_filter(session, problem, dataclasses.replace(config, compiled=False), 4)
    monkeypatch.setattr(pf_module, "compiled_model", lambda landmark_indices: None)
    assert ParticleFilter(problem, ParticleFilterConfig(), np.random.default_rng(0), 0.0).fast is None
    fallback = run_particle_filter(session, problem, dataclasses.replace(config, compiled=True), 4)
    assert fallback.q_std is not None and plain.q_std is not None
    assert np.array_equal(fallback.q, plain.q) and np.array_equal(fallback.q_std, plain.q_std)


@pytest.mark.needs_compiler
def test_the_compiled_functions_match_the_shared_residuals(session):
    model = compiled_model(problem_for_session(session, "fused").require_keypoints().landmark_indices)
    assert model is not None
    problem = problem_for_session(session, "fused")
    pf = ParticleFilter(problem, ParticleFilterConfig.recommended(n_particles=300), np.random.default_rng(3), 0.0)
    pf.x[:, N_JOINTS:] = np.random.default_rng(4).normal(0.0, 0.5, (300, N_JOINTS))
    trig = trig_columns(pf.x[:, :N_JOINTS])
    measurement = session.robot.measurement(10)
    kin = forward_kinematics(problem.body, pf.x[:, :N_JOINTS])
    r = stylus_residual(problem.require_stylus(), kin, pf.x[:, N_JOINTS:], measurement).value
    ss = model.stylus_sum_of_squares(trig, pf.x, pf._body, pf._robot, measurement_vector(measurement))
    np.testing.assert_allclose(ss, np.sum(r * r, axis=1), rtol=1e-12)
    pixels, confidence = session.keypoints.pixels[5], session.keypoints.confidence[5]
    k = keypoint_residual(problem.require_keypoints(), kin, pixels, confidence).value
    observed, weight = keypoint_inputs(problem.require_keypoints(), pixels, confidence)
    kss = model.keypoint_sum_of_squares(trig, pf._body, pf._camera, np.ascontiguousarray(observed.ravel()),
                                        weight)
    np.testing.assert_allclose(kss, np.sum(k * k, axis=(1, 2)), rtol=1e-12)
    # the manifold step, in both memory orders
    x_numpy = ParticleFilter(problem, dataclasses.replace(pf.config, compiled=False), np.random.default_rng(0), 0.0)
    x_numpy.x, x_numpy.projected = pf.x.copy(), True
    left = x_numpy._project(measurement)
    for x in (pf.x, np.ascontiguousarray(pf.x)):
        x_new, squares = model.project(trig, x, pf._body, pf._robot, measurement_vector(measurement))
        np.testing.assert_allclose(x_new, x_numpy.x, rtol=0, atol=1e-10)
        np.testing.assert_allclose(squares, left, rtol=1e-6, atol=1e-12)


@pytest.mark.needs_compiler
def test_the_compiled_ik_step_matches_numpy(session):
    from graphpose.model.inverse_kinematics import ik_step
    from solvers.pf.reset import IK_DAMPING, IK_STYLUS_WEIGHT

    problem = problem_for_session(session, "fused")
    model = compiled_model(problem.require_keypoints().landmark_indices)
    pf = ParticleFilter(problem, ParticleFilterConfig.recommended(n_particles=20), np.random.default_rng(0), 0.0)
    assert model is not None and pf.fast is not None
    q = np.random.default_rng(5).uniform(LOWER, UPPER, (16, N_JOINTS))
    measurement = session.robot.measurement(10)
    pixels, confidence = session.keypoints.pixels[5].copy(), session.keypoints.confidence[5].copy()
    confidence[2] = 0.0                                   # one keypoint not detected
    scales = np.array([IK_STYLUS_WEIGHT, 30.0, IK_DAMPING])
    expected = ik_step(problem, q, measurement, pixels, confidence, scales)
    observed, weight = keypoint_inputs(problem.require_keypoints(), pixels, confidence)
    trig = np.concatenate([np.cos(q), np.sin(q)], axis=1)
    got = model.ik_step(q, trig, pf._body, pf._robot, measurement_vector(measurement), pf._camera,
                        np.ascontiguousarray(observed.ravel()), weight, scales)
    for a, b in zip(got, expected):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)     # a damped solve from random starts: round-off
    # the step lowers the cost it measures (damped Gauss-Newton from these starts)
    after = ik_step(problem, expected[0], measurement, pixels, confidence, scales)[1]
    assert np.median(after / expected[1]) < 0.9


def _compiled_and_numpy(problem, config):
    """The same filter twice from the same seed, compiled and numpy; in float32 both draw with
    numpy's Box-Muller (the compiled one has its own test)."""
    fast = ParticleFilter(problem, config, np.random.default_rng(3), 0.0)
    assert fast.fast is not None, "the compiled path did not build"
    slow = ParticleFilter(problem, dataclasses.replace(config, compiled=False), np.random.default_rng(3), 0.0)
    if config.precision == "float32":
        assert isinstance(fast.normals, Float32Normals)
        fast.normals.model = None
    return fast, slow


@pytest.mark.needs_compiler
@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("make", [ParticleFilterConfig, ParticleFilterConfig.recommended],
                         ids=["bootstrap", "manifold"])
def test_the_compiled_prediction_is_bit_identical_to_numpys(session, precision, make):
    """The compiled prediction (motion model and, for the manifold proposal, the clip to the
    limits, in one C loop without fused multiply-adds) gives numpy's states bit for bit, NaN,
    infinities and signed zeros included, from the same random stream (left in the same state),
    in one chunk and several (PREDICT_CHUNK)."""
    from solvers.pf.filter import PREDICT_CHUNK

    problem = problem_for_session(session, "fused")
    for n in (13, PREDICT_CHUNK + 5):
        fast, slow = _compiled_and_numpy(problem, dataclasses.replace(make(n_particles=n), precision=precision))
        x0 = np.random.default_rng(5).normal(0.0, 2.0, (n, 2 * N_JOINTS))
        x0[0, 0], x0[1, 3], x0[2, 11], x0[3, 4], x0[4, 1] = np.nan, -0.0, np.inf, -np.inf, LOWER[1]
        fast.x, slow.x = x0, x0
        for t in (0.004, 0.011, 0.0305):
            fast.predict(t)
            slow.predict(t)
            _assert_same_states(fast, slow)
        assert fast.rng.random() == slow.rng.random()


def _assert_same_states(fast, slow) -> None:
    """The compiled filter's states are numpy's bit for bit (NaN, infinities and signed zeros
    included) and stay in the particles' column-major order."""
    assert fast.x.flags.f_contiguous
    assert np.array_equal(fast.x, slow.x, equal_nan=True)
    assert np.array_equal(np.signbit(fast.x), np.signbit(slow.x))


@pytest.mark.needs_compiler
@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("kernel", ["preserve", "scaled"])
def test_the_compiled_resampling_with_roughening_is_bit_identical_to_numpys(session, precision, kernel):
    """Resampling with Gordon's roughening, the scaled fraction or the spread-preserving kernel
    and the clip, in one compiled pass: numpy's states bit for bit from the same draws (NaN and
    infinities included; the random stream left in the same state)."""
    problem = problem_for_session(session, "fused")
    n = 301
    config = dataclasses.replace(ParticleFilterConfig.recommended(n_particles=n), precision=precision,
                                 unobserved_kernel=kernel, roughening_unobserved=0.3)
    fast, slow = _compiled_and_numpy(problem, config)
    x0 = np.random.default_rng(5).normal(0.0, 2.0, (n, 2 * N_JOINTS))
    x0[:, 7] = -0.0
    x0[0, 15], x0[1, 16] = np.nan, np.inf
    w = np.random.default_rng(6).random(n)
    w /= w.sum()
    for weight in (np.array([1.0, 0.0, 1.0, 0.0, 1.0]), np.ones(5)):
        for pf in (fast, slow):
            pf.x = x0
            pf._note_detections(weight)
            with np.errstate(invalid="ignore"):          # the infinite coordinate's moments and range
                pf._resample(w)
        _assert_same_states(fast, slow)
        assert fast.rng.random() == slow.rng.random()


@pytest.mark.needs_compiler
def test_the_compiled_systematic_resampling_is_the_shared_one(session):
    """The compiled systematic resampling (one merge): solvers.numerics.resampling.systematic's
    ancestors from the same draw."""
    rng = np.random.default_rng(8)
    rng.uniform(size=(200, N_JOINTS))      # the weights drawn after the limit check's postures, as ever
    model = compiled_model(problem_for_session(session, "fused").require_keypoints().landmark_indices)
    assert model is not None
    for n in (1, 2, 7, 500, 5001):
        for trial in range(10):
            w = rng.random(n) ** rng.integers(1, 30)
            w[rng.random(n) < 0.3 * (trial % 2)] = 0.0
            w[0] += 1e-300 if not w.sum() else 0.0
            w /= w.sum()
            expected = SCHEMES["systematic"](w, np.random.default_rng(trial))
            np.testing.assert_array_equal(model.systematic(w, np.random.default_rng(trial).random()), expected)


@pytest.mark.needs_compiler
def test_the_compiled_float32_normals_are_numpys_to_a_few_ulp(session):
    """Float32Normals.fill with the compiled transform (precision="float32" on the compiled path):
    the same uniforms, numpy's float32 Box-Muller to a few float32 ulp (glibc's vector log / cos /
    sin against numpy's), the random stream left in the same state, odd sizes included."""
    model = compiled_model(problem_for_session(session, "fused").require_keypoints().landmark_indices)
    assert model is not None
    for shape in ((1, 1), (3, 5), (10, 4097)):
        a, b = np.empty(shape), np.empty(shape)
        slow, fast = Float32Normals(np.random.default_rng(1)), Float32Normals(np.random.default_rng(1), model)
        slow.fill(a)
        fast.fill(b)
        assert a.dtype == b.dtype == np.float64 and np.all(np.isfinite(b))
        ulp = np.abs(a.astype(np.float32).view(np.int32).astype(np.int64)
                     - b.astype(np.float32).view(np.int32).astype(np.int64))
        assert ulp.max() <= 8, ulp.max()
        np.testing.assert_array_equal(b, b.astype(np.float32))        # float32 values
        assert slow.rng.random() == fast.rng.random()

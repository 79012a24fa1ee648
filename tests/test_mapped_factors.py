"""The batch smoother's compiled observation rows (solvers/mapped_factors.py).

- the compiled robot and keypoint rows give the numpy evaluation's residuals, Jacobians and
  cost parts (a missing keypoint, a frame below the confidence threshold, robust weights, a
  segment of the problem, the detections moved as the keypoint offsets correct them);
- segments evaluated one after the other keep their own rows (shared buffers), also where a
  segment has no robot samples;
- the smoother reaches the same estimate, iterations and deviations with and without them;
- without CasADi, ``auto`` falls back to numpy;
- a misnamed ``compile`` is refused.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from graphpose.model.problem import problem_for_session
from graphpose.model.smoothing import SmoothingConfig, SmoothingProblem, initial_trajectory
from graphpose.sim.simulate import SimulationSettings, simulate_session
from solvers.factor_graph.config import SmootherConfig
from solvers.numerics.mapped_factors import CompiledObservationRows, mapped_size
from solvers.pf.filter import ParticleFilterConfig, run_particle_filter
from solvers.registry import run_smoother


@pytest.fixture(scope="module")
def fused():
    sim = simulate_session(2, "b", 5, SimulationSettings(duration=3.0))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    rows = CompiledObservationRows.for_problem(problem, "auto")
    if rows is None:
        pytest.skip("no C compiler: the compiled rows are not available")
    sp = SmoothingProblem.from_session(sim.session, problem, SmoothingConfig(robust="cauchy", robust_scale=1.0))
    assert sp.pixels is not None and sp.confidence is not None
    pixels, confidence = sp.pixels.copy(), sp.confidence.copy()
    pixels[6, 1] = np.nan                                  # not detected
    confidence[9, 3] = 0.1                                 # below the threshold: weight 0
    sp = replace(sp, pixels=pixels, confidence=confidence)
    X = initial_trajectory(sp.knots, sim.truth.t, sim.truth.q + np.deg2rad(4.0))
    return sim, problem, sp, rows, X


def _assert_same_evaluation(plain, compiled, X):
    for jacobians in (True, False):
        a, b = plain.evaluate(X, jacobians), compiled.evaluate(X, jacobians)
        assert a.parts.keys() == b.parts.keys()
        for key in a.parts:
            assert b.parts[key] == pytest.approx(a.parts[key], rel=1e-10, abs=1e-12), key
        assert len(a.binary) == len(b.binary)
        for p, q in zip(a.binary, b.binary):
            np.testing.assert_array_equal(p.interval, q.interval)
            scale = max(1.0, np.abs(p.value).max())
            np.testing.assert_allclose(q.value, p.value, rtol=0, atol=1e-10 * scale)
            assert (p.d_k is None) == (q.d_k is None) == (not jacobians)
            if jacobians:
                for dp, dq in ((p.d_k, q.d_k), (p.d_k1, q.d_k1)):
                    np.testing.assert_allclose(dq, dp, rtol=0, atol=1e-10 * max(1.0, np.abs(dp).max()))


def test_compiled_rows_equal_the_numpy_evaluation(fused):
    _, _, sp, rows, X = fused
    compiled = replace(sp, observation_rows=rows)
    assert np.isnan(sp.pixels).any() and (sp.confidence < sp.problem.keypoints.confidence_threshold).any()
    _assert_same_evaluation(sp, compiled, X)
    # a segment carries them (the smoother evaluates long sessions segment by segment) ...
    part = compiled.segment(20, 60)
    assert part.observation_rows is rows
    _assert_same_evaluation(sp.segment(20, 60), part, X[20:60])
    # ... and so do the detections corrected by the keypoint offsets (moved every LM step)
    from graphpose.model.keypoint_offsets import corrected

    b = np.linspace(-0.01, 0.012, 10)
    moved = corrected(compiled, X, b)
    assert moved.observation_rows is rows
    _assert_same_evaluation(corrected(sp, X, b), moved, X)


def test_the_smoother_reaches_the_same_estimate_with_the_compiled_rows(fused):
    sim, problem, _, _, _ = fused
    config = SmootherConfig(keypoint_offset_std_m=0.009)
    # one start for both (the smoothers' warm-start filter)
    initial = run_particle_filter(sim.session, problem, ParticleFilterConfig.warm_start(), 0)
    a = run_smoother(sim.session, problem, replace(config, compile="none"), 0, initial=initial)
    b = run_smoother(sim.session, problem, replace(config, compile="auto"), 0, initial=initial)
    assert a.diagnostics["iterations"] == b.diagnostics["iterations"] > 1
    assert b.diagnostics["final_cost"] == pytest.approx(a.diagnostics["final_cost"], rel=1e-9)
    np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-8)
    assert a.q_std is not None and b.q_std is not None
    np.testing.assert_allclose(b.q_std, a.q_std, rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(b.diagnostics["keypoint_offsets_m"], a.diagnostics["keypoint_offsets_m"],
                               rtol=0, atol=1e-9)


def test_segments_evaluated_one_after_the_other_keep_their_own_rows_also_in_a_robot_gap(fused):
    """Segments of one size share the mapped functions' buffers: each evaluation keeps its own
    rows (the merged evaluation equals the numpy one); a segment without robot samples (a gap
    in the robot's stream) or without frames is evaluated too."""
    from graphpose.model.observations import StylusMeasurement
    from graphpose.model.smoothing import Attachment
    from solvers.factor_graph.segments import Segments

    _, _, sp, rows, X = fused
    att = sp.robot_attachment
    keep = (att.interval < 30) | (att.interval >= 60)                  # no robot samples on knots 30-59
    gap = replace(sp, robot=StylusMeasurement(*(f[keep] for f in sp.robot)),
                  robot_attachment=Attachment(att.interval[keep], att.lam[keep], att.psi[keep]))
    plain, compiled = Segments(gap, 21), Segments(replace(gap, observation_rows=rows), 21)
    assert any(p.robot_attachment is not None and len(p.robot_attachment.interval) == 0 for p in compiled.parts)
    a, b = plain.merge(plain.evaluate(X)), compiled.merge(compiled.evaluate(X))
    assert b.cost == pytest.approx(a.cost, rel=1e-10)
    for p, q in zip(a.binary, b.binary):
        np.testing.assert_allclose(q.value, p.value, rtol=0, atol=1e-10 * max(1.0, np.abs(p.value).max()))
        assert q.d_k1 is not None and p.d_k1 is not None
        np.testing.assert_allclose(q.d_k1, p.d_k1, rtol=0, atol=1e-10 * max(1.0, np.abs(p.d_k1).max()))


def test_without_casadi_auto_falls_back_to_numpy_and_jit_says_what_is_missing(fused, monkeypatch):
    import sys

    _, problem, _, _, _ = fused
    monkeypatch.setitem(sys.modules, "casadi", None)          # import casadi then raises ImportError
    assert CompiledObservationRows.for_problem(problem, "auto") is None
    with pytest.raises(ImportError, match="CasADi"):
        CompiledObservationRows.for_problem(problem, "jit")


def test_a_misnamed_compile_is_refused():
    with pytest.raises(ValueError, match="compile must be"):
        SmootherConfig(compile="yes")   # pyright: ignore[reportArgumentType]  (deliberately invalid)


def test_mapped_sizes_double_and_a_larger_map_gives_the_same_rows(fused, rng):
    """Few mapped sizes (doubling, then multiples of 512); factors evaluated in a larger map (the
    padding rows ignored) give the same values and Jacobians bit for bit."""
    assert [mapped_size(n) for n in (1, 32, 33, 100, 300, 4096, 4097, 10000)] == \
        [32, 32, 64, 128, 512, 4096, 4608, 10240]
    factors = fused[3].factors
    for name in ("motion", "robot"):
        f = factors.types.residual[name]
        width = {n: f.size1_in(i) * f.size2_in(i) for i, n in enumerate(f.name_in())}
        xa, xb = rng.normal(0, 0.3, (70, width["xa"])), rng.normal(0, 0.3, (70, width["xb"]))
        data = rng.uniform(0.1, 1.0, (70, width["data"]))
        small = [a.copy() for a in factors.run(name, xa[:5], xb[:5], data[:5])]
        large = [a.copy() for a in factors.run(name, xa, xb, data)]       # mapped over 128
        assert (name, 32) in factors._mapped and (name, 128) in factors._mapped
        for a, b in zip(small, large):
            assert np.array_equal(a, b[:5])

"""The fixed-lag smoother's window rows (solvers/fixed_lag/window_rows.py): the window linearised
in one batch equals factor by factor, the compiled rows equal the numpy evaluation (also with
the keypoint offsets' columns), and the square-root form keeps the normal equations, the cost
and the estimates of the full rows."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from graphpose.model.smoothing import SmoothingProblem
from solvers.fixed_lag.config import FixedLagConfig
from solvers.registry import replay_fixed_lag as replay


@pytest.mark.parametrize("compile", ["none", "auto"])
def test_window_linearised_in_one_batch_equals_factor_by_factor(monkeypatch, compile):
    """Every window interval whose knots moved is linearised in one batched evaluation per
    update (numpy, or the compiled rows); the estimates equal those of one numpy evaluation per
    factor callback."""
    import solvers.fixed_lag.window_rows as window_rows
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import SimulationSettings, simulate_session

    sim = simulate_session(4, "a", 2, SimulationSettings(duration=1.5))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    config = FixedLagConfig(lag_s=0.3, warmup_s=0.2, relinearize_threshold=0.005, compile=compile)
    batched, batched_f = replay(sim.session, problem, config)
    d = batched.diagnostics
    if compile == "auto" and not d["compiled"]:
        pytest.skip("no C compiler or CasADi: the compiled rows are not available")
    assert d["compiled"] == (compile != "none")
    assert d["batched_evaluations"] <= d["updates"] + 1
    assert d["interval_linearisations"] > 2 * d["batched_evaluations"]   # several intervals per evaluation
    original = window_rows.IntervalFactor.__init__
    monkeypatch.setattr(window_rows.IntervalFactor, "__init__",
                        lambda self, sp, k, window=None, data=None, square_root=False, offsets=None, scale=None:
                        original(self, sp, k, None, None, square_root, offsets, scale))
    single, single_f = replay(sim.session, problem, config)
    assert single.diagnostics["batched_evaluations"] == 0
    # Compiled: the same scalar definitions, so round-off apart (rows agree to ~1e-12 relative).
    tolerance = 1e-9 if compile == "none" else 1e-8
    assert np.max(np.abs(batched.q - single.q)) < tolerance
    assert np.max(np.abs(batched_f.q - single_f.q)) < tolerance


def _interval_data(sp, pixels_per_metre=None):
    """The traced types' data of one interval's problem (which they cover here)."""
    from solvers.numerics.interval_rows import IntervalData

    data = IntervalData.of(sp, pixels_per_metre)
    assert data is not None
    return data


def test_compiled_rows_equal_the_numpy_evaluation():
    """The compiled rows of several intervals (robot samples, a keypoint frame with a missing
    keypoint, joints past their limits) equal the numpy evaluation's, interval by interval."""
    from graphpose.model.problem import problem_for_session
    from graphpose.model.smoothing import SmoothingConfig, initial_trajectory
    from graphpose.sim.simulate import SimulationSettings, simulate_session
    from solvers.fixed_lag.window_rows import linearise_interval
    from solvers.numerics.interval_rows import CompiledRows

    sim = simulate_session(4, "a", 2, SimulationSettings(duration=1.0))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    sp = SmoothingProblem.from_session(sim.session, problem, SmoothingConfig(robust="cauchy", robust_scale=1.0))
    assert sp.pixels is not None
    pixels = sp.pixels.copy()
    pixels[6, 1] = np.nan
    object.__setattr__(sp, "pixels", pixels)
    rows = CompiledRows(problem, sp.config, "auto")
    if not rows.compiled:
        pytest.skip("no C compiler: the compiled rows are not available")
    X = initial_trajectory(sp.knots, sim.truth.t, sim.truth.q)
    X[7, :3] += 3.0                                            # past the upper limits
    knots = range(3, 10)
    segments = [sp.segment(k, k + 2) for k in knots]
    assert any(np.isnan(s.pixels).any() for s in segments if s.pixels is not None)
    out = rows.linearise(X[3:10], X[4:11], [_interval_data(s) for s in segments])
    for s, k, (H0, H1, error) in zip(segments, knots, out):
        R0, R1, r = linearise_interval(s, X[k:k + 2])
        scale = max(np.abs(R0).max(), np.abs(R1).max())
        assert H0.shape == R0.shape and H1.shape == R1.shape and error.shape == r.shape
        assert np.allclose(H0, R0, rtol=0, atol=1e-10 * scale) and np.allclose(H1, R1, rtol=0, atol=1e-10 * scale)
        assert np.allclose(error, r, rtol=0, atol=1e-10 * max(1.0, np.abs(r).max()))
    # In square-root form (the Gram matrices of the same rows, with and without a knot past its
    # limits in the batch): the same normal equations and squared error.
    for first in (3, 12):
        batch = range(first, first + 6)
        segments = [sp.segment(k, k + 2) for k in batch]
        out = rows.linearise(X[first:first + 6], X[first + 1:first + 7], [_interval_data(s) for s in segments], True)
        for s, k, (H0, H1, error) in zip(segments, batch, out):
            R0, R1, r = linearise_interval(s, X[k:k + 2])
            A, B = np.concatenate([R0, R1, r[:, None]], axis=1), np.concatenate([H0, H1, error[:, None]], axis=1)
            assert B.shape == (41, 41)
            assert np.allclose(B.T @ B, A.T @ A, rtol=0, atol=1e-9 * np.abs(A.T @ A).max())


def test_square_root_form_keeps_the_normal_equations_and_the_cost(rng):
    """An interval's linearisation in 41 rows (QR, or Cholesky of its Gram matrix, with QR where
    that matrix is singular) has the same normal equations and the same squared error."""
    from solvers.numerics.square_root import square_root_form, square_root_of_gram

    cases = [(rng.normal(size=(m, 20)), rng.normal(size=(m, 20)), rng.normal(size=m)) for m in (120, 30)]
    H0, H1, e = cases[0]
    cases.append((H0, H1, np.concatenate([H0, H1], axis=1) @ rng.normal(size=40)))   # exact fit: singular Gram
    H1 = cases[0][1].copy()
    H1[:, [3, 17]] = 0.0                       # columns no row touches (a keypoint's offsets, unseen)
    cases.append((cases[0][0], H1, cases[0][2]))
    grams = []
    for H0, H1, e in cases:
        A = np.concatenate([H0, H1, e[:, None]], axis=1)
        grams.append(A.T @ A)
    results = [square_root_form(*c) for c in cases]
    results_gram = square_root_of_gram(np.stack(grams), lambda i: cases[i], [slice(0, 20), slice(20, 40)])
    for (_, _, e), G, *forms in zip(cases, grams, results, results_gram):
        for R0, R1, r in forms:
            assert R0.shape == R1.shape == (41, 20) and r.shape == (41,)
            B = np.concatenate([R0, R1, r[:, None]], axis=1)
            assert np.allclose(B.T @ B, G, rtol=0, atol=1e-9 * np.abs(G).max())
            assert np.isclose(r @ r, e @ e)

    def no_fallback(i):
        raise AssertionError("zero columns need no QR")

    # the singular one last (the window's newest interval, as found in practice): the others
    # batched, only that one by QR
    asked, order = [], [0, 3, 1]

    def rows_of(i):
        asked.append(i)
        return cases[order[i]]

    last = square_root_of_gram(np.stack([grams[i] for i in order]), rows_of, [slice(0, 20), slice(20, 40)])
    assert asked == [2]
    for (R0, R1, r), G in zip(last, [grams[i] for i in order]):
        B = np.concatenate([R0, R1, r[:, None]], axis=1)
        assert np.allclose(B.T @ B, G, rtol=0, atol=1e-9 * np.abs(G).max())

    # unseen columns alone: the batched Cholesky, exact
    for (R0, R1, r), G in zip(square_root_of_gram(np.stack([grams[0], grams[3]]), no_fallback,
                                                  [slice(0, 20), slice(20, 40)]), [grams[0], grams[3]]):
        B = np.concatenate([R0, R1, r[:, None]], axis=1)
        assert np.allclose(B.T @ B, G, rtol=0, atol=1e-9 * np.abs(G).max())


@pytest.mark.parametrize("compile", ["none", "auto"])
def test_square_root_form_gives_the_estimates_of_the_full_rows(compile):
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import SimulationSettings, simulate_session

    sim = simulate_session(4, "a", 2, SimulationSettings(duration=1.5))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    config = FixedLagConfig(lag_s=0.3, warmup_s=0.2, compile=compile, square_root=False)
    full, full_f = replay(sim.session, problem, config)
    root, root_f = replay(sim.session, problem, FixedLagConfig(**{**config.__dict__, "square_root": True}))
    assert root.diagnostics["interval_linearisations"] == full.diagnostics["interval_linearisations"]
    assert np.max(np.abs(root.q - full.q)) < 1e-8 and np.max(np.abs(root_f.q - full_f.q)) < 1e-8


def _offsets_case():
    """An interval with a camera frame, its states, offsets and the frame's pixels per metre."""
    from graphpose.model.keypoint_offsets import pixels_per_metre
    from graphpose.model.problem import problem_for_session
    from graphpose.model.smoothing import SmoothingConfig, initial_trajectory
    from graphpose.sim.simulate import SimulationSettings, simulate_session

    sim = simulate_session(4, "a", 2, SimulationSettings(duration=1.0))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    sp = SmoothingProblem.from_session(sim.session, problem, SmoothingConfig(robust="cauchy", robust_scale=1.0))
    X = initial_trajectory(sp.knots, sim.truth.t, sim.truth.q)
    b = np.random.default_rng(5).normal(0.0, 0.009, 10)
    segments = [sp.segment(k, k + 2) for k in range(3, 9)]
    return problem, sp, X, b, segments, [pixels_per_metre(s, X[k:k + 2]) for s, k in zip(segments, range(3, 9))]


def test_offsets_columns_are_the_rows_derivatives():
    """The offsets' columns of an interval's rows (the frame's rows: keypoint j // 2, axis j % 2)
    are the rows' derivatives with the IRLS weights held (no robust loss: exactly linear)."""
    from graphpose.model.keypoint_offsets import pixels_per_metre
    from graphpose.model.smoothing import SmoothingConfig
    from solvers.fixed_lag.window_rows import linearise_interval

    _, sp, X, b, _, _ = _offsets_case()

    sp = replace(sp, config=SmoothingConfig(robust="none"))
    s, Xs = sp.segment(5, 7), X[5:7]
    scale = pixels_per_metre(s, Xs)
    H0, H1, Hb, e = linearise_interval(s, Xs, False, b, scale)
    assert Hb.shape == (len(e), 10) and np.count_nonzero(np.abs(Hb).max(axis=1)) == 10
    numeric = np.stack([(linearise_interval(s, Xs, False, b + 1e-6 * np.eye(10)[j], scale)[-1] - e) / 1e-6
                        for j in range(10)], axis=1)
    assert np.allclose(Hb, numeric, rtol=0, atol=1e-5 * np.abs(Hb).max())
    e0 = linearise_interval(s, Xs)[-1]      # at zero offsets: the rows without them
    assert np.allclose(linearise_interval(s, Xs, False, np.zeros(10), scale)[-1], e0)


def test_compiled_rows_with_offsets_equal_the_numpy_rows():
    """The compiled keypoint type with the offsets as input gives the numpy rows with the
    detections corrected and the offsets' columns, as rows and in square-root form."""
    from solvers.fixed_lag.window_rows import linearise_interval
    from solvers.numerics.interval_rows import CompiledRows

    problem, sp, X, b, segments, scales = _offsets_case()
    rows = CompiledRows(problem, sp.config, "auto", keypoint_offsets=True)
    if not rows.compiled:
        pytest.skip("no C compiler: the compiled rows are not available")
    data = [_interval_data(s, scale) for s, scale in zip(segments, scales)]
    for square_root in (False, True):
        out = rows.linearise(X[3:9], X[4:10], data, square_root, b)
        for s, k, scale, got in zip(segments, range(3, 9), scales, out):
            want = linearise_interval(s, X[k:k + 2], False, b, scale)
            A = np.concatenate([*want[:-1], want[-1][:, None]], axis=1)
            B = np.concatenate([*got[:-1], got[-1][:, None]], axis=1)
            assert len(got) == 4 and B.shape[1] == 51
            if square_root:   # the same normal equations and squared error
                assert np.allclose(B.T @ B, A.T @ A, rtol=0, atol=1e-9 * np.abs(A.T @ A).max())
            else:
                assert np.allclose(B, A, rtol=0, atol=1e-9 * np.abs(A).max())


class _Values:
    """What the window reads of iSAM2's Values: states by key."""

    def __init__(self, states: dict):
        self.states = states

    def atVector(self, key):
        return self.states[key]

    def exists(self, key):
        return key in self.states


@pytest.mark.parametrize("validity_weight", [0.0, 1.0])
def test_numpy_window_batch_with_offsets_equals_interval_by_interval(validity_weight):
    """The window's one combined numpy evaluation places each frame's offsets' columns on its
    own rows (also with the validity prior's rows after the camera's), as one interval alone."""
    from graphpose.model.smoothing import SmoothingConfig
    from solvers.fixed_lag.window_rows import (
        IntervalFactor,
        WindowLinearisation,
        linearise_interval,
    )

    problem, sp, X, b, segments, scales = _offsets_case()
    sp = replace(sp, config=SmoothingConfig(robust="cauchy", robust_scale=1.0, validity_weight=validity_weight))
    segments = [sp.segment(k, k + 2) for k in range(3, 9)]
    key = 10**6
    values = _Values({j: X[j] for j in range(3, 10)} | {key: b})
    window = WindowLinearisation(None, False)
    factors = [IntervalFactor(s, k + 1, window, None, False, key, scale)
               for s, k, scale in zip(segments, range(3, 9), scales)]
    for f in factors:
        window.add(f)
    window.linearise(values, factors[0])
    assert window.evaluations == 1
    for f, s, k, scale in zip(factors, segments, range(3, 9), scales):
        want = linearise_interval(s, X[k:k + 2], False, b, scale)
        assert f.linearisation is not None
        _, jacobians, error = f.linearisation
        for got, expected in zip((*jacobians, error), want):
            assert np.allclose(got, expected, rtol=0, atol=1e-9 * max(1.0, np.abs(expected).max()))


def test_full_rows_with_the_validity_prior_give_the_square_root_forms_estimates():
    """The full rows' noise model counts the validity prior's row of each interval."""
    from graphpose.model.problem import problem_for_session
    from graphpose.model.smoothing import SmoothingConfig
    from graphpose.sim.simulate import SimulationSettings, simulate_session

    sim = simulate_session(4, "a", 2, SimulationSettings(duration=1.5))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    config = FixedLagConfig(lag_s=0.3, warmup_s=0.2, smoothing=SmoothingConfig(validity_weight=1.0))
    square_root, _ = replay(sim.session, problem, config)
    full, _ = replay(sim.session, problem, replace(config, square_root=False))
    assert np.max(np.abs(full.q - square_root.q)) < 1e-8

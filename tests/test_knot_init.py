"""The knot-by-knot refinement of the smoother's start (solvers/knot_init.py)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import model_session
from graphpose.model.joints import N_JOINTS
from graphpose.model.smoothing import attach
from solvers.factor_graph.config import SmootherConfig
from solvers.factor_graph.levenberg_marquardt import levenberg_marquardt
from solvers.numerics.knot_init import (
    KnotRefinement,
    nearest_to_knots,
    refine_knots,
    running_median,
)


def test_nearest_observation_per_knot():
    knots = np.array([0.0, 0.1, 0.2, 0.3])
    t = np.array([0.01, 0.04, 0.09, 0.26, 0.29, 0.3])
    # knot 0: 0.01; knot 1: 0.09 (0.04 is nearer knot 0 but farther than 0.01); knot 2: none
    # within half an interval; knot 3: 0.3 exactly.
    assert nearest_to_knots(attach(knots, t), 4).tolist() == [0, 2, -1, 5]


def test_running_median_removes_an_isolated_flip_and_keeps_a_ramp():
    q = np.tile(np.linspace(0.0, 1.0, 20)[:, None], (1, N_JOINTS))
    flipped = q.copy()
    flipped[9] += 2.0
    # Knots within the window of the flip move by at most one ramp step; the others are kept.
    smoothed = running_median(flipped, 5)
    assert np.max(np.abs(smoothed - q)) <= 1.0 / 19 + 1e-12
    far = np.abs(np.arange(20) - 9) > 2
    assert np.allclose(smoothed[far], q[far])
    assert np.allclose(running_median(q, 1), q)
    with pytest.raises(ValueError, match="odd"):
        KnotRefinement(median_window=4)


def test_refinement_brings_a_poor_start_close_and_lm_needs_fewer_iterations(rng):
    sp, X_true = model_session(rng, duration=2.0)
    # The directions the robot does not see: torso axial rotation, shoulder abduction and
    # rotation, 30 deg off (what the particle filter does on long sessions).
    X0 = X_true.copy()
    X0[:, [2, 3, 5]] += np.deg2rad(30.0)
    X0[:, N_JOINTS:] = 0.0
    X1, info = refine_knots(sp, X0)
    err0 = np.rad2deg(np.abs(X0 - X_true)[:, :N_JOINTS])
    err1 = np.rad2deg(np.abs(X1 - X_true)[:, :N_JOINTS])
    moved = err0[:, [2, 3, 5]]
    assert np.median(err1[:, [2, 3, 5]]) < 0.1 * np.median(moved) and np.median(err1) < 3, np.median(err1)
    assert info["refine_iterations"] >= 2
    problem = sp.with_prior(X_true[0])   # one problem for both starts
    runs = [levenberg_marquardt(problem, X, SmootherConfig()) for X in (X0, X1)]
    assert runs[1][1]["iterations"] < runs[0][1]["iterations"]
    assert runs[1][1]["final_cost"] <= runs[0][1]["final_cost"] * (1 + 1e-6)
    assert np.max(np.abs(runs[1][0] - runs[0][0])[:, :N_JOINTS]) < np.deg2rad(0.5)


def test_refinement_in_groups_of_knots_equals_all_at_once(rng):
    sp, X_true = model_session(rng, duration=1.0)
    X0 = X_true.copy()
    X0[:, [2, 3, 5]] += np.deg2rad(30.0)
    X_all, info_all = refine_knots(sp, X0, KnotRefinement(chunk=None))
    for chunk in (1, 7, 10, sp.n_knots - 1, sp.n_knots, 10**6):
        X, info = refine_knots(sp, X0, KnotRefinement(chunk=chunk))
        assert np.array_equal(X, X_all), chunk   # the knots are independent: the same bits
        assert info == info_all
    with pytest.raises(ValueError, match="chunk"):
        KnotRefinement(chunk=0)

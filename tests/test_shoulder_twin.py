"""The shoulder's Euler twin and the batch smoother's check of that other branch."""

from __future__ import annotations

import numpy as np
import pytest

from graphpose.model.estimate import Estimate
from graphpose.model.joints import LOWER, UPPER, sample_uniform
from graphpose.model.problem import problem_for_session
from graphpose.model.shoulder_twin import SHOULDER, clipped_twin, in_twin_corner, shoulder_twin
from graphpose.model.validity import humerus_rotation
from graphpose.sim.simulate import SimulationSettings, simulate_session
from solvers.registry import run_smoother
from solvers.shoulder_branch import MIN_CORNER_KNOTS, twin_start, with_other_shoulder_branch


def test_the_twin_is_the_same_humerus_rotation_and_its_own_inverse():
    q = sample_uniform(np.random.default_rng(3), 500)
    twin = shoulder_twin(q)
    np.testing.assert_allclose(humerus_rotation(twin), humerus_rotation(q), atol=1e-12)
    back = shoulder_twin(twin)
    np.testing.assert_allclose(np.cos(back - q), 1.0, atol=1e-12)       # the same angles, up to whole turns
    assert not np.allclose(twin[:, list(SHOULDER)], q[:, list(SHOULDER)])
    np.testing.assert_array_equal(twin[:, [0, 1, 2, 6, 7, 8, 9]], q[:, [0, 1, 2, 6, 7, 8, 9]])


def test_no_twin_lies_inside_the_joint_box_and_ordinary_postures_twin_into_the_corner():
    q = sample_uniform(np.random.default_rng(4), 2000)
    twin = shoulder_twin(q)
    assert not np.any(np.all((twin >= LOWER) & (twin <= UPPER), axis=1))
    # the arm below the horizontal sideways and forwards (abduction under 75, flexion under 90 deg)
    ordinary = q[(q[:, 3] <= np.deg2rad(70.0)) & (q[:, 4] <= np.deg2rad(85.0))]
    assert len(ordinary) > 100
    assert in_twin_corner(clipped_twin(ordinary)).all()
    assert not in_twin_corner(ordinary).any() or in_twin_corner(ordinary).mean() < 0.1


def _estimate(q: np.ndarray, cost: float) -> Estimate:
    return Estimate(np.arange(len(q)) / 30.0, q, np.zeros_like(q), np.full_like(q, 0.01), None, "smoother", "fused",
                    {"final_cost": cost})


def test_an_estimate_outside_the_corner_runs_nothing_more():
    q = np.tile(np.deg2rad([5, 0, 0, 10, 20, 0, 60, 0, 0, 0]), (30, 1))

    def never(start: Estimate) -> Estimate:
        raise AssertionError("the other branch was run for an estimate outside the twin corner")

    out = with_other_shoulder_branch(_estimate(q, 100.0), never)
    np.testing.assert_array_equal(out.q, q)
    assert out.diagnostics["shoulder_branch"] == {"corner_knots": 0, "tried": False}


@pytest.mark.parametrize("other_cost, chosen", [(50.0, "twin"), (150.0, "first")])
def test_the_lower_cost_of_the_two_branches_is_kept(other_cost, chosen):
    q = np.tile(np.deg2rad([5, 0, 0, 178, 165, -85, 60, -40, 0, 0]), (MIN_CORNER_KNOTS + 2, 1))
    started = []

    def other(start: Estimate) -> Estimate:
        started.append(start)
        return _estimate(start.q, other_cost)

    out = with_other_shoulder_branch(_estimate(q, 100.0), other)
    assert len(started) == 1 and not in_twin_corner(started[0].q).any()
    np.testing.assert_allclose(started[0].q, twin_start(_estimate(q, 100.0)).q)
    report = out.diagnostics["shoulder_branch"]
    assert report["tried"] and report["chosen"] == chosen and report["costs"] == [100.0, other_cost]
    np.testing.assert_allclose(out.q, started[0].q if chosen == "twin" else q)


def test_the_smoother_started_on_the_twin_branch_comes_back_to_the_true_arm():
    sim = simulate_session(2, "b", 4, SimulationSettings(duration=3.0))
    truth = sim.truth
    assert in_twin_corner(clipped_twin(truth.q)).mean() > 0.9
    problem = problem_for_session(sim.session, "fused")

    def smooth(start_q: np.ndarray) -> Estimate:
        start = Estimate(truth.t, start_q, np.zeros_like(start_q), None, None, "start", "fused", {})
        return run_smoother(sim.session, problem, initial=start)

    from_truth = smooth(truth.q)
    first = smooth(clipped_twin(truth.q))
    abduction_off = lambda e: np.degrees(np.median(np.abs(e.q[:, 3] - from_truth.q[:, 3])))  # noqa: E731
    assert abduction_off(first) > 90.0          # LM alone stays on the twin branch
    out = with_other_shoulder_branch(first, lambda start: run_smoother(sim.session, problem, initial=start))
    assert out.diagnostics["shoulder_branch"]["chosen"] == "twin"
    assert abduction_off(out) < 30.0             # the true branch (the twin is ~180 deg away)
    assert out.diagnostics["final_cost"] < 1.01 * from_truth.diagnostics["final_cost"] < first.diagnostics["final_cost"]

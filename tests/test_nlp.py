"""The NLP backend (solvers/nlp): the factor graph's problem with hard joint limits, by IPOPT.

- no limit active: the NLP and the factor graph reach the same optimum (within 0.1 deg);
- limits active: the NLP never leaves them, the factor graph's soft hinge does;
- windows tile the session, restrict() keeps the right observations, and a windowed solve is
  as good as one NLP; a failed window keeps its warm start (with a warning);
- segment lengths from deliberately wrong ones move toward the truth, inside their bounds;
- the CasADi virtual machine and the compiled functions give the same solution;
- ``graphpose estimate --backend nlp`` and the configuration errors.

The Gauss-Newton Hessian, the objective and the robust losses are in test_nlp_hessian.py.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import replace

import numpy as np
import pytest

from conftest import KEYPOINT_STD, problem_and_start
from graphpose.app.cli.main import main
from graphpose.app.metrics import joint_deviation_deg, summarise
from graphpose.model.estimate import Estimate
from graphpose.model.joints import JOINTS, LOWER, N_JOINTS, UPPER
from graphpose.model.kinematics import LANDMARKS, SEGMENTS, SegmentLengths
from graphpose.model.motion import STATE_SIZE
from graphpose.model.problem import problem_for_session
from graphpose.model.smoothing import LinearObservations, SmoothingProblem, initial_trajectory
from graphpose.sim.simulate import SimulationSettings, simulate_session
from solvers.factor_graph.config import SmootherConfig
from solvers.factor_graph.smoother import smooth
from solvers.nlp.solver import LENGTH_BOUNDS, SUCCESS, NlpConfig, NlpWarning, restrict, run_nlp, solve, windows
from solvers.registry import run_smoother

WRIST_DEVIATION = [j.name for j in JOINTS].index("wrist_deviation")
TIGHT_SMOOTHER = SmootherConfig(marginals=False, relative_tolerance=1e-12, step_tolerance=1e-10, max_iterations=200)


def _start(truth) -> Estimate:
    """A warm start at the simulated truth (so no test has to run the particle filter)."""
    return Estimate(truth.t, truth.q, np.zeros_like(truth.q), backend="start")


def _excess(q: np.ndarray) -> np.ndarray:
    """How far each joint angle lies outside its range, rad (0 inside)."""
    return np.maximum(LOWER - q, 0.0) + np.maximum(q - UPPER, 0.0)


def _median_deviation(t, q, truth) -> float:
    return summarise(joint_deviation_deg(t, q, truth.t, truth.q)).median


@pytest.fixture(scope="module")
def fused_vm(fused):
    """The single-window NLP solution of ``fused`` in CasADi's virtual machine."""
    _, _, sp, X0 = fused
    return solve(sp, X0, NlpConfig(compile="none"))


# The optimum: the factor graph's where no limit is active, the limits' where they are.


def test_same_optimum_as_the_factor_graph_where_no_limit_is_active(fused, fused_vm):
    _, _, sp, X0 = fused
    X_fg, _, fg = smooth(sp, X0, TIGHT_SMOOTHER)
    assert fg["converged"] and fg["cost_parts"]["limits"] == 0.0
    solution = fused_vm
    d = solution.diagnostics
    assert d["status"] == "Solve_Succeeded" and d["failed_windows"] == [] and len(d["windows"]) == 1
    assert d["active_bounds"] == 0 and d["within_limits"] is True
    assert d["iterations"] > 0 and d["solve_s"] > 0
    assert np.max(np.abs(solution.X[:, :N_JOINTS] - X_fg[:, :N_JOINTS])) < np.deg2rad(0.1)
    assert sp.evaluate(solution.X).cost == pytest.approx(fg["final_cost"], rel=1e-6)
    assert np.array_equal(solution.lengths, sp.problem.body.lengths.as_array())


def test_run_nlp_and_run_smoother_agree_from_the_same_initial_estimate(fused):
    sim, problem, _, _ = fused
    start = _start(sim.truth)
    nlp = run_nlp(sim.session, problem, NlpConfig(compile="none"), initial=start)
    fg = run_smoother(sim.session, problem, SmootherConfig(marginals=False), initial=start)
    assert nlp.backend == "nlp" and nlp.mode == "fused" and np.array_equal(nlp.t, fg.t)
    d = nlp.diagnostics
    assert d["status"] == "Solve_Succeeded" and d["active_bounds"] == 0 and d["within_limits"] is True
    assert d["warm_start"] == "start" and d["knots"] == len(nlp.t)
    assert nlp.q_std is not None and np.all(nlp.q_std > 0) and np.all(np.isfinite(nlp.q_std))
    assert np.max(np.abs(nlp.q - fg.q)) < np.deg2rad(0.1)


@pytest.fixture(scope="module")
def hypermobile():
    """A session whose robot samples come from a wrist deviated 15 deg (on average) beyond its
    range.

    Shorter segment lengths (all five at 80-85 %, or only the arm's at 70-85 %) did not make any
    limit bind on three simulated sessions: the trunk and shoulder absorb them. So instead the
    subject is hypermobile: the stylus is driven by the simulated posture with the wrist deviation
    shifted below its lower limit (the keypoints, which do not see the wrist, are unchanged)."""
    from scipy.interpolate import CubicSpline

    from graphpose.sim.simulate import RobotNoise, simulated_robot_stream

    sim = simulate_session(2, "b", 4, SimulationSettings(duration=3.0))
    session, truth = sim.session, sim.truth
    q = truth.q.copy()
    q[:, WRIST_DEVIATION] += LOWER[WRIST_DEVIATION] - np.deg2rad(15.0) - q[:, WRIST_DEVIATION].mean()
    spline = CubicSpline(truth.t, q)
    t = session.robot.t[session.robot.t <= truth.t[-1]]
    robot = simulated_robot_stream(session.body, session.T_world_robot, t, spline(t), spline(t, 1), RobotNoise(),
                                   np.random.default_rng(1))
    session = replace(session, robot=robot)
    problem = problem_for_session(session, "fused", keypoint_std_px=KEYPOINT_STD)
    return session, problem, truth


def test_active_limits_bind_the_nlp_and_not_the_soft_hinge(hypermobile):
    session, problem, truth = hypermobile
    sp, X0 = problem_and_start(session, problem, truth)
    solution = solve(sp, X0, NlpConfig(compile="none"))
    X_fg, _, fg = smooth(sp, X0, SmootherConfig(marginals=False))
    q = solution.X[:, :N_JOINTS]
    d = solution.diagnostics
    assert d["status"] in SUCCESS
    # The NLP never leaves the limits ...
    assert np.all(q >= LOWER - 1e-9) and np.all(q <= UPPER + 1e-9), np.max(_excess(q))
    assert d["within_limits"] is True
    at_bound = np.isclose(q, LOWER, atol=1e-6, rtol=0) | np.isclose(q, UPPER, atol=1e-6, rtol=0)
    assert d["active_bounds"] == int(at_bound.sum()) > 0
    assert at_bound[:, WRIST_DEVIATION].sum() >= 5
    # ... where the factor graph's hinge (soft, LIMIT_STD) lets the data push it through.
    excess = _excess(X_fg[:, :N_JOINTS])
    assert fg["cost_parts"]["limits"] > 0
    assert excess[:, WRIST_DEVIATION].max() > 1e-3 and np.sum(excess[:, WRIST_DEVIATION] > 0) >= 10


# Windows.


def test_windows_tile_the_knots_with_their_margins(rng):
    knots = np.cumsum(np.r_[0.0, rng.uniform(0.02, 0.05, 600)])      # irregular, ~20 s
    knots[300:] += 0.7                                                # and one gap
    for window_s, overlap_s in ((5.0, 1.0), (3.0, 1.4), (8.0, 0.0), (2.0, 0.5)):
        plan = windows(knots, window_s, overlap_s)
        assert len(plan) > 1
        assert plan[0][2] == 0 and plan[-1][3] == len(knots)
        for (start, stop, a, b), following in zip(plan, plan[1:] + [None]):
            assert start <= a < b <= stop and stop - start >= 2
            if following is not None:
                assert b == following[2], "cores neither overlap nor leave gaps"
            # every knot within overlap_s of the core is solved, and no window is longer than window_s
            near = np.flatnonzero((knots >= knots[a] - overlap_s) & (knots <= knots[b - 1] + overlap_s))
            assert start == near[0] and stop == near[-1] + 1
            assert knots[stop - 1] - knots[start] <= window_s + 1e-9
        cores = np.concatenate([np.arange(a, b) for _, _, a, b in plan])
        assert np.array_equal(cores, np.arange(len(knots)))
    short = knots[knots <= 4.0]
    assert windows(short, 5.0, 1.0) == [(0, len(short), 0, len(short))]
    assert windows(knots, None, 1.0) == [(0, len(knots), 0, len(knots))]


def test_restrict_keeps_the_observations_of_its_intervals(fused):
    _, _, sp, _ = fused
    start, stop = 20, 45
    part = restrict(sp, start, stop)
    assert np.array_equal(part.knots, sp.knots[start:stop]) and part.prior_mean is None
    for att, sub in ((sp.robot_attachment, part.robot_attachment), (sp.camera_attachment, part.camera_attachment)):
        assert att is not None and sub is not None
        keep = (att.interval >= start) & (att.interval <= stop - 2)
        assert keep.sum() > 0 and len(sub.interval) == keep.sum()
        assert np.array_equal(sub.interval, att.interval[keep] - start)
        assert sub.interval.min() == 0 and sub.interval.max() == stop - start - 2
        assert np.array_equal(sub.lam, att.lam[keep]) and np.array_equal(sub.psi, att.psi[keep])
    assert sp.robot_attachment is not None and sp.camera_attachment is not None
    assert sp.robot is not None and part.robot is not None and sp.pixels is not None and sp.confidence is not None
    assert part.pixels is not None and part.confidence is not None
    keep_r = (sp.robot_attachment.interval >= start) & (sp.robot_attachment.interval <= stop - 2)
    for whole, kept in zip(sp.robot, part.robot):
        assert np.array_equal(kept, whole[keep_r])
    keep_c = (sp.camera_attachment.interval >= start) & (sp.camera_attachment.interval <= stop - 2)
    assert np.array_equal(part.pixels, sp.pixels[keep_c], equal_nan=True)
    assert np.array_equal(part.confidence, sp.confidence[keep_c])
    # the same interpolated states as the whole problem's
    X = np.random.default_rng(3).normal(size=(sp.n_knots, STATE_SIZE)) * 0.1
    whole, cut = sp.evaluate(X), part.evaluate(X[start:stop])
    # the block after motion (and smoothness)
    robot = 1 if sp.problem.motion.velocity_smoothness_std is None else 2
    assert len(cut.binary[robot].value) == keep_r.sum()
    assert np.allclose(cut.binary[robot].value, whole.binary[robot].value[keep_r], atol=1e-12)
    linear = SmoothingProblem.linear_problem(sp.knots[:5], sp.problem.motion, LinearObservations(
        sp.knots[:2], np.zeros((2, 1)), np.eye(1, STATE_SIZE), np.ones(1)))
    with pytest.raises(ValueError, match="linear"):
        restrict(linear, 0, 3)


def test_windowed_solve_is_as_good_as_one_nlp():
    sim = simulate_session(1, "a", 3, SimulationSettings(duration=6.0))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=KEYPOINT_STD)
    sp = SmoothingProblem.from_session(sim.session, problem)
    X0 = initial_trajectory(sp.knots, sim.truth.t, sim.truth.q + np.deg2rad(3.0))
    sp = sp.with_prior(X0[0])
    whole = solve(sp, X0, NlpConfig(window_s=None, compile="none"))
    config = NlpConfig(window_s=3.0, overlap_s=1.0, compile="none")
    fractions = []
    windowed = solve(sp, X0, config, progress=fractions.append)
    plan = windows(sp.knots, config.window_s, config.overlap_s)
    assert fractions == pytest.approx([(i + 1) / len(plan) for i in range(len(plan))])
    assert len(plan) >= 4 and len(whole.diagnostics["windows"]) == 1
    reports = windowed.diagnostics["windows"]
    assert [r["window"] for r in reports] == list(range(len(plan)))
    assert [r["knots"] for r in reports] == [stop - start for start, stop, _, _ in plan]
    assert [r["t_start"] for r in reports] == [sp.knots[start] for start, _, _, _ in plan]
    assert all(r["success"] for r in reports) and windowed.diagnostics["status"] == "Solve_Succeeded"
    a = summarise(joint_deviation_deg(sp.knots, whole.X[:, :N_JOINTS], sim.truth.t, sim.truth.q))
    b = summarise(joint_deviation_deg(sp.knots, windowed.X[:, :N_JOINTS], sim.truth.t, sim.truth.q))
    assert b.median == pytest.approx(a.median, rel=0.05) and b.q75 == pytest.approx(a.q75, rel=0.05)
    assert np.all(np.isfinite(windowed.X)) and not np.allclose(windowed.X, X0)


# Failures keep the warm start.


def test_unconverged_solve_warns_and_keeps_the_warm_start(fused):
    _, _, sp, X0 = fused
    with pytest.warns(NlpWarning, match="keeping the warm start"):
        solution = solve(sp, X0, NlpConfig(max_iterations=1, compile="none"))
    d = solution.diagnostics
    assert d["failed_windows"] == [0] and d["status"] != "Solve_Succeeded"
    assert d["windows"][0]["status"] not in SUCCESS and d["windows"][0]["success"] is False
    assert np.array_equal(solution.X, X0)
    with pytest.warns(NlpWarning):
        lengths = solve(sp, X0, NlpConfig(max_iterations=1, compile="none", estimate_lengths=True))
    assert lengths.diagnostics["lengths_estimated"] is False
    assert np.array_equal(lengths.X, X0) and np.array_equal(lengths.lengths, sp.problem.body.lengths.as_array())


def test_a_failed_window_keeps_its_warm_start_and_the_others_are_solved(fused):
    """A NaN robot sample in the last window only: that window fails, the others are solved."""
    _, _, sp, X0 = fused
    config = NlpConfig(window_s=1.6, overlap_s=0.3, compile="none")
    plan = windows(sp.knots, config.window_s, config.overlap_s)
    assert len(plan) >= 3
    last_start, previous_stop = plan[-1][0], plan[-2][1]
    position = sp.robot.position.copy()
    bad = np.flatnonzero(sp.robot_attachment.interval >= previous_stop)[3]     # seen by the last window only
    position[bad] = np.nan
    broken = replace(sp, robot=sp.robot._replace(position=position))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        solution = solve(broken, X0, config)
    assert [w.category for w in caught] == [NlpWarning]
    d = solution.diagnostics
    assert d["failed_windows"] == [len(plan) - 1]
    assert all(r["success"] for r in d["windows"][:-1])
    assert np.all(np.isfinite(solution.X))
    assert np.array_equal(solution.X[previous_stop:], X0[previous_stop:])       # the warm start, untouched
    assert not np.allclose(solution.X[:last_start], X0[:last_start])             # the solved windows


# Segment lengths.


def test_estimated_lengths_move_toward_the_truth_inside_their_bounds():
    """From lengths each 10 % off (+, -, +, -, +), on 4 s of fused data: every length's error
    shrinks and the posture is closer to the truth than with the wrong lengths held fixed. (The
    1 cm target is bench/study_nlp_lengths.py's, on 30 s sessions.)"""
    sim = simulate_session(3, "c", 7, SimulationSettings(duration=4.0))
    truth_problem = problem_for_session(sim.session, "fused", keypoint_std_px=KEYPOINT_STD)
    true = truth_problem.body.lengths.as_array()
    wrong = true * (1 + 0.10 * np.array([1, -1, 1, -1, 1]))
    problem = replace(truth_problem, body=replace(truth_problem.body, lengths=SegmentLengths(*wrong)))
    start = _start(sim.truth)
    fixed = run_nlp(sim.session, problem, NlpConfig(compile="none", marginals=False), initial=start)
    joint = run_nlp(sim.session, problem, NlpConfig(compile="none", marginals=False, estimate_lengths=True),
                    initial=start)
    d = joint.diagnostics
    assert d["status"] == "Solve_Succeeded" and d["lengths_estimated"] is True
    assert "segment_lengths_m" not in fixed.diagnostics
    assert list(d["segment_lengths_m"]) == list(SEGMENTS) == list(d["segment_lengths_prior_m"])
    estimated = np.array([d["segment_lengths_m"][s] for s in SEGMENTS])
    assert np.allclose([d["segment_lengths_prior_m"][s] for s in SEGMENTS], wrong, rtol=1e-12)
    assert np.all(np.abs(estimated - true) < np.abs(wrong - true)), (estimated - true, wrong - true)
    assert np.all(estimated >= LENGTH_BOUNDS[0] * wrong) and np.all(estimated <= LENGTH_BOUNDS[1] * wrong)
    assert _median_deviation(joint.t, joint.q, sim.truth) < _median_deviation(fixed.t, fixed.q, sim.truth)


def test_estimated_lengths_stop_at_their_bounds(fused):
    """Lengths 25 % short: the truth lies beyond the upper bound (25 % above the prior's mean)."""
    sim, truth_problem, _, _ = fused
    prior_mean = truth_problem.body.lengths.as_array() * 0.75
    problem = replace(truth_problem, body=replace(truth_problem.body, lengths=SegmentLengths(*prior_mean)))
    sp, X0 = problem_and_start(sim.session, problem, sim.truth)
    assert sp.prior_mean is not None
    sp, X0 = restrict(sp, 0, 30).with_prior(sp.prior_mean, sp.prior_sqrt_information), X0[:30]   # 1 s is enough
    solution = solve(sp, X0, NlpConfig(compile="none", estimate_lengths=True))
    assert solution.diagnostics["status"] == "Solve_Succeeded" and solution.diagnostics["lengths_estimated"] is True
    lower, upper = LENGTH_BOUNDS[0] * prior_mean, LENGTH_BOUNDS[1] * prior_mean
    assert np.all(solution.lengths >= lower) and np.all(solution.lengths <= upper), solution.lengths / prior_mean
    assert np.any(np.isclose(solution.lengths, upper, rtol=1e-6, atol=0))


# Compiled and interpreted.


@pytest.mark.needs_compiler
def test_compiled_and_virtual_machine_give_the_same_solution(fused, fused_vm, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _, _, sp, X0 = fused
    jit = solve(sp, X0, NlpConfig(compile="jit"))
    assert jit.diagnostics["windows"][0]["compiled"] is True
    assert fused_vm.diagnostics["windows"][0]["compiled"] is False
    assert jit.diagnostics["status"] == "Solve_Succeeded"
    assert np.max(np.abs(jit.X[:, :N_JOINTS] - fused_vm.X[:, :N_JOINTS])) < 1e-8


def test_without_a_compiler_jit_fails_and_auto_uses_the_virtual_machine(fused, fused_vm, tmp_path, monkeypatch):
    """A machine without a C compiler (none on the PATH, no CC): "jit" says so, "auto" solves in
    CasADi's virtual machine, the same solution as ``compile="none"``."""
    from solvers.numerics.codegen import compiler

    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.delenv("CC", raising=False)
    assert compiler() is None
    _, _, sp, X0 = fused
    with pytest.raises(RuntimeError, match="compile='jit' needs a C compiler"):
        solve(sp, X0, NlpConfig(compile="jit"))
    auto = solve(sp, X0, NlpConfig(compile="auto"))
    assert auto.diagnostics["windows"][0]["compiled"] is False
    np.testing.assert_allclose(auto.X, fused_vm.X, rtol=0, atol=1e-12)


# The command line and the configuration.


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("nlp") / "S05_b"
    assert main(["simulate", str(out), "--task", "b", "--subject", "5", "--seed", "4", "--duration", "3"]) == 0
    return out


def test_estimate_with_the_nlp_backend_writes_the_usual_files(folder, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "nlp"
    assert main(["estimate", str(folder), "--backend", "nlp", "--sensors", "fused", "--out", str(out)]) == 0
    header = (out / "posture.csv").read_text().splitlines()[0].split(",")
    assert header == ["t"] + [j.column for j in JOINTS] + [f"{j.name}_std_deg" for j in JOINTS]
    posture = np.loadtxt(out / "posture.csv", delimiter=",", skiprows=1)
    reference = np.loadtxt(folder / "reference.csv", delimiter=",", skiprows=1)
    assert posture[0, 0] == pytest.approx(reference[0, 0]) and posture[-1, 0] >= reference[-1, 0] - 1e-9
    assert np.all(np.isfinite(posture)) and np.all(posture[:, 1 + N_JOINTS:] > 0)
    q = np.deg2rad(posture[:, 1:1 + N_JOINTS])
    assert np.all(q >= LOWER - 1e-6) and np.all(q <= UPPER + 1e-6)
    points = np.loadtxt(out / "keypoints3d.csv", delimiter=",", skiprows=1)
    assert points.shape == (len(posture), 1 + 3 * len(LANDMARKS))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["backend"] == "nlp" and summary["sensors"] == "fused"
    d = summary["diagnostics"]
    assert d["status"] == "Solve_Succeeded" and d["warm_start"] == "smoother" and d["failed_windows"] == []
    assert d["iterations"] > 0 and "segment_lengths_m" not in d
    assert 0 < summary["deviation_from_reference_deg"]["median"] < 15


def test_estimate_lengths_needs_the_nlp_backend(folder, tmp_path, capsys):
    out = tmp_path / "pf"
    assert main(["estimate", str(folder), "--backend", "pf", "--estimate-lengths", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "nlp" in err and "--estimate-lengths" in err
    assert not (out / "summary.json").exists()


@pytest.mark.parametrize("settings, match", [
    ({"window_s": 0.0}, "window_s"),
    ({"window_s": -3.0}, "window_s"),
    ({"window_s": 8.0, "overlap_s": 4.0}, "twice overlap_s"),
    ({"overlap_s": -1.0}, "overlap_s"),
    ({"compile": "gcc"}, "compile"),
    ({"warm_start": "kalman"}, "warm_start"),
    ({"linear_solver": "ma57"}, "linear_solver"),
    ({"length_prior_std": 0.0}, "length_prior_std"),
    ({"max_iterations": 0}, "max_iterations"),
])
def test_configuration_errors(settings, match):
    with pytest.raises(ValueError, match=match):
        NlpConfig(**settings)


def test_a_warm_start_of_the_wrong_shape_or_not_finite_is_refused(fused):
    _, _, sp, X0 = fused
    with pytest.raises(ValueError, match="shape"):
        solve(sp, X0[:-1], NlpConfig(compile="none"))
    bad = X0.copy()
    bad[3, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        solve(sp, bad, NlpConfig(compile="none"))
    assert NlpConfig(window_s=None).window_s is None

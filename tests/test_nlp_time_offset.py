"""The NLP backend's camera-robot time offset (NlpConfig.estimate_time_offset).

Convention: the camera frame stamped ``t`` was taken at ``t + tau`` on the robot's clock.

- the interpolation coefficients have one scalar definition, the numpy blocks' and CasADi's,
  exact for cubics inside and (extrapolated) outside the interval;
- the simulator's ``camera_time_offset_s`` moves the camera's stamps only;
- shifted_camera re-attaches the frames at their instants and drops what leaves the knots;
- the NLP's objective, its gradient in the offset and its Gauss-Newton Hessian are the numpy
  model's with the frames moved (central differences in the offset), and the reported
  covariance is the inverse Hessian block of the whole problem;
- on a fused session stamped 40 ms off, the estimate recovers the offset within three
  reported sds, the sd is the curvature of the profiled cost, and the posture improves over
  ignoring the offset; a session without an offset gives one within three sds of zero;
- ``graphpose estimate --estimate-time-offset`` prints and stores it; bad settings raise.
"""

from __future__ import annotations

import json
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from graphpose.app.cli.main import main
from graphpose.app.metrics import joint_deviation_deg, summarise
from graphpose.model.joints import N_JOINTS
from graphpose.model.motion import STATE_SIZE
from graphpose.model.problem import problem_for_session
from graphpose.model.smoothing import (
    Attachment,
    SmoothingConfig,
    SmoothingProblem,
    attach,
    initial_trajectory,
    interpolate,
    interpolation_coefficient_values,
    interpolation_coefficients,
)
from graphpose.sim.simulate import SimulationSettings, simulate_session
from solvers.nlp.solver import NlpConfig, SessionNlp, TimeOffsetPrior, run_nlp, shifted_camera, solve
from solvers.numerics.block_tridiagonal import unknowns_covariance
from solvers.numerics.traced_factors import TracedFactors, offset_coefficients
from solvers.pf.filter import ParticleFilterConfig, run_particle_filter

KEYPOINT_STD = (10.0,) * 5
OFFSET = 0.04


# The one definition of the interpolation coefficients.


def test_the_scalar_coefficients_are_the_numpy_blocks_and_the_traced_ones():
    rng = np.random.default_rng(3)
    dt = rng.uniform(0.01, 0.1, 50)
    tau = rng.uniform(0.0, 1.0, 50) * dt
    lam, psi = interpolation_coefficients(tau, dt)
    values = interpolation_coefficient_values(tau, dt)
    for blocks, nested in zip((lam, psi), values):
        for i in range(2):
            for j in range(2):
                np.testing.assert_array_equal(blocks[:, i, j], nested[i][j])
    s, d, o = ca.SX.sym("s"), ca.SX.sym("d"), ca.SX.sym("o")
    traced = ca.Function("c", [s, d, o], [ca.vertcat(*offset_coefficients(s, d, o))])
    for k in range(5):
        expected = np.concatenate([lam[k].ravel(), psi[k].ravel()])
        got = np.asarray(traced(tau[k] - 0.003, dt[k], 0.003)).ravel()   # the offset adds to the stamp
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())


@pytest.mark.parametrize("u", [-0.5, -0.2, 0.0, 0.37, 1.0, 1.3, 1.5])
def test_the_coefficients_are_exact_for_cubics_inside_and_beyond_the_interval(u):
    """The WNOA prior's interpolation is the cubic Hermite one: a cubic's angles and rates at
    two knots give it back everywhere, so the extrapolation the time offset uses is that cubic."""
    a, b, c, e = 0.3, -1.2, 4.0, -7.5
    q = lambda t: a + b * t + c * t**2 + e * t**3          # noqa: E731
    v = lambda t: b + 2 * c * t + 3 * e * t**2             # noqa: E731
    t0, dt = 0.2, 0.04
    (lam, p) = interpolation_coefficient_values(u * dt, dt)
    xa, xb = (q(t0), v(t0)), (q(t0 + dt), v(t0 + dt))
    for row, expected in ((0, q(t0 + u * dt)), (1, v(t0 + u * dt))):
        got = lam[row][0] * xa[0] + lam[row][1] * xa[1] + p[row][0] * xb[0] + p[row][1] * xb[1]
        assert got == pytest.approx(expected, rel=1e-12, abs=1e-12)
    if not 0.0 <= u <= 1.0:
        with pytest.raises(ValueError, match="inside their knot interval"):
            interpolation_coefficients(u * dt, dt)


# The simulator and the re-attachment.


def test_the_simulated_offset_moves_only_the_camera_stamps():
    base = simulate_session(1, "c", 5, SimulationSettings(duration=1.0))
    late = simulate_session(1, "c", 5, SimulationSettings(duration=1.0, camera_time_offset_s=OFFSET))
    np.testing.assert_allclose(late.session.keypoints.t, base.session.keypoints.t - OFFSET, atol=1e-15)
    np.testing.assert_array_equal(late.session.keypoints.pixels, base.session.keypoints.pixels)
    np.testing.assert_array_equal(late.session.robot.position, base.session.robot.position)
    np.testing.assert_array_equal(late.truth.t, base.truth.t)
    np.testing.assert_array_equal(late.truth.q, base.truth.q)
    with pytest.raises(ValueError, match="camera_time_offset_s must be finite"):
        SimulationSettings(camera_time_offset_s=float("nan"))


def _camera(sp: SmoothingProblem) -> Attachment:
    """The camera frames' attachment of a problem that has them."""
    assert sp.camera_attachment is not None
    return sp.camera_attachment


def test_shifted_camera_attaches_the_frames_at_their_instants_and_drops_those_off_the_knots():
    sim = simulate_session(1, "a", 3, SimulationSettings(duration=1.0))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=KEYPOINT_STD)
    sp = SmoothingProblem.from_session(sim.session, problem)
    t = sim.session.keypoints.t
    assert sp.pixels is not None
    X = np.random.default_rng(0).normal(size=(sp.n_knots, STATE_SIZE))
    same = shifted_camera(sp, 0.0)
    np.testing.assert_allclose(interpolate(X, _camera(same)), interpolate(X, _camera(sp)),
                               atol=1e-12)
    moved = shifted_camera(sp, -0.05)
    inside = t - 0.05 >= sp.knots[0]
    assert len(_camera(moved).interval) == inside.sum() < len(t)
    np.testing.assert_array_equal(moved.pixels, sp.pixels[inside])
    np.testing.assert_allclose(interpolate(X, _camera(moved)),
                               interpolate(X, attach(sp.knots, t[inside] - 0.05)), atol=1e-12)
    # A frame on a knot before a short last interval goes to the end of the one before, so
    # that half a regular interval of reach keeps every frame; a longer reach drops it.
    assert sp.knots[-1] - t[-1] < np.median(np.diff(sp.knots))
    reached = shifted_camera(sp, 0.0, 0.5 * np.median(np.diff(sp.knots)))
    assert len(_camera(reached).interval) == len(t)
    assert _camera(reached).interval[-1] == sp.n_knots - 3
    np.testing.assert_allclose(interpolate(X, _camera(reached)), interpolate(X, _camera(sp)),
                               atol=1e-9)
    assert len(_camera(shifted_camera(sp, 0.0, 0.6 * np.max(np.diff(sp.knots)))).interval) < len(t)
    bare = replace(sp, camera_attachment=Attachment(*_camera(sp)[:3]))
    with pytest.raises(ValueError, match="in-interval times"):
        shifted_camera(bare, 0.01)


# The NLP's objective, gradient, Hessian and covariance with the offset.


@pytest.fixture(scope="module")
def small():
    """0.4 s of a fused session (no robust loss), the truth's knot states and the traced types."""
    sim = simulate_session(1, "c", 3, SimulationSettings(duration=0.4))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=KEYPOINT_STD)
    sp = SmoothingProblem.from_session(sim.session, problem, SmoothingConfig(robust="none"))
    X = initial_trajectory(sp.knots, sim.truth.t, sim.truth.q)
    sp = sp.with_prior(X[0] + 0.01)
    return sp, X


def _rows(sp: SmoothingProblem, X: np.ndarray, jacobians: bool = True):
    """Every residual of the numpy model at ``X`` (no robust loss) and its dense knot Jacobian."""
    ev = sp.evaluate(X, jacobians)
    assert ev.parts["limits"] == 0.0
    T = sp.n_knots
    values, rows = [b.value.ravel() for b in ev.binary], []
    if jacobians:
        for b in ev.binary:
            J = np.zeros((len(b.interval), b.value.shape[1], T * STATE_SIZE))
            d = b.jacobian()
            for i, k in enumerate(b.interval):
                J[i, :, k * STATE_SIZE:(k + 2) * STATE_SIZE] = d[i]
            rows.append(J.reshape(-1, T * STATE_SIZE))
    return np.concatenate(values), (np.concatenate(rows) if jacobians else None), ev


def test_the_objective_gradient_and_hessian_in_the_offset_are_the_numpy_models(small):
    sp, X = small
    ref, tau, std = 0.0, 0.006, 0.02
    reach = 0.5 * float(np.median(np.diff(sp.knots)))
    at_ref = shifted_camera(sp, ref, reach)
    traced = TracedFactors.of(sp.problem, sp.config, False, "none", False, True)
    nlp = SessionNlp(at_ref, sp.problem.body.lengths.as_array(), None, traced, offset_prior=TimeOffsetPrior(
        std, ref - reach, ref + reach), offset=ref)
    w = np.concatenate([X.ravel(), [tau]])
    f = ca.Function("f", [nlp.nlp["x"]], [nlp.nlp["f"], ca.gradient(nlp.nlp["f"], nlp.nlp["x"])])
    value, gradient = (np.asarray(a).ravel() for a in f(w))

    def model(offset: float, jacobians: bool = False):
        """The numpy model with the frames on the NLP's intervals at their instants (the
        coefficients from the one scalar definition, extrapolated where the NLP's are)."""
        att = _camera(at_ref)
        assert att.tau is not None
        tau_k = att.tau + offset - ref
        lam, psi = (np.stack([np.stack(np.broadcast_arrays(*row), -1) for row in m], -2)
                    for m in interpolation_coefficient_values(tau_k, np.diff(at_ref.knots)[att.interval]))
        return _rows(replace(at_ref, camera_attachment=Attachment(att.interval, lam, psi, tau_k)), X, jacobians)

    r, J, ev = model(tau, True)
    assert J is not None and sp.prior_sqrt_information is not None
    assert value == pytest.approx(ev.cost + 0.5 * (tau / std) ** 2, rel=1e-10)
    h = 1e-6
    dr = (model(tau + h)[0] - model(tau - h)[0]) / (2 * h)
    assert gradient[-1] == pytest.approx(r @ dr + tau / std**2, rel=1e-5)
    np.testing.assert_allclose(gradient[:-1], J.T @ r + np.r_[sp.prior_sqrt_information.T @ ev.prior,
                                                             np.zeros(J.shape[1] - STATE_SIZE)], rtol=1e-8, atol=1e-8)
    H = np.asarray(ca.DM(nlp.hess_lag(w, [], 1.0, [])).full())
    H = H + np.triu(H, 1).T
    full = np.column_stack([J, dr])
    expected = full.T @ full
    expected[:STATE_SIZE, :STATE_SIZE] += sp.prior_sqrt_information.T @ sp.prior_sqrt_information
    expected[-1, -1] += 1 / std**2
    scale = np.abs(expected).max()
    np.testing.assert_allclose(H[-1], expected[-1], rtol=1e-4, atol=1e-7 * scale)
    np.testing.assert_allclose(H[:-1, :-1], expected[:-1, :-1], rtol=1e-8, atol=1e-10 * scale)


def test_the_covariance_of_every_unknown_with_the_offset_is_the_inverse_hessian_block(small):
    from solvers.nlp.solver import CameraPrior, LengthPrior

    sp, X = small
    problem = sp.problem
    reach = 0.5 * float(np.median(np.diff(sp.knots)))
    traced = TracedFactors.of(problem, sp.config, True, "none", True, True)
    lengths = problem.body.lengths.as_array()
    nlp = SessionNlp(shifted_camera(sp, 0.0, reach), lengths, LengthPrior.around(problem.body.lengths, 0.05), traced,
               CameraPrior.of((0.05, 0.05)), None, TimeOffsetPrior(0.02, -reach, reach), 0.0)
    w = np.concatenate([X.ravel(), lengths, np.full(6, 0.01), [0.004]])
    H = np.array(ca.densify(nlp.hess_lag(w, [], 1.0, [])))
    H = H + np.triu(H, 1).T
    expected = np.linalg.inv(H)[-12:, -12:]
    # two routes through a matrix of condition ~1e8: agreement relative to its largest entry
    np.testing.assert_allclose(unknowns_covariance(nlp.hess_lag.blocks(w)), expected,
                               rtol=1e-8, atol=1e-9 * np.abs(expected).max())


# Recovery on simulated sessions.


def _session(offset: float):
    sim = simulate_session(2, "b", 21, SimulationSettings(duration=6.0, camera_time_offset_s=offset))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=KEYPOINT_STD)
    pf = run_particle_filter(sim.session, problem, ParticleFilterConfig.warm_start(), 0)
    return sim, problem, pf


@pytest.fixture(scope="module")
def late():
    """A 6 s fused session whose frames are stamped 40 ms early, with the NLP run with and without the offset."""
    sim, problem, pf = _session(OFFSET)
    ignored = run_nlp(sim.session, problem, NlpConfig(marginals=False), initial=pf)
    estimated = run_nlp(sim.session, problem, NlpConfig(estimate_time_offset=True), initial=pf)
    return sim, problem, ignored, estimated


def test_the_offset_is_recovered_within_its_reported_sd_and_the_posture_improves(late):
    sim, _, ignored, estimated = late
    d = estimated.diagnostics
    o = d["time_offset"]
    assert d["status"] == "Solve_Succeeded" and o["estimated"]
    assert o["solves"] >= 2                       # 40 ms is beyond half a knot interval: re-attached
    # The data, not the prior, decide it, and the truth is within three reported sds.
    assert 0 < o["std_s"] < 0.75 * o["prior_std_s"]
    assert abs(o["offset_s"] - OFFSET) < 3 * o["std_s"]
    assert o["offset_s"] > 0.5 * OFFSET
    median = lambda e: summarise(joint_deviation_deg(e.t, e.q, sim.truth.t, sim.truth.q)).median  # noqa: E731
    assert median(estimated) < median(ignored)
    assert estimated.q_std is not None and np.all(estimated.q_std > 0)


def test_the_reported_sd_is_the_curvature_of_the_profiled_cost(late):
    """The NLP solved with the offset held at the estimate +- one reported sd costs about 1/2
    more than at the estimate (a Gaussian posterior's profile)."""
    sim, problem, _, estimated = late
    o = estimated.diagnostics["time_offset"]
    tau, sd = o["offset_s"], o["std_s"]
    sp = SmoothingProblem.from_session(sim.session, problem)
    X0 = initial_trajectory(sp.knots, estimated.t, estimated.q, estimated.qdot)
    sp = sp.with_prior(X0[0])
    config = NlpConfig(marginals=False)
    traced = TracedFactors.of(problem, sp.config, False, config.compile, False, True)
    costs = []
    for at in (tau - sd, tau, tau + sd):
        nlp = SessionNlp(shifted_camera(sp, tau, sd), problem.body.lengths.as_array(), None, traced,
                   offset_prior=TimeOffsetPrior(o["prior_std_s"], at, at), offset=tau)
        _, _, report = nlp.solve(X0, problem.body.lengths.as_array(), config)
        assert report["success"]
        costs.append(report["final_cost"])
    rises = np.array([costs[0] - costs[1], costs[2] - costs[1]])
    assert np.all((rises > 0.3) & (rises < 0.75)), rises


def test_windows_after_the_first_hold_its_offset(late):
    """A windowed solve: the first window estimates the offset, the later ones see their frames
    re-attached at it (and solve as well as the single NLP's posture)."""
    sim, problem, _, estimated = late
    sp = SmoothingProblem.from_session(sim.session, problem)
    X0 = initial_trajectory(sp.knots, estimated.t, estimated.q, estimated.qdot)
    solution = solve(sp.with_prior(X0[0]), X0, NlpConfig(estimate_time_offset=True, window_s=3.0, overlap_s=1.0))
    d = solution.diagnostics
    assert len(d["windows"]) >= 2 and d["status"] == "Solve_Succeeded"
    assert d["windows"][0]["time_offset_solves"] >= 1 and "time_offset_solves" not in d["windows"][1]
    o = d["time_offset"]
    assert abs(o["offset_s"] - OFFSET) < 3 * o["std_s"]
    median = lambda q: summarise(joint_deviation_deg(sp.knots, q, sim.truth.t, sim.truth.q)).median  # noqa: E731
    assert median(solution.X[:, :N_JOINTS]) < median(estimated.q) + 0.2


def test_a_session_without_offset_gives_one_near_zero():
    sim, problem, pf = _session(0.0)
    o = run_nlp(sim.session, problem, NlpConfig(estimate_time_offset=True, marginals=False),
                initial=pf).diagnostics["time_offset"]
    assert abs(o["offset_s"]) < 3 * o["std_s"] and abs(o["offset_s"]) < 0.5 * OFFSET


# Settings and the command line.


def test_bad_time_offset_settings_raise():
    with pytest.raises(ValueError, match="time_offset_prior_std must be positive"):
        NlpConfig(time_offset_prior_std=0.0)
    for bound in (0.0, -0.1, float("inf")):
        with pytest.raises(ValueError, match="time_offset_bound_s must be positive and finite"):
            NlpConfig(time_offset_bound_s=bound)


def test_robot_only_problems_have_no_time_offset(small):
    sp, X = small
    robot = replace(sp, problem=replace(sp.problem, mode="robot"), pixels=None, confidence=None,
                    camera_attachment=None)
    solution = solve(robot, X, NlpConfig(estimate_time_offset=True, compile="none"))
    assert solution.time_offset is None and "time_offset" not in solution.diagnostics
    assert np.all(np.isfinite(solution.X[:, :N_JOINTS]))


def test_estimate_time_offset_prints_and_stores_it_and_the_filters_refuse_it(tmp_path, capsys):
    folder = tmp_path / "S03_c"
    assert main(["simulate", str(folder), "--task", "c", "--subject", "3", "--seed", "4", "--duration", "2"]) == 0
    out = tmp_path / "nlp"
    assert main(["estimate", str(folder), "--backend", "nlp", "--estimate-time-offset", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "camera time offset:" in printed and " ms (the frame stamped t" in printed
    o = json.loads((out / "summary.json").read_text())["diagnostics"]["time_offset"]
    assert o["estimated"] and o["std_s"] > 0 and abs(o["offset_s"]) <= NlpConfig().time_offset_bound_s
    assert f"{1e3 * o['offset_s']:+.1f} +- {1e3 * o['std_s']:.1f} ms" in printed
    assert main(["estimate", str(folder), "--backend", "smoother", "--estimate-time-offset",
                 "--out", str(tmp_path / "fg")]) == 2
    assert "only the nlp backend" in capsys.readouterr().err

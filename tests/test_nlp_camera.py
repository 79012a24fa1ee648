"""The NLP backend's camera-extrinsics correction and the Cayley map it is parametrised by."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from graphpose.app.cli.main import main
from graphpose.app.metrics import joint_deviation_deg, summarise
from graphpose.model.geometry import (
    Transform,
    array_from_columns,
    cayley_rotation,
    rotation_from_rotvec,
    rotvec_from_rotation,
)
from graphpose.model.problem import problem_for_session
from graphpose.sim.simulate import SimulationSettings, simulate_session
from solvers.nlp.solver import CAMERA_BOUNDS, NlpConfig, corrected_extrinsics, run_nlp
from solvers.pf.filter import ParticleFilterConfig, run_particle_filter


@pytest.mark.parametrize("b", [(0.0, 0.0, 0.0), (0.1, -0.2, 0.05), (1.5, 0.3, -2.0)])
def test_the_cayley_map_is_a_rotation_by_twice_the_arctangent_about_its_vector(b):
    R = array_from_columns(cayley_rotation(b))
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0)
    n = np.linalg.norm(b)
    np.testing.assert_allclose(rotvec_from_rotation(R), 2 * np.arctan(n) * np.asarray(b) / max(n, 1e-300), atol=1e-12)


def test_the_cayley_map_is_exact_to_first_order_and_the_same_in_casadi():
    import casadi as ca

    a = np.array([1e-4, -2e-4, 3e-4])
    np.testing.assert_allclose(array_from_columns(cayley_rotation(tuple(a / 2))), rotation_from_rotvec(a), atol=1e-11)
    b = ca.SX.sym("b", 3)
    columns = cayley_rotation((b[0], b[1], b[2]))
    f = ca.Function("cayley", [b], [ca.horzcat(*[ca.vertcat(*c) for c in columns])])
    x = np.array([0.3, -0.1, 0.7])
    np.testing.assert_allclose(np.array(f(x)), array_from_columns(cayley_rotation(tuple(x))), atol=1e-15)


def test_a_zero_correction_leaves_the_extrinsics_and_a_correction_composes_on_the_left():
    T = Transform(rotation_from_rotvec(np.array([0.2, -0.4, 1.0])), np.array([0.3, -0.2, 2.0]))
    same = corrected_extrinsics(T, np.zeros(6))
    np.testing.assert_allclose(same.rotation, T.rotation, atol=1e-15)
    np.testing.assert_allclose(same.translation, T.translation, atol=1e-15)
    c = np.array([0.02, -0.01, 0.03, 0.05, 0.0, -0.02])
    moved = corrected_extrinsics(T, c)
    C = array_from_columns(cayley_rotation(tuple(c[:3] / 2)))
    np.testing.assert_allclose(moved.rotation, C @ T.rotation, atol=1e-15)
    np.testing.assert_allclose(moved.translation, C @ T.translation + c[3:], atol=1e-15)


@pytest.fixture(scope="module")
def spoilt():
    """A fused session whose problem has extrinsics spoilt by 2 deg and 3 cm, the filter run on it."""
    sim = simulate_session(2, "b", 21, SimulationSettings(duration=5.0))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    spoil = Transform(rotation_from_rotvec(np.deg2rad(2.0) * np.array([0.6, 0.8, 0.0])), np.array([0.03, 0.0, 0.0]))
    sensor = problem.require_keypoints()
    wrong = replace(problem, keypoints=replace(sensor, camera=sensor.camera.with_extrinsics(
        spoil @ sim.session.camera.require_extrinsics())))
    pf = run_particle_filter(sim.session, wrong, ParticleFilterConfig.warm_start(), 0)
    return sim, wrong, pf


def test_estimating_the_camera_correction_improves_the_posture_over_the_spoilt_camera(spoilt):
    sim, wrong, pf = spoilt
    fixed = run_nlp(sim.session, wrong, NlpConfig(marginals=False), initial=pf)
    joint = run_nlp(sim.session, wrong, NlpConfig(estimate_camera=True), initial=pf)
    c = joint.diagnostics["camera_correction"]
    assert c["estimated"] and joint.diagnostics["status"] == "Solve_Succeeded"
    assert 0 < c["angle_deg"] < np.rad2deg(2 * np.arctan(CAMERA_BOUNDS[0] / 2)) + 1e-9
    assert np.all(np.abs(c["translation_m"]) <= CAMERA_BOUNDS[1] + 1e-12)
    assert np.all(np.array(c["rotation_std_deg"]) > 0) and np.all(np.array(c["translation_std_m"]) > 0)
    assert np.all(np.array(c["translation_std_m"]) < 0.05)      # the data tell more than the prior
    T = np.array(c["T_camera_world"]["rotation"])
    np.testing.assert_allclose(T.T @ T, np.eye(3), atol=1e-12)
    dev_fixed = summarise(joint_deviation_deg(fixed.t, fixed.q, sim.truth.t, sim.truth.q)).median
    dev_joint = summarise(joint_deviation_deg(joint.t, joint.q, sim.truth.t, sim.truth.q)).median
    assert dev_joint < dev_fixed
    assert joint.q_std is not None and np.all(joint.q_std > 0)


def test_robot_only_problems_have_no_camera_to_correct(spoilt):
    sim, wrong, pf = spoilt
    robot = replace(wrong, mode="robot")
    est = run_nlp(sim.session, robot, NlpConfig(estimate_camera=True, marginals=False), initial=pf)
    assert "camera_correction" not in est.diagnostics


def test_estimate_camera_writes_the_corrected_camera_and_the_filters_refuse_it(tmp_path, capsys):
    from graphpose.io.camera_file import read_camera

    folder = tmp_path / "S04_c"
    assert main(["simulate", str(folder), "--task", "c", "--subject", "4", "--seed", "2", "--duration", "3"]) == 0
    out = tmp_path / "nlp"
    assert main(["estimate", str(folder), "--backend", "nlp", "--estimate-camera", "--out", str(out)]) == 0
    assert "camera correction:" in capsys.readouterr().out
    camera = read_camera(out / "camera_estimated.yml")
    original = read_camera(folder / "camera.yml")
    np.testing.assert_allclose(camera.camera_matrix, original.camera_matrix)
    assert camera.T_camera_world is not None
    assert not np.allclose(camera.require_extrinsics().translation, original.require_extrinsics().translation,
                           atol=1e-9)
    assert main(["estimate", str(folder), "--backend", "pf", "--estimate-camera", "--out", str(tmp_path / "pf")]) == 2
    assert "only the nlp backend" in capsys.readouterr().err
    assert not (tmp_path / "pf").exists()


def test_the_unknowns_covariance_is_the_inverse_hessian_block_of_the_whole_problem():
    import casadi as ca

    from graphpose.model.smoothing import SmoothingProblem, initial_trajectory
    from solvers.nlp.solver import CameraPrior, LengthPrior, SessionNlp
    from solvers.numerics.block_tridiagonal import unknowns_covariance
    from solvers.numerics.traced_factors import TracedFactors

    sim = simulate_session(1, "a", 3, SimulationSettings(duration=0.4))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    sp = SmoothingProblem.from_session(sim.session, problem)
    X0 = initial_trajectory(sp.knots, sim.truth.t, sim.truth.q)
    sp = sp.with_prior(X0[0])
    traced = TracedFactors.of(problem, sp.config, True, "none", True)
    lengths = problem.body.lengths.as_array()
    nlp = SessionNlp(sp, lengths, LengthPrior.around(problem.body.lengths, 0.05), traced, CameraPrior.of((0.05, 0.05)))
    w = np.concatenate([X0.ravel(), lengths, np.full(6, 0.01)])
    H = np.array(ca.densify(nlp.hess_lag(w, [], 1.0, [])))
    H = H + np.triu(H, 1).T
    expected = np.linalg.inv(H)[-11:, -11:]
    # two routes through an ill-conditioned matrix: agreement relative to its largest entry
    np.testing.assert_allclose(unknowns_covariance(nlp.hess_lag.blocks(w)), expected, rtol=1e-8,
                               atol=1e-9 * np.abs(expected).max())


def test_estimate_lengths_prints_them_and_draws_the_landmarks_with_them(tmp_path, capsys):
    import json

    from graphpose.model.kinematics import LANDMARKS

    folder = tmp_path / "S02_a"
    assert main(["simulate", str(folder), "--task", "a", "--subject", "2", "--seed", "5", "--duration", "2"]) == 0
    out = tmp_path / "nlp"
    assert main(["estimate", str(folder), "--backend", "nlp", "--estimate-lengths", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "segment lengths (estimate +- sd" in printed and "upper_arm" in printed
    lengths = json.loads((out / "summary.json").read_text())["diagnostics"]["segment_lengths_m"]
    points = np.loadtxt(out / "keypoints3d.csv", delimiter=",", skiprows=1)[:, 1:].reshape(-1, len(LANDMARKS), 3)
    torso = np.linalg.norm(points[:, LANDMARKS.index("Neck")] - points[:, LANDMARKS.index("MidHip")], axis=1)
    np.testing.assert_allclose(torso, lengths["torso"], atol=1e-9)

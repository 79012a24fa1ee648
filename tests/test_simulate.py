"""The simulator: sessions in the on-disk format whose files agree with the truth kept beside them."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from graphpose.app.cli.main import main
from graphpose.io.session_folder import read_session
from graphpose.model.geometry import rotation_from_quaternion
from graphpose.model.joints import LOWER, UPPER
from graphpose.model.keypoints import BODY_25, OBSERVED_LANDMARKS
from graphpose.model.kinematics import LANDMARKS, forward_kinematics
from graphpose.sim.simulate import SimulationSettings, simulate_session

SHORT = SimulationSettings(duration=6.0)


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "S03_c"
    assert main(["simulate", str(out), "--task", "c", "--subject", "3", "--seed", "7", "--duration", "8"]) == 0
    return out


def _frames_and_people(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """Frame numbers and BODY_25 arrays of the first person, read with json only."""
    files = sorted((folder / "keypoints").glob("*_keypoints.json"))
    frames = np.array([int(f.name.split("_")[-2]) for f in files])
    people = np.array([np.reshape(json.loads(f.read_text())["people"][0]["pose_keypoints_2d"], (25, 3)) for f in files])
    return frames, people


def test_the_issue_example_simulates_and_checks_clean(written):
    assert (written / "truth.json").is_file()
    assert main(["check", str(written)]) == 0


def test_true_landmarks_projected_by_opencv_land_on_the_written_keypoints(written):
    fs = cv2.FileStorage(str(written / "camera.yml"), cv2.FILE_STORAGE_READ)
    K, dist = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat()
    rvec, tvec = fs.getNode("rvec").mat(), fs.getNode("tvec").mat()
    fs.release()
    truth = np.loadtxt(written / "reference_keypoints3d.csv", delimiter=",", skiprows=1)
    frame_t = np.loadtxt(written / "frames.csv", delimiter=",", skiprows=1)
    frames, people = _frames_and_people(written)
    np.testing.assert_array_equal(frame_t[:, 0].astype(int), frames)
    np.testing.assert_allclose(truth[:, 0], frame_t[:, 1])
    points = truth[:, 1:].reshape(len(truth), len(LANDMARKS), 3)
    errors_mm = []
    for name in OBSERVED_LANDMARKS:
        P = np.ascontiguousarray(points[:, LANDMARKS.index(name)])  # OpenCV refuses strided views
        uv = cv2.projectPoints(P, rvec, tvec, K, dist)[0][:, 0]
        detected = people[:, BODY_25.sources(name)[0]]
        found = detected[:, 2] > 0
        assert found.mean() > 0.95
        depth = (cv2.Rodrigues(rvec)[0] @ P.T + tvec).T[:, 2]
        errors_mm.append(np.linalg.norm(detected[found, :2] - uv[found], axis=1) * depth[found] / K[0, 0] * 1000)
    errors_mm = np.concatenate(errors_mm)
    # Real OpenPose on the Pose2Sim demo: median 13-17 mm, 90th percentile 24-43 mm (openpose_noise.py).
    assert 10.0 < np.median(errors_mm) < 20.0
    assert 20.0 < np.percentile(errors_mm, 90) < 40.0


def test_robot_stylus_positions_match_the_true_grasp_point_through_the_written_transform(written):
    config = tomllib.loads((written / "session.toml").read_text())
    pose = config["geometry"]["world_robot"]
    R_world_robot = rotation_from_quaternion(pose["quaternion_wxyz"])
    robot = np.loadtxt(written / "robot.csv", delimiter=",", skiprows=1)
    stylus_world = robot[:, 1:4] @ R_world_robot.T + np.array(pose["translation_m"])
    session = read_session(written)
    reference = np.loadtxt(written / "reference.csv", delimiter=",", skiprows=1)
    q = np.deg2rad(np.array([np.interp(robot[:, 0], reference[:, 0], reference[:, 1 + j]) for j in range(10)]).T)
    grasp = forward_kinematics(session.body, q).landmarks[:, LANDMARKS.index("Grasp")]
    inside = (robot[:, 0] >= reference[0, 0]) & (robot[:, 0] <= reference[-1, 0])
    # Interpolating the 30 Hz reference to the 200 Hz robot costs well under a millimetre.
    assert np.max(np.linalg.norm(stylus_world[inside] - grasp[inside], axis=1)) < 1.5e-3
    assert np.median(np.linalg.norm(stylus_world[inside] - grasp[inside], axis=1)) < 3e-4


def test_reading_back_gives_what_was_simulated(tmp_path):
    from graphpose.app.cli.simulate import write_simulated

    sim = simulate_session(2, "d", 5, SHORT)
    write_simulated(tmp_path / "s", sim)
    back = read_session(tmp_path / "s")
    s = sim.session
    np.testing.assert_array_equal(back.keypoints.t, s.keypoints.t)
    np.testing.assert_array_equal(back.keypoints.frame, s.keypoints.frame)
    np.testing.assert_array_equal(back.keypoints.pixels, s.keypoints.pixels)
    np.testing.assert_array_equal(back.keypoints.confidence, s.keypoints.confidence)
    np.testing.assert_array_equal(back.robot.position, s.robot.position)
    np.testing.assert_allclose(back.robot.rotation, s.robot.rotation, atol=1e-14)
    np.testing.assert_array_equal(back.robot.angular_velocity, s.robot.angular_velocity)
    assert back.reference is not None and s.reference is not None
    np.testing.assert_allclose(back.reference.q, s.reference.q, atol=1e-14)
    assert back.subject.lengths == s.subject.lengths
    np.testing.assert_allclose(back.T_world_robot.matrix, s.T_world_robot.matrix, atol=1e-15)


def test_a_seed_reproduces_everything_and_another_seed_does_not():
    a, b, c = (simulate_session(4, "a", seed, SHORT) for seed in (11, 11, 12))
    np.testing.assert_array_equal(a.session.keypoints.pixels, b.session.keypoints.pixels)
    np.testing.assert_array_equal(a.session.robot.position, b.session.robot.position)
    assert not np.allclose(a.session.robot.position, c.session.robot.position)


@pytest.mark.parametrize("task, axis", [("a", 0), ("b", 1)])
def test_line_tasks_move_the_stylus_along_their_axis(task, axis):
    sim = simulate_session(1, task, 3, SHORT)
    kin = forward_kinematics(sim.session.body, sim.truth.q)
    path = kin.stylus_position - kin.stylus_position.mean(axis=0)
    direction = np.linalg.svd(path, full_matrices=False)[2][0]
    assert abs(direction[axis]) > 0.95
    assert 0.12 < np.ptp(path[:, axis]) < 0.3


def test_the_circle_task_draws_a_horizontal_circle():
    sim = simulate_session(5, "c", 3, SimulationSettings(duration=10.0))
    p = forward_kinematics(sim.session.body, sim.truth.q).stylus_position
    radius = np.linalg.norm(p[:, :2] - p[:, :2].mean(axis=0), axis=1)
    assert 0.04 < np.median(radius) < 0.12
    assert np.std(p[:, 2]) < 0.02


def test_the_block_task_turns_the_hand_more_than_the_line_task():
    turn = {}
    for task in ("a", "d"):
        sim = simulate_session(6, task, 3, SimulationSettings(duration=10.0))
        turn[task] = np.ptp(np.rad2deg(sim.truth.q[:, 7]))  # forearm pronation
    assert turn["d"] > turn["a"] + 20.0


def test_postures_are_smooth_and_inside_the_limits():
    for task in ("a", "b", "c", "d"):
        sim = simulate_session(7, task, 2, SHORT)
        q, t = sim.truth.q, sim.truth.t
        assert np.all(q >= LOWER) and np.all(q <= UPPER)
        qdot = np.gradient(q, t, axis=0)
        assert np.max(np.abs(qdot)) < 5.0          # rad/s, a brisk human joint
        assert np.max(np.abs(np.gradient(qdot, t, axis=0))) < 80.0   # rad/s^2


def test_subjects_differ_and_their_posture_drifts():
    means = [np.rad2deg(simulate_session(n, "a", 9, SHORT).truth.q.mean(axis=0)) for n in (1, 2, 3, 4)]
    spread = np.ptp(np.array(means), axis=0)
    assert spread[0] > 3.0 and spread[3] > 5.0   # trunk lean and elbow height (abduction)
    q = simulate_session(1, "a", 9, SimulationSettings(duration=20.0)).truth.q
    assert np.ptp(np.rad2deg(q[:, 0])) > 2.0      # the trunk does not hold still


def test_occlusion_hides_the_forearm_only():
    sim = simulate_session(3, "c", 7, SHORT)
    occluded = simulate_session(3, "c", 7, SimulationSettings(duration=6.0, occlusion=True))
    index = {name: BODY_25.sources(name)[0] for name in OBSERVED_LANDMARKS}
    assert occluded.occluded[:, index["RWrist"]].mean() > 0.3
    assert occluded.occluded[:, index["RElbow"]].mean() > 0.3
    for name in ("Neck", "RShoulder", "MidHip"):
        assert occluded.occluded[:, index[name]].mean() == 0.0
    k = OBSERVED_LANDMARKS.index("RWrist")
    clear_conf = sim.session.keypoints.confidence[:, k]
    occl_conf = occluded.session.keypoints.confidence[:, k]
    assert np.mean(occl_conf) < np.mean(clear_conf) - 0.2
    assert np.isnan(occluded.session.keypoints.pixels[:, k, 0]).mean() > 0.1


def test_robot_velocities_are_the_derivative_of_its_positions():
    robot = simulate_session(8, "b", 1, SHORT).session.robot
    numeric = np.gradient(robot.position, robot.t, axis=0)
    assert np.median(np.linalg.norm(numeric[1:-1] - robot.linear_velocity[1:-1], axis=1)) < 0.02


def test_the_study_has_every_subject_and_task_clear_and_occluded(tmp_path):
    out = tmp_path / "study"
    assert main(["simulate-study", str(out), "--subjects", "2", "--duration", "1", "--seed", "3"]) == 0
    study = json.loads((out / "study.json").read_text())
    assert len(study["sessions"]) == 2 * 4 * 2
    assert {(s["subject"], s["task"], s["occluded"]) for s in study["sessions"]} == {
        (f"S0{n}", t, o) for n in (1, 2) for t in "abcd" for o in (False, True)}
    for s in study["sessions"]:
        assert (out / s["path"] / "session.toml").is_file()


def test_simulate_refuses_an_existing_folder(tmp_path):
    (tmp_path / "taken").mkdir()
    assert main(["simulate", str(tmp_path / "taken"), "--duration", "1"]) == 2
    assert list((tmp_path / "taken").iterdir()) == []


def test_simulate_stamps_the_camera_early_by_the_time_offset(tmp_path):
    from graphpose.app.cli.main import main
    from graphpose.io.session_folder import read_session

    for name, offset in (("synced", "0"), ("late", "40")):
        assert main(["simulate", str(tmp_path / name), "--task", "b", "--subject", "2", "--seed", "3",
                     "--duration", "1", "--camera-time-offset", offset]) == 0
    synced, late = (read_session(tmp_path / name) for name in ("synced", "late"))
    assert np.allclose(late.keypoints.t, synced.keypoints.t - 0.040, atol=1e-9)
    assert np.array_equal(late.keypoints.pixels, synced.keypoints.pixels, equal_nan=True)
    assert np.array_equal(late.robot.t, synced.robot.t)


def test_simulate_sets_the_detectors_constant_offset(tmp_path):
    from graphpose.app.cli.main import main
    from graphpose.sim.detector_noise import OpenPoseNoise

    for name, extra in (("default", []), ("doubled", ["--keypoint-noise", "2"]), ("none", ["--keypoint-offset", "0"]),
                        ("large", ["--keypoint-noise", "2", "--keypoint-offset", "20"])):
        assert main(["simulate", str(tmp_path / name), "--duration", "1"] + extra) == 0
    bias = {name: json.loads((tmp_path / name / "truth.json").read_text())["settings"]["openpose"]["bias_m"]
            for name in ("default", "doubled", "none", "large")}
    assert bias == {"default": OpenPoseNoise().bias_m, "doubled": 2 * OpenPoseNoise().bias_m, "none": 0.0,
                    "large": 0.020}
    assert main(["simulate", str(tmp_path / "bad"), "--duration", "1", "--keypoint-offset", "-1"]) == 2
    assert not (tmp_path / "bad").exists()


def test_the_exact_robot_stream_is_the_model_stylus_and_the_noisy_one_is_it_plus_encoder_noise():
    from graphpose.model.geometry import Transform
    from graphpose.model.kinematics import BodyModel, forward_kinematics
    from graphpose.sim.simulate import RobotNoise, exact_robot_stream, simulated_robot_stream

    sim = simulate_session(1, "a", 2, SimulationSettings(duration=1.0))
    body, T_world_robot = sim.session.body, sim.session.T_world_robot
    assert isinstance(body, BodyModel) and isinstance(T_world_robot, Transform)
    t, q = sim.truth.t, sim.truth.q
    qdot = np.gradient(q, t, axis=0)
    exact = exact_robot_stream(body, T_world_robot, t, q, qdot)
    world = forward_kinematics(body, q).stylus_position
    np.testing.assert_allclose(T_world_robot.apply(exact.position), world, atol=1e-12)
    silent = simulated_robot_stream(body, T_world_robot, t, q, qdot, RobotNoise(0.0, 0.0, 0.0, 0.0),
                                    np.random.default_rng(0))
    for name in ("position", "rotation", "linear_velocity", "angular_velocity"):
        np.testing.assert_array_equal(getattr(silent, name), getattr(exact, name))
    noisy = simulated_robot_stream(body, T_world_robot, t, q, qdot, RobotNoise(), np.random.default_rng(0))
    assert 1e-5 < np.std(noisy.position - exact.position) < 2e-4

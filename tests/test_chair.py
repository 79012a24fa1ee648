"""The chair (pelvis frame) of a camera-only session, estimated from the keypoints when nobody measured it."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from graphpose.app.cli.main import main
from graphpose.calibrate.chair import estimate_chair, upright_pelvis, with_estimated_chair
from graphpose.io.session_folder import read_session
from graphpose.model.kinematics import pelvis_heading
from graphpose.model.problem import problem_for_session
from graphpose.sim.detector_noise import OpenPoseNoise
from graphpose.sim.simulate import SimulationSettings, simulate_session

DATA = Path(__file__).parent / "data"
POSE2SIM = DATA / "openpose" / "pose2sim_balancing_body25b"
STD_PX = 10.0


def _unmeasured(session, shift=(0.15, -0.10, 0.05), turn_deg=-35.0):
    """``session`` as ``graphpose init`` leaves it without --pelvis: a wrong chair, listed unknown."""
    truth = session.T_world_pelvis
    guess = upright_pelvis(truth.translation + np.array(shift), pelvis_heading(truth) + math.radians(turn_deg))
    return replace(session, T_world_pelvis=guess, unknown=("geometry.world_pelvis",)), truth


def _sensor(session):
    K = len(session.keypoints.landmarks)
    return problem_for_session(session, "camera", keypoint_std_px=(STD_PX,) * K).require_keypoints()


def test_the_chair_of_a_seated_subject_is_found_within_its_deviation():
    session, truth = _unmeasured(simulate_session(2, "b", 5, SimulationSettings(duration=4.0)).session)
    chair = estimate_chair(session, _sensor(session), offset_std_m=OpenPoseNoise().bias_m)
    error = chair.T_world_pelvis.translation - truth.translation
    assert np.linalg.norm(error) < 0.04, error
    assert np.all(np.abs(error) < 3 * chair.translation_sd_m), (error, chair.translation_sd_m)
    assert np.all(chair.translation_sd_m > 0.001)
    heading_error = (chair.heading_deg - math.degrees(pelvis_heading(truth)) + 180) % 360 - 180
    assert abs(heading_error) < max(3 * chair.heading_sd_deg, 5.0)
    np.testing.assert_allclose(chair.T_world_pelvis.rotation[:, 1], [0, 0, 1], atol=1e-12)   # upright
    assert not chair.moving and chair.warning() is None
    assert chair.reprojection_px < 2 * STD_PX


def test_a_subject_who_walks_about_is_reported_not_averaged_silently(real_camera_session):
    # The Pose2Sim trial: the participant stands and walks about 0.75 m (its TRC), no chair at all.
    session, chair = with_estimated_chair(real_camera_session, "camera", STD_PX)
    assert chair is not None and chair.moving
    assert "does not sit still" in (chair.warning() or "")
    assert chair.halves_apart_m > 0.10
    assert session.T_world_pelvis is chair.T_world_pelvis


def test_strict_refuses_an_unmeasured_chair_before_fitting_it(tmp_path, capsys):
    folder = tmp_path / "walk"
    assert main(["init", str(folder), "--keypoints", str(POSE2SIM / "cam01_json"), "--fps", "60",
                 "--camera", str(POSE2SIM / "cam01_opencv.yml"), "--subject-stature", "1.72"]) == 0
    capsys.readouterr()
    assert main(["estimate", str(folder), "--sensors", "camera", "--strict", "--out", str(tmp_path / "out")]) == 2
    captured = capsys.readouterr()
    assert "graphpose estimate: error:" in captured.err and "chair (pelvis) estimated" not in captured.out
    assert not (tmp_path / "out").exists()


def test_only_an_unmeasured_chair_in_camera_mode_is_estimated():
    simulated = simulate_session(1, "a", 2, SimulationSettings(duration=1.0)).session
    measured = replace(simulated, unknown=())
    assert with_estimated_chair(measured, "camera", STD_PX) == (measured, None)
    unmeasured, _ = _unmeasured(simulated)
    assert with_estimated_chair(unmeasured, "fused", STD_PX) == (unmeasured, None)


def test_too_few_detected_frames_is_a_clear_error():
    session, _ = _unmeasured(simulate_session(1, "a", 2, SimulationSettings(duration=1.0)).session)
    confidence = np.zeros_like(session.keypoints.confidence)
    confidence[:2] = 1.0
    blind = replace(session, keypoints=replace(session.keypoints, confidence=confidence))
    with pytest.raises(ValueError, match=r"2 frame\(s\) with 3 or more detected landmarks; the chair cannot be "
                                         r"estimated from the camera \(measure it"):
        estimate_chair(blind, _sensor(blind))


def test_estimate_reports_the_chair_it_estimated(tmp_path, capsys):
    simulated = tmp_path / "sim"
    assert main(["simulate", str(simulated), "--duration", "3", "--seed", "4"]) == 0
    subject = tmp_path / "subject.toml"
    text = (simulated / "session.toml").read_text()
    subject.write_text(text[text.index("[subject]"):text.index("[keypoints]")])
    folder = tmp_path / "camera_only"
    assert main(["init", str(folder), "--keypoints", str(simulated / "keypoints"), "--frames",
                 str(simulated / "frames.csv"), "--camera", str(simulated / "camera.yml"),
                 "--subject", str(subject)]) == 0
    capsys.readouterr()
    assert main(["estimate", str(folder), "--sensors", "camera", "--backend", "pf", "--particles", "100",
                 "--out", str(tmp_path / "out")]) == 0
    assert "chair (pelvis) estimated from the camera: x " in capsys.readouterr().out
    chair = json.loads((tmp_path / "out" / "summary.json").read_text())["chair_estimate"]
    truth = read_session(simulated).T_world_pelvis.translation     # the simulator's session.toml: the true chair
    assert np.linalg.norm(np.array(chair["translation_m"]) - truth) < 0.05
    assert set(chair) >= {"translation_sd_m", "heading_deg", "heading_sd_deg", "frames_used", "moving"}

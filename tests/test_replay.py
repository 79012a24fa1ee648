"""Sessions that replay recorded motion (graphpose.sim.replay) and MoCap clips as such motion."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from graphpose.app.cli.main import main
from graphpose.calibrate.retarget.recorded import frame_rate_check, recorded_motion
from graphpose.io.mocap import model_landmarks, read_mocap
from graphpose.io.session_tables import read_reference_keypoints3d
from graphpose.model.kinematics import LANDMARKS, forward_kinematics
from graphpose.sim.replay import RecordedMotion, simulate_replay
from graphpose.sim.simulate import SimulationSettings

CLIP = Path(__file__).parent / "data" / "mocap" / "62_07_first181.bvh"


def test_the_header_rate_is_kept_where_the_hand_moves_as_a_hand_does_and_rescaled_where_not():
    points = model_landmarks(read_mocap(CLIP))
    kept = frame_rate_check(points, 120.0)
    assert kept.chosen_hz == 120.0 and "kept" in kept.note and 0.2 <= kept.wrist_speed_p99_m_s <= 10
    fast = frame_rate_check(points, 120.0 * 16)          # a header 16 x too high: a hand at tens of m/s
    assert fast.chosen_hz < 1920.0 and fast.wrist_speed_p99_m_s <= 10 and "rate taken as" in fast.note
    halvings = np.log2(120.0 * 16 / fast.chosen_hz)
    assert halvings == round(halvings) >= 1 and fast.wrist_speed_p99_m_s * 2 > 10   # the nearest power of two
    with pytest.raises(ValueError, match="not a positive number"):
        frame_rate_check(points, 0.0)


def test_a_clip_becomes_motion_with_its_own_landmarks_in_the_pelvis_frame():
    motion, check = recorded_motion(CLIP)
    assert check.chosen_hz == pytest.approx(120.0, rel=1e-4) and motion.t[0] == 0.0
    assert motion.duration == pytest.approx(1.5, abs=0.02)
    assert motion.landmarks is not None and motion.landmarks.shape == (len(motion.t), len(LANDMARKS), 3)
    # MidHip sits at the pelvis origin in every frame (the pelvis followed per frame)
    np.testing.assert_allclose(motion.landmarks[:, 0], 0.0, atol=1e-9)
    # the re-targeted posture's elbow lies near the clip's own, in the pelvis frame
    fk = forward_kinematics(replace_pelvis(motion), motion.q).landmarks
    e = LANDMARKS.index("RElbow")
    assert np.median(np.linalg.norm(fk[:, e] - motion.landmarks[:, e], axis=1)) < 0.02
    assert "62_07_first181.bvh" in motion.source and "per-frame" in motion.source


def replace_pelvis(motion: RecordedMotion):
    from graphpose.model.geometry import Transform
    from graphpose.model.kinematics import BodyModel

    return BodyModel(motion.lengths, Transform.identity())


def test_a_replayed_session_sees_the_recordings_landmarks_and_follows_its_posture():
    motion, _ = recorded_motion(CLIP)
    sim = simulate_replay(motion, 3, SimulationSettings(camera_rate=30.0))
    session = sim.session
    assert sim.subject is None and session.task is None and "62_07" in sim.motion_source
    assert session.duration == pytest.approx(motion.duration, abs=0.05)
    assert motion.landmarks is not None                          # a recorded clip keeps its own landmarks
    world = session.body.T_world_pelvis.apply(motion.landmarks)
    e = LANDMARKS.index("RElbow")
    at = np.column_stack([np.interp(sim.truth.t, motion.t, world[:, e, a]) for a in range(3)])
    np.testing.assert_allclose(sim.truth_keypoints3d[:, e], at, atol=1e-9)
    stylus = forward_kinematics(session.body, np.column_stack(
        [np.interp(session.robot.t, motion.t, motion.q[:, j]) for j in range(10)])).stylus_position
    measured = session.T_world_robot.apply(session.robot.position)
    assert np.median(np.linalg.norm(measured - stylus, axis=1)) < 0.005
    again = simulate_replay(motion, 3, SimulationSettings(camera_rate=30.0)).session
    np.testing.assert_array_equal(again.keypoints.pixels, session.keypoints.pixels)


def test_recorded_motion_refuses_what_cannot_be_replayed():
    t = np.linspace(0.0, 0.5, 20)
    with pytest.raises(ValueError, match="at least 1 s"):
        RecordedMotion("short", t, np.zeros((20, 10)), replace_pelvis_lengths())
    q = np.zeros((20, 10))
    q[3, 2] = np.nan
    with pytest.raises(ValueError, match="sample 3"):
        RecordedMotion("gap", np.linspace(0, 2, 20), q, replace_pelvis_lengths())


def replace_pelvis_lengths():
    from graphpose.model.kinematics import SegmentLengths

    return SegmentLengths()


def test_simulate_and_simulate_study_replay_motion_and_estimate_scores_the_landmarks_in_mm(tmp_path, capsys):
    clips = tmp_path / "clips"
    clips.mkdir()
    shutil.copy(CLIP, clips / "hammer.bvh")
    one = tmp_path / "one"
    assert main(["simulate", str(one), "--motion", str(clips / "hammer.bvh"), "--seed", "2"]) == 0
    truth = json.loads((one / "truth.json").read_text())
    assert "hammer.bvh" in truth["motion"] and truth["subject"]["segment_lengths_m"]["upper_arm"] > 0.2
    assert read_reference_keypoints3d(one / "reference_keypoints3d.csv").landmarks[:2] == ("MidHip", "Neck")
    study = tmp_path / "study"
    assert main(["simulate-study", str(study), "--motion-from", str(clips), "--no-occlusion"]) == 0
    sessions = json.loads((study / "study.json").read_text())["sessions"]
    assert [s["path"] for s in sessions] == ["clear/hammer"]
    out = tmp_path / "est"
    assert main(["estimate", str(study / "clear" / "hammer"), "--backend", "pf", "--particles", "100",
                 "--out", str(out)]) == 0
    errors = json.loads((out / "summary.json").read_text())["landmark_error_mm"]
    assert set(errors) == {"Neck", "RShoulder", "RElbow", "RWrist", "Grasp"}
    assert all(0 <= e["median_mm"] <= e["p95_mm"] <= e["max_mm"] for e in errors.values())
    assert "landmark error, median / p95 mm" in capsys.readouterr().out
    assert main(["simulate-study", str(tmp_path / "x"), "--motion-from", str(tmp_path / "nothing")]) == 2

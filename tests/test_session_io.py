"""Session folders: write_session and read_session round trips (layouts, dropped frames,
undetected landmarks, full OpenPose people, replacing and interrupted writes), the real OpenPose
folders read as sessions, the session's pieces read alone, and the thinned robot stream.

The readers' error messages and warnings are in test_session_checks.py, the loaders' fuzzing in
test_session_fuzz.py; the sessions they share are in session_cases.py.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from graphpose.io.camera_file import read_camera
from graphpose.io.openpose import landmark_pixels, read_openpose_folder
from graphpose.io.session import KeypointStream, Session
from graphpose.io.session_folder import (
    LandmarkTrack,
    read_frames_csv,
    read_reference_keypoints3d,
    read_robot_csv,
    read_session_toml,
    write_session,
)
from graphpose.model.geometry import Transform
from graphpose.model.keypoints import BODY_25, LAYOUTS, OBSERVED_LANDMARKS
from graphpose.model.kinematics import LANDMARKS, SegmentLengths
from session_cases import OPENPOSE, POSE2SIM_MIDHIP_WORLD, file_lines, make_session, read_quietly, real_session


def assert_sessions_equal(a: Session, b: Session) -> None:
    assert (a.name, a.task, a.subject.name, a.subject.stature, a.subject.sex) == \
        (b.name, b.task, b.subject.name, b.subject.stature, b.subject.sex)
    assert a.subject.lengths == b.subject.lengths
    for stream in ("keypoints", "robot"):
        for name in ("t", "frame", "pixels", "confidence") if stream == "keypoints" else \
                ("t", "position", "linear_velocity", "angular_velocity"):
            np.testing.assert_array_equal(getattr(getattr(a, stream), name), getattr(getattr(b, stream), name),
                                          err_msg=f"{stream}.{name}")
    np.testing.assert_allclose(a.robot.rotation, b.robot.rotation, rtol=0, atol=1e-15)
    assert a.keypoints.layout == b.keypoints.layout and a.keypoints.landmarks == b.keypoints.landmarks
    for name in ("T_world_pelvis", "T_world_robot", "T_grasp_stylus"):
        np.testing.assert_allclose(getattr(a, name).matrix, getattr(b, name).matrix, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(a.camera.camera_matrix, b.camera.camera_matrix)
    np.testing.assert_array_equal(a.camera.distortion, b.camera.distortion)
    np.testing.assert_allclose(a.camera.require_extrinsics().matrix, b.camera.require_extrinsics().matrix,
                               rtol=0, atol=1e-15)
    assert a.camera.image_size == b.camera.image_size
    assert (a.reference is None) == (b.reference is None)
    if a.reference is not None:
        assert b.reference is not None
        np.testing.assert_array_equal(a.reference.t, b.reference.t)
        np.testing.assert_allclose(a.reference.q, b.reference.q, rtol=0, atol=1e-15)


# Round trip.


def test_round_trip_gives_equal_arrays(tmp_path):
    session = make_session()
    write_session(tmp_path / "s", session)
    back, messages = read_quietly(tmp_path / "s")
    assert messages == []
    assert_sessions_equal(session, back)
    assert back.path == tmp_path / "s" and back.keypoints.ambiguous_frames == ()
    files = sorted(p.name for p in (tmp_path / "s").iterdir())
    assert files == ["camera.yml", "frames.csv", "keypoints", "reference.csv", "robot.csv", "session.toml"]
    assert (tmp_path / "s" / "frames.csv").read_text().splitlines()[:2] == ["frame,t", "0,0.013"]
    assert [p.name for p in tmp_path.iterdir()] == ["s"]  # no temporary folder left


@pytest.mark.parametrize("layout", ["COCO_18", "BODY_25B"])
def test_round_trip_other_layouts(tmp_path, layout):
    session = make_session(layout=layout, reference=False)
    write_session(tmp_path / "s", session)
    back, _ = read_quietly(tmp_path / "s")
    assert_sessions_equal(session, back)
    raw = json.loads((tmp_path / "s" / "keypoints" / "video_000000000000_keypoints.json").read_text())
    keypoints = np.array(raw["people"][0]["pose_keypoints_2d"]).reshape(-1, 3)
    assert len(keypoints) == LAYOUTS[layout].size
    hips = [LAYOUTS[layout].names.index(n) for n in ("RHip", "LHip")]
    np.testing.assert_array_equal(keypoints[hips[0]], keypoints[hips[1]])  # MidHip = their mean


def test_round_trip_dropped_frames_undetected_landmarks_and_references(tmp_path):
    frames = np.array([0, 1, 2, 5, 6, 9, 10, 11, 12, 13, 14, 15])
    session = make_session(frames=frames)
    pixels, confidence = np.array(session.keypoints.pixels), np.array(session.keypoints.confidence)
    pixels[2, 3] = np.nan  # RWrist not found
    confidence[2, 3] = 0.0
    pixels[4] = np.nan  # nobody found
    confidence[4] = 0.0
    k = session.keypoints
    stream = KeypointStream(k.t, k.frame, pixels, confidence, k.landmarks, k.layout)
    grasp = Transform(np.eye(3), np.array([0.01, 0.0, -0.02]))
    session = Session(session.name, session.subject, session.camera, stream, session.robot, session.T_world_pelvis,
                      session.T_world_robot, grasp, None, session.reference)
    points = np.random.default_rng(1).normal(size=(len(frames), 6, 3))
    points[3, 2] = np.nan
    track = LandmarkTrack(k.t, points, LANDMARKS)
    write_session(tmp_path / "s", session, reference_keypoints3d=track)
    back, messages = read_quietly(tmp_path / "s")
    assert messages == []
    assert_sessions_equal(session, back)
    assert json.loads((tmp_path / "s" / "keypoints" / "video_000000000006_keypoints.json").read_text())["people"] == []
    back3d = read_reference_keypoints3d(tmp_path / "s" / "reference_keypoints3d.csv")
    assert back3d.landmarks == LANDMARKS
    np.testing.assert_array_equal(back3d.points, points)


def test_round_trip_with_full_openpose_people(tmp_path):
    """The simulator's way: every BODY_25 keypoint, a bystander in some frames, nobody in one."""
    session = make_session()
    rng = np.random.default_rng(3)
    people = []
    for f in range(len(session.keypoints)):
        operator = np.zeros((25, 3))
        for j, name in enumerate(OBSERVED_LANDMARKS):
            operator[BODY_25.sources(name)[0]] = (*session.keypoints.pixels[f, j], session.keypoints.confidence[f, j])
        operator[[0, 5, 6, 7], :2] = rng.uniform(100, 300, (4, 2))
        operator[[0, 5, 6, 7], 2] = 0.6
        bystander = operator.copy()
        bystander[:, 0] = np.where(bystander[:, 2] > 0, bystander[:, 0] * 0.2 + 5.0, 0.0)
        people.append(np.stack([bystander, operator]) if f % 3 == 0 else operator[None])
    write_session(tmp_path / "s", session, keypoint_json=people)
    back, messages = read_quietly(tmp_path / "s")
    assert messages == []
    assert_sessions_equal(session, back)
    raw = read_openpose_folder(tmp_path / "s" / "keypoints", BODY_25)
    for f in range(len(people)):
        np.testing.assert_array_equal(raw.people[f], people[f])


def test_write_session_replaces_a_session_but_nothing_else(tmp_path):
    write_session(tmp_path / "s", make_session(n_frames=10))
    write_session(tmp_path / "s", make_session(n_frames=12, reference=False))
    assert len(list((tmp_path / "s" / "keypoints").iterdir())) == 12
    assert not (tmp_path / "s" / "reference.csv").exists()
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match=r"other: exists, is not empty and holds no session.toml; not replacing it"):
        write_session(tmp_path / "other", make_session())
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="exists and is not a folder"):
        write_session(tmp_path / "file", make_session())
    (tmp_path / "empty").mkdir()
    write_session(tmp_path / "empty", make_session(n_frames=3))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "file", "other", "s"]


def test_write_session_interrupted_leaves_no_half_session(tmp_path, monkeypatch):
    write_session(tmp_path / "s", make_session(n_frames=10))
    before = sorted(p.name for p in (tmp_path / "s" / "keypoints").iterdir())
    import graphpose.io.session_folder as session_io

    calls = {"n": 0}
    original = session_io.openpose_json_text

    def failing(people):
        calls["n"] += 1
        if calls["n"] == 5:
            raise OSError("disk full")
        return original(people)

    monkeypatch.setattr(session_io, "openpose_json_text", failing)
    with pytest.raises(OSError, match="disk full"):
        write_session(tmp_path / "s", make_session(n_frames=20))
    assert sorted(p.name for p in (tmp_path / "s" / "keypoints").iterdir()) == before
    assert [p.name for p in tmp_path.iterdir()] == ["s"]
    calls["n"] = 0
    with pytest.raises(OSError):
        write_session(tmp_path / "new", make_session(n_frames=20))
    assert [p.name for p in tmp_path.iterdir()] == ["s"]


def test_write_session_checks_keypoint_json(tmp_path):
    session = make_session(n_frames=4)
    with pytest.raises(ValueError, match="keypoint_json has 3 frames, the keypoint stream 4"):
        write_session(tmp_path / "s", session, keypoint_json=[np.zeros((1, 25, 3))] * 3)
    with pytest.raises(ValueError,
                       match=r"keypoint_json frame 0: expected shape \(P, 25, 3\) for BODY_25, got \(1, 18, 3\)"):
        write_session(tmp_path / "s", session, keypoint_json=[np.zeros((1, 18, 3))] * 4)
    bad = np.zeros((1, 25, 3))
    bad[0, 3] = (10.0, 10.0, 1.2)
    with pytest.raises(ValueError, match=r"keypoint_json frame 2: people\[0\] keypoint 3 RElbow: confidence 1.2"):
        write_session(tmp_path / "s", session, keypoint_json=[np.zeros((0, 25, 3))] * 2 + [bad, bad])
    assert not (tmp_path / "s").exists()


# The real OpenPose folders as sessions.


def test_raga_1person_session(tmp_path):
    folder = real_session(tmp_path / "raga1", OPENPOSE / "raga_1person", "BODY_25", (1920, 1080), 25.0,
                          chair_px=(880.0, 745.0))
    session, messages = read_quietly(folder)
    assert messages == []
    k = session.keypoints
    assert len(k) == 125 and k.layout == "BODY_25" and k.ambiguous_frames == ()
    np.testing.assert_array_equal(k.t, np.arange(125) / 25.0)
    raw = read_openpose_folder(OPENPOSE / "raga_1person", BODY_25)
    pixels, confidence = landmark_pixels(np.stack([p[0] for p in raw.people]), BODY_25)
    np.testing.assert_array_equal(k.pixels, pixels)
    np.testing.assert_array_equal(k.confidence, confidence)
    assert np.all(k.confidence[:, 1:4] >= 0.3)  # the right arm is always detected (SOURCES.md)


def test_raga_3people_session_tracks_the_person_at_the_chair(tmp_path):
    raw = read_openpose_folder(OPENPOSE / "raga_3people", BODY_25)
    chair = landmark_pixels(raw.people[0][1], BODY_25, ("MidHip",))[0][0]
    folder = real_session(tmp_path / "raga3", OPENPOSE / "raga_3people", "BODY_25", (768, 576), 25.0,
                          chair_px=tuple(chair))
    session, messages = read_quietly(folder)
    assert messages == []
    neck = session.keypoints.pixels[:, 0]
    assert np.all(np.abs(neck[:, 0] - neck[0, 0]) < 30)  # the same (seated) person all along
    assert abs(session.keypoints.pixels[0, 4, 0] - chair[0]) < 1e-9


def test_pose2sim_body25b_session_with_its_real_camera(tmp_path):
    camera = read_camera(OPENPOSE / "pose2sim_balancing_body25b" / "cam01_opencv.yml")
    assert camera.image_size is not None
    folder = real_session(tmp_path / "p2s", OPENPOSE / "pose2sim_balancing_body25b" / "cam01_json", "BODY_25B",
                          camera.image_size, 60.0, camera=camera, chair_world=POSE2SIM_MIDHIP_WORLD)
    session, messages = read_quietly(folder)
    assert messages == []
    k = session.keypoints
    assert len(k) == 100 and k.layout == "BODY_25B" and k.ambiguous_frames == ()
    assert np.all(k.pixels[:, 1, 0] > 250)  # RShoulder: the participant, not the bystander at u < 120
    assert np.all(k.confidence[:, 1] > 0)


# The session's pieces, and the thinned robot stream.


def test_pieces_read_alone(valid_folder):
    config = read_session_toml(valid_folder / "session.toml")
    assert config.layout == "BODY_25" and config.subject.stature == 1.68 and config.task == "a"
    assert config.files["robot"] == valid_folder / "robot.csv"
    frames = read_frames_csv(valid_folder / "frames.csv")
    assert len(frames) == 25 and frames.missing_count == 0 and frames.frame_period == pytest.approx(0.04)
    assert frames.missing_frames().size == 0
    robot = read_robot_csv(valid_folder / "robot.csv")
    assert len(robot) == len(file_lines(valid_folder / "robot.csv")) - 1 == 205 and robot.rotation.shape == (205, 3, 3)


def test_files_table_and_stature_only(copy_of):
    folder = copy_of()
    (folder / "robot.csv").rename(folder / "stylus_200hz.csv")
    (folder / "keypoints").rename(folder / "openpose_json")
    text = (folder / "session.toml").read_text()
    text = text.replace("[subject.segment_lengths_m]\ntorso", "[unused]\ntorso")
    text = text.replace("[keypoints]",
                        '[files]\nrobot = "stylus_200hz.csv"\nkeypoints = "openpose_json"\n\n[keypoints]')
    (folder / "session.toml").write_text(text.replace("[unused]", "[subject.unused]"))
    session, messages = read_quietly(folder)
    assert session.subject.lengths == SegmentLengths.from_stature(1.68)
    assert any("unknown keys ignored" in m for m in messages)


def test_thinned_robot_keeps_every_kth_sample_down_to_the_rate_asked():
    from graphpose.io.session import thinned_robot
    from graphpose.sim.simulate import SimulationSettings, simulate_session

    session = simulate_session(1, "a", 1, SimulationSettings(duration=1.0)).session      # the robot at 200 Hz
    for rate, k in ((100.0, 2), (80.0, 3), (200.0, 1), (1000.0, 1)):
        thinned = thinned_robot(session, rate)
        np.testing.assert_array_equal(thinned.robot.t, session.robot.t[::k])
        np.testing.assert_array_equal(thinned.robot.angular_velocity, session.robot.angular_velocity[::k])
        assert thinned.keypoints is session.keypoints
    with pytest.raises(ValueError, match="max_rate_hz must be positive"):
        thinned_robot(session, 0.0)


def test_the_checks_session_is_the_one_read_session_reads(copy_of):
    """``estimate`` reads the folder once: the session of the parts ``graphpose check`` read is
    read_session's, with the checks' warnings too (a dropped keypoint file), and robot-only (the
    bundled camera standing in); none when the checks found an error."""
    from graphpose.app.cli.check import inspected_session

    folder = copy_of()
    (folder / "keypoints" / "video_000000000007_keypoints.json").write_text("{")
    report, session = inspected_session(folder)
    assert report["errors"] == [] and any("dropped 1 of 25" in w for w in report["warnings"])
    read, _ = read_quietly(folder)
    assert session is not None and session.path == read.path and session.unknown == read.unknown
    assert_sessions_equal(session, read)
    np.testing.assert_array_equal(session.robot.rotation, read.robot.rotation)
    robot_only = copy_of("robot_only")
    shutil.rmtree(robot_only / "keypoints")
    (robot_only / "frames.csv").unlink()
    report, session = inspected_session(robot_only, sensors="robot")
    read, _ = read_quietly(robot_only)
    assert report["errors"] == [] and session is not None and len(session.keypoints) == 0
    assert_sessions_equal(session, read)
    assert session.camera.fx == read.camera.fx
    (robot_only / "robot.csv").write_text("t,x_m\n")
    report, session = inspected_session(robot_only, sensors="robot")
    assert report["errors"] and session is None


def test_events_are_the_observations_one_at_a_time():
    """Time order, the robot first at equal times; the same as observations()."""
    from dataclasses import replace

    from graphpose.io.session import RobotStream

    base = make_session(n_frames=4, reference=False)
    kp = base.keypoints
    keypoints = replace(kp, t=np.array([0.0, 0.1, 0.2, 0.25]))
    robot_t = np.array([0.0, 0.05, 0.1, 0.3, 0.4])
    n = len(robot_t)
    robot = RobotStream(robot_t, np.zeros((n, 3)), np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3)), np.zeros((n, 3)))
    session = replace(base, keypoints=keypoints, robot=robot)
    events = list(session.events())
    assert events == [(0.0, 0, 0), (0.0, 1, 0), (0.05, 0, 1), (0.1, 0, 2), (0.1, 1, 1), (0.2, 1, 2),
                      (0.25, 1, 3), (0.3, 0, 3), (0.4, 0, 4)]
    times, kinds, index = session.observations()
    assert events == list(zip(times.tolist(), kinds.tolist(), index.tolist()))
    assert session.n_observations == len(events) and session.start == 0.0
    no_robot = replace(session, robot=RobotStream(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3, 3)),
                                                  np.zeros((0, 3)), np.zeros((0, 3))))
    assert [e[1] for e in no_robot.events()] == [1, 1, 1, 1] and no_robot.start == 0.0
    empty = replace(no_robot, keypoints=replace(kp, t=np.zeros(0), frame=np.zeros(0, np.int64),
                                                pixels=np.zeros((0, 5, 2)), confidence=np.zeros((0, 5))))
    assert list(empty.events()) == [] and empty.start is None


def test_a_landmark_track_shares_read_only_arrays_and_copies_the_others():
    t = np.arange(3.0)
    points = np.zeros((3, 2, 3))
    track = LandmarkTrack(t, points, ("Neck", "RElbow"))
    assert not np.shares_memory(track.points, points) and not track.points.flags.writeable
    points.setflags(write=False)
    shared = LandmarkTrack(t, points, ("Neck", "RElbow"))
    assert shared.points is points


def test_session_landmark_errors_in_blocks_are_the_whole_tracks(tmp_path, rng):
    """The landmark errors against reference_keypoints3d.csv, the estimate's landmarks taken a
    block at a time: those of landmark_error_m on the whole track (gaps, times outside the
    reference's span)."""
    from dataclasses import replace

    from graphpose.app.metrics import landmark_error_m, session_landmark_errors
    from graphpose.model.joints import sample_uniform
    from graphpose.model.kinematics import LANDMARK_BLOCK, forward_kinematics

    session = make_session(n_frames=4, reference=False)
    n = LANDMARK_BLOCK + 300
    t = np.arange(n) / 30.0
    q = sample_uniform(rng, n)
    ref_t = t[100:-50] + 0.01
    ref = forward_kinematics(session.body, sample_uniform(rng, len(ref_t))).landmarks
    ref[200:260, 2] = np.nan     # a gap
    write_session(tmp_path / "s", session, reference_keypoints3d=LandmarkTrack(ref_t, ref, LANDMARKS))
    session = replace(session, path=tmp_path / "s")
    errors = session_landmark_errors(session, t, q, session.body)
    whole = landmark_error_m(t, forward_kinematics(session.body, q).landmarks, LANDMARKS, ref_t, ref, LANDMARKS)
    assert errors is not None and errors.keys() == whole.keys() and len(errors)
    for name in whole:
        np.testing.assert_array_equal(errors[name], whole[name])

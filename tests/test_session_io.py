"""Session folders: round trip, the real OpenPose folders as sessions, the broken-session corpus,
warnings for recoverable problems, fuzzing of every loader, and ``graphpose check``.

The broken sessions are built from a tiny valid session by :data:`BROKEN` (one mutation each);
``python tests/test_session_io.py DIR`` writes them all to DIR to look at (tests/data/broken_sessions/).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import re
import shutil
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from graphpose.app.cli.check import inspect_session
from graphpose.app.cli.demo import T_WORLD_ROBOT, default_camera, demo_motion
from graphpose.io.camera_file import read_camera
from graphpose.io.openpose import landmark_pixels, read_openpose_folder
from graphpose.io.session import KeypointStream, PostureTrack, RobotStream, Session, Subject
from graphpose.io.session_folder import (
    LandmarkTrack,
    SessionWarning,
    read_frames_csv,
    read_reference_keypoints3d,
    read_robot_csv,
    read_session,
    read_session_toml,
    write_session,
)
from graphpose.model.camera import Camera, camera_pose_looking_at
from graphpose.model.geometry import Transform
from graphpose.model.keypoints import BODY_25, LAYOUTS, OBSERVED_LANDMARKS
from graphpose.model.kinematics import LANDMARKS, BodyModel, SegmentLengths, forward_kinematics, stylus_twist

DATA = Path(__file__).parent / "data"
OPENPOSE = DATA / "openpose"
POSE2SIM_MIDHIP_WORLD = (-1.42978517, 0.01958798, 0.90513335)  # see tests/data/openpose/SOURCES.md


# A tiny valid session: the demo motion through the model, the bundled camera, 200 Hz robot.


def make_session(n_frames: int = 25, fps: float = 25.0, robot_rate: float = 200.0, layout: str = "BODY_25",
                 frames: np.ndarray | None = None, reference: bool = True, name: str = "S01_a") -> Session:
    lengths = SegmentLengths.from_stature(1.68)
    body = BodyModel(lengths)
    camera = default_camera()
    frame = np.arange(n_frames) if frames is None else np.asarray(frames)
    t_cam = 0.013 + frame / fps
    q, _ = demo_motion(t_cam)
    kin = forward_kinematics(body, q)
    uv, _ = camera.project(kin.landmarks[:, [LANDMARKS.index(n) for n in OBSERVED_LANDMARKS]])
    confidence = 0.5 + 0.4 * np.abs(np.sin(np.arange(uv[..., 0].size))).reshape(uv.shape[:2])
    keypoints = KeypointStream(t_cam, frame, uv, confidence, OBSERVED_LANDMARKS, layout)
    t_rob = np.arange(int(np.ceil((t_cam[-1] + 0.05) * robot_rate))) / robot_rate
    q_rob, qdot_rob = demo_motion(t_rob)
    robot_kin = forward_kinematics(body, q_rob, jacobians=True)
    twist = stylus_twist(robot_kin, qdot_rob)
    T = T_WORLD_ROBOT.inverse()
    robot = RobotStream(t_rob, T.apply(robot_kin.stylus_position), T.rotation @ robot_kin.stylus_rotation,
                        twist[:, :3] @ T.rotation.T, twist[:, 3:] @ T.rotation.T)
    return Session(name, Subject("S01", lengths, 1.68, "female"), camera, keypoints, robot, body.T_world_pelvis,
                   T_WORLD_ROBOT, Transform.identity(), task="a",
                   reference=PostureTrack(t_cam, q) if reference else None)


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


@pytest.fixture(scope="module")
def valid_folder(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("valid") / "session"
    write_session(folder, make_session())
    return folder


@pytest.fixture
def copy_of(valid_folder, tmp_path):
    def copy(name: str = "session") -> Path:
        target = tmp_path / name
        shutil.copytree(valid_folder, target)
        return target
    return copy


def read_quietly(folder: Path, **kwargs) -> tuple[Session, list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        session = read_session(folder, **kwargs)
    assert all(issubclass(w.category, SessionWarning) for w in caught), [str(w.message) for w in caught]
    return session, [str(w.message) for w in caught]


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


def real_session(folder: Path, keypoints: Path, layout: str, image_size: tuple[int, int], fps: float,
                 chair_px: tuple[float, float] | None = None, camera: Camera | None = None,
                 chair_world: tuple[float, float, float] | None = None) -> Path:
    """A session around real OpenPose files: a camera (made up, or the real one), the chair where
    ``chair_px`` looks (or at ``chair_world``), frames at ``fps`` and a synthetic robot."""
    folder.mkdir(parents=True)
    shutil.copytree(keypoints, folder / "keypoints")
    if camera is None:
        w, h = image_size
        T_world_camera = camera_pose_looking_at((-3.0, 0.0, 1.2), (0.0, 0.0, 0.8))
        camera = Camera(np.array([[0.9 * w, 0, w / 2], [0, 0.9 * w, h / 2], [0, 0, 1.0]]), np.zeros(0), image_size,
                        T_world_camera.inverse())
    if chair_world is not None:
        chair = np.asarray(chair_world, dtype=float)
    elif chair_px is not None:
        ray = np.array([(chair_px[0] - camera.cx) / camera.fx, (chair_px[1] - camera.cy) / camera.fy, 1.0])
        chair = camera.require_extrinsics().inverse().apply(3.0 * ray)
    else:
        raise ValueError("real_session needs the chair's pixel (chair_px) or its world position (chair_world)")
    session = make_session(n_frames=2, reference=False)
    pelvis = Transform(session.T_world_pelvis.rotation, chair)
    frames = np.array(sorted(int(p.name.rsplit(".", 2)[-2].split("_")[-2] if "_keypoints" in p.name
                                 else p.name.split(".")[1]) for p in (folder / "keypoints").iterdir()))
    t = frames / fps
    stub = Session("real", session.subject, camera, KeypointStream(t, frames, np.zeros((len(t), 5, 2)),
                                                                      np.zeros((len(t), 5)), layout=layout),
                   make_session(n_frames=int(len(t) * 25 / fps) + 2, reference=False).robot, pelvis,
                   pelvis @ session.T_world_pelvis.inverse() @ T_WORLD_ROBOT)   # the robot moves with the chair
    scratch = folder.parent / f"{folder.name}-scratch"
    write_session(scratch, stub)
    for name in ("session.toml", "camera.yml", "frames.csv", "robot.csv"):
        shutil.copy(scratch / name, folder / name)
    shutil.rmtree(scratch)
    return folder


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


# The broken sessions: each bad input, one at a time, with its error (file and line or frame).


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


def _set_lines(path: Path, lines: list[str]) -> None:
    path.write_text("\n".join(lines) + "\n")


def _edit_line(name: str, line: int, edit):
    def mutate(folder: Path) -> None:
        lines = _lines(folder / name)
        lines[line - 1] = edit(lines[line - 1])
        _set_lines(folder / name, lines)
    return mutate


def _set_field(name: str, line: int, column: str, value: str):
    def mutate(folder: Path) -> None:
        lines = _lines(folder / name)
        index = lines[0].split(",").index(column)
        fields = lines[line - 1].split(",")
        fields[index] = value
        lines[line - 1] = ",".join(fields)
        _set_lines(folder / name, lines)
    return mutate


def _scale_columns(name: str, columns: tuple[str, ...], factor: float, line: int | None = None):
    def mutate(folder: Path) -> None:
        lines = _lines(folder / name)
        header = lines[0].split(",")
        for i in range(1, len(lines)) if line is None else (line - 1,):
            fields = lines[i].split(",")
            for c in columns:
                fields[header.index(c)] = repr(float(fields[header.index(c)]) * factor)
            lines[i] = ",".join(fields)
        _set_lines(folder / name, lines)
    return mutate


def _drop_columns(name: str, columns: tuple[str, ...]):
    def mutate(folder: Path) -> None:
        lines = _lines(folder / name)
        keep = [i for i, h in enumerate(lines[0].split(",")) if h not in columns]
        _set_lines(folder / name, [",".join(line.split(",")[i] for i in keep) for line in lines])
    return mutate


def _json(frame: int) -> str:
    return f"keypoints/video_{frame:012d}_keypoints.json"


def _edit_json(frames, edit):
    def mutate(folder: Path) -> None:
        for frame in frames:
            path = folder / _json(frame)
            path.write_bytes(edit(path.read_bytes()))
    return mutate


def _edit_keypoints(frames, edit):
    def change(data: bytes) -> bytes:
        document = json.loads(data)
        values = document["people"][0]["pose_keypoints_2d"]
        document["people"][0]["pose_keypoints_2d"] = edit(values)
        return json.dumps(document).encode()
    return _edit_json(frames, change)


def _replace(name: str, old: str, new: str):
    def mutate(folder: Path) -> None:
        text = (folder / name).read_text()
        assert old in text, (name, old)
        (folder / name).write_text(text.replace(old, new, 1))
    return mutate


def _remove(name: str):
    def mutate(folder: Path) -> None:
        path = folder / name
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    return mutate


def _yaml_without(*nodes: str):
    def mutate(folder: Path) -> None:
        out, skipping = [], False
        for line in _lines(folder / "camera.yml"):
            if any(line.startswith(f"{node}:") for node in nodes):
                skipping = True
                continue
            if skipping and line.startswith("   "):
                continue
            skipping = False
            out.append(line)
        _set_lines(folder / "camera.yml", out)
    return mutate


def _nan_at(values, index=0):
    return values[:index] + [float("nan")] + values[index + 1:]


def _robot_spinning(folder: Path) -> None:
    _scale_columns("robot.csv", ("wx_rad_s", "wy_rad_s", "wz_rad_s"), 35.0)(folder)


P = r"[^ ]*"  # the folder part of a path
BROKEN: list[tuple[str, object, str, dict]] = [
    # name, mutation, the error (regex), read_session keyword arguments
    ("json_truncated", _edit_json([7], lambda d: d[:300]),
     rf"{P}keypoints/video_000000000007_keypoints.json \(frame 7\): line 1 column 301: truncated JSON",
     {"strict": True}),
    ("json_malformed", _edit_json([3], lambda d: d.replace(b",", b";", 1)),
     r"video_000000000003_keypoints.json \(frame 3\): line 1 column 15: invalid JSON: Expecting ',' delimiter",
     {"strict": True}),
    ("json_many_truncated", _edit_json([2, 5, 9], lambda d: d[:-40]),
     r"keypoints: 3 of 25 keypoint files are unusable \(more than 5%\); first: "
     r"\S*video_000000000002_keypoints.json \(frame 2\): line 1 column \d+: truncated JSON", {}),
    ("json_random_bytes", _edit_json([4, 8], lambda d: bytes(0x80 + i % 64 for i in range(500))),
     r"2 of 25 keypoint files are unusable.*video_000000000004_keypoints.json \(frame 4\): not UTF-8 text", {}),
    ("json_empty", _edit_json([1, 11], lambda d: b""),
     r"video_000000000001_keypoints.json \(frame 1\): empty file", {}),
    ("json_wrong_keypoint_count", _edit_keypoints(range(25), lambda v: v[:54]),
     r"25 of 25 keypoint files are unusable.*\(frame 0\): people\[0\]\.pose_keypoints_2d has 54 numbers, expected 75 "
     r"\(BODY_25: 25 keypoints x \(x, y, c\)\); 18 keypoints is COCO_18", {}),
    ("json_layout_mismatch", _replace("session.toml", 'layout = "BODY_25"', 'layout = "COCO_18"'),
     r"\(frame 0\): people\[0\]\.pose_keypoints_2d has 75 numbers, expected 54 "
     r".*25 keypoints is BODY_25 or BODY_25B", {}),
    ("json_nan", _edit_keypoints([4], lambda v: _nan_at(v, 3)),
     r"video_000000000004_keypoints.json \(frame 4\): people\[0\]\.pose_keypoints_2d\[3\] \(keypoint 1 Neck, x\) is "
     r"nan, expected a finite number", {"strict": True}),
    ("json_confidence_above_1", _edit_keypoints([6], lambda v: v[:5] + [7.5] + v[6:]),
     r"\(frame 6\): people\[0\] keypoint 1 Neck: confidence 7.5 is outside \[0, 1\]", {"strict": True}),
    ("json_outside_image", _edit_keypoints([6], lambda v: v[:3] + [99999.0] + v[4:]),
     r"\(frame 6\): people\[0\] keypoint 1 Neck: x = 99999.0 px is far outside the 640x480 image", {"strict": True}),
    ("keypoints_missing", _remove("keypoints"), rf"{P}keypoints: keypoint folder not found", {}),
    ("frames_out_of_order", _replace("frames.csv", "frame,t\n0,", "frame,t\n1000,"),
     r"frames.csv line 3: frame 1 comes after frame 1000 \(line 2\): list each frame once, in increasing order", {}),
    ("frames_match_no_keypoints", lambda f: _set_lines(f / "frames.csv", _lines(f / "frames.csv")[:1] + [
        f"{int(line.split(',')[0]) + 1000},{line.split(',')[1]}" for line in _lines(f / "frames.csv")[1:]]),
     r"keypoints: no frame has both a usable keypoint file and a time in frames.csv", {}),
    ("frames_nan_time", _set_field("frames.csv", 5, "t", "nan"),
     rf"{P}frames.csv line 5: t = nan: expected a finite number", {}),
    ("frames_not_increasing", _set_field("frames.csv", 8, "t", "0.1"),
     r"frames.csv line 8: t = 0.1 s is not after 0.213\d* s \(line 7\): frame times must strictly increase", {}),
    ("frames_repeated", _set_field("frames.csv", 6, "frame", "3"),
     r"frames.csv line 6: frame 3 repeats frame 3 \(line 5\): list each frame once, in increasing order", {}),
    ("frames_not_integer", _set_field("frames.csv", 4, "frame", "2.5"),
     r"frames.csv line 4: frame = 2.5 is not a frame number", {}),
    ("frames_missing_column", _replace("frames.csv", "frame,t", "frame,time"),
     r"frames.csv line 1: missing column t \(expected the header frame,t; found frame,time\)", {}),
    ("frames_text", _set_field("frames.csv", 4, "t", "abc"), r"frames.csv line 4: t = 'abc' is not a number", {}),
    ("frames_empty", lambda f: (f / "frames.csv").write_text(""), r"frames.csv line 1: empty file", {}),
    ("robot_missing_columns", _drop_columns("robot.csv", ("wx_rad_s", "wy_rad_s", "wz_rad_s")),
     rf"{P}robot.csv line 1: missing columns wx_rad_s, wy_rad_s, wz_rad_s \(expected the header t,x_m,", {}),
    ("robot_quaternion_not_unit", _scale_columns("robot.csv", ("qw", "qx", "qy", "qz"), 1.1, line=10),
     r"robot.csv line 10: quaternion \(qw, qx, qy, qz\) = \[.*\] has norm 1.1, expected a unit quaternion", {}),
    ("robot_angular_velocity_in_deg_s", _scale_columns("robot.csv", ("wx_rad_s", "wy_rad_s", "wz_rad_s"), 180 / np.pi),
     r"robot.csv: the angular velocity \(wx_rad_s, wy_rad_s, wz_rad_s\) is 57.\d times the rate of change of the "
     r"stylus orientation: it looks like deg/s, but robot.csv holds rad/s", {}),
    ("robot_angular_velocity_too_fast", _robot_spinning,
     r"robot.csv line \d+: angular speed [\d.]+ rad/s exceeds 20 rad/s \(a hand-held stylus does not move that "
     r"fast\) in \d+ of \d+ samples: are wx_rad_s, wy_rad_s, wz_rad_s in deg/s\?", {}),
    ("robot_velocity_in_mm_s", _scale_columns("robot.csv", ("vx_m_s", "vy_m_s", "vz_m_s"), 1000.0),
     r"robot.csv: the linear velocity \(vx_m_s, vy_m_s, vz_m_s\) is 1\d\d\d.\d times .* it looks like mm/s", {}),
    ("robot_millimetres", _scale_columns("robot.csv", ("x_m", "y_m", "z_m"), 1000.0),
     r"robot.csv line 2: the stylus point \(x_m, y_m, z_m\) = .* is \d+ m from the robot base \(at most 5 m\): "
     r"are these millimetres\?", {}),
    ("robot_nan", _set_field("robot.csv", 12, "x_m", "nan"),
     r"robot.csv line 12: x_m = nan: expected a finite number", {}),
    ("robot_infinite", _set_field("robot.csv", 12, "vy_m_s", "1e999"),
     r"robot.csv line 12: vy_m_s = inf: expected a finite number", {}),
    ("robot_not_increasing", lambda f: _set_field("robot.csv", 20, "t", _lines(f / "robot.csv")[18].split(",")[0])(f),
     r"robot.csv line 20: t = 0.085 s is not after 0.085 s \(line 19\): robot sample times must strictly increase", {}),
    ("robot_huge_time", _set_field("robot.csv", 3, "t", "1e300"),
     r"robot.csv line 3: t = 1e\+300 s is not a plausible time", {}),
    ("robot_short_row", _edit_line("robot.csv", 30, lambda s: s.rsplit(",", 1)[0]),
     r"robot.csv line 30: 13 comma-separated values, expected 14", {}),
    ("robot_text", _set_field("robot.csv", 7, "qx", "0.1.2"), r"robot.csv line 7: qx = '0.1.2' is not a number", {}),
    ("robot_no_samples", lambda f: _set_lines(f / "robot.csv", _lines(f / "robot.csv")[:1]),
     r"robot.csv: 0 samples; a robot trajectory needs at least 2", {}),
    ("robot_missing", _remove("robot.csv"), r"robot.csv: robot trajectory \(robot.csv\) not found", {}),
    ("camera_no_intrinsics", _yaml_without("camera_matrix"),
     rf"{P}camera.yml: no camera matrix \(expected a node named camera_matrix", {}),
    ("camera_no_extrinsics", _yaml_without("rvec", "tvec"),
     r"camera.yml: no extrinsics \(rvec and tvec\): a session's camera must be placed in the world", {}),
    ("camera_not_yaml", lambda f: (f / "camera.yml").write_text("{{{ not yaml"),
     r"camera.yml: not a readable OpenCV FileStorage file", {}),
    ("toml_invalid", _replace("session.toml", 'task = "a"', 'task = "a'),
     rf"{P}session.toml: invalid TOML: .*\(at line 3, column \d+\)", {}),
    ("toml_quaternion_not_unit", _replace("session.toml", "quaternion_wxyz = [0.7071067811865476, 0.7071067811865475",
                                          "quaternion_wxyz = [1.0, 1.0"),
     r"session.toml line 21: \[geometry.world_pelvis\] quaternion_wxyz = \[1.0, 1.0, 0.0, 0.0\] has norm 1.41421, "
     r"expected a unit quaternion", {}),
    ("toml_translation",
     _replace("session.toml", "translation_m = [0.65, -0.25, 0.72]", "translation_m = [0.65, -0.25]"),
     r"session.toml line 23: \[geometry.world_robot\] translation_m = \[0.65, -0.25\]: expected 3 numbers, metres", {}),
    ("toml_format", _replace("session.toml", "graphpose-session/1", "graphpose-session/9"),
     r"session.toml line 1: format = 'graphpose-session/9': this graphpose reads 'graphpose-session/1'", {}),
    ("toml_no_stature_or_lengths", lambda f: (_replace("session.toml", "stature_m = 1.68\n", "")(f),
                                              _replace("session.toml", "[subject.segment_lengths_m]", "[unused]")(f)),
     r"session.toml line 5: \[subject\]: needs stature_m or a \[subject.segment_lengths_m\] table", {}),
    ("toml_stature_in_cm", _replace("session.toml", "stature_m = 1.68", "stature_m = 168"),
     r"session.toml line 7: \[subject\] stature_m = 168.0: expected a stature in metres", {}),
    ("toml_bad_layout", _replace("session.toml", 'layout = "BODY_25"', 'layout = "BODY_18"'),
     r"session.toml line 17: \[keypoints\] layout = 'BODY_18': expected one of BODY_25, COCO_18, BODY_25B", {}),
    ("toml_no_geometry", lambda f: (f / "session.toml").write_text(
        (f / "session.toml").read_text().split("[geometry.world_pelvis]")[0]),
     r"session.toml: no \[geometry\] table", {}),
    ("toml_missing", _remove("session.toml"), r"session.toml: not found", {}),
    ("reference_not_degrees", _set_field("reference.csv", 4, "torso_flexion_deg", "5000"),
     r"reference.csv line 4: torso_flexion_deg = 5000.0 is not an angle in degrees \(expected within \+-360\)", {}),
    ("reference_missing_column", _drop_columns("reference.csv", ("wrist_deviation_deg",)),
     r"reference.csv line 1: missing column wrist_deviation_deg", {}),
    ("reference_time_nan", _set_field("reference.csv", 3, "t", "nan"),
     r"reference.csv line 3: t = nan: expected a finite number", {}),
]


def build_broken(valid: Path, target: Path, name: str) -> Path:
    mutate = {case[0]: case[1] for case in BROKEN}[name]
    shutil.copytree(valid, target)
    mutate(target)  # type: ignore[operator]
    return target


@pytest.mark.parametrize("name, message, kwargs", [(c[0], c[2], c[3]) for c in BROKEN], ids=[c[0] for c in BROKEN])
def test_broken_session(valid_folder, tmp_path, name, message, kwargs):
    folder = build_broken(valid_folder, tmp_path / name, name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SessionWarning)
        with pytest.raises(ValueError) as info:
            read_session(folder, **kwargs)
    assert re.search(message, str(info.value)), str(info.value)
    assert str(folder) in str(info.value)  # the file is named by its path


def test_broken_corpus_readme_lists_every_case():
    readme = (DATA / "broken_sessions" / "README.md").read_text()
    for name, *_ in BROKEN:
        assert f"`{name}`" in readme, name


# Recoverable problems: warnings that count and name the dropped frames.


def test_a_few_bad_keypoint_files_are_dropped_with_a_warning(copy_of):
    folder = copy_of()
    (folder / _json(7)).write_bytes((folder / _json(7)).read_bytes()[:200])
    with pytest.warns(SessionWarning, match=r"keypoints: dropped 1 of 25 frames whose keypoint file is unusable: "
                                            r"video_000000000007_keypoints.json: line 1 column 201: truncated JSON"):
        session = read_session(folder)
    assert 7 not in session.keypoints.frame and len(session.keypoints) == 24
    with pytest.raises(ValueError, match=r"1 of 25 keypoint files are unusable; first: .*\(frame 7\)"):
        read_session(folder, strict=True)
    with pytest.raises(ValueError, match=r"more than 0%"):
        read_session(folder, max_bad_fraction=0.0)


def test_frames_without_time_or_without_file_are_dropped_with_a_warning(copy_of):
    folder = copy_of()
    lines = _lines(folder / "frames.csv")
    _set_lines(folder / "frames.csv", lines[:4] + lines[6:])  # no time for frames 3 and 4
    (folder / _json(10)).unlink()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        session = read_session(folder)
    messages = [str(w.message) for w in caught]
    assert len(messages) == 2, messages
    assert re.search(r"keypoints: dropped 2 frames with a keypoint file but no time in frames.csv: "
                     r"3 \(video_000000000003_keypoints.json\), 4 \(video_000000000004_keypoints.json\)", messages[0])
    assert re.search(r"frames.csv: dropped 1 frame listed with a time but without a keypoint file in keypoints/: "
                     r"frames 10", messages[1])
    assert not {3, 4, 10} & set(session.keypoints.frame.tolist()) and len(session.keypoints) == 22
    with pytest.raises(ValueError, match=r"no time in frames.csv.*\(strict mode\)"):
        read_session(folder, strict=True)


def test_ambiguous_frames_are_kept_listed_and_warned(tmp_path):
    session = make_session(n_frames=6)
    people = []
    for f in range(6):
        operator = np.zeros((25, 3))
        for j, name in enumerate(OBSERVED_LANDMARKS):
            operator[BODY_25.sources(name)[0]] = (*session.keypoints.pixels[f, j], session.keypoints.confidence[f, j])
        left, right = operator.copy(), operator.copy()
        left[:, 0] -= np.where(left[:, 2] > 0, 10.0, 0.0)
        right[:, 0] += np.where(right[:, 2] > 0, 10.0, 0.0)
        people.append(np.stack([left, right]) if f in (2, 4) else operator[None])
    write_session(tmp_path / "s", session, keypoint_json=people)
    with pytest.warns(SessionWarning, match=r"the operator is ambiguous \(two people nearly equally close to the "
                                            r"chair or to the previous operator\) in 2 of 6 frames: 2, 4"):
        back = read_session(tmp_path / "s")
    assert back.keypoints.ambiguous_frames == (2, 4)


def test_unknown_keys_and_columns_and_reference_gaps_are_warnings(copy_of):
    folder = copy_of()
    _replace("session.toml", "stature_m = 1.68", "stature_m = 1.68\nheight = 1.68")(folder)
    _replace("robot.csv", "wz_rad_s\n", "wz_rad_s,force_n\n")(folder)
    lines = _lines(folder / "robot.csv")
    _set_lines(folder / "robot.csv", lines[:1] + [line + ",0.5" for line in lines[1:]])
    _set_field("reference.csv", 6, "elbow_flexion_deg", "nan")(folder)
    _, messages = read_quietly(folder)
    assert any(re.search(r"unknown keys ignored: \S*session.toml line 8: \[subject\] height", m) for m in messages)
    assert any(re.search(r"robot.csv line 1: ignored column force_n", m) for m in messages)
    assert any(re.search(r"reference.csv: dropped 1 of 25 rows with a missing joint angle \(lines 6\)", m)
               for m in messages), messages


def test_angular_spikes_are_a_warning(copy_of):
    folder = copy_of()
    _set_field("robot.csv", 40, "wx_rad_s", "30.0")(folder)
    with pytest.warns(SessionWarning, match=r"robot.csv: angular speed above 20 rad/s in 1 sample \(lines 40\)"):
        read_session(folder)


def test_pieces_read_alone(valid_folder):
    config = read_session_toml(valid_folder / "session.toml")
    assert config.layout == "BODY_25" and config.subject.stature == 1.68 and config.task == "a"
    assert config.files["robot"] == valid_folder / "robot.csv"
    frames = read_frames_csv(valid_folder / "frames.csv")
    assert len(frames) == 25 and frames.missing_count == 0 and frames.frame_period == pytest.approx(0.04)
    assert frames.missing_frames().size == 0
    robot = read_robot_csv(valid_folder / "robot.csv")
    assert len(robot) == len(_lines(valid_folder / "robot.csv")) - 1 == 205 and robot.rotation.shape == (205, 3, 3)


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


# Fuzzing: every failure is the documented ValueError naming the file, never another exception;
# whatever loads is finite where an estimator will read it.

FUZZ = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def small_folder(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("small") / "session"
    write_session(folder, make_session(n_frames=8))
    return folder


def _load_or_located_error(folder: Path, name: str) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        try:
            session = read_session(folder)
        except ValueError as exc:
            assert name in str(exc) or (name.startswith("keypoints") and "keypoint" in str(exc)), str(exc)
            return
    assert all(issubclass(w.category, SessionWarning) for w in caught), [str(w.message) for w in caught]
    k, r = session.keypoints, session.robot
    assert np.all(np.isfinite(k.t)) and np.all(np.diff(k.t) > 0)
    found = k.confidence > 0
    assert np.all(np.isfinite(k.pixels[found])) and np.all(np.isnan(k.pixels[~found]))
    assert np.all((k.confidence >= 0) & (k.confidence <= 1))
    for a in (r.t, r.position, r.rotation, r.linear_velocity, r.angular_velocity):
        assert np.all(np.isfinite(a))
    assert np.all(np.diff(r.t) > 0)
    assert np.all(np.linalg.norm(r.angular_velocity, axis=1) <= 1e6)
    if session.reference is not None:
        assert np.all(np.isfinite(session.reference.q))


def _fuzz_file(small_folder: Path, name: str, mutate) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "s"
        shutil.copytree(small_folder, folder)
        path = folder / name
        path.write_bytes(mutate(path.read_bytes()))
        _load_or_located_error(folder, name if not name.startswith("keypoints/") else "keypoints")
        report = inspect_session(folder)  # graphpose check never fails otherwise either
        assert isinstance(report["errors"], list)


FUZZED_FILES = ["frames.csv", "robot.csv", "session.toml", "reference.csv", _json(3), "camera.yml"]
HUGE = [b"1e308", b"-1e308", b"4503599627370495", b"1e400", b"nan", b"inf", b"9" * 400, b"1e-400", b"-0", b"0x10", b""]


@FUZZ
@given(st.sampled_from(FUZZED_FILES), st.floats(0, 1))
def test_fuzz_truncated_files(small_folder, name, fraction):
    _fuzz_file(small_folder, name, lambda data: data[:int(len(data) * fraction)])


@FUZZ
@given(st.sampled_from(FUZZED_FILES), st.lists(st.tuples(st.floats(0, 1), st.integers(0, 255)), min_size=1, max_size=4))
def test_fuzz_random_bytes_in_files(small_folder, name, changes):
    def mutate(data: bytes) -> bytes:
        mutated = bytearray(data)
        for where, value in changes:
            mutated[min(int(where * len(mutated)), len(mutated) - 1)] = value
        return bytes(mutated)
    _fuzz_file(small_folder, name, mutate)


@FUZZ
@given(st.sampled_from(FUZZED_FILES), st.randoms(use_true_random=False))
def test_fuzz_reordered_lines(small_folder, name, random):
    def mutate(data: bytes) -> bytes:
        lines = data.split(b"\n")
        random.shuffle(lines)
        return b"\n".join(lines)
    _fuzz_file(small_folder, name, mutate)


@FUZZ
@given(st.sampled_from(FUZZED_FILES[:4]), st.floats(0, 1), st.sampled_from(HUGE))
def test_fuzz_huge_and_odd_values(small_folder, name, where, value):
    def mutate(data: bytes) -> bytes:
        lines = data.split(b"\n")
        i = 1 + min(int(where * (len(lines) - 2)), len(lines) - 3)
        fields = lines[i].split(b",") if b"," in lines[i] else lines[i].split(b"= ")
        j = min(int(where * 7919) % len(fields), len(fields) - 1)
        fields[j] = value
        lines[i] = (b"," if b"," in lines[i] else b"= ").join(fields)
        return b"\n".join(lines)
    _fuzz_file(small_folder, name, mutate)


@FUZZ
@given(st.sampled_from(FUZZED_FILES))
def test_fuzz_empty_files(small_folder, name):
    _fuzz_file(small_folder, name, lambda data: b"")


# graphpose check


def run_check(argv: list[str]) -> tuple[int, str, str]:
    """``graphpose check`` through graphpose.app.cli.main once it is wired there, else through a parser of our own
    that handles errors as graphpose.app.cli.main does."""
    from graphpose.app.cli import check as cli_check
    from graphpose.app.cli import main as cli

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        parser = cli.build_parser()
        commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        if "check" in commands.choices:
            code = cli.main(["check", *argv])
        else:
            parser = argparse.ArgumentParser(prog="graphpose")
            cli_check.register(parser.add_subparsers(dest="command", required=True))
            args = parser.parse_args(["check", *argv])
            try:
                code = int(args.handler(args) or 0)
            except ValueError as exc:
                print(f"graphpose check: error: {exc}", file=sys.stderr)
                code = 2
    return code, out.getvalue(), err.getvalue()


def test_check_reports_a_real_session(tmp_path):
    camera = read_camera(OPENPOSE / "pose2sim_balancing_body25b" / "cam01_opencv.yml")
    assert camera.image_size is not None
    folder = real_session(tmp_path / "p2s", OPENPOSE / "pose2sim_balancing_body25b" / "cam01_json", "BODY_25B",
                          camera.image_size, 60.0, camera=camera, chair_world=POSE2SIM_MIDHIP_WORLD)
    code, out, err = run_check([str(folder)])
    assert code == 0 and err == "", err
    assert "keypoints/ (BODY_25B): 100 files (frames 0..99), 0 unusable" in out
    assert "frames: 99 with 2 people, 1 with 3 people" in out
    assert "operator found in 100, ambiguous in 0" in out
    assert re.search(r"frames.csv: 100 frames \(0..99\), 0.000 s to 1.650 s \(1.65 s\), 60.00 fps", out)
    assert re.search(r"RShoulder\s+100.0%\s+\d+.\d%\s+0.\d{3}", out)
    assert re.search(r"MidHip\s+\d+.\d%", out)
    assert "problems: 0 error(s), 0 warning(s)" in out
    code, out, _ = run_check(["--json", str(folder)])
    report = json.loads(out)
    assert code == 0 and report["keypoints"]["people_per_frame"] == {"2": 99, "3": 1}
    assert report["keypoints"]["landmarks"]["RShoulder"]["detected"] == 100


def test_check_lists_dropped_frames_and_gaps(copy_of):
    folder = copy_of()
    lines = _lines(folder / "frames.csv")
    _set_lines(folder / "frames.csv", lines[:6] + lines[9:])  # frames 5, 6, 7 dropped by the camera
    for frame in (5, 6, 7):
        (folder / _json(frame)).unlink()
    (folder / _json(12)).write_text("{")
    code, out, err = run_check([str(folder)])
    assert code == 0, err
    assert "dropped frames (numbers missing): 3 (5, 6, 7)" in out
    assert re.search(r"gaps longer than 1.5 frames: 1, largest 0.160 s at 0.173 s", out)
    assert "1 unusable" in out and "problems: 0 error(s), 1 warning(s)" in out
    assert re.search(r"warning: \S*keypoints: dropped 1 of 22 frames whose keypoint file is unusable: "
                     r"video_000000000012_keypoints.json: line 1 column 2: truncated JSON", out)
    code, out, err = run_check(["--strict", str(folder)])
    assert code == 2 and re.search(r"^graphpose check: error: \S*keypoints: dropped 1 of 22", err)


def test_check_fails_on_errors_but_reports_the_rest(valid_folder, tmp_path):
    folder = build_broken(valid_folder, tmp_path / "b", "robot_quaternion_not_unit")
    code, out, err = run_check([str(folder)])
    assert code == 2
    assert re.search(r"^graphpose check: error: \S*robot.csv line 10: quaternion .* has norm 1.1", err)
    assert "keypoints/ (BODY_25): 25 files" in out and "problems: 1 error(s)" in out and "robot.csv:" not in out
    folder = build_broken(valid_folder, tmp_path / "c", "toml_missing")
    code, out, err = run_check([str(folder)])
    assert code == 2 and "session.toml: not found" in err and "robot.csv: 205 samples" in out
    code, _, err = run_check([str(tmp_path / "nothing")])
    assert code == 2 and "nothing: session folder not found" in err


def test_check_help():
    from graphpose.app.cli import check as cli_check

    parser = argparse.ArgumentParser(prog="graphpose")
    cli_check.register(parser.add_subparsers(dest="command"))
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
        parser.parse_args(["check", "--help"])
    text = " ".join(out.getvalue().split())
    assert "durations, rates, gaps, dropped frames" in text and "--strict" in text and "example:" in text


if __name__ == "__main__":  # python tests/test_session_io.py DIR: write the broken-session corpus
    target = Path(sys.argv[1] if len(sys.argv) > 1 else "broken_sessions")
    with tempfile.TemporaryDirectory() as tmp:
        valid = Path(tmp) / "valid"
        write_session(valid, make_session())
        shutil.copytree(valid, target / "valid")
        for case in BROKEN:
            build_broken(valid, target / case[0], case[0])
    print(f"wrote {len(BROKEN)} broken sessions and the valid one to {target}/")


def test_a_reference_without_rows_is_an_error_naming_the_file(tmp_path):
    from graphpose.io.session_tables import REFERENCE_COLUMNS, read_reference_csv

    path = tmp_path / "reference.csv"
    path.write_text(",".join(REFERENCE_COLUMNS) + "\n")
    with pytest.raises(ValueError, match=r"reference\.csv: no reference posture"):
        read_reference_csv(path)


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

"""The session folders the session tests share: a tiny valid session (the demo motion through the
model, the bundled camera, a 200 Hz robot), a session around the real OpenPose files in
tests/data/openpose, and the edits that break one file of a session folder (the broken-session
corpus in test_session_checks.py is built from them)."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np

from graphpose.app.cli.demo import T_WORLD_ROBOT, default_camera, demo_motion
from graphpose.io.session import KeypointStream, PostureTrack, Session, Subject
from graphpose.io.session_folder import SessionWarning, read_session, write_session
from graphpose.model.camera import Camera, camera_pose_looking_at
from graphpose.model.geometry import Transform
from graphpose.model.keypoints import OBSERVED_LANDMARKS
from graphpose.model.kinematics import LANDMARKS, BodyModel, SegmentLengths, forward_kinematics
from graphpose.sim.simulate import exact_robot_stream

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
    robot = exact_robot_stream(body, T_WORLD_ROBOT, t_rob, *demo_motion(t_rob))
    return Session(name, Subject("S01", lengths, 1.68, "female"), camera, keypoints, robot, body.T_world_pelvis,
                   T_WORLD_ROBOT, Transform.identity(), task="a",
                   reference=PostureTrack(t_cam, q) if reference else None)


def read_quietly(folder: Path, **kwargs) -> tuple[Session, list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        session = read_session(folder, **kwargs)
    assert all(issubclass(w.category, SessionWarning) for w in caught), [str(w.message) for w in caught]
    return session, [str(w.message) for w in caught]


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
    # the robot is a stand-in (the demo motion, not this person's): its base is no measurement
    toml = (folder / "session.toml").read_text().splitlines()
    toml.insert(1, 'unknown = ["geometry.world_robot"]')
    (folder / "session.toml").write_text("\n".join(toml) + "\n")
    return folder


# Edits that break one file of a session folder (each returns a mutation of a folder).


def file_lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


def set_file_lines(path: Path, lines: list[str]) -> None:
    path.write_text("\n".join(lines) + "\n")


def edit_line(name: str, line: int, edit):
    def mutate(folder: Path) -> None:
        lines = file_lines(folder / name)
        lines[line - 1] = edit(lines[line - 1])
        set_file_lines(folder / name, lines)
    return mutate


def set_field(name: str, line: int, column: str, value: str):
    def mutate(folder: Path) -> None:
        lines = file_lines(folder / name)
        index = lines[0].split(",").index(column)
        fields = lines[line - 1].split(",")
        fields[index] = value
        lines[line - 1] = ",".join(fields)
        set_file_lines(folder / name, lines)
    return mutate


def scale_columns(name: str, columns: tuple[str, ...], factor: float, line: int | None = None):
    def mutate(folder: Path) -> None:
        lines = file_lines(folder / name)
        header = lines[0].split(",")
        for i in range(1, len(lines)) if line is None else (line - 1,):
            fields = lines[i].split(",")
            for c in columns:
                fields[header.index(c)] = repr(float(fields[header.index(c)]) * factor)
            lines[i] = ",".join(fields)
        set_file_lines(folder / name, lines)
    return mutate


def drop_columns(name: str, columns: tuple[str, ...]):
    def mutate(folder: Path) -> None:
        lines = file_lines(folder / name)
        keep = [i for i, h in enumerate(lines[0].split(",")) if h not in columns]
        set_file_lines(folder / name, [",".join(line.split(",")[i] for i in keep) for line in lines])
    return mutate


def json_file_name(frame: int) -> str:
    return f"keypoints/video_{frame:012d}_keypoints.json"


def edit_json(frames, edit):
    def mutate(folder: Path) -> None:
        for frame in frames:
            path = folder / json_file_name(frame)
            path.write_bytes(edit(path.read_bytes()))
    return mutate


def edit_keypoints(frames, edit):
    def change(data: bytes) -> bytes:
        document = json.loads(data)
        values = document["people"][0]["pose_keypoints_2d"]
        document["people"][0]["pose_keypoints_2d"] = edit(values)
        return json.dumps(document).encode()
    return edit_json(frames, change)


def replace_text(name: str, old: str, new: str):
    def mutate(folder: Path) -> None:
        text = (folder / name).read_text()
        assert old in text, (name, old)
        (folder / name).write_text(text.replace(old, new, 1))
    return mutate


def remove_file(name: str):
    def mutate(folder: Path) -> None:
        path = folder / name
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    return mutate


def yaml_without(*nodes: str):
    def mutate(folder: Path) -> None:
        out, skipping = [], False
        for line in file_lines(folder / "camera.yml"):
            if any(line.startswith(f"{node}:") for node in nodes):
                skipping = True
                continue
            if skipping and line.startswith("   "):
                continue
            skipping = False
            out.append(line)
        set_file_lines(folder / "camera.yml", out)
    return mutate


def nan_at(values, index=0):
    return values[:index] + [float("nan")] + values[index + 1:]


def robot_spinning(folder: Path) -> None:
    scale_columns("robot.csv", ("wx_rad_s", "wy_rad_s", "wz_rad_s"), 35.0)(folder)

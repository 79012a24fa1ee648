"""Loading a 10-minute session: seconds for read_session, against plain parsing of the same files.

Generates a session into a temporary folder with write_session (by default 10 minutes: 18,000
camera frames at 30 fps as OpenPose JSON, the robot at 200 Hz = 120,000 rows of robot.csv; a
bystander in every tenth frame, 0.5% dropped frames), then times on one core:

- ``read_session``: everything (TOML, camera, frames.csv, every JSON file parsed and validated,
  the operator tracked, robot.csv parsed and validated);
- ``baseline``: the least any loader must do, in the same process on the same files: ``json.load`` of
  every keypoint file (nothing else) plus ``np.loadtxt`` of robot.csv and frames.csv.

Run: python bench/bench_session_load.py [--minutes 10] [--repeats 3]
Target (issue 3): read_session under 10 s for 10 minutes on one core.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np  # noqa: E402

from _timing import best_of  # noqa: E402  (sets one-core threading first)
from graphpose.app.cli.demo import T_WORLD_ROBOT, default_camera, demo_motion  # noqa: E402
from graphpose.io.session import KeypointStream, Session, Subject  # noqa: E402
from graphpose.io.session_folder import read_session, write_session  # noqa: E402
from graphpose.model.keypoints import LAYOUTS, OBSERVED_LANDMARKS  # noqa: E402
from graphpose.model.kinematics import LANDMARKS, BodyModel, SegmentLengths, forward_kinematics  # noqa: E402
from graphpose.sim.simulate import exact_robot_stream  # noqa: E402


def generate(folder: Path, minutes: float, fps: float = 30.0, robot_rate: float = 200.0, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    lengths = SegmentLengths.from_stature(1.71)
    body = BodyModel(lengths)
    camera = default_camera()
    n_frames = int(round(minutes * 60 * fps))
    frame = np.sort(rng.choice(n_frames, size=n_frames - n_frames // 200, replace=False))  # 0.5% dropped
    t_cam = frame / fps + 0.002 * rng.standard_normal(len(frame)).clip(-1, 1)
    q, _ = demo_motion(t_cam)
    kin = forward_kinematics(body, q)
    uv, _ = camera.project(kin.landmarks[:, [LANDMARKS.index(n) for n in OBSERVED_LANDMARKS]])
    uv = uv + rng.normal(0.0, 5.0, uv.shape)
    confidence = rng.uniform(0.3, 0.95, uv.shape[:2])
    keypoints = KeypointStream(t_cam, frame, uv, confidence, OBSERVED_LANDMARKS, "BODY_25")
    layout = LAYOUTS["BODY_25"]
    people = []
    for f in range(len(frame)):
        operator = np.zeros((layout.size, 3))
        for j, name in enumerate(OBSERVED_LANDMARKS):
            operator[layout.sources(name)[0]] = (*uv[f, j], confidence[f, j])
        if f % 10 == 0:  # a bystander at the left of the image
            bystander = operator.copy()
            bystander[:, 0] = np.where(bystander[:, 2] > 0, bystander[:, 0] * 0.3 + 10.0, 0.0)
            people.append(np.stack([operator, bystander]))
        else:
            people.append(operator[None])
    t_rob = np.arange(int(round(minutes * 60 * robot_rate))) / robot_rate
    robot = exact_robot_stream(body, T_WORLD_ROBOT, t_rob, *demo_motion(t_rob))
    session = Session("bench", Subject("B01", lengths, 1.71), camera, keypoints, robot, body.T_world_pelvis,
                      T_WORLD_ROBOT)
    write_session(folder, session, keypoint_json=people)


def baseline(folder: Path) -> None:
    for entry in os.scandir(folder / "keypoints"):
        with open(entry.path, "rb") as f:
            json.load(f)
    np.loadtxt(folder / "robot.csv", delimiter=",", skiprows=1)
    np.loadtxt(folder / "frames.csv", delimiter=",", skiprows=1)



def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="graphpose-bench-") as tmp:
        folder = Path(tmp) / "session"
        start = time.perf_counter()
        generate(folder, args.minutes)
        written = time.perf_counter() - start
        n_json = len(os.listdir(folder / "keypoints"))
        size = sum(e.stat().st_size for e in os.scandir(folder / "keypoints")) + (folder / "robot.csv").stat().st_size
        print(f"session: {args.minutes:g} min, {n_json} keypoint files, "
              f"{sum(1 for _ in open(folder / 'robot.csv')) - 1} robot rows, {size / 1e6:.1f} MB "
              f"(written by write_session in {written:.2f} s)")

        def load():
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # ambiguous frames etc. are not the point here
                return read_session(folder)

        session = load()
        assert len(session.keypoints) == n_json and len(session.robot) > 0
        t_read = best_of(args.repeats, load)
        t_base = best_of(args.repeats, lambda: baseline(folder))
        print(f"read_session: {t_read:.2f} s (target < 10 s)   "
              f"baseline json.load + np.loadtxt: {t_base:.2f} s   ratio {t_read / t_base:.2f}x")


if __name__ == "__main__":
    main()

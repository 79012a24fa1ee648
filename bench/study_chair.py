"""The chair estimated from the camera alone (camera-only sessions nobody measured), against the truth.

Simulated seated sessions (the study's subjects and tasks, OpenPose-like detections) are written
as session folders and re-made with ``graphpose init`` from their keypoints, frame times, camera
and subject only, so that the chair is ``init``'s guess and listed unknown, as a user's would
be; the chair is then estimated as ``graphpose estimate --sensors camera`` does
(:func:`graphpose.calibrate.chair.with_estimated_chair`). Printed per session: the guess's and
the estimate's distance from the true pelvis (mm), the estimate's error per axis over its
reported deviation, the heading's error and deviation, whether the split-half check called the
subject moving, and the seconds taken. Then the real Pose2Sim trial in tests/data, whose
participant stands and walks (its TRC's hips' midpoint moves about 0.75 m): whether the check
says so, and the estimate's distance from the trial's mean hips' midpoint (no fixed chair is near
every frame of a walk).

Run: python bench/study_chair.py [--subjects 4] [--duration 6] [--seed 1]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import _timing  # noqa: F401  (one core)
from graphpose.app.cli.main import main as cli
from graphpose.calibrate.chair import with_estimated_chair
from graphpose.io.mocap import read_trc
from graphpose.io.session_folder import read_session
from graphpose.model.kinematics import pelvis_heading
from solvers.registry import BackendOptions

ROOT = Path(__file__).resolve().parents[1]
POSE2SIM = ROOT / "tests" / "data" / "openpose" / "pose2sim_balancing_body25b"
TRC = ROOT / "tests" / "data" / "mocap" / "S00_P00_T01_BalancingTrial_0-100.trc"
TASKS = "abcd"


def _quiet(argv: list[str]) -> int:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return cli(argv)


def _unmeasured_copy(simulated: Path, folder: Path) -> None:
    """``graphpose init`` of a simulated session from what a user would have: no chair."""
    text = (simulated / "session.toml").read_text()
    subject = folder.parent / f"{folder.name}_subject.toml"
    subject.write_text(text[text.index("[subject]"):text.index("[keypoints]")])
    if _quiet(["init", str(folder), "--keypoints", str(simulated / "keypoints"), "--frames",
               str(simulated / "frames.csv"), "--camera", str(simulated / "camera.yml"), "--subject", str(subject)]):
        raise RuntimeError(f"graphpose init failed on {simulated}")


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--subjects", type=int, default=4)
    parser.add_argument("--duration", type=float, default=6.0)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    std, offsets = BackendOptions.keypoint_std_px, BackendOptions.keypoint_offset_std_m
    print(f"simulated seated sessions, {args.duration:g} s each, seed {args.seed}; keypoint deviation {std:g} px, "
          f"their constant offsets considered at {1e3 * offsets:g} mm")
    print(f"{'session':<10} {'guess mm':>8} {'error mm':>8} {'x/sd':>6} {'y/sd':>6} {'z/sd':>6} "
          f"{'sd mm (x,y,z)':>16} {'heading err':>11} {'sd':>5} {'moving':>6} {'s':>5}")
    errors, z_scores = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for subject in range(1, args.subjects + 1):
            task = TASKS[(subject - 1) % len(TASKS)]
            simulated, folder = Path(tmp) / f"sim{subject}", Path(tmp) / f"s{subject}{task}"
            if _quiet(["simulate", str(simulated), "--subject", str(subject), "--task", task,
                       "--duration", f"{args.duration:g}", "--seed", str(args.seed)]):
                raise RuntimeError(f"graphpose simulate failed for subject {subject}")
            _unmeasured_copy(simulated, folder)
            truth = read_session(simulated).T_world_pelvis
            session = read_session(folder)
            started = time.perf_counter()
            _, chair = with_estimated_chair(session, "camera", std, offsets)
            seconds = time.perf_counter() - started
            assert chair is not None
            error = chair.T_world_pelvis.translation - truth.translation
            guess = np.linalg.norm(session.T_world_pelvis.translation - truth.translation)
            z = error / chair.translation_sd_m
            turn = (chair.heading_deg - math.degrees(pelvis_heading(truth)) + 180.0) % 360.0 - 180.0
            errors.append(np.linalg.norm(error))
            z_scores.append(z)
            sd = ",".join(f"{1e3 * s:.0f}" for s in chair.translation_sd_m)
            print(f"{folder.name:<10} {1e3 * guess:8.0f} {1e3 * np.linalg.norm(error):8.0f} {z[0]:6.1f} {z[1]:6.1f} "
                  f"{z[2]:6.1f} {sd:>16} {turn:11.1f} {chair.heading_sd_deg:5.1f} {str(chair.moving):>6} "
                  f"{seconds:5.1f}",
                  flush=True)
        z_all = np.concatenate(z_scores)
        print(f"median error {1e3 * np.median(errors):.0f} mm, largest {1e3 * np.max(errors):.0f} mm; "
              f"|error| / sd per axis: median {np.median(np.abs(z_all)):.2f} (0.67 if the sd is right), "
              f"within 2 sd {100 * np.mean(np.abs(z_all) < 2):.0f} % (95 % if right)")

        walk = Path(tmp) / "pose2sim"
        if _quiet(["init", str(walk), "--keypoints", str(POSE2SIM / "cam01_json"), "--fps", "60",
                   "--camera", str(POSE2SIM / "cam01_opencv.yml"), "--subject-stature", "1.72"]):
            raise RuntimeError("graphpose init failed on the Pose2Sim trial")
        _, chair = with_estimated_chair(read_session(walk), "camera", std, offsets)
        assert chair is not None
    markers = read_trc(TRC)
    hips = (markers.positions[:, markers.names.index("RHip")] + markers.positions[:, markers.names.index("LHip")]) / 2
    distance = np.linalg.norm(hips - chair.T_world_pelvis.translation, axis=1)
    print(f"\nPose2Sim trial (standing, walking; stature 1.72 m): the hips' midpoint moves "
          f"{np.linalg.norm(hips[-1] - hips[0]):.2f} m; the halves' chairs are {chair.halves_apart_m:.2f} m apart, "
          f"moving {chair.moving}; the estimate is "
          f"{np.linalg.norm(hips.mean(axis=0) - chair.T_world_pelvis.translation):.2f} m "
          f"from the mean hips' midpoint ({distance.min():.2f}-{distance.max():.2f} m from the frames'), "
          f"sd {', '.join(f'{s:.2f}' for s in chair.translation_sd_m)} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())

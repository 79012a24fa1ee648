"""Every backend on replayed real motion: 3D landmark errors against the motion capture itself.

The real clips shipped with graphpose (graphpose/data/motion, CMU subject 62's construction work,
or ``--motion-from DIR``) are replayed through the simulator's camera and stylus (``graphpose
simulate-study --bundled-motion``: the camera sees the clips' own joint centres, the stylus
follows the re-targeted posture), clear and occluded, and every backend estimates each session.
The score is the distance of the estimate's landmarks from the MoCap's, in mm, not the joint
angles (which are a fitted reference's). Printed, per backend and scene (fused): the elbow
error's median over the clips of each clip's median, the clips' medians, the largest elbow
error of any frame, the elbow keypoint's median reprojection error (px), for the backends that
report deviations the mean NEES of the joint angles against the re-targeted posture (10 if
right; a proxy: that reference has its own error) and its share inside chi2(10)'s 95 % region,
and the wall time per session; then robot alone (does LM converge) and camera alone (the share
of frames whose true elbow lies inside the reported spread's 95 % region).

Run: python bench/study_real_motion.py [--backends pf,pf-paper,smoother,fixed-lag,nlp] [--seed 1]
     [--motion-from DIR] [--camera-samples 200]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import _timing  # noqa: F401  (one core)
import graphpose as gp
from graphpose.app.cli.main import main as cli
from graphpose.app.metrics import session_landmark_errors
from graphpose.io.session_tables import read_reference_keypoints3d
from graphpose.model.joints import N_JOINTS
from graphpose.model.kinematics import LANDMARKS, forward_kinematics

CHI2_10_95 = (3.247, 20.483)
"""chi2(10)'s two-sided 95 % region."""
CHI2_3_95 = 7.815
"""chi2(3)'s 95 % quantile: the elbow inside its 95 % ellipsoid."""


def elbow_reprojection_px(session, estimate) -> float:
    kp = session.keypoints
    i = list(kp.landmarks).index("RElbow")
    q = np.column_stack([np.interp(kp.t, estimate.t, estimate.q[:, j]) for j in range(N_JOINTS)])
    elbow = forward_kinematics(session.body, q).landmarks[:, LANDMARKS.index("RElbow")]
    pixels, _ = session.camera.project(elbow)
    seen = np.isfinite(kp.pixels[:, i, 0])
    return float(np.median(np.linalg.norm(pixels[seen] - kp.pixels[seen, i], axis=1))) if seen.any() else np.nan


def nees(session, estimate) -> tuple[float, float]:
    ref = session.reference
    q = np.column_stack([np.interp(estimate.t, ref.t, ref.q[:, j]) for j in range(N_JOINTS)])
    value = np.sum(((estimate.q - q) / estimate.q_std) ** 2, axis=1)
    return float(np.mean(value)), float(np.mean((value > CHI2_10_95[0]) & (value < CHI2_10_95[1])))


def elbow_errors_mm(session, estimate) -> np.ndarray:
    """The estimate's elbow errors, mm, against the session folder's MoCap landmarks."""
    errors = session_landmark_errors(session, estimate.t, estimate.q, session.body)
    if errors is None:
        raise ValueError(f"{session.path}: no reference_keypoints3d.csv to score the elbow against")
    return 1e3 * errors["RElbow"]


def elbow_coverage(session, estimate, samples: int, rng: np.random.Generator) -> float:
    """Share of frames whose MoCap elbow lies in the 95 % ellipsoid of the elbow positions of
    postures drawn from the reported deviations."""
    ref = read_reference_keypoints3d(session.path / "reference_keypoints3d.csv")
    i = ref.landmarks.index("RElbow")
    truth = np.column_stack([np.interp(estimate.t, ref.t, ref.points[:, i, a]) for a in range(3)])
    inside = []
    for k in range(len(estimate.t)):
        q = estimate.q[k] + estimate.q_std[k] * rng.standard_normal((samples, N_JOINTS))
        p = forward_kinematics(session.body, q).landmarks[:, LANDMARKS.index("RElbow")]
        d = truth[k] - p.mean(axis=0)
        inside.append(d @ np.linalg.solve(np.cov(p.T) + 1e-10 * np.eye(3), d) <= CHI2_3_95)
    return float(np.mean(inside))


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("--backends", default="pf,pf-paper,smoother,fixed-lag,nlp",
                        help="fused backends to score, comma-separated (empty: robot and camera alone only)")
    parser.add_argument("--seed", type=int, default=1, help="the study's seed (camera noise, detections)")
    parser.add_argument("--motion-from", metavar="DIR", help="a folder of clips instead of the bundled ones")
    parser.add_argument("--camera-samples", type=int, default=200, help="postures drawn per frame for the coverage")
    args = parser.parse_args()
    backends = [b for b in args.backends.split(",") if b]     # none: robot and camera alone only
    with tempfile.TemporaryDirectory() as tmp:
        study = Path(tmp) / "study"
        source = ["--motion-from", args.motion_from] if args.motion_from else ["--bundled-motion"]
        if cli(["simulate-study", str(study), "--seed", str(args.seed), *source]) != 0:
            return 1
        folders = sorted(p for p in study.glob("*/*") if p.is_dir())
        print(f"\n{len(folders)} sessions: {', '.join(f'{p.parent.name}/{p.name}' for p in folders)}\n")
        print(f"{'backend':<10} {'scene':<9} {'elbow mm':>8}  {'per clip':<26} {'max':>5} {'reproj px':>9} "
              f"{'NEES':>6} {'in 95%':>6} {'s/session':>9}")
        for backend in backends:
            for scene in ("clear", "occluded"):
                rows = []
                for folder in (f for f in folders if f.parent.name == scene):
                    session = gp.read_session(folder)
                    started = time.perf_counter()
                    estimate = gp.estimate(session, backend=backend, sensors="fused", seed=args.seed)
                    wall = time.perf_counter() - started
                    errors = session_landmark_errors(session, estimate.t, estimate.q, session.body) or {}
                    elbow = 1e3 * errors["RElbow"]
                    n = nees(session, estimate) if estimate.q_std is not None else (np.nan, np.nan)
                    rows.append((float(np.median(elbow)), float(np.max(elbow)),
                                 elbow_reprojection_px(session, estimate), *n, wall))
                if not rows:
                    continue
                r = np.array(rows)
                per = " / ".join(f"{v:.0f}" for v in r[:, 0])
                print(f"{backend:<10} {scene:<9} {np.median(r[:, 0]):8.1f}  {per:<26} {r[:, 1].max():5.0f} "
                      f"{np.median(r[:, 2]):9.1f} {np.median(r[:, 3]):6.1f} {np.median(r[:, 4]):6.2f} "
                      f"{np.median(r[:, 5]):9.1f}", flush=True)
        print("\nrobot alone (smoother): LM converged / stopped at its limit, elbow median mm")
        camera_rows = []
        rng = np.random.default_rng(args.seed)
        for folder in folders:
            session = gp.read_session(folder)
            robot = gp.estimate(session, backend="smoother", sensors="robot", seed=args.seed)
            d = robot.diagnostics
            e = elbow_errors_mm(session, robot)
            print(f"  {folder.parent.name}/{folder.name:<8} converged {d.get('converged')} ({d.get('stop_reason')}, "
                  f"{d.get('iterations')} iterations), elbow {np.median(e):.0f} mm", flush=True)
            camera = gp.estimate(session, backend="smoother", sensors="camera", seed=args.seed)
            e = elbow_errors_mm(session, camera)
            branches = camera.diagnostics.get("depth_branches", {})
            covered = elbow_coverage(session, camera, args.camera_samples, rng) if camera.q_std is not None else np.nan
            camera_rows.append((float(np.median(e)), covered, bool(branches.get("ambiguous")), len(camera.t)))
        print("\ncamera alone (smoother): elbow median mm, share of frames with the true elbow in the reported "
              "spread's 95 % region, branches tied")
        for folder, (e, covered, tied, _) in zip(folders, camera_rows):
            print(f"  {folder.parent.name}/{folder.name:<8} elbow {e:5.0f} mm, covered {covered:.2f}, tied {tied}")
        covered, frames = np.array([c for _, c, _, _ in camera_rows]), np.array([n for *_, n in camera_rows])
        print(f"  median covered {np.median(covered):.2f}; over every frame of every session "
              f"{np.sum(covered * frames) / np.sum(frames):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

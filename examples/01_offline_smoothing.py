"""Offline: estimate the posture over a whole recorded session with the batch smoother.

The smoother sees the whole session, so every step uses the observations before and after it;
without GTSAM the particle filter stands in. Writes the estimate's files (posture.csv,
keypoints3d.csv, the OpenSim files, summary.json) and prints the deviation from the session's
reference when it has one.

Run: python examples/01_offline_smoothing.py SESSION --out DIR [--sensors fused] [--particles 500]
"""

from __future__ import annotations

import argparse

import graphpose as gp

parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
parser.add_argument("session")
parser.add_argument("--out", required=True)
parser.add_argument("--sensors", default="fused", choices=("fused", "robot", "camera"))
parser.add_argument("--particles", type=int, default=500)
args = parser.parse_args()

session = gp.read_session(args.session)
try:
    estimate = gp.estimate(session, backend="smoother", sensors=args.sensors, particles=args.particles)
except ImportError:                       # no GTSAM: the particle filter
    estimate = gp.estimate(session, backend="pf", sensors=args.sensors, particles=args.particles)
gp.write_estimate(args.out, estimate, session.body, {"backend": estimate.backend, "sensors": args.sensors,
                                                     "session": str(session.path), "diagnostics": estimate.diagnostics})
print(f"{estimate.backend} ({args.sensors}) on {session.name}: {len(estimate.t)} steps -> {args.out}/posture.csv")
if session.reference is not None:
    d = gp.deviation(estimate, session.reference)
    print(f"deviation from the reference: median {d.median:.1f}, q75 {d.q75:.1f} deg")

"""Offline: estimate the posture over a whole recorded session with the best backend available.

Uses the smoother when the registry has one (it sees the whole session, so every step uses the
observations before and after it), else the particle filter; writes posture.csv,
keypoints3d.csv and summary.json, and prints the deviation from the session's reference.

Run: python examples/01_offline_smoothing.py SESSION --out DIR [--sensors fused] [--particles 500]
"""

from __future__ import annotations

import argparse

from graphpose.app.metrics import joint_deviation_deg, summarise
from graphpose.io.estimate_files import write_estimate
from graphpose.io.session_folder import read_session
from graphpose.model.problem import SENSOR_MODES, problem_for_session
from solvers.registry import BACKENDS, BackendOptions

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("session")
parser.add_argument("--out", required=True)
parser.add_argument("--sensors", default="fused", choices=SENSOR_MODES)
parser.add_argument("--particles", type=int, default=500)
args = parser.parse_args()

session = read_session(args.session)
chosen = BACKENDS["smoother"] if "smoother" in BACKENDS else BACKENDS["pf"]
estimate = chosen.run(session, problem_for_session(session, args.sensors), BackendOptions(particles=args.particles))
write_estimate(args.out, estimate, session.body, {"backend": chosen.name, "sensors": args.sensors,
                                                  "session": str(session.path), "diagnostics": estimate.diagnostics})
print(f"{chosen.name} ({args.sensors}) on {session.name}: {len(estimate.t)} steps -> {args.out}/posture.csv")
if session.reference is not None:
    s = summarise(joint_deviation_deg(estimate.t, estimate.q, session.reference.t, session.reference.q))
    print(f"deviation from the reference: median {s.median:.1f}, q75 {s.q75:.1f}, whisker {s.whisker:.1f} deg")

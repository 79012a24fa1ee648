"""Compare backends and sensor modes on a session (or every session of a study) from Python.

Runs each backend in each sensor mode on each session that has a reference posture and prints
how far each estimate is from it (the paper's figures: median, 75th percentile and upper
whisker of the absolute joint-angle deviation) and the wall time. ``graphpose compare`` does the
same on a process pool and writes the full report (figures, RULA agreement, tables).

Run: python examples/03_compare.py SESSION_OR_STUDY [--backends pf,pf-paper] [--sensors fused,robot,camera]
     [--particles 500]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import graphpose as gp

parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
parser.add_argument("folder", help="a session folder, or a study folder (study.json, from graphpose simulate-study)")
parser.add_argument("--backends", default="pf,pf-paper")
parser.add_argument("--sensors", default="fused,robot,camera")
parser.add_argument("--particles", type=int, default=500)
args = parser.parse_args()

modes = args.sensors.split(",")
for mode in modes:
    if mode not in ("fused", "robot", "camera"):
        parser.error(f"--sensors: {mode!r} is not fused, robot or camera")
folder = Path(args.folder)
if (folder / "study.json").is_file():
    paths = [folder / item["path"] for item in json.loads((folder / "study.json").read_text())["sessions"]]
else:
    paths = [folder]

print(f"{'session':24} {'backend':10} {'sensors':8} {'median':>7} {'q75':>7} {'whisker':>8} {'wall':>7}")
for path in paths:
    session = gp.read_session(path)
    if session.reference is None:
        print(f"{session.name:24} no reference posture: skipped")
        continue
    for backend in args.backends.split(","):
        for sensors in modes:
            assert sensors in ("fused", "robot", "camera")     # checked above
            started = time.perf_counter()
            estimate = gp.estimate(session, backend=backend, sensors=sensors, particles=args.particles)
            wall = time.perf_counter() - started
            d = gp.deviation(estimate, session.reference)
            print(f"{session.name:24} {backend:10} {sensors:8} {d.median:7.1f} {d.q75:7.1f} {d.whisker:8.1f} "
                  f"{wall:6.1f}s")
print("deviations in degrees, pooled over the joints and steps")

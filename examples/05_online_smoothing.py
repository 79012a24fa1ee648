"""Online smoothing: feed a live stream to the fixed-lag factor-graph smoother.

As examples/02_online_filtering.py, but the fixed-lag factor-graph smoother (gp.online_estimator): each camera
frame returns the current (filtered) estimate and the smoothed one at the lag (1 s behind by
default), after a short particle-filter warm-up. Fused, the smoother also estimates OpenPose's
constant keypoint offsets online, as the `fixed-lag` backend does; their estimate is printed at
the end.

Run: python examples/05_online_smoothing.py SESSION [--lag 1.0] [--every 0.5] [--realtime]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import graphpose as gp

parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
parser.add_argument("session")
parser.add_argument("--lag", type=float, default=1.0, help="the smoother's lag, s (default 1)")
parser.add_argument("--every", type=float, default=0.5, help="print every this many seconds (default 0.5)")
parser.add_argument("--realtime", action="store_true", help="replay at the recording's pace")
args = parser.parse_args()

session = gp.read_session(args.session)
robot, camera = session.robot, session.keypoints
stream = sorted([(t, "robot", i) for i, t in enumerate(robot.t)] + [(t, "camera", i) for i, t in enumerate(camera.t)])
smoother = gp.online_estimator(session, backend="fixed-lag", lag_s=args.lag, t0=stream[0][0])
elbow = gp.JOINT_NAMES.index("elbow_flexion")
wall0, next_print = time.perf_counter(), stream[0][0]
for t, sensor, i in stream:  # in a live system: the robot's and the camera's callbacks
    if args.realtime:
        time.sleep(max(0.0, (t - stream[0][0]) - (time.perf_counter() - wall0)))
    if sensor == "robot":
        smoother.update_robot(t, robot.measurement(i))
        continue
    state = smoother.update_camera(t, camera.pixels[i], camera.confidence[i])
    if t >= next_print:
        phase = "smoothing" if state.smoothing else "warm-up  "
        print(f"t {t:5.2f} s  {phase}  elbow now {np.rad2deg(state.q[elbow]):6.1f} deg, "
              f"at t {state.t_lag:5.2f} s (the lag) {np.rad2deg(state.q_lag[elbow]):6.1f} deg")
        next_print = t + args.every
d = smoother.diagnostics()
print(f"{len(stream)} observations in {time.perf_counter() - wall0:.1f} s; update median "
      f"{d.get('update_ms_median') or float('nan'):.2f} ms, restarts {d['restarts']}")
if "keypoint_offsets_m" in d:
    print("keypoint offsets (u, v), mm at the subject:",
          ", ".join(f"({1e3 * u:.1f}, {1e3 * v:.1f})" for u, v in d["keypoint_offsets_m"]))

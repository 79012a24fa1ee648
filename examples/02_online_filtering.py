"""Online: feed a live stream to the particle filter one observation at a time.

A recorded session stands in for the live robot and camera: its robot samples and camera
frames are replayed in time order (optionally at the recording's pace) through
the online estimator's update_robot / update_camera, and the current estimate of the elbow is printed
as it arrives. In a live set-up, call the same two methods from the robot's and the camera's
callbacks.

Run: python examples/02_online_filtering.py SESSION [--particles 500] [--realtime]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import graphpose as gp

parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
parser.add_argument("session")
parser.add_argument("--particles", type=int, default=500)
parser.add_argument("--realtime", action="store_true", help="replay at the recording's pace")
parser.add_argument("--every", type=float, default=0.5, help="print every this many seconds")
args = parser.parse_args()

session = gp.read_session(args.session)
robot, camera = session.robot, session.keypoints
stream = sorted([(t, "robot", i) for i, t in enumerate(robot.t)] + [(t, "camera", i) for i, t in enumerate(camera.t)])
pf = gp.online_estimator(session, backend="pf", particles=args.particles, t0=stream[0][0])
elbow = gp.JOINT_NAMES.index("elbow_flexion")
wall0, next_print = time.perf_counter(), stream[0][0]
for t, sensor, i in stream:  # in a live system: the robot's and the camera's callbacks
    if args.realtime:
        time.sleep(max(0.0, (t - stream[0][0]) - (time.perf_counter() - wall0)))
    state = pf.update_robot(t, robot.measurement(i)) if sensor == "robot" else \
        pf.update_camera(t, camera.pixels[i], camera.confidence[i])
    if sensor == "camera" and t >= next_print:
        print(f"t {t:5.2f} s  elbow {np.rad2deg(state.q[elbow]):6.1f} +- {np.rad2deg(state.std[elbow]):4.1f} deg  "
              f"ESS {state.ess:5.0f}")
        next_print = t + args.every
print(f"{len(stream)} observations in {time.perf_counter() - wall0:.1f} s; {pf.diagnostics()}")

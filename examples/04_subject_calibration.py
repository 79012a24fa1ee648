"""Estimate the subject's segment lengths (and a camera-extrinsics correction) with the posture.

The NLP backend treats the five segment lengths (the paper's psi) and, with --camera, a small
correction of the camera's extrinsic pose as unknowns shared by the whole session, next to the
posture at every camera frame, with the joint limits as hard bounds. The session's own lengths
(stature or CPA) are the prior. Prints each length with its (Laplace) standard deviation and
the prior, the camera correction, and the deviation from the session's reference posture with
the lengths estimated and with them fixed.

Run: python examples/04_subject_calibration.py SESSION [--sensors fused] [--camera]
"""

from __future__ import annotations

import argparse

from graphpose.app.metrics import joint_deviation_deg, summarise
from graphpose.io.session_folder import read_session
from graphpose.model.kinematics import SEGMENTS
from graphpose.model.problem import SENSOR_MODES, problem_for_session
from solvers.nlp.solver import NlpConfig, run_nlp
from solvers.pf.filter import ParticleFilterConfig, run_particle_filter

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("session")
parser.add_argument("--sensors", default="fused", choices=SENSOR_MODES)
parser.add_argument("--camera", action="store_true", help="also estimate the camera-extrinsics correction")
args = parser.parse_args()

session = read_session(args.session)
problem = problem_for_session(session, args.sensors, keypoint_std_px=(10.0,) * len(session.keypoints.landmarks))
start = run_particle_filter(session, problem, ParticleFilterConfig.warm_start(), 0)   # one warm start for both
fixed = run_nlp(session, problem, NlpConfig(marginals=False), initial=start)
joint = run_nlp(session, problem, NlpConfig(estimate_lengths=True, estimate_camera=args.camera, marginals=False),
                initial=start)
d = joint.diagnostics
std = d.get("segment_lengths_std_m", {})
for name in SEGMENTS:
    sd = f" +- {100 * std[name]:.1f}" if name in std else ""
    prior = 100 * d["segment_lengths_prior_m"][name]
    print(f"{name:>10}: {100 * d['segment_lengths_m'][name]:6.1f}{sd} cm   (prior {prior:.1f})")
if "camera_correction" in d:
    c = d["camera_correction"]
    print(f"camera correction: {c['angle_deg']:.2f} deg, translation "
          + ", ".join(f"{100 * x:+.1f}" for x in c["translation_m"]) + " cm")
if session.reference is not None:
    for label, est in (("lengths estimated", joint), ("lengths fixed", fixed)):
        s = summarise(joint_deviation_deg(est.t, est.q, session.reference.t, session.reference.q))
        print(f"deviation from the reference, {label}: median {s.median:.1f}, q75 {s.q75:.1f}, "
              f"whisker {s.whisker:.1f} deg")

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

import graphpose as gp

parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
parser.add_argument("session")
parser.add_argument("--sensors", default="fused", choices=("fused", "robot", "camera"))
parser.add_argument("--camera", action="store_true", help="also estimate the camera-extrinsics correction")
args = parser.parse_args()

session = gp.read_session(args.session)
fixed = gp.estimate(session, backend="nlp", sensors=args.sensors)
joint = gp.estimate(session, backend="nlp", sensors=args.sensors, estimate_lengths=True,
                    estimate_camera=args.camera)
d = joint.diagnostics
std = d.get("segment_lengths_std_m", {})
for name in gp.SEGMENTS:
    sd = f" +- {100 * std[name]:.1f}" if name in std else ""
    prior = 100 * d["segment_lengths_prior_m"][name]
    print(f"{name:>10}: {100 * d['segment_lengths_m'][name]:6.1f}{sd} cm   (prior {prior:.1f})")
if "camera_correction" in d:
    c = d["camera_correction"]
    print(f"camera correction: {c['angle_deg']:.2f} deg, translation "
          + ", ".join(f"{100 * x:+.1f}" for x in c["translation_m"]) + " cm")
if session.reference is not None:
    for label, est in (("lengths estimated", joint), ("lengths fixed", fixed)):
        deviation = gp.deviation(est, session.reference)
        print(f"deviation from the reference, {label}: median {deviation.median:.1f}, q75 {deviation.q75:.1f} deg")

"""Can the smoother estimate the detector's constant keypoint offsets? Joint MAP on the simulated study.

OpenPose's keypoint is not the joint centre: each keypoint of a session is off by a constant
offset (graphpose.sim.detector_noise: 9 mm per image axis at the subject, measured on real
detections), and on the simulated study it is the largest part of the error of a smoother that
ignores it (``python bench/bench_study.py --keypoint-offset 0``). This script estimates the ten
offsets (five keypoints x two image axes, metres at the subject, zero-mean prior of
``--prior-mm``) jointly with the trajectory (:func:`solvers.factor_graph.keypoint_offsets.smooth_with_offsets`,
Levenberg-Marquardt on both) and reports what that buys.

Per session (fused, keypoints at 10 px, the smoother started as ``graphpose estimate`` starts it):

1. the batch smoother ignoring the offsets (``--no-offset-estimate``);
2. the joint MAP of trajectory and offsets under the paper's motion prior;
3. the same with the prior's spectral density x ``--psd-scale`` (default 100: the ``smoother``
   backend's, ``SmootherConfig.offsets_motion_psd_scale``), and only the offsets of keypoints
   detected in most frames (``SmootherConfig.offsets_min_visible``; all on the clear sessions);
4. the ``smoother`` backend's estimate (:func:`solvers.factor_graph.keypoint_offsets.smooth_estimating_offsets`:
   3., then, when a keypoint is hidden most of the session, the trajectory re-smoothed under the
   paper's prior with the detections corrected);
5. the oracle: the detections corrected by the true offsets (their median over the session of
   the detection minus the projected true landmark), smoothed: what knowing them would give.

Printed: per session the median deviation of each and the offsets' errors (mm); at the end the
pooled median / 75th percentile / upper whisker (deg) of each and, per keypoint, the RMS of the
true offsets and of each estimate's error (an offset is recovered when its error is well below
its own size).

Measured (defaults: 8 x 20 s clear, seed 100, prior 9 mm), median / q75 / whisker deg: the
smoother 2.31 / 4.30 / 9.20; the joint MAP under the paper's prior 3.87 / 9.74 / 21.95, under
the prior x100 1.42 / 2.95 / 6.42 (``--psd-scale 10 / 30 / 300``: 1.46 / 3.61 / 8.03, 1.25 /
3.21 / 7.21, 1.49 / 2.95 / 6.38); the oracle 0.75 / 1.46 / 3.15. Per keypoint (RMS over the
sessions, u | v, mm) the true offsets against the estimates' errors, paper's prior / x100: Neck
6.8 | 10.6 -> 15.1 | 8.3 / 5.7 | 5.8, RShoulder 8.5 | 8.7 -> 15.5 | 8.9 / 4.6 | 2.9, RElbow
7.5 | 3.9 -> 16.2 | 22.5 / 4.9 | 3.8, RWrist 8.6 | 6.8 -> 0.2 | 0.2 both, MidHip 8.3 | 14.7 ->
0.3 | 0.4 both. Under the paper's prior the neck's, shoulder's and elbow's offsets absorb a
posture the prior prefers (:mod:`solvers.factor_graph.keypoint_offsets`); loosened, the keypoints' geometry
recovers them to about half their size, and the wrist's and mid-hip's (the stylus and the seated
pelvis pin them) to a fraction of a millimetre either way. The smoother backend's row equals the
x100 one on these clear sessions (every keypoint seen).

``--occlusion`` (the same seeds with the paper's occluder; the elbow is detected in 3-48 % of
the frames, the wrist in 18-49 %): the smoother 4.15 / 11.91 / 27.58, the joint MAP under the
paper's prior 10.23 / 24.94 / 57.21, under the prior x100 (elbow and wrist offsets left at zero
by the visibility rule) 4.46 / 13.30 / 30.84, the smoother backend (that, re-smoothed under the
paper's prior) 3.75 / 11.41 / 26.39, the oracle 1.64 / 5.37 / 12.56. Under occlusion the neck's
and shoulder's offsets come out 32 | 16 and 40 | 9 mm RMS off (u | v) at x100, in two sessions
(S04_d, S05_a) by 40-100 mm: with the elbow hidden the torso's posture and those offsets trade
freely, and those sessions lose 6-12 deg against the smoother that ignores the offsets.

Run: python bench/study_keypoint_offsets.py [--sessions 8] [--duration 20] [--seed 100]
     [--prior-mm 9] [--psd-scale 100] [--occlusion]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import _timing  # one core: imported before numpy
import numpy as np

from graphpose.model.joints import N_JOINTS
from graphpose.app.metrics import joint_deviation_deg, summarise
from graphpose.model.problem import problem_for_session
from graphpose.model.smoothing import SmoothingProblem, initial_trajectory
from solvers.factor_graph.smoother import SmootherConfig, smooth
from solvers.factor_graph.keypoint_offsets import (
    corrected,
    loosened,
    smooth_estimating_offsets,
    smooth_with_offsets,
    well_seen,
)
from solvers.numerics.knot_init import refine_knots
from solvers.pf.filter import ParticleFilterConfig, run_particle_filter


def true_offsets(sim, sp: SmoothingProblem) -> np.ndarray:
    """(2 K,) m: per keypoint and image axis, the median over the session of the detection
    minus the projected true landmark, divided by the pixels per metre there."""
    sensor = sp.problem.keypoints
    points = sim.truth_keypoints3d[:, list(sensor.landmark_indices)]
    uv, _ = sensor.camera.project(points)
    depth = sensor.camera.T_camera_world.apply(points)[..., 2]
    error = (sim.session.keypoints.pixels - uv) / (sensor.camera.fx / depth)[..., None]
    return np.nanmedian(error, axis=0).ravel()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=8, help="simulated sessions (subjects 1.., tasks a-d)")
    parser.add_argument("--duration", type=float, default=20.0, help="session length, s")
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--prior-mm", type=float, default=9.0, help="the offsets' prior deviation per axis, mm")
    parser.add_argument("--psd-scale", type=float, default=SmootherConfig().offsets_motion_psd_scale,
                        help="the motion prior's spectral density x this for the loosened joint MAP")
    parser.add_argument("--occlusion", action="store_true", help="the occluded sessions")
    args = parser.parse_args()
    sigma = args.prior_mm / 1000.0
    names = ("smoother", "joint MAP, paper's prior", f"joint MAP, prior x{args.psd_scale:g}", "smoother backend",
             "oracle")
    errors = {name: [] for name in names}
    offset_errors = {name: [] for name in names[1:3]}
    true_all = []
    config = SmootherConfig(marginals=False)
    for i in range(args.sessions):
        sim, seed = _timing.study_session(i, args.seed, args.duration, args.occlusion)
        problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
        sp = SmoothingProblem.from_session(sim.session, problem)
        pf = run_particle_filter(sim.session, problem, ParticleFilterConfig.warm_start(), seed)
        X0, _ = refine_knots(sp, initial_trajectory(sp.knots, pf.t, pf.mean))
        sp = sp.with_prior(X0[0])
        X, _, _ = smooth(sp, X0, config)
        b_true = true_offsets(sim, sp)
        X1, b1 = smooth_with_offsets(sp, X0, sigma, config)[:2]
        # the backend's: the offsets of keypoints seen in most frames only (SmootherConfig.offsets_min_visible)
        X2, b2 = smooth_with_offsets(loosened(sp, args.psd_scale), X0, sigma, config,
                                     estimated=well_seen(sp, config.offsets_min_visible))[:2]
        # the smoother backend's estimate (with the prior x --psd-scale; re-smoothed under the
        # paper's prior when a keypoint is hidden most of the session)
        X3, _, _ = smooth_estimating_offsets(sp, X0, replace(config, keypoint_offset_std_m=sigma,
                                                             offsets_motion_psd_scale=args.psd_scale))
        Xo, _, _ = smooth(corrected(sp, X, b_true), X, config)
        deviations = {}
        for name, Y in zip(names, (X, X1, X2, X3, Xo)):
            e = joint_deviation_deg(sp.knots, Y[:, :N_JOINTS], sim.truth.t, sim.truth.q)
            errors[name].append(np.ravel(e))
            deviations[name] = float(np.median(e))
        for name, b in zip(names[1:3], (b1, b2)):
            offset_errors[name].append(b - b_true)
        true_all.append(b_true)
        print(f"{sim.session.name}: median deg " + ", ".join(f"{k} {v:.2f}" for k, v in deviations.items())
              + "; offsets' errors mm (paper's prior | loosened): "
              + " ".join(f"{1e3 * u:+.0f}|{1e3 * v:+.0f}" for u, v in zip(b1 - b_true, b2 - b_true)), flush=True)
    for name, e in errors.items():
        s = summarise(np.concatenate(e))
        print(f"{name}: median {s.median:.2f} / q75 {s.q75:.2f} / whisker {s.whisker:.2f} deg")
    rms = lambda a: np.sqrt(np.mean(np.asarray(a) ** 2, axis=0)).reshape(-1, 2)  # noqa: E731
    size = rms(true_all)
    for name, miss in offset_errors.items():
        print(f"{name}, per keypoint, RMS over sessions of the true offset -> of the estimate's error (mm, u | v): "
              + "; ".join(f"{k} {1e3 * s[0]:.1f}->{1e3 * m[0]:.1f} | {1e3 * s[1]:.1f}->{1e3 * m[1]:.1f}"
                          for k, s, m in zip(problem.keypoints.landmarks, size, rms(miss))))


if __name__ == "__main__":
    main()

"""Can the smoother estimate the detector's constant keypoint offsets? Joint MAP on the simulated study.

OpenPose's keypoint is not the joint centre: each keypoint of a session is off by a constant
offset (graphpose.sim.detector_noise), which no amount of data averages out. This script
estimates the ten offsets (five keypoints x two image axes, metres at the subject, zero-mean
prior of ``--prior-mm``) jointly with the trajectory (solvers.factor_graph.keypoint_offsets,
Levenberg-Marquardt on both) and reports what that buys.

Per session (fused, keypoints at 10 px, the smoother started as ``graphpose estimate`` starts it):

1. the batch smoother ignoring the offsets (``--no-offset-estimate``);
2. the joint MAP of trajectory and offsets under the paper's motion prior;
3. the same with the prior's spectral density x ``--psd-scale`` (default: the ``smoother``
   backend's, ``SmootherConfig.offsets_motion_psd_scale``), and only the offsets of keypoints
   detected in most frames (``SmootherConfig.offsets_min_visible``; all on clear sessions);
4. the ``smoother`` backend's estimate (3., then, when a keypoint is hidden most of the session,
   the trajectory re-smoothed under the paper's prior with the detections corrected);
5. the oracle: the detections corrected by the true offsets (their median over the session of
   the detection minus the projected true landmark), smoothed: what knowing them would give.

Output: per session the median deviation of each and the offsets' errors (mm); at the end the
pooled median / 75th percentile / upper whisker (deg) of each and, per keypoint, the RMS of the
true offsets and of each estimate's error. An offset is recovered when its error is well below
its own size; 5 is the floor the others approach. ``--occlusion`` runs the same seeds with the
paper's occluder, where the hidden elbow leaves the torso's posture and some offsets free to
trade.

Run: python bench/study_keypoint_offsets.py [--sessions 8] [--duration 20] [--seed 100]
     [--prior-mm 9] [--psd-scale 100] [--occlusion]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

import _timing  # one core: imported before numpy
from graphpose.app.metrics import joint_deviation_deg, summarise
from graphpose.model.joints import N_JOINTS
from graphpose.model.keypoint_offsets import corrected, loosened, well_seen
from graphpose.model.problem import problem_for_session
from graphpose.model.smoothing import SmoothingProblem, initial_trajectory
from solvers.factor_graph.config import SmootherConfig
from solvers.factor_graph.keypoint_offsets import smooth_estimating_offsets, smooth_with_offsets
from solvers.factor_graph.smoother import smooth
from solvers.numerics.knot_init import refine_knots
from solvers.pf.filter import ParticleFilterConfig, run_particle_filter


def true_offsets(sim, sp: SmoothingProblem) -> np.ndarray:
    """(2 K,) m: per keypoint and image axis, the median over the session of the detection
    minus the projected true landmark, divided by the pixels per metre there."""
    sensor = sp.problem.require_keypoints()
    points = sim.truth_keypoints3d[:, list(sensor.landmark_indices)]
    uv, _ = sensor.camera.project(points)
    depth = sensor.camera.require_extrinsics().apply(points)[..., 2]
    error = (sim.session.keypoints.pixels - uv) / (sensor.camera.fx / depth)[..., None]
    return np.nanmedian(error, axis=0).ravel()


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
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
        X0, _ = refine_knots(sp, initial_trajectory(sp.knots, pf.t, pf.mean if pf.mean is not None else pf.q))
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
                          for k, s, m in zip(problem.require_keypoints().landmarks, size, rms(miss))))


if __name__ == "__main__":
    main()

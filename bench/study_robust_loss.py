"""The smoother's robust loss, validity prior, motion prior or keypoint deviation on the simulated study: which default.

Simulates the paper's study (8 subjects x 4 tasks, clear and occluded; the same sessions for
every variant), runs the particle filter once per session (fused) as the common start, then the
batch factor-graph smoother with each variant:

- by default, each robust loss on the keypoints (none, Huber, Cauchy, Geman-McClure; scale in
  keypoint deviations, ``--scale``);
- ``--validity-weights``: the default loss and each weight of the posture validity prior
  -log v_p (``SmoothingConfig.validity_weight``; 0 = off);
- ``--psd-scales``: the default loss and the motion prior's acceleration spectral density (the
  paper's Sigma_v) times each factor; it also prints the maximum-likelihood spectral density of
  the true motion (graphpose.model.motion.fitted_acceleration_psd) against the prior's;
- ``--keypoint-stds``: each keypoint deviation (px; the filter's start keeps 10).

``--from-truth`` runs each also from the true trajectory, which tells the optimum's error from
the start's. Fused mode, keypoints at 10 px as the backends assume.

Output: per variant and scene the median / 75th percentile / upper whisker of the joint-angle
deviation (deg, pooled over joints, steps, subjects and tasks) and the occluded-over-clear
median ratio. The variants share sessions and starts, so a difference is the variant's.

Run: python bench/study_robust_loss.py [--subjects 8] [--duration 10] [--seed 1] [--scale 2] [--workers 2]
                                       [--validity-weights 0 1 | --psd-scales 1 3 10 | --keypoint-stds 6 10 15]
                                       [--from-truth]
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from graphpose.app.metrics import joint_deviation_deg, summarise  # noqa: E402
from graphpose.model.estimate import Estimate  # noqa: E402
from graphpose.model.joints import JOINT_NAMES  # noqa: E402
from graphpose.model.motion import fitted_acceleration_psd  # noqa: E402
from graphpose.model.problem import problem_for_session  # noqa: E402
from graphpose.model.smoothing import ROBUST_LOSSES, SmoothingConfig  # noqa: E402
from graphpose.sim.simulate import SimulationSettings, simulate_session  # noqa: E402
from graphpose.sim.tasks import TASKS  # noqa: E402
from solvers.factor_graph.config import SmootherConfig  # noqa: E402
from solvers.pf.filter import ParticleFilterConfig, run_particle_filter  # noqa: E402
from solvers.registry import run_smoother  # noqa: E402


def _one(job: tuple) -> dict:
    subject, task, occluded, seed, duration, variants, from_truth = job
    sim = simulate_session(subject, task, seed, SimulationSettings(duration=duration, occlusion=occluded))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    pf = run_particle_filter(sim.session, problem, ParticleFilterConfig.warm_start(), seed)
    K = len(problem.require_keypoints().std_px)
    out = {}
    truth = Estimate(sim.truth.t, sim.truth.q, np.zeros_like(sim.truth.q), backend="truth")
    for name, smoothing, psd_scale, keypoint_std in variants:
        scaled = replace(problem, motion=replace(problem.motion, acceleration_psd=tuple(
            psd_scale * np.asarray(problem.motion.acceleration_psd))),
            keypoints=replace(problem.require_keypoints(), std_px=(keypoint_std,) * K))
        for start, label in ((pf, name), (truth, name + " from truth"))[:2 if from_truth else 1]:
            est = run_smoother(sim.session, scaled, SmootherConfig(smoothing=smoothing, marginals=False), seed,
                               initial=start)
            out[label] = joint_deviation_deg(est.t, est.q, sim.truth.t, sim.truth.q)
    psd = fitted_acceleration_psd(sim.truth.t, sim.truth.q) / np.asarray(problem.motion.acceleration_psd)
    return {"occluded": occluded, "deviation": out, "psd_ratio": psd}


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("--subjects", type=int, default=8)
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--scale", type=float, default=SmoothingConfig().robust_scale,
                        help="the loss's scale, keypoint deviations (default: SmoothingConfig's)")
    parser.add_argument("--validity-weights", type=float, nargs="+", default=None, metavar="W",
                        help="compare these weights of the validity prior (default loss) instead of the losses")
    parser.add_argument("--psd-scales", type=float, nargs="+", default=None, metavar="S",
                        help="compare the motion prior's acceleration spectral density times these factors "
                             "(default loss; the filter's warm start keeps the default) instead of the losses")
    parser.add_argument("--keypoint-stds", type=float, nargs="+", default=None, metavar="PX",
                        help="compare these keypoint deviations in the smoother, px (default loss; the filter's "
                             "warm start keeps 10 px) instead of the losses")
    parser.add_argument("--from-truth", action="store_true",
                        help="also run each variant from the true trajectory: whether the error is the optimum's "
                             "or the start's")
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    args = parser.parse_args()
    if sum(a is not None for a in (args.validity_weights, args.psd_scales, args.keypoint_stds)) > 1:
        parser.error("--validity-weights, --psd-scales and --keypoint-stds are separate studies: give one")
    default = SmoothingConfig(robust_scale=args.scale)
    if args.validity_weights is not None:
        variants = [(f"v_p x {w:g}", replace(default, validity_weight=w), 1.0, 10.0) for w in args.validity_weights]
    elif args.psd_scales is not None:
        variants = [(f"psd x {f:g}", default, f, 10.0) for f in args.psd_scales]
    elif args.keypoint_stds is not None:
        variants = [(f"keypoints {px:g} px", default, 1.0, px) for px in args.keypoint_stds]
    else:
        variants = [(kind, replace(default, robust=kind), 1.0, 10.0) for kind in ROBUST_LOSSES]
    jobs = [(s, t, o, args.seed, args.duration, variants, args.from_truth) for o in (False, True)
            for s in range(1, args.subjects + 1) for t in TASKS]
    started = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(_one, jobs))
    print(f"{len(jobs)} sessions x {len(variants)} variants (scale {args.scale:g}) in "
          f"{time.perf_counter() - started:.0f} s; fused, median/q75/whisker deg")
    print(f"{'variant':>22} {'clear':>20} {'occluded':>20} {'occluded/clear':>15}")
    labels_per_variant = 2 if args.from_truth else 1
    for kind in [label for name, *_ in variants for label in (name, name + " from truth")[:labels_per_variant]]:
        cells, medians = [], []
        for occluded in (False, True):
            s = summarise(np.concatenate([r["deviation"][kind] for r in results if r["occluded"] == occluded]))
            cells.append(f"{s.median:5.2f}/{s.q75:5.2f}/{s.whisker:6.2f}")
            medians.append(s.median)
        print(f"{kind:>22} {cells[0]:>20} {cells[1]:>20} {medians[1] / medians[0]:15.2f}")
    if args.psd_scales is not None:
        ratio = np.array([r["psd_ratio"] for r in results if not r["occluded"]])
        print("the true motion's fitted spectral density / the prior's, per joint (graphpose.model.motion."
              "fitted_acceleration_psd, velocities by differences), median [min, max] over the clear sessions:")
        for name, column in zip(JOINT_NAMES, ratio.T):
            print(f"{name:>26} {np.median(column):7.3f} [{column.min():.3f}, {column.max():.3f}]")


if __name__ == "__main__":
    main()

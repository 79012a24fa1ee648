"""Consistency of the fixed-lag smoother's lagged deviations (``FixedLagConfig.marginals``).

Replays simulated study sessions (graphpose.sim's OpenPose-like detections) as the ``fixed-lag``
backend does (the smoothers' keypoint deviation; fused, the keypoint offsets estimated online)
with the marginals on, in each sensor mode of ``--modes``. Only the joint-by-joint deviations:
the fixed-lag smoother reports no cross-covariances.

Output: per session the mean ``e^2 / sigma^2`` of the lagged estimates after the first second;
per mode, pooled, the same (1 if the deviations are right, above 1: too small) and the share of
estimates with ``|e| < 1.96 sigma`` (95 % if right), then both per joint. The backend reports
deviations in fused mode only; ``--modes camera,robot`` shows why (there the arm's redundancy or
the wrist and the detector's offsets go unseen and the Gaussian marginal is far too narrow).

Run: python bench/nees_fixed_lag.py [--sessions 8] [--duration 20] [--seed 300] [--modes fused,camera,robot]
"""

from __future__ import annotations

import argparse

import numpy as np

import _timing  # noqa: F401  (one core)
from graphpose.model.joints import JOINTS, N_JOINTS
from graphpose.model.problem import problem_for_session
from graphpose.sim.simulate import SimulationSettings, simulate_session
from graphpose.sim.tasks import TASKS
from solvers.fixed_lag.config import FixedLagConfig
from solvers.registry import BackendOptions, smoothers_problem
from solvers.registry import replay_fixed_lag as replay


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("--sessions", type=int, default=8)
    parser.add_argument("--duration", type=float, default=20.0, help="simulated session length, s")
    parser.add_argument("--seed", type=int, default=300)
    parser.add_argument("--modes", default="fused,camera,robot")
    args = parser.parse_args()
    options = BackendOptions()
    for mode in args.modes.split(","):
        ratio, inside = [], []
        for i in range(args.sessions):
            sim = simulate_session(1 + i % 8, TASKS[i % 4], args.seed + i, SimulationSettings(duration=args.duration))
            problem = smoothers_problem(problem_for_session(sim.session, mode), options)
            offsets = options.keypoint_offset_std_m if mode == "fused" else 0.0
            lagged, _ = replay(sim.session, problem, FixedLagConfig(lag_s=options.lag_s, keypoint_offset_std_m=offsets,
                                                                    marginals=True), options.seed)
            keep = lagged.t > lagged.t[0] + 1.0
            truth = np.column_stack([np.interp(lagged.t[keep], sim.truth.t, sim.truth.q[:, j])
                                     for j in range(N_JOINTS)])
            if lagged.q_std is None:
                raise ValueError("the NEES needs the fixed-lag smoother's marginals (FixedLagConfig.marginals)")
            z = (lagged.q[keep] - truth) / lagged.q_std[keep]
            ratio.append(z**2)
            inside.append(np.abs(z) < 1.96)
            print(f"  {mode} {sim.session.name}: mean e^2/sigma^2 {np.mean(z**2):.2f}", flush=True)
        ratio, inside = np.concatenate(ratio), np.concatenate(inside)
        print(f"{mode}, {args.sessions} sessions x {args.duration:g} s: mean e^2/sigma^2 {ratio.mean():.2f} "
              f"pooled (1 if right); inside 1.96 sigma {100 * inside.mean():.0f} % (95 %)", flush=True)
        print("    per joint e^2/sigma^2: " + ", ".join(f"{j.name} {r:.2f}" for j, r in zip(JOINTS, ratio.mean(axis=0)))
              + "\n    per joint inside: "
              + ", ".join(f"{j.name} {100 * r:.0f} %" for j, r in zip(JOINTS, inside.mean(axis=0))),
              flush=True)


if __name__ == "__main__":
    main()

"""Joint estimation of the segment lengths by the NLP backend, from deliberately wrong lengths.

For each simulated session (fused), the problem is given lengths each off by 10 % (alternately
+10 % and -10 %, torso first), the prior of the NLP is centred there (5 % deviation, its
default), and the NLP estimates the five lengths with the posture. Printed per session: the
error of every length before and after (cm), and the posture's deviation from the simulated
truth (median / 75th percentile / upper whisker, deg) with the wrong lengths held fixed, with
the lengths estimated, and with the true lengths. The particle filter, run with the wrong
lengths, is the warm start of both NLP runs.

Run: python bench/study_nlp_lengths.py [--sessions 4] [--duration 30] [--seed 11] [--unbiased]
Target (issue 6): every length within 1 cm of the truth; deviation better than with the wrong lengths.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import _timing  # noqa: F401  (one core)
import numpy as np

from graphpose.kinematics import SEGMENTS, SegmentLengths
from graphpose.metrics import joint_deviation_deg, summarise
from graphpose.problem import problem_for_session
from graphpose.simulate import SimulationSettings, simulate_session
from solvers.nlp import NlpConfig, run_nlp
from solvers.particle_filter import ParticleFilterConfig, run_particle_filter

TASKS = "abcd"


def _stats(estimate, truth) -> str:
    s = summarise(joint_deviation_deg(estimate.t, estimate.q, truth.t, truth.q))
    return f"{s.median:4.1f}/{s.q75:4.1f}/{s.whisker:5.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=4, help="simulated sessions (subjects 1.., tasks a-d)")
    parser.add_argument("--duration", type=float, default=30.0, help="session length, s")
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--error", type=float, default=0.10, help="relative error of the given lengths")
    parser.add_argument("--unbiased", action="store_true",
                        help="simulate OpenPose without its constant per-keypoint offsets (9 mm s.d. per axis by "
                             "default), to separate the estimator from the detector's bias")
    args = parser.parse_args()
    signs = np.array([1, -1, 1, -1, 1])[: len(SEGMENTS)]
    worst, improved = [], 0
    print(f"{'session':>8} {'length errors before -> after, cm (' + ', '.join(SEGMENTS) + ')':>70} | "
          f"deviation median/q75/whisker deg: wrong fixed | estimated | true")
    for i in range(args.sessions):
        settings = SimulationSettings(duration=args.duration)
        if args.unbiased:
            settings = replace(settings, openpose=replace(settings.openpose, bias_m=0.0))
        sim = simulate_session(i + 1, TASKS[i % len(TASKS)], args.seed, settings)
        true = sim.session.body.lengths.as_array()
        wrong = SegmentLengths(*map(float, true * (1 + args.error * signs)))
        truth_problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
        problem = replace(truth_problem, body=replace(truth_problem.body, lengths=wrong))
        started = time.perf_counter()
        pf = run_particle_filter(sim.session, problem, ParticleFilterConfig.recommended(), args.seed)
        fixed = run_nlp(sim.session, problem, NlpConfig(marginals=False), args.seed, initial=pf)
        joint = run_nlp(sim.session, problem, NlpConfig(estimate_lengths=True, marginals=False), args.seed, initial=pf)
        exact = run_nlp(sim.session, truth_problem, NlpConfig(marginals=False), args.seed, initial=pf)
        estimated = np.array([joint.diagnostics["segment_lengths_m"][s] for s in SEGMENTS])
        before, after = 100 * (wrong.as_array() - true), 100 * (estimated - true)
        worst.append(np.max(np.abs(after)))
        dev_fixed = summarise(joint_deviation_deg(fixed.t, fixed.q, sim.truth.t, sim.truth.q)).median
        dev_joint = summarise(joint_deviation_deg(joint.t, joint.q, sim.truth.t, sim.truth.q)).median
        improved += dev_joint < dev_fixed
        cells = ", ".join(f"{b:+5.1f}->{a:+5.1f}" for b, a in zip(before, after))
        print(f"{sim.session.name:>8} {cells:>70} | {_stats(fixed, sim.truth)} | {_stats(joint, sim.truth)} | "
              f"{_stats(exact, sim.truth)}  ({time.perf_counter() - started:.0f} s)", flush=True)
    print(f"largest length error after estimation: {max(worst):.2f} cm (target 1 cm); "
          f"deviation median improved in {improved} of {args.sessions} sessions")


if __name__ == "__main__":
    main()

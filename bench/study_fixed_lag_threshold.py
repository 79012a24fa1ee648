"""The fixed-lag smoother's relinearisation thresholds, keypoint offsets estimated: accuracy against update time.

iSAM2 relinearises a knot's factors when its joint angles (or rates) have moved more than a
threshold since their linearisation. Per simulated session (fused, keypoints at the smoothers'
10 px, 1 s lag, the offsets estimated online as the ``fixed-lag`` backend does), the session is
replayed once per threshold pair (angles rad / rates rad/s, ``--thresholds``).

Output: per session its lagged median deviation (after the first second) and median update time
per camera frame, then per pair the pooled median / q75 / whisker (deg) and the median of the
sessions' median update times. The replays are the same code on the same frames, so a
difference in deviation is the thresholds'; a difference in time is the thresholds' and the
machine's (alternate runs on a quiet machine). ``--partial-check`` turns on iSAM2's partial
relinearisation check.

Run: python bench/study_fixed_lag_threshold.py [--sessions 8] [--seed 500] [--duration 20]
     [--thresholds 0.005/0.05,0.02/0.05,0.02/0.1] [--partial-check]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

import _timing  # one core: imported before numpy
from graphpose.app.metrics import joint_deviation_deg, summarise
from graphpose.model.problem import problem_for_session
from solvers.fixed_lag.config import FixedLagConfig
from solvers.registry import BackendOptions, smoothers_problem
from solvers.registry import replay_fixed_lag as replay


def pairs(text: str) -> list[tuple[float, float]]:
    """``"a/v,a/v"`` -> [(angle, rate), ...]."""
    try:
        out = [tuple(float(x) for x in item.split("/")) for item in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected angle/rate pairs such as 0.005/0.05,0.02/0.05, got {text!r}") \
            from None
    if any(len(p) != 2 or not all(v > 0 for v in p) for p in out):
        raise argparse.ArgumentTypeError(f"expected positive angle/rate pairs, got {text!r}")
    return [(angle, rate) for angle, rate in out]


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("--sessions", type=int, default=8, help="simulated sessions (subjects 1.., tasks a-d)")
    parser.add_argument("--seed", type=int, default=500)
    parser.add_argument("--duration", type=float, default=20.0, help="session length, s")
    parser.add_argument("--thresholds", type=pairs, default=pairs("0.005/0.05,0.02/0.05,0.02/0.1"),
                        help="angle/rate threshold pairs, rad / rad/s, comma-separated")
    parser.add_argument("--partial-check", action="store_true",
                        help="also replay each pair with iSAM2's partial relinearisation check")
    args = parser.parse_args()
    base = FixedLagConfig(lag_s=1.0, keypoint_offset_std_m=BackendOptions().keypoint_offset_std_m)
    variants = [(angle, rate, partial) for angle, rate in args.thresholds
                for partial in ((False, True) if args.partial_check else (False,))]
    results = {variant: ([], []) for variant in variants}
    for i in range(args.sessions):
        sim, seed = _timing.study_session(i, args.seed, args.duration)
        problem = smoothers_problem(problem_for_session(sim.session, "fused"))
        cells = []
        for angle, rate, partial in variants:
            config = replace(base, relinearize_threshold_offsets=angle, relinearize_threshold_velocity=rate,
                             partial_relinearization_check=partial)
            lagged, _ = replay(sim.session, problem, config, seed)
            after = lagged.t >= lagged.t[0] + 1.0      # after the first second (the warm-up)
            e = joint_deviation_deg(lagged.t[after], lagged.q[after], sim.truth.t, sim.truth.q)
            results[angle, rate, partial][0].append(e.ravel())
            results[angle, rate, partial][1].append(lagged.diagnostics["update_ms_median"])
            cells.append(f"{angle:g}/{rate:g}{' partial' if partial else ''}: {np.median(e):.2f} deg, "
                         f"{lagged.diagnostics['update_ms_median']:.2f} ms")
        print(f"{sim.session.name}: " + " | ".join(cells), flush=True)
    for (angle, rate, partial), (errors, times) in results.items():
        s = summarise(np.concatenate(errors))
        print(f"thresholds {angle:g} rad / {rate:g} rad/s{', partial check' if partial else ''}: median "
              f"{s.median:.2f} / q75 {s.q75:.2f} / whisker {s.whisker:.2f} deg; update {np.median(times):.2f} ms "
              "(median of the sessions' medians)")


if __name__ == "__main__":
    main()

"""RULA scoring of many postures: batched numpy against a per-posture Python loop.

Times :func:`graphpose.ergonomics.score_postures` (the chain walk, every measurement and the whole
worksheet with Tables A, B and C) and the numpy surrogate (:func:`graphpose.ergonomics.surrogate_scores`)
on one core for 100,000 postures drawn uniformly within the joint limits, against a baseline
run in the same process: the same scoring called once per posture on 1,000 postures (what a
Python loop over time steps costs).

Run: python bench/bench_rula.py [--repeats 5]
Target (issue 7): 100,000 postures scored in well under a second.
"""

from __future__ import annotations

import argparse

import numpy as np  # noqa: E402

from _timing import best_of  # noqa: E402  (sets one-core threading first)
from graphpose.ergonomics import score_postures, surrogate_scores  # noqa: E402
from graphpose.model.joints import sample_uniform  # noqa: E402
from graphpose.model.kinematics import BodyModel  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--postures", type=int, default=100_000)
    parser.add_argument("--loop-postures", type=int, default=1_000)
    args = parser.parse_args()
    body = BodyModel()
    rng = np.random.default_rng(0)
    q = sample_uniform(rng, args.postures)
    score_postures(body, q[:1000])  # warm up
    t_batch = best_of(args.repeats, lambda: score_postures(body, q))
    t_surrogate = best_of(max(1, args.repeats // 2), lambda: surrogate_scores(body, q))
    q_loop = q[: args.loop_postures]
    t_loop = best_of(2, lambda: [score_postures(body, qi) for qi in q_loop])
    per_batch, per_loop = t_batch / args.postures, t_loop / args.loop_postures
    print(f"exact RULA, batched:        {args.postures:>7} postures in {t_batch * 1e3:7.1f} ms "
          f"({per_batch * 1e6:.2f} us/posture)")
    print(f"surrogate RULA, batched:    {args.postures:>7} postures in {t_surrogate * 1e3:7.1f} ms "
          f"({t_surrogate / args.postures * 1e6:.2f} us/posture)")
    print(f"exact RULA, per-posture loop: {args.loop_postures:>5} postures in {t_loop * 1e3:7.1f} ms "
          f"({per_loop * 1e6:.1f} us/posture)")
    print(f"batched is {per_loop / per_batch:.0f}x faster per posture than the loop")


if __name__ == "__main__":
    main()

"""Posture validity v_p (the Jiang & Liu 2018 network): microseconds per posture at 50,000 postures.

Times ``PostureValidity.__call__`` (the map to DART's angles, the 6-128-128-128-1 network and
its sigmoid) on one core for 50,000 postures drawn over the joint box, evaluated in float64
(the default) and in float32, against baselines run in the same process on the same postures:

- ``casadi_map``: the same model traced symbolically (``PostureValidity.casadi_function``, an
  MX function) and evaluated by ``Function.map(N)``, what the smoothers' evaluations cost;
- ``loop``: the float64 numpy call once per posture, on 1,000 postures.

Run: python bench/bench_validity.py [--repeats 5] [--postures 50000]
"""

from __future__ import annotations

import argparse

import numpy as np  # noqa: E402

from _timing import best_of  # noqa: E402  (sets one-core threading first)
from graphpose.model.joints import sample_uniform  # noqa: E402
from graphpose.model.validity import PostureValidity  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--postures", type=int, default=50_000)
    args = parser.parse_args()
    n = args.postures
    rng = np.random.default_rng(0)
    q = sample_uniform(rng, n)
    net64 = PostureValidity.from_package()
    net32 = net64.astype("float32")

    results = {}
    for name, net in (("numpy float64", net64), ("numpy float32", net32)):
        net(q)  # warm up
        results[name] = best_of(args.repeats, lambda net=net: net(q))
    print(f"max |v_p(float32) - v_p(float64)| = {np.abs(net32(q) - net64(q)).max():.1e}")

    mapped = net64.casadi_function().map(n)
    q_columns = np.ascontiguousarray(q.T)
    results["casadi_map"] = best_of(max(1, args.repeats // 2), lambda: mapped(q_columns))

    n_loop = 1_000
    loop = best_of(2, lambda: [net64(qi) for qi in q[:n_loop]])

    base = results["numpy float64"]
    print(f"{n} postures, one core:")
    print(f"{'evaluation':>15} {'us/posture':>11} {'vs float64':>11}")
    for name, seconds in results.items():
        print(f"{name:>15} {1e6 * seconds / n:>11.2f} {seconds / base:>10.2f}x")
    print(f"{'loop (1,000)':>15} {1e6 * loop / n_loop:>11.2f} {(loop / n_loop) / (base / n):>10.0f}x")


if __name__ == "__main__":
    main()

"""Speed of the NLP backend (CasADi + IPOPT), fused, 30 Hz knots, one core.

On a simulated 60 s session (1,800 knots; 12,000 robot samples): the particle filter (the warm
start, timed as the baseline), the factor-graph smoother from the same start, and the NLP from
the same start, compiled (JIT, when a C compiler is present) and, with --vm, in CasADi's virtual
machine; their optimum agreement and deviation from the simulated truth, in the same process.

With --seams D: a D-second session solved in windows (--window, default 60 s, 4 s margins) and as
one NLP, their largest difference overall and near the seams, and both deviations from the truth.

Run: python bench/bench_nlp.py [--durations 60] [--vm] [--window 60] [--seams 150]
Target (issue 6): the 60 s session solved in under 10 s, with the factor graph's time beside it.
"""

from __future__ import annotations

import argparse
import time
from typing import Literal

import numpy as np

import _timing  # one core: imported before numpy
from graphpose.app.metrics import joint_deviation_deg, summarise
from solvers.factor_graph.config import SmootherConfig
from solvers.nlp.config import NlpConfig
from solvers.registry import run_nlp, run_smoother


def _deviation(estimate, truth) -> str:
    s = summarise(joint_deviation_deg(estimate.t, estimate.q, truth.t, truth.q))
    return f"{s.median:.2f}/{s.q75:.2f}/{s.whisker:.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("--durations", type=float, nargs="+", default=[60.0])
    parser.add_argument("--vm", action="store_true", help="also solve in CasADi's virtual machine (no compilation)")
    parser.add_argument("--window", type=float, default=60.0, help="NLP window, s (sessions longer are windowed)")
    parser.add_argument("--seams", type=float, default=None,
                        help="instead: windowed against single-NLP solve of a session this long, s")
    args = parser.parse_args()
    if args.seams is not None:
        seams(args.seams, args.window)
        return
    for duration in args.durations:
        sim, problem, pf, pf_s = _timing.fused_bench_session(duration)
        start = time.perf_counter()
        fg = run_smoother(sim.session, problem, SmootherConfig(marginals=False), 0, initial=pf)
        fg_s = time.perf_counter() - start
        print(f"{duration:.0f} s session, {fg.diagnostics['knots']} knots, {len(sim.session.robot.t)} robot samples: "
              f"particle filter {pf_s:.1f} s | factor graph {fg_s:.2f} s ({fg.diagnostics['iterations']} LM steps), "
              f"deviation median/q75/whisker PF {_deviation(pf, sim.truth)}, FG {_deviation(fg, sim.truth)} deg",
              flush=True)
        variants: list[tuple[str, Literal["auto", "none"]]] = [("compiled", "auto")]
        if args.vm:
            variants.append(("virtual machine", "none"))
        for label, compile in variants:
            start = time.perf_counter()
            est = run_nlp(sim.session, problem, NlpConfig(compile=compile, marginals=False, window_s=args.window),
                          0, initial=pf)
            total = time.perf_counter() - start
            d = est.diagnostics
            windows = d["windows"]
            print(f"  NLP {label:>15}: {total:6.2f} s = {total / fg_s:4.1f}x the factor graph (trace+compile "
                  f"{d['trace_compile_s']:.2f}, build {d['build_s']:.2f}, IPOPT {d['solve_s']:.2f} s; "
                  f"{len(windows)} window(s), {d['iterations']} iterations, {d['status']}; compiled "
                  f"{windows[0]['compiled']}) | max |NLP - FG| {np.rad2deg(np.max(np.abs(est.q - fg.q))):.3f} deg, "
                  f"deviation {_deviation(est, sim.truth)} deg", flush=True)


def seams(duration: float, window: float) -> None:
    sim, problem, pf, _ = _timing.fused_bench_session(duration)
    runs = {}
    for label, window_s in (("windowed", window), ("single", None)):
        start = time.perf_counter()
        runs[label] = run_nlp(sim.session, problem, NlpConfig(window_s=window_s, marginals=False), 0, initial=pf)
        print(f"{label:>9}: {time.perf_counter() - start:6.1f} s, {len(runs[label].diagnostics['windows'])} "
              f"window(s), {runs[label].diagnostics['iterations']} iterations, deviation "
              f"{_deviation(runs[label], sim.truth)} deg", flush=True)
    w, one = runs["windowed"], runs["single"]
    difference = np.rad2deg(np.max(np.abs(w.q - one.q), axis=1))
    cuts = [r["t_start"] + NlpConfig().overlap_s for r in w.diagnostics["windows"][1:]]
    near = np.zeros(len(w.t), bool)
    for cut in cuts:
        near |= np.abs(w.t - cut) < 2.0
    print(f"|windowed - single|: max {difference.max():.3f} deg, median {np.median(difference):.4f} deg; within 2 s "
          f"of the {len(cuts)} seam(s): max {difference[near].max() if near.any() else float('nan'):.3f} deg")


if __name__ == "__main__":
    main()

"""Which particle filter should start the batch smoother? Same sessions, same objective, different starts.

The smoother's Levenberg-Marquardt converges to the optimum nearest its start; under occlusion
(the elbow hidden most of a session) a poor start ends in a worse local optimum of the same
objective (a higher final cost). For each simulated session (fused; 8 subjects x 4 tasks, clear
and occluded, as ``graphpose simulate-study``) the smoother is run, on the smoothers' problem
(keypoints at 10 px), from each start of ``--starts``:

- ``warm``: ParticleFilterConfig.warm_start() (no sensor resetting) run on the smoothers'
  problem, its posterior mean;
- ``pf``: the ``pf`` backend's filter, ParticleFilterConfig.recommended() on the session's own
  problem (the filter's keypoint deviations), its posterior mean.

Every start is refined knot by knot (solvers.numerics.knot_init) as run_smoother does.

Output: per start and scene the start's and the smoother's median / 75th percentile / upper
whisker deviation from the simulated truth (deg), the sessions where this start reached the
lower final cost, the figures of the smoother from whichever start reached the lower cost, and
per session the smoother's median where the starts disagree by more than 0.5 deg. The same
objective from different starts: the lower final cost is the better optimum, whatever the
deviation says on one session.

Run: python bench/study_warm_start.py [--subjects 8] [--duration 20] [--seed 1] [--starts warm,pf]
     [--no-occlusion] [--max-iterations 50] [--workers 1]
"""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np

import _timing  # noqa: F401  (one core)
from graphpose.app.metrics import joint_deviation_deg, summarise
from graphpose.model.problem import problem_for_session
from graphpose.model.smoothing import SmoothingProblem, initial_trajectory
from graphpose.sim.simulate import SimulationSettings, simulate_session
from graphpose.sim.tasks import TASKS, Task
from solvers.factor_graph.config import SmootherConfig
from solvers.factor_graph.smoother import smooth
from solvers.numerics.knot_init import refine_knots
from solvers.pf.filter import ParticleFilterConfig, run_particle_filter
from solvers.registry import smoothers_problem

STARTS = ("warm", "pf")


def run_session(job: tuple[int, Task, bool, int, float, tuple[str, ...], int]) -> dict:
    subject, task, occluded, seed, duration, starts, max_iterations = job
    sim = simulate_session(subject, task, seed, SimulationSettings(duration=duration, occlusion=occluded))
    native = problem_for_session(sim.session, "fused")
    problem = smoothers_problem(native)
    sp0 = SmoothingProblem.from_session(sim.session, problem)
    out = {"name": sim.session.name, "occluded": occluded}
    for start in starts:
        if start == "warm":
            pf = run_particle_filter(sim.session, problem, ParticleFilterConfig.warm_start(), seed)
        else:
            pf = run_particle_filter(sim.session, native, ParticleFilterConfig.recommended(), seed)
        start_q = pf.mean if pf.mean is not None else pf.q
        X0, _ = refine_knots(sp0, initial_trajectory(sp0.knots, pf.t, start_q))
        X, _, diagnostics = smooth(sp0.with_prior(X0[0]), X0,
                                   SmootherConfig(marginals=False, max_iterations=max_iterations))
        out[start] = {"start": joint_deviation_deg(pf.t, start_q, sim.truth.t, sim.truth.q).ravel(),
                      "smoother": joint_deviation_deg(sp0.knots, X[:, :10], sim.truth.t, sim.truth.q).ravel(),
                      "cost": diagnostics["final_cost"], "iterations": diagnostics["iterations"]}
    return out


def _figures(e: np.ndarray) -> str:
    s = summarise(e)
    return f"{s.median:5.2f} / {s.q75:5.2f} / {s.whisker:5.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("--subjects", type=int, default=8)
    parser.add_argument("--duration", type=float, default=20.0, help="seconds per session")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--starts", default=",".join(STARTS), help=f"comma-separated, of {', '.join(STARTS)}")
    parser.add_argument("--no-occlusion", action="store_true", help="only the clear sessions")
    parser.add_argument("--max-iterations", type=int, default=SmootherConfig().max_iterations,
                        help="the smoother's LM steps at most (default: SmootherConfig's)")
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    starts = tuple(args.starts.split(","))
    if not starts or any(s not in STARTS for s in starts):
        parser.error(f"--starts: expected a comma-separated list of {', '.join(STARTS)}, got {args.starts!r}")
    scenes = (False,) if args.no_occlusion else (False, True)
    jobs = [(subject, task, occluded, args.seed + 100 * subject + i, args.duration, starts, args.max_iterations)
            for occluded in scenes for subject in range(1, args.subjects + 1) for i, task in enumerate(TASKS)]
    with ProcessPoolExecutor(max(1, args.workers)) as pool:
        results = []
        for r in pool.map(run_session, jobs):
            results.append(r)
            print(f"{r['name']}{' (occluded)' if r['occluded'] else ''}: " + "; ".join(
                f"{s} start {np.median(r[s]['start']):.2f} -> {np.median(r[s]['smoother']):.2f} deg, cost "
                f"{r[s]['cost']:.1f} ({r[s]['iterations']} it)" for s in starts), flush=True)
    for occluded in scenes:
        rs = [r for r in results if r["occluded"] == occluded]
        print(f"{'occluded' if occluded else 'clear'} ({len(rs)} sessions), median / q75 / whisker deg:")
        for s in starts:
            lowest = sum(r[s]["cost"] <= min(r[o]["cost"] for o in starts) for r in rs)
            print(f"  {s:5s}: start {_figures(np.concatenate([r[s]['start'] for r in rs]))}; smoother "
                  f"{_figures(np.concatenate([r[s]['smoother'] for r in rs]))}; lowest final cost in {lowest} "
                  f"sessions")
        if len(starts) > 1:
            best = [min((r[s] for s in starts), key=lambda x: x["cost"]) for r in rs]
            print(f"  the start with the lower final cost, per session: smoother "
                  f"{_figures(np.concatenate([b['smoother'] for b in best]))}")
            differ = [r for r in rs if np.ptp([np.median(r[s]["smoother"]) for s in starts]) > 0.5]
            for r in differ:
                print(f"    {r['name']}: " + ", ".join(f"{s} {np.median(r[s]['smoother']):.2f} deg (cost "
                                                      f"{r[s]['cost']:.1f})" for s in starts))


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()

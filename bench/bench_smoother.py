"""Speed of the factor-graph smoothers, fused, 30 Hz knots, one core.

Batch (solvers.factor_graph): on simulated sessions of each of ``--durations`` (default 60 s,
1,800 knots, and 5 min, 9,000 knots; ``--sessions`` per duration, seeds 7, 8, ...), the
``smoother`` backend's configuration (the keypoint offsets estimated) and the same with the
offsets only considered in the marginals, each started from the particle filter's estimate
(whose own time is printed as the baseline). The lengths alternate within every repeat, so that
a busy spell of the machine falls on all of them; the fastest of ``--repeat`` runs is reported.
Per run: Levenberg-Marquardt's time without the marginals, its iterations and stop reason, the
time per phase (build, refine, evaluate, assemble, solve), the marginals per knot, the final
cost and the deviation from the truth (median / q75 / whisker, deg). Then, between the two
shortest durations, the ratio of every phase's time and of the time per iteration (the growth
with the session's length); with several sessions, the ratio of the medians too, since LM's
iterations vary from session to session.

Fixed-lag (solvers.fixed_lag, ``--online`` s, 1 s lag): the backend's configuration (the offsets
estimated online) and the same without them, replayed ``--online-repeat`` times alternately:
median, p95 and maximum update time per camera frame (wall and CPU), the work per frame, and the
lagged deviation against the batch smoother's on the same session and frames (the ratio is how
much the online estimate loses). ``--fixed-lag-baseline`` adds the numpy evaluation of the
window; ``--band``, ``--threshold*``, ``--partial-check`` vary iSAM2's relinearisation.

Run: python bench/bench_smoother.py [--durations 60 300] [--sessions 1] [--online 20] [--repeat 3] [--reference]
     [--unrefined] [--band N] [--threshold RAD] [--threshold-offsets RAD] [--velocity-threshold RAD_S]
     [--partial-check] [--fixed-lag-baseline] [--online-repeat N]
     (batch only: --online 0; fixed-lag only: --durations with no value)
Targets: 60 s smoothed under 3 s, 5 min under 5.5x the 60 s; fixed-lag update under 3 ms median
and 15 ms p95; marginals under 0.5 ms per knot; the fixed-lag's lagged median within 1.10x the
batch's.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

import _timing  # one core: imported before numpy
from graphpose.app.metrics import joint_deviation_deg, summarise
from graphpose.model.problem import problem_for_session
from graphpose.sim.simulate import SimulationSettings, simulate_session
from solvers.factor_graph.config import SmootherConfig
from solvers.fixed_lag.config import FixedLagConfig
from solvers.registry import BackendOptions, run_smoother
from solvers.registry import replay_fixed_lag as replay

REFERENCE = SmootherConfig(linear_solver="gtsam", damping="tenfold", initial_lambda=1e-4, relative_tolerance=1e-7,
                           refine_start=None)
"""The first implementation (GTSAM elimination, tenfold damping), for --reference."""


PHASES = (("build", "build_s"), ("refine", "refine_s"), ("evaluate", "evaluate_s"), ("assemble", "assemble_s"),
          ("solve", "solve_s"), ("marginals", "marginals_s"))
"""Phases of the batch smoother (diagnostics keys): problem building and attachment, the
knot-by-knot refinement of the start, residual and Jacobian evaluation, normal-equation
assembly, block cyclic reduction, gtsam.Marginals."""


def _phases(d: dict, lm_s: float) -> dict:
    out = {name: d.get(key, 0.0) for name, key in PHASES}
    out["LM"] = lm_s
    out["iterations"] = d["iterations"]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("--durations", type=float, nargs="*", default=[60.0, 300.0])
    parser.add_argument("--online", type=float, default=20.0, help="session length for the fixed-lag run, s (0: none)")
    parser.add_argument("--reference", action="store_true",
                        help="also run the first implementation (GTSAM elimination, tenfold damping) and compare")
    parser.add_argument("--unrefined", action="store_true",
                        help="also run LM from the particle filter's estimate itself (no knot-by-knot refinement)")
    parser.add_argument("--sessions", type=int, default=1,
                        help="simulated sessions per duration (seeds 7, 8, ...): with more than one, the ratio of "
                             "the durations' median times too (LM's iterations vary from session to session)")
    parser.add_argument("--repeat", type=int, default=3,
                        help="smoother runs per session, the lengths alternating; the fastest is reported")
    parser.add_argument("--band", type=int, default=None, help="fixed-lag relinearize_band (default: none)")
    parser.add_argument("--threshold", type=float, default=FixedLagConfig().relinearize_threshold,
                        help="fixed-lag relinearisation threshold, rad (default: FixedLagConfig's)")
    parser.add_argument("--threshold-offsets", type=float, default=FixedLagConfig().relinearize_threshold_offsets,
                        help="fixed-lag relinearisation threshold while the keypoint offsets are estimated, rad "
                             "(default: FixedLagConfig's)")
    parser.add_argument("--velocity-threshold", type=float, default=FixedLagConfig().relinearize_threshold_velocity,
                        help="fixed-lag relinearisation threshold of the joint rates, rad/s "
                             "(default: FixedLagConfig's)")
    parser.add_argument("--partial-check", action="store_true",
                        help="fixed-lag: iSAM2's partial relinearisation check (not exact, see FixedLagConfig)")
    parser.add_argument("--fixed-lag-baseline", action="store_true",
                        help="also replay the fixed-lag smoother as configured before the compiled rows (numpy "
                             "evaluation of the window, full rows: compile='none', square_root=False) in the same "
                             "process, runs alternating")
    parser.add_argument("--online-repeat", type=int, default=1,
                        help="fixed-lag replays per configuration (alternating with the baseline's)")
    args = parser.parse_args()
    batch: dict[tuple[str, float], dict] = {}
    sessions = {}
    for duration in args.durations:
        for seed in range(7, 7 + args.sessions):
            sim, problem, pf, pf_s = _timing.fused_bench_session(duration, seed)
            dev_pf = summarise(joint_deviation_deg(pf.t, pf.q, sim.truth.t, sim.truth.q))
            print(f"{duration:6.0f} s, seed {seed}: PF {pf_s:6.1f} s, deviation median/q75/whisker {dev_pf.median:.1f}/"
                  f"{dev_pf.q75:.1f}/{dev_pf.whisker:.1f} deg", flush=True)
            sessions[duration, seed] = (sim, problem, pf, pf_s)
    # The backend's marginals: with the detector's keypoint offsets considered (solvers.numerics.consider).
    default = SmootherConfig(keypoint_offset_std_m=BackendOptions().keypoint_offset_std_m)
    variants = [("smoother", default), ("offsets considered", replace(default, estimate_keypoint_offsets=False))] \
        + ([("unrefined", replace(default, refine_start=None))] if args.unrefined else [])
    # The lengths alternate within every repeat, so that a busy spell of the machine does not
    # fall on one length only; the fastest run of each is reported.
    runs: dict[tuple[str, float, int], list] = {}
    for _ in range(args.repeat):
        for (duration, seed), (sim, problem, pf, _) in sessions.items():
            for name, config in variants:
                start = time.perf_counter()
                est = run_smoother(sim.session, problem, config, 0, initial=pf)
                total = time.perf_counter() - start
                without_marginals = total - est.diagnostics.get("marginals_s", 0.0)
                runs.setdefault((name, duration, seed), []).append((without_marginals, est))
    per_session: dict[tuple[str, float], list] = {}   # (LM s, iterations) of each session
    for (duration, seed), (sim, problem, pf, pf_s) in sessions.items():
        for name, _ in variants:
            lm, est = min(runs[name, duration, seed], key=lambda r: r[0])
            d = est.diagnostics
            per_session.setdefault((name, duration), []).append((lm, d["iterations"]))
            if seed == 7:
                batch[name, duration] = _phases(d, lm) | {"knots": d["knots"], "pf": pf_s}
            dev = summarise(joint_deviation_deg(est.t, est.q, sim.truth.t, sim.truth.q))
            print(f"{duration:6.0f} s, seed {seed}, {d['knots']} knots, {name}: {lm:6.2f} s without marginals "
                  f"(fastest of {args.repeat}: {', '.join(f'{r[0]:.2f}' for r in runs[name, duration, seed])}) = "
                  f"{pf_s / lm:.0f}x faster than the PF ({d['iterations']} iterations, {d['accepted']} accepted, "
                  f"{d['stop_reason']}; "
                  f"build {d['build_s']:.2f}, refine {d.get('refine_s', 0.0):.2f}, evaluate {d['evaluate_s']:.2f}, "
                  f"assemble {d['assemble_s']:.2f}, solve {d['solve_s']:.2f} s), marginals {d['marginals_s']:.2f} s = "
                  f"{1e3 * d['marginals_s'] / d['knots']:.3f} ms/knot | final cost {d['final_cost']:.2f} | deviation "
                  f"median/q75/whisker {dev.median:.1f}/{dev.q75:.1f}/{dev.whisker:.1f} deg", flush=True)
            if args.reference and name == "smoother":
                start = time.perf_counter()
                ref = run_smoother(sim.session, problem, REFERENCE, 0, initial=pf)
                r = ref.diagnostics
                ref_lm = time.perf_counter() - start - r.get("marginals_s", 0.0)
                print(f"{duration:6.0f} s reference: LM {ref_lm:6.2f} s ({r['iterations']} iterations, "
                      f"{r['stop_reason']}), final cost {r['final_cost']:.6f} against {d['final_cost']:.6f}; |dq| max "
                      f"{np.rad2deg(np.max(np.abs(est.q - ref.q))):.4f} deg", flush=True)
    durations = sorted({d for _, d in batch})
    if len(durations) >= 2:
        a, b = durations[:2]
        for name in dict.fromkeys(n for n, _ in batch):
            A, B = batch[name, a], batch[name, b]
            print(f"{name}: {b:.0f} s / {a:.0f} s (duration ratio {b / a:.1f}, knots {B['knots'] / A['knots']:.2f}): "
                  + ", ".join(f"{k} {B[k]:.2f}/{A[k]:.2f} s = {B[k] / A[k]:.2f}" if A[k] > 0 else f"{k} -"
                              for k in ("LM", "build", "refine", "evaluate", "assemble", "solve", "marginals"))
                  + f"; iterations {B['iterations']}/{A['iterations']}; PF {B['pf'] / A['pf']:.2f}", flush=True)
            print(f"{name}: cost ratio {b:.0f} s / {a:.0f} s: {B['LM'] / A['LM']:.2f} (target < 5.5; "
                  f"per iteration {(B['LM'] / B['iterations']) / (A['LM'] / A['iterations']):.2f})", flush=True)
            if args.sessions > 1:
                (lm_a, it_a), (lm_b, it_b) = (np.array(per_session[name, d]).T for d in (a, b))
                print(f"{name}, {args.sessions} sessions per duration (seeds 7-{6 + args.sessions}): LM {b:.0f} s "
                      f"{', '.join(f'{x:.2f}' for x in lm_b)} s ({', '.join(f'{int(i)}' for i in it_b)} iterations), "
                      f"{a:.0f} s {', '.join(f'{x:.2f}' for x in lm_a)} s ({', '.join(f'{int(i)}' for i in it_a)}); "
                      f"ratio of the medians {np.median(lm_b) / np.median(lm_a):.2f}, of the means "
                      f"{np.mean(lm_b) / np.mean(lm_a):.2f}, per iteration "
                      f"{(lm_b.sum() / it_b.sum()) / (lm_a.sum() / it_a.sum()):.2f}",
                      flush=True)
    if args.online > 0:
        sim = simulate_session(3, "c", 7, SimulationSettings(duration=args.online))
        problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
        config = FixedLagConfig(lag_s=1.0, relinearize_band=args.band, relinearize_threshold=args.threshold,
                                relinearize_threshold_offsets=args.threshold_offsets,
                                relinearize_threshold_velocity=args.velocity_threshold,
                                partial_relinearization_check=args.partial_check)
        # The backend's configuration (the offsets estimated online), and without the offsets.
        configs = {"fixed-lag": replace(config, keypoint_offset_std_m=BackendOptions().keypoint_offset_std_m),
                   "fixed-lag, offsets not estimated": config}
        if args.fixed_lag_baseline:
            configs["baseline (numpy rows)"] = replace(config, compile="none", square_root=False,
                                                       partial_relinearization_check=False)
        # Alternating replays, so that a busy spell of the shared machine falls on both.
        replays: dict[str, list] = {name: [] for name in configs}
        for _ in range(args.online_repeat):
            for name, c in configs.items():
                replays[name].append(replay(sim.session, problem, c))
        # The batch smoother on the same session and frames (from the particle filter, as the default).
        batch_est = run_smoother(sim.session, problem, replace(default, marginals=False), 0)
        plain_est = run_smoother(sim.session, problem,
                                 replace(default, marginals=False, estimate_keypoint_offsets=False), 0)
        first = replays["fixed-lag"][0][0]
        keep = batch_est.t > first.t[0] + 1.0
        dev_b = summarise(joint_deviation_deg(batch_est.t[keep], batch_est.q[keep], sim.truth.t, sim.truth.q))
        dev_p = summarise(joint_deviation_deg(plain_est.t[keep], plain_est.q[keep], sim.truth.t, sim.truth.q))
        medians = {}
        for name, replayed in replays.items():
            lagged, filtered = replayed[0]
            d = lagged.diagnostics
            medians[name] = [r[0].diagnostics["update_ms_median"] for r in replayed]
            after = lagged.t > lagged.t[0] + 1.0
            dev = summarise(joint_deviation_deg(lagged.t[after], lagged.q[after], sim.truth.t, sim.truth.q))
            dev_f = summarise(joint_deviation_deg(filtered.t[after], filtered.q[after], sim.truth.t, sim.truth.q))
            p95 = [r[0].diagnostics["update_ms_p95"] for r in replayed]
            cpu = [(r[0].diagnostics["update_cpu_ms_median"], r[0].diagnostics["update_cpu_ms_p95"]) for r in replayed]
            threshold = args.threshold_offsets if d.get("keypoint_offsets_m") is not None else args.threshold
            print(f"{name}, 1 s lag, band {args.band}, relinearisation threshold {threshold} rad / "
                  f"{args.velocity_threshold or threshold} rad/s, partial check "
                  f"{replayed[0][0].diagnostics['config']['partial_relinearization_check']}, {args.online:.0f} s, "
                  f"compiled rows {d['compiled']}: update median {min(medians[name]):.2f} ms, p95 {min(p95):.2f} ms "
                  f"(best of {len(replayed)}: medians {', '.join(f'{m:.2f}' for m in medians[name])}; p95 "
                  f"{', '.join(f'{m:.2f}' for m in p95)}), max {d['update_ms_max']:.1f} ms per camera frame; CPU "
                  f"time median/p95 {', '.join(f'{a:.2f}/{b:.2f}' for a, b in cpu)} ms "
                  f"({d['batched_evaluations'] / d['updates']:.2f} batched evaluations and "
                  f"{d['interval_linearisations'] / d['updates']:.1f} interval linearisations per frame) | deviation "
                  f"median/q75 lagged {dev.median:.2f}/{dev.q75:.2f}, filtered {dev_f.median:.2f}/{dev_f.q75:.2f}, "
                  f"batch smoother {dev_b.median:.2f}/{dev_b.q75:.2f} deg: lagged median = "
                  f"{dev.median / dev_b.median:.2f}x the batch's (target <= 1.10); the batch smoother with the "
                  f"keypoint offsets only considered {dev_p.median:.2f}/{dev_p.q75:.2f} deg: "
                  f"{dev.median / dev_p.median:.2f}x", flush=True)
        if args.fixed_lag_baseline:
            base = replays["baseline (numpy rows)"]
            ratios = [a[0].diagnostics["update_ms_median"] / b[0].diagnostics["update_ms_median"]
                      for a, b in zip(replays["fixed-lag, offsets not estimated"], base)]
            cpu_ratios = [a[0].diagnostics["update_cpu_ms_median"] / b[0].diagnostics["update_cpu_ms_median"]
                          for a, b in zip(replays["fixed-lag, offsets not estimated"], base)]
            dq = max(np.max(np.abs(a[0].q - b[0].q)) for a, b in zip(replays["fixed-lag, offsets not estimated"], base))
            print("fixed-lag (offsets not estimated) / baseline update median, replay by replay: "
                  f"wall {', '.join(f'{r:.2f}' for r in ratios)}, "
                  f"CPU {', '.join(f'{r:.2f}' for r in cpu_ratios)}; "
                  f"lagged estimates differ by at most {dq:.1e} rad")


if __name__ == "__main__":
    main()

"""The paper-scale study with every registered backend: time per session and per step, and accuracy.

Simulates the paper's study (8 subjects x 4 tasks = 32 sessions; --occlusion adds the 32
occluded ones) from one seed into a temporary folder, runs every backend of the registry in
every sensor mode through graphpose.app.compare (process pool over all cores, or --scheduler for a
Dask cluster), and prints per backend and mode: median wall time per session and per step,
the real-time factor, the deviation figures and the RULA agreement, each time and the median
deviation also as a ratio to the particle filter ("pf") in the same run; then the occluded
sessions' figures against the clear ones. Not run by the tests (backends x 3 modes x 32 or 64
sessions of 20 s at the defaults: long on 2 cores; --subjects and --duration shrink it).

Run: python bench/bench_study.py [--subjects 8] [--duration 20] [--backends all] [--occlusion] [--workers N]
     [--keypoint-offset MM]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

from graphpose.app import compare  # noqa: E402
from graphpose.app import statistics as stats  # noqa: E402
from graphpose.app.cli.main import main as graphpose  # noqa: E402
from graphpose.app.report import table_text  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("--subjects", type=int, default=8)
    parser.add_argument("--duration", type=float, default=20.0, help="seconds per session (default 20)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--backends", default="all")
    parser.add_argument("--particles", type=int, default=500)
    parser.add_argument("--occlusion", action="store_true", help="also the occluded sessions")
    parser.add_argument("--keypoint-offset", default=None, metavar="MM",
                        help="the simulated detector's constant per-keypoint offset, mm per image axis (default: "
                             "OpenPose's measured 9; 0: none, what the estimators could do without it)")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--scheduler", default=None, help="Dask scheduler address")
    args = parser.parse_args()
    backends = compare.check_backends(args.backends.split(","))
    with tempfile.TemporaryDirectory(prefix="bench_study.") as tmp:
        study = Path(tmp) / "study"
        graphpose(["simulate-study", str(study), "--subjects", str(args.subjects), "--duration", str(args.duration),
                   "--seed", str(args.seed)] + ([] if args.occlusion else ["--no-occlusion"])
                  + ([] if args.keypoint_offset is None else ["--keypoint-offset", args.keypoint_offset]))
        sessions, _ = compare.find_sessions(study)
        specs = compare.make_specs(sessions, backends, ["robot", "camera", "fused"], args.seed,
                                   particles=args.particles)
        compare.preflight(specs)
        started = time.perf_counter()
        results = compare.execute(specs, args.workers, args.scheduler)
        wall = time.perf_counter() - started
    failed = [r for r in results if not r.ok]
    print(f"{len(results)} runs ({len(sessions)} sessions x {len(backends)} backends x 3 modes, "
          f"{args.duration:g} s each) in {wall:.0f} s wall on {args.scheduler or (args.workers or os.cpu_count())} "
          f"workers; {len(failed)} failed")
    timing = {(t["backend"], t["mode"]): t for t in stats.timing_table(results)}
    rows = []
    for h in stats.headline(results):
        t, pf_t = timing[(h["backend"], h["mode"])], timing.get(("pf", h["mode"]))
        pf_h = next((p for p in stats.headline(results) if p["backend"] == "pf" and p["mode"] == h["mode"]), None)
        rows.append({**h, "s_per_session": t["median_wall_s"], "ms_per_step": t["median_ms_per_step"],
                     "x_real_time": t["real_time_factor"],
                     "time_vs_pf": t["median_wall_s"] / pf_t["median_wall_s"] if pf_t else None,
                     "median_vs_pf": h["median_deg"] / pf_h["median_deg"] if pf_h else None})
    print(table_text(rows, ["backend", "mode", "s_per_session", "ms_per_step", "x_real_time", "time_vs_pf",
                            "median_deg", "q75_deg", "whisker_deg", "median_vs_pf", "same_max_pct", "same_level_pct"]),
          end="")
    deviation = {(d["backend"], d["mode"], d["scene"]): d for d in stats.deviation_table(results) if d["by"] == "all"}
    occluded = [{**d, "median_vs_clear": d["median_deg"] / deviation[(b, m, "clear")]["median_deg"]}
                for (b, m, scene), d in deviation.items() if scene == "occluded" and (b, m, "clear") in deviation]
    if occluded:
        print("occluded sessions:")
        print(table_text(occluded, ["backend", "mode", "median_deg", "q75_deg", "whisker_deg", "median_vs_clear"]),
              end="")
    print("the paper (fused, real study): median < 5, q75 10, whisker 23 deg; RULA same max / level: robot 18.75 / "
          "31.25, OpenPose 21.88 / 40.62, fused 75 / 87.5 %")
    for r in failed:
        print(f"FAILED {r.spec.session.key} {r.spec.backend} {r.spec.mode}: {r.error}")


if __name__ == "__main__":
    main()

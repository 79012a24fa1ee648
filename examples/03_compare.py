"""Compare backends and sensor modes on a study (or one session) from Python, and write the report.

The same as ``graphpose compare``, through graphpose.app.compare and graphpose.app.report: find the
sessions with a reference, run every (session, backend, mode) on a process pool, print the
headline table and write the report folder.

Run: python examples/03_compare.py STUDY --out DIR [--backends pf,pf-paper] [--particles 500] [--workers N]
"""

from __future__ import annotations

import argparse

from graphpose.app import compare
from graphpose.app.report import table_text, write_report

if __name__ == "__main__":  # the process pool re-imports this file in its workers
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("study")
    parser.add_argument("--out", required=True)
    parser.add_argument("--backends", default="all")
    parser.add_argument("--particles", type=int, default=500)
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args()

    sessions, _ = compare.find_sessions(args.study)
    specs = compare.make_specs(sessions, compare.check_backends(args.backends.split(",")), ["robot", "camera", "fused"],
                               seed=0, particles=args.particles)
    results = compare.execute(specs, workers=args.workers)
    print(table_text(compare.headline(results), ["backend", "mode", "median_deg", "q75_deg", "whisker_deg",
                                                 "same_max_pct", "same_level_pct"]), end="")
    write_report(args.out, results, command=f"python examples/03_compare.py {args.study} --out {args.out}",
                 settings=vars(args))
    print(f"report: {args.out}/index.html")

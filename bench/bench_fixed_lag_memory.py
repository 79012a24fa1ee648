"""Fixed-lag smoother online: peak memory and time per session second against the session's length.

Simulates one session per duration (``graphpose simulate OUT --duration D --seed 3``), then runs
``graphpose estimate SESSION --backend fixed-lag`` (or ``graphpose track SESSION --backend
fixed-lag``) on each in a subprocess of its own, and reports each run's peak resident memory
(the child's max RSS, from ``wait4``), its wall time and its CPU time (user + system, less
disturbed by other jobs on a shared machine) per second of session, and their ratios to the
first (shortest) duration of the same run.

Run: python bench/bench_fixed_lag_memory.py [--durations 60 600] [--command estimate|track]
    [--work DIR] (sessions are kept in DIR and reused when present; default a temporary folder)
Target (issue 22): the 600 s session's peak memory and time per session second within 1.2x of
the 60 s session's.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CLI = "import sys; from graphpose.app.cli.main import main; sys.exit(main(sys.argv[1:]))"
TARGET_RATIO = 1.2


def graphpose(*args: str) -> tuple[float, float, float]:
    """Run the command line in a child process: (peak RSS in MB, wall s, CPU s)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    start = time.perf_counter()
    child = subprocess.Popen([sys.executable, "-c", CLI, *args], env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE)
    _, status, usage = os.wait4(child.pid, 0)
    wall = time.perf_counter() - start
    child.returncode = os.waitstatus_to_exitcode(status)
    err = child.stderr.read().decode() if child.stderr is not None else ""
    if child.returncode != 0:
        raise SystemExit(f"graphpose {' '.join(args)} failed ({child.returncode}):\n{err}")
    return usage.ru_maxrss / 1024.0, wall, usage.ru_utime + usage.ru_stime


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--durations", type=float, nargs="+", default=[60.0, 600.0],
                        help="session lengths, s; the first is the baseline (default 60 600)")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--command", choices=["estimate", "track"], default="estimate")
    parser.add_argument("--work", type=Path, default=None, help="folder for the sessions (kept, and reused)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as scratch:
        work = args.work or Path(scratch)
        work.mkdir(parents=True, exist_ok=True)
        rows = []
        for duration in args.durations:
            session = work / f"session_{duration:g}s_seed{args.seed}"
            if not (session / "session.toml").is_file():
                graphpose("simulate", str(session), "--duration", f"{duration:g}", "--seed", str(args.seed), "--force")
            if args.command == "estimate":
                run = ("estimate", str(session), "--backend", "fixed-lag", "--out", str(work / "out"), "--force")
            else:
                run = ("track", str(session), "--backend", "fixed-lag", "--every", "1e9")
            rss, wall, cpu = graphpose(*run)
            rows.append((duration, rss, wall, cpu))
            print(f"{duration:7.0f} s  peak {rss:7.1f} MB  wall {wall:7.1f} s ({wall / duration:.3f} s per session s)"
                  f"  cpu {cpu:7.1f} s ({cpu / duration:.3f})", flush=True)
    base = rows[0]
    print(f"\n{args.command} --backend fixed-lag, ratios to the {base[0]:g} s session (target <= {TARGET_RATIO:g}):")
    print(f"{'session':>9} {'peak MB':>9} {'x':>6} {'wall/s':>8} {'x':>6} {'cpu/s':>8} {'x':>6}")
    for duration, rss, wall, cpu in rows:
        print(f"{duration:8.0f}s {rss:9.1f} {rss / base[1]:6.2f} {wall / duration:8.3f} "
              f"{(wall / duration) / (base[2] / base[0]):6.2f} {cpu / duration:8.3f} "
              f"{(cpu / duration) / (base[3] / base[0]):6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""SIGKILL ``graphpose estimate --force`` at random moments while it replaces an output folder that
holds another result, and check after each kill that the folder holds one whole set (its
summary's digests match its tables) and that no temporary file is left once the next write ran.

    python bench/bench_sigkill.py [--kills 40] [--seed 22]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from graphpose.io.estimate_files import ESTIMATE_FILES

ROOT = Path(__file__).resolve().parents[1]
CLI = "import sys; from graphpose.app.cli.main import main; sys.exit(main(sys.argv[1:]))"


def run(*args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-c", CLI, *args], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


def whole_set(out: Path) -> str | None:
    """The backend of the whole set in ``out``, or None when it is not one."""
    names = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    if names != sorted(ESTIMATE_FILES):
        return None
    summary = json.loads((out / "summary.json").read_text())
    for name, digest in summary["files_sha256"].items():
        if hashlib.sha256((out / name).read_bytes()).hexdigest() != digest:
            return None
    return summary["backend"]


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("--kills", type=int, default=40)
    parser.add_argument("--seed", type=int, default=22)
    args = parser.parse_args()
    rng = random.Random(args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        session, out = base / "session", base / "results" / "out"
        assert run("simulate", str(session), "--duration", "4", "--seed", "3").wait() == 0
        assert run("estimate", str(session), "--out", str(out), "--backend", "pf-paper",
                   "--particles", "50").wait() == 0
        started = time.perf_counter()
        assert run("estimate", str(session), "--out", str(out), "--particles", "50", "--force").wait() == 0
        duration = time.perf_counter() - started
        broken, stale, seen = 0, 0, {}
        for _ in range(args.kills):
            process = run("estimate", str(session), "--out", str(out), "--particles", "50", "--force",
                          "--backend", rng.choice(["pf", "pf-paper"]))
            time.sleep(rng.uniform(0.0, duration))
            process.kill()
            process.wait()
            backend = whole_set(out)
            broken += backend is None
            seen[backend] = seen.get(backend, 0) + 1
            left = [p.name for p in out.parent.iterdir() if p.name != "out"]
            stale += bool(left and left != [f".out.partial-{process.pid}"])
        assert run("estimate", str(session), "--out", str(out), "--particles", "50", "--force").wait() == 0
        left = [p.name for p in out.parent.iterdir() if p.name != "out"]
    print(f"{args.kills} kills over a {duration:.1f} s run: {broken} folders not one whole set, sets seen {seen}; "
          f"{stale} times something other than the killed run's staging folder beside it; after the next run: "
          f"{left or 'nothing'} beside the folder")
    return 1 if broken or stale or left else 0


if __name__ == "__main__":
    sys.exit(main())

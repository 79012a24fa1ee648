"""Digests of every backend's estimate in every sensor mode on two fixed simulated sessions.

The restructure of the package had to change no estimate: these digests were recorded before it
and are compared after it. Floating-point results depend on the CPU's vector instructions (the
particle filter's kernel is compiled for the host) and on the library versions, so the digests
are kept per platform. ``python tests/estimate_digests.py --record`` adds this platform's.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import tempfile
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

import graphpose as gp

STORE = Path(__file__).parent / "data" / "estimate_digests.json"
BACKENDS = ("pf", "pf-paper", "smoother", "fixed-lag", "nlp")
SESSIONS = {"plain": [], "occluded": ["--occlusion"]}


def platform_key() -> str:
    """The CPU's model and widest vector extension and the numeric libraries' versions.

    The model matters as well as the extension: numpy's BLAS picks its kernels per CPU family."""
    flags, model = "", platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags") and not flags:
                flags = line
            elif line.startswith("model name") and not model:
                model = line.split(":", 1)[1].strip()
    except OSError:
        pass
    simd = next((name for name in ("avx512f", "avx2", "avx") if f" {name}" in flags), "none")

    def v(package: str) -> str:
        try:
            return version(package)
        except PackageNotFoundError:
            return "-"

    return (f"{platform.machine()} {model} {simd} numpy {np.__version__} gtsam {v('gtsam')} casadi {v('casadi')} "
            f"opencv {v('opencv-python-headless')}")


def _digest(arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        if a is not None:
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


def compute(workdir: Path) -> dict[str, str]:
    """Every case's digest: the simulated session's files, then each backend's estimate on it."""
    from graphpose.app.cli.main import main

    digests: dict[str, str] = {}
    for name, extra in SESSIONS.items():
        folder = workdir / name
        if main(["simulate", str(folder), "--duration", "2", "--seed", "11", "--task", "c", *extra]) != 0:
            raise RuntimeError(f"simulate {name} failed")
        h = hashlib.sha256()
        for path in sorted(p for p in folder.rglob("*") if p.is_file()):
            h.update(path.relative_to(folder).as_posix().encode() + b"\0" + path.read_bytes())
        digests[f"{name}/session"] = h.hexdigest()
        session = gp.read_session(folder)
        for backend in BACKENDS:
            for mode in ("fused", "robot", "camera") if name == "plain" else ("fused",):
                est = gp.estimate(session, backend=backend, sensors=mode, seed=3, particles=200)
                digests[f"{name}/{backend}/{mode}"] = _digest((est.t, est.q, est.qdot, est.q_std, est.mean))
    return digests


def stored() -> dict[str, dict[str, str]]:
    return json.loads(STORE.read_text()) if STORE.exists() else {}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("--record", action="store_true", help="store this platform's digests")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        now = compute(Path(tmp))
    key = platform_key()
    if args.record:
        store = stored()
        store[key] = now
        STORE.write_text(json.dumps(store, indent=1, sort_keys=True) + "\n")
        print(f"recorded {len(now)} digests for {key}")
    else:
        print(json.dumps(now, indent=1, sort_keys=True))

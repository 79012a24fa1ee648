"""Cut the CMU BVH clips bundled in graphpose/data/motion (run once by a maintainer; not a test).

Keeps the hierarchy and the first motion rows byte for byte (frame 0, the cgspeed reference pose,
and the next SECONDS of motion at the file's 120 Hz) and rewrites only the ``Frames:`` line, as
tests/data/mocap/make_bvh_cuts.py does for the tests' shorter cuts. Usage::

    python bench/make_motion_clips.py FOLDER_WITH_62_01.bvh_ETC
"""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

CLIPS = ("62_01", "62_03", "62_04", "62_07", "62_18")
SECONDS = 6.0
RATE_HZ = 120


def _cut():
    spec = importlib.util.spec_from_file_location(
        "make_bvh_cuts", Path(__file__).resolve().parents[1] / "tests" / "data" / "mocap" / "make_bvh_cuts.py")
    module = importlib.util.module_from_spec(spec)   # type: ignore[arg-type]
    spec.loader.exec_module(module)                  # type: ignore[union-attr]
    return module.cut


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("source", type=Path, help="folder holding the CMU clips 62_01.bvh ... 62_18.bvh")
    args = parser.parse_args()
    cut = _cut()
    target = Path(__file__).resolve().parents[1] / "graphpose" / "data" / "motion"
    for clip in CLIPS:
        source = args.source / f"{clip}.bvh"
        lines = source.read_bytes().splitlines()
        motion = next(i for i, line in enumerate(lines) if line.strip().upper() == b"MOTION")
        available = int(lines[motion + 1].split(b":")[1])
        frames = min(available, 1 + int(SECONDS * RATE_HZ))
        cut(source, target / f"{clip}.bvh", frames)
        print(f"wrote {target / f'{clip}.bvh'} ({frames} of {available} frames)")

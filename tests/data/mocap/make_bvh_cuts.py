"""Cut the first frames of the CMU BVH clips into tests/data/mocap/ (run once; not a test).

Keeps the hierarchy and the first FRAMES motion rows byte for byte (frame 0, the cgspeed
reference pose, included) and rewrites only the ``Frames:`` line. Usage::

    python tests/data/mocap/make_bvh_cuts.py FOLDER_WITH_THE_CMU_CLIPS
"""

from __future__ import annotations

import sys
from pathlib import Path

CLIPS = ("62_01", "62_03", "62_04", "62_07")
FRAMES = 181  # the reference pose + 1.5 s at 120 Hz


def cut(source: Path, target: Path, frames: int = FRAMES) -> None:
    lines = source.read_bytes().splitlines(keepends=True)
    motion = next(i for i, line in enumerate(lines) if line.strip().upper() == b"MOTION")
    if not lines[motion + 1].strip().lower().startswith(b"frames:"):
        raise ValueError(f"{source}:{motion + 2}: expected 'Frames:'")
    ending = lines[motion + 1][len(lines[motion + 1].rstrip(b"\r\n")):]
    header = lines[:motion + 1] + [b"Frames: %d" % frames + ending] + [lines[motion + 2]]
    body = lines[motion + 3:motion + 3 + frames]
    if len(body) != frames:
        raise ValueError(f"{source}: fewer than {frames} frames")
    target.write_bytes(b"".join(header + body))


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python tests/data/mocap/make_bvh_cuts.py FOLDER_WITH_THE_CMU_CLIPS")
    folder = Path(sys.argv[1])
    here = Path(__file__).parent
    for clip in CLIPS:
        cut(folder / f"{clip}.bvh", here / f"{clip}_first{FRAMES}.bvh")
        print(f"wrote {here / f'{clip}_first{FRAMES}.bvh'}")

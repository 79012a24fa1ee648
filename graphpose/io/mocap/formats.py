"""Any supported motion-capture file, by its suffix or a named format."""

from __future__ import annotations

from pathlib import Path

from graphpose.io.mocap.bvh import read_bvh
from graphpose.io.mocap.c3d import read_c3d
from graphpose.io.mocap.points_csv import read_points_csv
from graphpose.io.mocap.trajectories import CMU_UNIT_M, MarkerTrajectories, Up
from graphpose.io.mocap.trc import read_trc

FORMATS = ("bvh", "trc", "c3d", "csv")


def read_mocap(path: str | Path, format: str | None = None, *, up: Up | None = None,
               scale: float | str | None = None, reference_frame: str = "auto") -> MarkerTrajectories:
    """Read any supported file; ``format`` defaults to the file's suffix, ``up`` to the format's
    usual vertical (BVH, TRC: y; C3D, CSV: z). ``scale`` applies to BVH only (default CMU units)."""
    fmt = (format or Path(path).suffix.lstrip(".")).lower()
    if fmt not in FORMATS:
        raise ValueError(f"{path}: unknown motion-capture format {fmt!r}; use one of {', '.join(FORMATS)}")
    if scale is not None and fmt != "bvh":
        raise ValueError(f"{path}: a scale applies to BVH files only ({fmt} files carry their units)")
    default_up: dict[str, Up] = {"bvh": "y", "trc": "y", "c3d": "z", "csv": "z"}
    up = up or default_up[fmt]
    if fmt == "bvh":
        return read_bvh(path, scale=CMU_UNIT_M if scale is None else scale, up=up,
                        reference_frame=reference_frame)  # type: ignore[arg-type]
    if fmt == "trc":
        return read_trc(path, up=up)
    if fmt == "c3d":
        return read_c3d(path, up=up)
    return read_points_csv(path, up=up)

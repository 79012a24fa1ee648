"""graphpose's own point CSV: ``t,<name>_x_m,<name>_y_m,<name>_z_m,...`` (as ``graphpose demo``
writes ``keypoints3d.csv``), world frame, z up."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np

from graphpose.io.mocap.trajectories import MarkerTrajectories, Up, table_cell, to_world

_COLUMN = re.compile(r"^(?P<name>.+)_(?P<axis>[xyz])_m$")


def read_points_csv(path: str | Path, *, up: Up = "z") -> MarkerTrajectories:
    """Points from graphpose's CSV layout ``t,<name>_x_m,<name>_y_m,<name>_z_m,...`` (world
    frame, z up unless ``up`` says otherwise). Empty cells and ``nan`` are gaps.

    Raises:
        ValueError: a missing ``t`` column, a column that is not ``<name>_<x|y|z>_m``, a point
            without all three coordinates, a non-numeric cell, or decreasing times (file and
            line named).
    """
    path = Path(path)
    where = str(path)
    with open(path, encoding="utf-8", newline="") as f:
        rows = list(csv.reader(f))
    if not rows or not rows[0]:
        raise ValueError(f"{where}:1: empty file (expected a header t,<name>_x_m,...)")
    header = [h.strip() for h in rows[0]]
    if header[0] != "t":
        raise ValueError(f"{where}:1: the first column must be 't' (seconds), got {header[0]!r}")
    names: list[str] = []
    columns: dict[tuple[str, str], int] = {}
    for i, h in enumerate(header[1:], 1):
        m = _COLUMN.match(h)
        if not m:
            raise ValueError(f"{where}:1: column {h!r} is not <name>_x_m, <name>_y_m or <name>_z_m")
        if m["name"] not in names:
            names.append(m["name"])
        columns[(m["name"], m["axis"])] = i
    for n in names:
        for a in "xyz":
            if (n, a) not in columns:
                raise ValueError(f"{where}:1: point {n!r} has no {n}_{a}_m column")
    data = []
    for line, row in enumerate(rows[1:], 2):
        if not any(c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise ValueError(f"{where}:{line}: {len(row)} values, the header has {len(header)} columns")
        data.append([table_cell(c, where, line, header[i]) for i, c in enumerate(row)])
    if not data:
        raise ValueError(f"{where}:{len(rows)}: no data rows")
    table = np.asarray(data)
    t = table[:, 0]
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        k = int(np.argmax(~np.isfinite(t))) if not np.all(np.isfinite(t)) else int(np.argmax(np.diff(t) < 0)) + 1
        raise ValueError(f"{where}:{k + 2}: times must be finite and non-decreasing")
    index = np.array([[columns[(n, a)] for a in "xyz"] for n in names])
    points = to_world(table[:, index], up)
    dt = np.diff(t)
    rate = float(1.0 / np.median(dt)) if len(t) > 1 and np.median(dt) > 0 else None
    return MarkerTrajectories(t, tuple(names), points, where, "csv", rate, names_line=1)

"""TRC: the OpenSim/Pose2Sim marker file: 3 header lines (``PathFileType``, the keys, their
values, including ``Units`` and ``NumMarkers``), the marker names, the ``X1 Y1 Z1 ...`` line,
then ``Frame# Time x y z ...`` rows; empty cells are gaps (NaN)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from graphpose.io.mocap.trajectories import LENGTH_UNITS_M, MarkerTrajectories, Up, table_cell, to_world


def read_trc(path: str | Path, *, up: Up = "y") -> MarkerTrajectories:
    """Marker trajectories of an OpenSim / Pose2Sim TRC file (tab separated).

    ``up``: the file's vertical axis (OpenSim and Pose2Sim: y). Units (``m``, ``mm``, ``cm``)
    come from the header. Empty or NaN cells are gaps.

    Raises:
        ValueError: a malformed header, a wrong number of markers, frames or values, or a
            non-numeric cell; the message names the file and line.
    """
    path = Path(path)
    where = str(path)
    with open(path, encoding="utf-8", errors="replace", newline="") as f:
        lines = f.read().splitlines()
    if len(lines) < 5:
        raise ValueError(f"{where}:{len(lines)}: a TRC file has 5 header lines, this one has {len(lines)} lines")
    if not lines[0].startswith("PathFileType"):
        raise ValueError(f"{where}:1: not a TRC file (the first line must start with 'PathFileType')")
    keys = lines[1].strip().split("\t")
    values = lines[2].strip().split("\t")
    if "NumMarkers" not in keys or "Units" not in keys or len(values) < len(keys):
        raise ValueError(f"{where}:2: TRC header keys must include NumMarkers and Units, with a value each "
                         f"on line 3 (got keys {keys} and values {values})")
    header = dict(zip(keys, values))
    try:
        n_markers = int(header["NumMarkers"])
        n_frames = int(header["NumFrames"]) if "NumFrames" in header else None
        rate = float(header.get("DataRate", "nan"))
    except ValueError:
        raise ValueError(f"{where}:3: NumMarkers, NumFrames and DataRate must be numbers, got {values}") from None
    units = header["Units"].strip().lower()
    if units not in ("m", "mm", "cm"):
        raise ValueError(f"{where}:3: unknown Units {header['Units']!r} (m, mm or cm)")
    metres = LENGTH_UNITS_M[units]
    names_row = lines[3].split("\t")
    if len(names_row) < 2 or names_row[0].strip() != "Frame#" or names_row[1].strip() != "Time":
        raise ValueError(f"{where}:4: the marker-name line must start with 'Frame#' and 'Time', got {names_row[:2]}")
    names = [n.strip() for n in names_row[2:] if n.strip()]
    if len(names) != n_markers:
        raise ValueError(f"{where}:4: {len(names)} marker names but NumMarkers is {n_markers}")
    if len(set(names)) != len(names):
        raise ValueError(f"{where}:4: a marker name appears twice: {names}")
    axes = [a.strip() for a in lines[4].split("\t")[2:] if a.strip()]
    expected = [f"{a}{i}" for i in range(1, n_markers + 1) for a in "XYZ"]
    if axes != expected:
        raise ValueError(f"{where}:5: expected the coordinate line 'X1 Y1 Z1 ... Z{n_markers}', "
                         f"got {' '.join(axes[:6])}{' ...' if len(axes) > 6 else ''}")
    width = 2 + 3 * n_markers
    rows, frames, numbers = [], [], []
    for line, text in enumerate(lines[5:], 6):
        if not text.strip():
            continue
        fields = text.split("\t")
        if len(fields) < width or any(v.strip() for v in fields[width:]):
            raise ValueError(f"{where}:{line}: expected {width} tab-separated values (Frame#, Time and "
                             f"{n_markers} markers x 3), got {len(fields)}")
        frame = table_cell(fields[0], where, line, "Frame#")
        if not math.isfinite(frame) or frame != int(frame):
            raise ValueError(f"{where}:{line}: Frame# {fields[0]!r} is not a whole number")
        frames.append(int(frame))
        numbers.append(line)
        rows.append([table_cell(v, where, line, "Time" if i == 1 else f"column {i + 1}")
                     for i, v in enumerate(fields[1:width], 1)])
    if not rows:
        raise ValueError(f"{where}:{len(lines)}: no data rows")
    if n_frames is not None and len(rows) != n_frames:
        raise ValueError(f"{where}:{numbers[-1]}: the header says NumFrames {n_frames}, the file has "
                         f"{len(rows)} rows (truncated TRC file?)")
    data = np.asarray(rows)
    t = data[:, 0]
    bad = ~np.isfinite(t)
    if np.any(bad) or np.any(np.diff(t) <= 0):
        k = int(np.argmax(bad)) if np.any(bad) else int(np.argmax(np.diff(t) <= 0)) + 1
        raise ValueError(f"{where}:{numbers[k]}: times must be finite and increasing")
    points = data[:, 1:].reshape(len(rows), n_markers, 3) * metres
    world = to_world(points, up)
    gaps = float(np.mean(np.isnan(points)))
    notes = (f"{100 * gaps:.1f}% of marker coordinates are gaps",) if gaps else ()
    return MarkerTrajectories(t, tuple(names), world, where, "trc", rate if math.isfinite(rate) else None,
                              np.asarray(frames), {}, notes, 4)

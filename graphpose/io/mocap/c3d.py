"""C3D, through the optional extra ``c3d`` (ezc3d): ``POINT:LABELS``, ``POINT:UNITS``,
``POINT:RATE``; points with a negative residual and NaN points are gaps. ezc3d is imported
when a file is read, so that graphpose works without it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from graphpose.io.mocap.trajectories import LENGTH_UNITS_M, MarkerTrajectories, Up, to_world


def read_c3d(path: str | Path, *, up: Up = "z") -> MarkerTrajectories:
    """Marker trajectories of a C3D file, through ezc3d (``pip install 'graphpose[c3d]'``).

    ``up``: the lab's vertical axis (Vicon and Qualisys: z; some labs, e.g. Kinetics
    Toolkit's examples: y). Points ezc3d marks invalid (negative residual) or NaN are gaps.
    Labels keep their subject prefix (``Subject:RSHO``); :func:`model_landmarks` ignores it.

    Raises:
        ValueError: ezc3d is missing, the file cannot be read, or its units are unknown.
    """
    where = str(path)
    try:
        import ezc3d
    except ImportError:
        raise ValueError(f"{where}: reading C3D needs ezc3d: pip install 'graphpose[c3d]' "
                         "(or pip install ezc3d)") from None
    if not Path(path).is_file():
        raise FileNotFoundError(f"{where}: no such file")
    try:
        c3d = ezc3d.c3d(str(path), extract_forceplat_data=False)
    except Exception as exc:  # ezc3d raises RuntimeError / IOError with its own message
        raise ValueError(f"{where}: not a readable C3D file ({exc})") from None
    point = c3d["parameters"]["POINT"]
    labels = list(point["LABELS"]["value"])
    for extra in ("LABELS2", "LABELS3"):
        if extra in point:
            labels += list(point[extra]["value"])
    data = np.asarray(c3d["data"]["points"], dtype=float)  # (4, M, F)
    labels = [label.strip() for label in labels[:data.shape[1]]]
    if len(labels) != data.shape[1]:
        raise ValueError(f"{where}: {data.shape[1]} points but {len(labels)} POINT:LABELS")
    units = str(point["UNITS"]["value"][0]).strip().lower() if "UNITS" in point else "mm"
    if units not in ("m", "mm", "cm"):
        raise ValueError(f"{where}: unknown POINT:UNITS {units!r} (m, mm or cm)")
    rate = (float(np.ravel(point["RATE"]["value"])[0]) if "RATE" in point
            else float(c3d["header"]["points"]["frame_rate"]))
    if not rate > 0:
        raise ValueError(f"{where}: POINT:RATE must be positive, got {rate}")
    xyz = np.moveaxis(data[:3], 0, -1).transpose(1, 0, 2) * LENGTH_UNITS_M[units]  # (F, M, 3)
    residuals = c3d["data"].get("meta_points", {}).get("residuals")
    if residuals is not None:
        invalid = np.asarray(residuals)[0].T < 0  # (F, M)
        xyz[invalid] = np.nan
    first = int(c3d["header"]["points"]["first_frame"])
    frames = first + np.arange(xyz.shape[0])
    world = to_world(xyz, up)
    gaps = float(np.mean(np.isnan(xyz)))
    notes = (f"{100 * gaps:.1f}% of marker coordinates are gaps",) if gaps else ()
    return MarkerTrajectories(frames / rate, tuple(labels), world, where, "c3d", rate, frames, {}, notes)

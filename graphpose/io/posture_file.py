"""Reading a posture file: every posture CSV graphpose writes.

A posture file is ``t`` then the 10 joint angles ``<joint>_deg`` in model order, optionally
followed by their standard deviations ``<joint>_std_deg`` (all ten, model order): the columns of
``graphpose estimate``'s ``posture.csv``, ``graphpose demo``'s, a session's ``reference.csv`` and
``graphpose retarget``'s output. Any other column is refused, naming it.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

from graphpose.model.joints import JOINTS, LOWER, UPPER

ANGLE_COLUMNS: tuple[str, ...] = tuple(j.column for j in JOINTS)
"""``<joint>_deg`` in model order."""
STD_COLUMNS: tuple[str, ...] = tuple(f"{j.name}_std_deg" for j in JOINTS)
"""``<joint>_std_deg`` in model order (the posterior's standard deviations, when a backend has them)."""
HEADER: tuple[str, ...] = ("t",) + ANGLE_COLUMNS
"""The required columns, in order."""
RADIAN_LOOKING = 3.2
"""If no joint angle in a file reaches this many degrees, the file is probably in radians."""
LIMIT_SLACK_DEG = 5.0
"""Angles further than this outside the joint ranges are reported (a warning, not an error)."""

_EXPECTED = (f"expected the header {','.join(HEADER)}, optionally followed by the ten <joint>_std_deg "
             "(as graphpose estimate writes posture.csv)")


class PostureFile(NamedTuple):
    """A posture file's contents, in radians."""

    t: np.ndarray
    """(T,) s."""
    q: np.ndarray
    """(T, 10) joint angles, rad."""
    q_std: np.ndarray | None
    """(T, 10) standard deviations, rad, when the file has the ``<joint>_std_deg`` columns."""


def _columns(path: Path, line: str) -> tuple[str, ...]:
    names = [name.strip() for name in line.strip().split(",")]
    for expected in (HEADER + STD_COLUMNS, HEADER):
        if names == list(expected):
            return expected
    known = set(HEADER + STD_COLUMNS)
    extra = [n for n in names if n not in known]
    if extra:
        raise ValueError(f"{path}:1: unexpected column(s) {', '.join(extra)}; {_EXPECTED}")
    missing = [n for n in HEADER if n not in names]
    if missing:
        raise ValueError(f"{path}:1: missing column(s) {', '.join(missing)}; {_EXPECTED}")
    stds = [n for n in names if n in STD_COLUMNS]
    if stds and len(stds) != len(STD_COLUMNS):
        absent = [n for n in STD_COLUMNS if n not in names]
        raise ValueError(f"{path}:1: missing column(s) {', '.join(absent)}: the standard deviations come all ten "
                         f"or none; {_EXPECTED}")
    expected = HEADER + (STD_COLUMNS if stds else ())
    first = next(i for i, (a, b) in enumerate(zip(names, expected)) if a != b)
    raise ValueError(f"{path}:1: columns out of order: column {first + 1} is {names[first]!r} where "
                     f"{expected[first]!r} was expected; {_EXPECTED}")


def _bad_line(path: Path, numbered: list[tuple[int, str]], header: tuple[str, ...]) -> ValueError:
    """The first unreadable data line (the cold path after a failed fast parse)."""
    for number, line in numbered:
        cells = line.split(",")
        if len(cells) != len(header):
            return ValueError(f"{path}:{number}: {len(cells)} values where the header has {len(header)}")
        for name, cell in zip(header, cells):
            try:
                float(cell)
            except ValueError:
                return ValueError(f"{path}:{number}: column {name}: {cell.strip()!r} is not a number")
    return ValueError(f"{path}: could not read the numbers")  # pragma: no cover - loadtxt and float agree


def read_posture_file(path: str | Path) -> PostureFile:
    """Times (s), joint angles (rad) and, when present, their standard deviations (rad).

    Raises:
        ValueError: naming the file and line: no header or no data, a missing, unknown or misplaced
            column, a row of the wrong length, a non-numeric, NaN or infinite value, a negative
            standard deviation, times not strictly increasing.
    Warns:
        UserWarning: every angle is below 3.2 in magnitude (degrees that look like radians), or
            angles lie more than 5 deg outside the joint ranges.
    """
    path = Path(path)
    if path.is_dir():
        inside = path / "posture.csv"
        raise ValueError(f"{path}: is a folder; expected a posture file ({_EXPECTED})"
                         + (f": did you mean {inside}?" if inside.is_file() else ""))
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    if not lines or not lines[0].strip():
        raise ValueError(f"{path}:1: empty file; {_EXPECTED}")
    header = _columns(path, lines[0])
    numbered = [(i + 1, line) for i, line in enumerate(lines) if i > 0 and line.strip()]
    if not numbered:
        raise ValueError(f"{path}: no data rows after the header")
    try:
        data = np.loadtxt(io.StringIO("\n".join(line for _, line in numbered)), delimiter=",",
                          comments=None, ndmin=2, dtype=float)
    except ValueError:
        raise _bad_line(path, numbered, header) from None
    if data.shape[1] != len(header):
        raise _bad_line(path, numbered, header)
    finite = np.isfinite(data)
    if not finite.all():
        row, col = (int(i) for i in np.argwhere(~finite)[0])
        raise ValueError(f"{path}:{numbered[row][0]}: column {header[col]}: {data[row, col]} is not a finite number")
    t, degrees = data[:, 0], data[:, 1:1 + len(JOINTS)]
    std_deg = data[:, 1 + len(JOINTS):] if len(header) > len(HEADER) else None
    if std_deg is not None and np.any(std_deg < 0):
        row, col = (int(i) for i in np.argwhere(std_deg < 0)[0])
        raise ValueError(f"{path}:{numbered[row][0]}: column {STD_COLUMNS[col]}: {std_deg[row, col]:g} is negative "
                         "(a standard deviation)")
    step = np.diff(t)
    if np.any(step <= 0):
        row = int(np.argmax(step <= 0)) + 1
        raise ValueError(f"{path}:{numbered[row][0]}: t = {t[row]:g} s does not increase "
                         f"(previous t = {t[row - 1]:g} s)")
    largest = float(np.abs(degrees).max())
    if 0.0 < largest < RADIAN_LOOKING:
        warnings.warn(f"{path}: every joint angle is below {RADIAN_LOOKING} in magnitude (largest {largest:.3g}): "
                      "the <joint>_deg columns must be in degrees; is this file in radians?", UserWarning, stacklevel=2)
    q = np.deg2rad(degrees)
    slack = np.deg2rad(LIMIT_SLACK_DEG)
    outside = (q < LOWER - slack) | (q > UPPER + slack)
    if outside.any():
        row, col = (int(i) for i in np.argwhere(outside)[0])
        warnings.warn(f"{path}:{numbered[row][0]}: {HEADER[col + 1]} = {degrees[row, col]:g} deg is more than "
                      f"{LIMIT_SLACK_DEG:g} deg outside the joint range [{JOINTS[col].lower_deg:g}, "
                      f"{JOINTS[col].upper_deg:g}] ({int(outside.any(axis=1).sum())} rows affected)",
                      UserWarning, stacklevel=2)
    return PostureFile(t, q, None if std_deg is None else np.deg2rad(std_deg))

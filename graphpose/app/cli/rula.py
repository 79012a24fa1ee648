"""``graphpose rula``: RULA scores of a posture file, per time step and over the task."""

from __future__ import annotations

import argparse
import io
import json
import sys
import warnings
from pathlib import Path

import numpy as np

from graphpose.ergonomics import (
    ACTION_LEVELS,
    MEASUREMENT_COLUMNS,
    SCORE_COLUMNS,
    TABLE_SOURCE,
    RulaProfile,
    RulaThresholds,
    profile_description,
    score_postures,
    summarize,
)
from graphpose.io.files import write_csv_atomic, write_text_atomic
from graphpose.model.joints import JOINTS, LOWER, UPPER
from graphpose.model.kinematics import BodyModel, SegmentLengths

HEADER: tuple[str, ...] = ("t",) + tuple(j.column for j in JOINTS)
"""The posture file's header: ``t`` then every ``<joint>_deg`` in model order."""
RADIAN_LOOKING = 3.2
"""If no joint angle in a file reaches this many degrees, the file is probably in radians."""
LIMIT_SLACK_DEG = 5.0
"""Angles further than this outside the joint ranges are reported (a warning, not an error)."""


def _check_header(path: Path, line: str) -> None:
    names = [name.strip() for name in line.strip().split(",")]
    expected = list(HEADER)
    if names == expected:
        return
    missing = [n for n in expected if n not in names]
    extra = [n for n in names if n not in expected]
    if missing:
        raise ValueError(f"{path}:1: missing column(s) {', '.join(missing)}; expected the header {','.join(expected)}")
    if extra:
        raise ValueError(f"{path}:1: unexpected column(s) {', '.join(extra)}; expected the header {','.join(expected)}")
    first = next(i for i, (a, b) in enumerate(zip(names, expected)) if a != b)
    raise ValueError(f"{path}:1: columns out of order: column {first + 1} is {names[first]!r} where "
                     f"{expected[first]!r} was expected; expected the header {','.join(expected)}")


def _bad_line(path: Path, numbered: list[tuple[int, str]]) -> ValueError:
    """The first unreadable data line (the cold path after a failed fast parse)."""
    for number, line in numbered:
        cells = line.split(",")
        if len(cells) != len(HEADER):
            return ValueError(f"{path}:{number}: {len(cells)} values where the header has {len(HEADER)}")
        for name, cell in zip(HEADER, cells):
            try:
                float(cell)
            except ValueError:
                return ValueError(f"{path}:{number}: column {name}: {cell.strip()!r} is not a number")
    return ValueError(f"{path}: could not read the numbers")  # pragma: no cover - loadtxt and float agree


def read_posture_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Times (s) and joint angles (rad, (T, 10)) of a posture file (``t,<joint>_deg...`` in model order).

    Raises:
        ValueError: naming the file and line: no header or no data, a missing, extra or misplaced
            column, a row of the wrong length, a non-numeric, NaN or infinite value, times not
            strictly increasing.
    Warns:
        UserWarning: every angle is below 3.2 in magnitude (degrees that look like radians), or
            angles lie more than 5 deg outside the joint ranges.
    """
    path = Path(path)
    if path.is_dir():
        inside = path / "posture.csv"
        raise ValueError(f"{path}: is a folder; expected a posture file (t,<joint>_deg, ...)"
                         + (f": did you mean {inside}?" if inside.is_file() else ""))
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise ValueError(f"{path}:1: empty file; expected the header {','.join(HEADER)}")
    _check_header(path, lines[0])
    numbered = [(i + 1, line) for i, line in enumerate(lines) if i > 0 and line.strip()]
    if not numbered:
        raise ValueError(f"{path}: no data rows after the header")
    try:
        data = np.loadtxt(io.StringIO("\n".join(line for _, line in numbered)), delimiter=",",
                          comments=None, ndmin=2, dtype=float)
    except ValueError:
        raise _bad_line(path, numbered) from None
    if data.shape[1] != len(HEADER):
        raise _bad_line(path, numbered)
    finite = np.isfinite(data)
    if not finite.all():
        row, col = (int(i) for i in np.argwhere(~finite)[0])
        raise ValueError(f"{path}:{numbered[row][0]}: column {HEADER[col]}: {data[row, col]} is not a finite number")
    t, degrees = data[:, 0], data[:, 1:]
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
    return t, q


def profile_from_args(args: argparse.Namespace) -> RulaProfile:
    """The profile the command line asks for (defaults: the paper's study assumptions)."""
    return RulaProfile(
        trunk=args.trunk, trunk_supported=not args.trunk_unsupported,
        neck_flexion_deg=args.neck_flexion, neck_twisted=args.neck_twisted, neck_side_bent=args.neck_side_bent,
        shoulder_raised=args.shoulder_raised, arm_supported=args.arm_supported,
        legs_supported=not args.legs_unsupported, muscle_use=args.muscle_use,
        load_kg=args.load_kg, load_pattern=args.load_pattern, shock=args.shock,
    )


def _summary_lines(summary: dict, steps: int, duration: float) -> list[str]:
    lines = [f"RULA over {steps} steps ({duration:.3g} s): max grand score {summary['max_score']} "
             f"(action level {summary['max_action_level']}: {summary['interpretation']}), "
             f"first at t = {summary['max_first_at_t_s']:.3f} s"]
    for level, fraction in summary["fraction_of_time_per_action_level"].items():
        lines.append(f"  action level {level} ({ACTION_LEVELS[int(level)]}): {100 * fraction:5.1f}% of the time")
    return lines


def _run(args: argparse.Namespace) -> int:
    posture = Path(args.posture)
    out = Path(args.out) if args.out else posture.parent
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        t, q = read_posture_csv(posture)
    for warning in caught:
        print(f"graphpose rula: warning: {warning.message}", file=sys.stderr)
    profile, thresholds = profile_from_args(args), RulaThresholds()
    body = BodyModel(SegmentLengths.from_stature(args.stature))
    measurements, scores = score_postures(body, q, profile, thresholds)
    summary = summarize(scores, t)
    duration = float(t[-1] - t[0])
    write_csv_atomic(out / "rula_scores.csv", ["t", *SCORE_COLUMNS], np.column_stack([t, scores.as_columns()]))
    write_csv_atomic(out / "rula_measurements.csv", ["t", *MEASUREMENT_COLUMNS],
                     np.column_stack([t, *measurements]))
    document = {
        "command": "graphpose rula", "input": str(posture), "steps": int(t.size), "duration_s": duration,
        **summary, **profile_description(profile, thresholds), "stature_m": args.stature, "tables": TABLE_SOURCE,
        "note": "RULA reports the maximum grand score over the task; the fractions weight each step by "
                "the time until the next one",
    }
    write_text_atomic(out / "rula_summary.json", json.dumps(document, indent=2) + "\n")
    print("\n".join(_summary_lines(summary, int(t.size), duration)))
    print(f"wrote {out}/: rula_scores.csv rula_measurements.csv rula_summary.json")
    return 0


def register(commands) -> None:
    parser = commands.add_parser(
        "rula", help="score a posture file with RULA (McAtamney & Corlett 1993): per step and over the task",
        description=(
            "Score every time step of a posture file (CSV: t, then <joint>_deg for the 10 joints in model "
            "order, as 'graphpose demo' writes posture.csv) with the RULA worksheet of McAtamney & Corlett "
            "(1993). Upper arm, lower arm, wrist, wrist twist and (by default) trunk are measured on the "
            "posture; the neck, shoulder elevation, arm support, legs, muscle use and load come from a profile "
            "whose defaults are the paper's study assumptions (seated, load under 2 kg intermittent, muscle "
            "use under 4 times per minute, neck 0-10 deg flexion and untwisted, legs and feet supported). "
            "Writes rula_scores.csv (every worksheet score per step), rula_measurements.csv (the measured "
            "angles and distances) and rula_summary.json (maximum grand score, its action level, the fraction "
            "of time at each action level, the profile used). Thresholds and definitions: graphpose/rula/."),
        epilog="example: graphpose rula results/demo/posture.csv --out results/demo --load-kg 3 --muscle-use",
    )
    parser.add_argument("posture", metavar="POSTURE.csv", help="posture file: t,<joint>_deg... in model order, degrees")
    parser.add_argument("--out", metavar="DIR", help="output folder (created; default: the posture file's folder)")
    parser.add_argument("--stature", type=float, default=1.71, metavar="M",
                        help="subject stature in metres, scales the segment lengths (default 1.71)")
    group = parser.add_argument_group("profile (what the posture does not show; defaults: the paper's assumptions)")
    group.add_argument("--trunk", choices=("measured", "profile"), default="measured",
                       help="trunk score from the estimated trunk (default) or the paper's vertical, untwisted trunk")
    group.add_argument("--trunk-unsupported", action="store_true",
                       help="the seated trunk is not well supported: an upright trunk scores 2, not 1")
    group.add_argument("--neck-flexion", type=float, default=5.0, metavar="DEG",
                       help="neck flexion in degrees, negative = extension (default 5: the 0-10 band, score 1)")
    group.add_argument("--neck-twisted", action="store_true", help="the neck is twisted (+1)")
    group.add_argument("--neck-side-bent", action="store_true", help="the neck is side-bent (+1)")
    group.add_argument("--shoulder-raised", action="store_true", help="the shoulder is raised (+1 on the upper arm)")
    group.add_argument("--arm-supported", action="store_true", help="the arm is supported or the operator leans (-1)")
    group.add_argument("--legs-unsupported", action="store_true", help="legs and feet not supported or balanced (2)")
    group.add_argument("--muscle-use", action="store_true",
                       help="posture mainly static (held over 1 min) or repeated over 4 times a minute (+1)")
    group.add_argument("--load-kg", type=float, default=0.0, metavar="KG", help="load or force held, kg (default 0)")
    group.add_argument("--load-pattern", choices=("intermittent", "static", "repeated"), default="intermittent",
                       help="how the load is held (default intermittent)")
    group.add_argument("--shock", action="store_true", help="shock or forces with a rapid build-up (force score 3)")
    parser.set_defaults(handler=_run)

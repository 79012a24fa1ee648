"""What ``estimate``, ``track`` and ``compare`` do before computing: the checks of ``graphpose check``
on the session (an error stops the command; ``--strict`` makes warnings errors), and the output
folder proved writable. The checks' warnings are printed once each and go into summary.json."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np

from graphpose.app.cli.check import inspect_session, inspected_session
from graphpose.io.session import Session
from graphpose.io.session_folder import SessionWarning, read_session
from graphpose.io.session_plausibility import ROBOT_GAP_S, USABLE_CONFIDENCE


def problems_text(problems: list[str], session: str | Path) -> str:
    """The first problem, and how many more there are (``graphpose check`` lists them all)."""
    more = (f" (and {len(problems) - 1} more problem(s): graphpose check {session} lists them)"
            if len(problems) > 1 else "")
    return problems[0] + more


def session_report(path: str | Path, sensors: str, *, strict: bool = False) -> dict:
    """:func:`graphpose.app.cli.check.inspect_session` for ``sensors``, raising on an error (and,
    ``strict``, on a warning).

    Raises:
        ValueError: the first problem, naming its file, and how many more there are.
    """
    report = inspect_session(path, sensors=sensors)
    _raise_problems(report, path, strict)
    return report


def _raise_problems(report: dict, path: str | Path, strict: bool) -> None:
    problems = list(report["errors"]) + [f"{w} (--strict)" for w in report["warnings"] if strict]
    if problems:
        raise ValueError(problems_text(problems, path))


def checked_session(path: str | Path, sensors: str, *, strict: bool = False) -> tuple[Session, dict]:
    """The session at ``path`` after :func:`session_report`'s checks passed (the session of the
    parts the checks read: the folder is read once); its warnings printed (``warning: ...`` on
    stderr, one line each).

    Returns:
        the session, and the checks' record for summary.json: ``warnings`` (every message),
        ``dropped_frames`` and per-sensor ``coverage``.
    """
    report, session = inspected_session(path, sensors=sensors)
    _raise_problems(report, path, strict)
    if session is None:     # (no error reported, yet a part missing: read_session names what is wrong)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SessionWarning)    # the same problems, already in the report
            session = read_session(path)
    for message in report["warnings"]:
        print(f"warning: {message}", file=sys.stderr)
    return session, {"warnings": list(report["warnings"]), "dropped_frames": _dropped(report),
                     "coverage": coverage(session)}


def _dropped(report: dict) -> dict:
    frames, keypoints = report.get("frames") or {}, report.get("keypoints") or {}
    rows, used = frames.get("rows", 0), keypoints.get("frames_used", 0)
    return {"missing_frame_numbers": frames.get("dropped_frames", 0),
            "unusable_keypoint_files": len(keypoints.get("unusable_files", [])),
            "frames_listed": rows, "frames_used": used, "frames_not_used": max(0, rows - used),
            "ambiguous_frames": len(keypoints.get("ambiguous_frames", []))}


def coverage(session: Session) -> dict:
    """Per sensor, how much of the session it covers: the camera's frames with a usable
    detection, the robot's span and its long gaps, and their overlap."""
    k, r = session.keypoints, session.robot
    usable = (k.confidence >= USABLE_CONFIDENCE).any(axis=1) if len(k) else np.zeros(0, bool)
    camera = {"frames": len(k), "frames_with_usable_keypoint": int(usable.sum()),
              "fraction": float(usable.mean()) if len(k) else 0.0,
              "start_s": float(k.t[0]) if len(k) else None, "end_s": float(k.t[-1]) if len(k) else None}
    gaps = np.diff(r.t) > ROBOT_GAP_S if len(r) > 1 else np.zeros(0, bool)
    robot = {"samples": len(r), "start_s": float(r.t[0]) if len(r) else None,
             "end_s": float(r.t[-1]) if len(r) else None, "gaps_longer_than_s": ROBOT_GAP_S,
             "gaps": int(gaps.sum()), "gap_s": float(np.sum(np.diff(r.t)[gaps])) if len(r) > 1 else 0.0}
    inside = (k.t >= r.t[0]) & (k.t <= r.t[-1]) if len(k) and len(r) else np.zeros(len(k), bool)
    return {"camera": camera, "robot": robot,
            "camera_frames_in_robot_span": float(inside.mean()) if len(k) else 0.0}

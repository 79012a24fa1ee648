"""Deviation of an estimate from a reference: joint angles (summarised as the paper does,
:mod:`graphpose.model.estimate`) and landmark positions."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from graphpose.io.session_tables import read_reference_keypoints3d
from graphpose.model.estimate import DeviationSummary as DeviationSummary  # the app's metrics in one place
from graphpose.model.estimate import joint_deviation_deg as joint_deviation_deg
from graphpose.model.estimate import summarise as summarise
from graphpose.model.kinematics import LANDMARK_BLOCK, LANDMARKS, landmark_track

SCORED_LANDMARKS = ("Neck", "RShoulder", "RElbow", "RWrist", "Grasp")
"""The landmarks whose 3D error is reported (MidHip sits on the chair; Grasp is the stylus point)."""


def landmark_error_m(estimate_t: np.ndarray, estimate_points: np.ndarray, estimate_landmarks: Sequence[str],
                     reference_t: np.ndarray, reference_points: np.ndarray,
                     reference_landmarks: Sequence[str]) -> dict[str, np.ndarray]:
    """Per scored landmark present in both, the distance (m) between the estimate's landmark and
    the reference's (linearly interpolated) at the estimate's times the reference covers; NaN
    where the reference has a gap. Points are (T, L, 3), world frame."""
    inside = (estimate_t >= reference_t[0]) & (estimate_t <= reference_t[-1])
    out = {}
    for name in SCORED_LANDMARKS:
        if name not in estimate_landmarks or name not in reference_landmarks:
            continue
        ref = reference_points[:, list(reference_landmarks).index(name)]
        if not np.any(np.isfinite(ref[:, 0])):
            continue
        at = np.column_stack([np.interp(estimate_t[inside], reference_t, ref[:, a]) for a in range(3)])
        est = estimate_points[inside, list(estimate_landmarks).index(name)]
        out[name] = np.linalg.norm(est - at, axis=1)
    return out


def landmark_error_summary(errors: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Per landmark: median, 75th percentile, 95th percentile and maximum, millimetres."""
    summary = {}
    for name, e in errors.items():
        e = e[np.isfinite(e)]
        if e.size:
            summary[name] = {"median_mm": float(1e3 * np.median(e)), "q75_mm": float(1e3 * np.percentile(e, 75)),
                             "p95_mm": float(1e3 * np.percentile(e, 95)), "max_mm": float(1e3 * e.max())}
    return summary


def session_landmark_errors(session, t: np.ndarray, q: np.ndarray, body) -> dict[str, np.ndarray] | None:
    """The landmark errors of postures ``q`` at ``t`` (of ``body``: the session's, or with the
    estimate's own segment lengths) against the session folder's ``reference_keypoints3d.csv``;
    None when the folder has none."""
    path = None if session.path is None else session.path / "reference_keypoints3d.csv"
    if path is None or not path.is_file():
        return None
    reference = read_reference_keypoints3d(path)
    parts: dict[str, list[np.ndarray]] = {}
    for start in range(0, len(t), LANDMARK_BLOCK):     # the estimate's landmarks a block at a time
        block = slice(start, start + LANDMARK_BLOCK)
        errors = landmark_error_m(t[block], landmark_track(body, q[block]), LANDMARKS, reference.t,
                                  reference.points, reference.landmarks)
        for name, e in errors.items():
            parts.setdefault(name, []).append(e)
    return {name: np.concatenate(e) for name, e in parts.items()}


def reference_landmark_errors(session, t: np.ndarray, q: np.ndarray, body) -> dict[str, np.ndarray] | None:
    """The landmark errors of postures ``q`` at ``t``: against ``reference_keypoints3d.csv`` when
    the folder has it, else against the landmarks of the session's reference posture through the
    same body (a simulated session's truth); None when the session has neither."""
    errors = session_landmark_errors(session, t, q, body)
    if errors is not None or session.reference is None:
        return errors
    reference = landmark_track(body, session.reference.q)
    points = landmark_track(body, q)
    return landmark_error_m(t, points, LANDMARKS, session.reference.t, reference, LANDMARKS)


def landmark_columns(errors: Sequence[dict[str, np.ndarray] | None]) -> dict[str, float]:
    """Table columns of landmark errors pooled over runs (each landmark -> distances, m):
    ``elbow_median_mm``, ``elbow_max_mm`` and ``<landmark>_median_mm`` per scored landmark
    (NaN where no run has it)."""
    pooled = {}
    for name in SCORED_LANDMARKS:
        parts = [e[name] for e in errors if e and name in e]
        values = np.concatenate(parts) if parts else np.empty(0)
        pooled[name] = 1e3 * values[np.isfinite(values)]
    columns = {"elbow_median_mm": float(np.median(pooled["RElbow"])) if pooled["RElbow"].size else float("nan"),
               "elbow_max_mm": float(pooled["RElbow"].max()) if pooled["RElbow"].size else float("nan")}
    for name in SCORED_LANDMARKS:
        columns[f"{name}_median_mm"] = float(np.median(pooled[name])) if pooled[name].size else float("nan")
    return columns


LANDMARK_COLUMNS = ("elbow_median_mm", "elbow_max_mm", *(f"{n}_median_mm" for n in SCORED_LANDMARKS))
"""The columns of :func:`landmark_columns`, in order."""

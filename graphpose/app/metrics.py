"""Deviation of an estimate from a reference posture, summarised as the paper does.

The paper reports the absolute deviation from the MoCap posture pooled over joints, steps,
subjects and tasks, as box plots: median, 75th percentile and the upper whisker (the largest
deviation within Q3 + 1.5 IQR, Tukey's convention, so it never exceeds the data).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from graphpose.io.session_tables import read_reference_keypoints3d
from graphpose.model.kinematics import LANDMARKS, forward_kinematics


class DeviationSummary(NamedTuple):
    median: float
    q75: float
    whisker: float
    """Largest value not above Q3 + 1.5 (Q3 - Q1)."""
    count: int


def summarise(deviation_deg: np.ndarray) -> DeviationSummary:
    """Box-plot figures of absolute deviations (any shape; NaN ignored)."""
    d = np.abs(np.asarray(deviation_deg, dtype=float)).ravel()
    d = d[np.isfinite(d)]
    if d.size == 0:
        raise ValueError("no deviations to summarise")
    q1, median, q3 = np.percentile(d, [25, 50, 75])
    whisker = float(np.max(d[d <= q3 + 1.5 * (q3 - q1)]))
    return DeviationSummary(float(median), float(q3), whisker, int(d.size))


def joint_deviation_deg(estimate_t: np.ndarray, estimate_q: np.ndarray, reference_t: np.ndarray,
                        reference_q: np.ndarray) -> np.ndarray:
    """(T, 10) absolute deviation, degrees, at the estimate's times that the reference covers
    (the reference is interpolated linearly)."""
    inside = (estimate_t >= reference_t[0]) & (estimate_t <= reference_t[-1])
    ref = np.column_stack([np.interp(estimate_t[inside], reference_t, reference_q[:, j])
                           for j in range(reference_q.shape[1])])
    return np.rad2deg(np.abs(estimate_q[inside] - ref))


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
    points = forward_kinematics(body, q).landmarks
    return landmark_error_m(t, points, LANDMARKS, reference.t, reference.points, reference.landmarks)


def reference_landmark_errors(session, t: np.ndarray, q: np.ndarray, body) -> dict[str, np.ndarray] | None:
    """The landmark errors of postures ``q`` at ``t``: against ``reference_keypoints3d.csv`` when
    the folder has it, else against the landmarks of the session's reference posture through the
    same body (a simulated session's truth); None when the session has neither."""
    errors = session_landmark_errors(session, t, q, body)
    if errors is not None or session.reference is None:
        return errors
    reference = forward_kinematics(body, session.reference.q).landmarks
    points = forward_kinematics(body, q).landmarks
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

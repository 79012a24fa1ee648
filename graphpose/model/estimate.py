"""The result every backend returns: a posture trajectory with its diagnostics; and its deviation
from a reference posture, summarised as the paper does (the absolute deviation pooled over
joints and steps as a box plot: median, 75th percentile and the upper whisker, the largest
deviation within Q3 + 1.5 IQR, Tukey's convention, so it never exceeds the data).

Its files (``posture.csv``, ``keypoints3d.csv``, ``summary.json``) are written by
:mod:`graphpose.io.estimate_files`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from graphpose.model.joints import N_JOINTS


@dataclass(frozen=True, eq=False)
class Estimate:
    """A posture trajectory estimated by one backend from one session in one sensor mode."""

    t: np.ndarray
    """(T,) s."""
    q: np.ndarray
    """(T, 10) joint angles, rad: the backend's point estimate."""
    qdot: np.ndarray
    """(T, 10) joint rates, rad/s."""
    q_std: np.ndarray | None = None
    """(T, 10) posterior standard deviation, rad, when the backend has one."""
    mean: np.ndarray | None = None
    """(T, 10) posterior mean, rad, when it differs from ``q`` (the particle filter reports its
    most probable particle as ``q``, as the paper does)."""
    backend: str = ""
    mode: str = ""
    diagnostics: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        T = len(self.t)
        for name in ("q", "qdot", "q_std", "mean"):
            value = getattr(self, name)
            if value is not None and np.shape(value) != (T, N_JOINTS):
                raise ValueError(f"estimate {name}: expected shape ({T}, {N_JOINTS}), got {np.shape(value)}")
            if value is not None and not np.all(np.isfinite(value)):
                raise ValueError(f"estimate {name} has non-finite values")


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

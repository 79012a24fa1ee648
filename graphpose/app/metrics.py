"""Deviation of an estimate from a reference posture, summarised as the paper does.

The paper reports the absolute deviation from the MoCap posture pooled over joints, steps,
subjects and tasks, as box plots: median, 75th percentile and the upper whisker (the largest
deviation within Q3 + 1.5 IQR, Tukey's convention, so it never exceeds the data).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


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

"""The result every backend returns: a posture trajectory with its diagnostics.

Its files (``posture.csv``, ``keypoints3d.csv``, ``summary.json``) are written by
:mod:`graphpose.io.estimate_files`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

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

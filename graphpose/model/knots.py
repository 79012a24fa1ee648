"""The smoothers' knots: where the states are estimated (the camera frames, or a regular grid)
and a start on them from another estimate."""

from __future__ import annotations

import numpy as np

from graphpose.model.joints import N_JOINTS


def knot_times(camera_t: np.ndarray, t0: float, t1: float, rate: float | None) -> np.ndarray:
    """Knots covering [t0, t1]: the camera frames (``rate`` None) or a regular grid at ``rate``."""
    camera_t = np.asarray(camera_t, dtype=float)
    if rate is None and len(camera_t) >= 2:
        knots = camera_t.copy()
        if t0 < knots[0]:
            knots = np.concatenate([[t0], knots])
        if t1 > knots[-1]:
            knots = np.concatenate([knots, [t1]])
        return knots
    rate = 30.0 if rate is None else rate
    n = max(2, int(np.ceil((t1 - t0) * rate - 1e-9)) + 1)
    return t0 + np.arange(n) / rate


def initial_trajectory(knots: np.ndarray, t: np.ndarray, q: np.ndarray, qdot: np.ndarray | None = None) -> np.ndarray:
    """Knot states (T, 20) interpolated linearly from an estimate (e.g. the particle filter's)."""
    q = np.asarray(q, dtype=float)
    cols = [np.interp(knots, t, q[:, j]) for j in range(N_JOINTS)]
    if qdot is None:
        qdot = np.gradient(q, t, axis=0) if len(t) > 1 else np.zeros_like(q)
    cols += [np.interp(knots, t, np.asarray(qdot)[:, j]) for j in range(N_JOINTS)]
    return np.column_stack(cols)


__all__ = ["initial_trajectory", "knot_times"]

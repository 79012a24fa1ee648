"""Robust losses on a whitened residual's norm (GTSAM's mEstimator conventions), and their
iteratively reweighted least-squares (IRLS) weights."""

from __future__ import annotations

from typing import Literal

import numpy as np

from graphpose.model.ops import NUMPY, Ops

RobustLoss = Literal["none", "huber", "cauchy", "geman-mcclure"]
ROBUST_LOSSES: tuple[RobustLoss, ...] = ("none", "huber", "cauchy", "geman-mcclure")


def robust_loss_values(ops: Ops, kind: RobustLoss, s2, c):
    """``rho(s^2)`` and the IRLS weight ``rho'(s) / s`` on scalars of any namespace: the one
    definition of the losses (``kind`` "none" gives the weight 1). The square root is taken of
    ``s2 + 1e-300``, so that its derivative stays finite at an exact zero (a missing keypoint),
    where the other branch of ``where`` is selected anyway."""
    if kind == "none":
        return 0.5 * s2, 1.0
    if kind == "huber":
        s = ops.sqrt(s2 + 1e-300)
        return ops.where(s <= c, 0.5 * s2, c * s - 0.5 * c * c), ops.where(s <= c, 1.0, c / s)
    if kind == "cauchy":
        return 0.5 * c * c * ops.log1p(s2 / (c * c)), 1.0 / (1.0 + s2 / (c * c))
    if kind == "geman-mcclure":
        return 0.5 * c * c * s2 / (c * c + s2), c**4 / (c * c + s2) ** 2
    raise ValueError(f"robust loss must be one of {', '.join(ROBUST_LOSSES)}, got {kind!r}")


def robust_loss(kind: RobustLoss, s2: np.ndarray, c: float) -> tuple[np.ndarray, np.ndarray]:
    """``rho(s^2)`` (equal to ``s^2 / 2`` near 0) and the IRLS weight ``rho'(s) / s`` for the
    squared whitened norms ``s2``; ``c`` is the loss's scale in whitened units."""
    s2 = np.asarray(s2, dtype=float)
    if kind != "none" and not c > 0:
        raise ValueError(f"robust loss scale must be positive, got {c}")
    rho, weight = robust_loss_values(NUMPY, kind, s2, c)
    return rho, np.broadcast_to(weight, s2.shape).astype(float)

"""The camera's time offset from the robot's clock: a smoothing problem's camera frames
re-attached at the instants they show on the robot's clock (the NLP estimates the offset)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from graphpose.model.interpolation import Attachment, interpolation_coefficients
from graphpose.model.smoothing import SmoothingProblem


def shifted_camera(sp: SmoothingProblem, offset: float, reach: float = 0.0) -> SmoothingProblem:
    """``sp`` with its camera frames re-attached at their stamps plus ``offset`` (s), the
    instants they show on the robot's clock (the NLP's ``estimate_time_offset``).

    Frames whose instant leaves the knots are dropped, and so, with ``reach`` > 0, are frames
    that would move more than half their interval beyond it while the offset moves by up to
    ``reach`` (the extrapolated cubic is only trusted that far); a frame on a knot goes to
    whichever of its two intervals allows that (the end of the earlier one when the later is
    too short). ``sp`` 's camera attachment must hold the frames' times in their intervals
    (:attr:`graphpose.model.smoothing.Attachment.tau`)."""
    att, pixels, confidence = sp.camera_attachment, sp.pixels, sp.confidence
    if att is None or pixels is None or confidence is None:
        return sp
    if att.tau is None:
        raise ValueError("the camera attachment has no in-interval times (Attachment.tau); build it with "
                         "graphpose.model.smoothing.attach")
    knots = sp.knots
    eps = 1e-9 * (knots[-1] - knots[0])
    t = np.clip(knots[att.interval] + att.tau + offset, knots[0] - 2 * eps, knots[-1] + 2 * eps)
    k = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(knots) - 2)
    dt = knots[k + 1] - knots[k]
    s = np.clip(t - knots[k], 0.0, dt)

    def reachable(s, dt):
        return (s - reach >= -0.5 * dt - eps) & (s + reach <= 1.5 * dt + eps)

    earlier = ~reachable(s, dt) & (s <= eps) & (k > 0)
    k = np.where(earlier, k - 1, k)
    dt = knots[k + 1] - knots[k]
    s = np.where(earlier, dt, s)
    keep = np.flatnonzero((t >= knots[0] - eps) & (t <= knots[-1] + eps) & reachable(s, dt))
    lam, psi = interpolation_coefficients(s[keep], dt[keep])
    return replace(sp, pixels=pixels[keep], confidence=confidence[keep],
                   camera_attachment=Attachment(k[keep], lam, psi, s[keep]))

"""One smoothing problem from several one-interval problems (the inverse of
:meth:`graphpose.model.smoothing.SmoothingProblem.segment`): the observations of each on its
interval of a longer knot chain, evaluated together in one batched call."""

from __future__ import annotations

import numpy as np

from graphpose.model.interpolation import Attachment
from graphpose.model.observations import StylusMeasurement
from graphpose.model.smoothing import SmoothingProblem


def combined_problem(parts: list[SmoothingProblem], at: list[int], n_knots: int) -> SmoothingProblem:
    """One problem over ``n_knots`` knots holding the observations of the one-interval problems
    ``parts``, part ``p`` on interval ``at[p]`` (the knot times of the others are placeholders:
    only the motion residual uses them, and only the parts' intervals are read)."""
    first = parts[0]
    knots = np.zeros(n_knots)
    dts = np.full(n_knots - 1, np.nan)
    for p, i in zip(parts, at):
        dts[i] = p.knots[1] - p.knots[0]
    dts[np.isnan(dts)] = np.nanmax(dts)
    knots[1:] = np.cumsum(dts)

    def shifted(atts: list, keep: list[int]):
        return Attachment(np.concatenate([np.full(len(a.interval), at[p]) for p, a in zip(keep, atts)]),
                          np.concatenate([a.lam for a in atts]), np.concatenate([a.psi for a in atts]))

    robot = [p for p, sp in enumerate(parts) if sp.robot_attachment is not None]
    camera = [(p, sp.pixels, sp.confidence, sp.camera_attachment) for p, sp in enumerate(parts)
              if sp.pixels is not None and sp.confidence is not None and sp.camera_attachment is not None]
    sp = SmoothingProblem(first.problem, knots, None, None, None, None, None, first.config)
    if robot:
        object.__setattr__(sp, "robot", StylusMeasurement(*(np.concatenate([getattr(parts[p].robot, f) for p in robot])
                                                            for f in StylusMeasurement._fields)))
        object.__setattr__(sp, "robot_attachment", shifted([parts[p].robot_attachment for p in robot], robot))
    if camera:
        object.__setattr__(sp, "pixels", np.concatenate([pixels for _, pixels, _, _ in camera]))
        object.__setattr__(sp, "confidence", np.concatenate([confidence for _, _, confidence, _ in camera]))
        object.__setattr__(sp, "camera_attachment", shifted([att for _, _, _, att in camera], [p for p, *_ in camera]))
    return sp

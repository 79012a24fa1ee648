"""The batch smoother's check of the shoulder's other branch (fused sessions).

A start whose shoulder sits on the Euler twin of the true one, clipped to the joint limits
(:mod:`graphpose.model.shoulder_twin`), fits the stylus exactly and the camera's elbow within a
few centimetres, and LM from it stays there: the filter that gives the start can settle on that
branch, where clipping to the limits piles up its particles, and no local step leads back.
Where the estimate has knots in that corner of the box, the smoother is run again from the
estimate with those knots' shoulders replaced by their clipped twins, under the same motion
prior, and the fit with the lower cost is kept. Sessions that never enter the corner run
nothing more and change nothing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from graphpose.model.estimate import Estimate
from graphpose.model.shoulder_twin import clipped_twin, in_twin_corner

MIN_CORNER_KNOTS = 3
"""The other branch is tried when at least this many knots lie in the twin corner."""


def twin_start(estimate: Estimate) -> Estimate:
    """``estimate`` with the knots in the twin corner moved to their clipped shoulder twins."""
    corner = in_twin_corner(estimate.q)
    q = np.where(corner[:, None], clipped_twin(estimate.q), estimate.q)
    return replace(estimate, q=q, qdot=np.zeros_like(q), q_std=None, mean=None, backend="shoulder twin",
                   diagnostics={})


def with_other_shoulder_branch(estimate: Estimate, smooth_from: Callable[[Estimate], Estimate]) -> Estimate:
    """``estimate`` or the smoother's fit from :func:`twin_start` (``smooth_from(start)``, under
    the same motion prior), whichever has the lower final cost, when at least
    :data:`MIN_CORNER_KNOTS` knots lie in the twin corner; ``diagnostics["shoulder_branch"]``
    says what was done."""
    corner = int(np.count_nonzero(in_twin_corner(estimate.q)))
    report: dict = {"corner_knots": corner, "tried": corner >= MIN_CORNER_KNOTS}
    if not report["tried"]:
        return replace(estimate, diagnostics=dict(estimate.diagnostics, shoulder_branch=report))
    started = time.perf_counter()
    other = smooth_from(twin_start(estimate))
    costs = (float(estimate.diagnostics["final_cost"]), float(other.diagnostics["final_cost"]))
    chosen = other if costs[1] < costs[0] else estimate
    report.update(costs=list(costs), chosen="twin" if chosen is other else "first",
                  corner_knots_after=int(np.count_nonzero(in_twin_corner(chosen.q))),
                  seconds=time.perf_counter() - started)
    return replace(chosen, diagnostics=dict(chosen.diagnostics, shoulder_branch=report))

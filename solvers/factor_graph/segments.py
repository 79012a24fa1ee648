"""A long session's smoothing problem as consecutive segments, evaluated and assembled one after
the other so that each segment's arrays stay in the cache (:class:`Segments`)."""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from graphpose.model.joints import N_JOINTS
from graphpose.model.motion import STATE_SIZE
from graphpose.model.smoothing import Block, Evaluation, SmoothingProblem
from solvers.numerics.normal_equations import NormalEquations

SEGMENT_KNOTS = 256
"""Knots per segment of the numpy path's evaluation and normal-equation assembly."""


def _concatenated(blocks, name: str):
    """The segments' ``name`` arrays of one block type end to end (None when they have none)."""
    return None if getattr(blocks[0], name) is None else np.concatenate([getattr(b, name) for b in blocks])


class SegmentEvaluation(NamedTuple):
    """An :class:`Evaluation` kept per segment (see :class:`Segments`)."""

    cost: float
    parts: dict[str, float]
    evaluations: list[Evaluation]


class LinearisedSegments(NamedTuple):
    """The whole problem's cost and Gauss-Newton system at one trajectory, from
    :meth:`Segments.linearise` (no residual or Jacobian kept)."""

    cost: float
    parts: dict[str, float]
    D: np.ndarray
    """(T, 20, 20) diagonal blocks of ``H`` (undamped)."""
    B: np.ndarray
    """(T-1, 20, 20) upper blocks."""
    g: np.ndarray
    """(T, 20) gradient."""


class Segments:
    """The problem as consecutive segments of ``size`` knots sharing their end knots, evaluated
    and assembled one after the other: the arrays of one segment stay in the cache and are
    reused, where the whole session's (hundreds of MB of robot rows on a long session) made the
    per-iteration cost grow faster than the session. Each segment is a
    :meth:`SmoothingProblem.segment`; a shared knot's limit hinge, which both segments
    evaluate, is counted once. LM uses :meth:`linearise` (each segment's Jacobians go into the
    normal equations as soon as they are evaluated, and are not kept)."""

    def __init__(self, sp: SmoothingProblem, size: int = SEGMENT_KNOTS):
        if size < 2:
            raise ValueError(f"segments need at least 2 knots, got {size}")
        self.sp, T = sp, sp.n_knots
        cuts = list(range(0, T - 1, size - 1)) + [T - 1]
        self.spans = [(a, b + 1) for a, b in zip(cuts[:-1], cuts[1:])]
        self.parts = [sp.segment(a, stop) for a, stop in self.spans]
        self.normal = [NormalEquations(p) for p in self.parts]

    def evaluate(self, X: np.ndarray, jacobians: bool = True) -> SegmentEvaluation:
        X = np.asarray(X, dtype=float)
        evs = [p.evaluate(X[a:stop], jacobians) for p, (a, stop) in zip(self.parts, self.spans)]
        parts: dict[str, float] = {}
        for ev in evs:
            for key, value in ev.parts.items():
                parts[key] = parts.get(key, 0.0) + value
        parts["limits"] -= sum(0.5 * float(ev.limit[0] @ ev.limit[0]) for ev in evs[1:])
        return SegmentEvaluation(float(sum(parts.values())), parts, evs)

    def _add(self, i: int, ev: Evaluation, D: np.ndarray, B: np.ndarray, g: np.ndarray) -> None:
        """Segment ``i``'s normal equations at its evaluation ``ev`` added into the whole's."""
        a, stop = self.spans[i]
        Di, Bi, gi = self.normal[i].build(ev)
        if i:   # the previous segment has the shared knot's hinge already
            assert ev.limit_d is not None       # build (above) needs the Jacobians
            j = np.arange(N_JOINTS)
            Di[0, j, j] -= ev.limit_d[0] ** 2
            gi[0, :N_JOINTS] -= ev.limit_d[0] * ev.limit[0]
        D[a:stop] += Di
        B[a:stop - 1] += Bi
        g[a:stop] += gi

    def _zeros(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n, T = STATE_SIZE, self.sp.n_knots
        return np.zeros((T, n, n)), np.zeros((T - 1, n, n)), np.zeros((T, n))

    def build(self, sev: SegmentEvaluation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`NormalEquations.build` of the whole problem, segment by segment."""
        D, B, g = self._zeros()
        for i, ev in enumerate(sev.evaluations):
            self._add(i, ev, D, B, g)
        return D, B, g

    def linearise(self, X: np.ndarray, timing: dict | None = None, each=None) -> LinearisedSegments:
        """:meth:`evaluate` (with Jacobians) and :meth:`build` fused: each segment's residuals and
        Jacobians are multiplied into the normal equations right after they are evaluated,
        while they are in the cache, and then dropped. Keeping every segment's Jacobians until
        the assembly (two trajectories' worth alive in LM) and concatenating them for the final
        evaluation made both grow faster than the session. Equal to ``build(evaluate(X))``;
        ``timing`` (when given) gets the seconds of the evaluation and the assembly added to its ``evaluate_s`` and
        ``assemble_s``; ``each`` (when given) is called as ``each(i, evaluation)`` with every
        segment's evaluation before it is dropped (its time counted as the assembly's)."""
        X = np.asarray(X, dtype=float)
        D, B, g = self._zeros()
        parts: dict[str, float] = {}
        shared_limit = 0.0
        clock = time.perf_counter
        for i, (p, (a, stop)) in enumerate(zip(self.parts, self.spans)):
            start = clock()
            ev = p.evaluate(X[a:stop], True)
            for key, value in ev.parts.items():
                parts[key] = parts.get(key, 0.0) + value
            if i:
                shared_limit += 0.5 * float(ev.limit[0] @ ev.limit[0])
            middle = clock()
            self._add(i, ev, D, B, g)
            if each is not None:
                each(i, ev)
            if timing is not None:
                timing["evaluate_s"] += middle - start
                timing["assemble_s"] += clock() - middle
        parts["limits"] -= shared_limit
        return LinearisedSegments(float(sum(parts.values())), parts, D, B, g)

    solve = staticmethod(NormalEquations.solve)

    def merge(self, sev: SegmentEvaluation) -> Evaluation:
        """The whole problem's :class:`Evaluation` from its segments' (blocks concatenated)."""
        evs = sev.evaluations
        binary = []
        for blocks in zip(*(ev.binary for ev in evs)):
            interval = np.concatenate([b.interval + a for b, (a, _) in zip(blocks, self.spans)])
            d = _concatenated(blocks, "d")
            d_k, d_k1 = ((d[..., :STATE_SIZE], d[..., STATE_SIZE:]) if d is not None
                         else (_concatenated(blocks, "d_k"), _concatenated(blocks, "d_k1")))
            binary.append(Block(np.concatenate([b.value for b in blocks]), d_k, d_k1, interval, d))
        limit = np.concatenate([evs[0].limit] + [ev.limit[1:] for ev in evs[1:]])
        limit_ds = [ev.limit_d for ev in evs if ev.limit_d is not None]
        limit_d = None if len(limit_ds) < len(evs) else np.concatenate([limit_ds[0]] + [d[1:] for d in limit_ds[1:]])
        return Evaluation(sev.cost, binary, limit, limit_d, evs[0].prior, sev.parts)

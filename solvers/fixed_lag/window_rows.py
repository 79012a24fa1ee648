"""The fixed-lag smoother's interval factors and their batched linearisation (:mod:`solvers.fixed_lag.smoother`).

Each knot interval is one ``gtsam.CustomFactor`` (:class:`IntervalFactor`: motion, the buffered
robot samples, the frame's keypoints, the later knot's limit hinge; and the keypoint offsets'
columns when they are estimated). iSAM2 asks for their linearisations one callback at a time
but at one ``Values``; :class:`WindowLinearisation` answers the first callback of a pass by
linearising every window interval whose variables moved in one batched evaluation, the traced
factor types compiled to C (:class:`CompiledRows`) or the numpy residuals of one combined
problem, and hands each to iSAM2 in square-root form (:func:`solvers.numerics.square_root.square_root_form`).
"""

from __future__ import annotations

import numpy as np

from graphpose.model.combined import combined_problem
from graphpose.model.joints import N_JOINTS
from graphpose.model.keypoint_offsets import corrected, offset_derivatives
from graphpose.model.motion import STATE_SIZE
from graphpose.model.smoothing import (
    SmoothingProblem,
)
from solvers.numerics.interval_rows import CompiledRows, IntervalData
from solvers.numerics.normal_equations import binary_rows
from solvers.numerics.square_root import square_root_form


class IntervalFactor:
    """The residuals of one knot interval as a CustomFactor error function (on its two knots,
    and on the keypoint offsets when they are estimated: ``offsets``, their key).

    Its linearisations come from the smoother's :class:`WindowLinearisation`: a call at the
    point of its last linearisation returns that one; any other call linearises every window
    interval whose point changed at once (one batched evaluation), which is what iSAM2 asks
    next (it relinearises all factors of the relinearised knots on one ``Values``)."""

    def __init__(self, sp: SmoothingProblem, k: int, window: WindowLinearisation | None = None,
                 data: IntervalData | None = None, square_root: bool = False, offsets: int | None = None,
                 scale: np.ndarray | None = None):
        self.sp, self.k, self.window, self.data, self.square_root = sp, k, window, data, square_root
        self.offsets, self.scale = offsets, scale
        """The offsets' key (None: not estimated) and the frame's pixels per metre (1, K)."""
        self.linearisation: tuple | None = None
        """(X (2, 20), Jacobians (H_k, H_k1[, H_b]), error) of the last linearisation."""
        self.linearised_offsets: np.ndarray | None = None
        """The keypoint offsets it was taken at (None: not estimated)."""
        self.point: bytes | None = None
        """The bytes of its variables' values: comparing them is the cheapest test of a repeated call."""

    def at(self, values) -> tuple[np.ndarray, np.ndarray | None, bytes]:
        """Its knots' states (2, 20), the offsets (or None) and their bytes in ``values``."""
        a, b = values.atVector(self.k - 1), values.atVector(self.k)
        if self.offsets is None:
            return np.array((a, b)), None, a.tobytes() + b.tobytes()
        offsets = values.atVector(self.offsets)
        return np.array((a, b)), offsets, a.tobytes() + b.tobytes() + offsets.tobytes()

    def linearised_at(self, point: bytes, X: np.ndarray, rows: tuple, offsets: np.ndarray | None = None) -> None:
        """Keep ``rows`` (H_k, H_k1[, H_b], error) as the linearisation at ``point`` (knot states
        ``X``, the keypoint ``offsets``)."""
        self.linearisation, self.point, self.linearised_offsets = (X, rows[:-1], rows[-1]), point, offsets

    def __call__(self, this, values, H):
        if self.window is not None:
            a, b = values.atVector(self.k - 1), values.atVector(self.k)
            tail = b"" if self.offsets is None else values.atVector(self.offsets).tobytes()
            point = a.tobytes() + b.tobytes() + tail
            if self.point != point:
                self.window.linearise(values, self)
        else:
            X, offsets, point = self.at(values)
            if self.point != point:
                self.linearised_at(point, X, linearise_interval(self.sp, X, self.square_root, offsets, self.scale),
                                   offsets)
        assert self.linearisation is not None          # taken above, or at this point before
        _, jacobians, error = self.linearisation
        if H is not None:
            for i, J in enumerate(jacobians):
                H[i] = J
        return error


def interval_rows(ev, i: int, A: np.ndarray, rhs: np.ndarray, bounds: np.ndarray) -> tuple:
    """(H_k, H_k1, error) of interval ``i`` of an evaluation (its binary rows, then the limit
    hinge of its later knot)."""
    n = N_JOINTS
    rows = slice(bounds[i], bounds[i + 1])
    L = np.zeros((n, STATE_SIZE))
    L[np.arange(n), np.arange(n)] = ev.limit_jacobian()[i + 1]
    H0 = np.vstack([A[rows, :STATE_SIZE], np.zeros((n, STATE_SIZE))])
    H1 = np.vstack([A[rows, STATE_SIZE:], L])
    return H0, H1, np.concatenate([-rhs[rows], ev.limit[i + 1]])


def linearise_interval(sp: SmoothingProblem, X: np.ndarray, square_root: bool = False,
                        offsets: np.ndarray | None = None, scale: np.ndarray | None = None) -> tuple:
    """(H_k, H_k1[, H_b], error) of a one-interval problem at ``X`` (2, 20) (its rows, or their
    :func:`square_root_form`); with the keypoint ``offsets`` (2 K,) at the frame's ``scale`` (1, K)
    pixels per metre, the detections corrected by them and the rows' columns on them
    (:func:`graphpose.model.keypoint_offsets.offset_derivatives`), as the batch smoother has them."""
    camera = sp.camera_attachment is not None and len(sp.camera_attachment.interval) > 0
    if offsets is not None and camera:
        sp = corrected(sp, X, offsets, scale)
    ev = sp.evaluate(X, jacobians=True)
    A, rhs, bounds = binary_rows(ev)
    bounds = np.r_[bounds[:1], len(rhs)]
    rows = interval_rows(ev, 0, A, rhs, bounds)
    if offsets is not None:
        columns = offset_columns(sp, ev, scale if camera else None, len(offsets))
        rows = (rows[0], rows[1], columns(0, len(rows[2])), rows[2])
    return square_root_form(*rows) if square_root else rows


SQUARE_ROOT_ROWS = 2 * STATE_SIZE + 1
"""Rows of an interval's linearisation in square-root form (:func:`square_root_form`), without the
keypoint offsets' columns (with them: 2 K more)."""


class WindowLinearisation:
    """Every window interval linearised together: one batched evaluation of the shared
    residuals per iSAM2 linearisation pass instead of one Python callback evaluation per factor
    (whose cost is mostly the residuals' fixed overhead)."""

    def __init__(self, compiled: CompiledRows | None = None, square_root: bool = False):
        self.factors: dict[int, IntervalFactor] = {}
        """Interval factors by their later knot."""
        self.compiled = compiled
        """The compiled rows (None: the numpy evaluation)."""
        self.square_root = square_root
        """Linearisations in square-root form (:func:`square_root_form`)."""
        self.evaluations = 0
        """Batched evaluations so far."""
        self.linearised = 0
        """Interval linearisations so far."""

    def add(self, factor: IntervalFactor) -> None:
        self.factors[factor.k] = factor

    def drop_before(self, oldest: int) -> None:
        """Forget the intervals of marginalised knots."""
        for k in [k for k in self.factors if k - 1 < oldest]:
            del self.factors[k]

    def linearise(self, values, requested: IntervalFactor) -> None:
        """Linearise ``requested`` and every other interval whose variables in ``values`` moved."""
        states: dict[int, np.ndarray | None] = {}

        def state(j: int) -> np.ndarray | None:
            if j not in states:
                states[j] = values.atVector(j) if values.exists(j) else None
            return states[j]

        key = requested.offsets
        offsets = None if key is None else values.atVector(key)
        tail = b"" if offsets is None else offsets.tobytes()
        stale, points = [], {}
        for k, f in self.factors.items():
            a, b = state(k - 1), state(k)
            if a is None or b is None:
                continue
            point = a.tobytes() + b.tobytes() + tail
            if f is requested or f.point != point:
                stale.append(f)
                points[k] = (point, np.array((a, b)))
        if requested not in stale:   # its keys are not both in values: cannot happen inside iSAM2
            stale.append(requested)
            X, _, point = requested.at(values)
            points[requested.k] = (point, X)
        compiled = self.compiled is not None
        batchable = [f for f in stale if f.data is not None] if compiled else \
            [f for f in stale if f.sp.linear_attachment is None]
        batched = {f.k for f in batchable}
        for f in stale:
            if f.k not in batched:
                point, X = points[f.k]
                f.linearised_at(point, X, linearise_interval(f.sp, X, self.square_root, offsets, f.scale), offsets)
                self.linearised += 1
        if not batchable:
            return
        batchable.sort(key=lambda f: f.k)
        if self.compiled is not None:
            X = np.array([points[f.k][1] for f in batchable])
            for f, rows in zip(batchable, self.compiled.linearise(X[:, 0], X[:, 1], [f.data for f in batchable],
                                                                  self.square_root, offsets)):
                f.linearised_at(*points[f.k], rows, offsets)
        else:
            first, last = batchable[0].k - 1, batchable[-1].k
            present = [x for x in (state(j) for j in range(first, last + 1)) if x is not None]
            if len(present) != last + 1 - first:
                raise ValueError(f"window linearisation: a knot of intervals {first + 1}..{last} is not in the values")
            X = np.stack(present)
            parts = [f.sp for f in batchable]
            if offsets is not None:   # each frame's detections corrected, as linearise_interval does
                parts = [p if f.scale is None else corrected(p, None, offsets, f.scale)
                         for p, f in zip(parts, batchable)]
            sp = combined_problem(parts, [f.k - 1 - first for f in batchable], X.shape[0])
            ev = sp.evaluate(X, jacobians=True)
            A, rhs, bounds = binary_rows(ev)
            bounds = np.r_[bounds, len(rhs)]
            columns = None
            if offsets is not None:   # the frames' scales in the combined problem's order
                scales = [f.scale for f in batchable if f.scale is not None]
                columns = offset_columns(sp, ev, np.concatenate(scales) if scales else None, len(offsets))
            for f in batchable:
                rows = interval_rows(ev, f.k - 1 - first, A, rhs, bounds)
                if columns is not None:
                    rows = rows[:2] + (columns(f.k - 1 - first, len(rows[2])), rows[2])
                f.linearised_at(*points[f.k], square_root_form(*rows) if self.square_root else rows, offsets)
        self.evaluations += 1
        self.linearised += len(batchable)


def offset_columns(sp: SmoothingProblem, ev, scale: np.ndarray | None, n_b: int):
    """``columns(i, rows)``: the keypoint offsets' columns (rows, 2 K) of interval ``i``'s
    ``rows`` binary-then-limit rows in the evaluation ``ev`` of ``sp`` (at most one frame per
    interval; ``scale`` (C, K): its frames' pixels per metre, None: no frame): the frame's 2 K
    rows (keypoint ``j // 2``, axis ``j % 2``) follow the rows its interval has in the blocks
    before the camera's (an interval's rows keep the blocks' order), each the rows' derivative
    :func:`graphpose.model.keypoint_offsets.offset_derivatives`."""
    if ev.camera is None or scale is None or not len(ev.camera.interval):
        return lambda i, rows: np.zeros((rows, n_b))
    assert ev.camera_sqrt_weight is not None                # evaluated with the camera block
    c = offset_derivatives(sp, scale, ev.camera_sqrt_weight)
    frame = dict(zip(ev.camera.interval.tolist(), c))      # one frame per interval, by interval
    intervals = len(ev.limit) - 1
    before = np.zeros(intervals, dtype=int)                 # each interval's rows ahead of its frame's
    for block in ev.binary:
        if block is ev.camera:
            break
        before += np.bincount(block.interval, minlength=intervals) * block.value.shape[1]
    j = np.arange(n_b)

    def columns(i: int, rows: int) -> np.ndarray:
        out = np.zeros((rows, n_b))
        if i in frame:
            out[before[i] + j, j] = np.repeat(frame[i], 2)
        return out

    return columns

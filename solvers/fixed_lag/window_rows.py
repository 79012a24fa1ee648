"""The fixed-lag smoother's interval factors and their batched linearisation (:mod:`solvers.fixed_lag.smoother`).

Each knot interval is one ``gtsam.CustomFactor`` (:class:`IntervalFactor`: motion, the buffered
robot samples, the frame's keypoints, the later knot's limit hinge; and the keypoint offsets'
columns when they are estimated). iSAM2 asks for their linearisations one callback at a time
but at one ``Values``; :class:`WindowLinearisation` answers the first callback of a pass by
linearising every window interval whose variables moved in one batched evaluation, the traced
factor types compiled to C (:class:`CompiledRows`) or the numpy residuals of one combined
problem, and hands each to iSAM2 in square-root form (:func:`square_root_form`).
"""

from __future__ import annotations

from typing import NamedTuple, cast

import numpy as np

from graphpose.model.joints import LOWER, N_JOINTS, UPPER, limit_residual
from graphpose.model.keypoint_offsets import corrected, offset_derivatives
from graphpose.model.motion import STATE_SIZE
from graphpose.model.observations import StylusMeasurement
from graphpose.model.problem import Problem
from graphpose.model.smoothing import (
    Attachment,
    SmoothingConfig,
    SmoothingProblem,
    keypoint_irls,
)
from solvers.numerics.mapped_factors import MappedFactors
from solvers.numerics.normal_equations import binary_rows
from solvers.numerics.traced_factors import keypoint_data, robot_data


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


class IntervalData(NamedTuple):
    """One interval's observations as the inputs of the traced factor types
    (:func:`solvers.numerics.traced_factors.robot_data`,
    :func:`solvers.numerics.traced_factors.keypoint_data`, as the NLP packs them)."""

    dt: float
    robot: np.ndarray | None
    """(n, 26): interpolation blocks, stylus position, rotation (by columns), twist."""
    keypoints: np.ndarray | None
    """(c, 8 + 3 K [+ K]): interpolation blocks, pixels (0 where missing), detection weights
    [, the offsets' pixels per metre]."""

    @classmethod
    def of(cls, sp: SmoothingProblem, pixels_per_metre: np.ndarray | None = None) -> IntervalData | None:
        """None for what the traced types do not cover (generic linear observations);
        ``pixels_per_metre`` (c, K): the keypoint offsets' scale, when they are estimated."""
        if sp.linear_attachment is not None:
            return None
        robot = keypoints = None
        if sp.robot_attachment is not None and len(sp.robot_attachment.interval):
            robot = robot_data(sp.robot_attachment, sp.robot)
        if sp.camera_attachment is not None and len(sp.camera_attachment.interval):
            keypoints = keypoint_data(sp, pixels_per_metre=pixels_per_metre)
        return cls(float(sp.knots[1] - sp.knots[0]), robot, keypoints)


class CompiledRows:
    """The window's interval rows from the traced factor types compiled to C (one mapped call per
    residual type and per value/Jacobian, :class:`solvers.numerics.mapped_factors.MappedFactors`), in the
    numpy evaluation's row order: motion (and smoothness), robot samples, keypoints
    (IRLS-weighted as :meth:`graphpose.model.smoothing.SmoothingProblem.evaluate` does, through the
    same :func:`graphpose.model.smoothing.keypoint_irls`), then the later knot's limit hinge. With
    ``keypoint_offsets`` the keypoint type has the offsets as an input and its Jacobian their
    columns (the other rows' are zero)."""

    def __init__(self, problem: Problem, config: SmoothingConfig, compile: str, keypoint_offsets: bool = False):
        self.mapped = MappedFactors(problem, config, compile, keypoint_offsets)
        self.problem, self.config = problem, config
        self.n_offsets = self.mapped.types.n_keypoint_offsets
        """Columns on the keypoint offsets (0: not estimated)."""

    @property
    def compiled(self) -> bool:
        return self.mapped.compiled

    def linearise(self, XA: np.ndarray, XB: np.ndarray, data: list[IntervalData],
                  square_root: bool = False, offsets: np.ndarray | None = None) -> list[tuple]:
        """(H_k, H_k1[, H_b], error) of the intervals with knot states ``XA``, ``XB`` (S, 20)
        (and the keypoint ``offsets`` (2 K,), when estimated): their rows, or with
        ``square_root`` their :func:`square_root_form` (from the rows' Gram matrices, summed block
        by block without stacking the rows)."""
        S, n_b = len(data), self.n_offsets
        columns = 2 * STATE_SIZE + n_b

        def widened(J):   # (n, 40, rows) -> (n, columns, rows): zero on the offsets
            return J if J.shape[1] == columns else np.concatenate([J, np.zeros((len(J), n_b, J.shape[2]))], axis=1)

        mv, mJ = self.mapped.run("motion", XA, XB, np.array([[d.dt] for d in data]))
        # (values, transposed Jacobians, factors per interval)
        blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray | None]] = [(mv, mJ, None)]
        for name, attribute in (("robot", "robot"), ("keypoint", "keypoints")):
            parts = [getattr(d, attribute) for d in data]
            counts = np.array([0 if p is None else len(p) for p in parts])
            if not counts.any():
                continue
            factor_data = np.concatenate([p for p in parts if p is not None])
            if square_root:   # every interval's factors padded to the largest count (its first repeated, weighted zero)
                slot = np.arange(counts.max())
                first = np.concatenate([[0], np.cumsum(counts)[:-1]])
                take = np.minimum(first[:, None] + np.minimum(slot, np.maximum(counts - 1, 0)[:, None]),
                                  len(factor_data) - 1)
                at, factor_data = np.repeat(np.arange(S), len(slot)), factor_data[take.ravel()]
            else:
                at = np.repeat(np.arange(S), counts)
            value, J = self.mapped.run(name, XA[at], XB[at], factor_data,
                                       keypoint_offsets=offsets if name == "keypoint" else None)
            if name == "keypoint":
                sw = np.repeat(keypoint_irls(self.config, value)[1], 2, axis=1)
                value, J = value * sw, J * sw[:, None, :]
            if square_root:   # (in place: the buffers are this call's until the next one)
                pad = (slot >= counts[:, None]).ravel()
                value[pad], J[pad] = 0.0, 0.0
            blocks.append((value, J, counts))
        q = XB[:, :N_JOINTS]
        # The hinge and its Jacobian are zero within the joint ranges (joints.limit_residual):
        # the square-root form then leaves its rows out rather than evaluate them.
        limits = not square_root or not np.all((q >= LOWER) & (q <= UPPER))
        if limits:
            limit, limit_d = limit_residual(q, self.problem.limit_std)
        j = np.arange(N_JOINTS)
        keys = [slice(0, STATE_SIZE), slice(STATE_SIZE, 2 * STATE_SIZE)] \
            + ([slice(2 * STATE_SIZE, columns)] if n_b else [])
        if not square_root:
            L = np.zeros((S, N_JOINTS, columns))
            L[:, j, STATE_SIZE + j] = limit_d
            starts = [np.arange(S + 1) if c is None else np.concatenate([[0], np.cumsum(c)]) for _, _, c in blocks]
            out = []
            blocks = [(v, widened(J), c) for v, J, c in blocks]
            for i in range(S):
                H = np.concatenate([np.swapaxes(J[s[i]:s[i + 1]], 1, 2).reshape(-1, columns)
                                    for (_, J, _), s in zip(blocks, starts)] + [L[i]])
                error = np.concatenate([v[s[i]:s[i + 1]].ravel() for (v, _, _), s in zip(blocks, starts)]
                                       + [limit[i]])
                out.append(tuple(H[:, key] for key in keys) + (error,))
            return out
        # Every interval's augmented rows [J | e], transposed, in one array B (S, columns + 1,
        # rows): a block's factors side by side (padded as above), so that one batched product
        # B B^T gives every Gram matrix.
        width = [v.shape[1] * (1 if c is None else int(c.max())) for v, _, c in blocks]
        B = np.empty((S, columns + 1, sum(width) + (N_JOINTS if limits else 0)))
        offset = 0
        for (value, J, _), w in zip(blocks, width):
            m = value.shape[1]
            view = B[:, :, offset:offset + w].reshape(S, columns + 1, w // m, m)   # a view: the last axis split
            c = J.shape[1]           # 40, or the columns on the offsets too (zero on the others' rows)
            view[:, :c] = J.reshape(S, w // m, c, m).transpose(0, 2, 1, 3)
            view[:, c:-1] = 0.0
            view[:, -1] = value.reshape(S, w // m, m)
            offset += w
        if limits:
            B[:, :, offset:] = 0.0
            B[:, STATE_SIZE + j, offset + j], B[:, -1, offset:] = limit_d, limit
        G = B @ np.swapaxes(B, 1, 2)

        def rows(i: int) -> tuple:   # one interval's rows from B (for the QR fallback)
            A = B[i].T
            return tuple(A[:, key] for key in keys) + (A[:, -1],)

        return square_root_of_gram(G, rows, keys)


SQUARE_ROOT_ROWS = 2 * STATE_SIZE + 1
"""Rows of an interval's linearisation in square-root form (:func:`square_root_form`), without the
keypoint offsets' columns (with them: 2 K more)."""


def square_root_form(*rows: np.ndarray) -> tuple:
    """The same linearisation ``rows`` (H_k, H_k1[, H_b], error) in as many rows as columns
    (41, or 41 + 2 K): ``[H_k H_k1 (H_b) error] = Q R`` (R square, upper triangular) and ``R``'s
    column blocks replace them. The normal equations are the same, so iSAM2's step is, to
    round-off, and so is the cost (``|r|^2 = |error|^2``); what changes is what iSAM2 pays to
    re-eliminate the factor, which it does every update while its knot is in the affected part
    of the window."""
    A = np.concatenate([*rows[:-1], rows[-1][:, None]], axis=1)
    n = A.shape[1]
    if len(A) < n:   # fewer rows than columns: pad with zero rows
        A = np.vstack([A, np.zeros((n - len(A), n))])
    R = cast(np.ndarray, np.linalg.qr(A, mode="r"))   # numpy's stubs type every mode as (Q, R); "r" returns R
    edges = np.cumsum([0] + [H.shape[1] for H in rows[:-1]])
    return tuple(R[:, a:b] for a, b in zip(edges[:-1], edges[1:])) + (R[:, -1],)


def square_root_of_gram(G: np.ndarray, rows, keys: list[slice]) -> list[tuple]:
    """:func:`square_root_form` of several intervals from their augmented Gram matrices ``G``
    (S, n, n) by Cholesky (``R = chol(G)^T``, what GTSAM's Cholesky elimination forms itself),
    cut into the column blocks ``keys`` and the error; an interval whose Gram matrix is not
    positive definite (rank-deficient rows, or an exact fit) by the QR of its ``rows(i)`` instead.

    A column no row touches (the offsets of a keypoint the frame does not see) has a zero
    diagonal: it gets a 1 there, and the unit row that then comes out of the factor is zeroed,
    which leaves ``R^T R = G`` exact (zero rows and columns of a PSD matrix split off)."""
    absent = np.nonzero(np.diagonal(G, axis1=1, axis2=2) == 0.0)
    if len(absent[0]):
        G = G.copy()
        G[absent[0], absent[1], absent[1]] = 1.0

    def factors(G: np.ndarray) -> np.ndarray | None:
        try:
            return np.swapaxes(np.linalg.cholesky(G), 1, 2)
        except np.linalg.LinAlgError:
            return None

    R, singular = factors(G), []
    if R is None:
        # With the offsets free an interval's rows hardly fix a posture shift both its knots
        # share (each keypoint matched by its own offset, the stylus leaving the arm's
        # redundancy): every Gram matrix is near-singular, and the window's newest (its later
        # knot still at the motion model's guess) was the only singular one in the failed
        # batches seen. The others batched, that one alone, before one at a time.
        R = np.empty_like(G)
        rest = factors(G[:-1]) if len(G) > 1 else None
        if rest is not None:
            R[:-1] = rest
        for i in range(len(G) - 1 if rest is not None else 0, len(G)):
            try:
                R[i] = np.linalg.cholesky(G[i]).T
            except np.linalg.LinAlgError:
                singular.append(i)
    R[absent[0], absent[1], :] = 0.0
    out = list(zip(*(R[:, :, key] for key in keys), R[:, :, -1]))
    for i in singular:
        out[i] = square_root_form(*rows(i))
    return out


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

"""One-interval factors' rows from the traced factor types compiled to C: every interval of a
batch linearised in one mapped call per residual type (:mod:`solvers.numerics.mapped_factors`),
as rows or in square-root form (:mod:`solvers.numerics.square_root`)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from graphpose.model.joints import LOWER, N_JOINTS, UPPER, limit_residual
from graphpose.model.motion import STATE_SIZE
from graphpose.model.problem import Problem
from graphpose.model.smoothing import SmoothingConfig, SmoothingProblem, keypoint_irls
from solvers.numerics.mapped_factors import MappedFactors
from solvers.numerics.square_root import square_root_of_gram
from solvers.numerics.traced_factors import keypoint_data, robot_data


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
        (and the keypoint ``offsets`` (2 K,), when estimated): their rows, or with ``square_root``
        their square-root form (:func:`solvers.numerics.square_root.square_root_form`, from the
        rows' Gram matrices, summed block by block without stacking the rows)."""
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


__all__ = ["CompiledRows", "IntervalData"]

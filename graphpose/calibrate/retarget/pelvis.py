"""The pelvis (chair) frame of a re-targeting: from the hips or the shoulder line, per trial or
per frame, or fitted with the postures for data without hips."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from graphpose.calibrate.retarget.closed_form import initial_posture, unit
from graphpose.calibrate.retarget.ik import (
    IK_DAMPING,
    UP,
    IKOptions,
    IKProblem,
    at_active_limit,
    joints_to_fit,
    solve_ik,
)
from graphpose.io.mocap import ModelLandmarks
from graphpose.model.geometry import Transform, rotation_about
from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.kinematics import SegmentLengths
from graphpose.model.least_squares import Stopping, damped_least_squares

PelvisMode = Literal["fixed", "per-frame", "fit"]
PELVIS_MODES = ("fixed", "per-frame", "fit")


@dataclass(frozen=True, eq=False)
class PelvisFrames:
    """``T_world_pelvis`` in every frame (constant unless the mode is ``"per-frame"``)."""

    mode: str
    """``"fixed"``, ``"per-frame"``, ``"fit"`` or ``"given"``."""
    rotation: np.ndarray
    """(T, 3, 3)."""
    translation: np.ndarray
    """(T, 3) m."""
    description: str = ""

    @property
    def transform(self) -> Transform | None:
        """The one ``T_world_pelvis`` when the pelvis is fixed over the trial, else None."""
        if self.mode == "per-frame" or len(self.rotation) == 0:
            return None
        return Transform(self.rotation[0], self.translation[0])


def _frame_from_lateral(lateral: np.ndarray) -> np.ndarray:
    """Pelvis rotations (..., 3, 3) with y = world up and z = the horizontal part of ``lateral``."""
    z = lateral.copy()
    z[..., 2] = 0.0
    z = unit(z)
    y = np.broadcast_to(UP, z.shape)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1)


def _lateral_directions(points: ModelLandmarks) -> tuple[np.ndarray, str]:
    """(T, 3) subject's-right direction per frame and what it came from."""
    hips = points.hips[:, 0] - points.hips[:, 1]
    if np.any(np.all(np.isfinite(hips), axis=-1)):
        return hips, "the hip axis (right hip - left hip)"
    shoulders = points.points[:, 2] - points.points[:, 1]
    if np.any(np.all(np.isfinite(shoulders), axis=-1)):
        return shoulders, "the shoulder line (RShoulder - Neck), as the data has no hips"
    raise ValueError(f"{points.source}: cannot orient the pelvis: no hips and no Neck-RShoulder line "
                     "(use the pelvis mode 'fit' or give T_world_pelvis)")


def estimate_pelvis(points: ModelLandmarks, mode: str = "fixed") -> PelvisFrames:
    """The pelvis (chair) frame from the data; see the module docstring.

    Raises:
        ValueError: the data has no MidHip or no lateral direction, or the mode is unknown
            (``"fit"`` is :func:`fit_pelvis`, done with the postures).
    """
    if mode not in ("fixed", "per-frame"):
        raise ValueError(f"estimate_pelvis: mode must be 'fixed' or 'per-frame', got {mode!r}")
    T = len(points.t)
    mid = points.points[:, 0]
    has_mid = np.all(np.isfinite(mid), axis=-1)
    if not np.any(has_mid):
        raise ValueError(f"{points.source}: no MidHip (hips) in the data, so the pelvis frame cannot be "
                         "read from it: use the pelvis mode 'fit' (--pelvis fit: estimated with the postures) "
                         "or give T_world_pelvis")
    lateral, lateral_source = _lateral_directions(points)
    unit_lateral = unit(np.where(np.isfinite(lateral), lateral, np.nan) * [1.0, 1.0, 0.0])
    has_lateral = np.all(np.isfinite(unit_lateral), axis=-1)
    mean_lateral = np.nanmean(unit_lateral[has_lateral], axis=0)
    if mode == "fixed":
        R = _frame_from_lateral(mean_lateral)
        p = np.nanmean(mid[has_mid], axis=0)
        spread = float(np.sqrt(np.nanmean(np.sum((mid[has_mid] - p) ** 2, axis=-1))))
        description = (f"fixed over the trial: origin at the mean MidHip of {int(has_mid.sum())} frames "
                       f"(MidHip moves {100 * spread:.1f} cm RMS about it), y vertical, z along the mean of "
                       f"{lateral_source} made horizontal")
        return PelvisFrames("fixed", np.broadcast_to(R, (T, 3, 3)).copy(), np.broadcast_to(p, (T, 3)).copy(),
                            description)
    # per frame; frames without MidHip or a lateral direction borrow the nearest that has one
    frames = np.arange(T)
    p = np.stack([np.interp(frames, frames[has_mid], mid[has_mid, i]) for i in range(3)], axis=-1)
    lat = np.stack([np.interp(frames, frames[has_lateral], unit_lateral[has_lateral, i]) for i in range(3)], axis=-1)
    filled = int(T - np.sum(has_mid & has_lateral))
    description = (f"per frame: origin at MidHip, y vertical, z along {lateral_source} made horizontal"
                   + (f"; {filled} frames without them interpolated" if filled else ""))
    return PelvisFrames("per-frame", _frame_from_lateral(lat), p, description)


def heading_rotation(heading: float) -> np.ndarray:
    """Pelvis rotation facing ``heading`` (rad about the world vertical from +x), y up."""
    return rotation_about("z", np.array(heading)) @ np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _schur_step(problem: IKProblem, q: np.ndarray, r: np.ndarray, J: np.ndarray, G: np.ndarray, lam: float,
                rho2: float, keep_heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One damped Gauss-Newton step of :func:`_fit_pelvis`: the postures' step (T, 10) and the
    global unknowns' (4,), by the Schur complement on the latter."""
    diagonal = np.arange(N_JOINTS)
    g = np.einsum("tni,tn->ti", J, r) + rho2 * q
    gg = np.einsum("tnk,tn->k", G, r)
    A = np.einsum("tni,tnj->tij", J, J) + rho2 * np.eye(N_JOINTS)
    blocked = at_active_limit(q, g) | ~problem.free
    A = np.where(blocked[:, :, None] | blocked[:, None, :], 0.0, A)
    B = np.where(blocked[:, :, None], 0.0, np.einsum("tni,tnk->tik", J, G))
    C = np.einsum("tnk,tnl->kl", G, G)
    A[:, diagonal, diagonal] *= 1.0 + lam
    A[:, diagonal, diagonal] += lam * 1e-6 + blocked
    C = C + lam * (1e-6 + np.diag(np.diag(C))) + keep_heading
    g = np.where(blocked, 0.0, g)
    Ainv_B = np.linalg.solve(A, B)
    Ainv_g = np.linalg.solve(A, g[..., None])[..., 0]
    S = C - np.einsum("tik,til->kl", B, Ainv_B)
    d_global = -np.linalg.solve(S, gg - np.einsum("tik,ti->k", B, Ainv_g))
    d_q = -(Ainv_g + np.einsum("tik,k->ti", Ainv_B, d_global))
    return d_q, d_global


def _fit_pelvis(problem: IKProblem, q0: np.ndarray, p0: np.ndarray, heading0: float,
                options: IKOptions, iterations: int, fit_heading: bool = True
                ) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Joint LM over the postures and one pelvis (position, heading): Schur complement on the
    4 global unknowns, one damping for all. Returns q, p, heading and the final cost."""
    rho2 = options.prior_weight ** 2
    T = len(q0)
    q, p, heading = q0.copy(), p0.astype(float).copy(), float(heading0)
    keep_heading = np.diag([0.0, 0.0, 0.0, 0.0 if fit_heading else 1.0])

    def evaluate(q_: np.ndarray, p_: np.ndarray, h_: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        R = np.broadcast_to(heading_rotation(h_), (T, 3, 3))
        r, J, G = problem.residuals(q_, R, np.broadcast_to(p_, (T, 3)), global_jacobian=True)
        if not fit_heading:
            G = G * [1.0, 1.0, 1.0, 0.0]
        return r, J, G, float(np.sum(r * r) + rho2 * np.sum(np.where(problem.free, q_, 0.0) ** 2))

    def solve(x, rjgc, lam: float) -> tuple[np.ndarray, np.ndarray]:
        r, J, G, _ = rjgc
        return _schur_step(problem, x[0], r, J, G, lam, rho2, keep_heading)

    def retract(x, step):
        (q_, p_, h_), (d_q, d_global) = x, step
        return np.clip(q_ + d_q, LOWER, UPPER), p_ + d_global[:3], h_ + float(d_global[3])

    def step_size(x, x_new, step) -> float:
        return max(float(np.max(np.abs(x_new[0] - x[0]))), float(np.max(np.abs(step[1]))))

    fit = damped_least_squares((q, p, heading), lambda x: evaluate(*x), lambda rjgc: rjgc[3], solve, retract,
                               IK_DAMPING, Stopping(iterations, relative_tolerance=1e-14,
                                                    step_tolerance=options.step_tolerance), step_size=step_size)
    (q, p, heading), c = fit.x, fit.cost
    return q, p, heading, c


def fit_pelvis(points: ModelLandmarks, lengths: SegmentLengths, *, facing_deg: float | None = None,
               options: IKOptions = IKOptions()) -> PelvisFrames:
    """One fixed pelvis fitted jointly with the postures, for data without hips: y vertical,
    its position and (unless ``facing_deg``, degrees about the vertical from world +x, gives
    it) its heading. Starts: 8 headings x 3 trunk leans on a subsample of 60 frames; the best
    is refined on every frame with RShoulder, RElbow and RWrist.

    The trunk angles then rest on the shoulder's path and the prior, not on a measured trunk:
    :attr:`Retargeted.joint_std_deg` shows how little they are determined.
    """
    T = len(points.t)
    observed = points.observed()
    valid = observed[:, 2] & observed[:, 3] & observed[:, 4]
    if not valid.any():
        raise ValueError(f"{points.source}: no frame has RShoulder, RElbow and RWrist together")
    free = joints_to_fit(points.hand_rotation is not None, bool(observed[:, 5].any()))
    hand = None if points.hand_rotation is None else np.asarray(points.hand_rotation)[valid]
    problem = IKProblem(lengths, np.where(observed[..., None], points.points, 0.0)[valid],
                       observed[valid].astype(float), hand, options.hand_weight, free)
    S = problem.targets[:, 2]
    sub = np.unique(np.linspace(0, len(S) - 1, min(len(S), 60)).round().astype(int))
    sub_problem = problem.subset(sub)
    fit_heading = facing_deg is None
    headings = np.deg2rad(np.arange(0.0, 360.0, 45.0) if fit_heading else [float(facing_deg)])

    def start(prob: IKProblem, R: np.ndarray, p0: np.ndarray) -> np.ndarray:
        local = np.einsum("ji,tlj->tli", R, np.where(prob.weights[..., None] > 0, prob.targets, np.nan) - p0)
        return initial_posture(local, lengths, None if prob.hand is None else R.T @ prob.hand)

    best = None
    for heading in headings:
        R = heading_rotation(heading)
        for lean in np.deg2rad([0.0, 40.0, 75.0]):
            p0 = np.mean(S[sub], axis=0) - R @ rotation_about("z", np.array(-lean)) @ np.array(
                [0.0, lengths.torso, lengths.shoulder])
            _, p, h, c = _fit_pelvis(sub_problem, start(sub_problem, R, p0), p0, heading, options, 30, fit_heading)
            if best is None or c < best[0]:
                best = (c, p, h)
    _, p, heading = best  # type: ignore[misc]
    # Refine on every frame, alternating the per-frame multi-start solve (which escapes the
    # per-frame local minima, such as the other shoulder branch) with the joint fit.
    targets = np.where(observed[..., None], points.points, np.nan)[valid]
    previous = np.inf
    branches = replace(options, smoothing_passes=0)
    for _ in range(6):
        q0, _, _ = solve_ik(lengths, targets, Transform(heading_rotation(heading), p), hand=hand, free=free,
                            options=branches)
        _, p, heading, cost = _fit_pelvis(problem, q0, p, heading, options, 50, fit_heading)
        if cost > previous * 0.99:
            break
        previous = cost
    R = heading_rotation(heading)
    return PelvisFrames("fit", np.broadcast_to(R, (T, 3, 3)).copy(), np.broadcast_to(p, (T, 3)).copy(),
                        f"fixed over the trial, fitted with the postures: y vertical, "
                        f"facing {np.rad2deg(heading) % 360:.1f} deg from world +x "
                        f"({'fitted' if fit_heading else 'given'}), MidHip at {np.round(p, 4).tolist()} m")

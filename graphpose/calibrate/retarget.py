"""Re-targeting reference motion capture onto the 10-DOF model by inverse kinematics.

As the paper did: the MoCap's joint centres (:class:`graphpose.io.mocap.ModelLandmarks`) are
fitted by the model with the subject's *fixed* segment lengths, so the MoCap's varying ones
leave a residual, reported per frame and per landmark.

1. **Segment lengths** (:func:`subject_lengths`): given, or the median over frames of the
   MoCap's own distances (MidHip-Neck, Neck-RShoulder, RShoulder-RElbow, RElbow-RWrist,
   RWrist-Grasp); a segment the data cannot measure is scaled from a stature, given or
   estimated from the measured segments by the same Drillis & Contini ratios as
   :meth:`SegmentLengths.from_stature`.
2. **Pelvis frame** (:func:`estimate_pelvis`): origin at MidHip, ``y`` (superior) along the
   lab's vertical, ``z`` (right) along the hip axis (right hip minus left; the shoulder line
   when there are no hips) made horizontal, ``x = y x z`` (anterior). Trunk angles are thus
   relative to the vertical, as on an upright chair. ``"fixed"`` (default, the paper's model:
   the pelvis fixed on the chair) takes one frame per trial from the mean MidHip and the mean
   horizontal hip direction; ``"per-frame"`` builds it in every frame (standing subjects who
   walk or turn); ``"fit"`` estimates one fixed pelvis position and heading jointly with the
   postures (:func:`fit_pelvis`; marker sets without hips, such as upper-limb landmark
   sets); a :class:`~graphpose.model.geometry.Transform` gives it. From the shoulder line, the
   pelvis heading takes up the trial's mean trunk rotation.
3. **Inverse kinematics** (:func:`solve_ik`): Levenberg-Marquardt over all frames at once
   (batched 10x10 normal equations from the analytic landmark Jacobians, one damping per
   frame, iterating only on the frames not yet converged), minimising the landmark position
   residuals, plus the hand orientation where the data has it (BVH), plus ``prior_weight``
   (m per rad) times the distance to a prior posture. Joint limits are kept by an active set
   and projection onto the box. Starts: the closed-form posture from the landmark directions
   (:func:`initial_posture`) on both shoulder branches, prior at zero; then a pass with the
   prior at the previous frame's solution, started from both the frame's own and the
   previous frame's solution (the warm start from frame to frame, done for all frames at
   once). The prior only picks a solution where the data leave directions flat (the humeral
   rotation of a straight elbow, the trunk of a marker set without one).
4. **Unobserved joints**: joint centres up to the wrist cannot see the wrist DOFs (forearm
   pronation, wrist flexion and deviation): without a hand orientation or a Grasp point they
   stay at 0. :attr:`Retargeted.joint_std_deg` tells how well each joint is determined in each
   frame (its deviation for 1 cm of landmark noise); :attr:`Retargeted.observed_joints` and
   the summary list the joints whose median is at most :data:`DETERMINED_STD_DEG`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Literal, Mapping

import numpy as np

from graphpose.model.geometry import Transform, rotvec_from_rotation, skew
from graphpose.model.joints import JOINTS, LOWER, N_JOINTS, UPPER
from graphpose.model.kinematics import (
    LANDMARKS,
    SEGMENTS,
    BodyModel,
    SegmentLengths,
    forward_kinematics,
)
from graphpose.io.mocap import ModelLandmarks
from graphpose.io.session import PostureTrack

PelvisMode = Literal["fixed", "per-frame", "fit"]
PELVIS_MODES = ("fixed", "per-frame", "fit")

WRIST_JOINTS = (7, 8, 9)
"""forearm_pronation, wrist_flexion, wrist_deviation: need the hand's orientation (or Grasp)."""

# Drillis & Contini ratios of SegmentLengths.from_stature, per metre of stature.
_STATURE_RATIOS = SegmentLengths.from_stature(1.0).as_array()
_SEGMENT_ENDS = {"torso": (0, 1), "shoulder": (1, 2), "upper_arm": (2, 3), "lower_arm": (3, 4), "hand": (4, 5)}
_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class IKOptions:
    """Weights and stopping rules of the inverse kinematics."""

    hand_weight: float = 0.1
    """m per rad: 1 rad of hand orientation error costs as much as 0.1 m of position error."""
    prior_weight: float = 1e-3
    """m per rad toward the prior posture (zero, then the previous frame's solution)."""
    max_iterations: int = 100
    step_tolerance: float = 1e-9
    """rad: a frame has converged when its largest step is below this."""
    smoothing_passes: int = 1
    """Passes with the prior at the previous frame's solution (0: prior at zero only)."""

    def __post_init__(self) -> None:
        if not (self.hand_weight >= 0 and self.prior_weight > 0 and self.max_iterations >= 1
                and self.step_tolerance > 0 and self.smoothing_passes >= 0):
            raise ValueError(f"invalid IK options {self}")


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


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n


def _frame_from_lateral(lateral: np.ndarray) -> np.ndarray:
    """Pelvis rotations (..., 3, 3) with y = world up and z = the horizontal part of ``lateral``."""
    z = lateral.copy()
    z[..., 2] = 0.0
    z = _unit(z)
    y = np.broadcast_to(_UP, z.shape)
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
    unit_lateral = _unit(np.where(np.isfinite(lateral), lateral, np.nan) * [1.0, 1.0, 0.0])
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


def measured_lengths(points: ModelLandmarks) -> dict[str, dict[str, float]]:
    """Per-segment statistics of the MoCap's own distances (m): median, 5th and 95th
    percentiles and the number of frames, for the segments whose two ends the data has."""
    out = {}
    for name, (a, b) in _SEGMENT_ENDS.items():
        d = np.linalg.norm(points.points[:, b] - points.points[:, a], axis=-1)
        d = d[np.isfinite(d)]
        if len(d):
            out[name] = {"median_m": float(np.median(d)), "p5_m": float(np.percentile(d, 5)),
                         "p95_m": float(np.percentile(d, 95)), "frames": int(len(d))}
    return out


def subject_lengths(points: ModelLandmarks, given: SegmentLengths | Mapping[str, float] | None = None,
                    stature: float | None = None) -> tuple[SegmentLengths, dict[str, str]]:
    """The subject's fixed segment lengths and where each came from.

    ``given`` (all five, or a partial mapping) wins; then the MoCap's median distances; the
    rest are scaled from ``stature`` (m), or from a stature estimated as the median of the
    known lengths divided by their Drillis & Contini ratios (1.71 m if none is known).
    """
    if isinstance(given, SegmentLengths):
        return given, {name: "given" for name in SEGMENTS}
    given = dict(given or {})
    unknown = set(given) - set(SEGMENTS)
    if unknown:
        raise ValueError(f"unknown segment(s) {', '.join(sorted(unknown))}; the segments are {', '.join(SEGMENTS)}")
    measured = measured_lengths(points)
    values, sources = {}, {}
    for name in SEGMENTS:
        if name in given:
            values[name], sources[name] = float(given[name]), "given"
        elif name in measured:
            values[name] = measured[name]["median_m"]
            sources[name] = f"median of the MoCap's distances over {measured[name]['frames']} frames"
    missing = [n for n in SEGMENTS if n not in values]
    if missing:
        if stature is None:
            ratios = [values[n] / _STATURE_RATIOS[SEGMENTS.index(n)] for n in values]
            estimate = float(np.clip(np.median(ratios), 1.0, 2.5)) if ratios else 1.71
            how = (f"a stature of {estimate:.3f} m estimated from the known segments" if ratios
                   else "the default stature 1.71 m")
        else:
            estimate, how = float(stature), f"the given stature {float(stature):.3f} m"
        scaled = SegmentLengths.from_stature(estimate)
        for name in missing:
            values[name], sources[name] = getattr(scaled, name), f"scaled from {how}"
    return SegmentLengths(**values), sources


# --- the closed-form start -----------------------------------------------------------------


def _rot(axis: int, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(np.shape(angle) + (3, 3))
    j, k = (axis + 1) % 3, (axis + 2) % 3
    R[..., axis, axis] = 1.0
    R[..., j, j] = c
    R[..., k, k] = c
    R[..., j, k] = -s
    R[..., k, j] = s
    return R


def euler_angles(R: np.ndarray, axes: str) -> np.ndarray:
    """Angles (..., 3) of ``R = R_i(a) R_j(b) R_k(c)`` for a Tait-Bryan sequence such as ``"zxy"``,
    with ``b`` in [-pi/2, pi/2]."""
    i, j, k = ("xyz".index(a) for a in axes)
    eps = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    b = np.arcsin(np.clip(eps * R[..., i, k], -1.0, 1.0))
    a = np.arctan2(-eps * R[..., j, k], R[..., k, k])
    c = np.arctan2(-eps * R[..., i, j], R[..., i, i])
    return np.stack([a, b, c], axis=-1)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotations (..., 3, 3) taking unit vectors ``a`` to ``b`` (not antiparallel)."""
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)[..., None, None]
    K = skew(v)
    return np.eye(3) + K + (K @ K) / np.maximum(1.0 + c, 1e-9)


def initial_posture(targets: np.ndarray, lengths: SegmentLengths, hand: np.ndarray | None = None,
                    branch: int = 0) -> np.ndarray:
    """A closed-form posture (T, 10), rad, from landmarks (T, 6, 3) in the *pelvis* frame.

    Trunk from the MidHip-Neck direction and the Neck-RShoulder line (or, without a Neck, the
    smallest rotation bringing the model's shoulder onto the measured one); shoulder
    abduction and flexion from the upper-arm direction, humeral rotation and elbow flexion from
    the forearm direction; the wrist from ``hand`` (``R_pelvis_hand``, (T, 3, 3)) when given.
    ``branch`` 0 takes the shoulder flexion within +-90 deg, 1 the same upper-arm direction
    with flexion beyond 90 deg and abduction turned by 180 deg. Each joint group is clipped
    into its limits before the next is solved; missing landmarks give zeros.
    """
    P = np.asarray(targets, dtype=float)
    T = len(P)
    N, S, E, W = P[:, 1], P[:, 2], P[:, 3], P[:, 4]
    q = np.zeros((T, N_JOINTS))
    with np.errstate(invalid="ignore"):
        y_t = _unit(N)
        lateral = S - N
        z_t = _unit(lateral - np.sum(lateral * y_t, -1, keepdims=True) * y_t)
        R_t = np.stack([np.cross(y_t, z_t), y_t, z_t], axis=-1)
        a = np.array([0.0, lengths.torso, lengths.shoulder])
        R_between = _rotation_between(np.broadcast_to(a / np.linalg.norm(a), S.shape), _unit(S))
        use_neck = np.all(np.isfinite(R_t), axis=(-1, -2))
        use_shoulder = ~use_neck & np.all(np.isfinite(R_between), axis=(-1, -2))
        R_t = np.where(use_neck[:, None, None], R_t,
                       np.where(use_shoulder[:, None, None], R_between, np.eye(3)))
        R_t = np.nan_to_num(R_t)
        torso = euler_angles(R_t, "zxy")                 # Rz(-q1) Rx(q2) Ry(-q3)
        q[:, 0], q[:, 1], q[:, 2] = -torso[:, 0], torso[:, 1], -torso[:, 2]
        # Each next joint is solved in the frame the clipped (reachable) previous ones give.
        q[:, :3] = np.clip(np.nan_to_num(q[:, :3]), LOWER[:3], UPPER[:3])
        R_t = _rot(2, -q[:, 0]) @ _rot(0, q[:, 1]) @ _rot(1, -q[:, 2])
        # upper arm: -(R_t^T d_u) = Rx(-q4) Rz(q5) e_y
        v = -np.einsum("tji,tj->ti", R_t, _unit(E - S))
        q[:, 4] = np.arcsin(np.clip(-v[:, 0], -1.0, 1.0))
        q[:, 3] = np.arctan2(-v[:, 2], v[:, 1])
        if branch == 1:  # the same direction with flexion beyond 90 deg
            q[:, 4] = np.pi - q[:, 4]
            q[:, 3] = np.angle(np.exp(1j * (q[:, 3] + np.pi)))
        q[:, 3:5] = np.clip(np.nan_to_num(q[:, 3:5]), LOWER[3:5], UPPER[3:5])
        R_h = R_t @ _rot(0, -q[:, 3]) @ _rot(2, q[:, 4])
        # forearm: R_h^T d_f = (cos q6 sin q7, -cos q7, -sin q6 sin q7)
        d = np.einsum("tji,tj->ti", R_h, _unit(W - E))
        q[:, 6] = np.arccos(np.clip(-d[:, 1], -1.0, 1.0))
        bent = np.sin(q[:, 6]) > 0.05
        q[:, 5] = np.where(bent, np.arctan2(-d[:, 2], d[:, 0]), 0.0)
        q[:, 5:7] = np.clip(np.nan_to_num(q[:, 5:7]), LOWER[5:7], UPPER[5:7])
        if hand is not None:
            R_f = R_h @ _rot(1, q[:, 5]) @ _rot(2, q[:, 6])
            wrist = euler_angles(np.swapaxes(R_f, -1, -2) @ hand, "yxz")  # Ry(q8) Rx(q9) Rz(q10)
            q[:, 7:10] = wrist
    q = np.nan_to_num(q)
    return np.clip(q, LOWER, UPPER)


# --- residuals and the solver ----------------------------------------------------------------


def _so3_log_and_jr_inv(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation vectors ``phi = Log(R)`` (..., 3) and ``J_r^{-1}(phi)`` (..., 3, 3)."""
    phi = rotvec_from_rotation(R)
    t2 = np.sum(phi * phi, axis=-1)[..., None, None]
    safe = np.maximum(t2, 1e-8)
    theta = np.sqrt(safe)
    beta = np.where(t2 > 1e-8, 1.0 / safe - np.cos(theta / 2) / (2.0 * theta * np.sin(theta / 2)), 1.0 / 12.0)
    K = skew(phi)
    return phi, np.eye(3) + 0.5 * K + beta * (K @ K)


@dataclass(frozen=True, eq=False)
class _Problem:
    """The residuals of one batch of frames: weighted landmark errors (18), then the hand's (3)."""

    lengths: SegmentLengths
    targets: np.ndarray
    """(T, 6, 3) world, 0 where unobserved."""
    weights: np.ndarray
    """(T, 6) 1 observed, 0 not."""
    hand: np.ndarray | None
    """(T, 3, 3) ``R_world_hand``."""
    hand_weight: float
    free: np.ndarray
    """(10,) bool: the joints the solver varies."""

    def subset(self, index: np.ndarray) -> "_Problem":
        return _Problem(self.lengths, self.targets[index], self.weights[index],
                        None if self.hand is None else self.hand[index], self.hand_weight, self.free)

    def tile(self, k: int) -> "_Problem":
        return _Problem(self.lengths, np.tile(self.targets, (k, 1, 1)), np.tile(self.weights, (k, 1)),
                        None if self.hand is None else np.tile(self.hand, (k, 1, 1)), self.hand_weight, self.free)

    def residuals(self, q, R_pel, p_pel, global_jacobian: bool = False):
        """Residual (T, n), Jacobian wrt q (T, n, 10) [and wrt (pelvis position, heading) (T, n, 4)]."""
        kin = forward_kinematics(BodyModel(self.lengths, Transform.identity()), q, jacobians=True)
        L = np.einsum("tij,tlj->tli", R_pel, kin.landmarks) + p_pel[:, None, :]
        w = self.weights[..., None]
        r = [((L - self.targets) * w).reshape(len(q), -1)]
        J = [(np.einsum("tij,tljk->tlik", R_pel, kin.landmark_jacobian) * w[..., None]).reshape(len(q), -1, N_JOINTS)]
        Jg = []
        if global_jacobian:
            d_heading = np.cross(_UP, L - p_pel[:, None, :])                      # (T, 6, 3)
            G = np.concatenate([np.broadcast_to(np.eye(3), L.shape[:2] + (3, 3)), d_heading[..., None]], axis=-1)
            Jg.append((G * w[..., None]).reshape(len(q), -1, 4))
        if self.hand is not None and self.hand_weight > 0:
            R_pred = R_pel @ kin.stylus_rotation
            phi, Jr_inv = _so3_log_and_jr_inv(np.swapaxes(self.hand, -1, -2) @ R_pred)
            M = self.hand_weight * Jr_inv @ np.swapaxes(R_pred, -1, -2)             # (T, 3, 3)
            r.append(self.hand_weight * phi)
            J.append(M @ R_pel @ kin.stylus_jacobian[:, 3:6])
            if global_jacobian:
                Jg.append(np.concatenate([np.zeros((len(q), 3, 3)), (M @ _UP)[..., None]], axis=-1))
        r_all = np.concatenate(r, axis=1)
        J_all = np.concatenate(J, axis=1) * self.free
        return (r_all, J_all, np.concatenate(Jg, axis=1)) if global_jacobian else (r_all, J_all)

    def cost(self, q, R_pel, p_pel, prior, prior_weight) -> np.ndarray:
        r, _ = self.residuals(q, R_pel, p_pel)
        return np.sum(r * r, axis=1) + prior_weight ** 2 * np.sum(np.where(self.free, q - prior, 0.0) ** 2, axis=1)


def _active(q: np.ndarray, gradient: np.ndarray) -> np.ndarray:
    """Joints at a limit that the descent direction pushes further out."""
    return ((q <= LOWER + 1e-12) & (gradient > 0)) | ((q >= UPPER - 1e-12) & (gradient < 0))


def _lm(problem: _Problem, R_pel: np.ndarray, p_pel: np.ndarray, q0: np.ndarray, prior: np.ndarray,
        options: IKOptions) -> tuple[np.ndarray, np.ndarray, int]:
    """Batched projected Levenberg-Marquardt, one damping per frame, iterating only on the
    frames that have not converged."""
    rho2 = options.prior_weight ** 2
    q = np.clip(np.where(problem.free, q0, 0.0), LOWER, UPPER)
    prior = np.where(problem.free, prior, 0.0)
    T = len(q)
    lam = np.full(T, 1e-3)
    eye = np.eye(N_JOINTS)
    fixed = ~problem.free
    diagonal = np.arange(N_JOINTS)

    def cost(r, q_, index):
        return np.sum(r * r, axis=1) + rho2 * np.sum((q_ - prior[index]) ** 2, axis=1)

    r, J = problem.residuals(q, R_pel, p_pel)
    c = cost(r, q, np.arange(T))
    converged = np.zeros(T, dtype=bool)
    iteration = 0
    for iteration in range(1, options.max_iterations + 1):
        i = np.flatnonzero(~converged)
        qi, ri, Ji = q[i], r[i], J[i]
        g = np.einsum("tni,tn->ti", Ji, ri) + rho2 * (qi - prior[i])
        A = np.einsum("tni,tnj->tij", Ji, Ji) + rho2 * eye
        blocked = _active(qi, g) | fixed
        A = np.where(blocked[:, :, None] | blocked[:, None, :], 0.0, A)
        A[:, diagonal, diagonal] *= 1.0 + lam[i, None]
        A[:, diagonal, diagonal] += lam[i, None] * 1e-6 + blocked
        step = -np.linalg.solve(A, np.where(blocked, 0.0, g)[..., None])[..., 0]
        q_new = np.clip(qi + step, LOWER, UPPER)
        r_new, J_new = problem.subset(i).residuals(q_new, R_pel[i], p_pel[i])
        c_new = cost(r_new, q_new, i)
        better = c_new <= c[i]
        moved = np.max(np.abs(q_new - qi), axis=1)
        stalled = better & ((moved < options.step_tolerance) | (c[i] - c_new <= 1e-14 * c[i] + 1e-20))
        accepted = i[better]
        q[accepted], r[accepted], J[accepted], c[accepted] = q_new[better], r_new[better], J_new[better], c_new[better]
        lam[i] = np.where(better, np.maximum(lam[i] / 3.0, 1e-9), lam[i] * 5.0)
        converged[i[stalled]] = True
        converged[i[~better & (lam[i] > 1e8)]] = True  # no descent left: a (local) minimum
        if np.all(converged):
            break
    return q, converged, iteration


def _best_of(problem: _Problem, R_pel: np.ndarray, p_pel: np.ndarray, starts: list[np.ndarray],
             prior: np.ndarray, options: IKOptions) -> tuple[np.ndarray, np.ndarray, int]:
    """Solve from several starts at once (one batch) and keep each frame's cheapest solution."""
    k, T = len(starts), len(starts[0])
    tiled = problem.tile(k)
    R, p, prior_k = np.tile(R_pel, (k, 1, 1)), np.tile(p_pel, (k, 1)), np.tile(prior, (k, 1))
    q, converged, iterations = _lm(tiled, R, p, np.concatenate(starts), prior_k, options)
    cost = tiled.cost(q, R, p, prior_k, options.prior_weight)
    pick = np.argmin(cost.reshape(k, T), axis=0) * T + np.arange(T)
    return q[pick], converged[pick], iterations


def _free_joints(has_hand: bool, has_grasp: bool) -> np.ndarray:
    """(10,) the joints a fit varies: the wrist's only when the hand orientation or the Grasp
    point is measured (joint centres up to the wrist cannot see them)."""
    free = np.ones(N_JOINTS, dtype=bool)
    if not (has_hand or has_grasp):
        free[list(WRIST_JOINTS)] = False
    return free


def _pelvis_arrays(pelvis: Transform | tuple[np.ndarray, np.ndarray], T: int) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(pelvis, Transform):
        return np.broadcast_to(pelvis.rotation, (T, 3, 3)).copy(), np.broadcast_to(pelvis.translation, (T, 3)).copy()
    R, p = (np.asarray(a, dtype=float) for a in pelvis)
    return np.broadcast_to(R, (T, 3, 3)).copy(), np.broadcast_to(p, (T, 3)).copy()


def solve_ik(lengths: SegmentLengths, targets: np.ndarray, pelvis: Transform | tuple[np.ndarray, np.ndarray], *,
             hand: np.ndarray | None = None, free: np.ndarray | None = None,
             options: IKOptions = IKOptions()) -> tuple[np.ndarray, np.ndarray, int]:
    """Postures (T, 10) fitting world landmarks ``targets`` (T, 6, 3; NaN = unobserved).

    ``pelvis``: ``T_world_pelvis``, one Transform or per-frame (rotations (T, 3, 3),
    translations (T, 3)). ``hand``: ``R_world_hand`` (T, 3, 3) to fit too. ``free``: (10,)
    joints to vary (default: all but the wrist when there is neither ``hand`` nor a Grasp
    target); the others stay 0.
    Starts from both closed-form branches, then one pass per ``options.smoothing_passes``
    with the prior at the previous frame's solution. Returns the postures, the per-frame
    convergence flags and the number of iterations (all passes).
    """
    targets = np.asarray(targets, dtype=float)
    T = len(targets)
    observed = np.all(np.isfinite(targets), axis=-1)
    if free is None:
        free = _free_joints(hand is not None, bool(observed[:, 5].any()))
    R_pel, p_pel = _pelvis_arrays(pelvis, T)
    problem = _Problem(lengths, np.where(observed[..., None], targets, 0.0), observed.astype(float),
                       None if hand is None else np.asarray(hand, dtype=float), options.hand_weight,
                       np.asarray(free, dtype=bool))
    local = np.einsum("tji,tlj->tli", R_pel, targets - p_pel[:, None, :])
    hand_local = None if hand is None else np.swapaxes(R_pel, -1, -2) @ hand
    starts = [initial_posture(local, lengths, hand_local, branch) for branch in (0, 1)]
    q, converged, iterations = _best_of(problem, R_pel, p_pel, starts, np.zeros_like(starts[0]), options)
    for _ in range(options.smoothing_passes):
        previous = np.concatenate([q[:1], q[:-1]])
        q, converged, n = _best_of(problem, R_pel, p_pel, [q, previous], previous, options)
        iterations += n
    return q, converged, iterations


def _heading_rotation(heading: float) -> np.ndarray:
    """Pelvis rotation facing ``heading`` (rad about the world vertical from +x), y up."""
    return _rot(2, np.array(heading)) @ np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _fit_pelvis(problem: _Problem, q0: np.ndarray, p0: np.ndarray, heading0: float,
                options: IKOptions, iterations: int, fit_heading: bool = True
                ) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Joint LM over the postures and one pelvis (position, heading): Schur complement on the
    4 global unknowns, one damping for all. Returns q, p, heading and the final cost."""
    rho2 = options.prior_weight ** 2
    T = len(q0)
    q, p, heading = q0.copy(), p0.astype(float).copy(), float(heading0)
    eye = np.eye(N_JOINTS)
    diagonal = np.arange(N_JOINTS)
    keep_heading = np.diag([0.0, 0.0, 0.0, 0.0 if fit_heading else 1.0])

    def evaluate(q_, p_, h_):
        R = np.broadcast_to(_heading_rotation(h_), (T, 3, 3))
        r, J, G = problem.residuals(q_, R, np.broadcast_to(p_, (T, 3)), global_jacobian=True)
        if not fit_heading:
            G = G * [1.0, 1.0, 1.0, 0.0]
        return r, J, G, float(np.sum(r * r) + rho2 * np.sum(np.where(problem.free, q_, 0.0) ** 2))

    r, J, G, c = evaluate(q, p, heading)
    lam = 1e-3
    for _ in range(iterations):
        g = np.einsum("tni,tn->ti", J, r) + rho2 * q
        gg = np.einsum("tnk,tn->k", G, r)
        A = np.einsum("tni,tnj->tij", J, J) + rho2 * eye
        blocked = _active(q, g) | ~problem.free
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
        q_new = np.clip(q + d_q, LOWER, UPPER)
        p_new, h_new = p + d_global[:3], heading + d_global[3]
        r_new, J_new, G_new, c_new = evaluate(q_new, p_new, h_new)
        if c_new <= c:
            small = max(np.max(np.abs(q_new - q)), np.max(np.abs(d_global))) < options.step_tolerance
            small |= c - c_new <= 1e-14 * c
            q, p, heading, r, J, G, c = q_new, p_new, h_new, r_new, J_new, G_new, c_new
            lam = max(lam / 3.0, 1e-9)
            if small:
                break
        else:
            lam *= 5.0
            if lam > 1e8:
                break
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
    free = _free_joints(points.hand_rotation is not None, bool(observed[:, 5].any()))
    hand = None if points.hand_rotation is None else np.asarray(points.hand_rotation)[valid]
    problem = _Problem(lengths, np.where(observed[..., None], points.points, 0.0)[valid],
                       observed[valid].astype(float), hand, options.hand_weight, free)
    S = problem.targets[:, 2]
    sub = np.unique(np.linspace(0, len(S) - 1, min(len(S), 60)).round().astype(int))
    sub_problem = problem.subset(sub)
    fit_heading = facing_deg is None
    headings = np.deg2rad(np.arange(0.0, 360.0, 45.0) if fit_heading else [float(facing_deg)])

    def start(prob: _Problem, R: np.ndarray, p0: np.ndarray) -> np.ndarray:
        local = np.einsum("ji,tlj->tli", R, np.where(prob.weights[..., None] > 0, prob.targets, np.nan) - p0)
        return initial_posture(local, lengths, None if prob.hand is None else R.T @ prob.hand)

    best = None
    for heading in headings:
        R = _heading_rotation(heading)
        for lean in np.deg2rad([0.0, 40.0, 75.0]):
            p0 = np.mean(S[sub], axis=0) - R @ _rot(2, np.array(-lean)) @ np.array([0.0, lengths.torso, lengths.shoulder])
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
        q0, _, _ = solve_ik(lengths, targets, Transform(_heading_rotation(heading), p), hand=hand, free=free,
                            options=branches)
        _, p, heading, cost = _fit_pelvis(problem, q0, p, heading, options, 50, fit_heading)
        if cost > previous * 0.99:
            break
        previous = cost
    R = _heading_rotation(heading)
    return PelvisFrames("fit", np.broadcast_to(R, (T, 3, 3)).copy(), np.broadcast_to(p, (T, 3)).copy(),
                        f"fixed over the trial, fitted with the postures: y vertical, "
                        f"facing {np.rad2deg(heading) % 360:.1f} deg from world +x "
                        f"({'fitted' if fit_heading else 'given'}), MidHip at {np.round(p, 4).tolist()} m")


# --- the whole re-targeting ----------------------------------------------------------------


DETERMINED_STD_DEG = 20.0
"""A joint counts as determined by the data when its median :attr:`Retargeted.joint_std_deg`
(deviation for 1 cm of landmark noise) is at most this."""


@dataclass(frozen=True, eq=False)
class Retargeted:
    """Reference postures re-targeted from motion capture, with the fit residuals."""

    t: np.ndarray
    """(T,) s, every frame of the source."""
    frame: np.ndarray
    """(T,) the source's frame numbers."""
    q: np.ndarray
    """(T, 10) rad; NaN in frames that could not be fitted (see :attr:`valid`)."""
    valid: np.ndarray
    """(T,) the frame has RShoulder, RElbow and RWrist, so it was fitted."""
    free_joints: tuple[bool, ...]
    """Per joint: varied by the fit (the wrist DOFs only with a hand orientation or a Grasp
    point; else kept at 0)."""
    joint_std_deg: np.ndarray
    """(T, 10) deviation of each joint for 1 cm of noise on every observed landmark coordinate
    (and 0.1 rad on the hand orientation), deg, from the Gauss-Newton information at the
    solution; large = poorly determined (a straight elbow, arm at 90 deg flexion, no trunk
    markers); NaN for joints kept at 0."""
    landmark_residual: np.ndarray
    """(T, 6) distance model - MoCap per landmark, m; NaN where the MoCap lacks it."""
    rms: np.ndarray
    """(T,) RMS of those distances over the observed landmarks, m (MidHip left out when the
    pelvis is placed on it in every frame, where it is 0 by construction)."""
    hand_residual_deg: np.ndarray | None
    """(T,) hand orientation error, deg, when the data has the hand's orientation."""
    lengths: SegmentLengths
    length_sources: Mapping[str, str]
    measured_lengths: Mapping[str, Mapping[str, float]]
    """The MoCap's own per-frame distances (which vary; the model's do not)."""
    pelvis: PelvisFrames
    landmark_sources: Mapping[str, str]
    converged: np.ndarray
    """(T,) the solver stopped at a minimum (step or cost change below tolerance)."""
    iterations: int
    seconds: float
    """Wall time of the whole re-targeting (pelvis, lengths, inverse kinematics), s."""
    source: str = ""
    notes: tuple[str, ...] = ()

    @property
    def observed_joints(self) -> tuple[bool, ...]:
        """Per joint: varied by the fit and determined by the data (median deviation at most
        :data:`DETERMINED_STD_DEG` per cm of landmark noise)."""
        std = self.joint_std_deg[self.valid]
        return tuple(bool(free and len(std) and np.nanmedian(std[:, j]) <= DETERMINED_STD_DEG)
                     for j, free in enumerate(self.free_joints))

    @property
    def track(self) -> PostureTrack:
        """The fitted frames as a posture track."""
        return PostureTrack(self.t[self.valid], self.q[self.valid])

    def summary(self) -> dict:
        """Plain data for a JSON report."""
        valid = self.valid

        def stats(x):
            x = x[np.isfinite(x)]
            if not len(x):
                return None
            return {"median_m": float(np.median(x)), "p95_m": float(np.percentile(x, 95)),
                    "max_m": float(np.max(x)), "mean_m": float(np.mean(x))}
        std = self.joint_std_deg[valid]
        observed = self.observed_joints
        transform = self.pelvis.transform
        return {
            "source": self.source,
            "frames": int(len(self.t)), "fitted_frames": int(valid.sum()),
            "rms_residual": stats(self.rms[valid]),
            "landmark_residual": {name: stats(self.landmark_residual[valid, k]) for k, name in enumerate(LANDMARKS)
                                  if np.any(np.isfinite(self.landmark_residual[valid, k]))},
            "hand_residual_deg": None if self.hand_residual_deg is None else
            {"median": float(np.median(self.hand_residual_deg[valid])),
             "p95": float(np.percentile(self.hand_residual_deg[valid], 95))},
            "observed_joints": [j.name for j, o in zip(JOINTS, observed) if o],
            "not_observed_joints": [j.name for j, o in zip(JOINTS, observed) if not o],
            "kept_at_zero_joints": [j.name for j, f in zip(JOINTS, self.free_joints) if not f],
            "joint_std_deg_per_cm_median": {j.name: (float(np.nanmedian(std[:, j.index])) if f and len(std) else None)
                                            for j, f in zip(JOINTS, self.free_joints)},
            "segment_lengths_m": {name: getattr(self.lengths, name) for name in SEGMENTS},
            "segment_length_sources": dict(self.length_sources),
            "mocap_segment_lengths": {k: dict(v) for k, v in self.measured_lengths.items()},
            "pelvis": {"mode": self.pelvis.mode, "description": self.pelvis.description,
                       **({"T_world_pelvis": {"rotation": transform.rotation.tolist(),
                                              "translation_m": transform.translation.tolist()}}
                          if transform is not None else {})},
            "landmark_sources": dict(self.landmark_sources),
            "converged_fraction": float(np.mean(self.converged[valid])) if valid.any() else 0.0,
            "iterations": self.iterations,
            "seconds": self.seconds,
            "ms_per_frame": 1e3 * self.seconds / max(int(valid.sum()), 1),
            "notes": list(self.notes),
        }


def _information_std(J: np.ndarray, free: np.ndarray, prior_weight: float) -> np.ndarray:
    """(T, 10) deviation, deg, for 1 cm noise per residual entry (J already weighted)."""
    sigma = 0.01
    A = np.einsum("tni,tnj->tij", J, J) / sigma ** 2
    A[:, ~free, :] = 0.0
    A[:, :, ~free] = 0.0
    A = A + np.diag(np.where(free, (prior_weight / sigma) ** 2, 1.0))
    std = np.rad2deg(np.sqrt(np.maximum(np.einsum("tii->ti", np.linalg.inv(A)), 0.0)))
    std[:, ~free] = np.nan
    return std


def retarget(points: ModelLandmarks, lengths: SegmentLengths | Mapping[str, float] | None = None, *,
             stature: float | None = None, pelvis: PelvisMode | Transform = "fixed",
             facing_deg: float | None = None, options: IKOptions = IKOptions()) -> Retargeted:
    """Re-target motion-capture landmarks onto the model (see the module docstring).

    ``lengths``: the subject's (all, or some by name; the rest measured or scaled, see
    :func:`subject_lengths`). ``pelvis``: ``"fixed"``, ``"per-frame"``, ``"fit"`` (then
    ``facing_deg`` may give the heading) or ``T_world_pelvis``.

    Raises:
        ValueError: an unknown pelvis mode, a pelvis the data cannot give (no MidHip for
            ``"fixed"``/``"per-frame"``), or no frame with RShoulder, RElbow and RWrist.
    """
    started = time.perf_counter()
    T = len(points.t)
    observed = points.observed()
    valid = observed[:, 2] & observed[:, 3] & observed[:, 4]
    if not valid.any():
        raise ValueError(f"{points.source}: no frame has RShoulder, RElbow and RWrist together")
    body_lengths, length_sources = subject_lengths(points, lengths, stature)
    notes = list(points.notes)
    hand = points.hand_rotation
    if hand is None and not observed[:, 5].any():
        notes.append("no hand orientation or Grasp point in the data: forearm_pronation, wrist_flexion and "
                     "wrist_deviation are not observed (kept at 0)")
    if isinstance(pelvis, Transform):
        frames = PelvisFrames("given", *_pelvis_arrays(pelvis, T), "given T_world_pelvis")
    elif pelvis in ("fixed", "per-frame"):
        frames = estimate_pelvis(points, pelvis)
    elif pelvis == "fit":
        frames = fit_pelvis(points, body_lengths, facing_deg=facing_deg, options=options)
        notes.append("pelvis fitted with the postures: the trunk angles rest on the shoulder's path and the "
                     "prior, not on a measured trunk")
    else:
        raise ValueError(f"pelvis must be one of {', '.join(PELVIS_MODES)} or a Transform, got {pelvis!r}")
    if frames.mode == "fixed":
        spread = np.nanmedian(np.linalg.norm(points.points[:, 0] - frames.translation, axis=-1))
        if spread > 0.05:
            notes.append(f"MidHip is {100 * spread:.0f} cm (median) from the fixed pelvis: a standing or "
                         "walking subject? the pelvis mode 'per-frame' follows it")
    if not observed[:, 1].any():
        notes.append("no Neck in the data: the trunk orientation is not measured")
    else:
        trunk = points.points[:, 1] - points.points[:, 0]
        upright = np.nanmedian(trunk[:, 2] / np.linalg.norm(trunk, axis=-1)) if observed[:, :2].all(1).any() else 1.0
        if upright < 0.3:
            notes.append(f"the trunk (MidHip to Neck) is {np.rad2deg(np.arccos(np.clip(upright, -1, 1))):.0f} deg "
                         "from the vertical (median): is the file's vertical axis (up) right?")

    free = _free_joints(hand is not None, bool(observed[:, 5].any()))
    R_pel, p_pel = frames.rotation[valid], frames.translation[valid]
    hand_valid = None if hand is None else np.asarray(hand)[valid]
    q, converged, iterations = solve_ik(body_lengths, points.points[valid], (R_pel, p_pel), hand=hand_valid,
                                        free=free, options=options)

    problem = _Problem(body_lengths, np.where(observed[valid][..., None], points.points[valid], 0.0),
                       observed[valid].astype(float), hand_valid, options.hand_weight, free)
    r, J = problem.residuals(q, R_pel, p_pel)
    out_q = np.full((T, N_JOINTS), np.nan)
    out_q[valid] = q
    residual = np.full((T, 6), np.nan)
    residual[valid] = np.where(observed[valid], np.linalg.norm(r[:, :18].reshape(-1, 6, 3), axis=-1), np.nan)
    in_rms = residual[valid].copy()
    if frames.mode == "per-frame":
        in_rms[:, 0] = np.nan  # the pelvis sits on MidHip: 0 by construction
    rms = np.full(T, np.nan)
    rms[valid] = np.sqrt(np.nanmean(in_rms ** 2, axis=1))
    hand_deg = None
    if hand is not None:
        hand_deg = np.full(T, np.nan)
        hand_deg[valid] = np.rad2deg(np.linalg.norm(r[:, 18:21], axis=1) / options.hand_weight)
    std = np.full((T, N_JOINTS), np.nan)
    std[valid] = _information_std(J, free, options.prior_weight)
    all_converged = np.zeros(T, dtype=bool)
    all_converged[valid] = converged
    if (~valid).any():
        notes.append(f"{int((~valid).sum())} frames lack RShoulder, RElbow or RWrist and were not fitted")
    return Retargeted(
        np.asarray(points.t), np.asarray(points.frame), out_q, valid, tuple(bool(f) for f in free), std,
        residual, rms, hand_deg, body_lengths, length_sources, measured_lengths(points), frames,
        dict(points.sources), all_converged, iterations, time.perf_counter() - started, points.source,
        tuple(notes))


__all__ = [
    "PELVIS_MODES", "WRIST_JOINTS", "DETERMINED_STD_DEG", "IKOptions", "PelvisFrames", "estimate_pelvis",
    "fit_pelvis", "measured_lengths", "subject_lengths", "euler_angles", "initial_posture", "solve_ik",
    "Retargeted", "retarget",
]

"""The two depth branches of a monocular arm, for camera-only estimates.

One camera sees each arm segment's direction only up to a reflection in depth: the elbow may lie
at either intersection of its viewing ray with the sphere of the upper arm's length about the
shoulder, and the wrist likewise about the elbow. An estimate that fits the images equally well on
the other branch is not known to be right, and its spread must say so. :func:`mirrored_start`
builds the other branch of a trajectory (the elbow and wrist moved to their rays' other
intersections, the posture refitted by inverse kinematics), the smoother is run from it, and
:func:`choose_branch` keeps the better fit; when the two fits differ by less than the cost's
own sampling spread, the reported deviations are widened to hold the other branch too.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from graphpose.calibrate.retarget.ik import solve_ik  # the posture from landmarks: re-targeting's IK
from graphpose.model.estimate import Estimate
from graphpose.model.kinematics import LANDMARKS, forward_kinematics

SPREAD_SIGMAS = 2.0
"""The branches are told apart when their costs differ by more than this many standard
deviations of the cost itself (a chi-square cost of ``n`` rows, scaled to its observed level)."""


def _ray_sphere(camera_centre: np.ndarray, point: np.ndarray, centre: np.ndarray, radius: float):
    """Per frame, the unit ray from the camera through ``point``, the depth along it of the foot
    of ``centre`` and the half-chord where the ray meets the sphere (NaN where it misses)."""
    d = point - camera_centre
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    foot = np.sum(d * (centre - camera_centre), axis=-1, keepdims=True)
    disc = foot**2 - (np.sum((centre - camera_centre) ** 2, axis=-1, keepdims=True) - radius**2)
    return d, foot, np.sqrt(np.where(disc > 0, disc, np.nan))


def _flipped(camera_centre: np.ndarray, point: np.ndarray, old_centre: np.ndarray, new_centre: np.ndarray,
             radius: float, flip: bool = True) -> np.ndarray:
    """``point`` (at ``radius`` from ``old_centre``) moved along its ray to ``radius`` from
    ``new_centre``, on the other side in depth (``flip``: nearer the camera than the new centre's
    foot where it was farther than the old one's, and the reverse) or on the same side. Where the
    ray misses the sphere, its nearest point to the new centre: moving the elbow can put the
    wrist out of the forearm's reach, and inverse kinematics then fits the start as near as it
    goes."""
    d, old_foot, _ = _ray_sphere(camera_centre, point, old_centre, radius)
    _, new_foot, half = _ray_sphere(camera_centre, point, new_centre, radius)
    side = np.sign(np.sum(d * (point - camera_centre), axis=-1, keepdims=True) - old_foot)
    depth = new_foot + (-side if flip else side) * np.nan_to_num(half)
    return camera_centre + depth * d


BRANCHES = ((True, True), (True, False), (False, True))
"""The other branches of an arm, as (upper arm flipped, forearm flipped) in depth."""


def mirrored_landmarks(estimate: Estimate, body, camera, elbow: bool = True, wrist: bool = True) -> np.ndarray:
    """(T, 6, 3) world landmarks of ``estimate`` with the upper arm (``elbow``) and the forearm
    (``wrist``) flipped in depth about their proximal joints, the grasp point moved with the
    wrist."""
    points = forward_kinematics(body, estimate.q).landmarks.copy()
    T_world_camera = camera.T_camera_world.inverse()
    centre = np.broadcast_to(T_world_camera.translation, points[:, 0].shape)
    i_s, i_e, i_w, i_g = (LANDMARKS.index(n) for n in ("RShoulder", "RElbow", "RWrist", "Grasp"))
    lengths = body.lengths
    e = _flipped(centre, points[:, i_e], points[:, i_s], points[:, i_s], lengths.upper_arm) if elbow \
        else points[:, i_e]
    w = _flipped(centre, points[:, i_w], points[:, i_e], e, lengths.lower_arm, flip=wrist)
    points[:, i_g] = w + (points[:, i_g] - points[:, i_w])
    points[:, i_e], points[:, i_w] = e, w
    return points


def mirrored_start(estimate: Estimate, body, camera, elbow: bool = True, wrist: bool = True) -> Estimate:
    """Another branch of ``estimate`` as a start: postures fitted to :func:`mirrored_landmarks`
    by the re-targeting's inverse kinematics (the trunk kept where it was)."""
    targets = mirrored_landmarks(estimate, body, camera, elbow, wrist)
    targets[:, LANDMARKS.index("MidHip")] = np.nan
    q, _, _ = solve_ik(body.lengths, targets, body.T_world_pelvis, free=np.ones(len(estimate.q[0]), dtype=bool))
    qdot = np.gradient(q, estimate.t, axis=0) if len(estimate.t) > 1 else np.zeros_like(q)
    return Estimate(estimate.t, q, qdot, None, None, "mirrored " + (estimate.backend or "start"), estimate.mode)


def choose_branch(first: Estimate, *others: Estimate, rows: int) -> Estimate:
    """The lowest-cost of smoothed estimates of one session (``diagnostics["final_cost"]``), its
    deviations widened to hold every other whose cost the data cannot tell from it (a cost
    difference under :data:`SPREAD_SIGMAS` sampling deviations of a cost of ``rows`` rows).
    ``diagnostics["depth_branches"]`` says what was compared and decided."""
    ranked = sorted((first, *others), key=lambda e: e.diagnostics["final_cost"])
    best, rest = ranked[0], ranked[1:]
    c_best = best.diagnostics["final_cost"]
    spread = SPREAD_SIGMAS * np.sqrt(2.0 * max(rows, 1)) * max(c_best / max(rows, 1), 1.0)
    tied = [e for e in rest if e.diagnostics["final_cost"] - c_best < spread]
    q_std = best.q_std
    widest = np.zeros_like(best.q)
    for other in tied:
        difference = np.abs(best.q - np.array([np.interp(best.t, other.t, other.q[:, j])
                                               for j in range(best.q.shape[1])]).T)
        widest = np.maximum(widest, difference)
    if tied:
        base = np.zeros_like(best.q) if q_std is None else q_std
        q_std = np.sqrt(base**2 + widest**2)
    report = {"costs": [e.diagnostics["final_cost"] for e in ranked], "cost_spread": float(spread),
              "ambiguous": bool(tied), "tied": len(tied), "chosen": best.diagnostics.get("initialiser", ""),
              "joint_difference_deg_median": np.rad2deg(np.median(widest, axis=0)).tolist()}
    diagnostics = dict(best.diagnostics, depth_branches=report)
    return replace(best, q_std=q_std, diagnostics=diagnostics)


MIRROR_REACH_M = 0.02
"""A mirrored posture counts where inverse kinematics puts its elbow and wrist within this of
their mirrored positions (elsewhere the joint limits or the segment lengths rule the mirror out)."""


def with_mirror_spread(estimate: Estimate, body, camera, mirrors: list[Estimate] | None = None) -> Estimate:
    """``estimate`` (camera alone) with deviations that hold its arm's depth mirrors too.

    One camera sees the elbow and the wrist only along their rays: each segment's mirror in
    depth projects onto the same pixels, so only the joint limits, the motion prior and the
    model's rigid body tell the branches apart, and on real bodies the smoother's pick is
    wrong often enough (an arm mirrored 0.2 m off, reported to a few degrees). So wherever a
    mirror is kinematically possible (:data:`MIRROR_REACH_M`), the joints' deviations grow to
    the distance from it, for every branch of :data:`BRANCHES`: ``q_std = sqrt(q_std^2 + d^2)``
    with ``d`` the largest difference. The point estimate stays the best fit. ``mirrors``: the
    :func:`mirrored_start` of ``estimate`` for each of :data:`BRANCHES` in order, when already
    computed (their inverse kinematics is the cost here).
    ``diagnostics["depth_branches"]["mirror_frames"]`` is the share of frames widened."""
    widest = np.zeros_like(estimate.q)
    reached_any = np.zeros(len(estimate.t), dtype=bool)
    i_e, i_w = LANDMARKS.index("RElbow"), LANDMARKS.index("RWrist")
    for k, (elbow, wrist) in enumerate(BRANCHES):
        targets = mirrored_landmarks(estimate, body, camera, elbow, wrist)
        mirror = mirrored_start(estimate, body, camera, elbow, wrist) if mirrors is None else mirrors[k]
        reached = forward_kinematics(body, mirror.q).landmarks
        miss = np.maximum(np.linalg.norm(reached[:, i_e] - targets[:, i_e], axis=1),
                          np.linalg.norm(reached[:, i_w] - targets[:, i_w], axis=1))
        ok = miss < MIRROR_REACH_M
        reached_any |= ok
        widest = np.maximum(widest, np.where(ok[:, None], np.abs(mirror.q - estimate.q), 0.0))
    base = np.zeros_like(estimate.q) if estimate.q_std is None else estimate.q_std
    report = dict(estimate.diagnostics.get("depth_branches", {}), mirror_frames=float(np.mean(reached_any)))
    return replace(estimate, q_std=np.sqrt(base**2 + widest**2),
                   diagnostics=dict(estimate.diagnostics, depth_branches=report))

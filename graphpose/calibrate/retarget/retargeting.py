"""The whole re-targeting: lengths, pelvis, inverse kinematics, residuals and how well each joint
is determined."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from graphpose.calibrate.retarget.ik import IKOptions, IKProblem, joints_to_fit, pelvis_arrays, solve_ik
from graphpose.calibrate.retarget.lengths import measured_lengths, subject_lengths
from graphpose.calibrate.retarget.pelvis import (
    PELVIS_MODES,
    PelvisFrames,
    PelvisMode,
    estimate_pelvis,
    fit_pelvis,
)
from graphpose.io.mocap import ModelLandmarks
from graphpose.io.session import PostureTrack
from graphpose.model.geometry import Transform
from graphpose.model.joints import JOINTS, N_JOINTS
from graphpose.model.kinematics import LANDMARKS, SEGMENTS, SegmentLengths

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
        frames = PelvisFrames("given", *pelvis_arrays(pelvis, T), "given T_world_pelvis")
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

    free = joints_to_fit(hand is not None, bool(observed[:, 5].any()))
    R_pel, p_pel = frames.rotation[valid], frames.translation[valid]
    hand_valid = None if hand is None else np.asarray(hand)[valid]
    q, converged, iterations = solve_ik(body_lengths, points.points[valid], (R_pel, p_pel), hand=hand_valid,
                                        free=free, options=options)

    problem = IKProblem(body_lengths, np.where(observed[valid][..., None], points.points[valid], 0.0),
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

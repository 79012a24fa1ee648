"""From a 10-DOF posture to the worksheet's measurements (see graphpose.ergonomics)."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from graphpose.ergonomics.worksheet import (
    RulaProfile,
    RulaThresholds,
    WorksheetInput,
    WorksheetScores,
    worksheet,
)
from graphpose.model.kinematics import BodyModel, ChainFrames, frames_numpy
from graphpose.model.ops import (
    NUMPY,
    Ops,
    Vec3,
    columns_from_array,
    cross,
    dot,
    matTvec,
    scale,
    sub,
)

# --------------------------------------------------------------------------- the mapping

MEASUREMENT_COLUMNS: tuple[str, ...] = (
    "upper_arm_flexion_deg", "upper_arm_extension_deg", "upper_arm_abduction_deg", "elbow_flexion_deg",
    "wrist_midline_m", "forearm_out_deg", "wrist_flexion_deg", "wrist_deviation_deg",
    "forearm_twist_deg", "trunk_flexion_deg", "trunk_side_bend_deg", "trunk_twist_deg",
)
"""The measured quantities, in :class:`Measurements` order (the columns of ``rula_measurements.csv``)."""


class Measurements(NamedTuple):
    """What the mapping measures on the posture (each of the batch shape); see the module docstring."""

    upper_arm_flexion_deg: Any
    """Elevation of the humerus from the trunk's downward axis, its part in front of the trunk's
    frontal plane (0-180: flexion, abduction, or both)."""
    upper_arm_extension_deg: Any
    """Elevation of the humerus behind the trunk's frontal plane (>= 0)."""
    upper_arm_abduction_deg: Any
    """Elevation of the humerus out of the trunk's sagittal plane, + lateral."""
    elbow_flexion_deg: Any
    wrist_midline_m: Any
    """Signed distance of the wrist from the thorax's midsagittal plane, + toward the right side."""
    forearm_out_deg: Any
    """Swing of the forearm out of the upper arm's plane (the plane through the humerus nearest the
    sagittal), + lateral."""
    wrist_flexion_deg: Any
    wrist_deviation_deg: Any
    forearm_twist_deg: Any
    trunk_flexion_deg: Any
    trunk_side_bend_deg: Any
    trunk_twist_deg: Any


_DEG = 180.0 / np.pi
_L = {name: i for i, name in enumerate(("MidHip", "Neck", "RShoulder", "RElbow", "RWrist", "Grasp"))}


def _unit(ops: Ops, v: Vec3) -> Vec3:
    return scale(1.0 / ops.sqrt(dot(v, v)), v)


def _in(frame: tuple[Vec3, Vec3, Vec3], v: Vec3) -> Vec3:
    """Coordinates of world vector ``v`` in the frame given by its three world axes."""
    return (dot(frame[0], v), dot(frame[1], v), dot(frame[2], v))


def measurement_values(ops: Ops, frames: ChainFrames, R_world_pelvis: tuple) -> Measurements:
    """The measurements on scalars of any namespace (angles in degrees, distances in metres).

    ``frames`` is the walked chain (:func:`graphpose.model.kinematics.evaluate_chain`), and
    ``R_world_pelvis`` the pelvis frame's rotation as columns.
    """
    p = frames.landmarks
    mid_hip, neck, shoulder, elbow, wrist, grasp = (p[_L[n]] for n in _L)
    y_t = _unit(ops, sub(neck, mid_hip))
    z_t = _unit(ops, sub(shoulder, neck))
    x_t = cross(y_t, z_t)
    thorax = (x_t, y_t, z_t)

    u = _unit(ops, sub(elbow, shoulder))
    ux, uy, uz = _in(thorax, u)
    front = ops.fmax(ux, 0.0)
    flexion = ops.atan2(ops.sqrt(front * front + uz * uz), -uy) * _DEG
    extension = ops.atan2(ops.fmax(-ux, 0.0), ops.sqrt(uy * uy + uz * uz)) * _DEG
    abduction = ops.atan2(uz, ops.sqrt(ux * ux + uy * uy)) * _DEG

    f = _unit(ops, sub(wrist, elbow))
    z_elbow = frames.axes[6]
    elbow_flexion = ops.atan2(dot(cross(u, f), z_elbow), dot(u, f)) * _DEG
    midline = dot(sub(wrist, mid_hip), z_t)
    # the upper arm's plane: through the humerus, its normal the trunk's lateral axis made
    # orthogonal to the humerus (undefined for a humerus along that axis: the frontal-plane limit)
    n_raw = sub(z_t, scale(dot(z_t, u), u))
    nn = dot(n_raw, n_raw)
    n_unit = scale(1.0 / ops.sqrt(ops.fmax(nn, 1e-24)), n_raw)
    n = tuple(ops.where(nn > 1e-12, a, b) for a, b in zip(n_unit, y_t))
    out_of_plane = dot(f, n)
    forearm_out = ops.atan2(out_of_plane, ops.sqrt(ops.fmax(1.0 - out_of_plane * out_of_plane, 0.0))) * _DEG

    x_f = frames.axes[8]
    y_f = scale(-1.0, f)
    z_f = cross(x_f, y_f)
    hx, hy, hz = _in((x_f, y_f, z_f), _unit(ops, sub(grasp, wrist)))
    wrist_flexion = ops.atan2(-hz, -hy) * _DEG
    wrist_deviation = ops.atan2(hx, ops.sqrt(hy * hy + hz * hz)) * _DEG
    twist = ops.atan2(dot(cross(z_elbow, z_f), y_f), dot(z_elbow, z_f)) * _DEG

    xp, yp, zp = (matTvec(R_world_pelvis, axis) for axis in thorax)
    trunk_flexion = ops.atan2(yp[0], yp[1]) * _DEG
    trunk_side = ops.atan2(yp[2], ops.sqrt(yp[0] * yp[0] + yp[1] * yp[1])) * _DEG
    trunk_twist = ops.atan2(xp[2], zp[2]) * _DEG
    return Measurements(flexion, extension, abduction, elbow_flexion, midline, forearm_out, wrist_flexion,
                        wrist_deviation, twist, trunk_flexion, trunk_side, trunk_twist)


def measure(body: BodyModel, q: object) -> Measurements:
    """The measurements of postures ``q`` (..., 10), rad, as numpy arrays of the batch shape.

    Raises:
        ValueError: ``q`` has the wrong shape or a non-finite angle.
    """
    frames, batch = frames_numpy(body, np.asarray(q, dtype=float))
    values = measurement_values(NUMPY, frames, columns_from_array(body.T_world_pelvis.rotation))
    return Measurements(*(np.broadcast_to(np.asarray(v, dtype=float), batch) for v in values))


def worksheet_input(m: Measurements, profile: RulaProfile = RulaProfile(),
                    thresholds: RulaThresholds = RulaThresholds()) -> WorksheetInput:
    """The worksheet's step measurements from measured quantities and the profile."""
    th = thresholds
    if profile.trunk == "measured":
        trunk_flexion = m.trunk_flexion_deg
        trunk_twisted = np.abs(m.trunk_twist_deg) >= th.trunk_twisted_deg
        trunk_side_bent = np.abs(m.trunk_side_bend_deg) >= th.trunk_side_bent_deg
    else:
        trunk_flexion = profile.trunk_flexion_deg
        trunk_twisted, trunk_side_bent = profile.trunk_twisted, profile.trunk_side_bent
    across = np.asarray(m.wrist_midline_m) <= -th.across_midline_m
    out = np.asarray(m.forearm_out_deg) >= th.out_to_side_deg
    return WorksheetInput(
        upper_arm_flexion_deg=m.upper_arm_flexion_deg,
        upper_arm_extension_deg=m.upper_arm_extension_deg,
        lower_arm_flexion_deg=m.elbow_flexion_deg,
        wrist_flexion_deg=m.wrist_flexion_deg,
        neck_flexion_deg=profile.neck_flexion_deg,
        trunk_flexion_deg=trunk_flexion,
        shoulder_raised=profile.shoulder_raised,
        upper_arm_abducted=np.asarray(m.upper_arm_abduction_deg) >= th.abducted_deg,
        arm_supported=profile.arm_supported,
        lower_arm_across_or_out=across | out,
        wrist_deviated=np.abs(m.wrist_deviation_deg) >= th.wrist_deviated_deg,
        wrist_twist_end=np.abs(m.forearm_twist_deg) >= th.wrist_twist_end_deg,
        neck_twisted=profile.neck_twisted, neck_side_bent=profile.neck_side_bent,
        trunk_twisted=trunk_twisted, trunk_side_bent=trunk_side_bent,
        trunk_supported=profile.trunk_supported, legs_supported=profile.legs_supported,
        muscle_use_a=profile.muscle_use, load_kg_a=profile.load_kg, load_pattern_a=profile.load_pattern,
        shock_a=profile.shock, muscle_use_b=profile.muscle_use, load_kg_b=profile.load_kg,
        load_pattern_b=profile.load_pattern, shock_b=profile.shock,
        band_tolerance_deg=th.band_tolerance_deg,
    )


def score_postures(body: BodyModel, q: object, profile: RulaProfile = RulaProfile(),
                   thresholds: RulaThresholds = RulaThresholds()) -> tuple[Measurements, WorksheetScores]:
    """Measure and score postures ``q`` (..., 10), rad: the measurements and every worksheet score."""
    m = measure(body, q)
    return m, worksheet(worksheet_input(m, profile, thresholds))




_CHUNK_POSTURES = 50_000
"""Postures scored at once by :func:`grand_score_distribution` (bounds its memory)."""


def grand_score_distribution(body: BodyModel, q: object, q_std: object, samples: int, seed: int,
                             profile: RulaProfile = RulaProfile(),
                             thresholds: RulaThresholds = RulaThresholds()) -> np.ndarray:
    """(T, 7) probability of each grand score 1-7 per step under a Gaussian posterior.

    Each step's posture is drawn ``samples`` times from N(q, q_std^2), independently per joint
    (a posture file keeps no correlations), from ``numpy.random.default_rng(seed)``, and every
    draw is scored; the probabilities are the shares of draws. The same inputs give the same
    result (the draws are made step-block by step-block in a fixed order).

    Raises:
        ValueError: ``q`` and ``q_std`` differ in shape, a negative or non-finite deviation, or
            ``samples`` below 1.
    """
    q = np.asarray(q, dtype=float)
    q_std = np.asarray(q_std, dtype=float)
    if q.ndim != 2 or q_std.shape != q.shape:
        raise ValueError(f"grand_score_distribution: q {q.shape} and q_std {q_std.shape} must both be (T, 10)")
    if not np.all(np.isfinite(q_std)) or np.any(q_std < 0):
        raise ValueError("grand_score_distribution: the deviations must be finite and >= 0")
    if int(samples) < 1:
        raise ValueError(f"grand_score_distribution: samples must be >= 1, got {samples!r}")
    samples = int(samples)
    rng = np.random.default_rng(seed)
    out = np.zeros((len(q), 7))
    block = max(1, _CHUNK_POSTURES // samples)
    for start in range(0, len(q), block):
        stop = min(start + block, len(q))
        draws = q[start:stop, None, :] + q_std[start:stop, None, :] * rng.standard_normal((stop - start, samples,
                                                                                            q.shape[1]))
        final = worksheet(worksheet_input(measure(body, draws), profile, thresholds)).final
        out[start:stop] = (final[..., None] == np.arange(1, 8)).mean(axis=1)
    return out

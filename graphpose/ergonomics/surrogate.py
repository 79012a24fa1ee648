"""A continuous, differentiable RULA surrogate for the smoothers (see graphpose.ergonomics)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from graphpose.ergonomics.posture import Measurements, measure, measurement_values
from graphpose.ergonomics.worksheet import (
    TABLE_A,
    TABLE_B,
    TABLE_C,
    RulaProfile,
    RulaThresholds,
    SurrogateSettings,
    force_score,
    neck_position,
    trunk_position,
)
from graphpose.model.kinematics import BodyModel
from graphpose.model.ops import NUMPY, Ops, Scalar, casadi_ops, columns_from_array
from graphpose.model.symbolic import symbolic_chain

# --------------------------------------------------------------------------- the surrogate

_LEVELS = 16  # score values 0 ... 15 cover every intermediate score


def _is_const(x: Scalar, value: float) -> bool:
    return isinstance(x, (int, float)) and x == value


def _mul(a: Scalar, b: Scalar) -> Scalar:
    if _is_const(a, 0.0) or _is_const(b, 0.0):
        return 0.0
    if _is_const(a, 1.0):
        return b
    return a if _is_const(b, 1.0) else a * b


def _add(a: Scalar, b: Scalar) -> Scalar:
    if _is_const(a, 0.0):
        return b
    return a if _is_const(b, 0.0) else a + b


def _sigmoid(ops: Ops, x: Scalar, edge: float, width: float) -> Scalar:
    """Smooth P(x >= edge): the algebraic sigmoid (1 + z / sqrt(1 + z^2)) / 2, z = (x - edge) / width."""
    z = (x - edge) / width
    return 0.5 + 0.5 * z / ops.sqrt(1.0 + z * z)


def _two_sided(ops: Ops, x: Scalar, threshold: float, width: float) -> Scalar:
    """Smooth P(|x| >= threshold)."""
    return _sigmoid(ops, x, threshold, width) + 1.0 - _sigmoid(ops, x, -threshold, width)


def _delta(value: int) -> list:
    dist: list = [0.0] * _LEVELS
    dist[int(value)] = 1.0
    return dist


def _bands(ops: Ops, x: Scalar, edges: tuple[float, ...], scores: tuple[int, ...], width: float) -> list:
    """Probabilities of the band scores of ``x`` (ascending ``edges``, ``len(edges) + 1`` scores)."""
    dist: list = [0.0] * _LEVELS
    above = 1.0
    for k, score in enumerate(scores):
        next_above = _sigmoid(ops, x, edges[k], width) if k < len(edges) else 0.0
        dist[score] = _add(dist[score], above - next_above if not _is_const(next_above, 0.0) else above)
        above = next_above
    return dist


def _plus(dist: list, p: Scalar) -> list:
    """Add 1 with probability ``p`` (a yes/no adjustment)."""
    if _is_const(p, 0.0):
        return dist
    out: list = [0.0] * _LEVELS
    for v, pv in enumerate(dist):
        if _is_const(pv, 0.0):
            continue
        out[v] = _add(out[v], _mul(pv, 1.0 - p))
        out[min(v + 1, _LEVELS - 1)] = _add(out[min(v + 1, _LEVELS - 1)], _mul(pv, p))
    return out


def _shift_clip(dist: list, shift: int, low: int, high: int) -> list:
    """Add the constant ``shift`` and clip the score to ``[low, high]``."""
    out: list = [0.0] * _LEVELS
    for v, pv in enumerate(dist):
        target = min(max(v + shift, low), high)
        out[target] = _add(out[target], pv)
    return out


def _table(dists: tuple[list, ...], table: np.ndarray) -> list:
    """Distribution of ``table[s1 - 1, s2 - 1, ...]`` for independent score distributions."""
    out: list = [0.0] * _LEVELS
    for index in np.ndindex(*table.shape):
        p: Scalar = 1.0
        for dist, i in zip(dists, index):
            p = _mul(p, dist[i + 1])
            if _is_const(p, 0.0):
                break
        out[int(table[index])] = _add(out[int(table[index])], p)
    return out


def _mean(dist: list) -> Scalar:
    total: Scalar = 0.0
    for v, pv in enumerate(dist):
        total = _add(total, _mul(float(v), pv))
    return total


class SurrogateValues(NamedTuple):
    """Expected scores under the surrogate (scalars of the namespace used)."""

    posture_a: Scalar
    posture_b: Scalar
    final: Scalar


def surrogate_values(ops: Ops, m: Measurements, profile: RulaProfile = RulaProfile(),
                     thresholds: RulaThresholds = RulaThresholds(),
                     settings: SurrogateSettings = SurrogateSettings()) -> SurrogateValues:
    """The smooth RULA of measured quantities ``m`` (scalars of ``ops``: numpy arrays or CasADi SX)."""
    th, wa, wd = thresholds, settings.angle_width_deg, settings.distance_width_m
    tol = th.band_tolerance_deg
    flexed = _bands(ops, m.upper_arm_flexion_deg, (20.0 + tol, 45.0 + tol, 90.0 + tol), (1, 2, 3, 4), wa)
    extended = _sigmoid(ops, m.upper_arm_extension_deg, 20.0 + tol, wa)
    # the higher of the two bands: band 1 of the flexion moves to 2 when the arm is also extended
    upper = [0.0, _mul(flexed[1], 1.0 - extended), _add(flexed[2], _mul(flexed[1], extended))] + flexed[3:]
    upper = _plus(_plus(upper, _sigmoid(ops, m.upper_arm_abduction_deg, th.abducted_deg, wa)),
                  1.0 if profile.shoulder_raised else 0.0)
    upper = _shift_clip(upper, -1 if profile.arm_supported else 0, 1, 6)
    across = 1.0 - _sigmoid(ops, m.wrist_midline_m, -th.across_midline_m, wd)
    out = _sigmoid(ops, m.forearm_out_deg, th.out_to_side_deg, wa)
    lower = _bands(ops, m.elbow_flexion_deg, (60.0 - tol, 100.0 + tol), (2, 1, 2), wa)
    lower = _shift_clip(_plus(lower, 1.0 - (1.0 - across) * (1.0 - out)), 0, 1, 3)
    wrist = _bands(ops, m.wrist_flexion_deg, (-15.0 - tol, -tol, tol, 15.0 + tol), (3, 2, 1, 2, 3), wa)
    wrist = _shift_clip(_plus(wrist, _two_sided(ops, m.wrist_deviation_deg, th.wrist_deviated_deg, wa)), 0, 1, 4)
    twist = _plus(_delta(1), _two_sided(ops, m.forearm_twist_deg, th.wrist_twist_end_deg, wa))
    posture_a = _table((upper, lower, wrist, twist), TABLE_A)

    neck = _delta(int(neck_position(profile.neck_flexion_deg, tol)) + profile.neck_twisted + profile.neck_side_bent)
    if profile.trunk == "measured":
        trunk = _bands(ops, m.trunk_flexion_deg, (tol, 20.0 + tol, 60.0 + tol),
                       (1 if profile.trunk_supported else 2, 2, 3, 4), wa)
        trunk = _plus(_plus(trunk, _two_sided(ops, m.trunk_twist_deg, th.trunk_twisted_deg, wa)),
                      _two_sided(ops, m.trunk_side_bend_deg, th.trunk_side_bent_deg, wa))
    else:
        trunk = _delta(int(trunk_position(profile.trunk_flexion_deg, profile.trunk_supported, tol))
                       + profile.trunk_twisted + profile.trunk_side_bent)
    legs = _delta(1 if profile.legs_supported else 2)
    posture_b = _table((neck, trunk, legs), TABLE_B)

    extra = int(profile.muscle_use) + int(force_score(profile.load_kg, profile.load_pattern, profile.shock))
    score_c = _shift_clip(posture_a, extra, 1, 8)
    score_d = _shift_clip(posture_b, extra, 1, 7)
    final: Scalar = 0.0
    for c in range(1, 9):
        for d in range(1, 8):
            final = _add(final, _mul(float(TABLE_C[c - 1, d - 1]), _mul(score_c[c], score_d[d])))
    return SurrogateValues(_mean(posture_a), _mean(posture_b), final)


def surrogate_scores(body: BodyModel, q: object, profile: RulaProfile = RulaProfile(),
                     thresholds: RulaThresholds = RulaThresholds(),
                     settings: SurrogateSettings = SurrogateSettings()) -> np.ndarray:
    """Expected grand score of postures ``q`` (..., 10), rad, under the surrogate (numpy)."""
    m = measure(body, q)
    return np.broadcast_to(np.asarray(surrogate_values(NUMPY, m, profile, thresholds, settings).final, float),
                           np.shape(m.upper_arm_flexion_deg))


def surrogate_function(body: BodyModel, profile: RulaProfile = RulaProfile(),
                       thresholds: RulaThresholds = RulaThresholds(),
                       settings: SurrogateSettings = SurrogateSettings()):
    """CasADi ``Function`` ``q[10] (rad) -> expected grand score`` (the same formulas on SX)."""
    ops = casadi_ops()  # raises the ImportError that names the extra when CasADi is missing
    import casadi as ca  # optional dependency: loaded only for the symbolic surrogate

    q = ca.SX.sym("q", 10)
    frames = symbolic_chain(body, q, body.lengths.as_array())
    m = measurement_values(ops, frames, columns_from_array(body.T_world_pelvis.rotation))
    value = surrogate_values(ops, m, profile, thresholds, settings).final
    return ca.Function("rula_surrogate", [q], [value], ["q"], ["rula"])



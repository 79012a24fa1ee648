"""The other Euler representation of the shoulder, and how near the joint box it lies.

The shoulder is three rotations about X, Z and Y in turn (:mod:`graphpose.model.joints`:
``Rx(-q4) Rz(q5) Ry(q6)``). Any such sequence has a twin: ``(a, b, c)`` and
``(a + pi, pi - b, c + pi)`` are one rotation. The box of joint limits never holds both (the
rotation's range is under half a turn), but where the twin lies just outside it, the twin
clipped to the box, with the elbow, forearm and wrist making up the difference, is a second
posture that puts the hand where the stylus is and the elbow near where the camera sees it: a
local optimum an estimator can settle in, hundreds of degrees from the first in joint angles
and a few centimetres at the elbow. The twins of ordinary postures (the arm below the
horizontal sideways and forwards) land, clipped, in one corner of the box, abduction and flexion both high
(:func:`in_twin_corner`), where clipping piles up a filter's particles. :func:`clipped_twin`
gives the twin a solver can start from.
"""

from __future__ import annotations

import numpy as np

from graphpose.model.joints import LOWER, UPPER, check_posture

SHOULDER = (3, 4, 5)
"""Abduction, flexion, rotation: the joints of the X-Z-Y sequence."""
_TWO_PI = 2.0 * np.pi


def _nearest_in_box(angle: np.ndarray, lower: float, upper: float) -> np.ndarray:
    """Of ``angle`` and ``angle +- 2 pi`` (the same rotation), the one nearest ``[lower, upper]``."""
    candidates = np.stack([angle - _TWO_PI, angle, angle + _TWO_PI])
    outside = np.maximum(lower - candidates, 0.0) + np.maximum(candidates - upper, 0.0)
    return np.take_along_axis(candidates, np.argmin(outside, axis=0)[None], axis=0)[0]


def shoulder_twin(q: object) -> np.ndarray:
    """Postures (..., 10) with the shoulder's three angles replaced by their twin (the same
    humerus rotation), each wound to the turn nearest its limits; the other joints unchanged.
    The twin may lie outside the box (it always does somewhere)."""
    q = check_posture(q)
    a, b, c = (q[..., j] for j in SHOULDER)
    # Rx(-a) Rz(b) Ry(c) = Rx(-(a - pi)) Rz(pi - b) Ry(c + pi)
    twin = q.copy()
    for j, value in zip(SHOULDER, (a - np.pi, np.pi - b, c + np.pi)):
        twin[..., j] = _nearest_in_box(value, LOWER[j], UPPER[j])
    return twin


CORNER_ABDUCTION_DEG = 150.0
CORNER_FLEXION_DEG = 90.0
"""The twin corner: abduction at least 150 deg and flexion at least 90 deg, where the clipped twins
of postures with abduction under 75 and flexion under 90 deg land."""


def in_twin_corner(q: object) -> np.ndarray:
    """(...,) bool: postures whose shoulder is abducted by at least :data:`CORNER_ABDUCTION_DEG`
    and flexed by at least :data:`CORNER_FLEXION_DEG`: the corner of the box where the twins of
    ordinary postures land, clipped."""
    q = check_posture(q)
    return (q[..., SHOULDER[0]] >= np.deg2rad(CORNER_ABDUCTION_DEG)) & \
        (q[..., SHOULDER[1]] >= np.deg2rad(CORNER_FLEXION_DEG))


def clipped_twin(q: object) -> np.ndarray:
    """:func:`shoulder_twin` clipped to the joint limits: a start on the other branch."""
    return np.clip(shoulder_twin(q), LOWER, UPPER)

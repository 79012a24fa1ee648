"""Segment lengths by circle point analysis (CPA): robust sphere and circle fits, and psi from them.

The subject holds the stylus and moves one joint at a time (:mod:`graphpose.calibrate.cpa_routines`
defines the five routines and their instructions, :mod:`graphpose.sim.cpa` simulates them). While only the chain distal
to a joint moves, the grasp point stays at a fixed distance from that joint's centre, so the
stylus lies on a sphere (a joint swept in two directions) or a circle (one direction) about it.
The radii and the *centres* (points in the world, through the robot transform) give psi:

===============  ======  ====================================================================
routine          fit     gives
===============  ======  ====================================================================
wrist            sphere  r1 = hand (wrist centre to grasp)
elbow            circle  r2 = lower_arm + hand (wrist straight: the grasp is on the forearm's
                         long axis, and a slightly bent wrist changes r2 only at second order)
shoulder         sphere  r3 = upper_arm + lower_arm + hand (elbow and wrist straight); centre
                         s = the shoulder centre
trunk_rotation   circle  the trunk's long axis (the model's MidHip-Neck line): direction n4 and
                         a point c4 (the circle's centre)
trunk_bending    circle  the lateral bending axis: checks only (below)
===============  ======  ====================================================================

``hand = r1``, ``lower_arm = r2 - r1``, ``upper_arm = r3 - r2``; ``shoulder`` = the distance of
``s`` from the long axis (the model's shoulder segment is perpendicular to it), ``torso = (s -
m) . n4`` with ``m`` the chair's MidHip (the model's base is by definition the MidHip of
``[geometry.world_pelvis]``, and the torso runs along the long axis). Why the long axis is
*measured*, not taken as the chair's vertical: people do not sit exactly upright, and the
shoulder segment is short and perpendicular to a long torso, so a sideways lean of ``a`` moves
the shoulder centre sideways by ``torso * a``, all of it error in ``shoulder``. What no
fit can see is a change of lean between the shoulder routine and the twists (hence the
instruction to sit against the backrest, and why the torso/shoulder s.d. does not include it).
The shoulder distance is taken from the line through ``c4`` (closer to the shoulder than ``m``,
so a tilt of ``n4`` costs about half as much); ``n4`` is the mean of two independent estimates,
the twist circle's normal (from positions) and the hand's rotation axis (from orientations,
:func:`rotation_axis`), their disagreement counted in its covariance. The bending axis is a
check: it and the long axis must pass near the chair's MidHip (:data:`AXIS_MISS_WARNING`) and be
perpendicular, as in the model. Their crossing point would locate the MidHip but is poorly
determined along the trunk (the grasp is far from the hips), so it is not used.

Fits (:func:`fit_sphere`, :func:`fit_circle`). Algebraic first (Kasa 1976: the sphere
``|p|^2 = 2 c.p + k`` is linear in ``c, k``; a circle is a least-squares plane by SVD and the 2-D
Kasa fit in it), then geometric least squares (Levenberg-Marquardt on the point-to-sphere, or
in-plane and out-of-plane point-to-circle, distances). Outliers: a least-median-of-squares start
over random minimal sets (4 points for a sphere, 3 for a circle; Rousseeuw & Leroy 1987, a RANSAC
without a threshold), then least squares on the points within the 99.9 % Gaussian bound of a
robust scale (each residual component's median absolute value over its Gaussian median),
repeated until the inliers settle. Uncertainty: ``sigma^2 (J^T J)^-1`` from the Jacobian at the
solution, or (``block``) a cluster-robust sandwich ``H^-1 (sum_b g_b g_b^T) H^-1`` over blocks
of consecutive samples when the residuals are correlated in time, each variance the larger of
the two; the segments' covariance propagates the fits' linearly (independent recordings).

The joints meant to be held still drift (a few degrees over seconds), and a drifting joint centre
ruins a fixed-centre fit: on the small sphere of the hand, a fraction of a degree of drift of the
trunk and shoulder costs centimetres of radius, because the radius is read off a sagitta of a
centimetre or two. So the routines' fits (:func:`fit_routine`) let the centre move along a cubic B-spline in
time (knots :data:`KNOT_FRACTION` of the measured sweep period apart), the radius (and a circle's
normal) fixed: a drift slower than the sweeps goes into the path, the sweeps into the radius.
That needs sweeps faster than the drift, which the routines ask for and :func:`fit_routine`
checks (``max_period_s``); the drifting fit starts from the better of a drifting algebraic fit
(``|p|^2 = 2 p.c(t) + k(t)``, linear, so free of the local minimum where a larger sphere's centre
chases the points) and the fixed-centre fit refined coarse to fine. With the simulator's drift,
the drifting fit's radii are millimetres off where a fixed centre's are centimetres off.

Too little motion: what a routine swept is measured on the hand's rotation (the orientation the
robot records: free of any fit and of the drift of position): the angles turned through along
the two (sphere) or one (circle) principal directions, 2.5-97.5 % of the samples. Below the
routine's minimum, :func:`fit_routine` raises ``ValueError`` naming the routine and its file with
the angles seen and needed; likewise for sweeps slower than the routine allows, and for a fit
that found no sphere (circle) about the joint (a radius no adult has, or points spanning far less
about its centre than the hand turned).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphpose.calibrate.cpa_fit import CircleFit, SphereFit, fit_circle, fit_sphere  # noqa: F401  (part of the CPA API)
from graphpose.calibrate.cpa_routines import ROUTINE_NAMES, routine_by_name
from graphpose.model.geometry import Transform, rotvec_from_rotation
from graphpose.model.kinematics import SEGMENTS, SegmentLengths, grasp_from_stylus

AXIS_MISS_WARNING = 0.05
"""m: a trunk axis farther than this from the chair's MidHip is reported."""
COVARIANCE_BLOCK_S = 1.0
"""s: the routines' fits use the cluster-robust covariance over blocks this long (residuals of a
drifting, imperfect routine are correlated over about a sweep)."""
KNOT_FRACTION = 0.7
"""Knot spacing of a drifting centre, as a fraction of the routine's measured sweep period."""
MIN_EXTENT = 0.01
"""m: a stylus that moved less than this (95 % range along its main direction) did not do the routine."""



# Routines: the pace of the sweeps, the fits with their checks.


def hand_rotations(rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How the hand turned: the rotation vectors (N, 3) of ``R_i R_mean^T`` (world frame, rad)
    about the chordal mean orientation, their principal directions (3, 3, rows, largest spread
    first) and the spread (s.d., rad) along each."""
    U, _, Vt = np.linalg.svd(rotation.sum(axis=0))
    mean = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    vectors = rotvec_from_rotation(rotation @ mean.T)
    _, spread, directions = np.linalg.svd(vectors - vectors.mean(axis=0), full_matrices=False)
    return vectors, directions, spread / np.sqrt(max(len(vectors) - 1, 1))


def sweep_period(t: np.ndarray, angles: np.ndarray) -> float:
    """Period (s) of a back-and-forth motion ``angles`` (N,) at times ``t``: the peak of its
    spectrum between 0.1 and 5 Hz (Hann window, resampled to uniform times)."""
    dt = float(np.median(np.diff(t)))
    grid = np.arange(t[0], t[-1], dt)
    x = np.interp(grid, t, angles)
    x = x - np.polyval(np.polyfit(grid - grid[0], x, 1), grid - grid[0])
    power = np.abs(np.fft.rfft(x * np.hanning(len(x)), n=4 * len(x))) ** 2
    frequency = np.fft.rfftfreq(4 * len(x), dt)
    band = (frequency >= 0.1) & (frequency <= 5.0)
    if not band.any() or not np.any(power[band] > 0):
        return float(t[-1] - t[0])
    return float(1.0 / frequency[band][np.argmax(power[band])])


def rotation_axis(rotation: np.ndarray, block: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The fixed axis a hand turned about (unit (3,), sign arbitrary) and its covariance (3, 3):
    the principal direction of the rotation vectors ``theta_i n + e_i``; the covariance is the
    sandwich of the perpendicular residuals over blocks of ``block`` samples (white if None)."""
    vectors, directions, _ = hand_rotations(rotation)
    n = directions[0]
    theta = vectors @ n
    residual = vectors - theta[:, None] * n
    score = theta[:, None] * residual
    size = block if block and block > 1 and len(score) // block >= 2 else 1
    blocks = len(score) // size
    g = score[:blocks * size].reshape(blocks, size, 3).sum(axis=1)
    g[-1] += score[blocks * size:].sum(axis=0)
    P = np.eye(3) - np.outer(n, n)
    covariance = P @ (g.T @ g) @ P / float(theta @ theta) ** 2
    if size == 1:
        covariance = P @ (residual.T @ residual) @ P / max(len(theta) - 2, 1) / float(theta @ theta)
    return n, covariance


@dataclass(frozen=True, eq=False)
class RoutineRecording:
    """One routine as recorded: the grasp point in the world, and where it came from."""

    name: str
    source: Path
    """The robot.csv the samples came from (error messages name it)."""
    t: np.ndarray
    """(N,) s."""
    grasp: np.ndarray
    """(N, 3) grasp point (hand frame origin) in the world, m."""
    hand_rotation: np.ndarray
    """(N, 3, 3) ``R_world_hand``."""
    T_world_pelvis: Transform
    """The chair of that recording."""
    subject_name: str = ""
    stature: float | None = None
    sex: str | None = None


def grasp_poses(position: np.ndarray, rotation: np.ndarray, T_world_robot: Transform,
                T_grasp_stylus: Transform) -> tuple[np.ndarray, np.ndarray]:
    """Grasp points (N, 3) and hand orientations ``R_world_hand`` (N, 3, 3) in the world from
    stylus poses in the robot frame (position (N, 3), ``R_robot_stylus`` (N, 3, 3)): the stylus
    frame sits at ``T_grasp_stylus`` in the hand frame."""
    return grasp_from_stylus(T_world_robot.apply(position), T_world_robot.rotation @ rotation, T_grasp_stylus)


def hand_range_deg(rotation: np.ndarray, components: int) -> tuple[float, ...]:
    """What a routine swept, free of any fit and of the held joints' drift of position: the
    angles (deg) the hand turned through along the principal directions of its rotation
    (2.5-97.5 % of the samples), the first ``components`` of them. In a CPA routine the moving
    segments turn rigidly about the joint, so this is the angle swept about its centre."""
    vectors, directions, _ = hand_rotations(rotation)
    return tuple(float(np.ptp(np.percentile(np.degrees(vectors @ axis), [2.5, 97.5])))
                 for axis in directions[:components])


def fit_routine(recording: RoutineRecording, *, rng: np.random.Generator | None = None,
                knot_s: float | None = None) -> tuple[SphereFit | CircleFit, tuple[float, ...]]:
    """The routine's sphere or circle, with a centre that may drift, after the motion checks;
    returns the fit and the angles swept (:func:`hand_range_deg`).

    The knot spacing of the centre's path is :data:`KNOT_FRACTION` times the sweep period,
    measured on the hand's rotation (the slower of the two principal sweeps for a sphere), so that
    each knot interval sees most of a sweep and a drift slower than the sweeps goes into the path;
    ``knot_s`` overrides it.

    Raises:
        ValueError: the stylus hardly moved; the hand turned through less than the routine's
            minimum, or too slowly (``max_period_s``); or the fit found no sphere (circle) about the
            joint (its radius is no adult's, or the points span far less about its centre than the
            hand turned). The message names
            the routine and its file and gives the range seen and the range needed.
    """
    routine = routine_by_name(recording.name)
    where = f"routine {routine.name!r} ({recording.source})"
    p = recording.grasp
    if len(p) < 50:
        raise ValueError(f"{where}: {len(p)} samples; a routine needs at least 50 (about 10 s at the robot's rate)")
    spread = p - p.mean(axis=0)
    extent = float(np.ptp(spread @ np.linalg.svd(spread, full_matrices=False)[2][0]))
    if extent < MIN_EXTENT:
        raise ValueError(f"{where}: too little motion: the stylus moved {1000 * extent:.1f} mm, the routine "
                         f"({routine.title}) sweeps it by tens of centimetres; was it recorded?")
    components = 2 if routine.fit == "sphere" else 1
    seen, needed = hand_range_deg(recording.hand_rotation, components), routine.min_range_deg
    shown = " x ".join(f"{v:.0f}" for v in seen)
    need = " x ".join(f"{v:.0f}" for v in needed)
    what = ("along and across its main direction" if routine.fit == "sphere" else "about the joint")
    if any(s < n for s, n in zip(seen, needed)):
        raise ValueError(f"{where}: too little motion to fit a {routine.fit}: the hand turned through {shown} deg "
                         f"({what}, 95 % of the samples); the fit needs at least {need} deg. {routine.instructions}")
    vectors, directions, _ = hand_rotations(recording.hand_rotation)
    period = max(sweep_period(recording.t, vectors @ axis) for axis in directions[:components])
    if period > routine.max_period_s:
        raise ValueError(f"{where}: the sweeps were too slow: {period:.1f} s per sweep (there and back), at most "
                         f"{routine.max_period_s:.1f} s; a slow sweep cannot be told apart from the slow drift of the "
                         f"joints held still. {routine.instructions}")
    if knot_s is None:
        knot_s = max(KNOT_FRACTION * period, 0.5)
    rate = (len(recording.t) - 1) / float(recording.t[-1] - recording.t[0])
    fit = (fit_sphere if routine.fit == "sphere" else fit_circle)(
        p, t=recording.t, knot_s=knot_s, rng=rng, block=max(round(COVARIANCE_BLOCK_S * rate), 1), name=where)
    low, high = routine.radius_m
    collapsed = any(f < 0.5 * s for f, s in zip(fit.range_deg, seen))
    if collapsed or not low <= fit.radius <= high:
        raise ValueError(f"{where}: the fit found no {routine.fit} about the joint: radius {1000 * fit.radius:.0f} mm "
                         f"(an adult's is {1000 * low:.0f}-{1000 * high:.0f} mm: {routine.gives}), the points span "
                         f"{' x '.join(f'{v:.0f}' for v in fit.range_deg)} deg about its centre while the hand turned "
                         f"through {shown} deg: the joints meant to be held still moved too much, or the sweeps were "
                         f"too slow or irregular. {routine.instructions}")
    return fit, seen


# The estimate.


@dataclass(frozen=True, eq=False)
class SegmentEstimate:
    """psi from the five routines, with its uncertainty and the checks made on the way."""

    lengths: SegmentLengths
    covariance: np.ndarray
    """(5, 5) covariance of the lengths (SEGMENTS order) propagated from the fits, m^2."""
    fits: dict[str, SphereFit | CircleFit]
    ranges_deg: dict[str, tuple[float, ...]]
    """Per routine, the angles the hand turned through (:func:`hand_range_deg`)."""
    shoulder_centre: np.ndarray
    """(3,) world, m (the shoulder routine's sphere centre)."""
    midhip: np.ndarray
    """(3,) the chair's MidHip (the model's base), world, m."""
    trunk_axis: np.ndarray
    """(3,) upward unit direction of the trunk's long axis (the twists' rotation axis), world."""
    bending_axis: np.ndarray
    """(3,) unit direction of the lateral bending axis (the bends' rotation axis), world."""
    axis_miss: dict[str, float]
    """Per trunk routine, the distance of the chair's MidHip from the line through the circle's
    centre along the rotation axis, m (0 in the model: both axes pass through the MidHip)."""
    subject_name: str = ""
    stature: float | None = None
    sex: str | None = None
    checks: tuple[str, ...] = ()
    """Warnings for the user: what looks inconsistent, and why it matters."""

    @property
    def sd(self) -> dict[str, float]:
        return {name: float(np.sqrt(max(self.covariance[i, i], 0.0))) for i, name in enumerate(SEGMENTS)}

    @property
    def stature_lengths(self) -> SegmentLengths | None:
        """Drillis & Contini's lengths for the subject's stature, for comparison."""
        return SegmentLengths.from_stature(self.stature) if self.stature is not None else None

    @property
    def axes_angle_deg(self) -> float:
        """Angle between the trunk's long axis and its bending axis (90 in the model)."""
        return float(np.degrees(np.arccos(np.clip(abs(self.trunk_axis @ self.bending_axis), 0.0, 1.0))))


def _line_miss(point: np.ndarray, on_line: np.ndarray, direction: np.ndarray) -> float:
    d = point - on_line
    return float(np.linalg.norm(d - (d @ direction) * direction))


def estimate_segments(recordings: Mapping[str, RoutineRecording], *,
                      rng: np.random.Generator | None = None) -> SegmentEstimate:
    """Fit every routine (:func:`fit_routine`) and combine them into psi (module docstring).

    Raises:
        ValueError: a routine is missing or fails its checks, the routines disagree on the chair
            or the subject, or the radii do not grow from the wrist to the shoulder.
    """
    missing = [name for name in ROUTINE_NAMES if name not in recordings]
    if missing:
        raise ValueError(f"missing CPA routine{'s' if len(missing) > 1 else ''} {', '.join(missing)}; "
                         f"the routines are {', '.join(ROUTINE_NAMES)}")
    names = {r.subject_name for r in recordings.values() if r.subject_name}
    if len(names) > 1:
        raise ValueError(f"the routines name different subjects ({', '.join(sorted(names))}); one CPA folder "
                         "holds one subject's routines")
    chair = recordings["shoulder"].T_world_pelvis
    for name in ROUTINE_NAMES:
        other = recordings[name].T_world_pelvis
        moved = float(np.linalg.norm(other.translation - chair.translation))
        turned = float(np.degrees(np.arccos(np.clip((np.trace(other.rotation.T @ chair.rotation) - 1) / 2, -1, 1))))
        if moved > 0.01 or turned > 1.0:
            raise ValueError(f"routine {name!r} ({recordings[name].source}): its chair ([geometry.world_pelvis]) is "
                             f"{1000 * moved:.0f} mm and {turned:.1f} deg from the shoulder routine's; CPA combines "
                             "centres across routines, so they must be recorded on the same chair")
    fitted = {name: fit_routine(recordings[name], rng=rng) for name in ROUTINE_NAMES}
    fits = {name: f for name, (f, _) in fitted.items()}
    ranges = {name: r for name, (_, r) in fitted.items()}
    wrist, elbow, shoulder = fits["wrist"], fits["elbow"], fits["shoulder"]
    m = chair.translation
    up = chair.rotation[:, 1]
    rotation_fit = fits["trunk_rotation"]
    assert isinstance(rotation_fit, CircleFit)          # the trunk rotation routine is a circle
    axes = {}
    for name in ("trunk_rotation", "trunk_bending"):
        rec = recordings[name]
        rate = (len(rec.t) - 1) / (rec.t[-1] - rec.t[0])
        axes[name] = rotation_axis(rec.hand_rotation, block=max(round(rate), 1))
    # The long axis: the mean of the twist circle's normal and the hand's rotation axis (their
    # errors come from different places: the circle's from the positions, the axis's from the
    # orientations), their disagreement counted in its covariance.
    n_circle = rotation_fit.normal if rotation_fit.normal @ up >= 0 else -rotation_fit.normal
    n_turn, turn_cov = axes["trunk_rotation"]
    n_turn = n_turn if n_turn @ up >= 0 else -n_turn
    n4 = (n_circle + n_turn) / np.linalg.norm(n_circle + n_turn)
    P4 = np.eye(3) - np.outer(n4, n4)
    gap = P4 @ (n_circle - n_turn)
    n4_cov = P4 @ (rotation_fit.covariance[3:6, 3:6] + turn_cov + np.outer(gap, gap)) @ P4 / 4.0
    n5 = axes["trunk_bending"][0]
    s, c4 = shoulder.centre, rotation_fit.centre
    d = s - m
    torso = float(d @ n4)
    v = s - c4
    along = float(v @ n4)
    w = v - along * n4
    shoulder_length = float(np.linalg.norm(w))
    r1, r2, r3 = wrist.radius, elbow.radius, shoulder.radius
    values = {"torso": torso, "shoulder": shoulder_length, "upper_arm": r3 - r2, "lower_arm": r2 - r1, "hand": r1}
    bad = [f"{k} = {1000 * x:.0f} mm" for k, x in values.items() if not x > 0.01]
    if bad:
        raise ValueError(f"the routines give implausible segments ({', '.join(bad)}): the radii (wrist "
                         f"{1000 * r1:.0f}, elbow {1000 * r2:.0f}, shoulder {1000 * r3:.0f} mm) must grow by a "
                         "segment each, and the shoulder centre must lie above and beside the chair's MidHip; "
                         "check that each folder holds the routine cpa.toml says, and [geometry.world_pelvis]")
    e = w / shoulder_length
    # Linear propagation. Inputs: r1, r2, (s, r3), c4, n4; the routines are independent recordings.
    cov_in = np.zeros((12, 12))
    cov_in[0, 0] = wrist.covariance[3, 3]
    cov_in[1, 1] = elbow.covariance[6, 6]
    cov_in[2:6, 2:6] = shoulder.covariance            # s (3), r3
    cov_in[6:9, 6:9] = rotation_fit.covariance[:3, :3]
    cov_in[9:12, 9:12] = n4_cov
    J = np.zeros((5, 12))
    J[0, 2:5], J[0, 9:12] = n4, d                     # torso = (s - m) . n4
    J[1, 2:5], J[1, 6:9], J[1, 9:12] = e, -e, -along * e   # shoulder = |(I - n n^T)(s - c4)|
    J[2, 5], J[2, 1] = 1.0, -1.0
    J[3, 1], J[3, 0] = 1.0, -1.0
    J[4, 0] = 1.0
    covariance = J @ cov_in @ J.T

    checks: list[str] = []
    miss = {name: _line_miss(m, fits[name].centre, n) for name, n in (("trunk_rotation", n4), ("trunk_bending", n5))}
    for name, distance in miss.items():
        if distance > AXIS_MISS_WARNING:
            checks.append(f"the {name.replace('_', ' ')} axis passes {1000 * distance:.0f} mm from the chair's MidHip "
                          f"(the model turns the trunk about it): is [geometry.world_pelvis] right, and did the hips "
                          "stay on the seat?")
    angle = float(np.degrees(np.arccos(np.clip(abs(n4 @ n5), 0.0, 1.0))))
    if abs(angle - 90.0) > 15.0:
        checks.append(f"the trunk's twist and bending axes are {angle:.0f} deg apart (90 in the model): were the "
                      "twists and bends done as instructed (arm still relative to the trunk)?")
    tilt = float(np.degrees(np.arccos(np.clip(n4 @ up, -1.0, 1.0))))
    if tilt > 15.0:
        checks.append(f"the trunk's long axis leans {tilt:.0f} deg from the chair's vertical: the routines ask for "
                      "an upright trunk against the backrest")
    first = recordings["shoulder"]
    statures = {r.stature for r in recordings.values() if r.stature is not None}
    if len(statures) > 1:
        checks.append(f"the routines give different statures ({', '.join(f'{x:g}' for x in sorted(statures))} m); "
                      f"using {first.stature} m")
    return SegmentEstimate(SegmentLengths(**values), covariance, fits, ranges, s, m, n4, n5, miss,
                           first.subject_name or next(iter(names), ""), first.stature, first.sex, tuple(checks))



"""The RULA worksheet: tables A, B, C, step scores, settings, and a task's summary (see graphpose.ergonomics)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

import numpy as np

# --------------------------------------------------------------------------- the tables

_TABLE_A_ROWS = (
    # (upper arm, lower arm): wrist 1 (twist 1, 2), wrist 2 (1, 2), wrist 3 (1, 2), wrist 4 (1, 2)
    (1, 1, (1, 2, 2, 2, 2, 3, 3, 3)),
    (1, 2, (2, 2, 2, 2, 3, 3, 3, 3)),
    (1, 3, (2, 3, 3, 3, 3, 3, 4, 4)),
    (2, 1, (2, 3, 3, 3, 3, 4, 4, 4)),
    (2, 2, (3, 3, 3, 3, 3, 4, 4, 4)),
    (2, 3, (3, 4, 4, 4, 4, 4, 5, 5)),
    (3, 1, (3, 3, 4, 4, 4, 4, 5, 5)),
    (3, 2, (3, 4, 4, 4, 4, 4, 5, 5)),
    (3, 3, (4, 4, 4, 4, 4, 5, 5, 5)),
    (4, 1, (4, 4, 4, 4, 4, 5, 5, 5)),
    (4, 2, (4, 4, 4, 4, 4, 5, 5, 5)),
    (4, 3, (4, 4, 4, 5, 5, 5, 6, 6)),
    (5, 1, (5, 5, 5, 5, 5, 6, 6, 7)),
    (5, 2, (5, 6, 6, 6, 6, 7, 7, 7)),
    (5, 3, (6, 6, 6, 7, 7, 7, 7, 8)),
    (6, 1, (7, 7, 7, 7, 7, 8, 8, 9)),
    (6, 2, (8, 8, 8, 8, 8, 9, 9, 9)),
    (6, 3, (9, 9, 9, 9, 9, 9, 9, 9)),
)
_TABLE_B_ROWS = (
    # neck: trunk 1 (legs 1, 2), trunk 2 (1, 2), ..., trunk 6 (1, 2)
    (1, (1, 3, 2, 3, 3, 4, 5, 5, 6, 6, 7, 7)),
    (2, (2, 3, 2, 3, 4, 5, 5, 5, 6, 7, 7, 7)),
    (3, (3, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7, 7)),
    (4, (5, 5, 5, 6, 6, 7, 7, 7, 7, 7, 8, 8)),
    (5, (7, 7, 7, 7, 7, 8, 8, 8, 8, 8, 8, 8)),
    (6, (8, 8, 8, 8, 8, 8, 8, 9, 9, 9, 9, 9)),
)
_TABLE_C_ROWS = (
    # score C (1 ... 8+): score D 1, 2, 3, 4, 5, 6, 7+
    (1, 2, 3, 3, 4, 5, 5),
    (2, 2, 3, 4, 4, 5, 5),
    (3, 3, 3, 4, 4, 5, 6),
    (3, 3, 3, 4, 5, 6, 6),
    (4, 4, 4, 5, 6, 7, 7),
    (4, 4, 5, 6, 6, 7, 7),
    (5, 5, 6, 6, 7, 7, 7),
    (5, 5, 6, 7, 7, 7, 7),
)


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


TABLE_A = _frozen(np.array([row for _, _, row in _TABLE_A_ROWS], dtype=np.int64).reshape(6, 3, 4, 2))
"""Table A, indexed ``[upper_arm - 1, lower_arm - 1, wrist - 1, wrist_twist - 1]``."""
TABLE_B = _frozen(np.array([row for _, row in _TABLE_B_ROWS], dtype=np.int64).reshape(6, 6, 2))
"""Table B, indexed ``[neck - 1, trunk - 1, legs - 1]``."""
TABLE_C = _frozen(np.array(_TABLE_C_ROWS, dtype=np.int64))
"""Table C (grand score), indexed ``[min(score_c, 8) - 1, min(score_d, 7) - 1]``."""

TABLE_SOURCE = ("McAtamney & Corlett (1993), Applied Ergonomics 24(2):91-99, Tables 1-2 and the Figure 3 "
                "grand-score table, as transcribed identically by every independent copy claiming it; "
                "not checked against a scan of the paper (see graphpose/rula/__init__.py)")

ACTION_LEVELS: dict[int, str] = {
    1: "acceptable if not maintained or repeated for long periods",
    2: "further investigation is needed and changes may be required",
    3: "investigation and changes are required soon",
    4: "investigation and changes are required immediately",
}
"""The paper's action list, by action level."""

LoadPattern = Literal["intermittent", "static", "repeated"]
_PATTERNS = ("intermittent", "static", "repeated")

# --------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class RulaProfile:
    """What the posture does not show: the paper's study assumptions, each changeable."""

    trunk: Literal["measured", "profile"] = "measured"
    """``"measured"``: trunk flexion, side-bending and twist from the estimated trunk;
    ``"profile"``: the three ``trunk_*`` fields below (the paper: trunk vertical, untwisted)."""
    trunk_flexion_deg: float = 0.0
    """Trunk flexion used when ``trunk="profile"`` (deg, forward positive)."""
    trunk_twisted: bool = False
    """Trunk twisted, when ``trunk="profile"``."""
    trunk_side_bent: bool = False
    """Trunk side-bent, when ``trunk="profile"``."""
    trunk_supported: bool = True
    """Seated with the trunk well supported: an upright or reclined trunk (flexion <= 0, hip-trunk
    angle 90 deg or more) scores 1; False scores it 2 (graphpose's reading for an unsupported seat)."""
    neck_flexion_deg: float = 5.0
    """Neck flexion (deg; negative = extension); the model has no neck. 5 deg is in the 0-10 band."""
    neck_twisted: bool = False
    """Neck twisted."""
    neck_side_bent: bool = False
    """Neck side-bent."""
    shoulder_raised: bool = False
    """Shoulder raised (shrugged); the model has no scapula."""
    arm_supported: bool = False
    """Arm supported or operator leaning (-1 on the upper arm)."""
    legs_supported: bool = True
    """Legs and feet supported, weight evenly balanced."""
    muscle_use: bool = False
    """Posture mainly static (held longer than 1 min) or repeated more than 4 times a minute
    (applied to both groups)."""
    load_kg: float = 0.0
    """Load or force held, kg (applied to both groups); the stylus's weight is well below 2 kg."""
    load_pattern: LoadPattern = "intermittent"
    """How the load is held."""
    shock: bool = False
    """Shock or forces with a rapid build-up (force/load score 3 whatever the load)."""

    def __post_init__(self) -> None:
        if self.trunk not in ("measured", "profile"):
            raise ValueError(f"RulaProfile.trunk must be 'measured' or 'profile', got {self.trunk!r}")
        if self.load_pattern not in _PATTERNS:
            raise ValueError(f"RulaProfile.load_pattern must be one of {', '.join(_PATTERNS)}, "
                             f"got {self.load_pattern!r}")
        for name in ("trunk_flexion_deg", "neck_flexion_deg", "load_kg"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not np.isfinite(value):
                raise ValueError(f"RulaProfile.{name} must be a finite number, got {value!r}")
        if self.load_kg < 0:
            raise ValueError(f"RulaProfile.load_kg must be >= 0, got {self.load_kg!r}")


BAND_TOLERANCE_DEG = 5.0
"""The default :attr:`RulaThresholds.band_tolerance_deg`: a measured angle is never exactly on the
worksheet's neutral positions (wrist straight, trunk upright), and a camera-and-stylus estimate
of a joint angle is uncertain by several degrees, so an angle within this much of a band edge is
given the benefit of the doubt (the lower score); 0 scores the worksheet exactly."""


def check_tolerance(tolerance_deg: Any) -> float:
    """``tolerance_deg`` as a float, or ``ValueError`` unless it is a finite number in [0, 20) deg."""
    if not isinstance(tolerance_deg, (int, float, np.floating)) or not np.isfinite(tolerance_deg) \
            or not 0.0 <= tolerance_deg < 20.0:
        raise ValueError(f"band tolerance must be a number of degrees in [0, 20) (0: the exact worksheet), "
                         f"got {tolerance_deg!r}")
    return float(tolerance_deg)


@dataclass(frozen=True)
class RulaThresholds:
    """Where a measured quantity crosses a worksheet band edge or turns a yes/no adjustment on."""

    band_tolerance_deg: float = BAND_TOLERANCE_DEG
    """The one tolerance of every angle band (upper arm, lower arm, wrist, neck, trunk): an angle
    scores in the band farther from neutral only once it is past the worksheet's edge by this
    much (deg; 0 = the exact worksheet; see :data:`BAND_TOLERANCE_DEG` for the default)."""
    abducted_deg: float = 20.0
    """Upper-arm abduction (elevation out of the sagittal plane, lateral) counted as abducted."""
    wrist_deviated_deg: float = 10.0
    """|Radial or ulnar deviation| counted as deviated, deg."""
    wrist_twist_end_deg: float = 60.0
    """|Pronation or supination from mid-position| counted as near the end of the range, deg."""
    trunk_twisted_deg: float = 10.0
    """|Trunk axial rotation relative to the pelvis| counted as twisted, deg."""
    trunk_side_bent_deg: float = 10.0
    """|Trunk side-bending relative to the pelvis| counted as side-bent, deg."""
    across_midline_m: float = 0.0
    """Distance past the thorax's midsagittal plane at which the wrist works across the midline, m."""
    out_to_side_deg: float = 20.0
    """Lateral swing of the forearm out of the upper arm's plane counted as out to the side, deg."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not np.isfinite(value):
                raise ValueError(f"RulaThresholds.{f.name} must be a finite number, got {value!r}")
        try:
            check_tolerance(self.band_tolerance_deg)
        except ValueError as error:
            raise ValueError(f"RulaThresholds.band_tolerance_deg: {error}") from None


@dataclass(frozen=True)
class SurrogateSettings:
    """Widths of the surrogate's sigmoids."""

    angle_width_deg: float = 2.0
    """Width of each angular band edge, deg (the sigmoid reaches 0.85 one width past an edge)."""
    distance_width_m: float = 0.01
    """Width of the across-the-midline and out-to-the-side edges, m."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
                raise ValueError(f"SurrogateSettings.{f.name} must be a positive number, got {value!r}")


# --------------------------------------------------------------------------- the worksheet


@dataclass(frozen=True)
class WorksheetInput:
    """The step measurements of one worksheet (or a batch: arrays broadcast together)."""

    upper_arm_flexion_deg: Any
    """Step 1: upper-arm flexion (elevation in front of or beside the trunk), deg (negative = extension)."""
    lower_arm_flexion_deg: Any
    """Step 2: elbow flexion, deg."""
    wrist_flexion_deg: Any
    """Step 3: wrist flexion (+) or extension (-), deg."""
    neck_flexion_deg: Any
    """Step 9: neck flexion, deg (negative = extension)."""
    trunk_flexion_deg: Any
    """Step 10: trunk flexion, deg (negative = extension or reclined)."""
    shoulder_raised: Any = False
    """Step 1a: +1."""
    upper_arm_abducted: Any = False
    """Step 1a: +1."""
    arm_supported: Any = False
    """Step 1a: -1 (arm supported or operator leaning)."""
    lower_arm_across_or_out: Any = False
    """Step 2a: +1 (working across the midline or out to the side)."""
    wrist_deviated: Any = False
    """Step 3a: +1."""
    wrist_twist_end: Any = False
    """Step 4: True = at or near the end of the twisting range (2), False = mid-range (1)."""
    neck_twisted: Any = False
    """Step 9a: +1."""
    neck_side_bent: Any = False
    """Step 9a: +1."""
    trunk_twisted: Any = False
    """Step 10a: +1."""
    trunk_side_bent: Any = False
    """Step 10a: +1."""
    trunk_supported: Any = True
    """Step 10: seated and well supported (flexion <= 0 scores 1, else 2)."""
    legs_supported: Any = True
    """Step 11: legs and feet supported and balanced (1), or not (2)."""
    muscle_use_a: Any = False
    """Step 6: group A posture mainly static or repeated."""
    load_kg_a: Any = 0.0
    """Step 7: group A load, kg."""
    load_pattern_a: LoadPattern = "intermittent"
    """Step 7: how the group A load is held."""
    shock_a: Any = False
    """Step 7: shock or rapid build-up (group A)."""
    muscle_use_b: Any = False
    """Step 13: group B posture mainly static or repeated."""
    load_kg_b: Any = 0.0
    """Step 14: group B load, kg."""
    load_pattern_b: LoadPattern = "intermittent"
    """Step 14: how the group B load is held."""
    shock_b: Any = False
    """Step 14: shock or rapid build-up (group B)."""
    upper_arm_extension_deg: Any = 0.0
    """Step 1: upper-arm extension (elevation behind the trunk's frontal plane), deg, >= 0; scored with
    ``upper_arm_flexion_deg``, the higher of the two bands counting."""
    band_tolerance_deg: float = 0.0
    """The tolerance of every angle band (see :class:`RulaThresholds`); 0, the default here, is the exact
    worksheet."""


SCORE_COLUMNS: tuple[str, ...] = (
    "upper_arm_position", "upper_arm_adjust", "upper_arm",
    "lower_arm_position", "lower_arm_adjust", "lower_arm",
    "wrist_position", "wrist_adjust", "wrist", "wrist_twist",
    "posture_a", "muscle_a", "force_a", "score_c",
    "neck_position", "neck_adjust", "neck",
    "trunk_position", "trunk_adjust", "trunk", "legs",
    "posture_b", "muscle_b", "force_b", "score_d",
    "final", "action_level",
)
"""Every intermediate score, in worksheet order (the columns of ``rula_scores.csv``)."""


@dataclass(frozen=True)
class WorksheetScores:
    """Every intermediate score of the worksheet (int arrays of the batch shape)."""

    upper_arm_position: np.ndarray
    """Step 1 band, 1-4."""
    upper_arm_adjust: np.ndarray
    """Step 1a: raised + abducted - supported."""
    upper_arm: np.ndarray
    """Upper arm score, 1-6."""
    lower_arm_position: np.ndarray
    """Step 2 band, 1-2."""
    lower_arm_adjust: np.ndarray
    """Step 2a, 0-1."""
    lower_arm: np.ndarray
    """Lower arm score, 1-3."""
    wrist_position: np.ndarray
    """Step 3 band, 1-3."""
    wrist_adjust: np.ndarray
    """Step 3a, 0-1."""
    wrist: np.ndarray
    """Wrist score, 1-4."""
    wrist_twist: np.ndarray
    """Step 4, 1-2."""
    posture_a: np.ndarray
    """Step 5: Table A."""
    muscle_a: np.ndarray
    """Step 6, 0-1."""
    force_a: np.ndarray
    """Step 7, 0-3."""
    score_c: np.ndarray
    """Step 8: wrist and arm score = posture A + muscle + force."""
    neck_position: np.ndarray
    """Step 9 band, 1-4."""
    neck_adjust: np.ndarray
    """Step 9a, 0-2."""
    neck: np.ndarray
    """Neck score, 1-6."""
    trunk_position: np.ndarray
    """Step 10 band, 1-4."""
    trunk_adjust: np.ndarray
    """Step 10a, 0-2."""
    trunk: np.ndarray
    """Trunk score, 1-6."""
    legs: np.ndarray
    """Step 11, 1-2."""
    posture_b: np.ndarray
    """Step 12: Table B."""
    muscle_b: np.ndarray
    """Step 13, 0-1."""
    force_b: np.ndarray
    """Step 14, 0-3."""
    score_d: np.ndarray
    """Step 15: neck, trunk and leg score = posture B + muscle + force."""
    final: np.ndarray
    """Grand score (Table C), 1-7."""
    action_level: np.ndarray
    """Action level, 1-4."""

    def as_columns(self) -> np.ndarray:
        """(..., len(SCORE_COLUMNS)) int array in :data:`SCORE_COLUMNS` order."""
        return np.stack([getattr(self, name) for name in SCORE_COLUMNS], axis=-1)


def _angle(x: Any, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected finite angles in degrees, got a non-finite value")
    return a


def _flag(x: Any) -> np.ndarray:
    return np.asarray(x, dtype=bool).astype(np.int64)


def upper_arm_position(flexion_deg: Any, extension_deg: Any = 0.0, tolerance_deg: float = 0.0) -> np.ndarray:
    """Step 1 band: 1 for 20 deg extension to 20 deg flexion, 2 for extension of 20 or more or flexion
    [20, 45), 3 for [45, 90), 4 for 90 or more; the edges moved ``tolerance_deg`` away from neutral.
    A negative flexion is extension too; the higher of the flexion and extension bands counts."""
    tol = check_tolerance(tolerance_deg)
    f = _angle(flexion_deg, "upper arm flexion")
    e = np.maximum(_angle(extension_deg, "upper arm extension"), -f)
    flexed = np.select([f < 20.0 + tol, f < 45.0 + tol, f < 90.0 + tol], [1, 2, 3], 4)
    return np.maximum(flexed, np.where(e >= 20.0 + tol, 2, 1))


def lower_arm_position(flexion_deg: Any, tolerance_deg: float = 0.0) -> np.ndarray:
    """Step 2 band: 1 for [60 - tolerance, 100 + tolerance) deg of elbow flexion, 2 otherwise."""
    tol = check_tolerance(tolerance_deg)
    f = _angle(flexion_deg, "lower arm flexion")
    return np.where((f >= 60.0 - tol) & (f < 100.0 + tol), 1, 2)


def wrist_position(flexion_deg: Any, tolerance_deg: float = 0.0) -> np.ndarray:
    """Step 3 band: 1 for |angle| <= tolerance (neutral), 2 up to 15 + tolerance, 3 beyond, deg."""
    tol = check_tolerance(tolerance_deg)
    a = np.abs(_angle(flexion_deg, "wrist flexion"))
    return np.select([a <= tol, a < 15.0 + tol], [1, 2], 3)


def neck_position(flexion_deg: Any, tolerance_deg: float = 0.0) -> np.ndarray:
    """Step 9 band: 4 in extension (< -tolerance), 1 to 10, 2 to 20, 3 for 20 deg or more (+ tolerance)."""
    tol = check_tolerance(tolerance_deg)
    f = _angle(flexion_deg, "neck flexion")
    return np.select([f < -tol, f < 10.0 + tol, f < 20.0 + tol], [4, 1, 2], 3)


def trunk_position(flexion_deg: Any, supported: Any = True, tolerance_deg: float = 0.0) -> np.ndarray:
    """Step 10 band: flexion <= tolerance scores 1 if seated well supported (else 2), then 2 to 20,
    3 to 60, 4 for 60 deg or more (each edge + tolerance)."""
    tol = check_tolerance(tolerance_deg)
    f = _angle(flexion_deg, "trunk flexion")
    upright = np.where(np.asarray(supported, dtype=bool), 1, 2)
    return np.select([f <= tol, f < 20.0 + tol, f < 60.0 + tol], [upright, 2, 3], 4)


def force_score(load_kg: Any, pattern: LoadPattern = "intermittent", shock: Any = False) -> np.ndarray:
    """Step 7/14: 0 below 2 kg; [2, 10) kg 1 intermittent, 2 static/repeated; >= 10 kg 2 intermittent,
    3 static/repeated; 3 for a shock or rapid build-up."""
    if pattern not in _PATTERNS:
        raise ValueError(f"load pattern must be one of {', '.join(_PATTERNS)}, got {pattern!r}")
    kg = np.asarray(load_kg, dtype=float)
    if not np.all(np.isfinite(kg)) or np.any(kg < 0):
        raise ValueError("load: expected finite, non-negative kilograms")
    held = 0 if pattern == "intermittent" else 1
    score = np.select([kg < 2.0, kg < 10.0], [0, 1 + held], 2 + held)
    return np.where(np.asarray(shock, dtype=bool), 3, score)


def _check_range(value: np.ndarray, low: int, high: int, name: str) -> np.ndarray:
    value = np.asarray(value)
    if np.any(value < low) or np.any(value > high):
        raise ValueError(f"{name} must be between {low} and {high}, got values from {value.min()} to {value.max()}")
    return value.astype(np.int64)


def table_a(upper_arm: Any, lower_arm: Any, wrist: Any, wrist_twist: Any) -> np.ndarray:
    """Table A at the four group-A scores (upper arm 1-6, lower arm 1-3, wrist 1-4, twist 1-2)."""
    ua, la = _check_range(upper_arm, 1, 6, "upper arm score"), _check_range(lower_arm, 1, 3, "lower arm score")
    w, t = _check_range(wrist, 1, 4, "wrist score"), _check_range(wrist_twist, 1, 2, "wrist twist score")
    return TABLE_A[ua - 1, la - 1, w - 1, t - 1]


def table_b(neck: Any, trunk: Any, legs: Any) -> np.ndarray:
    """Table B at the group-B scores (neck 1-6, trunk 1-6, legs 1-2)."""
    n, tr = _check_range(neck, 1, 6, "neck score"), _check_range(trunk, 1, 6, "trunk score")
    return TABLE_B[n - 1, tr - 1, _check_range(legs, 1, 2, "legs score") - 1]


def table_c(score_c: Any, score_d: Any) -> np.ndarray:
    """Table C (grand score) at score C (row "8+" for 8 or more) and score D (column "7+")."""
    c, d = _check_range(score_c, 1, 10**6, "score C"), _check_range(score_d, 1, 10**6, "score D")
    return TABLE_C[np.minimum(c, 8) - 1, np.minimum(d, 7) - 1]


def action_level(final: Any) -> np.ndarray:
    """Action level 1-4 of grand scores 1-7 (1-2, 3-4, 5-6, 7)."""
    g = _check_range(final, 1, 7, "grand score")
    return (g + 1) // 2


def worksheet(m: WorksheetInput) -> WorksheetScores:
    """The RULA worksheet, step by step, on one set of measurements or a batch.

    Raises:
        ValueError: a non-finite angle, a negative or non-finite load, an unknown load pattern.
    """
    tol = m.band_tolerance_deg
    ua_pos = upper_arm_position(m.upper_arm_flexion_deg, m.upper_arm_extension_deg, tol)
    ua_adj = _flag(m.shoulder_raised) + _flag(m.upper_arm_abducted) - _flag(m.arm_supported)
    ua = np.clip(ua_pos + ua_adj, 1, 6)
    la_pos = lower_arm_position(m.lower_arm_flexion_deg, tol)
    la_adj = _flag(m.lower_arm_across_or_out)
    la = np.clip(la_pos + la_adj, 1, 3)
    w_pos = wrist_position(m.wrist_flexion_deg, tol)
    w_adj = _flag(m.wrist_deviated)
    w = np.clip(w_pos + w_adj, 1, 4)
    twist = 1 + _flag(m.wrist_twist_end)
    shape = np.broadcast_shapes(*(np.shape(x) for x in (ua, la, w, twist)))
    posture_a = table_a(*(np.broadcast_to(x, shape) for x in (ua, la, w, twist)))
    muscle_a, force_a = _flag(m.muscle_use_a), force_score(m.load_kg_a, m.load_pattern_a, m.shock_a)
    score_c = posture_a + muscle_a + force_a

    n_pos = neck_position(m.neck_flexion_deg, tol)
    n_adj = _flag(m.neck_twisted) + _flag(m.neck_side_bent)
    neck = n_pos + n_adj
    t_pos = trunk_position(m.trunk_flexion_deg, m.trunk_supported, tol)
    t_adj = _flag(m.trunk_twisted) + _flag(m.trunk_side_bent)
    trunk = t_pos + t_adj
    legs = 2 - _flag(m.legs_supported)
    shape_b = np.broadcast_shapes(*(np.shape(x) for x in (neck, trunk, legs)))
    posture_b = table_b(*(np.broadcast_to(x, shape_b) for x in (neck, trunk, legs)))
    muscle_b, force_b = _flag(m.muscle_use_b), force_score(m.load_kg_b, m.load_pattern_b, m.shock_b)
    score_d = posture_b + muscle_b + force_b

    final = table_c(*np.broadcast_arrays(score_c, score_d))
    values = dict(
        upper_arm_position=ua_pos, upper_arm_adjust=ua_adj, upper_arm=ua,
        lower_arm_position=la_pos, lower_arm_adjust=la_adj, lower_arm=la,
        wrist_position=w_pos, wrist_adjust=w_adj, wrist=w, wrist_twist=twist,
        posture_a=posture_a, muscle_a=muscle_a, force_a=force_a, score_c=score_c,
        neck_position=n_pos, neck_adjust=n_adj, neck=neck,
        trunk_position=t_pos, trunk_adjust=t_adj, trunk=trunk, legs=legs,
        posture_b=posture_b, muscle_b=muscle_b, force_b=force_b, score_d=score_d,
        final=final, action_level=action_level(final),
    )
    full = np.broadcast_shapes(*(np.shape(v) for v in values.values()))
    return WorksheetScores(**{k: np.broadcast_to(np.asarray(v, dtype=np.int64), full).copy()
                              for k, v in values.items()})


# --------------------------------------------------------------------------- over a task


def time_weights(t: object) -> np.ndarray:
    """Each sample's share of the task: it holds until the next sample (the last for the median step)."""
    t = np.asarray(t, dtype=float).reshape(-1)
    if t.size == 1:
        return np.ones(1)
    dt = np.diff(t)
    w = np.append(dt, np.median(dt))
    return w / w.sum()


def summarize(scores: WorksheetScores, t: object) -> dict:
    """The task's RULA: the maximum grand score (what the paper reports), its action level and
    interpretation, when it first occurs, the fraction of time at each action level and the
    maximum of every step score. ``scores`` is one score per time step of ``t``."""
    t = np.asarray(t, dtype=float).reshape(-1)
    final = scores.final.reshape(-1)
    if final.size != t.size or t.size == 0:
        raise ValueError(f"summarize: {final.size} scores for {t.size} time steps")
    w = time_weights(t)
    level = scores.action_level.reshape(-1)
    worst = int(final.max())
    return {
        "max_score": worst,
        "max_action_level": int(action_level(worst)),
        "interpretation": ACTION_LEVELS[int(action_level(worst))],
        "max_first_at_t_s": float(t[int(np.argmax(final))]),
        "fraction_of_time_per_action_level": {str(k): float(w[level == k].sum()) for k in ACTION_LEVELS},
        "step_score_max": {name: int(getattr(scores, name).max()) for name in SCORE_COLUMNS},
    }


def profile_description(profile: RulaProfile, thresholds: RulaThresholds) -> dict:
    """The profile and thresholds as plain data (for summaries)."""
    return {"profile": asdict(profile), "thresholds": asdict(thresholds)}



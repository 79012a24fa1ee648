"""RULA: the tables cell by cell, every band on both sides of its edges, hand-worked worksheets,
the posture mapping on constructed postures, batching, the task summary, the surrogate's
distance to the exact score, and the ``graphpose rula`` command."""

from __future__ import annotations

import argparse
import json
import warnings
from typing import Any

import numpy as np
import pytest

from graphpose import ergonomics as rula
from graphpose.app.cli.demo import WORKING_POSTURE_DEG
from graphpose.io.posture_file import read_posture_file
from graphpose.model.geometry import Transform
from graphpose.model.joints import JOINT_NAMES, LOWER, UPPER, sample_uniform
from graphpose.model.kinematics import BodyModel, forward_kinematics

# --------------------------------------------------------------------------- the tables
# An independent copy, typed as the tables are printed (McAtamney & Corlett 1993, Table 1 =
# Table A, Table 2 = Table B, the grand-score table of the Figure 3 score sheet = Table C), in
# the cell values that the copies claiming the paper agree on (see graphpose/rula/__init__.py).

TABLE_A_PRINTED = """
upper lower | wrist 1: twist 1 2 | wrist 2: 1 2 | wrist 3: 1 2 | wrist 4: 1 2
1 1   1 2   2 2   2 3   3 3
1 2   2 2   2 2   3 3   3 3
1 3   2 3   3 3   3 3   4 4
2 1   2 3   3 3   3 4   4 4
2 2   3 3   3 3   3 4   4 4
2 3   3 4   4 4   4 4   5 5
3 1   3 3   4 4   4 4   5 5
3 2   3 4   4 4   4 4   5 5
3 3   4 4   4 4   4 5   5 5
4 1   4 4   4 4   4 5   5 5
4 2   4 4   4 4   4 5   5 5
4 3   4 4   4 5   5 5   6 6
5 1   5 5   5 5   5 6   6 7
5 2   5 6   6 6   6 7   7 7
5 3   6 6   6 7   7 7   7 8
6 1   7 7   7 7   7 8   8 9
6 2   8 8   8 8   8 9   9 9
6 3   9 9   9 9   9 9   9 9
"""

TABLE_B_PRINTED = """
neck | trunk 1: legs 1 2 | trunk 2 | trunk 3 | trunk 4 | trunk 5 | trunk 6
1   1 3   2 3   3 4   5 5   6 6   7 7
2   2 3   2 3   4 5   5 5   6 7   7 7
3   3 3   3 4   4 5   5 6   6 7   7 7
4   5 5   5 6   6 7   7 7   7 7   8 8
5   7 7   7 7   7 8   8 8   8 8   8 8
6   8 8   8 8   8 8   8 9   9 9   9 9
"""

TABLE_C_PRINTED = """
score C | score D: 1 2 3 4 5 6 7+
1    1 2 3 3 4 5 5
2    2 2 3 4 4 5 5
3    3 3 3 4 4 5 6
4    3 3 3 4 5 6 6
5    4 4 4 5 6 7 7
6    4 4 5 6 6 7 7
7    5 5 6 6 7 7 7
8+   5 5 6 7 7 7 7
"""


def _printed_rows(text: str) -> list[list[int]]:
    rows = []
    for line in text.strip().splitlines()[1:]:
        rows.append([int(cell.rstrip("+")) for cell in line.split()])
    return rows


def _printed_table_a() -> dict[tuple[int, int, int, int], int]:
    cells = {}
    for ua, la, *values in _printed_rows(TABLE_A_PRINTED):
        for k, value in enumerate(values):
            cells[(ua, la, k // 2 + 1, k % 2 + 1)] = value
    return cells


def _printed_table_b() -> dict[tuple[int, int, int], int]:
    cells = {}
    for neck, *values in _printed_rows(TABLE_B_PRINTED):
        for k, value in enumerate(values):
            cells[(neck, k // 2 + 1, k % 2 + 1)] = value
    return cells


def _printed_table_c() -> dict[tuple[int, int], int]:
    return {(c, d + 1): value for c, *values in _printed_rows(TABLE_C_PRINTED) for d, value in enumerate(values)}


def test_table_a_every_cell():
    cells = _printed_table_a()
    assert len(cells) == 6 * 3 * 4 * 2
    wrong = {key: (int(rula.table_a(*key)), value) for key, value in cells.items() if rula.table_a(*key) != value}
    assert not wrong, f"Table A cells (upper, lower, wrist, twist): (graphpose, printed) {wrong}"


def test_table_b_every_cell():
    cells = _printed_table_b()
    assert len(cells) == 6 * 6 * 2
    wrong = {key: (int(rula.table_b(*key)), value) for key, value in cells.items() if rula.table_b(*key) != value}
    assert not wrong, f"Table B cells (neck, trunk, legs): (graphpose, printed) {wrong}"


def test_table_c_every_cell_and_the_open_ends():
    cells = _printed_table_c()
    assert len(cells) == 8 * 7
    wrong = {key: (int(rula.table_c(*key)), value) for key, value in cells.items() if rula.table_c(*key) != value}
    assert not wrong, f"Table C cells (C, D): (graphpose, printed) {wrong}"
    for c, d in [(9, 3), (13, 1), (12, 12)]:  # the "8+" row and "7+" column
        assert rula.table_c(c, d) == cells[(min(c, 8), min(d, 7))]


# Angles that put each step in each of its scores, to drive every table cell through the worksheet.
UPPER_ARM_FOR = {1: dict(upper_arm_flexion_deg=0.0), 2: dict(upper_arm_flexion_deg=30.0),
                 3: dict(upper_arm_flexion_deg=60.0), 4: dict(upper_arm_flexion_deg=100.0),
                 5: dict(upper_arm_flexion_deg=100.0, upper_arm_abducted=True),
                 6: dict(upper_arm_flexion_deg=100.0, upper_arm_abducted=True, shoulder_raised=True)}
LOWER_ARM_FOR = {1: dict(lower_arm_flexion_deg=80.0), 2: dict(lower_arm_flexion_deg=30.0),
                 3: dict(lower_arm_flexion_deg=30.0, lower_arm_across_or_out=True)}
WRIST_FOR = {1: dict(wrist_flexion_deg=0.0), 2: dict(wrist_flexion_deg=10.0), 3: dict(wrist_flexion_deg=-30.0),
             4: dict(wrist_flexion_deg=-30.0, wrist_deviated=True)}
NECK_FOR = {1: dict(neck_flexion_deg=5.0), 2: dict(neck_flexion_deg=15.0), 3: dict(neck_flexion_deg=30.0),
            4: dict(neck_flexion_deg=-10.0), 5: dict(neck_flexion_deg=-10.0, neck_twisted=True),
            6: dict(neck_flexion_deg=-10.0, neck_twisted=True, neck_side_bent=True)}
TRUNK_FOR = {1: dict(trunk_flexion_deg=0.0), 2: dict(trunk_flexion_deg=10.0), 3: dict(trunk_flexion_deg=40.0),
             4: dict(trunk_flexion_deg=70.0), 5: dict(trunk_flexion_deg=70.0, trunk_side_bent=True),
             6: dict(trunk_flexion_deg=70.0, trunk_side_bent=True, trunk_twisted=True)}
# keyword arguments of WorksheetInput (Any: spread beside its typed keywords)
NEUTRAL: dict[str, Any] = dict(upper_arm_flexion_deg=0.0, lower_arm_flexion_deg=80.0, wrist_flexion_deg=0.0,
                               neck_flexion_deg=5.0, trunk_flexion_deg=0.0)


def test_table_a_every_cell_through_the_worksheet():
    wrong = {}
    for (ua, la, w, t), value in _printed_table_a().items():
        m = rula.WorksheetInput(**{**NEUTRAL, **UPPER_ARM_FOR[ua], **LOWER_ARM_FOR[la], **WRIST_FOR[w],
                                   "wrist_twist_end": t == 2})
        s = rula.worksheet(m)
        assert (s.upper_arm, s.lower_arm, s.wrist, s.wrist_twist) == (ua, la, w, t)
        if s.posture_a != value:
            wrong[(ua, la, w, t)] = int(s.posture_a)
    assert not wrong


def test_table_b_every_cell_through_the_worksheet():
    wrong = {}
    for (neck, trunk, legs), value in _printed_table_b().items():
        m = rula.WorksheetInput(**{**NEUTRAL, **NECK_FOR[neck], **TRUNK_FOR[trunk], "legs_supported": legs == 1})
        s = rula.worksheet(m)
        assert (s.neck, s.trunk, s.legs) == (neck, trunk, legs)
        if s.posture_b != value:
            wrong[(neck, trunk, legs)] = int(s.posture_b)
    assert not wrong


def test_tables_are_read_only():
    with pytest.raises(ValueError):
        rula.TABLE_A[0, 0, 0, 0] = 5


@pytest.mark.parametrize("call", [lambda: rula.table_a(7, 1, 1, 1), lambda: rula.table_a(1, 0, 1, 1),
                                  lambda: rula.table_b(1, 1, 3), lambda: rula.table_c(0, 1),
                                  lambda: rula.action_level(8)])
def test_table_indices_out_of_range_raise(call):
    with pytest.raises(ValueError, match="must be between"):
        call()


# --------------------------------------------------------------------------- the bands
# Boundary convention (tolerance 0, the exact worksheet): a value on an edge scores in the band
# farther from neutral; the neutral positions themselves (wrist 0, trunk 0, neck 0) score neutral.
EPS = 1e-9
BANDS = [
    # (function, value, expected score)
    (rula.upper_arm_position, 0.0, 1), (rula.upper_arm_position, 20 - EPS, 1), (rula.upper_arm_position, 20.0, 2),
    (rula.upper_arm_position, 45 - EPS, 2), (rula.upper_arm_position, 45.0, 3),
    (rula.upper_arm_position, 90 - EPS, 3), (rula.upper_arm_position, 90.0, 4), (rula.upper_arm_position, 170.0, 4),
    (rula.upper_arm_position, -20 + EPS, 1), (rula.upper_arm_position, -20.0, 2), (rula.upper_arm_position, -50.0, 2),
    (rula.lower_arm_position, 0.0, 2), (rula.lower_arm_position, 60 - EPS, 2), (rula.lower_arm_position, 60.0, 1),
    (rula.lower_arm_position, 100 - EPS, 1), (rula.lower_arm_position, 100.0, 2), (rula.lower_arm_position, 140.0, 2),
    (rula.wrist_position, 0.0, 1), (rula.wrist_position, EPS, 2), (rula.wrist_position, 5.0, 2),
    (rula.wrist_position, -EPS, 2), (rula.wrist_position, -5.0, 2), (rula.wrist_position, 15 - EPS, 2),
    (rula.wrist_position, 15.0, 3), (rula.wrist_position, -15 + EPS, 2), (rula.wrist_position, -15.0, 3),
    (rula.neck_position, -EPS, 4), (rula.neck_position, 0.0, 1), (rula.neck_position, 10 - EPS, 1),
    (rula.neck_position, 10.0, 2), (rula.neck_position, 20 - EPS, 2), (rula.neck_position, 20.0, 3),
    (rula.trunk_position, -10.0, 1), (rula.trunk_position, 0.0, 1), (rula.trunk_position, EPS, 2),
    (rula.trunk_position, 20 - EPS, 2), (rula.trunk_position, 20.0, 3), (rula.trunk_position, 60 - EPS, 3),
    (rula.trunk_position, 60.0, 4),
    (lambda x: rula.trunk_position(x, supported=False), 0.0, 2),
    (lambda x: rula.trunk_position(x, supported=False), -10.0, 2),
    # a tolerance moves every edge away from neutral by the same amount
    (lambda x: rula.wrist_position(x, tolerance_deg=5.0), 5.0, 1), (lambda x: rula.wrist_position(x, 5.0), 5 + EPS, 2),
    (lambda x: rula.wrist_position(x, 5.0), 20 - EPS, 2), (lambda x: rula.wrist_position(x, 5.0), 20.0, 3),
    (lambda x: rula.trunk_position(x, tolerance_deg=5.0), 5.0, 1),
    (lambda x: rula.trunk_position(x, True, 5.0), 25.0, 3),
    (lambda x: rula.neck_position(x, tolerance_deg=5.0), -5.0, 1), (lambda x: rula.neck_position(x, 5.0), -5 - EPS, 4),
    (lambda x: rula.upper_arm_position(x, tolerance_deg=5.0), 25 - EPS, 1),
    (lambda x: rula.upper_arm_position(x, tolerance_deg=5.0), -25 + EPS, 1),
    (lambda x: rula.upper_arm_position(x, tolerance_deg=5.0), 95.0, 4),
    (lambda x: rula.lower_arm_position(x, tolerance_deg=5.0), 55.0, 1),
    (lambda x: rula.lower_arm_position(x, tolerance_deg=5.0), 105.0, 2),
    # extension given apart from flexion: the higher band counts
    (lambda e: rula.upper_arm_position(0.0, e), 20 - EPS, 1), (lambda e: rula.upper_arm_position(0.0, e), 20.0, 2),
    (lambda e: rula.upper_arm_position(60.0, e), 30.0, 3),
    (rula.force_score, 0.0, 0), (rula.force_score, 2 - EPS, 0), (rula.force_score, 2.0, 1),
    (rula.force_score, 10 - EPS, 1), (rula.force_score, 10.0, 2),
    (lambda kg: rula.force_score(kg, "static"), 2 - EPS, 0), (lambda kg: rula.force_score(kg, "static"), 2.0, 2),
    (lambda kg: rula.force_score(kg, "repeated"), 10 - EPS, 2), (lambda kg: rula.force_score(kg, "repeated"), 10.0, 3),
    (lambda kg: rula.force_score(kg, "intermittent", shock=True), 0.5, 3),
    (rula.action_level, 1, 1), (rula.action_level, 2, 1), (rula.action_level, 3, 2), (rula.action_level, 4, 2),
    (rula.action_level, 5, 3), (rula.action_level, 6, 3), (rula.action_level, 7, 4),
]


@pytest.mark.parametrize("function, value, expected", BANDS)
def test_band_edges(function, value, expected):
    assert int(function(value)) == expected


def test_bands_are_batched():
    values = np.array([[-20.0, 0.0, 19.0], [20.0, 45.0, 90.0]])
    np.testing.assert_array_equal(rula.upper_arm_position(values), [[2, 1, 1], [2, 3, 4]])


@pytest.mark.parametrize("call, message", [
    (lambda: rula.upper_arm_position(np.nan), "finite"),
    (lambda: rula.force_score(-1.0), "non-negative"),
    # "sometimes" is not a LoadPattern: the bad input under test
    (lambda: rula.force_score(1.0, "sometimes"), "load pattern"),  # pyright: ignore[reportArgumentType]
    (lambda: rula.wrist_position(3.0, tolerance_deg=-1.0), "band tolerance"),
    (lambda: rula.trunk_position(3.0, tolerance_deg=float("nan")), "band tolerance"),
])
def test_bad_step_inputs_raise(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_adjustments_and_clipping():
    base = dict(NEUTRAL)
    s = rula.worksheet(rula.WorksheetInput(**base, arm_supported=True))
    assert (s.upper_arm_position, s.upper_arm_adjust, s.upper_arm) == (1, -1, 1)  # Table A has no row 0
    s = rula.worksheet(rula.WorksheetInput(**{**base, "upper_arm_flexion_deg": 100.0}, shoulder_raised=True,
                                           upper_arm_abducted=True, arm_supported=True))
    assert (s.upper_arm_position, s.upper_arm_adjust, s.upper_arm) == (4, 1, 5)
    s = rula.worksheet(rula.WorksheetInput(**base, wrist_deviated=True, wrist_twist_end=True,
                                           lower_arm_across_or_out=True))
    assert (s.wrist, s.wrist_twist, s.lower_arm_position, s.lower_arm) == (2, 2, 1, 2)


# --------------------------------------------------------------------------- worked examples


def test_worked_example_high_risk():
    """Hand-worked against the paper's worksheet (constructed; the paper prints no full example).

    Group A: upper arm 50 deg flexion -> 3 (45-90), abducted +1 -> 4. Lower arm 110 deg -> 2
    (100+), across the midline +1 -> 3. Wrist 10 deg extension -> 2 (0-15), deviated +1 -> 3.
    Wrist twist near the end of the range -> 2. Table A row (4, 3) = 4 4 4 5 5 5 6 6, wrist 3
    twist 2 -> 5. Muscle use (static) +1, 3 kg intermittent -> force 1: score C = 7.
    Group B: neck 15 deg -> 2, twisted -> 3. Trunk 30 deg -> 3, side-bent -> 4. Legs not
    supported -> 2. Table B row 3, trunk 4 legs 2 -> 6. Static +1, 3 kg intermittent +1: score
    D = 8, column 7+. Table C (7, 7+) -> 7: action level 4.
    """
    m = rula.WorksheetInput(
        upper_arm_flexion_deg=50.0, upper_arm_abducted=True, lower_arm_flexion_deg=110.0,
        lower_arm_across_or_out=True, wrist_flexion_deg=-10.0, wrist_deviated=True, wrist_twist_end=True,
        neck_flexion_deg=15.0, neck_twisted=True, trunk_flexion_deg=30.0, trunk_side_bent=True,
        legs_supported=False, muscle_use_a=True, load_kg_a=3.0, muscle_use_b=True, load_kg_b=3.0)
    s = rula.worksheet(m)
    expected = dict(upper_arm_position=3, upper_arm_adjust=1, upper_arm=4, lower_arm_position=2, lower_arm_adjust=1,
                    lower_arm=3, wrist_position=2, wrist_adjust=1, wrist=3, wrist_twist=2, posture_a=5, muscle_a=1,
                    force_a=1, score_c=7, neck_position=2, neck_adjust=1, neck=3, trunk_position=3, trunk_adjust=1,
                    trunk=4, legs=2, posture_b=6, muscle_b=1, force_b=1, score_d=8, final=7, action_level=4)
    assert {k: int(getattr(s, k)) for k in expected} == expected


def test_worked_example_stylus_work():
    """The demo's working posture on the default profile, by hand.

    Upper arm 40 deg -> 2; lower arm 85 deg -> 1; wrist 8 deg -> 2 (5-15); twist mid-range -> 1.
    Table A (2, 1) = 2 3 3 3 3 4 4 4, wrist 2 twist 1 -> 3; no muscle use, no load: C = 3.
    Neck 5 deg -> 1; trunk 10 deg -> 2; legs supported -> 1; Table B (1, 2, 1) -> 2: D = 2.
    Table C (3, 2) -> 3: action level 2.
    """
    s = rula.worksheet(rula.WorksheetInput(upper_arm_flexion_deg=40.0, lower_arm_flexion_deg=85.0,
                                           wrist_flexion_deg=8.0, neck_flexion_deg=5.0, trunk_flexion_deg=10.0))
    assert (s.upper_arm, s.lower_arm, s.wrist, s.wrist_twist, s.posture_a, s.score_c) == (2, 1, 2, 1, 3, 3)
    assert (s.neck, s.trunk, s.legs, s.posture_b, s.score_d, s.final, s.action_level) == (1, 2, 1, 2, 2, 3, 2)


def test_worked_example_all_neutral_and_heavy_static_load():
    """All neutral: every step 1 except the lower arm (80 deg -> 1): A = 1, B = 1, grand score 1.
    The same posture holding 12 kg statically: force 3 on both groups, C = D = 4 -> Table C 4."""
    s = rula.worksheet(rula.WorksheetInput(**NEUTRAL))
    assert (s.posture_a, s.posture_b, s.final, s.action_level) == (1, 1, 1, 1)
    s = rula.worksheet(rula.WorksheetInput(**NEUTRAL, load_kg_a=12.0, load_pattern_a="static",
                                           load_kg_b=12.0, load_pattern_b="static"))
    assert (s.force_a, s.score_c, s.force_b, s.score_d, s.final, s.action_level) == (3, 4, 3, 4, 4, 2)


# --------------------------------------------------------------------------- the mapping

BODY = BodyModel()


def posture(**degrees) -> np.ndarray:
    q = np.zeros(10)
    for name, value in degrees.items():
        q[JOINT_NAMES.index(name)] = np.deg2rad(value)
    return q


def _thorax_axes(landmarks: np.ndarray) -> np.ndarray:
    """Rows x, y, z of the thorax frame from MidHip, Neck, RShoulder (independent numpy)."""
    y = landmarks[1] - landmarks[0]
    z = landmarks[2] - landmarks[1]
    y, z = y / np.linalg.norm(y), z / np.linalg.norm(z)
    return np.array([np.cross(y, z), y, z])


def _independent(q: np.ndarray) -> dict:
    """Upper-arm and elbow angles and the wrist's offsets straight from forward_kinematics' landmarks."""
    p = forward_kinematics(BODY, q).landmarks
    axes = _thorax_axes(p)
    u = axes @ (p[3] - p[2])
    u = u / np.linalg.norm(u)
    f = p[4] - p[3]
    f_hat = axes @ (f / np.linalg.norm(f))
    # the humerus's elevation from the trunk's downward axis when it is in front of the frontal
    # plane; behind it, the elevation of its projection on the frontal plane, and the extension
    if u[0] >= 0:
        flexion, extension = np.degrees(np.arccos(np.clip(-u[1], -1, 1))), 0.0
    else:
        flexion = np.degrees(np.arctan2(abs(u[2]), -u[1]))
        extension = np.degrees(np.arcsin(-u[0]))
    normal = np.array([0.0, 0.0, 1.0]) - u[2] * u
    normal /= np.linalg.norm(normal)
    return {
        "upper_arm_flexion_deg": flexion,
        "upper_arm_extension_deg": extension,
        "upper_arm_abduction_deg": np.degrees(np.arcsin(np.clip(u[2], -1, 1))),
        "elbow_flexion_deg": np.degrees(np.arccos(np.clip(
            np.dot(p[3] - p[2], f) / np.linalg.norm(p[3] - p[2]) / np.linalg.norm(f), -1, 1))),
        "wrist_midline_m": float(axes[2] @ (p[4] - p[0])),
        "forearm_out_deg": np.degrees(np.arcsin(np.clip(f_hat @ normal, -1, 1))),
    }


@pytest.mark.parametrize("degrees", [
    {}, dict(shoulder_flexion=60), dict(shoulder_abduction=30), dict(shoulder_abduction=25, shoulder_flexion=50),
    dict(elbow_flexion=80, shoulder_rotation=40), dict(torso_flexion=30, shoulder_flexion=20, elbow_flexion=100),
    dict(shoulder_rotation=70, elbow_flexion=90, shoulder_flexion=30, shoulder_abduction=-20),
    dict(shoulder_flexion=-40), dict(shoulder_flexion=-30, shoulder_abduction=50, elbow_flexion=60),
    dict(shoulder_abduction=70, shoulder_flexion=20, shoulder_rotation=-50, elbow_flexion=80),
])
def test_measurements_match_the_landmarks(degrees):
    q = posture(**degrees)
    m = rula.measure(BODY, q)._asdict()
    for name, value in _independent(q).items():
        assert m[name] == pytest.approx(value, abs=1e-9), name


EXACT = rula.RulaThresholds(band_tolerance_deg=0.0)
"""The exact worksheet: no tolerance at the band edges."""


def _scores(q, profile=rula.RulaProfile(), thresholds=EXACT):
    return rula.score_postures(BODY, q, profile, thresholds)


def test_zero_posture():
    m, s = _scores(posture())
    assert (s.upper_arm_position, s.upper_arm, s.lower_arm_position, s.wrist, s.wrist_twist) == (1, 1, 2, 1, 1)
    assert (s.neck, s.trunk, s.legs, s.posture_b) == (1, 1, 1, 1)
    assert m.upper_arm_flexion_deg == pytest.approx(0.0) and m.elbow_flexion_deg == pytest.approx(0.0)


@pytest.mark.parametrize("degrees, expected", [
    (dict(shoulder_flexion=19.0), 1), (dict(shoulder_flexion=21.0), 2), (dict(shoulder_flexion=60.0), 3),
    (dict(shoulder_flexion=95.0), 4), (dict(shoulder_flexion=-15.0), 1), (dict(shoulder_flexion=-25.0), 2),
    # flexion is the angle against the trunk, not against the vertical
    (dict(torso_flexion=40.0, shoulder_flexion=10.0), 1),
    # the humerus's elevation, whatever its plane: arccos(cos 25 cos 35) = 42.1 deg,
    # arccos(cos 25 cos 40) = 46.0 deg (not the joint coordinate 40)
    (dict(shoulder_abduction=25.0, shoulder_flexion=35.0), 2),
    (dict(shoulder_abduction=25.0, shoulder_flexion=40.0), 3),
    # pure abduction is elevation too: 60 deg sideways scores as 60 deg forward
    (dict(shoulder_abduction=60.0), 3), (dict(shoulder_abduction=95.0), 4),
    # an arm raised overhead past vertical counts as flexion, not extension
    (dict(shoulder_abduction=170.0, shoulder_flexion=-10.0), 4),
])
def test_upper_arm_position_from_postures(degrees, expected):
    assert int(_scores(posture(**degrees))[1].upper_arm_position) == expected


@pytest.mark.parametrize("abduction, position, abducted", [
    (10.0, 1, 0), (19.5, 1, 0), (20.5, 2, 1), (40.0, 2, 1), (50.0, 3, 1), (-15.0, 1, 0)])
def test_abduction_adds_one_above_the_threshold(abduction, position, abducted):
    s = _scores(posture(shoulder_abduction=abduction))[1]
    assert (int(s.upper_arm_position), int(s.upper_arm_adjust), int(s.upper_arm)) == (position, abducted,
                                                                                       position + abducted)


@pytest.mark.parametrize("elbow, expected", [(50.0, 2), (61.0, 1), (80.0, 1), (99.0, 1), (101.0, 2), (130.0, 2)])
def test_lower_arm_from_postures(elbow, expected):
    m, s = _scores(posture(elbow_flexion=elbow, shoulder_flexion=30.0))
    assert m.elbow_flexion_deg == pytest.approx(elbow)
    assert (int(s.lower_arm_position), int(s.lower_arm)) == (expected, expected)


def test_lower_arm_across_the_midline_and_out_to_the_side():
    across = posture(shoulder_abduction=-20.0, shoulder_flexion=30.0, shoulder_rotation=70.0, elbow_flexion=90.0)
    out = posture(shoulder_rotation=-60.0, elbow_flexion=90.0)
    for q in (across, out):
        m, s = _scores(q)
        assert (int(s.lower_arm_position), int(s.lower_arm_adjust), int(s.lower_arm)) == (1, 1, 2)
    assert _scores(across)[0].wrist_midline_m < 0 and _scores(out)[0].forearm_out_deg == pytest.approx(60.0)
    m, s = _scores(posture(elbow_flexion=90.0))  # forearm straight ahead: neither
    assert int(s.lower_arm_adjust) == 0


@pytest.mark.parametrize("thresholds", [EXACT, rula.RulaThresholds()], ids=["exact", "default"])
def test_pure_abduction_swept_0_to_120_scores_monotone(thresholds):
    degrees = np.linspace(0.0, 120.0, 1201)
    q = np.zeros((len(degrees), 10))
    q[:, JOINT_NAMES.index("shoulder_abduction")] = np.deg2rad(degrees)
    m, s = _scores(q, thresholds=thresholds)
    np.testing.assert_allclose(m.upper_arm_flexion_deg, degrees, atol=1e-9)
    assert np.all(np.diff(s.upper_arm_position) >= 0) and np.all(np.diff(s.upper_arm) >= 0)
    assert set(s.upper_arm_position.tolist()) == {1, 2, 3, 4}
    assert int(s.lower_arm_adjust.max()) == 0     # a straight arm abducted is not "out to the side" too


def test_the_upper_arm_angle_is_continuous_across_every_plane_of_elevation():
    """The humerus at 60 deg of elevation, its plane swept all the way round the trunk: the
    measured flexion and extension change by small steps only (no jump at the frontal plane)."""
    plane = np.deg2rad(np.linspace(-180.0, 180.0, 3601))
    elevation = np.deg2rad(60.0)
    u = np.stack([np.sin(elevation) * np.cos(plane), -np.cos(elevation) * np.ones_like(plane),
                  np.sin(elevation) * np.sin(plane)], axis=1)
    # abduction q4 then flexion q5 reach every direction: -u_y = cos q4 cos q5 (see the mapping)
    q5 = np.arcsin(np.clip(u[:, 0], -1, 1))
    q4 = np.arctan2(u[:, 2], -u[:, 1])
    q = np.zeros((len(plane), 10))
    q[:, 3], q[:, 4] = q4, q5
    m, s = _scores(q)
    assert np.max(np.abs(np.diff(m.upper_arm_flexion_deg))) < 0.2
    assert np.max(np.abs(np.diff(m.upper_arm_extension_deg))) < 0.2
    front = np.abs(np.rad2deg(plane)) <= 90
    np.testing.assert_allclose(m.upper_arm_flexion_deg[front], 60.0, atol=1e-9)
    np.testing.assert_allclose(m.upper_arm_extension_deg[np.abs(np.rad2deg(plane)) == 180], 60.0, atol=1e-9)
    assert np.all(np.abs(np.diff(s.upper_arm_position)) <= 1)


def test_abduction_is_counted_once():
    """An arm abducted 60 deg with the forearm pointing forward: the wrist is far lateral of the
    shoulder, but the forearm stays in the upper arm's plane, so only the upper arm's +1 counts."""
    m, s = _scores(posture(shoulder_abduction=60.0, elbow_flexion=90.0))
    assert (int(s.upper_arm_adjust), int(s.lower_arm_adjust)) == (1, 0)
    assert m.forearm_out_deg == pytest.approx(0.0, abs=1e-9)
    m, s = _scores(posture(shoulder_abduction=60.0, elbow_flexion=90.0, shoulder_rotation=-40.0))
    assert int(s.lower_arm_adjust) == 1 and m.forearm_out_deg > 20.0   # the forearm swung out as well


# The worksheet's bands as printed (McAtamney & Corlett 1993): (edge, score just below, score just above).
WORKSHEET_EDGES = {
    "upper_arm_flexion": [(20.0, 1, 2), (45.0, 2, 3), (90.0, 3, 4)],
    "upper_arm_extension": [(20.0, 1, 2)],
    "elbow_flexion": [(60.0, 2, 1), (100.0, 1, 2)],
    "wrist_flexion": [(-15.0, 3, 2), (15.0, 2, 3)],
    "trunk_flexion": [(0.0, 1, 2), (20.0, 2, 3), (60.0, 3, 4)],
    "neck_flexion": [(0.0, 4, 1), (10.0, 1, 2), (20.0, 2, 3)],
}


def _edge_posture(quantity: str, value: float) -> tuple[np.ndarray, rula.RulaProfile]:
    profile = rula.RulaProfile()
    if quantity == "upper_arm_flexion":
        return posture(shoulder_flexion=value), profile
    if quantity == "upper_arm_extension":
        return posture(shoulder_flexion=-value), profile
    if quantity == "elbow_flexion":
        return posture(shoulder_flexion=30.0, elbow_flexion=value), profile
    if quantity == "wrist_flexion":
        return posture(wrist_flexion=value), profile
    if quantity == "trunk_flexion":
        return posture(torso_flexion=value), profile
    return posture(), rula.RulaProfile(neck_flexion_deg=value)


_STEP = {"upper_arm_flexion": "upper_arm_position", "upper_arm_extension": "upper_arm_position",
         "elbow_flexion": "lower_arm_position", "wrist_flexion": "wrist_position",
         "trunk_flexion": "trunk_position", "neck_flexion": "neck_position"}


@pytest.mark.parametrize("quantity, edge, below, above",
                         [(k, *edge) for k, edges in WORKSHEET_EDGES.items() for edge in edges])
def test_the_exact_worksheet_profile_reproduces_every_band_edge(quantity, edge, below, above):
    """Tolerance 0, through the whole mapping (postures -> measurements -> worksheet): 0.01 deg
    either side of each printed edge scores as the worksheet prints it."""
    for value, expected in ((edge - 0.01, below), (edge + 0.01, above)):
        q, profile = _edge_posture(quantity, value)
        assert int(getattr(_scores(q, profile, EXACT)[1], _STEP[quantity])) == expected, (quantity, value)


def test_the_exact_worksheet_wrist_is_neutral_only_when_straight():
    scores = [int(_scores(posture(wrist_flexion=x), thresholds=EXACT)[1].wrist_position) for x in (-0.01, 0.0, 0.01)]
    assert scores == [2, 1, 2]


@pytest.mark.parametrize("quantity, value, expected", [
    ("wrist_flexion", 4.99, 1), ("wrist_flexion", -4.99, 1), ("wrist_flexion", 5.01, 2), ("wrist_flexion", 19.99, 2),
    ("wrist_flexion", 20.01, 3), ("upper_arm_flexion", 24.99, 1), ("upper_arm_flexion", 25.01, 2),
    ("upper_arm_flexion", 49.99, 2), ("upper_arm_flexion", 50.01, 3), ("upper_arm_flexion", 94.99, 3),
    ("upper_arm_flexion", 95.01, 4), ("upper_arm_extension", 24.99, 1), ("upper_arm_extension", 25.01, 2),
    ("elbow_flexion", 54.99, 2), ("elbow_flexion", 55.01, 1), ("elbow_flexion", 104.99, 1),
    ("elbow_flexion", 105.01, 2),
    ("trunk_flexion", 4.99, 1), ("trunk_flexion", 5.01, 2), ("trunk_flexion", 24.99, 2), ("trunk_flexion", 25.01, 3),
    ("trunk_flexion", 64.99, 3), ("trunk_flexion", 65.01, 4), ("neck_flexion", -4.99, 1), ("neck_flexion", -5.01, 4),
    ("neck_flexion", 14.99, 1), ("neck_flexion", 15.01, 2), ("neck_flexion", 24.99, 2), ("neck_flexion", 25.01, 3),
])
def test_the_default_tolerance_moves_every_edge_away_from_neutral(quantity, value, expected):
    assert rula.RulaThresholds().band_tolerance_deg == rula.BAND_TOLERANCE_DEG == 5.0
    q, profile = _edge_posture(quantity, value)
    assert int(getattr(_scores(q, profile, rula.RulaThresholds())[1], _STEP[quantity])) == expected


@pytest.mark.parametrize("degrees, position, adjust", [
    (dict(wrist_flexion=3.0), 2, 0), (dict(wrist_flexion=-10.0), 2, 0), (dict(wrist_flexion=20.0), 3, 0),
    (dict(wrist_flexion=-40.0), 3, 0), (dict(wrist_deviation=15.0), 1, 1), (dict(wrist_deviation=-12.0), 1, 1),
    (dict(wrist_deviation=8.0), 1, 0),
    (dict(wrist_flexion=10.0, wrist_deviation=-20.0, forearm_pronation=40.0, elbow_flexion=90.0), 2, 1),
])
def test_wrist_from_postures(degrees, position, adjust):
    m, s = _scores(posture(**degrees))
    assert m.wrist_flexion_deg == pytest.approx(degrees.get("wrist_flexion", 0.0))
    assert m.wrist_deviation_deg == pytest.approx(degrees.get("wrist_deviation", 0.0))
    assert (int(s.wrist_position), int(s.wrist_adjust)) == (position, adjust)


@pytest.mark.parametrize("pronation, twist", [(0.0, 1), (50.0, 1), (-59.0, 1), (61.0, 2), (-75.0, 2)])
def test_wrist_twist_from_postures(pronation, twist):
    m, s = _scores(posture(forearm_pronation=pronation, elbow_flexion=90.0, shoulder_rotation=20.0))
    assert m.forearm_twist_deg == pytest.approx(pronation)
    assert int(s.wrist_twist) == twist


@pytest.mark.parametrize("degrees, position, adjust", [
    (dict(torso_flexion=-10.0), 1, 0), (dict(torso_flexion=10.0), 2, 0), (dict(torso_flexion=30.0), 3, 0),
    (dict(torso_flexion=65.0), 4, 0), (dict(torso_flexion=10.0, torso_lateral_bending=15.0), 2, 1),
    (dict(torso_flexion=10.0, torso_axial_rotation=-15.0), 2, 1),
    (dict(torso_flexion=30.0, torso_lateral_bending=-12.0, torso_axial_rotation=20.0), 3, 2),
    (dict(torso_axial_rotation=8.0, torso_lateral_bending=8.0), 1, 0),
])
def test_trunk_from_postures(degrees, position, adjust):
    m, s = _scores(posture(**degrees))
    assert m.trunk_flexion_deg == pytest.approx(degrees.get("torso_flexion", 0.0))
    assert m.trunk_side_bend_deg == pytest.approx(degrees.get("torso_lateral_bending", 0.0))
    assert m.trunk_twist_deg == pytest.approx(degrees.get("torso_axial_rotation", 0.0))
    assert (int(s.trunk_position), int(s.trunk_adjust)) == (position, adjust)


def test_trunk_and_neck_from_the_profile():
    q = posture(torso_flexion=30.0, torso_axial_rotation=20.0)
    s = _scores(q, rula.RulaProfile(trunk="profile"))[1]
    assert (int(s.trunk_position), int(s.trunk_adjust)) == (1, 0)
    s = _scores(q, rula.RulaProfile(trunk="profile", trunk_flexion_deg=25.0, trunk_twisted=True))[1]
    assert (int(s.trunk_position), int(s.trunk_adjust)) == (3, 1)
    s = _scores(q, rula.RulaProfile(neck_flexion_deg=-5.0, neck_side_bent=True))[1]
    assert (int(s.neck_position), int(s.neck)) == (4, 5)


def test_profile_settings_change_the_worksheet():
    q = posture(shoulder_flexion=30.0, elbow_flexion=80.0)
    default = _scores(q)[1]
    changed = _scores(q, rula.RulaProfile(shoulder_raised=True, legs_supported=False, muscle_use=True,
                                          load_kg=5.0, load_pattern="static"))[1]
    assert (default.upper_arm, default.legs, default.muscle_a, default.force_a) == (2, 1, 0, 0)
    assert (changed.upper_arm, changed.legs, changed.muscle_b, changed.force_b) == (3, 2, 1, 2)
    assert changed.score_c == changed.posture_a + 3 and changed.final > default.final


def test_thresholds_are_settings():
    q = posture(shoulder_abduction=15.0)
    assert int(_scores(q)[1].upper_arm_adjust) == 0
    assert int(_scores(q, thresholds=rula.RulaThresholds(abducted_deg=10.0))[1].upper_arm_adjust) == 1


def test_measurements_do_not_depend_on_where_the_chair_stands():
    turned = BodyModel(T_world_pelvis=Transform(
        np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]), np.array([2.0, 1.0, 0.4])))
    q = sample_uniform(np.random.default_rng(3), 50)
    a, b = rula.measure(BODY, q), rula.measure(turned, q)
    for x, y in zip(a, b):
        np.testing.assert_allclose(x, y, atol=1e-9)


@pytest.mark.parametrize("bad", [
    dict(trunk="sometimes"), dict(load_pattern="often"), dict(load_kg=-1.0), dict(neck_flexion_deg=float("nan")),
])
def test_bad_profiles_raise(bad):
    with pytest.raises(ValueError, match="RulaProfile"):
        rula.RulaProfile(**bad)


def test_bad_thresholds_raise():
    with pytest.raises(ValueError, match="band_tolerance_deg"):
        rula.RulaThresholds(band_tolerance_deg=-1.0)
    with pytest.raises(ValueError, match="band_tolerance_deg"):
        rula.RulaThresholds(band_tolerance_deg=25.0)
    with pytest.raises(ValueError, match="RulaThresholds.abducted_deg"):
        rula.RulaThresholds(abducted_deg=float("inf"))


# --------------------------------------------------------------------------- batches and tasks


def test_batched_equals_per_step(rng):
    q = sample_uniform(rng, (4, 5))
    m, s = rula.score_postures(BODY, q)
    assert s.final.shape == (4, 5) and s.as_columns().shape == (4, 5, len(rula.SCORE_COLUMNS))
    for i in range(4):
        for j in range(5):
            mi, si = rula.score_postures(BODY, q[i, j])
            np.testing.assert_array_equal(si.as_columns(), s.as_columns()[i, j])
            np.testing.assert_allclose(np.array(mi), np.array(m)[:, i, j])


def test_bad_postures_raise():
    with pytest.raises(ValueError, match="shape"):
        rula.measure(BODY, np.zeros(9))
    with pytest.raises(ValueError, match="non-finite"):
        rula.measure(BODY, np.full(10, np.nan))


def test_summary_reports_the_maximum_and_time_at_each_level():
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    s = rula.worksheet(rula.WorksheetInput(
        upper_arm_flexion_deg=np.array([0.0, 0.0, 100.0, 100.0, 0.0]), lower_arm_flexion_deg=80.0,
        wrist_flexion_deg=0.0, neck_flexion_deg=5.0, trunk_flexion_deg=np.array([0.0, 70.0, 70.0, 0.0, 0.0]),
        upper_arm_abducted=np.array([False, False, True, False, False])))
    summary = rula.summarize(s, t)
    finals = s.final.tolist()
    assert summary["max_score"] == max(finals) and summary["max_first_at_t_s"] == float(t[finals.index(max(finals))])
    assert summary["max_action_level"] == int(rula.action_level(max(finals)))
    assert summary["interpretation"] == rula.ACTION_LEVELS[summary["max_action_level"]]
    fractions = summary["fraction_of_time_per_action_level"]
    levels = s.action_level.tolist()
    assert fractions == pytest.approx({str(k): levels.count(k) / 5 for k in (1, 2, 3, 4)})
    assert summary["step_score_max"]["upper_arm"] == 5


def test_time_weights_follow_the_timestamps():
    # each sample holds until the next; the last for the median step, 1.5 s
    np.testing.assert_allclose(rula.time_weights([0.0, 1.0, 3.0]), np.array([1.0, 2.0, 1.5]) / 4.5)
    np.testing.assert_allclose(rula.time_weights([5.0]), [1.0])


# --------------------------------------------------------------------------- the surrogate


def _working_posture() -> np.ndarray:
    return posture(**WORKING_POSTURE_DEG)


def _distance(q, settings=rula.SurrogateSettings()):
    exact = rula.score_postures(BODY, q)[1].final
    smooth = rula.surrogate_scores(BODY, q, settings=settings)
    return float(np.mean(np.abs(smooth - exact))), float(np.mean(np.rint(smooth) == exact))


def test_surrogate_distance_on_uniform_postures():
    q = sample_uniform(np.random.default_rng(20221213), 20_000)
    mae, agreement = _distance(q)
    print(f"\nsurrogate vs exact, uniform within the limits: mean |diff| {mae:.3f}, agreement {agreement:.1%}")
    assert mae < 0.2 and agreement > 0.9


def test_surrogate_distance_near_the_working_posture():
    rng = np.random.default_rng(20221214)
    q = np.clip(_working_posture() + np.deg2rad(rng.uniform(-10.0, 10.0, (20_000, 10))), LOWER, UPPER)
    mae, agreement = _distance(q)
    print(f"\nsurrogate vs exact, working posture +-10 deg: mean |diff| {mae:.3f}, agreement {agreement:.1%}")
    assert mae < 0.25 and agreement > 0.8


def test_surrogate_tends_to_the_exact_score():
    q = sample_uniform(np.random.default_rng(5), 5_000)
    narrow = rula.SurrogateSettings(angle_width_deg=0.01, distance_width_m=1e-5)
    mae, agreement = _distance(q, narrow)
    assert mae < 0.005 and agreement > 0.999
    wide = _distance(q, rula.SurrogateSettings(angle_width_deg=6.0))[0]
    assert wide > _distance(q)[0] > mae


def test_surrogate_follows_the_profile():
    q = _working_posture()
    light = float(rula.surrogate_scores(BODY, q))
    heavy = float(rula.surrogate_scores(BODY, q,
                                        rula.RulaProfile(load_kg=12.0, load_pattern="static", muscle_use=True)))
    assert 1.0 <= light < heavy <= 7.0


def test_surrogate_on_casadi_matches_numpy_and_has_gradients():
    ca = pytest.importorskip("casadi")
    f = rula.surrogate_function(BODY)
    q = sample_uniform(np.random.default_rng(7), 20)
    np.testing.assert_allclose([float(f(x)) for x in q], rula.surrogate_scores(BODY, q), rtol=1e-12, atol=1e-12)
    x = ca.SX.sym("x", 10)
    gradient = ca.Function("g", [x], [ca.gradient(f(x), x)])
    g = np.array(gradient(_working_posture())).ravel()
    assert np.all(np.isfinite(g)) and np.linalg.norm(g) > 0
    step = 1e-6
    e = np.zeros(10)
    e[4] = step  # shoulder flexion
    numeric = (float(f(_working_posture() + e)) - float(f(_working_posture() - e))) / (2 * step)
    assert g[4] == pytest.approx(numeric, rel=1e-5, abs=1e-8)


# --------------------------------------------------------------------------- the command


def _parser():
    from graphpose.app.cli import rula as cli_rula

    parser = argparse.ArgumentParser(prog="graphpose")
    cli_rula.register(parser.add_subparsers(dest="command", required=True))
    return parser


def _run(*argv):
    args = _parser().parse_args(["rula", *map(str, argv)])
    return args.handler(args)


HEADER = "t," + ",".join(f"{name}_deg" for name in JOINT_NAMES)


def _write(path, rows, header=HEADER):
    path.write_text(header + "\n" + "\n".join(rows) + "\n", encoding="utf-8")
    return path


def _row(t, degrees=None):
    values = np.zeros(10) if degrees is None else degrees
    return ",".join([f"{t:g}"] + [f"{v:g}" for v in values])


def test_command_scores_a_posture_file(tmp_path, capsys):
    from graphpose.app.cli.demo import demo_motion

    t = np.arange(0.0, 2.0, 1 / 30)
    q, _ = demo_motion(t)
    posture_csv = _write(tmp_path / "posture.csv", [_row(ti, np.rad2deg(qi)) for ti, qi in zip(t, q)])
    assert _run(posture_csv, "--out", tmp_path / "out") == 0
    printed = capsys.readouterr().out
    assert "max grand score" in printed and "action level" in printed
    scores = np.loadtxt(tmp_path / "out" / "rula_scores.csv", delimiter=",", skiprows=1)
    header = (tmp_path / "out" / "rula_scores.csv").read_text().splitlines()[0].split(",")
    assert header == ["t", *rula.SCORE_COLUMNS] and scores.shape == (t.size, 1 + len(rula.SCORE_COLUMNS))
    written = np.deg2rad(np.loadtxt(posture_csv, delimiter=",", skiprows=1)[:, 1:])
    expected = rula.score_postures(_demo_body(), written)[1].as_columns()
    np.testing.assert_array_equal(scores[:, 1:], expected)
    summary = json.loads((tmp_path / "out" / "rula_summary.json").read_text())
    assert summary["max_score"] == int(scores[:, 1 + rula.SCORE_COLUMNS.index("final")].max())
    assert set(summary["fraction_of_time_per_action_level"]) == {"1", "2", "3", "4"}
    assert sum(summary["fraction_of_time_per_action_level"].values()) == pytest.approx(1.0)
    profile = rula.profile_description(rula.RulaProfile(), rula.RulaThresholds())["profile"]
    assert summary["profile"] == json.loads(json.dumps(profile))
    measured = (tmp_path / "out" / "rula_measurements.csv").read_text().splitlines()[0].split(",")
    assert measured == ["t", *rula.MEASUREMENT_COLUMNS]


def _demo_body():
    from graphpose.model.kinematics import SegmentLengths

    return BodyModel(SegmentLengths.from_stature(1.71))


def test_command_profile_options(tmp_path):
    posture_csv = _write(tmp_path / "p.csv",
                         [_row(0.0, np.rad2deg(_working_posture())), _row(0.1, np.rad2deg(_working_posture()))])
    _run(posture_csv, "--out", tmp_path / "a")
    _run(posture_csv, "--out", tmp_path / "b", "--load-kg", "12", "--load-pattern", "static", "--muscle-use",
         "--neck-flexion", "25", "--trunk", "profile")
    a = json.loads((tmp_path / "a" / "rula_summary.json").read_text())
    b = json.loads((tmp_path / "b" / "rula_summary.json").read_text())
    assert b["max_score"] > a["max_score"]
    assert b["profile"]["load_kg"] == 12.0 and b["profile"]["trunk"] == "profile"
    assert b["step_score_max"]["neck"] == 3 and b["step_score_max"]["force_a"] == 3


def test_command_writes_next_to_the_input_by_default(tmp_path):
    posture_csv = _write(tmp_path / "p.csv", [_row(0.0), _row(0.5)])
    assert _run(posture_csv) == 0
    assert (tmp_path / "rula_summary.json").exists()


def test_command_help_mentions_the_outputs(capsys):
    with pytest.raises(SystemExit):
        _parser().parse_args(["rula", "--help"])
    text = capsys.readouterr().out
    assert "rula_scores.csv" in text and "McAtamney" in text and "--load-kg" in text


@pytest.mark.parametrize("header, rows, message", [
    (HEADER.replace(",wrist_deviation_deg", ""), ["0" + ",0" * 9],
     r"p\.csv:1: missing column\(s\) wrist_deviation_deg"),
    (HEADER.replace("elbow_flexion_deg,forearm_pronation_deg", "forearm_pronation_deg,elbow_flexion_deg"),
     [_row(0.0)], r"p\.csv:1: columns out of order: column 8 is 'forearm_pronation_deg'"),
    (HEADER + ",extra_deg", [_row(0.0) + ",0"], r"p\.csv:1: unexpected column\(s\) extra_deg"),
    (HEADER, [_row(0.0), "0.1,1,2,x,4,5,6,7,8,9,10"],
     r"p\.csv:3: column torso_axial_rotation_deg: 'x' is not a number"),
    (HEADER, [_row(0.0), "", _row(0.1).replace(",0,0,0", ",nan,0,0", 1)], r"p\.csv:4: column \w+: nan is not a finite"),
    (HEADER, [_row(0.0), "0.1,1,2"], r"p\.csv:3: 3 values where the header has 11"),
    (HEADER, [_row(0.0), _row(0.0)], r"p\.csv:3: t = 0 s does not increase"),
    (HEADER, [], r"p\.csv: no data rows"),
    ("", [], r"p\.csv:1: empty file"),
])
def test_command_rejects_bad_files(tmp_path, header, rows, message):
    posture_csv = tmp_path / "p.csv"
    posture_csv.write_text((header + "\n" if header else "") + "\n".join(rows), encoding="utf-8")
    with pytest.raises(ValueError, match=message):
        _run(posture_csv, "--out", tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_command_warns_about_radians(tmp_path, capsys):
    radians = _working_posture()
    posture_csv = _write(tmp_path / "p.csv", [_row(0.0, radians), _row(0.1, radians)])
    assert _run(posture_csv, "--out", tmp_path / "out") == 0
    assert "is this file in radians?" in capsys.readouterr().err
    with pytest.warns(UserWarning, match="radians"):
        read_posture_file(posture_csv)


def test_reader_warns_outside_the_joint_limits(tmp_path):
    degrees = np.rad2deg(_working_posture())
    degrees[6] = 175.0
    posture_csv = _write(tmp_path / "p.csv", [_row(0.0, degrees)])
    with pytest.warns(UserWarning, match=r"p\.csv:2: elbow_flexion_deg = 175 deg"):
        t, q, q_std = read_posture_file(posture_csv)
    assert q[0, 6] == pytest.approx(np.deg2rad(175.0))


def test_reader_is_quiet_on_good_files(tmp_path):
    posture_csv = _write(tmp_path / "p.csv", [_row(0.0, np.rad2deg(_working_posture())), _row(0.0333, np.zeros(10))])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t, q, q_std = read_posture_file(posture_csv)
    np.testing.assert_allclose(q[0], _working_posture(), atol=1e-6)

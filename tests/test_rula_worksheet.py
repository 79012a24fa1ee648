"""RULA's worksheet (McAtamney & Corlett 1993): Tables A, B and C cell by cell (printed and
through the worksheet), every band on both sides of its edges, the adjustments, hand-worked
worksheets, and the task summary over time.

The measurements from postures are in test_rula_measurements.py, the surrogate in
test_rula_surrogate.py, the ``graphpose rula`` command in test_rula_command.py."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from graphpose import ergonomics as rula

# --------------------------------------------------------------------------- the tables
# An independent copy, typed as the tables are printed (McAtamney & Corlett 1993, Table 1 =
# Table A, Table 2 = Table B, the grand-score table of the Figure 3 score sheet = Table C), in
# the cell values that the copies claiming the paper agree on (see graphpose/ergonomics/__init__.py).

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

# --------------------------------------------------------------------------- the task summary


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

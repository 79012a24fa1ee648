"""RULA's measurements from postures: the posture mapping checked against the landmarks on
constructed postures, each step's score from postures on both sides of its band edges (exact
worksheet and default tolerance), the profile and thresholds, and batching."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import BODY, posture
from graphpose import ergonomics as rula
from graphpose.model.geometry import Transform
from graphpose.model.joints import JOINT_NAMES, sample_uniform
from graphpose.model.kinematics import BodyModel, forward_kinematics

# --------------------------------------------------------------------------- the mapping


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

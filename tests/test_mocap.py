"""Motion-capture readers (BVH, TRC, C3D, graphpose CSV) on real files, their failures on bad
ones, and the mapping of file names onto the model's landmarks."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from graphpose.io.mocap import (
    CMU_UNIT_M,
    DEFAULT_MAPPING,
    HAND_FRAME_CMU,
    Y_UP_TO_Z_UP,
    MarkerTrajectories,
    bvh_forward_kinematics,
    model_landmarks,
    parse_bvh,
    read_bvh,
    read_c3d,
    read_mocap,
    read_points_csv,
    read_trc,
)
from graphpose.model.kinematics import LANDMARKS

MOCAP = Path(__file__).parent / "data" / "mocap"
BVH = MOCAP / "62_01_first181.bvh"
TRC = MOCAP / "S00_P00_T01_BalancingTrial_0-100.trc"
C3D = MOCAP / "kinematics_racing_full.c3d"


def y_up(v) -> np.ndarray:
    """A y-up file's (x, y, z) in graphpose's world: (z, x, y)."""
    v = np.asarray(v, dtype=float)
    return v[..., [2, 0, 1]]


# --- BVH -------------------------------------------------------------------------------------


def test_bvh_clip_header_names_rate_and_the_dropped_reference_pose():
    m = read_bvh(BVH)
    assert m.format == "bvh"
    assert len(m) == 180                          # 181 rows, frame 0 (the cgspeed reference pose) dropped
    assert m.frame is not None and m.frame[0] == 1 and m.frame[-1] == 180
    assert m.rate == pytest.approx(120.0, rel=1e-4)
    assert m.t[0] == pytest.approx(0.0083333)     # the file's clock: frame 1
    assert np.allclose(np.diff(m.t), 0.0083333)
    for name in ("Hips", "LeftUpLeg", "RightUpLeg", "Spine1", "RightArm", "RightForeArm", "RightHand",
                 "RightHandIndex1_End", "Head_End"):
        assert name in m.names
    assert len([n for n in m.names if not n.endswith("_End")]) == 31  # 31 joints, 96 channels
    assert any("reference pose" in note for note in m.notes)
    kept = read_bvh(BVH, reference_frame="keep")
    assert len(kept) == 181 and kept.t[0] == 0.0
    assert np.array_equal(kept.positions[1:], m.positions)


def test_bvh_known_values_units_and_axes():
    m = read_bvh(BVH)
    # MOTION rows 1 and 2 of 62_01 start "5.1638 17.4712 -14.0208" and "5.1714 17.4854 -14.0329":
    # the root position, CMU units, y up.
    assert np.allclose(m.point("Hips")[:2],
                       y_up([[5.1638, 17.4712, -14.0208], [5.1714, 17.4854, -14.0329]]) * CMU_UNIT_M, atol=1e-12)
    in_file_units = read_bvh(BVH, scale=1.0)
    assert np.allclose(in_file_units.positions * CMU_UNIT_M, m.positions)
    assert np.allclose(read_bvh(BVH, scale="cm").positions, in_file_units.positions * 0.01)
    z_up = read_bvh(BVH, up="z")
    assert np.allclose(z_up.positions, m.positions @ np.linalg.inv(Y_UP_TO_Z_UP).T)
    # A standing adult: hips ~0.9 m above the feet, the head above them, world z up.
    hips, head = m.point("Hips")[:, 2], m.point("Head_End")[:, 2]
    foot = np.minimum(m.point("LeftToeBase")[:, 2], m.point("RightToeBase")[:, 2])
    assert np.all((hips - foot > 0.75) & (hips - foot < 1.05))
    assert np.all(head - hips > 0.4)


def test_bvh_bones_keep_their_offset_lengths_in_every_frame():
    m = read_bvh(BVH)
    upper_arm = np.linalg.norm(m.point("RightForeArm") - m.point("RightArm"), axis=-1)
    forearm = np.linalg.norm(m.point("RightHand") - m.point("RightForeArm"), axis=-1)
    assert np.allclose(upper_arm, 5.25035 * CMU_UNIT_M, atol=1e-9)   # OFFSET -5.25035 0 0
    assert np.allclose(forearm, 3.58884 * CMU_UNIT_M, atol=1e-9)     # OFFSET -3.58884 0 0


def test_bvh_forward_kinematics_matches_a_per_frame_reference():
    """Each joint: R = R_parent Rz Ry Rx (channels in file order), p = p_parent + R_parent offset."""
    clip = parse_bvh(BVH)
    positions, rotations = bvh_forward_kinematics(clip)
    for f in (0, 1, 97, 180):
        R_ref, p_ref = {}, {}
        for j, joint in enumerate(clip.joints):
            values = clip.motion[f, joint.channel_start:joint.channel_start + len(joint.channels)]
            rot = [(c[0], v) for c, v in zip(joint.channels, values) if c.endswith("rotation")]
            local = (Rotation.from_euler("".join(a for a, _ in rot), [v for _, v in rot], degrees=True).as_matrix()
                     if rot else np.eye(3))  # upper case = intrinsic: R = R_a1 R_a2 R_a3
            translation = np.array(joint.offset)
            for c, v in zip(joint.channels, values):
                if c.endswith("position"):
                    translation["XYZ".index(c[0])] += v
            if joint.parent < 0:
                R_ref[j], p_ref[j] = local, translation
            else:
                R_ref[j] = R_ref[joint.parent] @ local
                p_ref[j] = p_ref[joint.parent] + R_ref[joint.parent] @ translation
            assert np.allclose(positions[f, j], p_ref[j], atol=1e-9), joint.name
            assert np.allclose(rotations[f, j], R_ref[j], atol=1e-12), joint.name


def test_bvh_hand_orientation_in_the_model_convention():
    """At the BVH rest pose (T-pose, palm down, thumb forward) the hand frame from HAND_FRAME_CMU
    has x along the thumb (forward), y from the fingers to the wrist, z out of the back of the hand."""
    m = read_bvh(BVH)
    points = model_landmarks(m)
    assert points.sources["hand"] == "orientation of RightHand"
    R = points.hand_rotation
    assert R is not None
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-12)
    # y of the hand is along the forearm, toward the elbow (CMU's wrists barely bend) ...
    forearm = m.point("RightForeArm") - m.point("RightHand")
    forearm /= np.linalg.norm(forearm, axis=-1, keepdims=True)
    assert np.all(np.sum(R[:, :, 1] * forearm, axis=-1) > np.cos(np.deg2rad(5.0)))
    # ... and x toward the thumb.
    thumb = m.point("RThumb_End") - m.point("RightHand")
    thumb -= np.sum(thumb * R[:, :, 1], axis=-1, keepdims=True) * R[:, :, 1]
    thumb /= np.linalg.norm(thumb, axis=-1, keepdims=True)
    assert np.all(np.sum(R[:, :, 0] * thumb, axis=-1) > 0.85)
    # The rest pose itself: joint frame = file frame; thumb end site is forward (+z_file) and outward (-x_file).
    assert np.allclose(HAND_FRAME_CMU @ [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])   # hand x = file +z (forward)
    assert np.allclose(HAND_FRAME_CMU @ [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])   # hand y = file +x (toward the body)
    assert np.isclose(np.linalg.det(HAND_FRAME_CMU), 1.0)


def test_bvh_mapping_onto_the_model_landmarks():
    m = read_bvh(BVH)
    points = model_landmarks(m)
    assert points.sources["MidHip"] == "mean(LeftUpLeg + RightUpLeg)"
    assert points.sources["Neck"] == "mean(RightArm + LeftArm)"
    assert (points.sources["RShoulder"], points.sources["RElbow"], points.sources["RWrist"]) == \
        ("RightArm", "RightForeArm", "RightHand")
    assert points.sources["Grasp"] == ""
    observed = points.observed()
    assert observed[:, :5].all() and not observed[:, 5].any()
    assert np.allclose(points.points[:, 0], 0.5 * (m.point("LeftUpLeg") + m.point("RightUpLeg")))
    assert np.allclose(points.hips[:, 0], m.point("RightUpLeg"))


@pytest.mark.parametrize("cut, message", [
    (lambda lines: lines[:-40], r"the header promises 181 frames but the file ends after 141"),
    (lambda lines: lines[:-1] + [" ".join(lines[-1].split()[:50])], r"frame 180 has 50 values, the hierarchy has 96"),
    (lambda lines: lines[:100], r"no MOTION section"),
    (lambda lines: [line.replace("OFFSET -5.25035", "OFFSET -5.2x035") for line in lines], r"expected a number"),
    (lambda lines: [line.replace("Frame Time: .0083333", "Frame Time: 0") for line in lines], r"positive frame time"),
    (lambda lines: ["HIERARCHY", "ROOT Hips", "{", "\tOFFSET 0 0 0", "MOTION", "Frames: 1", "Frame Time: 0.1", "0"],
     r"ends early"),
])
def test_bad_bvh_files_raise_naming_the_file_and_line(tmp_path: Path, cut, message):
    lines = BVH.read_text().splitlines()
    bad = tmp_path / "bad.bvh"
    bad.write_text("\n".join(cut(lines)) + "\n")
    with pytest.raises(ValueError, match=rf"{re.escape(str(bad))}:\d+: .*{message}"):
        read_bvh(bad)


def test_truncated_bvh_names_the_last_line(tmp_path: Path):
    lines = BVH.read_text().splitlines()
    bad = tmp_path / "truncated.bvh"
    bad.write_text("\n".join(lines[:-40]) + "\n")
    with pytest.raises(ValueError) as info:
        read_bvh(bad)
    assert f"{bad}:{len(lines) - 40}:" in str(info.value)


# --- TRC -------------------------------------------------------------------------------------


def test_trc_header_names_rate_units_and_known_values():
    m = read_trc(TRC)
    assert m.format == "trc" and len(m) == 100 and m.rate == 60.0
    assert m.names[:3] == ("RHip", "RKnee", "RAnkle") and m.names[-1] == "LWrist" and len(m.names) == 21
    assert m.frame is not None and m.frame[0] == 1 and m.t[0] == pytest.approx(1 / 60)
    # Row 1: RHip -0.06497214796810755 0.9015045550714222 -1.4005886926185436 (m, y up).
    assert np.allclose(m.point("RHip")[0], y_up([-0.06497214796810755, 0.9015045550714222, -1.4005886926185436]))
    assert not np.isnan(m.positions).any()
    # A standing subject: the shoulders about 0.5 m above the hips, world z up.
    assert np.all(m.point("RShoulder")[:, 2] - m.point("RHip")[:, 2] > 0.4)


def _trc_lines() -> list[str]:
    return TRC.read_text().splitlines()


def _write(tmp_path: Path, lines: list[str], name: str = "bad.trc") -> Path:
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def test_trc_gaps_and_millimetres(tmp_path: Path):
    lines = _trc_lines()
    lines[2] = lines[2].replace("\tm\t", "\tmm\t")
    row = lines[7].split("\t")
    row[2:5] = ["", "", ""]             # RHip missing in frame 3
    row[5] = "NaN"                       # one coordinate of RKnee
    lines[7] = "\t".join(row)
    m = read_trc(_write(tmp_path, lines, "gaps.trc"))
    reference = read_trc(TRC)
    assert np.isnan(m.point("RHip")[2]).all() and np.isnan(m.point("RKnee")[2]).any()
    assert np.isclose(np.mean(np.isnan(m.positions)), 4 / (100 * 21 * 3))
    ok = ~np.isnan(m.positions)
    assert np.allclose(m.positions[ok], reference.positions[ok] / 1000.0)
    points = model_landmarks(m)
    assert np.isnan(points.points[2, 0]).all()       # MidHip needs both hips
    assert np.isfinite(points.points[3, 0]).all()


@pytest.mark.parametrize("edit, line, message", [
    (lambda L: ["PathType\t4"] + L[1:], 1, "not a TRC file"),
    (lambda L: L[:1] + [L[1].replace("NumMarkers", "Markers")] + L[2:], 2, "NumMarkers"),
    (lambda L: L[:2] + [L[2].replace("\tm\t", "\tfeet\t")] + L[3:], 3, "unknown Units"),
    (lambda L: L[:3] + [L[3].replace("\tLWrist", "")] + L[4:], 4, "20 marker names but NumMarkers is 21"),
    (lambda L: L[:3] + [L[3].replace("Frame#", "Frame")] + L[4:], 4, "Frame#"),
    (lambda L: L[:4] + [L[4].replace("Z21", "W21")] + L[5:], 5, "coordinate line"),
    (lambda L: L[:-3], 102, "NumFrames 100, the file has 97 rows"),
    (lambda L: L[:20] + ["\t".join(L[20].split("\t")[:30])] + L[21:], 21, "expected 65 tab-separated values"),
    (lambda L: L[:9] + [L[9].replace("\t", "\tx", 1)] + L[10:], 10, "Time: 'x"),
])
def test_bad_trc_files_raise_naming_the_file_and_line(tmp_path: Path, edit, line, message):
    bad = _write(tmp_path, edit(_trc_lines()))
    with pytest.raises(ValueError, match=rf"{re.escape(str(bad))}:{line}: .*{re.escape(message)}"):
        read_trc(bad)


def test_trc_mapping_uses_the_hips_and_the_mid_shoulder_neck():
    m = read_trc(TRC)
    points = model_landmarks(m)
    assert points.sources["MidHip"] == "mean(RHip + LHip)"
    assert points.sources["Neck"] == "mean(RShoulder + LShoulder)"   # the model's Neck, not BODY_25B's
    assert points.hand_rotation is None and points.sources["hand"] == ""
    assert np.allclose(points.points[:, 1], 0.5 * (m.point("RShoulder") + m.point("LShoulder")))


# --- C3D -------------------------------------------------------------------------------------


def test_c3d_labels_rate_units_gaps_and_known_values():
    ezc3d = pytest.importorskip("ezc3d", reason="C3D needs the c3d extra (ezc3d)")
    m = read_c3d(C3D, up="y")
    assert m.format == "c3d" and len(m) == 700
    assert m.rate == pytest.approx(69.9926, abs=1e-4)
    assert len(m.names) == 46
    for name in ("AcromionR", "MedialEpicondyleR", "LateralEpicondyleR", "RadialStyloidR", "UlnarStyloidR",
                 "WheelchairFront", "Sternum"):
        assert name in m.names
    assert np.isclose(np.mean(np.isnan(m.positions)), 0.198, atol=0.005)      # ~20% gaps
    assert np.isnan(m.point("Probe1")).all()
    assert np.mean(np.isnan(m.point("Sternum")[:, 0])) > 0.9
    assert not np.isnan(m.point("AcromionR")).any()
    raw = ezc3d.c3d(str(C3D))["data"]["points"]                               # (4, 46, 700), m, y up
    assert np.allclose(m.point("AcromionR"), y_up(raw[:3, m.index("AcromionR")].T))
    assert m.t[1] - m.t[0] == pytest.approx(1 / 69.99261474609375)
    # y up: the athlete's acromion is ~1 m above the floor, and world z is the file's y.
    assert 0.7 < np.median(m.point("AcromionR")[:, 2]) < 1.2


def test_c3d_anatomical_landmark_mapping():
    pytest.importorskip("ezc3d", reason="C3D needs the c3d extra (ezc3d)")
    m = read_c3d(C3D, up="y")
    points = model_landmarks(m)
    assert points.sources["RShoulder"] == "AcromionR"
    assert points.sources["RElbow"] == "mean(MedialEpicondyleR + LateralEpicondyleR)"
    assert points.sources["RWrist"] == "mean(RadialStyloidR + UlnarStyloidR)"
    assert points.sources["MidHip"] == points.sources["Neck"] == ""   # no hips, no left acromion
    assert np.allclose(points.points[:, 3], 0.5 * (m.point("MedialEpicondyleR") + m.point("LateralEpicondyleR")))
    # The epicondyles are ~8 cm apart; upper arm and forearm ~26 cm.
    assert np.median(np.linalg.norm(m.point("MedialEpicondyleR") - m.point("LateralEpicondyleR"), axis=-1)) == \
        pytest.approx(0.080, abs=0.01)


def test_c3d_that_is_not_one(tmp_path: Path):
    pytest.importorskip("ezc3d", reason="C3D needs the c3d extra (ezc3d)")
    bad = tmp_path / "bad.c3d"
    bad.write_bytes(b"not a c3d file" * 10)
    with pytest.raises(ValueError, match=re.escape(str(bad))):
        read_c3d(bad)


# --- graphpose CSV and the mapping ---------------------------------------------------------------


def _write_points_csv(path: Path, names, t, points) -> None:
    header = ["t"] + [f"{n}_{a}_m" for n in names for a in "xyz"]
    rows = np.column_stack([t, np.asarray(points).reshape(len(t), -1)])
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(f"{v:.9g}" for v in row) for row in rows) + "\n")


def test_points_csv_round_trip_and_gaps(tmp_path: Path, rng):
    names = list(LANDMARKS) + ["LHip"]
    t = np.arange(5) / 30.0
    points = rng.normal(size=(5, len(names), 3))
    points[2, 1] = np.nan
    path = tmp_path / "keypoints3d.csv"
    _write_points_csv(path, names, t, points)
    m = read_points_csv(path)
    assert m.names == tuple(names) and m.rate == pytest.approx(30.0)
    assert np.allclose(m.positions, points, equal_nan=True, atol=1e-8)
    assert read_mocap(path).format == "csv"
    mapped = model_landmarks(m)
    assert mapped.sources["MidHip"] == "MidHip" and mapped.sources["Neck"] == "Neck"
    assert mapped.sources["RHip"] == "" and mapped.sources["LHip"] == "LHip"


@pytest.mark.parametrize("header, row, line, message", [
    ("time,A_x_m,A_y_m,A_z_m", "0,1,2,3", 1, "first column must be 't'"),
    ("t,A_x_m,A_y_m", "0,1,2", 1, "no A_z_m column"),
    ("t,A_x_m,A_y_m,A_z_m,B_w", "0,1,2,3,4", 1, "is not <name>_x_m"),
    ("t,A_x_m,A_y_m,A_z_m", "0,1,two,3", 2, "'two' is not a number"),
    ("t,A_x_m,A_y_m,A_z_m", "0,1,2", 2, "3 values, the header has 4 columns"),
])
def test_bad_points_csv_raise_naming_the_file_and_line(tmp_path: Path, header, row, line, message):
    path = tmp_path / "bad.csv"
    path.write_text(f"{header}\n{row}\n")
    with pytest.raises(ValueError, match=rf"{re.escape(str(path))}:{line}: .*{re.escape(message)}"):
        read_points_csv(path)


def test_missing_landmark_raises_naming_the_file_and_header_line(tmp_path: Path):
    names = ["MidHip", "Neck", "RShoulder", "RWrist"]      # no RElbow
    path = tmp_path / "no_elbow.csv"
    _write_points_csv(path, names, np.arange(3.0), np.zeros((3, 4, 3)))
    with pytest.raises(ValueError, match=rf"{re.escape(str(path))}:1: cannot find the landmark\(s\) RElbow"):
        model_landmarks(read_points_csv(path))
    trc = _trc_lines()
    trc[3] = trc[3].replace("RElbow", "RElbo")
    with pytest.raises(ValueError, match=r"bad.trc:4: cannot find the landmark\(s\) RElbow .*the file has .*RElbo"):
        model_landmarks(read_trc(_write(tmp_path, trc)))


def test_mapping_overrides_prefixes_and_case():
    names = ("Subj:rsho", "Subj:RELB", "Subj:RWRA", "Subj:RWRB", "Subj:LSHO", "Subj:Other")
    points = np.arange(6 * 3, dtype=float).reshape(1, 6, 3)
    m = MarkerTrajectories(np.array([0.0]), names, points, "x.c3d", "c3d")
    mapped = model_landmarks(m)
    assert mapped.sources["RShoulder"] == "Subj:rsho"
    assert mapped.sources["RWrist"] == "mean(Subj:RWRA + Subj:RWRB)"
    assert mapped.sources["Neck"] == "mean(Subj:rsho + Subj:LSHO)"
    custom = model_landmarks(m, DEFAULT_MAPPING.replaced({"RShoulder": ["Other"], "Neck": ["Other", "LSHO"]}))
    assert np.allclose(custom.points[0, 2], points[0, 5])
    assert np.allclose(custom.points[0, 1], 0.5 * (points[0, 5] + points[0, 4]))
    with pytest.raises(ValueError, match="unknown landmark 'Elbow'"):
        DEFAULT_MAPPING.replaced({"Elbow": ["RELB"]})


def test_read_mocap_dispatch_and_errors(tmp_path: Path):
    assert read_mocap(BVH).format == "bvh" and read_mocap(TRC).format == "trc"
    with pytest.raises(ValueError, match="unknown motion-capture format 'xyz'"):
        read_mocap(tmp_path / "a.xyz")
    with pytest.raises(ValueError, match="a scale applies to BVH files only"):
        read_mocap(TRC, scale="mm")
    with pytest.raises(ValueError, match="unknown unit 'furlong'"):
        read_bvh(BVH, scale="furlong")
    with pytest.raises(ValueError, match="up must be 'y' or 'z'"):
        read_trc(TRC, up="x")  # type: ignore[arg-type]
    inches, units = read_bvh(BVH, scale="in"), read_bvh(BVH, scale=1.0)
    assert math.isclose(inches.positions[0, 0, 0] / units.positions[0, 0, 0], 0.0254)

"""The OpenSim files of an estimate: the .trc in Pose2Sim's format, the .mot, and the generated
.osim model, checked with OpenSim itself (markers within 1 mm of keypoints3d.csv) and, without
it, by walking the .osim's joints in numpy against graphpose's forward kinematics."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from graphpose.app.cli.main import main
from graphpose.io.opensim_files import Y_UP, mot_text, osim_text, trc_text
from graphpose.model.geometry import Transform
from graphpose.model.joints import JOINT_NAMES, LOWER, UPPER, sample_uniform
from graphpose.model.kinematics import LANDMARKS, BodyModel, SegmentLengths, forward_kinematics


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("osim")
    assert main(["simulate", str(root / "S"), "--task", "a", "--subject", "4", "--seed", "2", "--duration", "2"]) == 0
    out = root / "est"
    assert main(["estimate", str(root / "S"), "--backend", "pf", "--particles", "100", "--out", str(out)]) == 0
    return out


def _keypoints(out):
    data = np.loadtxt(out / "keypoints3d.csv", delimiter=",", skiprows=1, ndmin=2)
    return data[:, 0], data[:, 1:].reshape(len(data), len(LANDMARKS), 3)


def test_every_estimate_writes_the_opensim_files(run):
    for name in ("keypoints3d.trc", "posture.mot", "model.osim"):
        assert (run / name).is_file()


def test_the_trc_has_pose2sims_header_mm_and_y_up(run):
    lines = (run / "keypoints3d.trc").read_text().splitlines()
    t, points = _keypoints(run)
    assert lines[0] == "PathFileType\t4\t(X/Y/Z)\tkeypoints3d.trc"
    assert lines[1] == ("DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame"
                        "\tOrigNumFrames")
    values = lines[2].split("\t")
    assert values[2:5] == [str(len(t)), str(len(LANDMARKS)), "mm"] and values[6:] == ["0", str(len(t))]
    assert float(values[0]) == pytest.approx((len(t) - 1) / (t[-1] - t[0]), rel=1e-5)
    assert lines[3] == "Frame#\tTime\t" + "\t\t\t".join(LANDMARKS) + "\t\t"
    assert lines[4] == "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, len(LANDMARKS) + 1))
    rows = np.array([line.split("\t") for line in lines[5:]], dtype=float)
    np.testing.assert_array_equal(rows[:, 0], np.arange(1, len(t) + 1))
    np.testing.assert_allclose(rows[:, 1], t, rtol=1e-8)
    # Y up: the world's z (height) is the .trc's Y, in millimetres
    np.testing.assert_allclose(rows[:, 2:].reshape(len(t), -1, 3)[..., 1], 1000 * points[..., 2], atol=1e-5)


def test_the_mot_is_an_opensim_storage_in_degrees(run):
    lines = (run / "posture.mot").read_text().splitlines()
    assert lines[:6] == ["posture", "version=1", f"nRows={len(lines) - 7}", "nColumns=11", "inDegrees=yes",
                         "endheader"]
    assert lines[6].split("\t") == ["time", *JOINT_NAMES]
    posture = np.loadtxt(run / "posture.csv", delimiter=",", skiprows=1, ndmin=2)
    np.testing.assert_allclose(np.array([line.split("\t") for line in lines[7:]], dtype=float), posture[:, :11],
                               rtol=1e-8, atol=1e-9)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    x, y, z = axis / np.linalg.norm(axis)
    K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _xyz(angles) -> np.ndarray:
    a, b, c = angles
    return (_rotation(np.array([1.0, 0, 0]), a) @ _rotation(np.array([0, 1.0, 0]), b)
            @ _rotation(np.array([0, 0, 1.0]), c))


def _find(element: ET.Element, path: str) -> ET.Element:
    """``element.find(path)``, failing with the element's tag and name when the .osim lacks it."""
    found = element.find(path)
    if found is None:
        raise AssertionError(f"the .osim has no <{path}> in <{element.tag} name={element.get('name')!r}>")
    return found


def _text(element: ET.Element, path: str) -> str:
    """The text of ``element``'s ``path`` child ("" when the tag is empty)."""
    return _find(element, path).text or ""


def _name(element: ET.Element) -> str:
    name = element.get("name")
    if name is None:
        raise AssertionError(f"the .osim's <{element.tag}> has no name attribute")
    return name


def _numbers(element: ET.Element, tag: str) -> np.ndarray:
    return np.array(_text(element, tag).split(), dtype=float)


def _markers_by_walking_the_osim(text: str, values: dict[str, float]) -> dict[str, np.ndarray]:
    """Ground positions of the .osim's markers at coordinate ``values`` (rad), from its XML alone:
    each joint's parent offset frame, then its rotations in order about their (body-fixed) axes."""
    model = _find(ET.fromstring(text), "Model")
    pose = {"ground": (np.eye(3), np.zeros(3))}
    joints = list(_find(model, "JointSet/objects"))
    while len(pose) < len(joints) + 1:
        for joint in joints:
            frames = {_name(f): f for f in _find(joint, "frames")}
            parent_frame = frames[_text(joint, "socket_parent_frame")]
            child = _text(frames[_text(joint, "socket_child_frame")], "socket_parent").split("/")[-1]
            parent = _text(parent_frame, "socket_parent").split("/")[-1]
            if parent not in pose or child in pose:
                continue
            R, p = pose[parent]
            p = p + R @ _numbers(parent_frame, "translation")
            R = R @ _xyz(_numbers(parent_frame, "orientation"))
            transform = joint.find("SpatialTransform")
            for axis in (transform if transform is not None else []):
                names = _text(axis, "coordinates").split()
                if _name(axis).startswith("rotation") and names:
                    R = R @ _rotation(_numbers(axis, "axis"), values[names[0]])
            pose[child] = (R, p)
    return {_name(m): pose[_text(m, "socket_parent_frame").split("/")[-1]][1]
            + pose[_text(m, "socket_parent_frame").split("/")[-1]][0] @ _numbers(m, "location")
            for m in _find(model, "MarkerSet/objects")}


@pytest.mark.parametrize("seed", [0, 1])
def test_the_osim_chain_is_graphposes_forward_kinematics(seed):
    """Independent of OpenSim: the generated joints, axes, order, offsets and markers reproduce the
    model's landmarks (turned Y up) for random postures, another chair and other lengths."""
    body = BodyModel(SegmentLengths.from_stature(1.55 + 0.3 * seed), Transform(
        np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) @ BodyModel().T_world_pelvis.rotation,
        np.array([0.3, -0.2, 0.5])))
    text = osim_text(body)
    for q in sample_uniform(np.random.default_rng(seed), 4):
        walked = _markers_by_walking_the_osim(text, dict(zip(JOINT_NAMES, q)))
        expected = forward_kinematics(body, q).landmarks @ Y_UP.T
        for k, name in enumerate(LANDMARKS):
            np.testing.assert_allclose(walked[name], expected[k], atol=1e-9)
    root = ET.fromstring(text)
    ranges = {c.get("name"): _numbers(c, "range") for c in root.iter("Coordinate")}
    assert list(ranges) == list(JOINT_NAMES)
    np.testing.assert_allclose(np.array(list(ranges.values())), np.column_stack([LOWER, UPPER]))


# Run in a fresh interpreter: the opensim wheel bundles its own CasADi library, which clashes with
# the casadi package's once the particle filter or the NLP has loaded it in this process.
_PLAY = """
import json, sys
import numpy as np
import opensim as osim
from graphpose.io.opensim_files import Y_UP
from graphpose.model.kinematics import LANDMARKS
run = sys.argv[1]
model = osim.Model(run + "/model.osim")
state = model.initSystem()
table = osim.TimeSeriesTable(run + "/posture.mot")
labels = list(table.getColumnLabels())
coordinates, markers = model.getCoordinateSet(), model.getMarkerSet()
positions = []
for row in range(table.getNumRows()):
    values = table.getRowAtIndex(row)
    for k, name in enumerate(labels):
        coordinates.get(name).setValue(state, float(np.deg2rad(values[k])), False)
    model.realizePosition(state)
    positions.append([(Y_UP.T @ np.array([markers.get(n).getLocationInGround(state).get(i) for i in range(3)])).tolist()
                      for n in LANDMARKS])
trc = osim.TimeSeriesTableVec3(run + "/keypoints3d.trc")
first = trc.getRowAtIndex(0)
print(json.dumps({"labels": labels, "in_degrees": table.getTableMetaDataAsString("inDegrees"),
                  "t": list(table.getIndependentColumn()), "positions": positions,
                  "trc_labels": list(trc.getColumnLabels()), "trc_units": trc.getTableMetaDataAsString("Units"),
                  "trc_first": [[first[m].get(i) for i in range(3)] for m in range(len(LANDMARKS))]}))
"""


def test_opensim_plays_the_mot_onto_the_keypoints_within_1_mm(run):
    import importlib.util
    import json
    import subprocess
    import sys

    if importlib.util.find_spec("opensim") is None:
        pytest.skip("the opensim package is not installed (pip install graphpose[opensim])")
    done = subprocess.run([sys.executable, "-c", _PLAY, str(run)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.strip().splitlines()[-1])
    t, points = _keypoints(run)
    assert result["labels"] == list(JOINT_NAMES) and result["in_degrees"] == "yes"
    np.testing.assert_allclose(result["t"], t, rtol=1e-8)
    assert np.abs(np.array(result["positions"]) - points).max() < 1e-3       # metres: within 1 mm
    assert result["trc_labels"] == list(LANDMARKS) and result["trc_units"] == "mm"
    np.testing.assert_allclose(result["trc_first"], 1000 * points[0] @ Y_UP.T, atol=1e-3)


@pytest.mark.parametrize("call, message", [
    (lambda: trc_text("x.trc", np.arange(3.0), np.zeros((3, 5, 3))), "keypoints3d.trc: expected 3 rows"),
    (lambda: mot_text("p", np.arange(2.0), np.full((2, 10), np.nan)), "posture.mot: non-finite"),
])
def test_bad_input_is_refused(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_the_tables_written_line_by_line_are_the_texts(tmp_path, rng):
    from graphpose.io.files import write_lines_atomic
    from graphpose.io.opensim_files import mot_lines, trc_lines, write_opensim_files

    t = np.arange(5) / 30.0
    q = sample_uniform(rng, 5)
    points = forward_kinematics(BodyModel(), q).landmarks
    write_opensim_files(tmp_path, t, q, points, BodyModel())
    assert (tmp_path / "keypoints3d.trc").read_text() == trc_text("keypoints3d.trc", t, points)
    assert (tmp_path / "posture.mot").read_text() == mot_text("posture", t, q)
    assert list(mot_lines("posture", t, q)) == mot_text("posture", t, q).split("\n")[:-1]
    assert len(list(trc_lines("x.trc", t, points))) == 5 + len(t)
    write_lines_atomic(tmp_path / "lines.txt", iter(["a", "", "b"]))
    assert (tmp_path / "lines.txt").read_text() == "a\n\nb\n"

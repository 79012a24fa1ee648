"""Camera calibration against OpenCV's published sample results, synthetic scenes and the CLI."""

from __future__ import annotations

import argparse
import shutil
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from graphpose.app.cli import calibrate as cli_calibrate
from graphpose.calibrate.camera import (
    calibrate_intrinsics,
    detect_aruco_markers,
    extrinsics_from_aruco,
    extrinsics_from_points,
    read_scene_points,
)
from graphpose.io.camera_file import read_camera, write_camera
from graphpose.model.camera import Camera
from graphpose.model.geometry import Transform

DATA = Path(__file__).parent / "data" / "calibration"
CHESSBOARD_IMAGES = sorted(DATA.glob("left[0-9][0-9].jpg"))
ARUCO_IMAGE = DATA / "singlemarkersoriginal.jpg"
ARUCO_IDS = (23, 40, 62, 98, 124, 203)
MARKER_LENGTH = 0.05


def _rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    return float(np.degrees(np.linalg.norm(Transform(R_a.T @ R_b, np.zeros(3)).rvec)))


@pytest.fixture(scope="module")
def reference() -> Iterator[cv2.FileStorage]:
    fs = cv2.FileStorage(str(DATA / "left_intrinsics.yml"), cv2.FILE_STORAGE_READ)
    yield fs
    fs.release()


@pytest.fixture(scope="module")
def intrinsics():
    return calibrate_intrinsics(CHESSBOARD_IMAGES, (9, 6), 0.025, fix_aspect_ratio=True)


# Intrinsics.

def test_chessboard_data_is_the_opencv_sample():
    assert [p.name for p in CHESSBOARD_IMAGES] == [f"left{i:02d}.jpg" for i in (*range(1, 10), *range(11, 15))]


def test_intrinsics_reproduce_opencv_reference(intrinsics, reference):
    # left_intrinsics.yml: OpenCV's calibration sample on these 13 images (9x6, 0.025 m, -a 1).
    # Measured with OpenCV 5.1: fx = fy 535.918 (ref 535.916), cx 342.299 (342.283),
    # cy 235.565 (235.571), RMS 0.39287 (0.39259), distortion within 4.2e-4, per-view RMS
    # within 1.4e-3 px. The tolerances allow about 6x the largest measured deviation, for the
    # small changes of corner detection between OpenCV releases.
    K_ref = reference.getNode("camera_matrix").mat()
    d_ref = reference.getNode("distortion_coefficients").mat().ravel()
    camera = intrinsics.camera
    assert camera.fx == camera.fy
    np.testing.assert_allclose([camera.fx, camera.fy, camera.cx, camera.cy],
                               [K_ref[0, 0], K_ref[1, 1], K_ref[0, 2], K_ref[1, 2]], atol=0.1)
    assert intrinsics.rms == pytest.approx(reference.getNode("avg_reprojection_error").real(), abs=0.002)
    np.testing.assert_allclose(camera.distortion, d_ref, atol=3e-3)
    np.testing.assert_allclose(intrinsics.per_view_errors,
                               reference.getNode("per_view_reprojection_errors").mat().ravel(), atol=0.01)
    assert intrinsics.flags == int(reference.getNode("flags").real()) == cv2.CALIB_FIX_ASPECT_RATIO
    assert camera.image_size == (640, 480)
    assert camera.T_camera_world is None
    assert intrinsics.used_images == tuple(CHESSBOARD_IMAGES)
    assert intrinsics.rejected_images == ()


def test_intrinsics_free_aspect_ratio_estimates_fx_and_fy(intrinsics):
    result = calibrate_intrinsics(CHESSBOARD_IMAGES, fix_aspect_ratio=False)
    assert result.flags == 0
    assert result.camera.fx != result.camera.fy
    assert result.camera.fx == pytest.approx(intrinsics.camera.fx, abs=3.0)
    assert result.rms <= intrinsics.rms + 1e-6  # one more free parameter cannot fit worse


def test_intrinsics_written_yaml_reads_back_equal(intrinsics, tmp_path):
    path = tmp_path / "camera.yml"
    write_camera(path, intrinsics.camera, extra={"avg_reprojection_error": intrinsics.rms})
    back = read_camera(path)
    np.testing.assert_array_equal(back.camera_matrix, intrinsics.camera.camera_matrix)
    np.testing.assert_array_equal(back.distortion, intrinsics.camera.distortion)
    assert back.image_size == intrinsics.camera.image_size
    assert back.T_camera_world is None


def test_intrinsics_rejects_images_without_the_board(intrinsics):
    with pytest.raises(ValueError, match=r"9x6 inner corners.*found in 0 of 1.*singlemarkersoriginal\.jpg"):
        calibrate_intrinsics([ARUCO_IMAGE])
    with pytest.raises(ValueError, match=r"found in 2 of 3 .*not found in: .*singlemarkersoriginal\.jpg"):
        calibrate_intrinsics([*CHESSBOARD_IMAGES[:2], ARUCO_IMAGE])
    with pytest.raises(ValueError, match=r"7x5 inner corners"):
        calibrate_intrinsics(CHESSBOARD_IMAGES[:3], board_size=(7, 5))


def test_intrinsics_lists_the_rejected_images():
    result = calibrate_intrinsics([*CHESSBOARD_IMAGES[:4], ARUCO_IMAGE])
    assert result.rejected_images == (ARUCO_IMAGE,)
    assert len(result.used_images) == len(result.per_view_errors) == 4


def test_intrinsics_unreadable_missing_and_mixed_size_images(tmp_path):
    broken = tmp_path / "broken.jpg"
    broken.write_bytes(b"this is not a JPEG")
    with pytest.raises(ValueError, match=r"broken\.jpg: not a readable image"):
        calibrate_intrinsics([*CHESSBOARD_IMAGES[:3], broken])
    with pytest.raises(ValueError, match=r"missing\.jpg: image file not found"):
        calibrate_intrinsics([tmp_path / "missing.jpg"])
    small = tmp_path / "small.png"
    image = cv2.imread(str(CHESSBOARD_IMAGES[0]))
    assert image is not None
    cv2.imwrite(str(small), cv2.resize(image, (320, 240)))
    with pytest.raises(ValueError, match=r"small\.png: image is 320x240 px but .*left01\.jpg is 640x480"):
        calibrate_intrinsics([*CHESSBOARD_IMAGES[:3], small])
    with pytest.raises(ValueError, match="no calibration images"):
        calibrate_intrinsics([])
    with pytest.raises(ValueError, match="board_size"):
        calibrate_intrinsics(CHESSBOARD_IMAGES, board_size=(9, 1))
    with pytest.raises(ValueError, match="square_size"):
        calibrate_intrinsics(CHESSBOARD_IMAGES, square_size=0.0)


# Extrinsics from scene points.

T_TRUE = Transform.from_rvec_tvec([2.0, 0.3, -0.2], [0.1, 0.2, 2.0])
"""A camera 2 m from the scene, looking down at it."""


@pytest.fixture(scope="module")
def camera() -> Camera:
    return read_camera(DATA / "left_intrinsics.yml")


@pytest.fixture(scope="module")
def scene(camera):
    rng = np.random.default_rng(1)
    points = rng.uniform([-0.8, -0.5, 0.0], [0.8, 0.5, 0.6], (10, 3))
    pixels, in_front = camera.with_extrinsics(T_TRUE).project(points)
    assert in_front.all()
    return points, pixels


def test_points_recover_the_pose_exactly(camera, scene):
    points, pixels = scene
    result = extrinsics_from_points(camera, points, pixels, [f"p{i}" for i in range(10)])
    T = result.camera.require_extrinsics()
    assert _rotation_angle_deg(T.rotation, T_TRUE.rotation) < 1e-4
    assert np.linalg.norm(T.translation - T_TRUE.translation) < 1e-6
    assert result.rms < 1e-4
    assert result.residuals.shape == (10,)
    assert result.names == tuple(f"p{i}" for i in range(10))
    np.testing.assert_array_equal(result.camera.camera_matrix, camera.camera_matrix)


def test_points_with_pixel_noise(camera, scene):
    # 0.5 px noise: over 200 draws the errors reached 0.43 deg and 7.5 mm, the RMS averaged
    # 0.59 px (the expected 0.5 * sqrt(2 (2N - 6) / (2N)) for N = 10 points).
    points, pixels = scene
    noisy = pixels + np.random.default_rng(7).normal(0.0, 0.5, pixels.shape)
    result = extrinsics_from_points(camera, points, noisy)
    T = result.camera.require_extrinsics()
    assert _rotation_angle_deg(T.rotation, T_TRUE.rotation) < 1.0
    assert np.linalg.norm(T.translation - T_TRUE.translation) < 0.015
    assert 0.25 < result.rms < 0.9
    assert result.rms == pytest.approx(np.sqrt(np.mean(result.residuals**2)))
    assert result.names == tuple(str(i) for i in range(10))


def test_points_planar_minimum_of_four(camera):
    points = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.5, 0.4, 0.0], [0.0, 0.4, 0.0]])
    pixels, _ = camera.with_extrinsics(T_TRUE).project(points)
    T = extrinsics_from_points(camera, points, pixels).camera.require_extrinsics()
    assert _rotation_angle_deg(T.rotation, T_TRUE.rotation) < 0.1
    assert np.linalg.norm(T.translation - T_TRUE.translation) < 1e-3


def test_points_too_few_or_degenerate(camera, scene):
    points, pixels = scene
    with pytest.raises(ValueError, match="at least 4 scene points, got 3"):
        extrinsics_from_points(camera, points[:3], pixels[:3])
    line = np.outer(np.linspace(0.0, 1.0, 6), [1.0, 0.5, 0.2])
    line_pixels, _ = camera.with_extrinsics(T_TRUE).project(line)
    with pytest.raises(ValueError, match="scene points are collinear"):
        extrinsics_from_points(camera, line, line_pixels)
    with pytest.raises(ValueError, match="pixels are collinear"):
        extrinsics_from_points(camera, points[:5], np.outer(np.arange(5.0), [10.0, 20.0]))
    with pytest.raises(ValueError, match="expected shape"):
        extrinsics_from_points(camera, points, pixels[:5])
    with pytest.raises(ValueError, match="expected 10 names"):
        extrinsics_from_points(camera, points, pixels, names=["a"])


def _write_csv(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def _csv_rows(points: np.ndarray, pixels: np.ndarray, prefix: str) -> str:
    return "\n".join(f"{prefix}{i}," + ",".join(repr(float(c)) for c in (*point, *pixel))
                     for i, (point, pixel) in enumerate(zip(points, pixels)))


def test_read_scene_points(tmp_path, scene):
    points, pixels = scene
    path = _write_csv(tmp_path / "points.csv",
                      "# measured with the stylus\nname,x,y,z,u,v\n\n" + _csv_rows(points, pixels, "pt") + "\n")
    read = read_scene_points(path)
    assert read.names == tuple(f"pt{i}" for i in range(10))
    np.testing.assert_array_equal(read.points_world, points)
    np.testing.assert_array_equal(read.pixels, pixels)
    reordered = _write_csv(tmp_path / "reordered.csv", "u,v,name,x,y,z,note\n" + "\n".join(
        f"{u},{v},q{i},{x},{y},{z},-" for i, ((x, y, z), (u, v)) in enumerate(zip(points, pixels))))
    np.testing.assert_array_equal(read_scene_points(reordered).pixels, pixels)


@pytest.mark.parametrize("text, message", [
    ("name,x,y,z,u\na,0,0,0,1\n", r"bad\.csv, line 1: header lacks column\(s\) v"),
    ("name,x,y,z,u,v\na,0,0,0,1,2\nb,0,zero,0,1,2\n", r"bad\.csv, line 3: column 'y' of point 'b' is 'zero'"),
    ("# comment\nname,x,y,z,u,v\na,0,0,0,1,2\nb,1,0,0,1,2\na,0,1,0,1,2\n",
     r"bad\.csv, line 5: duplicate point name 'a' \(first on line 3\)"),
    ("name,x,y,z,u,v\na,0,0,0,1\n", r"bad\.csv, line 2: expected 6 comma-separated fields"),
    ("name,x,y,z,u,v\na,0,0,0,1,2,3\n", r"bad\.csv, line 2: expected 6 comma-separated fields"),
    ("name,x,y,z,u,v\na,0,0,nan,1,2\n", r"bad\.csv, line 2: column 'z' of point 'a' is not finite"),
    ("name,x,y,z,u,v\na,0,0,0,1,2\nb,1,0,0,1,2\nc,0,1,0,1,2\n", r"bad\.csv: 3 scene points, at least 4"),
    ("", r"bad\.csv: empty file"),
])
def test_read_scene_points_errors_name_the_line(tmp_path, text, message):
    with pytest.raises(ValueError, match=message):
        read_scene_points(_write_csv(tmp_path / "bad.csv", text))


def test_read_scene_points_missing_file(tmp_path):
    with pytest.raises(ValueError, match=r"nothere\.csv: scene point file not found"):
        read_scene_points(tmp_path / "nothere.csv")
    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"name,x,y,z,u,v\n\xff\xfe,0,0,0,1,2\n")
    with pytest.raises(ValueError, match=r"binary\.csv: not a UTF-8 text file"):
        read_scene_points(binary)


# Extrinsics from ArUco markers.

@pytest.fixture(scope="module")
def aruco_camera() -> Camera:
    return read_camera(DATA / "tutorial_camera_params.yml")


def test_aruco_detects_the_tutorial_markers():
    markers = detect_aruco_markers(ARUCO_IMAGE, "DICT_6X6_250")
    assert sorted(markers) == list(ARUCO_IDS)
    assert all(corners.shape == (4, 2) for corners in markers.values())


def test_aruco_marker_poses_reproject_and_are_coplanar(aruco_camera):
    # Measured: corner RMS 0.04-0.26 px; the six normals (all six markers are printed on one
    # sheet) are at most 4.6 deg apart, pairwise.
    normals = []
    for marker_id in ARUCO_IDS:
        result = extrinsics_from_aruco(aruco_camera, ARUCO_IMAGE, marker_id=marker_id, marker_length=MARKER_LENGTH)
        assert result.detected_ids == ARUCO_IDS
        assert result.rms < 1.0
        T_camera_marker = result.camera.require_extrinsics()
        assert 0.5 < T_camera_marker.translation[2] < 1.0
        normals.append(T_camera_marker.rotation[:, 2])
    normals = np.array(normals)
    assert np.all(normals[:, 2] < 0)  # z out of the marker, towards the camera
    angles = np.degrees(np.arccos(np.clip(normals @ normals.T, -1.0, 1.0)))
    assert angles.max() < 6.0


def test_aruco_marker_pose_in_the_world(aruco_camera):
    plain = extrinsics_from_aruco(aruco_camera, ARUCO_IMAGE, marker_id=23, marker_length=MARKER_LENGTH)
    T_world_marker = Transform.from_rvec_tvec([0.1, -0.2, 1.5], [0.4, 0.0, 0.75])
    placed = extrinsics_from_aruco(aruco_camera, ARUCO_IMAGE, marker_id=23, marker_length=MARKER_LENGTH,
                                   T_world_marker=T_world_marker)
    T_camera_marker = placed.camera.require_extrinsics() @ T_world_marker
    np.testing.assert_allclose(T_camera_marker.matrix, plain.camera.require_extrinsics().matrix, atol=1e-12)
    assert placed.rms == pytest.approx(plain.rms)
    half = extrinsics_from_aruco(aruco_camera, ARUCO_IMAGE, marker_id=23, marker_length=MARKER_LENGTH / 2)
    np.testing.assert_allclose(half.camera.require_extrinsics().translation,
                               plain.camera.require_extrinsics().translation / 2, rtol=1e-6)


def test_aruco_errors(aruco_camera, tmp_path):
    with pytest.raises(ValueError, match=r"singlemarkersoriginal\.jpg: marker 7 of DICT_6X6_250 not found "
                                         r"\(ids found: 23, 40, 62, 98, 124, 203\)"):
        extrinsics_from_aruco(aruco_camera, ARUCO_IMAGE, marker_id=7, marker_length=MARKER_LENGTH)
    with pytest.raises(ValueError, match=r"marker 23 of DICT_7X7_50 not found \(ids found: none\)"):
        extrinsics_from_aruco(aruco_camera, ARUCO_IMAGE, marker_id=23, marker_length=MARKER_LENGTH,
                              dictionary="DICT_7X7_50")
    with pytest.raises(ValueError, match=r"unknown ArUco dictionary 'DICT_6X6'.*DICT_4X4_50.*DICT_6X6_250"):
        detect_aruco_markers(ARUCO_IMAGE, "DICT_6X6")
    with pytest.raises(ValueError, match="marker_length"):
        extrinsics_from_aruco(aruco_camera, ARUCO_IMAGE, marker_id=23, marker_length=-0.05)
    sized = Camera(aruco_camera.camera_matrix, aruco_camera.distortion, (1280, 960))
    with pytest.raises(ValueError, match=r"image is 640x480 px but the camera was calibrated at 1280x960"):
        extrinsics_from_aruco(sized, ARUCO_IMAGE, marker_id=23, marker_length=MARKER_LENGTH)


# The command line.

def _own_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="graphpose")
    cli_calibrate.register(parser.add_subparsers(dest="command", required=True))
    return parser


def _run(argv: list[str]) -> int:
    args = _own_parser().parse_args(argv)
    return args.handler(args)


def test_register_adds_three_subcommands_with_help(capsys):
    for sub in ("intrinsics", "points", "aruco"):
        with pytest.raises(SystemExit) as exit_info:
            _own_parser().parse_args(["calibrate", sub, "--help"])
        assert exit_info.value.code == 0
        assert "example:" in capsys.readouterr().out


def test_cli_intrinsics_handler(tmp_path, capsys):
    out = tmp_path / "camera.yml"
    assert _run(["calibrate", "intrinsics", *map(str, CHESSBOARD_IMAGES[:5]), str(ARUCO_IMAGE),
                 "--board", "9x6", "--square", "0.025", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "found in 5 of 6 images" in printed and "rejected" in printed and "fx " in printed
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    assert 0.1 < fs.getNode("avg_reprojection_error").real() < 1.0
    fs.release()
    assert read_camera(out).image_size == (640, 480)


def test_cli_points_and_aruco_handlers(tmp_path, camera, scene, capsys):
    points, pixels = scene
    camera_path = tmp_path / "camera.yml"
    write_camera(camera_path, camera, extra={"avg_reprojection_error": 0.39})
    csv_path = _write_csv(tmp_path / "points.csv", "name,x,y,z,u,v\n" + _csv_rows(points, pixels, "p"))
    assert _run(["calibrate", "points", "--camera", str(camera_path), "--points", str(csv_path),
                 "--out", str(camera_path)]) == 0
    assert "p9" in capsys.readouterr().out
    T = read_camera(camera_path).require_extrinsics()
    np.testing.assert_allclose(T.matrix, T_TRUE.matrix, atol=1e-6)
    fs = cv2.FileStorage(str(camera_path), cv2.FILE_STORAGE_READ)
    assert fs.getNode("avg_reprojection_error").real() == 0.39
    fs.release()

    shutil.copy(DATA / "tutorial_camera_params.yml", tmp_path / "tutorial.yml")
    out = tmp_path / "aruco.yml"
    assert _run(["calibrate", "aruco", "--camera", str(tmp_path / "tutorial.yml"), "--image", str(ARUCO_IMAGE),
                 "--marker-id", "40", "--marker-length", "0.05", "--marker-pose=-0.1,0,0,0,0,0.5",
                 "--out", str(out)]) == 0
    T_world_marker = Transform.from_rvec_tvec([0, 0, 0.5], [-0.1, 0, 0])
    T_camera_marker = read_camera(out).require_extrinsics() @ T_world_marker
    direct = extrinsics_from_aruco(read_camera(DATA / "tutorial_camera_params.yml"), ARUCO_IMAGE,
                                   marker_id=40, marker_length=0.05)
    np.testing.assert_allclose(T_camera_marker.matrix, direct.camera.require_extrinsics().matrix, atol=1e-9)


def test_cli_handler_bad_input_raises_and_writes_nothing(tmp_path):
    out = tmp_path / "camera.yml"
    with pytest.raises(ValueError, match="9x6 inner corners"):
        _run(["calibrate", "intrinsics", str(ARUCO_IMAGE), "--out", str(out)])
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv", [
    ["calibrate", "intrinsics", "a.jpg", "--board", "9by6", "--out", "x.yml"],
    ["calibrate", "aruco", "--camera", "c.yml", "--image", "i.jpg", "--marker-id", "1", "--marker-length", "0.05",
     "--marker-pose", "1,2,3", "--out", "x.yml"],
])
def test_cli_rejects_malformed_options(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        _own_parser().parse_args(argv)
    assert exit_info.value.code == 2
    assert "expected" in capsys.readouterr().err


def test_graphpose_main_calibrate_intrinsics(tmp_path, capsys):
    from graphpose.app.cli.main import main

    out = tmp_path / "camera.yml"
    assert main(["calibrate", "intrinsics", *map(str, CHESSBOARD_IMAGES), "--out", str(out)]) == 0
    assert "RMS reprojection error 0.39" in capsys.readouterr().out
    assert read_camera(out).fx == pytest.approx(535.9, abs=0.1)

    bad = tmp_path / "bad.yml"
    assert main(["calibrate", "intrinsics", str(ARUCO_IMAGE), "--out", str(bad)]) == 2
    assert "9x6 inner corners" in capsys.readouterr().err
    assert not bad.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["camera.yml"]

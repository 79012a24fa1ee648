"""The camera: projection against OpenCV, its Jacobian, the CasADi trace, and the YAML files."""

from __future__ import annotations

import os
import re
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from graphpose.io.camera_file import read_camera, write_camera
from graphpose.io.files import atomic_path
from graphpose.model.camera import Camera, check_camera_matrix, check_distortion, project_point
from graphpose.model.geometry import Transform
from graphpose.model.ops import casadi_ops

DATA = Path(__file__).parent / "data" / "camera"
SEEDS = st.integers(min_value=0, max_value=2**32 - 1)
DISTORTION_SCALES = {
    # k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4: realistic magnitudes
    4: [0.2, 0.05, 2e-3, 2e-3],
    5: [0.2, 0.05, 2e-3, 2e-3, 0.05],
    8: [0.2, 0.05, 2e-3, 2e-3, 0.05, 0.1, 0.02, 0.01],
    12: [0.2, 0.05, 2e-3, 2e-3, 0.05, 0.1, 0.02, 0.01, 2e-3, 1e-3, 2e-3, 1e-3],
}


def random_camera(rng: np.random.Generator, n_distortion: int) -> Camera:
    f = rng.uniform(300, 2000)
    K = np.array([[f, 0.0, rng.uniform(200, 1000)], [0.0, f * rng.uniform(0.95, 1.05), rng.uniform(200, 1000)],
                  [0.0, 0.0, 1.0]])
    d = rng.uniform(-1, 1, n_distortion) * np.array(DISTORTION_SCALES[n_distortion]) if n_distortion else np.zeros(0)
    T = Transform(Rotation.random(rng=rng).as_matrix(), rng.normal(size=3))
    return Camera(K, d, (1280, 960), T)


def points_in_front(rng: np.random.Generator, camera: Camera, n: int) -> np.ndarray:
    """World points whose normalised image coordinates are within +-0.6 at depths 0.3-6 m."""
    z = rng.uniform(0.3, 6.0, n)
    xy = rng.uniform(-0.6, 0.6, (n, 2)) * z[:, None]
    return camera.require_extrinsics().inverse().apply(np.c_[xy, z])


def opencv_project(camera: Camera, points: np.ndarray) -> np.ndarray:
    T = camera.require_extrinsics()
    uv, _ = cv2.projectPoints(points.reshape(-1, 1, 3), T.rvec, T.translation, camera.camera_matrix,
                              camera.distortion if camera.distortion.size else None)
    return uv.reshape(points.shape[:-1] + (2,))


# Projection


@pytest.mark.parametrize("n_distortion", [0, 4, 5, 8, 12])
@settings(max_examples=15, deadline=None)
@given(seed=SEEDS)
def test_project_matches_opencv(n_distortion, seed):
    rng = np.random.default_rng(seed)
    camera = random_camera(rng, n_distortion)
    points = points_in_front(rng, camera, 30)
    uv, in_front = camera.project(points)
    assert uv.shape == (30, 2) and in_front.shape == (30,)
    assert np.all(in_front)
    np.testing.assert_allclose(uv, opencv_project(camera, points), rtol=0, atol=1e-6)


def test_project_matches_opencv_for_the_real_calibrations():
    rng = np.random.default_rng(12)
    for name in ("left_intrinsics.yml", "tutorial_camera_params.yml", "cam01_opencv.yml"):
        camera = read_camera(DATA / name)
        if camera.T_camera_world is None:
            camera = camera.with_extrinsics(Transform(Rotation.from_rotvec([0.1, -0.2, 0.05]).as_matrix(),
                                                      np.array([0.1, 0.0, 1.0])))
        points = points_in_front(rng, camera, 50)
        np.testing.assert_allclose(camera.project(points)[0], opencv_project(camera, points), rtol=0, atol=1e-6,
                                   err_msg=name)


def test_project_keeps_batch_shape():
    rng = np.random.default_rng(13)
    camera = random_camera(rng, 5)
    points = points_in_front(rng, camera, 12).reshape(3, 4, 3)
    uv, in_front = camera.project(points)
    assert uv.shape == (3, 4, 2) and in_front.shape == (3, 4)
    np.testing.assert_allclose(uv[2, 1], camera.project(points[2, 1])[0], atol=0)


@pytest.mark.parametrize("n_distortion", [0, 4, 5, 8, 12])
@settings(max_examples=10, deadline=None)
@given(seed=SEEDS)
def test_project_with_jacobian_matches_finite_differences(n_distortion, seed):
    rng = np.random.default_rng(seed)
    camera = random_camera(rng, n_distortion)
    points = points_in_front(rng, camera, 8)
    uv, in_front, J = camera.project_with_jacobian(points)
    assert J.shape == (8, 2, 3)
    np.testing.assert_allclose(uv, camera.project(points)[0], rtol=0, atol=1e-9)
    assert np.all(in_front)
    h = 1e-6
    numeric = np.empty((8, 2, 3))
    for j in range(3):
        step = np.zeros(3)
        step[j] = h
        numeric[..., j] = (camera.project(points + step)[0] - camera.project(points - step)[0]) / (2 * h)
    scale = np.abs(numeric).max()
    np.testing.assert_allclose(J, numeric, rtol=0, atol=1e-6 * max(scale, 1.0))


def test_project_with_jacobian_matches_opencv_jacobian():
    """cv2.projectPoints' d(pixel)/d(tvec) is d(pixel)/d(camera-frame point); chained with R."""
    rng = np.random.default_rng(14)
    camera = random_camera(rng, 8)
    points = points_in_front(rng, camera, 6)
    _, _, J = camera.project_with_jacobian(points)
    T = camera.require_extrinsics()
    for p, Jp in zip(points, J):
        _, jac = cv2.projectPoints(p.reshape(1, 1, 3), T.rvec, T.translation, camera.camera_matrix, camera.distortion)
        d_tvec = jac[:, 3:6]
        np.testing.assert_allclose(Jp, d_tvec @ T.rotation, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("n_distortion", [0, 5, 12])
def test_casadi_projection_matches_numpy_values_and_jacobian(n_distortion):
    import casadi as ca

    rng = np.random.default_rng(15)
    camera = random_camera(rng, n_distortion)
    P = ca.SX.sym("P", 3)
    u, v, z = project_point(casadi_ops(), camera.parameters(), (P[0], P[1], P[2]))
    out = ca.vertcat(u, v)
    f = ca.Function("projection", [P], [out, z, ca.jacobian(out, P)])
    for point in points_in_front(rng, camera, 10):
        uv, depth, J = (np.array(x) for x in f(point))
        uv_np, in_front, J_np = camera.project_with_jacobian(point)
        np.testing.assert_allclose(uv.ravel(), uv_np, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(J, J_np, rtol=1e-9, atol=1e-9)
        assert bool(in_front) and depth.item() > 0
        np.testing.assert_allclose(depth.item(), camera.require_extrinsics().apply(point)[2], atol=1e-12)


def test_points_behind_or_on_the_camera_plane_are_not_in_front():
    rng = np.random.default_rng(16)
    camera = random_camera(rng, 5)
    inverse = camera.require_extrinsics().inverse()
    points_camera = np.array([[0.1, 0.2, -1.0], [0.0, 0.0, 0.0], [0.3, -0.1, 1e-9], [0.1, 0.1, 2.0],
                              [0.0, 0.0, -1e-3]])
    uv, in_front = camera.project(inverse.apply(points_camera))
    assert in_front.tolist() == [False, False, False, True, False]
    assert np.all(np.isfinite(uv))
    uv_j, in_front_j, J = camera.project_with_jacobian(inverse.apply(points_camera))
    assert in_front_j.tolist() == in_front.tolist()
    assert np.all(np.isfinite(uv_j)) and np.all(np.isfinite(J))


def test_project_rejects_bad_points():
    camera = random_camera(np.random.default_rng(17), 4)
    with pytest.raises(ValueError, match=r"expected points of shape \(\.\.\., 3\), got \(4, 2\)"):
        camera.project(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="non-finite coordinates"):
        camera.project([[0.0, np.nan, 1.0]])
    with pytest.raises(ValueError, match="non-finite coordinates"):
        camera.project_with_jacobian([[0.0, np.inf, 1.0]])


def test_projection_needs_extrinsics():
    camera = Camera(np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]), np.zeros(0))
    with pytest.raises(ValueError, match=r"this camera has no extrinsics \(T_camera_world\)"):
        camera.project([[0.0, 0.0, 1.0]])


# Camera validation


def test_camera_rejects_invalid_intrinsics():
    good = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    skewed = good.copy()
    skewed[0, 1] = 2.0
    with pytest.raises(ValueError, match=r"skew K\[0,1\] = 2.0 is not supported"):
        Camera(skewed, np.zeros(0))
    negative = good.copy()
    negative[1, 1] = -500
    with pytest.raises(ValueError, match="focal lengths fx = 500.0, fy = -500.0 must be positive"):
        Camera(negative, np.zeros(0))
    bottom = good.copy()
    bottom[2, 0] = 0.1
    with pytest.raises(ValueError, match=r"expected \[\[fx, 0, cx\], \[0, fy, cy\], \[0, 0, 1\]\]"):
        Camera(bottom, np.zeros(0))
    with pytest.raises(ValueError, match="expected a 3x3 camera matrix"):
        check_camera_matrix(np.eye(4))
    with pytest.raises(ValueError, match="non-finite entries"):
        check_camera_matrix(np.where(good == 320, np.nan, good))


@pytest.mark.parametrize("n", [1, 3, 6, 14, 15])
def test_camera_rejects_unsupported_distortion_lengths(n):
    with pytest.raises(ValueError, match="distortion_coefficients: "):
        check_distortion(np.zeros(n))


def test_camera_rejects_bad_image_size_and_extrinsics():
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    with pytest.raises(ValueError, match="image_size must be two positive integers"):
        Camera(K, np.zeros(0), (640.5, 480))   # pyright: ignore[reportArgumentType]  (deliberately invalid)
    with pytest.raises(ValueError, match="image_size must be two positive integers"):
        Camera(K, np.zeros(0), (0, 480))
    with pytest.raises(ValueError, match="T_camera_world must be a graphpose Transform"):
        Camera(K, np.zeros(0), (640, 480), np.eye(4))   # pyright: ignore[reportArgumentType]  (deliberately invalid)
    with pytest.raises(ValueError, match="non-finite coefficient"):
        Camera(K, np.array([0.1, np.nan, 0.0, 0.0]))


# Reading the real files


def test_read_opencv_chessboard_intrinsics():
    camera = read_camera(DATA / "left_intrinsics.yml")
    np.testing.assert_allclose(camera.camera_matrix, [[5.3591573396163199e+02, 0.0, 3.4228315473308373e+02],
                                                      [0.0, 5.3591573396163199e+02, 2.3557082909788173e+02],
                                                      [0.0, 0.0, 1.0]], rtol=1e-15)
    assert camera.fx == camera.fy == pytest.approx(535.9157, abs=1e-4)
    np.testing.assert_allclose(camera.distortion, [-2.6637260909660682e-01, -3.8588898922304653e-02,
                                                   1.7831947042852964e-03, -2.8122100441115472e-04,
                                                   2.3839153080878486e-01], rtol=1e-15)
    assert camera.image_size == (640, 480)
    assert camera.T_camera_world is None


def test_read_opencv_aruco_tutorial_camera_without_image_size():
    camera = read_camera(DATA / "tutorial_camera_params.yml")
    assert (camera.fx, camera.fy, camera.cx, camera.cy) == (628.158, 628.156, 324.099, 260.908)
    np.testing.assert_allclose(camera.distortion, [0.0995485, -0.206384, 0.00754589, 0.00336531, 0.0], rtol=1e-15)
    assert camera.image_size is None
    assert camera.T_camera_world is None


def test_read_pose2sim_camera_with_extrinsics():
    camera = read_camera(DATA / "cam01_opencv.yml")
    assert camera.image_size == (1088, 1920)
    assert (camera.fx, camera.fy) == (1681.244873046875, 1681.075439453125)
    assert (camera.cx, camera.cy) == (532.97369384374997, 948.13739014062503)
    np.testing.assert_allclose(camera.distortion, [-0.00072160937500000003, 0.0021872343749999999,
                                                   9.5000000000000005e-06, 1.0781249999999999e-05], rtol=1e-15)
    rvec = np.array([1.6882754799999993, 1.0483220499999997, -0.41955852000000016])
    tvec = np.array([0.32110488999999959, 0.95633206000000093, 2.8907130499999996])
    np.testing.assert_allclose(camera.require_extrinsics().rotation, cv2.Rodrigues(rvec)[0], atol=1e-14)
    np.testing.assert_allclose(camera.require_extrinsics().translation, tvec, rtol=1e-15)
    np.testing.assert_allclose(camera.require_extrinsics().rvec, rvec, atol=1e-12)


# Writing


def example_camera(extrinsics: bool, n_distortion: int = 5) -> Camera:
    rng = np.random.default_rng(18)
    camera = random_camera(rng, n_distortion)
    return camera if extrinsics else Camera(camera.camera_matrix, camera.distortion, camera.image_size)


@pytest.mark.parametrize("extrinsics", [False, True])
@pytest.mark.parametrize("n_distortion", [4, 5, 8, 12])
def test_write_read_round_trip(tmp_path, extrinsics, n_distortion):
    camera = example_camera(extrinsics, n_distortion)
    path = tmp_path / "out" / "camera.yml"
    write_camera(path, camera, comment="a test camera\nsecond line", extra={"avg_reprojection_error": 0.25})
    back = read_camera(path)
    np.testing.assert_array_equal(back.camera_matrix, camera.camera_matrix)
    np.testing.assert_array_equal(back.distortion, camera.distortion)
    assert back.image_size == camera.image_size
    if extrinsics:
        np.testing.assert_allclose(back.require_extrinsics().matrix, camera.require_extrinsics().matrix,
                                   rtol=0, atol=1e-14)
    else:
        assert back.T_camera_world is None
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.getNode("avg_reprojection_error").real() == 0.25
    fs.release()
    assert "# a test camera" in path.read_text()
    assert sorted(p.name for p in path.parent.iterdir()) == ["camera.yml"]


@pytest.mark.parametrize("extrinsics", [False, True])
def test_write_read_round_trip_of_a_camera_without_distortion(tmp_path, extrinsics):
    """Camera accepts 0 coefficients (an undistorted pinhole); its file must read back as such."""
    camera = example_camera(extrinsics, 0)
    assert camera.distortion.size == 0
    path = tmp_path / "pinhole.yml"
    write_camera(path, camera)
    back = read_camera(path)
    assert back.distortion.size == 0
    np.testing.assert_array_equal(back.camera_matrix, camera.camera_matrix)


@pytest.mark.parametrize("R", [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
                               Rotation.from_rotvec([0.0, np.pi - 1e-7, 0.0]).as_matrix()],
                         ids=["looking-down", "half-turn-about-y", "near-half-turn"])
def test_write_read_round_trip_of_a_half_turn_extrinsic_rotation(tmp_path, R):
    """A camera looking straight down (R = diag(1, -1, -1)) is a half turn: its rvec must survive."""
    camera = example_camera(False).with_extrinsics(Transform(R, np.array([0.1, 0.2, 1.5])))
    path = tmp_path / "down.yml"
    write_camera(path, camera)
    np.testing.assert_allclose(read_camera(path).require_extrinsics().rotation, R, rtol=0, atol=1e-12)


def test_a_file_without_distortion_node_has_no_distortion(tmp_path):
    path = tmp_path / "pinhole.yml"
    path.write_text(camera_yaml().split("distortion_coefficients")[0])
    camera = read_camera(path)
    assert camera.distortion.size == 0 and camera.fx == 500.0


def test_write_replaces_an_existing_file(tmp_path):
    path = tmp_path / "camera.yml"
    path.write_text("old")
    write_camera(path, example_camera(True))
    assert read_camera(path).T_camera_world is not None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["camera.yml"]


# Bad files

CAMERA_YAML = """%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ {fx}, {skew}, 320., 0., 500., 240., 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: {n}
   cols: 1
   dt: d
   data: [ {coefficients} ]
"""


def camera_yaml(fx: float = 500.0, skew: float = 0.0, n: int = 5) -> str:
    return CAMERA_YAML.format(fx=fx, skew=skew, n=n, coefficients=", ".join(["0.01"] * n))


def test_a_well_formed_handwritten_file_is_read(tmp_path):
    path = tmp_path / "camera.yml"
    path.write_text(camera_yaml())
    camera = read_camera(path)
    assert camera.fx == 500.0 and camera.distortion.size == 5 and camera.image_size == (640, 480)


def test_missing_camera_matrix_is_rejected_naming_the_file(tmp_path):
    path = tmp_path / "no_matrix.yml"
    path.write_text("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n")
    with pytest.raises(ValueError,
                       match=rf"{re.escape(str(path))}: no camera matrix \(expected a node named camera_matrix"):
        read_camera(path)


@pytest.mark.parametrize("content", [b"just some words, not a YAML collection\n", b"",
                                     b"camera_matrix: [1, 2\n  {{", b"\xff\xd8\xff\xe0 JFIF binary"],
                         ids=["plain-text", "empty", "broken-yaml", "binary"])
def test_a_non_yaml_file_is_rejected_naming_the_file(tmp_path, content):
    path = tmp_path / "not_yaml.yml"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=re.escape(str(path))):
        read_camera(path)


def test_a_14_coefficient_distortion_is_rejected_naming_the_file(tmp_path):
    path = tmp_path / "tilted.yml"
    path.write_text(camera_yaml(n=14))
    with pytest.raises(ValueError, match=rf"{re.escape(str(path))}: distortion_coefficients: "
                                         r"the 14-coefficient tilted-sensor model"):
        read_camera(path)


def test_a_skewed_camera_matrix_is_rejected_naming_the_file(tmp_path):
    path = tmp_path / "skewed.yml"
    path.write_text(camera_yaml(skew=1.5))
    with pytest.raises(ValueError,
                       match=rf"{re.escape(str(path))}: camera_matrix: skew K\[0,1\] = 1.5 is not supported"):
        read_camera(path)


def test_a_negative_focal_length_is_rejected_naming_the_file(tmp_path):
    path = tmp_path / "negative.yml"
    path.write_text(camera_yaml(fx=-500.0))
    with pytest.raises(ValueError, match=rf"{re.escape(str(path))}: camera_matrix: focal lengths"):
        read_camera(path)


def test_a_non_existent_path_is_rejected_naming_the_file(tmp_path):
    path = tmp_path / "nowhere" / "camera.yml"
    with pytest.raises(ValueError, match=rf"{re.escape(str(path))}: camera file not found"):
        read_camera(path)
    with pytest.raises(ValueError, match=rf"{re.escape(str(tmp_path))}: camera file not found"):
        read_camera(tmp_path)  # a directory is not a camera file


def test_half_extrinsics_are_rejected_naming_the_file(tmp_path):
    path = tmp_path / "rvec_only.yml"
    path.write_text(camera_yaml()
                    + "rvec: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ 0., 0., 0. ]\n")
    with pytest.raises(ValueError,
                       match=rf"{re.escape(str(path))}: extrinsics need both rvec and tvec, found only rvec"):
        read_camera(path)


def test_read_xml_with_alternative_node_names_and_a_4x4_extrinsic_matrix(tmp_path):
    K = np.array([[500.0, 0.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]])
    T = Transform(Rotation.from_rotvec([0.1, 0.2, 0.3]).as_matrix(), np.array([1.0, 2.0, 3.0]))
    path = tmp_path / "camera.xml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("cameraMatrix", K)
    fs.write("distCoeffs", np.array([[0.1, 0.01, 0.0, 0.0]]))
    fs.write("T_camera_world", T.matrix)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.release()
    camera = read_camera(path)
    np.testing.assert_array_equal(camera.camera_matrix, K)
    np.testing.assert_array_equal(camera.distortion, [0.1, 0.01, 0.0, 0.0])
    assert camera.image_size == (640, 480)
    np.testing.assert_allclose(camera.require_extrinsics().matrix, T.matrix, atol=1e-15)


def test_invalid_extrinsics_are_rejected_naming_the_file(tmp_path):
    K = np.array([[500.0, 0.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]])
    reflection = np.eye(4)
    reflection[2, 2] = -1.0
    path = tmp_path / "reflection.yml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("K", K)
    fs.write("T_camera_world", reflection)
    fs.release()
    with pytest.raises(ValueError, match=rf"{re.escape(str(path))}: invalid extrinsics: T_camera_world rotation is "
                                         r"not a rotation matrix: determinant -1"):
        read_camera(path)
    path = tmp_path / "nan_tvec.yml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("K", K)
    fs.write("rvec", np.array([0.1, 0.2, 0.3]))
    fs.write("tvec", np.array([np.nan, 0.0, 1.0]))
    fs.release()
    with pytest.raises(ValueError, match=rf"{re.escape(str(path))}: invalid extrinsics: tvec: non-finite value"):
        read_camera(path)


# Atomic writing


def test_atomic_path_leaves_the_old_file_and_no_temporary_file_on_an_exception(tmp_path):
    path = tmp_path / "camera.yml"
    path.write_text("old content")
    with pytest.raises(RuntimeError, match="interrupted"):
        with atomic_path(path) as tmp:
            assert tmp.parent == path.parent and tmp.suffix == ".yml" and tmp != path
            tmp.write_text("half a file")
            raise RuntimeError("interrupted")
    assert path.read_text() == "old content"
    assert sorted(os.listdir(tmp_path)) == ["camera.yml"]


def test_atomic_path_creates_nothing_when_interrupted_before_writing(tmp_path):
    path = tmp_path / "sub" / "new.yml"
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(path):
            raise KeyboardInterrupt
    assert not path.exists()
    assert os.listdir(path.parent) == []


def test_atomic_path_replaces_on_success(tmp_path):
    path = tmp_path / "camera.yml"
    path.write_text("old content")
    with atomic_path(path) as tmp:
        tmp.write_text("new content")
        assert path.read_text() == "old content"
    assert path.read_text() == "new content"
    assert sorted(os.listdir(tmp_path)) == ["camera.yml"]


class _Exploding:
    @property
    def rvec(self):
        raise RuntimeError("extrinsics exploded mid-write")


def test_a_failed_write_camera_leaves_the_old_file_and_no_temporary_file(tmp_path):
    path = tmp_path / "camera.yml"
    write_camera(path, example_camera(False))
    before = path.read_bytes()
    good = example_camera(True)
    # write_camera fails after it has written the intrinsics to its temporary file.
    broken = SimpleNamespace(image_size=good.image_size, camera_matrix=good.camera_matrix,
                             distortion=good.distortion, T_camera_world=_Exploding())
    with pytest.raises(RuntimeError, match="exploded mid-write"):
        write_camera(path, broken)  # type: ignore[arg-type]
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["camera.yml"]


def test_a_failed_first_write_camera_leaves_no_file(tmp_path):
    path = tmp_path / "camera.yml"
    good = example_camera(True)
    broken = SimpleNamespace(image_size=good.image_size, camera_matrix=good.camera_matrix,
                             distortion=good.distortion, T_camera_world=_Exploding())
    with pytest.raises(RuntimeError):
        write_camera(path, broken)  # type: ignore[arg-type]
    assert os.listdir(tmp_path) == []

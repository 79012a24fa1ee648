"""The camera's file: OpenCV FileStorage YAML (or XML), as OpenCV's calibration writes it.

OpenCV (``cv2``) is imported inside the functions that use it, so that importing graphpose does
not load it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from graphpose.io.files import atomic_path
from graphpose.model.camera import Camera, check_camera_matrix, check_distortion
from graphpose.model.geometry import Transform

_MATRIX_KEYS = ("camera_matrix", "cameraMatrix", "K", "intrinsic_matrix")
_DISTORTION_KEYS = ("distortion_coefficients", "dist_coeffs", "distCoeffs", "distortion", "D")


def _read_node(fs, keys: Sequence[str]) -> tuple[str, np.ndarray] | None:
    import cv2

    for key in keys:
        node = fs.getNode(key)
        if not node.empty():
            try:
                value = node.mat()
            except (cv2.error, SystemError) as exc:
                reason = str(exc).strip().splitlines()[-1]
                raise ValueError(f"node {key!r} is not a readable matrix ({reason})") from None
            if value is None:
                # OpenCV returns no matrix for an empty (0 x n) one, and plain sequences or numbers
                # are not matrices: read those element by element.
                data = node.getNode("data") if node.isMap() else node
                value = [data.at(i).real() for i in range(data.size())] if data.isSeq() else [data.real()]
            return key, np.asarray(value, dtype=float)
    return None


def read_camera(path: str | Path) -> Camera:
    """Read a camera from OpenCV FileStorage YAML (or XML), as written by OpenCV's calibration.

    Recognised nodes: ``camera_matrix`` (required; also ``cameraMatrix``/``K``),
    ``distortion_coefficients`` (also ``dist_coeffs``/``distCoeffs``/``D``; missing means no
    distortion), ``image_width`` + ``image_height``, and the extrinsics either as ``rvec`` +
    ``tvec`` (world -> camera, as ``cv2.solvePnP`` returns them) or as a 4x4 ``T_camera_world``.

    Raises:
        ValueError: the file is missing, not FileStorage, or a node is missing or invalid; the
            message names the file and the node.
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: camera file not found")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # OpenCV 5 wraps its parse error in a SystemError
        reason = str(exc.__cause__ or exc).strip().splitlines() or ["parse error"]
        raise ValueError(f"{path}: not a readable OpenCV FileStorage file ({reason[-1]})") from None
    if not fs.isOpened():
        raise ValueError(f"{path}: not a readable OpenCV FileStorage file")
    try:
        return _camera_from_storage(fs)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    finally:
        fs.release()


def _camera_from_storage(fs) -> Camera:
    """The camera in an open FileStorage; errors say which node (the caller adds the file)."""
    found = _read_node(fs, _MATRIX_KEYS)
    if found is None:
        raise ValueError(f"no camera matrix (expected a node named {' or '.join(_MATRIX_KEYS)})")
    key, K = found
    K = check_camera_matrix(K, key)
    found = _read_node(fs, _DISTORTION_KEYS)
    d = check_distortion(found[1] if found else [], found[0] if found else "distortion")
    width, height = fs.getNode("image_width"), fs.getNode("image_height")
    image_size = None
    if not width.empty() and not height.empty():
        image_size = (int(width.real()), int(height.real()))
    T = None
    rvec, tvec = _read_node(fs, ("rvec",)), _read_node(fs, ("tvec",))
    matrix = _read_node(fs, ("T_camera_world",))
    if (rvec is None) != (tvec is None):
        raise ValueError(f"extrinsics need both rvec and tvec, found only {'rvec' if rvec else 'tvec'}")
    try:
        if rvec is not None:
            T = Transform.from_rvec_tvec(rvec[1], tvec[1])  # type: ignore[index]
        elif matrix is not None:
            T = Transform.from_matrix(matrix[1], "T_camera_world")
    except ValueError as exc:
        raise ValueError(f"invalid extrinsics: {exc}") from None
    return Camera(K, d, image_size, T)


def write_camera(path: str | Path, camera: Camera, *, comment: str | None = None,
                 extra: dict[str, float] | None = None) -> None:
    """Write ``camera`` as OpenCV FileStorage YAML (atomically). ``extra`` adds scalar nodes
    (e.g. ``avg_reprojection_error``)."""
    import cv2

    with atomic_path(path) as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
        try:
            if comment:
                for line in comment.splitlines():
                    fs.writeComment(line)
            if camera.image_size is not None:
                fs.write("image_width", camera.image_size[0])
                fs.write("image_height", camera.image_size[1])
            fs.write("camera_matrix", camera.camera_matrix)
            fs.write("distortion_coefficients", camera.distortion.reshape(-1, 1))
            if camera.T_camera_world is not None:
                fs.writeComment("extrinsics: world -> camera (x_camera = R(rvec) x_world + tvec), metres")
                fs.write("rvec", camera.T_camera_world.rvec.reshape(3, 1))
                fs.write("tvec", camera.T_camera_world.translation.reshape(3, 1))
            for key, value in (extra or {}).items():
                fs.write(key, float(value))
        finally:
            fs.release()

"""The camera's file: OpenCV FileStorage YAML (or XML), as OpenCV's calibration writes it, or a
Pose2Sim calibration (``Calib*.toml``: one ``[cam_NN]`` table per camera).

OpenCV (``cv2``) is imported inside the functions that use it, so that importing graphpose does
not load it.
"""

from __future__ import annotations

import os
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


POSE2SIM_KEYS = ("matrix", "distortions", "rotation", "translation")
"""The keys of one camera's table in a Pose2Sim ``Calib*.toml`` (besides ``name``, ``size``, ``fisheye``)."""
_EXPECTED = ("expected OpenCV FileStorage YAML or XML (camera_matrix, distortion_coefficients, rvec, tvec) or a "
             "Pose2Sim Calib*.toml ([cam_NN] tables with matrix, distortions, rotation, translation, size)")


def _looks_like_toml(path: Path) -> bool:
    if path.suffix.lower() == ".toml":
        return True
    try:
        head = path.read_bytes()[:4096].decode("utf-8", errors="replace")
    except OSError:
        return False
    first = next((line.strip() for line in head.splitlines() if line.strip() and not line.lstrip().startswith("#")), "")
    return first.startswith("[") and not first.startswith("[ ")


def pose2sim_camera_names(path: str | Path) -> list[str]:
    """The cameras of a Pose2Sim calibration file: the names of its tables holding a camera.

    Raises:
        ValueError: not TOML, or no table holds a camera.
    """
    return list(_pose2sim_tables(Path(path)))


def _pose2sim_tables(path: Path) -> dict[str, dict]:
    import tomllib

    try:
        document = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a readable camera file: {exc}; {_EXPECTED}") from None
    tables = {key: value for key, value in document.items()
              if isinstance(value, dict) and any(k in value for k in POSE2SIM_KEYS)}
    if not tables:
        raise ValueError(f"{path}: TOML without a camera table; {_EXPECTED}")
    return tables


def read_pose2sim_camera(path: str | Path, camera_name: str | None = None) -> Camera:
    """One camera of a Pose2Sim calibration file (``Calib*.toml``, as Pose2Sim's calibration writes it).

    Each camera is a table: ``size = [width, height]`` (px), ``matrix`` (3x3), ``distortions``
    (k1, k2, p1, p2), ``rotation`` and ``translation`` (OpenCV's rvec and tvec, world -> camera,
    metres), ``fisheye`` (must be false). ``camera_name`` is the table's key or its ``name``; it
    may be left out when the file holds one camera.

    Raises:
        ValueError: not such a file, the camera is not in it (the message lists those that are), or
            a key is missing or invalid; the message names the file and the table.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: camera file not found")
    tables = _pose2sim_tables(path)
    if camera_name is None:
        if len(tables) > 1:
            raise ValueError(f"{path}: holds {len(tables)} cameras ({', '.join(tables)}): choose one "
                             "(--camera-name NAME)")
        key = next(iter(tables))
    else:
        matches = [k for k, v in tables.items() if camera_name in (k, v.get("name"))]
        if not matches:
            raise ValueError(f"{path}: no camera named {camera_name!r} (it holds {', '.join(tables)})")
        key = matches[0]
    table = tables[key]
    where = f"{path} [{key}]"
    missing = [k for k in POSE2SIM_KEYS if k not in table]
    if missing:
        raise ValueError(f"{where}: no {', '.join(missing)} (a Pose2Sim camera has {', '.join(POSE2SIM_KEYS)})")
    if table.get("fisheye", False):
        raise ValueError(f"{where}: fisheye = true: graphpose's camera model is OpenCV's pinhole with radial and "
                         "tangential distortion, not the fisheye model")

    def array(name: str, shape: tuple[int, ...]) -> np.ndarray:
        try:
            value = np.array(table[name], dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: {name} = {str(table[name])[:60]}: expected numbers") from None
        if value.shape != shape or not np.all(np.isfinite(value)):
            raise ValueError(f"{where}: {name}: expected {' x '.join(map(str, shape))} finite numbers, got "
                             f"shape {value.shape}")
        return value

    K = check_camera_matrix(array("matrix", (3, 3)), f"[{key}] matrix")
    try:
        d = check_distortion(np.array(table["distortions"], dtype=float), f"[{key}] distortions")
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None
    image_size = None
    if "size" in table:
        size = array("size", (2,))
        if not np.all(size > 0) or not np.all(size == np.round(size)):
            raise ValueError(f"{where}: size = {size.tolist()}: expected [width, height] in whole pixels")
        image_size = (int(size[0]), int(size[1]))
    try:
        T = Transform.from_rvec_tvec(array("rotation", (3,)), array("translation", (3,)))
    except ValueError as exc:
        raise ValueError(f"{where}: invalid extrinsics: {exc}") from None
    return Camera(K, d, image_size, T)


def read_any_camera(path: str | os.PathLike, camera_name: str | None = None) -> Camera:
    """A camera from OpenCV FileStorage (:func:`read_camera`) or a Pose2Sim ``Calib*.toml``
    (:func:`read_pose2sim_camera`, ``camera_name`` choosing the camera), told apart by the content.

    Raises:
        ValueError: a file of neither kind (the message says what was expected), or an invalid one.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: camera file not found")
    if _looks_like_toml(path):
        return read_pose2sim_camera(path, camera_name)
    if camera_name is not None:
        raise ValueError(f"{path}: --camera-name chooses a camera of a Pose2Sim Calib*.toml; this is not TOML")
    try:
        return read_camera(path)
    except ValueError as exc:
        if "not a readable OpenCV FileStorage" in str(exc):
            raise ValueError(f"{exc}, nor a Pose2Sim calibration; {_EXPECTED}") from None
        raise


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
            T = camera.T_camera_world
            if T is not None:
                fs.writeComment("extrinsics: world -> camera (x_camera = R(rvec) x_world + tvec), metres")
                fs.write("rvec", T.rvec.reshape(3, 1))
                fs.write("tvec", T.translation.reshape(3, 1))
            for key, value in (extra or {}).items():
                fs.write(key, float(value))
        finally:
            fs.release()

"""OpenPose ``--write_json`` output: reading one file or a folder, writing, tracking the operator.

OpenPose writes one JSON file per video frame, ``<video>_<12 digits>_keypoints.json``, holding
``people[i].pose_keypoints_2d``: ``x0, y0, c0, x1, y1, c1, ...`` for the keypoints of its pose
model (:mod:`graphpose.model.keypoints`), in pixels, with ``0, 0, 0`` for a keypoint it did not find.
The frame number is the last group of digits of the file name before ``_keypoints.json`` (or
before ``.json`` for tools that name them differently, e.g. Pose2Sim's ``cam01.0000.json``).

Everything read here is validated: a file that is not JSON, not OpenPose's structure, with a
wrong number of keypoints for the layout, non-finite or absurd values, or a confidence outside
[0, 1] raises ``ValueError`` naming the file, the frame and the place in the file. A folder can
instead be read keeping the readable frames and listing the rejected files with their reasons
(``on_error="skip"``); :mod:`graphpose.io.session_folder` turns those into a warning or an error.

The arrays keep OpenPose's convention (``c = 0`` and ``x = y = 0`` for an undetected keypoint);
:func:`landmark_pixels` converts them to the model's landmarks with NaN where nothing was found.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, overload

import numpy as np
import numpy.typing as npt

from graphpose.io.files import atomic_path
from graphpose.model.keypoints import LAYOUTS, OBSERVED_LANDMARKS, KeypointLayout

JSON_SUFFIX = "_keypoints.json"
"""OpenPose's file name ending."""
MAX_JSON_BYTES = 64 * 2**20
"""Larger files are rejected (OpenPose's are kilobytes; even with face, hands and part candidates
of a crowd they stay far below this)."""
MAX_PIXEL = 1e5
"""Largest accepted |coordinate|, px, when the image size is unknown."""
IMAGE_MARGIN = 0.5
"""With a known image size, detected keypoints may lie this fraction of the width / height
outside the image (OpenPose extrapolates a little at the borders; beyond this it is corruption)."""
MAX_FRAME_NUMBER = 2**53
_FRAME_RE = re.compile(r"(\d+)\D*$")
_NUMBER_TYPES = {float, int}


def _layout(layout: KeypointLayout | str) -> KeypointLayout:
    if isinstance(layout, KeypointLayout):
        return layout
    if layout not in LAYOUTS:
        raise ValueError(f"unknown keypoint layout {layout!r}; expected one of {', '.join(LAYOUTS)}")
    return LAYOUTS[layout]


def frame_number(path: str | os.PathLike) -> int:
    """The frame number in an OpenPose JSON file name (the last group of digits before
    ``_keypoints.json`` or ``.json``).

    Raises:
        ValueError: the name has no digits, or an implausibly large number.
    """
    name = os.path.basename(os.fspath(path))
    stem = name[: -len(JSON_SUFFIX)] if name.endswith(JSON_SUFFIX) else name[:-5] if name.endswith(".json") else name
    match = _FRAME_RE.search(stem)
    if match is None:
        raise ValueError(f"{path}: no frame number in the file name (expected <video>_<digits>{JSON_SUFFIX})")
    digits = match.group(1)
    if len(digits) > 16 or int(digits) >= MAX_FRAME_NUMBER:
        raise ValueError(f"{path}: frame number {digits} in the file name is too large")
    return int(digits)


@dataclass(frozen=True, eq=False)
class OpenPoseFrame:
    """The people OpenPose found in one frame."""

    path: Path
    frame: int
    people: np.ndarray
    """(P, layout.size, 3) ``x, y, c`` per keypoint, px; ``c = 0`` (and ``x = y = 0``) where undetected."""


def _describe_count(n: int, layout: KeypointLayout) -> str:
    hint = ""
    if n % 3 == 0:
        others = [other.name for other in LAYOUTS.values() if other.size == n // 3 and other.name != layout.name]
        if others:
            hint = f"; {n // 3} keypoints is {' or '.join(others)}: check [keypoints] layout in session.toml"
    return (f"{n} numbers, expected {3 * layout.size} ({layout.name}: {layout.size} keypoints x (x, y, c)){hint}")


def _where(path: object, frame: int | None) -> str:
    return f"{path} (frame {frame})" if frame is not None else f"{path}"


def parse_openpose_json(data: bytes | str, layout: KeypointLayout | str, *, path: object = "<json>",
                        frame: int | None = None,
                        image_size: tuple[int, int] | None = None, check_values: bool = True) -> np.ndarray:
    """The people of one OpenPose JSON document: (P, layout.size, 3) ``x, y, c``.

    ``check_values=False`` skips the checks of the numbers (finite, confidence, position), for a
    caller that checks many frames at once.

    Raises:
        ValueError: not JSON, not OpenPose's structure, a wrong keypoint count, a value that is not a
            finite number, a confidence outside [0, 1], or a detected keypoint far outside the
            image; the message starts with ``path (frame N)`` and says where in the file.
    """
    layout = _layout(layout)
    where = _where(path, frame)
    if len(data) == 0:
        raise ValueError(f"{where}: empty file (expected OpenPose JSON with a 'people' list)")
    try:
        document = json.loads(data)
    except json.JSONDecodeError as exc:
        text = exc.doc.rstrip()
        ends_early = (exc.pos >= len(text) - 16 and not text.endswith(("}", "]"))
                      or exc.msg.startswith("Unterminated string"))
        kind = "truncated JSON" if ends_early else "invalid JSON"
        raise ValueError(f"{where}: line {exc.lineno} column {exc.colno}: {kind}: {exc.msg}") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{where}: not UTF-8 text (byte {exc.object[exc.start:exc.start + 1]!r} "
                         f"at offset {exc.start})") from None
    except RecursionError:
        raise ValueError(f"{where}: invalid JSON: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer literal longer than Python's int digit limit
        raise ValueError(f"{where}: invalid JSON: {exc}") from None
    if not isinstance(document, dict):
        raise ValueError(f"{where}: expected a JSON object with a 'people' list, got {type(document).__name__}")
    people = document.get("people")
    if not isinstance(people, list):
        raise ValueError(f"{where}: no 'people' list (expected OpenPose --write_json output)")
    K3 = 3 * layout.size
    out = np.zeros((len(people), layout.size, 3))
    for i, person in enumerate(people):
        if not isinstance(person, dict):
            raise ValueError(f"{where}: people[{i}] is {type(person).__name__}, expected an object")
        values = person.get("pose_keypoints_2d")
        if not isinstance(values, list):
            raise ValueError(f"{where}: people[{i}] has no 'pose_keypoints_2d' list")
        if len(values) != K3:
            raise ValueError(f"{where}: people[{i}].pose_keypoints_2d has {_describe_count(len(values), layout)}")
        try:
            row = np.array(values, dtype=float)
        except (TypeError, ValueError, OverflowError):
            row = None
        if row is None or row.shape != (K3,) or not set(map(type, values)) <= _NUMBER_TYPES:
            j = next(j for j, v in enumerate(values) if type(v) not in (float, int) or not _float_ok(v))
            raise ValueError(f"{where}: people[{i}].pose_keypoints_2d[{j}] ({_slot(layout, j)}) is "
                             f"{_short(values[j])}, expected a number")
        out[i] = row.reshape(layout.size, 3)
    if check_values:
        check_keypoint_values(out, layout, where, image_size)
    return out


def _float_ok(v: object) -> bool:
    try:
        float(v)  # type: ignore[arg-type]
        return True
    except (TypeError, ValueError, OverflowError):
        return False


def _short(v: object) -> str:
    text = json.dumps(v) if not isinstance(v, float) else repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _slot(layout: KeypointLayout, j: int) -> str:
    return f"keypoint {j // 3} {layout.names[j // 3]}, {'xyc'[j % 3]}"


def _value_limits(image_size: tuple[int, int] | None) -> tuple[np.ndarray, np.ndarray]:
    if image_size is None:
        return np.full(2, -MAX_PIXEL), np.full(2, MAX_PIXEL)
    size = np.asarray(image_size, dtype=float)
    return -IMAGE_MARGIN * size, (1.0 + IMAGE_MARGIN) * size


def _values_ok(people: np.ndarray, image_size: tuple[int, int] | None) -> np.ndarray:
    """(P,) whether each person passes :func:`check_keypoint_values` (one vectorised pass)."""
    low, high = _value_limits(image_size)
    with np.errstate(invalid="ignore"):
        conf = people[..., 2]
        xy = people[..., :2]
        ok = np.isfinite(people).all(axis=(1, 2)) & ((conf >= 0.0) & (conf <= 1.0)).all(axis=1)
        inside = (xy >= low) & (xy <= high)
        ok &= (inside.all(axis=-1) | ~(conf > 0)).all(axis=1)
    return np.asarray(ok)


def check_keypoint_values(people: np.ndarray, layout: KeypointLayout, where: str,
                          image_size: tuple[int, int] | None = None) -> None:
    """Check the numbers of (P, layout.size, 3) people as OpenPose writes them: finite, confidences
    in [0, 1], detected keypoints within the image (with :data:`IMAGE_MARGIN`) or +-:data:`MAX_PIXEL`.

    Raises:
        ValueError: the first bad number, its person and keypoint, after ``where``.
    """
    if people.size == 0:
        return
    finite = np.isfinite(people)
    if not finite.all():
        i, k, c = np.argwhere(~finite)[0]
        raise ValueError(f"{where}: people[{i}].pose_keypoints_2d[{3 * k + c}] ({_slot(layout, 3 * k + c)}) is "
                         f"{float(people[i, k, c])!r}, expected a finite number")
    conf = people[..., 2]
    bad = (conf < 0.0) | (conf > 1.0)
    if bad.any():
        i, k = np.argwhere(bad)[0]
        raise ValueError(f"{where}: people[{i}] keypoint {k} {layout.names[k]}: confidence {float(conf[i, k])!r} "
                         "is outside [0, 1]")
    detected = conf > 0
    xy = people[..., :2]
    low, high = _value_limits(image_size)
    outside = detected[..., None] & ((xy < low) | (xy > high))
    if outside.any():
        i, k, c = np.argwhere(outside)[0]
        limit = (f"the {image_size[0]}x{image_size[1]} image" if image_size is not None else f"+-{MAX_PIXEL:g} px")
        raise ValueError(f"{where}: people[{i}] keypoint {k} {layout.names[k]}: {'xy'[c]} = {float(xy[i, k, c])!r} px "
                         f"is far outside {limit}")


def _read_bytes(path: str) -> bytes:
    try:
        with open(path, "rb") as f:     # a buffer of the file's size, not of the largest one accepted
            data = f.read(min(os.fstat(f.fileno()).st_size, MAX_JSON_BYTES) + 1)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc.strerror})") from None
    if len(data) > MAX_JSON_BYTES:
        raise ValueError(f"{path}: larger than {MAX_JSON_BYTES // 2**20} MB, not an OpenPose keypoint file")
    return data


def read_openpose_json(path: str | os.PathLike, layout: KeypointLayout | str, *,
                       image_size: tuple[int, int] | None = None) -> OpenPoseFrame:
    """Read one OpenPose JSON file.

    Args:
        path: the file; its name gives the frame number (:func:`frame_number`).
        layout: the pose model that wrote it (a :class:`KeypointLayout` or its name).
        image_size: (width, height), px, when known: detected keypoints far outside it are rejected.

    Raises:
        ValueError: see :func:`parse_openpose_json`; the message names the file and frame.
    """
    frame = frame_number(path)
    data = _read_bytes(os.fspath(path))
    return OpenPoseFrame(Path(path), frame, parse_openpose_json(data, layout, path=path, frame=frame,
                                                                image_size=image_size))


class FramePeople(Sequence[np.ndarray]):
    """The people of each frame, as views into one packed array (no array object per frame held).

    ``packed`` is (N, K, 3), the people of every frame one after the other; ``counts`` (F,) how
    many belong to each frame. Item ``f`` is frame ``f``'s (counts[f], K, 3) view; a slice gives a
    tuple of views."""

    def __init__(self, packed: np.ndarray, counts: np.ndarray):
        counts = np.asarray(counts, dtype=np.int64)
        if counts.ndim != 1 or np.any(counts < 0) or int(counts.sum()) != len(packed):
            raise ValueError(f"frame people: {len(packed)} people, but counts {counts.shape} summing to "
                             f"{int(counts.sum()) if counts.ndim == 1 else '?'}")
        self.packed, self.counts = packed, counts
        self.starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64) if len(counts) else counts

    def __len__(self) -> int:
        return len(self.counts)

    @overload
    def __getitem__(self, index: int) -> np.ndarray: ...

    @overload
    def __getitem__(self, index: slice) -> tuple[np.ndarray, ...]: ...

    def __getitem__(self, index: int | slice) -> np.ndarray | tuple[np.ndarray, ...]:
        if isinstance(index, slice):
            return tuple(self[f] for f in range(*index.indices(len(self))))
        f = range(len(self))[index]     # an IndexError past either end, negative indices from the end
        start = int(self.starts[f])
        return self.packed[start:start + int(self.counts[f])]

    def take(self, frames: np.ndarray) -> FramePeople:
        """The people of ``frames`` (indices), in that order."""
        frames = np.asarray(frames, dtype=np.int64)
        if np.array_equal(frames, np.arange(len(self))):
            return self
        counts = self.counts[frames]
        rows = np.repeat(self.starts[frames] - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts) \
            + np.arange(int(counts.sum()))
        return FramePeople(self.packed[rows], counts)

    def row(self, frames: np.ndarray, person: np.ndarray) -> np.ndarray:
        """Indices into ``packed`` of person ``person[i]`` of frame ``frames[i]``."""
        return self.starts[np.asarray(frames, dtype=np.int64)] + np.asarray(person, dtype=np.int64)


@dataclass(frozen=True, eq=False)
class OpenPoseFolder:
    """The readable frames of an OpenPose output folder, sorted by frame number."""

    folder: Path
    layout: KeypointLayout
    frames: np.ndarray
    """(F,) frame numbers, strictly increasing."""
    files: tuple[str, ...]
    """(F,) file names (in ``folder``)."""
    people: FramePeople
    """(F,) arrays (P_f, layout.size, 3), see :class:`OpenPoseFrame`, packed in one array."""
    rejected: tuple[tuple[str, int | None, str], ...] = ()
    """Files that could not be used: (file name, frame number or None, the error message)."""
    ignored: tuple[str, ...] = ()
    """Other ``.json`` files in the folder that were not read (not ``*_keypoints.json``)."""

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def people_counts(self) -> np.ndarray:
        """(F,) number of people per frame."""
        return self.people.counts


def list_openpose_files(folder: str | os.PathLike) -> tuple[list[str], list[str]]:
    """The OpenPose JSON file names in ``folder`` (``*_keypoints.json``, or every ``*.json`` when
    there is none of those), and the other ``.json`` names that are therefore ignored."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: keypoint folder not found (expected OpenPose --write_json output)")
    try:
        names = [entry.name for entry in os.scandir(folder) if entry.name.endswith(".json") and entry.is_file()]
    except OSError as exc:
        raise ValueError(f"{folder}: cannot list the folder ({exc.strerror})") from None
    keypoint_names = [n for n in names if n.endswith(JSON_SUFFIX)]
    if keypoint_names:
        return keypoint_names, sorted(set(names) - set(keypoint_names))
    return names, []


def read_openpose_folder(folder: str | os.PathLike, layout: KeypointLayout | str, *,
                         image_size: tuple[int, int] | None = None,
                         on_error: Literal["raise", "skip"] = "raise") -> OpenPoseFolder:
    """Read every OpenPose JSON file of a folder, sorted by frame number.

    Args:
        folder: OpenPose's ``--write_json`` folder.
        layout: the pose model (a :class:`KeypointLayout` or its name).
        image_size: (width, height), px, when known (see :func:`read_openpose_json`).
        on_error: ``"raise"``: the first unreadable file raises; ``"skip"``: unreadable files are
            listed in :attr:`OpenPoseFolder.rejected` and the others returned.

    Raises:
        ValueError: the folder is missing or holds no JSON file, two files have the same frame
            number, or (with ``on_error="raise"``) a file is invalid.
    """
    layout = _layout(layout)
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip', got {on_error!r}")
    folder = Path(folder)
    names, ignored = list_openpose_files(folder)
    if not names:
        raise ValueError(f"{folder}: no OpenPose JSON files (expected *{JSON_SUFFIX}, one per frame)")
    numbered: list[tuple[int, str]] = []
    rejected: list[tuple[str, int | None, str]] = []
    for name in names:
        try:
            numbered.append((frame_number(name), name))
        except ValueError as exc:
            if on_error == "raise":
                raise ValueError(f"{folder / name}: {str(exc).split(': ', 1)[1]}") from None
            rejected.append((name, None, f"{folder / name}: {str(exc).split(': ', 1)[1]}"))
    numbered.sort()
    for (f0, n0), (f1, n1) in zip(numbered, numbered[1:]):
        if f0 == f1:
            raise ValueError(f"{folder}: {n0} and {n1} both hold frame {f0}")
    base = os.fspath(folder)
    # Each file's people go straight into one growing array: a long recording's frames are not
    # held as an array object each beside the parser's short-lived ones.
    packed = np.empty((len(numbered), layout.size, 3))
    used = 0
    frames, files, counts = [], [], []
    for frame, name in numbered:
        path = os.path.join(base, name)
        try:
            data = _read_bytes(path)
            arr = parse_openpose_json(data, layout, path=path, frame=frame, check_values=False)
        except ValueError as exc:
            if on_error == "raise":
                raise
            rejected.append((name, frame, str(exc)))
            continue
        if used + len(arr) > len(packed):
            packed = np.concatenate([packed[:used], np.empty((max(len(packed), len(arr)), layout.size, 3))])
        packed[used:used + len(arr)] = arr
        used += len(arr)
        frames.append(frame)
        files.append(name)
        counts.append(len(arr))
    packed = packed[:used].copy() if used < len(packed) else packed
    people = FramePeople(packed, np.array(counts, dtype=np.int64))
    # The numbers of every frame at once; a frame that fails is checked again for its message.
    if used:
        ok = _values_ok(packed, image_size)
        bad_frames = np.unique(np.repeat(np.arange(len(people)), people.counts)[~ok])
        drop = set()
        for i in bad_frames.tolist():
            try:
                check_keypoint_values(people[i], layout, _where(os.path.join(base, files[i]), frames[i]), image_size)
            except ValueError as exc:
                if on_error == "raise":
                    raise
                rejected.append((files[i], frames[i], str(exc)))
                drop.add(i)
        if drop:
            keep = [i for i in range(len(people)) if i not in drop]
            frames, files, people = [frames[i] for i in keep], [files[i] for i in keep], people.take(np.array(keep))
    rejected.sort(key=lambda r: (r[1] is None, r[1] if r[1] is not None else 0, r[0]))
    return OpenPoseFolder(folder, layout, np.array(frames, dtype=np.int64), tuple(files), people,
                          tuple(rejected), tuple(ignored))


# Writing.

_EMPTY_PARTS = ('"face_keypoints_2d":[],"hand_left_keypoints_2d":[],"hand_right_keypoints_2d":[],'
                '"pose_keypoints_3d":[],"face_keypoints_3d":[],"hand_left_keypoints_3d":[],"hand_right_keypoints_3d":[]')


def openpose_json_text(people: np.ndarray) -> str:
    """An OpenPose JSON document (version 1.3, as ``--write_json`` writes it) for (P, K, 3) people.

    Numbers are written with Python's shortest exact representation, so reading the text back
    gives the same floats.
    """
    people = np.asarray(people, dtype=float)
    if people.ndim != 3 or people.shape[2] != 3:
        raise ValueError(f"expected people of shape (P, K, 3), got {people.shape}")
    if not np.all(np.isfinite(people)):
        raise ValueError("people contain non-finite values (OpenPose writes 0, 0, 0 for an undetected keypoint)")
    persons = []
    for person in people:
        values = ",".join(["0" if v == 0.0 else repr(v) for v in person.ravel().tolist()])
        persons.append(f'{{"person_id":[-1],"pose_keypoints_2d":[{values}],{_EMPTY_PARTS}}}')
    return '{"version":1.3,"people":[' + ",".join(persons) + "]}\n"


def write_openpose_json(path: str | os.PathLike, people: np.ndarray) -> None:
    """Write one frame's people as OpenPose JSON (atomically)."""
    text = openpose_json_text(people)
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


# From raw keypoints to the model's landmarks.


def landmark_pixels(people: np.ndarray, layout: KeypointLayout | str,
                    landmarks: Sequence[str] = OBSERVED_LANDMARKS) -> tuple[np.ndarray, np.ndarray]:
    """The model's landmarks from raw OpenPose keypoints (..., layout.size, 3).

    A landmark the layout lacks is the mean of its sources (:meth:`KeypointLayout.sources`),
    found only where all of them are, with the lowest of their confidences.

    Returns:
        pixels (..., L, 2), NaN where not found; confidence (..., L), 0 where not found.
    """
    layout = _layout(layout)
    people = np.asarray(people, dtype=float)
    shape = people.shape[:-2]
    pixels = np.full(shape + (len(landmarks), 2), np.nan)
    confidence = np.zeros(shape + (len(landmarks),))
    for j, name in enumerate(landmarks):
        sources = list(layout.sources(name))
        c = people[..., sources, 2]
        found = np.all(c > 0, axis=-1)
        xy = people[..., sources, :2].mean(axis=-2) if len(sources) > 1 else people[..., sources[0], :2]
        pixels[..., j, :] = np.where(found[..., None], xy, np.nan)
        confidence[..., j] = np.where(found, c.min(axis=-1), 0.0)
    return pixels, confidence


@dataclass(frozen=True, eq=False)
class OperatorTrack:
    """Which person of each frame is the operator."""

    index: np.ndarray
    """(F,) index into the frame's people, -1 where nobody was detected."""
    ambiguous: np.ndarray
    """(F,) True where the two best candidates were nearly equally close."""
    distance: np.ndarray
    """(F,) the chosen person's distance to the reference, px (NaN when not compared)."""


def _person_point(people: np.ndarray, sources: Sequence[int]) -> np.ndarray:
    """(P, 2) mean of the sources where all are detected, NaN elsewhere."""
    c = people[:, list(sources), 2]
    xy = people[:, list(sources), :2].mean(axis=1)
    return np.where(np.all(c > 0, axis=1)[:, None], xy, np.nan)


def track_operator(people: Sequence[np.ndarray], layout: KeypointLayout | str,
                   anchor_px: npt.ArrayLike | None, *, anchor_neck_px: npt.ArrayLike | None = None,
                   ambiguity_ratio: float = 0.8, gate_px: float = 150.0) -> OperatorTrack:
    """Pick the operator among the people of each frame.

    The first time several people are seen (and whenever continuity is lost), the operator is
    the person whose MidHip is nearest ``anchor_px`` (where the chair's MidHip projects), or,
    for a person whose MidHip was not found, whose Neck is nearest ``anchor_neck_px``. After
    that, it is the person nearest the previous operator: the mean distance over the keypoints
    found in both (each keypoint of the reference is the last position where it was found).
    A continuity distance over ``gate_px`` counts as lost continuity. A frame is ambiguous when
    the second-best distance is within a factor ``1 / ambiguity_ratio`` of the best one.

    A frame with one person takes it; a frame with nobody gets -1.
    """
    layout = _layout(layout)
    if not 0.0 < ambiguity_ratio < 1.0:
        raise ValueError(f"ambiguity_ratio must be in (0, 1), got {ambiguity_ratio}")
    F = len(people)
    index = np.full(F, -1, dtype=np.int64)
    ambiguous = np.zeros(F, dtype=bool)
    distance = np.full(F, np.nan)
    mid, neck = layout.sources("MidHip"), layout.sources("Neck")
    anchor = None if anchor_px is None else np.asarray(anchor_px, dtype=float)
    anchor_neck = None if anchor_neck_px is None else np.asarray(anchor_neck_px, dtype=float)
    reference: np.ndarray | None = None  # (K, 3) last known operator keypoints
    for f in range(F):
        P = people[f]
        n = len(P)
        if n == 0:
            continue
        if n == 1:
            chosen = 0
        else:
            d = None
            if reference is not None:
                common = (P[:, :, 2] > 0) & (reference[None, :, 2] > 0)
                gap = np.linalg.norm(P[:, :, :2] - reference[None, :, :2], axis=-1)
                count = common.sum(axis=1)
                with np.errstate(invalid="ignore", divide="ignore"):
                    d = np.where(count > 0, np.where(common, gap, 0.0).sum(axis=1) / np.maximum(count, 1), np.inf)
                if not np.min(d) <= gate_px:
                    d = None
            if d is None:
                d = np.full(n, np.inf)
                if anchor is not None:
                    d = np.linalg.norm(_person_point(P, mid) - anchor, axis=1)
                    if anchor_neck is not None:
                        d = np.where(np.isnan(d), np.linalg.norm(_person_point(P, neck) - anchor_neck, axis=1), d)
                    d = np.where(np.isnan(d), np.inf, d)
            order = np.argsort(d, kind="stable")
            d1, d2 = d[order[0]], d[order[1]]
            if np.isfinite(d1):
                chosen = int(order[0])
                ambiguous[f] = d1 >= ambiguity_ratio * d2
                distance[f] = d1
            else:  # nothing to compare with: the most confident detection
                chosen = int(np.argmax(P[:, :, 2].sum(axis=1)))
                ambiguous[f] = True
        index[f] = chosen
        found = P[chosen, :, 2] > 0
        reference = P[chosen].copy() if reference is None else np.where(found[:, None], P[chosen], reference)
    return OperatorTrack(index, ambiguous, distance)

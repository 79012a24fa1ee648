"""Reference motion capture: readers for joint-centre and marker trajectories, and the mapping
of their names onto the model's landmarks.

Every reader returns :class:`MarkerTrajectories`: named points over time in metres, in
graphpose's world frame (z up). Files whose vertical is y (BVH, OpenSim/Pose2Sim TRC, many
C3D) are turned z-up by the cyclic permutation ``world = (file_z, file_x, file_y)``, a proper
rotation (for Pose2Sim this is the world of its camera calibration). Formats:

- **BVH** (:func:`read_bvh`): the hierarchy, offsets and channels are parsed and the global
  joint positions and orientations computed by the BVH skeleton's own forward kinematics,
  vectorised over frames (``R_global = R_parent R_local``; a joint's local rotation is the
  product of its rotation channels in the order listed; position channels add to the
  OFFSET). BVH has no unit: ``scale`` gives metres per file unit (CMU's are 0.056444 m).
  The cgspeed conversion of the CMU database starts with a reference pose that is not part of
  the take; ``reference_frame="auto"`` drops frame 0 when all its rotation channels are whole
  degrees and frame 1's are not (the signature of that pose).
- **TRC** (:func:`read_trc`): the OpenSim/Pose2Sim marker file: 3 header lines (``PathFileType``,
  the keys, their values, including ``Units`` and ``NumMarkers``), the marker names, the
  ``X1 Y1 Z1 ...`` line, then ``Frame# Time x y z ...`` rows; empty cells are gaps (NaN).
- **C3D** (:func:`read_c3d`, optional extra ``c3d``: ezc3d): ``POINT:LABELS``, ``POINT:UNITS``,
  ``POINT:RATE``; points with a negative residual and NaN points are gaps.
- **CSV** (:func:`read_points_csv`): graphpose's own ``t,<name>_x_m,<name>_y_m,<name>_z_m,...``
  (as ``graphpose demo`` writes ``keypoints3d.csv``), world frame, z up.

:func:`model_landmarks` maps the names onto the model's landmarks (:data:`DEFAULT_MAPPING`,
documented there) and, for BVH, reads the hand's orientation.
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Mapping, Sequence

import numpy as np

from graphpose.model.geometry import rotation_about
from graphpose.model.kinematics import LANDMARKS

CMU_UNIT_M = 0.056444
"""Metres per CMU BVH unit (the cgspeed conversion of the CMU Graphics Lab database)."""

Up = Literal["y", "z"]

Y_UP_TO_Z_UP = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
"""``world = Y_UP_TO_Z_UP @ file``: (x, y, z) of a y-up file -> (z, x, y), z up."""

LENGTH_UNITS_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254, "cmu": CMU_UNIT_M}
"""Length units the readers accept, metres per unit."""


def _frozen(a, dtype=float) -> np.ndarray:
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


def _to_world(points: np.ndarray, up: str) -> np.ndarray:
    """File coordinates (..., 3) -> z-up world; a permutation, so a NaN stays in its coordinate."""
    _up_rotation(up)
    return np.asarray(points, dtype=float)[..., [2, 0, 1]] if up == "y" else np.asarray(points, dtype=float)


def _up_rotation(up: str) -> np.ndarray:
    if up == "z":
        return np.eye(3)
    if up == "y":
        return Y_UP_TO_Z_UP
    raise ValueError(f"up must be 'y' or 'z' (the file's vertical axis), got {up!r}")


@dataclass(frozen=True, eq=False)
class MarkerTrajectories:
    """Named 3D points over time, graphpose world frame (z up), metres; NaN where missing."""

    t: np.ndarray
    """(T,) s."""
    names: tuple[str, ...]
    """Joint or marker names, as the file spells them."""
    positions: np.ndarray
    """(T, M, 3) m."""
    source: str = ""
    """The file read."""
    format: str = ""
    """``"bvh"``, ``"trc"``, ``"c3d"`` or ``"csv"``."""
    rate: float | None = None
    """Frames per second, when the file says."""
    frame: np.ndarray | None = None
    """(T,) the file's frame numbers (BVH: 0-based index in MOTION; TRC: ``Frame#``)."""
    orientations: Mapping[str, np.ndarray] = field(default_factory=dict)
    """Joint name -> (T, 3, 3) ``R_world_joint`` (BVH joints only)."""
    notes: tuple[str, ...] = ()
    """What the reader did that a user should know (a dropped reference frame, gaps...)."""
    names_line: int | None = None
    """Line of the file that declares the names (for error messages), when it has lines."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", _frozen(self.t))
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "positions", _frozen(self.positions))
        T = len(self.t)
        if self.positions.shape != (T, len(self.names), 3):
            raise ValueError(f"{self.source}: positions of shape {self.positions.shape} for {T} frames "
                             f"and {len(self.names)} names")
        frame = np.arange(T) if self.frame is None else self.frame
        object.__setattr__(self, "frame", _frozen(frame, np.int64))
        object.__setattr__(self, "orientations", {k: _frozen(v) for k, v in self.orientations.items()})

    def __len__(self) -> int:
        return len(self.t)

    def index(self, name: str) -> int:
        """Position of ``name`` (exact spelling) in :attr:`names`; ``ValueError`` otherwise."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"{self.source}: no point named {name!r} (it has {', '.join(self.names)})") from None

    def point(self, name: str) -> np.ndarray:
        """(T, 3) trajectory of one point."""
        return self.positions[:, self.index(name)]


# --- BVH ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class BvhJoint:
    """One joint (or End Site) of a BVH hierarchy, file units."""

    name: str
    """End Sites are named ``<parent>_End``."""
    parent: int
    """Index of the parent joint, -1 for the root."""
    offset: tuple[float, float, float]
    channels: tuple[str, ...]
    """E.g. ``("Zrotation", "Yrotation", "Xrotation")``; empty for an End Site."""
    channel_start: int
    """Column of the first channel in a MOTION row."""
    line: int
    """Line of the file that names the joint."""


@dataclass(frozen=True, eq=False)
class BvhClip:
    """A parsed BVH file: the skeleton and the raw channel values, file units and degrees."""

    joints: tuple[BvhJoint, ...]
    frame_time: float
    """s."""
    motion: np.ndarray
    """(F, C) channel values, one row per frame, as in the file."""
    path: str = ""


_CHANNELS = {"Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"}


def parse_bvh(path: str | Path) -> BvhClip:
    """Parse a BVH file's HIERARCHY and MOTION sections.

    Raises:
        ValueError: the file is not a complete BVH file; the message names the file and line.
    """
    path = Path(path)
    with open(path, encoding="utf-8", errors="replace") as f:
        lines = f.read().splitlines()
    where = str(path)

    tokens: list[tuple[str, int]] = []
    motion_line = None
    for number, text in enumerate(lines, 1):
        if text.strip().upper() == "MOTION":
            motion_line = number
            break
        tokens.extend((tok, number) for tok in text.replace("{", " { ").replace("}", " } ").split())
    if not tokens or tokens[0][0].upper() != "HIERARCHY":
        raise ValueError(f"{where}:1: not a BVH file (it must start with HIERARCHY)")
    if motion_line is None:
        raise ValueError(f"{where}:{len(lines)}: no MOTION section (truncated BVH file?)")

    joints: list[BvhJoint] = []
    position = [1]
    n_channels = [0]

    def take(expected: str | None = None) -> tuple[str, int]:
        if position[0] >= len(tokens):
            last = tokens[-1][1] if tokens else 1
            raise ValueError(f"{where}:{last}: the hierarchy ends early (unbalanced braces)")
        tok = tokens[position[0]]
        position[0] += 1
        if expected is not None and tok[0] != expected:
            raise ValueError(f"{where}:{tok[1]}: expected {expected!r}, found {tok[0]!r}")
        return tok

    def number() -> float:
        tok, line = take()
        try:
            return float(tok)
        except ValueError:
            raise ValueError(f"{where}:{line}: expected a number, found {tok!r}") from None

    def joint(parent: int, kind: str, kind_line: int) -> None:
        if kind == "End":
            take("Site")
            name = joints[parent].name + "_End"
        else:
            name, _ = take()
        take("{")
        take("OFFSET")
        offset = (number(), number(), number())
        channels: tuple[str, ...] = ()
        if kind != "End":
            tok, line = take("CHANNELS")
            count_tok, line = take()
            if not count_tok.isdigit():
                raise ValueError(f"{where}:{line}: expected the number of channels, found {count_tok!r}")
            channels = tuple(take()[0] for _ in range(int(count_tok)))
            for c in channels:
                if c not in _CHANNELS:
                    raise ValueError(f"{where}:{line}: unknown channel {c!r} of joint {name!r}")
        index = len(joints)
        joints.append(BvhJoint(name, parent, offset, channels, n_channels[0], kind_line))
        n_channels[0] += len(channels)
        while True:
            tok, line = take()
            if tok == "}":
                return
            if tok in ("JOINT", "End") and kind != "End":
                joint(index, tok, line)
            else:
                raise ValueError(f"{where}:{line}: unexpected {tok!r} in joint {name!r}")

    tok, line = take("ROOT")
    joint(-1, "ROOT", line)
    if position[0] != len(tokens):
        tok, line = tokens[position[0]]
        raise ValueError(f"{where}:{line}: unexpected {tok!r} after the root joint (one skeleton per file)")

    header = {}
    for offset, key in ((1, "frames:"), (2, "frame time:")):
        number_ = motion_line + offset
        text = lines[number_ - 1] if number_ <= len(lines) else ""
        if not text.strip().lower().startswith(key):
            raise ValueError(f"{where}:{number_}: expected '{key.capitalize()} ...' after MOTION, found {text.strip()!r}")
        value = text.split(":", 1)[1].strip()
        try:
            header[key] = int(value) if key == "frames:" else float(value)
        except ValueError:
            raise ValueError(f"{where}:{number_}: bad value {value!r} for {key!r}") from None
    frames, frame_time = header["frames:"], header["frame time:"]
    if frames < 1 or not frame_time > 0:
        raise ValueError(f"{where}:{motion_line + 1}: need at least one frame and a positive frame time")

    first = motion_line + 3
    rows = [(n, text) for n, text in enumerate(lines[first - 1:], first) if text.strip()]
    if len(rows) < frames:
        end = rows[-1][0] if rows else first - 1
        raise ValueError(f"{where}:{end}: the header promises {frames} frames but the file ends after "
                         f"{len(rows)} (truncated BVH file?)")
    if len(rows) > frames:
        raise ValueError(f"{where}:{rows[frames][0]}: more motion rows than the {frames} frames the header promises")
    C = n_channels[0]
    motion = np.empty((frames, C))
    for k, (n, text) in enumerate(rows):
        fields = text.split()
        if len(fields) != C:
            raise ValueError(f"{where}:{n}: frame {k} has {len(fields)} values, the hierarchy has {C} channels "
                             "(truncated BVH file?)")
        try:
            motion[k] = [float(v) for v in fields]
        except ValueError:
            raise ValueError(f"{where}:{n}: frame {k} has a value that is not a number") from None
    if not np.all(np.isfinite(motion)):
        k = int(np.argwhere(~np.isfinite(motion))[0, 0])
        raise ValueError(f"{where}:{rows[k][0]}: frame {k} has a non-finite value")
    return BvhClip(tuple(joints), frame_time, motion, where)


def bvh_forward_kinematics(clip: BvhClip) -> tuple[np.ndarray, np.ndarray]:
    """Global joint positions (F, J, 3) (file units) and orientations (F, J, 3, 3) of every frame."""
    F = len(clip.motion)
    J = len(clip.joints)
    positions = np.empty((F, J, 3))
    rotations = np.empty((F, J, 3, 3))
    for j, joint in enumerate(clip.joints):
        local_R = np.broadcast_to(np.eye(3), (F, 3, 3))
        local_t = np.broadcast_to(np.asarray(joint.offset, dtype=float), (F, 3)).copy()
        for c, name in enumerate(joint.channels):
            values = clip.motion[:, joint.channel_start + c]
            axis = name[0].lower()
            if name.endswith("rotation"):
                local_R = local_R @ rotation_about(axis, np.deg2rad(values))
            else:
                local_t[:, "xyz".index(axis)] += values
        if joint.parent < 0:
            rotations[:, j] = local_R
            positions[:, j] = local_t
        else:
            parent_R = rotations[:, joint.parent]
            rotations[:, j] = parent_R @ local_R
            positions[:, j] = positions[:, joint.parent] + np.einsum("fij,fj->fi", parent_R, local_t)
    return positions, rotations


def _is_reference_pose(clip: BvhClip) -> bool:
    """cgspeed's added frame 0: every rotation channel whole degrees, frame 1's not."""
    if len(clip.motion) < 2:
        return False
    rotation_columns = [j.channel_start + c for j in clip.joints for c, n in enumerate(j.channels)
                        if n.endswith("rotation")]
    first, second = clip.motion[0, rotation_columns], clip.motion[1, rotation_columns]
    whole = lambda v: np.all(np.abs(v - np.round(v)) < 1e-9)  # noqa: E731
    return bool(whole(first) and not whole(second))


def read_bvh(path: str | Path, *, scale: float | str = CMU_UNIT_M, up: Up = "y",
             reference_frame: Literal["auto", "keep", "drop"] = "auto") -> MarkerTrajectories:
    """Joint centres (every joint and End Site) and joint orientations of a BVH file.

    ``scale``: metres per file unit, or a unit name of :data:`LENGTH_UNITS_M` (default: CMU
    units). ``up``: the file's vertical axis (BVH: y). ``reference_frame``: drop the cgspeed
    reference pose (frame 0) automatically, always, or never. Times are ``frame * frame_time``
    with the file's frame index, so they do not shift when frame 0 is dropped.

    Raises:
        ValueError: a malformed or truncated file (file and line named), or a bad argument.
    """
    if reference_frame not in ("auto", "keep", "drop"):
        raise ValueError(f"reference_frame must be 'auto', 'keep' or 'drop', got {reference_frame!r}")
    _up_rotation(up)
    clip = parse_bvh(path)
    metres = _scale(scale, clip.path)
    positions, rotations = bvh_forward_kinematics(clip)
    frames = np.arange(len(clip.motion))
    notes: list[str] = []
    drop = reference_frame == "drop" or (reference_frame == "auto" and _is_reference_pose(clip))
    if drop:
        if len(frames) < 2:
            raise ValueError(f"{clip.path}: cannot drop the reference frame of a one-frame clip")
        positions, rotations, frames = positions[1:], rotations[1:], frames[1:]
        notes.append("dropped frame 0 (a reference pose, not part of the take)")
    R_up = _up_rotation(up)
    world = _to_world(positions, up) * metres
    world_R = np.einsum("ij,fmjk->fmik", R_up, rotations)
    names = [j.name for j in clip.joints]
    if len(set(names)) != len(names):
        duplicate = next(n for n in names if names.count(n) > 1)
        line = [j.line for j in clip.joints if j.name == duplicate][1]
        raise ValueError(f"{clip.path}:{line}: joint name {duplicate!r} appears twice")
    return MarkerTrajectories(frames * clip.frame_time, names, world, clip.path, "bvh",
                              1.0 / clip.frame_time, frames,
                              {name: world_R[:, j] for j, name in enumerate(names)
                               if clip.joints[j].channels}, tuple(notes), clip.joints[0].line)


def _scale(scale: float | str, where: str) -> float:
    if isinstance(scale, str):
        if scale.lower() in LENGTH_UNITS_M:
            return LENGTH_UNITS_M[scale.lower()]
        try:
            scale = float(scale)
        except ValueError:
            raise ValueError(f"{where}: unknown unit {scale!r}; use a number of metres per unit or one of "
                             f"{', '.join(LENGTH_UNITS_M)}") from None
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise ValueError(f"{where}: the scale must be a positive number of metres per unit, got {scale!r}")
    return float(scale)


# --- TRC ---------------------------------------------------------------------------------


def _cell(text: str, where: str, line: int, column: str) -> float:
    text = text.strip()
    if text == "" or text.lower() in ("nan", "-nan", "na"):
        return math.nan
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"{where}:{line}: {column}: {text!r} is not a number") from None


def read_trc(path: str | Path, *, up: Up = "y") -> MarkerTrajectories:
    """Marker trajectories of an OpenSim / Pose2Sim TRC file (tab separated).

    ``up``: the file's vertical axis (OpenSim and Pose2Sim: y). Units (``m``, ``mm``, ``cm``)
    come from the header. Empty or NaN cells are gaps.

    Raises:
        ValueError: a malformed header, a wrong number of markers, frames or values, or a
            non-numeric cell; the message names the file and line.
    """
    path = Path(path)
    where = str(path)
    with open(path, encoding="utf-8", errors="replace", newline="") as f:
        lines = f.read().splitlines()
    if len(lines) < 5:
        raise ValueError(f"{where}:{len(lines)}: a TRC file has 5 header lines, this one has {len(lines)} lines")
    if not lines[0].startswith("PathFileType"):
        raise ValueError(f"{where}:1: not a TRC file (the first line must start with 'PathFileType')")
    keys = lines[1].strip().split("\t")
    values = lines[2].strip().split("\t")
    if "NumMarkers" not in keys or "Units" not in keys or len(values) < len(keys):
        raise ValueError(f"{where}:2: TRC header keys must include NumMarkers and Units, with a value each "
                         f"on line 3 (got keys {keys} and values {values})")
    header = dict(zip(keys, values))
    try:
        n_markers = int(header["NumMarkers"])
        n_frames = int(header["NumFrames"]) if "NumFrames" in header else None
        rate = float(header.get("DataRate", "nan"))
    except ValueError:
        raise ValueError(f"{where}:3: NumMarkers, NumFrames and DataRate must be numbers, got {values}") from None
    units = header["Units"].strip().lower()
    if units not in ("m", "mm", "cm"):
        raise ValueError(f"{where}:3: unknown Units {header['Units']!r} (m, mm or cm)")
    metres = LENGTH_UNITS_M[units]
    names_row = lines[3].split("\t")
    if len(names_row) < 2 or names_row[0].strip() != "Frame#" or names_row[1].strip() != "Time":
        raise ValueError(f"{where}:4: the marker-name line must start with 'Frame#' and 'Time', got {names_row[:2]}")
    names = [n.strip() for n in names_row[2:] if n.strip()]
    if len(names) != n_markers:
        raise ValueError(f"{where}:4: {len(names)} marker names but NumMarkers is {n_markers}")
    if len(set(names)) != len(names):
        raise ValueError(f"{where}:4: a marker name appears twice: {names}")
    axes = [a.strip() for a in lines[4].split("\t")[2:] if a.strip()]
    expected = [f"{a}{i}" for i in range(1, n_markers + 1) for a in "XYZ"]
    if axes != expected:
        raise ValueError(f"{where}:5: expected the coordinate line 'X1 Y1 Z1 ... Z{n_markers}', "
                         f"got {' '.join(axes[:6])}{' ...' if len(axes) > 6 else ''}")
    width = 2 + 3 * n_markers
    rows, frames, numbers = [], [], []
    for line, text in enumerate(lines[5:], 6):
        if not text.strip():
            continue
        fields = text.split("\t")
        if len(fields) < width or any(v.strip() for v in fields[width:]):
            raise ValueError(f"{where}:{line}: expected {width} tab-separated values (Frame#, Time and "
                             f"{n_markers} markers x 3), got {len(fields)}")
        frame = _cell(fields[0], where, line, "Frame#")
        if not math.isfinite(frame) or frame != int(frame):
            raise ValueError(f"{where}:{line}: Frame# {fields[0]!r} is not a whole number")
        frames.append(int(frame))
        numbers.append(line)
        rows.append([_cell(v, where, line, "Time" if i == 1 else f"column {i + 1}")
                     for i, v in enumerate(fields[1:width], 1)])
    if not rows:
        raise ValueError(f"{where}:{len(lines)}: no data rows")
    if n_frames is not None and len(rows) != n_frames:
        raise ValueError(f"{where}:{numbers[-1]}: the header says NumFrames {n_frames}, the file has "
                         f"{len(rows)} rows (truncated TRC file?)")
    data = np.asarray(rows)
    t = data[:, 0]
    bad = ~np.isfinite(t)
    if np.any(bad) or np.any(np.diff(t) <= 0):
        k = int(np.argmax(bad)) if np.any(bad) else int(np.argmax(np.diff(t) <= 0)) + 1
        raise ValueError(f"{where}:{numbers[k]}: times must be finite and increasing")
    points = data[:, 1:].reshape(len(rows), n_markers, 3) * metres
    world = _to_world(points, up)
    gaps = float(np.mean(np.isnan(points)))
    notes = (f"{100 * gaps:.1f}% of marker coordinates are gaps",) if gaps else ()
    return MarkerTrajectories(t, names, world, where, "trc", rate if math.isfinite(rate) else None,
                              np.asarray(frames), {}, notes, 4)


# --- C3D ---------------------------------------------------------------------------------


def read_c3d(path: str | Path, *, up: Up = "z") -> MarkerTrajectories:
    """Marker trajectories of a C3D file, through ezc3d (``pip install 'graphpose[c3d]'``).

    ``up``: the lab's vertical axis (Vicon and Qualisys: z; some labs, e.g. Kinetics
    Toolkit's examples: y). Points ezc3d marks invalid (negative residual) or NaN are gaps.
    Labels keep their subject prefix (``Subject:RSHO``); :func:`model_landmarks` ignores it.

    Raises:
        ValueError: ezc3d is missing, the file cannot be read, or its units are unknown.
    """
    where = str(path)
    try:
        import ezc3d
    except ImportError:
        raise ValueError(f"{where}: reading C3D needs ezc3d: pip install 'graphpose[c3d]' (or pip install ezc3d)") from None
    if not Path(path).is_file():
        raise FileNotFoundError(f"{where}: no such file")
    try:
        c3d = ezc3d.c3d(str(path), extract_forceplat_data=False)
    except Exception as exc:  # ezc3d raises RuntimeError / IOError with its own message
        raise ValueError(f"{where}: not a readable C3D file ({exc})") from None
    point = c3d["parameters"]["POINT"]
    labels = list(point["LABELS"]["value"])
    for extra in ("LABELS2", "LABELS3"):
        if extra in point:
            labels += list(point[extra]["value"])
    data = np.asarray(c3d["data"]["points"], dtype=float)  # (4, M, F)
    labels = [label.strip() for label in labels[:data.shape[1]]]
    if len(labels) != data.shape[1]:
        raise ValueError(f"{where}: {data.shape[1]} points but {len(labels)} POINT:LABELS")
    units = str(point["UNITS"]["value"][0]).strip().lower() if "UNITS" in point else "mm"
    if units not in ("m", "mm", "cm"):
        raise ValueError(f"{where}: unknown POINT:UNITS {units!r} (m, mm or cm)")
    rate = float(np.ravel(point["RATE"]["value"])[0]) if "RATE" in point else float(c3d["header"]["points"]["frame_rate"])
    if not rate > 0:
        raise ValueError(f"{where}: POINT:RATE must be positive, got {rate}")
    xyz = np.moveaxis(data[:3], 0, -1).transpose(1, 0, 2) * LENGTH_UNITS_M[units]  # (F, M, 3)
    residuals = c3d["data"].get("meta_points", {}).get("residuals")
    if residuals is not None:
        invalid = np.asarray(residuals)[0].T < 0  # (F, M)
        xyz[invalid] = np.nan
    first = int(c3d["header"]["points"]["first_frame"])
    frames = first + np.arange(xyz.shape[0])
    world = _to_world(xyz, up)
    gaps = float(np.mean(np.isnan(xyz)))
    notes = (f"{100 * gaps:.1f}% of marker coordinates are gaps",) if gaps else ()
    return MarkerTrajectories(frames / rate, labels, world, where, "c3d", rate, frames, {}, notes)


# --- graphpose CSV -------------------------------------------------------------------------

_COLUMN = re.compile(r"^(?P<name>.+)_(?P<axis>[xyz])_m$")


def read_points_csv(path: str | Path, *, up: Up = "z") -> MarkerTrajectories:
    """Points from graphpose's CSV layout ``t,<name>_x_m,<name>_y_m,<name>_z_m,...`` (world
    frame, z up unless ``up`` says otherwise). Empty cells and ``nan`` are gaps.

    Raises:
        ValueError: a missing ``t`` column, a column that is not ``<name>_<x|y|z>_m``, a point
            without all three coordinates, a non-numeric cell, or decreasing times (file and
            line named).
    """
    path = Path(path)
    where = str(path)
    with open(path, encoding="utf-8", newline="") as f:
        rows = list(csv.reader(f))
    if not rows or not rows[0]:
        raise ValueError(f"{where}:1: empty file (expected a header t,<name>_x_m,...)")
    header = [h.strip() for h in rows[0]]
    if header[0] != "t":
        raise ValueError(f"{where}:1: the first column must be 't' (seconds), got {header[0]!r}")
    names: list[str] = []
    columns: dict[tuple[str, str], int] = {}
    for i, h in enumerate(header[1:], 1):
        m = _COLUMN.match(h)
        if not m:
            raise ValueError(f"{where}:1: column {h!r} is not <name>_x_m, <name>_y_m or <name>_z_m")
        if m["name"] not in names:
            names.append(m["name"])
        columns[(m["name"], m["axis"])] = i
    for n in names:
        for a in "xyz":
            if (n, a) not in columns:
                raise ValueError(f"{where}:1: point {n!r} has no {n}_{a}_m column")
    data = []
    for line, row in enumerate(rows[1:], 2):
        if not any(c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise ValueError(f"{where}:{line}: {len(row)} values, the header has {len(header)} columns")
        data.append([_cell(c, where, line, header[i]) for i, c in enumerate(row)])
    if not data:
        raise ValueError(f"{where}:{len(rows)}: no data rows")
    table = np.asarray(data)
    t = table[:, 0]
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        k = int(np.argmax(~np.isfinite(t))) if not np.all(np.isfinite(t)) else int(np.argmax(np.diff(t) < 0)) + 1
        raise ValueError(f"{where}:{k + 2}: times must be finite and non-decreasing")
    index = np.array([[columns[(n, a)] for a in "xyz"] for n in names])
    points = _to_world(table[:, index], up)
    dt = np.diff(t)
    rate = float(1.0 / np.median(dt)) if len(t) > 1 and np.median(dt) > 0 else None
    return MarkerTrajectories(t, names, points, where, "csv", rate, names_line=1)


FORMATS = ("bvh", "trc", "c3d", "csv")


def read_mocap(path: str | Path, format: str | None = None, *, up: Up | None = None,
               scale: float | str | None = None, reference_frame: str = "auto") -> MarkerTrajectories:
    """Read any supported file; ``format`` defaults to the file's suffix, ``up`` to the format's
    usual vertical (BVH, TRC: y; C3D, CSV: z). ``scale`` applies to BVH only (default CMU units)."""
    fmt = (format or Path(path).suffix.lstrip(".")).lower()
    if fmt not in FORMATS:
        raise ValueError(f"{path}: unknown motion-capture format {fmt!r}; use one of {', '.join(FORMATS)}")
    if scale is not None and fmt != "bvh":
        raise ValueError(f"{path}: a scale applies to BVH files only ({fmt} files carry their units)")
    default_up = {"bvh": "y", "trc": "y", "c3d": "z", "csv": "z"}[fmt]
    up = up or default_up
    if fmt == "bvh":
        return read_bvh(path, scale=CMU_UNIT_M if scale is None else scale, up=up,
                        reference_frame=reference_frame)  # type: ignore[arg-type]
    if fmt == "trc":
        return read_trc(path, up=up)
    if fmt == "c3d":
        return read_c3d(path, up=up)
    return read_points_csv(path, up=up)


# --- names -> model landmarks ----------------------------------------------------------------

Alternatives = tuple[tuple[str, ...], ...]

HAND_FRAME_CMU = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
"""``R_joint_hand`` for the CMU/MotionBuilder ``RightHand`` joint: in the BVH rest pose (T-pose,
right arm along -x, thumb forward +z, palm down) the model's hand frame (x = thumb direction,
y = from the fingers to the wrist, z = back of the hand) is (z, x, y) of the joint's frame, and
that rest pose is the model's neutral forearm (mid-position) and wrist."""


@dataclass(frozen=True, eq=False)
class LandmarkMapping:
    """How to compute the model's landmarks (and the hips, for the pelvis axis) from named points.

    Each entry lists alternatives in order of preference; an alternative is a tuple of point
    names whose mean is the landmark. The first alternative whose names all exist in the file
    is used. Names match case-insensitively, ignoring a ``prefix:`` (C3D subject, Mixamo).
    """

    points: Mapping[str, Alternatives]
    """Keys: landmarks of :data:`LANDMARKS` plus ``RHip`` and ``LHip``."""
    hand: tuple[tuple[str, np.ndarray], ...] = ()
    """Alternatives for the hand orientation: (joint name, ``R_joint_hand``) of a BVH joint."""

    def replaced(self, points: Mapping[str, Sequence[str]]) -> "LandmarkMapping":
        """A copy in which each landmark named in ``points`` is the mean of exactly those names.

        Raises:
            ValueError: a key is not a landmark (nor RHip/LHip) or has no names.
        """
        known = LANDMARKS + ("RHip", "LHip")
        new = dict(self.points)
        for key, names in points.items():
            if key not in known:
                raise ValueError(f"unknown landmark {key!r}; the landmarks are {', '.join(known)}")
            names = tuple(n.strip() for n in names if n.strip())
            if not names:
                raise ValueError(f"landmark {key!r}: no point names given")
            new[key] = (names,)
        return LandmarkMapping(new, self.hand)


DEFAULT_MAPPING = LandmarkMapping({
    # MidHip: mid-point of the hip joint centres (BVH UpLeg joints, BODY_25 keypoints, hip
    # joint centres); with Plug-in-Gait pelvis markers only, the centroid of the four (a few cm
    # above and in front of the hip centres).
    "MidHip": (("MidHip",), ("LeftUpLeg", "RightUpLeg"), ("RHip", "LHip"), ("RHJC", "LHJC"),
               ("RASI", "LASI", "RPSI", "LPSI")),
    "RHip": (("RightUpLeg",), ("RHip",), ("RHJC",), ("RASI", "RPSI")),
    "LHip": (("LeftUpLeg",), ("LHip",), ("LHJC",), ("LASI", "LPSI")),
    # Neck: the model's is the mid-point of the shoulder joints, so that first; then a neck
    # point the source defines, then the mid-point of C7 and the sternal notch (ISB thorax).
    "Neck": (("RightArm", "LeftArm"), ("RShoulder", "LShoulder"), ("AcromionR", "AcromionL"),
             ("RSHO", "LSHO"), ("Neck",), ("C7", "CLAV")),
    # RShoulder: the shoulder joint centre, or the acromion as given (it lies 3-5 cm above and
    # lateral of the glenohumeral centre; the upper arm length absorbs most of it).
    "RShoulder": (("RShoulder",), ("RightArm",), ("RGHJC",), ("AcromionR",), ("RSHO",)),
    # RElbow: the joint centre, or the mid-point of the epicondyles, or the lateral one as given.
    "RElbow": (("RElbow",), ("RightForeArm",), ("RElbowJC",), ("MedialEpicondyleR", "LateralEpicondyleR"),
               ("RMEL", "RELB"), ("RELB",)),
    # RWrist: the joint centre, or the mid-point of the radial and ulnar styloids (Plug-in-Gait
    # RWRA/RWRB).
    "RWrist": (("RWrist",), ("RightHand",), ("RWristJC",), ("RadialStyloidR", "UlnarStyloidR"),
               ("RWRA", "RWRB")),
    "Grasp": (("Grasp",),),
}, hand=(("RightHand", HAND_FRAME_CMU),))
"""Names of the CMU/MotionBuilder BVH skeleton, OpenPose BODY_25/BODY_25B (Pose2Sim TRC),
graphpose's own CSV, anatomical landmarks (Kinetics Toolkit C3D) and Plug-in-Gait markers."""


@dataclass(frozen=True, eq=False)
class ModelLandmarks:
    """Motion capture expressed as the model's landmarks, world frame, m; NaN where unobserved."""

    t: np.ndarray
    """(T,) s."""
    frame: np.ndarray
    """(T,) the file's frame numbers."""
    points: np.ndarray
    """(T, 6, 3) in :data:`LANDMARKS` order."""
    hips: np.ndarray
    """(T, 2, 3) right and left hip, for the pelvis axis."""
    hand_rotation: np.ndarray | None
    """(T, 3, 3) ``R_world_hand`` in the model's hand-frame convention, when the source has it."""
    sources: Mapping[str, str]
    """What each landmark (and ``RHip``, ``LHip``, ``hand``) was computed from ("" = not available)."""
    source: str = ""
    rate: float | None = None
    notes: tuple[str, ...] = ()

    def observed(self) -> np.ndarray:
        """(T, 6) bool: the landmark is finite in that frame."""
        return np.all(np.isfinite(self.points), axis=-1)


def _normalise(name: str) -> str:
    return name.rsplit(":", 1)[-1].strip().lower()


def model_landmarks(trajectories: MarkerTrajectories, mapping: LandmarkMapping = DEFAULT_MAPPING,
                    *, require: Sequence[str] = ("RShoulder", "RElbow", "RWrist")) -> ModelLandmarks:
    """The model's landmarks from a file's named points, by ``mapping``.

    Raises:
        ValueError: a landmark in ``require`` cannot be computed (the message lists what the
            file has), or two names of the file normalise to the same one.
    """
    by_name: dict[str, int] = {}
    for i, name in enumerate(trajectories.names):
        by_name.setdefault(_normalise(name), i)
    T = len(trajectories)
    points = {}
    sources = {}
    for key in LANDMARKS + ("RHip", "LHip"):
        value = np.full((T, 3), np.nan)
        sources[key] = ""
        for alternative in mapping.points.get(key, ()):
            idx = [by_name.get(_normalise(n)) for n in alternative]
            if all(i is not None for i in idx):
                value = trajectories.positions[:, idx].mean(axis=1)  # NaN if any is a gap
                sources[key] = " + ".join(trajectories.names[i] for i in idx)  # type: ignore[index]
                if len(idx) > 1:
                    sources[key] = f"mean({sources[key]})"
                break
        points[key] = value
    missing = [k for k in require if not sources.get(k)]
    if missing:
        where = trajectories.source + (f":{trajectories.names_line}" if trajectories.names_line else "")
        raise ValueError(f"{where}: cannot find the landmark(s) {', '.join(missing)} "
                         f"(looked for {'; '.join('/'.join('+'.join(a) for a in mapping.points.get(k, ())) for k in missing)}); "
                         f"the file has {', '.join(trajectories.names)}")
    hand_rotation = None
    sources["hand"] = ""
    orientations = {_normalise(k): v for k, v in trajectories.orientations.items()}
    for joint, R_joint_hand in mapping.hand:
        if _normalise(joint) in orientations:
            hand_rotation = orientations[_normalise(joint)] @ np.asarray(R_joint_hand, dtype=float)
            sources["hand"] = f"orientation of {joint}"
            break
    notes = list(trajectories.notes)
    for key in LANDMARKS + ("RHip", "LHip"):
        if sources[key]:
            gaps = float(np.mean(np.isnan(points[key][:, 0])))
            if gaps:
                notes.append(f"{key}: {100 * gaps:.1f}% of frames missing")
    return ModelLandmarks(
        _frozen(trajectories.t), _frozen(trajectories.frame, np.int64),
        _frozen(np.stack([points[k] for k in LANDMARKS], axis=1)),
        _frozen(np.stack([points["RHip"], points["LHip"]], axis=1)),
        None if hand_rotation is None else _frozen(hand_rotation),
        sources, trajectories.source, trajectories.rate, tuple(notes))


__all__ = [
    "CMU_UNIT_M", "Y_UP_TO_Z_UP", "LENGTH_UNITS_M", "MarkerTrajectories", "BvhJoint", "BvhClip", "parse_bvh",
    "bvh_forward_kinematics", "read_bvh", "read_trc", "read_c3d", "read_points_csv", "read_mocap", "FORMATS",
    "HAND_FRAME_CMU", "LandmarkMapping", "DEFAULT_MAPPING", "ModelLandmarks", "model_landmarks",
]

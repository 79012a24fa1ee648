"""BVH: the hierarchy, offsets and channels are parsed and the global joint positions and
orientations computed by the BVH skeleton's own forward kinematics, vectorised over frames
(``R_global = R_parent R_local``; a joint's local rotation is the product of its rotation
channels in the order listed; position channels add to the OFFSET).

BVH has no unit: ``scale`` gives metres per file unit (:data:`CMU_UNIT_M` for CMU's). The
cgspeed conversion of the CMU database starts with a reference pose that is not part of the
take; ``reference_frame="auto"`` drops frame 0 when all its rotation channels are whole degrees
and frame 1's are not (the signature of that pose).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from graphpose.io.mocap.trajectories import (
    CMU_UNIT_M,
    LENGTH_UNITS_M,
    MarkerTrajectories,
    Up,
    to_world,
    up_rotation,
)
from graphpose.model.geometry import rotation_about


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
    for line_number, text in enumerate(lines, 1):
        if text.strip().upper() == "MOTION":
            motion_line = line_number
            break
        tokens.extend((tok, line_number) for tok in text.replace("{", " { ").replace("}", " } ").split())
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
            raise ValueError(f"{where}:{number_}: expected '{key.capitalize()} ...' after MOTION, "
                             f"found {text.strip()!r}")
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
    up_rotation(up)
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
    R_up = up_rotation(up)
    world = to_world(positions, up) * metres
    world_R = np.einsum("ij,fmjk->fmik", R_up, rotations)
    names = [j.name for j in clip.joints]
    if len(set(names)) != len(names):
        duplicate = next(n for n in names if names.count(n) > 1)
        line = [j.line for j in clip.joints if j.name == duplicate][1]
        raise ValueError(f"{clip.path}:{line}: joint name {duplicate!r} appears twice")
    return MarkerTrajectories(frames * clip.frame_time, tuple(names), world, clip.path, "bvh",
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

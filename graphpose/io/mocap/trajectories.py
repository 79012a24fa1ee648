"""Named 3D points over time, as every motion-capture reader returns them, and what the readers
share: length units, the turn of a y-up file to graphpose's z-up world, table cells.

Files whose vertical is y (BVH, OpenSim/Pose2Sim TRC, many C3D) are turned z-up by the cyclic
permutation ``world = (file_z, file_x, file_y)``, a proper rotation (for Pose2Sim this is the
world of its camera calibration).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

CMU_UNIT_M = 0.056444
"""Metres per CMU BVH unit (the cgspeed conversion of the CMU Graphics Lab database)."""

Up = Literal["y", "z"]

Y_UP_TO_Z_UP = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
"""``world = Y_UP_TO_Z_UP @ file``: (x, y, z) of a y-up file -> (z, x, y), z up."""

LENGTH_UNITS_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254, "cmu": CMU_UNIT_M}
"""Length units the readers accept, metres per unit."""


def frozen_array(a, dtype: npt.DTypeLike = float) -> np.ndarray:
    """A read-only copy of ``a`` (the readers' results are immutable)."""
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


def to_world(points: np.ndarray, up: str) -> np.ndarray:
    """File coordinates (..., 3) -> z-up world; a permutation, so a NaN stays in its coordinate."""
    up_rotation(up)
    return np.asarray(points, dtype=float)[..., [2, 0, 1]] if up == "y" else np.asarray(points, dtype=float)


def up_rotation(up: str) -> np.ndarray:
    """``R_world_file`` of a file whose vertical is ``up``; ``ValueError`` for another axis."""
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
        object.__setattr__(self, "t", frozen_array(self.t))
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "positions", frozen_array(self.positions))
        T = len(self.t)
        if self.positions.shape != (T, len(self.names), 3):
            raise ValueError(f"{self.source}: positions of shape {self.positions.shape} for {T} frames "
                             f"and {len(self.names)} names")
        frame = np.arange(T) if self.frame is None else self.frame
        object.__setattr__(self, "frame", frozen_array(frame, np.int64))
        object.__setattr__(self, "orientations", {k: frozen_array(v) for k, v in self.orientations.items()})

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


def table_cell(text: str, where: str, line: int, column: str) -> float:
    """A number of a text table (TRC, CSV); an empty or NaN cell is a gap (NaN). The error names
    the file, the line and the column."""
    text = text.strip()
    if text == "" or text.lower() in ("nan", "-nan", "na"):
        return math.nan
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"{where}:{line}: {column}: {text!r} is not a number") from None

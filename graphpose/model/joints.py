"""The joint table of the 10-DOF seated torso + right-arm chain: names, axes, signs, limits.

Segment frames follow the ISB convention (Wu et al. 2002, 2005): ``x`` anterior, ``y``
superior, ``z`` to the subject's right. At the zero posture every segment frame is aligned
with the pelvis (chair) frame. Each joint rotates the next segment about one axis of the
segment before it, in chain order, so the state ``q`` is also the rotation order:

- torso (thorax on pelvis): Z-X-Y as ISB recommends for the spine (Wu et al. 2002):
  flexion/extension, lateral bending, axial rotation;
- shoulder (humerus on thorax): X-Z-Y, i.e. abduction, flexion, axial rotation, in the order
  the paper numbers them (q4 abduction, q5 "vertical rotation" = flexion, q6 "horizontal
  rotation" = internal/external rotation, which swings the flexed forearm in the horizontal
  plane). ISB's Y-X-Y sequence for the humerus is singular at the zero posture (arm hanging),
  where every estimator starts; X-Z-Y (one of the sequences compared by Senk & Cheze 2006)
  is singular only at +-90 deg flexion (arm horizontal, pointing forward or backward);
- elbow flexion about the humerus's Z; forearm pronation/supination about its long axis Y;
- wrist flexion/extension, then radial/ulnar deviation.

A positive angle is a right-hand rotation about ``sign * axis``; the signs are chosen so that
each positive angle is the movement named in ``positive``.

Ranges of motion: the paper cites Levangie & Norkin and NASA-STD-3000 but publishes no
numbers. The upper-limb ranges here are the AAOS normal values (American Academy of
Orthopaedic Surgeons, *Joint Motion: Method of Measuring and Recording*, 1965) as tabulated by
Norkin & White, *Measurement of Joint Motion: A Guide to Goniometry* (F.A. Davis), Table A.1;
the trunk ranges are the AAOS thoracolumbar values reported in the same book. Where a number
is a modelling choice of ours, ``source`` says so.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from graphpose.model.ops import NUMPY

Axis = Literal["x", "y", "z"]

_AAOS_UPPER = "AAOS 1965 normal ROM, as tabulated in Norkin & White, Measurement of Joint Motion, Table A.1"
_AAOS_SPINE = "AAOS 1965 thoracolumbar ROM, as reported in Norkin & White, Measurement of Joint Motion"


@dataclass(frozen=True)
class Joint:
    """One revolute degree of freedom of the chain."""

    index: int
    """Position in the state vector ``q`` (0-based; the paper's q1 is index 0)."""
    name: str
    """Identifier used in files (``<name>_deg`` columns) and on the command line."""
    paper_symbol: str
    """The paper's name for it (q1 ... q10)."""
    axis: Axis
    """Axis of the proximal segment's frame the joint rotates about."""
    sign: int
    """+1 or -1: a positive angle is a right-hand rotation about ``sign * axis``."""
    positive: str
    """Anatomical meaning of a positive angle."""
    negative: str
    """Anatomical meaning of a negative angle."""
    lower_deg: float
    """Lower limit, degrees (the ``negative`` movement's range, negated)."""
    upper_deg: float
    """Upper limit, degrees."""
    source: str
    """Where the two limits come from."""

    @property
    def lower(self) -> float:
        """Lower limit, radians."""
        return float(np.deg2rad(self.lower_deg))

    @property
    def upper(self) -> float:
        """Upper limit, radians."""
        return float(np.deg2rad(self.upper_deg))

    @property
    def column(self) -> str:
        """Column name in posture CSV files."""
        return f"{self.name}_deg"


JOINTS: tuple[Joint, ...] = (
    Joint(0, "torso_flexion", "q1", "z", -1, "flexion (trunk leans forward)", "extension",
          -25.0, 80.0, _AAOS_SPINE + " (flexion 80, extension 25)"),
    Joint(1, "torso_lateral_bending", "q2", "x", +1, "bending to the right", "bending to the left",
          -35.0, 35.0, _AAOS_SPINE + " (lateral flexion 35 each side)"),
    Joint(2, "torso_axial_rotation", "q3", "y", -1, "rotation to the right", "rotation to the left",
          -45.0, 45.0, _AAOS_SPINE + " (rotation 45 each side)"),
    Joint(3, "shoulder_abduction", "q4", "x", -1, "abduction (arm away from the body's side)",
          "adduction (arm across the front of the body)", -30.0, 180.0,
          _AAOS_UPPER + " (abduction 180); adduction -30 is a graphpose choice: the trunk blocks "
          "adduction of the hanging arm, but a reach across the front of the body needs some"),
    Joint(4, "shoulder_flexion", "q5", "z", +1, "flexion (arm raised forward)", "extension (arm backward)",
          -60.0, 180.0, _AAOS_UPPER + " (flexion 180, extension 60)"),
    Joint(5, "shoulder_rotation", "q6", "y", +1, "internal (medial) rotation", "external (lateral) rotation",
          -90.0, 70.0, _AAOS_UPPER + " (medial rotation 70, lateral rotation 90)"),
    Joint(6, "elbow_flexion", "q7", "z", +1, "flexion", "hyperextension (excluded)",
          0.0, 150.0, _AAOS_UPPER + " (flexion 150, extension 0)"),
    Joint(7, "forearm_pronation", "q8", "y", +1, "pronation (from the thumb-forward mid-position)",
          "supination", -80.0, 80.0, _AAOS_UPPER + " (pronation 80, supination 80 from mid-position)"),
    Joint(8, "wrist_flexion", "q9", "x", +1, "flexion (palm-ward)", "extension (dorsal)",
          -70.0, 80.0, _AAOS_UPPER + " (flexion 80, extension 70)"),
    Joint(9, "wrist_deviation", "q10", "z", +1, "radial deviation (thumb-ward)", "ulnar deviation",
          -30.0, 20.0, _AAOS_UPPER + " (radial deviation 20, ulnar deviation 30)"),
)
"""The ten joints in model (and rotation) order."""

N_JOINTS = len(JOINTS)
JOINT_NAMES: tuple[str, ...] = tuple(j.name for j in JOINTS)
LOWER = np.array([j.lower for j in JOINTS])
"""Lower joint limits, radians, model order."""
UPPER = np.array([j.upper for j in JOINTS])
"""Upper joint limits, radians, model order."""
LOWER.setflags(write=False)
UPPER.setflags(write=False)


def joint_by_name(name: str) -> Joint:
    """The joint called ``name``; ``ValueError`` lists the valid names otherwise."""
    for joint in JOINTS:
        if joint.name == name:
            return joint
    raise ValueError(f"unknown joint {name!r}; the joints are {', '.join(JOINT_NAMES)}")


def check_posture(q: object, name: str = "q") -> np.ndarray:
    """Return joint angles of shape (..., 10) as a float array, or raise ``ValueError``.

    Raises:
        ValueError: the last axis is not 10 long, or an angle is NaN or infinite (the error
            names the first offending index and joint).
    """
    q = np.asarray(q, dtype=float)
    if q.ndim == 0 or q.shape[-1] != N_JOINTS:
        raise ValueError(f"{name}: expected joint angles of shape (..., {N_JOINTS}), got shape {q.shape}")
    finite = np.isfinite(q)
    if not np.all(finite):
        where = tuple(int(i) for i in np.argwhere(~finite)[0])
        joint = JOINTS[where[-1]].name
        raise ValueError(f"{name}: non-finite joint angle {q[where]} at index {where} ({joint})")
    return q


def within_limits(q: np.ndarray) -> np.ndarray | np.bool_:
    """Boolean (...,) array: every angle of the posture inside its closed range.

    Compared joint by joint (the joint axis first), which is contiguous for coordinate-major
    batches such as the particle filter's particles (several times faster there than comparing
    along the last axis) and gives the same booleans for any layout."""
    q = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    shape = (N_JOINTS,) + (1,) * (q.ndim - 1)
    return ((q >= LOWER.reshape(shape)) & (q <= UPPER.reshape(shape))).all(axis=0)


def limit_excess(q: object) -> np.ndarray:
    """How far each joint angle lies outside its range, rad (0 inside), same shape as ``q``."""
    q = np.asarray(q, dtype=float)
    return np.maximum(LOWER - q, 0.0) + np.maximum(q - UPPER, 0.0)


def sample_uniform(rng: np.random.Generator, size: int | tuple[int, ...]) -> np.ndarray:
    """Postures drawn uniformly over the box of joint ranges (the paper's initial particles)."""
    shape = (size,) if isinstance(size, int) else tuple(size)
    return rng.uniform(LOWER, UPPER, size=shape + (N_JOINTS,))


LIMIT_STD = 0.01
"""Default softness of the joint-limit residual, rad: a violation of 0.57 deg costs as much as
one standard deviation of a measurement (the smoothers' hinge; the NLP uses hard bounds)."""


def limit_residual_values(ops, q, std: float = LIMIT_STD) -> list:
    """Signed hinge per joint on scalars of any namespace: ``(q - upper) / std`` above the range,
    ``(q - lower) / std`` below it, 0 inside."""
    return [(ops.fmax(q[j] - JOINTS[j].upper, 0.0) - ops.fmax(JOINTS[j].lower - q[j], 0.0)) / std
            for j in range(N_JOINTS)]


def limit_residual(q: object, std: float = LIMIT_STD) -> tuple[np.ndarray, np.ndarray]:
    """Numpy hinge residual (..., 10) and its diagonal Jacobian entries (..., 10)."""
    q = check_posture(q)
    value = np.stack(limit_residual_values(NUMPY, np.moveaxis(q, -1, 0), std), axis=-1)
    outside = (q > UPPER) | (q < LOWER)
    return value, outside / std

"""The five circle point analysis (CPA) routines: what the subject does.

The paper estimates psi from "5 short motion routines" holding the stylus (Yazdani et al. 2020)
without describing them; these are graphpose's design. Each routine sweeps one joint (or one
axis of the trunk) while the rest of the chain is held, so the grasp point stays at a fixed
distance from that joint's centre (:mod:`graphpose.calibrate.cpa` fits and combines them;
:mod:`graphpose.sim.cpa` simulates them). As handed to a lab (``graphpose calibrate segments
--help`` prints the same):

0. For all: sit upright against the backrest, hips still on the seat, and keep that lean for all
   five (the torso/shoulder split compares the shoulder centre of 3 with the trunk axis of 4: a
   sideways lean that changes between them goes into the shoulder length); hold
   the stylus in the usual grip; start and end each routine still; about 15 s each; brisk,
   smooth sweeps through the middle of the range (a sweep there and back in 1.2-2.5 s: faster
   than the slow drift of the joints held "still", which the fits follow, but not jerky).
1. ``wrist`` (sphere about the wrist: radius = hand). Forearm resting on the table or an
   armrest, elbow bent about 80 deg, thumb up. Move only the hand: up and down (flexion-extension
   about +-35 deg, about 1.3 s per sweep) and side to side (radial-ulnar deviation about +-15 deg,
   about 1.8 s per sweep) at the same time, through the middle.
2. ``elbow`` (circle about the elbow axis: radius = lower arm + hand). Upper arm against the
   side of the trunk, wrist straight and firm, thumb up; bend and straighten the elbow between
   about 45 and 125 deg, about 1.7 s per cycle.
3. ``shoulder`` (sphere about the shoulder: radius = upper arm + lower arm + hand; centre = the
   shoulder centre). Elbow fully straight (a bent elbow shortens the radius), wrist straight,
   the arm a rod from the shoulder to the stylus pointing
   forward and down; sweep it up and down (flexion 20-70 deg, about 2 s per sweep) and in and
   out (abduction 5-35 deg, about 1.25 s per sweep) at the same time.
4. ``trunk_rotation`` (circle about the trunk's long axis, the MidHip-Neck line). Upper arm
   against the side, elbow bent 90 deg, wrist straight: the arm held still relative to the
   trunk; turn the trunk left and right about its long axis, about 35 deg each way, 2.5 s per
   cycle.
5. ``trunk_bending`` (circle about the lateral bending axis through the MidHip: a check of the
   chair's MidHip). Arm held as in 4; bend the trunk to the left and right, about 20 deg each
   way, 2.5 s per cycle.

The leader robot must let the stylus follow: about 12 x 6 cm for the wrist, 45 cm arcs for the
elbow, 60 x 35 cm for the straight arm, 40-50 cm arcs for the trunk (a large leader arm, not a
desktop haptic device). The minimum ranges (``min_range_deg``: the angle the *hand* turned
through, 2.5-97.5 % of the samples, checked by :func:`graphpose.calibrate.cpa.fit_routine`) are 60-70 % of
the designed ones, and the slowest accepted sweep (``max_period_s``) 1.2 times the instructed
one: with the simulator's noise and drift, smaller or slower routines than the designed ones
still give usable lengths, degrading towards these limits (the torso/shoulder split and the
straight-arm sphere go first); beyond them, the drift of the held joints is no longer told
apart from the sweeps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class Sweep:
    """One joint moving during a routine."""

    joint: str
    centre_deg: float
    amplitude_deg: float
    """Half the range of the sweep."""
    frequency_hz: float


@dataclass(frozen=True)
class Routine:
    """A CPA routine: what moves, what is held, what the fit gives."""

    name: str
    """Its key in cpa.toml and its folder name."""
    title: str
    fit: Literal["sphere", "circle"]
    gives: str
    held_deg: tuple[tuple[str, float], ...]
    """Instructed angles of the held joints (unlisted joints: 0); the trunk's are "upright"."""
    sweeps: tuple[Sweep, ...]
    min_range_deg: tuple[float, ...]
    """Least angle the hand must turn through (2.5-97.5 % of the samples): (along, across its main
    direction) for a sphere, (arc,) for a circle, deg."""
    radius_m: tuple[float, float]
    """Radii an adult can have in this routine, m: a fit outside failed."""
    max_period_s: float
    """Slowest accepted sweep (there and back), s: 1.2 times the instructed one."""
    instructions: str
    """What the subject is told."""

    def held(self) -> dict[str, float]:
        return dict(self.held_deg)


_ARM_AT_SIDE = (("shoulder_flexion", 25.0), ("shoulder_abduction", 15.0), ("elbow_flexion", 90.0))

ROUTINES: tuple[Routine, ...] = (
    Routine(
        "wrist", "wrist circles", "sphere", "radius = hand; centre = the wrist centre",
        (("shoulder_flexion", 30.0), ("shoulder_abduction", 15.0), ("elbow_flexion", 80.0)),
        (Sweep("wrist_flexion", 0.0, 35.0, 0.80), Sweep("wrist_deviation", -5.0, 15.0, 0.55)),
        (45.0, 20.0), (0.03, 0.20), 1.2 / 0.55,
        "Rest the forearm on the table or an armrest, elbow bent about 80 deg, thumb up. Keeping the "
        "forearm still, move only the hand: up and down (about 35 deg each way, 1.3 s per sweep) and "
        "side to side (about 15 deg each way, 1.8 s per sweep) at the same time, through the middle, "
        "for about 15 s.",
    ),
    Routine(
        "elbow", "elbow bends", "circle", "radius = lower arm + hand; centre = the elbow centre",
        (("shoulder_flexion", 20.0), ("shoulder_abduction", 10.0)),
        (Sweep("elbow_flexion", 85.0, 40.0, 0.60),),
        (50.0,), (0.15, 0.55), 1.2 / 0.60,
        "Upper arm against the side of the trunk, wrist straight and firm, thumb up. Bend and "
        "straighten the elbow between about 45 and 125 deg, about 1.7 s per cycle, for about 15 s.",
    ),
    Routine(
        "shoulder", "straight-arm sweeps", "sphere",
        "radius = upper arm + lower arm + hand; centre = the shoulder centre",
        (("elbow_flexion", 2.0),),
        (Sweep("shoulder_flexion", 45.0, 25.0, 0.50), Sweep("shoulder_abduction", 20.0, 15.0, 0.80)),
        (40.0, 22.0), (0.35, 1.00), 1.2 / 0.50,
        "Elbow fully straight and wrist straight: the arm is a rod from the shoulder to the stylus, "
        "pointing forward and down. Keeping the trunk still against the backrest, sweep the arm up "
        "and down (about 25 deg each way, 2 s per sweep) and in and out (about 15 deg each way, "
        "1.25 s per sweep) at the same time, for about 15 s.",
    ),
    Routine(
        "trunk_rotation", "trunk twists", "circle", "the trunk's long axis (MidHip-Neck line)",
        _ARM_AT_SIDE,
        (Sweep("torso_axial_rotation", 0.0, 35.0, 0.40),),
        (55.0,), (0.10, 1.00), 1.2 / 0.40,
        "Upper arm against the side, elbow bent 90 deg, wrist straight: hold the arm still "
        "relative to the trunk. Sitting upright, hips still on the seat, turn the trunk left and "
        "right about its long axis, about 35 deg each way, 2.5 s per cycle, for about 15 s.",
    ),
    Routine(
        "trunk_bending", "sideways bends", "circle", "the lateral bending axis through the MidHip",
        _ARM_AT_SIDE,
        (Sweep("torso_lateral_bending", 0.0, 20.0, 0.40),),
        (25.0,), (0.10, 1.00), 1.2 / 0.40,
        "Arm held as for the twists. Hips still on the seat, bend the trunk to the left and to "
        "the right, about 20 deg each way, 2.5 s per cycle, for about 15 s.",
    ),
)
"""The five routines, in the order a lab runs them."""

ROUTINE_NAMES: tuple[str, ...] = tuple(r.name for r in ROUTINES)


def routine_by_name(name: str) -> Routine:
    for routine in ROUTINES:
        if routine.name == name:
            return routine
    raise ValueError(f"unknown CPA routine {name!r}; the routines are {', '.join(ROUTINE_NAMES)}")

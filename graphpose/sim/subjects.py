"""Simulated study participants: stature, sex, segment lengths and their individual posture style.

The paper's participants: 8 (4 female, 4 male), heights 171 +/- 21 cm. Statures are drawn per
sex from ANSUR II means (female 162.9 cm, male 175.6 cm; SD 6.4 / 6.9 cm; Gordon et al. 2014,
*2012 Anthropometric Survey of U.S. Army Personnel*) and kept within the paper's 150-192 cm.
Segment lengths scale with stature by Drillis & Contini's ratios
(:meth:`graphpose.model.kinematics.SegmentLengths.from_stature`), each with an individual deviation
(4 % SD, a graphpose choice: people of one stature differ in proportions by a few per cent).

The *style* is how a person resolves the arm's redundancy: a preferred trunk lean and twist, a
preferred elbow height (the swivel of the arm about the shoulder-wrist line, expressed as
shoulder abduction) and how much the trunk joins in a reach. It is drawn per subject and
drifts slowly during a trial, so subjects differ and do not hold one posture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphpose.model.kinematics import SEGMENTS, SegmentLengths

STATURE_MEAN_M = {"female": 1.629, "male": 1.756}
STATURE_SD_M = {"female": 0.064, "male": 0.069}
STATURE_RANGE_M = (1.50, 1.92)
LENGTH_DEVIATION = 0.04
PAPER_SUBJECTS = 8


@dataclass(frozen=True)
class PostureStyle:
    """A subject's preferred working posture (degrees) and how strongly the trunk is held."""

    torso_flexion_deg: float
    torso_lateral_bending_deg: float
    torso_axial_rotation_deg: float
    shoulder_abduction_deg: float
    """Elbow height: a higher abduction keeps the elbow out and up."""
    shoulder_rotation_deg: float
    trunk_stiffness: float
    """Relative weight of the trunk joints in the redundancy resolution (> 1: the trunk moves less)."""
    drift_deg: float
    """Standard deviation of the slow drift of the preferred angles during a trial."""
    drift_time_s: float
    """Correlation time of that drift."""


@dataclass(frozen=True)
class SimulatedSubject:
    """One participant of the simulated study."""

    number: int
    sex: str
    stature: float
    lengths: SegmentLengths
    style: PostureStyle

    @property
    def name(self) -> str:
        return f"S{self.number:02d}"


def make_subject(number: int, seed: int) -> SimulatedSubject:
    """Participant ``number`` (1-based) of the study drawn from ``seed``; odd numbers are female."""
    if number < 1:
        raise ValueError(f"subject numbers start at 1, got {number}")
    rng = np.random.default_rng([seed, number, 0x5B7])
    sex = "female" if number % 2 == 1 else "male"
    stature = float(np.clip(rng.normal(STATURE_MEAN_M[sex], STATURE_SD_M[sex]), *STATURE_RANGE_M))
    nominal = SegmentLengths.from_stature(stature).as_array()
    lengths = SegmentLengths(*(nominal * (1.0 + LENGTH_DEVIATION * rng.standard_normal(len(SEGMENTS)))))
    style = PostureStyle(
        torso_flexion_deg=float(rng.uniform(2.0, 20.0)),
        torso_lateral_bending_deg=float(rng.uniform(-4.0, 4.0)),
        torso_axial_rotation_deg=float(rng.uniform(-5.0, 15.0)),
        shoulder_abduction_deg=float(rng.uniform(5.0, 35.0)),
        shoulder_rotation_deg=float(rng.uniform(0.0, 30.0)),
        trunk_stiffness=float(rng.uniform(2.0, 8.0)),
        drift_deg=float(rng.uniform(1.5, 5.0)),
        drift_time_s=float(rng.uniform(4.0, 12.0)),
    )
    return SimulatedSubject(number, sex, stature, lengths, style)

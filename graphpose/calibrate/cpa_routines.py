"""The five circle point analysis (CPA) routines: what the subject does, and their simulation.

The paper estimates psi from "5 short motion routines" holding the stylus (Yazdani et al. 2020)
without describing them; these are graphpose's design. Each routine sweeps one joint (or one
axis of the trunk) while the rest of the chain is held, so the grasp point stays at a fixed
distance from that joint's centre (:mod:`graphpose.calibrate.cpa` fits and combines them). As handed to a
lab (``graphpose calibrate segments --help`` prints the same):

0. For all: sit upright against the backrest, hips still on the seat, and keep that lean for all
   five (the torso/shoulder split compares the shoulder centre of 3 with the trunk axis of 4: a
   sideways lean that changes by 1 deg between them costs about 9 mm of shoulder length); hold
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
   shoulder centre). Elbow fully straight (a bent elbow shortens the radius: 2.5 mm at 10 deg,
   1 cm at 20 deg), wrist straight, the arm a rod from the shoulder to the stylus pointing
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
one: measured with the simulator's noise and 1 deg drift, the lengths stay within 7 mm at 80 %
of the designed amplitudes and within 8 mm at 85 % of the pace, while at the limits they degrade
to about a centimetre (the torso/shoulder split and the straight-arm sphere go first); further
out, the drift of the held joints is no longer told apart from the sweeps.

Simulation (:func:`simulate_routines`): each routine is a joint-space motion of a simulated
subject (:func:`graphpose.sim.subjects.make_subject`): the swept joints follow sinusoids of the
designed amplitude and pace (randomly phased, their amplitude and pace varying smoothly by
``irregularity``, faded in and out over the first and last second); every held joint sits at the
instructed angle plus a slow drift (s.d. ``drift_deg``, time scale ``drift_time_s``: components
up to 0.25 Hz; peaks reach about 2.5 s.d., "a few degrees" at the default 1 deg), and the trunk
sits with a personal lean, bend and twist (uniform within +-``trunk_offset_deg``, the same in
all five: people do not sit exactly upright). Joint limits clip. The stylus pose follows from
:func:`graphpose.model.kinematics.forward_kinematics` through the robot transform with the simulator's
encoder noise (:class:`graphpose.sim.simulate.RobotNoise`, times ``noise_scale``), in the lab of
:func:`graphpose.sim.simulate.simulate_session` (chair, robot base, camera). Each routine is written
as a session folder (camera keypoints included, so ``graphpose check`` reads it; its
session.toml holds the stature-scaled lengths, what was known before calibrating), with
``cpa.toml`` naming the routines and ``truth.json`` the true lengths.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from graphpose.calibrate.cpa_files import CPA_FORMAT, toml_string
from graphpose.io.files import write_text_atomic
from graphpose.model.geometry import Transform
from graphpose.sim.human_motion import preferred_posture
from graphpose.model.joints import JOINTS, LOWER, N_JOINTS, UPPER, joint_by_name
from graphpose.model.kinematics import (
    LANDMARKS,
    BodyModel,
    SegmentLengths,
    forward_kinematics,
)
from graphpose.sim.detector_noise import OpenPoseNoise, detect
from graphpose.io.session import PostureTrack, Session, Subject
from graphpose.sim.simulate import (
    RobotNoise,
    SimulationSettings,
    body_keypoints,
    default_camera,
    observed_keypoint_stream,
    robot_base,
    simulated_robot_stream,
)
from graphpose.sim.subjects import SimulatedSubject, make_subject
from graphpose.sim.tasks import smooth_noise

_TRUNK = ("torso_flexion", "torso_lateral_bending", "torso_axial_rotation")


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


@dataclass(frozen=True)
class RoutineSettings:
    """How a simulated subject performs the routines."""

    duration: float = 15.0
    """s per routine."""
    robot_rate: float = 200.0
    camera_rate: float = 30.0
    drift_deg: float = 1.0
    """S.d. of the slow drift of every held joint, deg."""
    drift_time_s: float = 4.0
    """Time scale of that drift (its fastest components: 1 / drift_time_s Hz)."""
    trunk_offset_deg: float = 3.0
    """The trunk's personal lean, bend and twist: uniform within +- this, deg."""
    noise_scale: float = 1.0
    """Multiplies the robot's encoder noise."""
    amplitude_scale: float = 1.0
    """Multiplies every sweep's amplitude (below about 0.6 the ranges fall under the minimum)."""
    pace_scale: float = 1.0
    """Multiplies every sweep's frequency (below 1: a slower subject)."""
    irregularity: float = 0.15
    """Relative, slowly varying deviation of each sweep's amplitude and pace."""

    def __post_init__(self) -> None:
        for name in ("duration", "robot_rate", "camera_rate", "drift_time_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("drift_deg", "trunk_offset_deg", "noise_scale", "amplitude_scale", "irregularity"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a non-negative number, got {value}")
        if not self.pace_scale > 0:
            raise ValueError(f"pace_scale must be positive, got {self.pace_scale}")
        if self.duration < 3.0:
            raise ValueError(f"a routine lasts at least 3 s (1 s fade in and out), got duration {self.duration}")


def _envelope(t: np.ndarray, duration: float) -> np.ndarray:
    """0 -> 1 over the first second and 1 -> 0 over the last (smoothstep)."""
    def step(x):
        x = np.clip(x, 0.0, 1.0)
        return x * x * (3.0 - 2.0 * x)
    return step(t) * step(duration - t)


def routine_motion(routine: Routine, t: np.ndarray, settings: RoutineSettings, trunk_offset_deg: np.ndarray,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles (T, 10) and rates (T, 10) of ``routine`` at times ``t`` (s, increasing), rad."""
    held = routine.held()
    q = np.deg2rad(np.array([held.get(j.name, 0.0) for j in JOINTS]))
    q = np.broadcast_to(q, (len(t), N_JOINTS)).copy()
    for name, offset in zip(_TRUNK, trunk_offset_deg):
        q[:, joint_by_name(name).index] += np.deg2rad(offset)
    swept = [joint_by_name(s.joint).index for s in routine.sweeps]
    still = [j for j in range(N_JOINTS) if j not in swept]
    if settings.drift_deg > 0:
        q[:, still] += smooth_noise(rng, t, len(still), np.deg2rad(settings.drift_deg), settings.drift_time_s)
    envelope = _envelope(t - t[0], settings.duration)
    for sweep, j in zip(routine.sweeps, swept):
        wobble = smooth_noise(rng, t, 2, settings.irregularity, 3.0)
        amplitude = np.deg2rad(sweep.amplitude_deg) * settings.amplitude_scale * (1.0 + wobble[:, 0])
        tempo = 1.0 + 0.5 * wobble[:, 1]                          # relative pace, integrated to a phase
        cycles = np.concatenate([[0.0], np.cumsum(0.5 * (tempo[1:] + tempo[:-1]) * np.diff(t))])
        phase = 2.0 * np.pi * sweep.frequency_hz * settings.pace_scale * cycles + rng.uniform(0, 2 * np.pi)
        q[:, j] = np.deg2rad(sweep.centre_deg) + q[:, j] + envelope * amplitude * np.sin(phase)
    q = np.clip(q, LOWER, UPPER)
    return q, np.gradient(q, t, axis=0)


@dataclass(frozen=True, eq=False)
class SimulatedRoutines:
    """A simulated subject's five routines as they would be recorded, and the truth."""

    subject: SimulatedSubject
    seed: int
    settings: RoutineSettings
    sessions: dict[str, Session]
    """Per routine name, the session (robot at the robot rate, keypoints at the camera rate)."""
    people: dict[str, list[np.ndarray]]
    """Per routine name, the OpenPose people array (1, 25, 3) of each camera frame."""
    truth: dict[str, PostureTrack]
    """Per routine name, the true posture at the robot samples."""
    trunk_offset_deg: np.ndarray
    """(3,) the subject's trunk flexion, lateral bending, axial rotation in all routines, deg."""
    body: BodyModel


def simulate_routines(subject_number: int, seed: int, settings: RoutineSettings = RoutineSettings(), *,
                      T_grasp_stylus: Transform | None = None) -> SimulatedRoutines:
    """The five routines of simulated participant ``subject_number`` (as :func:`make_subject`),
    reproducible from ``(subject_number, seed, settings)``."""
    subject = make_subject(subject_number, seed)
    rng = np.random.default_rng([seed, subject_number, 0xC9A])
    body = BodyModel(subject.lengths, T_grasp_stylus=T_grasp_stylus or Transform.identity())
    q_work = preferred_posture(subject)
    T_world_robot = robot_base(body, q_work)
    camera = default_camera(body, q_work, SimulationSettings())
    noise = RobotNoise(*(settings.noise_scale * np.array(list(asdict(RobotNoise()).values()))))
    offset = rng.uniform(-settings.trunk_offset_deg, settings.trunk_offset_deg, 3)
    known = Subject(subject.name, SegmentLengths.from_stature(subject.stature), subject.stature, subject.sex)
    sessions, people, truth = {}, {}, {}
    for routine in ROUTINES:
        robot_t = np.arange(0.0, settings.duration, 1.0 / settings.robot_rate)
        camera_t = np.arange(0.0, settings.duration, 1.0 / settings.camera_rate)
        t_all, inverse = np.unique(np.concatenate([robot_t, camera_t]), return_inverse=True)
        q, qdot = routine_motion(routine, t_all, settings, offset, rng)
        i_rob, i_cam = inverse[:len(robot_t)], inverse[len(robot_t):]
        robot = simulated_robot_stream(body, T_world_robot, robot_t, q[i_rob], qdot[i_rob], noise, rng)
        kin = forward_kinematics(body, q[i_cam])
        points = body_keypoints(body, kin.landmarks, subject.stature)
        detections, _ = detect(camera, points, camera_t, rng, OpenPoseNoise())
        frames = np.arange(len(camera_t))
        sessions[routine.name] = Session(
            name=f"{subject.name}_cpa_{routine.name}", subject=known, camera=camera,
            keypoints=observed_keypoint_stream(detections, camera_t, frames), robot=robot,
            T_world_pelvis=body.T_world_pelvis, T_world_robot=T_world_robot, T_grasp_stylus=body.T_grasp_stylus,
            reference=PostureTrack(camera_t, q[i_cam]))
        people[routine.name] = [detections[i][None] for i in frames]
        truth[routine.name] = PostureTrack(robot_t, q[i_rob])
    return SimulatedRoutines(subject, seed, settings, sessions, people, truth, offset, body)


def cpa_toml_text(subject: str, folders: dict[str, str], comment: str = "") -> str:
    """``cpa.toml``: which folder holds which routine."""
    _toml_string = toml_string
    lines = [f"# {comment}" if comment else "# Circle point analysis routines: graphpose calibrate segments THIS_FOLDER",
             "# Each routine is a session folder (session.toml for the geometry, robot.csv); optional",
             "# start_s / end_s keys select part of its robot.csv.",
             f"format = {_toml_string(CPA_FORMAT)}", f"subject = {_toml_string(subject)}", ""]
    for name in ROUTINE_NAMES:
        routine = routine_by_name(name)
        lines += [f"[routines.{name}]    # {routine.title}: {routine.gives}", f"folder = {_toml_string(folders[name])}", ""]
    return "\n".join(lines)


def routine_truth(sim: SimulatedRoutines) -> dict:
    """What really happened (for truth.json and the tests)."""
    out = {}
    for routine in ROUTINES:
        track = sim.truth[routine.name]
        kin = forward_kinematics(sim.body, track.q)
        deg = np.rad2deg(track.q)
        swept = [s.joint for s in routine.sweeps]
        centre = {"wrist": "RWrist", "elbow": "RElbow", "shoulder": "RShoulder"}.get(routine.name, "MidHip")
        held = [j.index for j in JOINTS if j.name not in swept]
        base = np.median(deg[:, held], axis=0)
        out[routine.name] = {
            "swept_range_deg": {name: float(np.ptp(deg[:, joint_by_name(name).index])) for name in swept},
            "held_drift_max_deg": float(np.max(np.abs(deg[:, held] - base))),
            "centre_mean_world_m": kin.landmarks[:, LANDMARKS.index(centre)].mean(axis=0).tolist(),
            "centre_landmark": centre,
        }
    return out


def write_cpa_dir(out: str | Path, sim: SimulatedRoutines) -> Path:
    """Write the routines as ``OUT/<routine>/`` session folders with ``OUT/cpa.toml`` and
    ``OUT/truth.json``, all or nothing (assembled beside ``out`` and moved into place)."""
    from graphpose.io.session_folder import LandmarkTrack, write_session

    out = Path(out)
    if out.exists():
        raise ValueError(f"{out} already exists; choose a new folder (nothing is overwritten)")
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        folder = staging / out.name
        folder.mkdir()
        for name, session in sim.sessions.items():
            kin = forward_kinematics(sim.body, session.reference.q)
            write_session(folder / name, session, keypoint_json=sim.people[name],
                          reference_keypoints3d=LandmarkTrack(session.reference.t, kin.landmarks, LANDMARKS))
        s = sim.subject
        write_text_atomic(folder / "cpa.toml", cpa_toml_text(
            s.name, {name: name for name in ROUTINE_NAMES},
            f"CPA routines of simulated subject {s.name} (graphpose simulate-cpa, seed {sim.seed}): "
            "graphpose calibrate segments THIS_FOLDER"))
        truth = {
            "simulator": "graphpose simulate-cpa", "seed": sim.seed,
            "subject": {"number": s.number, "name": s.name, "sex": s.sex, "stature_m": s.stature,
                        "segment_lengths_m": asdict(s.lengths),
                        "stature_scaled_lengths_m": asdict(SegmentLengths.from_stature(s.stature))},
            "trunk_offset_deg": dict(zip(_TRUNK, sim.trunk_offset_deg.tolist())),
            "settings": asdict(sim.settings),
            "routines": routine_truth(sim),
        }
        write_text_atomic(folder / "truth.json", json.dumps(truth, indent=2) + "\n")
        folder.rename(out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return out


__all__ = [
    "ROUTINES",
    "ROUTINE_NAMES",
    "Routine",
    "RoutineSettings",
    "SimulatedRoutines",
    "Sweep",
    "cpa_toml_text",
    "routine_by_name",
    "routine_motion",
    "routine_truth",
    "simulate_routines",
    "write_cpa_dir",
]

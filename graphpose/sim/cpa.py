"""Simulated circle point analysis (CPA) routines (:mod:`graphpose.calibrate.cpa_routines`),
written as a CPA folder.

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

import numpy as np

from graphpose.calibrate.cpa_files import cpa_toml_text
from graphpose.calibrate.cpa_routines import ROUTINE_NAMES, ROUTINES, Routine
from graphpose.io.files import write_text_atomic
from graphpose.io.session import PostureTrack, Session, Subject
from graphpose.io.session_folder import LandmarkTrack, write_session
from graphpose.model.geometry import Transform
from graphpose.model.joints import JOINTS, LOWER, N_JOINTS, UPPER, joint_by_name
from graphpose.model.kinematics import (
    LANDMARKS,
    BodyModel,
    SegmentLengths,
    forward_kinematics,
)
from graphpose.sim.detector_noise import OpenPoseNoise, detect
from graphpose.sim.human_motion import preferred_posture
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
    out = Path(out)
    if out.exists():
        raise ValueError(f"{out} already exists; choose a new folder (nothing is overwritten)")
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        folder = staging / out.name
        folder.mkdir()
        for name, session in sim.sessions.items():
            reference = session.reference
            if reference is None:
                raise ValueError(f"simulated routine {name}: its session has no reference posture to write")
            kin = forward_kinematics(sim.body, reference.q)
            write_session(folder / name, session, keypoint_json=sim.people[name],
                          reference_keypoints3d=LandmarkTrack(reference.t, kin.landmarks, LANDMARKS))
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

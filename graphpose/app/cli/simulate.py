"""``graphpose simulate`` and ``graphpose simulate-study``: synthetic sessions in the on-disk format."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, replace
from pathlib import Path

from graphpose.io.files import new_folder, write_text_atomic
from graphpose.model.keypoints import BODY_25, OBSERVED_LANDMARKS
from graphpose.model.kinematics import LANDMARKS
from graphpose.sim.detector_noise import OpenPoseNoise
from graphpose.sim.simulate import SimulatedSession, SimulationSettings, simulate_session
from graphpose.sim.subjects import PAPER_SUBJECTS
from graphpose.sim.tasks import TASK_DESCRIPTIONS, TASKS


def write_simulated(out: str | Path, sim: SimulatedSession) -> Path:
    """Write a simulated session folder (the session files plus ``truth.json`` and
    ``reference_keypoints3d.csv``), all or nothing: it is assembled beside ``out`` and moved
    into place."""
    from graphpose.io.session_folder import LandmarkTrack, write_session

    out = Path(out)
    with new_folder(out) as folder:
        write_session(folder, sim.session, keypoint_json=sim.people,
                      reference_keypoints3d=LandmarkTrack(sim.truth.t, sim.truth_keypoints3d, LANDMARKS))
        truth = {
            "simulator": "graphpose simulate", "seed": sim.seed, "task": sim.session.task,
            "task_description": TASK_DESCRIPTIONS[sim.session.task],
            "subject": {"number": sim.subject.number, "sex": sim.subject.sex, "stature_m": sim.subject.stature,
                        "segment_lengths_m": asdict(sim.subject.lengths), "style": asdict(sim.subject.style)},
            "settings": asdict(sim.settings),
            "reference_is_truth": sim.settings.mocap_noise_deg == 0,
            "occluded_fraction": {name: float(sim.occluded[:, BODY_25.sources(name)[0]].mean())
                                  for name in OBSERVED_LANDMARKS},
        }
        write_text_atomic(folder / "truth.json", json.dumps(truth, indent=2) + "\n")
    return out


def _settings(args: argparse.Namespace, occlusion: bool) -> SimulationSettings:
    return SimulationSettings(
        duration=args.duration, camera_rate=args.camera_rate, robot_rate=args.robot_rate,
        openpose=_openpose_noise(args), frame_drop_rate=args.frame_drops,
        occlusion=occlusion, camera_position=_triple(args.camera_position, "--camera-position"),
        camera_target=_triple(args.camera_target, "--camera-target"), mocap_noise_deg=args.mocap_noise,
        camera_time_offset_s=args.camera_time_offset / 1000.0,
    )


def _openpose_noise(args: argparse.Namespace) -> OpenPoseNoise:
    noise = OpenPoseNoise().scaled(args.keypoint_noise)
    if args.keypoint_offset is None:
        return noise
    if not args.keypoint_offset >= 0:
        raise ValueError(f"--keypoint-offset must be a non-negative number of mm, got {args.keypoint_offset}")
    return replace(noise, bias_m=args.keypoint_offset / 1000.0)


def _triple(text: str | None, option: str) -> tuple[float, float, float] | None:
    if text is None:
        return None
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3:
        raise ValueError(f"{option} expects three comma-separated numbers in metres, got {text!r}")
    return values  # type: ignore[return-value]


def _run_simulate(args: argparse.Namespace) -> int:
    sim = simulate_session(args.subject, args.task, args.seed, _settings(args, args.occlusion))
    out = write_simulated(args.out, sim)
    s = sim.session
    print(f"{out}: subject {sim.subject.name} ({sim.subject.sex}, {sim.subject.stature:.2f} m), task {args.task} "
          f"({TASK_DESCRIPTIONS[args.task]}), {s.duration:.1f} s, {len(s.keypoints)} camera frames, "
          f"{len(s.robot)} robot samples" + (", occluded" if args.occlusion else ""))
    return 0


def _run_study(args: argparse.Namespace) -> int:
    out = Path(args.out)
    sessions = []
    variants = [False, True] if not args.no_occlusion else [False]
    total = args.subjects * len(TASKS) * len(variants)
    with new_folder(out) as staging:
        for occlusion in variants:
            settings = _settings(args, occlusion)
            for subject in range(1, args.subjects + 1):
                for task in TASKS:
                    sim = simulate_session(subject, task, args.seed, settings)
                    relative = Path("occluded" if occlusion else "clear") / f"{sim.subject.name}_{task}"
                    write_simulated(staging / relative, sim)
                    sessions.append({"path": str(relative), "subject": sim.subject.name, "task": task,
                                     "occluded": occlusion})
                    print(f"\r[{len(sessions)}/{total}] {relative}", end="", flush=True)
        print()
        write_text_atomic(staging / "study.json", json.dumps(
            {"simulator": "graphpose simulate-study", "seed": args.seed, "subjects": args.subjects,
             "tasks": list(TASKS), "duration_s": args.duration, "sessions": sessions}, indent=2) + "\n")
    print(f"{out}: {len(sessions)} sessions ({args.subjects} subjects x {len(TASKS)} tasks"
          + ("" if args.no_occlusion else ", clear and occluded") + ")")
    return 0


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=0, help="everything is reproducible from it (default 0)")
    parser.add_argument("--duration", type=float, default=20.0, help="seconds per trial (default 20)")
    parser.add_argument("--camera-rate", type=float, default=30.0, help="camera frames per second (default 30)")
    parser.add_argument("--robot-rate", type=float, default=200.0, help="robot samples per second (default 200)")
    parser.add_argument("--keypoint-noise", type=float, default=1.0, metavar="SCALE",
                        help="multiply OpenPose's measured keypoint error by SCALE (default 1)")
    parser.add_argument("--keypoint-offset", type=float, default=None, metavar="MM",
                        help="s.d. per image axis of the detector's constant per-keypoint offset, mm at the "
                             "subject (default: OpenPose's measured 9 mm, times --keypoint-noise; 0: detection "
                             "errors that average out over a session)")
    parser.add_argument("--frame-drops", type=float, default=0.005, metavar="RATE",
                        help="fraction of camera frames dropped (default 0.005)")
    parser.add_argument("--camera-position", metavar="X,Y,Z", help="camera position in the world, m")
    parser.add_argument("--camera-target", metavar="X,Y,Z", help="world point the camera looks at, m")
    parser.add_argument("--mocap-noise", type=float, default=0.0, metavar="DEG",
                        help="add a slowly varying MoCap-like error of DEG (s.d.) to the reference posture")
    parser.add_argument("--camera-time-offset", type=float, default=0.0, metavar="MS",
                        help="stamp the camera frames MS milliseconds early: the frame stamped t shows the operator "
                             "at t + MS on the robot's clock (what graphpose estimate --backend nlp "
                             "--estimate-time-offset recovers; default 0)")


def register(commands) -> None:
    simulate = commands.add_parser(
        "simulate", help="write one synthetic session (a subject doing a task) with its truth",
        description=("Simulate one trial of the paper's study: a seated subject does a task with a human-like "
                     "posture; the robot records the stylus pose and twist, a camera in front of and beside the "
                     "operator sees OpenPose-like keypoints (measured error levels, misses, left/right swaps, "
                     "dropped frames). Writes a session folder in graphpose's format plus truth.json and "
                     "reference_keypoints3d.csv; reference.csv holds the true posture."),
        epilog="example: graphpose simulate sim/S03_c --task c --subject 3 --seed 7 && graphpose check sim/S03_c",
    )
    simulate.add_argument("out", help="session folder to create (must not exist)")
    simulate.add_argument("--task", choices=TASKS, default="a",
                          help="; ".join(f"{k}: {v}" for k, v in TASK_DESCRIPTIONS.items()))
    simulate.add_argument("--subject", type=int, default=1, help="participant number, 1-8 in the paper's study (odd: female)")
    simulate.add_argument("--occlusion", action="store_true", help="the paper's synthetic occlusion of the forearm")
    _common(simulate)
    simulate.set_defaults(handler=_run_simulate)

    study = commands.add_parser(
        "simulate-study", help="write the paper's study: 8 subjects x 4 tasks, clear and occluded",
        description=("Simulate the paper's study from one seed: every subject does every task, once without and "
                     "once with the synthetic occlusion (OUT/clear/S01_a ... OUT/occluded/S08_d), with a "
                     "study.json listing the sessions."),
        epilog="example: graphpose simulate-study study --seed 1 --duration 10",
    )
    study.add_argument("out", help="study folder to create (must not exist)")
    study.add_argument("--subjects", type=int, default=PAPER_SUBJECTS, help=f"number of subjects (default {PAPER_SUBJECTS})")
    study.add_argument("--no-occlusion", action="store_true", help="only the clear sessions")
    _common(study)
    study.set_defaults(handler=_run_study)

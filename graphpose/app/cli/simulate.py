"""``graphpose simulate`` and ``graphpose simulate-study``: synthetic sessions in the on-disk format."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from graphpose.calibrate.retarget.recorded import recorded_motion
from graphpose.io.files import new_folder, write_text_atomic
from graphpose.io.mocap import FORMATS
from graphpose.io.session_tables import read_reference_csv
from graphpose.model.keypoints import BODY_25, OBSERVED_LANDMARKS
from graphpose.model.kinematics import LANDMARKS, SEGMENTS, SegmentLengths
from graphpose.sim.detector_noise import OpenPoseNoise
from graphpose.sim.replay import RecordedMotion, simulate_replay
from graphpose.sim.simulate import SimulatedSession, SimulationSettings, simulate_session
from graphpose.sim.subjects import PAPER_SUBJECTS, make_subject
from graphpose.sim.tasks import TASK_DESCRIPTIONS, TASKS


def write_simulated(out: str | Path, sim: SimulatedSession, *, force: bool = False) -> Path:
    """Write a simulated session folder (the session files plus ``truth.json`` and
    ``reference_keypoints3d.csv``), all or nothing: it is assembled beside ``out`` and moved
    into place."""
    from graphpose.io.session_folder import LandmarkTrack, write_session

    out = Path(out)
    with new_folder(out, force=force) as folder:
        write_session(folder, sim.session, keypoint_json=sim.people,
                      reference_keypoints3d=LandmarkTrack(sim.truth.t, sim.truth_keypoints3d, LANDMARKS))
        if sim.subject is not None:
            origin = {"task": sim.session.task, "task_description": TASK_DESCRIPTIONS.get(sim.session.task or "", ""),
                      "subject": {"number": sim.subject.number, "sex": sim.subject.sex,
                                  "stature_m": sim.subject.stature, "segment_lengths_m": asdict(sim.subject.lengths),
                                  "style": asdict(sim.subject.style)}}
        else:
            subject = sim.session.subject
            origin = {"motion": sim.motion_source,
                      "subject": {"name": subject.name, "stature_m": subject.stature,
                                  "segment_lengths_m": asdict(subject.lengths)}}
        truth = {
            "simulator": "graphpose simulate", "seed": sim.seed, **origin,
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


MOTION_SUFFIXES = tuple(f".{f}" for f in FORMATS if f != "csv")


def load_motion(path: str | Path, args: argparse.Namespace) -> RecordedMotion:
    """A motion file: a MoCap clip (re-targeted, its own landmarks kept) or a reference posture
    CSV (``t,<joint>_deg``; the body from ``<stem>_summary.json`` of ``graphpose retarget``
    beside it, else the ``--subject``'s)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such motion file")
    if path.suffix.lower() in MOTION_SUFFIXES:
        motion, check = recorded_motion(path, frame_rate_hz=args.motion_rate)
        print(f"{path}: {check.note}" + (f"; cadence {check.stroke_hz:.2f} Hz" if check.stroke_hz else ""))
        return motion
    if path.suffix.lower() != ".csv":
        raise ValueError(f"{path}: a motion file is a reference posture .csv or a MoCap clip "
                         f"({', '.join(MOTION_SUFFIXES)})")
    track = read_reference_csv(path)
    t = track.t if args.motion_rate is None else (track.t - track.t[0]) * (
        1.0 / np.median(np.diff(track.t))) / args.motion_rate
    summary = path.with_name(path.stem + "_summary.json")
    if summary.is_file():
        try:
            lengths = SegmentLengths(**{k: float(v) for k, v in
                                        json.loads(summary.read_text())["segment_lengths_m"].items()
                                        if k in SEGMENTS})
        except (KeyError, TypeError, ValueError) as error:
            raise ValueError(f"{summary}: expected graphpose retarget's summary with segment_lengths_m "
                             f"({', '.join(SEGMENTS)}): {error}") from None
        body = f"segment lengths from {summary.name}"
        stature = None
    else:
        subject = make_subject(args.subject, args.seed)
        lengths, stature = subject.lengths, subject.stature
        body = f"subject {subject.name}'s body (no {summary.name} beside it)"
    return RecordedMotion(path.stem, t, track.q, lengths, stature, None, f"{path.name}, {body}")


def _run_simulate(args: argparse.Namespace) -> int:
    if args.motion:
        sim = simulate_replay(load_motion(args.motion, args), args.seed, _settings(args, args.occlusion))
    else:
        sim = simulate_session(args.subject, args.task, args.seed, _settings(args, args.occlusion))
    out = write_simulated(args.out, sim, force=args.force)
    s = sim.session
    who = (f"subject {sim.subject.name} ({sim.subject.sex}, {sim.subject.stature:.2f} m), task {args.task} "
           f"({TASK_DESCRIPTIONS[args.task]})" if sim.subject is not None else f"motion {sim.motion_source}")
    print(f"{out}: {who}, {s.duration:.1f} s, {len(s.keypoints)} camera frames, "
          f"{len(s.robot)} robot samples" + (", occluded" if args.occlusion else ""))
    return 0


def motion_files(folder: str | Path) -> list[Path]:
    """The motion files of a folder (MoCap clips and reference CSVs), in name order."""
    folder = Path(folder)
    if not folder.is_dir():
        raise NotADirectoryError(f"{folder}: not a folder of motion files")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in (*MOTION_SUFFIXES, ".csv")
                   and not p.stem.endswith(("_residuals", "_summary")))
    if not files:
        raise ValueError(f"{folder}: no motion file ({', '.join((*MOTION_SUFFIXES, '.csv'))})")
    return files


def bundled_motion_folder() -> Path:
    """The real clips shipped with graphpose (graphpose/data/motion/SOURCES.md)."""
    from importlib import resources

    return Path(str(resources.files("graphpose") / "data" / "motion"))


def _run_motion_study(args: argparse.Namespace, folder: Path) -> int:
    out = Path(args.out)
    files = motion_files(folder)
    variants = [False, True] if not args.no_occlusion else [False]
    motions = [load_motion(f, args) for f in files]
    sessions = []
    with new_folder(out, force=args.force) as staging:
        for occlusion in variants:
            settings = _settings(args, occlusion)
            for motion in motions:
                sim = simulate_replay(motion, args.seed, settings)
                relative = Path("occluded" if occlusion else "clear") / motion.name
                write_simulated(staging / relative, sim)
                sessions.append({"path": str(relative), "subject": motion.name, "task": None,
                                 "motion": motion.source, "occluded": occlusion})
                print(f"\r[{len(sessions)}/{len(motions) * len(variants)}] {relative}", end="", flush=True)
        print()
        write_text_atomic(staging / "study.json", json.dumps(
            {"simulator": "graphpose simulate-study", "seed": args.seed, "motion_from": str(folder),
             "sessions": sessions}, indent=2) + "\n")
    print(f"{out}: {len(sessions)} sessions replaying {len(motions)} recorded motions"
          + ("" if args.no_occlusion else ", clear and occluded"))
    return 0


def _run_study(args: argparse.Namespace) -> int:
    if args.motion_from or args.bundled_motion:
        if args.motion_from and args.bundled_motion:
            raise ValueError("give --motion-from DIR or --bundled-motion, not both")
        return _run_motion_study(args, Path(args.motion_from) if args.motion_from else bundled_motion_folder())
    out = Path(args.out)
    sessions = []
    variants = [False, True] if not args.no_occlusion else [False]
    total = args.subjects * len(TASKS) * len(variants)
    with new_folder(out, force=args.force) as staging:
        for occlusion in variants:
            settings = _settings(args, occlusion)
            for subject in range(1, args.subjects + 1):
                for task in TASKS:
                    sim = simulate_session(subject, task, args.seed, settings)
                    assert sim.subject is not None          # a simulated participant, not a replay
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
    parser.add_argument("--motion-rate", type=float, metavar="HZ",
                        help="with recorded motion: its true frame rate, overriding the file's header and the check "
                             "of the header against the hand's speed")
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
    simulate.add_argument("out", help="session folder to create (must not exist, unless --force)")
    simulate.add_argument("--force", action="store_true", help="replace an existing folder (as a whole)")
    simulate.add_argument("--task", choices=TASKS, default="a",
                          help="; ".join(f"{k}: {v}" for k, v in TASK_DESCRIPTIONS.items()))
    simulate.add_argument("--subject", type=int, default=1,
                          help="participant number, 1-8 in the paper's study (odd: female)")
    simulate.add_argument("--occlusion", action="store_true", help="the paper's synthetic occlusion of the forearm")
    simulate.add_argument("--motion", metavar="FILE",
                          help="replay recorded motion instead of a task: a MoCap clip (.bvh, .trc, .c3d; re-targeted, "
                               "the camera sees its own joint centres) or a reference posture .csv (t,<joint>_deg, "
                               "e.g. from graphpose retarget); the session lasts as long as the motion")
    _common(simulate)
    simulate.set_defaults(handler=_run_simulate)

    study = commands.add_parser(
        "simulate-study", help="write the paper's study: 8 subjects x 4 tasks, clear and occluded",
        description=("Simulate the paper's study from one seed: every subject does every task, once without and "
                     "once with the synthetic occlusion (OUT/clear/S01_a ... OUT/occluded/S08_d), with a "
                     "study.json listing the sessions."),
        epilog="example: graphpose simulate-study study --seed 1 --duration 10",
    )
    study.add_argument("out", help="study folder to create (must not exist, unless --force)")
    study.add_argument("--force", action="store_true", help="replace an existing folder (as a whole)")
    study.add_argument("--subjects", type=int, default=PAPER_SUBJECTS,
                       help=f"number of subjects (default {PAPER_SUBJECTS})")
    study.add_argument("--no-occlusion", action="store_true", help="only the clear sessions")
    study.add_argument("--motion-from", metavar="DIR",
                       help="a study of recorded motion: one session per motion file of DIR (see simulate --motion), "
                            "clear and occluded, instead of subjects x tasks")
    study.add_argument("--bundled-motion", action="store_true",
                       help="a study of the real clips shipped with graphpose (CMU subject 62's construction work)")
    _common(study)
    study.set_defaults(handler=_run_study)

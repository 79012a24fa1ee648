"""``graphpose calibrate segments`` (also ``graphpose calibrate-segments``) and ``graphpose
simulate-cpa``: segment lengths by circle point analysis, and simulated routines to try it on.

``graphpose calibrate segments CPA_DIR`` writes the lengths to a subject file, ``CPA_DIR/subject.toml``
by default (``--out``): its ``[subject]`` and ``[subject.segment_lengths_m]`` tables are those of
a session.toml, followed by a ``[cpa]`` table of how they were measured. With ``--session
SESSION`` (repeatable) it also writes them into that session's ``session.toml``, replacing only
the ``[subject.segment_lengths_m]`` table (after checking that the subject's name matches). Every
file is written atomically and read back before it replaces the old one.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from graphpose.model.kinematics import SEGMENTS

_RAW = argparse.RawDescriptionHelpFormatter


def _routines_text() -> str:
    from graphpose.calibrate.cpa_routines import ROUTINES

    lines = []
    for k, routine in enumerate(ROUTINES, start=1):
        need = " x ".join(f"{v:.0f}" for v in routine.min_range_deg)
        lines.append(f"  {k}. {routine.name} ({routine.title}; {routine.fit}, {routine.gives}; at least {need} deg):")
        words, line = routine.instructions.split(), "     "
        for word in words:
            if len(line) + len(word) > 92:
                lines.append(line.rstrip())
                line = "     "
            line += word + " "
        lines.append(line.rstrip())
    return "\n".join(lines)


def _segments_help() -> str:
    return f"""\
Estimate the subject's segment lengths (the paper's psi: torso, shoulder, upper arm, lower arm,
hand) by circle point analysis of five routines recorded holding the stylus, and write them to a
subject file (default CPA_DIR/subject.toml; its [subject] tables are session.toml's) and, with
--session, into sessions' session.toml.

CPA_DIR holds cpa.toml naming one folder per routine; each folder is a session folder (its
session.toml gives the subject and the geometry: the chair, the robot base and the grasp; its
robot.csv the stylus trajectory). Each routine sweeps one joint while the rest is held still.
For all five: sit upright against the backrest, hips still on the seat, and keep that lean
throughout (the torso/shoulder split compares the shoulder routine with the trunk twists); hold
the stylus in the usual grip.

{_routines_text()}
Pace: each sweep (there and back) in about 1.2-2.5 s, each routine about 15 s, starting and
ending still. The sphere and circle fits let the joint centre drift slowly (held joints never
stay perfectly still); a routine that sweeps too little fails with the range seen and needed.

Output: the lengths with their s.d. (from the fits; the torso/shoulder split also depends on the
trunk leaning the same way in the shoulder and trunk-twist routines, which no fit can see), and,
when the stature is known, Drillis & Contini's stature scaling for comparison."""


_SEGMENTS_EXAMPLE = """\
example:
  graphpose simulate-cpa cpa/S03 --subject 3 --seed 7
  graphpose calibrate segments cpa/S03 --session sim/S03_c"""


def _print_estimate(estimate, source: str) -> None:
    from graphpose.calibrate.cpa_routines import ROUTINES

    print(f"{source}: subject {estimate.subject_name or '?'}"
          + (f" ({estimate.stature:.2f} m)" if estimate.stature is not None else ""))
    print(f"  {'routine':<15} {'fit':<7} {'radius m':>9} {'s.d. mm':>8} {'rms mm':>7} {'range deg':>12} "
          f"{'need':>8} {'inliers':>8}")
    for routine in ROUTINES:
        fit = estimate.fits[routine.name]
        seen = " x ".join(f"{v:.0f}" for v in estimate.ranges_deg[routine.name])
        need = " x ".join(f"{v:.0f}" for v in routine.min_range_deg)
        print(f"  {routine.name:<15} {routine.fit:<7} {fit.radius:9.4f} {1000 * fit.radius_sd:8.2f} "
              f"{1000 * fit.rms:7.2f} {seen:>12} {need:>8} {fit.inliers.mean():8.1%}")
    stature = estimate.stature_lengths
    header = f"  {'segment':<10} {'CPA m':>8} {'s.d. mm':>8}"
    if stature is not None:
        header += f" {'stature m':>10} {'CPA-stature mm':>15}"
    print(header)
    for name in SEGMENTS:
        value = getattr(estimate.lengths, name)
        line = f"  {name:<10} {value:8.4f} {1000 * estimate.sd[name]:8.2f}"
        if stature is not None:
            line += f" {getattr(stature, name):10.4f} {1000 * (value - getattr(stature, name)):15.1f}"
        print(line)
    print(f"  trunk axes {estimate.axes_angle_deg:.1f} deg apart (90 in the model); the chair's MidHip is "
          + ", ".join(f"{1000 * v:.0f} mm from the {k.replace('_', ' ')} axis" for k, v in estimate.axis_miss.items()))
    for check in estimate.checks:
        print(f"  check: {check}")


def run_segments(args: argparse.Namespace) -> int:
    from graphpose.calibrate.cpa_files import (
        calibrate_segments,
        write_lengths_to_session,
        write_subject_toml,
    )

    cpa_dir = Path(args.cpa_dir)
    estimate = calibrate_segments(cpa_dir)
    _print_estimate(estimate, str(cpa_dir))
    out = Path(args.out) if args.out else cpa_dir / "subject.toml"
    write_subject_toml(out, estimate, str(cpa_dir))
    print(f"wrote {out}")
    for session in args.session or []:
        path = write_lengths_to_session(session, estimate.lengths, subject_name=estimate.subject_name,
                                        note=f"graphpose calibrate segments {cpa_dir}")
        print(f"wrote the lengths into {path}")
    return 0


def _add_segments_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("cpa_dir", metavar="CPA_DIR", help="folder with cpa.toml and one session folder per routine")
    p.add_argument("--out", metavar="SUBJECT_TOML", help="subject file to write (default: CPA_DIR/subject.toml)")
    p.add_argument("--session", action="append", metavar="SESSION",
                   help="also write the lengths into SESSION/session.toml (repeatable; the subject's name must match)")
    p.set_defaults(handler=run_segments)


def add_segments_subcommand(calibrate_subparsers) -> None:
    """Add ``segments`` to the subparsers of ``graphpose calibrate``."""
    p = calibrate_subparsers.add_parser("segments", help="segment lengths by circle point analysis of 5 routines",
                                        description=_segments_help(), epilog=_SEGMENTS_EXAMPLE, formatter_class=_RAW)
    _add_segments_arguments(p)


def run_simulate_cpa(args: argparse.Namespace) -> int:
    from graphpose.calibrate.cpa_routines import ROUTINE_NAMES
    from graphpose.sim.cpa import RoutineSettings, simulate_routines, write_cpa_dir

    settings = RoutineSettings(duration=args.duration, drift_deg=args.drift_deg, noise_scale=args.noise_scale,
                               amplitude_scale=args.amplitude_scale, pace_scale=args.pace_scale,
                               trunk_offset_deg=args.trunk_offset_deg)
    if args.subject < 1:
        raise ValueError(f"--subject: participant numbers start at 1, got {args.subject}")
    sim = simulate_routines(args.subject, args.seed, settings)
    out = write_cpa_dir(args.out, sim)
    s = sim.subject
    print(f"{out}: subject {s.name} ({s.sex}, {s.stature:.2f} m), routines {', '.join(ROUTINE_NAMES)}, "
          f"{settings.duration:g} s each; held joints drift {settings.drift_deg:g} deg (s.d.), robot noise x"
          f"{settings.noise_scale:g}; true lengths in truth.json")
    print(f"next: graphpose calibrate segments {out}")
    return 0


def _add_simulate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", metavar="CPA_DIR", help="folder to create (must not exist)")
    p.add_argument("--subject", type=int, default=1, help="participant number, as graphpose simulate (default 1)")
    p.add_argument("--seed", type=int, default=0, help="everything is reproducible from it (default 0)")
    p.add_argument("--drift-deg", type=float, default=1.0, metavar="D",
                   help="s.d. of the slow drift of every held joint, degrees (default 1; peaks reach about 2.5 D)")
    p.add_argument("--noise-scale", type=float, default=1.0, metavar="K",
                   help="multiply the robot's encoder noise by K (default 1)")
    p.add_argument("--duration", type=float, default=15.0, metavar="S", help="seconds per routine (default 15)")
    p.add_argument("--amplitude-scale", type=float, default=1.0, metavar="A",
                   help="multiply every sweep's amplitude by A (below about 0.5 the routines sweep too little)")
    p.add_argument("--pace-scale", type=float, default=1.0, metavar="P",
                   help="multiply every sweep's pace by P (below 1: a slower subject)")
    p.add_argument("--trunk-offset-deg", type=float, default=3.0, metavar="O",
                   help="the subject's own trunk lean, bend and twist: uniform within +-O degrees (default 3)")
    p.set_defaults(handler=run_simulate_cpa)


def register(commands) -> None:
    """Add ``simulate-cpa`` to the ``graphpose`` subparsers (``calibrate segments`` lives in the
    calibrate group, see :func:`add_segments_subcommand`)."""
    p = commands.add_parser(
        "simulate-cpa", help="write a simulated subject's five CPA routines with the truth",
        description=("Simulate the five circle point analysis routines (see 'graphpose calibrate segments --help') "
                     "for a simulated participant: each routine sweeps its joint while the held joints drift slowly, "
                     "the robot records the stylus with encoder noise, the camera sees the keypoints. Writes "
                     "CPA_DIR/<routine>/ session folders, CPA_DIR/cpa.toml and CPA_DIR/truth.json."),
        epilog="example: graphpose simulate-cpa cpa/S03 --subject 3 --seed 7 --drift-deg 1",
        formatter_class=_RAW)
    _add_simulate_arguments(p)

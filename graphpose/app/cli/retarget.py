"""``graphpose retarget``: reference motion capture re-targeted onto the 10-DOF model."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import cast

import numpy as np

from graphpose.calibrate.retarget import PELVIS_MODES, Retargeted, retarget
from graphpose.calibrate.retarget.pelvis import PelvisMode
from graphpose.io.files import write_csv_atomic, write_text_atomic
from graphpose.io.mocap import (
    DEFAULT_MAPPING,
    FORMATS,
    LENGTH_UNITS_M,
    model_landmarks,
    read_mocap,
)
from graphpose.model.geometry import Transform, rotation_from_quaternion
from graphpose.model.joints import JOINTS
from graphpose.model.kinematics import LANDMARKS, SEGMENTS


def parse_lengths(text: str) -> dict[str, float]:
    """``torso=0.48,upper_arm=0.31`` -> {segment: metres}."""
    lengths = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in SEGMENTS:
            raise ValueError(f"--lengths: expected SEGMENT=METRES items with SEGMENT one of {', '.join(SEGMENTS)}, "
                             f"got {item!r}")
        try:
            metres = float(value)
        except ValueError:
            raise ValueError(f"--lengths: {name}: {value!r} is not a number of metres") from None
        if not np.isfinite(metres) or metres <= 0:
            raise ValueError(f"--lengths: {name} must be a positive number of metres, got {value!r}")
        lengths[name] = metres
    if not lengths:
        raise ValueError("--lengths: no segment given")
    return lengths


def parse_pelvis(text: str) -> PelvisMode | Transform:
    """A mode name, or ``x,y,z`` / ``x,y,z,qw,qx,qy,qz`` (``T_world_pelvis``, m, unit quaternion)."""
    if text in PELVIS_MODES:
        return cast(PelvisMode, text)
    try:
        numbers = [float(v) for v in text.split(",")]
    except ValueError:
        numbers = []
    if len(numbers) not in (3, 7) or not np.all(np.isfinite(numbers)):
        raise ValueError(f"--pelvis: expected {', '.join(PELVIS_MODES)}, or x,y,z[,qw,qx,qy,qz] (m, unit "
                         f"quaternion scalar first), got {text!r}")
    rotation = rotation_from_quaternion(numbers[3:], name="--pelvis quaternion") if len(numbers) == 7 else \
        np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    return Transform(rotation, np.array(numbers[:3]))


def parse_map(items: list[str]) -> dict[str, list[str]]:
    """``RShoulder=AcromionR`` / ``RElbow=MedialEpicondyleR+LateralEpicondyleR`` items."""
    mapping = {}
    for item in items:
        landmark, sep, names = item.partition("=")
        if not sep or not names.strip():
            raise ValueError(f"--map: expected LANDMARK=NAME[+NAME...], got {item!r}")
        mapping[landmark.strip()] = names.split("+")
    return mapping


def _default_path(out: Path, suffix: str) -> Path:
    return out.with_name(out.stem + suffix)


def write_outputs(result: Retargeted, out: Path, residuals: Path, summary_path: Path, *,
                  unobserved_nan: bool = False, summary_extra: dict | None = None) -> dict:
    """reference CSV (fitted frames, degrees), residual CSV (every frame) and the JSON summary."""
    q = np.rad2deg(result.q[result.valid])
    if unobserved_nan:
        q[:, [not o for o in result.observed_joints]] = np.nan
    write_csv_atomic(out, ["t"] + [j.column for j in JOINTS], np.column_stack([result.t[result.valid], q]))
    columns = ["t", "frame", "fitted", "converged", "rms_m"] + [f"{n}_m" for n in LANDMARKS]
    table = [result.t, result.frame, result.valid, result.converged, result.rms, *result.landmark_residual.T]
    if result.hand_residual_deg is not None:
        columns.append("hand_deg")
        table.append(result.hand_residual_deg)
    columns += [f"{j.name}_std_deg_per_cm" for j in JOINTS]
    table += list(result.joint_std_deg.T)
    write_csv_atomic(residuals, columns, np.column_stack(table))
    summary = {**(summary_extra or {}), **result.summary()}
    write_text_atomic(summary_path, json.dumps(summary, indent=2, allow_nan=False, default=_json_default) + "\n")
    return summary


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _run(args: argparse.Namespace) -> int:
    source = Path(args.mocap)
    if not source.is_file():
        raise FileNotFoundError(f"{source}: no such file")
    trajectories = read_mocap(source, args.format, up=args.up, scale=args.units,
                              reference_frame=args.reference_frame)
    mapping = DEFAULT_MAPPING.replaced(parse_map(args.map)) if args.map else DEFAULT_MAPPING
    points = model_landmarks(trajectories, mapping)
    lengths = parse_lengths(args.lengths) if args.lengths else None
    pelvis = parse_pelvis(args.pelvis)
    if args.facing is not None and pelvis != "fit":
        raise ValueError("--facing applies to --pelvis fit only")
    result = retarget(points, lengths, stature=args.stature, pelvis=pelvis, facing_deg=args.facing)

    out = Path(args.out)
    residuals = Path(args.residuals) if args.residuals else _default_path(out, "_residuals.csv")
    summary_path = Path(args.summary) if args.summary else _default_path(out, "_summary.json")
    extra = {"command": "graphpose retarget", "input": str(source), "format": trajectories.format,
             "rate_hz": trajectories.rate, "outputs": {"reference": str(out), "residuals": str(residuals),
                                                       "summary": str(summary_path)}}
    if args.keypoints3d:
        extra["outputs"]["keypoints3d"] = args.keypoints3d
        write_csv_atomic(args.keypoints3d, ["t"] + [f"{n}_{a}_m" for n in LANDMARKS for a in "xyz"],
                         np.column_stack([points.t, points.points.reshape(len(points.t), -1)]))
    summary = write_outputs(result, out, residuals, summary_path, unobserved_nan=args.unobserved == "nan",
                            summary_extra=extra)

    rms = summary["rms_residual"]
    print(f"{source}: {summary['fitted_frames']} of {summary['frames']} frames fitted"
          + (f" at {trajectories.rate:g} Hz" if trajectories.rate else ""))
    print(f"pelvis: {result.pelvis.description}")
    print("segment lengths (m): " + ", ".join(f"{k} {getattr(result.lengths, k):.3f}" for k in SEGMENTS))
    print(f"\n{'landmark':<10} {'source':<44} {'median':>8} {'p95':>8} {'max':>8}  mm")
    for name in LANDMARKS:
        stats = summary["landmark_residual"].get(name)
        if stats:
            print(f"{name:<10} {result.landmark_sources.get(name, '')[:44]:<44} {1e3 * stats['median_m']:8.1f} "
                  f"{1e3 * stats['p95_m']:8.1f} {1e3 * stats['max_m']:8.1f}")
    print(f"{'RMS':<10} {'per frame':<44} {1e3 * rms['median_m']:8.1f} {1e3 * rms['p95_m']:8.1f} "
          f"{1e3 * rms['max_m']:8.1f}")
    if summary["not_observed_joints"]:
        print(f"\nnot observed: {', '.join(summary['not_observed_joints'])}")
    for note in result.notes:
        print(f"note: {note}")
    print(f"\ninverse kinematics: {summary['ms_per_frame']:.2f} ms per frame, "
          f"{100 * summary['converged_fraction']:.0f}% of frames converged")
    print(f"wrote {out}, {residuals}, {summary_path}" + (f", {args.keypoints3d}" if args.keypoints3d else ""))
    return 0


def register(commands) -> None:
    parser = commands.add_parser(
        "retarget", help="re-target reference motion capture (BVH, TRC, C3D, CSV) onto the 10-DOF model",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            "Fit the 10-DOF torso + right-arm model, with the subject's fixed segment lengths, to motion-capture\n"
            "joint centres or markers by inverse kinematics (batched Levenberg-Marquardt within the joint\n"
            "limits), and write the reference posture (t,<joint>_deg ...), the per-frame residuals (the\n"
            "MoCap's segment lengths vary, the model's do not) and a JSON summary.\n\n"
            "Landmarks: MidHip = mid-point of the hips; Neck = mid-point of the shoulders (else a neck\n"
            "point); RShoulder, RElbow, RWrist = joint centres, or the acromion, the mid-point of the\n"
            "epicondyles and of the styloids. Names of CMU BVH, OpenPose/Pose2Sim, Plug-in-Gait and\n"
            "anatomical-landmark C3D files are known; --map overrides them. Without a hand orientation\n"
            "(BVH has one) the wrist joints are not observed and written as 0 (or NaN, --unobserved nan).\n"
            "The summary lists which joints the data determines (deviation under 20 deg per cm of noise)."),
        epilog=(
            "pelvis (the chair frame, y vertical, z along the hips):\n"
            "  fixed      one frame for the trial at the mean MidHip (the paper's seated model; default)\n"
            "  per-frame  follows the hips in every frame (standing or walking subjects)\n"
            "  fit        one frame fitted with the postures, for marker sets without hips (--facing DEG)\n"
            "  x,y,z[,qw,qx,qy,qz]  given T_world_pelvis in graphpose's world (z up); without the\n"
            "             quaternion the subject faces +x, as on graphpose's default chair\n\n"
            "examples:\n"
            "  graphpose retarget 62_01.bvh --out ref/reference.csv --pelvis per-frame\n"
            "  graphpose retarget trial.trc --out ref/reference.csv --lengths torso=0.48,upper_arm=0.30\n"
            "  graphpose retarget racing.c3d --up y --pelvis fit --out ref/reference.csv"),
    )
    parser.add_argument("mocap", metavar="MOCAP_FILE", help="motion-capture file (.bvh, .trc, .c3d or graphpose .csv)")
    parser.add_argument("--out", required=True, metavar="CSV",
                        help="reference posture to write: t,<joint>_deg ... (fitted frames)")
    parser.add_argument("--format", choices=FORMATS,
                        help="file format (default: from the suffix); c3d needs ezc3d: pip install 'graphpose[c3d]'")
    parser.add_argument("--up", choices=("y", "z"),
                        help="the file's vertical axis (default: y for BVH and TRC, z for C3D and CSV)")
    parser.add_argument("--units", metavar="UNIT",
                        help=f"BVH only: metres per file unit, or one of {', '.join(LENGTH_UNITS_M)} "
                             "(default cmu = 0.056444 m)")
    parser.add_argument("--reference-frame", choices=("auto", "keep", "drop"), default="auto",
                        help="BVH only: drop frame 0 when it is the cgspeed reference pose (auto, default), "
                             "always or never")
    parser.add_argument("--lengths", metavar="SEG=M,...",
                        help=f"the subject's segment lengths in m ({', '.join(SEGMENTS)}); "
                             "unnamed ones are the MoCap's median distances or scaled from the stature")
    parser.add_argument("--stature", type=float, metavar="M",
                        help="stature in m, to scale the segments the MoCap cannot measure")
    parser.add_argument("--pelvis", default="fixed", metavar="MODE",
                        help="fixed (default), per-frame, fit, or x,y,z[,qw,qx,qy,qz]; see below")
    parser.add_argument("--facing", type=float, metavar="DEG",
                        help="with --pelvis fit: the subject's heading, degrees about the vertical from world +x "
                             "(default: fitted)")
    parser.add_argument("--map", action="append", default=[], metavar="LANDMARK=NAME[+NAME]",
                        help="use the mean of these file names for a landmark (MidHip, Neck, RShoulder, RElbow, "
                             "RWrist, Grasp, RHip, LHip); repeatable")
    parser.add_argument("--residuals", metavar="CSV", help="per-frame residuals to write (default: OUT_residuals.csv)")
    parser.add_argument("--summary", metavar="JSON", help="summary to write (default: OUT_summary.json)")
    parser.add_argument("--keypoints3d", metavar="CSV",
                        help="also write the MoCap's landmarks, world frame (t,<landmark>_x_m, ...)")
    parser.add_argument("--unobserved", choices=("keep", "nan"), default="keep",
                        help="joints the data does not determine (see the summary's not_observed_joints): write the "
                             "fitted value, 0 for those the fit keeps at 0 (keep, default), or NaN (for analysis: a "
                             "session drops reference rows with a NaN)")
    parser.set_defaults(handler=_run)

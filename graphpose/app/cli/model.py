"""``graphpose model``: the joint table, as text or JSON, and the conventions figure."""

from __future__ import annotations

import argparse
import json

from graphpose.model.joints import JOINTS
from graphpose.model.kinematics import (
    LANDMARKS,
    SEGMENTS,
    BodyModel,
    SegmentLengths,
    zero_posture_landmarks,
)


def model_description(lengths: SegmentLengths) -> dict:
    """The model as plain data: joints in model order, segments, landmarks, conventions."""
    return {
        "joints": [
            {
                "index": j.index, "name": j.name, "paper_symbol": j.paper_symbol, "axis": j.axis,
                "sign": j.sign, "positive": j.positive, "negative": j.negative,
                "lower_deg": j.lower_deg, "upper_deg": j.upper_deg, "units": "deg", "source": j.source,
            }
            for j in JOINTS
        ],
        "segments": {name: {"length_m": getattr(lengths, name)} for name in SEGMENTS},
        "landmarks": list(LANDMARKS),
        "zero_posture_pelvis_frame_m": dict(zip(LANDMARKS, zero_posture_landmarks(lengths).tolist())),
        "conventions": {
            "segment_frames": "ISB: x anterior, y superior, z to the subject's right; "
                              "aligned with the pelvis frame at q = 0",
            "rotation_order": "chain order = q order; joint i rotates about sign * axis of the segment before it",
            "angles": "radians inside graphpose, degrees in files (<joint>_deg columns)",
            "transforms": "T_a_b maps frame-b coordinates to frame a",
        },
    }


def _table(description: dict) -> str:
    rows = [f"{'#':>2}  {'paper':<5} {'joint':<22} {'axis':<5} {'range (deg)':<14} positive = ...  [source]"]
    for j in description["joints"]:
        axis = ("+" if j["sign"] > 0 else "-") + j["axis"]
        rng = f"[{j['lower_deg']:g}, {j['upper_deg']:g}]"
        rows.append(f"{j['index']:>2}  {j['paper_symbol']:<5} {j['name']:<22} {axis:<5} {rng:<14} "
                    f"{j['positive']}  [{j['source']}]")
    rows.append("")
    rows.append("segments (m): " + ", ".join(f"{k} {v['length_m']:.4f}" for k, v in description["segments"].items()))
    rows.append("frames: " + description["conventions"]["segment_frames"])
    rows.append("order:  " + description["conventions"]["rotation_order"])
    return "\n".join(rows)


def _run(args: argparse.Namespace) -> int:
    lengths = SegmentLengths.from_stature(args.stature) if args.stature else SegmentLengths()
    description = model_description(lengths)
    if args.figure:
        from graphpose.app.plotting import body_model_figure, save_figure

        save_figure(body_model_figure(BodyModel(lengths)), args.figure)
    if args.json:
        print(json.dumps(description, indent=2))
    else:
        print(_table(description))
        if args.figure:
            print(f"\nfigure written to {args.figure}")
    return 0


def register(commands) -> None:
    parser = commands.add_parser(
        "model", help="print the 10-DOF body model: joints, axes, ranges of motion and their sources",
        description=("Print the joint table of graphpose's seated 10-DOF torso + right-arm model (model "
                     "order = state order = rotation order), with each joint's axis, sign convention, range "
                     "of motion in degrees and the source of that range, plus the segment lengths."),
        epilog="example: graphpose model --json | "
               "python -c 'import json,sys; print(json.load(sys.stdin)[\"joints\"][0])'",
    )
    parser.add_argument("--json", action="store_true",
                        help="print JSON (an object whose 'joints' list holds the 10 joints in model order)")
    parser.add_argument("--figure", metavar="PNG",
                        help="also draw the zero posture and each joint's positive direction to this PNG")
    parser.add_argument("--stature", type=float, metavar="M", help="scale the segment lengths from a stature in metres")
    parser.set_defaults(handler=_run)

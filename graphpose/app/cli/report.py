"""``graphpose report``: the figures and page of one estimate's folder."""

from __future__ import annotations

import argparse


def _run_report(args: argparse.Namespace) -> int:
    from graphpose.app.run_report import write_run_report  # matplotlib: loaded when the command runs

    written = write_run_report(args.run, args.session)
    print(f"wrote {args.run}/: " + " ".join(p.name for p in written))
    return 0


def register(commands) -> None:
    report = commands.add_parser(
        "report", help="figures and an HTML page of one estimate's folder",
        description=("Write report.html and report_*.png into the output folder of graphpose estimate (or track "
                     "--out): the joint angles over time with +-2 sd (and the reference posture when the session "
                     "has one), the RULA grand score over time by action level (rula.csv when present, else scored "
                     "now), the keypoint reprojection residuals and detection coverage over time and, when the "
                     "session folder holds its video (*.mp4, *.avi, *.mov, *.mkv) or its frames (images/, files "
                     "named by frame number), a contact sheet of frames with the detections and the reprojected "
                     "estimate. The session is the one summary.json names."),
        epilog="example: graphpose estimate sim/S03_c --out results/S03_c && graphpose report results/S03_c",
    )
    report.add_argument("run", help="the output folder of graphpose estimate")
    report.add_argument("--session", default=None, help="the session folder (default: the one summary.json names)")
    report.set_defaults(handler=_run_report)

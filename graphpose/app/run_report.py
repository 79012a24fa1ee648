"""The report of one run (``graphpose report RUN_DIR``, ``graphpose estimate --report``).

From an estimate's folder (``posture.csv``, ``keypoints3d.csv``, ``summary.json``, which names
the session folder; ``rula.csv`` when ``estimate --rula`` wrote it) and its session, figures
that need no reference posture (and show the reference when the session has one):

- ``report_joints.png``: every joint angle over time with its +-2 sd band;
- ``report_rula.png``: the RULA grand score over time, coloured by action level (from
  ``rula.csv``, else scored now with the paper's profile);
- ``report_keypoints.png``: the keypoint reprojection residual (the estimate's landmarks through
  the session's camera against the detections) and which keypoints were detected, over time;
- ``report_frames.png``: where the session folder has the video (``*.mp4``, ``*.avi``,
  ``*.mov``) or its frames (``images/`` holding files named by frame number), a contact sheet of
  a few frames with the detections and the reprojected skeleton drawn on them.

``report.html`` shows them with the run's headline figures; it loads nothing from the network.
"""

from __future__ import annotations

import html
import json
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from graphpose.api import rula
from graphpose.app.plotting import BONES, save_figure
from graphpose.ergonomics import ACTION_LEVELS
from graphpose.io.files import write_text_atomic
from graphpose.io.posture_file import PostureFile, read_posture_file
from graphpose.io.session_folder import read_session
from graphpose.model.joints import JOINTS
from graphpose.model.kinematics import LANDMARKS, SegmentLengths

LEVEL_COLOURS = {1: "tab:green", 2: "gold", 3: "tab:orange", 4: "tab:red"}
"""RULA action level -> colour (acceptable ... change immediately)."""
CONTACT_FRAMES = 6
"""Frames on the contact sheet."""
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


@dataclass(frozen=True, eq=False)
class RunData:
    """What the report of a run reads: the run's files and its session."""

    folder: Path
    summary: dict[str, Any]
    posture: PostureFile
    landmarks_t: np.ndarray
    """(T,) times of ``keypoints3d.csv``, s."""
    landmarks: np.ndarray
    """(T, L, 3) the estimate's landmarks (``LANDMARKS`` order), world frame, m."""
    session: Any
    """The :class:`graphpose.io.session.Session` the run was estimated from."""
    rula_t: np.ndarray
    rula_final: np.ndarray
    """(R,) RULA grand score per step."""
    rula_level: np.ndarray
    rula_source: str
    """``rula.csv`` or how it was scored now."""


def load_run(folder: str | Path, session: str | Path | None = None) -> RunData:
    """Read a run folder and the session it names (``session`` overrides the summary's path).

    Raises:
        ValueError: a missing or unreadable file, naming it and what was expected."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder; expected the output folder of graphpose estimate")
    summary_path = folder / "summary.json"
    try:
        summary = json.loads(summary_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{summary_path}: missing; expected the output folder of graphpose estimate "
                         "(posture.csv, keypoints3d.csv, summary.json)") from None
    except json.JSONDecodeError as error:
        raise ValueError(f"{summary_path}:{error.lineno}: not JSON ({error.msg})") from None
    if not isinstance(summary, dict):
        raise ValueError(f"{summary_path}: expected a JSON object")
    where = session if session is not None else summary.get("session")
    if not where or where == "None":
        raise ValueError(f"{summary_path}: names no session folder; pass --session")
    where = Path(where)
    if not (where / "session.toml").is_file():
        raise ValueError(f"{where}: no session folder there (named by {summary_path}, 'session'); "
                         "pass --session with its path")
    recorded = read_session(where)
    lengths = summary.get("segment_lengths_m")
    body = recorded.body if not isinstance(lengths, dict) else replace(recorded.body, lengths=SegmentLengths(**lengths))
    posture = read_posture_file(folder / "posture.csv")
    landmarks_t, landmarks = _read_keypoints3d(folder / "keypoints3d.csv")
    rula_t, final, level, source = _rula(folder, posture, body)
    return RunData(folder, summary, posture, landmarks_t, landmarks, recorded, rula_t, final, level, source)


def _read_keypoints3d(path: Path) -> tuple[np.ndarray, np.ndarray]:
    expected = ["t"] + [f"{n}_{a}_m" for n in LANDMARKS for a in "xyz"]
    try:
        header = path.read_text(encoding="utf-8").splitlines()[0].split(",")
    except (FileNotFoundError, IndexError):
        raise ValueError(f"{path}: missing or empty; expected graphpose estimate's keypoints3d.csv") from None
    if header != expected:
        raise ValueError(f"{path}:1: expected the header {','.join(expected)}")
    try:
        rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None
    if rows.shape[1] != len(expected):
        raise ValueError(f"{path}: expected {len(expected)} columns per row, got {rows.shape[1]}")
    return rows[:, 0], rows[:, 1:].reshape(len(rows), len(LANDMARKS), 3)


def _rula(folder: Path, posture: PostureFile, body) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """The grand score and action level per step: ``rula.csv``'s, else scored now."""
    path = folder / "rula.csv"
    if path.is_file():
        header = path.read_text(encoding="utf-8").splitlines()[0].split(",")
        if not {"t", "final", "action_level"} <= set(header):
            raise ValueError(f"{path}:1: expected the columns t, final and action_level (as estimate --rula writes)")
        rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        pick = {name: rows[:, header.index(name)] for name in ("t", "final", "action_level")}
        return pick["t"], pick["final"].astype(int), pick["action_level"].astype(int), "rula.csv"
    scores = rula(posture, body)[1]
    return posture.t, np.asarray(scores.final), np.asarray(scores.action_level), \
        "scored now (the paper's profile; estimate --rula or graphpose rula for rula.csv)"


# --------------------------------------------------------------------------- figures


def _legend_right(figure_or_axes, handles=None, labels=None, **kwargs) -> None:
    """A legend to the right of the axes (or the figure), never over the data."""
    if isinstance(figure_or_axes, Figure):
        figure_or_axes.legend(*(() if handles is None or labels is None else (handles, labels)),
                              loc="outside right upper", fontsize=8, **kwargs)
    else:
        figure_or_axes.legend(*(() if handles is None else (handles, labels)), fontsize=8, loc="upper left",
                              bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, **kwargs)


def joints_figure(run: RunData) -> Figure:
    """Every joint angle over time, with +-2 sd where the backend gives it and the reference."""
    p, reference = run.posture, run.session.reference
    figure = Figure(figsize=(14, 11), layout="constrained")
    axes = figure.subplots(5, 2, sharex=True).ravel()
    for ax, joint in zip(axes, JOINTS):
        angle = np.rad2deg(p.q[:, joint.index])
        ax.plot(p.t, angle, color="tab:blue", lw=1.2, label="estimate")
        if p.q_std is not None:
            sd = np.rad2deg(p.q_std[:, joint.index])
            ax.fill_between(p.t, angle - 2 * sd, angle + 2 * sd, color="tab:blue", alpha=0.2, lw=0,
                            label="estimate +- 2 sd")
        if reference is not None:
            ax.plot(reference.t, np.rad2deg(reference.q[:, joint.index]), color="k", lw=1, label="reference")
        ax.set_ylabel(f"{joint.name.replace('_', ' ')}\n(deg)", fontsize=8)
        ax.grid(alpha=0.3)
    for ax in axes[-2:]:
        ax.set_xlabel("t (s)")
    handles, labels = axes[0].get_legend_handles_labels()
    _legend_right(figure, handles, labels)
    s = run.summary
    figure.suptitle(f"{run.session.name}: joint angles, {s.get('backend', '?')} ({s.get('sensors', '?')})"
                    + ("" if p.q_std is not None else "; the backend gives no standard deviation")
                    + ("" if reference is not None else "; no reference posture"))
    return figure


def rula_figure(run: RunData) -> Figure:
    """The RULA grand score over time, each step coloured by its action level."""
    figure = Figure(figsize=(12, 4.4), layout="constrained")
    ax = figure.add_subplot()
    ax.step(run.rula_t, run.rula_final, where="post", color="0.4", lw=0.8)
    colours = [LEVEL_COLOURS.get(int(k), "tab:gray") for k in run.rula_level]
    ax.scatter(run.rula_t, run.rula_final, c=colours, s=12, zorder=3)
    ax.set(ylim=(0.5, 7.5), xlabel="t (s)", ylabel="RULA grand score (1-7)")
    ax.set_title(f"{run.session.name}: RULA grand score over time\n({run.rula_source})", fontsize=10)
    ax.set_yticks(range(1, 8))
    ax.grid(alpha=0.3)
    handles = [Patch(color=LEVEL_COLOURS[k], label=f"action level {k}: {ACTION_LEVELS[k]}") for k in ACTION_LEVELS]
    figure.legend(handles=handles, loc="outside lower center", ncols=2, fontsize=8)
    return figure


def reprojection(run: RunData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per camera frame inside the estimate: the frame times (F,), the reprojection residual
    (F, K) px (NaN where not detected) and the projected landmarks (F, K, 2) px, K the
    session's observed keypoints."""
    k = run.session.keypoints
    inside = (k.t >= run.landmarks_t[0]) & (k.t <= run.landmarks_t[-1])
    t = k.t[inside]
    index = [LANDMARKS.index(name) for name in k.landmarks]
    points = np.stack([[np.interp(t, run.landmarks_t, run.landmarks[:, i, a]) for a in range(3)] for i in index],
                      axis=-1).transpose(1, 2, 0)      # (F, K, 3)
    uv, in_front = run.session.camera.project(points)
    detected = (k.confidence[inside] > 0) & np.all(np.isfinite(k.pixels[inside]), axis=-1) & in_front
    residual = np.where(detected, np.linalg.norm(k.pixels[inside] - uv, axis=-1), np.nan)
    return t, residual, uv


def keypoints_figure(run: RunData) -> Figure:
    """The reprojection residual per keypoint over time, and which keypoints were detected."""
    k = run.session.keypoints
    t, residual, _ = reprojection(run)
    figure = Figure(figsize=(12, 6), layout="constrained")
    top, bottom = figure.subplots(2, 1, sharex=True, height_ratios=(3, 1.6))
    for j, name in enumerate(k.landmarks):
        med = np.nanmedian(residual[:, j]) if np.any(np.isfinite(residual[:, j])) else float("nan")
        top.plot(t, residual[:, j], lw=1, label=f"{name} (median {med:.1f} px)")
    top.set(ylabel="reprojection residual (px)", title=f"{run.session.name}: the estimate's landmarks through the "
            "session's camera against the detections")
    top.set_ylim(bottom=0)
    top.grid(alpha=0.3)
    _legend_right(top)
    inside = (k.t >= t[0]) & (k.t <= t[-1]) if len(t) else np.zeros(len(k.t), bool)
    seen = k.confidence[inside] > 0
    for j in range(len(k.landmarks)):
        bottom.scatter(t[seen[:, j]], np.full(int(seen[:, j].sum()), j), marker="|", s=40, color=f"C{j}")
    bottom.set_yticks(range(len(k.landmarks)), k.landmarks, fontsize=8)
    bottom.set(ylim=(-0.5, len(k.landmarks) - 0.5), xlabel="t (s)",
               ylabel="detected\n(confidence > 0)")
    bottom.set_title(f"detection coverage: {100 * seen.mean():.1f} % of keypoints in {len(t)} frames"
                     if seen.size else "no camera frame inside the estimate", fontsize=9)
    bottom.grid(axis="x", alpha=0.3)
    return figure


def find_footage(session_folder: Path) -> tuple[str, Path] | None:
    """The session's video (``("video", path)``) or frame folder (``("images", path)``), if any."""
    videos = sorted(p for p in session_folder.iterdir() if p.suffix.lower() in VIDEO_SUFFIXES and p.is_file())
    if videos:
        return "video", videos[0]
    images = session_folder / "images"
    if images.is_dir() and any(p.suffix.lower() in IMAGE_SUFFIXES for p in images.iterdir()):
        return "images", images
    return None


def _frame_image(kind: str, where: Path, frame: int, capture=None) -> np.ndarray | None:
    """Frame ``frame`` (the keypoint stream's frame number) as RGB, or None where it is missing."""
    import cv2

    if kind == "video":
        if capture is None:
            raise ValueError(f"{where}: reading a video frame needs its opened cv2.VideoCapture")
        capture.set(cv2.CAP_PROP_POS_FRAMES, frame)
        ok, image = capture.read()
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if ok else None
    for path in where.iterdir():
        digits = re.findall(r"\d+", path.stem)
        if path.suffix.lower() in IMAGE_SUFFIXES and digits and int(digits[-1]) == frame:
            image = cv2.imread(str(path))
            return None if image is None else cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    return None


def frames_figure(run: RunData, frames: int = CONTACT_FRAMES) -> Figure | None:
    """A contact sheet of ``frames`` frames spread over the run: the detections (dots) and the
    estimate's skeleton reprojected (lines); None when the session has no video or images."""
    import cv2

    footage = None if run.session.path is None else find_footage(Path(run.session.path))
    if footage is None:
        return None
    kind, where = footage
    k = run.session.keypoints
    t, _, uv = reprojection(run)
    if not len(t):
        return None
    first = int(np.searchsorted(k.t, t[0]))
    chosen = np.unique(np.linspace(0, len(t) - 1, min(frames, len(t))).round().astype(int))
    capture = cv2.VideoCapture(str(where)) if kind == "video" else None
    if capture is not None and not capture.isOpened():
        raise ValueError(f"{where}: OpenCV cannot read this video")
    shown = []
    try:
        for n in chosen:
            image = _frame_image(kind, where, int(k.frame[first + n]), capture)
            if image is not None:
                shown.append((n, image))
    finally:
        if capture is not None:
            capture.release()
    if not shown:
        raise ValueError(f"{where}: none of the frames {', '.join(str(int(k.frame[first + n])) for n in chosen)} "
                         "could be read (the keypoint files' frame numbers index the video's frames)")
    (x0, x1), (y0, y1) = _crop(np.concatenate([k.pixels[first + chosen], uv[chosen]], axis=1), shown[0][1].shape)
    height, width = y1 - y0, x1 - x0
    columns = 3 if len(shown) > 4 else len(shown)
    rows = -(-len(shown) // columns)
    figure = Figure(figsize=(4.2 * columns * max(0.5, width / height) + 2.5, 4.4 * rows), layout="constrained")
    bones = [(k.landmarks.index(a), k.landmarks.index(b)) for a, b in BONES if a in k.landmarks and b in k.landmarks]
    for m, (n, image) in enumerate(shown):
        ax = figure.add_subplot(rows, columns, m + 1)
        ax.imshow(image)
        for a, b in bones:
            ax.plot(uv[n, [a, b], 0], uv[n, [a, b], 1], color="cyan", lw=2,
                    label="estimate, reprojected" if (a, b) == bones[0] else None)
        seen = k.confidence[first + n] > 0
        ax.scatter(k.pixels[first + n, seen, 0], k.pixels[first + n, seen, 1], s=18, color="magenta", zorder=3,
                   label="detections")
        ax.set(xlim=(x0, x1), ylim=(y1, y0),
               title=f"frame {int(k.frame[first + n])}, t = {t[n]:.2f} s")
        ax.axis("off")
    handles, labels = figure.axes[0].get_legend_handles_labels()
    figure.legend(handles, labels, loc="outside lower center", ncols=2, fontsize=8)
    figure.suptitle(f"{run.session.name}: frames of {where.name}, detections and the reprojected estimate")
    return figure


def _crop(pixels: np.ndarray, shape: tuple[int, ...]) -> tuple[tuple[int, int], tuple[int, int]]:
    """The image region around ``pixels`` (..., 2), with a margin, inside the image (``shape``)."""
    points = pixels.reshape(-1, 2)
    points = points[np.all(np.isfinite(points), axis=1)]
    height, width = shape[:2]
    if not len(points):
        return (0, width), (0, height)
    low, high = points.min(axis=0), points.max(axis=0)
    margin = 0.3 * (high - low).max() + 40
    x0, y0 = np.maximum(0, np.floor(low - margin)).astype(int)
    x1, y1 = np.minimum((width, height), np.ceil(high + margin)).astype(int)
    return (int(x0), int(max(x1, x0 + 1))), (int(y0), int(max(y1, y0 + 1)))


def report_figures(run: RunData) -> dict[str, Figure]:
    """The report's figures by file name (``report_frames.png`` only with footage)."""
    figures = {"report_joints.png": joints_figure(run), "report_rula.png": rula_figure(run)}
    if len(run.session.keypoints):
        figures["report_keypoints.png"] = keypoints_figure(run)
        sheet = frames_figure(run)
        if sheet is not None:
            figures["report_frames.png"] = sheet
    return figures


# --------------------------------------------------------------------------- the page


_CAPTIONS = {
    "report_joints.png": "Joint angles over time (the band: +- 2 standard deviations where the backend gives them; "
                         "black: the session's reference posture, when it has one).",
    "report_rula.png": "RULA grand score per step, coloured by action level.",
    "report_keypoints.png": "Keypoint reprojection residual (px) and detection coverage over time.",
    "report_frames.png": "Frames with the detections (dots) and the estimate's skeleton reprojected (lines).",
}


def write_run_report(folder: str | Path, session: str | Path | None = None) -> list[Path]:
    """Write ``report.html`` and the ``report_*.png`` into the run folder; returns their paths."""
    run = load_run(folder, session)
    written = []
    for name, figure in report_figures(run).items():
        save_figure(figure, run.folder / name)
        written.append(run.folder / name)
    write_text_atomic(run.folder / "report.html", _page(run, [p.name for p in written]))
    return [run.folder / "report.html", *written]


def _page(run: RunData, images: list[str]) -> str:
    s = run.summary
    rows = [("session", str(run.session.path)), ("backend", s.get("backend")), ("sensors", s.get("sensors")),
            ("steps", len(run.posture.t)), ("duration (s)", f"{run.posture.t[-1] - run.posture.t[0]:.2f}"),
            ("RULA", f"max grand score {int(run.rula_final.max())}, action level {int(run.rula_level.max())} "
                     f"({run.rula_source})")]
    timing = s.get("timing", {})
    if isinstance(timing, dict) and timing.get("wall_s") is not None:
        rows.append(("wall time (s)", f"{timing['wall_s']:.1f}"))
    deviation = s.get("deviation_from_reference_deg")
    if isinstance(deviation, dict):
        rows.append(("deviation from the reference (deg)", f"median {deviation['median']:.1f}, q75 "
                     f"{deviation['q75']:.1f}, whisker {deviation['whisker']:.1f}"))
    landmarks = s.get("landmark_error_mm")
    if isinstance(landmarks, dict):
        rows.append(("landmark error, median / p95 (mm)", ", ".join(
            f"{n} {e['median_mm']:.0f} / {e['p95_mm']:.0f}" for n, e in landmarks.items())))
    if len(run.session.keypoints):
        _, residual, _ = reprojection(run)
        if np.any(np.isfinite(residual)):
            rows.append(("reprojection residual, median (px)", f"{np.nanmedian(residual):.1f}"))
    table = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>" for k, v in rows)
    figures = "".join(f'<figure><img src="{html.escape(n)}" alt="{html.escape(_CAPTIONS[n])}"><figcaption>'
                      f"{html.escape(_CAPTIONS[n])}</figcaption></figure>" for n in images)
    return ("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>graphpose run report</title><style>"
            "body{font-family:sans-serif;max-width:1300px;margin:2em auto;padding:0 1em}"
            "table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:2px 6px;text-align:left}"
            "th{background:#eee}img{max-width:100%;border:1px solid #ddd}</style></head><body>"
            f"<h1>graphpose run report: {html.escape(run.session.name)}</h1><table>{table}</table>{figures}"
            "</body></html>\n")

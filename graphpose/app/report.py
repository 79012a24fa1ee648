"""The comparison report: CSV tables, figures like the paper's, and one HTML page tying them together.

:func:`write_report` assembles the whole folder beside its destination and moves it into place
in one step, so an interrupted run leaves no half report (and an existing folder is never
overwritten). The page references its PNGs by relative path and loads nothing from the network.

Folder: ``index.html``; ``summary.json`` (command, versions, settings, headline, failed runs);
``deviation.csv``, ``rula_agreement.csv``, ``rula_trials.csv``, ``risk.csv``, ``timing.csv``,
``timing_runs.csv``, ``runs.csv``, ``limits.csv``; ``figures/*.png``.
"""

from __future__ import annotations

import csv
import html
import io
import json
import platform
import sys
import textwrap
from collections.abc import Sequence
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from graphpose.app import statistics as stats
from graphpose.app.compare import RunResult
from graphpose.app.metrics import LANDMARK_COLUMNS
from graphpose.app.plotting import save_figure
from graphpose.ergonomics import ACTION_LEVELS, action_level
from graphpose.io.files import new_folder, write_text_atomic
from graphpose.model.joints import JOINTS, joint_by_name
from graphpose.sim.tasks import TASK_DESCRIPTIONS

MODE_COLOURS = {"robot": "tab:blue", "camera": "tab:orange", "fused": "tab:green"}
SPREAD_JOINTS = ("shoulder_flexion", "elbow_flexion")
"""The two joints of the posterior-over-time figure."""
FIRST_STEPS = 45
"""Steps shown in the "first steps" column of that figure (1.5 s at 30 Hz)."""
_STYLES = ("-", "--", ":", "-.")


# --------------------------------------------------------------------------- tables


def table_text(rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None) -> str:
    """Rows as aligned plain text (numbers to 2 decimals)."""
    if not rows:
        return "(no rows)\n"
    columns = list(columns or rows[0])
    cells = [[_cell(r.get(c)) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    lines = ["  ".join(c.rjust(w) for c, w in zip(columns, widths))]
    lines += ["  ".join(v.rjust(w) for v, w in zip(row, widths)) for row in cells]
    return "\n".join(lines) + "\n"


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, (float, np.floating)):
        return "nan" if not np.isfinite(value) else f"{value:.2f}"
    return str(value)


def _csv(rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, columns, lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()


def _html_table(rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None) -> str:
    if not rows:
        return "<p><em>no rows</em></p>"
    columns = list(columns or rows[0])
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_cell(r.get(c)))}</td>" for c in columns) + "</tr>"
                   for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def run_rows(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    """Every run with its status and error (failed runs are listed, never dropped)."""
    return [{"session": r.spec.session.key, "subject": r.spec.session.subject, "task": r.spec.session.task,
             "scene": r.spec.session.scene, "backend": r.spec.backend, "mode": r.spec.mode, "seed": r.spec.seed,
             "status": "ok" if r.ok else "failed", "error": r.error or ""} for r in results]


# --------------------------------------------------------------------------- figures


def _deviations(r: RunResult) -> np.ndarray:
    """The successful run ``r``'s deviations from the reference (S, 10), deg."""
    return stats.scored_values(r, r.deviation_deg, "deviations")


def _ok(results: Sequence[RunResult], scene: str | None = None) -> list[RunResult]:
    return [r for r in results if r.ok and (scene in (None, "all") or r.spec.session.scene == scene)]


def _order(values) -> list:
    return list(dict.fromkeys(values))


def _boxes(ax, groups: list[str], series: list[tuple[str, str, dict[str, np.ndarray]]]) -> None:
    """Box plots (Tukey whiskers, no fliers) of ``series`` (label, colour, group -> values) side by side."""
    width = 0.8 / max(1, len(series))
    for k, (label, colour, data) in enumerate(series):
        present = [g for g in groups if g in data and len(data[g])]
        if not present:
            continue
        positions = [groups.index(g) + (k - (len(series) - 1) / 2) * width for g in present]
        ax.boxplot([data[g] for g in present], positions=positions, widths=width * 0.85, whis=1.5,
                   showfliers=False, patch_artist=True, manage_ticks=False,
                   boxprops={"facecolor": colour, "alpha": 0.6}, medianprops={"color": "k"})
        ax.plot([], [], color=colour, lw=6, alpha=0.6, label=label)
    ax.set_xticks(range(len(groups)), groups)
    ax.grid(axis="y", alpha=0.3)


def _legend_outside(ax, **kwargs) -> None:
    """The axes' legend to the right of the axes, never over the data."""
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, **kwargs)


def paper_lines(ax) -> None:
    """The paper's deviation figures (median under 5, 75th percentile 10, whisker 23 deg) as
    horizontal lines, labelled in the legend."""
    for (key, value), style in zip(stats.PAPER_DEVIATION_DEG.items(), (":", "--", "-.")):
        ax.axhline(value, color="0.35", ls=style, lw=0.9, label=f"paper {_PAPER_NAMES[key]} {value:g} deg")


_PAPER_NAMES = {"median": "median <", "q75": "75th pct.", "whisker": "whisker"}


def task_label(task: str, width: int = 28) -> str:
    """A task's letter with its description (graphpose.sim.tasks), wrapped for a tick label."""
    description = TASK_DESCRIPTIONS.get(task)
    return task if description is None else "\n".join(textwrap.wrap(f"{task}: {description}", width))


def deviation_figure(results: Sequence[RunResult], by: str, scene: str) -> Figure:
    """Deviation from the reference per task or per joint, one panel per backend (one y scale),
    a box per mode, the paper's figures as lines."""
    runs = _ok(results, scene)
    backends = _order(r.spec.backend for r in runs)
    figure = Figure(figsize=(6 + (1.3 if by == "joint" else 1.6) * (10 if by == "joint" else 4),
                             3.0 * max(1, len(backends)) + 0.4), layout="constrained")
    groups = [j.name for j in JOINTS] if by == "joint" else sorted({r.spec.session.task for r in runs})
    axes = figure.subplots(max(1, len(backends)), 1, sharey=True, squeeze=False)[:, 0]
    for ax, b in zip(axes, backends):
        series = []
        for mode in _order(r.spec.mode for r in runs if r.spec.backend == b):
            mine = [r for r in runs if r.spec.backend == b and r.spec.mode == mode]
            if by == "joint":
                pooled = np.concatenate([_deviations(r) for r in mine])
                data = {j.name: pooled[:, j.index] for j in JOINTS}
            else:
                data = {g: np.concatenate([_deviations(r) for r in mine if r.spec.session.task == g]).ravel()
                        for g in groups if any(r.spec.session.task == g for r in mine)}
            series.append((mode, MODE_COLOURS.get(mode, "tab:gray"), data))
        _boxes(ax, groups, series)
        paper_lines(ax)
        ax.set(ylabel="|deviation| (deg)", title=f"{b}: deviation from the reference per {by} ({scene})")
        if by == "joint":
            ax.set_xticks(range(len(groups)), [g.replace("_", " ") for g in groups], rotation=25, ha="right",
                          fontsize=7)
        else:
            ax.set_xticks(range(len(groups)), [task_label(g) for g in groups], fontsize=7)
        _legend_outside(ax)
    axes[-1].set_ylim(bottom=0)      # once, after every panel's data: the shared scale covers them all
    axes[-1].set_xlabel("joint" if by == "joint" else "task")
    return figure


def occlusion_figure(results: Sequence[RunResult]) -> Figure:
    """Per joint, clear versus occluded deviation: one row per backend, one column per mode, one
    y scale for every panel."""
    runs = _ok(results)
    backends, modes = _order(r.spec.backend for r in runs), _order(r.spec.mode for r in runs)
    figure = Figure(figsize=(7.5 * len(modes) + 1.5, 3.2 * len(backends)), layout="constrained")
    names = [j.name for j in JOINTS]
    axes = figure.subplots(len(backends), len(modes), sharey=True, squeeze=False)
    for i, b in enumerate(backends):
        for k, mode in enumerate(modes):
            ax = axes[i, k]
            series = []
            for scene, colour in (("clear", "tab:gray"), ("occluded", "tab:red")):
                mine = [_deviations(r) for r in runs if r.spec.backend == b and r.spec.mode == mode
                        and r.spec.session.scene == scene]
                if mine:
                    pooled = np.concatenate(mine)
                    series.append((scene, colour, {n: pooled[:, j] for j, n in enumerate(names)}))
            _boxes(ax, names, series)
            paper_lines(ax)
            ax.set(title=f"{b} {mode}", ylabel="|deviation| (deg)" if k == 0 else None)
            ax.set_xticks(range(len(names)), [n.replace("_", " ") for n in names], rotation=35, ha="right",
                          fontsize=6)
            if k == len(modes) - 1:
                _legend_outside(ax)
    axes[-1, -1].set_ylim(bottom=0)
    return figure


def rula_max_figure(results: Sequence[RunResult], scene: str) -> Figure:
    """The task maximum of RULA per subject and task: the reference's and each mode's, per backend."""
    rows = [r for r in stats.rula_trials(results) if scene == "all" or r["scene"] == scene]
    backends = _order(r["backend"] for r in rows)
    trials = _order((r["subject"], r["task"], r["scene"]) for r in rows)
    labels = [f"{s}_{t}" + ("*" if sc == "occluded" and scene == "all" else "") for s, t, sc in trials]
    figure = Figure(figsize=(max(9.0, 0.5 * len(trials) + 3), 2.6 * max(1, len(backends)) + 0.5),
                    layout="constrained")
    for n, b in enumerate(backends):
        ax = figure.add_subplot(max(1, len(backends)), 1, n + 1)
        mine = [r for r in rows if r["backend"] == b]
        modes = _order(r["mode"] for r in mine)
        width = 0.8 / (len(modes) + 1)
        ref = {(r["subject"], r["task"], r["scene"]): r["reference_max"] for r in mine}
        ax.bar(np.arange(len(trials)) - 0.4 + width / 2, [ref.get(t, 0) for t in trials], width, color="k",
               label="reference")
        for k, mode in enumerate(modes):
            est = {(r["subject"], r["task"], r["scene"]): r["estimate_max"] for r in mine if r["mode"] == mode}
            ax.bar(np.arange(len(trials)) - 0.4 + (k + 1.5) * width, [est.get(t, 0) for t in trials], width,
                   color=MODE_COLOURS.get(mode, "tab:gray"), label=mode)
        ax.set_xticks(range(len(trials)), labels, rotation=60, fontsize=7)
        ax.set(ylim=(0, 7.5), ylabel="RULA max (grand score 1-7)",
               title=f"{b}: maximum RULA grand score per subject and task ({scene})")
        _legend_outside(ax)
    tasks = "; ".join(f"{t}: {TASK_DESCRIPTIONS[t]}" for t in sorted({t for _, t, _ in trials})
                      if t in TASK_DESCRIPTIONS)
    figure.supxlabel("\n".join(textwrap.wrap("subject_task" + (" (* occluded)" if scene == "all" else "")
                                             + (f"; tasks: {tasks}" if tasks else ""), 140)), fontsize=7)
    return figure


def _spread_session(results: Sequence[RunResult]) -> str | None:
    with_std = [r for r in _ok(results) if r.q_std is not None]
    clear = [r for r in with_std if not r.spec.session.occluded]
    return (clear or with_std)[0].spec.session.key if with_std else None


def spread_figure(results: Sequence[RunResult], session: str,
                  reference: tuple[np.ndarray, np.ndarray] | None) -> Figure:
    """Posterior mean +- one sd of two joints over the first steps and the whole task, every
    sensor mode and every backend with a posterior sd (line style = backend)."""
    runs = [r for r in _ok(results) if r.spec.session.key == session and r.q_std is not None]
    backends = _order(r.spec.backend for r in runs)
    figure = Figure(figsize=(13, 6), layout="constrained")
    for row, name in enumerate(SPREAD_JOINTS):
        j = joint_by_name(name).index
        for col, title in enumerate(("first steps", "whole task")):
            ax = figure.add_subplot(2, 2, 2 * row + col + 1)
            for r in runs:
                steps = slice(0, FIRST_STEPS) if col == 0 else slice(None)
                t = stats.scored_values(r, r.t, "times")[steps]
                mean = np.rad2deg(stats.scored_values(r, r.center, "posterior mean")[steps, j])
                sd = np.rad2deg(stats.scored_values(r, r.q_std, "posterior sd")[steps, j])
                colour = MODE_COLOURS.get(r.spec.mode, "tab:gray")
                style = _STYLES[backends.index(r.spec.backend) % len(_STYLES)]
                ax.plot(t, mean, style, color=colour, lw=1.2, label=f"{r.spec.backend} {r.spec.mode}")
                ax.fill_between(t, mean - sd, mean + sd, color=colour, alpha=0.15)
            if reference is not None:
                rt, rq = reference
                if col == 0 and runs:
                    first_t = stats.scored_values(runs[0], runs[0].t, "times")
                    end = first_t[min(FIRST_STEPS, len(first_t)) - 1]
                else:
                    end = rt[-1]
                keep = rt <= end
                ax.plot(rt[keep], np.rad2deg(rq[keep, j]), color="k", lw=1, label="reference")
            ax.set(title=f"{name}, {title}", xlabel="t (s)", ylabel=f"{name.replace('_', ' ')} (deg)")
            ax.grid(alpha=0.3)
            if col == 1 and row == 0:
                _legend_outside(ax)
    figure.suptitle(f"{session}: posterior mean and one standard deviation")
    return figure


def risk_figure(results: Sequence[RunResult], session: str) -> Figure:
    """RULA action-level probability per step (stacked) for each backend and mode with a posterior,
    and the reference's action level on a second axis (level k drawn at the middle of the k-th
    quarter, labelled k)."""
    runs = [r for r in _ok(results) if r.spec.session.key == session and r.level_probability is not None]
    figure = Figure(figsize=(13, 1.9 * max(1, len(runs)) + 0.6), layout="constrained")
    colours = ("tab:green", "gold", "tab:orange", "tab:red")
    for n, r in enumerate(runs):
        ax = figure.add_subplot(len(runs), 1, n + 1)
        t = stats.scored_values(r, r.t, "times")[stats.scored_values(r, r.used, "used steps")]
        ax.stackplot(t, stats.scored_values(r, r.level_probability, "level probabilities").T, colors=colours, alpha=0.7,
                     labels=[f"P(level {k})" for k in ACTION_LEVELS])
        ax.set(ylim=(0, 1), ylabel="P(level)", title=f"{r.spec.backend} {r.spec.mode}")
        right = ax.twinx()
        reference_level = action_level(stats.scored_values(r, r.rula_reference, "reference RULA"))
        right.plot(t, level_height(reference_level), "k.", ms=3, label="reference level (right axis)")
        right.set(ylim=(0, 1), ylabel="reference level")
        right.set_yticks(level_height(np.array(list(ACTION_LEVELS))), [str(k) for k in ACTION_LEVELS])
        if n == 0:
            handles = ax.get_legend_handles_labels()
            more = right.get_legend_handles_labels()
            right.legend(handles[0] + more[0], handles[1] + more[1], fontsize=7, loc="upper left",
                         bbox_to_anchor=(1.06, 1.0), borderaxespad=0.0)
    figure.supxlabel("t (s)")
    return figure


def level_height(level: np.ndarray) -> np.ndarray:
    """Where action level k (1-4) is drawn on the risk figure's right axis: the middle of the
    k-th quarter of [0, 1], where its tick labelled k is."""
    return (np.asarray(level, dtype=float) - 0.5) / len(ACTION_LEVELS)


# --------------------------------------------------------------------------- the page


def versions() -> dict[str, str]:
    """Python, the platform and the installed version of every library a comparison may use."""
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for name in ("graphpose", "numpy", "scipy", "matplotlib", "opencv-python-headless", "opencv-python", "casadi",
                 "gtsam", "distributed"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


_CSS = ("body{font-family:sans-serif;max-width:1300px;margin:2em auto;padding:0 1em}"
        "table{border-collapse:collapse;margin:0.5em 0 1.5em;font-size:0.85em}"
        "td,th{border:1px solid #bbb;padding:2px 6px;text-align:right}th{background:#eee}"
        "img{max-width:100%;border:1px solid #ddd;margin:0.5em 0}code,pre{background:#f4f4f4}"
        ".bad{color:#b00}")

_COLUMNS = {
    "headline": ["backend", "mode", "scene", "trials", "median_deg", "q75_deg", "whisker_deg", *LANDMARK_COLUMNS,
                 "same_max_pct", "same_level_pct", "paper_same_max_pct", "paper_same_level_pct"],
    "deviation": ["backend", "mode", "scene", "by", "group", "median_deg", "q75_deg", "whisker_deg", "count",
                  *LANDMARK_COLUMNS],
    "rula": ["backend", "mode", "scene", "trials", "same_max_pct", "same_level_pct", "paper_same_max_pct",
             "paper_same_level_pct"],
    "trials": ["session", "subject", "task", "scene", "backend", "mode", "reference_max", "estimate_max",
               "reference_level", "estimate_level"],
    "risk": ["backend", "mode", "scene", "steps", "coverage_90_pct", "mean_p_reference_level", "mean_set_size"],
    "timing": ["backend", "mode", "runs", "total_wall_s", "median_wall_s", "median_ms_per_step", "real_time_factor"],
    "limits": ["backend", "mode", "steps", "steps_outside_pct", "max_excess_deg", "worst_joint"],
    "timing_runs": ["session", "backend", "mode", "status", "wall_s", "steps", "ms_per_step", "session_s",
                    "real_time_factor"],
    "runs": ["session", "subject", "task", "scene", "backend", "mode", "seed", "status", "error"],
    "findings": ["backend", "finding", "holds", "detail"],
}


def write_report(out: str | Path, results: Sequence[RunResult], *, command: str, settings: dict[str, Any],
                 skipped: Sequence[str] = (), references: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
                 force: bool = False) -> Path:
    """Write the report folder ``out`` (which must not exist, unless ``force``: then it is replaced
    as a whole), all or nothing; returns ``out``.

    ``references``: session key -> (t, q) of its reference, for the posterior-over-time figure."""
    out = Path(out)
    with new_folder(out, force=force) as staging:
        _write_into(staging, results, command, settings, skipped, references or {})
    return out


def _write_into(folder: Path, results: Sequence[RunResult], command: str, settings: dict[str, Any],
                skipped: Sequence[str], references: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    failed = [r for r in results if not r.ok]
    good = _ok(results)
    scene = stats.headline_scene(results)
    tables = {"runs": run_rows(results), "timing_runs": stats.timing_rows(results)}
    if good:
        tables |= {"headline": stats.headline(results), "deviation": stats.deviation_table(results),
                   "rula": stats.rula_table(results), "trials": stats.rula_trials(results),
                   "risk": stats.risk_table(results), "timing": stats.timing_table(results),
                   "limits": stats.limit_table(results), "findings": stats.findings(results)}
    files = {"deviation": "deviation.csv", "rula": "rula_agreement.csv", "trials": "rula_trials.csv",
             "risk": "risk.csv", "timing": "timing.csv", "timing_runs": "timing_runs.csv", "runs": "runs.csv",
             "limits": "limits.csv"}
    for key, name in files.items():
        write_text_atomic(folder / name, _csv(tables.get(key, []), _COLUMNS[key]))

    figures: list[tuple[str, str, str]] = []  # (file, caption, section)

    def figure(name: str, fig: Figure, caption: str, section: str) -> None:
        save_figure(fig, folder / "figures" / name)
        figures.append((f"figures/{name}", caption, section))

    if good:
        figure("deviation_per_task.png", deviation_figure(results, "task", scene),
               f"Deviation from the reference per task and sensor mode ({scene} sessions; boxes: quartiles, "
               "whiskers: Tukey 1.5 IQR, outliers not drawn).", "deviation")
        figure("deviation_per_joint.png", deviation_figure(results, "joint", scene),
               f"Deviation from the reference per joint and sensor mode ({scene} sessions).", "deviation")
        figure("rula_max.png", rula_max_figure(results, scene),
               f"Maximum RULA grand score per subject and task ({scene} sessions).", "rula")
        if {r.spec.session.scene for r in good} == {"clear", "occluded"}:
            figure("occlusion.png", occlusion_figure(results),
                   "Deviation per joint, clear versus occluded sessions (one y scale; the paper's 5 / 10 / 23 deg "
                   "as lines).", "occlusion")
        session = _spread_session(results)
        if session is not None:
            figure("posterior_spread.png", spread_figure(results, session, references.get(session)),
                   f"{session}: posterior mean and one standard deviation of {' and '.join(SPREAD_JOINTS)} for every "
                   "sensor mode and every backend with a posterior sd (smoothers: their marginal sd), first "
                   f"{FIRST_STEPS} steps and whole task.", "spread")
            if any(r.level_probability is not None for r in good if r.spec.session.key == session):
                figure("rula_risk.png", risk_figure(results, session),
                       f"{session}: probability of each RULA action level per step (after the burn-in), "
                       "from Gaussian samples of the posterior.", "risk")

    summary = {
        "command": command, "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "versions": versions(), "settings": settings, "runs": len(results), "failed_runs": len(failed),
        "failed": [{"session": r.spec.session.key, "backend": r.spec.backend, "mode": r.spec.mode, "error": r.error}
                   for r in failed],
        "skipped_sessions_without_reference": list(skipped), "headline_scene": scene,
        "headline": tables.get("headline", []), "findings": tables.get("findings", []),
        "paper": {"deviation_deg": stats.PAPER_DEVIATION_DEG, "rula_same_max_same_level_pct": stats.PAPER_RULA_PCT},
        "files": sorted(files.values()) + [f for f, _, _ in figures],
    }
    write_text_atomic(folder / "summary.json", json.dumps(summary, indent=2, default=_plain) + "\n")
    write_text_atomic(folder / "index.html", _page(tables, figures, summary, failed, skipped))


def _plain(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    raise TypeError(f"cannot write {type(value).__name__} to JSON")


def _page(tables: dict[str, list], figures: list[tuple[str, str, str]], summary: dict[str, Any],
          failed: Sequence[RunResult], skipped: Sequence[str]) -> str:
    def figs(section: str) -> str:
        return "".join(f'<figure><img src="{html.escape(f)}" alt="{html.escape(c)}"><figcaption>{html.escape(c)}'
                       "</figcaption></figure>" for f, c, s in figures if s == section)

    def table(key: str) -> str:
        return _html_table(tables.get(key, []), _COLUMNS[key])

    paper = stats.PAPER_DEVIATION_DEG
    s = summary["settings"]
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>graphpose comparison</title>",
        f"<style>{_CSS}</style></head><body><h1>graphpose comparison</h1>",
        f"<p>Command: <code>{html.escape(summary['command'])}</code><br>Created {summary['created']}; "
        f"{summary['runs']} runs, {summary['failed_runs']} failed.</p>",
        "<h2>Headline</h2>",
        f"<p>Deviation pooled over joints, steps, subjects and tasks, {summary['headline_scene']} sessions, the first "
        f"{100 * s.get('burn_in', 0):.0f} % of each run's steps left out. The paper (real study, robot + OpenPose "
        f"fused): median under {paper['median']:g} deg, 75th percentile {paper['q75']:g} deg, whisker "
        f"{paper['whisker']:g} deg; RULA same maximum / same interpretation in the paper_ columns. Beside the "
        "angles, the 3D landmark error (mm, the estimate's landmarks against the session's reference_keypoints3d.csv, "
        "or the reference posture's landmarks): the elbow's median and maximum, and each landmark's median (Grasp: "
        "the stylus point).</p>",
        "<p>Tasks: " + "; ".join(f"<b>{k}</b>: {html.escape(v)}" for k, v in TASK_DESCRIPTIONS.items()) + ".</p>",
        table("headline"), "<h3>The paper's qualitative findings</h3>", table("findings"),
        "<h2>Deviation from the reference</h2>", figs("deviation"),
        "<p>Per backend, mode, scene (<code>all</code> pools clear and occluded) and group "
        "(<code>deviation.csv</code>):</p>", table("deviation"),
        "<h2>Occlusion</h2>", figs("occlusion") or "<p><em>needs clear and occluded sessions</em></p>",
        "<h2>RULA agreement</h2><p>Share of trials whose maximum RULA grand score equals the reference's "
        "(same max) and whose action level of that maximum does (same interpretation).</p>",
        table("rula"), figs("rula"), "<h3>Per trial</h3>", table("trials"),
        "<h2>Posterior spread over time</h2>", figs("spread") or "<p><em>no backend gave a posterior sd</em></p>",
        "<h2>RULA as a risk distribution</h2>",
        f"<p>For backends with a posterior sd: {s.get('risk_samples', 0)} postures per step drawn from a Gaussian "
        "N(mean, sd<sup>2</sup>) per joint (joints independent: an approximation of the posterior), each scored; "
        "coverage = share of steps whose reference action level is inside the estimate's 90 % set (the most probable "
        "levels whose probabilities reach 0.9).</p>", table("risk"), figs("risk"),
        "<h2>Timing</h2><p>Wall time of the backend's run (parallel runs share the cores), per step, and the "
        "session's duration over the wall time (above 1: faster than real time).</p>", table("timing"),
        "<h3>Per run</h3>", table("timing_runs"),
        "<h2>Joint limits</h2><p>Share of estimated steps with a joint outside its range of motion and the largest "
        "excess: the NLP holds the limits as hard bounds, the factor graphs as a soft hinge.</p>", table("limits"),
        "<h2>Runs</h2>",
        (f"<p class='bad'>{len(failed)} run(s) failed and are left out of every statistic above:</p>"
         if failed else "<p>Every run succeeded.</p>"), table("runs"),
        (f"<p>Sessions without a reference (not compared): {html.escape(', '.join(skipped))}</p>" if skipped else ""),
        "<h2>Settings and versions</h2>",
        f"<pre>{html.escape(json.dumps({'settings': s, 'versions': summary['versions']}, indent=2))}</pre>",
        "</body></html>\n",
    ]
    return "".join(parts)

"""The statistics of a comparison (:mod:`graphpose.app.compare`): its runs reduced to the paper's
figures, each as rows of a table (deviation, RULA agreement, risk, timings, joint limits) and
the headline and findings of the report."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from graphpose.app.compare import RunResult, credible_levels
from graphpose.app.metrics import LANDMARK_COLUMNS, landmark_columns, summarise
from graphpose.ergonomics import action_level
from graphpose.model.joints import JOINTS, limit_excess
from graphpose.model.problem import SENSOR_MODES

PAPER_DEVIATION_DEG = {"median": 5.0, "q75": 10.0, "whisker": 23.0}
"""The paper's deviation figures (robot + OpenPose fused, real study; the median is "under 5")."""
PAPER_RULA_PCT = {"robot": (18.75, 31.25), "camera": (21.88, 40.62), "fused": (75.0, 87.5)}
"""The paper's RULA agreement (same maximum, same interpretation), % of trials, per sensor mode."""

def scored_values(r: RunResult, values: np.ndarray | None, what: str) -> np.ndarray:
    """``values``, a field of the successful run ``r`` (a clear error for a run without it)."""
    if values is None:
        raise ValueError(f"{r.spec.session.key}, {r.spec.backend}, {r.spec.mode}: a successful run without its {what}")
    return values


def _groups(results: Sequence[RunResult]) -> dict[tuple[str, str, str], list[RunResult]]:
    """Successful runs by (backend, mode, scene), scene ``all`` pooling both."""
    out: dict[tuple[str, str, str], list[RunResult]] = {}
    for r in results:
        if r.ok:
            for scene in (r.spec.session.scene, "all"):
                out.setdefault((r.spec.backend, r.spec.mode, scene), []).append(r)
    return out


def deviation_table(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    """Rows backend, mode, scene, by (``all``, ``task`` or ``joint``), group, median, q75,
    whisker (deg) and count, pooling joints, steps, subjects and tasks within each group; the
    ``all`` and ``task`` rows also the 3D landmark errors (mm, :func:`landmark_columns`)."""
    rows = []
    for (b, m, scene), runs in _groups(results).items():
        pooled = np.concatenate([scored_values(r, r.deviation_deg, "deviations") for r in runs])
        parts: list[tuple[str, str, np.ndarray, dict]] = [("all", "all", pooled, landmark_columns(
            [r.landmark_error_m for r in runs]))]
        for task in sorted({r.spec.session.task for r in runs}):
            mine = [r for r in runs if r.spec.session.task == task]
            parts.append(("task", task, np.concatenate([scored_values(r, r.deviation_deg, "deviations") for r in mine]),
                          landmark_columns([r.landmark_error_m for r in mine])))
        parts += [("joint", j.name, pooled[:, j.index], {}) for j in JOINTS]
        for by, group, values, landmarks in parts:
            s = summarise(values)
            rows.append({"backend": b, "mode": m, "scene": scene, "by": by, "group": group, "median_deg": s.median,
                         "q75_deg": s.q75, "whisker_deg": s.whisker, "count": s.count, **landmarks})
    return rows


def rula_agreement(reference_max: Sequence[int], estimate_max: Sequence[int]) -> tuple[float, float]:
    """% of trials whose maximum RULA grand score equals the reference's, and % whose action
    level (interpretation) of the maximum does."""
    ref, est = np.asarray(reference_max, int), np.asarray(estimate_max, int)
    if ref.shape != est.shape or ref.size == 0:
        raise ValueError(f"rula_agreement: {ref.size} reference and {est.size} estimated maxima")
    return float(100 * np.mean(ref == est)), float(100 * np.mean(action_level(ref) == action_level(est)))


def rula_trials(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    """One row per successful run: the task maximum of the reference's and the estimate's RULA."""
    rows = []
    for r in results:
        if r.ok:
            s = r.spec.session
            ref = int(scored_values(r, r.rula_reference, "reference RULA").max())
            est = int(scored_values(r, r.rula_estimate, "estimate's RULA").max())
            rows.append({"session": s.key, "subject": s.subject, "task": s.task, "scene": s.scene,
                         "backend": r.spec.backend, "mode": r.spec.mode, "reference_max": ref, "estimate_max": est,
                         "reference_level": int(action_level(ref)), "estimate_level": int(action_level(est))})
    return rows


def rula_table(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    """The paper's RULA table per backend, mode and scene (% same maximum, % same interpretation)."""
    rows = []
    for (b, m, scene), runs in _groups(results).items():
        reference = [int(scored_values(r, r.rula_reference, "reference RULA").max()) for r in runs]
        estimated = [int(scored_values(r, r.rula_estimate, "estimate's RULA").max()) for r in runs]
        same_max, same_level = rula_agreement(reference, estimated)
        paper = PAPER_RULA_PCT.get(m, (None, None))
        rows.append({"backend": b, "mode": m, "scene": scene, "trials": len(runs), "same_max_pct": same_max,
                     "same_level_pct": same_level, "paper_same_max_pct": paper[0], "paper_same_level_pct": paper[1]})
    return rows


def risk_table(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    """For runs with a posterior: % of steps whose reference action level is in the 90 % set,
    the mean probability given to the reference's level, and the mean size of the set."""
    rows = []
    for (b, m, scene), runs in _groups(results).items():
        runs = [r for r in runs if r.level_probability is not None]
        if not runs:
            continue
        p = np.concatenate([scored_values(r, r.level_probability, "level probabilities") for r in runs])
        ref = np.concatenate([action_level(scored_values(r, r.rula_reference, "reference RULA")) for r in runs]) - 1
        inside = credible_levels(p)
        rows.append({"backend": b, "mode": m, "scene": scene, "steps": len(p),
                     "coverage_90_pct": float(100 * inside[np.arange(len(p)), ref].mean()),
                     "mean_p_reference_level": float(p[np.arange(len(p)), ref].mean()),
                     "mean_set_size": float(inside.sum(axis=1).mean())})
    return rows


def timing_rows(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    """One row per run (failed ones too): wall time, steps, time per step, real-time ratio."""
    rows = []
    for r in results:
        rows.append({"session": r.spec.session.key, "backend": r.spec.backend, "mode": r.spec.mode,
                     "status": "ok" if r.ok else "failed", "wall_s": r.wall_s, "steps": r.steps,
                     "ms_per_step": 1e3 * r.wall_s / r.steps if r.steps else float("nan"),
                     "session_s": r.session_s,
                     "real_time_factor": r.session_s / r.wall_s if r.ok and r.wall_s > 0 else float("nan")})
    return rows


def timing_table(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    """Per backend and mode: runs, total and median wall time per session, median time per
    step, and the session time over the wall time (above 1: faster than real time)."""
    rows = []
    for (b, m, scene), runs in _groups(results).items():
        if scene != "all":
            continue
        wall = np.array([r.wall_s for r in runs])
        rows.append({"backend": b, "mode": m, "runs": len(runs), "total_wall_s": float(wall.sum()),
                     "median_wall_s": float(np.median(wall)),
                     "median_ms_per_step": float(np.median([1e3 * r.wall_s / r.steps for r in runs])),
                     "real_time_factor": float(sum(r.session_s for r in runs) / wall.sum()) if wall.sum() > 0
                     else float("nan")})
    return rows


def limit_table(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    """Per backend and mode: the share of estimated steps with a joint outside its range of
    motion and the largest excess (deg), with its joint: the NLP's hard bounds against the soft
    hinge of the factor graphs and the particle filters' clipping."""
    rows = []
    for (b, m, scene), runs in _groups(results).items():
        if scene != "all":
            continue
        excess = np.rad2deg(np.concatenate([limit_excess(r.q) for r in runs]))
        worst = np.unravel_index(int(np.argmax(excess)), excess.shape)
        rows.append({"backend": b, "mode": m, "steps": len(excess),
                     "steps_outside_pct": 100.0 * float(np.mean(np.any(excess > 0, axis=1))),
                     "max_excess_deg": float(excess.max()),
                     "worst_joint": JOINTS[worst[1]].name if excess.max() > 0 else ""})
    return rows


def headline_scene(results: Sequence[RunResult]) -> str:
    """The scene the headline table reports: ``clear`` when there are clear sessions."""
    return "clear" if any(r.ok and not r.spec.session.occluded for r in results) else "all"


def headline(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    """Per backend and mode (headline scene): the deviation figures and the RULA agreement."""
    scene = headline_scene(results)
    rula = {(r["backend"], r["mode"]): r for r in rula_table(results) if r["scene"] == scene}
    rows = []
    for d in deviation_table(results):
        if d["scene"] == scene and d["by"] == "all":
            a = rula[(d["backend"], d["mode"])]
            rows.append({"backend": d["backend"], "mode": d["mode"], "scene": scene, "trials": a["trials"],
                         "median_deg": d["median_deg"], "q75_deg": d["q75_deg"], "whisker_deg": d["whisker_deg"],
                         "same_max_pct": a["same_max_pct"], "same_level_pct": a["same_level_pct"],
                         "paper_same_max_pct": a["paper_same_max_pct"],
                         "paper_same_level_pct": a["paper_same_level_pct"],
                         **{c: d[c] for c in LANDMARK_COLUMNS}})
    return rows


def findings(results: Sequence[RunResult]) -> list[dict[str, Any]]:
    """The paper's qualitative findings, checked per backend: fused beats robot and camera alone
    (a lower median deviation, and RULA agreements at least as high), and camera-only gains the
    most median deviation under occlusion."""
    scene = headline_scene(results)
    dev = {(d["backend"], d["mode"], d["scene"]): d["median_deg"] for d in deviation_table(results) if d["by"] == "all"}
    rula = {(r["backend"], r["mode"], r["scene"]): r for r in rula_table(results)}
    out = []
    for b in dict.fromkeys(r.spec.backend for r in results if r.ok):
        for alone in ("robot", "camera"):
            if (b, "fused", scene) in dev and (b, alone, scene) in dev:
                f, a = rula[(b, "fused", scene)], rula[(b, alone, scene)]
                holds = (dev[(b, "fused", scene)] < dev[(b, alone, scene)] and f["same_max_pct"] >= a["same_max_pct"]
                         and f["same_level_pct"] >= a["same_level_pct"])
                out.append({"backend": b, "finding": f"fused beats {alone} alone (deviation, RULA agreement)",
                            "holds": bool(holds),
                            "detail": f"median {dev[(b, 'fused', scene)]:.1f} vs {dev[(b, alone, scene)]:.1f} deg; "
                                      f"same max {f['same_max_pct']:.0f} vs {a['same_max_pct']:.0f} %; "
                                      f"same level {f['same_level_pct']:.0f} vs {a['same_level_pct']:.0f} %"})
        gain = {m: dev[(b, m, "occluded")] - dev[(b, m, "clear")] for m in SENSOR_MODES
                if (b, m, "occluded") in dev and (b, m, "clear") in dev}
        if "camera" in gain and len(gain) > 1:
            out.append({"backend": b, "finding": "camera-only is hurt most by occlusion",
                        "holds": bool(max(gain, key=lambda mode: gain[mode]) == "camera"),
                        "detail": "; ".join(f"{m} {g:+.1f} deg" for m, g in gain.items())})
    return out

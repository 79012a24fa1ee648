"""compare's figures and landmark columns, on hand-made runs: one y scale per figure, joint
names, task descriptions, the paper's lines, legends outside the data, the risk axis."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from graphpose.app import compare as cmp
from graphpose.app import report
from graphpose.app import statistics as stats
from graphpose.app.metrics import landmark_columns
from graphpose.model.joints import JOINTS
from graphpose.sim.tasks import TASK_DESCRIPTIONS

CLEAR = {t: cmp.SessionEntry(Path("x"), f"clear/S01_{t}", "S01", t, False) for t in "ab"}
OCCLUDED = cmp.SessionEntry(Path("y"), "occluded/S01_a", "S01", "a", True)


def _run(backend, mode, session, scale, elbow_mm=None):
    rng = np.random.default_rng(len(backend) + len(mode))
    T = 12
    deviation = scale * rng.random((T, 10))
    errors = None if elbow_mm is None else {"RElbow": np.full(T, elbow_mm / 1e3), "Neck": np.full(T, 0.002)}
    probability = np.tile([0.1, 0.6, 0.2, 0.1], (T, 1))
    return cmp.RunResult(cmp.RunSpec(session, backend, mode, 1), None, np.arange(T) / 30.0, np.zeros((T, 10)),
                         np.zeros((T, 10)), np.full((T, 10), 0.05), np.ones(T, bool), deviation, np.full(T, 3),
                         np.full(T, 4), probability, wall_s=0.5, session_s=T / 30.0, landmark_error_m=errors)


@pytest.fixture(scope="module")
def runs():
    out = []
    for backend, scale in (("pf", 150.0), ("smoother", 20.0)):        # very different spreads
        for mode in ("robot", "fused"):
            for session in (*CLEAR.values(), OCCLUDED):
                out.append(_run(backend, mode, session, scale, elbow_mm=10.0 if mode == "fused" else 40.0))
    return out


def _draw(figure):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(figure).draw()
    return figure


def test_deviation_panels_share_one_scale_with_the_papers_lines_and_task_descriptions(runs):
    for by in ("task", "joint"):
        figure = _draw(report.deviation_figure(runs, by, "clear"))
        axes = figure.axes
        assert len(axes) == 2 and axes[0].get_ylim() == axes[1].get_ylim()
        assert axes[0].get_ylim()[1] >= 150 * 0.9            # the pf panel's data fits the shared scale
        for ax in axes:
            assert ax.get_ylabel() == "|deviation| (deg)"
            levels = sorted(np.asarray(line.get_ydata())[0] for line in ax.get_lines()
                            if str(line.get_label()).startswith("paper"))
            assert levels == [5.0, 10.0, 23.0]
            ticks = [t.get_text() for t in ax.get_xticklabels()]
            if by == "task":
                assert ticks == [report.task_label(t) for t in "ab"]
                assert TASK_DESCRIPTIONS["a"].split()[0] in ticks[0]
            else:
                assert ticks == [j.name.replace("_", " ") for j in JOINTS]
                assert not any(t.startswith("q") and t[1:].isdigit() for t in ticks)
            legend = ax.get_legend()
            assert legend is not None
            assert legend.get_window_extent().x0 >= ax.get_window_extent().x1 - 1     # beside the data
        assert axes[-1].get_xlabel() in ("task", "joint")


def test_occlusion_figure_uses_joint_names_and_one_scale(runs):
    figure = _draw(report.occlusion_figure(runs))
    limits = {ax.get_ylim() for ax in figure.axes}
    assert len(figure.axes) == 4 and len(limits) == 1
    assert [t.get_text() for t in figure.axes[0].get_xticklabels()] == [j.name.replace("_", " ") for j in JOINTS]
    for ax in figure.axes:
        legend = ax.get_legend()
        if legend is not None:
            assert legend.get_window_extent().x0 >= ax.get_window_extent().x1 - 1


def test_rula_max_figure_names_the_tasks_and_keeps_legends_outside(runs):
    figure = _draw(report.rula_max_figure(runs, "clear"))
    assert TASK_DESCRIPTIONS["b"][:20] in figure.get_supxlabel().replace("\n", " ")
    for ax in figure.axes:
        assert "RULA" in ax.get_ylabel()
        legend = ax.get_legend()
        assert legend is not None
        assert legend.get_window_extent().x0 >= ax.get_window_extent().x1 - 1


def test_risk_reference_level_is_drawn_where_its_tick_says(runs):
    figure = _draw(report.risk_figure(runs, "clear/S01_a"))
    twins = [ax for ax in figure.axes if ax.get_ylabel() == "reference level"]
    assert twins
    for ax in twins:
        ticks = {t.get_text(): v for t, v in zip(ax.get_yticklabels(), ax.get_yticks())}
        dots = np.asarray(ax.get_lines()[0].get_ydata())
        assert set(np.round(dots, 9)) == {round(ticks["2"], 9)}     # the reference level 2 sits on tick "2"
        assert ax.get_ylim() == (0.0, 1.0)
    legends = [legend for legend in (ax.get_legend() for ax in twins) if legend is not None]
    assert legends
    legend = legends[0]
    assert legend.get_window_extent().x0 >= twins[0].get_window_extent().x1 - 1


def test_landmark_columns_pool_the_runs_and_appear_in_the_tables(runs):
    columns = landmark_columns([{"RElbow": np.array([0.01, 0.03, np.nan])}, {"RElbow": np.array([0.02])}, None])
    assert columns["elbow_median_mm"] == pytest.approx(20.0) and columns["elbow_max_mm"] == pytest.approx(30.0)
    assert columns["RElbow_median_mm"] == pytest.approx(20.0) and np.isnan(columns["Grasp_median_mm"])
    head = {(h["backend"], h["mode"]): h for h in stats.headline(runs)}
    assert head[("pf", "fused")]["elbow_median_mm"] == pytest.approx(10.0)
    assert head[("pf", "robot")]["elbow_max_mm"] == pytest.approx(40.0)
    assert head[("pf", "robot")]["Neck_median_mm"] == pytest.approx(2.0)
    rows = [r for r in stats.deviation_table(runs) if r["by"] == "task" and r["mode"] == "fused"]
    assert rows and all(r["elbow_median_mm"] == pytest.approx(10.0) for r in rows)

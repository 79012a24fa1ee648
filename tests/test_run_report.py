"""graphpose report: one run's figures, checked by content, on the bundled real Pose2Sim detections
(no reference posture) and on a simulated session (with one)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg

from graphpose.app.cli.main import main
from graphpose.app.run_report import find_footage, load_run, report_figures
from graphpose.io.camera_file import read_camera
from session_cases import OPENPOSE, POSE2SIM_MIDHIP_WORLD, real_session

POSE2SIM = OPENPOSE / "pose2sim_balancing_body25b"


@pytest.fixture(scope="module")
def real_run(tmp_path_factory):
    """The Pose2Sim demo's real detections and camera as a session, a stand-in video of its size
    (the real video is not bundled), and a camera-only estimate with --report."""
    import cv2

    root = tmp_path_factory.mktemp("real")
    camera = read_camera(POSE2SIM / "cam01_opencv.yml")
    assert camera.image_size is not None
    folder = real_session(root / "p2s", POSE2SIM / "cam01_json", "BODY_25B", camera.image_size, 60.0, camera=camera,
                          chair_world=POSE2SIM_MIDHIP_WORLD)
    width, height = camera.image_size
    writer = cv2.VideoWriter(str(folder / "cam01.mp4"), cv2.VideoWriter.fourcc(*"mp4v"), 60.0, (width, height))
    for frame in range(100):
        writer.write(np.full((height, width, 3), 40 + frame, np.uint8))
    writer.release()
    out = root / "run"
    assert main(["estimate", str(folder), "--sensors", "camera", "--particles", "60", "--out", str(out),
                 "--report"]) == 0
    return out


def _draw(figure):
    FigureCanvasAgg(figure).draw()
    return figure


def _overlaps(a, b) -> bool:
    return a.x0 < b.x1 - 1 and b.x0 < a.x1 - 1 and a.y0 < b.y1 - 1 and b.y0 < a.y1 - 1


def _legends_clear_of_data(figure) -> bool:
    legends = list(figure.legends) + [ax.get_legend() for ax in figure.axes if ax.get_legend() is not None]
    renderer = figure.canvas.get_renderer()
    return bool(legends) and all(not _overlaps(legend.get_window_extent(renderer), ax.get_window_extent(renderer))
                                 for legend in legends for ax in figure.axes if ax.axison)


def _labelled_with_units(ax) -> bool:
    return "(" in ax.get_ylabel() and ")" in ax.get_ylabel()


def test_a_run_without_a_reference_gets_every_figure(real_run):
    names = {p.name for p in real_run.iterdir()}
    assert {"report.html", "report_joints.png", "report_rula.png", "report_keypoints.png",
            "report_frames.png"} <= names
    run = load_run(real_run)
    assert run.session.reference is None
    figures = {name: _draw(f) for name, f in report_figures(run).items()}
    assert set(figures) == {"report_joints.png", "report_rula.png", "report_keypoints.png", "report_frames.png"}
    for name, figure in figures.items():
        assert _legends_clear_of_data(figure), name
    joints = figures["report_joints.png"].axes
    assert len(joints) == 10 and all(ax.get_ylabel().endswith("(deg)") for ax in joints)
    assert {ax.get_xlabel() for ax in joints[-2:]} == {"t (s)"}
    labels = {t.get_text() for t in figures["report_joints.png"].legends[0].get_texts()}
    assert labels == {"estimate", "estimate +- 2 sd"}                  # no reference to draw
    rula = figures["report_rula.png"].axes[0]
    assert rula.get_ylabel() == "RULA grand score (1-7)" and rula.get_xlabel() == "t (s)"
    assert len(figures["report_rula.png"].legends[0].get_texts()) == 4      # the four action levels
    residual, coverage = figures["report_keypoints.png"].axes
    assert residual.get_ylabel() == "reprojection residual (px)" and coverage.get_xlabel() == "t (s)"
    assert [t.get_text() for t in coverage.get_yticklabels()] == list(run.session.keypoints.landmarks)
    assert all(_labelled_with_units(ax) for ax in [*joints, rula, residual])
    sheet = figures["report_frames.png"]
    assert len(sheet.axes) == 6 and all(ax.images for ax in sheet.axes)
    assert sheet.axes[0].get_title().startswith("frame 0, t = 0.00 s")


def test_the_page_shows_the_figures_and_the_runs_figures(real_run):
    page = (real_run / "report.html").read_text(encoding="utf-8")
    for name in ("report_joints.png", "report_rula.png", "report_keypoints.png", "report_frames.png"):
        assert f'src="{name}"' in page
    assert "reprojection residual, median (px)" in page and "http" not in page
    assert "deviation from the reference" not in page


def test_the_reprojection_residual_is_the_detections_against_the_projected_landmarks(real_run):
    from graphpose.app.run_report import reprojection

    run = load_run(real_run)
    t, residual, uv = reprojection(run)
    k = run.session.keypoints
    np.testing.assert_allclose(t, k.t)       # a camera-only estimate: one step per frame
    j = k.landmarks.index("RElbow")
    expected = np.linalg.norm(k.pixels[:, j] - uv[:, j], axis=-1)
    seen = k.confidence[:, j] > 0
    np.testing.assert_allclose(residual[seen, j], expected[seen])
    assert np.all(np.isnan(residual[~seen, j]))


@pytest.fixture(scope="module")
def simulated_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("sim")
    assert main(["simulate", str(root / "S01_c"), "--task", "c", "--subject", "1", "--seed", "2",
                 "--duration", "1.5"]) == 0
    out = root / "run"
    assert main(["estimate", str(root / "S01_c"), "--particles", "60", "--out", str(out), "--rula"]) == 0
    return root / "S01_c", out


def test_graphpose_report_on_a_simulated_run_draws_the_reference_and_reads_rula_csv(simulated_run, capsys):
    session, out = simulated_run
    assert main(["report", str(out)]) == 0
    assert "report.html" in capsys.readouterr().out
    assert find_footage(session) is None and not (out / "report_frames.png").exists()
    run = load_run(out)
    figures = report_figures(run)
    labels = {t.get_text() for t in _draw(figures["report_joints.png"]).legends[0].get_texts()}
    assert labels == {"estimate", "estimate +- 2 sd", "reference"}
    assert run.rula_source == "rula.csv"
    scored = np.loadtxt(out / "rula.csv", delimiter=",", skiprows=1, ndmin=2)
    header = (out / "rula.csv").read_text().splitlines()[0].split(",")
    np.testing.assert_array_equal(run.rula_final, scored[:, header.index("final")])
    page = (out / "report.html").read_text(encoding="utf-8")
    assert "deviation from the reference (deg)" in page


def test_without_rula_csv_the_score_is_computed_and_said_so(simulated_run, tmp_path):
    _, out = simulated_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    (copy / "rula.csv").unlink()
    run = load_run(copy)
    assert run.rula_source.startswith("scored now")
    assert len(run.rula_final) == len(run.posture.t) and set(np.unique(run.rula_level)) <= {1, 2, 3, 4}


def test_bad_run_folders_are_clear_errors(simulated_run, tmp_path, capsys):
    session, out = simulated_run
    assert main(["report", str(tmp_path)]) == 2
    assert f"{tmp_path / 'summary.json'}: missing; expected the output folder of graphpose estimate" in \
        capsys.readouterr().err
    copy = tmp_path / "moved"
    shutil.copytree(out, copy)
    summary = json.loads((copy / "summary.json").read_text())
    summary["session"] = str(tmp_path / "gone")
    (copy / "summary.json").write_text(json.dumps(summary))
    assert main(["report", str(copy)]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path / 'gone'}: no session folder there" in err and "pass --session" in err
    assert main(["report", str(copy), "--session", str(session)]) == 0
    (copy / "keypoints3d.csv").write_text("t,x\n0,1\n")
    assert main(["report", str(copy), "--session", str(session)]) == 2
    assert "keypoints3d.csv:1: expected the header t,MidHip_x_m" in capsys.readouterr().err

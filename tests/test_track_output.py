"""graphpose track --out and --jsonl: estimate's files, row by row, kept by a killed replay."""

from __future__ import annotations

import json
import signal
import time

import numpy as np
import pytest

from conftest import cli_process
from graphpose.app.cli.main import main
from graphpose.io.estimate_files import TABLES
from graphpose.io.posture_file import read_posture_file
from graphpose.model.joints import JOINTS
from graphpose.model.kinematics import LANDMARKS


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("trk") / "S02_a"
    assert main(["simulate", str(out), "--task", "a", "--subject", "2", "--seed", "7", "--duration", "2"]) == 0
    return out


def test_track_out_writes_the_files_of_estimate(folder, tmp_path, capsys):
    out, est = tmp_path / "track", tmp_path / "estimate"
    assert main(["track", str(folder), "--particles", "60", "--out", str(out)]) == 0
    assert main(["estimate", str(folder), "--particles", "60", "--out", str(est)]) == 0
    capsys.readouterr()
    assert {p.name for p in out.iterdir()} == {p.name for p in est.iterdir()}
    for name in ("posture.csv", "keypoints3d.csv"):
        assert (out / name).read_text().splitlines()[0] == (est / name).read_text().splitlines()[0]
    posture = read_posture_file(out / "posture.csv")
    frames = np.loadtxt(folder / "frames.csv", delimiter=",", skiprows=1, ndmin=2)
    assert len(posture.t) == len(frames)                     # one row per camera frame
    assert posture.q_std is not None and np.all(posture.q_std >= 0)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is True and summary["interrupted"] is False and summary["steps"] == len(posture.t)
    assert summary["command"] == "graphpose track" and summary["backend"] == "pf"
    assert set(summary["files_sha256"]) == set(TABLES)
    points = np.loadtxt(out / "keypoints3d.csv", delimiter=",", skiprows=1)
    assert points.shape == (len(posture.t), 1 + 3 * len(LANDMARKS))
    assert main(["rula", str(out / "posture.csv"), "--out", str(tmp_path / "rula")]) == 0      # the chain holds
    assert (tmp_path / "rula" / "rula_scores.csv").is_file()


def test_a_refused_output_folder_is_an_error_before_the_replay(folder, tmp_path, capsys):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x.txt").write_text("keep")
    assert main(["track", str(folder), "--out", str(tmp_path / "full")]) == 2
    assert "exists and is not empty" in capsys.readouterr().err
    assert (tmp_path / "full" / "x.txt").read_text() == "keep"
    assert main(["track", str(folder), "--particles", "30", "--out", str(tmp_path / "full"), "--force"]) == 0
    assert not (tmp_path / "full" / "x.txt").exists() and (tmp_path / "full" / "posture.csv").is_file()


def test_jsonl_streams_one_estimate_per_camera_frame(folder, capsys):
    assert main(["track", str(folder), "--backend", "fixed-lag", "--lag", "0.5", "--jsonl"]) == 0
    captured = capsys.readouterr()
    lines = [json.loads(line) for line in captured.out.splitlines()]
    frames = np.loadtxt(folder / "frames.csv", delimiter=",", skiprows=1, ndmin=2)
    assert len(lines) == len(frames)
    first, last = lines[0], lines[-1]
    assert set(first["q_deg"]) == {j.name for j in JOINTS} and set(first["landmarks_m"]) == set(LANDMARKS)
    assert first["smoothing"] is False and last["smoothing"] is True       # the warm-up, then the smoother
    assert last["t_lag"] <= last["t"] - 0.5 + 1e-9 and set(last["q_lag_deg"]) == {j.name for j in JOINTS}
    assert all(b["t"] > a["t"] for a, b in zip(lines, lines[1:]))
    assert captured.err.splitlines()[-1].startswith("replayed")


def test_a_killed_replay_keeps_the_steps_it_had(folder, tmp_path):
    out = tmp_path / "live"
    process = cli_process("track", str(folder), "--realtime", "--particles", "30", "--out", str(out), "--jsonl")
    assert process.stdout is not None
    for _ in range(5):                       # five camera frames estimated (and flushed)
        process.stdout.readline()
    process.send_signal(signal.SIGKILL)
    process.communicate(timeout=60)
    rows = (out / "posture.csv").read_text().splitlines()
    assert len(rows) >= 6 and all(len(r.split(",")) == 21 for r in rows[1:])
    posture = read_posture_file(out / "posture.csv")
    assert len(posture.t) >= 5 and np.all(np.diff(posture.t) > 0)
    assert len((out / "keypoints3d.csv").read_text().splitlines()) >= 6
    assert json.loads((out / "summary.json").read_text())["complete"] is False
    assert not (out / "posture.mot").exists()       # the OpenSim files are written at the end
    assert main(["track", str(folder), "--particles", "30", "--out", str(tmp_path / "whole"), "--jsonl"]) == 0
    whole = (tmp_path / "whole" / "posture.csv").read_text().splitlines()
    assert rows == whole[:len(rows)]                # the streamed rows are the final file's, to the byte


def test_an_interrupted_replay_writes_the_complete_set_of_its_steps(folder, tmp_path):
    out = tmp_path / "stopped"
    process = cli_process("track", str(folder), "--realtime", "--particles", "30", "--out", str(out), "--jsonl")
    assert process.stdout is not None
    for _ in range(3):
        process.stdout.readline()
    time.sleep(0.2)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    assert process.returncode == 130 and err.strip().splitlines() == [
        f"graphpose track: the estimates until then are in {out}/ (summary.json: interrupted)",
        "graphpose track: interrupted"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is True and summary["interrupted"] is True
    assert summary["steps"] == len(read_posture_file(out / "posture.csv").t) >= 3
    assert (out / "posture.mot").is_file() and (out / "model.osim").is_file()


def test_realtime_paces_the_replay_after_a_slow_first_update(folder, monkeypatch, capsys):
    # a fake clock: it moves only when the replay sleeps, and by 10 s in the filter's first robot
    # update (a kernel compiled on first use); --realtime must still pace the rest of the replay
    import solvers.pf.filter as pf_filter
    from graphpose.io.session_folder import read_session

    clock, slept = [0.0], []
    first_update = pf_filter.ParticleFilter.update_robot

    def slow_first(self, *args, **kwargs):
        if not hasattr(slow_first, "done"):
            slow_first.done = True
            clock[0] += 10.0
        return first_update(self, *args, **kwargs)

    def sleep(seconds):
        slept.append(seconds)
        clock[0] += seconds

    monkeypatch.setattr(pf_filter.ParticleFilter, "update_robot", slow_first)
    monkeypatch.setattr(time, "perf_counter", lambda: clock[0])
    monkeypatch.setattr(time, "sleep", sleep)
    assert main(["track", str(folder), "--realtime", "--particles", "30", "--jsonl"]) == 0
    capsys.readouterr()
    session = read_session(folder)
    events = np.sort(np.concatenate([session.robot.t, session.keypoints.t]))
    # paced from the slow update on: the replay waits out the session's remaining time (without
    # the later start it would have slept only once its clock caught up, here never)
    assert sum(slept) == pytest.approx(events[-1] - session.robot.t[0], abs=1e-6)

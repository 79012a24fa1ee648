"""The numbered examples run end to end on a tiny simulated session (a smoke test)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from graphpose.app.cli.main import main

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ex") / "S01_a"
    assert main(["simulate", str(out), "--task", "a", "--subject", "1", "--seed", "2", "--duration", "1.0",
                 "--robot-rate", "60"]) == 0
    return out


def _run(script: str, *args: str) -> str:
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, str(ROOT / "examples" / script), *args], capture_output=True, text=True,
                          env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_offline_smoothing(session, tmp_path):
    printed = _run("01_offline_smoothing.py", str(session), "--out", str(tmp_path / "est"), "--particles", "30")
    assert (tmp_path / "est" / "posture.csv").is_file() and "deviation from the reference" in printed


def test_online_filtering(session):
    printed = _run("02_online_filtering.py", str(session), "--particles", "30", "--every", "0.2")
    assert "elbow" in printed and "observations in" in printed


def test_compare(session):
    printed = _run("03_compare.py", str(session), "--backends", "pf", "--particles", "30")
    rows = [line.split() for line in printed.splitlines() if line.startswith("S01_a")]
    assert sorted(row[2] for row in rows) == ["camera", "fused", "robot"]
    assert all(row[1] == "pf" and 0.0 <= float(row[3]) <= float(row[4]) <= float(row[5]) for row in rows)


def test_subject_calibration(session):
    printed = _run("04_subject_calibration.py", str(session), "--camera")
    assert "upper_arm" in printed and "camera correction" in printed and "lengths estimated" in printed


def test_online_smoothing(session):
    printed = _run("05_online_smoothing.py", str(session), "--lag", "0.3", "--every", "0.2")
    assert "at t" in printed and "smoothing" in printed and "observations in" in printed
    assert "keypoint offsets (u, v), mm at the subject" in printed

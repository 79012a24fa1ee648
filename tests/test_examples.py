"""The numbered examples run end to end on a tiny simulated session (a smoke test)."""

from __future__ import annotations

import json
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


def test_compare(session, tmp_path):
    printed = _run("03_compare.py", str(session), "--out", str(tmp_path / "rep"), "--backends", "pf",
                   "--particles", "30", "--workers", "1")
    assert "fused" in printed and (tmp_path / "rep" / "index.html").is_file()
    assert json.loads((tmp_path / "rep" / "summary.json").read_text())["runs"] == 3


def test_subject_calibration(session):
    printed = _run("04_subject_calibration.py", str(session), "--camera")
    assert "upper_arm" in printed and "camera correction" in printed and "lengths estimated" in printed


def test_online_smoothing(session):
    printed = _run("05_online_smoothing.py", str(session), "--lag", "0.3", "--every", "0.2")
    assert "at t" in printed and "smoothing" in printed and "observations in" in printed
    assert "keypoint offsets (u, v), mm at the subject" in printed

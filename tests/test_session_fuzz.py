"""Session folders' fuzzing: truncated files, random bytes, reordered lines, huge and odd values
and empty files in every file a session loader reads."""

from __future__ import annotations

import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from graphpose.app.cli.check import inspect_session
from graphpose.io.session_folder import SessionWarning, read_session, write_session
from session_cases import json_file_name, make_session

# Fuzzing: every failure is the documented ValueError naming the file, never another exception;
# whatever loads is finite where an estimator will read it.

FUZZ = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def small_folder(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("small") / "session"
    write_session(folder, make_session(n_frames=8))
    return folder


def _load_or_located_error(folder: Path, name: str) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        try:
            session = read_session(folder)
        except ValueError as exc:
            assert name in str(exc) or (name.startswith("keypoints") and "keypoint" in str(exc)), str(exc)
            return
    assert all(issubclass(w.category, SessionWarning) for w in caught), [str(w.message) for w in caught]
    k, r = session.keypoints, session.robot
    assert np.all(np.isfinite(k.t)) and np.all(np.diff(k.t) > 0)
    found = k.confidence > 0
    assert np.all(np.isfinite(k.pixels[found])) and np.all(np.isnan(k.pixels[~found]))
    assert np.all((k.confidence >= 0) & (k.confidence <= 1))
    for a in (r.t, r.position, r.rotation, r.linear_velocity, r.angular_velocity):
        assert np.all(np.isfinite(a))
    assert np.all(np.diff(r.t) > 0)
    assert np.all(np.linalg.norm(r.angular_velocity, axis=1) <= 1e6)
    if session.reference is not None:
        assert np.all(np.isfinite(session.reference.q))


def _fuzz_file(small_folder: Path, name: str, mutate) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "s"
        shutil.copytree(small_folder, folder)
        path = folder / name
        path.write_bytes(mutate(path.read_bytes()))
        _load_or_located_error(folder, name if not name.startswith("keypoints/") else "keypoints")
        report = inspect_session(folder)  # graphpose check never fails otherwise either
        assert isinstance(report["errors"], list)


FUZZED_FILES = ["frames.csv", "robot.csv", "session.toml", "reference.csv", json_file_name(3), "camera.yml"]
HUGE = [b"1e308", b"-1e308", b"4503599627370495", b"1e400", b"nan", b"inf", b"9" * 400, b"1e-400", b"-0", b"0x10", b""]


@FUZZ
@given(st.sampled_from(FUZZED_FILES), st.floats(0, 1))
def test_fuzz_truncated_files(small_folder, name, fraction):
    _fuzz_file(small_folder, name, lambda data: data[:int(len(data) * fraction)])


@FUZZ
@given(st.sampled_from(FUZZED_FILES), st.lists(st.tuples(st.floats(0, 1), st.integers(0, 255)), min_size=1, max_size=4))
def test_fuzz_random_bytes_in_files(small_folder, name, changes):
    def mutate(data: bytes) -> bytes:
        mutated = bytearray(data)
        for where, value in changes:
            mutated[min(int(where * len(mutated)), len(mutated) - 1)] = value
        return bytes(mutated)
    _fuzz_file(small_folder, name, mutate)


@FUZZ
@given(st.sampled_from(FUZZED_FILES), st.randoms(use_true_random=False))
def test_fuzz_reordered_lines(small_folder, name, random):
    def mutate(data: bytes) -> bytes:
        lines = data.split(b"\n")
        random.shuffle(lines)
        return b"\n".join(lines)
    _fuzz_file(small_folder, name, mutate)


@FUZZ
@given(st.sampled_from(FUZZED_FILES[:4]), st.floats(0, 1), st.sampled_from(HUGE))
def test_fuzz_huge_and_odd_values(small_folder, name, where, value):
    def mutate(data: bytes) -> bytes:
        lines = data.split(b"\n")
        i = 1 + min(int(where * (len(lines) - 2)), len(lines) - 3)
        fields = lines[i].split(b",") if b"," in lines[i] else lines[i].split(b"= ")
        j = min(int(where * 7919) % len(fields), len(fields) - 1)
        fields[j] = value
        lines[i] = (b"," if b"," in lines[i] else b"= ").join(fields)
        return b"\n".join(lines)
    _fuzz_file(small_folder, name, mutate)


@FUZZ
@given(st.sampled_from(FUZZED_FILES))
def test_fuzz_empty_files(small_folder, name):
    _fuzz_file(small_folder, name, lambda data: b"")

"""Circle point analysis: the fits against known spheres and circles, and psi from simulated routines.

Measured on this suite's simulated subjects (default routines: robot noise as the simulator,
held joints drifting 1 deg s.d., a personal trunk lean of up to 3 deg), errors of CPA against
Drillis & Contini's stature scaling; ``test_lengths_of_simulated_subjects_within_1_cm`` prints
its own table (``pytest -s``).
"""

from __future__ import annotations

import json
import math
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest

from graphpose.app.cli.main import main
from graphpose.calibrate.cpa import (
    estimate_segments,
    fit_circle,
    fit_routine,
    fit_sphere,
)
from graphpose.calibrate.cpa_files import read_cpa_dir, recordings_of, write_lengths_to_session
from graphpose.calibrate.cpa_routines import ROUTINE_NAMES, routine_by_name
from graphpose.io.session_folder import read_session_toml
from graphpose.model.geometry import Transform, rotation_from_rotvec
from graphpose.model.kinematics import SEGMENTS, SegmentLengths
from graphpose.sim.cpa import RoutineSettings, simulate_routines

CHI2_4_95 = 9.487729036781154
"""95 % point of chi-square with 4 degrees of freedom."""
SUBJECTS = (1, 2, 3, 4)
SEED = 7


def _cap(rng, centre, radius, n, half_angle_deg):
    """Points on a spherical cap about +z: uniform in area."""
    cos_max = math.cos(math.radians(half_angle_deg))
    z = rng.uniform(cos_max, 1.0, n)
    phi = rng.uniform(0.0, 2 * np.pi, n)
    s = np.sqrt(1 - z * z)
    return centre + radius * np.column_stack([s * np.cos(phi), s * np.sin(phi), z])


def _arc(rng, centre, normal, radius, n, arc_deg):
    normal = normal / np.linalg.norm(normal)
    e1 = np.cross(normal, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    a = np.radians(rng.uniform(-arc_deg / 2, arc_deg / 2, n))
    return centre + radius * (np.cos(a)[:, None] * e1 + np.sin(a)[:, None] * e2)


CENTRE = np.array([0.31, -0.22, 0.84])
NORMAL = np.array([0.2, -0.3, 0.93])


def test_fits_recover_exact_spheres_and_circles_without_noise(rng):
    sphere = fit_sphere(_cap(rng, CENTRE, 0.09, 400, 35.0))
    np.testing.assert_allclose(sphere.centre, CENTRE, atol=1e-12)
    assert sphere.radius == pytest.approx(0.09, abs=1e-12)
    assert sphere.inliers.all() and sphere.rms < 1e-12
    circle = fit_circle(_arc(rng, CENTRE, NORMAL, 0.34, 400, 80.0))
    np.testing.assert_allclose(circle.centre, CENTRE, atol=1e-12)
    assert abs(circle.normal @ NORMAL / np.linalg.norm(NORMAL)) == pytest.approx(1.0, abs=1e-12)
    assert circle.radius == pytest.approx(0.34, abs=1e-12)
    assert circle.range_deg[0] == pytest.approx(76.0, abs=2.0)      # 95 % of an 80 deg arc


def test_drifting_centre_fit_is_exact_for_a_moving_joint(rng):
    t = np.linspace(0.0, 12.0, 2400)
    path = CENTRE + 0.015 * np.column_stack([np.sin(0.4 * t), np.cos(0.3 * t), np.sin(0.2 * t + 1)])
    u = np.column_stack([np.sin(0.5 * np.sin(5.0 * t)), np.sin(0.3 * np.sin(3.4 * t)), np.ones_like(t)])
    points = path + 0.09 * u / np.linalg.norm(u, axis=1)[:, None]
    fixed = fit_sphere(points)
    drifting = fit_sphere(points, t=t, knot_s=1.0)
    assert abs(fixed.radius - 0.09) > 0.003            # a 1.5 cm drift ruins the fixed-centre fit ...
    assert drifting.radius == pytest.approx(0.09, abs=2e-5)       # ... not the drifting one
    assert np.abs(drifting.centre_path - path).max() < 1e-3


@pytest.mark.parametrize("kind", ["sphere", "circle"])
def test_reported_covariance_matches_monte_carlo(kind, rng):
    """95 % of the Mahalanobis distances of (centre, radius) fall inside the chi-square(4) bound,
    and every coordinate's standardised error has unit spread."""
    sd = 1e-3
    if kind == "sphere":
        clean, fit, truth = _cap(rng, CENTRE, 0.09, 500, 40.0), fit_sphere, np.append(CENTRE, 0.09)
    else:
        clean, fit, truth = _arc(rng, CENTRE, NORMAL, 0.34, 500, 80.0), fit_circle, np.append(CENTRE, 0.34)
    d2, z = [], []
    for _ in range(200):
        result = fit(clean + rng.normal(0.0, sd, clean.shape), rng=rng)
        error = np.append(result.centre, result.radius) - truth
        cov = result.covariance if kind == "sphere" else result.covariance[np.ix_([0, 1, 2, 6], [0, 1, 2, 6])]
        d2.append(error @ np.linalg.solve(cov, error))
        z.append(error / np.sqrt(np.diag(cov)))
    coverage = np.mean(np.array(d2) <= CHI2_4_95)
    assert 0.91 <= coverage <= 0.99, coverage
    np.testing.assert_allclose(np.std(z, axis=0), 1.0, atol=0.15)


@pytest.mark.parametrize("kind", ["sphere", "circle"])
def test_fit_survives_ten_percent_gross_outliers(kind, rng):
    if kind == "sphere":
        clean, fit = _cap(rng, CENTRE, 0.09, 1000, 35.0), fit_sphere
    else:
        clean, fit = _arc(rng, CENTRE, NORMAL, 0.34, 1000, 80.0), fit_circle
    points = clean + rng.normal(0.0, 2e-4, clean.shape)
    bad = rng.random(len(points)) < 0.10
    points[bad] += rng.normal(0.0, 0.1, (int(bad.sum()), 3))
    result = fit(points)
    assert np.linalg.norm(result.centre - CENTRE) < 1e-3
    assert result.radius == pytest.approx(0.09 if kind == "sphere" else 0.34, abs=5e-4)
    assert np.mean(result.inliers[bad]) < 0.05 and np.mean(result.inliers[~bad]) > 0.98


def test_a_sphere_through_coplanar_points_is_refused(rng):
    flat = np.column_stack([rng.uniform(-0.1, 0.1, (200, 2)), np.zeros(200)])
    with pytest.raises(ValueError, match="no sphere|plane"):
        fit_sphere(flat, name="flat points")


# Simulated routines.


@pytest.fixture(scope="module")
def estimates():
    out = {}
    for number in SUBJECTS:
        sim = simulate_routines(number, SEED)
        out[number] = (sim, estimate_segments(recordings_of(sim.sessions)))
    return out


def test_lengths_of_simulated_subjects_within_1_cm(estimates):
    """With noise, drift of the held joints and a personal trunk lean; CPA also beats stature
    scaling on every segment (as the earlier work found)."""
    cpa_errors, stature_errors = [], []
    for sim, estimate in estimates.values():
        truth = sim.subject.lengths.as_array()
        cpa_errors.append(estimate.lengths.as_array() - truth)
        stature_errors.append(estimate.stature_lengths.as_array() - truth)
        assert estimate.subject_name == sim.subject.name and estimate.checks == ()
    cpa_errors, stature_errors = 1000 * np.array(cpa_errors), 1000 * np.array(stature_errors)
    rms_cpa, rms_stature = np.sqrt(np.mean(cpa_errors**2, 0)), np.sqrt(np.mean(stature_errors**2, 0))
    print("\nsegment     CPA max |err| mm  CPA RMS mm  stature RMS mm")
    for k, name in enumerate(SEGMENTS):
        print(f"{name:<10} {np.abs(cpa_errors[:, k]).max():15.2f} {rms_cpa[k]:11.2f} {rms_stature[k]:15.2f}")
    assert np.abs(cpa_errors).max() < 10.0
    assert np.all(rms_cpa < rms_stature)


def test_reported_sd_is_of_the_size_of_the_error(estimates):
    """The s.d. is not a hundred times too small (drift correlates the residuals)."""
    z = np.array([(e.lengths.as_array() - sim.subject.lengths.as_array()) / np.sqrt(np.diag(e.covariance))
                  for sim, e in estimates.values()])
    assert np.sqrt(np.mean(z**2)) < 4.0


def test_stylus_offset_from_the_grasp_is_taken_into_account():
    T_grasp_stylus = Transform(rotation_from_rotvec(np.array([0.3, -0.2, 0.5])), np.array([0.0, -0.03, 0.02]))
    sim = simulate_routines(2, SEED, T_grasp_stylus=T_grasp_stylus)
    estimate = estimate_segments(recordings_of(sim.sessions))
    assert np.abs(estimate.lengths.as_array() - sim.subject.lengths.as_array()).max() < 0.01


def test_too_little_motion_names_the_routine_and_the_ranges():
    sim = simulate_routines(1, SEED, RoutineSettings(amplitude_scale=0.3))
    recordings = recordings_of(sim.sessions)
    with pytest.raises(ValueError) as raised:
        fit_routine(recordings["wrist"])
    message = str(raised.value)
    assert "routine 'wrist'" in message and "too little motion" in message
    seen = [float(x) for x in message.split("turned through ")[1].split(" deg")[0].split(" x ")]
    needed = routine_by_name("wrist").min_range_deg
    assert f"at least {needed[0]:.0f} x {needed[1]:.0f} deg" in message
    assert seen[0] < needed[0] or seen[1] < needed[1]
    with pytest.raises(ValueError, match="routine 'elbow'.*too little motion to fit a circle.*arc|"
                                         "routine 'elbow'.*too little motion to fit a circle"):
        fit_routine(recordings["elbow"])


def test_sweeps_slower_than_the_drift_are_refused():
    sim = simulate_routines(1, SEED, RoutineSettings(pace_scale=0.6))
    with pytest.raises(ValueError, match=r"routine 'shoulder'.*too slow: [0-9.]+ s per sweep.*at most [0-9.]+ s"):
        fit_routine(recordings_of(sim.sessions)["shoulder"])


def test_a_stylus_that_did_not_move_is_refused():
    sim = simulate_routines(1, SEED, RoutineSettings(amplitude_scale=0.0, drift_deg=0.0))
    with pytest.raises(ValueError, match=r"routine 'trunk_rotation'.*too little motion: the stylus moved [0-9.]+ mm"):
        fit_routine(recordings_of(sim.sessions)["trunk_rotation"])


# Files and the command line.


def _run(*argv: str) -> int:
    return main(list(argv))



@pytest.fixture(scope="module")
def cpa_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cpa") / "S03"
    assert _run("simulate-cpa", str(out), "--subject", "3", "--seed", str(SEED)) == 0
    return out


def test_simulate_cpa_writes_sessions_cpa_toml_and_truth(cpa_dir, capsys):
    doc = tomllib.loads((cpa_dir / "cpa.toml").read_text())
    assert doc["format"] == "graphpose-cpa/1" and doc["subject"] == "S03"
    assert [doc["routines"][name]["folder"] for name in ROUTINE_NAMES] == list(ROUTINE_NAMES)
    for name in ROUTINE_NAMES:
        config = read_session_toml(cpa_dir / name / "session.toml")
        assert config.subject.name == "S03"
        # What the lab knew before calibrating: the stature, not the true lengths.
        assert config.subject.stature is not None
        np.testing.assert_allclose(config.subject.lengths.as_array(),
                                   SegmentLengths.from_stature(config.subject.stature).as_array())
        assert (cpa_dir / name / "robot.csv").is_file() and any((cpa_dir / name / "keypoints").iterdir())
    truth = json.loads((cpa_dir / "truth.json").read_text())
    assert truth["subject"]["name"] == "S03" and set(truth["routines"]) == set(ROUTINE_NAMES)
    assert _run("simulate-cpa", str(cpa_dir), "--subject", "3") == 2      # refuses to overwrite
    assert "already exists" in capsys.readouterr().err


def test_calibrate_segments_writes_the_subject_file(cpa_dir, capsys):
    assert _run("calibrate", "segments", str(cpa_dir)) == 0
    printed = capsys.readouterr().out
    assert "stature" in printed and "wrote" in printed
    doc = tomllib.loads((cpa_dir / "subject.toml").read_text())
    truth = json.loads((cpa_dir / "truth.json").read_text())["subject"]["segment_lengths_m"]
    lengths = doc["subject"]["segment_lengths_m"]
    assert set(lengths) == set(SEGMENTS)
    for name in SEGMENTS:
        assert lengths[name] == pytest.approx(truth[name], abs=0.01)
        assert 0 < doc["cpa"]["segment_lengths_sd_m"][name] < 0.01
    assert doc["subject"]["name"] == "S03" and set(doc["cpa"]["routines"]) == set(ROUTINE_NAMES)


def test_calibrate_segments_writes_into_a_session_and_keeps_the_rest(cpa_dir, tmp_path):
    session = tmp_path / "S03_a"
    shutil.copytree(cpa_dir / "wrist", session)
    toml = session / "session.toml"
    before = toml.read_text().replace("[subject]\n", "# a comment the lab wrote\n[subject]\n", 1)
    assert "# a comment the lab wrote" in before
    toml.write_text(before)
    assert _run("calibrate", "segments", str(cpa_dir), "--out", str(tmp_path / "s.toml"),
                "--session", str(session)) == 0
    after = toml.read_text()
    written = tomllib.loads((tmp_path / "s.toml").read_text())["subject"]["segment_lengths_m"]
    np.testing.assert_allclose(read_session_toml(toml).subject.lengths.as_array(), [written[n] for n in SEGMENTS],
                               atol=1e-9)

    def outside_the_table(text):
        lines, out, inside = text.splitlines(), [], False
        for line in lines:
            if line.startswith("["):
                inside = line.startswith("[subject.segment_lengths_m]")
            if not inside:
                out.append(line)
        return out

    assert outside_the_table(after) == outside_the_table(before)
    assert "# a comment the lab wrote" in after and "graphpose calibrate segments" in after
    assert after.count("[subject.segment_lengths_m]") == 1


def test_lengths_are_not_written_into_another_subjects_session(cpa_dir, tmp_path):
    session = tmp_path / "someone"
    shutil.copytree(cpa_dir / "elbow", session)
    toml = session / "session.toml"
    toml.write_text(toml.read_text().replace('name = "S03"\n', 'name = "S05"\n', 1))
    before = toml.read_bytes()
    with pytest.raises(ValueError, match="S05.*S03|S03.*S05"):
        write_lengths_to_session(session, SegmentLengths(), subject_name="S03")
    assert toml.read_bytes() == before


def test_a_missing_table_is_added_after_the_subject(cpa_dir, tmp_path):
    session = tmp_path / "no_table"
    shutil.copytree(cpa_dir / "elbow", session)
    toml = session / "session.toml"
    lines = toml.read_text().splitlines()
    start = lines.index("[subject.segment_lengths_m]")
    toml.write_text("\n".join(lines[:start] + lines[start + 1 + len(SEGMENTS):]) + "\n")
    lengths = SegmentLengths(0.45, 0.2, 0.3, 0.25, 0.08)
    write_lengths_to_session(session, lengths, subject_name="S03")
    np.testing.assert_allclose(read_session_toml(toml).subject.lengths.as_array(), lengths.as_array(), atol=1e-9)


def test_cpa_toml_errors_name_the_file_and_the_routine(cpa_dir, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(cpa_dir, broken)
    text = (broken / "cpa.toml").read_text()
    (broken / "cpa.toml").write_text(text.replace("[routines.trunk_bending]", "[routines.trunk_bend]"))
    with pytest.raises(ValueError, match=r"cpa.toml line \d+: \[routines.trunk_bend\]: unknown routine 'trunk_bend'"):
        read_cpa_dir(broken)
    lines = [line for line in text.splitlines() if "trunk_bending" not in line]
    (broken / "cpa.toml").write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match="no entry for routine trunk_bending"):
        read_cpa_dir(broken)
    (broken / "cpa.toml").write_text(text.replace('folder = "wrist"', 'folder = "wrist"\nstart_s = 100.0'))
    with pytest.raises(ValueError, match=r"\[routines.wrist\]: the window start_s 100.0"):
        read_cpa_dir(broken)


def test_calibrate_segments_fails_clearly_on_a_routine_with_too_little_motion(tmp_path, capsys):
    out = tmp_path / "small"
    assert _run("simulate-cpa", str(out), "--subject", "2", "--seed", "3", "--amplitude-scale", "0.3") == 0
    capsys.readouterr()
    assert _run("calibrate", "segments", str(out)) == 2
    message = capsys.readouterr().err
    assert "routine 'wrist'" in message and str(out / "wrist" / "robot.csv") in message
    assert "too little motion" in message and "at least" in message
    assert not (out / "subject.toml").exists()

"""``graphpose rula``: the scores, measurements and summary it writes for a posture file, the
profile options, its help, and the posture file reader's errors and warnings."""

from __future__ import annotations

import argparse
import json
import warnings

import numpy as np
import pytest

from conftest import working_posture
from graphpose import ergonomics as rula
from graphpose.io.posture_file import read_posture_file
from graphpose.model.joints import JOINT_NAMES
from graphpose.model.kinematics import BodyModel

# --------------------------------------------------------------------------- the command


def _parser():
    from graphpose.app.cli import rula as cli_rula

    parser = argparse.ArgumentParser(prog="graphpose")
    cli_rula.register(parser.add_subparsers(dest="command", required=True))
    return parser


def _run(*argv):
    args = _parser().parse_args(["rula", *map(str, argv)])
    return args.handler(args)


HEADER = "t," + ",".join(f"{name}_deg" for name in JOINT_NAMES)


def _write(path, rows, header=HEADER):
    path.write_text(header + "\n" + "\n".join(rows) + "\n", encoding="utf-8")
    return path


def _row(t, degrees=None):
    values = np.zeros(10) if degrees is None else degrees
    return ",".join([f"{t:g}"] + [f"{v:g}" for v in values])


def test_command_scores_a_posture_file(tmp_path, capsys):
    from graphpose.app.cli.demo import demo_motion

    t = np.arange(0.0, 2.0, 1 / 30)
    q, _ = demo_motion(t)
    posture_csv = _write(tmp_path / "posture.csv", [_row(ti, np.rad2deg(qi)) for ti, qi in zip(t, q)])
    assert _run(posture_csv, "--out", tmp_path / "out") == 0
    printed = capsys.readouterr().out
    assert "max grand score" in printed and "action level" in printed
    scores = np.loadtxt(tmp_path / "out" / "rula_scores.csv", delimiter=",", skiprows=1)
    header = (tmp_path / "out" / "rula_scores.csv").read_text().splitlines()[0].split(",")
    assert header == ["t", *rula.SCORE_COLUMNS] and scores.shape == (t.size, 1 + len(rula.SCORE_COLUMNS))
    written = np.deg2rad(np.loadtxt(posture_csv, delimiter=",", skiprows=1)[:, 1:])
    expected = rula.score_postures(_demo_body(), written)[1].as_columns()
    np.testing.assert_array_equal(scores[:, 1:], expected)
    summary = json.loads((tmp_path / "out" / "rula_summary.json").read_text())
    assert summary["max_score"] == int(scores[:, 1 + rula.SCORE_COLUMNS.index("final")].max())
    assert set(summary["fraction_of_time_per_action_level"]) == {"1", "2", "3", "4"}
    assert sum(summary["fraction_of_time_per_action_level"].values()) == pytest.approx(1.0)
    profile = rula.profile_description(rula.RulaProfile(), rula.RulaThresholds())["profile"]
    assert summary["profile"] == json.loads(json.dumps(profile))
    measured = (tmp_path / "out" / "rula_measurements.csv").read_text().splitlines()[0].split(",")
    assert measured == ["t", *rula.MEASUREMENT_COLUMNS]


def _demo_body():
    from graphpose.model.kinematics import SegmentLengths

    return BodyModel(SegmentLengths.from_stature(1.71))


def test_command_profile_options(tmp_path):
    posture_csv = _write(tmp_path / "p.csv",
                         [_row(0.0, np.rad2deg(working_posture())), _row(0.1, np.rad2deg(working_posture()))])
    _run(posture_csv, "--out", tmp_path / "a")
    _run(posture_csv, "--out", tmp_path / "b", "--load-kg", "12", "--load-pattern", "static", "--muscle-use",
         "--neck-flexion", "25", "--trunk", "profile")
    a = json.loads((tmp_path / "a" / "rula_summary.json").read_text())
    b = json.loads((tmp_path / "b" / "rula_summary.json").read_text())
    assert b["max_score"] > a["max_score"]
    assert b["profile"]["load_kg"] == 12.0 and b["profile"]["trunk"] == "profile"
    assert b["step_score_max"]["neck"] == 3 and b["step_score_max"]["force_a"] == 3


def test_a_stature_in_centimetres_is_refused_naming_the_option(tmp_path, capsys):
    from graphpose.app.cli.main import main

    posture_csv = _write(tmp_path / "p.csv", [_row(0.0), _row(0.1)])
    assert main(["rula", str(posture_csv), "--stature", "175", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "--stature 175" in err and "--stature 1.75" in err and not (tmp_path / "out").exists()


def test_command_writes_next_to_the_input_by_default(tmp_path):
    posture_csv = _write(tmp_path / "p.csv", [_row(0.0), _row(0.5)])
    assert _run(posture_csv) == 0
    assert (tmp_path / "rula_summary.json").exists()


def test_command_help_mentions_the_outputs(capsys):
    with pytest.raises(SystemExit):
        _parser().parse_args(["rula", "--help"])
    text = capsys.readouterr().out
    assert "rula_scores.csv" in text and "McAtamney" in text and "--load-kg" in text


@pytest.mark.parametrize("header, rows, message", [
    (HEADER.replace(",wrist_deviation_deg", ""), ["0" + ",0" * 9],
     r"p\.csv:1: missing column\(s\) wrist_deviation_deg"),
    (HEADER.replace("elbow_flexion_deg,forearm_pronation_deg", "forearm_pronation_deg,elbow_flexion_deg"),
     [_row(0.0)], r"p\.csv:1: columns out of order: column 8 is 'forearm_pronation_deg'"),
    (HEADER + ",extra_deg", [_row(0.0) + ",0"], r"p\.csv:1: unexpected column\(s\) extra_deg"),
    (HEADER, [_row(0.0), "0.1,1,2,x,4,5,6,7,8,9,10"],
     r"p\.csv:3: column torso_axial_rotation_deg: 'x' is not a number"),
    (HEADER, [_row(0.0), "", _row(0.1).replace(",0,0,0", ",nan,0,0", 1)], r"p\.csv:4: column \w+: nan is not a finite"),
    (HEADER, [_row(0.0), "0.1,1,2"], r"p\.csv:3: 3 values where the header has 11"),
    (HEADER, [_row(0.0), _row(0.0)], r"p\.csv:3: t = 0 s does not increase"),
    (HEADER, [], r"p\.csv: no data rows"),
    ("", [], r"p\.csv:1: empty file"),
])
def test_command_rejects_bad_files(tmp_path, header, rows, message):
    posture_csv = tmp_path / "p.csv"
    posture_csv.write_text((header + "\n" if header else "") + "\n".join(rows), encoding="utf-8")
    with pytest.raises(ValueError, match=message):
        _run(posture_csv, "--out", tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_command_warns_about_radians(tmp_path, capsys):
    radians = working_posture()
    posture_csv = _write(tmp_path / "p.csv", [_row(0.0, radians), _row(0.1, radians)])
    assert _run(posture_csv, "--out", tmp_path / "out") == 0
    assert "is this file in radians?" in capsys.readouterr().err
    with pytest.warns(UserWarning, match="radians"):
        read_posture_file(posture_csv)


def test_reader_warns_outside_the_joint_limits(tmp_path):
    degrees = np.rad2deg(working_posture())
    degrees[6] = 175.0
    posture_csv = _write(tmp_path / "p.csv", [_row(0.0, degrees)])
    with pytest.warns(UserWarning, match=r"p\.csv:2: elbow_flexion_deg = 175 deg"):
        t, q, q_std = read_posture_file(posture_csv)
    assert q[0, 6] == pytest.approx(np.deg2rad(175.0))


def test_reader_is_quiet_on_good_files(tmp_path):
    posture_csv = _write(tmp_path / "p.csv", [_row(0.0, np.rad2deg(working_posture())), _row(0.0333, np.zeros(10))])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t, q, q_std = read_posture_file(posture_csv)
    np.testing.assert_allclose(q[0], working_posture(), atol=1e-6)

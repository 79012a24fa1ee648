"""RULA from every estimate: ``estimate --rula`` and ``rula`` on its posture.csv agree for every
backend; the posture reader takes every posture file graphpose writes and refuses others."""

from __future__ import annotations

import json

import numpy as np
import pytest

from graphpose import ergonomics
from graphpose.app.cli.main import main
from graphpose.app.rula_output import DISTRIBUTION_COLUMNS
from graphpose.io.posture_file import STD_COLUMNS, read_posture_file
from graphpose.model.joints import JOINTS
from solvers.registry import BACKENDS


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("rula") / "S02_c"
    assert main(["simulate", str(out), "--task", "c", "--subject", "2", "--seed", "3", "--duration", "2"]) == 0
    return out


def _table(path):
    header = path.read_text().splitlines()[0].split(",")
    return header, np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


@pytest.mark.parametrize("backend", sorted(BACKENDS))
def test_rula_on_every_estimate_gives_the_scores_of_estimate_rula(folder, tmp_path, backend, capsys):
    out = tmp_path / backend
    assert main(["estimate", str(folder), "--backend", backend, "--particles", "100", "--out", str(out),
                 "--rula"]) == 0
    assert "max grand score" in capsys.readouterr().out
    assert main(["rula", str(out / "posture.csv"), "--out", str(out / "again")]) == 0
    assert "the segment lengths of" in capsys.readouterr().out     # the estimate's own lengths, not a stature
    header, rows = _table(out / "rula.csv")
    again_header, again = _table(out / "again" / "rula_scores.csv")
    assert header == again_header and header[:1 + len(ergonomics.SCORE_COLUMNS)] == ["t", *ergonomics.SCORE_COLUMNS]
    np.testing.assert_array_equal(rows, again)
    posture = read_posture_file(out / "posture.csv")
    assert len(rows) == len(posture.t)
    summary = json.loads((out / "summary.json").read_text())["rula"]
    again_summary = json.loads((out / "again" / "rula_summary.json").read_text())
    final = rows[:, header.index("final")]
    assert summary["max_score"] == again_summary["max_score"] == int(final.max())
    assert summary["fraction_of_time_per_action_level"] == again_summary["fraction_of_time_per_action_level"]
    if posture.q_std is not None:       # a posterior: the grand score's distribution per step
        assert header[-len(DISTRIBUTION_COLUMNS):] == list(DISTRIBUTION_COLUMNS)
        p_final = rows[:, [header.index(f"p_final_{k}") for k in range(1, 8)]]
        np.testing.assert_allclose(p_final.sum(axis=1), 1.0, atol=1e-9)
        levels = rows[:, [header.index(f"p_action_level_{k}") for k in range(1, 5)]]
        np.testing.assert_allclose(levels.sum(axis=1), 1.0, atol=1e-9)
        np.testing.assert_allclose(rows[:, header.index("expected_final")], p_final @ np.arange(1, 8), atol=1e-9)
        assert summary["posterior"] == again_summary["posterior"]
        assert sum(summary["posterior"]["expected_fraction_of_time_per_action_level"].values()) == pytest.approx(1.0)
    else:
        assert "p_final_1" not in header and "posterior" not in summary


def test_the_distribution_follows_the_posterior_spread(tmp_path):
    """A tight posterior puts the whole probability on the point estimate's grand score; a wide one spreads it."""
    from graphpose.model.kinematics import BodyModel

    body, q = BodyModel(), np.tile(np.deg2rad([10, 0, 0, 10, 40, 0, 80, 0, 8, 0]), (5, 1))
    point = ergonomics.score_postures(body, q)[1].final
    tight = ergonomics.grand_score_distribution(body, q, np.full_like(q, 1e-6), 50, 0)
    np.testing.assert_array_equal(tight[np.arange(5), point - 1], 1.0)
    wide = ergonomics.grand_score_distribution(body, q, np.full_like(q, 0.3), 400, 0)
    assert np.all(wide.max(axis=1) < 1.0)
    np.testing.assert_array_equal(wide, ergonomics.grand_score_distribution(body, q, np.full_like(q, 0.3), 400, 0))
    with pytest.raises(ValueError, match="deviations"):
        ergonomics.grand_score_distribution(body, q, -np.ones_like(q), 10, 0)


HEADER = "t," + ",".join(j.column for j in JOINTS)


def _write(path, header, rows):
    path.write_text(header + "\n" + "\n".join(rows) + "\n", encoding="utf-8")
    return path


def test_the_reader_takes_the_standard_deviations(tmp_path):
    row = "0," + ",".join(["10"] * 10) + "," + ",".join(["2"] * 10)
    posture = read_posture_file(_write(tmp_path / "p.csv", HEADER + "," + ",".join(STD_COLUMNS), [row]))
    assert posture.q_std is not None
    np.testing.assert_allclose(posture.q_std, np.deg2rad(2.0))
    assert read_posture_file(_write(tmp_path / "r.csv", HEADER, ["0," + ",".join(["10"] * 10)])).q_std is None


@pytest.mark.parametrize("header, row, message", [
    (HEADER + ",hand_deg", ",0", r"p\.csv:1: unexpected column\(s\) hand_deg; expected the header t,"),
    (HEADER + "," + ",".join(STD_COLUMNS[:3]), ",1,1,1", r"missing column\(s\) shoulder_abduction_std_deg.*all ten"),
    (HEADER + "," + ",".join(reversed(STD_COLUMNS)), ",1" * 10, r"columns out of order: column 12"),
    (HEADER + "," + ",".join(STD_COLUMNS), ",-1" + ",1" * 9, r"p\.csv:2: column torso_flexion_std_deg: -1 is negative"),
])
def test_the_reader_refuses_other_columns_with_a_clear_message(tmp_path, capsys, header, row, message):
    import re

    path = _write(tmp_path / "p.csv", header, ["0," + ",".join(["10"] * 10) + row])
    with pytest.raises(ValueError, match=message):
        read_posture_file(path)
    assert main(["rula", str(path), "--out", str(tmp_path / "out")]) == 2
    assert re.search(message, capsys.readouterr().err) and not (tmp_path / "out").exists()


def test_rula_reads_a_session_reference_and_the_band_tolerance_is_an_option(folder, tmp_path):
    assert main(["rula", str(folder / "reference.csv"), "--out", str(tmp_path / "exact"), "--band-tolerance", "0"]) == 0
    assert main(["rula", str(folder / "reference.csv"), "--out", str(tmp_path / "default")]) == 0
    exact = json.loads((tmp_path / "exact" / "rula_summary.json").read_text())
    default = json.loads((tmp_path / "default" / "rula_summary.json").read_text())
    assert exact["thresholds"]["band_tolerance_deg"] == 0.0
    assert default["thresholds"]["band_tolerance_deg"] == ergonomics.BAND_TOLERANCE_DEG
    assert exact["max_score"] >= default["max_score"]       # a tolerance only ever lowers a band


def test_estimate_rula_names_the_output_folder_not_its_staging_folder(tmp_path):
    """estimate writes into a staging folder that then takes the output folder's place: a warning
    about posture.csv names the folder the user asked for, which exists afterwards."""
    from graphpose.app.rula_output import write_estimate_rula
    from graphpose.model.kinematics import BodyModel

    staging = tmp_path / ".out.partial-123"
    staging.mkdir()
    _write(staging / "posture.csv", HEADER, ["0," + ",".join(["10"] * 6 + ["170"] + ["10"] * 3)])   # elbow > 150
    (staging / "summary.json").write_text("{}", encoding="utf-8")
    with pytest.warns(UserWarning, match="outside the joint range") as caught:
        write_estimate_rula(staging, BodyModel(), samples=10, shown_as=tmp_path / "out")
    message = str(caught[0].message)
    assert message.startswith(str(tmp_path / "out" / "posture.csv")) and "partial" not in message

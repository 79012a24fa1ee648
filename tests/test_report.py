"""graphpose compare's report: a complete, browsable folder, written all or nothing."""

from __future__ import annotations

import csv
import json
from html.parser import HTMLParser
from pathlib import Path

import pytest

from graphpose.app import report
from graphpose.app.cli.main import main

KEEP = ("clear/S01_a", "clear/S01_b", "occluded/S01_a")
ARGS = ["--backends", "pf,pf-paper", "--particles", "20", "--risk-samples", "8", "--workers", "1"]


class _Page(HTMLParser):
    """Collects image sources and, per table, its body rows."""

    def __init__(self):
        super().__init__()
        self.images: list[str] = []
        self.tables: list[int] = []
        self._in_body = False

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            src = dict(attrs)["src"]
            assert src is not None, "an <img> without its src"
            self.images.append(src)
        elif tag == "table":
            self.tables.append(0)
        elif tag == "tbody":
            self._in_body = True
        elif tag == "tr" and self._in_body:
            self.tables[-1] += 1

    def handle_endtag(self, tag):
        if tag == "tbody":
            self._in_body = False


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rep") / "study"
    assert main(["simulate-study", str(out), "--subjects", "1", "--duration", "1.0", "--seed", "4",
                 "--robot-rate", "60"]) == 0
    listing = json.loads((out / "study.json").read_text())  # keep three sessions: the tests stay fast
    listing["sessions"] = [s for s in listing["sessions"] if s["path"] in KEEP]
    (out / "study.json").write_text(json.dumps(listing))
    return out


@pytest.fixture(scope="module")
def written(study, tmp_path_factory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("out") / "report"
    import contextlib
    import io

    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["compare", str(study), "--out", str(out), *ARGS]) == 0
    return out, printed.getvalue()


def test_the_page_references_only_existing_images_and_every_table_has_rows(written):
    out, _ = written
    page = _Page()
    page.feed((out / "index.html").read_text(encoding="utf-8"))
    assert len(page.images) >= 6
    for src in page.images:
        assert not src.startswith(("http:", "https:", "/")) and (out / src).is_file(), src
    assert len(page.tables) >= 8 and all(rows > 0 for rows in page.tables), page.tables
    text = (out / "index.html").read_text(encoding="utf-8")
    assert "graphpose compare" in text and "numpy" in text  # the exact command and the versions


def test_the_tables_and_summary(written):
    out, printed = written
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed_runs"] == 0 and summary["runs"] == 3 * 2 * 3
    assert summary["command"].startswith("graphpose compare ") and "--backends pf,pf-paper" in summary["command"]
    assert {(h["backend"], h["mode"]) for h in summary["headline"]} == \
        {(b, m) for b in ("pf", "pf-paper") for m in ("robot", "camera", "fused")}
    with open(out / "rula_agreement.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["scene"] for r in rows} == {"clear", "occluded", "all"}
    assert all(0 <= float(r["same_max_pct"]) <= float(r["same_level_pct"]) <= 100 for r in rows)
    for name in summary["files"]:
        assert (out / name).is_file() and (out / name).stat().st_size > 0
    assert "paper_same_max_pct" in printed and f"report: {out / 'index.html'}" in printed


def test_an_interrupted_report_leaves_nothing_behind(study, tmp_path, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "spread_figure", interrupted)  # after the CSVs and the first figures
    out = tmp_path / "report"
    assert main(["compare", str(study), "--out", str(out), "--backends", "pf", "--sensors", "camera", "--particles",
                 "20", "--workers", "1"]) == 130          # an interrupt ends the command with the shell's status
    assert list(tmp_path.iterdir()) == []  # neither the report nor its staging folder


def test_an_existing_report_is_not_overwritten(study, tmp_path, capsys):
    (tmp_path / "report").mkdir()
    assert main(["compare", str(study), "--out", str(tmp_path / "report"), *ARGS]) == 2
    assert "already exists" in capsys.readouterr().err


def test_failed_runs_are_listed_and_the_exit_status_is_1(study, tmp_path, monkeypatch, capsys):
    from solvers import registry

    def broken(session, problem, options, progress=None):
        if problem.mode == "camera":
            raise RuntimeError("diverged")
        return registry.BACKENDS["pf"].run(session, problem, options, progress)

    monkeypatch.setitem(registry.BACKENDS, "flaky", registry.Backend("flaky", "test", broken))
    out = tmp_path / "report"
    assert main(["compare", str(study), "--out", str(out), "--backends", "flaky", "--sensors", "robot,camera",
                 "--particles", "20", "--workers", "1"]) == 1
    assert "3 run(s) FAILED" in capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed_runs"] == 3 and all("diverged" in f["error"] for f in summary["failed"])
    assert {h["mode"] for h in summary["headline"]} == {"robot"}
    assert "RuntimeError: diverged" in (out / "index.html").read_text()

"""Suite-wide rules: a run in which no test passed, or in which a test was skipped, fails.

`make test` installs every extra, so a skip there means a dependency or a data file is
missing: that is a broken set-up, not a pass. Set GRAPHPOSE_ALLOW_SKIPS=1 to relax the skip
rule on a partial local install.

Tests of the generated C (``@pytest.mark.needs_compiler``) need CasADi and a C compiler; without
them they are skipped with the reason (a skip, which the rule above turns into a failure), never
passed without testing.

Property tests (Hypothesis) draw the same examples on every run (``derandomize``), so that a
CI run is reproducible; ``HYPOTHESIS_PROFILE=explore`` draws new ones, to hunt for bugs.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
from pathlib import Path

import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True, deadline=None, database=None)
settings.register_profile("explore", deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

DATA = Path(__file__).parent / "data"

_counts = {"passed": 0, "skipped": 0}


def compiled_path_missing() -> str | None:
    """Why the generated C cannot be built here (None when it can): it needs CasADi and a C
    compiler (``CC``, gcc or cc on the PATH)."""
    if importlib.util.find_spec("casadi") is None:
        return "CasADi is not installed (the casadi extra)"
    if not any(shutil.which(name) for name in (os.environ.get("CC"), "gcc", "cc") if name):
        return "no C compiler (CC, gcc or cc) on the PATH"
    return None


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "needs_compiler: tests the generated C; needs CasADi and a C compiler")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    missing = compiled_path_missing()
    if missing is None:
        return
    skip = pytest.mark.skip(reason=f"the generated C cannot be built: {missing}")
    for item in items:
        if item.get_closest_marker("needs_compiler") is not None:
            item.add_marker(skip)


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.when == "call" and report.passed:
        _counts["passed"] += 1
    if report.skipped:
        _counts["skipped"] += 1


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if exitstatus != 0:
        return
    allow_skips = os.environ.get("GRAPHPOSE_ALLOW_SKIPS") == "1"
    if _counts["passed"] == 0:
        print("\nFAILED: no test passed (empty or skipped-only suite).")
        session.exitstatus = 1
    elif _counts["skipped"] and not allow_skips:
        print(f"\nFAILED: {_counts['skipped']} test(s) skipped; every extra is installed by"
              " `make test`, so a skip is a broken set-up (GRAPHPOSE_ALLOW_SKIPS=1 relaxes this).")
        session.exitstatus = 1


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(20221213)

"""Suite-wide rules: a run in which no test passed, or in which a test was skipped, fails.

`make test` installs every extra, so a skip there means a dependency or a data file is
missing: that is a broken set-up, not a pass. Set GRAPHPOSE_ALLOW_SKIPS=1 to relax the skip
rule on a partial local install.

Property tests (Hypothesis) draw the same examples on every run (``derandomize``), so that a
CI run is reproducible; ``HYPOTHESIS_PROFILE=explore`` draws new ones, to hunt for bugs.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True, deadline=None, database=None)
settings.register_profile("explore", deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

DATA = Path(__file__).parent / "data"

_counts = {"passed": 0, "skipped": 0}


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

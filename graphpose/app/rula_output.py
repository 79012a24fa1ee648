"""RULA of a posture file, as both ``graphpose rula`` and ``graphpose estimate --rula`` write it.

One function scores a posture file (:func:`score_posture_file`) and one lays the result out
(:func:`rula_rows`, :func:`rula_summary`), so the two commands give the same scores for the same
``posture.csv``: ``estimate --rula`` scores the file it has just written, as written.

The table has ``t``, every worksheet score (:data:`graphpose.ergonomics.SCORE_COLUMNS`) and, when
the posture has standard deviations, the grand score's distribution from the posterior:
``p_final_1`` ... ``p_final_7``, ``p_action_level_1`` ... ``p_action_level_4`` and
``expected_final`` (see :func:`graphpose.api.rula_distribution`).
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphpose.api import RULA_SAMPLES, rula, rula_distribution
from graphpose.ergonomics import (
    ACTION_LEVELS,
    MEASUREMENT_COLUMNS,
    SCORE_COLUMNS,
    TABLE_SOURCE,
    Measurements,
    RulaProfile,
    RulaThresholds,
    WorksheetScores,
    profile_description,
    summarize,
    time_weights,
)
from graphpose.io.files import write_csv_atomic, write_text_atomic
from graphpose.io.posture_file import PostureFile, read_posture_file
from graphpose.model.kinematics import BodyModel

DISTRIBUTION_COLUMNS: tuple[str, ...] = (tuple(f"p_final_{k}" for k in range(1, 8))
                                         + tuple(f"p_action_level_{k}" for k in ACTION_LEVELS) + ("expected_final",))
"""The posterior columns of the RULA table (present when the posture has standard deviations)."""


@dataclass(frozen=True, eq=False)
class RulaResult:
    """A posture file's RULA: its times, the measurements, every score, the posterior's grand-score
    probabilities (None without standard deviations) and the settings used."""

    t: np.ndarray
    measurements: Measurements
    scores: WorksheetScores
    p_final: np.ndarray | None
    profile: RulaProfile
    thresholds: RulaThresholds
    samples: int
    seed: int


def score_posture_file(posture: PostureFile, body: BodyModel, profile: RulaProfile = RulaProfile(),
                       thresholds: RulaThresholds = RulaThresholds(), samples: int = RULA_SAMPLES,
                       seed: int = 0) -> RulaResult:
    """Score every step of ``posture`` for the subject ``body`` (and its posterior, if it has one)."""
    measurements, scores = rula(posture, body, profile, thresholds)
    p_final = rula_distribution(posture, body, samples=samples, seed=seed, profile=profile, thresholds=thresholds)
    return RulaResult(posture.t, measurements, scores, p_final, profile, thresholds, samples, seed)


def _level_probabilities(p_final: np.ndarray) -> np.ndarray:
    return np.stack([p_final[:, 2 * k - 2:2 * k].sum(axis=1) for k in ACTION_LEVELS], axis=1)


def rula_rows(result: RulaResult) -> tuple[list[str], np.ndarray]:
    """The RULA table's header and rows (one per time step)."""
    header = ["t", *SCORE_COLUMNS]
    columns = [result.t[:, None], result.scores.as_columns()]
    if result.p_final is not None:
        header += list(DISTRIBUTION_COLUMNS)
        expected = result.p_final @ np.arange(1, 8)
        columns += [result.p_final, _level_probabilities(result.p_final), expected[:, None]]
    return header, np.hstack(columns).astype(float)


def write_rula_table(path: str | Path, result: RulaResult) -> None:
    """Write the RULA table (atomically)."""
    header, rows = rula_rows(result)
    write_csv_atomic(path, header, rows)


def write_measurements(path: str | Path, result: RulaResult) -> None:
    """Write the measured angles and distances per step (atomically)."""
    write_csv_atomic(path, ["t", *MEASUREMENT_COLUMNS], np.column_stack([result.t, *result.measurements]))


def rula_summary(result: RulaResult) -> dict:
    """The task's RULA (:func:`graphpose.ergonomics.summarize`), the settings and, with a posterior,
    the expected share of time at each action level and the draws used."""
    summary = {**summarize(result.scores, result.t), **profile_description(result.profile, result.thresholds),
               "tables": TABLE_SOURCE,
               "note": "RULA reports the maximum grand score over the task; the fractions weight each step by "
                       "the time until the next one"}
    if result.p_final is not None:
        w = time_weights(result.t)
        levels = _level_probabilities(result.p_final)
        summary["posterior"] = {
            "samples_per_step": result.samples, "seed": result.seed,
            "draws": "N(q, q_std^2) per joint, independent joints, centred on the posture file's angles",
            "expected_fraction_of_time_per_action_level": {str(k): float(w @ levels[:, i])
                                                           for i, k in enumerate(ACTION_LEVELS)},
            "mean_expected_final": float(w @ (result.p_final @ np.arange(1, 8))),
        }
    return summary


def write_estimate_rula(out: str | Path, body: BodyModel, samples: int = RULA_SAMPLES, seed: int = 0,
                        shown_as: str | Path | None = None) -> dict:
    """``estimate --rula``: score the ``posture.csv`` just written in ``out`` (as written, so that
    ``graphpose rula`` on it gives the same scores), write ``rula.csv`` beside it and add the
    summary to ``summary.json`` under ``"rula"``; returns that summary. ``shown_as``: the folder
    the posture file's warnings name instead of ``out`` (the output folder a staging folder becomes)."""
    out = Path(out)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        posture = read_posture_file(out / "posture.csv")
    for warning in caught:
        text = str(warning.message)
        warnings.warn(text if shown_as is None else text.replace(str(out), str(shown_as)), warning.category,
                      stacklevel=2)
    result = score_posture_file(posture, body, samples=samples, seed=seed)
    write_rula_table(out / "rula.csv", result)
    summary = rula_summary(result)
    document = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    document["rula"] = summary
    write_text_atomic(out / "summary.json", json.dumps(document, indent=2) + "\n")
    return summary

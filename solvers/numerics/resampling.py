"""Resampling schemes for the particle filter (Douc, Cappe & Moulines 2005), vectorised.

Each takes normalised weights (N,) and a Generator and returns N ancestor indices.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import numpy as np

Resampling = Literal["systematic", "stratified", "multinomial", "residual"]


def _inverse_cdf(weights: np.ndarray, positions: np.ndarray) -> np.ndarray:
    cumulative = np.cumsum(weights)
    cumulative[-1] = 1.0  # guard against round-off
    return np.minimum(np.searchsorted(cumulative, positions, side="right"), len(weights) - 1)


def systematic(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    n = len(weights)
    return _inverse_cdf(weights, (rng.random() + np.arange(n)) / n)


def stratified(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    n = len(weights)
    return _inverse_cdf(weights, (rng.random(n) + np.arange(n)) / n)


def multinomial(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return _inverse_cdf(weights, np.sort(rng.random(len(weights))))


def residual(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    n = len(weights)
    copies = np.floor(n * weights).astype(int)
    kept = np.repeat(np.arange(n), copies)
    rest = n - len(kept)
    if rest == 0:
        return kept
    remainder = n * weights - copies
    remainder /= remainder.sum()
    return np.concatenate([kept, _inverse_cdf(remainder, np.sort(rng.random(rest)))])


SCHEMES: dict[str, Callable[[np.ndarray, np.random.Generator], np.ndarray]] = {
    "systematic": systematic, "stratified": stratified, "multinomial": multinomial, "residual": residual,
}

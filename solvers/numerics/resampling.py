"""Resampling schemes for the particle filter (Douc, Cappe & Moulines 2005), vectorised, and
resampling with roughening (Gordon, Salmond & Smith 1993; Liu & West 2001).

Each scheme takes normalised weights (N,) and a Generator and returns N ancestor indices.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import numpy as np

from graphpose.model.joints import LOWER, N_JOINTS, UPPER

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


def preserved_moments(x: np.ndarray, w: np.ndarray, preserved: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The weighted mean and standard deviation of the ``preserved`` coordinates (boolean) of
    states ``x`` (N, d) under normalised weights ``w``: what Liu & West's kernel keeps."""
    kept = x[:, preserved]
    mean = w @ kept
    return mean, np.sqrt(np.maximum(w @ (kept - mean) ** 2, 0.0))


def roughen(x: np.ndarray, ancestors: np.ndarray, normals, factor: float, rate: float, scale: np.ndarray,
            preserved: np.ndarray | None = None, moments: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """The ancestors' states ``x[ancestors]`` (N, 20), then, with ``factor`` > 0, Gordon's jitter
    ``x + n * spread`` (``spread = np.ptp(x, axis=0) * factor * rate * scale``, ``n`` standard
    normals from ``normals``); for the ``preserved`` coordinates, with their :func:`preserved_moments`
    ``(mean, sd)`` before resampling, Liu & West's ``mean + sqrt(1 - h^2) (x - mean) + h sd n``
    (``h = factor``); then the joint angles clipped to the limits. Fortran-ordered, as the filter
    stores its particles."""
    x = np.asfortranarray(np.take(x.T, ancestors, axis=1).T, dtype=float)     # keeps the memory order
    if not factor > 0:
        return x
    spread = np.ptp(x, axis=0) * factor * rate * scale
    x = np.asfortranarray(x + normals.standard_normal(x.shape) * spread, dtype=float)
    if moments is not None and preserved is not None:
        mean, sd = moments
        noise = normals.standard_normal((len(x), len(mean)))
        x[:, preserved] = mean + np.sqrt(1.0 - factor * factor) * (x[:, preserved] - mean) + factor * sd * noise
    np.clip(x[:, :N_JOINTS], LOWER, UPPER, out=x[:, :N_JOINTS])
    return x

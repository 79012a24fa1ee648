"""What the registry and the backends agree on.

A batch backend turns a recorded session, a problem and its own typed config into an
:class:`graphpose.model.estimate.Estimate` (:class:`BatchBackend`). A backend never runs another
backend: the estimate it starts from comes in as ``initial``, and when it has to compute a start
itself (none given, or a retry after a poor fit) it calls the :class:`WarmStart` the registry
composes for it. The fixed-lag smoother's warm-up is an :class:`OnlineEstimator` made by the
:class:`OnlineEstimatorFactory` the registry passes (the particle filter). Each config refuses
bad settings as it is made (:func:`check_fields`).

A session is a :class:`graphpose.io.session.Session`; it is typed ``Any`` here so that the
backends stay below the io layer.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping
from typing import Any, Protocol, TypeVar

import numpy as np

from graphpose.model.estimate import Estimate
from graphpose.model.observations import StylusMeasurement
from graphpose.model.problem import Problem

Progress = Callable[[float], None]
"""Called now and then with the fraction of the work done."""

ConfigT = TypeVar("ConfigT", contravariant=True)


class BatchBackend(Protocol[ConfigT]):
    """A whole session at once: ``run(session, problem, config, seed, progress, initial)``."""

    def __call__(self, session: Any, problem: Problem, config: ConfigT, seed: int = 0,
                 progress: Progress | None = None, initial: Estimate | None = None) -> Estimate: ...


class WarmStart(Protocol):
    """A start for a batch backend: an estimate of the session on the problem, from ``seed``."""

    def __call__(self, session: Any, problem: Problem, seed: int, progress: Progress | None, /) -> Estimate: ...


class OnlineReport(Protocol):
    """What an online estimator reports after a camera frame."""

    @property
    def mean(self) -> np.ndarray:
        """(10,) the joint angles' posterior mean, rad."""
        ...

    @property
    def qdot(self) -> np.ndarray:
        """(10,) the joint rates, rad/s."""
        ...

    @property
    def std(self) -> np.ndarray:
        """(10,) the joint angles' standard deviation, rad."""
        ...


class OnlineEstimator(Protocol):
    """Robot samples and camera frames in time order, an estimate after every frame."""

    def update_robot(self, t: float, measurement: StylusMeasurement, /) -> object: ...

    def update_camera(self, t: float, pixels: np.ndarray, confidence: np.ndarray, /) -> OnlineReport: ...


class OnlineEstimatorFactory(Protocol):
    """A new online estimator of ``problem`` from time ``t0`` drawing on ``rng``."""

    def __call__(self, problem: Problem, rng: np.random.Generator, t0: float, /) -> OnlineEstimator: ...


def check_fields(config: object, *, positive: Collection[str] = (), non_negative: Collection[str] = (),
                 finite_non_negative: Collection[str] = (), at_least: Mapping[str, int] | None = None,
                 within: Mapping[str, str] | None = None, choices: Mapping[str, tuple] | None = None,
                 optional: Collection[str] = ()) -> None:
    """Refuse a backend's config when a field breaks its rule, with a ValueError naming the field,
    the rule and the value: ``positive``, ``non_negative``, ``finite_non_negative``, ``at_least``
    (field: minimum), ``within`` (field: an interval such as ``"(0, 1]"``), ``choices`` (field:
    the allowed values); a field in ``optional`` may also be None."""
    rules: list[tuple[str, Callable[[Any], bool], str]] = []
    rules += [(name, lambda v: v > 0, "positive") for name in positive]
    rules += [(name, lambda v: v >= 0, "non-negative") for name in non_negative]
    rules += [(name, lambda v: bool(np.isfinite(v)) and v >= 0, "finite and non-negative")
              for name in finite_non_negative]
    rules += [(name, lambda v, m=m: v >= m, f"at least {m}") for name, m in (at_least or {}).items()]
    rules += [(name, _interval(interval), f"in {interval}") for name, interval in (within or {}).items()]
    for name, rule, text in rules:
        value = getattr(config, name)
        if not (value is None and name in optional) and not rule(value):
            raise ValueError(f"{name} must be {text}{' or None' if name in optional else ''}, got {value}")
    for name, allowed in (choices or {}).items():
        value = getattr(config, name)
        if value not in allowed:
            names = [repr(a) for a in allowed]
            raise ValueError(f"{name} must be {', '.join(names[:-1])} or {names[-1]}, got {value!r}")


def _interval(interval: str) -> Callable[[Any], bool]:
    """Membership of an interval written ``"(low, high]"`` (brackets: closed ends)."""
    low, high = (float(v) for v in interval[1:-1].split(","))
    closed_low, closed_high = interval[0] == "[", interval[-1] == "]"
    return lambda v: (v >= low if closed_low else v > low) and (v <= high if closed_high else v < high)

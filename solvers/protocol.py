"""What the registry and the backends agree on.

A batch backend turns a recorded session, a problem and its own typed config into an
:class:`graphpose.model.estimate.Estimate` (:class:`BatchBackend`). A backend never runs another
backend: the estimate it starts from comes in as ``initial``, and when it has to compute a start
itself (none given, or a retry after a poor fit) it calls the :class:`WarmStart` the registry
composes for it. The fixed-lag smoother's warm-up is an :class:`OnlineEstimator` made by the
:class:`OnlineEstimatorFactory` the registry passes (the particle filter).

A session is a :class:`graphpose.io.session.Session`; it is typed ``Any`` here so that the
backends stay below the io layer.
"""

from __future__ import annotations

from collections.abc import Callable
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

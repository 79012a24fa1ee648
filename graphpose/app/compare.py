"""Comparing backends and sensor modes on recorded sessions: the runs (their statistics:
:mod:`graphpose.app.statistics`).

A comparison runs every (session, backend, sensor mode) with a reference posture, each run
independent (its own process, or a Dask worker), and reduces them to the paper's figures:

- the absolute joint-angle deviation from the reference, pooled over joints, steps, subjects
  and tasks, as median / 75th percentile / upper whisker (:func:`graphpose.app.metrics.summarise`),
  overall, per task and per joint, per backend, sensor mode and scene (clear / occluded);
- the RULA agreement of the paper: the share of trials whose maximum grand score equals the
  reference's, and whose action level (the interpretation) of that maximum does;
- RULA as a risk distribution for backends that give a posterior spread (``Estimate.q_std``):
  each step's posture is sampled from a Gaussian N(mean, sd^2) per joint (independent joints;
  the joint correlations of the posterior are not kept), each sample scored, giving the
  probability of each action level per step, and the share of steps whose reference level
  lies in the estimate's 90 % set (the most probable levels whose probabilities add to 0.9);
- timings: wall time per run and per step, and the ratio to real time.

The first ``burn_in`` fraction of every run's steps (the filters' convergence from uniform
particles) is left out of every statistic, as bench/study_particle_filter.py does; the
figures of the posterior over time show the whole run. Seeds: every run of one session gets
the same seed, derived from the comparison's seed and the session's key, so results do not
depend on which process or worker ran them, nor in which order.

A failed run (any exception) is kept as a :class:`RunResult` with its error, listed in the
report and left out of the statistics.
"""

from __future__ import annotations

import json
import os
import time
import traceback
import warnings
import zlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from graphpose.app.console import use_one_line_warnings
from graphpose.app.metrics import (
    joint_deviation_deg,
    reference_landmark_errors,
)
from graphpose.ergonomics import ACTION_LEVELS, score_postures
from graphpose.io.session import session_until
from graphpose.io.session_folder import read_session, read_session_toml
from graphpose.model.joints import N_JOINTS
from graphpose.model.problem import SENSOR_MODES, SensorMode, problem_for_session
from solvers.registry import BackendOptions, backend

RISK_SET = 0.9
"""Probability mass of the action-level set checked against the reference."""
SCENES = ("clear", "occluded")


# --------------------------------------------------------------------------- sessions


@dataclass(frozen=True)
class SessionEntry:
    """One session of a study: where it is and what the statistics group it by."""

    path: Path
    key: str
    """Unique name within the comparison (the study's relative path, e.g. ``occluded/S01_a``)."""
    subject: str
    task: str
    occluded: bool

    @property
    def scene(self) -> str:
        return "occluded" if self.occluded else "clear"


def _has_reference(folder: Path) -> bool:
    return read_session_toml(folder / "session.toml").files["reference"].exists()


def _single_session(folder: Path) -> SessionEntry:
    config = read_session_toml(folder / "session.toml")
    occluded = False
    truth = folder / "truth.json"
    if truth.is_file():  # written by graphpose simulate
        try:
            occluded = bool(json.loads(truth.read_text(encoding="utf-8"))["settings"]["occlusion"])
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{truth}: not a graphpose truth file ({exc})") from None
    return SessionEntry(folder, config.name, config.subject.name, config.task or "-", occluded)


def find_sessions(path: str | os.PathLike) -> tuple[list[SessionEntry], list[str]]:
    """The sessions of a study folder (``study.json``) or one session folder: those with a
    reference posture, and the keys of those without (which cannot be compared)."""
    path = Path(path)
    if (path / "session.toml").is_file():
        entries = [_single_session(path)]
    elif (path / "study.json").is_file():
        study = path / "study.json"
        try:
            listed = json.loads(study.read_text(encoding="utf-8"))["sessions"]
            if not isinstance(listed, list):
                raise TypeError("'sessions' is not a list")
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{study}: not a study file ({exc}); expected {{\"sessions\": [...]}}") from None
        entries = []
        for n, item in enumerate(listed):
            try:
                entries.append(SessionEntry(path / item["path"], str(item["path"]), str(item["subject"]),
                                            str(item["task"]), bool(item["occluded"])))
            except (KeyError, TypeError) as exc:
                raise ValueError(f"{study}: session {n} needs path, subject, task and occluded ({exc})") from None
        if len({e.key for e in entries}) != len(entries):
            raise ValueError(f"{study}: a session is listed twice")
    else:
        raise ValueError(f"{path}: neither a session folder (session.toml) nor a study folder (study.json)")
    with_ref = [e for e in entries if _has_reference(e.path)]
    return with_ref, [e.key for e in entries if e not in with_ref]


# --------------------------------------------------------------------------- runs


@dataclass(frozen=True)
class RunSpec:
    """One run: a backend on a session in a sensor mode, with everything it depends on."""

    session: SessionEntry
    backend: str
    mode: str
    seed: int
    particles: int = 500
    burn_in: float = 0.25
    """Fraction of the steps at the start left out of the statistics."""
    risk_samples: int = 64
    """Posterior samples per step for the RULA risk distribution (0: none)."""


@dataclass(frozen=True, eq=False)
class RunResult:
    """What one run gives the statistics and the report (a failed run: ``error`` and timings)."""

    spec: RunSpec
    error: str | None = None
    t: np.ndarray | None = None
    """(T,) every step of the estimate, s."""
    q: np.ndarray | None = None
    """(T, 10) point estimate, rad."""
    center: np.ndarray | None = None
    """(T, 10) posterior mean (``q`` when the backend has none), rad."""
    q_std: np.ndarray | None = None
    """(T, 10) posterior sd, rad, or None."""
    used: np.ndarray | None = None
    """(T,) steps in the statistics: covered by the reference and past the burn-in."""
    deviation_deg: np.ndarray | None = None
    """(S, 10) |estimate - reference| at the used steps, deg."""
    rula_reference: np.ndarray | None = None
    """(S,) RULA grand score of the reference at the used steps."""
    rula_estimate: np.ndarray | None = None
    """(S,) RULA grand score of the estimate."""
    level_probability: np.ndarray | None = None
    """(S, 4) probability of each action level under the posterior, or None."""
    wall_s: float = float("nan")
    session_s: float = float("nan")
    diagnostics: dict[str, Any] = field(default_factory=dict)
    landmark_error_m: dict[str, np.ndarray] | None = None
    """Scored landmark -> (S,) 3D distance from the reference's at the used steps, m, or None."""

    @property
    def ok(self) -> bool:
        return self.error is None

    @property
    def steps(self) -> int:
        return 0 if self.t is None else len(self.t)


def run_seed(seed: int, key: str) -> int:
    """The seed of every run of the session ``key`` (independent of run order and worker)."""
    return int(np.random.SeedSequence([seed, zlib.crc32(key.encode("utf-8"))]).generate_state(1)[0])


def make_specs(sessions: Sequence[SessionEntry], backends: Sequence[str], modes: Sequence[str], seed: int = 0,
               **settings: Any) -> list[RunSpec]:
    """Every (session, backend, mode), session-major."""
    return [RunSpec(s, b, m, run_seed(seed, s.key), **settings) for s in sessions for b in backends for m in modes]


def level_distribution(body, center: np.ndarray, sd: np.ndarray, samples: int,
                       rng: np.random.Generator) -> np.ndarray:
    """(T, 4) probability of each RULA action level per step, postures drawn from N(center, sd^2)
    independently per joint (``samples`` per step)."""
    draws = center[:, None, :] + sd[:, None, :] * rng.standard_normal((len(center), samples, N_JOINTS))
    levels = score_postures(body, draws)[1].action_level
    return np.stack([(levels == k).mean(axis=1) for k in ACTION_LEVELS], axis=1)


def credible_levels(probability: np.ndarray, mass: float = RISK_SET) -> np.ndarray:
    """(T, 4) bool: the smallest set of the most probable levels whose probabilities reach ``mass``."""
    order = np.argsort(-probability, axis=1, kind="stable")
    ranked = np.take_along_axis(probability, order, axis=1)
    before = np.cumsum(ranked, axis=1) - ranked  # mass of the more probable levels
    inside = np.zeros_like(probability, dtype=bool)
    np.put_along_axis(inside, order, before < mass - 1e-12, axis=1)
    return inside


def run_one(spec: RunSpec) -> RunResult:
    """Run one backend on one session in one mode and score it; never raises (errors are kept)."""
    started = time.perf_counter()
    try:
        session = read_session(spec.session.path)
        if session.reference is None:
            raise ValueError(f"{spec.session.path}: no reference posture")
        chosen = backend(spec.backend)
        problem = problem_for_session(session, cast(SensorMode, spec.mode))   # Problem checks the mode
        run_started = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            estimate = chosen.run(session, problem, BackendOptions(seed=spec.seed, particles=spec.particles))
        messages = _reissued(caught, spec)
        wall = float(estimate.diagnostics.get("wall_time_s", time.perf_counter() - run_started))
        ref = session.reference
        covered = (estimate.t >= ref.t[0]) & (estimate.t <= ref.t[-1])
        used = covered & (np.arange(len(estimate.t)) >= int(np.floor(spec.burn_in * len(estimate.t))))
        if not used.any():
            raise ValueError(f"{spec.session.path}: no estimated step inside the reference after the burn-in")
        deviation = joint_deviation_deg(estimate.t[used], estimate.q[used], ref.t, ref.q)
        ref_q = np.column_stack([np.interp(estimate.t[used], ref.t, ref.q[:, j]) for j in range(N_JOINTS)])
        body = session.body
        center = estimate.mean if estimate.mean is not None else estimate.q
        probability = None
        if estimate.q_std is not None and spec.risk_samples > 0:
            probability = level_distribution(body, center[used], estimate.q_std[used], spec.risk_samples,
                                             np.random.default_rng(spec.seed))
        diagnostics = {k: v for k, v in estimate.diagnostics.items() if isinstance(v, (int, float, str, bool))}
        if messages:
            diagnostics["warnings"] = " | ".join(messages)
        return RunResult(spec, None, estimate.t, estimate.q, center, estimate.q_std, used, deviation,
                         score_postures(body, ref_q)[1].final, score_postures(body, estimate.q[used])[1].final,
                         probability, wall, session.duration, diagnostics,
                         reference_landmark_errors(session, estimate.t[used], estimate.q[used], body))
    except Exception as exc:  # noqa: BLE001 -- a failed run is reported, not fatal
        lines = traceback.format_exception_only(type(exc), exc)
        return RunResult(spec, "".join(lines).strip(), wall_s=time.perf_counter() - started)


def _reissued(caught: list[warnings.WarningMessage], spec: RunSpec) -> list[str]:
    """Issue again the warnings a backend gave, each prefixed with the run it came from (in a
    comparison of hundreds of runs a bare "IPOPT returned Maximum_Iterations_Exceeded" names
    no session), and return their messages."""
    messages = []
    for w in caught:
        text = f"{spec.session.key}, {spec.backend}, {spec.mode}: {w.message}"
        warnings.warn_explicit(text, w.category, w.filename, w.lineno)
        messages.append(str(w.message))
    return messages


# --------------------------------------------------------------------------- executing


def check_backends(names: Iterable[str]) -> list[str]:
    """The registry's backends called ``names`` (``all``: every registered one), refusing
    unknown ones (listing the known) and ones that say they are unavailable, before any run."""
    from solvers.registry import BACKENDS, backend

    names = list(names)
    if names == ["all"]:
        names = list(BACKENDS)
    if not names:
        raise ValueError(f"no backend given; available: {', '.join(BACKENDS)}")
    for name in names:
        chosen = backend(name)  # ValueError listing the available ones
        available = getattr(chosen, "available", None)
        problem = available() if callable(available) else None
        if isinstance(problem, str) and problem:  # a backend may report why it cannot run
            raise ValueError(f"backend {name!r} cannot run here: {problem}")
        if available is not None and problem is False:
            raise ValueError(f"backend {name!r} is not available (its solver library is missing)")
    if len(set(names)) != len(names):
        raise ValueError(f"a backend is named twice in {','.join(names)}")
    return names


def check_modes(modes: Iterable[str]) -> list[str]:
    modes = list(modes)
    unknown = [m for m in modes if m not in SENSOR_MODES]
    if unknown or not modes:
        raise ValueError(f"unknown sensor mode(s) {', '.join(unknown) or '(none)'}; "
                         f"choose from {', '.join(SENSOR_MODES)}")
    return modes


def preflight(specs: Sequence[RunSpec], seconds: float = 0.3) -> None:
    """Run each backend once on the first ``seconds`` of the first session, so that a backend
    whose library is missing or that is not implemented is refused before the comparison starts."""
    if not specs:
        return
    session = read_session(specs[0].session.path)
    start = min(s.t[0] for s in (session.robot, session.keypoints) if len(s))
    short = session_until(session, start + seconds)
    for name in dict.fromkeys(s.backend for s in specs):
        try:
            backend(name).run(short, problem_for_session(short, "fused"), BackendOptions(particles=20))
        except (ImportError, NotImplementedError) as exc:
            raise ValueError(f"backend {name!r} cannot run here: {type(exc).__name__}: {exc}") from None
        except Exception:  # noqa: BLE001 -- other failures may be the short excerpt's; the runs report them
            pass


def _dask_client(scheduler):
    try:
        from distributed import Client
    except ImportError:
        raise ValueError("--scheduler needs Dask distributed: pip install 'graphpose[dask]'") from None
    if isinstance(scheduler, Client):
        return scheduler, False
    try:
        return Client(scheduler, timeout=SCHEDULER_TIMEOUT_S), True
    except (OSError, TimeoutError, ValueError) as exc:
        raise ValueError(f"--scheduler {scheduler}: cannot reach the Dask scheduler there within "
                         f"{SCHEDULER_TIMEOUT_S:g} s "
                         f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
                         "; is it running, and is the address tcp://HOST:PORT?") from None


SCHEDULER_TIMEOUT_S = 10.0
"""How long to try to reach a Dask scheduler before giving up."""


def _collect(future, spec: RunSpec) -> RunResult:
    """A future's result; a worker that died (killed, out of memory) becomes a failed run."""
    try:
        return future.result()
    except Exception as exc:  # noqa: BLE001
        return RunResult(spec, f"the worker running it failed: {type(exc).__name__}: {exc}")


def execute(specs: Sequence[RunSpec], workers: int | None = None, scheduler: Any = None,
            progress: Callable[[float], None] | None = None) -> list[RunResult]:
    """Every run, in ``specs`` order: inline (``workers=1``), on a process pool (default: all
    cores), or on a Dask cluster (``scheduler``: its address or a ``distributed.Client``)."""
    specs = list(specs)
    results: list[RunResult | None] = [None] * len(specs)
    done = 0

    def finished(i: int, result: RunResult) -> None:
        nonlocal done
        results[i], done = result, done + 1
        if progress is not None:
            progress(done / max(1, len(specs)))

    if scheduler is not None:
        from distributed import as_completed

        client, own = _dask_client(scheduler)
        try:
            futures = client.map(run_one, specs, pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            for future in as_completed(futures):
                finished(index[future.key], _collect(future, specs[index[future.key]]))
        finally:
            if own:
                client.close()
    elif workers == 1 or len(specs) <= 1:
        for i, spec in enumerate(specs):
            finished(i, run_one(spec))
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        from concurrent.futures import as_completed as completed

        saved = os.environ.get("OMP_NUM_THREADS")
        os.environ["OMP_NUM_THREADS"] = "1"  # one BLAS thread per worker: the runs are the parallelism
        try:
            with ProcessPoolExecutor(workers or os.cpu_count() or 1, multiprocessing.get_context("spawn"),
                                     initializer=use_one_line_warnings) as pool:
                futures = {pool.submit(run_one, spec): i for i, spec in enumerate(specs)}
                for future in completed(futures):
                    finished(futures[future], _collect(future, specs[futures[future]]))
        finally:
            if saved is None:
                os.environ.pop("OMP_NUM_THREADS", None)
            else:
                os.environ["OMP_NUM_THREADS"] = saved
    return results  # type: ignore[return-value]

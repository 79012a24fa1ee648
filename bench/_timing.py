"""What every benchmark script shares: one-core settings and the timer."""

from __future__ import annotations

import os
import time
from collections.abc import Callable

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")   # one core, as the targets are stated


def best_of(repeats: int, function: Callable[[], object]) -> float:
    """The fastest of ``repeats`` calls, seconds (the least disturbed by a busy machine)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def fused_bench_session(duration: float, seed: int = 7):
    """The benches' simulated session (subject 3, task c, seed 7 unless told; keypoints at 10 px),
    its fused problem, and the particle filter's estimate on it with the filter's time (the
    smoothers' warm start and their baseline): ``(sim, problem, pf, pf_s)``."""
    from graphpose.model.problem import problem_for_session
    from graphpose.sim.simulate import SimulationSettings, simulate_session
    from solvers.pf.filter import ParticleFilterConfig, run_particle_filter

    sim = simulate_session(3, "c", seed, SimulationSettings(duration=duration))
    problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
    start = time.perf_counter()
    pf = run_particle_filter(sim.session, problem, ParticleFilterConfig.warm_start(), 0)
    return sim, problem, pf, time.perf_counter() - start


def study_session(i: int, first_seed: int, duration: float, occlusion: bool = False):
    """The ``i``-th simulated session of the offsets studies (subject ``1 + i % 8``, the tasks in
    turn, seed ``first_seed + i``): ``(sim, seed)``."""
    from graphpose.sim.simulate import SimulationSettings, simulate_session
    from graphpose.sim.tasks import TASKS

    seed = first_seed + i
    return simulate_session(1 + i % 8, TASKS[i % len(TASKS)], seed,
                            SimulationSettings(duration=duration, occlusion=occlusion)), seed

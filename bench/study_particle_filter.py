"""The particle filter on the simulated study: deviation from the reference per sensor mode.

Simulates the paper's study (8 subjects x 4 tasks, clear and occluded) from one seed, runs the
particle filter in the three sensor modes (robot, camera, fused) for each variant asked for,
on all cores, and prints the paper's figures (median / 75th percentile / upper whisker of the
absolute joint-angle deviation, pooled over joints, steps, subjects and tasks), the per-joint
medians, the occluded-versus-clear comparison and the run time.

The first quarter of each trial (the filter's convergence from uniform particles) is left out
of the statistics, as in the paper's plots of converged filters; --keep-start counts it.

Run: python bench/study_particle_filter.py [--seed 2026] [--duration 10] [--variants recommended,paper]
Ablation: python bench/study_particle_filter.py --subjects 2 --no-occlusion --modes fused \
    --variants paper,tempered,roughened,manifold,manifold-tempered,recommended
Occlusion (roughening of the joints whose keypoint is hidden; figures in
solvers/particle_filter.py at ParticleFilterConfig.roughening_unobserved):
    python bench/study_particle_filter.py --seed 77 --duration 10 --modes fused \
    --variants gordon,rough-observed,rough-observed-25,rough-preserve
Sensor resetting (figures in solvers/particle_filter.py at ParticleFilterConfig.reset_fraction;
``no-reset`` is the recommended filter without it, ``reset`` with 10 % of the particles, the
recommended filter):
    python bench/study_particle_filter.py --seed 11 --duration 10 --modes fused \
    --variants no-reset,reset,reset-eps2,reset-eps5,reset-it2,reset-05,reset-20
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from concurrent.futures import ProcessPoolExecutor

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from graphpose.joints import JOINTS  # noqa: E402
from graphpose.metrics import joint_deviation_deg, summarise  # noqa: E402
from graphpose.problem import SENSOR_MODES, problem_for_session  # noqa: E402
from graphpose.simulate import SimulationSettings, simulate_session  # noqa: E402
from graphpose.tasks import TASKS  # noqa: E402
from solvers.particle_filter import ParticleFilterConfig, run_particle_filter  # noqa: E402


def _gordon() -> ParticleFilterConfig:
    """The recommended filter before the spread-preserving kernel and sensor resetting."""
    return dataclasses.replace(ParticleFilterConfig.recommended(), unobserved_kernel="scaled", roughening_unobserved=1.0,
                               reset_fraction=0.0)


VARIANTS = {
    # what each remedy buys, one at a time (see solvers/particle_filter.py)
    "paper": ParticleFilterConfig.paper,
    "tempered": lambda: ParticleFilterConfig(likelihood_inflation=4.0),
    "roughened": lambda: ParticleFilterConfig(roughening=0.2, ess_threshold=0.5),
    "manifold": lambda: ParticleFilterConfig(proposal="manifold"),
    "manifold-tempered": lambda: ParticleFilterConfig(proposal="manifold", likelihood_inflation=30.0),
    "recommended": ParticleFilterConfig.recommended,
    # occlusion: the recommended filter with Gordon's roughening of every joint (its previous
    # default), and with less roughening where the keypoints are hidden
    "gordon": lambda: _gordon(),
    "rough-observed": lambda: dataclasses.replace(_gordon(), roughening_unobserved=0.0),
    "rough-observed-25": lambda: dataclasses.replace(_gordon(), roughening_unobserved=0.25),
    "rough-preserve": lambda: dataclasses.replace(_gordon(), unobserved_kernel="preserve"),
    # float32 noise and trig (solvers/particle_filter.py, precision), against "gordon"
    "gordon-f32": lambda: dataclasses.replace(_gordon(), precision="float32"),
    # sensor resetting (solvers/pf_reset.py): the recommended filter with a fraction of the
    # particles drawn around the per-frame inverse kinematics, and its prior probability
    "reset": lambda: _reset(),                      # = recommended
    "reset-05": lambda: _reset(reset_fraction=0.05),
    "reset-20": lambda: _reset(reset_fraction=0.2),
    "reset-eps2": lambda: _reset(reset_probability=1e-2),
    "reset-eps5": lambda: _reset(reset_probability=1e-5),
    "reset-it2": lambda: _reset(reset_iterations=2),
    "no-reset": lambda: dataclasses.replace(ParticleFilterConfig.recommended(), reset_fraction=0.0),
}


def _reset(**options) -> ParticleFilterConfig:
    return dataclasses.replace(ParticleFilterConfig.recommended(), **({"reset_fraction": 0.1} | options))
PAPER = {"fused": (5.0, 10.0, 23.0)}


def run_one(job):
    variant, subject, task, occluded, mode, seed, duration, particles, keep_start = job
    sim = simulate_session(subject, task, seed, SimulationSettings(duration=duration, occlusion=occluded))
    session = sim.session
    config = VARIANTS[variant]()
    if particles:
        config = dataclasses.replace(config, n_particles=particles)
    estimate = run_particle_filter(session, problem_for_session(session, mode), config, seed + subject)
    deviation = joint_deviation_deg(estimate.t, estimate.q, session.reference.t, session.reference.q)
    if not keep_start:
        deviation = deviation[len(deviation) // 4:]
    return job, deviation, estimate.diagnostics["wall_time_s"], estimate.diagnostics["collapses"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--duration", type=float, default=10.0, help="seconds per trial")
    parser.add_argument("--subjects", type=int, default=8)
    parser.add_argument("--variants", default="recommended,paper")
    parser.add_argument("--modes", default=",".join(SENSOR_MODES))
    parser.add_argument("--particles", type=int, default=0, help="override N")
    parser.add_argument("--no-occlusion", action="store_true")
    parser.add_argument("--keep-start", action="store_true")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    variants, modes = args.variants.split(","), args.modes.split(",")
    occlusions = [False] if args.no_occlusion else [False, True]
    jobs = [(v, s, t, o, m, args.seed, args.duration, args.particles, args.keep_start)
            for v in variants for o in occlusions for m in modes
            for s in range(1, args.subjects + 1) for t in TASKS]
    results: dict[tuple, list[np.ndarray]] = {}
    cpu, collapses = 0.0, 0
    started = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        for n, (job, deviation, seconds, collapsed) in enumerate(pool.map(run_one, jobs), 1):
            results.setdefault((job[0], job[3], job[4]), []).append(deviation)
            cpu += seconds
            collapses += collapsed
            print(f"\r[{n}/{len(jobs)}]", end="", flush=True)
    wall = time.perf_counter() - started
    print(f"\n{len(jobs)} runs, seed {args.seed}, {args.subjects} subjects x {len(TASKS)} tasks x {args.duration:g} s; "
          f"filter time {cpu:.0f} s on {args.workers} workers, wall {wall:.0f} s; collapses {collapses}")
    print(f"\n{'variant':<12} {'scene':<9} {'mode':<7} {'median':>7} {'q75':>7} {'whisker':>8}   per-joint median (deg)")
    for (variant, occluded, mode), deviations in results.items():
        d = np.concatenate(deviations)
        s = summarise(d)
        per_joint = " ".join(f"{m:4.1f}" for m in np.median(d, axis=0))
        print(f"{variant:<12} {'occluded' if occluded else 'clear':<9} {mode:<7} {s.median:7.2f} {s.q75:7.2f} "
              f"{s.whisker:8.2f}   {per_joint}")
    print("joints: " + ", ".join(j.name for j in JOINTS))
    print("the paper (robot + OpenPose, real study): median < 5, q75 10, whisker 23 deg")


if __name__ == "__main__":
    main()

"""The particle filter on the simulated study: deviation from the reference per sensor mode.

Simulates the paper's study (8 subjects x 4 tasks, clear and occluded) from one seed, runs the
particle filter in the three sensor modes (robot, camera, fused) for each variant asked for
(``VARIANTS`` below: the paper's filter, each remedy alone, the recommended one, and the
roughening, float32 and sensor-resetting alternatives), on all cores.

Output: per variant and mode the paper's figures (median / 75th percentile / upper whisker of
the absolute joint-angle deviation, pooled over joints, steps, subjects and tasks, beside the
paper's fused figures), the per-joint medians, the occluded-versus-clear comparison and the run
time. The first quarter of each trial (the filter's convergence from uniform particles) is left
out of the statistics, as in the paper's plots of converged filters; --keep-start counts it.
``--filter-stream`` runs another random stream of the filter on the same sessions (is a
difference the variant's or the stream's?); ``--keypoint-std-px 10`` runs the filter on the
smoothers' problem (their warm start).

Run: python bench/study_particle_filter.py [--seed 2026] [--duration 10] [--variants recommended,paper]
Ablation: python bench/study_particle_filter.py --subjects 2 --no-occlusion --modes fused \
    --variants paper,tempered,roughened,manifold,manifold-tempered,recommended
Occlusion (roughening of the joints whose keypoint is hidden):
    python bench/study_particle_filter.py --seed 77 --duration 10 --modes fused \
    --variants gordon,rough-observed,rough-observed-25,rough-preserve
Sensor resetting (``no-reset`` is the recommended filter without it, ``reset`` the recommended
filter) and its gate:
    python bench/study_particle_filter.py --seed 11 --duration 10 --modes fused \
    --variants no-reset,reset,reset-eps2,reset-eps5,reset-it2,reset-05,reset-20
    python bench/study_particle_filter.py --seed 11 --duration 10 --modes fused \
    --variants no-reset,reset,reset-gate3,reset-gate10,reset-gate30
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from concurrent.futures import ProcessPoolExecutor

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from graphpose.app.metrics import joint_deviation_deg, summarise  # noqa: E402
from graphpose.model.joints import JOINTS  # noqa: E402
from graphpose.model.problem import SENSOR_MODES, problem_for_session  # noqa: E402
from graphpose.sim.simulate import SimulationSettings, simulate_session  # noqa: E402
from graphpose.sim.tasks import TASKS  # noqa: E402
from solvers.pf.filter import ParticleFilterConfig, run_particle_filter  # noqa: E402
from solvers.registry import BackendOptions, smoothers_problem  # noqa: E402


def _gordon() -> ParticleFilterConfig:
    """The recommended filter before the spread-preserving kernel and sensor resetting."""
    return dataclasses.replace(ParticleFilterConfig.recommended(), unobserved_kernel="scaled",
                               roughening_unobserved=1.0, reset_fraction=0.0)


VARIANTS = {
    # what each remedy buys, one at a time (see ParticleFilterConfig)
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
    # float32 noise and trig (ParticleFilterConfig.precision), against "gordon"
    "gordon-f32": lambda: dataclasses.replace(_gordon(), precision="float32"),
    # sensor resetting (solvers.pf.reset): the recommended filter with a fraction of the
    # particles drawn around the per-frame inverse kinematics, and its prior probability
    "reset": lambda: _reset(),                      # = recommended
    "reset-05": lambda: _reset(reset_fraction=0.05),
    "reset-20": lambda: _reset(reset_fraction=0.2),
    "reset-eps2": lambda: _reset(reset_probability=1e-2),
    "reset-eps5": lambda: _reset(reset_probability=1e-5),
    "reset-it2": lambda: _reset(reset_iterations=2),
    "no-reset": lambda: dataclasses.replace(ParticleFilterConfig.recommended(), reset_fraction=0.0),
    # the gated reset (reset_gate_nats): a frame draws only when the keypoints contradict the cloud
    "reset-gate3": lambda: _reset(reset_gate_nats=3.0),
    "reset-gate10": lambda: _reset(reset_gate_nats=10.0),
    "reset-gate30": lambda: _reset(reset_gate_nats=30.0),
}


def _reset(**options) -> ParticleFilterConfig:
    return dataclasses.replace(ParticleFilterConfig.recommended(), **({"reset_fraction": 0.1} | options))
PAPER = {"fused": (5.0, 10.0, 23.0)}


def run_one(job):
    variant, subject, task, occluded, mode, seed, duration, particles, keep_start, keypoint_std_px, stream = job
    sim = simulate_session(subject, task, seed, SimulationSettings(duration=duration, occlusion=occluded))
    session = sim.session
    config = VARIANTS[variant]()
    if particles:
        config = dataclasses.replace(config, n_particles=particles)
    problem = problem_for_session(session, mode)
    if keypoint_std_px:         # the smoothers' problem (solvers.registry.smoothers_problem)
        problem = smoothers_problem(problem, BackendOptions(keypoint_std_px=keypoint_std_px))
    estimate = run_particle_filter(session, problem, config, seed + subject + 1000 * stream)
    ref = session.reference
    if ref is None or estimate.mean is None:
        raise ValueError(f"{session.name}: the study needs the simulator's reference and the filter's mean")
    deviations = [joint_deviation_deg(estimate.t, q, ref.t, ref.q) for q in (estimate.q, estimate.mean)]
    if not keep_start:
        deviations = [d[len(d) // 4:] for d in deviations]
    d = estimate.diagnostics
    return job, deviations, d["wall_time_s"], d["collapses"], (d["resets"], d["reset_gated"])


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--duration", type=float, default=10.0, help="seconds per trial")
    parser.add_argument("--subjects", type=int, default=8)
    parser.add_argument("--variants", default="recommended,paper")
    parser.add_argument("--modes", default=",".join(SENSOR_MODES))
    parser.add_argument("--particles", type=int, default=0, help="override N")
    parser.add_argument("--no-occlusion", action="store_true")
    parser.add_argument("--keep-start", action="store_true")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--keypoint-std-px", type=float, default=0.0,
                        help="run the filters on the smoothers' problem: this keypoint deviation, px, for every "
                             "keypoint (the smoothers' warm start runs at 10; 0: the problem's, the paper's)")
    parser.add_argument("--filter-stream", type=int, default=0,
                        help="another random stream of the filters on the same simulated sessions (0: the filter's "
                             "seed is --seed + subject; K: plus 1000 K), for the Monte-Carlo spread of a variant")
    args = parser.parse_args()
    variants, modes = args.variants.split(","), args.modes.split(",")
    occlusions = [False] if args.no_occlusion else [False, True]
    jobs = [(v, s, t, o, m, args.seed, args.duration, args.particles, args.keep_start, args.keypoint_std_px,
             args.filter_stream)
            for v in variants for o in occlusions for m in modes
            for s in range(1, args.subjects + 1) for t in TASKS]
    results: dict[tuple, list[list[np.ndarray]]] = {}
    resets: dict[tuple, np.ndarray] = {}
    cpu, collapses = 0.0, 0
    started = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        for n, (job, deviations, seconds, collapsed, drawn) in enumerate(pool.map(run_one, jobs), 1):
            key = (job[0], job[3], job[4])
            results.setdefault(key, []).append(deviations)
            resets[key] = resets.get(key, np.zeros(2, dtype=int)) + drawn
            cpu += seconds
            collapses += collapsed
            print(f"\r[{n}/{len(jobs)}]", end="", flush=True)
    wall = time.perf_counter() - started
    problem = (f"keypoints at {args.keypoint_std_px:g} px (the smoothers' problem)" if args.keypoint_std_px
               else "the paper's keypoint deviation")
    print(f"\n{len(jobs)} runs, seed {args.seed}, {args.subjects} subjects x {len(TASKS)} tasks x {args.duration:g} s, "
          f"{problem}, filter stream {args.filter_stream}; filter time {cpu:.0f} s on {args.workers} workers, "
          f"wall {wall:.0f} s; collapses {collapses}")
    print("estimate: the most probable particle (the paper's); mean: the posterior mean (the smoothers' warm start); "
          "frames drawn / gated off by the reset")
    print(f"\n{'variant':<12} {'scene':<9} {'mode':<7} {'median':>7} {'q75':>7} {'whisker':>8}   "
          f"{'mean: median':>12} {'q75':>6} {'whisker':>7}  {'drawn':>6} {'gated':>6}   per-joint median (deg)")
    for (variant, occluded, mode), runs in results.items():
        d, d_mean = (np.concatenate([r[k] for r in runs]) for k in (0, 1))
        s, m = summarise(d), summarise(d_mean)
        drawn, gated = resets[variant, occluded, mode]
        per_joint = " ".join(f"{v:4.1f}" for v in np.median(d, axis=0))
        print(f"{variant:<12} {'occluded' if occluded else 'clear':<9} {mode:<7} {s.median:7.2f} {s.q75:7.2f} "
              f"{s.whisker:8.2f}   {m.median:12.2f} {m.q75:6.2f} {m.whisker:7.2f}  {drawn:6d} {gated:6d}   {per_joint}")
    print("joints: " + ", ".join(j.name for j in JOINTS))
    print("the paper (robot + OpenPose, real study): median < 5, q75 10, whisker 23 deg")


if __name__ == "__main__":
    main()

"""Time per particle-filter step, fused mode (a robot sample and a camera frame of 5 keypoints).

For N = 500, 5,000 and 50,000 particles on one core, two filters: the paper's bootstrap step
(predict, robot likelihood, predict, keypoint likelihood, resampling) and the manifold step of
graphpose's default filter (predict, Gauss-Newton move onto the stylus pose and twist,
predict, keypoint likelihood, resampling with roughening) without sensor resetting, and
``recommended``: graphpose's default, the same with sensor resetting (``reset_fraction=0.1``,
solvers/pf_reset.py: the per-frame inverse kinematics and the mixture proposal at each camera
frame); on request (``--filters``) ``reset-ungated`` and ``reset-gated``: the reset without and
with its gate (``reset_gate_nats``, GATE_NATS here), whose median step depends on how many of the
timed frames draw (printed). Each is timed three ways in the same process, so the ratios are not disturbed by how
busy the machine is:

- ``numpy``: the numpy residuals (``compiled=False``; the implementation before the compiled path);
- ``C f64``: the compiled C of the same model (solvers/pf_compiled.py), float64 throughout;
- ``C f32``: the same with ``precision="float32"`` (Box-Muller float32 noise, float32 trig).

Milliseconds per step, the median of --repeats steps on a simulated session. ``--breakdown``
adds what one step of each compiled variant spends where (predict with its random draws, the
draws alone, the likelihood or manifold move (with the joint angles' cosines and sines, which the
compiled loops compute), the
reweighting with the estimate's summary, resampling with roughening; with a reset: the reset at
a frame that draws, its inverse kinematics alone, and the gate's own work), each the fastest of
--repeats calls.

Run: python bench/bench_particle_filter.py [--repeats 20] [--breakdown] [--filters manifold,recommended]
[--sizes 500,5000] (default: bootstrap,manifold,recommended at 500, 5,000, 50,000)
Targets (issue 4): N = 500 under 1 ms, N = 50,000 under 33 ms per step.

Figures (C f64, ms per step at N = 500 / 5,000 / 50,000, ``--repeats 30``, 2-core machine at
load 0.1-1.5, three runs each, before = commit 3b67aa8), after the compiled path's Jacobians
became the analytic ones, its divisions multiplications and its particle loops SIMD lanes
(solvers/pf_compiled.py):

- bootstrap    0.60-0.64 / 4.6-5.1 / 44-45   ->  0.50-0.52 / 3.7-3.9 / 35-36
- manifold     1.20-1.27 / 10.3-10.6 / 103-105  ->  0.71-0.73 / 5.2-5.4 / 52-56
- recommended  1.71-1.85 / 11.7-11.9 / 112-115  ->  1.16-1.22 / 6.2-6.3 / 56-69
- the manifold move alone (``--breakdown``)  0.52 / 5.2 / 52.5  ->  0.08 / 0.75 / 7.3

What the recommended step then spent (``--breakdown``, C f64, N = 500 / 50,000): predict
0.29 / 31 (its normal draws 0.20 / 21), the reset 0.28 / 3.4 (its inverse kinematics 0.08),
resampling with roughening 0.17 / 15.5 (mostly its normal draws), the trig 0.11 / 15, the
reweighting 0.08 / 3.4, the manifold move 0.08 / 8.7, the keypoint likelihood 0.02 / 1.0.

Then (before = 4a2bb14, after = ddd5009; the same process alternately, ``--repeats 30``, load
2.7-2.9 on the 2-core machine: two runs before, three after), with the joint angles' cosines
and sines computed in the compiled loops (glibc's vector cos / sin), the prediction, the
roughening and the systematic resampling as bit-identical C loops on numpy's draws, the glue
of a camera frame and the reweighting trimmed, and the float32 option's Box-Muller compiled:

- bootstrap    C f64 0.50 / 3.69-3.71 / 36.8-37.1  ->  0.37-0.39 / 2.39-2.58 / 23.7-26.8
               C f32 0.40 / 2.56-2.57 / 23.5-24.7  ->  0.29-0.30 / 1.68-1.76 / 15.3-17.9
- manifold     C f64 0.70-0.71 / 5.13-5.16 / 53.5-55.4  ->  0.53-0.56 / 3.85-4.09 / 40.1-42.9
               C f32 0.55 / 3.39-3.41 / 35.9-36.2  ->  0.38-0.40 / 2.40-2.61 / 23.2-24.0
- recommended  C f64 1.15-1.20 / 6.05-6.17 / 58.9-61.2  ->  0.89-0.95 / 4.55-4.81 / 44.7-45.1
               C f32 0.99-1.00 / 4.24-4.38 / 39.2-39.9  ->  0.71-0.75 / 3.12-3.32 / 27.3-28.7

(at load 1.1, f276e68: recommended C f64 0.89 / 4.50 / 41.7, C f32 0.79 / 3.36 / 27.4). The
default filter's estimates are those of 4a2bb14 to ~1e-11 rad (the vector cos / sin, a few
ulp), and bit-identical from the second change on. What the recommended step now spends
(``--breakdown``, C f64, N = 500 / 50,000): predict 0.24 / 24.2 (its normal draws 0.20 / 21.2),
the reset 0.21 / 2.9 (its inverse kinematics 0.06), resampling with roughening 0.15 / 14.8 (its
normal draws ~0.10 / ~10), the manifold move with its trig 0.08 / 7.8, the reweighting 0.07 /
3.0, the keypoint likelihood with its trig 0.02 / 1.5: numpy's normal draws (~10 ns each, 40
per particle and step) are a third of the step at 500 and two thirds at 50,000, so the 33 ms
target at 50,000 needs another random stream (``precision="float32"``: 27-29 ms).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from graphpose.model.observations import keypoint_inputs  # noqa: E402
from graphpose.model.problem import problem_for_session  # noqa: E402
from graphpose.sim.simulate import SimulationSettings, simulate_session  # noqa: E402
from solvers.pf.filter import ParticleFilter, ParticleFilterConfig  # noqa: E402
from solvers.pf.compiled import compiled_model, measurement_vector  # noqa: E402
from solvers.pf.reset import evidence_gap  # noqa: E402

FILTERS = {
    "bootstrap": ParticleFilterConfig,
    "manifold": lambda n_particles: dataclasses.replace(ParticleFilterConfig.recommended(n_particles), reset_fraction=0.0),
    "recommended": ParticleFilterConfig.recommended,
    # the reset with and without its gate (solvers/particle_filter.py, reset_gate_nats)
    "reset-ungated": lambda n_particles: dataclasses.replace(ParticleFilterConfig.recommended(n_particles),
                                                             reset_fraction=0.1, reset_gate_nats=0.0),
    "reset-gated": lambda n_particles: dataclasses.replace(ParticleFilterConfig.recommended(n_particles),
                                                           reset_fraction=0.1, reset_gate_nats=GATE_NATS),
}
GATE_NATS = 10.0
"""The gate's margin of ``reset-gated``."""
PATHS = {
    "numpy": dict(compiled=False),
    "C f64": dict(compiled=True, precision="float64"),
    "C f32": dict(compiled=True, precision="float32"),
}


def _filter(session, config: ParticleFilterConfig) -> ParticleFilter:
    problem = problem_for_session(session, "fused")
    robot = session.robot
    pf = ParticleFilter(problem, config, np.random.default_rng(0), float(robot.t[0]))
    pf.update_robot(float(robot.t[0]), robot.measurement(0))   # first projection, not timed
    return pf


def step_times(session, config: ParticleFilterConfig, repeats: int) -> np.ndarray:
    robot, camera = session.robot, session.keypoints
    pf = _filter(session, config)
    times = []
    for k in range(1, repeats + 1):
        i = min(k * 7, len(robot.t) - 1)
        f = min(k, len(camera.t) - 1)
        t_cam = max(float(camera.t[f]), float(robot.t[i]))
        start = time.perf_counter()
        pf.update_robot(float(robot.t[i]), robot.measurement(i))
        pf.update_camera(t_cam, camera.pixels[f], camera.confidence[f])
        times.append(time.perf_counter() - start)
        pf.t = float(robot.t[i])  # keep replaying the same stretch of the session
    step_times.draws = (pf.stats["resets"], pf.stats["resets"] + pf.stats["reset_gated"])
    return np.array(times)


def _fastest(function, repeats: int) -> float:
    function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return 1e3 * min(times)


def breakdown(session, config: ParticleFilterConfig, repeats: int) -> dict[str, float]:
    """Milliseconds per fused step spent in each part (two predictions and two trig evaluations
    per step: one before each sensor's update)."""
    pf = _filter(session, config)
    robot, camera = session.robot, session.keypoints
    x0, n = pf.x.copy(order="K"), config.n_particles    # keeps the filter's memory order
    m = measurement_vector(robot.measurement(5))
    sensor = pf.problem.keypoints
    pixels = np.ascontiguousarray(np.nan_to_num(camera.pixels[3]).ravel())
    weights = sensor.weights(camera.pixels[3], camera.confidence[3])
    w = np.random.default_rng(2).random(n)
    w /= w.sum()
    log_likelihood = -np.random.default_rng(3).random(n)

    def predict():
        pf.x, pf.t = x0, 0.0
        pf.predict(0.005)

    def reweight():
        pf.x, pf.log_w = x0, np.full(n, -np.log(n))
        pf._reweight(log_likelihood)

    def resample():
        pf.x = x0
        pf._resample(w)

    single = config.precision == "float32"
    if config.proposal == "manifold":
        robot_update = ("manifold move", lambda: pf.fast.project(None, x0, pf._body, pf._robot, m, single))
    else:
        robot_update = ("robot likelihood",
                        lambda: pf.fast.stylus_sum_of_squares(None, x0, pf._body, pf._robot, m, single))
    parts = {
        "predict x2": 2 * _fastest(predict, repeats),
        "  of which draws": 2 * _fastest(lambda: pf._draw_motion_noise(n), repeats),
        robot_update[0]: _fastest(robot_update[1], repeats),
        "keypoint likelihood": _fastest(lambda: pf.fast.keypoint_sum_of_squares(None, pf._body, pf._camera,
                                                                                pixels, weights, q=x0,
                                                                                single=single), repeats),
        "reweight+summary x2": 2 * _fastest(reweight, repeats),
        "resample" + ("+roughen" if config.roughening > 0 else ""): _fastest(resample, repeats),
    }
    if pf.reset is not None:
        pixels3, confidence3 = camera.pixels[3], camera.confidence[3]
        observed, weight = keypoint_inputs(sensor, pixels3, confidence3)

        def reset():
            pf.x, pf.log_w = x0, np.full(n, -np.log(n))
            pf._reset(pixels3, confidence3, observed, weight)

        parts["reset (IK + draw)"] = _fastest(reset, repeats)
        parts["  of which IK"] = _fastest(lambda: pf._refine(pixels3, confidence3, observed, weight), repeats)
        if config.reset_gate_nats > 0:
            refined = pf._refine(pixels3, confidence3, observed, weight)
            squares = pf.fast.keypoint_sum_of_squares(None, pf._body, pf._camera, pixels, weights, q=x0)

            def gate():       # the gate's own work (the cloud's likelihood is computed anyway)
                k2 = config.likelihood_inflation**2
                centre = -0.5 * pf._keypoint_squares(refined[0][None], pixels3, confidence3)[0] / k2
                return evidence_gap(pf.log_w, -0.5 * squares / k2, centre)

            parts["gate"] = _fastest(gate, repeats)
    return parts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--breakdown", action="store_true", help="per-component times of the compiled steps")
    parser.add_argument("--filters", default="bootstrap,manifold,recommended", help=f"of {', '.join(FILTERS)}")
    parser.add_argument("--sizes", default="500,5000,50000", help="particle counts")
    args = parser.parse_args()
    sizes = [int(n) for n in args.sizes.split(",")]
    session = simulate_session(1, "c", 0, SimulationSettings(duration=4.0)).session
    paths = dict(PATHS)
    if compiled_model(problem_for_session(session, "fused").keypoints.landmark_indices) is None:
        print("no CasADi or C compiler: numpy only")
        paths = {"numpy": PATHS["numpy"]}
    filters = {name: FILTERS[name] for name in args.filters.split(",")}
    header = " ".join(f"{f + ' ' + p:>18}" for f in filters for p in paths)
    print(f"ms per fused step (median), ratio = numpy / this path, same process\n{'N':>7} {header}")
    for n in sizes:
        repeats = args.repeats if n < 50_000 else max(3, args.repeats // 4)
        cells, draws = [], []
        for name, make in filters.items():
            base = None
            for path, options in paths.items():
                t = float(np.median(step_times(session, dataclasses.replace(make(n_particles=n), **options),
                                               repeats)))
                base = base or t
                cells.append(f"{1e3 * t:9.2f} ({base / t:4.1f}x)")
                if step_times.draws[1]:
                    draws.append(f"{name} {path} {step_times.draws[0]}/{step_times.draws[1]}")
        print(f"{n:>7} " + " ".join(f"{c:>18}" for c in cells))
        if draws:
            print(f"{'':>7} camera frames the reset drew at / timed: " + ", ".join(draws))
    if args.breakdown and len(paths) > 1:
        for name, make in filters.items():
            for label in ("C f64", "C f32"):
                print(f"\n{name} {label}: ms per fused step by component (fastest of {args.repeats})")
                for n in sizes:
                    config = dataclasses.replace(make(n_particles=n), **PATHS[label])
                    parts = breakdown(session, config, args.repeats if n < 50_000 else max(3, args.repeats // 4))
                    print(f"{n:>7}  " + "  ".join(f"{k} {v:.2f}" for k, v in parts.items()))


if __name__ == "__main__":
    main()

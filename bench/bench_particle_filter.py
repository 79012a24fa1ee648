"""Time per particle-filter step, fused mode (a robot sample and a camera frame of 5 keypoints).

For N = 500, 5,000 and 50,000 particles on one core, the filters of ``--filters``:

- ``bootstrap``: the paper's step (predict, robot likelihood, predict, keypoint likelihood,
  resampling);
- ``manifold``: graphpose's step (predict, Gauss-Newton move onto the stylus pose and twist,
  predict, keypoint likelihood, resampling with roughening) without sensor resetting;
- ``recommended``: the ``pf`` backend's filter, the manifold step with sensor resetting
  (solvers.pf.reset: a per-frame inverse kinematics and the mixture proposal at each camera frame);
- on request ``reset-ungated`` and ``reset-gated``: the reset without and with its gate
  (``reset_gate_nats``), whose median step depends on how many of the timed frames draw.

Each is timed three ways in the same process, so that the ratios are not disturbed by how busy
the machine is: ``numpy`` (the numpy residuals, ``compiled=False``), ``C f64`` (the compiled C of
the same model, solvers.pf.compiled) and ``C f32`` (the same with ``precision="float32"``:
float32 noise and trigonometry). Without CasADi or a C compiler only numpy is timed.

Output: milliseconds per step, the median of --repeats steps on a simulated session, and in
brackets numpy's time over this path's. ``--breakdown`` adds what one step of each compiled
variant spends where (predict with its random draws, the draws alone, the likelihood or manifold
move, the reweighting, resampling with roughening; with a reset: the reset at a frame that draws,
its inverse kinematics alone, the gate), each the fastest of --repeats calls.

Run: python bench/bench_particle_filter.py [--repeats 20] [--breakdown] [--filters manifold,recommended]
     [--sizes 500,5000] (default: bootstrap,manifold,recommended at 500, 5,000, 50,000)
Targets: N = 500 under 1 ms, N = 50,000 under 33 ms per step (a 30 Hz camera).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from graphpose.model.joints import N_JOINTS  # noqa: E402
from graphpose.model.observations import keypoint_inputs  # noqa: E402
from graphpose.model.parameters import measurement_vector  # noqa: E402
from graphpose.model.problem import problem_for_session  # noqa: E402
from graphpose.sim.simulate import SimulationSettings, simulate_session  # noqa: E402
from solvers.numerics.particle_kernels import motion_noise  # noqa: E402
from solvers.pf.compiled import compiled_model  # noqa: E402
from solvers.pf.filter import PREDICT_CHUNK, ParticleFilter, ParticleFilterConfig  # noqa: E402
from solvers.pf.reset import evidence_gap  # noqa: E402

FILTERS = {
    "bootstrap": ParticleFilterConfig,
    "manifold": lambda n_particles: dataclasses.replace(ParticleFilterConfig.recommended(n_particles),
                                                        reset_fraction=0.0),
    "recommended": ParticleFilterConfig.recommended,
    # the reset with and without its gate (ParticleFilterConfig.reset_gate_nats)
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
    fast = pf.fast
    if fast is None:
        raise ValueError("the breakdown times the compiled steps: it needs CasADi and a C compiler (compiled=True)")
    robot, camera = session.robot, session.keypoints
    x0, n = pf.x.copy(order="K"), config.n_particles    # keeps the filter's memory order
    m = measurement_vector(robot.measurement(5))
    sensor = pf.problem.require_keypoints()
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
        robot_update = ("manifold move", lambda: fast.project(None, x0, pf._body, pf._robot, m, single))
    else:
        robot_update = ("robot likelihood",
                        lambda: fast.stylus_sum_of_squares(None, x0, pf._body, pf._robot, m, single))
    parts = {
        "predict x2": 2 * _fastest(predict, repeats),
        "  of which draws": 2 * _fastest(
            lambda: motion_noise(pf.normals, n, PREDICT_CHUNK, np.empty(2 * N_JOINTS * n)), repeats),
        robot_update[0]: _fastest(robot_update[1], repeats),
        "keypoint likelihood": _fastest(lambda: fast.keypoint_sum_of_squares(None, pf._body, pf._camera,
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
            refined = pf._refine(pixels3, confidence3, observed, weight)
            if refined is not None:
                pf._draw(refined)

        parts["reset (IK + draw)"] = _fastest(reset, repeats)
        parts["  of which IK"] = _fastest(lambda: pf._refine(pixels3, confidence3, observed, weight), repeats)
        if config.reset_gate_nats > 0:
            refined = pf._refine(pixels3, confidence3, observed, weight)
            if refined is None:
                raise ValueError("the gate's breakdown needs a camera frame the reset refines (frame 3 got none)")
            squares = fast.keypoint_sum_of_squares(None, pf._body, pf._camera, pixels, weights, q=x0)

            def gate():       # the gate's own work (the cloud's likelihood is computed anyway)
                k2 = config.likelihood_inflation**2
                centre = -0.5 * pf._keypoint_squares(refined[0][None], pixels3, confidence3)[0] / k2
                return evidence_gap(pf.log_w, -0.5 * squares / k2, centre)

            parts["gate"] = _fastest(gate, repeats)
    return parts


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--breakdown", action="store_true", help="per-component times of the compiled steps")
    parser.add_argument("--filters", default="bootstrap,manifold,recommended", help=f"of {', '.join(FILTERS)}")
    parser.add_argument("--sizes", default="500,5000,50000", help="particle counts")
    args = parser.parse_args()
    sizes = [int(n) for n in args.sizes.split(",")]
    session = simulate_session(1, "c", 0, SimulationSettings(duration=4.0)).session
    paths = dict(PATHS)
    if compiled_model(problem_for_session(session, "fused").require_keypoints().landmark_indices) is None:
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

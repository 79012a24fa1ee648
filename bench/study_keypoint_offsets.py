"""Can the smoother estimate the detector's constant keypoint offsets? Joint MAP on the simulated study.

OpenPose's keypoint is not the joint centre: each keypoint of a session is off by a constant
offset (graphpose.openpose_noise: 9 mm per image axis at the subject, measured on real
detections), and on the simulated study it is the largest part of the smoother's error
(``python bench/bench_study.py --keypoint-offset 0``). This script estimates the ten offsets
(five keypoints x two image axes, metres at the subject, zero-mean prior of ``--prior-mm``)
jointly with the trajectory and reports what that buys.

Per session (fused, keypoints at 10 px, the smoother started as ``graphpose estimate`` starts it):

1. the batch smoother as is;
2. the joint MAP of trajectory and offsets by Gauss-Newton on the augmented problem, the offsets
   eliminated exactly: at the current optimum ``X`` (detections corrected by the current offsets
   ``b``), with ``H`` the trajectory's Gauss-Newton information, ``g_j = J^T c_j`` the camera
   rows' coupling to offset ``j`` (:func:`solvers.consider.offset_columns`) and ``S = H^-1 G``,
   the step is ``db = -(Sigma^-1 + W - G^T S)^-1 (grad_b + b / sigma^2)`` (``W`` the offsets' own
   information); the smoother is re-run from ``X - S db`` on the detections corrected by
   ``b + db``, the step halved until the joint cost (the smoother's plus the offsets' prior)
   decreases (``--iterations`` steps at most);
3. the oracle: the detections corrected by the true offsets (their median over the session of
   the detection minus the projected true landmark), smoothed: what knowing them would give.

Printed: per session the median deviation of each, and the estimated against the true offsets
(mm); at the end the pooled median / 75th percentile / upper whisker (deg) of each and, per
keypoint, the RMS of the true offsets and of the estimate's error (an offset is recovered when
its error is well below its own size).

Measured (defaults: 8 x 20 s clear, seed 100, prior 9 mm, 3 steps), median / q75 / whisker:
smoother 2.31 / 4.30 / 9.20 deg, joint MAP 4.30 / 9.04 / 19.82, oracle 0.75 / 1.46 / 3.15. The
offsets cost the smoother two thirds of its error, but the joint MAP cannot take them back: per
keypoint (RMS over the sessions, u | v, mm) the true offsets against the estimate's error are
Neck 6.8 -> 25.7 | 10.6 -> 10.1, RShoulder 8.5 -> 25.2 | 8.7 -> 8.9, RElbow 7.5 -> 17.7 |
3.9 -> 22.0, RWrist 8.6 -> 0.3 | 6.8 -> 0.3, MidHip 8.3 -> 0.4 | 14.7 -> 0.4. The wrist (pinned
by the stylus) and mid-hip (the seated pelvis does not move) offsets are recovered to a
fraction of a millimetre, and they are the ones that do not matter; the neck's, shoulder's and
elbow's trade against the torso's posture and the arm's swivel, which only those keypoints see,
and the MAP of the augmented model (its cost lower than the smoother's) moves the posture
further from the truth. So the constant offsets are a floor of the camera's information, not
something the smoothers leave on the table (the same seed's sessions without them:
``bench/bench_study.py --keypoint-offset 0``).

Run: python bench/study_keypoint_offsets.py [--sessions 8] [--duration 20] [--seed 100]
     [--prior-mm 9] [--iterations 3] [--occlusion]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import _timing  # noqa: F401  (one core)
import numpy as np

from graphpose.joints import N_JOINTS
from graphpose.kinematics import forward_kinematics
from graphpose.metrics import joint_deviation_deg, summarise
from graphpose.problem import problem_for_session
from graphpose.simulate import SimulationSettings, simulate_session
from graphpose.smoothing import SmoothingProblem, initial_trajectory, interpolate
from solvers.consider import offset_columns, offset_information, offset_sensitivities
from solvers.factor_graph import SmootherConfig, _NormalEquations, smooth
from solvers.knot_init import refine_knots
from solvers.particle_filter import ParticleFilterConfig, run_particle_filter

TASKS = "abcd"


def metres_to_pixels(sp: SmoothingProblem, X: np.ndarray) -> np.ndarray:
    """(C, K) pixels per metre at each camera frame's predicted landmarks."""
    sensor = sp.problem.keypoints
    kin = forward_kinematics(sp.problem.body, interpolate(X, sp.camera_attachment)[:, :N_JOINTS])
    depth = sensor.camera.T_camera_world.apply(kin.landmarks[:, list(sensor.landmark_indices)])[..., 2]
    return sensor.camera.fx / np.maximum(depth, 0.1)


def corrected(sp: SmoothingProblem, X: np.ndarray, b: np.ndarray) -> SmoothingProblem:
    """``sp`` with its detections moved by minus the offsets ``b`` (2 K,) m, at ``X``'s depths."""
    shift = b.reshape(-1, 2)[None] * metres_to_pixels(sp, X)[..., None]
    return replace(sp, pixels=sp.pixels - shift)


def map_step(sp: SmoothingProblem, X: np.ndarray, b: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """One Gauss-Newton step of the joint MAP from the optimum ``X`` of ``sp`` (its detections
    already corrected by ``b``): the offsets' step ``db`` (2 K,) and the trajectory's ``-S db``."""
    D, B, _ = _NormalEquations(sp).build(sp.evaluate(X, True))
    columns = offset_columns(sp, X)
    S = offset_sensitivities(sp, X, D, B, columns=columns)
    A = np.eye(len(b)) / sigma**2 + offset_information(columns, S)
    gradient = np.sum(columns.c * columns.residual, axis=0) + b / sigma**2
    db = -np.linalg.solve(A, gradient)
    return db, -np.einsum("jta,j->ta", S, db)


def true_offsets(sim, sp: SmoothingProblem) -> np.ndarray:
    """(2 K,) m: per keypoint and image axis, the median over the session of the detection
    minus the projected true landmark, divided by the pixels per metre there."""
    sensor = sp.problem.keypoints
    points = sim.truth_keypoints3d[:, list(sensor.landmark_indices)]
    uv, _ = sensor.camera.project(points)
    depth = sensor.camera.T_camera_world.apply(points)[..., 2]
    error = (sim.session.keypoints.pixels - uv) / (sensor.camera.fx / depth)[..., None]
    return np.nanmedian(error, axis=0).ravel()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=8, help="simulated sessions (subjects 1.., tasks a-d)")
    parser.add_argument("--duration", type=float, default=20.0, help="session length, s")
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--prior-mm", type=float, default=9.0, help="the offsets' prior deviation per axis, mm")
    parser.add_argument("--iterations", type=int, default=3, help="Gauss-Newton steps of the joint MAP")
    parser.add_argument("--occlusion", action="store_true", help="the occluded sessions")
    args = parser.parse_args()
    sigma = args.prior_mm / 1000.0
    errors = {"smoother": [], "joint MAP": [], "oracle": []}
    true_all, estimated_all = [], []
    for i in range(args.sessions):
        seed = args.seed + i
        sim = simulate_session(1 + i % 8, TASKS[i % 4], seed,
                               SimulationSettings(duration=args.duration, occlusion=args.occlusion))
        problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
        sp = SmoothingProblem.from_session(sim.session, problem)
        pf = run_particle_filter(sim.session, problem, ParticleFilterConfig.warm_start(), seed)
        X0, _ = refine_knots(sp, initial_trajectory(sp.knots, pf.t, pf.mean))
        sp = sp.with_prior(X0[0])
        config = SmootherConfig(marginals=False)
        X, _, diagnostics = smooth(sp, X0, config)
        b, Xb, cost = np.zeros(2 * len(problem.keypoints.std_px)), X, diagnostics["final_cost"]
        for _ in range(args.iterations):
            db, dX = map_step(corrected(sp, Xb, b), Xb, b, sigma)
            for step in 0.5 ** np.arange(6):    # backtracking on the joint cost (smoother's + offsets' prior)
                trial = b + step * db
                Xt, _, d = smooth(corrected(sp, Xb, trial), Xb + step * dX, config)
                trial_cost = d["final_cost"] + 0.5 * float(np.sum((trial / sigma) ** 2))
                if trial_cost < cost:
                    b, Xb, cost = trial, Xt, trial_cost
                    break
            else:
                break
        b_true = true_offsets(sim, sp)
        Xo, _, _ = smooth(corrected(sp, X, b_true), X, config)
        deviations = {}
        for name, Y in (("smoother", X), ("joint MAP", Xb), ("oracle", Xo)):
            e = joint_deviation_deg(sp.knots, Y[:, :N_JOINTS], sim.truth.t, sim.truth.q)
            errors[name].append(np.ravel(e))
            deviations[name] = float(np.median(e))
        true_all.append(b_true)
        estimated_all.append(b)
        print(f"{sim.session.name}: median deg " + ", ".join(f"{k} {v:.2f}" for k, v in deviations.items())
              + "; offsets mm (true -> estimated): "
              + " ".join(f"{1e3 * t:+.0f}>{1e3 * e:+.0f}" for t, e in zip(b_true, b)), flush=True)
    for name, e in errors.items():
        s = summarise(np.concatenate(e))
        print(f"{name}: median {s.median:.2f} / q75 {s.q75:.2f} / whisker {s.whisker:.2f} deg")
    true_all, estimated_all = np.array(true_all), np.array(estimated_all)
    rms = lambda a: np.sqrt(np.mean(a**2, axis=0)).reshape(-1, 2)  # noqa: E731
    size, miss = rms(true_all), rms(estimated_all - true_all)
    print("per keypoint, RMS over sessions of the true offset -> of the estimate's error (mm, u | v): "
          + "; ".join(f"{name} {1e3 * s[0]:.1f}->{1e3 * m[0]:.1f} | {1e3 * s[1]:.1f}->{1e3 * m[1]:.1f}"
                      for name, s, m in zip(problem.keypoints.landmarks, size, miss)))


if __name__ == "__main__":
    main()

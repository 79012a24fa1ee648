"""Joint estimation of session-wide unknowns by the NLP backend, from deliberately wrong values.

For each simulated session (fused):

- ``lengths``: the problem is given segment lengths each off by ``--error`` (alternately + and -,
  torso first); the NLP's prior is centred there (``--prior-std``, relative) and the NLP
  estimates the five lengths with the posture. Printed: every length's error before and after
  (cm) and its reported sd. Unless ``--estimate-offsets``, that sd considers the detector's
  constant keypoint offsets (``--offsets-prior-mm``), as ``graphpose estimate --backend nlp
  --estimate-lengths`` reports it; with it, the offsets are estimated too.
- ``camera``: the problem's camera extrinsics are spoilt by a rotation of ``--camera-deg``
  about a random axis and a translation of ``--camera-m`` in a random direction; the NLP
  estimates the correction. Printed: the remaining rotation (deg) and translation (cm) errors.
- ``time-offset``: the simulated camera's frames are stamped ``--offset`` s early (the frame
  stamped ``t`` was taken at ``t + offset`` on the robot's clock); the NLP estimates the offset
  (zero-mean prior of ``--offset-prior-std``). Printed: the estimate, its reported sd and the
  error in sds; at the end the RMS of those z-scores (about 1 when the sd is honest).

All: the posture's deviation from the simulated truth (median / 75th percentile / upper
whisker, deg) with the wrong values held fixed, with them estimated, and with the true ones
(for the time offset: the same session stamped without it). The particle filter, run on the
wrong problem, is the warm start of every NLP run. ``both`` is lengths and camera; ``all``
adds the time offset.

To tell the estimator from the detector: ``--unbiased`` simulates detections without the
constant offsets, ``--clean`` without any detection error. ``--bound`` prints the lengths'
Cramer-Rao bound at the truth (offsets known and estimated) and the chance that every length
lands within 1 cm; ``--from-truth`` also starts from the true trajectory and prints each
solution's cost per residual type (is the lengths' error the optimum's or the start's?);
``--calibration-psd-scale S`` estimates the lengths under a motion prior S times looser, then the
posture at them.

Run: python bench/study_nlp_calibration.py [--what lengths|camera|time-offset|both|all] [--sessions 4]
     [--duration 30] [--seed 11] [--unbiased | --clean] [--prior-std 0.05] [--offset 0.04] [--offset-prior-std 0.02]
     [--from-truth] [--calibration-psd-scale S] [--estimate-offsets] [--offsets-prior-mm 9] [--bound]
Target (lengths): every length within 1 cm of the truth; the posture better than with the wrong
lengths.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

import _timing  # noqa: F401  (one core)
from graphpose.app.metrics import joint_deviation_deg, summarise
from graphpose.model.estimate import Estimate
from graphpose.model.geometry import Transform, rotation_from_rotvec, rotvec_from_rotation
from graphpose.model.kinematics import SEGMENTS, SegmentLengths
from graphpose.model.problem import problem_for_session
from graphpose.model.smoothing import SmoothingProblem
from graphpose.sim.simulate import SimulationSettings, simulate_session
from graphpose.sim.tasks import TASKS
from solvers.nlp.solver import LengthPrior, NlpConfig, unknowns_covariance_at
from solvers.pf.filter import ParticleFilterConfig, run_particle_filter
from solvers.registry import run_nlp


def _stats(estimate, truth) -> tuple[str, float]:
    s = summarise(joint_deviation_deg(estimate.t, estimate.q, truth.t, truth.q))
    return f"{s.median:4.1f}/{s.q75:4.1f}/{s.whisker:5.1f}", s.median


def _cost_parts(session, problem, estimate, lengths, prior_std: float) -> str:
    """The cost per residual type at ``estimate`` with ``lengths``, and the lengths' prior
    (:class:`solvers.nlp.solver.LengthPrior` around ``problem``'s lengths)."""
    with_lengths = replace(problem, body=replace(problem.body, lengths=SegmentLengths(*map(float, lengths))))
    X = np.concatenate([estimate.q, estimate.qdot], axis=1)
    parts = SmoothingProblem.from_session(session, with_lengths).evaluate(X, jacobians=False).parts
    prior = LengthPrior.around(problem.body.lengths, prior_std)
    parts["length prior"] = 0.5 * float(np.sum(((lengths - prior.mean) / prior.std) ** 2))
    return " ".join(f"{k} {v:.1f}" for k, v in parts.items() if k != "limits" or v > 0)


def lengths_bound(sim, problem, prior_std: float, offsets_std_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(5, 5) the lengths' covariance bound (m^2) on ``sim`` 's data, the detector's offsets known
    (the detections corrected by the true ones) and estimated (zero-mean prior ``offsets_std_m``):
    the Laplace covariance of the NLP's linearised model at the truth
    (:func:`solvers.nlp.solver.unknowns_covariance_at`), the lengths' prior ``prior_std`` centred on the
    truth. It is the spread of an efficient estimator of these data (the Bayesian Cramer-Rao
    bound of the linearised, Gaussian model); the estimator here starts from a prior centred on
    the wrong lengths, and its robust loss weighs the detections by its own residuals."""
    from graphpose.model.keypoint_offsets import corrected
    from graphpose.model.smoothing import initial_trajectory
    from study_keypoint_offsets import true_offsets

    sp = SmoothingProblem.from_session(sim.session, problem)
    X = initial_trajectory(sp.knots, sim.truth.t, sim.truth.q)
    sp = sp.with_prior(X[0])
    b = true_offsets(sim, sp)
    n = len(SEGMENTS)
    config = NlpConfig(estimate_lengths=True, length_prior_std=prior_std)
    known = unknowns_covariance_at(corrected(sp, X, b), X, config)
    estimated = unknowns_covariance_at(sp, X, replace(config, estimate_keypoint_offsets=True,
                                                      keypoint_offset_std_m=offsets_std_m), b)
    return known[:n, :n], estimated[:n, :n]


def _within(covariance: np.ndarray, tolerance: float, draws: int = 200_000) -> float:
    """P(every length within ``tolerance``) for zero-mean Gaussian errors of ``covariance`` (the
    lengths' errors are correlated: Monte Carlo, a fixed stream)."""
    errors = np.random.default_rng(0).multivariate_normal(np.zeros(len(covariance)), covariance, draws)
    return float(np.mean(np.all(np.abs(errors) < tolerance, axis=1)))


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("--what", choices=["lengths", "camera", "time-offset", "both", "all"], default="lengths")
    parser.add_argument("--sessions", type=int, default=4, help="simulated sessions (subjects 1.., tasks a-d)")
    parser.add_argument("--duration", type=float, default=30.0, help="session length, s")
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--error", type=float, default=0.10, help="relative error of the given lengths")
    parser.add_argument("--prior-std", type=float, default=NlpConfig().length_prior_std,
                        help="relative deviation of the lengths' prior (centred on the wrong lengths)")
    parser.add_argument("--camera-deg", type=float, default=2.0, help="rotation spoiling the extrinsics, deg")
    parser.add_argument("--camera-m", type=float, default=0.03, help="translation spoiling the extrinsics, m")
    parser.add_argument("--offset", type=float, default=0.04,
                        help="camera-robot time offset simulated, s (frame stamped t taken at t + offset)")
    parser.add_argument("--offset-prior-std", type=float, default=NlpConfig().time_offset_prior_std,
                        help="deviation of the time offset's zero-mean prior, s")
    parser.add_argument("--unbiased", action="store_true",
                        help="simulate OpenPose without its constant per-keypoint offsets (9 mm s.d. per axis by "
                             "default), to separate the estimator from the detector's bias")
    parser.add_argument("--clean", action="store_true",
                        help="simulate OpenPose without any detection error (no offsets, jitter, outliers, misses "
                             "or swaps), to separate the estimator from the detector")
    parser.add_argument("--calibration-psd-scale", type=float, default=1.0, metavar="S",
                        help="lengths: estimate them with the motion prior's spectral density times S, then the "
                             "posture at them with the prior as is (two NLP solves; 1: one joint solve)")
    parser.add_argument("--estimate-offsets", action="store_true",
                        help="estimate the detector's constant keypoint offsets too "
                             "(NlpConfig.estimate_keypoint_offsets, prior --offsets-prior-mm)")
    parser.add_argument("--offsets-prior-mm", type=float, default=9.0,
                        help="the detector's keypoint offsets' deviation per image axis, mm: their prior with "
                             "--estimate-offsets, else considered in the lengths' reported sd")
    parser.add_argument("--bound", action="store_true",
                        help="lengths: also print the lengths' Cramer-Rao bound at the truth, with the detector's "
                             "offsets known and estimated, and the chance that every length lands within 1 cm")
    parser.add_argument("--from-truth", action="store_true",
                        help="lengths: also start the joint estimate from the true trajectory (lengths still from "
                             "the wrong ones), and print each solution's cost per residual type: whether the "
                             "lengths' error is the optimum's or the start's, and which term pays for it")
    args = parser.parse_args()
    lengths, camera = args.what in ("lengths", "both", "all"), args.what in ("camera", "both", "all")
    offset = args.what in ("time-offset", "all")
    signs = np.array([1, -1, 1, -1, 1])[: len(SEGMENTS)]
    rng = np.random.default_rng(args.seed)
    worst_length, worst_angle, worst_shift, improved = [], [], [], 0
    offset_errors, offset_z, length_z, length_z_white, within = [], [], [], [], []
    # the offsets estimated, or (the default) considered in the lengths' reported sd
    offsets = {"estimate_keypoint_offsets": args.estimate_offsets,
               "keypoint_offset_std_m": args.offsets_prior_mm / 1000.0}
    print("deviation median/q75/whisker deg: wrong fixed | estimated | true")
    for i in range(args.sessions):
        settings = SimulationSettings(duration=args.duration)
        if args.unbiased:
            settings = replace(settings, openpose=replace(settings.openpose, bias_m=0.0))
        if args.clean:
            settings = replace(settings, openpose=replace(settings.openpose.scaled(0.0), outlier_rate=0.0,
                                                          miss_rate=0.0, swap_rate=0.0))
        synced = simulate_session(i + 1, TASKS[i % len(TASKS)], args.seed, settings)
        # The same trial (same random streams) with the camera's stamps off by the offset.
        sim = simulate_session(i + 1, TASKS[i % len(TASKS)], args.seed,
                               replace(settings, camera_time_offset_s=args.offset)) if offset else synced
        true_problem = problem_for_session(sim.session, "fused", keypoint_std_px=(10.0,) * 5)
        problem, notes = true_problem, []
        if lengths:
            wrong = SegmentLengths(*map(float, sim.session.body.lengths.as_array() * (1 + args.error * signs)))
            problem = replace(problem, body=replace(problem.body, lengths=wrong))
        T_true = sim.session.camera.require_extrinsics()
        if camera:
            axis, direction = rng.normal(size=3), rng.normal(size=3)
            spoil = Transform(rotation_from_rotvec(np.deg2rad(args.camera_deg) * axis / np.linalg.norm(axis)),
                              args.camera_m * direction / np.linalg.norm(direction))
            sensor = problem.require_keypoints()
            problem = replace(problem, keypoints=replace(sensor, camera=sensor.camera.with_extrinsics(spoil @ T_true)))
        started = time.perf_counter()
        pf = run_particle_filter(sim.session, problem, ParticleFilterConfig.warm_start(), args.seed)
        fixed = run_nlp(sim.session, problem, NlpConfig(marginals=False), args.seed, initial=pf)
        joint = run_nlp(sim.session, problem, NlpConfig(estimate_lengths=lengths, estimate_camera=camera,
                                                        estimate_time_offset=offset, length_prior_std=args.prior_std,
                                                        time_offset_prior_std=args.offset_prior_std, marginals=False,
                                                        **offsets),
                        args.seed, initial=pf)
        if lengths and args.calibration_psd_scale != 1:
            # Two stages: the lengths under a looser motion prior, then the posture at them.
            loose = replace(problem, motion=replace(problem.motion, acceleration_psd=tuple(
                args.calibration_psd_scale * np.asarray(problem.motion.acceleration_psd))))
            calibration = run_nlp(sim.session, loose, NlpConfig(estimate_lengths=True, length_prior_std=args.prior_std,
                                                                marginals=False, **offsets), args.seed, initial=pf)
            calibrated = SegmentLengths(*(calibration.diagnostics["segment_lengths_m"][s] for s in SEGMENTS))
            joint = run_nlp(sim.session, replace(problem, body=replace(problem.body, lengths=calibrated)),
                            NlpConfig(marginals=False, **offsets), args.seed, initial=calibration)
            joint.diagnostics["segment_lengths_m"] = calibration.diagnostics["segment_lengths_m"]
            joint.diagnostics["segment_lengths_std_m"] = calibration.diagnostics.get("segment_lengths_std_m")
        exact = run_nlp(synced.session, true_problem, NlpConfig(marginals=False), args.seed, initial=pf)
        if lengths and args.from_truth:
            truth_start = Estimate(sim.truth.t, sim.truth.q, np.zeros_like(sim.truth.q), backend="truth")
            from_truth = run_nlp(sim.session, problem, NlpConfig(estimate_lengths=True, length_prior_std=args.prior_std,
                                                                 marginals=False), args.seed, initial=truth_start)
            true = sim.session.body.lengths.as_array()
            L_truth = np.array([from_truth.diagnostics["segment_lengths_m"][s] for s in SEGMENTS])
            L_joint = np.array([joint.diagnostics["segment_lengths_m"][s] for s in SEGMENTS])
            notes.append("from the truth: lengths cm " + ", ".join(f"{e:+.1f}" for e in 100 * (L_truth - true))
                         + f", deviation {_stats(from_truth, sim.truth)[0]}; cost at the joint estimate: "
                         + _cost_parts(sim.session, problem, joint, L_joint, args.prior_std)
                         + "; at the true lengths' optimum: " + _cost_parts(sim.session, problem, exact, true,
                                                                            args.prior_std))
        if lengths:
            true = sim.session.body.lengths.as_array()
            estimated = np.array([joint.diagnostics["segment_lengths_m"][s] for s in SEGMENTS])
            before, after = 100 * (problem.body.lengths.as_array() - true), 100 * (estimated - true)
            worst_length.append(np.max(np.abs(after)))
            std = joint.diagnostics.get("segment_lengths_std_m")
            if std is not None:
                length_z.extend(after / (100 * np.array([std[s] for s in SEGMENTS])))
            white = joint.diagnostics.get("segment_lengths_std_white_m")
            if white is not None:
                length_z_white.extend(after / (100 * np.array([white[s] for s in SEGMENTS])))
            notes.append("lengths cm (" + ", ".join(SEGMENTS) + "): " +
                         ", ".join(f"{b:+.1f}->{a:+.1f}" for b, a in zip(before, after)) +
                         ("" if std is None else " (reported sd " + ", ".join(f"{100 * std[s]:.1f}" for s in SEGMENTS)
                          + " cm" + ("" if white is None else "; without the offsets considered "
                                     + ", ".join(f"{100 * white[s]:.1f}" for s in SEGMENTS)) + ")"))
        if lengths and args.bound:
            known, unknown = lengths_bound(sim, true_problem, args.prior_std, args.offsets_prior_mm / 1000.0)
            within.append(_within(unknown, 0.01))
            notes.append("bound sd cm, offsets known: " + ", ".join(f"{100 * s:.2f}" for s in np.sqrt(np.diag(known)))
                         + f" (P all within 1 cm {_within(known, 0.01):.2f}); offsets estimated: "
                         + ", ".join(f"{100 * s:.2f}" for s in np.sqrt(np.diag(unknown)))
                         + f" (P {within[-1]:.2f})")
        if camera:
            c = joint.diagnostics["camera_correction"]
            R = np.array(c["T_camera_world"]["rotation"])
            t = np.array(c["T_camera_world"]["translation_m"])
            angle = np.rad2deg(np.linalg.norm(rotvec_from_rotation(R @ T_true.rotation.T)))
            # Compare camera centres (the translation of T_camera_world mixes in the rotation).
            shift = np.linalg.norm(-R.T @ t - (-T_true.rotation.T @ T_true.translation))
            worst_angle.append(angle)
            worst_shift.append(shift)
            notes.append(f"camera: spoilt {args.camera_deg:.1f} deg / {100 * args.camera_m:.1f} cm -> "
                         f"{angle:.2f} deg / centre {100 * shift:.1f} cm")
        if offset:
            o = joint.diagnostics["time_offset"]
            error = o["offset_s"] - args.offset
            offset_errors.append(error)
            z = error / o["std_s"] if "std_s" in o else float("nan")
            offset_z.append(z)
            notes.append(f"time offset: {1e3 * args.offset:+.1f} -> {1e3 * o['offset_s']:+.1f} +- "
                         f"{1e3 * o.get('std_s', float('nan')):.1f} ms (error {z:+.1f} sd, {o['solves']} solves)")
        (a, m_fixed), (b, m_joint), (c_, _) = (_stats(fixed, sim.truth), _stats(joint, sim.truth),
                                               _stats(exact, sim.truth))
        improved += m_joint < m_fixed
        print(f"{sim.session.name}: {a} | {b} | {c_}  ({time.perf_counter() - started:.0f} s); " + "; ".join(notes),
              flush=True)
    if lengths:
        print(f"largest length error after estimation: {max(worst_length):.2f} cm (target 1 cm)")
        if length_z:
            print(f"lengths: RMS of error / reported sd {np.sqrt(np.mean(np.square(length_z))):.2f}, "
                  f"largest {np.max(np.abs(length_z)):.1f}"
                  + ("" if not length_z_white else "; without the offsets considered "
                     f"{np.sqrt(np.mean(np.square(length_z_white))):.2f}, "
                     f"largest {np.max(np.abs(length_z_white)):.1f}"))
    if camera:
        print(f"largest camera error after estimation: {max(worst_angle):.2f} deg, "
              f"centre {100 * max(worst_shift):.1f} cm")
    if offset:
        e = 1e3 * np.array(offset_errors)
        print(f"time offset error: mean {e.mean():+.1f} ms, largest {np.max(np.abs(e)):.1f} ms; "
              f"RMS of error / reported sd {np.sqrt(np.nanmean(np.square(offset_z))):.2f}")
    if within:
        print(f"the bound, offsets estimated: every length of every session within 1 cm with probability "
              f"{np.prod(within):.2f}")
    print(f"deviation median improved in {improved} of {args.sessions} sessions")


if __name__ == "__main__":
    main()

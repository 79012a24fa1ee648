"""How small could the fused smoother's deviation be, given the detector's constant keypoint offsets? A bound.

OpenPose's keypoint is not the joint centre: every keypoint of a session is off by a constant
offset (graphpose.sim.detector_noise). This script asks how much of the deviation *any*
estimator could take back. Per session of the simulated study (the same sessions, seeds and
backends as ``bench/bench_study.py``: the ``pf`` backend, then the smoother from its estimate,
fused), at the smoother's optimum, from its Gauss-Newton information (solvers.numerics.consider):

- ``white``: the marginals of the smoother that does not estimate the offsets
  (``--no-offset-estimate``), as if the detections' errors were white;
- ``offsets ignored``: plus the consider covariance of the offsets (what that smoother reports;
  compare bench/nees_smoother.py);
- ``offsets estimated``: the trajectory's covariance had the ten offsets been estimated jointly
  with it under their prior (the augmented information's inverse). In a linear-Gaussian model
  this is the Bayesian Cramer-Rao bound, and for Gaussian posteriors the posterior mean also
  maximises the probability of every symmetric interval per joint and knot (Anderson's lemma), so
  no estimator's pooled median, quartile or whisker of |deviation| is smaller in expectation. It
  is the bound of the *linearised smoother's model* (its 10 px white keypoints, its
  constant-velocity prior; ``--psd-scale`` shows how it moves with that prior), not of the
  simulator's exact noise.

Output: each covariance's pooled median / 75th percentile / upper whisker of |deviation| (the box
plot of zero-mean normal draws with its per-joint, per-knot deviations, ``--draws`` per entry, on
the steps the comparison scores), clear and occluded, next to the actual figures of the filter
and of the smoother both ways; and how many of the ten offset directions the data inform less
than the prior does (per session's median). An actual figure near its prediction means the model
explains the error; an estimator above the bound has room left.

Run: python bench/study_offset_bound.py [--subjects 8] [--duration 20] [--seed 1] [--no-occlusion]
     [--offset-mm 9] [--psd-scale 1] [--workers N] [--draws 20]
"""

from __future__ import annotations

import argparse
import os
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

import _timing  # noqa: F401  (one core per worker)
from graphpose.app import compare
from graphpose.app.cli.main import main as graphpose
from graphpose.app.metrics import joint_deviation_deg, summarise
from graphpose.io.session_folder import read_session
from graphpose.model.joints import JOINTS, N_JOINTS
from graphpose.model.problem import problem_for_session
from graphpose.model.smoothing import SmoothingConfig, SmoothingProblem
from solvers.factor_graph.config import SmootherConfig
from solvers.numerics.consider import (
    consider_covariance,
    estimated_offsets_covariance,
    offset_columns,
    offset_information,
    offset_sensitivities,
)
from solvers.numerics.gtsam_graphs import UNOBSERVED_REGULARISATION, marginal_covariances
from solvers.numerics.normal_equations import NormalEquations
from solvers.registry import BackendOptions, backend, run_smoother, smoothers_problem

COVARIANCES = ("white", "offsets ignored", "offsets estimated")


def session_figures(path: str, key: str, seed: int, offset_m: float, psd_scale: float, burn_in: float) -> dict:
    """One session: the filter's and the smoother's deviations (deg) and the three covariances'
    per-joint deviations (deg) on the scored steps, and the offsets' information eigenvalues."""
    session = read_session(Path(path))
    problem = problem_for_session(session, "fused")
    if psd_scale != 1.0:
        problem = replace(problem, motion=replace(problem.motion, acceleration_psd=tuple(
            psd_scale * np.asarray(problem.motion.acceleration_psd))))
    options = BackendOptions(seed=seed, keypoint_offset_std_m=offset_m)
    pf = backend("pf").run(session, problem, options)
    # The smoother that does not estimate the offsets (the covariances are its model's), and the
    # smoother backend as it is in fused mode (registry._smoother: it estimates them), both from
    # the filter just run.
    config = SmootherConfig(smoothing=SmoothingConfig(), keypoint_offset_std_m=offset_m)
    sproblem = smoothers_problem(problem, options)
    sm = run_smoother(session, sproblem, replace(config, estimate_keypoint_offsets=False), seed, initial=pf)
    est = run_smoother(session, sproblem, config, seed, initial=pf)
    X = np.column_stack([sm.q, sm.qdot])
    sp = SmoothingProblem.from_session(session, sproblem, config.smoothing).with_prior(X[0])  # centre immaterial
    ev = sp.evaluate(X, True)
    shift = 0.0
    try:
        P = marginal_covariances(sp, ev)
    except RuntimeError:   # an unobserved direction, regularised as the smoother does
        shift = UNOBSERVED_REGULARISATION
        P = marginal_covariances(sp, ev, shift)
    D, B, _ = NormalEquations(sp).build(ev)
    columns = offset_columns(sp, X)
    S = offset_sensitivities(sp, X, D, B, shift, columns)
    information = offset_information(columns, S)
    covariances = {"white": P, "offsets ignored": P + consider_covariance(S, offset_m),
                   "offsets estimated": P + estimated_offsets_covariance(S, information, offset_m)}
    ref = session.reference
    if ref is None:
        raise ValueError(f"{path}: the study scores against the session's reference posture, it has none")

    def used(t: np.ndarray) -> np.ndarray:          # compare.run_one's scored steps
        covered = (t >= ref.t[0]) & (t <= ref.t[-1])
        return covered & (np.arange(len(t)) >= int(np.floor(burn_in * len(t))))

    pf_used, sm_used = used(pf.t), used(sm.t)
    out = {"key": key, "occluded": key.startswith("occluded"),
           "pf": joint_deviation_deg(pf.t[pf_used], pf.q[pf_used], ref.t, ref.q),
           "smoother": joint_deviation_deg(sm.t[sm_used], sm.q[sm_used], ref.t, ref.q),
           "estimating": joint_deviation_deg(est.t[sm_used], est.q[sm_used], ref.t, ref.q),
           "blind": int(np.sum(np.linalg.eigvalsh(offset_m**2 * 0.5 * (information + information.T)) < 1.0))}
    for name, C in covariances.items():
        out[name] = np.rad2deg(np.sqrt(np.maximum(np.diagonal(C, axis1=1, axis2=2)[sm_used, :N_JOINTS], 0.0)))
    return out


def predicted(std_deg: np.ndarray, draws: int, rng: np.random.Generator):
    """Box-plot figures of |N(0, std^2)| pooled over every entry of ``std_deg`` (``draws`` each)."""
    return summarise(std_deg.ravel()[:, None] * rng.standard_normal((std_deg.size, draws)))


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("--subjects", type=int, default=8)
    parser.add_argument("--duration", type=float, default=20.0, help="seconds per session")
    parser.add_argument("--seed", type=int, default=1, help="the study's seed (bench_study.py's)")
    parser.add_argument("--no-occlusion", action="store_true", help="only the clear sessions")
    parser.add_argument("--offset-mm", type=float, default=9.0,
                        help="the offsets' deviation assumed by the covariances, mm per image axis (the simulator's)")
    parser.add_argument("--psd-scale", type=float, default=1.0,
                        help="scale of the motion prior's spectral density, for the smoother and its covariances")
    parser.add_argument("--draws", type=int, default=20, help="normal draws per joint and knot for the box plots")
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args()
    offset_m = args.offset_mm / 1000.0
    with tempfile.TemporaryDirectory(prefix="study_offset_bound.") as tmp:
        study = Path(tmp) / "study"
        graphpose(["simulate-study", str(study), "--subjects", str(args.subjects), "--duration", str(args.duration),
                   "--seed", str(args.seed)] + (["--no-occlusion"] if args.no_occlusion else []))
        sessions, _ = compare.find_sessions(study)
        burn_in = compare.RunSpec.__dataclass_fields__["burn_in"].default
        jobs = [(str(s.path), s.key, compare.run_seed(args.seed, s.key), offset_m, args.psd_scale, burn_in)
                for s in sessions]
        with ProcessPoolExecutor(args.workers or os.cpu_count()) as pool:
            results = []
            for r in pool.map(session_figures, *zip(*jobs)):
                results.append(r)
                print(f"{r['key']}: median deg pf {np.median(r['pf']):.2f}, smoother {np.median(r['smoother']):.2f}, "
                      f"estimating the offsets {np.median(r['estimating']):.2f}; "
                      f"predicted median |dev| (0.674 sd) " + ", ".join(
                          f"{c} {0.674 * np.median(r[c]):.2f}" for c in COVARIANCES)
                      + f"; offset directions the data inform less than the prior: {r['blind']} of 10", flush=True)
    rng = np.random.default_rng(0)
    scenes = ["clear", "occluded"] if any(r["occluded"] for r in results) else ["clear"]
    figures = {}
    print(f"\npooled median / q75 / whisker, deg (fused; offsets {args.offset_mm:g} mm, "
          f"motion prior x{args.psd_scale:g})")
    for scene in scenes:
        runs = [r for r in results if r["occluded"] == (scene == "occluded")]
        rows = {"pf (actual)": summarise(np.concatenate([r["pf"] for r in runs])),
                "smoother, offsets ignored (actual)": summarise(np.concatenate([r["smoother"] for r in runs])),
                "smoother, offsets estimated (actual)": summarise(np.concatenate([r["estimating"] for r in runs]))}
        for c in COVARIANCES:
            rows[f"smoother's model, {c}"] = predicted(np.concatenate([r[c] for r in runs]), args.draws, rng)
        figures[scene] = rows
        pf = rows["pf (actual)"]
        print(f"{scene} ({len(runs)} sessions):")
        for name, s in rows.items():
            print(f"  {name:38s} {s.median:6.2f} / {s.q75:6.2f} / {s.whisker:6.2f}   "
                  f"x{s.median / pf.median:.2f} / x{s.whisker / pf.whisker:.2f} the filter's median / whisker")
        bound = np.concatenate([r["offsets estimated"] for r in runs])
        actual = np.concatenate([r["smoother"] for r in runs])
        estimating = np.concatenate([r["estimating"] for r in runs])
        print("  per joint, median deg, smoother (offsets ignored | estimated) | bound: " + ", ".join(
            f"{j.name} {np.median(actual[:, i]):.1f}|{np.median(estimating[:, i]):.1f}|"
            f"{predicted(bound[:, i], args.draws, rng).median:.1f}"
            for i, j in enumerate(JOINTS)))
        print(f"  offset directions the data inform less than the prior: median "
              f"{np.median([r['blind'] for r in runs]):.0f} of 10 per session")
    if "occluded" in figures:
        for name in figures["clear"]:
            c, o = figures["clear"][name], figures["occluded"][name]
            print(f"occluded / clear median, {name}: {o.median / c.median:.2f}")


if __name__ == "__main__":
    main()

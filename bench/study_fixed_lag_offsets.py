"""Where the fixed-lag smoother's gap to the batch smoother comes from: the keypoint offsets known online.

Both estimate OpenPose's constant keypoint offsets with the posture (fused; the batch smoother
from the whole session, :mod:`solvers.factor_graph.keypoint_offsets`, the fixed-lag one online from the
frames so far, ``FixedLagConfig.keypoint_offset_std_m``). Per simulated session (fused,
keypoints at the smoothers' 10 px, 1 s lag), this runs:

1. the fixed-lag smoother as the ``fixed-lag`` backend configures it (lagged estimates);
2. the batch smoother (``SmootherConfig``, from its warm-start filter);
3. the fixed-lag smoother given the batch smoother's offsets (``FixedLagConfig.keypoint_offsets_prior_m``
   at them, prior deviation ``--given-std-mm``): what knowing the offsets would give online;
4. the batch smoother on the first ``--early`` seconds only: how far its offsets are from the
   whole session's, i.e. how well the first seconds fix them.

Printed: per session the median deviations (deg) of 1-3 and the offsets' differences; pooled, the
median / q75 / whisker of 1-3 after the first second (the batch's at the same frames), the ratios
to the batch's median, and the same in the first and the second half of the sessions.

Measured (defaults: 8 x 20 s, seed 500), median / q75 / whisker deg after the first second: the
fixed-lag smoother 1.85 / 3.40 / 7.37 (1.21x the batch's median; 1.30x in the sessions' first
halves, 1.14x in their second), the batch smoother 1.53 / 3.05 / 6.62, the fixed-lag smoother
given the batch's offsets 1.53 / 3.06 / 6.66 (1.00x in either half): given the offsets, the
fixed-lag smoother's 1 s lag loses nothing here, and its gap is its online estimate of them.
That estimate comes from the frames so far (worst in the first half), and even at the end of a
session, when it has seen every frame, it is 0.5-2.7 mm RMS from the batch's (the marginalised
frames' rows stay linearised at the postures and weights they had then); the batch smoother on
the first 5 s alone is 1.3-5.5 mm RMS from the whole session's. The offsets trade against the
posture along a direction the data hardly fix, so millimetres matter: S01_a loses 1.9 deg of
median online with its offsets 2.7 mm RMS off. Per session the online estimate is not always the
worse: in three of the eight the fixed-lag smoother is 0.4-1.1 deg better than the batch. (At
the knots' earlier relinearisation threshold, 0.005 rad: 2.03 / 3.59 / 7.72, 1.33x; given the
offsets 1.53 / 3.06 / 6.64.)

Longer sessions do not close the gap (``--duration 60``, 8 x 60 s, seed 500): the fixed-lag
smoother 1.43 / 2.70 / 5.82 deg, 1.20x the batch's 1.20 / 2.34 / 5.07 (1.29x in the first
halves, 1.11x in the second), given the batch's offsets 1.24 / 2.44 / 5.28 (1.04x); its offsets
at the end 1.4-2.6 mm RMS from the batch's, and per session 0.5-1.1 deg better than the batch in
two of the eight, 0.1-0.9 deg worse in the others.

The fixed-lag smoother's own loosening of the motion prior is not the lever (``--online-psd-scale``,
seeds 500 / 600): x10 1.50x / 1.31x the batch's median, x30 1.42x / 1.40x, x100 (the default,
as the batch's) 1.21x / 1.20x, x300 1.39x / 1.26x, x1000 1.60x / 1.43x.

Run: python bench/study_fixed_lag_offsets.py [--sessions 8] [--duration 20] [--seed 500]
     [--early 5] [--given-std-mm 0.1] [--online-psd-scale 100]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import _timing  # one core: imported before numpy
import numpy as np

from graphpose.app.metrics import joint_deviation_deg, summarise
from graphpose.model.problem import problem_for_session
from solvers.factor_graph.smoother import SmootherConfig, run_smoother
from solvers.fixed_lag.smoother import FixedLagConfig, replay
from solvers.registry import BackendOptions, smoothers_problem


def until(session, t_end: float):
    """``session`` with only its camera frames and robot samples up to ``t_end`` s."""
    k, r = session.keypoints, session.robot
    mk, mr = k.t <= t_end, r.t <= t_end
    return replace(session,
                   keypoints=replace(k, t=k.t[mk], frame=k.frame[mk], pixels=k.pixels[mk], confidence=k.confidence[mk]),
                   robot=replace(r, t=r.t[mr], position=r.position[mr], rotation=r.rotation[mr],
                                 linear_velocity=r.linear_velocity[mr], angular_velocity=r.angular_velocity[mr]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=8, help="simulated sessions (subjects 1.., tasks a-d)")
    parser.add_argument("--duration", type=float, default=20.0, help="session length, s")
    parser.add_argument("--seed", type=int, default=500)
    parser.add_argument("--early", type=float, default=5.0, help="the batch smoother on the first this many seconds, s")
    parser.add_argument("--online-psd-scale", type=float, default=FixedLagConfig().offsets_motion_psd_scale,
                        help="the fixed-lag smoother's loosening of the motion prior while it estimates the offsets "
                             "(FixedLagConfig.offsets_motion_psd_scale; the batch keeps SmootherConfig's)")
    parser.add_argument("--given-std-mm", type=float, default=0.1,
                        help="the prior deviation of the given offsets in run 3, mm")
    args = parser.parse_args()
    sigma = BackendOptions().keypoint_offset_std_m
    online = FixedLagConfig(lag_s=1.0, keypoint_offset_std_m=sigma, offsets_motion_psd_scale=args.online_psd_scale)
    batch_config = SmootherConfig(keypoint_offset_std_m=sigma, marginals=False)
    names = ("fixed-lag", "batch", "fixed-lag given the batch's offsets")
    pooled = {name: {"all": [], "first half": [], "second half": []} for name in names}
    for i in range(args.sessions):
        sim, seed = _timing.study_session(i, args.seed, args.duration)
        problem = smoothers_problem(problem_for_session(sim.session, "fused"))
        lagged, _ = replay(sim.session, problem, online, seed)
        batch = run_smoother(sim.session, problem, batch_config, seed)
        b = np.ravel(batch.diagnostics["keypoint_offsets_m"])
        given, _ = replay(sim.session, problem, replace(online, keypoint_offsets_prior_m=tuple(b),
                                                        keypoint_offset_std_m=args.given_std_mm / 1000.0), seed)
        early = run_smoother(until(sim.session, args.early), problem, batch_config, seed)
        b_online = np.ravel(lagged.diagnostics["keypoint_offsets_m"])
        b_early = np.ravel(early.diagnostics["keypoint_offsets_m"])
        start = lagged.t[0] + 1.0          # after the lagged estimates' first second (the warm-up)
        half = sim.truth.t[0] + 0.5 * (sim.truth.t[-1] - sim.truth.t[0])
        medians = []
        for name, est in zip(names, (lagged, batch, given)):
            for part, (lo, hi) in (("all", (start, np.inf)), ("first half", (start, half)),
                                   ("second half", (half, np.inf))):
                at = (est.t >= lo) & (est.t < hi)
                pooled[name][part].append(np.ravel(joint_deviation_deg(est.t[at], est.q[at], sim.truth.t, sim.truth.q)))
            medians.append(float(np.median(pooled[name]["all"][-1])))
        rms = lambda v: 1e3 * float(np.sqrt(np.mean(v**2)))  # noqa: E731
        print(f"{sim.session.name}: median deg " + ", ".join(f"{n} {m:.2f}" for n, m in zip(names, medians))
              + f"; offsets RMS apart from the batch's (mm): online at the end {rms(b_online - b):.1f}, "
              f"batch on the first {args.early:g} s {rms(b_early - b):.1f}", flush=True)
    reference = {part: summarise(np.concatenate(pooled["batch"][part])) for part in pooled["batch"]}
    for name in names:
        s = summarise(np.concatenate(pooled[name]["all"]))
        halves = ", ".join(f"{part} {summarise(np.concatenate(pooled[name][part])).median:.2f} "
                           f"({summarise(np.concatenate(pooled[name][part])).median / reference[part].median:.2f}x)"
                           for part in ("first half", "second half"))
        print(f"{name}: median {s.median:.2f} / q75 {s.q75:.2f} / whisker {s.whisker:.2f} deg = "
              f"{s.median / reference['all'].median:.2f}x the batch's median; {halves}")


if __name__ == "__main__":
    main()

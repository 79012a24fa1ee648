"""Where the fixed-lag smoother's gap to the batch smoother comes from: the keypoint offsets known online.

Both estimate OpenPose's constant keypoint offsets with the posture (fused; the batch smoother
from the whole session, solvers.factor_graph.keypoint_offsets, the fixed-lag one online from the
frames so far, ``FixedLagConfig.keypoint_offset_std_m``). Per simulated session (fused,
keypoints at the smoothers' 10 px, 1 s lag), this runs:

1. the fixed-lag smoother as the ``fixed-lag`` backend configures it (lagged estimates);
2. the batch smoother (``SmootherConfig``, from its warm-start filter);
3. the fixed-lag smoother given the batch smoother's offsets (``FixedLagConfig.keypoint_offsets_prior_m``
   at them, prior deviation ``--given-std-mm``): what knowing the offsets would give online;
4. the batch smoother on the first ``--early`` seconds only: how far its offsets are from the
   whole session's, i.e. how well the first seconds fix them.

Output: per session the median deviations (deg) of 1-3 and the offsets' differences (mm RMS);
pooled, the median / q75 / whisker of 1-3 after the first second (the batch's at the same
frames), the ratios to the batch's median, and the same in the first and the second half of the
sessions. If 3 matches 2 while 1 does not, the lag itself costs nothing and the gap is the
online estimate of the offsets; the halves show whether it closes as the session goes on.
``--online-psd-scale`` varies the fixed-lag smoother's own loosening of the motion prior.

Run: python bench/study_fixed_lag_offsets.py [--sessions 8] [--duration 20] [--seed 500]
     [--early 5] [--given-std-mm 0.1] [--online-psd-scale 100]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

import _timing  # one core: imported before numpy
from graphpose.app.metrics import joint_deviation_deg, summarise
from graphpose.model.problem import problem_for_session
from solvers.factor_graph.config import SmootherConfig
from solvers.fixed_lag.config import FixedLagConfig
from solvers.registry import BackendOptions, run_smoother, smoothers_problem
from solvers.registry import replay_fixed_lag as replay


def until(session, t_end: float):
    """``session`` with only its camera frames and robot samples up to ``t_end`` s."""
    k, r = session.keypoints, session.robot
    mk, mr = k.t <= t_end, r.t <= t_end
    return replace(session,
                   keypoints=replace(k, t=k.t[mk], frame=k.frame[mk], pixels=k.pixels[mk], confidence=k.confidence[mk]),
                   robot=replace(r, t=r.t[mr], position=r.position[mr], rotation=r.rotation[mr],
                                 linear_velocity=r.linear_velocity[mr], angular_velocity=r.angular_velocity[mr]))


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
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

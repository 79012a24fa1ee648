"""The batch factor-graph smoother: the paper's argmin over a whole session.

The problem (knots, attachments, residuals) is :class:`graphpose.model.smoothing.SmoothingProblem`:
all residuals and Jacobians are evaluated in one batched call per residual type, the robot
samples' and the camera frames' through the traced factor types compiled to C when a compiler
is found (``SmootherConfig.compile``, :mod:`solvers.numerics.mapped_factors`; numpy otherwise).
Levenberg-Marquardt (:mod:`solvers.factor_graph.levenberg_marquardt`) on the block-tridiagonal
normal equations; fused, the detector's keypoint offsets are estimated with the trajectory
(:mod:`solvers.factor_graph.keypoint_offsets`). GTSAM's own ``LevenbergMarquardtOptimizer`` with
Python ``CustomFactor`` s is O(T^2) here (it copies the ``Values`` into every callback) and is
not used.

Uncertainty: ``gtsam.Marginals`` of the undamped Gauss-Newton graph at the optimum gives each
knot's 20x20 covariance (:mod:`solvers.numerics.gtsam_graphs`); ``Estimate.q_std`` holds the
joint angles' deviations.

Start: a given estimate, or the ``warm_start`` the caller passes (the registry's: the particle
filter), interpolated onto the knots and refined knot by knot (:mod:`solvers.numerics.knot_init`).
The filter loses the directions the robot does not see on long sessions, and LM's iteration
count grew with that share of the session; from the refined start it stays about the same.
"""

from __future__ import annotations

import time
from dataclasses import asdict, replace

import numpy as np

from graphpose.model.estimate import Estimate
from graphpose.model.joints import N_JOINTS, limit_residual
from graphpose.model.problem import Problem
from graphpose.model.smoothing import SmoothingProblem, initial_trajectory
from solvers.factor_graph.config import SmootherConfig
from solvers.factor_graph.keypoint_offsets import smooth_estimating_offsets
from solvers.factor_graph.levenberg_marquardt import levenberg_marquardt_linearised
from solvers.factor_graph.motion_em import fit_motion_psd
from solvers.factor_graph.segments import LinearisedSegments
from solvers.numerics.consider import with_offsets_considered
from solvers.numerics.gtsam_graphs import blocks_graph, knot_marginals, marginal_covariances, marginals_or_regularised
from solvers.numerics.knot_init import refine_knots
from solvers.numerics.mapped_factors import CompiledObservationRows
from solvers.numerics.normal_equations import NormalEquations
from solvers.protocol import Progress, WarmStart


def smooth(sp: SmoothingProblem, X0: np.ndarray, config: SmootherConfig = SmootherConfig()
           ) -> tuple[np.ndarray, np.ndarray | None, dict]:
    """LM from ``X0`` then (optionally) the marginals: knot states, covariances, diagnostics.
    The marginals of a segmented problem come from the normal equations LM built at its result
    (:func:`solvers.numerics.gtsam_graphs.blocks_graph`), else from the final evaluation
    (:func:`solvers.numerics.gtsam_graphs.marginal_covariances`)."""
    X, diagnostics, ev = levenberg_marquardt_linearised(sp, X0, config)
    P = None
    if config.marginals:
        start = time.perf_counter()
        ev = without_limit_curvature(ev, X, sp.problem.limit_std)

        def marginals(regularisation: float) -> np.ndarray:
            if isinstance(ev, LinearisedSegments):
                return knot_marginals(blocks_graph(ev.D, ev.B, regularisation), sp.n_knots)
            return marginal_covariances(sp, ev, regularisation)

        def blocks() -> tuple[np.ndarray, np.ndarray]:
            return (ev.D, ev.B) if isinstance(ev, LinearisedSegments) else NormalEquations(sp).build(ev)[:2]

        P, shift = marginals_or_regularised(marginals, diagnostics, blocks)
        if config.keypoint_offset_std_m > 0:
            D, B = blocks()
            P = with_offsets_considered(sp, X, P, D, B, config.keypoint_offset_std_m, shift)
            diagnostics["keypoint_offset_std_m"] = config.keypoint_offset_std_m
        diagnostics["marginals_s"] = time.perf_counter() - start
    return X, P, diagnostics


def without_limit_curvature(ev, X: np.ndarray, limit_std: float):
    """The Gauss-Newton information at the optimum ``X`` without the joint-limit hinges' curvature,
    for the marginals. The hinge stands in for a hard limit; where an optimum presses on one, its
    curvature (1 / ``limit_std`` squared) would report the joint known to a fraction of a degree,
    where the posterior is the data's, cut off at the limit. Without it the deviation is the
    data's own: at a limit an upper bound of the truncated posterior's, elsewhere unchanged (the
    hinge is zero inside the limits)."""
    _, hinge = limit_residual(X[:, :N_JOINTS], limit_std)
    if not hinge.any():
        return ev
    if isinstance(ev, LinearisedSegments):
        D = ev.D.copy()
        j = np.arange(N_JOINTS)
        D[:, j, j] -= hinge**2
        return ev._replace(D=D)
    return ev._replace(limit_d=np.zeros_like(ev.limit_jacobian()))


def run_smoother(session, problem: Problem, config: SmootherConfig = SmootherConfig(), seed: int = 0,
                 progress: Progress | None = None, initial: Estimate | None = None,
                 warm_start: WarmStart | None = None) -> Estimate:
    """Smooth a recorded session; one estimate per knot (default: the camera frames).

    ``initial`` is the estimate to start from; without it ``warm_start`` (``seed``, the first
    0.8 of the progress) gives the start, and its posterior mean is used (:func:`solvers.registry.run_smoother`
    passes the particle filter). When LM from a given start ends with a cost above
    :meth:`SmoothingProblem.data_rows` (a trajectory that does not fit its data) and there is a
    ``warm_start``, it is run again from that start and the lower cost kept; ``poor_fit_start``
    / ``poor_fit_cost`` in the diagnostics say so.
    """
    started = time.perf_counter()
    sp = SmoothingProblem.from_session(session, problem, config.smoothing)
    if sp.linear_attachment is None:
        sp = replace(sp, observation_rows=CompiledObservationRows.for_problem(problem, config.compile))
    build_s = time.perf_counter() - started
    pf_s, given = 0.0, initial is not None
    if initial is None:
        if warm_start is None:
            raise ValueError("run_smoother needs a start: an initial estimate or a warm_start "
                             "(solvers.registry.run_smoother starts from the particle filter)")
        pf_start = time.perf_counter()
        initial = warm_start(session, problem, seed, None if progress is None else (lambda f: progress(0.8 * f)))
        pf_s = time.perf_counter() - pf_start
    start_q = initial.mean if initial.mean is not None else initial.q
    X0 = initial_trajectory(sp.knots, initial.t, start_q)
    refinement = {}
    if config.refine_start is not None:
        start = time.perf_counter()
        X0, refinement = refine_knots(sp, X0, config.refine_start)
        refinement["refine_s"] = time.perf_counter() - start
    sp = sp.with_prior(X0[0])
    em = {}
    if config.motion_psd == "em":
        sp, X0, em = fit_motion_psd(sp, X0, config)
        config = replace(config, offsets_motion_psd_scale=1.0)   # the density is the data's now
    if config.estimate_keypoint_offsets and config.keypoint_offset_std_m > 0 and problem.uses_stylus \
            and problem.uses_keypoints and sp.camera_attachment is not None and len(sp.camera_attachment.interval):
        X, P, diagnostics = smooth_estimating_offsets(sp, X0, config)
    else:
        X, P, diagnostics = smooth(sp, X0, config)
    if given and warm_start is not None and diagnostics["final_cost"] > sp.data_rows():
        # LM from the given start ended far from fitting its data (mean squared whitened residual
        # above 2, e.g. an occluded session from the pf backend's start): the warm start too,
        # keeping the lower cost.
        other = run_smoother(session, problem, config, seed, warm_start=warm_start)
        poor = {"poor_fit_start": initial.backend or "given", "poor_fit_cost": diagnostics["final_cost"],
                "data_rows": sp.data_rows()}
        if other.diagnostics["final_cost"] < diagnostics["final_cost"]:
            other.diagnostics.update(poor, wall_time_s=time.perf_counter() - started)
            return other
        diagnostics |= poor
    diagnostics |= refinement | em | {"build_s": build_s}
    if progress is not None:
        progress(1.0)
    q_std = None if P is None else np.sqrt(np.maximum(np.diagonal(P, axis1=1, axis2=2)[:, :N_JOINTS], 0.0))
    diagnostics |= {"initialiser": initial.backend or "given", "initialiser_s": pf_s,
                    "wall_time_s": time.perf_counter() - started, "config": asdict(config), "seed": seed}
    return Estimate(sp.knots.copy(), X[:, :N_JOINTS], X[:, N_JOINTS:], q_std, None, "smoother", problem.mode,
                    diagnostics)

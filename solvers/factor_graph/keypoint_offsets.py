"""The detector's constant keypoint offsets estimated jointly with the trajectory (fused smoothing).

The ten offsets ``b`` of :mod:`graphpose.model.keypoint_offsets` (keypoint ``j // 2``, image axis
``j % 2``, metres at the subject, zero-mean prior of deviation ``sigma``) are unknowns of the
smoother beside the knot states. Levenberg-Marquardt on the joint cost (the smoother's plus
``|b / sigma|^2 / 2``): the normal equations are the trajectory's block-tridiagonal ``H``
bordered by the offsets' columns ``G = J^T c`` (:func:`solvers.numerics.consider.offset_columns`);
the border is eliminated exactly (one factorisation of ``H`` for the step and the ten columns,
then a 10x10 system). Numpy's solver and Nielsen's damping always (``SmootherConfig.linear_solver``
and ``damping`` are not used here). The Jacobians leave out that the correction ``b fx / depth``
moves with the posture's depth (a small relative effect): the result is the optimum of that
Gauss-Newton model, close to the exact stationary point.

Where the joint LM starts (:func:`smooth_estimating_offsets`, ``SmootherConfig.offsets_start_tolerance``):
from the refined particle filter's start its tail crawled, the Gauss-Newton model of the few
knots still far off poor, the damping held up, while the whole trajectory and the offsets slid
along a direction the data hardly fix. Under the paper's prior the far-off knots are held by
their neighbours and come in within a few steps, so the basin is found there first (offsets at
zero, until a step gains little) and the joint LM continues from it at that LM's damping: fewer
iterations, the same optimum. Under the paper's keypoint deviation (far below real detections)
nearly every detection lies in the Cauchy loss's tail and the joint LM crawls either way; the
backend assumes OpenPose-level deviations (``solvers.registry.smoothers_problem``).

The motion prior is loosened while the offsets are free (``SmootherConfig.offsets_motion_psd_scale``,
:func:`graphpose.model.keypoint_offsets.loosened`: the paper's prior moved the posture to the
configurations it prefers and let the offsets absorb the keypoints' disagreement). On data drawn
from the motion prior itself the paper's prior is right and is not loosened in the tests.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import NamedTuple

import numpy as np

import solvers.factor_graph.segments as segmentation
from graphpose.model.keypoint_offsets import corrected, loosened, offset_derivatives, pixels_per_metre, well_seen
from graphpose.model.least_squares import Damping, Stopping, damped_least_squares
from graphpose.model.motion import STATE_SIZE
from graphpose.model.smoothing import Evaluation, SmoothingProblem
from solvers.factor_graph.config import SmootherConfig
from solvers.factor_graph.levenberg_marquardt import levenberg_marquardt_linearised
from solvers.factor_graph.segments import LinearisedSegments, Segments
from solvers.numerics.block_tridiagonal import block_tridiagonal_solve
from solvers.numerics.consider import (
    columns_of,
    offset_columns,
    offset_information,
    offset_sensitivities,
    with_offsets_estimated,
)
from solvers.numerics.gtsam_graphs import blocks_graph, knot_marginals, marginals_or_regularised
from solvers.numerics.normal_equations import NormalEquations

System = tuple[np.ndarray, np.ndarray, np.ndarray]
"""The normal equations' diagonal blocks ``D``, upper blocks ``B`` and gradient ``g``."""
OffsetsSide = tuple[np.ndarray, np.ndarray, np.ndarray]
"""The offsets' gradient, their own block and their columns in the bordered system."""


class JointOptimum(NamedTuple):
    X: np.ndarray
    """(T, 20) knot states."""
    b: np.ndarray
    """(2 K,) offsets, m at the subject (keypoint ``j // 2``, image axis ``j % 2``)."""
    diagnostics: dict
    D: np.ndarray
    """(T, 20, 20) the trajectory's Gauss-Newton information at the optimum: diagonal blocks ..."""
    B: np.ndarray
    """(T-1, 20, 20) ... and upper blocks (the detections corrected by ``b``)."""


def _bordered_step(D: np.ndarray, B: np.ndarray, g: np.ndarray, offsets_side: OffsetsSide, lam: float,
                   free: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The damped step of the bordered system [[H, G], [G^T, A]] [dX; db] = -[g; gb], the border
    eliminated: ``(dX, db, db_free)``, or None when it is not positive definite at this damping
    or not finite (a rejected step)."""
    gb, A, G = offsets_side
    try:
        Z = block_tridiagonal_solve(D, B, np.concatenate([-g[..., None], G], axis=2), shift=lam)
        xg, S = Z[..., 0], Z[..., 1:]
        schur = A + lam * np.eye(len(gb)) - np.einsum("taj,tal->jl", G, S)
        db_free = np.linalg.solve(schur, -gb - np.einsum("taj,ta->j", G, xg)) if len(gb) else np.zeros(0)
    except np.linalg.LinAlgError:
        return None
    dX = xg - S @ db_free
    db = np.zeros(len(free))
    db[free] = db_free
    return (dX, db, db_free) if np.all(np.isfinite(dX)) and np.all(np.isfinite(db)) else None


def smooth_with_offsets(sp: SmoothingProblem, X0: np.ndarray, offset_std_m: float, config: SmootherConfig,
                        b0: np.ndarray | None = None, estimated: np.ndarray | None = None) -> JointOptimum:
    """The joint optimum of the knot states and the offsets (prior deviation ``offset_std_m``) on
    ``sp`` as given (loosen its prior first with :func:`graphpose.model.keypoint_offsets.loosened`),
    by LM from ``X0`` and ``b0`` (default zero) with the iteration limits and tolerances of
    ``config`` (Nielsen's damping). ``estimated`` (2 K,) bool: the offsets estimated (default
    all); the others stay at ``b0``."""
    if sp.camera_attachment is None or sp.pixels is None:
        raise ValueError("keypoint offsets need camera frames in the smoothing problem")
    if not (np.isfinite(offset_std_m) and offset_std_m > 0):
        raise ValueError(f"the keypoint offsets' deviation must be finite and positive, got {offset_std_m}")
    K2 = 2 * sp.pixels.shape[1]
    inv_var = 1.0 / offset_std_m**2
    timing = {"evaluate_s": 0.0, "assemble_s": 0.0, "solve_s": 0.0}
    # As the plain smoother: long sessions evaluated and assembled segment by segment (each
    # segment's detections corrected on its own), while its arrays are in the cache.
    size = segmentation.SEGMENT_KNOTS
    segments = Segments(sp, size) if sp.n_knots > size else None
    plain = None if segments is not None else NormalEquations(sp)
    base = [] if segments is None else list(segments.parts)     # the segments as given

    def evaluate(X: np.ndarray, b: np.ndarray) -> tuple[System, float, dict[str, float], OffsetsSide]:
        """The corrected problem's normal equations (D, B, g), joint cost, cost parts and the
        offsets' side (gradient, own block, columns) at (X, b), from one evaluation: the
        camera rows' offset columns (:func:`solvers.numerics.consider.columns_of`) from each
        segment's camera block and IRLS weights, at the depths its correction used."""
        prior = 0.5 * inv_var * float(b @ b)
        G, cc, cr = np.zeros((K2, sp.n_knots, STATE_SIZE)), np.zeros(K2), np.zeros(K2)

        def add_border(part: SmoothingProblem, a: int, ev: Evaluation, scale: np.ndarray) -> None:
            if ev.camera is None or ev.camera_sqrt_weight is None or not len(ev.camera.interval):
                return
            columns = columns_of(ev.camera, offset_derivatives(part, scale, ev.camera_sqrt_weight), part.n_knots)
            G[:, a:a + part.n_knots] += columns.g
            cc[:] += np.sum(columns.c**2, axis=0)
            cr[:] += np.sum(columns.c * columns.residual, axis=0)

        def side() -> OffsetsSide:
            return (cr + inv_var * b)[free], np.diag(cc[free] + inv_var), np.moveaxis(G[free], 0, -1)

        if segments is not None:
            start = time.perf_counter()
            spans = segments.spans
            scales = [pixels_per_metre(part, X[a:stop]) for part, (a, stop) in zip(base, spans)]
            moved = [corrected(part, X[a:stop], b, scale) for part, (a, stop), scale in zip(base, spans, scales)]
            segments.parts = moved
            timing["evaluate_s"] += time.perf_counter() - start
            lin = segments.linearise(X, timing, lambda i, ev: add_border(moved[i], spans[i][0], ev, scales[i]))
            return (lin.D, lin.B, lin.g), lin.cost + prior, lin.parts, side()
        assert plain is not None        # one problem: not segmented
        start = time.perf_counter()
        scale = pixels_per_metre(sp, X)
        part = corrected(sp, X, b, scale)
        ev = part.evaluate(X, True)
        middle = time.perf_counter()
        system = plain.build(ev)
        add_border(part, 0, ev, scale)
        timing["evaluate_s"] += middle - start
        timing["assemble_s"] += time.perf_counter() - middle
        return system, ev.cost + prior, ev.parts, side()

    X = np.array(X0, dtype=float)
    b = np.zeros(K2) if b0 is None else np.array(b0, dtype=float)
    free = np.ones(K2, dtype=bool) if estimated is None else np.asarray(estimated, dtype=bool)
    if free.shape != (K2,):
        raise ValueError(f"estimated: expected {K2} flags (keypoint x image axis), got shape {free.shape}")

    def solve(x, evaluated, lam: float):
        (D, B, g), _, _, offsets_side = evaluated
        start = time.perf_counter()
        step = _bordered_step(D, B, g, offsets_side, lam, free)
        timing["solve_s"] += time.perf_counter() - start
        return step

    def predicted_decrease(evaluated, step, lam: float) -> float:
        (_, _, g), _, _, (gb, _, _) = evaluated
        dX, _, db_free = step
        return 0.5 * (float(np.sum(dX * (lam * dX - g))) + float(db_free @ (lam * db_free - gb)))

    # Nielsen's schedule rarely rejects a step: the trial is linearised, and reused once accepted.
    fit = damped_least_squares(
        (X, b), lambda x: evaluate(*x), lambda evaluated: evaluated[1], solve,
        lambda x, step: (x[0] + step[0], x[1] + step[1]),
        Damping(config.initial_lambda, floor=1e-12, ceiling=config.max_lambda, nielsen=True,
                min_factor=config.min_lambda_factor),
        Stopping(config.max_iterations, relative_tolerance=config.relative_tolerance,
                 step_tolerance=config.step_tolerance, cost_floor=1e-300, relative_to="new"),
        predicted_decrease=predicted_decrease,
        step_size=lambda x, x_new, step: max(float(np.max(np.abs(step[0]))), float(np.max(np.abs(step[1])))))
    (X, b), ((D, B, _), cost, parts, _) = fit.x, fit.linearisation
    diagnostics = {"iterations": fit.iterations, "accepted": fit.accepted, "rejected": fit.rejected,
                   "converged": fit.converged, "stop_reason": fit.stop_reason, "initial_cost": fit.initial_cost,
                   "final_cost": cost, "cost_history": fit.cost_history, "steps": fit.steps,
                   "final_lambda": fit.damping, "cost_parts": parts, "knots": sp.n_knots,
                   "offsets_prior_cost": 0.5 * inv_var * float(b @ b), **timing}
    return JointOptimum(X, b, diagnostics, D, B)


def smooth_estimating_offsets(sp: SmoothingProblem, X0: np.ndarray,
                              config: SmootherConfig) -> tuple[np.ndarray, np.ndarray | None, dict]:
    """:func:`solvers.factor_graph.smoother.smooth` with the keypoint offsets estimated (fused): the joint
    optimum on the problem loosened by ``config.offsets_motion_psd_scale``, with the offsets' prior
    ``config.keypoint_offset_std_m``, of the offsets of the keypoints seen in most frames
    (``config.offsets_min_visible``). When some keypoint is hidden most of the session, the
    trajectory is then smoothed again under the paper's prior, the detections corrected by the
    offsets: the loosened prior lets the arm wander while the elbow is hidden (on the clear
    sessions the loosened trajectory is the better one).
    With ``config.marginals``, the knots' marginal covariances carry the estimated offsets'
    remaining uncertainty (their posterior at the joint optimum) and the others' prior, through
    the final trajectory's sensitivities (:mod:`solvers.numerics.consider`). The diagnostics add
    ``keypoint_offsets_m`` (K, 2), ``keypoint_offsets_estimated`` (K,), ``resmoothed`` and, with
    the marginals, ``keypoint_offsets_std_m``; with ``config.offsets_start_tolerance``, the
    joint LM starts where LM under the paper's prior, the offsets at zero, stops making progress
    (``start_iterations``, ``start_initial_cost``, ``start_final_cost``, ``start_converged``,
    ``start_stop_reason``; its iterations and times are counted in ``iterations``,
    ``accepted``, ``rejected`` and the ``*_s``, both LMs sharing ``config.max_iterations``;
    ``initial_cost`` is then the joint cost where the joint LM started)."""
    sigma = config.keypoint_offset_std_m
    loose = loosened(sp, config.offsets_motion_psd_scale)
    free = well_seen(loose, config.offsets_min_visible)
    X_start, joint_config, start = X0, config, None
    if config.offsets_start_tolerance is not None:
        # the basin under the paper's prior first (SmootherConfig.offsets_start_tolerance); both
        # LMs share config.max_iterations, and the joint one starts at the first's damping, at
        # most the configured initial one (a first LM that ended on its damping limit is at a
        # minimum of its own problem, not a reason to damp the joint one)
        X_start, start, _ = levenberg_marquardt_linearised(
            sp, X0, replace(config, relative_tolerance=config.offsets_start_tolerance))
        joint_config = replace(config, initial_lambda=min(start["final_lambda"], config.initial_lambda),
                               max_iterations=max(1, config.max_iterations - start["iterations"]))
    X, b, diagnostics, D, B = smooth_with_offsets(loose, X_start, sigma, joint_config, estimated=free)
    if start is not None:
        diagnostics |= {key: diagnostics[key] + start[key]
                        for key in ("iterations", "accepted", "rejected", "evaluate_s", "assemble_s", "solve_s")}
        diagnostics |= {"start_iterations": start["iterations"], "start_initial_cost": start["initial_cost"],
                        "start_final_cost": start["final_cost"], "start_converged": start["converged"],
                        "start_stop_reason": start["stop_reason"]}
    K = len(b) // 2
    diagnostics |= {"keypoint_offsets_m": b.reshape(K, 2).tolist(), "keypoint_offset_std_m": sigma,
                    "keypoint_offsets_estimated": free[::2].tolist(),
                    "offsets_motion_psd_scale": config.offsets_motion_psd_scale, "resmoothed": not free.all()}
    X_joint, final, D_final, B_final = X, loose, D, B
    if not free.all():
        final = corrected(sp, X, b)
        X, again, ev = levenberg_marquardt_linearised(final, X, config)
        D_final, B_final = (ev.D, ev.B) if isinstance(ev, LinearisedSegments) \
            else NormalEquations(final).build(ev)[:2]
        diagnostics |= {"joint_final_cost": diagnostics["final_cost"], "final_cost": again["final_cost"],
                        "resmoothing_iterations": again["iterations"], "cost_parts": again["cost_parts"],
                        "joint_converged": diagnostics["converged"], "resmoothing_converged": again["converged"],
                        "converged": diagnostics["converged"] and again["converged"]}
    P = None
    if config.marginals:
        start = time.perf_counter()
        # from the normal equations LM ended with (those of the optimum)
        P, shift = marginals_or_regularised(
            lambda r: knot_marginals(blocks_graph(D_final, B_final, r), final.n_knots), diagnostics,
            lambda: (D_final, B_final))
        # the estimated offsets' posterior, at the joint optimum
        at = corrected(loose, X_joint, b)
        columns = offset_columns(at, X_joint)
        S = offset_sensitivities(at, X_joint, D, B, shift, columns)
        information = offset_information(columns, S)
        posterior = np.linalg.inv(np.eye(int(free.sum())) / sigma**2 + information[np.ix_(free, free)])
        if final is not loose:    # how the re-smoothed trajectory moves with each offset
            S = offset_sensitivities(final, X, D_final, B_final, shift)
        P = with_offsets_estimated(P, S, free, posterior, sigma)
        std = np.full(2 * K, sigma)
        std[free] = np.sqrt(np.maximum(np.diag(posterior), 0.0))
        diagnostics["keypoint_offsets_std_m"] = std.reshape(K, 2).tolist()
        diagnostics["marginals_s"] = time.perf_counter() - start
    return X, P, diagnostics

"""The NLP backend: the paper's constrained argmin solved by IPOPT, with hard joint limits.

The problem is the factor graph's (:class:`graphpose.model.smoothing.SmoothingProblem`: same knots,
same Gaussian-process attachment of every robot sample and camera frame, same whitened
residuals, same robust loss on the keypoints, same weak prior on the first knot, same
knot-by-knot refinement of the warm start), but the joint limits are the paper's
``q_min <= q <= q_max`` as IPOPT bounds instead of hinge factors. Every residual type is traced
on CasADi ``SX`` symbols from the shared scalar definitions (:mod:`solvers.numerics.traced_factors`)
and ``map`` ped over its factors, so the NLP has exact sparse first derivatives (reverse AD of
the objective, :class:`solvers.nlp.problem.SessionNlp`). The Hessian of the Lagrangian is the
Gauss-Newton matrix ``J^T W J`` (``W`` the robust loss's second derivative per keypoint, clipped
to be positive semi-definite), assembled from the mapped per-factor Jacobians in numpy
(:func:`solvers.nlp.hessian.gauss_newton_hessian`) and passed as IPOPT's ``hess_lag``: faster
than CasADi's exact Hessian of a mapped graph, and CasADi's own Jacobian of the whole graph was
slower than the per-factor one. The session's constants are inputs of the traced functions, so
they are compiled to C once per machine and cached (:attr:`NlpConfig.compile`).

Extra unknowns a factor graph handles awkwardly are decision variables shared by the whole
session: the subject's five segment lengths (the paper's psi, its Eqs. 9-10), with a Gaussian
prior centred on the session's lengths (the stature or CPA estimate) and physiological
bounds; a correction of the camera's extrinsic pose (:attr:`NlpConfig.estimate_camera`); the
detector's constant keypoint offsets (:attr:`NlpConfig.estimate_keypoint_offsets`, the model
of :mod:`graphpose.model.keypoint_offsets`); and the camera-robot time offset
(:attr:`NlpConfig.estimate_time_offset`): the camera frame stamped ``t`` was taken at
``t + tau`` on the robot's clock. Each frame stays attached to one knot interval while
``tau`` moves within a trust region of half a knot interval, its interpolation coefficients
traced as functions of ``tau`` (the cubic extrapolated at most half an interval
beyond); when the solve ends on the trust region's edge the frames are re-attached at the new
``tau`` and the NLP solved again from there, up to ``|tau| <=`` :attr:`NlpConfig.time_offset_bound_s`.

Long sessions are solved in overlapping windows (:attr:`NlpConfig.window_s`); each window keeps
the knots of its core and its margins absorb the boundary effect.

A solve that IPOPT does not report as successful falls back to the warm start, with the
status in the diagnostics and a :class:`NlpWarning`.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, replace

import numpy as np

import graphpose.model.keypoint_offsets as offsets_model
from graphpose.model.camera import corrected_extrinsics
from graphpose.model.camera_time import shifted_camera
from graphpose.model.estimate import Estimate
from graphpose.model.geometry import array_from_columns, cayley_rotation, rotvec_from_rotation
from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.kinematics import SEGMENTS, SegmentLengths
from graphpose.model.motion import STATE_SIZE
from graphpose.model.problem import Problem
from graphpose.model.smoothing import SmoothingProblem, initial_trajectory
from solvers.nlp.config import (
    CAMERA_BOUNDS,
    LENGTH_BOUNDS,
    SUCCESS,
    CameraPrior,
    KeypointOffsetsPrior,
    LengthPrior,
    NlpConfig,
    NlpWarning,
    TimeOffsetPrior,
    estimated_offsets_prior,
    fused,
)
from solvers.nlp.problem import NlpSolution, SessionNlp
from solvers.numerics.block_tridiagonal import unknowns_covariance
from solvers.numerics.consider import offset_sensitivities, with_offsets_estimated
from solvers.numerics.gtsam_graphs import marginal_covariances
from solvers.numerics.knot_init import refine_knots
from solvers.numerics.normal_equations import NormalEquations
from solvers.numerics.traced_factors import TracedFactors
from solvers.protocol import Progress, WarmStart


def windows(knots: np.ndarray, window_s: float | None, overlap_s: float) -> list[tuple[int, int, int, int]]:
    """Overlapping knot windows ``(start, stop, keep_start, keep_stop)`` covering the session:
    each solves knots ``[start, stop)`` and keeps ``[keep_start, keep_stop)``, its core; the
    cores tile the session and every core has ``overlap_s`` of solved margin on each inner side."""
    T = len(knots)
    if window_s is None or knots[-1] - knots[0] <= window_s:
        return [(0, T, 0, T)]
    core = window_s - 2 * overlap_s
    edges = knots[0] + core * np.arange(1, int(np.ceil((knots[-1] - knots[0]) / core)))
    cuts = [0] + np.searchsorted(knots, edges).tolist() + [T]
    cuts = sorted(set(cuts))
    out = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        start = int(np.searchsorted(knots, knots[a] - overlap_s))
        stop = int(np.searchsorted(knots, knots[b - 1] + overlap_s, side="right"))
        out.append((start, max(stop, min(start + 2, T)), a, b))
    return out


def restrict(sp: SmoothingProblem, start: int, stop: int) -> SmoothingProblem:
    """The problem on knots ``[start, stop)``: the observations attached to its intervals
    (:meth:`SmoothingProblem.segment`), no prior."""
    if sp.linear is not None:
        raise ValueError("the NLP backend does not take generic linear observations")
    return replace(sp.segment(start, stop), prior_mean=None, prior_sqrt_information=None)


def solve(sp: SmoothingProblem, X0: np.ndarray, config: NlpConfig = NlpConfig(), progress=None) -> NlpSolution:
    """Solve ``sp`` from the warm start ``X0`` (T, 20), window by window.

    The first window keeps ``sp`` 's prior on the first knot; each later window has the same
    weak prior (``config.smoothing.prior_std``) on its first knot, centred on the previous
    window's solution there. Segment lengths, the camera correction, the keypoint offsets and the
    time offset, when estimated, come from the first window and are then held for the others
    (the time offset by re-attaching their camera frames, :func:`shifted_camera`; the keypoint
    offsets by correcting their detections, :func:`graphpose.model.keypoint_offsets.corrected`). A
    window that IPOPT does not solve keeps its warm start.
    """
    X0 = np.asarray(X0, dtype=float)
    if X0.shape != (sp.n_knots, STATE_SIZE):
        raise ValueError(f"warm start: expected shape ({sp.n_knots}, {STATE_SIZE}), got {X0.shape}")
    if not np.all(np.isfinite(X0)):
        raise ValueError("warm start contains non-finite values")
    body = sp.problem.body
    lengths: np.ndarray = body.lengths.as_array()
    has_camera = sp.camera_attachment is not None and len(sp.camera_attachment.interval) > 0
    prior = LengthPrior.around(body.lengths, config.length_prior_std) if config.estimate_lengths else None
    camera_prior = CameraPrior.of(config.camera_prior_std) \
        if config.estimate_camera and sp.camera_attachment is not None else None
    estimate_offset = config.estimate_time_offset and has_camera
    if estimate_offset and (sp.camera_attachment is None or sp.camera_attachment.tau is None):
        raise ValueError("estimating the time offset needs the camera attachment's in-interval times "
                         "(graphpose.model.smoothing.attach sets them)")
    offsets_prior = estimated_offsets_prior(sp, config)
    camera, offset, unknowns_std, offset_solves, keypoint_offsets = np.zeros(6), 0.0, None, 0, None
    unknowns_cov = offsets_cov = lengths_considered = None
    X = X0.copy()
    reports = []
    plan = windows(sp.knots, config.window_s, config.overlap_s)
    started = time.perf_counter()
    first = (prior is not None, camera_prior is not None, estimate_offset, offsets_prior is not None)
    none = (False, False, False, False)
    traced = {first: TracedFactors.of(sp.problem, sp.config, first[0], config.compile, first[1], first[2],
                                      first[3])}
    if len(plan) > 1 and first != none:
        traced[none] = TracedFactors.of(sp.problem, sp.config, False, config.compile)
    trace_s = time.perf_counter() - started
    held: SmoothingProblem = sp        # the problem the later windows see (frames at the estimated offset)
    for number, (start, stop, keep_start, keep_stop) in enumerate(plan):
        unknowns = first if number == 0 else none

        def window(at: SmoothingProblem, start: int = start, stop: int = stop) -> SmoothingProblem:
            part = restrict(at, start, stop)
            if start == 0 and sp.prior_mean is not None:
                return part.with_prior(sp.prior_mean, sp.prior_sqrt_information)
            return part.with_prior(X[start]) if start > 0 else part

        offsets = offsets_prior if unknowns[3] else None
        if unknowns[2]:
            Xw, Lw, report, nlp, offset_solves = _solve_with_offset(window, sp, X[start:stop], lengths, prior,
                                                                  camera_prior, traced[unknowns], config, offsets)
        else:
            def solved(held: SmoothingProblem, scale_at: np.ndarray, X_start: np.ndarray, lengths_start: np.ndarray,
                       camera_start: np.ndarray, offsets_start: np.ndarray | None = None, *,
                       window: Callable[[SmoothingProblem], SmoothingProblem] = window, lengths: np.ndarray = lengths,
                       unknowns: tuple[bool, bool, bool, bool] = unknowns,
                       offsets: KeypointOffsetsPrior | None = offsets
                       ) -> tuple[SessionNlp, np.ndarray, np.ndarray, dict]:
                nlp = SessionNlp(window(held), lengths, prior if unknowns[0] else None, traced[unknowns],
                                 camera_prior if unknowns[1] else None, camera_start, keypoint_offsets_prior=offsets,
                                 scale_at=scale_at)
                return nlp, *nlp.solve(X_start, lengths_start, config, offsets_start)

            nlp, Xw, Lw, report = solved(held, X[start:stop], X[start:stop], lengths, camera)
            if offsets is not None and report["success"]:
                # The offsets' pixel scale at the solution, solved once more from there: the
                # optimum of graphpose.model.keypoint_offsets' model (scale at the estimate).
                again, Xa, La, second = solved(held, Xw, Xw, Lw, nlp.camera, nlp.keypoint_offsets)
                if second["success"]:
                    totals = {key: report[key] + second[key] for key in ("iterations", "build_s", "setup_s",
                                                                         "solve_s")}
                    nlp, Xw, Lw, report = again, Xa, La, second | totals | {"scale_solves": 2}
        report |= {"window": number, "t_start": float(sp.knots[start]), "t_stop": float(sp.knots[stop - 1]),
                   "knots": stop - start, "compiled": nlp.compiled}
        if report["success"]:
            X[keep_start:keep_stop] = Xw[keep_start - start:keep_stop - start]
            if keep_stop < stop:     # the next window starts from this one's margin
                X[keep_stop:stop] = Xw[keep_stop - start:]
            if number == 0:
                lengths, camera, offset, keypoint_offsets = Lw, nlp.camera, nlp.offset, nlp.keypoint_offsets
                if estimate_offset:
                    held = shifted_camera(sp, offset)
                if keypoint_offsets is not None and len(plan) > 1:
                    held = offsets_model.corrected(held, X, keypoint_offsets)
                if first != none:
                    try:
                        unknowns_cov = unknowns_covariance(nlp.hess_lag.blocks(nlp.solution), nlp.fixed_unknowns)
                        unknowns_std = np.sqrt(np.diag(unknowns_cov))
                    except np.linalg.LinAlgError:
                        unknowns_cov = unknowns_std = None
                if prior is not None and offsets_prior is None and config.keypoint_offset_std_m > 0 \
                        and fused(sp) and camera_prior is None and not estimate_offset:
                    try:
                        lengths_considered = np.sqrt(np.diag(lengths_covariance_considering_offsets(
                            window(held), Xw, Lw, config)))
                    except np.linalg.LinAlgError:
                        pass
        else:
            warnings.warn(f"NLP window {number} ({report['t_start']:.2f}-{report['t_stop']:.2f} s): IPOPT "
                          f"returned {report['status']}; keeping the warm start there", NlpWarning, stacklevel=2)
        reports.append(report)
        if progress is not None:
            progress((number + 1) / len(plan))
    diagnostics = {
        "status": "Solve_Succeeded" if all(r["success"] for r in reports) else "failed windows kept their warm start",
        "windows": reports, "iterations": int(sum(max(r["iterations"], 0) for r in reports)),
        "failed_windows": [r["window"] for r in reports if not r["success"]],
        "trace_compile_s": trace_s,
        "build_s": float(sum(r["build_s"] for r in reports)),
        "solve_s": float(sum(r["setup_s"] + r["solve_s"] for r in reports)),
        "active_bounds": int(np.sum(np.isclose(X[:, :N_JOINTS], LOWER, atol=1e-6, rtol=0)
                                    | np.isclose(X[:, :N_JOINTS], UPPER, atol=1e-6, rtol=0))),
        "within_limits": bool(np.all((X[:, :N_JOINTS] >= LOWER - 1e-9) & (X[:, :N_JOINTS] <= UPPER + 1e-9))),
    }
    n_lengths = len(SEGMENTS) if prior is not None else 0
    if prior is not None:
        diagnostics["segment_lengths_m"] = dict(zip(SEGMENTS, map(float, lengths)))
        diagnostics["segment_lengths_prior_m"] = dict(zip(SEGMENTS, map(float, prior.mean)))
        if unknowns_std is not None:
            diagnostics["segment_lengths_std_m"] = dict(zip(SEGMENTS, map(float, unknowns_std[:n_lengths])))
        if lengths_considered is not None:     # the reported sd, the one without kept beside it
            diagnostics["segment_lengths_std_white_m"] = diagnostics.get("segment_lengths_std_m")
            diagnostics["segment_lengths_std_m"] = dict(zip(SEGMENTS, map(float, lengths_considered)))
            diagnostics["segment_lengths_offsets_considered_m"] = config.keypoint_offset_std_m
        diagnostics["lengths_estimated"] = bool(reports[0]["success"])
    if camera_prior is not None:
        rotation = rotvec_from_rotation(array_from_columns(cayley_rotation(tuple(0.5 * camera[:3]))))
        diagnostics["camera_correction"] = {
            "rotation_vector_deg": np.rad2deg(rotation).tolist(),
            "angle_deg": float(np.rad2deg(np.linalg.norm(rotation))),
            "translation_m": camera[3:].tolist(), "estimated": bool(reports[0]["success"])}
        if unknowns_std is not None:     # first order: the parameter a is the rotation vector
            std = unknowns_std[n_lengths:n_lengths + 6]
            diagnostics["camera_correction"] |= {"rotation_std_deg": np.rad2deg(std[:3]).tolist(),
                                                 "translation_std_m": std[3:].tolist()}
    if estimate_offset:
        diagnostics["time_offset"] = {
            "offset_s": float(offset), "estimated": bool(reports[0]["success"]),
            "prior_std_s": config.time_offset_prior_std, "bound_s": config.time_offset_bound_s,
            "solves": offset_solves,
            "frames": 0 if held.camera_attachment is None else int(len(held.camera_attachment.interval)),
            "convention": "the camera frame stamped t was taken at t + offset_s on the robot's clock"}
        if unknowns_std is not None:
            diagnostics["time_offset"]["std_s"] = float(unknowns_std[-1])
    if offsets_prior is not None:
        K = len(offsets_prior.std) // 2
        estimated = offsets_prior.estimated
        b = np.zeros(2 * K) if keypoint_offsets is None else keypoint_offsets
        diagnostics |= {"keypoint_offsets_m": b.reshape(K, 2).tolist(),
                        "keypoint_offsets_estimated": estimated[::2].tolist(),
                        "keypoint_offset_std_m": config.keypoint_offset_std_m}
        if unknowns_std is not None and unknowns_cov is not None:      # (computed together)
            at = n_lengths + (6 if camera_prior is not None else 0)
            std = np.where(estimated, unknowns_std[at:at + 2 * K], config.keypoint_offset_std_m)
            diagnostics["keypoint_offsets_std_m"] = std.reshape(K, 2).tolist()
            offsets_cov = unknowns_cov[at:at + 2 * K, at:at + 2 * K][np.ix_(estimated, estimated)]
    return NlpSolution(X, lengths, diagnostics, camera if camera_prior is not None else None,
                       float(offset) if estimate_offset else None, keypoint_offsets,
                       None if offsets_prior is None else offsets_prior.estimated, offsets_cov)


def unknowns_covariance_at(sp: SmoothingProblem, X: np.ndarray, config: NlpConfig,
                           keypoint_offsets: np.ndarray | None = None,
                           lengths: np.ndarray | None = None) -> np.ndarray:
    """The Gauss-Newton (Laplace) covariance of the session-wide unknowns ``config`` estimates
    (lengths, keypoint offsets; ``[lengths?, keypoint offsets?]``, in :func:`solve` 's order) at
    the knot states ``X`` and the segment ``lengths`` (default ``sp`` 's own, also the prior's
    centre), with the offsets at ``keypoint_offsets`` (default zero): their priors'
    information plus what the whole session's residuals carry
    once the trajectory is marginalised. At the simulated truth, with the lengths' prior centred
    there, it is the Bayesian Cramer-Rao bound of the linearised, Gaussian model: the spread of
    an efficient estimator of these data. Raises ``numpy.linalg.LinAlgError`` when the
    information is singular."""
    if config.estimate_camera or config.estimate_time_offset:
        raise ValueError("unknowns_covariance_at covers the lengths and the keypoint offsets only")
    X = np.asarray(X, dtype=float)
    if X.shape != (sp.n_knots, STATE_SIZE):
        raise ValueError(f"X: expected shape ({sp.n_knots}, {STATE_SIZE}), got {X.shape}")
    body = sp.problem.body
    lengths = body.lengths.as_array() if lengths is None else np.asarray(lengths, dtype=float)
    prior = LengthPrior.around(body.lengths, config.length_prior_std) if config.estimate_lengths else None
    offsets_prior = estimated_offsets_prior(sp, config)
    if prior is None and offsets_prior is None:
        raise ValueError("config estimates neither the lengths nor the keypoint offsets")
    traced = TracedFactors.of(sp.problem, sp.config, prior is not None, config.compile,
                              estimate_keypoint_offsets=offsets_prior is not None)
    nlp = SessionNlp(sp, lengths, prior, traced, keypoint_offsets_prior=offsets_prior, scale_at=X)
    parts = [X.ravel()] + ([lengths] if prior is not None else [])
    if offsets_prior is not None:
        K2 = len(offsets_prior.std)
        parts.append(np.zeros(K2) if keypoint_offsets is None else np.asarray(keypoint_offsets, dtype=float))
    return unknowns_covariance(nlp.hess_lag.blocks(np.concatenate(parts)), nlp.fixed_unknowns)


def lengths_offset_sensitivity(sp: SmoothingProblem, X: np.ndarray, lengths: np.ndarray,
                               config: NlpConfig) -> tuple[np.ndarray, np.ndarray]:
    """At the optimum ``(X, lengths)`` of the lengths estimated without the detector's keypoint
    offsets: their covariance given the offsets (5, 5) and ``A`` (5, 2 K), the lengths' shift
    per metre of each offset of the detector (its detections moved by it: ``S_LL^-1 S_Lb``, ``b``
    the model's correction of the detections), from the Schur complement ``S`` over
    ``[lengths, offsets]`` of the trajectory (:func:`unknowns_covariance_at`, without the
    offsets' prior). Offsets of keypoints never detected get zero columns."""
    sigma = max(config.keypoint_offset_std_m, 1e-3)     # a prior to take off again: any scale serves
    both = replace(config, estimate_lengths=True, estimate_keypoint_offsets=True, offsets_min_visible=1e-9,
                   keypoint_offset_std_m=sigma)
    n = len(SEGMENTS)
    full = unknowns_covariance_at(sp, X, both, lengths=lengths)
    free = np.concatenate([np.ones(n, dtype=bool), np.diag(full)[n:] > 0])
    information = np.linalg.inv(full[np.ix_(free, free)])
    information[n:, n:] -= np.eye(len(information) - n) / sigma**2            # the offsets not estimated
    conditional = np.linalg.inv(information[:n, :n])
    A = np.zeros((n, len(free) - n))
    A[:, free[n:]] = conditional @ information[:n, n:]
    return conditional, A


def lengths_covariance_considering_offsets(sp: SmoothingProblem, X: np.ndarray, lengths: np.ndarray,
                                           config: NlpConfig) -> np.ndarray:
    """(5, 5) the estimated lengths' covariance at the optimum ``(X, lengths)`` with the
    detector's constant keypoint offsets (deviation ``config.keypoint_offset_std_m``, not
    estimated) considered: ``C + sigma^2 A A^T`` from :func:`lengths_offset_sensitivity`. The
    offsets move the keypoints as the lengths do; leaving them out made the reported deviations
    far smaller than the errors."""
    conditional, A = lengths_offset_sensitivity(sp, X, lengths, config)
    return conditional + config.keypoint_offset_std_m**2 * A @ A.T


def _solve_with_offset(window, sp: SmoothingProblem, X0: np.ndarray, lengths: np.ndarray,
                       prior: LengthPrior | None, camera_prior: CameraPrior | None, traced: TracedFactors,
                       config: NlpConfig, keypoint_offsets_prior: KeypointOffsetsPrior | None = None):
    """The first window's NLP with the time offset estimated: each solve keeps every camera
    frame on the interval of its instant at the current offset ``ref`` and lets the offset move
    within ``ref +- r`` (``r`` half the window's median knot interval, so the interpolation's
    cubic is never extrapolated more than half an interval); a solve that ends on that trust
    region's edge is repeated with the frames re-attached there. ``window(problem)`` restricts a
    problem to the window. Returns the last solve's ``(X, lengths, report, nlp)`` and the
    number of solves; the report's iterations and times are summed over the solves."""
    bound = config.time_offset_bound_s
    reach = 0.5 * float(np.median(np.diff(window(sp).knots)))
    ref, camera, offsets0 = 0.0, np.zeros(6), None
    # With the keypoint offsets estimated, a solve that ends inside the trust region is repeated
    # once with their pixel scale at its solution (as :func:`solve` does without a time offset).
    rescaled = keypoint_offsets_prior is None
    totals = {"iterations": 0, "build_s": 0.0, "setup_s": 0.0, "solve_s": 0.0}
    solves = 0
    for _ in range(int(np.ceil(2 * bound / reach)) + 3):
        solves += 1
        offset_prior = TimeOffsetPrior(config.time_offset_prior_std, max(-bound, ref - reach), min(bound, ref + reach))
        nlp = SessionNlp(window(shifted_camera(sp, ref, reach)), lengths, prior, traced, camera_prior, camera,
                   offset_prior, ref, keypoint_offsets_prior, X0)
        Xw, Lw, report = nlp.solve(X0, lengths, config, offsets0)
        for key in totals:
            totals[key] += max(report[key], 0)
        if not report["success"]:
            break
        tau, edge = nlp.offset, 1e-3 * reach
        on_edge = (tau - offset_prior.lower < edge and offset_prior.lower > -bound) \
            or (offset_prior.upper - tau < edge and offset_prior.upper < bound)
        if not on_edge:
            if rescaled:
                break
            rescaled = True
        # Re-attach at the new offset and start from this solve's trajectory and unknowns.
        ref, X0, lengths, camera, offsets0 = tau, Xw, Lw, nlp.camera, nlp.keypoint_offsets
    return Xw, Lw, report | totals | {"time_offset_solves": solves}, nlp, solves


def run_nlp(session, problem: Problem, config: NlpConfig = NlpConfig(), seed: int = 0,
            progress: Progress | None = None, initial: Estimate | None = None,
            warm_start: WarmStart | None = None) -> Estimate:
    """Solve a recorded session's NLP; one estimate per knot (default: the camera frames).

    ``initial`` is the warm start; without it ``warm_start`` (``seed``, the first 0.7 of the
    progress) gives it (:func:`solvers.registry.run_nlp` passes the particle filter, or the
    factor-graph smoother when ``config.warm_start == "smoother"``).
    """
    started = time.perf_counter()
    sp = SmoothingProblem.from_session(session, problem, config.smoothing)
    warm_s = 0.0
    if initial is None:
        if warm_start is None:
            raise ValueError("run_nlp needs a warm start: an initial estimate or a warm_start "
                             "(solvers.registry.run_nlp starts from the particle filter)")
        warm_started = time.perf_counter()
        initial = warm_start(session, problem, seed, None if progress is None else (lambda f: progress(0.7 * f)))
        warm_s = time.perf_counter() - warm_started
    start_q = initial.mean if initial.mean is not None else initial.q
    qdot = initial.qdot if initial.backend in ("smoother", "nlp") else None
    X0 = initial_trajectory(sp.knots, initial.t, start_q, qdot)
    refinement = {}
    if config.refine_start is not None and qdot is None:      # a smoother's optimum needs no refining
        refine_started = time.perf_counter()
        X0, refinement = refine_knots(sp, X0, config.refine_start)
        refinement["refine_s"] = time.perf_counter() - refine_started
    sp = sp.with_prior(X0[0])
    solution = solve(sp, X0, config, None if progress is None else (lambda f: progress(0.7 + 0.3 * f)))
    X, diagnostics = solution.X, solution.diagnostics
    q_std = None
    if solution.camera is not None:
        corrected = corrected_extrinsics(problem.require_keypoints().camera.T_camera_world, solution.camera)
        diagnostics["camera_correction"]["T_camera_world"] = {"rotation": corrected.rotation.tolist(),
                                                              "translation_m": corrected.translation.tolist()}
    if config.marginals:
        q_std = _marginal_std(sp, X, solution.lengths, solution.camera, solution.time_offset,
                              config.keypoint_offset_std_m, solution)
    diagnostics |= refinement | {"warm_start": initial.backend or "given", "warm_start_s": warm_s, "knots": sp.n_knots,
                    "wall_time_s": time.perf_counter() - started, "config": asdict(config), "seed": seed}
    return Estimate(sp.knots.copy(), X[:, :N_JOINTS], X[:, N_JOINTS:], q_std, None, "nlp", problem.mode, diagnostics)


def _marginal_std(sp: SmoothingProblem, X: np.ndarray, lengths: np.ndarray,
                  camera: np.ndarray | None = None, offset: float | None = None,
                  keypoint_offset_std_m: float = 0.0, solution: NlpSolution | None = None) -> np.ndarray | None:
    """Joint-angle deviations from the factor graph's marginals at the NLP's optimum (given the
    lengths, the camera correction and the time offset: their own uncertainty is not
    propagated; with the detector's keypoint offsets considered as the smoother's, see
    :attr:`NlpConfig.keypoint_offset_std_m`; when ``solution`` holds estimated offsets, the
    detections corrected by them, their remaining uncertainty propagated and the others'
    considered); None when they cannot be computed."""
    problem = sp.problem
    if not np.allclose(lengths, problem.body.lengths.as_array()):
        problem = replace(problem, body=replace(problem.body, lengths=SegmentLengths(*map(float, lengths))))
    if camera is not None:
        sensor = problem.require_keypoints()
        T = corrected_extrinsics(sensor.camera.T_camera_world, camera)
        problem = replace(problem, keypoints=replace(sensor, camera=sensor.camera.with_extrinsics(T)))
    if problem is not sp.problem:
        sp = replace(sp, problem=problem)
    if offset is not None:
        sp = shifted_camera(sp, offset)
    estimated = None if solution is None else solution.keypoint_offsets_estimated
    if solution is not None and solution.keypoint_offsets is not None:
        sp = offsets_model.corrected(sp, X, solution.keypoint_offsets)
    try:
        ev = sp.evaluate(X)
        P = marginal_covariances(sp, ev)
        if keypoint_offset_std_m > 0:
            D, B, _ = NormalEquations(sp).build(ev)
            S = offset_sensitivities(sp, X, D, B)
            covariance = None if solution is None else solution.keypoint_offsets_covariance
            P = with_offsets_estimated(P, S, np.zeros(len(S), dtype=bool) if estimated is None else estimated,
                                       covariance, keypoint_offset_std_m)
    except (RuntimeError, np.linalg.LinAlgError, ValueError):
        return None
    return np.sqrt(np.maximum(np.diagonal(P, axis1=1, axis2=2)[:, :N_JOINTS], 0.0))


__all__ = ["CAMERA_BOUNDS", "CameraPrior", "corrected_extrinsics", "KeypointOffsetsPrior", "LENGTH_BOUNDS",
           "LengthPrior", "NlpConfig", "NlpSolution", "NlpWarning", "SUCCESS", "SessionNlp", "TimeOffsetPrior",
           "lengths_covariance_considering_offsets", "lengths_offset_sensitivity", "restrict", "run_nlp",
           "shifted_camera", "solve", "unknowns_covariance_at", "windows"]

"""The batch smoother's Levenberg-Marquardt.

``lambda I`` damping and Nielsen's schedule (lambda scaled by ``max(1/3, 1 - (2 rho - 1)^3)``
after an accepted step, ``rho`` the actual over the predicted decrease; ``nu``-doubling after a
rejection), the step from the block-tridiagonal normal equations built in numpy
(:class:`solvers.numerics.normal_equations.NormalEquations`), segment by segment on long
sessions (:class:`solvers.factor_graph.segments.Segments`). ``SmootherConfig(linear_solver="gtsam",
damping="tenfold")`` is the first implementation, kept as the reference: one
``gtsam.JacobianFactor`` per interval, ``GaussianFactorGraph.optimize``, lambda / 10 or x 10.
"""

from __future__ import annotations

import time

import numpy as np

import solvers.factor_graph.segments as segmentation
from graphpose.model.motion import STATE_SIZE
from graphpose.model.smoothing import Evaluation, SmoothingProblem
from solvers.factor_graph.config import SmootherConfig
from solvers.factor_graph.segments import LinearisedSegments, SegmentEvaluation, Segments
from solvers.numerics.gtsam_graphs import GtsamAssembler
from solvers.numerics.normal_equations import NormalEquations


def levenberg_marquardt(sp: SmoothingProblem, X0: np.ndarray, config: SmootherConfig = SmootherConfig()
                        ) -> tuple[np.ndarray, dict, Evaluation]:
    """Minimise the smoothing cost from ``X0`` (T, 20); returns the knot states, the
    diagnostics (iterations, costs, convergence, timings) and the final evaluation."""
    X, diagnostics, final = levenberg_marquardt_linearised(sp, X0, config)
    if isinstance(final, LinearisedSegments):   # the residuals and Jacobians were not kept
        segments = Segments(sp, segmentation.SEGMENT_KNOTS)
        final = segments.merge(segments.evaluate(X, True))
    return X, diagnostics, final


def levenberg_marquardt_linearised(sp: SmoothingProblem, X0: np.ndarray, config: SmootherConfig
                                   ) -> tuple[np.ndarray, dict, Evaluation | LinearisedSegments]:
    """:func:`levenberg_marquardt`; the final evaluation of a problem of more than
    :data:`solvers.factor_graph.segments.SEGMENT_KNOTS` knots on the numpy path is its
    :class:`LinearisedSegments` (the cost and the undamped normal equations at the result, no
    residual kept)."""
    in_numpy, nielsen = config.linear_solver == "numpy", config.damping == "nielsen"
    asm = None if in_numpy else GtsamAssembler(sp)
    size = segmentation.SEGMENT_KNOTS
    segments = Segments(sp, size) if in_numpy and sp.n_knots > size else None
    ne = segments if segments is not None else NormalEquations(sp) if in_numpy or nielsen else None
    evaluate = segments.evaluate if segments is not None else sp.evaluate
    X = np.array(X0, dtype=float)
    lam, nu = config.initial_lambda, 2.0
    timing = {"evaluate_s": 0.0, "assemble_s": 0.0, "solve_s": 0.0}

    def timed(key, f, *args):
        start = time.perf_counter()
        out = f(*args)
        timing[key] += time.perf_counter() - start
        return out

    def linearise(ev):
        D, B, g = ne.build(ev) if ne is not None else (None, None, None)
        return D, B, g, (None if asm is None else asm.binary(ev))

    # Segments: with Jacobians, evaluation and assembly fused per segment (Segments.linearise).
    def evaluation(X, jacobians):
        if segments is not None and jacobians:
            return segments.linearise(X, timing)
        return timed("evaluate_s", evaluate, X, jacobians)

    def system_of(ev):
        if segments is not None:
            return ev.D, ev.B, ev.g, None
        return timed("assemble_s", linearise, ev)

    def step(system, lam):
        D, B, g, binary = system
        if asm is None:         # the numpy path, which always has its normal equations
            assert ne is not None
            return ne.solve(D, B, g, lam)
        assert isinstance(ev, Evaluation)       # GTSAM's path evaluates the problem whole
        graph = asm.graph(binary + asm.unary(ev, lam))
        return graph.optimize().vector().reshape(sp.n_knots, STATE_SIZE)

    ev = evaluation(X, True)
    cost0 = ev.cost
    system = system_of(ev)
    history, accepted, rejected, converged, reason = [ev.cost], 0, 0, False, "max_iterations"
    steps = []  # (lambda, trial cost, gain ratio) of every step tried (None: not available)
    for _ in range(config.max_iterations):
        delta = timed("solve_s", step, system, lam)
        ok = delta is not None and bool(np.all(np.isfinite(delta)))
        # Nielsen's schedule rarely rejects a step: evaluate the trial with its Jacobians,
        # which the next iteration then reuses.
        trial = evaluation(X + delta, nielsen) if ok else None
        rho = None
        if trial is not None and delta is not None and system[2] is not None:
            predicted = 0.5 * float(np.sum(delta * (lam * delta - system[2])))
            rho = (ev.cost - trial.cost) / predicted if predicted > 0 else 0.0
        steps.append((lam, None if trial is None else trial.cost, rho))
        if trial is not None and delta is not None and trial.cost <= ev.cost:
            decrease = ev.cost - trial.cost
            if nielsen:
                assert rho is not None          # Nielsen's schedule always has the normal equations' gradient
                lam, nu = lam * max(config.min_lambda_factor, 1.0 - (2.0 * rho - 1.0) ** 3), 2.0
            else:
                lam = lam / 10.0
            lam = max(lam, 1e-12)
            X, accepted = X + delta, accepted + 1
            small_step = float(np.max(np.abs(delta))) < config.step_tolerance
            small_decrease = decrease <= config.relative_tolerance * max(ev.cost, 1e-300)
            ev = trial if nielsen else evaluation(X, True)
            history.append(ev.cost)
            if small_step or small_decrease:
                converged, reason = True, "step" if small_step else "cost"
                break
            system = system_of(ev)
        else:
            rejected += 1
            if nielsen:
                lam, nu = lam * nu, nu * 2.0
            else:
                lam *= 10.0
            if lam > config.max_lambda:
                converged, reason = True, "lambda"  # no descent left at any damping: a minimum
                break
    recent = history[-6:]
    last_decrease = (recent[0] - recent[-1]) / (len(recent) - 1) / max(recent[-1], 1e-300) if len(recent) > 1 else 0.0
    diagnostics = {"last_relative_decrease": float(last_decrease),      # per step, over the last five accepted
                   "iterations": accepted + rejected, "accepted": accepted, "rejected": rejected,
                   "converged": converged, "stop_reason": reason, "initial_cost": cost0, "final_cost": ev.cost,
                   "cost_history": history, "steps": steps, "final_lambda": lam, "cost_parts": ev.parts,
                   "knots": sp.n_knots, "linear_solver": config.linear_solver, "damping": config.damping, **timing}
    assert not isinstance(ev, SegmentEvaluation)    # ev is always evaluated with its Jacobians
    return X, diagnostics, ev

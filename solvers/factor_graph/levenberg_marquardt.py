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
from graphpose.model.least_squares import Damping, Stopping, damped_least_squares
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

    def solve(X, ev, lam):
        """The damped step from ``ev``'s normal equations, built once per evaluation (None: not
        positive definite, or not finite)."""
        if systems[0] is not ev:
            systems[:] = [ev, system_of(ev)]
        D, B, g, binary = systems[1]

        def step():
            if asm is None:         # the numpy path, which always has its normal equations
                assert ne is not None
                return ne.solve(D, B, g, lam)
            assert isinstance(ev, Evaluation)       # GTSAM's path evaluates the problem whole
            graph = asm.graph(binary + asm.unary(ev, lam))
            return graph.optimize().vector().reshape(sp.n_knots, STATE_SIZE)

        delta = timed("solve_s", step)
        return delta if delta is not None and bool(np.all(np.isfinite(delta))) else None

    def predicted_decrease(ev, delta, lam):
        g = systems[1][2]
        return None if g is None else 0.5 * float(np.sum(delta * (lam * delta - g)))

    systems: list = [None, None]      # the evaluation whose normal equations were built, and them
    damping = Damping(config.initial_lambda, floor=1e-12, ceiling=config.max_lambda, nielsen=nielsen,
                      min_factor=config.min_lambda_factor)
    stopping = Stopping(config.max_iterations, relative_tolerance=config.relative_tolerance,
                        step_tolerance=config.step_tolerance, cost_floor=1e-300)
    # Nielsen's schedule rarely rejects a step: every trial is evaluated with its Jacobians, which
    # the next iteration then reuses; tenfold's trials are evaluated without them.
    fit = damped_least_squares(np.array(X0, dtype=float), lambda X: evaluation(X, True), lambda ev: ev.cost,
                               solve, lambda X, delta: X + delta, damping, stopping,
                               predicted_decrease=predicted_decrease,
                               trial=None if nielsen else (lambda X: evaluation(X, False).cost))
    ev = fit.linearisation
    diagnostics = {"last_relative_decrease": fit.last_relative_decrease,      # per step, over the last five accepted
                   "iterations": fit.iterations, "accepted": fit.accepted, "rejected": fit.rejected,
                   "converged": fit.converged, "stop_reason": fit.stop_reason, "initial_cost": fit.initial_cost,
                   "final_cost": ev.cost, "cost_history": fit.cost_history, "steps": fit.steps,
                   "final_lambda": fit.damping, "cost_parts": ev.parts, "knots": sp.n_knots,
                   "linear_solver": config.linear_solver, "damping": config.damping, **timing}
    assert not isinstance(ev, SegmentEvaluation)    # ev is always evaluated with its Jacobians
    return fit.x, diagnostics, ev

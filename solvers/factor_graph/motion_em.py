"""The motion prior's spectral density estimated from the session (expectation-maximisation).

The paper's ``Sigma_v`` was set for its simulator's smooth moves; real strokes are faster, and a
prior that holds them too tightly makes the smoother trade the images for smoothness (on real
motion the trunk drifts and the keypoint offsets absorb the rest). The density ``q_c`` of each
joint is instead the one that makes the session most likely: EM over the smoother's own Laplace
posterior. E-step: the MAP trajectory (Levenberg-Marquardt, warm-started) and, from the
Gauss-Newton information at it, the knots' marginal and lag-one covariances
(:func:`solvers.numerics.block_tridiagonal.selected_inverse_or_shifted`). M-step:
:func:`graphpose.model.motion.expected_acceleration_psd`. The covariance term is what keeps EM
from following the noise (the MAP alone fits a density that grows with every pass).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from graphpose.model.keypoint_offsets import loosened_problem
from graphpose.model.motion import expected_acceleration_psd
from graphpose.model.smoothing import SmoothingProblem
from solvers.factor_graph.config import SmootherConfig
from solvers.factor_graph.levenberg_marquardt import levenberg_marquardt_linearised
from solvers.factor_graph.segments import LinearisedSegments
from solvers.numerics.block_tridiagonal import selected_inverse_or_shifted
from solvers.numerics.normal_equations import NormalEquations


def with_psd(sp: SmoothingProblem, psd: np.ndarray) -> SmoothingProblem:
    """``sp`` with its motion prior's spectral density set to ``psd`` (10,)."""
    problem = loosened_problem(sp.problem, 1.0)
    motion = replace(problem.motion, acceleration_psd=tuple(float(v) for v in psd))
    return replace(sp, problem=replace(problem, motion=motion))


def fit_motion_psd(sp: SmoothingProblem, X0: np.ndarray, config: SmootherConfig
                   ) -> tuple[SmoothingProblem, np.ndarray, dict]:
    """EM from the problem's density; returns the problem with the estimated density, the last
    E-step's trajectory (a warm start for the final smoothing) and diagnostics
    (``motion_psd`` per joint, rad^2/s^3, its ratio to the prior's, ``em_iterations``,
    ``em_converged``, ``em_lm_iterations``, ``em_s``)."""
    started = time.perf_counter()
    prior = np.asarray(sp.problem.motion.acceleration_psd, dtype=float)
    low, high = prior * config.motion_psd_range[0], prior * config.motion_psd_range[1]
    psd, X = prior.copy(), np.array(X0, dtype=float)
    lm = replace(config, marginals=False)
    lm_iterations, converged, steps = 0, False, 0
    for _ in range(config.motion_em_iterations):
        steps += 1
        current = with_psd(sp, psd)
        X, diagnostics, ev = levenberg_marquardt_linearised(current, X, lm)
        lm_iterations += diagnostics["iterations"]
        D, B = (ev.D, ev.B) if isinstance(ev, LinearisedSegments) else NormalEquations(current).build(ev)[:2]
        Sigma, C, _ = selected_inverse_or_shifted(D, B)
        new = np.clip(expected_acceleration_psd(current.knots, X, Sigma, C), low, high)
        change = float(np.max(np.abs(np.log(new / psd))))
        psd = new
        if change < np.log1p(config.motion_em_tolerance):
            converged = True
            break
    return with_psd(sp, psd), X, {
        "motion_psd": psd.tolist(), "motion_psd_ratio": (psd / prior).tolist(), "em_iterations": steps,
        "em_converged": converged, "em_lm_iterations": lm_iterations, "em_s": time.perf_counter() - started}


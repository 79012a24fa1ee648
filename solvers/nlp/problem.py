"""The CasADi NLP of one smoothing problem (:class:`SessionNlp`)."""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.keypoint_offsets import pixels_per_metre
from graphpose.model.kinematics import SEGMENTS
from graphpose.model.motion import STATE_SIZE
from graphpose.model.smoothing import SmoothingProblem
from solvers.nlp.config import SUCCESS, CameraPrior, KeypointOffsetsPrior, LengthPrior, NlpConfig, TimeOffsetPrior
from solvers.nlp.hessian import gauss_newton_hessian
from solvers.numerics.traced_factors import TracedFactors, keypoint_data, load_casadi, robot_data, robust_terms


class NlpSolution(NamedTuple):
    X: np.ndarray
    """(T, 20) knot states."""
    lengths: np.ndarray
    """(5,) segment lengths used or estimated, m."""
    diagnostics: dict
    camera: np.ndarray | None = None
    """(6,) the estimated camera correction ``[a, d]``, when estimated."""
    time_offset: float | None = None
    """The estimated camera time offset, s, when estimated."""
    keypoint_offsets: np.ndarray | None = None
    """(2 K,) the estimated keypoint offsets, m (keypoint ``j // 2``, image axis ``j % 2``), when estimated."""
    keypoint_offsets_estimated: np.ndarray | None = None
    """(2 K,) which of them were free (the others held at zero)."""
    keypoint_offsets_covariance: np.ndarray | None = None
    """The free offsets' Laplace covariance (the trajectory and the other unknowns marginalised)."""


class SessionNlp:
    """The CasADi NLP of one smoothing problem: decision variables
    ``[vec(X), lengths?, camera?, keypoint offsets?, time offset?]``.

    The objective is traced through the mapped residual functions (its gradient by reverse AD);
    the Gauss-Newton Hessian ``J^T W J`` comes from the mapped per-factor Jacobians, multiplied
    and summed per knot interval in numpy (:func:`solvers.nlp.hessian.gauss_newton_hessian`):
    CasADi's own Jacobian of the whole mapped graph colours it into hundreds of directions, and
    its sparse ``J^T J`` costs as much again."""

    def __init__(self, sp: SmoothingProblem, lengths: np.ndarray, prior: LengthPrior | None, types: TracedFactors,
                 camera_prior: CameraPrior | None = None, camera: np.ndarray | None = None,
                 offset_prior: TimeOffsetPrior | None = None, offset: float = 0.0,
                 keypoint_offsets_prior: KeypointOffsetsPrior | None = None, scale_at: np.ndarray | None = None):
        """``sp`` 's camera frames are attached at their instants with the time offset ``offset``
        (:func:`graphpose.model.camera_time.shifted_camera`); with ``offset_prior`` the offset is
        estimated from there, each frame kept on its interval. With ``keypoint_offsets_prior`` the keypoint
        offsets are estimated, their pixel scale at the knot states ``scale_at`` (the warm start)."""
        ca = load_casadi()
        started = time.perf_counter()
        T = sp.n_knots
        self.T, self.estimate_lengths, self.estimate_camera = T, prior is not None, camera_prior is not None
        self.estimate_time_offset = offset_prior is not None
        if T < 2:
            raise ValueError("the NLP needs at least two knots")
        if types.estimate_lengths != (prior is not None) or types.estimate_camera != (camera_prior is not None) \
                or types.estimate_time_offset != (offset_prior is not None) \
                or (types.n_keypoint_offsets > 0) != (keypoint_offsets_prior is not None):
            raise ValueError("the traced factors and the priors of the session-wide unknowns disagree")
        n_b = types.n_keypoint_offsets
        self.estimate_keypoint_offsets = n_b > 0
        if n_b and scale_at is None:
            raise ValueError("estimating the keypoint offsets needs the knot states of their pixel scale (scale_at)")
        self.camera0 = np.zeros(6) if camera is None else np.asarray(camera, dtype=float)
        self.offset0 = float(offset)
        n_lengths = len(SEGMENTS) if prior is not None else 0
        n_camera = 6 if camera_prior is not None else 0
        n_w = STATE_SIZE * T + types.n_globals
        w = ca.MX.sym("w", n_w)
        X = ca.reshape(w[:STATE_SIZE * T], STATE_SIZE, T)
        L = w[STATE_SIZE * T:STATE_SIZE * T + n_lengths] if prior is not None else ca.DM(lengths)
        Cam = w[STATE_SIZE * T + n_lengths:STATE_SIZE * T + n_lengths + n_camera] if camera_prior is not None \
            else ca.DM(self.camera0)
        Off = w[-1] if offset_prior is not None else ca.DM(self.offset0)
        first_b = STATE_SIZE * T + n_lengths + n_camera
        self.offsets_at = slice(first_b, first_b + n_b)
        Kp = w[self.offsets_at] if n_b else ca.DM.zeros(types.n_keypoint_inputs, 1)
        blocks = [("motion", np.arange(T - 1), np.diff(sp.knots)[None, :])]
        if sp.robot_attachment is not None and len(sp.robot_attachment.interval):
            blocks.append(("robot", sp.robot_attachment.interval, robot_data(sp.robot_attachment, sp.robot).T))
        if sp.camera_attachment is not None and len(sp.camera_attachment.interval):
            att, where = sp.camera_attachment, None
            if offset_prior is not None:       # the frame's stamp in its interval and the interval's length
                if att.tau is None:
                    raise ValueError("estimating the time offset needs the camera attachment's in-interval times")
                where = np.column_stack([att.tau - self.offset0, np.diff(sp.knots)[att.interval]])
            scale = None
            if n_b:
                scale = pixels_per_metre(sp, np.asarray(scale_at, dtype=float))
            blocks.append(("keypoint", att.interval, keypoint_data(sp, where, scale).T))
        for name, interval, _ in blocks:
            if np.any(np.diff(interval) < 0):
                raise ValueError(f"{name} observations must be in time order")
        f = 0
        for name, interval, data in blocks:
            args = (X[:, interval.tolist()], X[:, (interval + 1).tolist()], L, Cam, Off, ca.DM(data),
                    ca.DM(types.types[name].values), Kp)
            value = ca.vec(types.residual[name].map(len(interval))(*args))
            if name == "keypoint":
                rho, _ = robust_terms(ca, sp.config.robust, value[0::2] ** 2 + value[1::2] ** 2, sp.config.robust_scale)
                f = f + ca.sum1(rho)
            else:
                f = f + 0.5 * ca.sumsqr(value)
        if sp.prior_mean is not None and sp.prior_sqrt_information is not None:
            f = f + 0.5 * ca.sumsqr(ca.mtimes(ca.DM(sp.prior_sqrt_information), X[:, 0] - ca.DM(sp.prior_mean)))
        if prior is not None:
            f = f + 0.5 * ca.sumsqr((L - ca.DM(prior.mean)) / ca.DM(prior.std))
        if camera_prior is not None:
            f = f + 0.5 * ca.sumsqr(Cam / ca.DM(camera_prior.std))
        if keypoint_offsets_prior is not None:      # given exactly when n_b > 0 (checked above)
            f = f + 0.5 * ca.sumsqr(Kp / ca.DM(keypoint_offsets_prior.std))
        if offset_prior is not None:
            f = f + 0.5 * (Off / offset_prior.std) ** 2
        self.compiled = types.compiled
        kp = keypoint_offsets_prior
        information = np.diag(np.concatenate([[] if prior is None else 1.0 / prior.std**2,
                                              [] if camera_prior is None else 1.0 / camera_prior.std**2,
                                              [] if kp is None else 1.0 / kp.std**2,
                                              [] if offset_prior is None else [1.0 / offset_prior.std**2]]))
        self.hess_lag = gauss_newton_hessian(sp, types, blocks, lengths, self.camera0, information, self.offset0)
        self.nlp = {"x": w, "f": f}
        lower = np.tile(np.concatenate([LOWER, np.full(N_JOINTS, -np.inf)]), T)
        upper = np.tile(np.concatenate([UPPER, np.full(N_JOINTS, np.inf)]), T)
        if prior is not None:
            lower, upper = np.concatenate([lower, prior.lower]), np.concatenate([upper, prior.upper])
        if camera_prior is not None:
            lower, upper = np.concatenate([lower, camera_prior.lower]), np.concatenate([upper, camera_prior.upper])
        if keypoint_offsets_prior is not None:
            lower = np.concatenate([lower, keypoint_offsets_prior.lower])
            upper = np.concatenate([upper, keypoint_offsets_prior.upper])
        if offset_prior is not None:
            lower, upper = np.append(lower, offset_prior.lower), np.append(upper, offset_prior.upper)
        self.lower, self.upper = lower, upper
        self.fixed_unknowns = (lower == upper)[STATE_SIZE * T:]
        """Session-wide unknowns held by their bounds (the offsets not estimated)."""
        self.build_s = time.perf_counter() - started

    def solve(self, X0: np.ndarray, lengths0: np.ndarray, config: NlpConfig,
              keypoint_offsets0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
        ca = load_casadi()
        started = time.perf_counter()
        self.camera, self.offset = self.camera0, self.offset0      # unless IPOPT returns better
        self.keypoint_offsets = None
        options = {"hess_lag": self.hess_lag, "print_time": False,
                   "ipopt.print_level": config.print_level, "ipopt.sb": "yes", "ipopt.tol": config.tolerance,
                   "ipopt.max_iter": config.max_iterations, "ipopt.linear_solver": config.linear_solver,
                   "ipopt.mu_init": config.mu_init, "ipopt.mu_strategy": "adaptive", "error_on_fail": False,
                   # IPOPT relaxes every bound by 1e-8 while it works; the answer must honour them.
                   "ipopt.honor_original_bounds": "yes", "ipopt.acceptable_tol": config.acceptable_tolerance,
                   "ipopt.acceptable_iter": 10}
        solver = ca.nlpsol("graphpose_nlp", "ipopt", self.nlp, options)
        setup_s = time.perf_counter() - started
        x0 = np.asarray(X0, dtype=float).copy()
        margin = 1e-6 * (UPPER - LOWER)
        x0[:, :N_JOINTS] = np.clip(x0[:, :N_JOINTS], LOWER + margin, UPPER - margin)
        w0 = np.concatenate([x0.ravel()] + ([np.asarray(lengths0, dtype=float)] if self.estimate_lengths else [])
                            + ([self.camera0] if self.estimate_camera else [])
                            + ([np.clip(np.zeros(self.offsets_at.stop - self.offsets_at.start)
                                        if keypoint_offsets0 is None else keypoint_offsets0,
                                        self.lower[self.offsets_at], self.upper[self.offsets_at])]
                               if self.estimate_keypoint_offsets else [])
                            + ([[np.clip(self.offset0, self.lower[-1], self.upper[-1])]]
                               if self.estimate_time_offset else []))
        started = time.perf_counter()
        try:
            solution = solver(x0=w0, lbx=self.lower, ubx=self.upper)
        except RuntimeError as error:          # an evaluation error inside IPOPT: reported, not raised
            return x0, np.asarray(lengths0, dtype=float), {
                "status": f"error: {str(error).splitlines()[0][:200]}", "iterations": -1, "success": False,
                "final_cost": float("nan"), "build_s": self.build_s, "setup_s": setup_s,
                "solve_s": time.perf_counter() - started}
        solve_s = time.perf_counter() - started
        stats = solver.stats()
        w = np.asarray(solution["x"]).ravel()
        X = w[:STATE_SIZE * self.T].reshape(self.T, STATE_SIZE)
        n_lengths = len(SEGMENTS) if self.estimate_lengths else 0
        lengths = w[STATE_SIZE * self.T:STATE_SIZE * self.T + n_lengths] if self.estimate_lengths \
            else np.asarray(lengths0, dtype=float)
        self.camera = w[STATE_SIZE * self.T + n_lengths:STATE_SIZE * self.T + n_lengths + 6] \
            if self.estimate_camera else self.camera0
        self.offset = float(w[-1]) if self.estimate_time_offset else self.offset0
        self.keypoint_offsets = w[self.offsets_at].copy() if self.estimate_keypoint_offsets else None
        self.solution = w
        status = str(stats.get("return_status", "unknown"))
        return X, lengths, {"status": status, "iterations": int(stats.get("iter_count", -1)),
                            "success": status in SUCCESS, "final_cost": float(solution["f"]),
                            "build_s": self.build_s, "setup_s": setup_s, "solve_s": solve_s}

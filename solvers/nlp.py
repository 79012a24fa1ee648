"""The NLP backend: the paper's constrained argmin solved by IPOPT, with hard joint limits.

The problem is the factor graph's (:class:`graphpose.smoothing.SmoothingProblem`: same knots,
same Gaussian-process attachment of every robot sample and camera frame, same whitened
residuals, same robust loss on the keypoints, same weak prior on the first knot, same
knot-by-knot refinement of the warm start), but the joint limits are the paper's
``q_min <= q <= q_max`` as IPOPT bounds instead of hinge factors. Every residual type is traced
on CasADi ``SX`` symbols from the shared scalar definitions (:func:`graphpose.kinematics.evaluate_chain`,
:mod:`graphpose.observations`, :mod:`graphpose.motion`) and ``map`` ped over its factors, so the
NLP has exact sparse first derivatives (reverse AD of the objective). The Hessian of the
Lagrangian is the Gauss-Newton matrix ``J^T W J`` (``W`` the robust loss's second derivative
per keypoint, clipped to be positive semi-definite, :func:`_robust_row_weights`), assembled
from the mapped per-factor Jacobians in numpy (:func:`_gauss_newton_hessian`) and passed as
IPOPT's ``hess_lag``: a Gauss-Newton Hessian was 4x faster than CasADi's exact one of a mapped
graph (/work/shared/MEASUREMENTS.md), and CasADi's own Jacobian of the whole graph 10x slower
than the per-factor one. The session's constants are inputs of the traced functions, so they
are compiled to C once per machine and cached (:attr:`NlpConfig.compile`).

Extra unknowns a factor graph handles awkwardly are decision variables shared by the whole
session: the subject's five segment lengths (the paper's psi, its Eqs. 9-10), with a Gaussian
prior centred on the session's lengths (the stature or CPA estimate) and physiological
bounds; and a correction of the camera's extrinsic pose (:attr:`NlpConfig.estimate_camera`).

Long sessions are solved in overlapping windows (:attr:`NlpConfig.window_s`); each window keeps
the knots of its core and its margins absorb the boundary effect.

A solve that IPOPT does not report as successful falls back to the warm start, with the
status in the diagnostics and a :class:`NlpWarning`.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import asdict, dataclass, field
from typing import Literal, NamedTuple

import numpy as np

from graphpose.estimate import Estimate
from graphpose.joints import LOWER, N_JOINTS, UPPER
from graphpose.kinematics import SEGMENTS, SegmentLengths
from graphpose.motion import STATE_SIZE
from graphpose.problem import Problem
from graphpose.smoothing import (
    Attachment,
    SmoothingConfig,
    SmoothingProblem,
    initial_trajectory,
)
from solvers.knot_init import KnotRefinement, refine_knots

SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
"""IPOPT return statuses whose solution is kept."""

CAMERA_BOUNDS = (0.5, 0.5)
"""Largest camera correction the NLP may estimate: rotation parameter (rad) and translation (m)
per axis; beyond that the calibration is not spoilt but wrong, and should be redone."""

LENGTH_BOUNDS = (0.75, 1.25)
"""Physiological bounds of each segment length, as fractions of its prior mean: Drillis and
Contini's segment-to-stature ratios vary by about 5-10 % between adults (Winter, *Biomechanics
and Motor Control of Human Movement*, Table 4.1), and statures between 1.50 and 1.92 m cover
the paper's participants; 25 % keeps every plausible adult inside without admitting a collapsed
or doubled segment."""


class NlpWarning(UserWarning):
    """IPOPT did not converge; the warm start is returned instead."""


def _ca():
    try:
        import casadi
    except ImportError as error:  # pragma: no cover - casadi is a declared extra
        raise ImportError("the NLP backend needs CasADi: pip install 'graphpose[casadi]'") from error
    return casadi


@dataclass(frozen=True)
class NlpConfig:
    """Settings of the NLP backend."""

    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    """Knots, robust loss and first-knot prior: the factor graph's."""
    estimate_lengths: bool = False
    """Estimate the five segment lengths jointly with the trajectory."""
    length_prior_std: float = 0.05
    """Deviation of the lengths' prior, as a fraction of each prior mean (the session's lengths):
    stature-based regressions of segment lengths are good to about 5 %."""
    estimate_camera: bool = False
    """Estimate a correction of the camera's extrinsic pose jointly with the trajectory: a
    rotation ``a`` (3, rad to first order) and a translation ``d`` (3, m) with
    ``T_camera_world' = (Cay(a / 2), d) T_camera_world`` (``Cay`` the Cayley map,
    :func:`graphpose.geometry.cayley_rotation`)."""
    camera_prior_std: tuple[float, float] = (0.05, 0.05)
    """Deviations of the camera correction's zero-mean prior: rotation (rad, about 3 deg) and
    translation (m): an extrinsic calibration that a bumped tripod or a re-placed camera spoils."""
    window_s: float | None = 60.0
    """Sessions longer than this are solved in overlapping windows of this length; None: one NLP."""
    overlap_s: float = 4.0
    """Margin on each side of a window's core, s; its knots are solved but not kept."""
    max_iterations: int = 200
    tolerance: float = 1e-6
    """IPOPT's ``tol`` (scaled NLP error)."""
    acceptable_tolerance: float = 1e-4
    """IPOPT's ``acceptable_tol``: after 10 iterations in a row below it (a stall, e.g. on a
    session whose model is wrong: its Gauss-Newton steps then shrink only linearly) the solve
    ends as ``Solved_To_Acceptable_Level``, which is kept."""
    linear_solver: Literal["mumps", "spral"] = "mumps"
    """IPOPT's sparse symmetric solver (the HSL solvers are not shipped with CasADi's IPOPT)."""
    compile: Literal["auto", "jit", "none"] = "auto"
    """Compile the traced residuals and Jacobians to C (``auto``: when a C compiler is found;
    ``jit``: required). The library is cached on disk (``GRAPHPOSE_CACHE`` or
    ``~/.cache/graphpose``) and serves every session, since the session's constants are inputs;
    the first compile takes tens of seconds once per machine. ``none``: CasADi's virtual machine."""
    warm_start: Literal["pf", "smoother"] = "pf"
    """Initialiser when none is given: the particle filter, or the factor graph (itself started
    from the particle filter)."""
    refine_start: KnotRefinement | None = field(default_factory=KnotRefinement)
    """Refine the warm start knot by knot first, as the factor graph does
    (:func:`solvers.knot_init.refine_knots`); None: start from it as it is."""
    marginals: bool = True
    """Joint-angle deviations (``Estimate.q_std``) from the factor graph's marginals at the optimum."""
    print_level: int = 0
    """IPOPT's own iteration log (0: silent, 5: one line per iteration)."""
    mu_init: float = 1e-4
    """Initial barrier parameter: small, because the warm start is already near the optimum and
    the default 0.1 would first push every joint away from its limits."""

    def __post_init__(self) -> None:
        if len(self.camera_prior_std) != 2 or not all(s > 0 for s in self.camera_prior_std):
            raise ValueError(f"camera_prior_std must be two positive deviations, got {self.camera_prior_std}")
        if not self.length_prior_std > 0:
            raise ValueError(f"length_prior_std must be positive, got {self.length_prior_std}")
        if self.window_s is not None and not self.window_s > 0:
            raise ValueError(f"window_s must be positive or None, got {self.window_s}")
        if not self.overlap_s >= 0:
            raise ValueError(f"overlap_s must be non-negative, got {self.overlap_s}")
        if self.window_s is not None and not self.window_s > 2 * self.overlap_s:
            raise ValueError(f"window_s ({self.window_s}) must exceed twice overlap_s ({self.overlap_s})")
        if self.compile not in ("auto", "jit", "none"):
            raise ValueError(f"compile must be 'auto', 'jit' or 'none', got {self.compile!r}")
        if self.warm_start not in ("pf", "smoother"):
            raise ValueError(f"warm_start must be 'pf' or 'smoother', got {self.warm_start!r}")
        if self.linear_solver not in ("mumps", "spral"):
            raise ValueError(f"linear_solver must be 'mumps' or 'spral', got {self.linear_solver!r}")
        if self.max_iterations < 1 or not self.tolerance > 0 or not self.mu_init > 0 \
                or not self.acceptable_tolerance >= self.tolerance:
            raise ValueError("max_iterations, tolerance and mu_init must be positive, and acceptable_tolerance "
                             "at least tolerance")


# The residuals of one factor of each type, traced from the shared model.


def _interpolated_state(ca, xa, xb, c):
    """``x(tau) = Lambda x_k + Psi x_k1`` (graphpose.smoothing's attachment) from the per-joint
    2x2 blocks ``c = [Lambda (row-major), Psi (row-major)]``: the state is ``[q (10), qdot (10)]``,
    so each block acts on it as ``kron(block, I_10)``."""
    eye = ca.DM.eye(N_JOINTS)
    lam, psi = ca.reshape(c[0:4], 2, 2).T, ca.reshape(c[4:8], 2, 2).T
    return ca.mtimes(ca.kron(lam, eye), xa) + ca.mtimes(ca.kron(psi, eye), xb)


def _coefficients(att: Attachment) -> np.ndarray:
    """(8, n) interpolation blocks per observation, in :func:`_interpolated_state` 's order."""
    n = len(att.interval)
    return np.concatenate([att.lam.reshape(n, 4), att.psi.reshape(n, 4)], axis=1).T


@dataclass(frozen=True, eq=False)
class _FactorType:
    """One residual type on ``(x_k, x_k1, lengths, data, params)``: its value and its
    (robust-weighted) Jacobian with respect to ``[x_k, x_k1]`` (and the lengths when they are
    estimated). ``params`` holds the session's constants (chair, stylus, robot base, camera,
    deviations), so that the compiled code serves every session; ``values`` is this problem's."""

    residual: object
    jacobian: object
    rows: int
    globals: np.ndarray
    """Indices, in the session-wide unknowns ``[lengths?, camera?]``, of the Jacobian's columns
    after the 40 of the two knots."""
    values: np.ndarray


def _factor_types(problem: Problem, estimate_lengths: bool, robust: str, robust_scale: float,
                  estimate_camera: bool = False) -> dict:
    """The factor types of ``problem`` (``motion``, ``robot``, ``keypoint``), traced on CasADi
    symbols from the shared scalar definitions (:func:`graphpose.kinematics.evaluate_chain`,
    :mod:`graphpose.observations`, :mod:`graphpose.motion`) with every constant an input."""
    from graphpose.camera import CameraParameters
    from graphpose.geometry import cayley_rotation
    from graphpose.kinematics import evaluate_chain
    from graphpose.motion import motion_residual_values, velocity_smoothness_values
    from graphpose.observations import keypoint_residual_values, stylus_residual_values
    from graphpose.ops import add, casadi_ops, matvec
    from solvers.pf_compiled import (
        _columns,
        _triple,
        body_parameters,
        camera_parameters,
        robot_parameters,
    )

    ca, ops = _ca(), casadi_ops()
    xa, xb = ca.SX.sym("xa", STATE_SIZE), ca.SX.sym("xb", STATE_SIZE)
    lengths, correction = ca.SX.sym("lengths", len(SEGMENTS)), ca.SX.sym("camera", 6)
    entries = lambda v, n: [v[i] for i in range(n)]  # noqa: E731
    n_lengths = len(SEGMENTS) if estimate_lengths else 0

    def factor(name, data, params, values, value, uses, row_weights=None):
        wrt, columns, tag = [xa, xb], [], ""
        if "lengths" in uses and estimate_lengths:
            wrt, columns, tag = wrt + [lengths], columns + list(range(n_lengths)), tag + "_L"
        if "camera" in uses and estimate_camera:
            wrt, columns, tag = wrt + [correction], columns + list(range(n_lengths, n_lengths + 6)), tag + "_C"
        J = ca.densify(ca.jacobian(value, ca.vertcat(*wrt)))
        if row_weights is not None:
            J = ca.mtimes(row_weights, J)
        inputs, names = [xa, xb, lengths, correction, data, params], ["xa", "xb", "lengths", "camera", "data", "params"]
        name = f"gp_nlp_{name}{tag}"
        return _FactorType(ca.Function(f"{name}_residual", inputs, [value], names, ["residual"]),
                           ca.Function(f"{name}_jacobian", inputs, [J], names, ["jacobian"]),
                           value.numel(), np.array(columns, dtype=int), np.asarray(values, dtype=float))

    def chain(x, body):                       # body: T_world_pelvis and T_grasp_stylus, row-major
        q = x[:N_JOINTS]
        return evaluate_chain([ca.cos(q[i]) for i in range(N_JOINTS)], [ca.sin(q[i]) for i in range(N_JOINTS)],
                              entries(lengths, len(SEGMENTS)), _columns(body, 0), _triple(body, 9),
                              _columns(body, 12), _triple(body, 21))

    types = {}
    smooth = problem.motion.velocity_smoothness_std
    dt, params = ca.SX.sym("dt"), ca.SX.sym("params", N_JOINTS * (2 if smooth is not None else 1))
    value = motion_residual_values(entries(xa, STATE_SIZE), entries(xb, STATE_SIZE), dt, entries(params, N_JOINTS))
    values = list(problem.motion.acceleration_psd)
    if smooth is not None:
        value += velocity_smoothness_values(entries(xa, STATE_SIZE), entries(xb, STATE_SIZE),
                                            [params[N_JOINTS + j] for j in range(N_JOINTS)])
        values += list(smooth)
    types["motion"] = factor("motion" + ("_smooth" if smooth is not None else ""), dt, params, values,
                             ca.vertcat(*value), ())
    body_values = body_parameters(problem.body)[len(SEGMENTS):]
    if problem.uses_stylus:
        data, params = ca.SX.sym("data", 8 + 18), ca.SX.sym("params", 24 + 24)   # interpolation, sample
        x, m = _interpolated_state(ca, xa, xb, data[:8]), data[8:]
        measured = (_triple(m, 0), tuple(tuple(m[3 + 3 * j + i] for i in range(3)) for j in range(3)),
                    _triple(m, 12), _triple(m, 15))                        # rotation stored by columns
        robot = params[24:]
        value = stylus_residual_values(ops, chain(x, params[:24]), entries(x[N_JOINTS:], N_JOINTS),
                                       _columns(robot, 0), _triple(robot, 9), measured, entries(robot[12:], 12))
        types["robot"] = factor("robot", data, params, np.concatenate([body_values, robot_parameters(problem.stylus)]),
                                ca.vertcat(*value), ("lengths",))
    if problem.uses_keypoints:
        sensor = problem.keypoints
        K = len(sensor.landmarks)
        data = ca.SX.sym("data", 8 + 3 * K)                    # interpolation blocks, pixels, weights
        params = ca.SX.sym("params", 24 + 28 + K + 1)          # body, camera, deviations, loss scale
        x = _interpolated_state(ca, xa, xb, data[:8])
        cam = params[24:]
        # The corrected extrinsics (an identity correction when the camera is not estimated).
        C = cayley_rotation(tuple(0.5 * correction[i] for i in range(3)))
        R0 = _columns(cam, 16)
        camera = CameraParameters(cam[0], cam[1], cam[2], cam[3], tuple(cam[4 + i] for i in range(12)),
                                  tuple(matvec(C, column) for column in R0),
                                  add(matvec(C, _triple(cam, 25)), _triple(correction, 3)))
        pixels, weights = data[8:8 + 2 * K], data[8 + 2 * K:]
        value = ca.vertcat(*keypoint_residual_values(
            ops, chain(x, params[:24]), camera, sensor.landmark_indices,
            [(pixels[2 * k], pixels[2 * k + 1]) for k in range(K)], entries(weights, K), entries(cam[28:28 + K], K)))
        name = "keypoint_" + "_".join(map(str, sensor.landmark_indices)) + "_" + robust.replace("-", "_")
        types["keypoint"] = factor(name, data, params,
                                   np.concatenate([body_values, camera_parameters(sensor), [robust_scale]]), value,
                                   ("lengths", "camera"), _robust_row_weights(ca, value, robust, params[-1]))
    return types


def _robust_row_weights(ca, value, kind: str, c: float):
    """``A`` (2K x 2K, block diagonal) with ``A^T A`` the robust loss's Hessian with respect to
    each keypoint's 2-vector ``r``, clipped to be positive semi-definite:
    ``rho'' = w I + 2 w'(s^2) r r^T`` (``w`` the IRLS weight), i.e. ``w`` across ``r`` and
    ``max(w + 2 w' s^2, 0)`` along it (Triggs et al. 2000, as Ceres corrects robust losses).
    Plain IRLS (``w I``) overstates the curvature along the residual of a down-weighted
    keypoint, which made IPOPT's last iterations converge only linearly. None for no loss."""
    if kind == "none":
        return None
    s2, scale = ca.SX.sym("s2"), ca.SX.sym("scale")
    _, w = _robust_terms(ca, kind, s2, scale)
    weight = ca.Function("weight", [s2, scale], [w, ca.gradient(w, s2)])
    blocks = []
    for k in range(value.numel() // 2):
        r = value[2 * k:2 * k + 2]
        norm2 = ca.sumsqr(r)
        w_k, dw_k = weight(norm2, c)
        along = ca.sqrt(ca.fmax(w_k + 2 * dw_k * norm2, 0.0))
        u = r / ca.sqrt(norm2 + 1e-300)
        P = ca.mtimes(u, u.T)
        # At r = 0 (a missing keypoint, or an exact fit) the direction is undefined: w I there.
        blocks.append(ca.if_else(norm2 > 1e-24, ca.sqrt(w_k) * (ca.DM.eye(2) - P) + along * P,
                                 ca.sqrt(w_k) * ca.DM.eye(2)))
    return ca.diagcat(*blocks)


def _robust_terms(ca, kind: str, s2, c: float):
    """CasADi ``rho(s^2)`` and IRLS weight of :func:`graphpose.smoothing.robust_loss` (same
    conventions; the test checks they agree)."""
    if kind == "none":
        return 0.5 * s2, None
    if kind == "huber":
        s = ca.sqrt(s2 + 1e-300)
        return ca.if_else(s <= c, 0.5 * s2, c * s - 0.5 * c * c), ca.if_else(s <= c, 1.0, c / s)
    if kind == "cauchy":
        return 0.5 * c * c * ca.log1p(s2 / (c * c)), 1.0 / (1.0 + s2 / (c * c))
    if kind == "geman-mcclure":
        return 0.5 * c * c * s2 / (c * c + s2), c**4 / (c * c + s2) ** 2
    raise ValueError(f"unknown robust loss {kind!r}")


# One NLP over a stretch of knots.


@dataclass(frozen=True)
class LengthPrior:
    """Gaussian prior and bounds of the five segment lengths (SEGMENTS order), m."""

    mean: np.ndarray
    std: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @classmethod
    def around(cls, lengths: SegmentLengths, relative_std: float) -> "LengthPrior":
        mean = lengths.as_array()
        return cls(mean, relative_std * mean, LENGTH_BOUNDS[0] * mean, LENGTH_BOUNDS[1] * mean)


@dataclass(frozen=True)
class CameraPrior:
    """Zero-mean Gaussian prior and bounds of the camera correction ``[a (3), d (3)]``."""

    std: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @classmethod
    def of(cls, std: tuple[float, float]) -> "CameraPrior":
        bound = np.repeat(CAMERA_BOUNDS, 3)
        return cls(np.repeat(np.asarray(std, dtype=float), 3), -bound, bound)


def corrected_extrinsics(T_camera_world, correction: np.ndarray):
    """``T_camera_world`` with the correction ``[a, d]`` applied (see :attr:`NlpConfig.estimate_camera`)."""
    from graphpose.geometry import Transform, array_from_columns, cayley_rotation

    a, d = np.asarray(correction[:3], dtype=float), np.asarray(correction[3:], dtype=float)
    C = array_from_columns(cayley_rotation(tuple(0.5 * a)))
    return Transform(C @ T_camera_world.rotation, C @ T_camera_world.translation + d)


class NlpSolution(NamedTuple):
    X: np.ndarray
    """(T, 20) knot states."""
    lengths: np.ndarray
    """(5,) segment lengths used or estimated, m."""
    diagnostics: dict
    camera: np.ndarray | None = None
    """(6,) the estimated camera correction ``[a, d]``, when estimated."""


def _hessian_layout(T: int, n_lengths: int):
    """The upper triangle of the block-tridiagonal Gauss-Newton matrix, with the arrow of the
    ``n_lengths`` session-wide unknowns (lengths, camera) last, as compressed columns:
    ``(colind, row, source)`` with ``source`` indexing the concatenation
    ``[D (T, 20, 20), B (T-1, 20, 20), H_xL (T, 20, L), H_LL (L, L)]`` raveled."""
    n = STATE_SIZE
    k, r, c = np.meshgrid(np.arange(T), np.arange(n), np.arange(n), indexing="ij")
    upper = r <= c
    cols = [(n * k + c)[upper]]
    rows = [(n * k + r)[upper]]
    src = [(k * n * n + r * n + c)[upper]]
    offset = T * n * n
    if T > 1:                                           # B_k couples x_k (rows) and x_{k+1} (columns)
        cols.append((n * (k[:-1] + 1) + c[:-1]).ravel())
        rows.append((n * k[:-1] + r[:-1]).ravel())
        src.append((offset + k[:-1] * n * n + r[:-1] * n + c[:-1]).ravel())
    offset += (T - 1) * n * n
    if n_lengths:
        kk, rr, ll = np.meshgrid(np.arange(T), np.arange(n), np.arange(n_lengths), indexing="ij")
        cols.append((n * T + ll).ravel())
        rows.append((n * kk + rr).ravel())
        src.append((offset + kk * n * n_lengths + rr * n_lengths + ll).ravel())
        offset += T * n * n_lengths
        a, b = np.triu_indices(n_lengths)
        cols.append(n * T + b)
        rows.append(n * T + a)
        src.append(offset + a * n_lengths + b)
    cols, rows, src = (np.concatenate(x) for x in (cols, rows, src))
    order = np.lexsort((rows, cols))
    colind = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=n * T + n_lengths))])
    return colind, rows[order], src[order]


class _Stacking:
    """How one residual type's per-factor Jacobians ``J^T`` (n, width, rows) become per-interval
    products ``sum J^T J``: the factors of an interval side by side in a zero-padded
    (T-1, width, S rows) stack, one batched product for all intervals; the few factors beyond
    ``S`` in an interval (robot samples in a camera gap) in extra rounds, one factor per
    interval per round, so that the fancy ``+=`` of the caller is exact."""

    def __init__(self, interval: np.ndarray, T: int):
        self.interval = interval
        counts = np.bincount(interval, minlength=T - 1)
        self.slot = np.arange(len(interval)) - (np.cumsum(counts) - counts)[interval]
        self.S = max(1, int(np.ceil(np.percentile(counts, 98))))
        self.stacked = np.flatnonzero(self.slot < self.S)
        self.rounds = [np.flatnonzero(self.slot == s) for s in range(self.S, int(counts.max(initial=0)))]
        self.T = T

    def products(self, Jt: np.ndarray):
        """``(intervals, sum_i J_i^T J_i)`` pairs with distinct intervals within each pair."""
        m, width, rows = Jt.shape
        P = np.zeros((self.T - 1, width, self.S, rows))
        i = self.stacked
        P[self.interval[i], :, self.slot[i], :] = Jt[i]
        P = P.reshape(self.T - 1, width, self.S * rows)
        yield np.arange(self.T - 1), P @ np.swapaxes(P, 1, 2)
        for i in self.rounds:
            yield self.interval[i], Jt[i] @ np.swapaxes(Jt[i], 1, 2)


class _Traced(NamedTuple):
    """The factor types of a problem, compiled once for every window."""

    residual: dict
    jacobian: dict
    types: dict
    estimate_lengths: bool
    compiled: bool
    estimate_camera: bool = False

    @property
    def n_globals(self) -> int:
        return len(SEGMENTS) * self.estimate_lengths + 6 * self.estimate_camera

    @classmethod
    def of(cls, problem: Problem, config: SmoothingConfig, estimate_lengths: bool, compile: str,
           estimate_camera: bool = False) -> "_Traced":
        """The problem's factor types, as C compiled once per machine (cached, see
        :func:`_compiled_library`) unless ``compile`` is ``"none"`` or no compiler is found
        (``"jit"`` then raises), else CasADi's virtual machine."""
        types = _factor_types(problem, estimate_lengths, config.robust, config.robust_scale, estimate_camera)
        residual = {k: t.residual for k, t in types.items()}
        jacobian = {k: t.jacobian for k, t in types.items()}
        compiled = False
        if compile != "none":
            from solvers.pf_compiled import compiler

            if compiler() is None:
                if compile == "jit":
                    raise RuntimeError("compile='jit' needs a C compiler (gcc or cc on the PATH, or CC)")
            else:
                ca = _ca()
                for k, t in types.items():
                    library = _compiled_library([t.residual, t.residual.reverse(1), t.jacobian])
                    residual[k] = ca.external(t.residual.name(), str(library))
                    jacobian[k] = ca.external(t.jacobian.name(), str(library))
                compiled = True
        return cls(residual, jacobian, types, estimate_lengths, compiled, estimate_camera)


def _compiled_library(functions):
    """The path of a shared library of CasADi-generated C for ``functions``, compiled once and cached on disk
    (keyed by the code, so any change of the model compiles anew)."""
    from solvers.pf_compiled import _compile, compiler

    generator = _ca().CodeGenerator("gp_nlp.c", {"with_header": False})
    for f in functions:
        generator.add(f)
    return _compile(generator.dump(), compiler())


def _gauss_newton_hessian(sp: SmoothingProblem, types: _Traced, blocks: list, prior: "LengthPrior | None",
                          lengths: np.ndarray, camera_prior: CameraPrior | None = None,
                          camera: np.ndarray | None = None):
    """IPOPT's ``hess_lag``: ``lam_f J^T W J`` from the mapped per-factor Jacobians, the
    products batched in numpy and summed per knot interval (block tridiagonal), with the
    session-wide unknowns (lengths, camera correction) as the arrow's last rows."""
    ca = _ca()
    T, n = sp.n_knots, STATE_SIZE
    n_g = types.n_globals
    n_lengths = len(SEGMENTS) if types.estimate_lengths else 0
    n_w = n * T + n_g
    colind, row, source = _hessian_layout(T, n_g)
    sparsity = ca.Sparsity(n_w, n_w, colind.tolist(), row.tolist())
    camera = np.zeros(6) if camera is None else np.asarray(camera, dtype=float)
    evaluations, keep_alive = [], []
    for name, interval, data in blocks:
        ft, m = types.types[name], len(interval)
        mapped = types.jacobian[name].map(m)
        buffer, run = mapped.buffer()
        arrays = [np.zeros((m, n)), np.zeros((m, n)), np.tile(np.asarray(lengths, dtype=float), (m, 1)),
                  np.tile(camera, (m, 1)), np.ascontiguousarray(data.T), np.tile(ft.values, (m, 1)),
                  np.zeros((m, 2 * n + len(ft.globals), ft.rows))]
        for i, a in enumerate(arrays[:6]):
            buffer.set_arg(i, memoryview(a))
        buffer.set_res(0, memoryview(arrays[6]))
        evaluations.append((run, arrays, _Stacking(interval, T), ft.globals))
        keep_alive.append((mapped, buffer))   # the buffer points into them
    prior_block = None if sp.prior_mean is None else sp.prior_sqrt_information.T @ sp.prior_sqrt_information
    global_block = np.zeros((n_g, n_g))
    if prior is not None:
        global_block[:n_lengths, :n_lengths] = np.diag(1.0 / prior.std**2)
    if camera_prior is not None:
        global_block[n_lengths:, n_lengths:] = np.diag(1.0 / camera_prior.std**2)
    rows_of_state = np.arange(n)[None, :, None]

    class GaussNewtonHessian(ca.Callback):
        def __init__(self):
            ca.Callback.__init__(self)
            self.construct("gauss_newton_hessian", {})
            self.keep_alive = keep_alive

        def get_n_in(self):
            return 4

        def get_n_out(self):
            return 1

        def get_name_in(self, i):
            return ("x", "p", "lam_f", "lam_g")[i]

        def get_name_out(self, i):
            return "triu_hess_gamma_x_x"

        def get_sparsity_in(self, i):
            return (ca.Sparsity.dense(n_w, 1), ca.Sparsity(0, 1), ca.Sparsity.dense(1, 1), ca.Sparsity(0, 1))[i]

        def get_sparsity_out(self, i):
            return sparsity

        def has_eval_buffer(self):
            return True

        def eval_buffer(self, arg, res):
            w = np.frombuffer(arg[0], dtype=np.float64)
            X = w[:n * T].reshape(T, n)
            D, B = np.zeros((T, n, n)), np.zeros((max(T - 1, 0), n, n))
            HxG, HGG = np.zeros((T, n, n_g)), global_block.copy()
            for run, arrays, stacking, columns in evaluations:
                arrays[0][...] = X[stacking.interval]
                arrays[1][...] = X[stacking.interval + 1]
                if n_lengths:
                    arrays[2][...] = w[n * T:n * T + n_lengths]   # every factor's copy of the unknowns
                if types.estimate_camera:
                    arrays[3][...] = w[n * T + n_lengths:]
                run()
                for at, G in stacking.products(arrays[6]):
                    D[at] += G[:, :n, :n]
                    D[at + 1] += G[:, n:2 * n, n:2 * n]
                    B[at] += G[:, :n, n:2 * n]
                    if len(columns):                              # distinct knots and columns: exact
                        HxG[at[:, None, None], rows_of_state, columns] += G[:, :n, 2 * n:]
                        HxG[at[:, None, None] + 1, rows_of_state, columns] += G[:, n:2 * n, 2 * n:]
                        HGG[np.ix_(columns, columns)] += G[:, 2 * n:, 2 * n:].sum(axis=0)
            if prior_block is not None:
                D[0] += prior_block
            out = np.frombuffer(res[0], dtype=np.float64)
            np.take(np.concatenate([D.ravel(), B.ravel(), HxG.ravel(), HGG.ravel()]), source, out=out)
            out *= np.frombuffer(arg[2], dtype=np.float64)[0]
            return 0

    return GaussNewtonHessian()


class _Nlp:
    """The CasADi NLP of one smoothing problem: decision variables ``[vec(X), lengths?, camera?]``.

    The objective is traced through the mapped residual functions (its gradient by reverse AD);
    the Gauss-Newton Hessian ``J^T W J`` comes from the mapped per-factor Jacobians, multiplied
    and summed per knot interval in numpy (:func:`_gauss_newton_hessian`): CasADi's own
    Jacobian of the whole mapped graph colours it into hundreds of directions (0.5 s per
    evaluation on a 10 s session) and its sparse ``J^T J`` costs as much again."""

    def __init__(self, sp: SmoothingProblem, lengths: np.ndarray, prior: "LengthPrior | None", types: "_Traced",
                 camera_prior: CameraPrior | None = None, camera: np.ndarray | None = None):
        ca = _ca()
        started = time.perf_counter()
        T = sp.n_knots
        self.T, self.estimate_lengths, self.estimate_camera = T, prior is not None, camera_prior is not None
        if T < 2:
            raise ValueError("the NLP needs at least two knots")
        if types.estimate_lengths != (prior is not None) or types.estimate_camera != (camera_prior is not None):
            raise ValueError("the traced factors and the priors of the session-wide unknowns disagree")
        self.camera0 = np.zeros(6) if camera is None else np.asarray(camera, dtype=float)
        n_lengths = len(SEGMENTS) if prior is not None else 0
        n_w = STATE_SIZE * T + types.n_globals
        w = ca.MX.sym("w", n_w)
        X = ca.reshape(w[:STATE_SIZE * T], STATE_SIZE, T)
        L = w[STATE_SIZE * T:STATE_SIZE * T + n_lengths] if prior is not None else ca.DM(lengths)
        Cam = w[STATE_SIZE * T + n_lengths:] if camera_prior is not None else ca.DM(self.camera0)
        blocks = [("motion", np.arange(T - 1), np.diff(sp.knots)[None, :])]
        if sp.robot_attachment is not None and len(sp.robot_attachment.interval):
            att, m = sp.robot_attachment, sp.robot
            n = len(att.interval)
            blocks.append(("robot", att.interval, np.concatenate(
                [_coefficients(att).T, m.position, np.swapaxes(m.rotation, 1, 2).reshape(n, 9), m.linear_velocity,
                 m.angular_velocity], axis=1).T))
        if sp.camera_attachment is not None and len(sp.camera_attachment.interval):
            att = sp.camera_attachment
            C, K = sp.confidence.shape
            weights = sp.problem.keypoints.weights(sp.pixels, sp.confidence)              # (C, K)
            pixels = np.where(weights[..., None] > 0, sp.pixels, 0.0).reshape(C, 2 * K)
            blocks.append(("keypoint", att.interval, np.concatenate([_coefficients(att).T, pixels, weights], axis=1).T))
        for name, interval, _ in blocks:
            if np.any(np.diff(interval) < 0):
                raise ValueError(f"{name} observations must be in time order")
        f = 0
        for name, interval, data in blocks:
            args = (X[:, interval.tolist()], X[:, (interval + 1).tolist()], L, Cam, ca.DM(data),
                    ca.DM(types.types[name].values))
            value = ca.vec(types.residual[name].map(len(interval))(*args))
            if name == "keypoint":
                rho, _ = _robust_terms(ca, sp.config.robust, value[0::2] ** 2 + value[1::2] ** 2, sp.config.robust_scale)
                f = f + ca.sum1(rho)
            else:
                f = f + 0.5 * ca.sumsqr(value)
        if sp.prior_mean is not None:
            f = f + 0.5 * ca.sumsqr(ca.mtimes(ca.DM(sp.prior_sqrt_information), X[:, 0] - ca.DM(sp.prior_mean)))
        if prior is not None:
            f = f + 0.5 * ca.sumsqr((L - ca.DM(prior.mean)) / ca.DM(prior.std))
        if camera_prior is not None:
            f = f + 0.5 * ca.sumsqr(Cam / ca.DM(camera_prior.std))
        self.compiled = types.compiled
        self.hess_lag = _gauss_newton_hessian(sp, types, blocks, prior, lengths, camera_prior, self.camera0)
        self.nlp = {"x": w, "f": f}
        lower = np.tile(np.concatenate([LOWER, np.full(N_JOINTS, -np.inf)]), T)
        upper = np.tile(np.concatenate([UPPER, np.full(N_JOINTS, np.inf)]), T)
        if prior is not None:
            lower, upper = np.concatenate([lower, prior.lower]), np.concatenate([upper, prior.upper])
        if camera_prior is not None:
            lower, upper = np.concatenate([lower, camera_prior.lower]), np.concatenate([upper, camera_prior.upper])
        self.lower, self.upper = lower, upper
        self.build_s = time.perf_counter() - started

    def solve(self, X0: np.ndarray, lengths0: np.ndarray, config: NlpConfig) -> tuple[np.ndarray, np.ndarray, dict]:
        ca = _ca()
        started = time.perf_counter()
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
                            + ([self.camera0] if self.estimate_camera else []))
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
        self.camera = w[STATE_SIZE * self.T + n_lengths:] if self.estimate_camera else self.camera0
        status = str(stats.get("return_status", "unknown"))
        self.stats = stats
        return X, lengths, {"status": status, "iterations": int(stats.get("iter_count", -1)),
                            "success": status in SUCCESS, "final_cost": float(solution["f"]),
                            "build_s": self.build_s, "setup_s": setup_s, "solve_s": solve_s}


# Windows, the whole session, the backend.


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
    """The problem on knots ``[start, stop)``: the observations attached to its intervals, no prior."""
    if sp.linear is not None:
        raise ValueError("the NLP backend does not take generic linear observations")

    def subset(att: Attachment | None):
        if att is None:
            return None, None
        keep = np.flatnonzero((att.interval >= start) & (att.interval < stop - 1))
        return keep, Attachment(att.interval[keep] - start, att.lam[keep], att.psi[keep])

    robot_keep, robot_att = subset(sp.robot_attachment)
    camera_keep, camera_att = subset(sp.camera_attachment)
    robot = None if sp.robot is None else type(sp.robot)(*(f[robot_keep] for f in sp.robot))
    return SmoothingProblem(sp.problem, sp.knots[start:stop], robot, robot_att,
                            None if sp.pixels is None else sp.pixels[camera_keep],
                            None if sp.confidence is None else sp.confidence[camera_keep], camera_att, sp.config)


def solve(sp: SmoothingProblem, X0: np.ndarray, config: NlpConfig = NlpConfig(), progress=None) -> NlpSolution:
    """Solve ``sp`` from the warm start ``X0`` (T, 20), window by window.

    The first window keeps ``sp`` 's prior on the first knot; each later window has the same
    weak prior (``config.smoothing.prior_std``) on its first knot, centred on the previous
    window's solution there. Segment lengths and the camera correction, when estimated, come
    from the first window and are then held for the others. A window that IPOPT does not solve
    keeps its warm start.
    """
    X0 = np.asarray(X0, dtype=float)
    if X0.shape != (sp.n_knots, STATE_SIZE):
        raise ValueError(f"warm start: expected shape ({sp.n_knots}, {STATE_SIZE}), got {X0.shape}")
    if not np.all(np.isfinite(X0)):
        raise ValueError("warm start contains non-finite values")
    body = sp.problem.body
    lengths = body.lengths.as_array()
    prior = LengthPrior.around(body.lengths, config.length_prior_std) if config.estimate_lengths else None
    camera_prior = CameraPrior.of(config.camera_prior_std) \
        if config.estimate_camera and sp.camera_attachment is not None else None
    camera = np.zeros(6)
    X = X0.copy()
    reports = []
    plan = windows(sp.knots, config.window_s, config.overlap_s)
    started = time.perf_counter()
    first = (prior is not None, camera_prior is not None)
    traced = {first: _Traced.of(sp.problem, sp.config, first[0], config.compile, first[1])}
    if len(plan) > 1 and first != (False, False):
        traced[False, False] = _Traced.of(sp.problem, sp.config, False, config.compile)
    trace_s = time.perf_counter() - started
    for number, (start, stop, keep_start, keep_stop) in enumerate(plan):
        part = restrict(sp, start, stop)
        if start == 0 and sp.prior_mean is not None:
            part = part.with_prior(sp.prior_mean, sp.prior_sqrt_information)
        elif start > 0:
            part = part.with_prior(X[start])
        unknowns = first if number == 0 else (False, False)
        nlp = _Nlp(part, lengths, prior if unknowns[0] else None, traced[unknowns],
                   camera_prior if unknowns[1] else None, camera)
        Xw, Lw, report = nlp.solve(X[start:stop], lengths, config)
        report |= {"window": number, "t_start": float(sp.knots[start]), "t_stop": float(sp.knots[stop - 1]),
                   "knots": stop - start, "compiled": nlp.compiled}
        if report["success"]:
            X[keep_start:keep_stop] = Xw[keep_start - start:keep_stop - start]
            if keep_stop < stop:     # the next window starts from this one's margin
                X[keep_stop:stop] = Xw[keep_stop - start:]
            if number == 0:
                lengths, camera = Lw, nlp.camera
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
    if prior is not None:
        diagnostics["segment_lengths_m"] = dict(zip(SEGMENTS, map(float, lengths)))
        diagnostics["segment_lengths_prior_m"] = dict(zip(SEGMENTS, map(float, prior.mean)))
        diagnostics["lengths_estimated"] = bool(reports[0]["success"])
    if camera_prior is not None:
        from graphpose.geometry import (
            array_from_columns,
            cayley_rotation,
            rotvec_from_rotation,
        )

        rotation = rotvec_from_rotation(array_from_columns(cayley_rotation(tuple(0.5 * camera[:3]))))
        diagnostics["camera_correction"] = {
            "rotation_vector_deg": np.rad2deg(rotation).tolist(), "angle_deg": float(np.rad2deg(np.linalg.norm(rotation))),
            "translation_m": camera[3:].tolist(), "estimated": bool(reports[0]["success"])}
    return NlpSolution(X, lengths, diagnostics, camera if camera_prior is not None else None)


def run_nlp(session, problem: Problem, config: NlpConfig = NlpConfig(), seed: int = 0, progress=None,
            initial: Estimate | None = None) -> Estimate:
    """Solve a recorded session's NLP; one estimate per knot (default: the camera frames).

    ``initial`` is the warm start; by default the particle filter
    (``ParticleFilterConfig.recommended()``, ``seed``) is run first and its posterior mean used,
    or the factor-graph smoother when ``config.warm_start == "smoother"``.
    """
    started = time.perf_counter()
    sp = SmoothingProblem.from_session(session, problem, config.smoothing)
    warm_s = 0.0
    if initial is None:
        warm_start = time.perf_counter()
        share = None if progress is None else (lambda f: progress(0.7 * f))
        if config.warm_start == "smoother":
            from solvers.factor_graph import SmootherConfig, run_smoother

            initial = run_smoother(session, problem, SmootherConfig(smoothing=config.smoothing, marginals=False),
                                   seed, share)
        else:
            from solvers.particle_filter import (
                ParticleFilterConfig,
                run_particle_filter,
            )

            initial = run_particle_filter(session, problem, ParticleFilterConfig.recommended(), seed, share)
        warm_s = time.perf_counter() - warm_start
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
        corrected = corrected_extrinsics(problem.keypoints.camera.T_camera_world, solution.camera)
        diagnostics["camera_correction"]["T_camera_world"] = {"rotation": corrected.rotation.tolist(),
                                                              "translation_m": corrected.translation.tolist()}
    if config.marginals:
        q_std = _marginal_std(sp, X, solution.lengths, solution.camera)
    diagnostics |= refinement | {"warm_start": initial.backend or "given", "warm_start_s": warm_s, "knots": sp.n_knots,
                    "wall_time_s": time.perf_counter() - started, "config": asdict(config), "seed": seed}
    return Estimate(sp.knots.copy(), X[:, :N_JOINTS], X[:, N_JOINTS:], q_std, None, "nlp", problem.mode, diagnostics)


def _marginal_std(sp: SmoothingProblem, X: np.ndarray, lengths: np.ndarray,
                  camera: np.ndarray | None = None) -> np.ndarray | None:
    """Joint-angle deviations from the factor graph's marginals at the NLP's optimum (given the
    lengths and the camera correction: their own uncertainty is not propagated); None when
    they cannot be computed."""
    from dataclasses import replace

    from solvers.factor_graph import marginal_covariances

    problem = sp.problem
    if not np.allclose(lengths, problem.body.lengths.as_array()):
        problem = replace(problem, body=replace(problem.body, lengths=SegmentLengths(*map(float, lengths))))
    if camera is not None:
        sensor = problem.keypoints
        T = corrected_extrinsics(sensor.camera.T_camera_world, camera)
        problem = replace(problem, keypoints=replace(sensor, camera=sensor.camera.with_extrinsics(T)))
    if problem is not sp.problem:
        sp = replace(sp, problem=problem)
    try:
        P = marginal_covariances(sp, sp.evaluate(X))
    except (RuntimeError, np.linalg.LinAlgError, ValueError):
        return None
    return np.sqrt(np.maximum(np.diagonal(P, axis1=1, axis2=2)[:, :N_JOINTS], 0.0))


__all__ = ["CAMERA_BOUNDS", "CameraPrior", "corrected_extrinsics", "LENGTH_BOUNDS", "LengthPrior", "NlpConfig", "NlpSolution", "NlpWarning", "SUCCESS", "restrict",
           "run_nlp", "solve", "windows"]

"""The batch factor-graph smoother: the paper's argmin over a whole session.

The problem (knots, attachments, residuals) is :class:`graphpose.model.smoothing.SmoothingProblem`:
all residuals and Jacobians are evaluated in one batched call per residual type, the robot
samples' and the camera frames' through the NLP's factor types compiled to C when a compiler
is found (``SmootherConfig.compile``, :mod:`solvers.numerics.mapped_factors`; numpy otherwise). Every
residual touches at most two consecutive knots, so the Gauss-Newton normal equations are block
tridiagonal (20x20 blocks): :class:`_NormalEquations` builds them in numpy (per interval, the
rows of every factor in it stacked and multiplied in one batched product; the limit hinges,
the prior and the damping on the diagonal) and :func:`block_tridiagonal_solve` solves them by
block cyclic reduction (batched numpy linear algebra, log2(T) levels, no Python loop over the
knots and no per-factor object). Levenberg-Marquardt with ``lambda I`` damping and Nielsen's
schedule (lambda scaled by ``max(1/3, 1 - (2 rho - 1)^3)`` after an accepted step, ``rho`` the
actual over the predicted decrease; ``nu``-doubling after a rejection).

``SmootherConfig(linear_solver="gtsam", damping="tenfold", initial_lambda=1e-4,
relative_tolerance=1e-7)`` is the first implementation, kept as the reference: the rows of an
interval stacked into ONE ``gtsam.JacobianFactor`` on ``(x_k, x_{k+1})``, one unary factor per
knot (limit hinge, damping, prior), ``GaussianFactorGraph.optimize``, lambda / 10 or x 10.
GTSAM's own ``LevenbergMarquardtOptimizer`` with Python ``CustomFactor`` s is O(T^2) here (it
copies the ``Values`` into every callback, see /work/shared/MEASUREMENTS.md) and is not used.

Uncertainty: ``gtsam.Marginals`` of the undamped Gauss-Newton graph at the optimum gives each
knot's 20x20 covariance; ``Estimate.q_std`` holds the joint angles' deviations.

Initialiser: the particle filter's estimate (its posterior mean, interpolated onto the knots),
refined knot by knot (:mod:`solvers.numerics.knot_init`: stylus pose, keypoints and limits per knot,
batched, then a running median; velocities by finite differences), see :func:`run_smoother`.
Why: the filter loses the directions the robot does not see on long sessions (40-55 deg off
after 30 s on the 5-minute bench session), and LM's iteration count grew with that share of
the session (13 at 60 s, 26 at 5 min); from the refined start it was 8-9 at both (9 and 10
with the current warm start, ``ParticleFilterConfig.warm_start()``).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from typing import Literal, NamedTuple

import numpy as np

from graphpose.model.estimate import Estimate
from graphpose.model.joints import N_JOINTS
from graphpose.model.motion import STATE_SIZE
from graphpose.model.problem import Problem
from graphpose.model.smoothing import (
    Block,
    Evaluation,
    SmoothingConfig,
    SmoothingProblem,
    initial_trajectory,
)
from solvers.numerics.knot_init import KnotRefinement, refine_knots


def _gtsam():
    try:
        import gtsam
    except ImportError as error:  # pragma: no cover - gtsam is a declared dependency
        raise ImportError("the factor-graph backends need GTSAM: pip install gtsam") from error
    return gtsam


@dataclass(frozen=True)
class SmootherConfig:
    """Settings of the batch smoother."""

    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    max_iterations: int = 50
    """Accepted plus rejected LM steps."""
    relative_tolerance: float = 1e-6
    """Converged when an accepted step lowers the cost by less than this fraction."""
    step_tolerance: float = 1e-6
    """... or moves no state entry by more than this (rad, rad/s)."""
    initial_lambda: float = 10.0
    """Damping of the first step (``lambda I``; H's diagonal is 1e2..1e8 here). 10 took the
    fewest steps from the particle filter's start on a simulated 60 s session (14, against
    18-28 for 1, 3, 30, 100); the optimum does not depend on it."""
    max_lambda: float = 1e8
    marginals: bool = True
    """Compute the per-knot marginal covariances (``Estimate.q_std``)."""
    keypoint_offset_std_m: float = 0.0
    """Consider the detector's constant per-keypoint offsets in the marginals
    (:mod:`solvers.numerics.consider`): their deviation per image axis at the subject, m (OpenPose's is
    about 0.009, graphpose.sim.detector_noise); 0 = off (the marginals assume white detection errors).
    In fused mode :func:`run_smoother` estimates them instead (``estimate_keypoint_offsets``),
    with this as their prior deviation."""
    estimate_keypoint_offsets: bool = True
    """Fused, with ``keypoint_offset_std_m > 0``: estimate the offsets jointly with the trajectory
    (:mod:`solvers.factor_graph.keypoint_offsets`), the motion prior loosened by ``offsets_motion_psd_scale``."""
    offsets_motion_psd_scale: float = 100.0
    """The motion prior's spectral density x this while the offsets are estimated (see
    :mod:`solvers.factor_graph.keypoint_offsets`: the paper's prior moved the posture to configurations it
    prefers and let the offsets absorb the difference)."""
    offsets_min_visible: float = 0.8
    """Only the offsets of keypoints detected in at least this fraction of the camera frames are
    estimated; the others stay at zero, considered in the deviations (a keypoint hidden most of
    the session, as the elbow behind the occluder, had its offset estimated 33 mm RMS off)."""
    offsets_start_tolerance: float | None = 1e-2
    """Before the joint LM, smooth with the offsets at zero under the paper's prior until a step
    lowers the cost by less than this fraction, and start the joint LM there (at that LM's
    damping); None: the joint LM from the start itself. The loosened prior holds badly started
    knots more weakly, and from the refined particle filter's start the joint LM crawled: with
    this start 110 iterations in all against 148 on eight 20 s sessions, 14 against 27 on the
    60 s bench session, to the same optimum (see :mod:`solvers.factor_graph.keypoint_offsets`)."""
    linear_solver: Literal["numpy", "gtsam"] = "numpy"
    """``"numpy"``: the block-tridiagonal normal equations built in numpy and solved by block
    cyclic reduction (:func:`block_tridiagonal_solve`); ``"gtsam"``: one JacobianFactor per
    interval eliminated by ``GaussianFactorGraph.optimize`` (the first implementation)."""
    min_lambda_factor: float = 1.0 / 3.0
    """Nielsen's schedule: the largest decrease of lambda after one step (his 1/3; 1/10 took
    21 steps instead of 13 on the 60 s session). Marquardt's ``lambda diag(H)`` damping took
    25-31."""
    damping: Literal["nielsen", "tenfold"] = "nielsen"
    """``"nielsen"``: lambda scaled by ``max(min_lambda_factor, 1 - (2 rho - 1)^3)`` after an accepted step
    (``rho``: actual over predicted decrease), by ``nu`` (doubling) after a rejected one;
    ``"tenfold"``: lambda / 10 on acceptance, x 10 on rejection."""

    refine_start: KnotRefinement | None = field(default_factory=KnotRefinement)
    """Refine the start knot by knot before LM (:mod:`solvers.numerics.knot_init`); None: start from the
    given estimate itself. From the particle filter's estimate this took the iterations from
    13 (60 s) and 26 (5 min) to 8 and 9 on the bench sessions."""

    compile: Literal["auto", "jit", "none"] = "auto"
    """Evaluate the robot samples' and camera frames' rows through the NLP's factor types
    compiled to C (:class:`solvers.numerics.mapped_factors.CompiledObservationRows`; ``auto``: when a C
    compiler is found, ``jit``: required) instead of the numpy functions (``none``). The same
    scalar definitions, so the same rows to round-off; on the 60 s bench session ~41 ms against
    ~140 ms per evaluation."""

    def __post_init__(self) -> None:
        if self.compile not in ("auto", "jit", "none"):
            raise ValueError(f"compile must be 'auto', 'jit' or 'none', got {self.compile!r}")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be at least 1, got {self.max_iterations}")
        for name in ("relative_tolerance", "step_tolerance", "initial_lambda", "max_lambda"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if not 0 < self.min_lambda_factor < 1:
            raise ValueError(f"min_lambda_factor must be in (0, 1), got {self.min_lambda_factor}")
        if self.linear_solver not in ("numpy", "gtsam"):
            raise ValueError(f"linear_solver must be 'numpy' or 'gtsam', got {self.linear_solver!r}")
        if self.damping not in ("nielsen", "tenfold"):
            raise ValueError(f"damping must be 'nielsen' or 'tenfold', got {self.damping!r}")
        if not (np.isfinite(self.keypoint_offset_std_m) and self.keypoint_offset_std_m >= 0):
            raise ValueError(f"keypoint_offset_std_m must be finite and non-negative, got {self.keypoint_offset_std_m}")
        if not 0.0 <= self.offsets_min_visible <= 1.0:
            raise ValueError(f"offsets_min_visible must be in [0, 1], got {self.offsets_min_visible}")
        if self.offsets_start_tolerance is not None and not (
                np.isfinite(self.offsets_start_tolerance) and self.offsets_start_tolerance > 0):
            raise ValueError(f"offsets_start_tolerance must be positive or None, got {self.offsets_start_tolerance}")
        if not (np.isfinite(self.offsets_motion_psd_scale) and self.offsets_motion_psd_scale > 0):
            raise ValueError(f"offsets_motion_psd_scale must be finite and positive, got {self.offsets_motion_psd_scale}")


class _Assembler:
    """Turns an :class:`Evaluation` into GTSAM factors (one per interval, one per knot)."""

    def __init__(self, sp: SmoothingProblem):
        self.gtsam = _gtsam()
        self.sp = sp
        self.T = sp.n_knots
        self._models: dict[int, object] = {}

    def _unit(self, m: int):
        model = self._models.get(m)
        if model is None:
            model = self._models[m] = self.gtsam.noiseModel.Unit.Create(m)
        return model

    @staticmethod
    def rows(ev: Evaluation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every binary row (A (N, 40), rhs (N,)) sorted by interval, and each interval's first row."""
        A = np.concatenate([np.concatenate([b.d_k, b.d_k1], axis=-1).reshape(-1, 2 * STATE_SIZE)
                            for b in ev.binary])
        rhs = np.concatenate([-b.value.reshape(-1) for b in ev.binary])
        rows = np.concatenate([np.repeat(b.interval, b.value.shape[1]) for b in ev.binary])
        order = np.argsort(rows, kind="stable")
        return A[order], rhs[order], np.searchsorted(rows[order], np.arange(len(ev.limit)))

    def binary(self, ev: Evaluation) -> list:
        """One JacobianFactor per knot interval stacking every row on (x_k, x_{k+1})."""
        A, rhs, bounds = self.rows(ev)
        JF, factors = self.gtsam.JacobianFactor, []
        for k in range(self.T - 1):
            s, e = bounds[k], bounds[k + 1]
            factors.append(JF(k, A[s:e, :STATE_SIZE], k + 1, A[s:e, STATE_SIZE:], rhs[s:e], self._unit(e - s)))
        return factors

    def unary(self, ev: Evaluation, lam: float) -> list:
        """Per knot: the limit hinge rows and the damping rows; the prior on knot 0."""
        T, n = self.T, N_JOINTS
        m = n + (STATE_SIZE if lam > 0 else 0)
        U = np.zeros((T, m, STATE_SIZE))
        b = np.zeros((T, m))
        idx = np.arange(n)
        U[:, idx, idx] = ev.limit_d
        b[:, :n] = -ev.limit
        if lam > 0:
            j = np.arange(STATE_SIZE)
            U[:, n + j, j] = np.sqrt(lam)
        JF, model = self.gtsam.JacobianFactor, self._unit(m)
        factors = [JF(k, U[k], b[k], model) for k in range(T)]
        if self.sp.prior_mean is not None:
            factors.append(JF(0, self.sp.prior_sqrt_information, -ev.prior, self._unit(STATE_SIZE)))
        return factors

    def graph(self, factors: list):
        g = self.gtsam.GaussianFactorGraph()
        for f in factors:
            g.push_back(f)
        return g


SOLVE_CHUNK = 256
"""Odd blocks eliminated per batched step of :func:`block_tridiagonal_solve`."""


def block_tridiagonal_solve(D: np.ndarray, B: np.ndarray, b: np.ndarray, chunk: int | None = None,
                            shift: float = 0.0) -> np.ndarray:
    """Solve ``(H + shift I) x = b`` for a symmetric positive definite block-tridiagonal ``H``
    with diagonal blocks ``D`` (T, n, n) and upper blocks ``B`` (T-1, n, n) (``B[k] = H[k, k+1]``),
    for one right-hand side ``b`` (T, n) or several at once (T, n, r); ``D``, ``B`` and ``b`` are
    not modified.

    Block cyclic reduction: the odd blocks are eliminated (batched numpy linear algebra,
    ``chunk`` blocks at a time, default :data:`SOLVE_CHUNK`, so that every step's arrays stay
    in the cache: eliminating all of them at once made one level stream the whole session's
    blocks through memory a dozen times, and the solve grew 6-8x for 5x the knots), which
    leaves a block-tridiagonal system half the size on the even blocks; log2(T) levels. The
    shift, and for an even T an identity block appended at the end (so that every odd block
    has two even neighbours), are applied chunk by chunk as the blocks are read, not to copies
    of the whole ``D`` and ``B`` (three passes over the session's blocks per solve). Raises
    ``numpy.linalg.LinAlgError`` when ``H + shift I`` is not positive definite (a pivot block's
    Cholesky factorisation fails).
    """
    chunk = SOLVE_CHUNK if chunk is None else chunk
    if chunk < 1:
        raise ValueError(f"chunk must be positive, got {chunk}")
    if b.ndim == 2:
        return block_tridiagonal_solve(D, B, b[..., None], chunk, shift)[..., 0]
    T, n, r = b.shape
    eye, diag = np.eye(n), np.arange(n)
    if T <= 2:
        A = np.zeros((T * n, T * n))
        for k in range(T):
            A[k * n:(k + 1) * n, k * n:(k + 1) * n] = D[k]
        if T == 2:
            A[:n, n:], A[n:, :n] = B[0], B[0].T
        if shift:
            A[np.arange(T * n), np.arange(T * n)] += shift
        L = np.linalg.cholesky(A)
        return np.linalg.solve(L.T, np.linalg.solve(L, b.reshape(T * n, r))).reshape(T, n, r)
    pad = T % 2 == 0
    m = (T + pad) // 2                    # odd blocks 2j+1, j < m; even blocks 2j, j <= m (with the pad)
    W = np.empty((m, n, 2 * n + r))
    De, be, Be = np.empty((m + 1, n, n)), np.empty((m + 1, n, r)), np.empty((m, n, n))

    def even(lo: int, hi: int) -> None:
        """Even blocks lo .. hi-1 of the (shifted) system, before any elimination into them."""
        real = min(hi, m + 1 - pad)
        De[lo:real], be[lo:real] = D[2 * lo:2 * real:2], b[2 * lo:2 * real:2]
        if shift:
            De[lo:real, diag, diag] += shift
        if pad and hi == m + 1:
            De[m], be[m] = eye, 0.0

    even(0, 1)
    for s in range(0, m, chunk):
        e = min(s + chunk, m)
        even(s + 1, e + 1)
        Do, bo = D[2 * s + 1:2 * e + 1:2], b[2 * s + 1:2 * e + 1:2]
        Bl, Br = B[2 * s:2 * e:2], B[2 * s + 1:2 * e + 1:2]       # Bl = H[2j, 2j+1], Br = H[2j+1, 2j+2]
        if len(Br) < e - s:                                      # the pad's: no coupling
            Br = np.concatenate([Br, np.zeros((1, n, n))])
        if shift:
            Do = Do.copy()
            Do[:, diag, diag] += shift
        np.linalg.cholesky(Do)                                   # positive definiteness of the pivots
        Wc = W[s:e] = np.linalg.inv(Do) @ np.concatenate([np.swapaxes(Bl, 1, 2), Br, bo], axis=2)
        Wl, Wr, wb = Wc[..., :n], Wc[..., n:2 * n], Wc[..., 2 * n:]
        BrT = np.swapaxes(Br, 1, 2)
        De[s:e] -= Bl @ Wl
        be[s:e] -= Bl @ wb
        De[s + 1:e + 1] -= BrT @ Wr
        be[s + 1:e + 1] -= BrT @ wb
        Be[s:e] = -(Bl @ Wr)
    xe = block_tridiagonal_solve(De, Be, be, chunk)
    x = np.empty((2 * m + 1, n, r))
    x[0::2] = xe
    for s in range(0, m, chunk):
        e = min(s + chunk, m)
        Wc = W[s:e]
        x[2 * s + 1:2 * e + 1:2] = Wc[..., 2 * n:] - Wc[..., :n] @ xe[s:e] - Wc[..., n:2 * n] @ xe[s + 1:e + 1]
    return x[:T]


class _NormalEquations:
    """The Gauss-Newton normal equations ``H dx = -g`` of an :class:`Evaluation`, built in numpy.

    Every residual touches at most two consecutive knots, so ``H`` is block tridiagonal with
    20x20 blocks: per interval, the rows of every factor in it are stacked (zero-padded to the
    interval with the most) and multiplied in one batched product; :func:`block_tridiagonal_solve`
    solves the damped system. No per-factor Python object is built.
    """

    def __init__(self, sp: SmoothingProblem):
        self.sp, self.T = sp, sp.n_knots
        self._layouts: dict[int, tuple] = {}

    def _layout(self, interval: np.ndarray) -> tuple:
        """How a residual type's factors are stacked per interval: ``(order, dest, S, overflow)``.

        Factor ``order[i]`` goes to row block ``dest[i]`` of a (R, m, 40) array whose first
        ``(T-1) S`` blocks are the zero-padded (T-1, S, m, 40) stack of the intervals
        (``order`` None: factor k is interval k's only one). The few factors beyond ``S`` in
        an interval (e.g. robot samples in a camera gap) go to the blocks after it, in groups
        ``(blocks, intervals)`` with no interval repeated within a group."""
        hit = self._layouts.get(id(interval))
        if hit is not None and hit[0] is interval:
            return hit[1]
        T = self.T
        if len(interval) == T - 1 and np.array_equal(interval, np.arange(T - 1)):
            out = (None, None, 1, [])
        else:
            order = np.argsort(interval, kind="stable")
            iv = interval[order]
            counts = np.bincount(iv, minlength=T - 1)
            slot = np.arange(len(iv)) - (np.cumsum(counts) - counts)[iv]
            S = max(1, int(np.ceil(np.percentile(counts, 98))))
            dest = iv * S + slot
            over = np.flatnonzero(slot >= S)
            dest[over] = (T - 1) * S + np.arange(len(over))
            overflow = [(np.flatnonzero(slot[over] == s), iv[over][slot[over] == s])
                        for s in range(S, int(counts.max()))]
            if np.array_equal(order, np.arange(len(order))):
                order = slice(None)
            out = (order, dest, S, overflow)
        self._layouts[id(interval)] = (interval, out)
        return out

    def build(self, ev: Evaluation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Diagonal blocks ``D`` (T, 20, 20), upper blocks ``B`` (T-1, 20, 20) of ``H`` (undamped)
        and the gradient ``g`` (T, 20) at ``ev``."""
        n, T = STATE_SIZE, self.T
        Hi, gi = self.intervals(ev)
        D = np.zeros((T, n, n))
        D[:-1] += Hi[:, :n, :n]
        D[1:] += Hi[:, n:, n:]
        g = np.zeros((T, n))
        g[:-1] += gi[:, :n, 0]
        g[1:] += gi[:, n:, 0]
        j = np.arange(N_JOINTS)
        D[:, j, j] += ev.limit_d**2
        g[:, :N_JOINTS] += ev.limit_d * ev.limit
        if self.sp.prior_mean is not None:
            L = self.sp.prior_sqrt_information
            D[0] += L.T @ L
            g[0] += L.T @ ev.prior
        return D, Hi[:, :n, n:].copy(), g

    def intervals(self, ev: Evaluation) -> tuple[np.ndarray, np.ndarray]:
        """Each interval's Gauss-Newton information (T-1, 40, 40) on ``[x_k, x_k+1]`` and
        gradient (T-1, 40, 1) from its binary rows (no limit hinge, no prior)."""
        n, T = STATE_SIZE, self.T
        Hi = np.zeros((T - 1, 2 * n, 2 * n))
        gi = np.zeros((T - 1, 2 * n, 1))
        for blk in ev.binary:
            m = blk.value.shape[1]
            if not len(blk.interval) or m == 0:
                continue
            d = blk.d if blk.d is not None else np.concatenate([blk.d_k, blk.d_k1], axis=-1)
            order, dest, S, overflow = self._layout(blk.interval)
            if order is None:
                P, r = d, blk.value
            else:
                rows = (T - 1) * S
                Pall = np.zeros((rows + sum(len(g) for g, _ in overflow), m, 2 * n))
                rall = np.zeros((len(Pall), m))
                Pall[dest] = d[order]
                rall[dest] = blk.value[order]
                P, r = Pall[:rows].reshape(T - 1, S * m, 2 * n), rall[:rows].reshape(T - 1, S * m)
                for blocks, at in overflow:   # distinct intervals within a group: the fancy += is exact
                    Q = Pall[rows + blocks]
                    QT = np.swapaxes(Q, 1, 2)
                    Hi[at] += QT @ Q
                    gi[at] += QT @ rall[rows + blocks][..., None]
            PT = np.swapaxes(P, 1, 2)
            Hi += PT @ P
            gi += PT @ r[..., None]
        return Hi, gi

    @staticmethod
    def solve(D: np.ndarray, B: np.ndarray, g: np.ndarray, lam: float) -> np.ndarray | None:
        """The step ``-(H + lam I)^-1 g`` (T, 20); None when not positive definite."""
        try:
            return block_tridiagonal_solve(D, B, -g, shift=lam)
        except np.linalg.LinAlgError:
            return None


SEGMENT_KNOTS = 256
"""Knots per segment of the numpy path's evaluation and normal-equation assembly."""


class _SegmentEvaluation(NamedTuple):
    """An :class:`Evaluation` kept per segment (see :class:`_Segments`)."""

    cost: float
    parts: dict[str, float]
    evaluations: list[Evaluation]


class _LinearisedSegments(NamedTuple):
    """The whole problem's cost and Gauss-Newton system at one trajectory, from
    :meth:`_Segments.linearise` (no residual or Jacobian kept)."""

    cost: float
    parts: dict[str, float]
    D: np.ndarray
    """(T, 20, 20) diagonal blocks of ``H`` (undamped)."""
    B: np.ndarray
    """(T-1, 20, 20) upper blocks."""
    g: np.ndarray
    """(T, 20) gradient."""


class _Segments:
    """The problem as consecutive segments of ``size`` knots sharing their end knots, evaluated
    and assembled one after the other: the arrays of one segment (a few MB) stay in the cache
    and are reused, where the whole session's (the robot rows alone are 230 MB at 5 minutes)
    made the per-iteration cost grow faster than the session. Each segment is a
    :meth:`SmoothingProblem.segment`; a shared knot's limit hinge, which both segments
    evaluate, is counted once. LM uses :meth:`linearise` (each segment's Jacobians go into the
    normal equations as soon as they are evaluated, and are not kept)."""

    def __init__(self, sp: SmoothingProblem, size: int = SEGMENT_KNOTS):
        if size < 2:
            raise ValueError(f"segments need at least 2 knots, got {size}")
        self.sp, T = sp, sp.n_knots
        cuts = list(range(0, T - 1, size - 1)) + [T - 1]
        self.spans = [(a, b + 1) for a, b in zip(cuts[:-1], cuts[1:])]
        self.parts = [sp.segment(a, stop) for a, stop in self.spans]
        self.normal = [_NormalEquations(p) for p in self.parts]

    def evaluate(self, X: np.ndarray, jacobians: bool = True) -> _SegmentEvaluation:
        X = np.asarray(X, dtype=float)
        evs = [p.evaluate(X[a:stop], jacobians) for p, (a, stop) in zip(self.parts, self.spans)]
        parts: dict[str, float] = {}
        for ev in evs:
            for key, value in ev.parts.items():
                parts[key] = parts.get(key, 0.0) + value
        parts["limits"] -= sum(0.5 * float(ev.limit[0] @ ev.limit[0]) for ev in evs[1:])
        return _SegmentEvaluation(float(sum(parts.values())), parts, evs)

    def _add(self, i: int, ev: Evaluation, D: np.ndarray, B: np.ndarray, g: np.ndarray) -> None:
        """Segment ``i``'s normal equations at its evaluation ``ev`` added into the whole's."""
        a, stop = self.spans[i]
        Di, Bi, gi = self.normal[i].build(ev)
        if i:   # the previous segment has the shared knot's hinge already
            j = np.arange(N_JOINTS)
            Di[0, j, j] -= ev.limit_d[0] ** 2
            gi[0, :N_JOINTS] -= ev.limit_d[0] * ev.limit[0]
        D[a:stop] += Di
        B[a:stop - 1] += Bi
        g[a:stop] += gi

    def _zeros(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n, T = STATE_SIZE, self.sp.n_knots
        return np.zeros((T, n, n)), np.zeros((T - 1, n, n)), np.zeros((T, n))

    def build(self, sev: _SegmentEvaluation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_NormalEquations.build` of the whole problem, segment by segment."""
        D, B, g = self._zeros()
        for i, ev in enumerate(sev.evaluations):
            self._add(i, ev, D, B, g)
        return D, B, g

    def linearise(self, X: np.ndarray, timing: dict | None = None, each=None) -> _LinearisedSegments:
        """:meth:`evaluate` (with Jacobians) and :meth:`build` fused: each segment's residuals and
        Jacobians are multiplied into the normal equations right after they are evaluated,
        while they are in the cache, and then dropped. Keeping every segment's Jacobians until
        the assembly (the robot rows alone are 230 MB at 5 minutes, two trajectories' worth
        alive in LM) and concatenating them for the final evaluation made both grow faster
        than the session. Equal to ``build(evaluate(X))``; ``timing`` (when given) gets the
        seconds of the evaluation and the assembly added to its ``evaluate_s`` and
        ``assemble_s``; ``each`` (when given) is called as ``each(i, evaluation)`` with every
        segment's evaluation before it is dropped (its time counted as the assembly's)."""
        X = np.asarray(X, dtype=float)
        D, B, g = self._zeros()
        parts: dict[str, float] = {}
        shared_limit = 0.0
        clock = time.perf_counter
        for i, (p, (a, stop)) in enumerate(zip(self.parts, self.spans)):
            start = clock()
            ev = p.evaluate(X[a:stop], True)
            for key, value in ev.parts.items():
                parts[key] = parts.get(key, 0.0) + value
            if i:
                shared_limit += 0.5 * float(ev.limit[0] @ ev.limit[0])
            middle = clock()
            self._add(i, ev, D, B, g)
            if each is not None:
                each(i, ev)
            if timing is not None:
                timing["evaluate_s"] += middle - start
                timing["assemble_s"] += clock() - middle
        parts["limits"] -= shared_limit
        return _LinearisedSegments(float(sum(parts.values())), parts, D, B, g)

    solve = staticmethod(_NormalEquations.solve)

    def merge(self, sev: _SegmentEvaluation) -> Evaluation:
        """The whole problem's :class:`Evaluation` from its segments' (blocks concatenated)."""
        evs = sev.evaluations
        binary = []
        for blocks in zip(*(ev.binary for ev in evs)):
            cat = lambda name: (None if getattr(blocks[0], name) is None  # noqa: E731
                                else np.concatenate([getattr(b, name) for b in blocks]))
            interval = np.concatenate([b.interval + a for b, (a, _) in zip(blocks, self.spans)])
            d = cat("d")
            d_k, d_k1 = (d[..., :STATE_SIZE], d[..., STATE_SIZE:]) if d is not None else (cat("d_k"), cat("d_k1"))
            binary.append(Block(cat("value"), d_k, d_k1, interval, d))
        limit = np.concatenate([evs[0].limit] + [ev.limit[1:] for ev in evs[1:]])
        limit_d = None if evs[0].limit_d is None else \
            np.concatenate([evs[0].limit_d] + [ev.limit_d[1:] for ev in evs[1:]])
        return Evaluation(sev.cost, binary, limit, limit_d, evs[0].prior, sev.parts)


def levenberg_marquardt(sp: SmoothingProblem, X0: np.ndarray, config: SmootherConfig = SmootherConfig()
                        ) -> tuple[np.ndarray, dict, Evaluation]:
    """Minimise the smoothing cost from ``X0`` (T, 20); returns the knot states, the
    diagnostics (iterations, costs, convergence, timings) and the final evaluation."""
    X, diagnostics, final = _levenberg_marquardt(sp, X0, config)
    if isinstance(final, _LinearisedSegments):   # the residuals and Jacobians were not kept
        segments = _Segments(sp, SEGMENT_KNOTS)
        final = segments.merge(segments.evaluate(X, True))
    return X, diagnostics, final


def _levenberg_marquardt(sp: SmoothingProblem, X0: np.ndarray, config: SmootherConfig
                         ) -> tuple[np.ndarray, dict, Evaluation | _LinearisedSegments]:
    """:func:`levenberg_marquardt`; the final evaluation of a problem of more than
    :data:`SEGMENT_KNOTS` knots on the numpy path is its :class:`_LinearisedSegments` (the cost
    and the undamped normal equations at the result, no residual kept)."""
    in_numpy, nielsen = config.linear_solver == "numpy", config.damping == "nielsen"
    asm = None if in_numpy else _Assembler(sp)
    segments = _Segments(sp, SEGMENT_KNOTS) if in_numpy and sp.n_knots > SEGMENT_KNOTS else None
    ne = segments if segments is not None else _NormalEquations(sp) if in_numpy or nielsen else None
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
        return D, B, g, (None if in_numpy else asm.binary(ev))

    # Segments: with Jacobians, evaluation and assembly fused per segment (_Segments.linearise).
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
        if in_numpy:
            return ne.solve(D, B, g, lam)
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
        if trial is not None and system[2] is not None:
            predicted = 0.5 * float(np.sum(delta * (lam * delta - system[2])))
            rho = (ev.cost - trial.cost) / predicted if predicted > 0 else 0.0
        steps.append((lam, None if trial is None else trial.cost, rho))
        if trial is not None and trial.cost <= ev.cost:
            decrease = ev.cost - trial.cost
            if nielsen:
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
    diagnostics = {"iterations": accepted + rejected, "accepted": accepted, "rejected": rejected,
                   "converged": converged, "stop_reason": reason, "initial_cost": cost0, "final_cost": ev.cost,
                   "cost_history": history, "steps": steps, "final_lambda": lam, "cost_parts": ev.parts,
                   "knots": sp.n_knots, "linear_solver": config.linear_solver, "damping": config.damping, **timing}
    return X, diagnostics, ev


UNOBSERVED_REGULARISATION = 1e-2
"""Hessian damping (whitened units: a prior of 10 rad and 10 rad/s on every knot) used for the
marginals only when the Gauss-Newton system is singular, e.g. the wrist in camera-only mode, which
no factor observes. Such directions then report tens of degrees (the weak priors of all knots
add up along the motion model): read them as unknown; diagnostics say when this was needed."""


def _information_graph(sp: SmoothingProblem, ev: Evaluation, regularisation: float):
    """The Gauss-Newton information at ``ev`` as one ``gtsam.HessianFactor`` per interval (its
    rows' ``J^T J`` from :class:`_NormalEquations` in numpy, the knots' limit hinges, the prior
    and the regularisation folded into the diagonal blocks): 40x40 per interval instead of the
    stacked rows (~130 per interval), and no Python work per row."""
    gtsam = _gtsam()
    n, T = STATE_SIZE, sp.n_knots
    Hi, _ = _NormalEquations(sp).intervals(ev)
    U = np.zeros((T, n, n))
    j = np.arange(N_JOINTS)
    U[:, j, j] = ev.limit_d**2
    U[:, np.arange(n), np.arange(n)] += regularisation
    if sp.prior_mean is not None:
        L = sp.prior_sqrt_information
        U[0] += L.T @ L
    Hi[:, :n, :n] += U[:-1]
    Hi[-1, n:, n:] += U[-1]
    zero = np.zeros(n)
    graph = gtsam.GaussianFactorGraph()
    for k in range(T - 1):
        H = Hi[k]
        graph.push_back(gtsam.HessianFactor(k, k + 1, H[:n, :n], H[:n, n:], zero, H[n:, n:], zero, 0.0))
    return graph


def _blocks_graph(D: np.ndarray, B: np.ndarray, regularisation: float):
    """The block-tridiagonal information ``H`` (diagonal blocks ``D``, upper blocks ``B``, plus
    ``regularisation * I`` on the diagonal) as one ``gtsam.HessianFactor`` per interval: the
    interval's upper block and its first knot's diagonal block (the last interval both knots'),
    so that the factors add up to ``H`` exactly (the parts need not be positive definite on
    their own; every pivot of the elimination is a Schur complement of ``H``)."""
    gtsam = _gtsam()
    n, T = STATE_SIZE, len(D)
    U = D.copy()
    U[:, np.arange(n), np.arange(n)] += regularisation
    zero, Z = np.zeros(n), np.zeros((n, n))
    graph = gtsam.GaussianFactorGraph()
    for k in range(T - 1):
        graph.push_back(gtsam.HessianFactor(k, k + 1, U[k], B[k], zero, U[k + 1] if k == T - 2 else Z, zero, 0.0))
    return graph


def _marginals_of(graph, T: int) -> np.ndarray:
    gtsam = _gtsam()
    zero = gtsam.VectorValues()
    for k in range(T):
        zero.insert(k, np.zeros(STATE_SIZE))
    marginals = gtsam.Marginals(graph, zero)
    return np.stack([marginals.marginalCovariance(k) for k in range(T)])


def marginal_covariances(sp: SmoothingProblem, ev: Evaluation, regularisation: float = 0.0,
                         hessian: bool = True) -> np.ndarray:
    """(T, 20, 20) marginal covariance of every knot from the Gauss-Newton graph at ``ev``
    (plus ``regularisation * I`` on every knot's information, when asked): by default from its
    information per interval (:func:`_information_graph`); ``hessian=False``: from the stacked
    rows, one ``JacobianFactor`` per interval (the first implementation)."""
    if hessian:
        g = _information_graph(sp, ev, regularisation)
    else:
        asm = _Assembler(sp)
        g = asm.graph(asm.binary(ev) + asm.unary(ev, regularisation))
    return _marginals_of(g, sp.n_knots)


def marginals_or_regularised(marginals, diagnostics: dict) -> tuple[np.ndarray, float]:
    """``marginals(0.0)`` (a callable of the regularisation), or, when the system has an
    unobserved direction (gtsam's IndeterminateSystemException), ``marginals`` with
    :data:`UNOBSERVED_REGULARISATION` (noted in ``diagnostics``); and the regularisation used."""
    try:
        return marginals(0.0), 0.0
    except RuntimeError as exc:
        if "Indeterminate" not in str(exc):
            raise
        diagnostics["marginals_regularised"] = UNOBSERVED_REGULARISATION
        return marginals(UNOBSERVED_REGULARISATION), UNOBSERVED_REGULARISATION


def smooth(sp: SmoothingProblem, X0: np.ndarray, config: SmootherConfig = SmootherConfig()
           ) -> tuple[np.ndarray, np.ndarray | None, dict]:
    """LM from ``X0`` then (optionally) the marginals: knot states, covariances, diagnostics.
    The marginals of a segmented problem come from the normal equations LM built at its result
    (:func:`_blocks_graph`), else from the final evaluation (:func:`marginal_covariances`)."""
    X, diagnostics, ev = _levenberg_marquardt(sp, X0, config)
    P = None
    if config.marginals:
        start = time.perf_counter()

        def marginals(regularisation: float) -> np.ndarray:
            if isinstance(ev, _LinearisedSegments):
                return _marginals_of(_blocks_graph(ev.D, ev.B, regularisation), sp.n_knots)
            return marginal_covariances(sp, ev, regularisation)

        P, shift = marginals_or_regularised(marginals, diagnostics)
        if config.keypoint_offset_std_m > 0:
            from solvers.numerics.consider import with_offsets_considered

            D, B = (ev.D, ev.B) if isinstance(ev, _LinearisedSegments) else _NormalEquations(sp).build(ev)[:2]
            P = with_offsets_considered(sp, X, P, D, B, config.keypoint_offset_std_m, shift)
            diagnostics["keypoint_offset_std_m"] = config.keypoint_offset_std_m
        diagnostics["marginals_s"] = time.perf_counter() - start
    return X, P, diagnostics


def run_smoother(session, problem: Problem, config: SmootherConfig = SmootherConfig(), seed: int = 0,
                 progress=None, initial: Estimate | None = None) -> Estimate:
    """Smooth a recorded session; one estimate per knot (default: the camera frames).

    ``initial`` is the estimate to start from; by default the particle filter
    (``ParticleFilterConfig.warm_start()``, ``seed``) is run first and its posterior mean used.
    When LM from a given start ends with a cost above :meth:`SmoothingProblem.data_rows` (a
    trajectory that does not fit its data), it is run again from that default start and the
    lower cost kept; ``poor_fit_start`` / ``poor_fit_cost`` in the diagnostics say so.
    """
    started = time.perf_counter()
    sp = SmoothingProblem.from_session(session, problem, config.smoothing)
    if sp.linear_attachment is None:
        from solvers.numerics.mapped_factors import CompiledObservationRows

        sp = replace(sp, observation_rows=CompiledObservationRows.for_problem(problem, config.compile))
    build_s = time.perf_counter() - started
    pf_s, given = 0.0, initial is not None
    if initial is None:
        from solvers.pf.filter import ParticleFilterConfig, run_particle_filter

        pf_start = time.perf_counter()
        initial = run_particle_filter(session, problem, ParticleFilterConfig.warm_start(), seed,
                                      None if progress is None else (lambda f: progress(0.8 * f)))
        pf_s = time.perf_counter() - pf_start
    start_q = initial.mean if initial.mean is not None else initial.q
    X0 = initial_trajectory(sp.knots, initial.t, start_q)
    refinement = {}
    if config.refine_start is not None:
        start = time.perf_counter()
        X0, refinement = refine_knots(sp, X0, config.refine_start)
        refinement["refine_s"] = time.perf_counter() - start
    sp = sp.with_prior(X0[0])
    if config.estimate_keypoint_offsets and config.keypoint_offset_std_m > 0 and problem.uses_stylus \
            and problem.uses_keypoints and sp.pixels is not None and len(sp.camera_attachment.interval):
        from solvers.factor_graph.keypoint_offsets import smooth_estimating_offsets

        X, P, diagnostics = smooth_estimating_offsets(sp, X0, config)
    else:
        X, P, diagnostics = smooth(sp, X0, config)
    if given and diagnostics["final_cost"] > sp.data_rows():
        # LM from the given start ended far from fitting its data (mean squared whitened residual
        # above 2; bench/study_warm_start.py: one occluded session of 32 from the pf backend's
        # start): the smoothers' own warm-start filter too, keeping the lower cost.
        other = run_smoother(session, problem, config, seed)
        poor = {"poor_fit_start": initial.backend or "given", "poor_fit_cost": diagnostics["final_cost"],
                "data_rows": sp.data_rows()}
        if other.diagnostics["final_cost"] < diagnostics["final_cost"]:
            other.diagnostics.update(poor, wall_time_s=time.perf_counter() - started)
            return other
        diagnostics |= poor
    diagnostics |= refinement | {"build_s": build_s}
    if progress is not None:
        progress(1.0)
    q_std = None if P is None else np.sqrt(np.maximum(np.diagonal(P, axis1=1, axis2=2)[:, :N_JOINTS], 0.0))
    diagnostics |= {"initialiser": initial.backend or "given", "initialiser_s": pf_s,
                    "wall_time_s": time.perf_counter() - started, "config": asdict(config), "seed": seed}
    return Estimate(sp.knots.copy(), X[:, :N_JOINTS], X[:, N_JOINTS:], q_std, None, "smoother", problem.mode,
                    diagnostics)

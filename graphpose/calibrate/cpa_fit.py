"""Robust sphere and circle fits with a slowly drifting centre, and their uncertainty (see graphpose.calibrate.cpa)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from graphpose.model.least_squares import Damping, Stopping, damped_least_squares

_GAUSS_MEDIAN = {1: 0.6744897501960817, 2: 1.1774100225154747}
"""Median of the distance |x| of a standard normal vector x of dimension 1 and 2."""
_GAUSS_999 = {1: 3.2905267314918945, 2: 3.7169221888498383}
"""99.9 % point of |x| for a standard normal vector of dimension 1 and 2."""
LMEDS_SAMPLES = 300
"""Random minimal sets tried for the robust start."""
_SCORE_POINTS = 1000
"""Points used to score a candidate (a random subset when there are more)."""


# Fits.


@dataclass(frozen=True, eq=False)
class SphereFit:
    """A sphere fitted to points, with its uncertainty; the centre may drift in time."""

    centre: np.ndarray
    """(3,) m: the centre (the mean of its path over the inliers when it drifts)."""
    radius: float
    """m."""
    covariance: np.ndarray
    """(4, 4) covariance of (centre x, y, z, radius), m^2."""
    rms: float
    """Root mean square distance of the inliers to the sphere, m."""
    inliers: np.ndarray
    """(N,) bool: the points the final fit used."""
    residuals: np.ndarray
    """(N,) signed distance of every point to the sphere (outside positive), m."""
    centre_path: np.ndarray
    """(N, 3) the centre at each point's time (all rows equal for a fixed centre), m."""
    range_deg: tuple[float, float]
    """Angles the inliers span about the (mean) centre along their two principal directions
    (2.5-97.5 % of the points), larger first, deg."""
    knot_s: float | None = None
    """Knot spacing of the drifting centre, s; None for a fixed centre."""

    @property
    def radius_sd(self) -> float:
        return float(math.sqrt(max(self.covariance[3, 3], 0.0)))

    @property
    def centre_sd(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.covariance)[:3], 0.0))


@dataclass(frozen=True, eq=False)
class CircleFit:
    """A circle in space fitted to points, with its uncertainty; the centre may drift in time."""

    centre: np.ndarray
    """(3,) m (the mean of its path over the inliers when it drifts)."""
    normal: np.ndarray
    """(3,) unit normal of the circle's plane (its sign is arbitrary)."""
    radius: float
    """m."""
    covariance: np.ndarray
    """(7, 7) covariance of (centre, normal, radius); rank 6, the normal stays unit."""
    rms: float
    """Root mean square distance of the inliers to the circle, m."""
    inliers: np.ndarray
    """(N,) bool."""
    residuals: np.ndarray
    """(N,) distance of every point to the circle, m."""
    centre_path: np.ndarray
    """(N, 3) the centre at each point's time, m."""
    range_deg: tuple[float]
    """(arc,): the arc the inliers span about the (mean) centre (2.5-97.5 % of the points), deg."""
    knot_s: float | None = None

    @property
    def radius_sd(self) -> float:
        return float(math.sqrt(max(self.covariance[6, 6], 0.0)))

    @property
    def centre_sd(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.covariance)[:3], 0.0))

    @property
    def normal_sd(self) -> float:
        """S.d. of the normal's direction, rad (root of the trace of its covariance)."""
        return float(math.sqrt(max(np.trace(self.covariance[3:6, 3:6]), 0.0)))


def _check_points(points: object, minimum: int, what: str) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{what}: expected points of shape (N, 3), got {p.shape}")
    if len(p) < minimum:
        raise ValueError(f"{what}: {len(p)} points; a fit needs at least {minimum}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{what}: non-finite coordinate in point {int(np.argmax(~np.all(np.isfinite(p), axis=1)))}")
    return p


def centre_basis(t: object, knot_s: float | None, n_points: int, what: str = "fit") -> np.ndarray:
    """(N, K) weights of the centre's K control points at the times ``t``: a uniform cubic
    B-spline with knots at most ``knot_s`` apart over [t0, t_end]; one column of ones (a fixed
    centre) when ``knot_s`` is None."""
    if knot_s is None:
        return np.ones((n_points, 1))
    if not (np.isfinite(knot_s) and knot_s > 0):
        raise ValueError(f"{what}: knot spacing must be a positive number of seconds, got {knot_s!r}")
    t = np.asarray(t, dtype=float) if t is not None else None
    if t is None or t.shape != (n_points,):
        raise ValueError(f"{what}: a drifting centre needs one time per point ({n_points}), got "
                         f"{None if t is None else t.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError(f"{what}: times must be finite and strictly increasing")
    span = t[-1] - t[0]
    segments = max(int(np.ceil(span / knot_s - 1e-9)), 1)
    u = np.minimum((t - t[0]) / (span / segments), segments - 1e-9)
    j = np.floor(u).astype(int)
    s = u - j
    W = np.stack([(1 - s) ** 3, 3 * s**3 - 6 * s**2 + 4, -3 * s**3 + 3 * s**2 + 3 * s + 1, s**3], axis=1) / 6.0
    B = np.zeros((n_points, segments + 3))
    rows = np.arange(n_points)
    for k in range(4):
        B[rows, j + k] = W[:, k]
    return B


def _normalise(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Mean and RMS spread, so that the algebra runs on O(1) numbers."""
    mean = points.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((points - mean) ** 2, axis=1))))
    return mean, scale if scale > 0 else 1.0


def _kasa_sphere(q: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Algebraic sphere of normalised points (Kasa): |q|^2 = 2 c.q + k."""
    A = np.column_stack([2.0 * q, np.ones(len(q))])
    solution, *_ = np.linalg.lstsq(A, np.sum(q * q, axis=1), rcond=None)
    c, k = solution[:3], solution[3]
    r2 = k + c @ c
    return (c, float(np.sqrt(r2))) if r2 > 0 and np.all(np.isfinite(c)) else None


def _random_sets(rng: np.random.Generator, N: int, n: int, k: int) -> np.ndarray:
    """(n', k) index sets of k distinct points out of N (sets with a repeat are dropped)."""
    idx = rng.integers(0, N, size=(n, k))
    s = np.sort(idx, axis=1)
    return idx[np.all(np.diff(s, axis=1) > 0, axis=1)]


def _minimal_spheres(q: np.ndarray, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Spheres through random sets of 4 points: centres (K, 3), radii (K,)."""
    idx = _random_sets(rng, len(q), n, 4)
    P = q[idx]                                                     # (K, 4, 3)
    A = np.concatenate([2.0 * P, np.ones((len(idx), 4, 1))], axis=2)
    b = np.sum(P * P, axis=2)
    ok = np.abs(np.linalg.det(A)) > 1e-9
    A[~ok] = np.eye(4)
    x = np.linalg.solve(A, b[..., None])[..., 0]
    c, k = x[:, :3], x[:, 3]
    r2 = k + np.sum(c * c, axis=1)
    ok &= r2 > 0
    return c[ok], np.sqrt(np.where(ok, r2, 1.0)[ok])


def _minimal_circles(q: np.ndarray, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Circles through random sets of 3 points: centres (K, 3), unit normals (K, 3), radii (K,)."""
    idx = _random_sets(rng, len(q), n, 3)
    p1, p2, p3 = q[idx[:, 0]], q[idx[:, 1]], q[idx[:, 2]]
    a, b = p2 - p1, p3 - p1
    axb = np.cross(a, b)
    area2 = np.sum(axb * axb, axis=1)
    ok = area2 > 1e-9
    area2 = np.where(ok, area2, 1.0)
    offset = (np.cross(np.sum(a * a, axis=1)[:, None] * b - np.sum(b * b, axis=1)[:, None] * a, axb)
              / (2.0 * area2[:, None]))
    normal = axb / np.sqrt(area2)[:, None]
    return (p1 + offset)[ok], normal[ok], np.linalg.norm(offset, axis=1)[ok]


def _plane_circle(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float] | None:
    """Least-squares plane (SVD) and the Kasa circle of the points projected into it."""
    mean = q.mean(axis=0)
    _, _, Vt = np.linalg.svd(q - mean, full_matrices=False)
    e1, e2, normal = Vt[0], Vt[1], Vt[2]
    uv = np.column_stack([(q - mean) @ e1, (q - mean) @ e2])
    A = np.column_stack([2.0 * uv, np.ones(len(uv))])
    solution, *_ = np.linalg.lstsq(A, np.sum(uv * uv, axis=1), rcond=None)
    c2, k = solution[:2], solution[2]
    r2 = k + c2 @ c2
    if not r2 > 0:
        return None
    return mean + c2[0] * e1 + c2[1] * e2, normal, float(np.sqrt(r2))


def _tangent_basis(n: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal vectors perpendicular to the unit vector n."""
    helper = np.eye(3)[int(np.argmin(np.abs(n)))]
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(n, e1)])


def _unit_rows(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.linalg.norm(v, axis=1)
    return v / np.where(d > 0, d, 1.0)[:, None], d


# Parameters: sphere (C (K, 3), r); circle (C (K, 3), n, r). C are the centre's control points.


def _sphere_rj(p: np.ndarray, B: np.ndarray, state) -> tuple[np.ndarray, np.ndarray]:
    C, r = state
    u, d = _unit_rows(p - B @ C)
    N, K = B.shape
    J = np.empty((N, 3 * K + 1))
    J[:, :-1] = -(B[:, :, None] * u[:, None, :]).reshape(N, 3 * K)
    J[:, -1] = -1.0
    return d - r, J


def _sphere_retract(state, step):
    C, r = state
    return C + step[:-1].reshape(C.shape), r + step[-1]


def _circle_parts(p: np.ndarray, c: np.ndarray, n: np.ndarray, r: float):
    v = p - c
    h = v @ n
    e, rho = _unit_rows(v - h[:, None] * n)
    return v, h, e, rho


def _circle_rj(p: np.ndarray, B: np.ndarray, state) -> tuple[np.ndarray, np.ndarray]:
    """Residuals (2N,) [radial; out of plane] and Jacobian (2N, 3K + 3) in (dC, d-normal tangent, dr)."""
    C, n, r = state
    T = _tangent_basis(n)
    v, h, e, rho = _circle_parts(p, B @ C, n, r)
    N, K = B.shape
    J = np.zeros((2 * N, 3 * K + 3))
    J[:N, :3 * K] = -(B[:, :, None] * e[:, None, :]).reshape(N, 3 * K)
    J[:N, 3 * K:3 * K + 2] = -h[:, None] * (e @ T.T)
    J[:N, -1] = -1.0
    J[N:, :3 * K] = -(B[:, :, None] * n[None, None, :]).reshape(N, 3 * K)
    J[N:, 3 * K:3 * K + 2] = v @ T.T
    return np.concatenate([rho - r, h]), J


def _circle_retract(state, step):
    C, n, r = state
    n2 = n + step[-3:-1] @ _tangent_basis(n)
    return C + step[:-3].reshape(C.shape), n2 / np.linalg.norm(n2), r + step[-1]


def _gram(J: np.ndarray, e: np.ndarray | None = None):
    """``J^T J`` (and ``J^T e``) summed over blocks of rows: one product of a tall Jacobian lets
    a multi-threaded BLAS spin up its threads (above about 5e5 multiply-adds for OpenBLAS), which
    on a busy machine costs 100x the arithmetic."""
    rows = max(8, int(2e5 / J.shape[1] ** 2))
    H = np.zeros((J.shape[1], J.shape[1]))
    g = np.zeros(J.shape[1])
    for k in range(0, len(J), rows):
        block = J[k:k + rows]
        H += block.T @ block
        if e is not None:
            g += block.T @ e[k:k + rows]
    return H, g


LM_DAMPING = Damping(initial=1e-6, decrease=10.0, increase=10.0, floor=1e-12, ceiling=1e10)
"""Marquardt's schedule of the circle and sphere fits (the damping scales ``diag(J^T J)``)."""
LM_STOPPING = Stopping(max_iterations=40, relative_tolerance=1e-9, step_tolerance=1e-12, on_singular="stop")


def _marquardt_step(state, ej: tuple[np.ndarray, np.ndarray], lam: float) -> np.ndarray | None:
    """The step of ``(J^T J + lam diag(J^T J + eps)) step = -J^T e`` (None: singular)."""
    e, J = ej
    H, g = _gram(J, e)
    try:
        return np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12 * np.trace(H) / len(g)), -g)
    except np.linalg.LinAlgError:
        return None


def _levenberg_marquardt(state, residual_jacobian: Callable, retract: Callable):
    """The least-squares fit from ``state``: the state, its residuals and Jacobian."""
    fit = damped_least_squares(state, residual_jacobian, lambda ej: float(ej[0] @ ej[0]), _marquardt_step,
                               retract, LM_DAMPING, LM_STOPPING)
    e, J = fit.linearisation
    return fit.x, e, J


def _covariance(e: np.ndarray, J: np.ndarray, rows_per_point: int, block: int | None) -> np.ndarray:
    """Parameter covariance from residuals e and Jacobian J (``rows_per_point`` stacked groups
    of N rows, one per residual kind)."""
    m, k = J.shape
    H, _ = _gram(J)
    H_inv = np.linalg.pinv(H, rcond=1e-13, hermitian=True)
    white = float(e @ e) / max(m - k, 1) * H_inv
    if not block or block <= 1:
        return white
    N = m // rows_per_point
    scores = (J * e[:, None]).reshape(rows_per_point, N, k).sum(axis=0)   # per point
    n_blocks = N // block
    if n_blocks < 2:
        return white
    g = scores[:n_blocks * block].reshape(n_blocks, block, k).sum(axis=1)
    g[-1] += scores[n_blocks * block:].sum(axis=0)
    sandwich = H_inv @ (g.T @ g) @ H_inv * n_blocks / max(n_blocks - 1, 1)
    # Never claim more certainty than white residuals would give.
    scale = np.sqrt(np.maximum(np.diag(sandwich), 0.0) / np.where(np.diag(white) > 0, np.diag(white), 1.0))
    scale = np.maximum(scale, 1.0)
    return white * scale[:, None] * scale[None, :]


def _robust_inliers(residuals_of: Callable, fit_of: Callable, state, n_points: int):
    """Iterate: a robust scale per residual component (its median absolute value over the
    Gaussian one), inliers within the 99.9 % bound of the scaled distance, refit; until at most
    0.1 % of the points change side (or 10 rounds). Scaling the components apart matters for a
    circle: its out-of-plane residual (a tilting axis) and in-plane one differ in size."""
    previous = None
    inliers = np.ones(n_points, dtype=bool)
    for _ in range(10):
        x = residuals_of(state)                                   # (N, dof)
        dof = x.shape[1]
        scale = np.maximum(np.median(np.abs(x), axis=0) / _GAUSS_MEDIAN[1], 1e-12)
        d = np.sqrt(np.sum((x / scale) ** 2, axis=1))
        inliers = d <= _GAUSS_999[dof]
        if inliers.sum() < 8:
            inliers = d <= np.sort(d)[min(n_points, 8) - 1]
        if previous is not None and np.count_nonzero(inliers != previous) <= 0.001 * n_points:
            break
        previous = inliers
        state = fit_of(state, inliers)
    return state, inliers


def _start(q: np.ndarray, rng: np.random.Generator, kind: str):
    """Least median of squares over random minimal sets and the algebraic fit: the best start."""
    score = q if len(q) <= _SCORE_POINTS else q[rng.choice(len(q), _SCORE_POINTS, replace=False)]
    if kind == "sphere":
        cc, cr = _minimal_spheres(q, rng, LMEDS_SAMPLES)
        kasa = _kasa_sphere(q)
        if kasa is not None:
            cc, cr = np.vstack([cc, kasa[0]]), np.append(cr, kasa[1])
        if len(cr) == 0:
            return None
        med = np.median(np.abs(np.linalg.norm(score[None] - cc[:, None], axis=2) - cr[:, None]), axis=1)
        best = int(np.argmin(med))
        return cc[best], float(cr[best])
    cc, cn, cr = _minimal_circles(q, rng, LMEDS_SAMPLES)
    algebraic = _plane_circle(q)
    if algebraic is not None:
        cc, cn, cr = np.vstack([cc, algebraic[0]]), np.vstack([cn, algebraic[1]]), np.append(cr, algebraic[2])
    if len(cr) == 0:
        return None
    v = score[None] - cc[:, None]
    h = np.sum(v * cn[:, None], axis=2)
    radial = np.linalg.norm(v - h[..., None] * cn[:, None], axis=2) - cr[:, None]
    best = int(np.argmin(np.median(np.hypot(radial, h), axis=1)))
    return cc[best], cn[best], float(cr[best])


def _drifting_kasa(kind: str, q: np.ndarray, B: np.ndarray, normal: np.ndarray | None):
    """Algebraic start for a drifting centre, linear least squares: ``|p|^2 = 2 p . c(t) + k(t)``
    with the centre ``c = B C`` and ``k = B k`` both splines (a sphere per instant), the radius the
    median of ``sqrt(k + |c|^2)``; for a circle the same in its plane (``normal``, from the fixed
    fit) plus a spline for the plane's offset. None if degenerate."""
    N, K = B.shape
    if kind == "sphere":
        x = q
    else:
        if normal is None:
            raise ValueError("the algebraic start of a drifting circle needs its plane's normal")
        T = _tangent_basis(normal)
        x = q @ T.T                                               # in-plane coordinates
    dim = x.shape[1]
    A = np.concatenate([(2.0 * x[:, :, None] * B[:, None, :]).reshape(N, dim * K), B], axis=1)
    solution, *_ = np.linalg.lstsq(A, np.sum(x * x, axis=1), rcond=None)
    C = solution[:dim * K].reshape(dim, K).T
    c = B @ C
    r2 = B @ solution[dim * K:] + np.sum(c * c, axis=1)
    if not np.any(r2 > 0):
        return None
    r = float(np.sqrt(np.median(r2[r2 > 0])))
    if kind == "sphere" or normal is None:
        return C, r
    offset, *_ = np.linalg.lstsq(B, q @ normal, rcond=None)
    return C @ T + offset[:, None] * normal, normal, r


def _fit(kind: str, points: object, t: object, knot_s: float | None, rng: np.random.Generator | None,
         block: int | None, name: str):
    minimum = 4 if kind == "sphere" else 3
    p = _check_points(points, minimum, name)
    B_all = centre_basis(t, knot_s, len(p), name)
    rng = np.random.default_rng(0) if rng is None else rng
    mean, scale = _normalise(p)
    q = (p - mean) / scale
    singular = np.linalg.svd(q, compute_uv=False)
    if singular[2 if kind == "sphere" else 1] <= 1e-9 * singular[0]:
        planar = kind == "sphere" and singular[1] > 1e-9 * singular[0]
        raise ValueError(f"{name}: the points fit no {kind} (they lie {'in one plane' if planar else 'on one line'})")
    start = _start(q, rng, kind)
    if start is None:
        raise ValueError(f"{name}: the points fit no {kind} (they lie "
                         f"{'in one plane or on one line' if kind == 'sphere' else 'on one line'})")
    rj, retract, dof = (_sphere_rj, _sphere_retract, 1) if kind == "sphere" else (_circle_rj, _circle_retract, 2)
    ones = np.ones((len(q), 1))

    def fitter(B):
        def refit(state, inliers):
            state, _, _ = _levenberg_marquardt(state, lambda s: rj(q[inliers], B[inliers], s), retract)
            return state
        return refit

    def residuals(B):
        def of(state):
            e, _ = rj(q, B, state)
            return e.reshape(dof, len(q)).T
        return of

    # Fixed centre first (robust to outliers from the LMedS start), then, if asked, the drift.
    state = (start[0][None, :],) + tuple(start[1:])
    state, inliers = _robust_inliers(residuals(ones), fitter(ones), state, len(q))
    if knot_s is not None:
        # A drift biases the fixed-centre fit (by centimetres for a small sphere), and from there
        # the drifting fit can fall into a local minimum: a larger sphere whose centre chases the
        # points. Two starts, the lower cost kept: the algebraic fit with a drifting centre
        # (linear, so no local minima), and the fixed-centre fit refined coarse to fine (halving
        # the knot spacing from the whole span).
        span = float(np.ptp(np.asarray(t, dtype=float)))
        candidates = []
        algebraic = _drifting_kasa(kind, q[inliers], B_all[inliers],
                                   None if kind == "sphere" else np.asarray(state[1]))
        if algebraic is not None:
            candidates.append(fitter(B_all)(algebraic, inliers))
        current, B_previous = state, ones
        for knot in [span / 2**k for k in range(1, 12) if span / 2**k > knot_s] + [knot_s]:
            B = centre_basis(t, knot, len(q), name)
            current = (np.linalg.lstsq(B, B_previous @ current[0], rcond=None)[0],) + tuple(current[1:])
            current = fitter(B)(current, inliers)
            B_previous = B
        candidates.append(current)

        def cost(candidate):
            e_c, _ = rj(q[inliers], B_all[inliers], candidate)
            return float(e_c @ e_c) if np.isfinite(candidate[-1]) and candidate[-1] > 0 else np.inf

        state = min(candidates, key=cost)
        state, inliers = _robust_inliers(residuals(B_all), fitter(B_all), state, len(q))
    e, J = rj(q[inliers], B_all[inliers], state)
    r = state[-1]
    if not (np.all(np.isfinite(state[0])) and np.isfinite(r) and 0 < r < 1e3):
        raise ValueError(f"{name}: the points fit no {kind}: the best one has a radius of {scale * r:.3g} m for "
                         f"points spread over {scale:.3g} m (nearly {'flat' if kind == 'sphere' else 'straight'})")
    cov = _covariance(e, J, dof, block)
    # Report the mean centre over the inliers: a linear map of the control points.
    K = B_all.shape[1]
    weights = B_all[inliers].mean(axis=0)
    n_extra = 1 if kind == "sphere" else 3
    M = np.zeros((3 + n_extra, 3 * K + n_extra))
    M[:3, :3 * K] = np.kron(weights, np.eye(3))
    M[3:, 3 * K:] = np.eye(n_extra)
    cov = M @ cov @ M.T
    path = mean + scale * (B_all @ state[0])
    all_e, _ = rj(q, B_all, state)
    rms = float(scale * np.sqrt(np.mean(e * e) * dof))
    if kind == "sphere":
        cov *= scale**2
        scaled = scale * all_e
        centre = path[inliers].mean(axis=0)
        return SphereFit(centre, float(scale * r), cov, rms, inliers, scaled, path,
                         _cap_range(p[inliers] - centre), knot_s)
    n = np.asarray(state[1])
    T = _tangent_basis(n)
    S = np.diag([scale, scale, scale, 1.0, 1.0, scale])     # the normal's tangent parameters are angles
    cov = S @ cov @ S
    N7 = np.zeros((7, 6))                                    # (c, n, r) from (dc, d-tangent, dr)
    N7[:3, :3] = np.eye(3)
    N7[3:6, 3:5] = T.T
    N7[6, 5] = 1.0
    scaled = scale * np.hypot(all_e[:len(q)], all_e[len(q):])
    centre = path[inliers].mean(axis=0)
    return CircleFit(centre, n, float(scale * r), N7 @ cov @ N7.T, rms, inliers, scaled,
                     path, (_arc_range(p[inliers] - centre, n),), knot_s)


def fit_sphere(points: object, *, t: object = None, knot_s: float | None = None,
               rng: np.random.Generator | None = None, block: int | None = None,
               name: str = "sphere fit") -> SphereFit:
    """Robust geometric sphere fit (see the module docstring).

    Args:
        points: (N, 3), N >= 4, m.
        t, knot_s: for a centre that drifts slowly: the points' times (s, increasing) and the
            spacing of the knots of its cubic B-spline path (None: a fixed centre).
        rng: the random minimal sets' generator (default: a fixed seed, so fits are reproducible).
        block: for time-ordered points whose errors are correlated, the block length (samples)
            of a cluster-robust covariance; each variance is the larger of it and the white one.
        name: what to call the points in error messages.

    Raises:
        ValueError: too few points, non-finite ones, or points that fit no sphere (all in one plane
            or on one line).
    """
    fit = _fit("sphere", points, t, knot_s, rng, block, name)
    assert isinstance(fit, SphereFit)
    return fit


def fit_circle(points: object, *, t: object = None, knot_s: float | None = None,
               rng: np.random.Generator | None = None, block: int | None = None,
               name: str = "circle fit") -> CircleFit:
    """Robust geometric fit of a circle in space (see the module docstring): a fixed plane
    normal and radius, a fixed or slowly drifting centre; arguments as :func:`fit_sphere`.

    Raises:
        ValueError: too few points (3), non-finite ones, or points on one line.
    """
    fit = _fit("circle", points, t, knot_s, rng, block, name)
    assert isinstance(fit, CircleFit)
    return fit


def _cap_range(v: np.ndarray) -> tuple[float, float]:
    """Principal angular spans (deg) of directions v (N, 3) about their mean direction."""
    d = np.linalg.norm(v, axis=1)
    u = v[d > 0] / d[d > 0, None]
    mean = u.sum(axis=0)
    if len(u) < 3 or np.linalg.norm(mean) == 0:
        return 0.0, 0.0
    mean /= np.linalg.norm(mean)
    B = _tangent_basis(mean)
    along = np.maximum(u @ mean, 0.05)
    xy = (u @ B.T) / along[:, None]                 # gnomonic coordinates
    xy_c = xy - xy.mean(axis=0)
    _, _, Vt = np.linalg.svd(xy_c, full_matrices=False)
    spans = []
    for axis in Vt:
        angle = np.degrees(np.arctan(xy @ axis))
        lo, hi = np.percentile(angle, [2.5, 97.5])
        spans.append(float(hi - lo))
    return max(spans), min(spans)


def _arc_range(v: np.ndarray, normal: np.ndarray) -> float:
    w = v - (v @ normal)[:, None] * normal
    mean = w.sum(axis=0)
    if len(w) < 3 or np.linalg.norm(mean) < 1e-12 * max(np.abs(w).sum(), 1e-300):
        return 360.0 if len(w) >= 3 else 0.0
    e1 = mean / np.linalg.norm(mean)
    e2 = np.cross(normal, e1)
    angle = np.degrees(np.arctan2(w @ e2, w @ e1))
    lo, hi = np.percentile(angle, [2.5, 97.5])
    return float(hi - lo)



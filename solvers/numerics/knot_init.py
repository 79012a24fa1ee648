"""A better start for the smoothers: the initial guess refined knot by knot.

The particle filter's estimate (the default start of :func:`solvers.factor_graph.smoother.run_smoother`)
can be far off in the directions the robot does not see: on the 5-minute bench session
(keypoints at 10 px) its posterior mean is 40-55 deg off in torso axial rotation, shoulder
abduction and shoulder rotation after the first 30 s. Levenberg-Marquardt then has to travel
that far through the robust (Cauchy) keypoint cost, whose pull fades with distance, with its
damping held at 5-10 by overshooting steps: 26 iterations at 5 minutes against 13 at 60 s, and
the count grows with the share of the session the filter has lost.

:func:`refine_knots` moves every knot on its own (no motion model, so the knots are
independent): the stylus pose of the robot sample nearest the knot, the keypoints of the
camera frame nearest it (robust, as in the smoother), the joint-limit hinge and a weak prior
on the start (the smoothing config's ``prior_std``, which keeps knots that see no keypoint
well posed), minimised by a batched Levenberg-Marquardt with one damping per knot; a knot
stops when its cost stops falling, so the work is linear in the number of knots (in groups of
at most ``KnotRefinement.chunk`` knots, whose arrays stay in the cache). A few knots
fall into another branch of the inverse kinematics (an elbow or a shoulder flipped for one
frame): a running median over ``median_window`` knots per joint removes them, and the
velocities are the finite differences of the result. The smoother then needed 8-9 iterations
at 60 s and at 5 minutes alike (9 and 10 from the current warm start) and reaches a slightly
lower cost than from the filter itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphpose.model.joints import N_JOINTS, limit_residual
from graphpose.model.kinematics import forward_kinematics
from graphpose.model.least_squares import Damping, Stopping, damped_least_squares_batched
from graphpose.model.motion import STATE_SIZE
from graphpose.model.observations import StylusMeasurement, keypoint_residual, stylus_residual
from graphpose.model.smoothing import Attachment, SmoothingProblem, robust_loss


@dataclass(frozen=True)
class KnotRefinement:
    """Settings of :func:`refine_knots`."""

    max_iterations: int = 15
    relative_tolerance: float = 1e-6
    initial_lambda: float = 10.0
    median_window: int = 7
    """Knots in the running median (odd; 1: none)."""
    chunk: int | None = 2048
    """At most this many knots refined together (batched), in groups of equal size one after
    the other; None: all at once. The knots are independent, so the result does not depend on
    it (bit for bit). All 8,968 knots of the 5-minute bench session at once (their kinematics,
    Jacobians and fancy-indexed copies per iteration) took 117 us a knot against 92 at 60 s
    (1,788 knots, one group); in groups of <= 2048, 95 us (best of 9 each). Much smaller groups
    pay the fixed cost of every batched linearisation more often: 169 us a knot in groups of 256."""

    def __post_init__(self) -> None:
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be at least 1, got {self.max_iterations}")
        if self.median_window < 1 or self.median_window % 2 == 0:
            raise ValueError(f"median_window must be a positive odd number, got {self.median_window}")
        if not (self.relative_tolerance > 0 and self.initial_lambda > 0):
            raise ValueError("relative_tolerance and initial_lambda must be positive")
        if self.chunk is not None and self.chunk < 1:
            raise ValueError(f"chunk must be positive or None, got {self.chunk}")


def nearest_to_knots(att: Attachment, n_knots: int) -> np.ndarray:
    """(T,) index of the attached observation nearest each knot (-1: none within half an
    interval on either side)."""
    # Psi's (q, q) entry is the cubic Hermite weight 3 s^2 - 2 s^3 of s = tau / dt: monotone in
    # s, 1/2 at the interval's middle, so it orders the distance to either knot.
    s = att.psi[:, 0, 0]
    knot = np.where(s < 0.5, att.interval, att.interval + 1)
    distance = np.minimum(s, 1.0 - s)
    order = np.lexsort((distance, knot))
    first_knot, first = np.unique(knot[order], return_index=True)
    out = np.full(n_knots, -1)
    out[first_knot] = order[first]
    return out


def running_median(q: np.ndarray, window: int) -> np.ndarray:
    """Median of every ``window`` consecutive rows (edges padded with the end rows)."""
    if window == 1 or len(q) < 2:
        return q.copy()
    h = window // 2
    padded = np.concatenate([np.repeat(q[:1], h, axis=0), q, np.repeat(q[-1:], h, axis=0)])
    return np.median(np.lib.stride_tricks.sliding_window_view(padded, window, axis=0), axis=-1)


def refine_knots(sp: SmoothingProblem, X0: np.ndarray, settings: KnotRefinement = KnotRefinement()
                 ) -> tuple[np.ndarray, dict]:
    """The start ``X0`` (T, 20) refined knot by knot (see the module); returns the new knot
    states and diagnostics (iterations of the group that took the most, knots still moving at
    the end)."""
    problem, config, T = sp.problem, sp.config, sp.n_knots
    Q0 = np.asarray(X0, dtype=float)[:, :N_JOINTS]
    prior_w = 1.0 / config.prior_std[0]
    robot_at = nearest_to_knots(sp.robot_attachment, T) if sp.robot_attachment is not None else np.full(T, -1)
    camera_at = nearest_to_knots(sp.camera_attachment, T) if sp.camera_attachment is not None else np.full(T, -1)
    has_robot, has_camera = robot_at >= 0, camera_at >= 0
    robot = None if sp.robot is None else StylusMeasurement(*(f[np.maximum(robot_at, 0)] for f in sp.robot))
    pixels = confidence = None
    if sp.pixels is not None and sp.confidence is not None:
        pixels = np.where(has_camera[:, None, None], sp.pixels[np.maximum(camera_at, 0)], np.nan)
        confidence = np.where(has_camera[:, None], sp.confidence[np.maximum(camera_at, 0)], 0.0)

    def linearise(Q: np.ndarray, ix: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per knot of ``ix``: cost, Gauss-Newton H (n, 10, 10) and gradient (n, 10) at ``Q``."""
        kin = forward_kinematics(problem.body, Q, jacobians=True)
        prior = prior_w * (Q - Q0[ix])
        lim, lim_d = limit_residual(Q, problem.limit_std)
        cost = 0.5 * np.sum(prior**2 + lim**2, axis=1)
        idx = np.arange(N_JOINTS)
        H = np.zeros((len(Q), N_JOINTS, N_JOINTS))
        H[:, idx, idx] = prior_w**2 + lim_d**2
        g = prior_w * prior + lim_d * lim
        if robot is not None:
            r = stylus_residual(problem.require_stylus(), kin, np.zeros_like(Q),
                                StylusMeasurement(*(f[ix] for f in robot)), jacobians=True, twist_jacobian=False)
            on = has_robot[ix, None]
            value, J = np.where(on, r.value[:, :6], 0.0), np.where(on[..., None], r.jacobians()[0][:, :6], 0.0)
            cost += 0.5 * np.sum(value**2, axis=1)
            H += np.swapaxes(J, 1, 2) @ J
            g += (np.swapaxes(J, 1, 2) @ value[..., None])[..., 0]
        if pixels is not None and confidence is not None:
            k = keypoint_residual(problem.require_keypoints(), kin, pixels[ix], confidence[ix], jacobians=True)
            rho, w = robust_loss(config.robust, np.sum(k.value**2, axis=-1), config.robust_scale)
            sw = np.sqrt(w)
            value = (k.value * sw[..., None]).reshape(len(Q), -1)
            J = (k.jacobian() * sw[..., None, None]).reshape(len(Q), -1, N_JOINTS)
            cost += np.sum(rho, axis=1)
            H += np.swapaxes(J, 1, 2) @ J
            g += (np.swapaxes(J, 1, 2) @ value[..., None])[..., 0]
        return cost, H, g

    def refine(ix: np.ndarray) -> tuple[np.ndarray, int, int]:
        """The knots ``ix`` refined together: their joint angles, the iterations, the knots
        still moving at the end."""
        eye = np.eye(N_JOINTS)

        def linearised(Q: np.ndarray, index: np.ndarray) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
            cost, H, g = linearise(Q, ix[index])
            return cost, (H, g)

        def solve(Q: np.ndarray, Hg: tuple[np.ndarray, np.ndarray], lam: np.ndarray, index: np.ndarray) -> np.ndarray:
            H, g = Hg
            return -np.linalg.solve(H + lam[:, None, None] * eye, g[..., None])[..., 0]

        fit = damped_least_squares_batched(
            Q0[ix], linearised, solve, lambda Q, step: Q + step,
            Damping(settings.initial_lambda, decrease=3.0, increase=4.0, ceiling=1e8),
            Stopping(settings.max_iterations, relative_tolerance=settings.relative_tolerance, cost_floor=1e-300))
        return fit.x, fit.iterations, int(np.sum(~fit.converged))

    Q = np.empty_like(Q0)
    iterations = unconverged = 0
    groups = 1 if settings.chunk is None else -(-T // settings.chunk)   # of equal size: no small remainder
    for ix in np.array_split(np.arange(T), groups):
        Q[ix], it, left = refine(ix)
        iterations, unconverged = max(iterations, it), unconverged + left
    Q = running_median(Q, settings.median_window)
    qdot = np.gradient(Q, sp.knots, axis=0) if T > 1 else np.zeros_like(Q)
    X = np.concatenate([Q, qdot], axis=1)
    assert X.shape == (T, STATE_SIZE)
    return X, {"refine_iterations": iterations, "refine_unconverged_knots": int(unconverged)}


__all__ = ["KnotRefinement", "nearest_to_knots", "refine_knots", "running_median"]

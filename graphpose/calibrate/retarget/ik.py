"""Inverse kinematics over all frames at once: the landmark (and hand orientation) residuals and
a batched, projected Levenberg-Marquardt with one damping per frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphpose.calibrate.retarget.closed_form import initial_posture
from graphpose.model.geometry import Transform, rotvec_from_rotation, skew
from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.kinematics import BodyModel, SegmentLengths, forward_kinematics
from graphpose.model.least_squares import Damping, Stopping, damped_least_squares_batched

WRIST_JOINTS = (7, 8, 9)
"""forearm_pronation, wrist_flexion, wrist_deviation: need the hand's orientation (or Grasp)."""
UP = np.array([0.0, 0.0, 1.0])
"""The world's vertical."""


@dataclass(frozen=True)
class IKOptions:
    """Weights and stopping rules of the inverse kinematics."""

    hand_weight: float = 0.1
    """m per rad: 1 rad of hand orientation error costs as much as 0.1 m of position error."""
    prior_weight: float = 1e-3
    """m per rad toward the prior posture (zero, then the previous frame's solution)."""
    max_iterations: int = 100
    step_tolerance: float = 1e-9
    """rad: a frame has converged when its largest step is below this."""
    smoothing_passes: int = 1
    """Passes with the prior at the previous frame's solution (0: prior at zero only)."""

    def __post_init__(self) -> None:
        if not (self.hand_weight >= 0 and self.prior_weight > 0 and self.max_iterations >= 1
                and self.step_tolerance > 0 and self.smoothing_passes >= 0):
            raise ValueError(f"invalid IK options {self}")


def _so3_log_and_jr_inv(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation vectors ``phi = Log(R)`` (..., 3) and ``J_r^{-1}(phi)`` (..., 3, 3)."""
    phi = rotvec_from_rotation(R)
    t2 = np.sum(phi * phi, axis=-1)[..., None, None]
    safe = np.maximum(t2, 1e-8)
    theta = np.sqrt(safe)
    beta = np.where(t2 > 1e-8, 1.0 / safe - np.cos(theta / 2) / (2.0 * theta * np.sin(theta / 2)), 1.0 / 12.0)
    K = skew(phi)
    return phi, np.eye(3) + 0.5 * K + beta * (K @ K)


@dataclass(frozen=True, eq=False)
class IKProblem:
    """The residuals of one batch of frames: weighted landmark errors (18), then the hand's (3)."""

    lengths: SegmentLengths
    targets: np.ndarray
    """(T, 6, 3) world, 0 where unobserved."""
    weights: np.ndarray
    """(T, 6) 1 observed, 0 not."""
    hand: np.ndarray | None
    """(T, 3, 3) ``R_world_hand``."""
    hand_weight: float
    free: np.ndarray
    """(10,) bool: the joints the solver varies."""

    def subset(self, index: np.ndarray) -> IKProblem:
        return IKProblem(self.lengths, self.targets[index], self.weights[index],
                        None if self.hand is None else self.hand[index], self.hand_weight, self.free)

    def tile(self, k: int) -> IKProblem:
        return IKProblem(self.lengths, np.tile(self.targets, (k, 1, 1)), np.tile(self.weights, (k, 1)),
                        None if self.hand is None else np.tile(self.hand, (k, 1, 1)), self.hand_weight, self.free)

    def residuals(self, q: np.ndarray, R_pel: np.ndarray, p_pel: np.ndarray,
                  global_jacobian: bool = False) -> tuple[np.ndarray, ...]:
        """Residual (T, n), Jacobian wrt q (T, n, 10) [and wrt (pelvis position, heading) (T, n, 4)]."""
        kin = forward_kinematics(BodyModel(self.lengths, Transform.identity()), q, jacobians=True)
        assert kin.landmark_jacobian is not None and kin.stylus_jacobian is not None   # asked for
        L = np.einsum("tij,tlj->tli", R_pel, kin.landmarks) + p_pel[:, None, :]
        w = self.weights[..., None]
        r = [((L - self.targets) * w).reshape(len(q), -1)]
        J = [(np.einsum("tij,tljk->tlik", R_pel, kin.landmark_jacobian) * w[..., None]).reshape(len(q), -1, N_JOINTS)]
        Jg = []
        if global_jacobian:
            d_heading = np.cross(UP, L - p_pel[:, None, :])                      # (T, 6, 3)
            G = np.concatenate([np.broadcast_to(np.eye(3), L.shape[:2] + (3, 3)), d_heading[..., None]], axis=-1)
            Jg.append((G * w[..., None]).reshape(len(q), -1, 4))
        if self.hand is not None and self.hand_weight > 0:
            R_pred = R_pel @ kin.stylus_rotation
            phi, Jr_inv = _so3_log_and_jr_inv(np.swapaxes(self.hand, -1, -2) @ R_pred)
            M = self.hand_weight * Jr_inv @ np.swapaxes(R_pred, -1, -2)             # (T, 3, 3)
            r.append(self.hand_weight * phi)
            J.append(M @ R_pel @ kin.stylus_jacobian[:, 3:6])
            if global_jacobian:
                Jg.append(np.concatenate([np.zeros((len(q), 3, 3)), (M @ UP)[..., None]], axis=-1))
        r_all = np.concatenate(r, axis=1)
        J_all = np.concatenate(J, axis=1) * self.free
        return (r_all, J_all, np.concatenate(Jg, axis=1)) if global_jacobian else (r_all, J_all)

    def cost(self, q: np.ndarray, R_pel: np.ndarray, p_pel: np.ndarray, prior: np.ndarray,
             prior_weight: float) -> np.ndarray:
        r, _ = self.residuals(q, R_pel, p_pel)
        return np.sum(r * r, axis=1) + prior_weight ** 2 * np.sum(np.where(self.free, q - prior, 0.0) ** 2, axis=1)


def at_active_limit(q: np.ndarray, gradient: np.ndarray) -> np.ndarray:
    """Joints at a limit that the descent direction pushes further out."""
    return ((q <= LOWER + 1e-12) & (gradient > 0)) | ((q >= UPPER - 1e-12) & (gradient < 0))


IK_DAMPING = Damping(initial=1e-3, decrease=3.0, increase=5.0, floor=1e-9, ceiling=1e8)
"""The damping schedule of the inverse kinematics (one damping per frame)."""


def _lm(problem: IKProblem, R_pel: np.ndarray, p_pel: np.ndarray, q0: np.ndarray, prior: np.ndarray,
        options: IKOptions) -> tuple[np.ndarray, np.ndarray, int]:
    """Batched projected Levenberg-Marquardt, one damping per frame, iterating only on the
    frames that have not converged."""
    rho2 = options.prior_weight ** 2
    q = np.clip(np.where(problem.free, q0, 0.0), LOWER, UPPER)
    prior = np.where(problem.free, prior, 0.0)
    T = len(q)
    eye = np.eye(N_JOINTS)
    fixed = ~problem.free
    diagonal = np.arange(N_JOINTS)

    def linearise(q_: np.ndarray, index: np.ndarray) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """The frames' costs and their residuals and Jacobians (all frames at the start)."""
        if len(index) == T:
            r, J = problem.residuals(q_, R_pel, p_pel)
        else:
            r, J = problem.subset(index).residuals(q_, R_pel[index], p_pel[index])
        return np.sum(r * r, axis=1) + rho2 * np.sum((q_ - prior[index]) ** 2, axis=1), (r, J)

    def solve(qi: np.ndarray, rj: tuple[np.ndarray, np.ndarray], lam: np.ndarray, i: np.ndarray) -> np.ndarray:
        """The damped step with the joints at an active limit (and the fixed ones) held."""
        ri, Ji = rj
        g = np.einsum("tni,tn->ti", Ji, ri) + rho2 * (qi - prior[i])
        A = np.einsum("tni,tnj->tij", Ji, Ji) + rho2 * eye
        blocked = at_active_limit(qi, g) | fixed
        A = np.where(blocked[:, :, None] | blocked[:, None, :], 0.0, A)
        A[:, diagonal, diagonal] *= 1.0 + lam[:, None]
        A[:, diagonal, diagonal] += lam[:, None] * 1e-6 + blocked
        return -np.linalg.solve(A, np.where(blocked, 0.0, g)[..., None])[..., 0]

    def moved(qi: np.ndarray, q_new: np.ndarray, step: np.ndarray) -> np.ndarray:
        return np.max(np.abs(q_new - qi), axis=1)

    fit = damped_least_squares_batched(
        q, linearise, solve, lambda qi, step: np.clip(qi + step, LOWER, UPPER), IK_DAMPING,
        Stopping(options.max_iterations, relative_tolerance=1e-14, absolute_tolerance=1e-20,
                 step_tolerance=options.step_tolerance), step_size=moved)
    return fit.x, fit.converged, fit.iterations


def _best_of(problem: IKProblem, R_pel: np.ndarray, p_pel: np.ndarray, starts: list[np.ndarray],
             prior: np.ndarray, options: IKOptions) -> tuple[np.ndarray, np.ndarray, int]:
    """Solve from several starts at once (one batch) and keep each frame's cheapest solution."""
    k, T = len(starts), len(starts[0])
    tiled = problem.tile(k)
    R, p, prior_k = np.tile(R_pel, (k, 1, 1)), np.tile(p_pel, (k, 1)), np.tile(prior, (k, 1))
    q, converged, iterations = _lm(tiled, R, p, np.concatenate(starts), prior_k, options)
    cost = tiled.cost(q, R, p, prior_k, options.prior_weight)
    pick = np.argmin(cost.reshape(k, T), axis=0) * T + np.arange(T)
    return q[pick], converged[pick], iterations


def joints_to_fit(has_hand: bool, has_grasp: bool) -> np.ndarray:
    """(10,) the joints a fit varies: the wrist's only when the hand orientation or the Grasp
    point is measured (joint centres up to the wrist cannot see them)."""
    free = np.ones(N_JOINTS, dtype=bool)
    if not (has_hand or has_grasp):
        free[list(WRIST_JOINTS)] = False
    return free


def pelvis_arrays(pelvis: Transform | tuple[np.ndarray, np.ndarray], T: int) -> tuple[np.ndarray, np.ndarray]:
    """``T_world_pelvis`` as per-frame rotations (T, 3, 3) and translations (T, 3)."""
    if isinstance(pelvis, Transform):
        return np.broadcast_to(pelvis.rotation, (T, 3, 3)).copy(), np.broadcast_to(pelvis.translation, (T, 3)).copy()
    R, p = (np.asarray(a, dtype=float) for a in pelvis)
    return np.broadcast_to(R, (T, 3, 3)).copy(), np.broadcast_to(p, (T, 3)).copy()


def solve_ik(lengths: SegmentLengths, targets: np.ndarray, pelvis: Transform | tuple[np.ndarray, np.ndarray], *,
             hand: np.ndarray | None = None, free: np.ndarray | None = None,
             options: IKOptions = IKOptions()) -> tuple[np.ndarray, np.ndarray, int]:
    """Postures (T, 10) fitting world landmarks ``targets`` (T, 6, 3; NaN = unobserved).

    ``pelvis``: ``T_world_pelvis``, one Transform or per-frame (rotations (T, 3, 3),
    translations (T, 3)). ``hand``: ``R_world_hand`` (T, 3, 3) to fit too. ``free``: (10,)
    joints to vary (default: all but the wrist when there is neither ``hand`` nor a Grasp
    target); the others stay 0.
    Starts from both closed-form branches, then one pass per ``options.smoothing_passes``
    with the prior at the previous frame's solution. Returns the postures, the per-frame
    convergence flags and the number of iterations (all passes).
    """
    targets = np.asarray(targets, dtype=float)
    T = len(targets)
    observed = np.all(np.isfinite(targets), axis=-1)
    if free is None:
        free = joints_to_fit(hand is not None, bool(observed[:, 5].any()))
    R_pel, p_pel = pelvis_arrays(pelvis, T)
    problem = IKProblem(lengths, np.where(observed[..., None], targets, 0.0), observed.astype(float),
                       None if hand is None else np.asarray(hand, dtype=float), options.hand_weight,
                       np.asarray(free, dtype=bool))
    local = np.einsum("tji,tlj->tli", R_pel, targets - p_pel[:, None, :])
    hand_local = None if hand is None else np.swapaxes(R_pel, -1, -2) @ hand
    starts = [initial_posture(local, lengths, hand_local, branch) for branch in (0, 1)]
    q, converged, iterations = _best_of(problem, R_pel, p_pel, starts, np.zeros_like(starts[0]), options)
    for _ in range(options.smoothing_passes):
        previous = np.concatenate([q[:1], q[:-1]])
        q, converged, n = _best_of(problem, R_pel, p_pel, [q, previous], previous, options)
        iterations += n
    return q, converged, iterations

"""Sensor resetting for the particle filter: a mixture proposal around per-frame inverse kinematics.

At each camera frame a fraction of the particles is drawn around the best of a few
inverse-kinematics hypotheses of the stylus pose and the frame's keypoints
(:func:`graphpose.model.inverse_kinematics.ik_step`, tracked from frame to frame,
:class:`SensorReset`), in the null space of the stylus pose Jacobian, with exact importance
weights for a model in which the posture is, with a small probability per frame, redrawn from
the initial prior; optionally only at the frames whose
keypoints contradict the cloud (:func:`evidence_gap`). Why (sample impoverishment under
occlusion), the model, the proposal, the weights, the gate and the approximations:
docs/particle_filter.md.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from graphpose.model.joints import LOWER, N_JOINTS, UPPER, sample_uniform

IK_STYLUS_WEIGHT = 10.0
"""The stylus pose rows of the inverse kinematics are multiplied by this: the hand's pose is
near-exact, the keypoints are not, so the solution lies (to ~1/10 of a deviation) on the stylus
manifold and the keypoints choose the posture along it."""
IK_DAMPING = 1e-2
"""Levenberg damping of the inverse kinematics' Gauss-Newton step (whitened units)."""
DUPLICATE_DEG = 2.0
"""Hypotheses closer than this (every joint) to a better one are restarted: they add nothing."""
_DUPLICATE_RAD = np.deg2rad(DUPLICATE_DEG)
_PRIOR_MEAN = 0.5 * (LOWER + UPPER)
_PRIOR_PRECISION = 12.0 / (UPPER - LOWER) ** 2
"""The uniform prior over the joint limits, moment-matched: mean and 1 / variance per joint."""


@lru_cache(maxsize=8)
def _below_diagonal(m: int) -> np.ndarray:
    """(m, m) True strictly below the diagonal (``np.tril(ones, -1)``)."""
    mask = np.tril(np.ones((m, m), dtype=bool), -1)
    mask.flags.writeable = False
    return mask


class SensorReset:
    """The reset proposal of one filter: its inverse-kinematics hypotheses and the draws."""

    def __init__(self, rng: np.random.Generator, hypotheses: int, iterations: int, widening: float,
                 inflation: float, free: np.ndarray | None = None):
        self.rng, self.iterations, self.widening = rng, iterations, widening
        self.free = np.arange(N_JOINTS) if free is None else np.asarray(free)
        """The joints a draw sets (camera alone: those a keypoint observes); the others keep the
        particle's value."""
        self.scales = np.array([IK_STYLUS_WEIGHT, inflation, IK_DAMPING])
        self.q = sample_uniform(rng, hypotheses)
        """(M, 10) the hypotheses, refined at every camera frame."""
        self.cost = np.full(hypotheses, np.inf)
        self.best: np.ndarray | None = None
        """The best hypothesis of the latest frame."""

    def refine(self, anchor: np.ndarray, step) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``iterations`` Gauss-Newton steps of every hypothesis (the first restarted from
        ``anchor``, the filter's estimate); returns the best one after its steps (best by the
        cost before the last step, where the Jacobians returned were evaluated: the proposal only
        needs a centre and a precision, not an exact optimum). ``step(q, scales)`` is this
        frame's :func:`graphpose.model.inverse_kinematics.ik_step` (numpy or compiled). None when
        no hypothesis has a finite cost and Jacobians (the frame then gets no reset)."""
        self.q[0] = anchor
        q = self.q
        for _ in range(self.iterations):
            q_next, cost, J_pose, J_k = step(q, self.scales)
            q = q_next
        cost = np.where(np.isfinite(cost), cost, np.inf)
        order = np.argsort(cost, kind="stable")
        self.q, self.cost = q[order], cost[order]
        best = self.best = self.q[0].copy()
        J_pose, J_k = J_pose[order[0]], J_k[order[0]]
        usable = np.isfinite(self.cost[0]) and np.isfinite(J_pose).all() and np.isfinite(J_k).all() \
            and np.isfinite(best).all()
        # restart the duplicates of better hypotheses and the worst one (exploration)
        close = (np.abs(self.q[:, None, :] - self.q[None, :, :]) < _DUPLICATE_RAD).all(axis=2)
        restart = (close & _below_diagonal(len(close))).any(axis=1)
        restart[-1] = True
        restart[0] = False
        restart |= ~np.isfinite(self.q).all(axis=1)
        if restart.any():
            self.q[restart] = sample_uniform(self.rng, int(restart.sum()))
            self.cost[restart] = np.inf
        return (best, J_pose, J_k) if usable else None

    def draw(self, centre: np.ndarray, J_pose: np.ndarray, J_k: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``n`` postures (n, 10) from ``g`` around ``centre`` in the null space of ``J_pose``,
        and their ``log r(z) - log g(z)`` (n,). Camera alone (``J_pose`` of no rows) the plane is
        that of the :attr:`free` joints: ``r`` is the prior of those, the others stay ``centre``'s."""
        if len(J_pose) == 0:
            B = np.eye(N_JOINTS)[:, self.free]
        else:
            B = np.linalg.svd(J_pose)[2][6:].T                   # (10, 4) orthonormal null-space basis
        prior = (B.T * _PRIOR_PRECISION) @ B                       # r's precision in the plane
        prior_mean = np.linalg.solve(prior, B.T @ (_PRIOR_PRECISION * (_PRIOR_MEAN - centre)))
        JB = J_k @ B / self.scales[1]
        precision = (JB.T @ JB + prior) / self.widening**2        # g's
        L = np.linalg.cholesky(precision)
        e = self.rng.standard_normal((B.shape[1], n))
        z = np.linalg.solve(L.T, e).T                              # z ~ N(0, precision^-1)
        log_g = np.log(L.diagonal()).sum() - 0.5 * (e * e).sum(axis=0)
        L_r = np.linalg.cholesky(prior)
        d = (z - prior_mean) @ L_r
        log_r = np.log(L_r.diagonal()).sum() - 0.5 * (d * d).sum(axis=1)   # (the 2 pi terms cancel)
        q = centre + z @ B.T
        inside = ((q >= LOWER) & (q <= UPPER)).all(axis=1)       # r, the uniform prior, is 0 outside
        return q.clip(LOWER, UPPER), np.where(inside, log_r - log_g, -np.inf)


def evidence_gap(log_w: np.ndarray, log_likelihood: np.ndarray, log_likelihood_centre: float) -> float:
    """The reset gate's statistic, nats: how much better the frame's best inverse-kinematics
    hypothesis explains the keypoints than the predicted cloud does.

    ``log_likelihood_centre`` is the filter's (inflated) keypoint log-likelihood of the frame at
    the best hypothesis, ``log_likelihood`` (N,) that of each predicted particle and ``log_w``
    (N,) their log-weights before the frame: the statistic is ``log L(q*) - log sum_i w_i L_i``,
    the hypothesis' likelihood against the cloud's predictive likelihood of the frame (the
    evidence its update computes), -inf when the hypothesis' is not finite, +inf when no
    particle's is. Why it gates soundly: docs/particle_filter.md.
    """
    if not np.isfinite(log_likelihood_centre):
        return -np.inf
    a = log_w + log_likelihood
    top, w_top = np.max(a), np.max(log_w)
    if not (np.isfinite(top) and np.isfinite(w_top)):       # rare: a NaN or no finite term
        finite = np.isfinite(a)
        if not np.any(finite):
            return np.inf
        top = np.max(a[finite])
        a = np.where(finite, a, -np.inf)
        log_w = np.where(np.isfinite(log_w), log_w, -np.inf)
        w_top = np.max(log_w)
    log_evidence = top + np.log(np.sum(np.exp(a - top)))    # (exp(-inf) = 0: a particle with no weight)
    log_total = w_top + np.log(np.sum(np.exp(log_w - w_top)))
    return float(log_likelihood_centre - (log_evidence - log_total))

"""Damped Gauss-Newton steps of the arm's inverse kinematics, batched over postures.

:func:`manifold_step` moves postures and joint rates onto a measured stylus pose and twist by
the smallest corrections (the particle filter's manifold proposal); :func:`ik_step` fits a
posture to the stylus pose and the keypoints (its sensor resetting). Both are a fixed number of
steps without an acceptance test at their callers; their traced twins, for compiled C, are in
:mod:`graphpose.model.traced`.
"""

from __future__ import annotations

import numpy as np

from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.kinematics import forward_kinematics
from graphpose.model.least_squares import gauss_newton_step, minimum_norm_step
from graphpose.model.observations import StylusMeasurement, keypoint_residual, stylus_residual
from graphpose.model.problem import Problem

DAMPING = 1e-6
"""Levenberg damping of :func:`manifold_step`'s minimum-norm steps (whitened units)."""
_POSE_ROWS = np.eye(6, 12)
"""Embeds the 6 pose rows of the stylus residual into its 12."""


def manifold_step(problem: Problem, q: np.ndarray, qdot: np.ndarray,
                  measurement: StylusMeasurement) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One Gauss-Newton step of postures ``q`` (n, 10) onto the measured stylus pose (the
    minimum-norm correction, clipped to the limits) and of their rates ``qdot`` (n, 10) onto the
    measured twist: the new postures, the new rates and the sum of squares (n,) of the whitened
    residual left, to first order."""
    kin = forward_kinematics(problem.body, q, jacobians=True)
    r = stylus_residual(problem.require_stylus(), kin, qdot, measurement, jacobians=True, twist_jacobian=False)
    d_q, d_qdot = r.jacobians()
    q_new = np.clip(q - minimum_norm_step(d_q[:, :6], r.value[:, :6], DAMPING), LOWER, UPPER)
    dqdot = -minimum_norm_step(d_qdot[:, 6:], r.value[:, 6:], DAMPING)
    left = r.value + np.einsum("nij,nj->ni", d_q[:, :6], q_new - q) @ _POSE_ROWS \
        + np.einsum("nij,nj->ni", d_qdot, dqdot)
    return q_new, qdot + dqdot, np.sum(left * left, axis=1)


def ik_step(problem: Problem, q: np.ndarray, measurement: StylusMeasurement | None, pixels: np.ndarray,
            confidence: np.ndarray, scales: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One damped Gauss-Newton step of the inverse kinematics for postures ``q`` (M, 10).

    The residual: the whitened stylus pose (6 rows) times ``scales[0]`` and the whitened
    keypoint residuals (2K rows) divided by ``scales[1]``; damping ``scales[2]``. Returns the new
    postures (clipped to the limits), the sum of squares at ``q`` (M,), and at ``q`` the whitened
    stylus pose Jacobian (M, 6, 10) and keypoint Jacobian (M, 2K, 10), neither scaled. Camera
    alone (``measurement`` None) the keypoint rows only, and a pose Jacobian of no rows (M, 0, 10).
    """
    kin = forward_kinematics(problem.body, q, jacobians=True)
    rk = keypoint_residual(problem.require_keypoints(), kin, pixels, confidence, jacobians=True)
    M = len(q)
    J_k = rk.jacobian().reshape(M, -1, N_JOINTS)
    if measurement is None:         # camera alone: no stylus rows (an empty pose Jacobian)
        J_pose, r_pose = np.zeros((M, 0, N_JOINTS)), np.zeros((M, 0))
    else:
        rs = stylus_residual(problem.require_stylus(), kin, np.zeros_like(q), measurement, jacobians=True,
                             twist_jacobian=False)
        J_pose, r_pose = rs.jacobians()[0][:, :6], rs.value[:, :6]
    J = np.concatenate([scales[0] * J_pose, J_k / scales[1]], axis=1)
    r = np.concatenate([scales[0] * r_pose, rk.value.reshape(M, -1) / scales[1]], axis=1)
    return np.clip(q - gauss_newton_step(J, r, scales[2]), LOWER, UPPER), np.sum(r * r, axis=1), J_pose, J_k

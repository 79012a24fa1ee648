"""Human-like posture trajectories: the hand follows the task, the subject's style resolves the rest.

The stylus position fixes 3 of the 10 degrees of freedom. The others follow the subject's
preferred posture, which drifts slowly (trunk lean, bend and twist, the arm's swivel) and
turns the hand as the task asks (forearm and wrist): at every instant the posture is the one
closest to the preference, in a metric that makes the trunk ``trunk_stiffness`` times stiffer
than the arm, among those that put the stylus on its target (weighted least-norm inverse
kinematics with a null-space preference; Whitney 1969, Liegeois 1977). This is deliberately
*not* the estimators' prior (a constant-velocity random walk inside the box limits), so a
benchmark on it does not test an estimator against itself.

The inverse kinematics runs for all instants at once (batched Gauss-Newton from the
preference), so it costs a few array calls per iteration, not a loop over time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphpose.model.joints import JOINTS, LOWER, N_JOINTS, UPPER, joint_by_name
from graphpose.model.kinematics import BodyModel, forward_kinematics
from graphpose.sim.subjects import SimulatedSubject
from graphpose.sim.tasks import HAND_JOINTS, Task, hand_trajectory, smooth_noise

LIMIT_MARGIN = np.deg2rad(3.0)
"""Simulated postures stay this far inside the joint limits."""
_DAMPING = 1e-6
"""Levenberg damping of the position correction, m^2."""

# The arm's working posture for stylus work at a desk (deg); the trunk and the swivel come from
# the subject's style.
ARM_WORKING_POSTURE_DEG = {"shoulder_flexion": 35.0, "elbow_flexion": 95.0, "forearm_pronation": 35.0,
                           "wrist_flexion": 5.0, "wrist_deviation": 0.0}
_TRUNK = [joint_by_name(n).index for n in ("torso_flexion", "torso_lateral_bending", "torso_axial_rotation")]
_STYLE_JOINTS = ("torso_flexion", "torso_lateral_bending", "torso_axial_rotation", "shoulder_abduction",
                 "shoulder_rotation")


@dataclass(frozen=True, eq=False)
class Motion:
    """A simulated posture trajectory."""

    t: np.ndarray
    """(T,) s."""
    q: np.ndarray
    """(T, 10) rad."""
    qdot: np.ndarray
    """(T, 10) rad/s."""
    hand_error: np.ndarray
    """(T,) distance between the reached and the target stylus position, m (inverse-kinematics residual)."""


def preferred_posture(subject: SimulatedSubject) -> np.ndarray:
    """The subject's working posture (rad), before drift."""
    style = subject.style
    degrees = dict(ARM_WORKING_POSTURE_DEG)
    for name in _STYLE_JOINTS:
        degrees[name] = getattr(style, f"{name}_deg")
    return np.deg2rad([degrees.get(j.name, 0.0) for j in JOINTS])


def drifting_preference(subject: SimulatedSubject, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(T, 10) preferred posture over time: the working posture plus the style's slow drift on
    the trunk and the swivel."""
    q_pref = np.broadcast_to(preferred_posture(subject), (len(t), N_JOINTS)).copy()
    drift = smooth_noise(rng, t, len(_STYLE_JOINTS), np.deg2rad(subject.style.drift_deg), subject.style.drift_time_s)
    for k, name in enumerate(_STYLE_JOINTS):
        q_pref[:, joint_by_name(name).index] += drift[:, k]
    return np.clip(q_pref, LOWER + LIMIT_MARGIN, UPPER - LIMIT_MARGIN)


def _weights(subject: SimulatedSubject) -> np.ndarray:
    w = np.ones(N_JOINTS)
    w[_TRUNK] = subject.style.trunk_stiffness
    return w


def follow(body: BodyModel, targets: np.ndarray, q_pref: np.ndarray, weights: np.ndarray,
           iterations: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Postures (T, 10) that put the stylus point on ``targets`` (T, 3) and are otherwise
    closest to ``q_pref`` in the metric ``diag(weights)``.

    Batched damped Gauss-Newton: each step is the move toward the preference plus the smallest
    weighted correction of the remaining position error, ``d + W^-1 J^T (J W^-1 J^T + l I)^-1
    (e - J d)``. Returns the postures and the remaining position error (m).
    """
    q = q_pref.copy()
    W_inv = 1.0 / weights
    lower, upper = LOWER + LIMIT_MARGIN, UPPER - LIMIT_MARGIN
    for _ in range(iterations):
        kin = forward_kinematics(body, q, jacobians=True)
        assert kin.stylus_jacobian is not None                             # asked for above
        J = kin.stylus_jacobian[:, :3, :]                                  # (T, 3, 10)
        d = 0.5 * (q_pref - q)
        JW = J * W_inv
        A = JW @ np.swapaxes(J, -1, -2) + _DAMPING * np.eye(3)
        rhs = targets - kin.stylus_position - np.einsum("tij,tj->ti", J, d)
        step = d + np.einsum("tji,tj->ti", JW, np.linalg.solve(A, rhs[..., None])[..., 0])
        q = np.clip(q + np.clip(step, -0.3, 0.3), lower, upper)
    return q, np.linalg.norm(targets - forward_kinematics(body, q).stylus_position, axis=-1)


def simulate_motion(body: BodyModel, subject: SimulatedSubject, task: Task, t: np.ndarray,
                    rng: np.random.Generator) -> Motion:
    """The subject doing ``task`` at times ``t`` (s, increasing; need not be uniform)."""
    q_pref = drifting_preference(subject, t, rng)
    p0 = forward_kinematics(body, preferred_posture(subject)).stylus_position
    targets, turn = hand_trajectory(task, t, p0, rng)
    for k, name in enumerate(HAND_JOINTS):
        q_pref[:, joint_by_name(name).index] += turn[:, k]
    q_pref = np.clip(q_pref, LOWER + LIMIT_MARGIN, UPPER - LIMIT_MARGIN)
    q, hand_error = follow(body, targets, q_pref, _weights(subject))
    qdot = np.gradient(q, t, axis=0)
    return Motion(t, q, qdot, hand_error)

"""The closed-form start of the inverse kinematics: a posture from the landmark directions."""

from __future__ import annotations

import numpy as np

from graphpose.model.geometry import rotation_about, skew
from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.kinematics import SegmentLengths


def unit(v: np.ndarray) -> np.ndarray:
    """Vectors (..., 3) scaled to unit length (NaN for a zero or NaN vector)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n


def euler_angles(R: np.ndarray, axes: str) -> np.ndarray:
    """Angles (..., 3) of ``R = R_i(a) R_j(b) R_k(c)`` for a Tait-Bryan sequence such as ``"zxy"``,
    with ``b`` in [-pi/2, pi/2]."""
    i, j, k = ("xyz".index(a) for a in axes)
    eps = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    b = np.arcsin(np.clip(eps * R[..., i, k], -1.0, 1.0))
    a = np.arctan2(-eps * R[..., j, k], R[..., k, k])
    c = np.arctan2(-eps * R[..., i, j], R[..., i, i])
    return np.stack([a, b, c], axis=-1)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotations (..., 3, 3) taking unit vectors ``a`` to ``b`` (not antiparallel)."""
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)[..., None, None]
    K = skew(v)
    return np.eye(3) + K + (K @ K) / np.maximum(1.0 + c, 1e-9)


def initial_posture(targets: np.ndarray, lengths: SegmentLengths, hand: np.ndarray | None = None,
                    branch: int = 0) -> np.ndarray:
    """A closed-form posture (T, 10), rad, from landmarks (T, 6, 3) in the *pelvis* frame.

    Trunk from the MidHip-Neck direction and the Neck-RShoulder line (or, without a Neck, the
    smallest rotation bringing the model's shoulder onto the measured one); shoulder
    abduction and flexion from the upper-arm direction, humeral rotation and elbow flexion from
    the forearm direction; the wrist from ``hand`` (``R_pelvis_hand``, (T, 3, 3)) when given.
    ``branch`` 0 takes the shoulder flexion within +-90 deg, 1 the same upper-arm direction
    with flexion beyond 90 deg and abduction turned by 180 deg. Each joint group is clipped
    into its limits before the next is solved; missing landmarks give zeros.
    """
    P = np.asarray(targets, dtype=float)
    T = len(P)
    N, S, E, W = P[:, 1], P[:, 2], P[:, 3], P[:, 4]
    q = np.zeros((T, N_JOINTS))
    with np.errstate(invalid="ignore"):
        y_t = unit(N)
        lateral = S - N
        z_t = unit(lateral - np.sum(lateral * y_t, -1, keepdims=True) * y_t)
        R_t = np.stack([np.cross(y_t, z_t), y_t, z_t], axis=-1)
        a = np.array([0.0, lengths.torso, lengths.shoulder])
        R_between = _rotation_between(np.broadcast_to(a / np.linalg.norm(a), S.shape), unit(S))
        use_neck = np.all(np.isfinite(R_t), axis=(-1, -2))
        use_shoulder = ~use_neck & np.all(np.isfinite(R_between), axis=(-1, -2))
        R_t = np.where(use_neck[:, None, None], R_t,
                       np.where(use_shoulder[:, None, None], R_between, np.eye(3)))
        R_t = np.nan_to_num(R_t)
        torso = euler_angles(R_t, "zxy")                 # Rz(-q1) Rx(q2) Ry(-q3)
        q[:, 0], q[:, 1], q[:, 2] = -torso[:, 0], torso[:, 1], -torso[:, 2]
        # Each next joint is solved in the frame the clipped (reachable) previous ones give.
        q[:, :3] = np.clip(np.nan_to_num(q[:, :3]), LOWER[:3], UPPER[:3])
        R_t = rotation_about("z", -q[:, 0]) @ rotation_about("x", q[:, 1]) @ rotation_about("y", -q[:, 2])
        # upper arm: -(R_t^T d_u) = Rx(-q4) Rz(q5) e_y
        v = -np.einsum("tji,tj->ti", R_t, unit(E - S))
        q[:, 4] = np.arcsin(np.clip(-v[:, 0], -1.0, 1.0))
        q[:, 3] = np.arctan2(-v[:, 2], v[:, 1])
        if branch == 1:  # the same direction with flexion beyond 90 deg
            q[:, 4] = np.pi - q[:, 4]
            q[:, 3] = np.angle(np.exp(1j * (q[:, 3] + np.pi)))
        q[:, 3:5] = np.clip(np.nan_to_num(q[:, 3:5]), LOWER[3:5], UPPER[3:5])
        R_h = R_t @ rotation_about("x", -q[:, 3]) @ rotation_about("z", q[:, 4])
        # forearm: R_h^T d_f = (cos q6 sin q7, -cos q7, -sin q6 sin q7)
        d = np.einsum("tji,tj->ti", R_h, unit(W - E))
        q[:, 6] = np.arccos(np.clip(-d[:, 1], -1.0, 1.0))
        bent = np.sin(q[:, 6]) > 0.05
        q[:, 5] = np.where(bent, np.arctan2(-d[:, 2], d[:, 0]), 0.0)
        q[:, 5:7] = np.clip(np.nan_to_num(q[:, 5:7]), LOWER[5:7], UPPER[5:7])
        if hand is not None:
            R_f = R_h @ rotation_about("y", q[:, 5]) @ rotation_about("z", q[:, 6])
            wrist = euler_angles(np.swapaxes(R_f, -1, -2) @ hand, "yxz")  # Ry(q8) Rx(q9) Rz(q10)
            q[:, 7:10] = wrist
    q = np.nan_to_num(q)
    return np.clip(q, LOWER, UPPER)

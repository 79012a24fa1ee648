"""Which joints the camera's keypoints inform, from the chain's structure and its Jacobian."""

from __future__ import annotations

import numpy as np

from graphpose.model.joints import N_JOINTS, sample_uniform
from graphpose.model.kinematics import forward_kinematics, frames_numpy
from graphpose.model.problem import Problem


def unseen_joints(problem: Problem) -> np.ndarray:
    """(10,) the joints no sensor of ``problem`` observes: camera alone, those that move no
    keypoint at any posture (no keypoint beyond the wrist; pronation turns the forearm about
    the segment that ends at the wrist's keypoint), found from the keypoints' Jacobian."""
    if problem.uses_stylus or not problem.uses_keypoints:
        return np.zeros(N_JOINTS, dtype=bool)
    postures = sample_uniform(np.random.default_rng(0), 4)
    J = forward_kinematics(problem.body, postures, jacobians=True).landmark_jacobian
    assert J is not None
    moved = np.abs(J[:, list(problem.require_keypoints().landmark_indices)]).max(axis=(0, 1, 2))
    return moved < 1e-9


def nearest_keypoints(problem: Problem) -> list[np.ndarray | None]:
    """Per joint, the indices of the sensor's keypoints nearest down the chain among those the
    joint moves (None for a joint that moves none)."""
    frames, _ = frames_numpy(problem.body, np.zeros(N_JOINTS))
    moves = np.array([frames.upstream[i] for i in problem.require_keypoints().landmark_indices])  # joints moving each
    nearest: list[np.ndarray | None] = []
    for j in range(N_JOINTS):
        downstream = moves[moves > j]
        nearest.append(np.flatnonzero(moves == downstream.min()) if downstream.size else None)
    return nearest

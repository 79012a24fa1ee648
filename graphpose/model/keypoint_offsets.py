"""The detector's constant keypoint offsets in the keypoint measurement model.

A detector's keypoint is not the joint centre: each keypoint of a session sits off it by an
offset that stays (:mod:`graphpose.sim.detector_noise` models it). The ten offsets ``b``
(keypoint ``j // 2``, image axis ``j % 2``, metres at the subject) enter a detection of keypoint
k as its landmark's projection plus ``b_k fx / depth`` pixels, the depth at the current
estimate: :func:`corrected` moves the detections by minus that, :func:`offset_derivatives` is a
keypoint row's derivative with respect to its own offset. Every backend that estimates or
considers the offsets uses these definitions.

While the offsets are free the backends loosen the motion prior (:func:`loosened`): the
white-noise-on-acceleration prior lives in joint space, so given the stylus's path it also
prefers some arm and torso configurations, and with the offsets free it moved the posture there
and let the offsets absorb the keypoints' disagreement. Only the offsets of keypoints seen in
most frames are estimated (:func:`well_seen`); a keypoint hidden most of the session says too
little of its own.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from graphpose.model.joints import N_JOINTS
from graphpose.model.kinematics import landmark_positions
from graphpose.model.problem import Problem
from graphpose.model.smoothing import SmoothingProblem, interpolate


def camera_depth(sensor, landmarks: np.ndarray) -> np.ndarray:
    """(..., K) the camera depth of the keypoint sensor's landmarks (..., L, 3), floored at 0.1 m."""
    in_camera = sensor.camera.require_extrinsics().apply(landmarks[..., list(sensor.landmark_indices), :])
    return np.maximum(in_camera[..., 2], 0.1)


def _detections(sp: SmoothingProblem) -> tuple[np.ndarray, np.ndarray]:
    """``(pixels, confidence)`` of ``sp``'s camera frames (a clear error when it has none)."""
    if sp.pixels is None or sp.confidence is None:
        raise ValueError("keypoint offsets: this smoothing problem has no camera frames")
    return sp.pixels, sp.confidence


def pixels_per_metre(sp: SmoothingProblem, X: np.ndarray) -> np.ndarray:
    """(C, K) the offsets' scale to pixels: pixels per metre across the line of sight at each
    camera frame's predicted landmarks, at the knot states ``X``."""
    if sp.camera_attachment is None:
        raise ValueError("keypoint offsets: this smoothing problem has no camera frames")
    landmarks = landmark_positions(sp.problem.body, interpolate(X, sp.camera_attachment)[:, :N_JOINTS])
    return sp.problem.require_keypoints().camera.fx / camera_depth(sp.problem.require_keypoints(), landmarks)


def offset_derivatives(sp: SmoothingProblem, pixels_per_metre: np.ndarray, sqrt_weight: np.ndarray) -> np.ndarray:
    """(C, K) each camera row's derivative with respect to its own keypoint's offset (both image
    axes alike): the detection's weight over the deviation (the row per pixel), times the IRLS
    weight's square root ``sqrt_weight`` (C, K), times ``pixels_per_metre`` (C, K)."""
    sensor = sp.problem.require_keypoints()
    weight = sensor.weights(*_detections(sp))
    return weight / np.asarray(sensor.std_px, dtype=float) * sqrt_weight * pixels_per_metre


def corrected(sp: SmoothingProblem, X: np.ndarray | None, b: np.ndarray,
              scale: np.ndarray | None = None) -> SmoothingProblem:
    """``sp`` with its detections moved by minus the offsets ``b`` (2 K,) m, at ``X``'s depths
    (``scale``: their :func:`pixels_per_metre` there, when already computed; ``X`` is then not read)."""
    if scale is None:
        if X is None:
            raise ValueError("corrected: give the knot states X or their pixels_per_metre scale")
        scale = pixels_per_metre(sp, X)
    return replace(sp, pixels=_detections(sp)[0] - np.asarray(b, dtype=float).reshape(-1, 2)[None] * scale[..., None])


def loosened(sp: SmoothingProblem, scale: float) -> SmoothingProblem:
    """``sp`` with its motion prior's spectral density multiplied by ``scale``."""
    return sp if scale == 1.0 else replace(sp, problem=loosened_problem(sp.problem, scale))


def loosened_problem(problem: Problem, scale: float) -> Problem:
    """``problem`` with its motion prior's spectral density multiplied by ``scale``."""
    if scale == 1.0:
        return problem
    psd = tuple(float(v) for v in scale * np.asarray(problem.motion.acceleration_psd))
    return replace(problem, motion=replace(problem.motion, acceleration_psd=psd))


def well_seen(sp: SmoothingProblem, min_fraction: float) -> np.ndarray:
    """(2 K,) whether each offset's keypoint is detected (weight > 0: present, above the
    confidence threshold) in at least ``min_fraction`` of the camera frames."""
    weights = sp.problem.require_keypoints().weights(*_detections(sp))                 # (C, K)
    return np.repeat(np.mean(weights > 0, axis=0) >= min_fraction, 2)

"""OpenPose-like 2D detections of known 3D keypoints: noise, confidence, misses, swaps, occlusion.

Levels come from real OpenPose, not chosen to flatter an estimator. On the Pose2Sim demo
(BODY_25B, 1088x1920, f = 1681 px, subject about 3 m away; triangulated 3D from 4 cameras
projected into cam01, graphpose's own measurement of the files in tests/data) the right-arm
keypoints miss their 3D position by a median 7.4-9.5 px and a 90th percentile 13-25 px, i.e.
13-17 mm and 24-43 mm at the subject; the errors have a constant part (OpenPose's keypoint is
not the joint centre) and a frame-to-frame part, and confidence falls as the error grows
(correlation -0.1 to -0.55). The model below works in metres at the keypoint, so pixels scale
with focal length and distance:

- per session and keypoint, a constant offset, 9 mm per image axis (s.d.);
- per frame, jitter of 10 mm per image axis, half of it white, half varying over 0.2 s;
- 4 % outliers displaced by 45 mm per axis; 1 % misses; 0.5 % of frames with the left and right
  arms swapped (OpenPose's left/right confusion);
- confidence about 0.68 +- 0.06, lowered by the outlier displacement.

Together: a median of 12-18 mm and a 90th percentile of 24-30 mm at the five observed
keypoints (tests/test_simulate.py measures it), as on the real data. Occlusion (the paper's
synthetic occlusion: the robot in front of the arm) hides keypoints inside an image region:
half go missing, the rest are displaced by OpenPose's guess (50 mm, slowly varying) with a
confidence of 0.05-0.3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphpose.model.camera import Camera
from graphpose.model.keypoints import BODY_25
from graphpose.sim.tasks import smooth_noise

_LEFT_RIGHT = [(BODY_25.names.index("R" + n), BODY_25.names.index("L" + n))
               for n in ("Shoulder", "Elbow", "Wrist", "Hip", "Knee", "Ankle", "Eye", "Ear", "BigToe", "SmallToe",
                         "Heel")]


@dataclass(frozen=True)
class OpenPoseNoise:
    """How OpenPose's detections deviate from the true keypoints (defaults: measured, see module)."""

    bias_m: float = 0.009
    """Constant offset per session and keypoint, s.d. per image axis, m."""
    jitter_m: float = 0.010
    """Frame-to-frame error, s.d. per image axis, m."""
    jitter_time_s: float = 0.2
    """Time scale of the slowly varying half of the jitter."""
    outlier_rate: float = 0.04
    outlier_m: float = 0.045
    miss_rate: float = 0.01
    swap_rate: float = 0.005
    """Fraction of frames whose left and right keypoints are exchanged."""
    confidence_mean: float = 0.68
    confidence_sd: float = 0.06

    def scaled(self, factor: float) -> OpenPoseNoise:
        """The same model with every displacement multiplied by ``factor``."""
        if not factor >= 0:
            raise ValueError(f"noise scale must be non-negative, got {factor}")
        return OpenPoseNoise(self.bias_m * factor, self.jitter_m * factor, self.jitter_time_s,
                             self.outlier_rate, self.outlier_m * factor, self.miss_rate, self.swap_rate,
                             self.confidence_mean, self.confidence_sd)


@dataclass(frozen=True)
class Occluder:
    """An image region (convex polygon, px) behind which keypoints are hidden."""

    polygon: np.ndarray
    """(V, 2) vertices in order."""
    miss_fraction: float = 0.5
    displacement_m: float = 0.05

    def contains(self, uv: np.ndarray) -> np.ndarray:
        """(...,) whether pixels (..., 2) lie inside the polygon."""
        P = self.polygon
        edges = np.roll(P, -1, axis=0) - P
        rel = uv[..., None, :] - P
        cross = edges[:, 0] * rel[..., 1] - edges[:, 1] * rel[..., 0]
        return np.all(cross >= 0, axis=-1) | np.all(cross <= 0, axis=-1)


def occluder_in_front_of(camera: Camera, points: np.ndarray, size: tuple[float, float] = (0.18, 0.14),
                         toward_camera: float = 0.2) -> Occluder:
    """A box-shaped occluder (``size`` wide x high, m) placed on the line of sight between the
    camera and the mean of ``points`` (T, K, 3), ``toward_camera`` of the way to the camera;
    returned as its image outline."""
    centre = points.reshape(-1, 3).mean(axis=0)
    T_world_camera = camera.require_extrinsics().inverse()
    centre = centre + toward_camera * (T_world_camera.translation - centre)
    right, down = T_world_camera.rotation[:, 0], T_world_camera.rotation[:, 1]
    w, h = size[0] / 2.0, size[1] / 2.0
    corners = np.array([centre + a * w * right + b * h * down for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    uv, _ = camera.project(corners)
    return Occluder(uv)


def detect(camera: Camera, points: np.ndarray, t: np.ndarray, rng: np.random.Generator,
           noise: OpenPoseNoise, occluder: Occluder | None = None) -> tuple[np.ndarray, np.ndarray]:
    """OpenPose-like BODY_25 detections of true keypoints ``points`` (T, 25, 3) at times ``t``.

    Returns (T, 25, 3) rows ``[u, v, confidence]`` (0, 0, 0 for a keypoint not detected, as
    OpenPose writes it) and the (T, 25) occlusion mask.
    """
    T, K, _ = points.shape
    depth = camera.require_extrinsics().apply(points)[..., 2]
    metres_to_px = camera.fx / np.maximum(depth, 0.1)                         # (T, K)
    bias = rng.normal(0.0, noise.bias_m, size=(1, K, 2))
    jitter = _jitter(rng, t, K, noise.jitter_m, noise.jitter_time_s)
    outlier = rng.random((T, K)) < noise.outlier_rate
    jump = np.where(outlier[..., None], rng.normal(0.0, noise.outlier_m, size=(T, K, 2)), 0.0)
    error_m = bias + jitter + jump
    uv, in_front = camera.project(points)
    confidence = np.clip(rng.normal(noise.confidence_mean, noise.confidence_sd, size=(T, K))
                         - 2.5 * np.linalg.norm(jump, axis=-1), 0.05, 0.95)
    occluded = np.zeros((T, K), dtype=bool)
    missing = (rng.random((T, K)) < noise.miss_rate) | ~in_front
    if occluder is not None:
        occluded = occluder.contains(uv)
        hidden = occluded & (rng.random((T, K)) < occluder.miss_fraction)
        guess = smooth_noise(rng, t, 2 * K, occluder.displacement_m, 0.5).reshape(T, K, 2)
        error_m = np.where((occluded & ~hidden)[..., None], guess, error_m)
        confidence = np.where(occluded, rng.uniform(0.05, 0.3, size=(T, K)), confidence)
        missing |= hidden
    detected = uv + error_m * metres_to_px[..., None]
    swap = rng.random(T) < noise.swap_rate
    for r, left in _LEFT_RIGHT:
        detected[swap, r], detected[swap, left] = detected[swap, left].copy(), detected[swap, r].copy()
        confidence[swap, r], confidence[swap, left] = confidence[swap, left].copy(), confidence[swap, r].copy()
    if camera.image_size is not None:
        w, h = camera.image_size
        missing |= (detected[..., 0] < 0) | (detected[..., 0] >= w) | (detected[..., 1] < 0) | (detected[..., 1] >= h)
    out = np.concatenate([detected, confidence[..., None]], axis=-1)
    out[missing] = 0.0
    return out, occluded


def _jitter(rng: np.random.Generator, t: np.ndarray, K: int, sd: float, time_scale: float) -> np.ndarray:
    """(T, K, 2) noise of s.d. ``sd``: half of its variance white, half varying over ``time_scale``."""
    white = rng.standard_normal((len(t), K, 2))
    slow = smooth_noise(rng, t, 2 * K, 1.0, time_scale).reshape(len(t), K, 2)
    return sd * np.sqrt(0.5) * (white + slow)

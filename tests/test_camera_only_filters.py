"""The particle filter and the fixed-lag smoother camera alone, on the bundled real Pose2Sim files.

Without a stylus the filter's only data-driven proposal is sensor resetting from the keypoints'
inverse kinematics, and the joints no keypoint moves keep their prior spread through resampling:
- each of pf and fixed-lag reprojects the right arm's keypoints onto the detections within twice
  the detector's own noise there (the bundled TRC projected onto the detections);
- the filter reports the unseen forearm pronation and wrist as unknown, not to a degree.
"""

from __future__ import annotations

import numpy as np
import pytest

import graphpose as gp
from graphpose.calibrate.chair import with_estimated_chair
from graphpose.model.joints import N_JOINTS
from graphpose.model.kinematics import LANDMARKS, forward_kinematics
from graphpose.model.observability import unseen_joints
from graphpose.model.problem import problem_for_session

DETECTOR_NOISE_PX = {"RShoulder": 10.0, "RElbow": 7.0, "RWrist": 8.0}
"""The bundled TRC's median reprojection onto these detections, px, rounded."""
UNSEEN = [7, 8, 9]      # forearm pronation, wrist flexion and deviation: no keypoint moves with them



def _median_reprojection_px(session, estimate) -> dict[str, float]:
    chaired, _ = with_estimated_chair(session, "camera", 10.0)      # the chair the estimate used
    landmarks = forward_kinematics(chaired.body, estimate.q).landmarks
    out = {}
    for name in DETECTOR_NOISE_PX:
        pixels, _ = chaired.camera.project(landmarks[:, LANDMARKS.index(name)])
        detected = chaired.keypoints.pixels[:, chaired.keypoints.landmarks.index(name)]
        out[name] = float(np.nanmedian(np.linalg.norm(pixels - detected, axis=1)))
    return out


def test_the_unseen_joints_are_those_no_keypoint_moves(real_camera_session):
    camera = problem_for_session(with_estimated_chair(real_camera_session, "camera", 10.0)[0], "camera")
    assert np.flatnonzero(unseen_joints(camera)).tolist() == UNSEEN


@pytest.mark.parametrize("backend", ["pf", "fixed-lag"])
def test_camera_only_filters_reproject_within_the_detectors_noise(real_camera_session, backend):
    session = real_camera_session
    estimate = gp.estimate(session, backend=backend, sensors="camera")
    assert estimate.q.shape == (len(session.keypoints.t), N_JOINTS) and np.all(np.isfinite(estimate.q))
    errors = _median_reprojection_px(session, estimate)
    for name, noise in DETECTOR_NOISE_PX.items():
        assert errors[name] < 2.0 * noise, (backend, errors)


def test_the_camera_only_filter_reports_the_unseen_wrist_as_unknown(real_camera_session):
    estimate = gp.estimate(real_camera_session, backend="pf", sensors="camera")
    assert estimate.q_std is not None
    assert np.all(np.median(estimate.q_std[:, UNSEEN], axis=0) > np.radians(10.0))
    assert np.median(estimate.q_std[:, [7, 8]]) > np.radians(30.0)
    assert estimate.diagnostics["resets"] == len(real_camera_session.keypoints.t)

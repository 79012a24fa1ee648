"""Real OpenPose against real triangulated 3D: the Pose2Sim demo through graphpose's own readers.

The issue's check: with its real camera (cam01_opencv.yml) the Pose2Sim folder's triangulated
3D keypoints (the .trc file) project onto its real OpenPose detections with a median error under
about 10 px at the right shoulder, elbow and wrist (the spread measured when the data was
collected: 9.5, 7.4 and 8.3 px). This also pins the noise the simulator imitates.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from graphpose.io.camera_file import read_camera
from graphpose.io.mocap import read_trc
from graphpose.io.openpose import read_openpose_folder
from graphpose.model.keypoints import BODY_25B

DATA = Path(__file__).parent / "data"
POSE2SIM = DATA / "openpose" / "pose2sim_balancing_body25b"


def _participant(people: np.ndarray, expected_neck: np.ndarray) -> np.ndarray:
    """The detection whose Neck is nearest the projected 3D neck (the other person is a bystander)."""
    neck = people[:, BODY_25B.names.index("Neck"), :2]
    return people[int(np.argmin(np.linalg.norm(neck - expected_neck, axis=1)))]


def test_triangulated_keypoints_project_onto_the_real_detections():
    camera = read_camera(POSE2SIM / "cam01_opencv.yml")
    markers = read_trc(DATA / "mocap" / "S00_P00_T01_BalancingTrial_0-100.trc")   # world z up
    openpose = read_openpose_folder(POSE2SIM / "cam01_json", "BODY_25B")
    assert len(openpose.frames) == 100 and markers.positions.shape[0] == 100
    medians = {}
    for name in ("RShoulder", "RElbow", "RWrist"):
        errors = []
        for k, people in enumerate(openpose.people):    # TRC row k is JSON frame k
            points = markers.positions[k, [markers.names.index(n) for n in ("Neck", name)]]
            uv, _ = camera.project(points)
            person = _participant(people, uv[0])
            detected = person[BODY_25B.names.index(name)]
            if detected[2] > 0:
                errors.append(np.linalg.norm(detected[:2] - uv[1]))
        assert len(errors) >= 95
        medians[name] = float(np.median(errors))
    assert all(m < 10.0 for m in medians.values()), medians
    # and not trivially small: real OpenPose is off by several pixels here
    assert all(m > 4.0 for m in medians.values()), medians

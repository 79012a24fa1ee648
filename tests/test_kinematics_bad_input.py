"""Bad input to the kinematics: angles, rates, segment lengths and transforms are refused with a
message naming what is wrong (split from test_kinematics.py)."""

from __future__ import annotations

import numpy as np
import pytest

from graphpose.model.geometry import Transform
from graphpose.model.joints import N_JOINTS, check_posture
from graphpose.model.kinematics import (
    SEGMENTS,
    BodyModel,
    SegmentLengths,
    forward_kinematics,
    stylus_twist,
    stylus_twist_jacobian,
)

DEFAULT = BodyModel()


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_angle_is_rejected_naming_index_and_joint(value):
    q = np.zeros((2, N_JOINTS))
    q[1, 7] = value
    with pytest.raises(ValueError, match=r"q: non-finite joint angle .* at index \(1, 7\) \(forearm_pronation\)"):
        forward_kinematics(DEFAULT, q)


@pytest.mark.parametrize("shape", [(9,), (11,), (10, 3), ()])
def test_wrong_posture_shape_is_rejected(shape):
    with pytest.raises(ValueError, match=r"q: expected joint angles of shape \(\.\.\., 10\), got shape"):
        forward_kinematics(DEFAULT, np.zeros(shape))


def test_non_finite_or_misshapen_rates_are_rejected():
    k = forward_kinematics(DEFAULT, np.zeros(N_JOINTS), jacobians=True)
    with pytest.raises(ValueError, match=r"qdot: non-finite joint angle nan at index \(0,\) \(torso_flexion\)"):
        stylus_twist(k, [np.nan] + [0.0] * 9)
    with pytest.raises(ValueError, match=r"qdot: expected joint angles of shape"):
        stylus_twist_jacobian(k, np.zeros(3))


def test_check_posture_returns_floats():
    q = check_posture([0] * N_JOINTS)
    assert q.dtype == float and q.shape == (N_JOINTS,)


@pytest.mark.parametrize("segment", SEGMENTS)
@pytest.mark.parametrize("value", [-0.1, 0.0, float("nan"), float("inf"), "0.3", None])
def test_bad_segment_length_is_rejected_naming_the_segment(segment, value):
    with pytest.raises(ValueError, match=rf"segment length '{segment}' must be a positive finite number of metres"):
        SegmentLengths(**{segment: value})


def test_segment_lengths_accept_numpy_scalars():
    lengths = SegmentLengths(*np.array([0.5, 0.2, 0.3, 0.25, 0.1]))
    assert all(type(getattr(lengths, s)) is float for s in SEGMENTS)


def test_body_model_rejects_a_non_transform():
    with pytest.raises(ValueError, match="T_world_pelvis must be a graphpose Transform, got ndarray"):
        BodyModel(T_world_pelvis=np.eye(4))   # pyright: ignore[reportArgumentType]  (deliberately invalid)
    with pytest.raises(ValueError, match="T_grasp_stylus must be a graphpose Transform"):
        BodyModel(T_grasp_stylus=None)   # pyright: ignore[reportArgumentType]  (deliberately invalid)
    with pytest.raises(ValueError, match="lengths must be SegmentLengths, got tuple"):
        BodyModel(lengths=(0.5, 0.2, 0.3, 0.25, 0.1))   # pyright: ignore[reportArgumentType]  (deliberately invalid)


def test_a_non_rotation_in_a_transform_is_rejected():
    with pytest.raises(ValueError, match="Transform.rotation is not a rotation matrix"):
        BodyModel(T_grasp_stylus=Transform(np.diag([1.0, 1.0, -1.0]), np.zeros(3)))

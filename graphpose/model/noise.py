"""The paper's noise values, in the paper's units, and how graphpose reads them.

The paper (Sec. 5.3) gives, tuned on one trial (subject 1, task a)::

    Sigma_v = diag(2, 2, 2, 5, 5, 5, 5, 5, 5, 5)                        (deg/sec)
    Sigma_K = 0.01 * diag(0.01, 0.01, 0.01, 0.01, 0.01, 0.05,
                          0.1, 0.1, 0.1, 10, 10, 10)           ([m, rad, m/sec, rad/sec])
    Sigma_P = 0.01 * diag(3, 3, 3, 3, 3)                                 (pixel)

How graphpose settles what the paper leaves inconsistent:

- **Covariances, not deviations.** All three are covariance matrices (the paper names them
  so), so their entries are *variances* in the squared units of the quantity the paper labels.
  Sigma_K then means 1 cm in position, 0.57 deg (0.01 rad) in rotation about the stylus's first
  two axes and 1.28 deg (0.0224 rad) about its own axis, 3.2 cm/s and 0.32 rad/s; read as
  deviations it would mean 0.1 mm, which no hand model reaches.
- **Sigma_P's size.** Sigma_P has 5 entries for 5 keypoints but there are 10 pixel
  coordinates: each entry is the variance of *both* coordinates of its keypoint (u and v,
  independent). Taken literally that is 0.03 px^2, a deviation of 0.17 px, about 50 times below
  the real error of OpenPose (median 7-10 px at the right arm in 1080p video, measured on the
  Pose2Sim demo data). graphpose keeps it as the paper's value; it makes the keypoint
  likelihood vanishingly peaked, hence log-weights throughout.
- **Sigma_1 / Sigma_3.** Eq. 2 weights keypoints with Sigma_1 and Eq. 4 the robot with Sigma_3;
  Eq. 5 swaps the two names. The swap is a typo: keypoints always use the keypoint covariance
  (Sigma_P) and the robot always the robot covariance (Sigma_K). Sigma_2 is the motion model's.
- **Sigma_K's 12 entries** are [position (3), orientation (3), linear velocity (3), angular
  velocity (3)]: the orientation error is a rotation vector (3 numbers, not a quaternion), in
  the measured stylus frame, so the looser third entry is the roll about the stylus's axis.
- **Sigma_v** is the covariance of the velocity change over one filter step (the paper's
  Sigma_v = Sigma~_v dt, Eq. 1-2). The paper does not state its step; graphpose assumes one
  camera frame at 30 Hz and converts it to the spectral density of white-noise acceleration,
  q_c = Sigma_v / dt, so that the motion model does not depend on the step (the exact
  discretisation is in :mod:`graphpose.model.motion`).
- **Sigma_4** (Eq. 4-5's velocity smoothness ``||qdot_t - qdot_{t-1}||``) penalises the same
  difference as the velocity row of the motion model; adding it only tightens that row. It is
  off by default and available as ``MotionModel.velocity_smoothness_std``.
"""

from __future__ import annotations

import numpy as np

PAPER_SIGMA_V_DEG2_S2 = (2.0, 2.0, 2.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0)
"""Sigma_v diagonal, (deg/s)^2 per filter step."""
PAPER_SIGMA_K = tuple(0.01 * x for x in (0.01, 0.01, 0.01, 0.01, 0.01, 0.05, 0.1, 0.1, 0.1, 10.0, 10.0, 10.0))
"""Sigma_K diagonal: m^2 (3), rad^2 (3), (m/s)^2 (3), (rad/s)^2 (3)."""
PAPER_SIGMA_P_PX2 = tuple(0.01 * x for x in (3.0, 3.0, 3.0, 3.0, 3.0))
"""Sigma_P diagonal, px^2, one per observed keypoint (for both of its coordinates)."""
PAPER_STEP_S = 1.0 / 30.0
"""The filter step assumed for Sigma_v (the paper does not give it): one 30 Hz camera frame."""


def paper_acceleration_psd(step: float = PAPER_STEP_S) -> tuple[float, ...]:
    """White-noise acceleration spectral density per joint, rad^2/s^3, from Sigma_v."""
    if not step > 0:
        raise ValueError(f"step must be positive seconds, got {step}")
    return tuple(float(v) * np.deg2rad(1.0) ** 2 / step for v in PAPER_SIGMA_V_DEG2_S2)


def paper_stylus_std() -> tuple[float, ...]:
    """Deviations of the 12 stylus residual entries: m, rad (stylus frame), m/s, rad/s."""
    return tuple(float(np.sqrt(v)) for v in PAPER_SIGMA_K)


def paper_keypoint_std_px() -> tuple[float, ...]:
    """Deviation of each coordinate of each of the 5 observed keypoints, px."""
    return tuple(float(np.sqrt(v)) for v in PAPER_SIGMA_P_PX2)

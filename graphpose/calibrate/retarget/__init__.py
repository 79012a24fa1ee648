"""Re-targeting reference motion capture onto the 10-DOF model by inverse kinematics.

As the paper did: the MoCap's joint centres (:class:`graphpose.io.mocap.ModelLandmarks`) are
fitted by the model with the subject's *fixed* segment lengths, so the MoCap's varying ones
leave a residual, reported per frame and per landmark.

1. **Segment lengths** (:func:`subject_lengths`): given, or the median over frames of the
   MoCap's own distances (MidHip-Neck, Neck-RShoulder, RShoulder-RElbow, RElbow-RWrist,
   RWrist-Grasp); a segment the data cannot measure is scaled from a stature, given or
   estimated from the measured segments by the same Drillis & Contini ratios as
   :meth:`SegmentLengths.from_stature`.
2. **Pelvis frame** (:func:`estimate_pelvis`): origin at MidHip, ``y`` (superior) along the
   lab's vertical, ``z`` (right) along the hip axis (right hip minus left; the shoulder line
   when there are no hips) made horizontal, ``x = y x z`` (anterior). Trunk angles are thus
   relative to the vertical, as on an upright chair. ``"fixed"`` (default, the paper's model:
   the pelvis fixed on the chair) takes one frame per trial from the mean MidHip and the mean
   horizontal hip direction; ``"per-frame"`` builds it in every frame (standing subjects who
   walk or turn); ``"fit"`` estimates one fixed pelvis position and heading jointly with the
   postures (:func:`fit_pelvis`; marker sets without hips, such as upper-limb landmark
   sets); a :class:`~graphpose.model.geometry.Transform` gives it. From the shoulder line, the
   pelvis heading takes up the trial's mean trunk rotation.
3. **Inverse kinematics** (:func:`solve_ik`): Levenberg-Marquardt over all frames at once
   (batched 10x10 normal equations from the analytic landmark Jacobians, one damping per
   frame, iterating only on the frames not yet converged), minimising the landmark position
   residuals, plus the hand orientation where the data has it (BVH), plus ``prior_weight``
   (m per rad) times the distance to a prior posture. Joint limits are kept by an active set
   and projection onto the box. Starts: the closed-form posture from the landmark directions
   (:func:`initial_posture`) on both shoulder branches, prior at zero; then a pass with the
   prior at the previous frame's solution, started from both the frame's own and the
   previous frame's solution (the warm start from frame to frame, done for all frames at
   once). The prior only picks a solution where the data leave directions flat (the humeral
   rotation of a straight elbow, the trunk of a marker set without one).
4. **Unobserved joints**: joint centres up to the wrist cannot see the wrist DOFs (forearm
   pronation, wrist flexion and deviation): without a hand orientation or a Grasp point they
   stay at 0. :attr:`Retargeted.joint_std_deg` tells how well each joint is determined in each
   frame (its deviation for 1 cm of landmark noise); :attr:`Retargeted.observed_joints` and
   the summary list the joints whose median is at most :data:`DETERMINED_STD_DEG`.
"""

from graphpose.calibrate.retarget.closed_form import euler_angles, initial_posture
from graphpose.calibrate.retarget.ik import WRIST_JOINTS, IKOptions, solve_ik
from graphpose.calibrate.retarget.lengths import measured_lengths, subject_lengths
from graphpose.calibrate.retarget.pelvis import PELVIS_MODES, PelvisFrames, estimate_pelvis, fit_pelvis
from graphpose.calibrate.retarget.retargeting import DETERMINED_STD_DEG, Retargeted, retarget

__all__ = [
    "PELVIS_MODES", "WRIST_JOINTS", "DETERMINED_STD_DEG", "IKOptions", "PelvisFrames", "estimate_pelvis",
    "fit_pelvis", "measured_lengths", "subject_lengths", "euler_angles", "initial_posture", "solve_ik",
    "Retargeted", "retarget",
]

"""Re-targeting motion capture onto the 10-DOF model: synthetic round trips (known postures ->
landmarks -> inverse kinematics -> the same postures), the pelvis and segment-length choices,
the real BVH, C3D and TRC clips with their measured residuals, and the command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from graphpose.calibrate.retarget import (
    estimate_pelvis,
    euler_angles,
    initial_posture,
    measured_lengths,
    retarget,
    solve_ik,
    subject_lengths,
)
from graphpose.io.mocap import ModelLandmarks, model_landmarks, read_bvh, read_c3d, read_trc
from graphpose.model.geometry import Transform, rotation_about
from graphpose.model.joints import JOINTS, LOWER, N_JOINTS, UPPER, joint_by_name
from graphpose.model.kinematics import BodyModel, SegmentLengths, forward_kinematics

MOCAP = Path(__file__).parent / "data" / "mocap"
CLIPS = ("62_01", "62_03", "62_04", "62_07")
WRIST = [7, 8, 9]
HIP_HALF_WIDTH = 0.09
CHAIR = Transform(Rotation.from_rotvec([0.0, 0.0, 0.7]).as_matrix() @ BodyModel().T_world_pelvis.rotation,
                  np.array([0.3, -0.2, 0.55]))


def well_posed_postures(rng: np.random.Generator, n: int) -> np.ndarray:
    """Postures inside the limits, away from the two singularities of joint centres: the
    shoulder at +-90 deg flexion and a straight elbow."""
    q = rng.uniform(LOWER + np.deg2rad(3.0), UPPER - np.deg2rad(3.0), size=(n, N_JOINTS))
    q[:, 4] = rng.uniform(np.deg2rad(-55.0), np.deg2rad(65.0), size=n)      # shoulder flexion
    q[:, 6] = rng.uniform(np.deg2rad(25.0), np.deg2rad(140.0), size=n)      # elbow flexion
    return q


def synthetic_points(body: BodyModel, q: np.ndarray, *, hand: bool, pelvis=None) -> ModelLandmarks:
    """What a perfect MoCap of the model would give: its landmarks, hips at +-HIP_HALF_WIDTH on
    the pelvis z axis, and (optionally) the hand orientation; no Grasp."""
    T = len(q)
    if pelvis is None:
        kin = forward_kinematics(body, q)
        R = np.broadcast_to(body.T_world_pelvis.rotation, (T, 3, 3))
        p = np.broadcast_to(body.T_world_pelvis.translation, (T, 3))
        landmarks, R_hand = kin.landmarks.copy(), kin.stylus_rotation
    else:
        R, p = pelvis
        kin = forward_kinematics(BodyModel(body.lengths, Transform.identity()), q)
        landmarks = np.einsum("tij,tlj->tli", R, kin.landmarks) + p[:, None]
        R_hand = R @ kin.stylus_rotation
    landmarks[:, 5] = np.nan
    hips = p[:, None] + np.einsum("tij,kj->tki", R, [[0.0, 0.0, HIP_HALF_WIDTH], [0.0, 0.0, -HIP_HALF_WIDTH]])
    return ModelLandmarks(np.arange(T) / 100.0, np.arange(T), landmarks, hips, R_hand if hand else None,
                          {}, "synthetic")


def model_landmark_error(result, body_lengths, points) -> np.ndarray:
    """Distance (T, 5) between the re-targeted model's landmarks and the data's (not Grasp)."""
    R, p = result.pelvis.rotation, result.pelvis.translation
    kin = forward_kinematics(BodyModel(body_lengths, Transform.identity()), result.q)
    world = np.einsum("tij,tlj->tli", R, kin.landmarks) + p[:, None]
    return np.linalg.norm(world[:, :5] - points.points[:, :5], axis=-1)


# --- the synthetic round trip -----------------------------------------------------------------


@pytest.mark.parametrize("hand", [True, False])
def test_round_trip_recovers_the_landmarks_and_the_observable_joints(rng, hand):
    body = BodyModel(SegmentLengths.from_stature(1.64), CHAIR)
    q = well_posed_postures(rng, 400)
    points = synthetic_points(body, q, hand=hand)
    result = retarget(points, body.lengths)
    assert result.pelvis.mode == "fixed"
    assert np.allclose(result.pelvis.rotation[0], CHAIR.rotation, atol=1e-12)
    assert np.allclose(result.pelvis.translation[0], CHAIR.translation, atol=1e-12)
    assert result.valid.all() and result.converged.mean() > 0.99
    assert np.nanmax(model_landmark_error(result, body.lengths, points)) < 1e-3      # within 1 mm
    assert np.nanmax(result.rms) < 1e-3
    observable = list(range(10)) if hand else list(range(7))
    error = np.rad2deg(np.abs(result.q - q))
    well = np.all(result.joint_std_deg[:, observable] < 20.0, axis=1)
    assert well.mean() > 0.9
    assert np.max(error[well][:, observable]) < 0.5
    assert np.median(error[:, observable]) < 0.01
    if hand:
        assert result.hand_residual_deg is not None
        assert np.nanmax(result.hand_residual_deg) < 0.1
        assert result.observed_joints == (True,) * 10
    else:
        assert np.all(result.q[:, WRIST] == 0.0) and result.hand_residual_deg is None
        assert result.observed_joints == (True,) * 7 + (False,) * 3
        assert result.summary()["kept_at_zero_joints"] == ["forearm_pronation", "wrist_flexion", "wrist_deviation"]


def test_round_trip_over_the_whole_box_fits_the_landmarks(rng):
    """Uniform over the joint box (singular postures included): the landmarks are always fitted;
    the joints where the data pins them, and the deviation says where it does not."""
    body = BodyModel(SegmentLengths(), CHAIR)
    q = rng.uniform(LOWER, UPPER, size=(400, N_JOINTS))
    points = synthetic_points(body, q, hand=True)
    result = retarget(points, body.lengths)
    assert np.nanmax(model_landmark_error(result, body.lengths, points)) < 1e-3
    error = np.rad2deg(np.abs(result.q - q))
    well = np.all(result.joint_std_deg < 15.0, axis=1)
    assert 0.5 < well.mean() < 0.95
    assert np.max(error[well]) < 0.5
    assert np.percentile(np.max(error[~well], axis=1), 90) > 1.0   # flagged frames do go wrong


def test_smooth_motion_round_trip_with_a_walking_pelvis(rng):
    """A moving pelvis (per-frame mode) and a smooth motion through the singular straight elbow."""
    T = 300
    t = np.arange(T) / 60.0
    body = BodyModel(SegmentLengths.from_stature(1.80))
    q = np.zeros((T, N_JOINTS))
    for joint, (mid, amplitude) in {"torso_flexion": (15, 10), "torso_axial_rotation": (0, 20),
                                    "shoulder_abduction": (30, 25), "shoulder_flexion": (20, 30),
                                    "shoulder_rotation": (10, 20), "elbow_flexion": (60, 58),
                                    "forearm_pronation": (20, 40), "wrist_flexion": (0, 30)}.items():
        index = joint_by_name(joint).index
        q[:, index] = np.deg2rad(mid + amplitude * np.sin(2 * np.pi * t / 2.5 + index))
    heading = 0.4 * np.sin(t)
    R = np.stack([Rotation.from_rotvec([0.0, 0.0, h]).as_matrix() @ BodyModel().T_world_pelvis.rotation
                  for h in heading])
    p = np.column_stack([0.5 * t, 0.1 * np.sin(t), 0.9 + 0.02 * np.cos(3 * t)])
    points = synthetic_points(body, q, hand=True, pelvis=(R, p))
    result = retarget(points, pelvis="per-frame")
    assert np.allclose(result.pelvis.rotation, R, atol=1e-12) and np.allclose(result.pelvis.translation, p)
    assert np.allclose(result.lengths.as_array()[:4], body.lengths.as_array()[:4])     # measured
    assert np.nanmax(result.rms) < 1e-3
    error = np.rad2deg(np.abs(result.q - q))
    bent = q[:, 6] > np.deg2rad(10.0)
    assert np.max(error[bent]) < 0.5
    # Near the straight elbow the humeral rotation trades with pronation; the sum is kept.
    assert np.max(np.abs(np.rad2deg(result.q[:, 5] + result.q[:, 7] - q[:, 5] - q[:, 7]))) < 0.5
    assert np.max(np.abs(np.diff(np.rad2deg(result.q), axis=0))) < 10.0                # no branch flips


def test_pelvis_fit_without_hips_fits_the_arm_and_reports_the_trunk_unobserved(rng):
    body = BodyModel(SegmentLengths(), CHAIR)
    q = well_posed_postures(rng, 200)
    q[:, :3] = np.deg2rad([20.0, 5.0, 10.0]) + 0.1 * rng.normal(size=(200, 3))
    full = synthetic_points(body, q, hand=False)
    arm_only = full.points.copy()
    arm_only[:, :2] = np.nan
    points = ModelLandmarks(full.t, full.frame, arm_only, np.full_like(full.hips, np.nan), None, {}, "arm only")
    with pytest.raises(ValueError, match="no MidHip .*--pelvis fit"):
        retarget(points, body.lengths)
    result = retarget(points, body.lengths, pelvis="fit")
    assert result.pelvis.mode == "fit"
    assert np.nanmax(result.rms) < 1e-3
    assert np.allclose(result.pelvis.translation[0], CHAIR.translation, atol=0.01)   # the hip is found
    elbow = np.rad2deg(np.abs(result.q[:, 6] - q[:, 6]))
    assert np.max(elbow) < 0.5                                 # distances alone give the elbow
    summary = result.summary()
    assert "elbow_flexion" in summary["observed_joints"]
    assert {"torso_flexion", "torso_axial_rotation"} <= set(summary["not_observed_joints"])


def test_graphpose_csv_with_a_grasp_point_round_trip(tmp_path: Path):
    """graphpose's own keypoints3d.csv (the demo's motion) on the default chair: the Grasp point
    frees the wrist, which fits it, but pronation stays unseen (it turns the hand about its axis)."""
    from graphpose.app.cli.demo import demo_motion
    from graphpose.io.mocap import read_points_csv

    t = np.arange(0.0, 3.0, 1 / 30)
    q, _ = demo_motion(t)
    body = BodyModel(SegmentLengths.from_stature(1.71))
    landmarks = forward_kinematics(body, q).landmarks
    path = tmp_path / "keypoints3d.csv"
    header = ["t"] + [f"{n}_{a}_m" for n in ("MidHip", "Neck", "RShoulder", "RElbow", "RWrist", "Grasp") for a in "xyz"]
    np.savetxt(path, np.column_stack([t, landmarks.reshape(len(t), -1)]), delimiter=",", header=",".join(header),
               comments="", fmt="%.9g")
    result = retarget(model_landmarks(read_points_csv(path)), body.lengths, pelvis=body.T_world_pelvis)
    assert np.nanmax(result.landmark_residual) < 1e-4
    assert np.max(np.abs(np.rad2deg(result.q[:, :7] - q[:, :7]))) < 0.01
    assert result.free_joints == (True,) * 10
    assert "forearm_pronation" in result.summary()["not_observed_joints"]
    # Without the chair, the pelvis comes from the shoulder line (no hips): its heading takes up
    # the demo's 5 deg trunk rotation, which then goes missing from torso_axial_rotation.
    own = retarget(model_landmarks(read_points_csv(path)), body.lengths)
    assert "shoulder line" in own.pelvis.description
    assert np.median(np.rad2deg(q[:, 2] - own.q[:, 2])) == pytest.approx(5.0, abs=0.5)


def test_given_pelvis_and_solve_ik_directly(rng):
    body = BodyModel(SegmentLengths(), CHAIR)
    q = well_posed_postures(rng, 50)
    kin = forward_kinematics(body, q)
    targets = kin.landmarks.copy()
    targets[:, 5] = np.nan
    solved, converged, iterations = solve_ik(body.lengths, targets, CHAIR, hand=kin.stylus_rotation)
    assert converged.all() and 0 < iterations
    assert np.max(np.abs(np.rad2deg(solved - q))) < 0.1
    result = retarget(synthetic_points(body, q, hand=False), body.lengths, pelvis=CHAIR)
    assert result.pelvis.mode == "given" and np.nanmax(result.rms) < 1e-3


def test_initial_posture_is_exact_for_reachable_landmarks(rng):
    lengths = SegmentLengths.from_stature(1.7)
    q = well_posed_postures(rng, 500)
    body = BodyModel(lengths, Transform.identity())
    kin = forward_kinematics(body, q)
    start = initial_posture(kin.landmarks, lengths, kin.stylus_rotation)
    assert np.allclose(start, q, atol=1e-9)
    # The other shoulder branch (flexion beyond 90 deg): same landmarks for raised arms.
    raised = q.copy()
    raised[:, 4] = rng.uniform(np.deg2rad(100.0), np.deg2rad(175.0), size=500)
    raised[:, 3] = rng.uniform(np.deg2rad(-25.0), np.deg2rad(30.0), size=500)
    kin = forward_kinematics(body, raised)
    start = initial_posture(kin.landmarks, lengths, kin.stylus_rotation, branch=1)
    reached = forward_kinematics(body, start).landmarks
    assert np.max(np.linalg.norm(reached - kin.landmarks, axis=-1)) < 1e-9


def test_residual_jacobians_match_finite_differences(rng):
    """The solver's analytic Jacobians (landmarks, hand orientation, pelvis position and heading)."""
    from graphpose.calibrate.retarget.ik import IKProblem
    from graphpose.calibrate.retarget.pelvis import heading_rotation

    T = 20
    lengths = SegmentLengths.from_stature(1.75)
    targets = rng.normal(size=(T, 6, 3))
    weights = (rng.uniform(size=(T, 6)) > 0.3).astype(float)
    # scipy takes random_state through a decorator: its signature shows only rng
    hand = Rotation.random(T, random_state=1).as_matrix()  # pyright: ignore[reportCallIssue]
    problem = IKProblem(lengths, targets * weights[..., None], weights, hand, 0.1, np.ones(N_JOINTS, dtype=bool))
    q = rng.uniform(LOWER, UPPER, size=(T, N_JOINTS))
    p, heading = rng.normal(size=3), 0.7

    def residual(q_, p_, h_):
        R = np.broadcast_to(heading_rotation(h_), (T, 3, 3))
        return problem.residuals(q_, R, np.broadcast_to(p_, (T, 3)), global_jacobian=True)

    r, J, G = residual(q, p, heading)
    eps = 1e-6
    for i in range(N_JOINTS):
        d = np.zeros(N_JOINTS)
        d[i] = eps
        numeric = (residual(q + d, p, heading)[0] - residual(q - d, p, heading)[0]) / (2 * eps)
        assert np.allclose(J[:, :, i], numeric, atol=1e-6), JOINTS[i].name
    for k in range(4):
        dp = np.zeros(3)
        if k < 3:
            dp[k] = eps
        dh = eps if k == 3 else 0.0
        numeric = (residual(q, p + dp, heading + dh)[0] - residual(q, p - dp, heading - dh)[0]) / (2 * eps)
        assert np.allclose(G[:, :, k], numeric, atol=1e-6), k


@pytest.mark.parametrize("axes", ["zxy", "xzy", "yxz", "xyz", "zyx"])
def test_euler_angles_invert_the_sequence(rng, axes):
    angles = rng.uniform(-1.4, 1.4, size=(200, 3))
    R = (rotation_about(axes[0], angles[:, 0]) @ rotation_about(axes[1], angles[:, 1])
         @ rotation_about(axes[2], angles[:, 2]))
    assert np.allclose(euler_angles(R, axes), angles, atol=1e-12)
    assert np.allclose(R, Rotation.from_euler(axes.upper(), angles).as_matrix(), atol=1e-12)


def test_joint_limits_are_kept(rng):
    """Landmarks from a trunk flexed beyond its limit: the fit stays in the box, at the limit."""
    body = BodyModel(SegmentLengths(), CHAIR)
    q = well_posed_postures(rng, 100)
    q[:, 0] = np.deg2rad(95.0)        # flexion beyond 80
    result = retarget(synthetic_points(body, q, hand=False), body.lengths, pelvis=CHAIR)
    assert np.all(result.q >= LOWER - 1e-12) and np.all(result.q <= UPPER + 1e-12)
    assert np.allclose(result.q[:, 0], np.deg2rad(80.0))
    assert np.min(result.landmark_residual[:, 1]) > 0.1   # the Neck is 15 deg away: 0.13 m


# --- lengths and pelvis from the data ------------------------------------------------------------


def test_segment_lengths_given_measured_and_scaled():
    points = model_landmarks(read_bvh(MOCAP / "62_01_first181.bvh"))
    measured = measured_lengths(points)
    assert set(measured) == {"torso", "shoulder", "upper_arm", "lower_arm"}
    assert measured["upper_arm"]["median_m"] == pytest.approx(5.25035 * 0.056444, abs=1e-9)
    assert measured["upper_arm"]["p95_m"] - measured["upper_arm"]["p5_m"] < 1e-9      # a BVH bone
    assert measured["torso"]["p95_m"] - measured["torso"]["p5_m"] > 0.002               # a bending spine
    lengths, sources = subject_lengths(points)
    assert lengths.upper_arm == measured["upper_arm"]["median_m"]
    assert sources["hand"].startswith("scaled from a stature of")
    stature = np.median([measured[k]["median_m"] / r for k, r in
                         zip(("torso", "shoulder", "upper_arm", "lower_arm"), (0.288, 0.1295, 0.186, 0.146))])
    assert lengths.hand == pytest.approx(0.054 * stature)
    lengths, sources = subject_lengths(points, {"torso": 0.5}, stature=1.6)
    assert lengths.torso == 0.5 and sources["torso"] == "given"
    assert lengths.hand == pytest.approx(0.054 * 1.6) and "given stature" in sources["hand"]
    with pytest.raises(ValueError, match="unknown segment"):
        subject_lengths(points, {"neck": 0.1})


def test_pelvis_from_the_hips():
    points = model_landmarks(read_bvh(MOCAP / "62_01_first181.bvh"))
    fixed = estimate_pelvis(points, "fixed")
    R = fixed.rotation[0]
    assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R[:, 1], [0.0, 0.0, 1.0])                                   # y vertical
    assert np.allclose(fixed.translation[0], points.points[:, 0].mean(axis=0))     # mean MidHip
    hip_axis = points.hips[:, 0] - points.hips[:, 1]
    assert np.all(np.sum(hip_axis * R[:, 2], axis=-1) > 0.9 * np.linalg.norm(hip_axis, axis=-1))
    moving = estimate_pelvis(points, "per-frame")
    assert np.allclose(moving.translation, points.points[:, 0])
    assert fixed.transform is not None and moving.transform is None
    with pytest.raises(ValueError, match="mode must be"):
        estimate_pelvis(points, "wobbly")


# --- the real clips ---------------------------------------------------------------------------

# Measured on these files (median / max of the per-frame RMS over Neck, RShoulder, RElbow, RWrist,
# per-frame pelvis): 62_01 1.5 / 10.4 mm, 62_03 4.5 / 13.2 mm, 62_04 2.7 / 4.5 mm, 62_07 3.3 / 10.4 mm.
# The BVH bones are rigid; the residual is the three-joint spine and the clavicles that the
# model's one torso link and rigid shoulder segment cannot follow.
BVH_RMS_BOUNDS = {"62_01": (0.004, 0.02), "62_03": (0.009, 0.025), "62_04": (0.006, 0.01), "62_07": (0.007, 0.02)}


@pytest.mark.parametrize("clip", CLIPS)
def test_real_bvh_clips_retarget_with_a_small_residual(clip):
    points = model_landmarks(read_bvh(MOCAP / f"{clip}_first181.bvh"))
    result = retarget(points, pelvis="per-frame")
    median_bound, max_bound = BVH_RMS_BOUNDS[clip]
    assert result.valid.all() and result.converged.all()
    assert np.median(result.rms) < median_bound and np.max(result.rms) < max_bound
    assert np.nanmax(result.landmark_residual[:, 1:5]) < 0.04
    assert np.all(result.landmark_residual[:, 0] < 1e-12)        # the pelvis sits on MidHip
    # The wrist takes any hand orientation, except where pronation reaches its 80 deg limit.
    assert result.hand_residual_deg is not None
    assert np.median(result.hand_residual_deg) < 0.01 and np.max(result.hand_residual_deg) < 1.0
    assert result.observed_joints == (True,) * 10
    assert np.all(result.q >= LOWER - 1e-12) and np.all(result.q <= UPPER + 1e-12)
    # The fixed chair does not suit these standing, stepping subjects: much larger residuals.
    fixed = retarget(points, pelvis="fixed")
    assert np.median(fixed.rms) > 4 * np.median(result.rms)
    assert any("'per-frame' follows it" in note for note in fixed.notes)
    assert not any("vertical axis" in note for note in fixed.notes)
    sideways = retarget(model_landmarks(read_bvh(MOCAP / f"{clip}_first181.bvh", up="z")), pelvis="per-frame")
    assert any("is the file's vertical axis (up) right?" in note for note in sideways.notes)


def test_real_bvh_retargeted_elbow_matches_the_bvh_geometry():
    """The elbow flexion of the fit is the angle between the BVH's upper arm and forearm."""
    m = read_bvh(MOCAP / "62_07_first181.bvh")
    result = retarget(model_landmarks(m), pelvis="per-frame")
    upper = m.point("RightForeArm") - m.point("RightArm")
    fore = m.point("RightHand") - m.point("RightForeArm")
    angle = np.arccos(np.sum(upper * fore, -1) / np.linalg.norm(upper, axis=-1) / np.linalg.norm(fore, axis=-1))
    difference = np.abs(np.rad2deg(result.q[:, 6] - angle))
    assert np.median(difference) < 2.0 and np.max(difference) < 4.0   # measured 1.2 and 2.9 deg


def test_real_c3d_seated_clip_retargets_with_the_fitted_chair():
    """Kinetics Toolkit's wheelchair racer: right-arm landmarks only (no hips, no Neck).
    Measured: per-frame RMS median 6.6 mm, p95 13.5 mm, max 16.3 mm (the acromion is not the
    shoulder joint centre and moves with the scapula)."""
    pytest.importorskip("ezc3d", reason="C3D needs the c3d extra (ezc3d)")
    points = model_landmarks(read_c3d(MOCAP / "kinematics_racing_full.c3d", up="y"))
    result = retarget(points, pelvis="fit")
    assert result.valid.all() and len(result.t) == 700
    assert np.median(result.rms) < 0.010 and np.percentile(result.rms, 95) < 0.02 and np.max(result.rms) < 0.025
    assert np.all(np.isnan(result.landmark_residual[:, :2]))
    summary = result.summary()
    assert summary["observed_joints"] == ["elbow_flexion"]
    assert summary["segment_length_sources"]["upper_arm"].startswith("median")
    assert summary["segment_length_sources"]["torso"].startswith("scaled from a stature")
    assert summary["segment_lengths_m"]["upper_arm"] == pytest.approx(0.257, abs=0.003)
    # The elbow flexion of a wheelchair push: from nearly straight to about 110 deg.
    elbow = np.rad2deg(result.q[:, 6])
    assert np.percentile(elbow, 5) < 20 and 90 < np.percentile(elbow, 95) < 120


def test_real_trc_markerless_clip():
    """Pose2Sim's triangulated OpenPose: noisier. Measured (per-frame pelvis): RMS median 13.8 mm,
    p95 45 mm, max 70 mm (frames 44-48, where the hip axis jumps by 25 deg between frames)."""
    points = model_landmarks(read_trc(MOCAP / "S00_P00_T01_BalancingTrial_0-100.trc"))
    result = retarget(points, pelvis="per-frame")
    assert np.median(result.rms) < 0.02 and np.percentile(result.rms, 95) < 0.06 and np.max(result.rms) < 0.09
    assert result.observed_joints == (True,) * 7 + (False,) * 3


# --- the command line ---------------------------------------------------------------------------


def run_cli(argv: list[str]) -> int:
    """Through graphpose.app.cli.main once the lead wires the command in; until then the same
    dispatch and error handling on a parser holding only this command."""
    from graphpose.app.cli import main as cli
    from graphpose.app.cli import retarget as cli_retarget

    parser = cli.build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    if "retarget" in commands.choices:
        return cli.main(argv)
    parser = argparse.ArgumentParser(prog="graphpose")
    cli_retarget.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except (cli.CommandError, ValueError, FileNotFoundError) as exc:
        print(f"graphpose {args.command}: error: {exc}", file=sys.stderr)
        return 2


def test_cli_writes_reference_residuals_and_summary(tmp_path: Path, capsys):
    out = tmp_path / "ref" / "reference.csv"
    status = run_cli(["retarget", str(MOCAP / "62_04_first181.bvh"), "--format", "bvh", "--out", str(out),
                      "--pelvis", "per-frame", "--keypoints3d", str(tmp_path / "ref" / "kp.csv")])
    assert status == 0
    printed = capsys.readouterr().out
    assert "180 of 180 frames fitted at 120 Hz" in printed and "RMS" in printed
    header = out.read_text().splitlines()[0].split(",")
    assert header == ["t"] + [j.column for j in JOINTS]
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    assert table.shape == (180, 11)
    result = retarget(model_landmarks(read_bvh(MOCAP / "62_04_first181.bvh")), pelvis="per-frame")
    assert np.allclose(table[:, 1:], np.rad2deg(result.q), atol=1e-6)
    residuals = np.genfromtxt(tmp_path / "ref" / "reference_residuals.csv", delimiter=",", names=True)
    assert np.allclose(residuals["rms_m"], result.rms, atol=1e-9)
    summary = json.loads((tmp_path / "ref" / "reference_summary.json").read_text())
    assert summary["fitted_frames"] == 180 and summary["pelvis"]["mode"] == "per-frame"
    assert summary["rms_residual"]["median_m"] == pytest.approx(np.median(result.rms), abs=1e-9)
    kp = np.genfromtxt(tmp_path / "ref" / "kp.csv", delimiter=",", names=True)
    assert kp.dtype.names is not None
    assert kp.dtype.names[:4] == ("t", "MidHip_x_m", "MidHip_y_m", "MidHip_z_m") and len(kp) == 180
    # The session reader takes both files as a session's reference.csv and reference_keypoints3d.csv.
    from graphpose.io.session_folder import read_reference_csv, read_reference_keypoints3d

    track = read_reference_csv(out)
    assert np.allclose(track.t, result.t) and np.allclose(track.q, result.q, atol=1e-8)
    assert read_reference_keypoints3d(tmp_path / "ref" / "kp.csv").t.shape == (180,)


def test_cli_options_lengths_map_pelvis_and_unobserved(tmp_path: Path):
    out = tmp_path / "reference.csv"
    status = run_cli(["retarget", str(MOCAP / "S00_P00_T01_BalancingTrial_0-100.trc"), "--out", str(out),
                      "--lengths", "torso=0.5,upper_arm=0.27", "--pelvis", "0,0,0.9", "--unobserved", "nan",
                      "--map", "Neck=Neck", "--summary", str(tmp_path / "s.json")])
    assert status == 0
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["segment_lengths_m"]["torso"] == 0.5 and summary["segment_length_sources"]["upper_arm"] == "given"
    assert summary["landmark_sources"]["Neck"] == "Neck" and summary["pelvis"]["mode"] == "given"
    assert summary["pelvis"]["T_world_pelvis"]["translation_m"] == [0.0, 0.0, 0.9]
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    assert np.isnan(table[:, 8:]).all() and np.isfinite(table[:, :8]).all()


@pytest.mark.parametrize("argv, message", [
    (["--lengths", "torso=abc"], "--lengths: torso: 'abc' is not a number"),
    (["--lengths", "neck=0.1"], "--lengths: expected SEGMENT=METRES"),
    (["--pelvis", "sideways"], "--pelvis: expected fixed, per-frame, fit"),
    (["--facing", "90"], "--facing applies to --pelvis fit only"),
    (["--units", "mm"], "a scale applies to BVH files only"),
    (["--map", "RElbow=Nothing"], "cannot find the landmark(s) RElbow"),
])
def test_cli_errors_exit_2_naming_the_problem(tmp_path: Path, capsys, argv, message):
    out = tmp_path / "reference.csv"
    status = run_cli(["retarget", str(MOCAP / "S00_P00_T01_BalancingTrial_0-100.trc"), "--out", str(out)] + argv)
    assert status == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_cli_bad_file_names_file_and_line(tmp_path: Path, capsys):
    bad = tmp_path / "cut.bvh"
    bad.write_text("\n".join((MOCAP / "62_01_first181.bvh").read_text().splitlines()[:-10]) + "\n")
    assert run_cli(["retarget", str(bad), "--out", str(tmp_path / "r.csv")]) == 2
    assert f"graphpose retarget: error: {bad}:" in capsys.readouterr().err
    assert run_cli(["retarget", str(tmp_path / "missing.trc"), "--out", str(tmp_path / "r.csv")]) == 2
    assert "no such file" in capsys.readouterr().err

"""The model's per-particle functions traced on CasADi symbols over packed parameters.

The scalar definitions every backend evaluates (:func:`graphpose.model.parameters.packed_chain`,
:func:`graphpose.model.parameters.packed_stylus_residual`, :mod:`graphpose.model.observations`)
are traced on ``SX`` symbols with the cosines and sines of the joint angles and every model
constant as inputs (the layouts of :mod:`graphpose.model.parameters`), so that one compiled
library serves every subject and session. Four functions of one posture:

- ``stylus``: the sum of squares of the whitened stylus residual;
- ``keypoints``: the sum of squares of the whitened keypoint residuals;
- ``project``: one Gauss-Newton step onto the measured stylus pose and twist,
  :func:`graphpose.model.inverse_kinematics.manifold_step` traced, with the analytic Jacobians of
  :func:`graphpose.model.observations.stylus_jacobian_values` (fewer operations than automatic
  differentiation through the chain);
- ``ik``: one damped Gauss-Newton step of the stylus pose and keypoint inverse kinematics,
  :func:`graphpose.model.inverse_kinematics.ik_step` traced, with the keypoints' analytic
  Jacobians (:func:`graphpose.model.observations.keypoint_jacobian_values`).

The particle filter compiles them into C looped over its particles (:mod:`solvers.pf.compiled`).
"""

from __future__ import annotations

from graphpose.model.inverse_kinematics import DAMPING
from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.observations import (
    STYLUS_RESIDUAL_SIZE,
    keypoint_jacobian_values,
    keypoint_residual_values,
    stylus_jacobian_values,
)
from graphpose.model.ops import casadi_ops
from graphpose.model.parameters import (
    BODY,
    MEASUREMENT,
    ROBOT,
    camera_arguments,
    camera_layout,
    packed_chain,
    packed_stylus_residual,
)
from graphpose.model.symbolic_linalg import cse, from_columns, min_norm, solve_spd


def traced_functions(landmark_indices: tuple[int, ...]):
    """The ``stylus``, ``keypoints``, ``project`` and ``ik`` CasADi functions (for keypoints at
    ``landmark_indices``), traced from the shared scalar definitions."""
    import casadi as ca  # (optional: imported only by a caller that compiles the model)

    ops = casadi_ops()
    K = len(landmark_indices)
    camera_fields = camera_layout(K)
    c, s, qdot, q = (ca.SX.sym(name, N_JOINTS) for name in ("cos", "sin", "qdot", "q"))
    body, robot = ca.SX.sym("body", BODY.size), ca.SX.sym("robot", ROBOT.size)
    inverse_std = ca.SX.sym("inverse_std", STYLUS_RESIDUAL_SIZE)   # 1 / the robot's deviations (no divisions)
    meas = ca.SX.sym("measurement", MEASUREMENT.size)
    cam = ca.SX.sym("camera", camera_fields.size)
    pixels, weights = ca.SX.sym("pixels", 2 * K), ca.SX.sym("weights", K)

    entries = lambda v, n: [v[i] for i in range(n)]  # noqa: E731
    frames = packed_chain(entries(c, N_JOINTS), entries(s, N_JOINTS), BODY.entries(body, "lengths"),
                          BODY.part(body, "frames"))
    r = ca.vertcat(*packed_stylus_residual(ops, frames, entries(qdot, N_JOINTS), robot, meas))
    stylus = ca.Function("gp_pf_stylus", [c, s, qdot, body, robot, meas], [ca.sumsqr(r)])

    camera = camera_arguments(cam, camera_fields)
    std_px = camera_fields.entries(cam, "std_px")
    k = ca.vertcat(*keypoint_residual_values(ops, frames, camera, landmark_indices,
                                             [(pixels[2 * i], pixels[2 * i + 1]) for i in range(K)],
                                             entries(weights, K), std_px))
    keypoints = ca.Function("gp_pf_keypoints", [c, s, body, cam, pixels, weights], [ca.sumsqr(k)])

    # One Gauss-Newton step onto the stylus pose and twist (manifold_step), with the analytic
    # Jacobians (the geometric Jacobian of the stylus), not automatic differentiation of r.
    pose, std = r[0:6], ROBOT.entries(robot, "std")
    rotation_error = tuple(r[3 + i] * std[3 + i] for i in range(3))
    d_pose, d_twist = stylus_jacobian_values(ops, frames, ROBOT.columns(robot, "R_robot_world"), rotation_error,
                                             entries(inverse_std, STYLUS_RESIDUAL_SIZE))
    J_pose, J_twist = from_columns(d_pose), from_columns(d_twist)
    step = min_norm(J_pose, r[0:6], DAMPING)
    q_new = ca.fmin(ca.fmax(q - step, ca.DM(LOWER)), ca.DM(UPPER))
    dqdot = -min_norm(J_twist, r[6:12], DAMPING)
    left = r + ca.vertcat(J_pose @ (q_new - q), J_twist @ dqdot)
    project = ca.Function("gp_pf_project", [q, c, s, qdot, body, robot, inverse_std, meas],
                          cse([ca.densify(q_new), ca.densify(qdot + dqdot), ca.sumsqr(left)]))

    # One damped Gauss-Newton step of the inverse kinematics (ik_step): the stylus pose rows
    # times ``scales[0]``, the keypoint rows divided by ``scales[1]`` (multiplied by its
    # reciprocal ``scales[3]``, given, so that no division is left), damping ``scales[2]``.
    scales = ca.SX.sym("scales", 4)
    J_k = ca.vertcat(*[ca.horzcat(*row) for row in
                       keypoint_jacobian_values(ops, frames, camera, landmark_indices, entries(weights, K), std_px)])
    J_ik = ca.vertcat(scales[0] * J_pose, J_k * scales[3])
    r_ik = ca.vertcat(scales[0] * pose, k * scales[3])
    ik_step = solve_spd(J_ik.T @ J_ik + scales[2] * ca.SX.eye(N_JOINTS), J_ik.T @ r_ik)
    q_ik = ca.fmin(ca.fmax(q - ik_step, ca.DM(LOWER)), ca.DM(UPPER))
    ik = ca.Function("gp_pf_ik", [q, c, s, body, robot, inverse_std, meas, cam, pixels, weights, scales],
                     cse([ca.densify(q_ik), ca.sumsqr(r_ik), ca.densify(ca.reshape(J_pose.T, -1, 1)),
                             ca.densify(ca.reshape(J_k.T, -1, 1))]))
    return stylus, keypoints, project, ik

"""The shared model as CasADi functions: the same formulas, traced symbolically.

Nothing here re-states the model: each function feeds CasADi ``SX`` symbols to the scalar
definitions in :mod:`graphpose.model.kinematics`, :mod:`graphpose.model.camera`,
:mod:`graphpose.model.observations`, :mod:`graphpose.model.motion` and :mod:`graphpose.model.joints`. The
results give the NLP its expressions and the factor graph exact Jacobians
(``casadi.jacobian``). Segment lengths are inputs, so that a backend may estimate them.
"""

from __future__ import annotations

from graphpose.model.camera import CameraParameters
from graphpose.model.joints import N_JOINTS, limit_residual_values
from graphpose.model.kinematics import (
    LANDMARKS,
    SEGMENTS,
    BodyModel,
    ChainFrames,
    evaluate_chain,
    stylus_twist_of,
)
from graphpose.model.motion import STATE_SIZE, MotionModel, motion_residual_values
from graphpose.model.observations import (
    KeypointSensor,
    StylusSensor,
    keypoint_residual_values,
    stylus_residual_values,
)
from graphpose.model.ops import casadi_ops, columns_from_array, vec_from_array


def _ca():
    casadi_ops()  # raises the ImportError that names the extra
    import casadi

    return casadi


def _entries(x, n: int) -> list:
    return [x[i] for i in range(n)]


def _columns(M) -> tuple:
    """A 3x3 CasADi matrix as columns of scalars."""
    return tuple(tuple(M[i, j] for i in range(3)) for j in range(3))


def symbolic_chain(body: BodyModel, q, lengths) -> ChainFrames:
    """:func:`graphpose.model.kinematics.evaluate_chain` on CasADi symbols ``q`` (10) and ``lengths`` (5)."""
    ca = _ca()
    qs = _entries(q, N_JOINTS)
    return evaluate_chain([ca.cos(x) for x in qs], [ca.sin(x) for x in qs], _entries(lengths, len(SEGMENTS)),
                          columns_from_array(body.T_world_pelvis.rotation),
                          vec_from_array(body.T_world_pelvis.translation),
                          columns_from_array(body.T_grasp_stylus.rotation),
                          vec_from_array(body.T_grasp_stylus.translation))


def _vector(values):
    return _ca().vertcat(*values)


def forward_kinematics_function(body: BodyModel):
    """``(q[10], lengths[5]) -> (landmarks[3x6], stylus_position[3], stylus_rotation[3x3])``,
    world frame; landmark columns in :data:`graphpose.model.kinematics.LANDMARKS` order."""
    ca = _ca()
    q, lengths = ca.SX.sym("q", N_JOINTS), ca.SX.sym("lengths", len(SEGMENTS))
    frames = symbolic_chain(body, q, lengths)
    landmarks = ca.horzcat(*[_vector(p) for p in frames.landmarks])
    rotation = ca.horzcat(*[_vector(c) for c in frames.R_world_stylus])
    return ca.Function("forward_kinematics", [q, lengths],
                       [landmarks, _vector(frames.stylus_position), rotation],
                       ["q", "lengths"], ["landmarks", "stylus_position", "stylus_rotation"])


def stylus_twist_function(body: BodyModel):
    """``(q, qdot, lengths) -> twist[6]``: stylus-point linear velocity, then angular velocity (world)."""
    ca = _ca()
    q, qdot, lengths = ca.SX.sym("q", N_JOINTS), ca.SX.sym("qdot", N_JOINTS), ca.SX.sym("lengths", len(SEGMENTS))
    v, w = stylus_twist_of(symbolic_chain(body, q, lengths), _entries(qdot, N_JOINTS))
    return ca.Function("stylus_twist", [q, qdot, lengths], [_vector(list(v) + list(w))],
                       ["q", "qdot", "lengths"], ["twist"])


def stylus_residual_function(body: BodyModel, sensor: StylusSensor):
    """``(q, qdot, lengths, position[3], rotation[3x3], linear_velocity[3], angular_velocity[3])
    -> residual[12]``, whitened, robot frame (see :mod:`graphpose.model.observations`)."""
    ca = _ca()
    q, qdot, lengths = ca.SX.sym("q", N_JOINTS), ca.SX.sym("qdot", N_JOINTS), ca.SX.sym("lengths", len(SEGMENTS))
    p_m, R_m = ca.SX.sym("position", 3), ca.SX.sym("rotation", 3, 3)
    v_m, w_m = ca.SX.sym("linear_velocity", 3), ca.SX.sym("angular_velocity", 3)
    T_robot_world = sensor.T_world_robot.inverse()
    values = stylus_residual_values(
        casadi_ops(), symbolic_chain(body, q, lengths), _entries(qdot, N_JOINTS),
        columns_from_array(T_robot_world.rotation), vec_from_array(T_robot_world.translation),
        (tuple(_entries(p_m, 3)), _columns(R_m), tuple(_entries(v_m, 3)), tuple(_entries(w_m, 3))),
        sensor.std)
    return ca.Function("stylus_residual", [q, qdot, lengths, p_m, R_m, v_m, w_m], [_vector(values)],
                       ["q", "qdot", "lengths", "position", "rotation", "linear_velocity", "angular_velocity"],
                       ["residual"])


def keypoint_residual_function(body: BodyModel, sensor: KeypointSensor):
    """``(q, lengths, pixels[2K], weights[K]) -> residual[2K]``, whitened and weighted;
    ``pixels`` is (u0, v0, u1, v1, ...) in ``sensor.landmarks`` order."""
    ca = _ca()
    K = len(sensor.landmarks)
    q, lengths = ca.SX.sym("q", N_JOINTS), ca.SX.sym("lengths", len(SEGMENTS))
    pixels, weights = ca.SX.sym("pixels", 2 * K), ca.SX.sym("weights", K)
    camera: CameraParameters = sensor.camera.parameters()
    values = keypoint_residual_values(
        casadi_ops(), symbolic_chain(body, q, lengths), camera, sensor.landmark_indices,
        [(pixels[2 * k], pixels[2 * k + 1]) for k in range(K)], _entries(weights, K), sensor.std_px)
    return ca.Function("keypoint_residual", [q, lengths, pixels, weights], [_vector(values)],
                       ["q", "lengths", "pixels", "weights"], ["residual"])


def motion_residual_function(motion: MotionModel):
    """``(x0[20], x1[20], dt) -> residual[20]``, whitened (see :mod:`graphpose.model.motion`)."""
    ca = _ca()
    x0, x1, dt = ca.SX.sym("x0", STATE_SIZE), ca.SX.sym("x1", STATE_SIZE), ca.SX.sym("dt")
    values = motion_residual_values(_entries(x0, STATE_SIZE), _entries(x1, STATE_SIZE), dt,
                                    motion.acceleration_psd)
    return ca.Function("motion_residual", [x0, x1, dt], [_vector(values)], ["x0", "x1", "dt"], ["residual"])


def limit_residual_function(std: float):
    """``q[10] -> residual[10]``, the signed joint-limit hinge."""
    ca = _ca()
    q = ca.SX.sym("q", N_JOINTS)
    residual = _vector(limit_residual_values(casadi_ops(), _entries(q, N_JOINTS), std))
    return ca.Function("limit_residual", [q], [residual], ["q"], ["residual"])


__all__ = [
    "symbolic_chain", "forward_kinematics_function", "stylus_twist_function", "stylus_residual_function",
    "keypoint_residual_function", "motion_residual_function", "limit_residual_function", "LANDMARKS",
]

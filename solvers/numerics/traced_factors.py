"""The NLP's residuals: one CasADi function per factor type, traced from the shared model.

A factor type (motion, robot sample, camera frame) is a residual on two consecutive knots,
traced on ``SX`` symbols from the shared scalar definitions
(:func:`graphpose.model.kinematics.evaluate_chain`, :mod:`graphpose.model.observations`,
:mod:`graphpose.model.motion`), with its Jacobian with respect to the two knots and to the
session-wide unknowns it depends on (segment lengths, camera correction, the detector's constant
keypoint offsets, camera time offset).
Every constant of a
session (chair, stylus, robot base, camera, deviations, loss scale) is an input, so the C that
CasADi generates for a factor type serves every session: :class:`TracedFactors` compiles it
once per machine into a cached library (:func:`solvers.numerics.codegen.compile_cached`), or keeps
CasADi's virtual machine when there is no C compiler.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from graphpose.model.geometry import cayley_rotation
from graphpose.model.joints import N_JOINTS
from graphpose.model.kinematics import SEGMENTS
from graphpose.model.motion import STATE_SIZE, motion_residual_values, velocity_smoothness_values
from graphpose.model.observations import keypoint_residual_values
from graphpose.model.ops import Scalar, add, casadi_ops, matvec
from graphpose.model.parameters import (
    BODY,
    BODY_FRAMES,
    MEASUREMENT,
    ROBOT,
    Layout,
    body_parameters,
    camera_arguments,
    camera_layout,
    camera_parameters,
    packed_chain,
    packed_stylus_residual,
    robot_parameters,
)
from graphpose.model.problem import Problem
from graphpose.model.robust import RobustLoss
from graphpose.model.smoothing import (
    Attachment,
    SmoothingConfig,
    interpolated_values,
    interpolation_coefficient_values,
    robust_loss_values,
)
from solvers.numerics.codegen import casadi_source, compile_cached, compiler

INTERPOLATION = 8
"""Entries of the interpolation blocks of :func:`interpolated_state` (:func:`coefficients`)."""
CAMERA_CORRECTION = Layout((("cayley", 3), ("translation", 3)))
"""The camera correction unknown: a Cayley rotation vector and a translation, m."""
ROBOT_DATA = Layout((("interpolation", INTERPOLATION), ("measurement", MEASUREMENT)))
"""A robot sample's ``data`` row (:func:`robot_data`); its rotation stored by columns."""
ROBOT_PARAMS = Layout((("frames", BODY_FRAMES), ("robot", ROBOT)))
"""The robot factor type's ``params``."""


def keypoint_data_layout(n_where: int, n_keypoints: int, scaled: bool) -> Layout:
    """A camera frame's ``data`` row (:func:`frames_data`): where it lies between its knots
    (``n_where`` entries), the pixels, the detection weights and, when ``scaled``, the keypoints'
    pixels per metre."""
    scale = (("pixels_per_metre", n_keypoints),) if scaled else ()
    return Layout((("where", n_where), ("pixels", 2 * n_keypoints), ("weights", n_keypoints)) + scale)


def keypoint_params_layout(n_keypoints: int) -> Layout:
    """The keypoint factor type's ``params``: the body's transforms, the camera, the loss scale."""
    return Layout((("frames", BODY_FRAMES), ("camera", camera_layout(n_keypoints)), ("loss_scale", 1)))


def motion_params_layout(smooth: bool) -> Layout:
    """The motion factor type's ``params``: the acceleration PSDs (and the velocity smoothness deviations)."""
    return Layout((("acceleration_psd", N_JOINTS),) + ((("velocity_smoothness_std", N_JOINTS),) if smooth else ()))


def load_casadi():
    """The casadi module, or an ImportError that names the extra to install."""
    try:
        import casadi
    except ImportError as error:  # pragma: no cover - casadi is a declared extra
        raise ImportError("the NLP backend needs CasADi: pip install 'graphpose[casadi]'") from error
    return casadi


def interpolated_state(ca, xa, xb, c):
    """``x(tau)`` from the two knots and the per-joint 2x2 blocks ``c = [Lambda (row-major),
    Psi (row-major)]`` of graphpose.model.smoothing's attachment, through its
    :func:`graphpose.model.smoothing.interpolated_values`."""
    lam, psi = ((c[0], c[1]), (c[2], c[3])), ((c[4], c[5]), (c[6], c[7]))
    return ca.vertcat(*interpolated_values(lam, psi, xa[:N_JOINTS], xa[N_JOINTS:], xb[:N_JOINTS], xb[N_JOINTS:]))


def coefficients(att: Attachment) -> np.ndarray:
    """(8, n) interpolation blocks per observation, in :func:`interpolated_state` 's order."""
    n = len(att.interval)
    return np.concatenate([att.lam.reshape(n, 4), att.psi.reshape(n, 4)], axis=1).T


def robot_data(att: Attachment, measurement) -> np.ndarray:
    """(n, 26) rows of the robot factor type's ``data``: interpolation blocks
    (:func:`coefficients`), stylus position, rotation (by columns), linear and angular velocity."""
    m, n = measurement, len(att.interval)
    sample = MEASUREMENT.pack({"position": m.position, "rotation": np.swapaxes(m.rotation, 1, 2),
                               "linear_velocity": m.linear_velocity, "angular_velocity": m.angular_velocity}, n)
    return ROBOT_DATA.pack({"interpolation": coefficients(att).T, "measurement": sample}, n)


def keypoint_data(sp, where: np.ndarray | None = None, pixels_per_metre: np.ndarray | None = None) -> np.ndarray:
    """(C, w + 3 K [+ K]) rows of the keypoint factor type's ``data`` for the camera frames of ``sp``
    (a :class:`graphpose.model.smoothing.SmoothingProblem`): ``where`` (default: the interpolation
    blocks, :func:`coefficients`), the pixels (0 where not detected), the detection weights and,
    when the keypoint offsets are estimated, their scale to pixels (C, K)
    (:func:`solvers.numerics.consider.pixels_per_metre`)."""
    return frames_data(sp.problem.require_keypoints(), sp.camera_attachment, sp.pixels, sp.confidence, where,
                       pixels_per_metre)


def frames_data(sensor, att: Attachment, pixels: np.ndarray, confidence: np.ndarray, where: np.ndarray | None = None,
                pixels_per_metre: np.ndarray | None = None) -> np.ndarray:
    """:func:`keypoint_data` of camera frames attached by ``att`` with detections ``pixels`` (C, K, 2)
    and ``confidence`` (C, K) seen by ``sensor`` (a :class:`graphpose.model.observations.KeypointSensor`)."""
    C, K = confidence.shape
    weights = sensor.weights(pixels, confidence)                                 # (C, K)
    pixels = np.where(weights[..., None] > 0, pixels, 0.0).reshape(C, 2 * K)
    where = coefficients(att).T if where is None else where
    values = {"where": where, "pixels": pixels, "weights": weights}
    if pixels_per_metre is not None:
        values["pixels_per_metre"] = np.asarray(pixels_per_metre, dtype=float).reshape(C, K)
    return keypoint_data_layout(where.shape[1], K, pixels_per_metre is not None).pack(values, C)


def offset_coefficients(tau, dt, offset) -> list:
    """The 8 blocks of :func:`interpolated_state` at ``tau + offset`` in an interval ``dt`` long,
    as CasADi expressions of the camera time offset: graphpose.model.smoothing's one definition,
    :func:`graphpose.model.smoothing.interpolation_coefficient_values`, traced."""
    lam, psi = interpolation_coefficient_values(tau + offset, dt)
    return [c for m in (lam, psi) for row in m for c in row]


@dataclass(frozen=True, eq=False)
class FactorType:
    """One residual type on ``(x_k, x_k1, lengths, camera, offset, data, params, keypoint_offsets)``:
    its value and its (robust-weighted) Jacobian with respect to ``[x_k, x_k1]`` (and the
    session-wide unknowns it depends on, when they are estimated), the latter with the value as
    a second output (one pass of the generated code for both). ``params`` holds the session's
    constants (chair, stylus, robot base, camera, deviations), so that the compiled code serves
    every session; ``values`` is this problem's."""

    residual: object
    jacobian: object
    rows: int
    globals: np.ndarray
    """Indices, in the session-wide unknowns ``[lengths?, camera?, keypoint offsets?, time offset?]``,
    of the Jacobian's columns after the 40 of the two knots."""
    values: np.ndarray


def factor_types(problem: Problem, estimate_lengths: bool, robust: RobustLoss, robust_scale: float,
                  estimate_camera: bool = False, estimate_time_offset: bool = False,
                  estimate_keypoint_offsets: bool = False) -> dict:
    """The factor types of ``problem`` (``motion``, ``robot``, ``keypoint``), traced on CasADi
    symbols from the shared scalar definitions (:func:`graphpose.model.kinematics.evaluate_chain`,
    :mod:`graphpose.model.observations`, :mod:`graphpose.model.motion`) with every constant an input.

    With ``estimate_time_offset`` the keypoint factor's data start with the frame's nominal time
    in its interval and the interval's length, ``[tau, dt]``, instead of the 8 interpolation
    blocks, which it computes at ``tau + offset`` (:func:`offset_coefficients`).

    With ``estimate_keypoint_offsets`` the keypoint factor's data end with each keypoint's
    pixels per metre at the subject (:func:`keypoint_data`), and a detection is its landmark's
    projection plus the keypoint's offset (2 K unknowns, m per image axis, keypoint ``j // 2``,
    axis ``j % 2``) times that scale: :mod:`solvers.factor_graph.keypoint_offsets`' model, the scale held at
    the depths of the knot states the NLP is built at (:func:`solvers.nlp.solver.solve` builds it at
    the warm start, then once more at the solution)."""
    ca, ops = load_casadi(), casadi_ops()
    xa, xb = ca.SX.sym("xa", STATE_SIZE), ca.SX.sym("xb", STATE_SIZE)
    lengths, correction = ca.SX.sym("lengths", len(SEGMENTS)), ca.SX.sym("camera", CAMERA_CORRECTION.size)
    offset = ca.SX.sym("offset")
    K = len(problem.require_keypoints().landmarks) if problem.uses_keypoints else 0
    keypoint_offsets = ca.SX.sym("keypoint_offsets", 2 * K)
    entries = lambda v, n: [v[i] for i in range(n)]  # noqa: E731
    n_lengths = len(SEGMENTS) if estimate_lengths else 0
    n_camera = CAMERA_CORRECTION.size if estimate_camera else 0
    n_keypoint_offsets = 2 * K if estimate_keypoint_offsets else 0

    def factor(name, data, params, values, value, uses, row_weights=None):
        wrt, columns, tag = [xa, xb], [], ""
        if "lengths" in uses and estimate_lengths:
            wrt, columns, tag = wrt + [lengths], columns + list(range(n_lengths)), tag + "_L"
        if "camera" in uses and estimate_camera:
            wrt, columns, tag = wrt + [correction], columns + list(range(n_lengths, n_lengths + n_camera)), tag + "_C"
        if "keypoint_offsets" in uses and estimate_keypoint_offsets:
            first = n_lengths + n_camera
            wrt, columns = wrt + [keypoint_offsets], columns + list(range(first, first + n_keypoint_offsets))
            tag += "_B"
        if "offset" in uses and estimate_time_offset:
            wrt, columns = wrt + [offset], columns + [n_lengths + n_camera + n_keypoint_offsets]
            tag += "_T"
        J = ca.densify(ca.jacobian(value, ca.vertcat(*wrt)))
        if row_weights is not None:
            J = ca.mtimes(row_weights, J)
        inputs = [xa, xb, lengths, correction, offset, data, params, keypoint_offsets]
        names = ["xa", "xb", "lengths", "camera", "offset", "data", "params", "keypoint_offsets"]
        name = f"gp_nlp_{name}{tag}"
        return FactorType(ca.Function(f"{name}_residual", inputs, [value], names, ["residual"]),
                           ca.Function(f"{name}_jacobian", inputs, [J, value], names, ["jacobian", "residual"]),
                           value.numel(), np.array(columns, dtype=int), np.asarray(values, dtype=float))

    def chain(x, frames):                     # frames: a BODY_FRAMES vector
        q = x[:N_JOINTS]
        return packed_chain([ca.cos(q[i]) for i in range(N_JOINTS)], [ca.sin(q[i]) for i in range(N_JOINTS)],
                            entries(lengths, len(SEGMENTS)), frames)

    types = {}
    smooth = problem.motion.velocity_smoothness_std
    fields = motion_params_layout(smooth is not None)
    dt, params = ca.SX.sym("dt"), ca.SX.sym("params", fields.size)
    value = motion_residual_values(entries(xa, STATE_SIZE), entries(xb, STATE_SIZE), dt,
                                   fields.entries(params, "acceleration_psd"))
    values = {"acceleration_psd": problem.motion.acceleration_psd}
    if smooth is not None:
        value += velocity_smoothness_values(entries(xa, STATE_SIZE), entries(xb, STATE_SIZE),
                                            fields.entries(params, "velocity_smoothness_std"))
        values["velocity_smoothness_std"] = smooth
    types["motion"] = factor("motion" + ("_smooth" if smooth is not None else ""), dt, params, fields.pack(values),
                             ca.vertcat(*value), ())
    frames_values = BODY.part(body_parameters(problem.body), "frames")
    if problem.uses_stylus:
        data, params = ca.SX.sym("data", ROBOT_DATA.size), ca.SX.sym("params", ROBOT_PARAMS.size)
        x = interpolated_state(ca, xa, xb, ROBOT_DATA.part(data, "interpolation"))
        value = packed_stylus_residual(ops, chain(x, ROBOT_PARAMS.part(params, "frames")),
                                       entries(x[N_JOINTS:], N_JOINTS), ROBOT_PARAMS.part(params, "robot"),
                                       ROBOT_DATA.part(data, "measurement"), stored_by="columns")
        values = ROBOT_PARAMS.pack({"frames": frames_values, "robot": robot_parameters(problem.require_stylus())})
        types["robot"] = factor("robot", data, params, values, ca.vertcat(*value), ("lengths",))
    if problem.uses_keypoints:
        sensor = problem.require_keypoints()
        # Interpolation blocks (or, with a time offset, the frame's nominal [tau, dt]), pixels,
        # weights (and, with the keypoint offsets estimated, their pixels per metre).
        data_fields = keypoint_data_layout(2 if estimate_time_offset else INTERPOLATION, K, estimate_keypoint_offsets)
        fields, cam_fields = keypoint_params_layout(K), camera_layout(K)
        data, params = ca.SX.sym("data", data_fields.size), ca.SX.sym("params", fields.size)
        where = data_fields.part(data, "where")
        blocks = ca.vertcat(*offset_coefficients(where[0], where[1], offset)) if estimate_time_offset else where
        x = interpolated_state(ca, xa, xb, blocks)
        cam = fields.part(params, "camera")
        # The corrected extrinsics (an identity correction when the camera is not estimated).
        C = cayley_rotation(tuple(0.5 * c for c in CAMERA_CORRECTION.entries(correction, "cayley")))
        p = camera_arguments(cam, cam_fields)
        R0 = p.R_camera_world
        camera = p._replace(R_camera_world=(matvec(C, R0[0]), matvec(C, R0[1]), matvec(C, R0[2])),
                            t_camera_world=add(matvec(C, p.t_camera_world),
                                               CAMERA_CORRECTION.triple(correction, "translation")))
        pixels, weights = data_fields.part(data, "pixels"), data_fields.part(data, "weights")
        detected = [(pixels[2 * k], pixels[2 * k + 1]) for k in range(K)]
        if estimate_keypoint_offsets:      # the detection less its offset, in pixels at the subject
            scale = data_fields.part(data, "pixels_per_metre")
            detected = [(u - keypoint_offsets[2 * k] * scale[k], v - keypoint_offsets[2 * k + 1] * scale[k])
                        for k, (u, v) in enumerate(detected)]
        value = ca.vertcat(*keypoint_residual_values(
            ops, chain(x, fields.part(params, "frames")), camera, sensor.landmark_indices, detected,
            entries(weights, K), cam_fields.entries(cam, "std_px")))
        name = "keypoint_" + "_".join(map(str, sensor.landmark_indices)) + "_" + robust.replace("-", "_")
        values = fields.pack({"frames": frames_values, "camera": camera_parameters(sensor), "loss_scale": robust_scale})
        types["keypoint"] = factor(name, data, params, values, value,
                                   ("lengths", "camera", "keypoint_offsets", "offset"),
                                   robust_row_weights(ca, value, robust, fields.part(params, "loss_scale")))
    return types


def robust_row_weights(ca, value, kind: RobustLoss, c: Scalar):
    """``A`` (2K x 2K, block diagonal) with ``A^T A`` the robust loss's Hessian with respect to
    each keypoint's 2-vector ``r``, clipped to be positive semi-definite:
    ``rho'' = w I + 2 w'(s^2) r r^T`` (``w`` the IRLS weight), i.e. ``w`` across ``r`` and
    ``max(w + 2 w' s^2, 0)`` along it (Triggs et al. 2000, as Ceres corrects robust losses).
    Plain IRLS (``w I``) overstates the curvature along the residual of a down-weighted
    keypoint, which made IPOPT's last iterations converge only linearly. None for no loss."""
    if kind == "none":
        return None
    s2, scale = ca.SX.sym("s2"), ca.SX.sym("scale")
    _, w = robust_terms(ca, kind, s2, scale)
    weight = ca.Function("weight", [s2, scale], [w, ca.gradient(w, s2)])
    blocks = []
    for k in range(value.numel() // 2):
        r = value[2 * k:2 * k + 2]
        norm2 = ca.sumsqr(r)
        w_k, dw_k = weight(norm2, c)
        along = ca.sqrt(ca.fmax(w_k + 2 * dw_k * norm2, 0.0))
        u = r / ca.sqrt(norm2 + 1e-300)
        P = ca.mtimes(u, u.T)
        # At r = 0 (a missing keypoint, or an exact fit) the direction is undefined: w I there.
        blocks.append(ca.if_else(norm2 > 1e-24, ca.sqrt(w_k) * (ca.DM.eye(2) - P) + along * P,
                                 ca.sqrt(w_k) * ca.DM.eye(2)))
    return ca.diagcat(*blocks)


def robust_terms(ca, kind: RobustLoss, s2, c: Scalar):
    """CasADi ``rho(s^2)`` and IRLS weight (None for no loss): the shared definition,
    :func:`graphpose.model.smoothing.robust_loss_values`, traced."""
    rho, weight = robust_loss_values(casadi_ops(), kind, s2, c)
    return rho, (None if kind == "none" else weight)


# One NLP over a stretch of knots.


class TracedFactors(NamedTuple):
    """The factor types of a problem, compiled once for every window."""

    residual: dict
    jacobian: dict
    types: dict
    estimate_lengths: bool
    compiled: bool
    estimate_camera: bool = False
    estimate_time_offset: bool = False
    n_keypoint_offsets: int = 0
    """The detector's keypoint offsets estimated (2 per keypoint), 0 when not."""

    @property
    def n_keypoint_inputs(self) -> int:
        """Length of every factor function's ``keypoint_offsets`` input (2 per keypoint; zeros
        when the offsets are not estimated)."""
        return next(iter(self.types.values())).residual.size1_in("keypoint_offsets")

    @property
    def n_globals(self) -> int:
        """Session-wide unknowns ``[lengths (5)?, camera (6)?, keypoint offsets (2 K)?, time offset (1)?]``."""
        return (len(SEGMENTS) * self.estimate_lengths + 6 * self.estimate_camera + self.n_keypoint_offsets
                + self.estimate_time_offset)

    @classmethod
    def of(cls, problem: Problem, config: SmoothingConfig, estimate_lengths: bool, compile: str,
           estimate_camera: bool = False, estimate_time_offset: bool = False,
           estimate_keypoint_offsets: bool = False) -> TracedFactors:
        """The problem's factor types, as C compiled once per machine (cached, see
        :func:`compiled_library`) unless ``compile`` is ``"none"`` or no compiler is found
        (``"jit"`` then raises), else CasADi's virtual machine."""
        estimate_keypoint_offsets = estimate_keypoint_offsets and problem.uses_keypoints
        types = factor_types(problem, estimate_lengths, config.robust, config.robust_scale, estimate_camera,
                             estimate_time_offset, estimate_keypoint_offsets)
        residual = {k: t.residual for k, t in types.items()}
        jacobian = {k: t.jacobian for k, t in types.items()}
        compiled = False
        if compile != "none":
            if compiler() is None:
                if compile == "jit":
                    raise RuntimeError("compile='jit' needs a C compiler (gcc or cc on the PATH, or CC)")
            else:
                ca = load_casadi()
                for k, t in types.items():
                    library = compiled_library([t.residual, t.residual.reverse(1), t.jacobian])
                    residual[k] = ca.external(t.residual.name(), str(library))
                    jacobian[k] = ca.external(t.jacobian.name(), str(library))
                compiled = True
        n_offsets = 2 * len(problem.require_keypoints().landmarks) if estimate_keypoint_offsets else 0
        return cls(residual, jacobian, types, estimate_lengths, compiled, estimate_camera, estimate_time_offset,
                   n_offsets)


def compiled_library(functions):
    """The path of a shared library of CasADi-generated C for ``functions``, compiled once and cached on disk
    (keyed by the code, so any change of the model compiles anew)."""
    cc = compiler()
    if cc is None:
        raise RuntimeError("compiling the NLP's factor types needs a C compiler (gcc or cc on the PATH, or CC)")
    return compile_cached(casadi_source(functions, "gp_nlp.c"), cc)

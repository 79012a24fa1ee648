"""The particle filter's optional fast path: the shared residuals as compiled C, one call per update.

Nothing here re-states the model. The scalar definitions every backend evaluates
(:func:`graphpose.model.kinematics.evaluate_chain`, :mod:`graphpose.model.observations`) are
traced on CasADi ``SX`` symbols with the cosines and sines of the joint angles and every model
constant as inputs (:mod:`graphpose.model.parameters`), so that one compiled library serves
every subject and session. Four per-particle functions:

- ``stylus``: the sum of squares of the whitened stylus residual (the bootstrap robot update);
- ``keypoints``: the sum of squares of the whitened keypoint residuals (the camera update);
- ``project``: one Gauss-Newton step of the manifold proposal, the numpy path's
  (:meth:`solvers.pf.filter.ParticleFilter._manifold_steps`), with the analytic Jacobians of
  :func:`graphpose.model.observations.stylus_jacobian_values` (fewer operations than automatic
  differentiation through the chain);
- ``ik``: one damped Gauss-Newton step of the reset's inverse kinematics
  (:func:`solvers.pf.reset.ik_step`), with the stylus pose rows' and the keypoints' analytic
  Jacobians (:func:`graphpose.model.observations.keypoint_jacobian_values`).

Each runs over the particles in a C loop (:mod:`solvers.numerics.batched`: any memory layout,
SIMD lanes where the host has AVX, the joint angles' cosines and sines computed in the loop).
The same library holds hand-written kernels (kernels/*.c) for the filter's numpy work that is
not the model's residuals, each bit-identical to the numpy code it replaces (numpy's operations
in numpy's order, no fused multiply-adds; tests/test_particle_filter.py compares bit for bit):
the prediction (:meth:`CompiledModel.predict`), resampling with roughening
(:meth:`CompiledModel.roughen`) and systematic resampling (:meth:`CompiledModel.systematic`); the
random draws stay numpy's, in the same order. The float32 option's Box-Muller transform
(:meth:`CompiledModel.box_muller`) uses glibc's vector log / cos / sin and so matches numpy's to
a few float32 ulp only. The library is compiled once per host and source and cached
(:func:`solvers.numerics.codegen.compile_cached`). Without CasADi or a C compiler
:func:`compiled_model` returns None and the filter stays on numpy.
"""

from __future__ import annotations

import ctypes
from functools import cache
from pathlib import Path

import numpy as np

from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.kinematics import evaluate_chain
from graphpose.model.observations import (
    STYLUS_RESIDUAL_SIZE,
    keypoint_jacobian_values,
    keypoint_residual_values,
    stylus_jacobian_values,
    stylus_residual_values,
)
from graphpose.model.parameters import (
    BODY,
    MEASUREMENT,
    ROBOT,
    body_frames_arguments,
    camera_arguments,
    camera_layout,
)
from solvers.numerics.batched import BatchedFunctions, batched_source, compile_batched
from solvers.numerics.codegen import compiler, include
from solvers.numerics.symbolic_linalg import cse, from_columns, min_norm, solve_spd

DAMPING = 1e-6
"""Levenberg damping of the manifold proposal's minimum-norm steps (both paths use it)."""
_FLOAT64 = np.dtype(np.float64)
_KERNELS = "solvers.pf"
_LOWER, _UPPER = (np.ascontiguousarray(v, dtype=float) for v in (LOWER, UPPER))


def traced_functions(landmark_indices: tuple[int, ...]):
    """The CasADi functions the compiled model is generated from, traced from the shared scalar
    definitions (for keypoints at ``landmark_indices``)."""
    import casadi as ca

    from graphpose.model.ops import casadi_ops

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
    frames = evaluate_chain(entries(c, N_JOINTS), entries(s, N_JOINTS), BODY.entries(body, "lengths"),
                            *body_frames_arguments(BODY.part(body, "frames")))
    measured = (MEASUREMENT.triple(meas, "position"), MEASUREMENT.columns(meas, "rotation"),
                MEASUREMENT.triple(meas, "linear_velocity"), MEASUREMENT.triple(meas, "angular_velocity"))
    R_rw, std = ROBOT.columns(robot, "R_robot_world"), ROBOT.entries(robot, "std")
    r = ca.vertcat(*stylus_residual_values(ops, frames, entries(qdot, N_JOINTS), R_rw,
                                           ROBOT.triple(robot, "t_robot_world"), measured, std))
    stylus = ca.Function("gp_pf_stylus", [c, s, qdot, body, robot, meas], [ca.sumsqr(r)])

    camera = camera_arguments(cam, camera_fields)
    std_px = camera_fields.entries(cam, "std_px")
    k = ca.vertcat(*keypoint_residual_values(ops, frames, camera, landmark_indices,
                                             [(pixels[2 * i], pixels[2 * i + 1]) for i in range(K)],
                                             entries(weights, K), std_px))
    keypoints = ca.Function("gp_pf_keypoints", [c, s, body, cam, pixels, weights], [ca.sumsqr(k)])

    # One Gauss-Newton step of the manifold proposal (the numpy path's _project).
    # The Jacobians are the analytic ones of the numpy path (the geometric Jacobian of the stylus,
    # graphpose.model.observations.stylus_jacobian_values), not automatic differentiation of r.
    pose = r[0:6]
    rotation_error = tuple(r[3 + i] * std[3 + i] for i in range(3))
    d_pose, d_twist = stylus_jacobian_values(ops, frames, R_rw, rotation_error,
                                             entries(inverse_std, STYLUS_RESIDUAL_SIZE))
    J_pose, J_twist = from_columns(d_pose), from_columns(d_twist)
    step = min_norm(J_pose, r[0:6], DAMPING)
    q_new = ca.fmin(ca.fmax(q - step, ca.DM(LOWER)), ca.DM(UPPER))
    dqdot = -min_norm(J_twist, r[6:12], DAMPING)
    left = r + ca.vertcat(J_pose @ (q_new - q), J_twist @ dqdot)
    project = ca.Function("gp_pf_project", [q, c, s, qdot, body, robot, inverse_std, meas],
                          cse([ca.densify(q_new), ca.densify(qdot + dqdot), ca.sumsqr(left)]))

    # One damped Gauss-Newton step of the reset's inverse kinematics (the numpy path's
    # solvers.pf.reset.ik_step): the stylus pose rows times ``scales[0]``, the keypoint rows
    # divided by ``scales[1]`` (the filter's likelihood inflation; multiplied by its reciprocal
    # ``scales[3]``, given, so that no division is left), damping ``scales[2]``.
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


def library_source(functions, vectorise: bool = True, mvec: bool = False) -> str:
    """The C of the filter's library: ``functions`` looped over particles
    (:func:`solvers.numerics.batched.batched_source`, SIMD lanes with ``vectorise``, libmvec's
    trig with ``mvec``) and the hand-written kernels (kernels/*.c)."""
    kernels = "".join(include(_KERNELS, name) for name in ("motion.c", "roughen.c", "systematic.c", "box_muller.c"))
    return batched_source(functions, "gp_pf_model.c", vectorise, mvec, kernels)


class CompiledModel(BatchedFunctions):
    """The compiled per-particle functions, looped over a batch in C, and the filter's kernels."""

    def __init__(self, library: Path, functions):
        super().__init__(library, functions)
        i64, ptr, double = ctypes.c_longlong, ctypes.c_void_p, ctypes.c_double
        self._motion = self.kernel("gp_pf_motion", [i64, i64, ptr, i64, i64, ptr, i64, i64, ptr, ptr, ptr, ptr,
                                                    ctypes.c_int])
        self._roughen = self.kernel("gp_pf_roughen", [i64, ptr, i64, i64] + [ptr] * 3 + [double] * 2 + [ptr] * 5
                                    + [double] + [ptr] * 2)
        self._systematic = self.kernel("gp_pf_systematic", [i64, ptr, double, ptr, ptr])
        self._box_muller = self.kernel("gp_pf_box_muller", [i64, i64, ptr, ptr])

    def predict(self, x: np.ndarray, noise: np.ndarray, chunk: int, factors, clip: bool) -> np.ndarray:
        """The motion model's draw for every state in ``x`` (N, 20), float64, any layout: ``q' = q +
        dt qdot + a n1``, ``qdot' = qdot + b n1 + c n2`` with ``factors = (dt, a, b, c)`` from
        :meth:`graphpose.model.motion.MotionModel.sample_factors`, then, with ``clip``, the joint angles
        clipped to the limits as ``np.clip`` does; numpy's operations in numpy's order, no fused
        multiply-adds: bit-identical to ``MotionModel.sample`` and ``np.clip``. ``noise`` (20 N,)
        float64: per chunk of ``chunk`` particles (the last one shorter), its ``n1`` then ``n2``
        as (10, m) row-major blocks. Returns the new states (N, 20), Fortran-ordered."""
        n = len(x)
        if x.dtype is not _FLOAT64 or x.shape != (n, 2 * N_JOINTS) or x.strides[0] % 8 or x.strides[1] % 8:
            raise ValueError(f"compiled predict: bad states {x.dtype} {x.shape}")
        if noise.dtype is not _FLOAT64 or noise.shape != (2 * N_JOINTS * n,) or not noise.flags.c_contiguous:
            raise ValueError(f"compiled predict: bad noise {noise.dtype} {noise.shape}")
        dt, a, b, c = factors
        packed = np.concatenate([[dt], a, b, c]).astype(float, copy=False)
        out = np.empty((n, 2 * N_JOINTS), order="F")
        self._motion(n, chunk, x.ctypes.data, x.strides[0] // 8, x.strides[1] // 8, out.ctypes.data, 1, n,
                     noise.ctypes.data, packed.ctypes.data, _LOWER.ctypes.data, _UPPER.ctypes.data, int(clip))
        return out

    def box_muller(self, uniforms: np.ndarray, out: np.ndarray) -> None:
        """:class:`solvers.numerics.normals.Float32Normals`' transform of ``2 half`` float32
        ``uniforms`` into the first ``out.size`` standard normals, written to ``out`` (float64,
        C-contiguous, at most ``2 half`` entries) in its order; float32 arithmetic as numpy's, glibc's
        vector log / cos / sin (a few float32 ulp from numpy's)."""
        if uniforms.dtype != np.float32 or uniforms.ndim != 1 or len(uniforms) % 2 or not uniforms.flags.c_contiguous:
            raise ValueError(f"compiled box_muller: bad uniforms {uniforms.dtype} {uniforms.shape}")
        if out.dtype is not _FLOAT64 or not out.flags.c_contiguous or out.size > len(uniforms):
            raise ValueError(f"compiled box_muller: bad output {out.dtype} {out.shape}")
        self._box_muller(len(uniforms) // 2, out.size, uniforms.ctypes.data, out.ctypes.data)

    def systematic(self, weights: np.ndarray, u: float) -> np.ndarray:
        """:func:`solvers.numerics.resampling.systematic`'s ancestors (N,) for normalised ``weights`` (N,)
        and its uniform draw ``u``, by one merge instead of a binary search per particle: the
        same indices."""
        weights = np.ascontiguousarray(weights, dtype=float)
        if weights.ndim != 1:
            raise ValueError(f"compiled systematic: bad weights {weights.shape}")
        n = len(weights)
        out, cumulative = np.empty(n, dtype=np.intp), np.empty(n)
        self._systematic(n, weights.ctypes.data, float(u), out.ctypes.data, cumulative.ctypes.data)
        return out

    def roughen(self, x: np.ndarray, ancestors: np.ndarray, z: np.ndarray, factor: float, rate: float,
                scale: np.ndarray, preserved: np.ndarray | None = None, noise: np.ndarray | None = None,
                mean: np.ndarray | None = None, hsd: np.ndarray | None = None, shrink: float = 1.0) -> np.ndarray:
        """Resampling with roughening, as :meth:`solvers.pf.filter.ParticleFilter._resample`'s
        numpy code does it, bit for bit: the ancestors' states ``x[ancestors]``, then ``x + z.T *
        spread`` with ``spread = np.ptp(x, axis=0) * factor * rate * scale``; for the ``preserved``
        coordinates (boolean (20,), with ``noise`` (k, N), ``mean`` and ``hsd`` (k,)) then ``mean +
        shrink * (x - mean) + hsd * noise.T``; then the joint angles clipped to the limits.
        ``x`` (N, 20) float64 any layout, ``ancestors`` (N,) indices, ``z`` (20, N) row-major.
        Returns the new states (N, 20), Fortran-ordered."""
        n = len(ancestors)
        if x.dtype is not _FLOAT64 or x.ndim != 2 or x.shape[1] != 2 * N_JOINTS or x.strides[0] % 8 or x.strides[1] % 8:
            raise ValueError(f"compiled roughen: bad states {x.dtype} {x.shape}")
        ancestors = np.ascontiguousarray(ancestors, dtype=np.int64)
        if n and not (0 <= ancestors.min() and ancestors.max() < len(x)):
            raise ValueError("compiled roughen: ancestor out of range")
        z = np.ascontiguousarray(z, dtype=float)
        if z.shape != (2 * N_JOINTS, n):
            raise ValueError(f"compiled roughen: bad normals {z.shape}")
        keep = np.full(2 * N_JOINTS, -1, dtype=np.int64)
        if preserved is not None and np.any(preserved):
            keep[np.flatnonzero(preserved)] = np.arange(int(np.count_nonzero(preserved)))
            noise, mean, hsd = (np.ascontiguousarray(a, dtype=float) for a in (noise, mean, hsd))
            k = int(np.count_nonzero(preserved))
            if noise.shape != (k, n) or mean.shape != (k,) or hsd.shape != (k,):
                raise ValueError("compiled roughen: bad preserved-kernel inputs")
        else:
            noise = mean = hsd = np.zeros(1)
        scale = np.ascontiguousarray(scale, dtype=float)
        if scale.shape != (2 * N_JOINTS,):
            raise ValueError(f"compiled roughen: bad scale {scale.shape}")
        out = np.empty((n, 2 * N_JOINTS), order="F")
        self._roughen(n, x.ctypes.data, x.strides[0] // 8, x.strides[1] // 8, ancestors.ctypes.data,
                      out.ctypes.data, z.ctypes.data, float(factor), float(rate), scale.ctypes.data,
                      keep.ctypes.data, noise.ctypes.data, mean.ctypes.data, hsd.ctypes.data, float(shrink),
                      _LOWER.ctypes.data, _UPPER.ctypes.data)
        return out

    def _inverse_std(self, robot: np.ndarray) -> np.ndarray:
        """:func:`_inverse_std` of a shared ``robot`` vector, the same array while the vector is."""
        return self.derived(("inverse_std", id(robot)), lambda: _inverse_std(robot), robot)

    def _ik_scales(self, scales) -> np.ndarray:
        return self.derived(("ik_scales",) + tuple(float(v) for v in scales[:3]), lambda: _ik_input_scales(scales))

    def stylus_sum_of_squares(self, trig: np.ndarray | None, x: np.ndarray, body, robot, measurement,
                              single: bool = False) -> np.ndarray:
        """(N,) sum of squares of the whitened stylus residual. ``trig`` (N, 20): cos then sin
        of the joint angles, or None: computed in the loop from ``x``'s (in float32 if
        ``single``); ``x`` (N, 20) the states; float64, any layout."""
        out = np.empty((len(x), 1))
        trig_in, angles = _trig_arguments(trig, x, single)
        self.call("gp_pf_stylus", len(x), [*trig_in, (x, N_JOINTS), (body, None), (robot, None),
                                            (measurement, None)], [(out, 0)], angles)
        return out[:, 0]

    def keypoint_sum_of_squares(self, trig: np.ndarray | None, body, camera, pixels, weights,
                                q: np.ndarray | None = None, single: bool = False) -> np.ndarray:
        """(N,) sum of squares of the whitened, weighted keypoint residuals; ``trig`` None: the
        cosines and sines computed in the loop from ``q`` (N, >= 10), the joint angles first."""
        given = trig if trig is not None else q
        if given is None:
            raise ValueError("keypoint_sum_of_squares: give the joint angles' cosines and sines (trig) or the angles q")
        n = len(given)
        out = np.empty((n, 1))
        trig_in, angles = _trig_arguments(trig, given, single)
        self.call("gp_pf_keypoints", n, [*trig_in, (body, None), (camera, None), (pixels, None),
                                          (weights, None)], [(out, 0)], angles)
        return out[:, 0]

    def project(self, trig: np.ndarray | None, x: np.ndarray, body, robot, measurement, single: bool = False):
        """One manifold step: the new states (N, 20), in ``x``'s memory order, and the sum of
        squares of the residual left (N,); ``trig`` None: computed in the loop from ``x``."""
        n = len(x)
        x_new = np.empty((n, 2 * N_JOINTS), order="F" if x.flags.f_contiguous else "C")
        left = np.empty((n, 1))
        trig_in, angles = _trig_arguments(trig, x, single)
        self.call("gp_pf_project", n, [(x, 0), *trig_in, (x, N_JOINTS), (body, None), (robot, None),
                                        (self._inverse_std(robot), None), (measurement, None)],
                   [(x_new, 0), (x_new, N_JOINTS), (left, 0)], angles)
        return x_new, left[:, 0]

    def ik_step(self, q: np.ndarray, trig: np.ndarray | None, body, robot, measurement, camera, pixels, weights,
                scales) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One Gauss-Newton step of the reset's inverse kinematics for M postures ``q`` (M, 10):
        the new postures (M, 10), the cost at ``q`` (M,), the whitened stylus pose Jacobian
        (M, 6, 10) and the keypoint Jacobian (M, 2K, 10) at ``q`` (see
        :func:`solvers.pf.reset.ik_step`, the numpy path); ``trig`` None: computed in the loop
        (float64)."""
        n, K2 = len(q), len(pixels)
        q_new, cost = np.empty((n, N_JOINTS)), np.empty((n, 1))
        J_pose, J_k = np.empty((n, 6 * N_JOINTS)), np.empty((n, K2 * N_JOINTS))
        trig_in, angles = _trig_arguments(trig, q, False)
        self.call("gp_pf_ik", n, [(q, 0), *trig_in, (body, None), (robot, None),
                                   (self._inverse_std(robot), None), (measurement, None), (camera, None),
                                   (pixels, None), (weights, None), (self._ik_scales(scales), None)],
                   [(q_new, 0), (cost, 0), (J_pose, 0), (J_k, 0)], angles)
        return q_new, cost[:, 0], J_pose.reshape(n, 6, N_JOINTS), J_k.reshape(n, K2, N_JOINTS)


def _trig_arguments(trig: np.ndarray | None, angles: np.ndarray, single: bool):
    """The ``cos`` / ``sin`` input entries and the ``angles`` argument of :meth:`CompiledModel.call`:
    the given (N, 20) cosines and sines, or the joint angles (columns 0-9 of ``angles``)."""
    if trig is not None:
        return ((trig, 0), (trig, N_JOINTS)), None
    return ((None, None), (None, None)), (angles, 0, 2 if single else 1)


def _inverse_std(robot: np.ndarray) -> np.ndarray:
    """The reciprocals of the deviations in a :data:`graphpose.model.parameters.ROBOT` vector."""
    return 1.0 / ROBOT.part(robot, "std")


def _ik_input_scales(scales) -> np.ndarray:
    """The IK step's ``scales`` input: the three scales and the reciprocal of the inflation."""
    return np.array([scales[0], scales[1], scales[2], 1.0 / scales[1]], dtype=float)


@cache
def _model(landmark_indices: tuple[int, ...]) -> CompiledModel | None:
    cc = compiler()
    if cc is None:
        return None
    try:
        import casadi  # noqa: F401  (optional: without it the filter runs in numpy)
    except ImportError:
        return None
    functions = traced_functions(landmark_indices)
    return compile_batched(lambda vectorise, mvec: library_source(functions, vectorise, mvec), cc,
                           lambda library: CompiledModel(library, functions))


def compiled_model(landmark_indices: tuple[int, ...]) -> CompiledModel | None:
    """The compiled functions for keypoints at these landmark indices, or None when CasADi or a
    C compiler is missing (the filter then uses numpy)."""
    return _model(tuple(int(i) for i in landmark_indices))

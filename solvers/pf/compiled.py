"""The particle filter's optional fast path: the shared model as compiled C, one call per update.

Nothing here re-states the model: the per-particle functions are the model's traced ones
(:func:`graphpose.model.traced.traced_functions`: the stylus and keypoint sums of squares, the
manifold step and the inverse-kinematics step, every model constant an input), so that one
compiled library serves every subject and session. Each runs over the particles in a C loop
(:mod:`solvers.numerics.batched`: any memory layout, SIMD lanes where the host has AVX, the joint
angles' cosines and sines computed in the loop). The same library holds the hand-written
kernels of the filter's other numpy work (:mod:`solvers.numerics.particle_kernels`). The library
is compiled once per host and source and cached (:func:`solvers.numerics.codegen.compile_cached`).
Without CasADi or a C compiler :func:`compiled_model` returns None and the filter stays on numpy.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from graphpose.model.joints import N_JOINTS
from graphpose.model.parameters import ROBOT
from graphpose.model.traced import traced_functions
from solvers.numerics.batched import batched_source, compile_batched
from solvers.numerics.codegen import compiler
from solvers.numerics.particle_kernels import ParticleKernels, kernels_source

__all__ = ["CompiledModel", "compiled_model", "library_source", "traced_functions"]


def library_source(functions, vectorise: bool = True, mvec: bool = False) -> str:
    """The C of the filter's library: ``functions`` looped over particles
    (:func:`solvers.numerics.batched.batched_source`, SIMD lanes with ``vectorise``, libmvec's
    trig with ``mvec``) and the hand-written kernels (:func:`solvers.numerics.particle_kernels.kernels_source`)."""
    return batched_source(functions, "gp_pf_model.c", vectorise, mvec, kernels_source())


class CompiledModel(ParticleKernels):
    """The compiled per-particle functions, looped over a batch in C, and the filter's kernels."""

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
        :func:`graphpose.model.inverse_kinematics.ik_step`, the numpy path); ``trig`` None: computed in the loop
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

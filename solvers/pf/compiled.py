"""The particle filter's optional fast path: the shared residuals as compiled C, one call per update.

Nothing here re-states the model. The scalar definitions that every backend evaluates
(:func:`graphpose.model.kinematics.evaluate_chain`, :func:`graphpose.model.observations.stylus_residual_values`,
:func:`graphpose.model.observations.keypoint_residual_values`) are traced on CasADi ``SX`` symbols,
as :mod:`graphpose.model.symbolic` does; the only differences are what is an input: the cosines
and sines of the joint angles (computed by the loop, below, or given) and
every model constant (segment lengths, chair and stylus transforms, camera, robot base,
deviations), so that one compiled library serves every subject and session. CasADi
generates C for four per-particle functions:

- ``stylus``: the sum of squares of the whitened stylus residual (the bootstrap robot update);
- ``keypoints``: the sum of squares of the whitened keypoint residuals (the camera update);
- ``project``: one Gauss-Newton step of the manifold proposal, exactly the numpy path's
  (:meth:`solvers.pf.filter.ParticleFilter._project`): the minimum-norm damped pose
  correction in q, clipped to the joint limits, the twist correction in qdot, and the sum of
  squares of the residual left to first order. Its Jacobians are the numpy path's analytic
  ones, traced from their scalar definitions (:func:`graphpose.model.observations.stylus_jacobian_values`:
  the geometric Jacobian of the stylus, ``axes[i] x (p - origins[i])`` and ``axes[i]``), not
  automatic differentiation through the chain (which took 1.8x the instructions);
- ``ik``: one damped Gauss-Newton step of the reset's inverse kinematics (stylus pose and
  keypoints together, :func:`solvers.pf.reset.ik_step`), with the Jacobians it used: the same
  stylus pose rows and the keypoints' (:func:`graphpose.model.observations.keypoint_jacobian_values`:
  the projection's 2x3 derivative times each landmark's point Jacobian; 2x fewer instructions
  than automatic differentiation). tests/test_pf_compiled.py checks both against CasADi's
  automatic differentiation of the residuals and the numpy Jacobians.

A C loop over the particles (appended to the generated code) calls each one, gathering each
particle's entries from arrays of any memory layout (the filter keeps its particles with each
coordinate contiguous, see :class:`solvers.pf.filter.ParticleFilter`). Where the host has
AVX (AVX-512: 8 particles, AVX: 4) the loop runs the particles in SIMD lanes through a vector
copy of each function (:func:`_vector_body`: CasADi's straight-line C rewritten on GCC vector
types, the same operations lane by lane; sqrt is IEEE, the other functions are libm's per lane,
so only the compiler's fused multiply-adds may round differently, ~1e-15), 2.5-4x faster; the
remainder of a batch, and hosts without AVX, go through the scalar function. The loop also
computes each particle's joint-angle cosines and sines (the functions' ``cos`` / ``sin``
inputs) from its state unless they are given (``trig``): libm for the scalar particles, glibc's
vector cos / sin (libmvec, max 4 ulp; ~10x faster than libm or numpy, which removes numpy's
separate pass and its (N, 20) temporary) for the SIMD lanes where the library links it, else
libm per lane; ``single``: cosf / sinf of the angle rounded to float32 (the filter's
``precision="float32"``). tests/test_pf_compiled.py checks these against numpy's.

Hand-written loops in the same library do the filter's numpy work that is not the model's
residuals, each bit-identical to the numpy code it replaces (numpy's operations in numpy's
order, compiled without fused multiply-adds, ``GP_EXACT``; tests/test_particle_filter.py
compares bit for bit, NaN, infinities and signed zeros included): the prediction
(:meth:`CompiledModel.predict`: the motion model's step with the factors
:meth:`graphpose.model.motion.MotionModel.sample_factors` gives, and the manifold proposal's clip),
resampling with roughening (:meth:`CompiledModel.roughen`) and systematic resampling
(:meth:`CompiledModel.systematic`); the random draws stay numpy's, in the same order. The
float32 option's Box-Muller transform (:meth:`CompiledModel.box_muller`) uses glibc's vector
log / cos / sin and so matches numpy's to a few float32 ulp only. gcc compiles
the file once into a shared library cached on disk (``GRAPHPOSE_CACHE`` or
``~/.cache/graphpose``), keyed by a hash of the source, the compiler command and the host, and
``ctypes`` calls it. Without CasADi or a C compiler :func:`compiled_model` returns None and the
filter stays on numpy; tests/test_particle_filter.py checks that both paths agree.
"""

from __future__ import annotations

import ctypes
import re
import threading
from functools import lru_cache
from pathlib import Path
from subprocess import CalledProcessError

import numpy as np

from graphpose.model.joints import LOWER, N_JOINTS, UPPER
from graphpose.model.kinematics import evaluate_chain
from graphpose.model.observations import (
    keypoint_jacobian_values,
    keypoint_residual_values,
    stylus_jacobian_values,
    stylus_residual_values,
)
from graphpose.model.parameters import columns_from_flat, triple_from_flat
from solvers.numerics.codegen import casadi_source, compile_cached, compiler, load_library

DAMPING = 1e-6
"""Levenberg damping of the manifold proposal's minimum-norm steps (both paths use it)."""
_BODY_SIZE = 5 + 9 + 3 + 9 + 3
_ADDRESS_CACHE = 32
_FLOAT64 = np.dtype(np.float64)
_ROBOT_SIZE = 9 + 3 + 12
_LOWER, _UPPER = (np.ascontiguousarray(v, dtype=float) for v in (LOWER, UPPER))


def _functions(landmark_indices: tuple[int, ...]):
    """The CasADi functions, traced from the shared scalar definitions."""
    import casadi as ca

    from graphpose.model.camera import CameraParameters
    from graphpose.model.ops import casadi_ops

    ops = casadi_ops()
    K = len(landmark_indices)
    c, s, qdot, q = (ca.SX.sym(name, N_JOINTS) for name in ("cos", "sin", "qdot", "q"))
    body, robot = ca.SX.sym("body", _BODY_SIZE), ca.SX.sym("robot", _ROBOT_SIZE)
    inverse_std = ca.SX.sym("inverse_std", 12)    # 1 / the robot's deviations (an input: no divisions)
    meas = ca.SX.sym("measurement", 18)
    cam = ca.SX.sym("camera", 4 + 12 + 12 + K)
    pixels, weights = ca.SX.sym("pixels", 2 * K), ca.SX.sym("weights", K)

    entries = lambda v, n: [v[i] for i in range(n)]  # noqa: E731
    frames = evaluate_chain(entries(c, N_JOINTS), entries(s, N_JOINTS), entries(body, 5),
                            columns_from_flat(body, 5), triple_from_flat(body, 14), columns_from_flat(body, 17),
                            triple_from_flat(body, 26))
    measured = (triple_from_flat(meas, 0), columns_from_flat(meas, 3), triple_from_flat(meas, 12),
                triple_from_flat(meas, 15))
    R_rw, std = columns_from_flat(robot, 0), [robot[12 + i] for i in range(12)]
    r = ca.vertcat(*stylus_residual_values(ops, frames, entries(qdot, N_JOINTS), R_rw, triple_from_flat(robot, 9),
                                           measured, std))
    stylus = ca.Function("gp_pf_stylus", [c, s, qdot, body, robot, meas], [ca.sumsqr(r)])

    camera = CameraParameters(cam[0], cam[1], cam[2], cam[3], tuple(cam[4 + i] for i in range(12)),
                              columns_from_flat(cam, 16), triple_from_flat(cam, 25))
    std_px = [cam[28 + i] for i in range(K)]
    k = ca.vertcat(*keypoint_residual_values(ops, frames, camera, landmark_indices,
                                             [(pixels[2 * i], pixels[2 * i + 1]) for i in range(K)],
                                             entries(weights, K), std_px))
    keypoints = ca.Function("gp_pf_keypoints", [c, s, body, cam, pixels, weights], [ca.sumsqr(k)])

    # One Gauss-Newton step of the manifold proposal (the numpy path's _project).
    # The Jacobians are the analytic ones of the numpy path (the geometric Jacobian of the stylus,
    # graphpose.model.observations.stylus_jacobian_values), not automatic differentiation of r.
    pose = r[0:6]
    rotation_error = tuple(r[3 + i] * std[3 + i] for i in range(3))
    d_pose, d_twist = stylus_jacobian_values(ops, frames, R_rw, rotation_error, entries(inverse_std, 12))
    J_pose, J_twist = _from_columns(d_pose), _from_columns(d_twist)
    step = _min_norm(J_pose, r[0:6])
    q_new = ca.fmin(ca.fmax(q - step, ca.DM(LOWER)), ca.DM(UPPER))
    dqdot = -_min_norm(J_twist, r[6:12])
    left = r + ca.vertcat(J_pose @ (q_new - q), J_twist @ dqdot)
    project = ca.Function("gp_pf_project", [q, c, s, qdot, body, robot, inverse_std, meas],
                          ca.cse([ca.densify(q_new), ca.densify(qdot + dqdot), ca.sumsqr(left)]))

    # One damped Gauss-Newton step of the reset's inverse kinematics (the numpy path's
    # solvers.pf.reset.ik_step): the stylus pose rows times ``scales[0]``, the keypoint rows
    # divided by ``scales[1]`` (the filter's likelihood inflation; multiplied by its reciprocal
    # ``scales[3]``, given, so that no division is left), damping ``scales[2]``.
    scales = ca.SX.sym("scales", 4)
    J_k = ca.vertcat(*[ca.horzcat(*row) for row in
                       keypoint_jacobian_values(ops, frames, camera, landmark_indices, entries(weights, K), std_px)])
    J_ik = ca.vertcat(scales[0] * J_pose, J_k * scales[3])
    r_ik = ca.vertcat(scales[0] * pose, k * scales[3])
    ik_step = _solve_spd(J_ik.T @ J_ik + scales[2] * ca.SX.eye(N_JOINTS), J_ik.T @ r_ik)
    q_ik = ca.fmin(ca.fmax(q - ik_step, ca.DM(LOWER)), ca.DM(UPPER))
    ik = ca.Function("gp_pf_ik", [q, c, s, body, robot, inverse_std, meas, cam, pixels, weights, scales],
                     ca.cse([ca.densify(q_ik), ca.sumsqr(r_ik), ca.densify(ca.reshape(J_pose.T, -1, 1)),
                             ca.densify(ca.reshape(J_k.T, -1, 1))]))
    return stylus, keypoints, project, ik


def _from_columns(columns):
    """An SX matrix from a list of columns (lists of SX entries or floats)."""
    import casadi as ca

    return ca.horzcat(*[ca.vertcat(*column) for column in columns])


def _min_norm(J, r):
    """``J^T (J J^T + DAMPING I)^-1 r`` on SX, by Cholesky (the matrix is symmetric positive definite)."""
    import casadi as ca

    m = J.shape[0]
    rows = [J[i, :] for i in range(m)]
    A = [[None] * m for _ in range(m)]
    for i in range(m):
        for j in range(i + 1):
            A[i][j] = ca.dot(rows[i], rows[j]) + (DAMPING if i == j else 0.0)
    return J.T @ _cholesky_solve(A, r)


def _solve_spd(A, b):
    """``A^-1 b`` on SX for a symmetric positive definite ``A`` (its lower triangle is read)."""
    m = A.shape[0]
    return _cholesky_solve([[A[i, j] for j in range(i + 1)] for i in range(m)], b)


def _cholesky_solve(A, r):
    """``A^-1 r`` by Cholesky; ``A`` given as its lower triangle (a list of rows of SX entries)."""
    import casadi as ca

    m = len(A)
    L = [[None] * m for _ in range(m)]       # A = L L^T
    inv = [None] * m                         # 1 / L[j][j], as sqrt(1 / a): CasADi would turn
    for i in range(m):                       # x * (1 / d) back into a division, x * sqrt(1 / a) it keeps
        for j in range(i + 1):
            acc = A[i][j] - sum((L[i][k] * L[j][k] for k in range(j)), ca.SX(0))
            if i == j:
                inv[j] = ca.sqrt(1.0 / acc)
            else:
                L[i][j] = acc * inv[j]
    y = [None] * m
    for i in range(m):
        y[i] = (r[i] - sum((L[i][k] * y[k] for k in range(i)), ca.SX(0))) * inv[i]
    z = [None] * m
    for i in reversed(range(m)):
        z[i] = (y[i] - sum((L[k][i] * z[k] for k in range(i + 1, m)), ca.SX(0))) * inv[i]
    return ca.vertcat(*z)


_LOOP = """
static const int {name}_in_size[{n_in}] = {{{in_sizes}}};
static const int {name}_out_size[{n_out}] = {{{out_sizes}}};
CASADI_SYMBOL_EXPORT int {name}_loop(long long n, const casadi_real** base, const long long* step,
                                     const long long* elem, casadi_real** out, const long long* out_step,
                                     const long long* out_elem, const long long* trig) {{
  const casadi_real* arg[{sz_arg}];
  casadi_real* res[{sz_res}];
  casadi_int iw[{sz_iw}];
  casadi_real w[{sz_w}];
  casadi_real in_buf[{n_in}][{max_in}];
  casadi_real out_buf[{n_out}][{max_out}];
  long long i = 0, j;
  int k;
  /* trig[0] 1 (2): the cos and sin inputs are computed here in float64 (float32) from the
     joint angles at address trig[1], particle step trig[2], joint step trig[3]; 0: given */
  const long long tmode = trig[0], tstep = trig[2], telem = trig[3];
  const casadi_real* tq = (const casadi_real*)(size_t)trig[1];
  (void)tmode; (void)tstep; (void)telem; (void)tq;
{vector_loop}
  for (k = 0; k < {sz_arg}; ++k) arg[k] = 0;
  for (k = 0; k < {sz_res}; ++k) res[k] = 0;
  for (; i < n; ++i) {{
    for (k = 0; k < {n_in}; ++k) {{
      if ({skip}) continue;
      if (elem[k] == 1) {{
        arg[k] = base[k] + i * step[k];
      }} else {{
        for (j = 0; j < {name}_in_size[k]; ++j) in_buf[k][j] = base[k][i * step[k] + j * elem[k]];
        arg[k] = in_buf[k];
      }}
    }}
{scalar_trig}
    for (k = 0; k < {n_out}; ++k) res[k] = out_elem[k] == 1 ? out[k] + i * out_step[k] : out_buf[k];
    if ({name}(arg, res, iw, w, 0)) return 1;
    for (k = 0; k < {n_out}; ++k) {{
      if (out_elem[k] != 1) {{
        for (j = 0; j < {name}_out_size[k]; ++j) out[k][i * out_step[k] + j * out_elem[k]] = out_buf[k][j];
      }}
    }}
  }}
  return 0;
}}
"""

_SCALAR_TRIG = """    if (tmode) {{
      gp_trig(tq + i * tstep, telem, {n_trig}, tmode, in_buf[{tc}], in_buf[{ts}]);
      arg[{tc}] = in_buf[{tc}];
      arg[{ts}] = in_buf[{ts}];
    }}"""

_VECTOR_TRIG = """      if (tmode) {{
        for (j = 0; j < {n_trig}; ++j) {{
          gp_vec a;
          const casadi_real* p = tq + i * tstep + j * telem;
          if (tstep == 1) memcpy(&a, p, sizeof(gp_vec));
          else for (l = 0; l < GP_LANES; ++l) a[l] = p[l * tstep];
          gp_vtrig(a, tmode, &vin[{tc}][j], &vin[{ts}][j]);
        }}
      }}"""

_TRIG_HEADER = r"""
/* The joint angles' cosines and sines (the functions' cos / sin inputs) computed in the loops
   (solvers/pf_compiled.py, CompiledModel): libm per particle, and for SIMD lanes glibc's vector
   functions (libmvec, GP_MVEC; max 4 ulp) where linked, libm per lane otherwise. Mode 2 rounds
   the angle to float32 and takes cosf / sinf (the filter's precision="float32"). */
#include <math.h>
#include <stddef.h>
static void gp_trig(const double* q, long long elem, int m, long long mode, double* c, double* s) {
  int j;
  for (j = 0; j < m; ++j) {
    double a = q[j * elem];
    if (mode == 1) {
      c[j] = cos(a);
      s[j] = sin(a);
    } else {
      float f = (float)a;
      c[j] = (double)cosf(f);
      s[j] = (double)sinf(f);
    }
  }
}
"""

_MOTION = r"""
/* The particle filter's prediction (solvers/pf_compiled.py, CompiledModel.predict): per joint j
   q' = q + dt qdot + a_j n1, qdot' = qdot + b_j n1 + c_j n2 (graphpose.model.motion.MotionModel.sample,
   its factors given by MotionModel.sample_factors), then optionally np.clip's to [lo_j, hi_j]
   (NaN kept; the max first, comparisons as numpy's). The operations and their order are numpy's
   and no multiply-add is fused, so the results are bit-identical to numpy's. The normals: chunks
   of `chunk` particles, each n1 then n2 as (10, m) row-major blocks (the order the filter draws
   them in). */
/* a macro, not a function: GCC does not inline a function into one with other optimize
   attributes (fp-contract=off below), and a call per entry took 3x the loop's time */
#define GP_CLIP_LO(v, lo) (((v) > (lo) || (v) != (v)) ? (v) : (lo))
#define GP_CLIP_HI(t, hi) (((t) < (hi) || (t) != (t)) ? (t) : (hi))
/* no fused multiply-adds (numpy rounds each operation); the selects vectorised. GCC: the
   function attribute; clang (which ignores it): GP_EXACT_BODY, a block-scope pragma */
#if defined(__clang__)
#define GP_EXACT
#define GP_EXACT_BODY _Pragma("clang fp contract(off)")
#else
#define GP_EXACT __attribute__((optimize("fp-contract=off", "tree-vectorize", "vect-cost-model=dynamic")))
#define GP_EXACT_BODY
#endif
GP_EXACT
CASADI_SYMBOL_EXPORT int gp_pf_motion(long long n, long long chunk, const double* x, long long xs, long long xe,
                                      double* out, long long os, long long oe, const double* noise,
                                      const double* factors, const double* lo, const double* hi, int clip) {
  GP_EXACT_BODY
  /* factors: dt, then a (10), b (10), c (10) */
  const double dt = factors[0];
  const double *a = factors + 1, *b = factors + 11, *c = factors + 21;
  long long start, i, m;
  int j;
  for (start = 0; start < n; start += chunk) {
    const double *n1, *n2;
    m = n - start < chunk ? n - start : chunk;
    n1 = noise + 20 * start;
    n2 = n1 + 10 * m;
    for (j = 0; j < 10; ++j) {
      const double aj = a[j], bj = b[j], cj = c[j], loj = lo[j], hij = hi[j];
      const double* e1 = n1 + j * m;
      const double* e2 = n2 + j * m;
      if (xs == 1 && os == 1) {
        const double* __restrict q = x + start + j * xe;
        const double* __restrict v = x + start + (j + 10) * xe;
        double* __restrict qo = out + start + j * oe;
        double* __restrict vo = out + start + (j + 10) * oe;
        if (clip) {
          for (i = 0; i < m; ++i) {
            const double u = q[i] + dt * v[i] + aj * e1[i];
            const double t = GP_CLIP_LO(u, loj);
            qo[i] = GP_CLIP_HI(t, hij);
          }
        } else {
          for (i = 0; i < m; ++i) qo[i] = q[i] + dt * v[i] + aj * e1[i];
        }
        for (i = 0; i < m; ++i) vo[i] = v[i] + bj * e1[i] + cj * e2[i];
      } else {
        for (i = 0; i < m; ++i) {
          const long long p = start + i;
          const double q = x[p * xs + j * xe], v = x[p * xs + (j + 10) * xe];
          const double qn = q + dt * v + aj * e1[i];
          const double t = GP_CLIP_LO(qn, loj);
          out[p * os + j * oe] = clip ? GP_CLIP_HI(t, hij) : qn;
          out[p * os + (j + 10) * oe] = v + bj * e1[i] + cj * e2[i];
        }
      }
    }
  }
  return 0;
}
"""

_ROUGHEN = r"""
/* Resampling with roughening (solvers/particle_filter.py, ParticleFilter._resample): the states
   of the ancestors (np.take), each coordinate's range over them (np.ptp; NaN if any), the
   jitter x + z * spread with spread = ptp * r * c * scale (Gordon's roughening), for the
   preserved coordinates Liu & West's kernel m + s (x - m) + hsd * noise, and np.clip of the joint
   angles; numpy's operations in numpy's order, no fused multiply-adds: bit-identical. out is
   (n, 20) column-major; z (20, n) and noise (k, n) row-major; keep[j] the row of coordinate j in
   noise, m and hsd (-1: not preserved). */
GP_EXACT
CASADI_SYMBOL_EXPORT int gp_pf_roughen(long long n, const double* x, long long xs, long long xe,
                                       const long long* ancestors, double* out, const double* z,
                                       double r, double c, const double* scale, const long long* keep,
                                       const double* noise, const double* m, const double* hsd, double s,
                                       const double* lo, const double* hi) {
  GP_EXACT_BODY
  long long i;
  int j;
  for (j = 0; j < 20; ++j) {
    double* __restrict col = out + j * n;
    const double* src = x + j * xe;
    const double* __restrict zj = z + j * n;
    double mx[8], mn[8], spread;       /* 8 running extremes: no chain of dependent max */
    int nan[8], l;
    for (l = 0; l < 8; ++l) { mx[l] = -INFINITY; mn[l] = INFINITY; nan[l] = 0; }
    for (i = 0; i + 8 <= n; i += 8) {
      for (l = 0; l < 8; ++l) {
        const double v = src[ancestors[i + l] * xs];
        col[i + l] = v;
        nan[l] |= v != v;
        mx[l] = v > mx[l] ? v : mx[l];
        mn[l] = v < mn[l] ? v : mn[l];
      }
    }
    for (; i < n; ++i) {
      const double v = src[ancestors[i] * xs];
      col[i] = v;
      nan[0] |= v != v;
      mx[0] = v > mx[0] ? v : mx[0];
      mn[0] = v < mn[0] ? v : mn[0];
    }
    for (l = 1; l < 8; ++l) {
      nan[0] |= nan[l];
      mx[0] = mx[l] > mx[0] ? mx[l] : mx[0];
      mn[0] = mn[l] < mn[0] ? mn[l] : mn[0];
    }
    spread = nan[0] ? NAN : mx[0] - mn[0];
    spread = spread * r * c * scale[j];
    if (keep[j] >= 0) {
      const double* __restrict e = noise + keep[j] * n;
      const double mj = m[keep[j]], hj = hsd[keep[j]];
      if (j < 10) {
        const double loj = lo[j], hij = hi[j];
        for (i = 0; i < n; ++i) {
          const double v = col[i] + zj[i] * spread;
          const double u = mj + s * (v - mj) + hj * e[i];
          const double t = GP_CLIP_LO(u, loj);
          col[i] = GP_CLIP_HI(t, hij);
        }
      } else {
        for (i = 0; i < n; ++i) {
          const double v = col[i] + zj[i] * spread;
          col[i] = mj + s * (v - mj) + hj * e[i];
        }
      }
    } else if (j < 10) {
      const double loj = lo[j], hij = hi[j];
      for (i = 0; i < n; ++i) {
        const double u = col[i] + zj[i] * spread;
        const double t = GP_CLIP_LO(u, loj);
        col[i] = GP_CLIP_HI(t, hij);
      }
    } else {
      for (i = 0; i < n; ++i) col[i] = col[i] + zj[i] * spread;
    }
  }
  return 0;
}
"""

_SYSTEMATIC = r"""
/* Systematic resampling (solvers/resampling.py, systematic): the cumulative weights as
   np.cumsum (sequential sums) with the last set to 1, the positions (u + i) / n, and
   np.searchsorted(side="right") as one merge (both sorted), capped at n - 1: the same indices. */
GP_EXACT
CASADI_SYMBOL_EXPORT int gp_pf_systematic(long long n, const double* w, double u, long long* out, double* cum) {
  GP_EXACT_BODY
  long long i, j = 0;
  if (n <= 0) return 0;
  cum[0] = w[0];
  for (i = 1; i < n; ++i) cum[i] = cum[i - 1] + w[i];
  cum[n - 1] = 1.0;
  for (i = 0; i < n; ++i) {
    const double position = (u + (double)i) / (double)n;
    while (j < n && cum[j] <= position) ++j;
    out[i] = j < n - 1 ? j : n - 1;
  }
  return 0;
}
"""

_BOX_MULLER = r"""
/* Box-Muller from float32 uniforms (solvers/particle_filter.py, Float32Normals: the filter's
   precision="float32" noise): for i < half, r = sqrt(-2 log(1 - u[i])), a = 2 pi u[half + i],
   out[i] = r cos a and out[half + i] = r sin a (those below n), each operation in float32 as
   numpy does it; log / cos / sin are glibc's vector functions (libmvec) where linked, else
   libm's: they may differ from numpy's float32 ones by a few float32 ulp. */
#if defined(GP_MVEC) && defined(__AVX512F__)
#include <immintrin.h>
extern __m512 _ZGVeN16v_logf(__m512);
extern __m512 _ZGVeN16v_cosf(__m512);
extern __m512 _ZGVeN16v_sinf(__m512);
#define GP_BM_LANES 16
#endif
GP_EXACT
CASADI_SYMBOL_EXPORT int gp_pf_box_muller(long long half, long long n, const float* u, double* out) {
  GP_EXACT_BODY
  const float two_pi = (float)(2.0 * 3.14159265358979323846);
  long long i = 0;
#ifdef GP_BM_LANES
  for (; i + GP_BM_LANES <= half && half + i + GP_BM_LANES <= n; i += GP_BM_LANES) {
    __m512 u1 = _mm512_loadu_ps(u + i), u2 = _mm512_loadu_ps(u + half + i);
    __m512 radius = _mm512_sqrt_ps(_mm512_mul_ps(_mm512_set1_ps(-2.0f),
                                                 _ZGVeN16v_logf(_mm512_sub_ps(_mm512_set1_ps(1.0f), u1))));
    __m512 angle = _mm512_mul_ps(_mm512_set1_ps(two_pi), u2);
    __m512 c = _mm512_mul_ps(radius, _ZGVeN16v_cosf(angle)), s = _mm512_mul_ps(radius, _ZGVeN16v_sinf(angle));
    _mm512_storeu_pd(out + i, _mm512_cvtps_pd(_mm512_castps512_ps256(c)));
    _mm512_storeu_pd(out + i + 8, _mm512_cvtps_pd(_mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(c), 1))));
    _mm512_storeu_pd(out + half + i, _mm512_cvtps_pd(_mm512_castps512_ps256(s)));
    _mm512_storeu_pd(out + half + i + 8,
                     _mm512_cvtps_pd(_mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(s), 1))));
  }
#endif
  for (; i < half; ++i) {
    const float radius = sqrtf(-2.0f * logf(1.0f - u[i]));
    const float angle = two_pi * u[half + i];
    out[i] = (double)(radius * cosf(angle));
    if (half + i < n) out[half + i] = (double)(radius * sinf(angle));
  }
  return 0;
}
"""

_VECTOR_TRIG_HEADER = r"""
#if GP_LANES == 8 && defined(GP_MVEC)
extern __m512d _ZGVeN8v_cos(__m512d);
extern __m512d _ZGVeN8v_sin(__m512d);
extern __m256 _ZGVdN8v_cosf(__m256);
extern __m256 _ZGVdN8v_sinf(__m256);
static inline void gp_vtrig(gp_vec a, long long mode, gp_vec* c, gp_vec* s) {
  if (mode == 1) {
    *c = (gp_vec)_ZGVeN8v_cos((__m512d)a);
    *s = (gp_vec)_ZGVeN8v_sin((__m512d)a);
  } else {
    __m256 f = _mm512_cvtpd_ps((__m512d)a);
    *c = (gp_vec)_mm512_cvtps_pd(_ZGVdN8v_cosf(f));
    *s = (gp_vec)_mm512_cvtps_pd(_ZGVdN8v_sinf(f));
  }
}
#elif GP_LANES == 4 && defined(GP_MVEC)
extern __m256d _ZGVdN4v_cos(__m256d);
extern __m256d _ZGVdN4v_sin(__m256d);
extern __m128 _ZGVbN4v_cosf(__m128);
extern __m128 _ZGVbN4v_sinf(__m128);
static inline void gp_vtrig(gp_vec a, long long mode, gp_vec* c, gp_vec* s) {
  if (mode == 1) {
    *c = (gp_vec)_ZGVdN4v_cos((__m256d)a);
    *s = (gp_vec)_ZGVdN4v_sin((__m256d)a);
  } else {
    __m128 f = _mm256_cvtpd_ps((__m256d)a);
    *c = (gp_vec)_mm256_cvtps_pd(_ZGVbN4v_cosf(f));
    *s = (gp_vec)_mm256_cvtps_pd(_ZGVbN4v_sinf(f));
  }
}
#else
static inline void gp_vtrig(gp_vec a, long long mode, gp_vec* c, gp_vec* s) {
  int l;
  for (l = 0; l < GP_LANES; ++l) gp_trig(&a[l], 1, 1, mode, &(*c)[l], &(*s)[l]);
}
#endif
"""

_VECTOR_LOOP = """#if GP_LANES > 1
  {{
    /* GP_LANES particles at a time through {name}_vec, each SIMD lane one particle; the rest
       (and hosts without AVX) through the scalar function below. */
    gp_vec vin[{n_in}][{max_in}], vout[{n_out}][{max_out}];
    const gp_vec* varg[{n_in}];
    gp_vec* vres[{n_out}];
    int l;
    for (k = 0; k < {n_in}; ++k) {{
      varg[k] = vin[k];
      if ({skip}) continue;
      if (step[k] == 0) for (j = 0; j < {name}_in_size[k]; ++j) vin[k][j] = gp_splat(base[k][j * elem[k]]);
    }}
    for (k = 0; k < {n_out}; ++k) vres[k] = vout[k];
    for (; i + GP_LANES <= n; i += GP_LANES) {{
      for (k = 0; k < {n_in}; ++k) {{
        if (step[k] == 0 || {skip}) continue;
        for (j = 0; j < {name}_in_size[k]; ++j) {{
          const casadi_real* p = base[k] + i * step[k] + j * elem[k];
          if (step[k] == 1) memcpy(&vin[k][j], p, sizeof(gp_vec));
          else for (l = 0; l < GP_LANES; ++l) vin[k][j][l] = p[l * step[k]];
        }}
      }}
{vector_trig}
      {name}_vec(varg, vres);
      for (k = 0; k < {n_out}; ++k) {{
        for (j = 0; j < {name}_out_size[k]; ++j) {{
          casadi_real* p = out[k] + i * out_step[k] + j * out_elem[k];
          if (out_step[k] == 1) memcpy(p, &vout[k][j], sizeof(gp_vec));
          else for (l = 0; l < GP_LANES; ++l) p[l * out_step[k]] = vout[k][j][l];
        }}
      }}
    }}
  }}
#endif"""

_VECTOR_HEADER = r"""
/* SIMD across particles (solvers/pf_compiled.py, _vector_body): CasADi's straight-line code
   with every value a vector of GP_LANES particles (GCC vector extensions). The operations are
   the scalar code's, lane by lane: + - * / and sqrt are IEEE in both, the comparisons, selects,
   fmin and fmax keep C's semantics (NaN included), the other functions call libm per lane. */
#include <string.h>
#if defined(__AVX512F__)
#define GP_LANES 8
#elif defined(__AVX__)
#define GP_LANES 4
#else
#define GP_LANES 1
#endif
#if GP_LANES > 1
#include <immintrin.h>
typedef double gp_vec __attribute__((vector_size(8 * GP_LANES)));
typedef long long gp_ivec __attribute__((vector_size(8 * GP_LANES)));
static inline gp_vec gp_splat(double c) { gp_vec r; int l; for (l = 0; l < GP_LANES; ++l) r[l] = c; return r; }
static inline gp_vec gp_bool(gp_ivec m) { return (gp_vec)(m & (gp_ivec)gp_splat(1.0)); }
static inline gp_vec gp_sel(gp_ivec m, gp_vec x, gp_vec y) { return (gp_vec)(((gp_ivec)x & m) | ((gp_ivec)y & ~m)); }
#define GP_IF(c, x, y) gp_sel((c) != 0.0, (x), (y))
#define GP_SEL0(c, x) gp_sel((c) != 0.0, (x), gp_splat(0.0))
/* C99 fmax / fmin: the number if the other is NaN */
static inline gp_vec gp_fmax(gp_vec x, gp_vec y) { return gp_sel((x >= y) | (y != y), x, y); }
static inline gp_vec gp_fmin(gp_vec x, gp_vec y) { return gp_sel((x <= y) | (y != y), x, y); }
#if GP_LANES == 8
static inline gp_vec gp_sqrt(gp_vec x) { return (gp_vec)_mm512_sqrt_pd((__m512d)x); }
#else
static inline gp_vec gp_sqrt(gp_vec x) { return (gp_vec)_mm256_sqrt_pd((__m256d)x); }
#endif
#define GP_LANEWISE1(f) static inline gp_vec gp_##f(gp_vec x) { gp_vec r; int l; \
  for (l = 0; l < GP_LANES; ++l) r[l] = f(x[l]); return r; }
#define GP_LANEWISE2(f) static inline gp_vec gp_##f(gp_vec x, gp_vec y) { gp_vec r; int l; \
  for (l = 0; l < GP_LANES; ++l) r[l] = f(x[l], y[l]); return r; }
GP_LANEWISE1(sin) GP_LANEWISE1(cos) GP_LANEWISE1(tan) GP_LANEWISE1(exp) GP_LANEWISE1(log)
GP_LANEWISE1(asin) GP_LANEWISE1(acos) GP_LANEWISE1(atan) GP_LANEWISE1(fabs) GP_LANEWISE1(log1p)
GP_LANEWISE2(atan2) GP_LANEWISE2(pow)
#endif
"""

_OPERAND = r"(?:a\d+|-?\d+\.?\d*(?:e[+-]?\d+)?)"
_LITERAL = re.compile(r"-?\d+\.?\d*(?:e[+-]?\d+)?")
_VECTOR_RULES = [(re.compile(pattern.replace("OP", _OPERAND)), replacement) for pattern, replacement in (
    (r"arg\[(\d+)\]\? arg\[\1\]\[(\d+)\] : 0", r"arg[\1][\2]"),
    (r"\((OP)([-+*/])(OP)\)", r"(\1\2\3)"),
    (r"\(-(OP)\)", r"(-\1)"),
    (r"\((OP)(<|<=|==|!=)(OP)\)", r"gp_bool(\1\2\3)"),
    (r"\(!(OP)\)", r"gp_bool(\1==0.0)"),
    (r"\((OP)&&(OP)\)", r"gp_bool((\1!=0.0)&(\2!=0.0))"),
    (r"\((OP)\|\|(OP)\)", r"gp_bool((\1!=0.0)|(\2!=0.0))"),
    (r"\((OP)\?(OP):0\)", r"GP_SEL0(\1,\2)"),
    (r"\((OP)\?(OP):(OP)\)", r"GP_IF(\1,\2,\3)"),
    (r"casadi_sq\((OP)\)", r"(\1*\1)"),
    (r"casadi_(fmax|fmin)\((OP),(OP)\)", r"gp_\1(\2,\3)"),
    (r"(sqrt|sin|cos|tan|exp|log|asin|acos|atan|fabs|log1p)\((OP)\)", r"gp_\1(\2)"),
    (r"(atan2|pow)\((OP),(OP)\)", r"gp_\1(\2,\3)"),
)]


class _NotVectorisable(ValueError):
    pass


def _vector_expression(expression: str) -> str:
    if _LITERAL.fullmatch(expression):
        return f"gp_splat({expression})"
    for index, (pattern, replacement) in enumerate(_VECTOR_RULES):
        match = pattern.fullmatch(expression)
        if match:
            if index == 0:                      # an input entry
                return match.expand(replacement)
            groups = [f"gp_splat({g})" if g and _LITERAL.fullmatch(g) else g for g in match.groups()]
            return re.sub(r"\\(\d)", lambda m: groups[int(m.group(1)) - 1], replacement)
    raise _NotVectorisable(expression)


def _vector_body(code: str, name: str) -> str:
    """``name``'s CasADi function rewritten on vectors of particles (``{name}_vec``), or
    :class:`_NotVectorisable` for a construct the rewriting does not know."""
    wrapper = re.search(rf"int {name}\(const casadi_real\*\* arg.*?\{{\n  return (casadi_f\d+)\(", code, re.S)
    if wrapper is None:
        raise _NotVectorisable(name)
    body = re.search(rf"static int {wrapper.group(1)}\(const casadi_real\*\* arg[^\n]*\{{\n(.*?)\n  return 0;\n\}}",
                     code, re.S)
    if body is None:
        raise _NotVectorisable(name)
    lines = [f"static void {name}_vec(const gp_vec** arg, gp_vec** res) {{"]
    for line in body.group(1).split("\n"):
        if m := re.fullmatch(r"  casadi_real ((?:a\d+, )*a\d+);", line):
            lines.append(f"  gp_vec {m.group(1)};")
        elif m := re.fullmatch(r"  (a\d+)=(.*);", line):
            lines.append(f"  {m.group(1)}={_vector_expression(m.group(2))};")
        elif m := re.fullmatch(rf"  if \(res\[(\d+)\]!=0\) res\[\1\]\[(\d+)\]=({_OPERAND});", line):
            value = m.group(3)
            lines.append(f"  res[{m.group(1)}][{m.group(2)}]={_vector_expression(value) if value[0] != 'a' else value};")
        else:
            raise _NotVectorisable(line)
    lines.append("}")
    return "\n".join(lines) + "\n"


def _source(functions, vectorise: bool = True, mvec: bool = False) -> str:
    """The C of ``functions``, each with a loop over particles (``{name}_loop``); with
    ``vectorise`` (and a CasADi output the rewriting knows) the loop runs SIMD lanes of
    particles through a vector copy of the function (``{name}_vec``) where the host has AVX.
    A function with ``cos`` and ``sin`` inputs (the joint angles') can have the loop compute
    them from the angles (:meth:`CompiledModel._call`), in the lanes with glibc's vector
    functions if ``mvec`` (the library then links libmvec)."""
    code = ("#define GP_MVEC 1\n" if mvec else "") + casadi_source(functions, "gp_pf_model.c") + _TRIG_HEADER + _MOTION + _ROUGHEN + _SYSTEMATIC + _BOX_MULLER
    vectors = {}
    if vectorise:
        try:
            vectors = {f.name(): _vector_body(code, f.name()) for f in functions}
        except _NotVectorisable:
            vectors = {}
    if vectors:
        code += _VECTOR_HEADER + "#if GP_LANES > 1\n" + _VECTOR_TRIG_HEADER + "".join(vectors.values()) + "#endif\n"
    for f in functions:
        sizes_in = [f.nnz_in(k) for k in range(f.n_in())]
        sizes_out = [f.nnz_out(k) for k in range(f.n_out())]
        sizes = dict(name=f.name(), n_in=f.n_in(), n_out=f.n_out(), max_in=max(sizes_in), max_out=max(sizes_out))
        trig = _trig_inputs(f)
        if trig is None:
            sizes.update(skip="0", scalar_trig="", vector_trig="")
        else:
            tc, ts = trig
            sizes["skip"] = f"(tmode && (k == {tc} || k == {ts}))"
            sizes["scalar_trig"] = _SCALAR_TRIG.format(tc=tc, ts=ts, n_trig=f.nnz_in(tc))
            sizes["vector_trig"] = _VECTOR_TRIG.format(tc=tc, ts=ts, n_trig=f.nnz_in(tc))
        code += _LOOP.format(sz_arg=max(1, f.sz_arg()), sz_res=max(1, f.sz_res()), sz_iw=max(1, f.sz_iw()),
                             sz_w=max(1, f.sz_w()), in_sizes=", ".join(map(str, sizes_in)),
                             out_sizes=", ".join(map(str, sizes_out)),
                             vector_loop=_VECTOR_LOOP.format(**sizes) if vectors else "", **sizes)
    return code


def _trig_inputs(f) -> tuple[int, int] | None:
    """The indices of ``f``'s ``cos`` and ``sin`` inputs, or None."""
    names = [f.sx_in(k)[0].name().rsplit("_", 1)[0] if f.nnz_in(k) else "" for k in range(f.n_in())]
    if "cos" in names and "sin" in names:
        return names.index("cos"), names.index("sin")
    return None


class CompiledModel:
    """The compiled per-particle functions, looped over a batch in C."""

    def __init__(self, library: Path, functions):
        self._lib = load_library(library)
        self._n_in = {f.name(): f.n_in() for f in functions}
        self._n_out = {f.name(): f.n_out() for f in functions}
        self._loops = {}
        for name in self._n_in:
            loop = getattr(self._lib, f"{name}_loop")
            loop.restype = ctypes.c_int
            loop.argtypes = [ctypes.c_longlong] + [ctypes.c_void_p] * 7
            self._loops[name] = loop
        self._motion = self._lib.gp_pf_motion
        self._motion.restype = ctypes.c_int
        self._motion.argtypes = [ctypes.c_longlong, ctypes.c_longlong, ctypes.c_void_p, ctypes.c_longlong,
                                 ctypes.c_longlong, ctypes.c_void_p, ctypes.c_longlong, ctypes.c_longlong,
                                 ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        self._roughen = self._lib.gp_pf_roughen
        self._roughen.restype = ctypes.c_int
        self._roughen.argtypes = ([ctypes.c_longlong, ctypes.c_void_p, ctypes.c_longlong, ctypes.c_longlong]
                                  + [ctypes.c_void_p] * 3 + [ctypes.c_double] * 2 + [ctypes.c_void_p] * 5
                                  + [ctypes.c_double] + [ctypes.c_void_p] * 2)
        self._systematic = self._lib.gp_pf_systematic
        self._systematic.restype = ctypes.c_int
        self._systematic.argtypes = [ctypes.c_longlong, ctypes.c_void_p, ctypes.c_double, ctypes.c_void_p,
                                     ctypes.c_void_p]
        self._box_muller = self._lib.gp_pf_box_muller
        self._box_muller.restype = ctypes.c_int
        self._box_muller.argtypes = [ctypes.c_longlong, ctypes.c_longlong, ctypes.c_void_p, ctypes.c_void_p]
        self._local = threading.local()
        """Per thread and function, the ctypes arrays of pointers, steps and strides handed to the
        loop (reused: building them cost more than the loop at a few particles)."""
        self._derived: dict[tuple, tuple] = {}
        """Inputs derived from shared ones (the reciprocal deviations, the IK's scales), kept so that
        the same array is passed again (and its address found in ``_addresses``)."""
        self._addresses: dict[int, tuple[np.ndarray, int]] = {}
        """Data addresses of recently passed shared inputs (the filter passes the same body, robot
        and camera vectors at every call; reading an address costs ~1 us), by ``id``, with the
        array itself (kept alive, so that the ``id`` is not reused while cached)."""

    def _shared(self, name: str, a: np.ndarray) -> int:
        """The address of a shared input (checked when first seen)."""
        hit = self._addresses.get(id(a))
        if hit is not None and hit[0] is a:
            return hit[1]
        if a.dtype is not _FLOAT64 or a.ndim != 1 or not a.flags.c_contiguous:
            raise ValueError(f"compiled {name}: a shared input must be a contiguous float64 vector, "
                             f"got {a.dtype} {a.shape}")
        if len(self._addresses) >= _ADDRESS_CACHE:
            self._addresses.clear()
        address = a.ctypes.data
        self._addresses[id(a)] = (a, address)
        return address

    def _buffers(self, name: str):
        buffers = getattr(self._local, "buffers", None)
        if buffers is None:
            buffers = self._local.buffers = {}
        if name not in buffers:
            n_in, n_out = self._n_in[name], self._n_out[name]
            buffers[name] = ((ctypes.c_void_p * n_in)(), (ctypes.c_longlong * n_in)(), (ctypes.c_longlong * n_in)(),
                             (ctypes.c_void_p * n_out)(), (ctypes.c_longlong * n_out)(),
                             (ctypes.c_longlong * n_out)(), (ctypes.c_longlong * 4)())
        return buffers[name]

    def _call(self, name: str, n: int, inputs, outputs, angles=None) -> None:
        """``inputs``/``outputs``: (array, first column) for a per-particle block of an (N, m)
        array of any memory layout, or a 1-D array shared by every particle; ``angles``: None
        (the ``cos`` and ``sin`` inputs given) or (array, first column, mode): the loop computes
        them from these joint angles, in float64 (mode 1) or float32 (mode 2), and their
        entries in ``inputs`` are ``(None, None)``."""
        buffers = self._buffers(name)
        per_call: dict[int, tuple[int, int, int, int]] = {}    # a per-particle array's, once per call
        trig = buffers[6]
        trig[0] = 0
        if angles is not None:
            a, column, mode = angles
            layout = self._layout(name, a, n, per_call)
            trig[0], trig[1], trig[2], trig[3] = mode, layout[0] + column * layout[3], layout[1], layout[2]
        for items, (base, step, elem) in ((inputs, buffers[:3]), (outputs, buffers[3:6])):
            for k, (a, column) in enumerate(items):
                if a is None:                    # computed by the loop (angles)
                    base[k], step[k], elem[k] = None, 0, 1
                    continue
                if column is None:
                    base[k], step[k], elem[k] = self._shared(name, a), 0, 1
                    continue
                layout = self._layout(name, a, n, per_call)
                base[k], step[k], elem[k] = layout[0] + column * layout[3], layout[1], layout[2]
        if self._loops[name](n, *buffers):
            raise RuntimeError(f"compiled {name} failed")

    @staticmethod
    def _layout(name: str, a: np.ndarray, n: int, per_call: dict) -> tuple[int, int, int, int]:
        """A per-particle array's address, particle and column steps (entries) and column stride
        (bytes), checked; read once per call."""
        layout = per_call.get(id(a))
        if layout is None:
            strides = a.strides
            if a.dtype is not _FLOAT64 or a.ndim != 2 or a.shape[0] != n or strides[0] % 8 or strides[1] % 8:
                raise ValueError(f"compiled {name}: bad array argument {a.dtype} {a.shape}")
            layout = per_call[id(a)] = (a.ctypes.data, strides[0] // 8, strides[1] // 8, strides[1])
        return layout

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
        """:class:`solvers.pf.filter.Float32Normals`' transform of ``2 half`` float32
        ``uniforms`` into the first ``out.size`` standard normals, written to ``out`` (float64,
        C-contiguous, at most ``2 half`` entries) in its order; float32 arithmetic as numpy's, glibc's
        vector log / cos / sin (a few float32 ulp from numpy's)."""
        if uniforms.dtype != np.float32 or uniforms.ndim != 1 or len(uniforms) % 2 or not uniforms.flags.c_contiguous:
            raise ValueError(f"compiled box_muller: bad uniforms {uniforms.dtype} {uniforms.shape}")
        if out.dtype is not _FLOAT64 or not out.flags.c_contiguous or out.size > len(uniforms):
            raise ValueError(f"compiled box_muller: bad output {out.dtype} {out.shape}")
        self._box_muller(len(uniforms) // 2, out.size, uniforms.ctypes.data, out.ctypes.data)

    def systematic(self, weights: np.ndarray, u: float) -> np.ndarray:
        """:func:`solvers.pf.resampling.systematic`'s ancestors (N,) for normalised ``weights`` (N,)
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
        """:func:`_inverse_std` of a shared ``robot`` vector, kept while the vector is (the same
        array object is then passed at every call and its address cached)."""
        hit = self._derived.get(("inverse_std", id(robot)))
        if hit is None or hit[0] is not robot or hit[2] != robot.tobytes():     # (its values checked)
            if len(self._derived) >= _ADDRESS_CACHE:
                self._derived.clear()
            hit = self._derived[("inverse_std", id(robot))] = (robot, _inverse_std(robot), robot.tobytes())
        return hit[1]

    def _ik_scales(self, scales) -> np.ndarray:
        key = ("ik_scales",) + tuple(float(v) for v in scales[:3])
        hit = self._derived.get(key)
        if hit is None:
            if len(self._derived) >= _ADDRESS_CACHE:
                self._derived.clear()
            hit = self._derived[key] = (None, _ik_input_scales(scales), None)
        return hit[1]

    def stylus_sum_of_squares(self, trig: np.ndarray | None, x: np.ndarray, body, robot, measurement,
                              single: bool = False) -> np.ndarray:
        """(N,) sum of squares of the whitened stylus residual. ``trig`` (N, 20): cos then sin
        of the joint angles, or None: computed in the loop from ``x``'s (in float32 if
        ``single``); ``x`` (N, 20) the states; float64, any layout."""
        out = np.empty((len(x), 1))
        trig_in, angles = _trig_arguments(trig, x, single)
        self._call("gp_pf_stylus", len(x), [*trig_in, (x, N_JOINTS), (body, None), (robot, None),
                                            (measurement, None)], [(out, 0)], angles)
        return out[:, 0]

    def keypoint_sum_of_squares(self, trig: np.ndarray | None, body, camera, pixels, weights,
                                q: np.ndarray | None = None, single: bool = False) -> np.ndarray:
        """(N,) sum of squares of the whitened, weighted keypoint residuals; ``trig`` None: the
        cosines and sines computed in the loop from ``q`` (N, >= 10), the joint angles first."""
        n = len(trig) if trig is not None else len(q)
        out = np.empty((n, 1))
        trig_in, angles = _trig_arguments(trig, q, single)
        self._call("gp_pf_keypoints", n, [*trig_in, (body, None), (camera, None), (pixels, None),
                                          (weights, None)], [(out, 0)], angles)
        return out[:, 0]

    def project(self, trig: np.ndarray | None, x: np.ndarray, body, robot, measurement, single: bool = False):
        """One manifold step: the new states (N, 20), in ``x``'s memory order, and the sum of
        squares of the residual left (N,); ``trig`` None: computed in the loop from ``x``."""
        n = len(x)
        x_new = np.empty((n, 2 * N_JOINTS), order="F" if x.flags.f_contiguous else "C")
        left = np.empty((n, 1))
        trig_in, angles = _trig_arguments(trig, x, single)
        self._call("gp_pf_project", n, [(x, 0), *trig_in, (x, N_JOINTS), (body, None), (robot, None),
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
        self._call("gp_pf_ik", n, [(q, 0), *trig_in, (body, None), (robot, None),
                                   (self._inverse_std(robot), None), (measurement, None), (camera, None),
                                   (pixels, None), (weights, None), (self._ik_scales(scales), None)],
                   [(q_new, 0), (cost, 0), (J_pose, 0), (J_k, 0)], angles)
        return q_new, cost[:, 0], J_pose.reshape(n, 6, N_JOINTS), J_k.reshape(n, K2, N_JOINTS)


def _trig_arguments(trig: np.ndarray | None, angles: np.ndarray, single: bool):
    """The ``cos`` / ``sin`` input entries and the ``angles`` argument of :meth:`CompiledModel._call`:
    the given (N, 20) cosines and sines, or the joint angles (columns 0-9 of ``angles``)."""
    if trig is not None:
        return ((trig, 0), (trig, N_JOINTS)), None
    return ((None, None), (None, None)), (angles, 0, 2 if single else 1)


def _inverse_std(robot: np.ndarray) -> np.ndarray:
    """The reciprocals of the 12 deviations packed in a ``robot`` vector (:func:`robot_parameters`)."""
    return 1.0 / robot[12:]


def _ik_input_scales(scales) -> np.ndarray:
    """The IK step's ``scales`` input: the three scales and the reciprocal of the inflation."""
    return np.array([scales[0], scales[1], scales[2], 1.0 / scales[1]], dtype=float)


@lru_cache(maxsize=None)
def _model(landmark_indices: tuple[int, ...]) -> CompiledModel | None:
    cc = compiler()
    if cc is None:
        return None
    try:
        import casadi  # noqa: F401
    except ImportError:
        return None
    functions = _functions(landmark_indices)
    # the vector trig from libmvec; without it libm per lane; the scalar code alone if a compiler
    # refuses the vectors
    for vectorise, mvec in ((True, True), (True, False), (False, False)):
        try:
            library = compile_cached(_source(functions, vectorise, mvec), cc, ("-lmvec",) if mvec else ())
            return CompiledModel(library, functions)
        except (OSError, CalledProcessError):
            continue
    return None


def compiled_model(landmark_indices: tuple[int, ...]) -> CompiledModel | None:
    """The compiled functions for keypoints at these landmark indices, or None when CasADi or a
    C compiler is missing (the filter then uses numpy)."""
    return _model(tuple(int(i) for i in landmark_indices))

/* The particle filter's prediction (solvers/numerics/particle_kernels.py, ParticleKernels.predict): per joint j
   q' = q + dt qdot + a_j n1, qdot' = qdot + b_j n1 + c_j n2 (graphpose.model.motion.MotionModel.sample,
   its factors given by MotionModel.sample_factors), then optionally np.clip's to [lo_j, hi_j]
   (NaN kept; the max first, comparisons as numpy's). The operations and their order are numpy's
   and no multiply-add is fused, so the results are bit-identical to numpy's. The normals: chunks
   of `chunk` particles, each n1 then n2 as (10, m) row-major blocks (the order the filter draws
   them in). */
#include "exact.h"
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

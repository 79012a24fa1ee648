/* Resampling with roughening (solvers/numerics/resampling.py, roughen): the states
   of the ancestors (np.take), each coordinate's range over them (np.ptp; NaN if any), the
   jitter x + z * spread with spread = ptp * r * c * scale (Gordon's roughening), for the
   preserved coordinates Liu & West's kernel m + s (x - m) + hsd * noise, and np.clip of the joint
   angles; numpy's operations in numpy's order, no fused multiply-adds: bit-identical. out is
   (n, 20) column-major; z (20, n) and noise (k, n) row-major; keep[j] the row of coordinate j in
   noise, m and hsd (-1: not preserved). */
#include "exact.h"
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

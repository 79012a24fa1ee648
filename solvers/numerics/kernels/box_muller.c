/* Box-Muller from float32 uniforms (solvers/numerics/normals.py, Float32Normals: the filter's
   precision="float32" noise): for i < half, r = sqrt(-2 log(1 - u[i])), a = 2 pi u[half + i],
   out[i] = r cos a and out[half + i] = r sin a (those below n), each operation in float32 as
   numpy does it; log / cos / sin are glibc's vector functions (libmvec) where linked, else
   libm's: they may differ from numpy's float32 ones by a few float32 ulp. */
#include "exact.h"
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

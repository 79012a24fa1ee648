/* The joint angles' cosines and sines over the SIMD lanes (simd.h), as trig.c per particle:
   glibc's vector functions (libmvec, GP_MVEC; max 4 ulp) where linked, else libm per lane. */
#if GP_LANES > 1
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
#endif

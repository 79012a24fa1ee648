/* SIMD across particles (solvers/numerics/batched.py, vector_function): CasADi's straight-line
   code with every value a vector of GP_LANES particles (GCC vector extensions). The operations are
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

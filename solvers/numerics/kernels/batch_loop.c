/* One CasADi function looped over a batch of particles: GP_F_loop(n, base, step, elem, out,
   out_step, out_elem, trig) gathers each particle's entries of input k from base[k] + i * step[k]
   + j * elem[k] (any memory layout; step 0: shared by every particle), calls the function and
   scatters its outputs likewise. With simd.h (GP_LANES > 1) the particles run GP_LANES at a time
   in SIMD lanes through its vector copy GP_F_vec; the rest of the batch, and hosts without AVX,
   go through the scalar function.

   Instantiated once per function, after CasADi's code, trig.c (and, vectorised, simd.h,
   simd_trig.c and the vector copies): solvers/numerics/batched.py defines before it
     GP_F                       the function's name
     GP_N_IN, GP_N_OUT          its numbers of inputs and outputs
     GP_IN_SIZES, GP_OUT_SIZES  their numbers of entries, comma-separated
     GP_MAX_IN, GP_MAX_OUT      the largest of them
     GP_SZ_ARG, GP_SZ_RES, GP_SZ_IW, GP_SZ_W  CasADi's work sizes
   and, for a function with cos and sin inputs of the joint angles (which the loop then can
   compute itself, trig.c),
     GP_TRIG_COS, GP_TRIG_SIN   the indices of those inputs
     GP_N_TRIG                  their number of entries.
   This file undefines them at its end. */
#define GP_CAT_(a, b) a##b
#define GP_CAT(a, b) GP_CAT_(a, b)
#ifdef GP_TRIG_COS
#define GP_SKIP (tmode && (k == GP_TRIG_COS || k == GP_TRIG_SIN))
#else
#define GP_SKIP 0
#endif

static const int GP_CAT(GP_F, _in_size)[GP_N_IN] = {GP_IN_SIZES};
static const int GP_CAT(GP_F, _out_size)[GP_N_OUT] = {GP_OUT_SIZES};
CASADI_SYMBOL_EXPORT int GP_CAT(GP_F, _loop)(long long n, const casadi_real** base, const long long* step,
                                     const long long* elem, casadi_real** out, const long long* out_step,
                                     const long long* out_elem, const long long* trig) {
  const casadi_real* arg[GP_SZ_ARG];
  casadi_real* res[GP_SZ_RES];
  casadi_int iw[GP_SZ_IW];
  casadi_real w[GP_SZ_W];
  casadi_real in_buf[GP_N_IN][GP_MAX_IN];
  casadi_real out_buf[GP_N_OUT][GP_MAX_OUT];
  long long i = 0, j;
  int k;
  /* trig[0] 1 (2): the cos and sin inputs are computed here in float64 (float32) from the
     joint angles at address trig[1], particle step trig[2], joint step trig[3]; 0: given */
  const long long tmode = trig[0], tstep = trig[2], telem = trig[3];
  const casadi_real* tq = (const casadi_real*)(size_t)trig[1];
  (void)tmode; (void)tstep; (void)telem; (void)tq;
#if defined(GP_LANES) && GP_LANES > 1
  {
    gp_vec vin[GP_N_IN][GP_MAX_IN], vout[GP_N_OUT][GP_MAX_OUT];
    const gp_vec* varg[GP_N_IN];
    gp_vec* vres[GP_N_OUT];
    int l;
    for (k = 0; k < GP_N_IN; ++k) {
      varg[k] = vin[k];
      if (GP_SKIP) continue;
      if (step[k] == 0) for (j = 0; j < GP_CAT(GP_F, _in_size)[k]; ++j) vin[k][j] = gp_splat(base[k][j * elem[k]]);
    }
    for (k = 0; k < GP_N_OUT; ++k) vres[k] = vout[k];
    for (; i + GP_LANES <= n; i += GP_LANES) {
      for (k = 0; k < GP_N_IN; ++k) {
        if (step[k] == 0 || GP_SKIP) continue;
        for (j = 0; j < GP_CAT(GP_F, _in_size)[k]; ++j) {
          const casadi_real* p = base[k] + i * step[k] + j * elem[k];
          if (step[k] == 1) memcpy(&vin[k][j], p, sizeof(gp_vec));
          else for (l = 0; l < GP_LANES; ++l) vin[k][j][l] = p[l * step[k]];
        }
      }
#ifdef GP_TRIG_COS
      if (tmode) {
        for (j = 0; j < GP_N_TRIG; ++j) {
          gp_vec a;
          const casadi_real* p = tq + i * tstep + j * telem;
          if (tstep == 1) memcpy(&a, p, sizeof(gp_vec));
          else for (l = 0; l < GP_LANES; ++l) a[l] = p[l * tstep];
          gp_vtrig(a, tmode, &vin[GP_TRIG_COS][j], &vin[GP_TRIG_SIN][j]);
        }
      }
#endif
      GP_CAT(GP_F, _vec)(varg, vres);
      for (k = 0; k < GP_N_OUT; ++k) {
        for (j = 0; j < GP_CAT(GP_F, _out_size)[k]; ++j) {
          casadi_real* p = out[k] + i * out_step[k] + j * out_elem[k];
          if (out_step[k] == 1) memcpy(p, &vout[k][j], sizeof(gp_vec));
          else for (l = 0; l < GP_LANES; ++l) p[l * out_step[k]] = vout[k][j][l];
        }
      }
    }
  }
#endif
  for (k = 0; k < GP_SZ_ARG; ++k) arg[k] = 0;
  for (k = 0; k < GP_SZ_RES; ++k) res[k] = 0;
  for (; i < n; ++i) {
    for (k = 0; k < GP_N_IN; ++k) {
      if (GP_SKIP) continue;
      if (elem[k] == 1) {
        arg[k] = base[k] + i * step[k];
      } else {
        for (j = 0; j < GP_CAT(GP_F, _in_size)[k]; ++j) in_buf[k][j] = base[k][i * step[k] + j * elem[k]];
        arg[k] = in_buf[k];
      }
    }
#ifdef GP_TRIG_COS
    if (tmode) {
      gp_trig(tq + i * tstep, telem, GP_N_TRIG, tmode, in_buf[GP_TRIG_COS], in_buf[GP_TRIG_SIN]);
      arg[GP_TRIG_COS] = in_buf[GP_TRIG_COS];
      arg[GP_TRIG_SIN] = in_buf[GP_TRIG_SIN];
    }
#endif
    for (k = 0; k < GP_N_OUT; ++k) res[k] = out_elem[k] == 1 ? out[k] + i * out_step[k] : out_buf[k];
    if (GP_F(arg, res, iw, w, 0)) return 1;
    for (k = 0; k < GP_N_OUT; ++k) {
      if (out_elem[k] != 1) {
        for (j = 0; j < GP_CAT(GP_F, _out_size)[k]; ++j) out[k][i * out_step[k] + j * out_elem[k]] = out_buf[k][j];
      }
    }
  }
  return 0;
}

#undef GP_SKIP
#undef GP_F
#undef GP_N_IN
#undef GP_N_OUT
#undef GP_IN_SIZES
#undef GP_OUT_SIZES
#undef GP_MAX_IN
#undef GP_MAX_OUT
#undef GP_SZ_ARG
#undef GP_SZ_RES
#undef GP_SZ_IW
#undef GP_SZ_W
#undef GP_TRIG_COS
#undef GP_TRIG_SIN
#undef GP_N_TRIG

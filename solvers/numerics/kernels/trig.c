/* The joint angles' cosines and sines (a function's cos / sin inputs) computed in the batch
   loops (batch_loop.c) from the angles: libm per particle, and for SIMD lanes glibc's vector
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

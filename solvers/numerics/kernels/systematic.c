/* Systematic resampling (solvers/numerics/resampling.py, systematic): the cumulative weights as
   np.cumsum (sequential sums) with the last set to 1, the positions (u + i) / n, and
   np.searchsorted(side="right") as one merge (both sorted), capped at n - 1: the same indices. */
#include "exact.h"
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

/* Shared by the particle filter's hand-written kernels, which must give numpy's results bit for
   bit: numpy's operations in numpy's order, no fused multiply-adds, np.clip's selects. Compiled
   after CasADi's generated code, which defines CASADI_SYMBOL_EXPORT. */
#ifndef GP_EXACT_H
#define GP_EXACT_H
#ifndef CASADI_SYMBOL_EXPORT
#define CASADI_SYMBOL_EXPORT
#endif
#include <math.h>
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
#endif

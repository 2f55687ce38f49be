/* The hybrid epoch's two passes for the common bank, in plain C (anfis_torch/native.py builds
 * and loads it; anfis_torch/fused.py calls it).
 *
 * The bank: gbell MFs on a full grid with M MFs on every one of D inputs (R = M^D rules, MATLAB
 * order: the last input varies fastest), product T-norm, consequents of order 0 or 1 (P = 1 or
 * D + 1 regressors).  The arithmetic is that of the torch kernel (fused.py, membership.py
 * GBellMF.training_grades, rules.py GridRules), sample by sample and system by system, in
 * blocks of BT samples so that the inner loops run over samples and vectorise:
 *
 *   anfis_gram_<t>:     pass 1, the Gram pair sums pair_sums (S, U, P(P+1)/2 + P) in float64,
 *                       U = (M(M+1)/2)^D distinct strength pairs times the distinct regressor
 *                       pairs x'_p x'_q (p <= q) and x'_p y (FusedEpoch.gram forms the rest);
 *   anfis_backward_<t>: pass 2, the SSE (S,) and the premise sums (S, D, M, 3) of
 *                       g * [s, s log t^2, s / t], g = d SSE / d log mu, both float64
 *                       (MembershipFunction.premise_grads turns them into gradients).
 *
 * <t> is f32 or f64: native_epoch.inc is included once per type.  Sums within a block are
 * formed in the type, across blocks in float64.  Returns 0, or -1 when memory ran out.
 */

#include <math.h>
#include <stdlib.h>
#include <string.h>

#ifdef ANFIS_MVEC
/* glibc's libmvec: vector exp and log (at most 4 ulp), which gcc calls from vectorised loops */
#pragma omp declare simd notinbranch
double exp(double);
#pragma omp declare simd notinbranch
double log(double);
#pragma omp declare simd notinbranch
float expf(float);
#pragma omp declare simd notinbranch
float logf(float);
#endif

/* samples per block, per type (BT_F32, BT_F64): the working set of a block, the same bytes in
 * both types, stays in the L1/L2 caches, and the Gram tiles run 16 vectors long */
#define BT_F32 256
#define BT_F64 128

/* The elementwise chains are built without contraction (-ffp-contract=off), one rounding per
 * operation as torch's elementwise kernels, so that the grades and strengths match the torch
 * kernel's to the last bit or two (fits whose path hangs on rounding, e.g. a symmetric start
 * that breaks, then take the same path); the sums of products (the Gram tiles, the premise
 * sums) contract to FMAs, as torch's matrix products do. */
#if defined(__GNUC__) && !defined(__clang__)
#define ANFIS_FMA __attribute__((optimize("fp-contract=fast")))
#else
#define ANFIS_FMA
#endif

/* pass 2's loop body measured faster at -O3 (pass 1's Gram tiles slower: -O2 stays the default) */
#if defined(__GNUC__) && !defined(__clang__)
#define ANFIS_O3 __attribute__((optimize("O3", "fp-contract=off")))
#else
#define ANFIS_O3
#endif

#define ANFIS_CAT_(a, b) a##_##b
#define ANFIS_CAT(a, b) ANFIS_CAT_(a, b)

static long anfis_ipow(long base, int e) {
    long r = 1;
    while (e-- > 0) r *= base;
    return r;
}

#define REAL float
#define BT BT_F32
#define TSFX f32
#define EXP expf
#define LOG logf
#include "native_epoch.inc"
#undef REAL
#undef BT
#undef TSFX
#undef EXP
#undef LOG

#define REAL double
#define BT BT_F64
#define TSFX f64
#define EXP exp
#define LOG log
#include "native_epoch.inc"
#undef REAL
#undef BT
#undef TSFX
#undef EXP
#undef LOG

/* the interface version native.py checks (bump when a signature changes) */
int anfis_native_version(void) { return 5; }

/* samples per block for a REAL of real_bytes bytes (the layout of what anfis_gram keeps for
 * anfis_backward) */
int anfis_native_block(int real_bytes) { return real_bytes == 4 ? BT_F32 : BT_F64; }

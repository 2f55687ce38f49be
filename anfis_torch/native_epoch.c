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

#ifdef __AVX512F__
#define ANFIS_VBYTES 64
#else
#define ANFIS_VBYTES 32
#endif

#define ANFIS_CAT_(a, b) a##_##b
#define ANFIS_CAT(a, b) ANFIS_CAT_(a, b)

/* the math functions below are inlined wherever they are called: a call in a sample loop keeps it
 * scalar (gcc's size limits left float64's exp uninlined in pass 1 once the test entry point
 * anfis_math called it too: pass 1 2x slower) */
#if defined(__GNUC__)
#define ANFIS_INLINE static inline __attribute__((always_inline))
#else
#define ANFIS_INLINE static inline
#endif

static long anfis_ipow(long base, int e) {
    long r = 1;
    while (e-- > 0) r *= base;
    return r;
}

/* float64 exp and log of our own, in plain C that gcc inlines and vectorises (no call, no
 * scalar fallback lanes): branch-free range reduction and a polynomial, each step an explicit
 * fma() or one rounded operation, so the result does not hang on contraction flags. */
static inline double anfis_asdouble(unsigned long long u) { double d; memcpy(&d, &u, sizeof d); return d; }
static inline unsigned long long anfis_asuint(double d) { unsigned long long u; memcpy(&u, &d, sizeof u); return u; }

/* e^x: x = n ln2 + r (|r| <= ln2 / 2, n by the round-to-nearest shift 1.5 * 2^52), e^r by its
 * Taylor polynomial to r^13 (truncation under 5e-18 relative), then times 2^n1 2^n2 (n1 + n2 =
 * n: the range down to the subnormals and up to the overflow).  x is clamped to +-750 first:
 * e^x is then 0 below about -745 and inf above about 709.78, as libm's; nan stays nan. */
ANFIS_INLINE double anfis_exp(double x) {
    const double shifter = 0x1.8p52, log2e = 0x1.71547652b82fep0;
    const double ln2_hi = 0x1.62e42fee00000p-1, ln2_lo = 0x1.a39ef35793c76p-33;
    double xc = x < -750.0 ? -750.0 : x;
    xc = xc > 750.0 ? 750.0 : xc;
    double kd = fma(xc, log2e, shifter);
    long long n = (long long)(anfis_asuint(kd) - anfis_asuint(shifter));
    kd = kd - shifter;
    double r = fma(-kd, ln2_hi, xc);
    r = fma(-kd, ln2_lo, r);
    double p = 1.0 / 6227020800.0;
    p = fma(p, r, 1.0 / 479001600.0);
    p = fma(p, r, 1.0 / 39916800.0);
    p = fma(p, r, 1.0 / 3628800.0);
    p = fma(p, r, 1.0 / 362880.0);
    p = fma(p, r, 1.0 / 40320.0);
    p = fma(p, r, 1.0 / 5040.0);
    p = fma(p, r, 1.0 / 720.0);
    p = fma(p, r, 1.0 / 120.0);
    p = fma(p, r, 1.0 / 24.0);
    p = fma(p, r, 1.0 / 6.0);
    p = fma(p, r, 0.5);
    p = fma(p, r * r, r); /* e^r - 1 = r + r^2 (1/2 + r/6 + ...) */
    p = p + 1.0;
    /* n1 = floor(n / 2) by a logical shift of n + 2048 (n lies in [-1083, 1083]): AVX2 has no packed
     * arithmetic shift of int64, and n >> 1 kept this loop scalar there */
    long long n1 = (long long)(((unsigned long long)(n + 2048)) >> 1) - 1024, n2 = n - n1;
    double s1 = anfis_asdouble((unsigned long long)(n1 + 1023) << 52);
    double s2 = anfis_asdouble((unsigned long long)(n2 + 1023) << 52);
    double e = p * s1 * s2;
    /* nan passes through, as a mask on the bits (the select x == x ? e : x kept the loop scalar on AVX2) */
    unsigned long long keep = -(unsigned long long)(x == x);
    return anfis_asdouble((anfis_asuint(e) & keep) | (anfis_asuint(x) & ~keep));
}

/* log x for x > 0 (fdlibm's e_log.c without branches): x = 2^k m, m in [sqrt(2)/2, sqrt(2)),
 * f = m - 1, s = f / (2 + f), log(1 + f) = f - f^2/2 + s (f^2/2 + R(s^2)); under 1 ulp.
 * inf and nan give themselves (the kernel's inputs are >= 1e-30: no zero, subnormal or
 * negative input reaches it). */
ANFIS_INLINE double anfis_log(double x) {
    const double ln2_hi = 6.93147180369123816490e-01, ln2_lo = 1.90821492927058770002e-10;
    const double lg1 = 6.666666666666735130e-01, lg2 = 3.999999999940941908e-01,
                 lg3 = 2.857142874366239149e-01, lg4 = 2.222219843214978396e-01,
                 lg5 = 1.818357216161805012e-01, lg6 = 1.531383769920937332e-01,
                 lg7 = 1.479819860511658591e-01;
    unsigned long long ix = anfis_asuint(x), off = 0x3fe6a09e667f3bcdULL; /* sqrt(2) / 2 */
    long long k = (long long)(ix - off) >> 52;
    double m = anfis_asdouble(ix - ((unsigned long long)k << 52));
    double f = m - 1.0;
    double s = f / (2.0 + f);
    double z = s * s, w = z * z;
    double t1 = w * fma(w, fma(w, lg6, lg4), lg2);
    double t2 = z * fma(w, fma(w, fma(w, lg7, lg5), lg3), lg1);
    double R = t2 + t1;
    double hfsq = 0.5 * f * f;
    /* (double)k without a conversion instruction (AVX2 has no packed int64 -> double: the cast kept
     * this loop scalar there): k added to the mantissa of 1.5 * 2^52, then 1.5 * 2^52 subtracted */
    double dk = anfis_asdouble(anfis_asuint(0x1.8p52) + (unsigned long long)k) - 0x1.8p52;
    double l = dk * ln2_hi - ((hfsq - (s * (hfsq + R) + dk * ln2_lo)) - f);
    /* x itself where x is inf or nan, as a mask on the bits (a select here split the loop) */
    unsigned long long keep = -(unsigned long long)(x < __builtin_inf());
    return anfis_asdouble((anfis_asuint(l) & keep) | (ix & ~keep));
}

/* float32 e^x and log x of our own, as the float64 ones: branch-free, inlined and vectorised (no
 * call, no registers spilled around one), each step an explicit fmaf() or one rounded operation. */
static inline float anfis_asfloat(unsigned int u) { float f; memcpy(&f, &u, sizeof f); return f; }
static inline unsigned int anfis_asuint32(float f) { unsigned int u; memcpy(&u, &f, sizeof u); return u; }

/* e^x: x = n ln2 + r (|r| <= ln2 / 2), e^r by its Taylor polynomial to r^7 (truncation under 6e-9
 * relative), times 2^n1 2^n2 (n1 + n2 = n: down to the subnormals, up to the overflow); x clamped
 * to [-104, 89] first (e^x is 0 below about -103.97 and inf above about 88.72); nan stays nan. */
ANFIS_INLINE float anfis_expf(float x) {
    const float shifter = 0x1.8p23f, log2e = 0x1.715476p0f, ln2_hi = 0x1.62e4p-1f, ln2_lo = 0x1.7f7d1cp-20f;
    float xc = x < -104.0f ? -104.0f : x;
    xc = xc > 89.0f ? 89.0f : xc;
    float kd = fmaf(xc, log2e, shifter);
    int n = (int)(anfis_asuint32(kd) - anfis_asuint32(shifter));
    kd = kd - shifter;
    float r = fmaf(-kd, ln2_hi, xc);
    r = fmaf(-kd, ln2_lo, r);
    float p = 1.0f / 5040.0f;
    p = fmaf(p, r, 1.0f / 720.0f);
    p = fmaf(p, r, 1.0f / 120.0f);
    p = fmaf(p, r, 1.0f / 24.0f);
    p = fmaf(p, r, 1.0f / 6.0f);
    p = fmaf(p, r, 0.5f);
    p = fmaf(p, r * r, r);
    p = p + 1.0f;
    int n1 = (int)(((unsigned int)(n + 256)) >> 1) - 128, n2 = n - n1;
    float s1 = anfis_asfloat((unsigned int)(n1 + 127) << 23), s2 = anfis_asfloat((unsigned int)(n2 + 127) << 23);
    float e = p * s1 * s2;
    unsigned int keep = -(unsigned int)(x == x);
    return anfis_asfloat((anfis_asuint32(e) & keep) | (anfis_asuint32(x) & ~keep));
}

/* log x for x > 0 (FreeBSD's e_logf.c without branches): x = 2^k m, m in [sqrt(2)/2, sqrt(2)),
 * f = m - 1, s = f / (2 + f), log(1 + f) = f - f^2/2 + s (f^2/2 + R(s^2)); under 1 ulp.  inf and
 * nan give themselves (the kernel's inputs are >= 1e-30). */
ANFIS_INLINE float anfis_logf(float x) {
    const float ln2_hi = 6.9313812256e-01f, ln2_lo = 9.0580006145e-06f;
    const float lg1 = 0xaaaaaa.0p-24f, lg2 = 0xccce13.0p-25f, lg3 = 0x91e9ee.0p-25f, lg4 = 0xf89e26.0p-26f;
    unsigned int ix = anfis_asuint32(x), off = 0x3f3504f3u; /* sqrt(2) / 2 */
    int k = (int)(ix - off) >> 23;
    float m = anfis_asfloat(ix - ((unsigned int)k << 23));
    float f = m - 1.0f;
    float s = f / (2.0f + f);
    float z = s * s, w = z * z;
    float t1 = w * fmaf(w, lg4, lg2);
    float t2 = z * fmaf(w, lg3, lg1);
    float R = t2 + t1;
    float hfsq = 0.5f * f * f;
    float dk = (float)k;
    float l = dk * ln2_hi - ((hfsq - (s * (hfsq + R) + dk * ln2_lo)) - f);
    unsigned int keep = -(unsigned int)(x < __builtin_inff());
    return anfis_asfloat((anfis_asuint32(l) & keep) | (ix & ~keep));
}

/* for the tests: y[i] = e^x[i] (which 0) or log x[i] (which 1) by the kernel's own functions, in
 * float32 (single 1) or float64 (single 0) */
void anfis_math(int which, int single, const void *x, void *y, long n) {
    if (single) {
        const float *xs = (const float *)x;
        float *ys = (float *)y;
        for (long i = 0; i < n; i++) ys[i] = which ? anfis_logf(xs[i]) : anfis_expf(xs[i]);
    } else {
        const double *xd = (const double *)x;
        double *yd = (double *)y;
        for (long i = 0; i < n; i++) yd[i] = which ? anfis_log(xd[i]) : anfis_exp(xd[i]);
    }
}

#define REAL float
#define UINT unsigned int
#define BT BT_F32
#define TSFX f32
#define EXP anfis_expf
#define LOG anfis_logf
#include "native_epoch.inc"

#define REAL double
#define UINT unsigned long long
#define BT BT_F64
#define TSFX f64
#define EXP anfis_exp
#define LOG anfis_log
#include "native_epoch.inc"

/* the interface version native.py checks (bump when a signature changes) */
int anfis_native_version(void) { return 6; }

/* samples per block for a REAL of real_bytes bytes (the layout of what anfis_gram keeps for
 * anfis_backward) */
int anfis_native_block(int real_bytes) { return real_bytes == 4 ? BT_F32 : BT_F64; }

/* One type's kernels: included by native_epoch.c with REAL, UINT, BT, TSFX, EXP and LOG defined
 * (undefined again at the end of this file).
 * Buffers of a block are rows of BT samples: row k of a (K, BT) buffer starts at k * BT. */

#define F(name) ANFIS_CAT(name, TSFX)
/* one vector of the Gram product's register tile: one machine register (ANFIS_VBYTES, 64 bytes
 * with AVX-512, else 32) */
typedef REAL F(vec) __attribute__((vector_size(ANFIS_VBYTES)));
#define VW ((int)(ANFIS_VBYTES / sizeof(REAL)))

/* inputs xb (D, BT) and targets yb (BT,) of samples n0 .. n0 + nb - 1 of one system; the rest
 * of the block repeats the last sample (finite values, masked out by the callers) */
static void F(load_block)(int D, long N, long n0, int nb, const REAL *xs, const REAL *ys,
                          REAL *xb, REAL *yb) {
    for (int d = 0; d < D; d++) {
        const REAL *src = xs + (long)d * N + n0;
        REAL *dst = xb + d * BT;
        memcpy(dst, src, sizeof(REAL) * nb);
        for (int b = nb; b < BT; b++) dst[b] = src[nb - 1];
    }
    memcpy(yb, ys + n0, sizeof(REAL) * nb);
    for (int b = nb; b < BT; b++) yb[b] = ys[n0 + nb - 1];
}

/* max(q, floor) for q = t^2 (+0, positive or nan), on the bits (the order of non-negative
 * floats is that of their bits): the same result as q < floor ? floor : q, but gcc cannot
 * split the loop on it, so the LOG after it stays vectorised */
static inline REAL F(floor_t2)(REAL q, REAL floor) {
    UINT uq, uf;
    memcpy(&uq, &q, sizeof q);
    memcpy(&uf, &floor, sizeof floor);
    uq = uq < uf ? uf : uq;
    memcpy(&q, &uq, sizeof q);
    return q;
}

/* Grades of one block, as GBellMF.training_grades: t = x / a - c / a, t2 = max(t^2, 1e-30),
 * z = b log t2, mu = 1 / (1 + e^(z - shift)), shift = max(min_m z - 60, 0) per input and
 * sample; nu (D*M, BT) = each input's grades over their sum.  With pieces (D*M*3, BT): the
 * gradient pieces [s, s log t2, s / t] (s = 1 - mu; s / t = 0 where t2 was floored and
 * mask_floor is set). */
static void F(grades)(int D, int M, const REAL *ia, const REAL *cia, const REAL *bb, int mask_floor,
                      const REAL *xb, REAL *t, REAL *t2, REAL *lt, REAL *z, REAL *sh, REAL *mu,
                      REAL *nu, REAL *pieces, const REAL *kept) {
    const REAL floor_t2 = (REAL)1e-30;
    if (kept) { /* lt and mu are pass 1's, kept (the caller points them there): only t and t2 again */
        for (int k = 0; k < D * M; k++) {
            const REAL *xd = xb + (k / M) * BT;
            REAL *tk = t + k * BT, *qk = t2 + k * BT;
            const REAL iak = ia[k], ck = cia[k];
            for (int b = 0; b < BT; b++) {
                REAL tv = xd[b] * iak - ck;
                REAL q = tv * tv;
                tk[b] = tv;
                qk[b] = F(floor_t2)(q, floor_t2);
            }
        }
    }
    for (int d = 0; d < D; d++) {
        const REAL *xd = xb + d * BT;
        for (int m = 0; m < M && !kept; m++) {
            int k = d * M + m;
            REAL *tk = t + k * BT, *qk = t2 + k * BT, *lk = lt + k * BT, *zk = z + k * BT;
            const REAL iak = ia[k], ck = cia[k], bk = bb[k];
            for (int b = 0; b < BT; b++) {
                REAL tv = xd[b] * iak - ck;
                REAL q = tv * tv;
                q = F(floor_t2)(q, floor_t2);
                REAL l = LOG(q);
                tk[b] = tv;
                qk[b] = q;
                lk[b] = l;
                zk[b] = l * bk;
            }
        }
        const REAL *z0 = z + d * M * BT;
        if (!kept) {
            for (int b = 0; b < BT; b++) sh[b] = z0[b];
            for (int m = 1; m < M; m++) {
                const REAL *zm = z0 + m * BT;
                for (int b = 0; b < BT; b++) sh[b] = zm[b] < sh[b] ? zm[b] : sh[b];
            }
            for (int b = 0; b < BT; b++) {
                REAL v = sh[b] - (REAL)60;
                sh[b] = v > 0 ? v : (REAL)0;
            }
            /* e^(z - shift) first, then the divisions in a loop of their own: with the call to
             * EXP in the same loop each division waited for its exponential (latency-bound) */
            for (int m = 0; m < M; m++) {
                const REAL *zk = z0 + m * BT;
                REAL *uk = mu + (d * M + m) * BT;
                for (int b = 0; b < BT; b++) uk[b] = EXP(zk[b] - sh[b]);
            }
            for (int m = 0; m < M; m++) {
                REAL *uk = mu + (d * M + m) * BT;
                for (int b = 0; b < BT; b++) uk[b] = (REAL)1 / (uk[b] + (REAL)1);
            }
        }
        REAL *tot = sh; /* the shift is spent: its row holds the totals now */
        const REAL *u0 = mu + d * M * BT;
        for (int b = 0; b < BT; b++) tot[b] = u0[b];
        for (int m = 1; m < M; m++) {
            const REAL *um = u0 + m * BT;
            for (int b = 0; b < BT; b++) tot[b] = tot[b] + um[b];
        }
        for (int m = 0; m < M; m++) {
            const REAL *um = u0 + m * BT;
            REAL *nm = nu + (d * M + m) * BT;
            for (int b = 0; b < BT; b++) nm[b] = um[b] / tot[b];
        }
    }
    if (!pieces) return;
    const UINT masked = mask_floor ? 1 : 0;
    for (int k = 0; k < D * M; k++) {
        const REAL *uk = mu + k * BT, *tk = t + k * BT, *qk = t2 + k * BT, *lk = lt + k * BT;
        REAL *p0 = pieces + (3 * k) * BT, *p1 = p0 + BT, *p2 = p1 + BT;
        for (int b = 0; b < BT; b++) {
            REAL s = (REAL)1 - uk[b];
            REAL si = tk[b] / qk[b] * s;
            p0[b] = s;
            p1[b] = lk[b] * s;
            /* 0 where t2 was floored and mask_floor is set, as a mask on the bits (the select
             * (mask_floor && t^2 < floor) ? 0 : si kept this loop scalar, its division too) */
            UINT zero = (UINT)(tk[b] * tk[b] < floor_t2) & masked, bits;
            memcpy(&bits, &si, sizeof si);
            bits &= zero - 1; /* zero 1: no bits kept; 0: all */
            memcpy(&p2[b], &bits, sizeof bits);
        }
    }
}

/* Two MFs per input (M = 2, the paper's banks), pass 1: grades of one block as F(grades) and each
 * input's pairs nu_m nu_m' as anfis_gram forms them, the same operations in the same order (the
 * same bits), in five loops per input instead of a dozen: the block's rows t, t2 and z are not
 * written and read back.  Out: lt, mu (D*2, BT) (what pass 2 keeps), nu (D*2, BT) and
 * pn (D*3, BT), the pairs (0,0), (0,1), (1,1). */
static void F(grades2_gram)(int D, const REAL *ia, const REAL *cia, const REAL *bb, const REAL *xb,
                            REAL *lt, REAL *mu, REAL *nu, REAL *pn) {
    const REAL floor_t2 = (REAL)1e-30;
    for (int d = 0; d < D; d++) {
        const REAL *xd = xb + d * BT;
        const int k0 = 2 * d, k1 = k0 + 1;
        const REAL ia0 = ia[k0], c0 = cia[k0], b0 = bb[k0], ia1 = ia[k1], c1 = cia[k1], b1 = bb[k1];
        REAL *l0 = lt + k0 * BT, *l1 = lt + k1 * BT, *u0 = mu + k0 * BT,
             *u1 = mu + k1 * BT, *n0 = nu + k0 * BT, *n1 = nu + k1 * BT;
        REAL *p00 = pn + 3 * d * BT, *p01 = p00 + BT, *p11 = p01 + BT;
        /* the rows do not overlap: without ivdep gcc wanted more run-time alias checks than it makes
         * (ten streams) and left the loop scalar */
#pragma GCC ivdep
        for (int b = 0; b < BT; b++) { /* the logs, into the rows pass 2 keeps */
            REAL t0 = xd[b] * ia0 - c0, t1 = xd[b] * ia1 - c1;
            REAL q0 = F(floor_t2)(t0 * t0, floor_t2), q1 = F(floor_t2)(t1 * t1, floor_t2);
            l0[b] = LOG(q0);
            l1[b] = LOG(q1);
        }
        /* the shift into u1's row, then e^(z - shift) one MF a loop, z = b log t2 formed again in each
         * (the same product; on AVX2 gcc left one loop of both exponentials and the shift scalar:
         * "control flow in loop") */
#pragma GCC ivdep
        for (int b = 0; b < BT; b++) {
            REAL z0 = l0[b] * b0, z1 = l1[b] * b1;
            REAL sh = z1 < z0 ? z1 : z0;
            REAL v = sh - (REAL)60;
            u1[b] = v > 0 ? v : (REAL)0;
        }
#pragma GCC ivdep
        for (int b = 0; b < BT; b++) u0[b] = EXP(l0[b] * b0 - u1[b]);
#pragma GCC ivdep
        for (int b = 0; b < BT; b++) u1[b] = EXP(l1[b] * b1 - u1[b]);
        /* the divisions in a loop of their own (beside the exponentials each waited for its own) */
#pragma GCC ivdep
        for (int b = 0; b < BT; b++) {
            REAL m0 = (REAL)1 / (u0[b] + (REAL)1), m1 = (REAL)1 / (u1[b] + (REAL)1);
            REAL tot = m0 + m1;
            REAL v0 = m0 / tot, v1 = m1 / tot;
            u0[b] = m0;
            u1[b] = m1;
            n0[b] = v0;
            n1[b] = v1;
            p00[b] = v0 * v0;
            p01[b] = v0 * v1;
            p11[b] = v1 * v1;
        }
    }
}

/* M = 2, pass 2 with pass 1's log t2 and mu kept (lt, mu (D*2, BT), read): nu (D*2, BT) and the
 * gradient pieces (D*2*3, BT) as F(grades) forms them (the same bits), one loop per input. */
static void F(grades2_kept)(int D, const REAL *ia, const REAL *cia, int mask_floor, const REAL *xb,
                            const REAL *lt, const REAL *mu, REAL *nu, REAL *pieces) {
    const REAL floor_t2 = (REAL)1e-30;
    const UINT masked = mask_floor ? 1 : 0;
    for (int d = 0; d < D; d++) {
        const REAL *xd = xb + d * BT;
        const int k0 = 2 * d, k1 = k0 + 1;
        const REAL ia0 = ia[k0], c0 = cia[k0], ia1 = ia[k1], c1 = cia[k1];
        const REAL *l0 = lt + k0 * BT, *l1 = lt + k1 * BT, *u0 = mu + k0 * BT,
                   *u1 = mu + k1 * BT;
        REAL *n0 = nu + k0 * BT, *n1 = nu + k1 * BT;
        REAL *a0 = pieces + 3 * k0 * BT, *a1 = a0 + BT, *a2 = a1 + BT;
        REAL *b0 = pieces + 3 * k1 * BT, *b1 = b0 + BT, *b2 = b1 + BT;
#pragma GCC ivdep
        for (int b = 0; b < BT; b++) {
            REAL t0 = xd[b] * ia0 - c0, t1 = xd[b] * ia1 - c1;
            REAL q0 = F(floor_t2)(t0 * t0, floor_t2), q1 = F(floor_t2)(t1 * t1, floor_t2);
            REAL m0 = u0[b], m1 = u1[b];
            REAL tot = m0 + m1;
            n0[b] = m0 / tot;
            n1[b] = m1 / tot;
            REAL s0 = (REAL)1 - m0, s1 = (REAL)1 - m1;
            REAL i0 = t0 / q0 * s0, i1 = t1 / q1 * s1;
            a0[b] = s0;
            a1[b] = l0[b] * s0;
            b0[b] = s1;
            b1[b] = l1[b] * s1;
            UINT z0 = (UINT)(t0 * t0 < floor_t2) & masked, z1 = (UINT)(t1 * t1 < floor_t2) & masked, w0, w1;
            memcpy(&w0, &i0, sizeof i0);
            memcpy(&w1, &i1, sizeof i1);
            w0 &= z0 - 1;
            w1 &= z1 - 1;
            memcpy(&a2[b], &w0, sizeof w0);
            memcpy(&b2[b], &w1, sizeof w1);
        }
    }
}

/* Pass 2's rest for three inputs of two MFs each and order 1 (D = 3, M = 2, P = 4: every bank of
 * the paper), one block, in one loop over the samples: the strengths wbar_r (the products of
 * F(chain), left to right), f_r = theta_r . [x', 1] and wbar_r f_r (as the rule loop: theta_r0 x'_0
 * first, then + theta_rp x'_p), yhat (the rules in order), e2 = 2 (yhat - y) times mask (1, or 0
 * past the block's end: the products with it are those of the zeroed row, to the bit, in the sums
 * the callers form) and ee[k] = (g_k - nu_k yhat) e2 with g_k the sum of wbar_r f_r over the rules
 * holding MF k (from 0, the rules in order): the same operations in the same order as the loops
 * of anfis_backward, without their rows of wbar, wf, yhat and g.  In: xb (3, BT), yb, nu (6, BT),
 * mask (BT,), th (8, 4); out: e2 (BT,), ee (6, BT). */
static void F(pass2_d3m2)(const REAL *xb, const REAL *yb, const REAL *mid, const REAL *half, const REAL *th,
                          const REAL *nu, const REAL *mask, REAL *e2, REAL *ee) {
    const REAL *x0 = xb, *x1 = xb + BT, *x2 = xb + 2 * BT;
    const REAL *n00 = nu, *n01 = nu + BT, *n10 = nu + 2 * BT, *n11 = nu + 3 * BT, *n20 = nu + 4 * BT,
               *n21 = nu + 5 * BT;
    REAL *g00 = ee, *g01 = ee + BT, *g10 = ee + 2 * BT, *g11 = ee + 3 * BT, *g20 = ee + 4 * BT, *g21 = ee + 5 * BT;
    const REAL m0 = mid[0], m1 = mid[1], m2 = mid[2], h0 = half[0], h1 = half[1], h2 = half[2];
    REAL t[32];
    for (int i = 0; i < 32; i++) t[i] = th[i];
#define P2_RULE(r, w) (((((t[4 * (r)] * a0) + t[4 * (r) + 1] * a1) + t[4 * (r) + 2] * a2) + t[4 * (r) + 3] * (REAL)1) * (w))
#pragma GCC ivdep
    for (int b = 0; b < BT; b++) {
        REAL a0 = (x0[b] - m0) / h0, a1 = (x1[b] - m1) / h1, a2 = (x2[b] - m2) / h2;
        REAL u00 = n00[b], u01 = n01[b], u10 = n10[b], u11 = n11[b], u20 = n20[b], u21 = n21[b];
        REAL p00 = u00 * u10, p01 = u00 * u11, p10 = u01 * u10, p11 = u01 * u11;
        REAL f0 = P2_RULE(0, p00 * u20), f1 = P2_RULE(1, p00 * u21), f2 = P2_RULE(2, p01 * u20),
             f3 = P2_RULE(3, p01 * u21), f4 = P2_RULE(4, p10 * u20), f5 = P2_RULE(5, p10 * u21),
             f6 = P2_RULE(6, p11 * u20), f7 = P2_RULE(7, p11 * u21);
        REAL yh = ((((((f0 + f1) + f2) + f3) + f4) + f5) + f6) + f7;
        REAL e = ((yh - yb[b]) * (REAL)2) * mask[b];
        e2[b] = e;
        g00[b] = ((((((REAL)0 + f0) + f1) + f2) + f3) - u00 * yh) * e;
        g01[b] = ((((((REAL)0 + f4) + f5) + f6) + f7) - u01 * yh) * e;
        g10[b] = ((((((REAL)0 + f0) + f1) + f4) + f5) - u10 * yh) * e;
        g11[b] = ((((((REAL)0 + f2) + f3) + f6) + f7) - u11 * yh) * e;
        g20[b] = ((((((REAL)0 + f0) + f2) + f4) + f6) - u20 * yh) * e;
        g21[b] = ((((((REAL)0 + f1) + f3) + f5) + f7) - u21 * yh) * e;
    }
#undef P2_RULE
}

/* Products over the inputs of one row of each input's Q factors, fac (D*Q, BT) -> out
 * (Q^D, BT), MATLAB order (the last input fastest), multiplied left to right as
 * GridRules._chain; buf0 and buf1 hold Q^(D-1) rows each. */
static void F(chain)(int D, int Q, const REAL *fac, REAL *buf0, REAL *buf1, REAL *out) {
    if (D == 1) {
        memcpy(out, fac, sizeof(REAL) * Q * BT);
        return;
    }
    const REAL *cur = fac;
    long rows = Q;
    for (int d = 1; d < D; d++) {
        REAL *dst = d == D - 1 ? out : (d % 2 ? buf0 : buf1);
        const REAL *fd = fac + (long)d * Q * BT;
        for (long u = 0; u < rows; u++) {
            const REAL *cu = cur + u * BT;
            for (int q = 0; q < Q; q++) {
                const REAL *fq = fd + q * BT;
                REAL *o = dst + (u * Q + q) * BT;
                for (int b = 0; b < BT; b++) o[b] = cu[b] * fq[b];
            }
        }
        cur = dst;
        rows *= Q;
    }
}

/* centred regressors xr (P, BT): [(x - mid) / half, 1] (order 1) or [1] (order 0) */
static void F(regressors)(int D, int P, const REAL *xb, const REAL *mid, const REAL *half, REAL *xr) {
    if (P > 1)
        for (int d = 0; d < D; d++) {
            const REAL md = mid[d], hd = half[d];
            for (int b = 0; b < BT; b++) xr[d * BT + b] = (xb[d * BT + b] - md) / hd;
        }
    for (int b = 0; b < BT; b++) xr[(P - 1) * BT + b] = (REAL)1;
}

/* lanes (U * NC, VW) float64 += the lanes of pairs (U, BT) times cols (NC, BT), row by row: for
 * each strength pair u and regressor pair j, the block's products pairs[u] * cols[j] summed in
 * VW lanes (the vector runs over the samples), in REAL, then added to the float64 lanes (the
 * caller sums the lanes once per system).  Register tiles of 3 rows times 4 columns (12
 * independent FMA chains, 7 loads per 12 FMAs; then 3 x 2, 3 x 1, 1 x 4, 1 x 1); nothing is transposed
 * and nothing padded.  The samples of a block past its end must have zero cols. */
#define GRAM_ACC(k, l) F(vec) a##k##l = {0}
#define GRAM_LD(v, src) F(vec) v; memcpy(&v, (src) + b, sizeof v)
#define GRAM_OUT(k, l) F(lanes_add)(lanes + ((u + k) * NC + j + l) * VW, a##k##l)

/* out (VW,) float64 += the lanes of v */
static inline void F(lanes_add)(double *out, F(vec) v) {
    for (int i = 0; i < VW; i++) out[i] += (double)v[i];
}

ANFIS_FMA static void F(gram_block)(long U, int NC, const REAL *pairs, const REAL *cols, double *lanes) {
    long u = 0;
    for (; u + 3 <= U; u += 3) {
        const REAL *p0 = pairs + u * BT, *p1 = p0 + BT, *p2 = p1 + BT;
        int j = 0;
        for (; j + 4 <= NC; j += 4) {
            const REAL *c0 = cols + (long)j * BT, *c1 = c0 + BT, *c2 = c1 + BT, *c3 = c2 + BT;
            GRAM_ACC(0, 0); GRAM_ACC(0, 1); GRAM_ACC(0, 2); GRAM_ACC(0, 3);
            GRAM_ACC(1, 0); GRAM_ACC(1, 1); GRAM_ACC(1, 2); GRAM_ACC(1, 3);
            GRAM_ACC(2, 0); GRAM_ACC(2, 1); GRAM_ACC(2, 2); GRAM_ACC(2, 3);
            for (int b = 0; b < BT; b += VW) {
                GRAM_LD(x0, p0); GRAM_LD(x1, p1); GRAM_LD(x2, p2);
                GRAM_LD(y0, c0); GRAM_LD(y1, c1); GRAM_LD(y2, c2); GRAM_LD(y3, c3);
                a00 += x0 * y0; a01 += x0 * y1; a02 += x0 * y2; a03 += x0 * y3;
                a10 += x1 * y0; a11 += x1 * y1; a12 += x1 * y2; a13 += x1 * y3;
                a20 += x2 * y0; a21 += x2 * y1; a22 += x2 * y2; a23 += x2 * y3;
            }
            GRAM_OUT(0, 0); GRAM_OUT(0, 1); GRAM_OUT(0, 2); GRAM_OUT(0, 3);
            GRAM_OUT(1, 0); GRAM_OUT(1, 1); GRAM_OUT(1, 2); GRAM_OUT(1, 3);
            GRAM_OUT(2, 0); GRAM_OUT(2, 1); GRAM_OUT(2, 2); GRAM_OUT(2, 3);
        }
        for (; j + 2 <= NC; j += 2) { /* 6 chains: 3 (the 3 x 1 tile) waited on the FMA latency */
            const REAL *c0 = cols + (long)j * BT, *c1 = c0 + BT;
            GRAM_ACC(0, 0); GRAM_ACC(0, 1); GRAM_ACC(1, 0); GRAM_ACC(1, 1); GRAM_ACC(2, 0); GRAM_ACC(2, 1);
            for (int b = 0; b < BT; b += VW) {
                GRAM_LD(x0, p0); GRAM_LD(x1, p1); GRAM_LD(x2, p2); GRAM_LD(y0, c0); GRAM_LD(y1, c1);
                a00 += x0 * y0; a01 += x0 * y1; a10 += x1 * y0; a11 += x1 * y1; a20 += x2 * y0; a21 += x2 * y1;
            }
            GRAM_OUT(0, 0); GRAM_OUT(0, 1); GRAM_OUT(1, 0); GRAM_OUT(1, 1); GRAM_OUT(2, 0); GRAM_OUT(2, 1);
        }
        for (; j < NC; j++) {
            const REAL *c0 = cols + (long)j * BT;
            GRAM_ACC(0, 0); GRAM_ACC(1, 0); GRAM_ACC(2, 0);
            for (int b = 0; b < BT; b += VW) {
                GRAM_LD(x0, p0); GRAM_LD(x1, p1); GRAM_LD(x2, p2); GRAM_LD(y0, c0);
                a00 += x0 * y0; a10 += x1 * y0; a20 += x2 * y0;
            }
            GRAM_OUT(0, 0); GRAM_OUT(1, 0); GRAM_OUT(2, 0);
        }
    }
    for (; u < U; u++) {
        const REAL *p0 = pairs + u * BT;
        int j = 0;
        for (; j + 4 <= NC; j += 4) {
            const REAL *c0 = cols + (long)j * BT, *c1 = c0 + BT, *c2 = c1 + BT, *c3 = c2 + BT;
            GRAM_ACC(0, 0); GRAM_ACC(0, 1); GRAM_ACC(0, 2); GRAM_ACC(0, 3);
            for (int b = 0; b < BT; b += VW) {
                GRAM_LD(x0, p0); GRAM_LD(y0, c0); GRAM_LD(y1, c1); GRAM_LD(y2, c2); GRAM_LD(y3, c3);
                a00 += x0 * y0; a01 += x0 * y1; a02 += x0 * y2; a03 += x0 * y3;
            }
            GRAM_OUT(0, 0); GRAM_OUT(0, 1); GRAM_OUT(0, 2); GRAM_OUT(0, 3);
        }
        for (; j < NC; j++) {
            const REAL *c0 = cols + (long)j * BT;
            GRAM_ACC(0, 0);
            for (int b = 0; b < BT; b += VW) {
                GRAM_LD(x0, p0); GRAM_LD(y0, c0);
                a00 += x0 * y0;
            }
            GRAM_OUT(0, 0);
        }
    }
}
#undef GRAM_ACC
#undef GRAM_LD
#undef GRAM_OUT

/* lanes (VW,) float64 += the lanes of sum over the block of a[b] * c[b] (BT samples, in REAL) */
ANFIS_FMA static void F(dot_block)(const REAL *a, const REAL *c, double *lanes) {
    F(vec) acc0 = {0}, acc1 = {0};
    for (int b = 0; b < BT; b += 2 * VW) {
        F(vec) va, vc, wa, wc;
        memcpy(&va, a + b, sizeof va);
        memcpy(&vc, c + b, sizeof vc);
        memcpy(&wa, a + b + VW, sizeof wa);
        memcpy(&wc, c + b + VW, sizeof wc);
        acc0 += va * vc;
        acc1 += wa * wc;
    }
    for (int j = 0; j < VW; j++) lanes[j] += acc0[j] + acc1[j];
}

static double F(lane_sum)(const double *lanes) {
    double s = 0.0;
    for (int j = 0; j < VW; j++) s += lanes[j];
    return s;
}

/* premises of one system: 1 / a, c / a and b per MF (as the torch kernel forms them) */
static void F(premises)(int DM, const REAL *a, const REAL *bp, const REAL *c, REAL *ia, REAL *cia, REAL *bb) {
    for (int k = 0; k < DM; k++) {
        ia[k] = (REAL)1 / a[k];
        cia[k] = c[k] * ia[k];
        bb[k] = bp[k];
    }
}

/* a 64-byte-aligned arena of rows; NULL when memory ran out */
static REAL *F(arena)(long rows) {
    size_t bytes = sizeof(REAL) * (size_t)rows * BT;
    bytes = (bytes + 63) / 64 * 64;
    return (REAL *)aligned_alloc(64, bytes ? bytes : 64);
}

/* Pass 1.  x (S, D, N), y (S, N); a, b, c (S, D, M); mid, half (S, D): the centring; P = 1 or
 * D + 1; pair_sums (S, U, NP) float64, added to, NP = P (P + 1) / 2 + P: per strength pair the
 * sums of each sample's regressor pairs x'_p x'_q (p <= q, torch.triu_indices order), then
 * x'_p y, formed block by block (as the torch path's reg_pairs, the same products); keep: NULL,
 * or (S, ceil(N / BT), 2, D*M, BT) out, each block's log t2 and mu for anfis_backward. */
int F(anfis_gram)(int S, int D, int M, int P, long N, const REAL *x, const REAL *y, const REAL *a,
                  const REAL *bp, const REAL *c, const REAL *mid, const REAL *half, int mask_floor,
                  double *pair_sums, REAL *keep) {
    const int DM = D * M, Q = M * (M + 1) / 2, NP = P * (P + 1) / 2 + P;
    const long U = anfis_ipow(Q, D), U1 = anfis_ipow(Q, D - 1), nblocks = (N + BT - 1) / BT;
    /* rows: xb D, yb 1, t t2 lt z mu nu 6 DM, sh 1, pn D*Q, buf0 buf1 2 U1, pairs U, ia cia bb 3,
     * xr P, cols NP (the block's regressor pairs) */
    const long rows = D + 1 + 6L * DM + 1 + (long)D * Q + 2 * U1 + U + 3 + P + NP;
    REAL *w = F(arena)(rows);
    double *acc = (double *)malloc(sizeof(double) * (size_t)(U * NP * VW)); /* (U, NP, VW) lanes */
    if (!w || !acc) {
        free(w);
        free(acc);
        return -1;
    }
    REAL *xb = w, *yb = xb + D * BT, *t = yb + BT, *t2 = t + DM * BT, *lt = t2 + DM * BT,
         *z = lt + DM * BT, *mu = z + DM * BT, *nu = mu + DM * BT, *sh = nu + DM * BT,
         *pn = sh + BT, *buf0 = pn + (long)D * Q * BT, *buf1 = buf0 + U1 * BT, *pairs = buf1 + U1 * BT,
         *ia = pairs + U * BT, *cia = ia + BT, *bb = cia + BT, *xr = bb + BT, *cols = xr + (long)P * BT;
    for (int s = 0; s < S; s++) {
        const REAL *xs = x + (long)s * D * N, *ys = y + (long)s * N;
        F(premises)(DM, a + (long)s * DM, bp + (long)s * DM, c + (long)s * DM, ia, cia, bb);
        double *ps = pair_sums + (long)s * U * NP;
        memset(acc, 0, sizeof(double) * (size_t)(U * NP * VW));
        for (long n0 = 0; n0 < N; n0 += BT) {
            const int nb = N - n0 < BT ? (int)(N - n0) : BT;
            F(load_block)(D, N, n0, nb, xs, ys, xb, yb);
            /* with keep: log t2 and mu written straight into the block's kept rows */
            REAL *kb = keep ? keep + ((long)s * nblocks + n0 / BT) * 2 * DM * BT : NULL;
            REAL *ltb = kb ? kb : lt, *mub = kb ? kb + DM * BT : mu;
            if (M == 2)
                F(grades2_gram)(D, ia, cia, bb, xb, ltb, mub, nu, pn);
            else
                F(grades)(D, M, ia, cia, bb, mask_floor, xb, t, t2, ltb, z, sh, mub, nu, NULL, NULL);
            /* each input's pairs nu_m nu_m' (m <= m'), column by column, as GridRules.strength_pairs */
            for (int d = 0; d < D && M != 2; d++) {
                int k = 0;
                for (int m = 0; m < M; m++)
                    for (int i = 0; i <= m; i++, k++) {
                        const REAL *ni = nu + (d * M + i) * BT, *nm = nu + (d * M + m) * BT;
                        REAL *o = pn + (d * Q + k) * BT;
                        for (int b = 0; b < BT; b++) o[b] = ni[b] * nm[b];
                    }
            }
            F(chain)(D, Q, pn, buf0, buf1, pairs);
            F(regressors)(D, P, xb, mid + (long)s * D, half + (long)s * D, xr);
            { /* x'_p x'_q (p <= q), then x'_p y; zero past the block's end (in a loop of its own: the
               * select b < nb ? ... : 0 in the products' loop kept it scalar) */
                int j = 0;
                for (int p = 0; p < P; p++)
                    for (int q = p; q < P; q++, j++) {
                        const REAL *xp = xr + p * BT, *xq = xr + q * BT;
                        REAL *o = cols + (long)j * BT;
                        for (int b = 0; b < BT; b++) o[b] = xp[b] * xq[b];
                    }
                for (int p = 0; p < P; p++, j++) {
                    const REAL *xp = xr + p * BT;
                    REAL *o = cols + (long)j * BT;
                    for (int b = 0; b < BT; b++) o[b] = xp[b] * yb[b];
                }
                if (nb < BT)
                    for (int k = 0; k < NP; k++) memset(cols + (long)k * BT + nb, 0, sizeof(REAL) * (BT - nb));
            }
            F(gram_block)(U, NP, pairs, cols, acc);
        }
        for (long u = 0; u < U * NP; u++) ps[u] += F(lane_sum)(acc + u * VW);
    }
    free(w);
    free(acc);
    return 0;
}

/* Pass 2.  As pass 1, with theta (S, R, P) the consequents in the centred basis; sse (S,)
 * and sums (S, D, M, 3) float64, added to (sse as sum of (2 e)^2 / 4, as FusedEpoch); kept:
 * NULL (recompute the grades) or what anfis_gram kept at the same premises. */
ANFIS_O3 int F(anfis_backward)(int S, int D, int M, int P, long N, const REAL *x, const REAL *y, const REAL *a,
                      const REAL *bp, const REAL *c, const REAL *mid, const REAL *half, int mask_floor,
                      const REAL *theta, double *sse, double *sums, const REAL *kept) {
    const int DM = D * M;
    const long R = anfis_ipow(M, D), R1 = anfis_ipow(M, D - 1), nblocks = (N + BT - 1) / BT;
    /* rows: xb D, yb 1, t t2 lt z mu nu 6 DM, sh 1, pieces 3 DM, buf0 buf1 2 R1, wbar R, wf R,
     * xr P, yhat e2 2, gs DM, ia cia bb 3, ee 1 */
    const long rows = D + 1 + 6L * DM + 1 + 3L * DM + 2 * R1 + 2 * R + P + 2 + DM + 3 + 1;
    REAL *w = F(arena)(rows);
    int *digit = (int *)malloc(sizeof(int) * (size_t)(R * D));
    double *lanes = (double *)malloc(sizeof(double) * (size_t)(3 * DM + 1) * VW); /* sums, then sse */
    if (!w || !digit || !lanes) {
        free(w);
        free(digit);
        free(lanes);
        return -1;
    }
    REAL *xb = w, *yb = xb + D * BT, *t = yb + BT, *t2 = t + DM * BT, *lt = t2 + DM * BT,
         *z = lt + DM * BT, *mu = z + DM * BT, *nu = mu + DM * BT, *sh = nu + DM * BT,
         *pieces = sh + BT, *buf0 = pieces + 3L * DM * BT, *buf1 = buf0 + R1 * BT,
         *wbar = buf1 + R1 * BT, *wf = wbar + R * BT, *xr = wf + R * BT, *yhat = xr + (long)P * BT,
         *e2 = yhat + BT, *gs = e2 + BT, *ia = gs + DM * BT, *cia = ia + BT, *bb = cia + BT,
         *ee = bb + BT;
    for (long r = 0; r < R; r++) { /* MF of rule r on input d: digit d of r in base M, last fastest */
        long v = r;
        for (int d = D - 1; d >= 0; d--) {
            digit[r * D + d] = d * M + (int)(v % M);
            v /= M;
        }
    }
    for (int s = 0; s < S; s++) {
        const REAL *xs = x + (long)s * D * N, *ys = y + (long)s * N, *th = theta + (long)s * R * P;
        F(premises)(DM, a + (long)s * DM, bp + (long)s * DM, c + (long)s * DM, ia, cia, bb);
        double *out = sums + (long)s * DM * 3, *sse_lanes = lanes + 3L * DM * VW;
        memset(lanes, 0, sizeof(double) * (size_t)(3 * DM + 1) * VW);
        for (long n0 = 0; n0 < N; n0 += BT) {
            const int nb = N - n0 < BT ? (int)(N - n0) : BT;
            F(load_block)(D, N, n0, nb, xs, ys, xb, yb);
            const REAL *kb = kept ? kept + ((long)s * nblocks + n0 / BT) * 2 * DM * BT : NULL;
            REAL *ltb = kb ? (REAL *)kb : lt, *mub = kb ? (REAL *)kb + DM * BT : mu; /* read only when kept */
            if (M == 2 && kb)
                F(grades2_kept)(D, ia, cia, mask_floor, xb, ltb, mub, nu, pieces);
            else
                F(grades)(D, M, ia, cia, bb, mask_floor, xb, t, t2, ltb, z, sh, mub, nu, pieces, kb);
            if (D == 3 && M == 2 && P == 4) {
                REAL *mask = yhat, *ek = gs; /* the rows of yhat and g, spare here */
                for (int b = 0; b < BT; b++) mask[b] = (REAL)1;
                for (int b = nb; b < BT; b++) mask[b] = (REAL)0;
                F(pass2_d3m2)(xb, yb, mid + (long)s * D, half + (long)s * D, th, nu, mask, e2, ek);
                F(dot_block)(e2, e2, sse_lanes);
                for (int k = 0; k < DM; k++)
                    for (int j = 0; j < 3; j++)
                        F(dot_block)(pieces + (3 * k + j) * BT, ek + k * BT, lanes + (3 * k + j) * VW);
                continue;
            }
            F(chain)(D, M, nu, buf0, buf1, wbar);
            F(regressors)(D, P, xb, mid + (long)s * D, half + (long)s * D, xr);
            for (long r = 0; r < R; r++) { /* wf = wbar_r f_r, f_r = theta_r . [x', 1] */
                REAL *o = wf + r * BT;
                const REAL *wr = wbar + r * BT;
                const REAL t0 = th[r * P];
                for (int b = 0; b < BT; b++) o[b] = t0 * xr[b];
                for (int p = 1; p < P; p++) {
                    const REAL tp = th[r * P + p], *xp = xr + p * BT;
                    for (int b = 0; b < BT; b++) o[b] += tp * xp[b];
                }
                for (int b = 0; b < BT; b++) o[b] *= wr[b];
            }
            for (int b = 0; b < BT; b++) yhat[b] = wf[b];
            for (long r = 1; r < R; r++)
                for (int b = 0; b < BT; b++) yhat[b] += wf[r * BT + b];
            for (int b = 0; b < BT; b++) e2[b] = (yhat[b] - yb[b]) * (REAL)2;
            if (nb < BT) memset(e2 + nb, 0, sizeof(REAL) * (BT - nb)); /* (a select in the loop: scalar) */
            F(dot_block)(e2, e2, sse_lanes);
            /* d SSE / d log mu[d, m] = 2 e (sum of wf over the rules holding (d, m) - nu yhat) */
            memset(gs, 0, sizeof(REAL) * DM * BT);
            for (long r = 0; r < R; r++)
                for (int d = 0; d < D; d++) {
                    REAL *g = gs + digit[r * D + d] * BT;
                    const REAL *wr = wf + r * BT;
                    for (int b = 0; b < BT; b++) g[b] += wr[b];
                }
            for (int k = 0; k < DM; k++) {
                REAL *g = gs + k * BT;
                const REAL *nk = nu + k * BT;
                for (int b = 0; b < BT; b++) ee[b] = (g[b] - nk[b] * yhat[b]) * e2[b];
                for (int j = 0; j < 3; j++) F(dot_block)(pieces + (3 * k + j) * BT, ee, lanes + (3 * k + j) * VW);
            }
        }
        for (int k = 0; k < 3 * DM; k++) out[k] += F(lane_sum)(lanes + k * VW);
        sse[s] += F(lane_sum)(sse_lanes) / 4.0;
    }
    free(w);
    free(digit);
    free(lanes);
    return 0;
}

#undef F
#undef VW
/* the instantiation's parameters end with it */
#undef REAL
#undef UINT
#undef BT
#undef TSFX
#undef EXP
#undef LOG

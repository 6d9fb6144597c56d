/* reduce.cl -- segmented reductions: argmin (PSO g_best per swarm), max with input flags (log-weight
 * normalisation), sums of weights (effective sample size), log-sum-exp; plus the portable weight exponential.
 *
 * Segments: n values split into consecutive segments of S values (the last may be shorter); one work-group per
 * segment, work-items stride over the segment, then a tree in local memory.  Work-group size W must be a power
 * of two; launch global = n_segments * W, local = W.
 *
 * Functions for other files:
 *   float clpfpso_exp_weight(float x)  exp(x) for x <= 0 using only correctly rounded float32 + and * (no FMA
 *       contraction, no built-in exp), so the same bits come out on every device and in
 *       clpfpso.reference.exp_weight.  Results below FLT_MIN (x < -87) are returned as exactly 0, so no device
 *       that flushes denormals disagrees.  Relative error <= 4 ulp vs exp (tests/tolerances.py).
 *   float clpfpso_weight(float lw, float lw_max, uint flags)  w = exp(lw - lw_max) of one log-weight:
 *       NaN -> 0; when flags says the set is unusable (+inf present or no finite weight) every w is 1.
 *
 *   CLPFPSO_WG_REDUCE(l, W, STEP)  the one work-group tree reduction of the package (every kernel's local-memory
 *       reduction is this macro): for s = P/2, P/4, .., 1 (P = W rounded up to a power of two) each work-item
 *       l < s with l + s < W runs STEP(l, l + s) (combine slot l + s into slot l of its local arrays), so slot 0
 *       ends with the whole group's value, in an order that depends only on W.  A barrier comes before every
 *       step and after the last one; the trip count depends only on W, so every work-item reaches every
 *       barrier the same number of times.  Call it from uniform control flow only (no early return before it,
 *       not inside a branch or loop whose trip count differs between work-items of the group).
 *
 * Flag bits (written by segmented_max, read by the weight users; clpfpso/layout.py FLAG_*):
 */
#ifndef CLPFPSO_REDUCE_CL
#define CLPFPSO_REDUCE_CL

/* clpfpso/layout.py FLAG_* (passed to every build) */
#ifndef REDUCE_FLAG_NAN
#define REDUCE_FLAG_NAN 1        /* some value was NaN (it was treated as -inf / weight 0) */
#endif
#ifndef REDUCE_FLAG_POSINF
#define REDUCE_FLAG_POSINF 2     /* some value was +inf */
#endif
#ifndef REDUCE_FLAG_ALL_NEGINF
#define REDUCE_FLAG_ALL_NEGINF 4 /* no value above -inf (all -inf or NaN); set by the finalising pass */
#endif
#if REDUCE_FLAG_NAN != 1 || REDUCE_FLAG_POSINF != 2 || REDUCE_FLAG_ALL_NEGINF != 4
#error "reduce.cl's flag bits disagree with the flag bits of clpfpso/layout.py"
#endif
#define REDUCE_FLAG_UNUSABLE (REDUCE_FLAG_POSINF | REDUCE_FLAG_ALL_NEGINF)

#define CLPFPSO_WG_REDUCE(l, W, step_)                                                                \
    do {                                                                                              \
        uint p2_ = 1u;                                                                                \
        while (p2_ < (uint)(W)) p2_ <<= 1;                                                            \
        for (uint s_ = p2_ >> 1; s_ > 0u; s_ >>= 1) {                                                 \
            barrier(CLK_LOCAL_MEM_FENCE);                                                             \
            if ((uint)(l) < s_ && (uint)(l) + s_ < (uint)(W)) { step_((uint)(l), (uint)(l) + s_); }   \
        }                                                                                             \
        barrier(CLK_LOCAL_MEM_FENCE);                                                                 \
    } while (0)

inline float clpfpso_exp_weight(float x)
{
#pragma OPENCL FP_CONTRACT OFF
    /* Cody-Waite: x = k ln2 + r, |r| <= ln2/2; e^r by degree-7 Taylor/Horner; times 2^k built from bits.
     * LN2_HI has 9 significant bits so k * LN2_HI is exact for |k| <= 127.  Every step is one IEEE-rounded
     * op (FP_CONTRACT OFF forbids fusing p * r + c), mirrored op for op in clpfpso.reference.exp_weight. */
    if (!(x >= -87.0f)) return 0.0f; /* also NaN */
    x = fmin(x, 0.0f);
    const float k = rint(x * 0x1.715476p+0f);
    float r = x - k * 0x1.63p-1f;
    r = r - k * -0x1.bd0106p-13f;
    float p = 0x1.a01a02p-13f; /* 1/7! */
    p = p * r + 0x1.6c16c2p-10f; /* 1/6! */
    p = p * r + 0x1.111112p-7f; /* 1/5! */
    p = p * r + 0x1.555556p-5f; /* 1/4! */
    p = p * r + 0x1.555556p-3f; /* 1/3! */
    p = p * r + 0.5f;
    p = p * r + 1.0f;
    p = p * r + 1.0f;
    return p * as_float((uint)((int)k + 127) << 23); /* k in [-126, 0]: 2^k is a normal float */
}

inline float clpfpso_weight(float lw, float lw_max, uint flags)
{
    if (flags & REDUCE_FLAG_UNUSABLE) return 1.0f;
    return isnan(lw) ? 0.0f : clpfpso_exp_weight(lw - lw_max);
}

inline uint reduce_segment_bounds(uint n, uint segment, uint *lo)
{
    *lo = get_group_id(0) * segment;
    return min(n, *lo + segment);
}

/* The arg-min rule of the package (segmented_argmin, the swarms' g_best in trackers.cl and raster.cl's fused
 * epilogue): NaN counts as +inf, ties go to the lowest index, so any reduction order gives the same answer.
 * REDUCE_ARGMIN_TAKE(v, j, bv, bi): a work-item's running (value bv, index bi), start (INFINITY, 0xffffffff),
 * indices j visited in increasing order.  REDUCE_ARGMIN_STEP(lval, lidx, a, b): slot b into slot a; empty slots
 * carry index 0xffffffff and lose every tie. */
#define REDUCE_ARGMIN_TAKE(v_, j_, bv_, bi_)                                                    \
    do {                                                                                        \
        float rv_ = (v_);                                                                       \
        rv_ = isnan(rv_) ? INFINITY : rv_;                                                      \
        if (rv_ < (bv_) || (bi_) == 0xffffffffu) { (bv_) = rv_; (bi_) = (j_); }                 \
    } while (0)
#define REDUCE_ARGMIN_STEP(lval_, lidx_, a, b) {                                                \
        const float v2_ = (lval_)[b], v1_ = (lval_)[a];                                         \
        const uint i2_ = (lidx_)[b], i1_ = (lidx_)[a];                                          \
        if (v2_ < v1_ || (v2_ == v1_ && i2_ < i1_)) { (lval_)[a] = v2_; (lidx_)[a] = i2_; }     \
    }

/* The whole group's arg-min of the work-items' running (bv, bi) into slot 0 of the local arrays named lval and
 * lidx in scope (float and uint, W each); uniform control flow only (CLPFPSO_WG_REDUCE). */
#define REDUCE_ARGMIN_STEP_L(a, b) REDUCE_ARGMIN_STEP(lval, lidx, a, b)
#define REDUCE_GROUP_ARGMIN(l_, w_, bv_, bi_)                                                   \
    do {                                                                                        \
        lval[l_] = (bv_);                                                                       \
        lidx[l_] = (bi_);                                                                       \
        CLPFPSO_WG_REDUCE(l_, w_, REDUCE_ARGMIN_STEP_L);                                        \
    } while (0)

/* Max of the non-NaN values and the flags (segmented_max's rules; search.cl resample_prepare too): a work-item's
 * running (m, f), start (-INFINITY, 0), then REDUCE_MAXFLAGS_END(m, f) (the POSINF bit), then the group's
 * REDUCE_MAXFLAGS_STEP over local arrays lmax_, lflags_. */
#define REDUCE_MAXFLAGS_TAKE(v_, m_, f_)                                                        \
    do {                                                                                        \
        const float rv_ = (v_);                                                                 \
        if (isnan(rv_)) (f_) |= REDUCE_FLAG_NAN;                                                \
        else (m_) = fmax((m_), rv_);                                                            \
    } while (0)
#define REDUCE_MAXFLAGS_END(m_, f_) do { if ((m_) == INFINITY) (f_) |= REDUCE_FLAG_POSINF; } while (0)
#define REDUCE_MAXFLAGS_STEP(lmax_, lflags_, a, b)                                              \
    { (lmax_)[a] = fmax((lmax_)[a], (lmax_)[b]); (lflags_)[a] |= (lflags_)[b]; }
/* the group's (max, flags) into slot 0 of the local arrays named lmax and lflags in scope (W each) */
#define REDUCE_MAXFLAGS_STEP_L(a, b) REDUCE_MAXFLAGS_STEP(lmax, lflags, a, b)
#define REDUCE_GROUP_MAXFLAGS(l_, w_, m_, f_)                                                   \
    do {                                                                                        \
        REDUCE_MAXFLAGS_END(m_, f_);                                                            \
        lmax[l_] = (m_);                                                                        \
        lflags[l_] = (f_);                                                                      \
        CLPFPSO_WG_REDUCE(l_, w_, REDUCE_MAXFLAGS_STEP_L);                                      \
    } while (0)

/* out_max[g] = max of non-NaN values of segment g (-inf if none); out_flags[g] = NAN/POSINF bits, OR-ed with
 * in_flags[j] of the segment's elements when use_in_flags (second pass over first-pass partials); finalize
 * adds ALL_NEGINF when the maximum is -inf. */
__kernel void segmented_max(__global const float *values, const uint n, const uint segment,
                            __global const uint *in_flags, const uint use_in_flags, const uint finalize,
                            __global float *out_max, __global uint *out_flags,
                            __local float *lmax, __local uint *lflags)
{
    const uint l = get_local_id(0), W = get_local_size(0);
    uint lo, hi = reduce_segment_bounds(n, segment, &lo);
    float m = -INFINITY;
    uint f = 0;
    for (uint j = lo + l; j < hi; j += W) {
        REDUCE_MAXFLAGS_TAKE(values[j], m, f);
        if (use_in_flags) f |= in_flags[j];
    }
    REDUCE_GROUP_MAXFLAGS(l, W, m, f);
    if (l == 0) {
        float mm = lmax[0];
        uint ff = lflags[0];
        if (finalize && mm == -INFINITY) ff |= REDUCE_FLAG_ALL_NEGINF;
        out_max[get_group_id(0)] = mm;
        out_flags[get_group_id(0)] = ff;
    }
}

/* Per segment: index (into values, not into the segment) of the minimum and the minimum; NaN counts as +inf,
 * ties go to the lowest index (so the result does not depend on W or on the device). */
__kernel void segmented_argmin(__global const float *values, const uint n, const uint segment,
                               __global int *out_index, __global float *out_value,
                               __local float *lval, __local uint *lidx)
{
    const uint l = get_local_id(0), W = get_local_size(0);
    uint lo, hi = reduce_segment_bounds(n, segment, &lo);
    float bv = INFINITY;
    uint bi = 0xffffffffu;
    for (uint j = lo + l; j < hi; j += W) REDUCE_ARGMIN_TAKE(values[j], j, bv, bi);
    REDUCE_GROUP_ARGMIN(l, W, bv, bi);
    if (l == 0) {
        out_index[get_group_id(0)] = (int)lidx[0];
        out_value[get_group_id(0)] = lval[0];
    }
}

/* the two-array sum step of weight_sums and ess_final (arrays l1, l2) */
#define REDUCE_SUM2_STEP(a, b) { l1[a] += l1[b]; l2[a] += l2[b]; }

/* Partial sums of w and w^2 per segment, w = clpfpso_weight(lw, *lw_max, *flags). */
__kernel void weight_sums(__global const float *lw, const uint n, const uint segment,
                          __global const float *lw_max, __global const uint *flags,
                          __global float *out_s1, __global float *out_s2,
                          __local float *l1, __local float *l2)
{
    const uint l = get_local_id(0), W = get_local_size(0);
    uint lo, hi = reduce_segment_bounds(n, segment, &lo);
    const float m = lw_max[0];
    const uint f = flags[0];
    float s1 = 0.0f, s2 = 0.0f;
    for (uint j = lo + l; j < hi; j += W) {
        float w = clpfpso_weight(lw[j], m, f);
        s1 += w;
        s2 += w * w;
    }
    l1[l] = s1;
    l2[l] = s2;
    CLPFPSO_WG_REDUCE(l, W, REDUCE_SUM2_STEP);
    if (l == 0) { out_s1[get_group_id(0)] = l1[0]; out_s2[get_group_id(0)] = l2[0]; }
}

/* One work-group: ESS = (sum s1)^2 / sum s2 over n_part partial sums.  sum s2 >= 1 (the largest weight is
 * exactly 1, or every weight is 1), so the result is finite and in [1, n]. */
__kernel void ess_final(__global const float *s1, __global const float *s2, const uint n_part,
                        __global float *out, __local float *l1, __local float *l2)
{
    const uint l = get_local_id(0), W = get_local_size(0);
    float a = 0.0f, b = 0.0f;
    for (uint j = l; j < n_part; j += W) { a += s1[j]; b += s2[j]; }
    l1[l] = a;
    l2[l] = b;
    CLPFPSO_WG_REDUCE(l, W, REDUCE_SUM2_STEP);
    if (l == 0) out[0] = l1[0] * (l1[0] / l2[0]);
}

/* Per segment: log(sum exp(v)) = m + log(sum exp(v - m)), m the segment max; NaN counts as -inf; an all -inf
 * segment gives -inf, a segment holding +inf gives +inf.  Built-in exp/log: see tests/tolerances.py. */
__kernel void segmented_logsumexp(__global const float *values, const uint n, const uint segment,
                                  __global float *out, __local float *lbuf)
{
    const uint l = get_local_id(0), W = get_local_size(0);
    uint lo, hi = reduce_segment_bounds(n, segment, &lo);
    float m = -INFINITY;
    for (uint j = lo + l; j < hi; j += W) {
        float v = values[j];
        if (!isnan(v)) m = fmax(m, v);
    }
    lbuf[l] = m;
#define MAX_STEP(a, b) lbuf[a] = fmax(lbuf[a], lbuf[b])
    CLPFPSO_WG_REDUCE(l, W, MAX_STEP);
#undef MAX_STEP
    m = lbuf[0];
    barrier(CLK_LOCAL_MEM_FENCE);
    float s1 = 0.0f;
    if (isfinite(m)) {
        for (uint j = lo + l; j < hi; j += W) {
            float v = values[j];
            if (!isnan(v)) s1 += exp(v - m);
        }
    }
    lbuf[l] = s1;
#define SUM_STEP(a, b) lbuf[a] += lbuf[b]
    CLPFPSO_WG_REDUCE(l, W, SUM_STEP);
#undef SUM_STEP
    if (l == 0) out[get_group_id(0)] = isfinite(m) ? m + log(lbuf[0]) : m;
}

#endif /* CLPFPSO_REDUCE_CL */

// clpfpso-requires: philox.cl reduce.cl batch.cl
/* search.cl -- parallel binary search and particle resampling.  List philox.cl and reduce.cl before it.
 *
 * Binary search: clpfpso_upper_bound(a, n, v) = number of leading entries of a with a[j] <= v found by the
 * probe sequence of std::upper_bound; for sorted a it equals numpy.searchsorted(a, v, side="right").
 * clpfpso.reference.upper_bound runs the same probes, so results match bit for bit even where a float CDF is
 * not monotone by an ulp.  Search results are clamped to n - 1.
 *
 * Resampling (clpfpso.primitives.Resampler runs these in order, all on the device):
 *   1. segmented_max (reduce.cl), two passes: m = max of the non-NaN log-weights, flags.
 *   2. resample_weights: w[i] = clpfpso_weight(lw[i], m, flags) = exp(lw - m), portable exp (reduce.cl).
 *   3. scan.cl inclusive scan of w (a Blelloch tree: order independent of the work-group size).
 *   4. resample_normalise: c[i] = cdf[i] / cdf[n-1] (c[n-1] = 1 exactly); values below FLT_MIN become 0.
 *   5. resample_search: position u_i by scheme, j = min(upper_bound(c, n, u_i), n - 1); if w[j] == 0,
 *      j = prev[j] - 1, where prev (a max-scan of nz[i] = w[i] > 0 ? i + 1 : 0, also written by step 2) gives
 *      the last non-zero-weight particle at or before j.
 * Why step 5 looks at w: the tree scan's rounding differs between entries, so c[j] of a zero-weight particle
 * can exceed c[j-1] by up to the scan error bound, and a position in that sliver would pick a particle of
 * weight 0 (e.g. an invalid pose with log-weight -inf).  Such a position is within the CDF's rounding error
 * of the boundary after the previous non-zero particle, which therefore takes it.  One exists: c[j] > 0 needs
 * a non-zero weight at or before j (sums of zeros are exactly 0), and a clamped j = n - 1 has all of them.
 * Uniforms: U_i = u01_from_u32(word x of philox4x32_10(ctr = (0, i, counter, stream), key(seed))).
 *   RESAMPLE_MULTINOMIAL: u_i = U_i;  RESAMPLE_STRATIFIED: u_i = (i + U_i) / M;
 *   RESAMPLE_SYSTEMATIC:  u_i = (i + U_0) / M  (one U for all i, from particle 0's counter).
 * Bit-exactness vs numpy needs IEEE division for steps 4-5: the host builds this program with
 * -cl-fp32-correctly-rounded-divide-sqrt when the device supports it (primitives.Resampler.bit_exact).
 */
#ifndef CLPFPSO_SEARCH_CL
#define CLPFPSO_SEARCH_CL

#ifndef CLPFPSO_PHILOX_CL
#error "search.cl needs philox.cl listed before it in the same program"
#endif
#ifndef CLPFPSO_REDUCE_CL
#error "search.cl needs reduce.cl listed before it in the same program"
#endif

/* scheme codes: clpfpso/layout.py RESAMPLE_SCHEMES (passed to every build) */
#ifndef RESAMPLE_MULTINOMIAL
#define RESAMPLE_MULTINOMIAL 0
#endif
#ifndef RESAMPLE_STRATIFIED
#define RESAMPLE_STRATIFIED 1
#endif
#ifndef RESAMPLE_SYSTEMATIC
#define RESAMPLE_SYSTEMATIC 2
#endif
#if RESAMPLE_MULTINOMIAL != 0 || RESAMPLE_STRATIFIED != 1 || RESAMPLE_SYSTEMATIC != 2
#error "search.cl's scheme codes disagree with the scheme codes of clpfpso/layout.py"
#endif

inline uint clpfpso_upper_bound(__global const float *a, uint n, float v)
{
    uint lo = 0, len = n;
    while (len > 0) {
        uint h = len >> 1, mid = lo + h;
        if (a[mid] <= v) {
            lo = mid + 1;
            len -= h + 1;
        } else {
            len = h;
        }
    }
    return lo;
}

__kernel void search_sorted(__global const float *a, const uint n, __global const float *v, const uint m,
                            __global int *out)
{
    uint i = get_global_id(0);
    if (i < m) out[i] = (int)min(clpfpso_upper_bound(a, n, v[i]), n - 1);
}

__kernel void resample_weights(__global const float *lw, const uint n, __global const float *lw_max,
                               __global const uint *flags, __global float *w, __global uint *nz)
{
    uint i = get_global_id(0);
    if (i >= n) return;
    float wi = clpfpso_weight(lw[i], lw_max[0], flags[0]);
    w[i] = wi;
    nz[i] = wi > 0.0f ? i + 1 : 0u;
}

/* cdf is the inclusive scan of non-negative weights whose largest is 1, so cdf[n-1] >= 1 and the division is
 * finite.  Flushing sub-FLT_MIN quotients to 0 keeps devices without denormals in agreement; no position
 * u_i >= 2^-46 can fall between 0 and FLT_MIN, so the search result is unchanged by it. */
__kernel void resample_normalise(__global const float *cdf, const uint n, __global float *c)
{
    uint i = get_global_id(0);
    if (i >= n) return;
    float q = (i == n - 1) ? 1.0f : cdf[i] / cdf[n - 1];
    c[i] = q < FLT_MIN ? 0.0f : q;
}

inline float clpfpso_resample_position(uint i, uint m, uint scheme, uint2 key, uint counter, uint stream)
{
    uint p = scheme == RESAMPLE_SYSTEMATIC ? 0u : i;
    float u = u01_from_u32(philox4x32_10((uint4)(0u, p, counter, stream), key).x);
    return scheme == RESAMPLE_MULTINOMIAL ? u : ((float)i + u) / (float)m;
}

/* The particle position u falls on: the CDF entry (side "right", clamped to n - 1), or for a zero-weight
 * particle the previous non-zero one (resample_search and resample_pick). */
inline uint clpfpso_resample_choose(__global const float *c, __global const float *w, __global const uint *prev,
                                    const uint n, const float u)
{
    uint j = min(clpfpso_upper_bound(c, n, u), n - 1);
    if (w[j] == 0.0f && prev[j] > 0u) j = prev[j] - 1;
    return j;
}

/* The uniforms' counter is counter + counter_stride * counterp[0]: a tracker passes its frame word (written once
 * per frame) so no argument changes inside a frame; counter_stride = 0 gives the plain host counter. */
__kernel void resample_search(__global const float *c, __global const float *w, __global const uint *prev,
                              const uint n, const uint m, const uint scheme, const uint seed_lo,
                              const uint seed_hi, const uint counter, __global const uint *counterp,
                              const uint counter_stride, const uint stream, __global int *out)
{
    uint i = get_global_id(0);
    if (i >= m) return;
    const uint ctr = counter + counter_stride * counterp[0];
    float u = clpfpso_resample_position(i, m, scheme, philox_key(seed_lo, seed_hi), ctr, stream);
    out[i] = (int)clpfpso_resample_choose(c, w, prev, n, u);
}

/* Everything of a resampling before the search in one launch of ONE work-group (the fused resampler,
 * clpfpso.primitives.Resampler(fused=True)): the same values, bit for bit, as segmented_max (two passes) +
 * resample_weights + the float scan (scan.cl: one Blelloch tree over the weights zero-padded to a power of two
 * P, so the same tree computed here in one group's local memory gives the same additions) + the max scan of
 * nz + resample_normalise, then the search positions u of the n_out outputs (resample_search's, stored in pos).
 * Local memory: lf, lu of P >= n floats / uints (P a power of two), lrf, lru of W.  Every loop that holds a
 * barrier has a trip count that depends only on P and W: uniform.  Outputs: lw_max[0], flags[0] (as
 * segmented_max's finalising pass), w (weights), c (normalised CDF), prev (inclusive max scan of nz), pos. */
__kernel void resample_prepare(__global const float *lw, const uint n, const uint P, __global float *lw_max,
                               __global uint *flags, __global float *w, __global float *c, __global uint *prev,
                               const uint m, const uint scheme, const uint seed_lo, const uint seed_hi,
                               const uint counter, __global const uint *counterp, const uint counter_stride,
                               const uint stream, __global float *pos, __local float *lf, __local uint *lu,
                               __local float *lrf, __local uint *lru)
{
    const uint l = get_local_id(0), W = get_local_size(0);
    BATCH_SHIFT(lw, n); BATCH_SHIFT(lw_max, 1); BATCH_SHIFT(flags, 1); BATCH_SHIFT(w, n); BATCH_SHIFT(c, n);
    BATCH_SHIFT(prev, n); BATCH_SHIFT(counterp, BATCH_FRAME_WORDS); BATCH_SHIFT(pos, m);
    __local float l_last;
    /* ---- max of the non-NaN log-weights and the flags (segmented_max's rules) ---- */
    float mx = -INFINITY;
    uint fl = 0;
    for (uint j = l; j < n; j += W) REDUCE_MAXFLAGS_TAKE(lw[j], mx, fl);
    __local float *lmax = lrf;
    __local uint *lflags = lru;
    REDUCE_GROUP_MAXFLAGS(l, W, mx, fl);
    mx = lmax[0];
    fl = lflags[0] | ((mx == -INFINITY) ? REDUCE_FLAG_ALL_NEGINF : 0u);
    if (l == 0) { lw_max[0] = mx; flags[0] = fl; }
    /* ---- weights and nz into the tree (zero padding up to P) ---- */
    for (uint j = l; j < P; j += W) {
        const float wj = j < n ? clpfpso_weight(lw[j], mx, fl) : 0.0f;
        if (j < n) w[j] = wj;
        if (j == n - 1) l_last = wj;
        lf[j] = wj;
        lu[j] = wj > 0.0f ? j + 1 : 0u;
    }
    /* ---- up-sweep, root 0, down-sweep (scan.cl's additions: right += left; left <- parent, right += left) ---- */
    uint step = 1;
    for (; step < P; step <<= 1) {
        barrier(CLK_LOCAL_MEM_FENCE);
        for (uint k = l; k < P / (2 * step); k += W) {
            const uint ai = 2 * step * k + step - 1, bi = 2 * step * k + 2 * step - 1;
            lf[bi] = lf[bi] + lf[ai];
            lu[bi] = max(lu[bi], lu[ai]);
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
    if (l == 0) { lf[P - 1] = 0.0f; lu[P - 1] = 0u; }
    for (; step > 1;) {
        step >>= 1;
        barrier(CLK_LOCAL_MEM_FENCE);
        for (uint k = l; k < P / (2 * step); k += W) {
            const uint ai = 2 * step * k + step - 1, bi = 2 * step * k + 2 * step - 1;
            const float tf = lf[ai];
            lf[ai] = lf[bi];
            lf[bi] = lf[bi] + tf;
            const uint tu = lu[ai];
            lu[ai] = lu[bi];
            lu[bi] = max(lu[bi], tu);
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
    /* ---- inclusive = exclusive + x; normalised CDF (resample_normalise's rule); prev ---- */
    const float total = lf[n - 1] + l_last;
    for (uint j = l; j < n; j += W) {
        const float wj = w[j];  /* written by this work-item above (same stride) */
        const float q = (j == n - 1) ? 1.0f : (lf[j] + wj) / total;
        c[j] = q < FLT_MIN ? 0.0f : q;
        prev[j] = max(lu[j], wj > 0.0f ? j + 1 : 0u);
    }
    /* ---- the outputs' search positions ---- */
    const uint ctr = counter + counter_stride * counterp[0];
    const uint2 key = BATCH_KEY(seed_lo, seed_hi, counterp);
    for (uint i = l; i < m; i += W) pos[i] = clpfpso_resample_position(i, m, scheme, key, ctr, stream);
}

/* resample_search after resample_prepare: out[i] = the pick for position pos[i] (the same rule). */
__kernel void resample_pick(__global const float *c, __global const float *w, __global const uint *prev,
                            const uint n, const uint m, __global const float *pos, __global int *out)
{
    uint i = get_global_id(0);
    if (i >= m) return;
    BATCH_SHIFT(c, n); BATCH_SHIFT(w, n); BATCH_SHIFT(prev, n); BATCH_SHIFT(pos, m); BATCH_SHIFT(out, m);
    out[i] = (int)clpfpso_resample_choose(c, w, prev, n, pos[i]);
}

#endif /* CLPFPSO_SEARCH_CL */

// clpfpso-requires: philox.cl reduce.cl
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
    uint j = min(clpfpso_upper_bound(c, n, u), n - 1);
    if (w[j] == 0.0f && prev[j] > 0u) j = prev[j] - 1;
    out[i] = (int)j;
}

#endif /* CLPFPSO_SEARCH_CL */

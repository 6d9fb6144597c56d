/* scan.cl -- prefix sums (inclusive / exclusive) of float32 or 32-bit integers, any length.
 *
 * Work-group Blelloch scan (up-sweep / down-sweep in local memory, Blelloch 1990; Harris et al., GPU Gems 3
 * ch. 39) over blocks of B = 2 * local_size elements, plus a multi-block pass: scan_upsweep writes the sum of
 * every block, the host scans those sums recursively (exclusive) with the same kernels, and scan_downsweep
 * redoes the block's up-sweep, seeds the root with the block's offset and runs the down-sweep.
 *
 * Summation order (why float results are reproducible): seeding the local down-sweep with the block offset,
 * instead of adding the offset afterwards, makes every addition exactly the one of a single Blelloch tree over
 * the whole array zero-padded to a power of two.  Since IEEE addition is commutative, padding adds exact zeros,
 * and float addition is correctly rounded in OpenCL C, the float32 result is the same bit for bit for every
 * power-of-two work-group size and every device, and clpfpso.reference.blelloch_scan reproduces it exactly.
 * Inclusive results are exclusive[i] + x[i] (one more rounding).
 *
 * Error bound (float32, proved in reference.blelloch_scan's docstring): with m = ceil(log2 n),
 *   |inclusive[i] - sum_{j<=i} x[j]| <= (2m + 1) * 2^-24 * sum_{j<=i} |x[j]|.
 * The tree is a blocked (pairwise) summation: about 2.7e-6 relative for n = 2^22, where a sequential float32
 * cumsum can lose n * 2^-24.
 *
 * Integers: SCAN_T = uint.  int32 data is scanned as its uint bit pattern, so sums wrap modulo 2^32 (two's
 * complement, like numpy's int32 cumsum) without relying on signed overflow, which OpenCL C leaves undefined.
 *
 * Max scans: -DSCAN_OP_MAX=1 with SCAN_T = uint scans with max instead of + (identity 0, which is also the
 * padding); the resampler uses it to find each particle's previous non-zero-weight particle.
 *
 * Launch: global = n_blocks * W, local = W (a power of two), __local buffer of SCAN_LOCAL_LEN(2W) elements.
 */
#ifndef CLPFPSO_SCAN_CL
#define CLPFPSO_SCAN_CL

#ifndef SCAN_T
#define SCAN_T float
#endif
/* Local-memory padding against bank conflicts on GPUs (one pad slot every 2^SCAN_LOG_BANKS slots). */
#ifndef SCAN_LOG_BANKS
#define SCAN_LOG_BANKS 5
#endif

#ifndef SCAN_OP_MAX
#define SCAN_OP_MAX 0
#endif

#if SCAN_OP_MAX
#define SCAN_COMBINE(a, b) max((a), (b))
#else
#define SCAN_COMBINE(a, b) ((a) + (b))
#endif

#define SCAN_PAD(i) ((i) + ((i) >> SCAN_LOG_BANKS))

/* In-place up-sweep of tmp[0..B) (B = 2 * local size); afterwards tmp[B-1] is the block sum. */
inline void scan_local_upsweep(__local SCAN_T *tmp, uint l, uint W)
{
    uint offset = 1;
    for (uint d = W; d > 0; d >>= 1) {
        barrier(CLK_LOCAL_MEM_FENCE);
        if (l < d) {
            uint ai = offset * (2 * l + 1) - 1, bi = offset * (2 * l + 2) - 1;
            tmp[SCAN_PAD(bi)] = SCAN_COMBINE(tmp[SCAN_PAD(bi)], tmp[SCAN_PAD(ai)]);
        }
        offset <<= 1;
    }
    barrier(CLK_LOCAL_MEM_FENCE);
}

/* Block sums of x[0..n): sums[g] = up-sweep root of block g. */
__kernel void scan_upsweep(__global const SCAN_T *x, const uint n, __global SCAN_T *sums, __local SCAN_T *tmp)
{
    const uint W = get_local_size(0), l = get_local_id(0), g = get_group_id(0);
    const uint base = g * 2 * W, ia = l, ib = l + W;
    tmp[SCAN_PAD(ia)] = base + ia < n ? x[base + ia] : (SCAN_T)0;
    tmp[SCAN_PAD(ib)] = base + ib < n ? x[base + ib] : (SCAN_T)0;
    scan_local_upsweep(tmp, l, W);
    if (l == 0) sums[g] = tmp[SCAN_PAD(2 * W - 1)];
}

/* Scan of x[0..n) into out (out must not alias x).  offsets[g] (exclusive scan of the block sums) seeds block g
 * when use_offsets != 0, else 0 (single block).  inclusive != 0 writes SCAN_COMBINE(exclusive, x). */
__kernel void scan_downsweep(__global const SCAN_T *x, const uint n, __global const SCAN_T *offsets,
                             const uint use_offsets, const uint inclusive, __global SCAN_T *out,
                             __local SCAN_T *tmp)
{
    const uint W = get_local_size(0), l = get_local_id(0), g = get_group_id(0);
    const uint B = 2 * W, base = g * B, ia = l, ib = l + W;
    const SCAN_T xa = base + ia < n ? x[base + ia] : (SCAN_T)0;
    const SCAN_T xb = base + ib < n ? x[base + ib] : (SCAN_T)0;
    tmp[SCAN_PAD(ia)] = xa;
    tmp[SCAN_PAD(ib)] = xb;
    /* Redo the up-sweep (same additions in the same order as scan_upsweep, so the same bits) rather than
     * storing the tree: one read of x instead of a write and a read of a block-padded copy. */
    scan_local_upsweep(tmp, l, W);
    if (l == 0) tmp[SCAN_PAD(B - 1)] = use_offsets ? offsets[g] : (SCAN_T)0;
    uint offset = B;
    for (uint d = 1; d < B; d <<= 1) {
        offset >>= 1;
        barrier(CLK_LOCAL_MEM_FENCE);
        if (l < d) {
            uint ai = offset * (2 * l + 1) - 1, bi = offset * (2 * l + 2) - 1;
            SCAN_T t = tmp[SCAN_PAD(ai)];
            tmp[SCAN_PAD(ai)] = tmp[SCAN_PAD(bi)];
            tmp[SCAN_PAD(bi)] = SCAN_COMBINE(tmp[SCAN_PAD(bi)], t);
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
    if (base + ia < n) out[base + ia] = inclusive ? SCAN_COMBINE(tmp[SCAN_PAD(ia)], xa) : tmp[SCAN_PAD(ia)];
    if (base + ib < n) out[base + ib] = inclusive ? SCAN_COMBINE(tmp[SCAN_PAD(ib)], xb) : tmp[SCAN_PAD(ib)];
}

#endif /* CLPFPSO_SCAN_CL */

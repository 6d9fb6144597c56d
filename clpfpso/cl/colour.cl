/* colour.cl -- the colour term's bit planes on the device (clpfpso/fitness.py FitnessEvaluator.set_observation;
 * numpy twin clpfpso/reference.py colour_planes; the term itself is raster.cl FIT_COLOUR, clpfpso/appearance.py).
 *
 *   colour_planes   per camera, column and 32-row word: plane p's word holds, for each of the 32 rows, the bit p
 *                   of table[class] (the colour model's plane bits, ColourModel.plane_bits: bit g * LEVELS + j
 *                   set when group g's level of that class is above j) where the silhouette bit (plane 0 of
 *                   the same buffer, already uploaded) is set, else 0.  The planes are written after the
 *                   silhouette plane of each camera: silbits is (blocks, ncam, 1 + COLOUR_PLANES, nwords, W),
 *                   bins (blocks, ncam, H, W), table (blocks, COLOUR_NBINS) (a batched evaluator's sequence
 *                   blocks); the launch covers the blocks first .. first + count - 1 (work-items past them,
 *                   of a range rounded up to the work-group size, return).
 *
 * One work-item per (x, word, camera): 32 class reads, and a 32 x 32 bit transpose done as "for every set plane
 * bit of the pixel, set the row bit of that plane".  A word without silhouette pixels writes zeros without reading
 * the classes.  Bit-exact (integer only).
 */
#ifndef CLPFPSO_COLOUR_CL
#define CLPFPSO_COLOUR_CL

#ifndef COLOUR_PLANES        /* the colour model's planes per camera: NGROUPS * LEVELS (clpfpso.appearance) */
#define COLOUR_PLANES 32
#endif
#ifndef COLOUR_NBINS         /* colour classes (clpfpso.appearance.NBINS): larger class values read as 0 */
#define COLOUR_NBINS 576
#endif

__kernel void colour_planes(__global const ushort *bins, __global const uint *table, int W, int H, int nwords,
                            int ncam, int first, int count, __global uint *silbits)
{
    const int x = get_global_id(0), wi = get_global_id(1), z = get_global_id(2);
    const int c = first * ncam + z;                         /* camera of all blocks; its block c / ncam */
    if (x >= W || wi >= nwords || z >= count * ncam) return;  /* a rounded-up range covers no more */
    const size_t plane = (size_t)nwords * W;
    __global uint *cam = silbits + (size_t)c * (1 + COLOUR_PLANES) * plane;
    table += (size_t)(c / ncam) * COLOUR_NBINS;
    const uint sil = cam[(size_t)wi * W + x];
    uint out[COLOUR_PLANES];
    for (int p = 0; p < COLOUR_PLANES; ++p) out[p] = 0u;
    if (sil) {
        __global const ushort *col = bins + ((size_t)c * H + (size_t)wi * 32) * W + x;
        const int rows = min(32, H - wi * 32);
        for (int b = 0; b < rows; ++b) {
            if (!((sil >> b) & 1u)) continue;
            const uint k = col[(size_t)b * W];
            const uint t = k < COLOUR_NBINS ? table[k] : 0u;
            for (int p = 0; p < COLOUR_PLANES; ++p) out[p] |= ((t >> p) & 1u) << b;
        }
    }
    for (int p = 0; p < COLOUR_PLANES; ++p) cam[(size_t)(1 + p) * plane + (size_t)wi * W + x] = out[p];
}

#endif

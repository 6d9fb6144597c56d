// clpfpso-requires: reduce.cl batch.cl
/* raster.cl -- column rasteriser + fitness terms, one work-group (or, FIT_SERIAL, one work-item) per (particle,
 * camera).
 *
 * Input: the per-(particle, camera) records written by fitness_project.cl (layout below), the silhouettes as
 * per-column bitmasks, the edge distance maps, and the silhouette area of each camera.
 *
 * Work decomposition (paper sec. 3.2, with the "constrained rasterisation area" of the model's bounding box):
 * one work-group per (particle, camera) record; work-item i owns one image column of the model's bounding-box
 * columns [bx0, bx1]; when the box is wider than the group, the group loops over chunks of FIT_WG - 2 columns.
 * In every chunk all FIT_WG work-items paint a column (the first and last are the chunk's halo columns, needed
 * only for the horizontal neighbours of the outline test), then the FIT_WG - 2 owners count.
 *
 * Serial raster (FIT_SERIAL = 1, the default on CPUs): one work-item per record walks the box's columns from
 * bx0 - 1 to bx1 + 1 and paints each one once into a ring of the last three columns' words (private memory);
 * a column is counted as soon as its right neighbour is painted.  On a CPU, where PoCL runs a group's
 * work-items as a loop on one core anyway, this drops the two halo columns painted again per chunk, the
 * barriers between chunks and the group reduction (the raster launch of PF-PSO 300x10 ~22 % faster on a
 * 2-core AMD EPYC, PoCL 3.1).  It gives the group path's bits for the same FIT_WG: the counts are integers,
 * exact in any order, and the edge sum of each column goes to the accumulator of the work-item that owns the
 * column in the chunked loop (lane (x - bx0) % (FIT_WG - 2) + 1), in the same order, the lanes then summed by
 * CLPFPSO_WG_REDUCE's tree step for step.  Written for the vector spans and the outer or exposed outline.
 *
 * Painting: the column's model mask lives in local memory as FIT_NWORDS 32-bit words (bit b of word w = row
 * 32 w + b); only the words of the model's bounding-box rows [by0, by1] are touched, the others are empty.
 * For every trapezoid whose column range holds the column, the column crosses the (convex) quad in exactly
 * one span [ylo, yhi] (from the quad's edge half-planes, see raster_setup_trapezoid); the rows y whose pixel
 * centre lies in [ylo, yhi] (closed) are painted a word at a time.  Trapezoids come sorted front to back;
 * each span only adds the rows not already painted by a nearer one (new = span & ~painted), which for the
 * union used here gives the same mask in any order.
 *
 * Mixed rigs: the images are on one canvas FIT_IMG_W x FIT_IMG_H, each camera's at the top left at its own
 * size (record header [6], [7], written by fitness_project.cl from the camera block); pixels past it are
 * outside that camera's image (never painted; model pixels for the outline test, like the canvas border).
 *
 * Pixel rule: pixel (x, y) is covered when its centre lies inside or on the boundary of one of the projected
 * trapezoids.  Pixel coordinates are those of clpfpso/camera.py (OpenCV's): pixel centres at integers, so the
 * centre of pixel (x, y) is the point (x, y) -- the same rule as "(x + 0.5, y + 0.5)" in coordinates whose
 * integers are pixel corners.
 *
 * Terms per (particle, camera), exact integer popcounts except the edge sum:
 *   area     |M|       model pixels
 *   overlap  |M & S|   model pixels that are silhouette pixels
 *   outline  |O|       model pixels with at least one 4-neighbour (left, right, up, down) inside the image that
 *                      is not a model pixel.  Neighbours outside the image count as model pixels: the image
 *                      border is not an edge of the model, so a model cut by the border has no outline there.
 *                      FIT_CONTOURS = 1 ("internal" contours) adds the model pixels with a 4-neighbour inside
 *                      the image whose front-most trapezoid comes later in the front-to-back order than the
 *                      pixel's own (the near side of every boundary between two visible parts: an arm in front
 *                      of the torso has an outline).  The front-most trapezoid of each pixel is kept as its
 *                      rank in the record's order (0 = nearest, < 16) in FIT_RANK_BITS bit planes of the
 *                      column words (lrank), so the comparison with the 4 neighbours is a bit-sliced
 *                      "greater than" on whole words (raster_rank_gt); outside the image and off the model
 *                      the planes are 0, which is never greater.  FIT_CONTOURS = 2 ("internal_nonadjacent")
 *                      leaves out the boundaries between two parts that meet at a joint (FIT_SEG_PARENT, the
 *                      kinematic tree of clpfpso.body.SEGMENT_PARENT): the pairs of ranks of the drawable
 *                      adjacent segments are listed per record (lpair), and a candidate pixel of rank a next
 *                      to rank b is dropped for each listed pair (a, b) (bit-sliced equality tests).
 *            FIT_EXPOSED = 1 ("exposed", with FIT_CONTOURS 0) keeps only the outline pixels with a 4-neighbour
 *            inside the image that is neither a model pixel nor a silhouette pixel: where the model says "the
 *            person ends here" and the silhouette agrees or the model spills out.  An outline pixel whose
 *            non-model neighbours are all silhouette (a garment, hair or a prop the cones do not describe, next
 *            to the model) is left to the overlap terms: an image edge is not to be expected there.
 *   colour   (FIT_COLOUR = L levels > 0) sum over M & S of the pixel's colour level of its front-most part's
 *            group (0..L; clpfpso/appearance.py): the planes after the silhouette in silbits hold, per group g
 *            and level j < L, the silhouette pixels whose colour class has level > j, so the sum is one popcount
 *            per (group, level) of the pixels of each rank (the rank planes, as for the internal contours)
 *   edge     sum of edge_dist over O (edge_dist in [0, 1], distance to the nearest image edge, normalised),
 *            summed one run of consecutive outline rows at a time from per-word inclusive prefix sums of the
 *            map, P[c, x, w, b] = sum of edge_dist[c, 32 w .. 32 w + b, x] (made on the host once per frame;
 *            rows past H are 0): a vertical edge costs two loads per word instead of one per pixel, and the
 *            prefix values stay <= 32, so the float32 differences are accurate to ~2e-6 per run
 * The sums are reduced over the group in local memory (tree reduction), then work-item 0 writes the fitness
 * of this camera (fitness.py documents f1, f2 and the edge cases; reference.py holds the same formula):
 *   |M| = 0                 -> f_cam = 1                                  (no model: worst)
 *   f1 = |S| > 0 ? b |M&S|/|M| + (1 - b) |M&S|/|S| : 0                    (empty silhouette: f1 = 0 -> f_cam = 1)
 *        b = balance in [0, 1], the weight of the model side (0.5: the paper's symmetric two-way overlap)
 *   f2 = |O| > 0 ? clamp(1 - edge / |O|, 0, 1) : 0
 *   f3 = |M&S| > 0 ? colour / (L |M&S|) : 0                                (FIT_COLOUR only; else f3^w3 = 1)
 *   f_cam = 1 - f1^w1 f2^w2 f3^w3,  with x^0 = 1 (also for x = 0)
 *
 * Kernels
 *   fitness_raster   rec, silbits, edp, silarea, ncam, w1, w2, balance, w3 -> fcam (n*ncam) [, terms (n*ncam, 5)]
 *                    [, masks (n*ncam, NWORDS, W), outlines (n*ncam, NWORDS, W)]     (FIT_TERMS / FIT_RENDER)
 *   fitness_combine  fcam (n, ncam), camw (ncam) -> fitness (n) = scale * sum over cameras of camw * fcam
 *
 * Macros: FIT_IMG_W, FIT_IMG_H (working image size), FIT_WG (work-group size, >= 3; the kernel requires it,
 * or with FIT_SERIAL 1 groups of one work-item whose results are those of FIT_WG), FIT_SERIAL (above),
 * FIT_TERMS (also write the 5 raw terms), FIT_RENDER (also write the painted and outline masks),
 * FIT_VECTOR_SPANS (1: all spans of a column in one float16 computation, for CPUs; 0: one overlapping
 * trapezoid at a time, for GPUs; the same results), FIT_CONTOURS (0: outer outline only; 1: also the internal
 * contours between visible parts, see "outline" above; with FIT_RENDER it also writes the rank planes,
 * ranks (n*ncam, FIT_RANK_BITS, NWORDS, W), as the last argument), FIT_EXPOSED (1: the outer outline's
 * exposed pixels only, see "outline"), FIT_COLOUR (0: no colour term; L > 0: the colour term with L levels,
 * see "colour"; silbits then holds 1 + FIT_COLOUR_GROUPS * L planes per camera, and with FIT_RENDER the rank
 * planes are written as for FIT_CONTOURS).
 */
#ifndef CLPFPSO_RASTER_CL
#define CLPFPSO_RASTER_CL

#ifndef FIT_IMG_W
#define FIT_IMG_W 480
#endif
#ifndef FIT_IMG_H
#define FIT_IMG_H 270
#endif
#ifndef FIT_WG
#define FIT_WG 64
#endif
#ifndef FIT_TERMS
#define FIT_TERMS 0
#endif
#ifndef FIT_RENDER
#define FIT_RENDER 0
#endif
#ifndef FIT_VECTOR_SPANS
#define FIT_VECTOR_SPANS 0
#endif
/* FIT_SERIAL 1 (CPUs): one work-item per record, which walks the model's columns in one pass (see "Serial
 * raster" below); FIT_WG is then the group size whose results it reproduces bit for bit, not its own size. */
#ifndef FIT_SERIAL
#define FIT_SERIAL 0
#endif
/* fused epilogue (issue 11 item 4; clpfpso.fitness.FitnessEvaluator.fused_raster_launch): what the last camera
 * group of a particle does after writing its f_cam.  0: nothing (the plain fitness_raster). */
#define FIT_EPILOGUE_COMBINE 1  /* f_out[p] = the combined fitness (fitness_combine) */
#define FIT_EPILOGUE_PBEST 2    /* ... + pso_pbest + the swarm's g_best (segmented_argmin) by its last particle */
#define FIT_EPILOGUE_LOGW 3     /* ... + log_weights */
#ifndef FIT_EPILOGUE
#define FIT_EPILOGUE 0
#endif
/* how the group that finished a swarm finds its g_best: 1 the whole group (a tree in local memory, for GPUs),
 * 0 its work-item 0 alone (for CPUs, where PoCL runs a group as loops over its items: the extra barriers cost
 * more than the loop; measured, see clpfpso/fitness.py fused_raster_launch).  The same answer. */
#ifndef FIT_GROUP_ARGMIN
#define FIT_GROUP_ARGMIN 1
#endif
#if FIT_EPILOGUE && (FIT_TERMS || FIT_RENDER)
#error "the fused epilogue does not combine with FIT_TERMS / FIT_RENDER"
#endif
/* with FIT_EPILOGUE list trackers.cl before raster.cl (trk_swarm_of, trk_log_weight, trk_select_best;
 * clpfpso.fitness.FUSED_RASTER_FILES) */
#ifndef NDOF
#define NDOF 26  /* the state rows the "pbest" epilogue copies (clpfpso/layout.py) */
#endif
#ifndef FIT_CONTOURS
#define FIT_CONTOURS 0
#endif
#ifndef FIT_EXPOSED
#define FIT_EXPOSED 0
#endif
#if FIT_EXPOSED && FIT_CONTOURS
#error "FIT_EXPOSED is an outer-outline mode (FIT_CONTOURS 0)"
#endif
#if FIT_SERIAL && (!FIT_VECTOR_SPANS || FIT_CONTOURS)
#error "FIT_SERIAL is written for FIT_VECTOR_SPANS 1 and the outer outline (FIT_CONTOURS 0)"
#endif
#if FIT_SERIAL && FIT_EPILOGUE == FIT_EPILOGUE_PBEST && FIT_GROUP_ARGMIN
#error "a serial raster's group is its one work-item: FIT_GROUP_ARGMIN 0"
#endif
#ifndef FIT_COLOUR
#define FIT_COLOUR 0
#endif
/* part groups of the colour term (clpfpso/appearance.py GROUPS) and the group of each trapezoid slot: the 11
 * segments and the skirt panel (appearance.SEGMENT_GROUP; tests/test_appearance.py checks) */
#ifndef FIT_COLOUR_GROUPS
#define FIT_COLOUR_GROUPS 8
#endif
#define FIT_SEG_GROUP {0, 1, 2, 3, 4, 3, 4, 5, 6, 5, 6, 7}
#if FIT_COLOUR_GROUPS != 8
#error "raster.cl's FIT_SEG_GROUP is written for 8 colour groups (clpfpso/layout.py disagrees)"
#endif
/* planes per camera in silbits: the silhouette, then (FIT_COLOUR) the colour planes of each group and level */
#define FIT_SIL_PLANES (1 + FIT_COLOUR_GROUPS * FIT_COLOUR)
/* the front-most trapezoid's rank per pixel is kept for the internal contours and for the colour term (derived:
 * the host never passes it) */
#ifndef FIT_RANKS
#define FIT_RANKS (FIT_CONTOURS || FIT_COLOUR)
#endif
/* bit planes of the front-most trapezoid's rank per pixel (FIT_RANKS): ranks < 2^4 = 16 >= FIT_NTRAP */
#define FIT_RANK_BITS 4
/* parent segment of each trapezoid slot (-1: the root), clpfpso.body.SEGMENT_PARENT, and the skirt panel (slot
 * 11) hangs from the pelvis (tests/test_fitness.py checks) */
#define FIT_SEG_PARENT {-1, 0, 1, 1, 3, 1, 5, 0, 7, 0, 9, 0}
#define FIT_NPAIRS (FIT_NTRAP - 1)

/* ---- record layout (same defaults in fitness_project.cl and clpfpso/fitness.py) -------------------------- */
#ifndef FIT_NSEG
#define FIT_NSEG 11
#endif
#ifndef FIT_NTRAP
#define FIT_NTRAP (FIT_NSEG + 1)  /* the cones and the skirt panel (fitness_project.cl) */
#endif
#ifndef FIT_HDR_FLOATS
#define FIT_HDR_FLOATS 8     /* nvalid, bx0, bx1, ndropped, by0, by1, camera width, height (fitness_project.cl) */
#endif
#ifndef FIT_TRAP_FLOATS
#define FIT_TRAP_FLOATS 12   /* u0 v0 u1 v1 u2 v2 u3 v3, x0, x1 (column range), depth, segment */
#endif
#ifndef FIT_REC_FLOATS
#define FIT_REC_FLOATS (FIT_HDR_FLOATS + FIT_NTRAP * FIT_TRAP_FLOATS)
#endif

#if FIT_NSEG != 11 || FIT_NTRAP != 12 || FIT_HDR_FLOATS != 8 || FIT_TRAP_FLOATS != 12
#error "raster.cl is written for 11 segments + 1 panel, 8 header, 12 trapezoid floats (clpfpso/layout.py disagrees)"
#endif
#if FIT_REC_FLOATS != FIT_HDR_FLOATS + FIT_NTRAP * FIT_TRAP_FLOATS
#error "FIT_REC_FLOATS must be FIT_HDR_FLOATS + FIT_NTRAP * FIT_TRAP_FLOATS"
#endif

#define FIT_NWORDS ((FIT_IMG_H + 31) / 32)
#if FIT_WG < 3
#error "FIT_WG must be at least 3 (two halo columns + one owner)"
#endif

/* convert_int16(ceil(f)) and convert_int16(floor(f)) for |f| < 2^31, the same bits without the library
 * calls (PoCL 3.1 calls a function for the vector ceil / floor; this raster ran ~9 % faster without them on a
 * 2-core AMD EPYC): the truncation toward zero, moved by one where it lies on the wrong side of f (a true
 * vector compare is -1) */
inline int16 raster_ceil_int16(const float16 f)
{
    const int16 t = convert_int16(f);
    return t - (convert_float16(t) < f);
}
inline int16 raster_floor_int16(const float16 f)
{
    const int16 t = convert_int16(f);
    return t + (convert_float16(t) > f);
}

/* Rows [r0, r1] (0 <= r0 <= r1 < 32 * NWORDS) of the column at local slot `slot`, painted where not painted. */
inline void raster_paint_span(__local uint *lmask, int slot, int r0, int r1)
{
    int w0 = r0 >> 5, w1 = r1 >> 5;
    for (int w = w0; w <= w1; ++w) {
        int lo = max(r0 - 32 * w, 0), hi = min(r1 - 32 * w, 31);
        uint bits = (0xffffffffu >> (31 - hi)) & (0xffffffffu << lo);
        uint old = lmask[w * FIT_WG + slot];
        lmask[w * FIT_WG + slot] = old | (bits & ~old);  /* "already painted" rows are not painted over */
    }
}

#if FIT_RANKS
/* As raster_paint_span, and the newly painted rows get rank t in the bit planes lrank. */
inline void raster_paint_span_ranked(__local uint *lmask, __local uint *lrank, int slot, int r0, int r1, int t)
{
    int w0 = r0 >> 5, w1 = r1 >> 5;
    for (int w = w0; w <= w1; ++w) {
        int lo = max(r0 - 32 * w, 0), hi = min(r1 - 32 * w, 31);
        uint bits = (0xffffffffu >> (31 - hi)) & (0xffffffffu << lo);
        uint old = lmask[w * FIT_WG + slot];
        const uint nw = bits & ~old;  /* rows this trapezoid is the front-most of */
        lmask[w * FIT_WG + slot] = old | nw;
        for (int k = 0; k < FIT_RANK_BITS; ++k)
            if ((t >> k) & 1) lrank[(k * FIT_NWORDS + w) * FIT_WG + slot] |= nw;
    }
}

/* Bits where the rank (bit planes p[0..3]) equals v. */
inline uint raster_rank_eq(const uint *p, int v)
{
    uint e = 0xffffffffu;
    for (int k = 0; k < FIT_RANK_BITS; ++k) e &= ((v >> k) & 1) ? p[k] : ~p[k];
    return e;
}

/* Bits where the rank a (bit planes a[0..3], least significant first) is greater than the rank b. */
inline uint raster_rank_gt(const uint *a, const uint *b)
{
    uint gt = 0u, eq = 0xffffffffu;
    for (int k = FIT_RANK_BITS - 1; k >= 0; --k) {
        gt |= eq & a[k] & ~b[k];
        eq &= ~(a[k] ^ b[k]);
    }
    return gt;
}
#endif

#if FIT_COLOUR
/* The colour sum of model word m (rank planes rk) of column x, word w: each rank's pixels (grp: the rank's
 * colour group) against that group's level planes (cpl: the camera's colour planes, [(g L + j) NWORDS + w] W
 * + x, already and-ed with the silhouette), lowest rank first, until every model pixel was labelled. */
inline uint raster_colour_word(const uint m, const uint *rk, const int *grp, const int nvalid,
                               __global const uint *cpl, const int w, const int x)
{
    uint acc = 0u, left = m;
    for (int t = 0; t < nvalid && left; ++t) {
        const uint e = left & raster_rank_eq(rk, t);
        if (!e) continue;
        left &= ~e;
        __global const uint *gp = cpl + ((size_t)grp[t] * FIT_COLOUR * FIT_NWORDS + w) * FIT_IMG_W + x;
        for (int j = 0; j < FIT_COLOUR; ++j) acc += popcount(e & gp[(size_t)j * FIT_NWORDS * FIT_IMG_W]);
    }
    return acc;
}
#endif

/* Per-trapezoid edge constraints in local memory, FIT_EDGE_FLOATS floats:
 *   [0] x0, [1] x1 (column range, x1 < x0 when empty),
 *   [2 + 3 i .. 4 + 3 i]   lower-bound edge i < 3: (px, py, b): y >= py + b (x - px)
 *   [11 + 3 i .. 13 + 3 i] upper-bound edge i < 3: (px, py, b): y <= py + b (x - px)
 * A convex quad is the intersection of the half-planes of its 4 edges.  With the orientation o of the quad
 * (sign of its shoelace area), an interior point X satisfies o ((Q - P) x (X - P)) >= 0 for every edge P -> Q,
 * i.e. y >= py + (dy/dx)(x - px) when o dx > 0 (a lower bound) and y <= ... when o dx < 0 (an upper bound).
 * Edges with dx = 0 constrain x only, which the column range [x0, x1] already does.  As the x extents of a
 * closed polygon sum to zero, at most 3 edges are of each kind; unused slots hold bounds that never bind.
 * So within the column range the column's span is [max of the lower bounds, min of the upper bounds]: 6 fma,
 * no division and no branch per column.  The point-slope form keeps the rounding error of each bound
 * relative to |dy| (no cancellation for steep edges).  A quad of zero area draws nothing. */
#define FIT_EDGE_FLOATS 20
#define FIT_NO_BOUND 1.0e30f
/* FIT_VECTOR_SPANS = 1: the constraints are stored transposed (slot k of trapezoid t at [16 k + t]) and every
 * column computes the spans of all (up to 16) trapezoids at once in float16 arithmetic, then each mask word
 * as the OR of all spans' bits in it (int16 shifts and a lane OR-reduction) -- a few SIMD instructions per
 * step on CPUs, where PoCL does not vectorise across work-items, and no data-dependent branch (measured 1.7x
 * faster painting than the scalar loop on one Xeon core).  The result is the union of the spans, which is
 * what the front-to-back painting of the scalar path gives too (only the union is scored).  GPUs run the
 * scalar loop (0), which only computes the trapezoids whose column range holds the column.  Same
 * operations on the same operands: the same masks. */
#define FIT_VLANES 16

/* Writes the constraints of trapezoid tp (or, for tp == 0, of an empty slot) to e[k * stride], k < 20. */
inline void raster_setup_trapezoid(__global const float *tp, __local float *e, const int stride)
{
    if (!tp) {
        e[0] = 1.0f;
        e[stride] = 0.0f;
        for (int i = 0; i < 3; ++i) {
            e[(2 + 3 * i) * stride] = 0.0f; e[(3 + 3 * i) * stride] = -FIT_NO_BOUND; e[(4 + 3 * i) * stride] = 0.0f;
            e[(11 + 3 * i) * stride] = 0.0f; e[(12 + 3 * i) * stride] = FIT_NO_BOUND; e[(13 + 3 * i) * stride] = 0.0f;
        }
        return;
    }
    float2 q[4];
    for (int j = 0; j < 4; ++j) q[j] = (float2)(tp[2 * j], tp[2 * j + 1]);
    float area2 = 0.0f;
    for (int j = 0; j < 4; ++j) area2 += q[j].x * q[(j + 1) & 3].y - q[(j + 1) & 3].x * q[j].y;
    e[0] = tp[8];
    e[stride] = (area2 != 0.0f) ? tp[9] : tp[8] - 1.0f;
    for (int i = 0; i < 3; ++i) {
        e[(2 + 3 * i) * stride] = 0.0f; e[(3 + 3 * i) * stride] = -FIT_NO_BOUND; e[(4 + 3 * i) * stride] = 0.0f;
        e[(11 + 3 * i) * stride] = 0.0f; e[(12 + 3 * i) * stride] = FIT_NO_BOUND; e[(13 + 3 * i) * stride] = 0.0f;
    }
    const float o = (area2 > 0.0f) ? 1.0f : -1.0f;
    int nl = 0, nu = 0;
    for (int j = 0; j < 4; ++j) {
        const float2 P = q[j], Q = q[(j + 1) & 3];
        const float dx = Q.x - P.x, dy = Q.y - P.y;
        const float b = dy / dx;
        if (dx == 0.0f || !isfinite(b)) continue;  /* vertical: the column range bounds it */
        int k;
        if (o * dx > 0.0f) { if (nl >= 3) continue; k = 2 + 3 * nl++; }
        else               { if (nu >= 3) continue; k = 11 + 3 * nu++; }
        e[k * stride] = P.x; e[(k + 1) * stride] = P.y; e[(k + 2) * stride] = b;
    }
}

/* [ylo, yhi] of the trapezoid with constraints e at column x = xc (meaningful inside its column range). */
inline float2 raster_column_span(__local const float *e, float xc)
{
    const float lo = fmax(fmax(fma(e[4], xc - e[2], e[3]), fma(e[7], xc - e[5], e[6])),
                          fma(e[10], xc - e[8], e[9]));
    const float hi = fmin(fmin(fma(e[13], xc - e[11], e[12]), fma(e[16], xc - e[14], e[15])),
                          fma(e[19], xc - e[17], e[18]));
    return (float2)(lo, hi);
}

#if FIT_VECTOR_SPANS
/* Rows [r0, r1] of every lane's span at column xc (the trapezoids' transposed constraints ltrap), clipped to the
 * box rows [by0, by1]; r1 < r0 where a lane's span is empty or the column lies outside its column range. */
inline void raster_vector_spans(__local const float *ltrap, const float xc, const int ch, const int by0,
                                const int by1, int16 *r0o, int16 *r1o)
{
    const float16 xv = (float16)(xc);
    const int16 inr = (vload16(0, ltrap) <= xv) & (xv <= vload16(1, ltrap));
    float16 lo = fma(vload16(4, ltrap), xv - vload16(2, ltrap), vload16(3, ltrap));
    lo = fmax(lo, fma(vload16(7, ltrap), xv - vload16(5, ltrap), vload16(6, ltrap)));
    lo = fmax(lo, fma(vload16(10, ltrap), xv - vload16(8, ltrap), vload16(9, ltrap)));
    float16 hi = fma(vload16(13, ltrap), xv - vload16(11, ltrap), vload16(12, ltrap));
    hi = fmin(hi, fma(vload16(16, ltrap), xv - vload16(14, ltrap), vload16(15, ltrap)));
    hi = fmin(hi, fma(vload16(19, ltrap), xv - vload16(17, ltrap), vload16(18, ltrap)));
    const int16 r0 = max(raster_ceil_int16(clamp(lo, -1.0f, (float)ch)), by0);
    const int16 r1 = min(raster_floor_int16(clamp(hi, -1.0f, (float)ch)), by1);
    *r0o = r0;
    *r1o = select(r0 - 1, r1, inr);  /* lanes out of their column range: empty */
}

/* Each lane's bits of mask word w (rows 32 w .. 32 w + 31) from its span [r0, r1]. */
inline uint16 raster_lane_bits(const int16 r0, const int16 r1, const int w)
{
    const int16 b0 = clamp(r0 - 32 * w, 0, 32);
    const int16 len = clamp(r1 - 32 * w + 1, 0, 32) - b0;
    return select((uint16)(0u), ((uint16)(0xffffffffu) >> convert_uint16(32 - len)) << convert_uint16(b0),
                  len > 0);
}

/* The OR of the 16 lanes: the union of the spans, which any painting order gives. */
inline uint raster_or_lanes(const uint16 bits)
{
    const uint8 o8 = bits.lo | bits.hi;
    const uint4 o4 = o8.lo | o8.hi;
    const uint2 o2 = o4.lo | o4.hi;
    return o2.x | o2.y;
}

#if FIT_RANKS
/* The union of the 16 lanes' bits (as raster_or_lanes), painted front to back: each pixel gets the rank of the
 * first lane (the record's front-to-back trapezoid order) holding it, in the bit planes pl; lanes >= nvalid are
 * empty.  The serial and the group path paint with it. */
inline uint raster_rank_lanes(const uint16 bits, const int nvalid, uint *pl)
{
    uint bl[FIT_VLANES];
    vstore16(bits, 0, bl);
    uint painted = 0u;
    for (int k = 0; k < FIT_RANK_BITS; ++k) pl[k] = 0u;
    for (int t = 0; t < nvalid; ++t) {
        const uint nw = bl[t] & ~painted;
        painted |= nw;
        for (int k = 0; k < FIT_RANK_BITS; ++k) pl[k] |= ((t >> k) & 1) ? nw : 0u;
    }
    return painted;
}
#endif
#endif

/* The outline bits of model word m, word w of column x: its pixels with a 4-neighbour off the model (left, right:
 * the neighbour columns' words; prev, next: this column's words above and below; below: this word's rows at or
 * past the camera's height, which count as model).  FIT_EXPOSED: only those where that neighbour is off the
 * silhouette too (sw, sprev: the column's silhouette words w and w - 1, read only then; a neighbour outside the
 * image is model, so its silhouette bit does not matter: the column is clamped to the buffer). */
inline uint raster_outline_word(const uint m, const uint left, const uint right, const uint prev, const uint next,
                                const uint below, __global const uint *sil, const int w, const int x,
                                const uint sw, const uint sprev)
{
    const uint up = (m << 1) | (prev >> 31);               /* row - 1 */
    const uint down = ((m | below) >> 1) | (next << 31);   /* row + 1 */
#if FIT_EXPOSED
    const uint sl = sil[w * FIT_IMG_W + max(x - 1, 0)];
    const uint sr = sil[w * FIT_IMG_W + min(x + 1, FIT_IMG_W - 1)];
    const uint snext = (w + 1 < FIT_NWORDS) ? sil[(w + 1) * FIT_IMG_W + x] : 0u;
    const uint su = (sw << 1) | (sprev >> 31), sd = (sw >> 1) | (snext << 31);
    return m & ((~left & ~sl) | (~right & ~sr) | (~up & ~su) | (~down & ~sd));
#else
    return m & ~(left & right & up & down);
#endif
}

/* acc plus the edge distances of the outline bits o of one word, one run of consecutive rows at a time from the
 * word's prefix sums ep (sum of rows b0..b1 = P[b1] - P[b0 - 1]), lowest run first: one addition per run, in
 * the same order on every path (the bits of the sum depend on it). */
inline float raster_add_edge_runs(float acc, __global const float *ep, uint o)
{
    while (o) {
        const uint low = o & (0u - o);
        const uint run = o & ~(o + low);  /* the lowest run of set bits */
        const int b0 = (int)popcount(low - 1u);
        const int b1 = b0 + (int)popcount(run) - 1;
        acc += ep[b1] - ((b0 > 0) ? ep[b0 - 1] : 0.0f);
        o &= ~run;
    }
    return acc;
}

/* Adds one model word m (outline bits outl, silhouette word sw, edge prefix sums ep) to the record's sums. */
inline void raster_count_word(const uint m, const uint outl, const uint sw, __global const float *ep, uint *area,
                              uint *ov, uint *out, float *edge)
{
    *area += popcount(m);
    *ov += popcount(m & sw);
    *out += popcount(outl);
    *edge = raster_add_edge_runs(*edge, ep, outl);
}

inline float raster_pow01(float x, float w)
{
    /* x in [0, 1], w >= 0; x^0 = 1 for every x (OpenCL powr(0, 0) is NaN). */
    return (w == 0.0f) ? 1.0f : ((x <= 0.0f) ? 0.0f : powr(x, w));
}

/* Fitness of one camera from its terms (the formula of the header comment). */
inline float raster_camera_fitness(uint area, uint overlap, uint outline, float edge, float silarea,
                                   float w1, float w2, float balance, uint colour, float w3)
{
    if (area == 0u) return 1.0f;
    /* balance 0.5 gives the same bits as 0.5 (a + b): halving is exact */
    float f1 = (silarea > 0.0f) ? balance * ((float)overlap / (float)area)
                                  + (1.0f - balance) * ((float)overlap / silarea) : 0.0f;
    float f2 = (outline > 0u) ? clamp(1.0f - edge / (float)outline, 0.0f, 1.0f) : 0.0f;
#if FIT_COLOUR
    const float f3 = (overlap > 0u) ? clamp((float)colour / ((float)FIT_COLOUR * (float)overlap), 0.0f, 1.0f)
                                    : 0.0f;
    return 1.0f - raster_pow01(f1, w1) * raster_pow01(f2, w2) * raster_pow01(f3, w3);
#else
    return 1.0f - raster_pow01(f1, w1) * raster_pow01(f2, w2);
#endif
}

/* fitness of particle p from its cameras' f_cam, in camera order (fitness_combine and the fused epilogue) */
inline float fit_combine(__global const volatile float *fc, __global const float *camw, const uint ncam,
                         const float scale)
{
    float s = 0.0f;
    for (uint c = 0; c < ncam; ++c) s += camw[c] * fc[c];
    return s * scale;
}

#if FIT_EPILOGUE
/* The fused epilogue of one (particle, camera) group, run by its work-item 0 after it wrote f_cam ("last block
 * done"): counts[p] counts the particle's finished cameras; the group that finishes the last one combines the
 * cameras' f_cam in camera order (fit_combine: the bits of fitness_combine), writes f_out[p] and, by mode,
 * updates p_best (pso_pbest's rule) or the log-weight (log_weights' rule); with FIT_EPILOGUE_PBEST
 * counts[n + s] then counts the swarm's finished particles, and the group that finishes the swarm's last one
 * returns s + 1 (and, FIT_GROUP_ARGMIN 0, has written the swarm's g_best; 1: its whole group finds it next),
 * others 0.  Each counter is reset to 0 by the
 * group that finished it, ready for the next launch.  Writes are fenced before each count; other groups'
 * values are read through volatile pointers after it. */
inline uint fit_epilogue_particle(const uint g, const uint ncam, __global float *fcam, __global const float *camw,
                                  const float scale, __global volatile uint *counts, __global float *f_out,
                                  __global const float *xs, __global float *pbest, __global float *pbest_f,
                                  __global int *gbest_idx, __global float *gbest_f, const uint swarm_size,
                                  const uint n, __global float *lw, const float beta, const int lw_mode,
                                  const int accumulate)
{
    const uint p = g / ncam;  /* group g = (particle g / ncam, camera g % ncam), as fitness_project writes */
    mem_fence(CLK_GLOBAL_MEM_FENCE);
    if (atomic_inc(&counts[p]) != ncam - 1u) return 0u;
    mem_fence(CLK_GLOBAL_MEM_FENCE);
    counts[p] = 0u;
    const float f = fit_combine((__global const volatile float *)fcam + (size_t)p * ncam, camw, ncam, scale);
    f_out[p] = f;
#if FIT_EPILOGUE == FIT_EPILOGUE_PBEST
    if (f < pbest_f[p]) {
        pbest_f[p] = f;
        for (int d = 0; d < NDOF; ++d) pbest[(size_t)p * NDOF + d] = xs[(size_t)p * NDOF + d];
    }
    const uint s = trk_swarm_of(p, swarm_size), lo = s * swarm_size, members = min(n, lo + swarm_size) - lo;
    mem_fence(CLK_GLOBAL_MEM_FENCE);
    if (atomic_inc(&counts[n + s]) != members - 1u) return 0u;
    mem_fence(CLK_GLOBAL_MEM_FENCE);
    counts[n + s] = 0u;
#if !FIT_GROUP_ARGMIN
    float bv = INFINITY;
    uint bi = 0xffffffffu;
    for (uint j = lo; j < lo + members; ++j)
        REDUCE_ARGMIN_TAKE(((__global const volatile float *)pbest_f)[j], j, bv, bi);
    gbest_idx[s] = (int)bi;
    gbest_f[s] = bv;
#endif
    return s + 1u;
#elif FIT_EPILOGUE == FIT_EPILOGUE_LOGW
    lw[p] = trk_log_weight(lw, p, f, beta, lw_mode, accumulate);
#endif
    return 0u;
}
#endif

/* work-items per record: FIT_WG, or 1 for the serial raster */
#if FIT_SERIAL
#define FIT_ITEMS 1
#else
#define FIT_ITEMS FIT_WG
#endif

__kernel __attribute__((reqd_work_group_size(FIT_ITEMS, 1, 1)))
void fitness_raster(__global const float *rec,      /* (n * ncam, FIT_REC_FLOATS) */
                    __global const uint *silbits,   /* (ncam, FIT_NWORDS, W): bit b of [c, w, x] = S[c, 32w+b, x] */
                    __global const float *edp,      /* (ncam, W, NWORDS, 32): edge distance prefix sums per word */
                    __global const float *silarea,  /* (ncam) silhouette pixel counts */
                    const uint ncam, const float w1, const float w2, const float balance,
                    const float w3,                 /* the colour term's weight (read with FIT_COLOUR only) */
                    __global float *fcam            /* (n * ncam) */
#if FIT_TERMS
                    , __global float *terms         /* (n * ncam, 5): area, overlap, outline, edge, colour */
#endif
#if FIT_RENDER
                    , __global uint *masks          /* (n * ncam, FIT_NWORDS, W) painted model masks */
                    , __global uint *outlines       /* (n * ncam, FIT_NWORDS, W) outline masks */
#if FIT_RANKS
                    , __global uint *ranks          /* (n * ncam, FIT_RANK_BITS, FIT_NWORDS, W) rank planes */
#endif
#endif
#if FIT_EPILOGUE
                    /* fit_epilogue_particle's; counts: n + nswarm uints, 0 between launches */
                    , __global const float *camw, const float scale, __global volatile uint *counts,
                    __global float *f_out, __global const float *xs, __global float *pbest,
                    __global float *pbest_f, __global int *gbest_idx, __global float *gbest_f,
                    const uint swarm_size, const uint n, __global float *lw, const float beta,
                    const int lw_mode, const int accumulate, const uint nswarm, __global float *est
#endif
                    )
{
#if FIT_VECTOR_SPANS
    __local float ltrap[FIT_EDGE_FLOATS * FIT_VLANES];
#else
    __local float ltrap[FIT_NTRAP * FIT_EDGE_FLOATS];
#endif
#if !FIT_SERIAL
    __local uint lmask[FIT_NWORDS * FIT_WG];
#endif
#if FIT_RANKS && !FIT_SERIAL
    __local uint lrank[FIT_RANK_BITS * FIT_NWORDS * FIT_WG];  /* [(k * NWORDS + w) * WG + slot] */
#endif
#if FIT_CONTOURS == 2
    __local int lpair[2 * FIT_NPAIRS];  /* (nearer rank, farther rank) of each joint; -1 when not both drawn */
#endif
#if !FIT_SERIAL
    __local uint lred_u[4 * FIT_WG];
    __local float lred_f[FIT_WG];
#endif
#if FIT_EPILOGUE
    __local uint l_done;
#endif

    const int lid = (int)get_local_id(0);
    const uint g = get_group_id(0);
    const uint c = g % ncam;
#if FIT_EPILOGUE  /* batch.cl: the sequence's blocks (its observation, records, particles, swarms, estimate) */
    BATCH_SHIFT(rec, n * ncam * FIT_REC_FLOATS); BATCH_SHIFT(silbits, ncam * FIT_SIL_PLANES * FIT_NWORDS * FIT_IMG_W);
    BATCH_SHIFT(edp, ncam * FIT_IMG_W * FIT_NWORDS * 32); BATCH_SHIFT(silarea, ncam); BATCH_SHIFT(fcam, n * ncam);
    BATCH_SHIFT(counts, 2 * n + 1); BATCH_SHIFT(f_out, n); BATCH_SHIFT(xs, n * NDOF); BATCH_SHIFT(pbest, n * NDOF);
    BATCH_SHIFT(pbest_f, n); BATCH_SHIFT(gbest_idx, n); BATCH_SHIFT(gbest_f, n); BATCH_SHIFT(lw, n);
    BATCH_SHIFT(est, NDOF + 3);
#elif CLPFPSO_BATCH
#error "a batched fitness_raster needs FIT_EPILOGUE (its n)"
#endif
    __global const float *r = rec + (size_t)g * FIT_REC_FLOATS;

    /* Header values are whole numbers stored as float; clamp before converting so a corrupt record cannot
     * make an out-of-range conversion or loop. */
    const int nvalid = (int)clamp(r[0], 0.0f, (float)FIT_NTRAP);
    /* this camera's image size (header [6], [7]; 0 in a record that does not say: the whole canvas); pixels
     * of the canvas past it are outside the image, like those past the canvas */
    const int cw = (r[6] >= 1.0f) ? (int)clamp(r[6], 1.0f, (float)FIT_IMG_W) : FIT_IMG_W;
    const int ch = (r[7] >= 1.0f) ? (int)clamp(r[7], 1.0f, (float)FIT_IMG_H) : FIT_IMG_H;
    const int bx0 = (int)clamp(r[1], 0.0f, (float)cw);
    const int bx1 = (int)clamp(r[2], -1.0f, (float)(cw - 1));
    const int by0 = (int)clamp(r[4], 0.0f, (float)(ch - 1));
    const int by1 = (int)clamp(r[5], (float)by0, (float)(ch - 1));
    /* only the words of the model's bounding-box rows are painted and counted; the others are empty */
    const int wlo = by0 >> 5, whi = by1 >> 5;

#if FIT_VECTOR_SPANS
    for (int t = lid; t < FIT_VLANES; t += FIT_ITEMS)
        raster_setup_trapezoid(t < nvalid ? r + FIT_HDR_FLOATS + t * FIT_TRAP_FLOATS : 0, ltrap + t, FIT_VLANES);
#else
    for (int t = lid; t < nvalid; t += FIT_WG)
        raster_setup_trapezoid(r + FIT_HDR_FLOATS + t * FIT_TRAP_FLOATS, ltrap + t * FIT_EDGE_FLOATS, 1);
#endif
#if FIT_CONTOURS == 2
    if (lid == 0) {
        const int parent[FIT_NTRAP] = FIT_SEG_PARENT;
        int rank_of[FIT_NTRAP];
        for (int s = 0; s < FIT_NTRAP; ++s) rank_of[s] = -1;
        for (int t = 0; t < nvalid; ++t)
            rank_of[(int)clamp(r[FIT_HDR_FLOATS + t * FIT_TRAP_FLOATS + 11], 0.0f, (float)(FIT_NTRAP - 1))] = t;
        for (int s = 1; s < FIT_NTRAP; ++s) {
            const int a = rank_of[s], b = rank_of[parent[s]];
            const int ok = (a >= 0) && (b >= 0);
            lpair[2 * (s - 1)] = ok ? min(a, b) : -1;
            lpair[2 * (s - 1) + 1] = ok ? max(a, b) : -1;
        }
    }
#endif
    barrier(CLK_LOCAL_MEM_FENCE);

    uint acc_area = 0u, acc_ov = 0u, acc_out = 0u, acc_col = 0u;
    float acc_edge = 0.0f;
    __global const uint *sil = silbits + (size_t)c * FIT_SIL_PLANES * FIT_NWORDS * FIT_IMG_W;
#if FIT_COLOUR
    __global const uint *cpl = sil + FIT_NWORDS * FIT_IMG_W;  /* the colour planes after the silhouette */
    int grp[FIT_NTRAP];  /* colour group of each rank (the record's trapezoids, front to back) */
    {
        const int seg_group[FIT_NTRAP] = FIT_SEG_GROUP;
        for (int t = 0; t < FIT_NTRAP; ++t)
            grp[t] = seg_group[(int)clamp(r[FIT_HDR_FLOATS + t * FIT_TRAP_FLOATS + 11], 0.0f, (float)(FIT_NTRAP - 1))];
    }
#endif
    __global const float *ed = edp + (size_t)c * FIT_IMG_W * FIT_NWORDS * 32;

#if FIT_SERIAL
    /* ---- serial raster (FIT_SERIAL; header comment "Serial raster") ---- */
    uint ring[3 * FIT_NWORDS];  /* the mask words of the last three columns painted: column bx0 + i in slot (i + 1) % 3 */
#if FIT_RANKS
    uint rring[3 * FIT_RANK_BITS * FIT_NWORDS];  /* their rank planes, [(slot * RANK_BITS + k) * NWORDS + w] */
#endif
    float lane_edge[FIT_WG];    /* the edge sums of the group path's work-items */
    for (int l = 0; l < FIT_WG; ++l) lane_edge[l] = 0.0f;
    const int nx = (nvalid > 0 && bx0 <= bx1) ? bx1 - bx0 + 1 : 0;
    int lane = 1;               /* the group path's owner of column bx0 + j: (j % (FIT_WG - 2)) + 1 */
    for (int i = -1; nx > 0 && i <= nx; ++i) {
        const int x = bx0 + i;  /* painted now: bx0 - 1 .. bx1 + 1 (the halo columns too) */
        uint *col = ring + ((i + 1) % 3) * FIT_NWORDS;
#if FIT_RANKS
        uint *rcol = rring + ((i + 1) % 3) * FIT_RANK_BITS * FIT_NWORDS;
#endif
        if (x < 0 || x >= cw) {
            for (int w = wlo; w <= whi; ++w) col[w] = 0xffffffffu;  /* outside = model */
#if FIT_RANKS
            for (int k = 0; k < FIT_RANK_BITS; ++k)
                for (int w = wlo; w <= whi; ++w) rcol[k * FIT_NWORDS + w] = 0u;
#endif
        } else {
            int16 r0, r1;
            raster_vector_spans(ltrap, (float)x, ch, by0, by1, &r0, &r1);
#if FIT_RANKS
            for (int w = wlo; w <= whi; ++w) {
                uint pl[FIT_RANK_BITS];
                col[w] = raster_rank_lanes(raster_lane_bits(r0, r1, w), nvalid, pl);
                for (int k = 0; k < FIT_RANK_BITS; ++k) rcol[k * FIT_NWORDS + w] = pl[k];
            }
#else
            for (int w = wlo; w <= whi; ++w) col[w] = raster_or_lanes(raster_lane_bits(r0, r1, w));
#endif
        }
        if (i < 1) continue;
        /* ---- count column xo = x - 1, now that both its neighbours are painted ---- */
        const int xo = x - 1;
        const uint *cleft = ring + ((i + 2) % 3) * FIT_NWORDS, *cmid = ring + (i % 3) * FIT_NWORDS;
#if FIT_RANKS
        const uint *rmid = rring + (i % 3) * FIT_RANK_BITS * FIT_NWORDS;
#endif
        float edge = lane_edge[lane];
        uint prev = (wlo == 0) ? 0xffffffffu : 0u;
#if FIT_EXPOSED
        uint sprev = (wlo > 0) ? sil[(wlo - 1) * FIT_IMG_W + xo] : 0u;
#endif
        for (int w = wlo; w <= whi; ++w) {
            const uint m = cmid[w];
#if FIT_EXPOSED
            const uint sw = sil[w * FIT_IMG_W + xo];  /* also the next word's "up" */
#endif
            const uint next = (w < whi) ? cmid[w + 1] : ((32 * (w + 1) >= ch) ? 0xffffffffu : 0u);
            const uint below = (32 * (w + 1) <= ch) ? 0u : (0xffffffffu << (ch - 32 * w));
            uint outl = 0u;
#if FIT_RANKS
            uint rk[FIT_RANK_BITS];
            for (int k = 0; k < FIT_RANK_BITS; ++k) rk[k] = rmid[k * FIT_NWORDS + w];
#endif
            if (m) {
#if !FIT_EXPOSED
                const uint sw = sil[w * FIT_IMG_W + xo], sprev = 0u;  /* loaded only under the model */
#endif
                outl = raster_outline_word(m, cleft[w], col[w], prev, next, below, sil, w, xo, sw, sprev);
                raster_count_word(m, outl, sw, ed + ((size_t)xo * FIT_NWORDS + w) * 32, &acc_area, &acc_ov,
                                  &acc_out, &edge);
#if FIT_COLOUR
                acc_col += raster_colour_word(m, rk, grp, nvalid, cpl, w, xo);
#endif
            }
#if FIT_RENDER
            masks[((size_t)g * FIT_NWORDS + w) * FIT_IMG_W + xo] = m;
            outlines[((size_t)g * FIT_NWORDS + w) * FIT_IMG_W + xo] = outl;
#if FIT_RANKS
            for (int k = 0; k < FIT_RANK_BITS; ++k)
                ranks[(((size_t)g * FIT_RANK_BITS + k) * FIT_NWORDS + w) * FIT_IMG_W + xo] = rk[k];
#endif
#endif
            prev = m;
#if FIT_EXPOSED
            sprev = sw;
#endif
        }
        lane_edge[lane] = edge;
        lane = (lane == FIT_WG - 2) ? 1 : lane + 1;
    }
    /* CLPFPSO_WG_REDUCE's tree over the FIT_WG lanes, step for step */
    {
        uint p2 = 1u;
        while (p2 < (uint)FIT_WG) p2 <<= 1;
        for (uint st = p2 >> 1; st > 0u; st >>= 1)
            for (uint l = 0u; l < st && l + st < (uint)FIT_WG; ++l) lane_edge[l] += lane_edge[l + st];
    }
    const uint t_area = acc_area, t_ov = acc_ov, t_out = acc_out, t_col = acc_col;
    const float t_edge = lane_edge[0];
#else
    /* The chunk loop carries barriers, so its trip count must be uniform over the group: it is (nvalid and the
     * box come from the record).  It is written as one loop with no enclosing if: a barrier inside a
     * conditional region around a loop is what PoCL 5.0's work-group compiler was seen aborting on. */
    const int nchunk = (nvalid > 0 && bx0 <= bx1) ? (bx1 - bx0) / (FIT_WG - 2) + 1 : 0;
    {
        for (int ci = 0, start = bx0; ci < nchunk; ++ci, start += FIT_WG - 2) {
            const int x = start - 1 + lid;
            /* ---- paint column x into slot lid ---- */
            if (x > bx1 + 1) {
                /* past the box and its right halo column: nobody reads this slot */
            } else if (x < 0 || x >= cw) {
                for (int w = wlo; w <= whi; ++w) lmask[w * FIT_WG + lid] = 0xffffffffu;  /* outside = model */
#if FIT_RANKS
                for (int k = 0; k < FIT_RANK_BITS; ++k)
                    for (int w = wlo; w <= whi; ++w) lrank[(k * FIT_NWORDS + w) * FIT_WG + lid] = 0u;
#endif
            } else {
                const float xc = (float)x;
#if FIT_VECTOR_SPANS
                int16 r0, r1;
                raster_vector_spans(ltrap, xc, ch, by0, by1, &r0, &r1);
                /* each word is the OR of the bits of all spans, computed for all lanes at once */
                for (int w = wlo; w <= whi; ++w) {
                    const uint16 bits = raster_lane_bits(r0, r1, w);
#if FIT_RANKS
                    uint pl[FIT_RANK_BITS];
                    lmask[w * FIT_WG + lid] = raster_rank_lanes(bits, nvalid, pl);
                    for (int k = 0; k < FIT_RANK_BITS; ++k) lrank[(k * FIT_NWORDS + w) * FIT_WG + lid] = pl[k];
#else
                    lmask[w * FIT_WG + lid] = raster_or_lanes(bits);
#endif
                }
#else
                for (int w = wlo; w <= whi; ++w) lmask[w * FIT_WG + lid] = 0u;
#if FIT_RANKS
                for (int k = 0; k < FIT_RANK_BITS; ++k)
                    for (int w = wlo; w <= whi; ++w) lrank[(k * FIT_NWORDS + w) * FIT_WG + lid] = 0u;
#endif
                for (int t = 0; t < nvalid; ++t) {
                    __local const float *tp = ltrap + t * FIT_EDGE_FLOATS;
                    if (xc < tp[0] || xc > tp[1]) continue;  /* constrained rasterisation area */
                    const float2 span = raster_column_span(tp, xc);
                    /* rows y with ylo <= y <= yhi, clipped to the image (clamp first: finite ints) */
                    int r0 = (int)ceil(clamp(span.x, -1.0f, (float)ch));
                    int r1 = (int)floor(clamp(span.y, -1.0f, (float)ch));
                    r0 = max(r0, by0);  /* = max(r0, 0) up to float rounding at a corner */
                    r1 = min(r1, by1);
#if FIT_RANKS
                    if (r0 <= r1) raster_paint_span_ranked(lmask, lrank, lid, r0, r1, t);
#else
                    if (r0 <= r1) raster_paint_span(lmask, lid, r0, r1);
#endif
                }
#endif
            }
            barrier(CLK_LOCAL_MEM_FENCE);
            /* ---- owners count their column ---- */
            if (lid >= 1 && lid <= FIT_WG - 2 && x <= bx1) {
                /* rows above / below the box rows are empty, or outside the image (= model) at its border */
                uint prev = (wlo == 0) ? 0xffffffffu : 0u;
#if FIT_EXPOSED
                /* silhouette word above the first one (its top bit is the row above the box) */
                uint sprev = (wlo > 0) ? sil[(wlo - 1) * FIT_IMG_W + x] : 0u;
#endif
#if FIT_RANKS
                /* rank planes of this word, of the previous one (0 above the box / the image: never greater) */
                uint rk[FIT_RANK_BITS], rprev[FIT_RANK_BITS] = {0u, 0u, 0u, 0u};
#endif
                for (int w = wlo; w <= whi; ++w) {
                    const uint m = lmask[w * FIT_WG + lid];
#if FIT_EXPOSED
                    const uint sw = sil[w * FIT_IMG_W + x];  /* this word's silhouette (also the next word's "up") */
#endif
#if FIT_RANKS
                    for (int k = 0; k < FIT_RANK_BITS; ++k) rk[k] = lrank[(k * FIT_NWORDS + w) * FIT_WG + lid];
#endif
                    /* the word after the box's last: outside the image (= model) when it starts at or past
                     * the camera's last row, else empty rows of the image */
                    const uint next = (w < whi) ? lmask[(w + 1) * FIT_WG + lid]
                                               : ((32 * (w + 1) >= ch) ? 0xffffffffu : 0u);
                    /* rows of this word at or past the camera's height (w <= whi, so 32 w < ch) */
                    const uint below = (32 * (w + 1) <= ch) ? 0u : (0xffffffffu << (ch - 32 * w));
                    uint outl = 0u;
                    if (m) {
#if !FIT_EXPOSED
                        const uint sw = sil[w * FIT_IMG_W + x], sprev = 0u;  /* loaded only under the model */
#endif
                        outl = raster_outline_word(m, lmask[w * FIT_WG + lid - 1], lmask[w * FIT_WG + lid + 1],
                                                   prev, next, below, sil, w, x, sw, sprev);
#if FIT_CONTOURS
                        /* internal contours: a 4-neighbour whose front-most trapezoid is farther in the order */
                        uint rl[FIT_RANK_BITS], rr[FIT_RANK_BITS], ru[FIT_RANK_BITS], rd[FIT_RANK_BITS];
                        for (int k = 0; k < FIT_RANK_BITS; ++k) {
                            const int i = (k * FIT_NWORDS + w) * FIT_WG + lid;
                            /* the word after the box's last: empty or outside the image, rank planes 0 */
                            const uint rnext = (w < whi) ? lrank[i + FIT_WG] : 0u;
                            rl[k] = lrank[i - 1];
                            rr[k] = lrank[i + 1];
                            ru[k] = (rk[k] << 1) | (rprev[k] >> 31);
                            rd[k] = (rk[k] >> 1) | (rnext << 31);
                        }
#if FIT_CONTOURS == 2
                        /* per direction: candidates, less the pixels of a joint's nearer part next to its
                         * farther part */
                        uint cand[4] = {m & raster_rank_gt(rl, rk), m & raster_rank_gt(rr, rk),
                                        m & raster_rank_gt(ru, rk), m & raster_rank_gt(rd, rk)};
                        if (cand[0] | cand[1] | cand[2] | cand[3]) {
                            for (int j = 0; j < FIT_NPAIRS; ++j) {
                                const int a = lpair[2 * j], b = lpair[2 * j + 1];
                                if (a < 0) continue;
                                const uint ea = raster_rank_eq(rk, a);
                                if (!ea) continue;
                                cand[0] &= ~(ea & raster_rank_eq(rl, b));
                                cand[1] &= ~(ea & raster_rank_eq(rr, b));
                                cand[2] &= ~(ea & raster_rank_eq(ru, b));
                                cand[3] &= ~(ea & raster_rank_eq(rd, b));
                            }
                        }
                        outl |= cand[0] | cand[1] | cand[2] | cand[3];
#else
                        outl |= m & (raster_rank_gt(rl, rk) | raster_rank_gt(rr, rk) | raster_rank_gt(ru, rk)
                                     | raster_rank_gt(rd, rk));
#endif
#endif
                        raster_count_word(m, outl, sw, ed + ((size_t)x * FIT_NWORDS + w) * 32, &acc_area, &acc_ov,
                                          &acc_out, &acc_edge);
#if FIT_COLOUR
                        acc_col += raster_colour_word(m, rk, grp, nvalid, cpl, w, x);
#endif
                    }
#if FIT_RENDER
                    masks[((size_t)g * FIT_NWORDS + w) * FIT_IMG_W + x] = m;
                    outlines[((size_t)g * FIT_NWORDS + w) * FIT_IMG_W + x] = outl;
#if FIT_RANKS
                    for (int k = 0; k < FIT_RANK_BITS; ++k)
                        ranks[(((size_t)g * FIT_RANK_BITS + k) * FIT_NWORDS + w) * FIT_IMG_W + x] = rk[k];
#endif
#endif
                    prev = m;
#if FIT_EXPOSED
                    sprev = sw;
#endif
#if FIT_RANKS
                    for (int k = 0; k < FIT_RANK_BITS; ++k) rprev[k] = rk[k];
#endif
                }
            }
            barrier(CLK_LOCAL_MEM_FENCE);  /* the next chunk reuses lmask */
        }
    }

    /* ---- tree reduction over the group (any FIT_WG, not only powers of two) ---- */
    lred_u[lid] = acc_area;
    lred_u[FIT_WG + lid] = acc_ov;
    lred_u[2 * FIT_WG + lid] = acc_out;
    lred_u[3 * FIT_WG + lid] = acc_col;
    lred_f[lid] = acc_edge;
#define RASTER_SUM_STEP(a, b) {                                                                  \
        lred_u[a] += lred_u[b];                                                                 \
        lred_u[FIT_WG + (a)] += lred_u[FIT_WG + (b)];                                           \
        lred_u[2 * FIT_WG + (a)] += lred_u[2 * FIT_WG + (b)];                                   \
        lred_u[3 * FIT_WG + (a)] += lred_u[3 * FIT_WG + (b)];                                   \
        lred_f[a] += lred_f[b];                                                                 \
    }
    CLPFPSO_WG_REDUCE(lid, FIT_WG, RASTER_SUM_STEP);
#undef RASTER_SUM_STEP
    const uint t_area = lred_u[0], t_ov = lred_u[FIT_WG], t_out = lred_u[2 * FIT_WG], t_col = lred_u[3 * FIT_WG];
    const float t_edge = lred_f[0];
#endif
    if (lid == 0) {
        fcam[g] = raster_camera_fitness(t_area, t_ov, t_out, t_edge, silarea[c], w1, w2, balance, t_col, w3);
#if FIT_TERMS
        terms[5 * (size_t)g + 0] = (float)t_area;
        terms[5 * (size_t)g + 1] = (float)t_ov;
        terms[5 * (size_t)g + 2] = (float)t_out;
        terms[5 * (size_t)g + 3] = t_edge;
        terms[5 * (size_t)g + 4] = (float)t_col;
#endif
#if FIT_EPILOGUE
        l_done = fit_epilogue_particle(g, ncam, fcam, camw, scale, counts, f_out, xs, pbest, pbest_f, gbest_idx,
                                       gbest_f, swarm_size, n, lw, beta, lw_mode, accumulate);
#endif
    }
#if FIT_EPILOGUE == FIT_EPILOGUE_PBEST
#if FIT_GROUP_ARGMIN
    /* The group that finished a swarm finds its g_best with segmented_argmin's rule (REDUCE_ARGMIN_*); every
     * group runs the (then empty) reduction, so the barriers stay in uniform control flow. */
    barrier(CLK_LOCAL_MEM_FENCE | CLK_GLOBAL_MEM_FENCE);
    const uint done = l_done;
    const uint slo = done ? (done - 1u) * swarm_size : 0u, shi = done ? min(n, slo + swarm_size) : 0u;
    float bv = INFINITY;
    uint bi = 0xffffffffu;
    for (uint j = slo + (uint)lid; j < shi; j += FIT_WG)
        REDUCE_ARGMIN_TAKE(((__global const volatile float *)pbest_f)[j], j, bv, bi);
    __local float *lval = lred_f;  /* the reduction arrays, free again */
    __local uint *lidx = lred_u;
    REDUCE_GROUP_ARGMIN(lid, FIT_WG, bv, bi);
    if (lid == 0 && done) {
        gbest_idx[done - 1u] = (int)lidx[0];
        gbest_f[done - 1u] = lval[0];
#else
    if (lid == 0 && l_done) {  /* work-item 0 found the swarm's g_best in fit_epilogue_particle */
#endif
        /* with est (nswarm > 0: the frame's last iteration) the group that finished the last swarm writes the
         * estimate record as select_best does; counts[n + nswarm] counts the finished swarms */
        if (nswarm) {
            mem_fence(CLK_GLOBAL_MEM_FENCE);
            if (atomic_inc(&counts[n + nswarm]) == nswarm - 1u) {
                mem_fence(CLK_GLOBAL_MEM_FENCE);
                counts[n + nswarm] = 0u;
                trk_select_best(pbest, gbest_idx, gbest_f, nswarm, est);
            }
        }
    }
#endif
}

/* fitness[p] = scale * sum_c fcam[p, c]; scale = 1 / (number of cameras the mean is over). */
__kernel void fitness_combine(__global const float *fcam, const uint n, const uint ncam, const float scale,
                              __global const float *camw, __global float *fitness)
{
    const uint p = get_global_id(0);
    if (p >= n) return;
    fitness[p] = fit_combine(fcam + (size_t)p * ncam, camw, ncam, scale);
}

#endif /* CLPFPSO_RASTER_CL */

// clpfpso-requires: philox.cl reduce.cl trackers.cl kinematics.cl project.cl fitness_project.cl
/* fused.cl -- particle moves fused with the fitness projection (issue 11 item 4: fewer launches per frame).
 *
 * Each kernel moves particle p exactly as its un-fused twin in trackers.cl does (the same inline functions:
 * pso_move, propagate_row, swap_row), writes the new row, and projects it into the fitness records as
 * fitness_project.cl does, so the records -- and with raster.cl's fused epilogue the fitness, p_best and
 * g_best -- have the same bits as the un-fused launches.
 *
 * Work decomposition (program define FUSED_PER_CAMERA, clpfpso.fitness.FitnessEvaluator.project_per_camera):
 *   1: one work-item per (particle, camera), gid = p * ncam + c (GPUs): every camera's item recomputes the
 *      same deterministic move of its particle (counter-based randomness: the same numbers), and only camera
 *      0's item writes the row back.  The move reads x / v and writes xo / vo: they must be other buffers
 *      (a camera's item may still read x[p] while camera 0's item writes), so the trackers alternate two.
 *   0: one work-item per particle, projecting every camera (CPUs): kinematics once.
 *
 * Kernels (arguments after the move's own: body, cams, ncam, rec -- FitnessEvaluator.fused_project_launch)
 *   pso_move_project   pso_update (x, v -> xo, vo) + projection of xo
 *   propagate_project  propagate (src[idx or i % src_rows] -> x) + swap_sides (swaps and limb jumps, when a
 *                      fraction > 0) + projection of x
 */
#ifndef CLPFPSO_FUSED_CL
#define CLPFPSO_FUSED_CL

#ifndef FUSED_PER_CAMERA
#define FUSED_PER_CAMERA 0
#endif

/* work-item -> (particle p, camera c); 0 when the item has no particle */
inline int fused_item(const uint n, const uint ncam, uint *p, uint *c)
{
    const uint gid = get_global_id(0);
#if FUSED_PER_CAMERA
    if (gid >= n * ncam) return 0;
    *p = gid / ncam;
    *c = gid % ncam;
#else
    if (gid >= n) return 0;
    *p = gid;
    *c = 0;
#endif
    return 1;
}

/* the records of particle p's private row x: camera c (per camera) or all cameras (per particle) */
inline void fused_project(const float *x, const uint p, const uint c, __constant const float *body,
                          __constant const float *cams, const uint ncam, __global float *rec)
{
#if FUSED_PER_CAMERA
    float3 A[FIT_NSEG], B[FIT_NSEG];
    body_forward(x, body, A, B);
    fit_project_camera(A, B, body, cams + c * FIT_CAMERA_FLOATS, rec + ((size_t)p * ncam + c) * FIT_REC_FLOATS);
#else
    project_particle(x, body, cams, ncam, rec + (size_t)p * ncam * FIT_REC_FLOATS);
#endif
}

__kernel void pso_move_project(__global const float *x, __global const float *v, __global float *xo,
                               __global float *vo, __global const float *pbest, __global const int *gbest_idx,
                               const uint swarm_size, const float w, const float c1, const float c2,
                               __global const float *sigma, const float vmax_scale, __global const float *mask,
                               __constant const float *lower, __constant const float *upper, const uint key_lo,
                               const uint key_hi, __global const uint *framep, const uint iter, const uint stream,
                               const uint n, __constant const float *body, __constant const float *cams,
                               const uint ncam, __global float *rec)
{
    uint p, c;
    if (!fused_item(n, ncam, &p, &c)) return;
    BATCH_SHIFT(x, n * NDOF); BATCH_SHIFT(v, n * NDOF); BATCH_SHIFT(xo, n * NDOF); BATCH_SHIFT(vo, n * NDOF);
    BATCH_SHIFT(pbest, n * NDOF); BATCH_SHIFT(gbest_idx, n); BATCH_SHIFT(sigma, NDOF);
    BATCH_SHIFT(framep, BATCH_FRAME_WORDS); BATCH_SHIFT(rec, n * ncam * FIT_REC_FLOATS);
    BATCH_SHIFT(body, BODY_PACKED_SIZE); BATCH_SHIFT(cams, ncam * FIT_CAMERA_FLOATS);
    float xn[NDOF], vn[NDOF];
    pso_move(xn, vn, x, v, pbest, gbest_idx, p, swarm_size, w, c1, c2, sigma, vmax_scale,
             mask + (size_t)iter * NDOF, lower, upper, BATCH_KEY(key_lo, key_hi, framep), framep[0], iter, stream);
    if (c == 0) {
        for (int d = 0; d < NDOF; ++d) {
            xo[(size_t)p * NDOF + d] = xn[d];
            vo[(size_t)p * NDOF + d] = vn[d];
        }
    }
    fused_project(xn, p, c, body, cams, ncam, rec);
}

__kernel void propagate_project(__global float *x, __global const float *src, __global const int *idx,
                                const int use_idx, const int src_rows, __global const float *drift,
                                __global const float *sigma, const float scale, __constant const float *lower,
                                __constant const float *upper, const uint key_lo, const uint key_hi,
                                __global const uint *framep, const uint iter, const uint stream,
                                const float frac_legs, const float frac_arms, const float frac_jump,
                                const float jump_scale, const float frac_tilt, const float tilt_scale,
                                const uint swap_iter, const uint swap_stream,
                                const uint n, __constant const float *body, __constant const float *cams,
                                const uint ncam, __global float *rec)
{
    uint p, c;
    if (!fused_item(n, ncam, &p, &c)) return;
    BATCH_SHIFT(x, n * NDOF); BATCH_SHIFT(src, (uint)src_rows * NDOF); BATCH_SHIFT(idx, use_idx ? n : 0u);
    BATCH_SHIFT(drift, NDOF); BATCH_SHIFT(sigma, NDOF); BATCH_SHIFT(framep, BATCH_FRAME_WORDS);
    BATCH_SHIFT(rec, n * ncam * FIT_REC_FLOATS);
    BATCH_SHIFT(body, BODY_PACKED_SIZE); BATCH_SHIFT(cams, ncam * FIT_CAMERA_FLOATS);
    const uint2 key = BATCH_KEY(key_lo, key_hi, framep);
    const uint frame = framep[0];
    const int s = propagate_source(p, idx, use_idx, src_rows);
    float xn[NDOF];
    propagate_row(xn, src + (size_t)s * NDOF, p, drift, sigma, scale, lower, upper, key, frame, iter, stream);
    if (frac_legs > 0.0f || frac_arms > 0.0f || frac_jump > 0.0f) {
        const int which = swap_choice(p, frac_legs, frac_arms, frac_jump, key, frame, swap_iter, swap_stream);
        swap_row(xn, which);
        jump_row(xn, which, sigma, jump_scale, lower, upper, key, p, frame, swap_iter, swap_stream);
    }
    if (frac_tilt > 0.0f) tilt_row(xn, frac_tilt, tilt_scale, lower, upper, key, p, frame, swap_iter, swap_stream);
    if (c == 0) {
        for (int d = 0; d < NDOF; ++d) x[(size_t)p * NDOF + d] = xn[d];
    }
    fused_project(xn, p, c, body, cams, ncam, rec);
}

#endif /* CLPFPSO_FUSED_CL */

// clpfpso-requires: philox.cl reduce.cl batch.cl
/* trackers.cl -- particle moves of PF, PSO, PF-PSO and APF (paper, sections 4-6).
 *
 * Listed after philox.cl and reduce.cl (CLPFPSO_WG_REDUCE, clpfpso_exp_weight) in one program. Every kernel is one work-item per particle (or per (particle, DOF))
 * unless it says otherwise, and reads its random numbers by counter, so results do not depend on the
 * work-group size or the device:  ctr = (dimension block, particle, frame * ITER_STRIDE + iteration, stream).
 * The numpy twins are in clpfpso/reference.py, section "trackers".
 *
 * The frame number is read from a one-element device buffer (``framep``) that the host writes once per frame,
 * so the kernels' arguments are set once and a launch costs only its enqueue.
 *
 * Boundary handling (documented in clpfpso/trackers/base.py): positions are clamped into [lower, upper];
 * a PSO velocity component that pushed a particle through a wall is set to zero ("absorbing walls").
 */
#ifndef CLPFPSO_TRACKERS_CL
#define CLPFPSO_TRACKERS_CL

#ifndef NDOF
#define NDOF 26
#endif
#ifndef ITER_STRIDE
#define ITER_STRIDE 64
#endif
#if NDOF != 26
#error "trackers.cl's limb offsets (LARM0 ...) are written for 26 DOFs, NDOF (clpfpso/layout.py) disagrees"
#endif
/* number of 4-wide counter blocks that cover NDOF values */
#define NBLOCK ((NDOF + 3) / 4)

inline float pick4(float4 v, int j) { return j == 0 ? v.x : (j == 1 ? v.y : (j == 2 ? v.z : v.w)); }

inline uint4 trk_ctr(uint block, uint particle, uint frame, uint iter, uint stream)
{
    return (uint4)(block, particle, frame * (uint)ITER_STRIDE + iter, stream);
}

/* particle -> swarm: the one definition (swarms of swarm_size consecutive particles, the last may be shorter);
 * SegmentedArgmin's segments, pso_adopt, pso_update, the fused kernels (fused.cl, raster.cl) all use it. */
inline uint trk_swarm_of(uint i, uint swarm_size) { return i / swarm_size; }

/* x[i] = clamp(src[idx[i]] + drift + scale * sigma * N(0,1)); idx may be NULL-like (use_idx = 0 -> identity).
 * Used for the PF motion model, PSO initialisation around the predicted pose (src = 1 row, all idx 0) and the
 * PF-PSO propagation to the next frame.  ``drift`` (NDOF floats) is the motion model's velocity term
 * (clpfpso/trackers/model.py; zeros for a random walk); ``sigma`` its per-DOF spread of this frame. */
/* One row of propagate (the fused projection kernels of fused.cl call it too, so both paths give the same
 * bits): out = clamp(src_row + drift + scale * sigma * N(0,1)), counter (block, i, frame, iter, stream). */
inline void propagate_row(float *out, __global const float *xs, uint i, __global const float *drift,
                          __global const float *sigma, const float scale, __constant const float *lower,
                          __constant const float *upper, const uint2 key, const uint frame, const uint iter,
                          const uint stream)
{
    for (int b = 0; b < NBLOCK; ++b) {
        float4 g = philox_normal4(key, trk_ctr((uint)b, i, frame, iter, stream));
        for (int j = 0; j < 4; ++j) {
            int d = 4 * b + j;
            if (d >= NDOF) break;
            float v = (xs[d] + drift[d]) + scale * sigma[d] * pick4(g, j);
            out[d] = clamp(v, lower[d], upper[d]);
        }
    }
}

/* The source row of particle i: idx[i] with use_idx, else i % src_rows. */
inline int propagate_source(uint i, __global const int *idx, const int use_idx, const int src_rows)
{
    return use_idx ? idx[i] : (int)(i % (uint)src_rows);
}

__kernel void propagate(__global float *x, __global const float *src, __global const int *idx, const int use_idx,
                        const int src_rows, __global const float *drift, __global const float *sigma,
                        const float scale, __constant const float *lower, __constant const float *upper,
                        const uint key_lo, const uint key_hi, __global const uint *framep, const uint iter,
                        const uint stream, const uint n)
{
    const uint i = get_global_id(0);
    if (i >= n) return;
    BATCH_SHIFT(x, n * NDOF); BATCH_SHIFT(src, (uint)src_rows * NDOF); BATCH_SHIFT(idx, use_idx ? n : 0u);
    BATCH_SHIFT(drift, NDOF); BATCH_SHIFT(sigma, NDOF); BATCH_SHIFT(framep, BATCH_FRAME_WORDS);
    const int s = propagate_source(i, idx, use_idx, src_rows);
    float out[NDOF];
    propagate_row(out, src + (size_t)s * NDOF, i, drift, sigma, scale, lower, upper, BATCH_KEY(key_lo, key_hi, framep),
                  framep[0], iter, stream);
    __global float *xd = x + (size_t)i * NDOF;
    for (int d = 0; d < NDOF; ++d) xd[d] = out[d];
}

/* Motion model update at the start of a frame (one work-item per DOF; clpfpso/trackers/model.py).
 * est = the previous frame's estimate, last = the one before it (both NDOF floats), corr = a host correction of
 * the root's x, y (a lost track pulled back onto the subject's visual hull; 0 otherwise):
 *   vel   <- smooth * vel + (1 - smooth) * (est - last)          (per-frame velocity, exponentially smoothed)
 *   last  <- est + corr                                           (the jump never enters the next velocity)
 *   drift <- gain * vel + corr                                    (added to every predicted particle; gain per DOF)
 *   center <- clamp(est + drift)                                  (the predicted pose: PSO's swarm centre)
 *   spread <- boost * min(sqrt(sigma^2 + (adapt * vel)^2), cap * sigma)
 * framep = [frame number, boost (float bits, >= 1: widened search after a lost frame), corr x, corr y (float
 * bits)], written by the host once per frame. */
__kernel void motion_update(__global const float *est, __global float *last, __global float *vel,
                            __global float *drift, __global float *center, __global float *spread,
                            __constant const float *sigma, const float smooth, __constant const float *gain,
                            const float adapt,
                            const float cap, __constant const float *lower, __constant const float *upper,
                            __global const uint *framep)
{
    const int d = get_global_id(0);
    if (d >= NDOF) return;
    BATCH_SHIFT(est, NDOF + 3); BATCH_SHIFT(last, NDOF); BATCH_SHIFT(vel, NDOF); BATCH_SHIFT(drift, NDOF);
    BATCH_SHIFT(center, NDOF); BATCH_SHIFT(spread, NDOF); BATCH_SHIFT(framep, BATCH_FRAME_WORDS);
    const float boost = as_float(framep[1]);
    const float corr = d < 2 ? as_float(framep[2 + d]) : 0.0f;
    const float e = est[d];
    const float v = smooth * vel[d] + (1.0f - smooth) * (e - last[d]);
    vel[d] = v;
    last[d] = e + corr;
    const float dr = gain[d] * v + corr;
    drift[d] = dr;
    center[d] = clamp(e + dr, lower[d], upper[d]);
    const float s = sigma[d];
    const float av = adapt * v;
    spread[d] = boost * fmin(sqrt(s * s + av * av), cap * s);
}

/* Swap the left and right limbs of a fraction of the particles (left/right disambiguation, PF-PSO and PSO):
 * particle i swaps its legs when u.x < frac_legs and its arms when u.y < frac_arms, u = uniforms of counter
 * (0, i, frame * ITER_STRIDE + iter, stream).  Left and right DOFs are written in anatomical (mirrored) terms
 * with identical limits (clpfpso/body.py), so a swap is "the left limb does what the right one did": the
 * leg-crossing and which-knee-is-down ambiguities of silhouettes.
 *
 * Limb jump (the same kernel, after the swap): when u.z < frac_jump, one limb, floor(4 u.w) (0 left arm,
 * 1 right arm, 2 left leg, 3 right leg), moves by jump_scale * sigma * N(0, 1) more, normals of counter
 * (1, i, frame * ITER_STRIDE + iter, stream), clamped into the limits.  A punch or a kick moves a limb 5-10
 * of the random walk's per-frame spreads in one frame; widening all 26 DOFs that far drowns the search (the
 * curse of dimension), widening the 4 DOFs of one limb of a few particles does not, and a limb the search has
 * lost gets proposals near where it went. */
#ifndef LARM0
#define LARM0 10
#endif
#ifndef RARM0
#define RARM0 14
#endif
#ifndef LLEG0
#define LLEG0 18
#endif
#ifndef RLEG0
#define RLEG0 22
#endif
#ifndef LIMB_DOF
#define LIMB_DOF 4
#endif
#define SWAP_LEGS 1
#define SWAP_ARMS 2
#define SWAP_JUMP 4
/* Decision of particle i: bit 0 legs, bit 1 arms, bit 2 limb jump, bits 3-4 the jumping limb
 * (counter (0, i, frame * ITER_STRIDE + iter, stream)). */
inline int swap_choice(uint i, const float frac_legs, const float frac_arms, const float frac_jump,
                       const uint2 key, const uint frame, const uint iter, const uint stream)
{
    const float4 u = philox_uniform4(key, trk_ctr(0u, i, frame, iter, stream));
    int which = (u.x < frac_legs ? SWAP_LEGS : 0) | (u.y < frac_arms ? SWAP_ARMS : 0);
    if (u.z < frac_jump) which |= SWAP_JUMP | (min(3, (int)(u.w * 4.0f)) << 3);
    return which;
}

inline void swap_row(float *xi, const int which)
{
    if (which & SWAP_LEGS) {
        for (int k = 0; k < LIMB_DOF; ++k) { float t = xi[LLEG0 + k]; xi[LLEG0 + k] = xi[RLEG0 + k]; xi[RLEG0 + k] = t; }
    }
    if (which & SWAP_ARMS) {
        for (int k = 0; k < LIMB_DOF; ++k) { float t = xi[LARM0 + k]; xi[LARM0 + k] = xi[RARM0 + k]; xi[RARM0 + k] = t; }
    }
}

#if LIMB_DOF != 4
#error "jump_row draws one limb's DOFs from one 4-wide counter block"
#endif
inline void jump_row(float *xi, const int which, __global const float *sigma, const float jump_scale,
                     __constant const float *lower, __constant const float *upper, const uint2 key, const uint i,
                     const uint frame, const uint iter, const uint stream)
{
    if (!(which & SWAP_JUMP)) return;
    const int limb = (which >> 3) & 3;
    const int d0 = limb == 0 ? LARM0 : (limb == 1 ? RARM0 : (limb == 2 ? LLEG0 : RLEG0));
    const float4 g = philox_normal4(key, trk_ctr(1u, i, frame, iter, stream));
    for (int k = 0; k < LIMB_DOF; ++k) {
        const int d = d0 + k;
        xi[d] = clamp(xi[d] + jump_scale * sigma[d] * pick4(g, k), lower[d], upper[d]);
    }
}

/* Pelvis tilt (tuning ``pelvis_tilt``): the pelvis pitch and roll of a fraction of the particles move by
 * tilt_scale * N(0, 1) rad each (normals of counter block 3; the choice u.x < frac_tilt of the uniforms of block
 * 2), and the torso and both thighs are turned back so that they keep their orientation in the world: only the
 * pelvis cone and the hip line turn.  In a kick or a dance the estimate can tilt the pelvis the wrong way while
 * the torso's flexion or lateral bend makes up for it (the upper body then still fits); a plain move of the
 * pelvis swings the whole body with it and scores worse, so the search cannot leave that mode by itself.
 * Rotations (clpfpso/body.py): pelvis Rp = Rz(yaw) Ry(pitch) Rx(roll), torso Rt = Rp Ry(flexion) Rx(lateral)
 * Rz(twist), thigh Ru = Rp exp([w]x) with w the hip's rotation vector (left (abd, -flex, rot), right (-abd,
 * -flex, -rot)).  The new torso angles are the Y-X-Z angles of Rp'^T Rt, the new hip vectors log(Rp'^T Ru);
 * every moved DOF is clamped into its limits (a clamped torso or hip no longer keeps its world orientation).
 * A hip whose new rotation is within 1e-3 rad of a half turn keeps its angles (its log is ill-conditioned). */
#define TILT_PITCH 4
#define TILT_ROLL 5
#define TILT_TORSO 6
inline void m3_axis(float *R, const int axis, const float a)
{
    const float c = cos(a), s = sin(a);
    for (int k = 0; k < 9; ++k) R[k] = 0.0f;
    const int i = axis == 0 ? 1 : (axis == 1 ? 2 : 0), j = axis == 0 ? 2 : (axis == 1 ? 0 : 1);
    R[4 * axis] = 1.0f;
    R[4 * i] = c; R[4 * j] = c;
    R[3 * i + j] = -s; R[3 * j + i] = s;
}

inline void m3_mul(float *C, const float *A, const float *B, const int transpose_a)
{
    for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) {
            float v = 0.0f;
            for (int k = 0; k < 3; ++k) v += (transpose_a ? A[3 * k + r] : A[3 * r + k]) * B[3 * k + c];
            C[3 * r + c] = v;
        }
}

inline void m3_euler(float *R, const float a0, const int ax0, const float a1, const int ax1, const float a2,
                     const int ax2)
{
    float A[9], B[9], T[9];
    m3_axis(A, ax0, a0); m3_axis(B, ax1, a1); m3_mul(T, A, B, 0);
    m3_axis(A, ax2, a2); m3_mul(R, T, A, 0);
}

/* Rodrigues, R = I + sin(t)/t [w]x + (1 - cos t)/t^2 [w]x^2 */
inline void m3_exp(float *R, const float w0, const float w1, const float w2)
{
    const float t = sqrt(w0 * w0 + w1 * w1 + w2 * w2);
    const float a = t < 1e-4f ? 1.0f : sin(t) / t;
    const float b = t < 1e-4f ? 0.5f : (1.0f - cos(t)) / (t * t);
    const float K[9] = {0.0f, -w2, w1, w2, 0.0f, -w0, -w1, w0, 0.0f};
    float Ksq[9];
    m3_mul(Ksq, K, K, 0);
    for (int k = 0; k < 9; ++k) R[k] = (k % 4 == 0 ? 1.0f : 0.0f) + a * K[k] + b * Ksq[k];
}

/* rotation vector of R; 0 when R is within 1e-3 rad of a half turn (ill-conditioned there) */
inline int m3_log(float *w, const float *R)
{
    const float ct = clamp(0.5f * (R[0] + R[4] + R[8] - 1.0f), -1.0f, 1.0f);
    const float t = acos(ct);
    if (t > 3.1405926f) return 0;
    const float f = t < 1e-4f ? 0.5f : 0.5f * t / sin(t);
    w[0] = f * (R[7] - R[5]); w[1] = f * (R[2] - R[6]); w[2] = f * (R[3] - R[1]);
    return 1;
}

inline void tilt_row(float *xi, const float frac_tilt, const float tilt_scale, __constant const float *lower,
                     __constant const float *upper, const uint2 key, const uint i, const uint frame, const uint iter,
                     const uint stream)
{
    if (!(philox_uniform4(key, trk_ctr(2u, i, frame, iter, stream)).x < frac_tilt)) return;
    const float4 g = philox_normal4(key, trk_ctr(3u, i, frame, iter, stream));
    float Rp[9], Rq[9], Rt[9], M[9], T[9];
    m3_euler(Rp, xi[3], 2, xi[TILT_PITCH], 1, xi[TILT_ROLL], 0);
    m3_euler(T, xi[TILT_TORSO], 1, xi[TILT_TORSO + 1], 0, xi[TILT_TORSO + 2], 2);
    m3_mul(Rt, Rp, T, 0);
    xi[TILT_PITCH] = clamp(xi[TILT_PITCH] + tilt_scale * g.x, lower[TILT_PITCH], upper[TILT_PITCH]);
    xi[TILT_ROLL] = clamp(xi[TILT_ROLL] + tilt_scale * g.y, lower[TILT_ROLL], upper[TILT_ROLL]);
    m3_euler(Rq, xi[3], 2, xi[TILT_PITCH], 1, xi[TILT_ROLL], 0);
    /* torso: Rq^T Rt = Ry(a) Rx(b) Rz(c): column 2 is (sin a cos b, -sin b, cos a cos b), row 1 cos b (sin c, cos c) */
    m3_mul(M, Rq, Rt, 1);
    const float ang[3] = {atan2(M[2], M[8]), asin(clamp(-M[5], -1.0f, 1.0f)), atan2(M[3], M[4])};
    for (int k = 0; k < 3; ++k) {
        const int d = TILT_TORSO + k;
        xi[d] = clamp(ang[k], lower[d], upper[d]);
    }
    for (int side = 0; side < 2; ++side) {
        const int d = side ? RLEG0 : LLEG0;
        const float sg = side ? -1.0f : 1.0f;   /* anatomical <-> rotation vector (clpfpso/body.py _limb_rotvec) */
        float E[9], U[9], w[3];
        m3_exp(E, sg * xi[d], -xi[d + 1], sg * xi[d + 2]);
        m3_mul(U, Rp, E, 0);
        m3_mul(M, Rq, U, 1);
        if (!m3_log(w, M)) continue;
        const float an[3] = {sg * w[0], -w[1], sg * w[2]};
        for (int k = 0; k < 3; ++k) xi[d + k] = clamp(an[k], lower[d + k], upper[d + k]);
    }
}

/* swap_row, jump_row then tilt_row of every particle; sigma: this frame's spread (the propagation's). */
__kernel void swap_sides(__global float *x, const float frac_legs, const float frac_arms, const float frac_jump,
                         const float jump_scale, const float frac_tilt, const float tilt_scale,
                         __global const float *sigma, __constant const float *lower,
                         __constant const float *upper, const uint key_lo, const uint key_hi,
                         __global const uint *framep, const uint iter, const uint stream, const uint n)
{
    const uint i = get_global_id(0);
    if (i >= n) return;
    const uint2 key = (uint2)(key_lo, key_hi);
    const int which = swap_choice(i, frac_legs, frac_arms, frac_jump, key, framep[0], iter, stream);
    if (!which && !(frac_tilt > 0.0f)) return;
    __global float *xg = x + (size_t)i * NDOF;
    float xi[NDOF];
    for (int d = 0; d < NDOF; ++d) xi[d] = xg[d];
    swap_row(xi, which);
    jump_row(xi, which, sigma, jump_scale, lower, upper, key, i, framep[0], iter, stream);
    if (frac_tilt > 0.0f) tilt_row(xi, frac_tilt, tilt_scale, lower, upper, key, i, framep[0], iter, stream);
    for (int d = 0; d < NDOF; ++d) xg[d] = xi[d];
}

/* Motion prior of the swarm search (a MAP objective instead of the likelihood alone):
 *   f[i] += weight * sum_d dof_w_d * max(0, |x_id - center_d| / (free * spread_d) - 1)^2
 * zero while every DOF stays within ``free`` spreads of the predicted pose, quadratic beyond.  A swarm can
 * otherwise walk in one frame into a mode the silhouettes cannot tell apart from the truth (a person facing
 * backwards, a 180-degree yaw flip) and stay there.  NaN fitness stays NaN. */
__kernel void motion_prior(__global const float *x, __global float *f, __global const float *center,
                           __global const float *spread, __global const float *dof_w, const float weight,
                           const float free, const uint n)
{
    const uint i = get_global_id(0);
    if (i >= n) return;
    __global const float *xi = x + (size_t)i * NDOF;
    float pen = 0.0f;
    for (int d = 0; d < NDOF; ++d) {
        const float s = free * spread[d];
        const float z = s > 0.0f ? fabs(xi[d] - center[d]) / s - 1.0f : 0.0f;
        if (z > 0.0f) pen += dof_w[d] * (z * z);
    }
    f[i] += weight * pen;
}

/* gather rows: dst[i] = src[idx[i]] for states (NDOF floats) and optionally one float per row. */
__kernel void gather_rows(__global float *dst, __global const float *src, __global float *dstf,
                          __global const float *srcf, __global const int *idx, const int with_f, const uint n)
{
    const uint i = get_global_id(0);
    if (i >= n) return;
    const int s = idx[i];
    for (int d = 0; d < NDOF; ++d) dst[(size_t)i * NDOF + d] = src[(size_t)s * NDOF + d];
    if (with_f) dstf[i] = srcf[s];
}

/* PSO start of a frame or of a search stage: pbest = x, pbest_f = f; v = vscale * sigma * N(0,1) (vscale = 0 ->
 * v = 0), counters (block, i, frame, iter, stream).  In PF-PSO the random velocity is the paper's
 * "diversification" after resampling. */
/* pso_start of particle i from its row xi (global) and fitness fi: p_best row, velocity row, p_best fitness
 * (returned: NaN -> +inf). */
inline float pso_start_row(__global const float *xi, const float fi, __global float *v, __global float *pbest,
                           const uint i, __global const float *sigma, const float vscale, const uint2 key,
                           const uint frame, const uint iter, const uint stream)
{
    for (int b = 0; b < NBLOCK; ++b) {
        float4 g = vscale != 0.0f ? philox_normal4(key, trk_ctr((uint)b, i, frame, iter, stream)) : (float4)(0.0f);
        for (int j = 0; j < 4; ++j) {
            int d = 4 * b + j;
            if (d >= NDOF) break;
            size_t k = (size_t)i * NDOF + d;
            pbest[k] = xi[d];
            v[k] = vscale * sigma[d] * pick4(g, j);
        }
    }
    return isnan(fi) ? INFINITY : fi;
}

__kernel void pso_start(__global const float *x, __global const float *f, __global float *v,
                        __global float *pbest, __global float *pbest_f, __global const float *sigma,
                        const float vscale, const uint key_lo, const uint key_hi, __global const uint *framep,
                        const uint iter, const uint stream, const uint n)
{
    const uint i = get_global_id(0);
    if (i >= n) return;
    pbest_f[i] = pso_start_row(x + (size_t)i * NDOF, f[i], v, pbest, i, sigma, vscale, (uint2)(key_lo, key_hi),
                               framep[0], iter, stream);
}

/* gather_rows (with_f, or the identity without idx: use_idx = 0) + pso_start + the swarms' g_best
 * (segmented_argmin's rule: NaN as +inf, ties to the lowest index) in one launch: one work-group per swarm
 * (local size W, a power of two or any size; local arrays of W floats and W uints).  The gathered rows go to
 * dst / dstf (the swarm's particles), p_best = them, v = vscale * sigma * N(0, 1) (counters as pso_start).
 * Same bits as gather_rows + pso_start + segmented_argmin. */
__kernel void pso_gather_start(__global float *dst, __global const float *src, __global float *dstf,
                               __global const float *srcf, __global const int *idx, const int use_idx,
                               __global float *v, __global float *pbest, __global float *pbest_f,
                               __global const float *sigma, const float vscale, const uint key_lo,
                               const uint key_hi, __global const uint *framep, const uint iter, const uint stream,
                               const uint swarm_size, const uint n, __global int *gbest_idx,
                               __global float *gbest_f, __local float *lval, __local uint *lidx)
{
    const uint l = get_local_id(0), W = get_local_size(0), sw = get_group_id(0);
    const uint lo = sw * swarm_size, hi = min(n, lo + swarm_size);
    BATCH_SHIFT(dst, n * NDOF); BATCH_SHIFT(src, n * NDOF); BATCH_SHIFT(dstf, n); BATCH_SHIFT(srcf, n);
    BATCH_SHIFT(idx, use_idx ? n : 0u); BATCH_SHIFT(v, n * NDOF); BATCH_SHIFT(pbest, n * NDOF);
    BATCH_SHIFT(pbest_f, n); BATCH_SHIFT(sigma, NDOF); BATCH_SHIFT(framep, BATCH_FRAME_WORDS);
    BATCH_SHIFT(gbest_idx, n); BATCH_SHIFT(gbest_f, n);
    const uint2 key = BATCH_KEY(key_lo, key_hi, framep);
    const uint frame = framep[0];
    float bv = INFINITY;
    uint bi = 0xffffffffu;
    for (uint i = lo + l; i < hi; i += W) {
        if (use_idx) {
            const int s = idx[i];
            for (int d = 0; d < NDOF; ++d) dst[(size_t)i * NDOF + d] = src[(size_t)s * NDOF + d];
            dstf[i] = srcf[s];
        }
        const float pf = pso_start_row(dst + (size_t)i * NDOF, dstf[i], v, pbest, i, sigma, vscale, key, frame,
                                       iter, stream);
        pbest_f[i] = pf;
        REDUCE_ARGMIN_TAKE(pf, i, bv, bi);
    }
    REDUCE_GROUP_ARGMIN(l, W, bv, bi);
    if (l == 0) {
        gbest_idx[sw] = (int)lidx[0];
        gbest_f[sw] = lval[0];
    }
}

/* Start of a partitioned search stage (hierarchical PSO): every particle takes its swarm's g_best for the DOFs
 * the stage does not search (mask[d] == 0) and its own p_best for those it does, so the swarm's best pose is
 * kept exactly (its own particle becomes g_best) while the stage's DOFs stay diverse.  ``masks``: one row of NDOF
 * floats per iteration (as pso_update), row ``iter`` is the stage's. */
__kernel void pso_adopt(__global float *x, __global const float *pbest, __global const int *gbest_idx,
                        const uint swarm_size, __global const float *masks, const uint iter, const uint n)
{
    const uint i = get_global_id(0);
    if (i >= n) return;
    const int g = gbest_idx[trk_swarm_of(i, swarm_size)];
    __global const float *mask = masks + (size_t)iter * NDOF;
    for (int d = 0; d < NDOF; ++d) {
        size_t k = (size_t)i * NDOF + d;
        x[k] = mask[d] != 0.0f ? pbest[k] : pbest[(size_t)g * NDOF + d];
    }
}

/* Synchronous PSO update (paper eq. 1-2) for particle i of swarm i / swarm_size, whose best is
 * gbest_idx[swarm]:  v <- w v + c1 r1 (p - x) + c2 r2 (g - x);  |v_d| <= vmax_scale * sigma_d;  x <- clamp(x + v).
 * DOFs with mask[iter * NDOF + d] == 0 are outside this iteration's search stage: x stays, v = 0.
 * r1 uses counter blocks [0, NBLOCK), r2 blocks [NBLOCK, 2 NBLOCK) of the same (particle, frame, iter). */
/* One particle's move (the body of pso_update; fused.cl's pso_move_project calls it too): new position and
 * velocity of particle i into xn, vn (private rows). */
inline void pso_move(float *xn, float *vn, __global const float *x, __global const float *v,
                     __global const float *pbest, __global const int *gbest_idx, const uint i, const uint swarm_size,
                     const float w, const float c1, const float c2, __global const float *sigma,
                     const float vmax_scale, __global const float *mk, __constant const float *lower,
                     __constant const float *upper, const uint2 key, const uint frame, const uint iter,
                     const uint stream)
{
    const int g = gbest_idx[trk_swarm_of(i, swarm_size)];
    for (int b = 0; b < NBLOCK; ++b) {
        float4 r1 = philox_uniform4(key, trk_ctr((uint)b, i, frame, iter, stream));
        float4 r2 = philox_uniform4(key, trk_ctr((uint)(b + NBLOCK), i, frame, iter, stream));
        for (int j = 0; j < 4; ++j) {
            int d = 4 * b + j;
            if (d >= NDOF) break;
            size_t k = (size_t)i * NDOF + d;
            float xi = x[k];
            if (mk[d] == 0.0f) { xn[d] = xi; vn[d] = 0.0f; continue; }
            const float vmax = vmax_scale * sigma[d];
            float vi = w * v[k] + c1 * pick4(r1, j) * (pbest[k] - xi)
                     + c2 * pick4(r2, j) * (pbest[(size_t)g * NDOF + d] - xi);
            vi = clamp(vi, -vmax, vmax);
            float xnew = xi + vi;
            if (xnew < lower[d]) { xnew = lower[d]; vi = 0.0f; }
            if (xnew > upper[d]) { xnew = upper[d]; vi = 0.0f; }
            xn[d] = xnew;
            vn[d] = vi;
        }
    }
}

__kernel void pso_update(__global float *x, __global float *v, __global const float *pbest,
                         __global const int *gbest_idx, const uint swarm_size,
                         const float w, const float c1, const float c2, __global const float *sigma,
                         const float vmax_scale, __global const float *mask,
                         __constant const float *lower, __constant const float *upper,
                         const uint key_lo, const uint key_hi, __global const uint *framep, const uint iter,
                         const uint stream, const uint n)
{
    const uint i = get_global_id(0);
    if (i >= n) return;
    float xn[NDOF], vn[NDOF];
    pso_move(xn, vn, x, v, pbest, gbest_idx, i, swarm_size, w, c1, c2, sigma, vmax_scale,
             mask + (size_t)iter * NDOF, lower, upper, (uint2)(key_lo, key_hi), framep[0], iter, stream);
    for (int d = 0; d < NDOF; ++d) {
        x[(size_t)i * NDOF + d] = xn[d];
        v[(size_t)i * NDOF + d] = vn[d];
    }
}

/* p_best: keep the better of (pbest, x). Ties keep the old best, NaN fitness never wins. */
__kernel void pso_pbest(__global const float *x, __global const float *f, __global float *pbest,
                        __global float *pbest_f, const uint n)
{
    const uint i = get_global_id(0);
    if (i >= n) return;
    float fi = f[i];
    if (fi < pbest_f[i]) {
        pbest_f[i] = fi;
        for (int d = 0; d < NDOF; ++d) pbest[(size_t)i * NDOF + d] = x[(size_t)i * NDOF + d];
    }
}

/* Copy the state of the best of nswarm swarm bests (gbest_idx, gbest_f) into out[0..NDOF), its fitness into
 * out[NDOF] and the index of the winning particle into out_idx[0]. One work-item. Ties -> lowest swarm. */
inline void trk_select_best(__global const float *states, __global const volatile int *gbest_idx,
                            __global const volatile float *gbest_f, const uint nswarm, __global float *out)
{
    uint best = 0;
    float bf = gbest_f[0];
    for (uint s = 1; s < nswarm; ++s) {
        float fs = gbest_f[s];
        if (fs < bf || (isnan(bf) && !isnan(fs))) { bf = fs; best = s; }
    }
    int p = gbest_idx[best];
    for (int d = 0; d < NDOF; ++d) out[d] = states[(size_t)p * NDOF + d];
    out[NDOF] = bf;
    out[NDOF + 1] = (float)p;
}

__kernel void select_best(__global const float *states, __global const int *gbest_idx,
                          __global const float *gbest_f, const uint nswarm, __global float *out)
{
    if (get_global_id(0) != 0) return;
    trk_select_best(states, gbest_idx, gbest_f, nswarm, out);
}

/* Log-weights of the particle filter: lw[i] = (accumulate ? lw[i] : 0) - beta * g(f_i), where g(f) = f^2 / 2
 * for the PF likelihood exp(-f^2 / (2 sigma^2)) with beta = 1 / sigma^2, and g(f) = f for APF layers
 * (w = exp(-beta f), Deutscher et al.). mode: 0 -> f^2/2, 1 -> f. NaN fitness gives -inf (weight 0). */
/* the new log-weight of particle i with fitness fi (log_weights' rule; raster.cl's fused epilogue too) */
inline float trk_log_weight(__global const float *lw, const uint i, const float fi, const float beta,
                            const int mode, const int accumulate)
{
    float g = mode == 0 ? 0.5f * fi * fi : fi;
    float v = isnan(fi) ? -INFINITY : -beta * g;
    return accumulate ? lw[i] + v : v;
}

__kernel void log_weights(__global float *lw, __global const float *f, const float beta, const int mode,
                          const int accumulate, const uint n)
{
    const uint i = get_global_id(0);
    if (i >= n) return;
    lw[i] = trk_log_weight(lw, i, f[i], beta, mode, accumulate);
}

/* APF layer weights: lw[i] = -beta[0] * f[i], beta from apf_beta (stays on the device). */
inline float apf_log_weight(const float fi, const float beta)
{
    return isnan(fi) ? -INFINITY : -beta * fi;
}

__kernel void apf_log_weights(__global float *lw, __global const float *f, __global const float *beta, const uint n)
{
    const uint i = get_global_id(0);
    if (i >= n) return;
    lw[i] = apf_log_weight(f[i], beta[0]);
}

#ifndef RED_WG
#define RED_WG 256
#endif

/* Weighted mean of the states with normalised weights exp(lw - max lw) (one work-group of RED_WG items); the
 * exponential is clpfpso_exp_weight (reduce.cl), the one resampling uses, so the same log-weights give the same
 * weights in the estimate and in the resampling.
 * out[0..NDOF) = mean state, out[NDOF] = weighted mean fitness, out[NDOF+1] = effective sample size,
 * out[NDOF+2] = max lw. Fixed reduction order: deterministic. All lw = -inf gives the plain mean (never NaN). */
__kernel __attribute__((reqd_work_group_size(RED_WG, 1, 1)))
void weighted_mean(__global const float *states, __global const float *lw, __global const float *f,
                   __global float *out, const uint n)
{
    __local float red[RED_WG];
    __local float s_max;
    const uint t = get_local_id(0);
    float m = -INFINITY;
    for (uint i = t; i < n; i += RED_WG) m = fmax(m, lw[i]);
    red[t] = m;
#define TRK_MAX_STEP(a, b) red[a] = fmax(red[a], red[b])
#define TRK_SUM_STEP(a, b) red[a] += red[b]
    CLPFPSO_WG_REDUCE(t, RED_WG, TRK_MAX_STEP);
    if (t == 0) s_max = red[0];
    barrier(CLK_LOCAL_MEM_FENCE);
    const float mx = s_max;
    const int flat = !(mx > -INFINITY);  /* all weights zero: fall back to equal weights */
    /* pass 1: sum w, sum w^2, sum w f */
    float sw = 0.0f, sw2 = 0.0f, swf = 0.0f;
    for (uint i = t; i < n; i += RED_WG) {
        float wi = flat ? 1.0f : clpfpso_exp_weight(lw[i] - mx);
        sw += wi; sw2 += wi * wi;
        float fi = f[i];
        swf += isnan(fi) ? 0.0f : wi * fi;
    }
    float acc[3] = {sw, sw2, swf};
    float tot[3];
    for (int q = 0; q < 3; ++q) {
        red[t] = acc[q];
        CLPFPSO_WG_REDUCE(t, RED_WG, TRK_SUM_STEP);
        tot[q] = red[0];
        barrier(CLK_LOCAL_MEM_FENCE);
    }
    const float inv = 1.0f / tot[0];
    /* pass 2: per DOF weighted sums */
    for (int d = 0; d < NDOF; ++d) {
        float s = 0.0f;
        for (uint i = t; i < n; i += RED_WG) {
            float wi = flat ? 1.0f : clpfpso_exp_weight(lw[i] - mx);
            s += wi * states[(size_t)i * NDOF + d];
        }
        red[t] = s;
        CLPFPSO_WG_REDUCE(t, RED_WG, TRK_SUM_STEP);
        if (t == 0) out[d] = red[0] * inv;
        barrier(CLK_LOCAL_MEM_FENCE);
    }
    if (t == 0) {
        out[NDOF] = tot[2] * inv;
        out[NDOF + 1] = tot[0] * tot[0] / tot[1];
        out[NDOF + 2] = mx;
    }
}

/* APF annealing rate (Deutscher et al.): find beta >= 0 with ESS(beta) / n = survival for weights
 * exp(-beta (f - f_min)), by bisection on log(beta) (ESS falls monotonically as beta grows). One work-group.
 * out[0] = beta. A population with no spread in f gives beta = beta_max.  With write_lw it also writes the
 * layer's log-weights lw[i] = -beta f[i] (apf_log_weights' rule: the fused path's one launch for both). */
#ifndef APF_BISECT
#define APF_BISECT 40
#endif
__kernel __attribute__((reqd_work_group_size(RED_WG, 1, 1)))
void apf_beta(__global const float *f, const float survival, const float beta_max, __global float *out,
              const uint n, __global float *lw, const int write_lw)
{
    __local float red[RED_WG];
    __local float red2[RED_WG];
    const uint t = get_local_id(0);
    float m = INFINITY;
    for (uint i = t; i < n; i += RED_WG) { float fi = f[i]; if (!isnan(fi)) m = fmin(m, fi); }
    red[t] = m;
#define TRK_MIN_STEP(a, b) red[a] = fmin(red[a], red[b])
#define TRK_SUM2_STEP(a, b) { red[a] += red[b]; red2[a] += red2[b]; }
    CLPFPSO_WG_REDUCE(t, RED_WG, TRK_MIN_STEP);
    const float fmin_all = red[0];
    barrier(CLK_LOCAL_MEM_FENCE);
    float lo = -12.0f, hi = log(beta_max);   /* log beta */
    for (int it = 0; it < APF_BISECT; ++it) {
        const float mid = 0.5f * (lo + hi);
        const float beta = exp(mid);
        float sw = 0.0f, sw2 = 0.0f;
        for (uint i = t; i < n; i += RED_WG) {
            float fi = f[i];
            float wi = isnan(fi) ? 0.0f : exp(-beta * (fi - fmin_all));
            sw += wi; sw2 += wi * wi;
        }
        red[t] = sw; red2[t] = sw2;
        CLPFPSO_WG_REDUCE(t, RED_WG, TRK_SUM2_STEP);
        const float ess = red[0] * red[0] / red2[0];
        barrier(CLK_LOCAL_MEM_FENCE);
        if (ess > survival * (float)n) lo = mid; else hi = mid;
    }
    const float beta = exp(0.5f * (lo + hi));  /* lo, hi: the same in every work-item */
    if (t == 0) out[0] = beta;
    if (write_lw) {
        for (uint i = t; i < n; i += RED_WG) lw[i] = apf_log_weight(f[i], beta);
    }
}

#endif /* CLPFPSO_TRACKERS_CL */

// clpfpso-requires: fused.cl
/* refine.cl -- limb refinement on the device (clpfpso/trackers/refine.py; numpy twins: clpfpso/reference.py,
 * section "refine.cl").
 *
 * After a frame's search each limb (4 DOFs from trackers.cl's LARM0, RARM0, LLEG0, RLEG0) is searched on its own
 * with the rest of the body held, in rounds from wide to narrow.  A round scores the base pose and 4 k
 * candidates per camera, selects each limb's best, and scores the combination (every gaining limb at once),
 * fused as fused.cl's moves are: limb_candidates_project (the rows, projected) -> the fused raster (per-camera
 * fitness) -> limb_select_project (the selection and the combination, projected) -> the one-row raster; its
 * outcome (lr_choice) is read by the next round's candidates and, after the last, by limb_finish, which adopts
 * the best pose into the estimate record and the first rows of p_best: 4 launches a round, 13 a frame.  No host
 * round trip: the host enqueues every launch of the frame and reads the estimate once.  Batched (batch.cl) like
 * the trackers' fused launches.
 *
 * Gains (lr_gain) are float32 sums in camera order: a candidate's per-camera gains over the base, less the
 * largest (3+ cameras: a move that only one view asks for gains nothing).  limb_select_project, limb_finish (and
 * the test vehicle limb_select) run as one work-group of LR_WG items a sequence; barriers only in uniform control
 * flow.
 */
#ifndef CLPFPSO_REFINE_CL
#define CLPFPSO_REFINE_CL

/* every step one IEEE-rounded op, as in the numpy twins (the uniform candidates lo + (hi - lo) u are exact) */
#pragma OPENCL FP_CONTRACT OFF

/* LR_SHARE_LIMBS 1: limb_finish also gives every other p_best row the adopted pose's changed limbs */
#ifndef LR_SHARE_LIMBS
#define LR_SHARE_LIMBS 0
#endif
#ifndef LR_WG
#define LR_WG 64
#endif
#define LR_NLIMB 4

/* the first DOF of limb li (0 left arm, 1 right arm, 2 left leg, 3 right leg) */
inline int lr_first(const uint li)
{
    return li == 0u ? LARM0 : (li == 1u ? RARM0 : (li == 2u ? LLEG0 : RLEG0));
}

/* the robust gain of per-camera fitness fc over fb (reference.trk_robust_gain); NaN -> -inf */
inline float lr_gain(__global const float *fb, __global const float *fc, const uint ncam)
{
    float s = 0.0f, mx = -INFINITY;
    for (uint c = 0; c < ncam; ++c) {
        const float d = fb[c] - fc[c];
        s += d;
        mx = fmax(mx, d);
    }
    if (ncam >= 3u) s -= mx;
    return isnan(s) ? -INFINITY : s;
}

/* a round's outcome (reference.trk_limb_choice) from limb_select's fsel = (f0: the base row's per-camera
 * fitness, the single row's), the combination's combf, sel = (ngains, single row) and gsingle: a row of the
 * round (0: the base kept), or -1 for the combination */
inline int lr_choice(__global const float *fsel, __global const float *combf, __global const int *sel,
                     __global const float *gsingle, const uint ncam)
{
    const int ng = sel[0];
    if (ng == 0) return 0;
    if (ng == 1) return sel[1];
    return lr_gain(fsel, combf, ncam) > gsingle[0] ? -1 : sel[1];
}

/* the round's base pose: the estimate record's in round 0, else the previous round's outcome (its rows px) */
inline __global const float *lr_base(const uint round_, __global const float *est, __global const float *px,
                                     __global const float *fsel, __global const float *comb,
                                     __global const float *combf, __global const int *sel,
                                     __global const float *gsingle, const uint ncam)
{
    if (round_ == 0u) return est;
    const int c = lr_choice(fsel, combf, sel, gsingle, ncam);
    return c < 0 ? comb : px + (size_t)c * NDOF;
}

/* row i of a round (reference.trk_limb_candidates): 0 the base, 1 + c candidate c = l k + j of limb l */
inline void lr_row(float *out, const uint i, __global const float *base, const uint k, const uint nu,
                   const float spread, __constant const float *lower, __constant const float *upper,
                   const uint2 key, const uint frame, const uint round_, const uint stream)
{
    for (int d = 0; d < NDOF; ++d) out[d] = base[d];
    if (i == 0u) return;
    const uint c = i - 1u, li = c / k, j = c % k;
    const int d0 = lr_first(li);
    if (j < nu) {
        const float4 u = philox_uniform4(key, trk_ctr(0u, c, frame, round_, stream));
        for (int w = 0; w < LIMB_DOF; ++w) {
            const float lo = lower[d0 + w], hi = upper[d0 + w];
            out[d0 + w] = lo + (hi - lo) * pick4(u, w);
        }
    } else {
        const float4 g = philox_normal4(key, trk_ctr(1u, c, frame, round_, stream));
        for (int w = 0; w < LIMB_DOF; ++w)
            out[d0 + w] = clamp(base[d0 + w] + spread * pick4(g, w), lower[d0 + w], upper[d0 + w]);
    }
}

/* The whole work-group: each limb's first best candidate by lr_gain over row 0 of the round's rows' per-camera
 * fitness f (argmax, the lower index among equals) into l_bg / l_bj; then item 0 writes sel = (number of gaining
 * limbs, the row of the one that gains most or 0), gsingle = its gain (-inf when none) and fsel = (f of row 0,
 * f of that row) (reference.trk_limb_select) */
inline void lr_select(__global const float *f, const uint k, const uint ncam, __global int *sel,
                      __global float *gsingle, __global float *fsel, __local float *l_g, __local uint *l_j,
                      __local float *l_bg, __local uint *l_bj)
{
    const uint l = get_local_id(0);
    for (uint li = 0; li < LR_NLIMB; ++li) {
        float bg = -INFINITY;
        uint bj = l;
        for (uint j = l; j < k; j += LR_WG) {
            const float g = lr_gain(f, f + (size_t)(1u + li * k + j) * ncam, ncam);
            if (g > bg) { bg = g; bj = j; }
        }
        l_g[l] = bg;
        l_j[l] = bj;
#define LR_ARGMAX_STEP(a, b)                                                                        \
        if (l_g[b] > l_g[a] || (l_g[b] == l_g[a] && l_j[b] < l_j[a])) { l_g[a] = l_g[b]; l_j[a] = l_j[b]; }
        CLPFPSO_WG_REDUCE(l, LR_WG, LR_ARGMAX_STEP);
#undef LR_ARGMAX_STEP
        if (l == 0u) { l_bg[li] = l_g[0]; l_bj[li] = l_j[0]; }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
    if (l == 0u) {
        int ng = 0, single = 0;
        float gt = -INFINITY;
        for (uint li = 0; li < LR_NLIMB; ++li) {
            if (l_bg[li] > 0.0f) {
                ++ng;
                if (l_bg[li] > gt) { gt = l_bg[li]; single = (int)(1u + li * k + l_bj[li]); }
            }
        }
        sel[0] = ng;
        sel[1] = single;
        gsingle[0] = gt;
        for (uint q = 0; q < ncam; ++q) {
            fsel[q] = f[q];
            fsel[ncam + q] = f[(size_t)single * ncam + q];
        }
    }
}

/* the combination: row 0 of x with every gaining limb's best DOFs (after lr_select) */
inline void lr_comb(float *out, __global const float *x, const uint k, __local const float *l_bg,
                    __local const uint *l_bj)
{
    for (int d = 0; d < NDOF; ++d) out[d] = x[d];
    for (uint li = 0; li < LR_NLIMB; ++li) {
        if (!(l_bg[li] > 0.0f)) continue;
        const int d0 = lr_first(li);
        for (int w = 0; w < LIMB_DOF; ++w) out[d0 + w] = x[(size_t)(1u + li * k + l_bj[li]) * NDOF + d0 + w];
    }
}

/* ----- the launches of a frame (clpfpso.trackers.refine.DeviceLimbRefiner) ----------------------------------- */

/* Rows 0 .. 4 k of a round into x (one work-item per row, or per (row, camera): fused.cl's FUSED_PER_CAMERA),
 * each projected into the fitness records rec as fused.cl does (the raster that follows scores them). ``combf``:
 * the combination's per-camera fitness (the fused raster's per-camera output of the one-row launch). */
__kernel void limb_candidates_project(__global float *x, __global const float *px, __global const float *fsel,
                                      __global const float *comb, __global const float *combf,
                                      __global const int *sel, __global const float *gsingle,
                                      __global const float *est, __constant const float *lower,
                                      __constant const float *upper, const uint key_lo, const uint key_hi,
                                      __global const uint *framep, const uint round_, const uint stream,
                                      const uint k, const uint nu, const float spread, const uint n,
                                      __constant const float *body, __constant const float *cams, const uint ncam,
                                      __global float *rec)
{
    uint p, c;
    if (!fused_item(n, ncam, &p, &c)) return;
    BATCH_SHIFT(x, n * NDOF); BATCH_SHIFT(px, n * NDOF); BATCH_SHIFT(fsel, 2 * ncam); BATCH_SHIFT(comb, NDOF);
    BATCH_SHIFT(combf, ncam); BATCH_SHIFT(sel, 2); BATCH_SHIFT(gsingle, 1); BATCH_SHIFT(est, NDOF + 3);
    BATCH_SHIFT(framep, BATCH_FRAME_WORDS); BATCH_SHIFT(rec, n * ncam * FIT_REC_FLOATS);
    BATCH_SHIFT(body, BODY_PACKED_SIZE); BATCH_SHIFT(cams, ncam * FIT_CAMERA_FLOATS);
    __global const float *base = lr_base(round_, est, px, fsel, comb, combf, sel, gsingle, ncam);
    float xn[NDOF];
    lr_row(xn, p, base, k, nu, spread, lower, upper, BATCH_KEY(key_lo, key_hi, framep), framep[0], round_, stream);
    if (c == 0) {
        for (int d = 0; d < NDOF; ++d) x[(size_t)p * NDOF + d] = xn[d];
    }
    fused_project(xn, p, c, body, cams, ncam, rec);
}

/* One work-group: lr_select over the round's rows (x, their per-camera fitness f), then the combination into
 * comb and projected into the records of particle 0 (the one-row raster that follows scores it). */
__kernel __attribute__((reqd_work_group_size(LR_WG, 1, 1)))
void limb_select_project(__global const float *x, __global const float *f, const uint k, const uint n,
                         __global float *comb, __global int *sel, __global float *gsingle, __global float *fsel,
                         __constant const float *body, __constant const float *cams, const uint ncam,
                         __global float *rec)
{
    __local float l_g[LR_WG];
    __local uint l_j[LR_WG];
    __local float l_bg[LR_NLIMB];
    __local uint l_bj[LR_NLIMB];
    BATCH_SHIFT(x, n * NDOF); BATCH_SHIFT(f, n * ncam); BATCH_SHIFT(comb, NDOF); BATCH_SHIFT(sel, 2);
    BATCH_SHIFT(gsingle, 1); BATCH_SHIFT(fsel, 2 * ncam); BATCH_SHIFT(body, BODY_PACKED_SIZE);
    BATCH_SHIFT(cams, ncam * FIT_CAMERA_FLOATS); BATCH_SHIFT(rec, ncam * FIT_REC_FLOATS);
    lr_select(f, k, ncam, sel, gsingle, fsel, l_g, l_j, l_bg, l_bj);
    const uint l = get_local_id(0);
    float xc[NDOF];
    lr_comb(xc, x, k, l_bg, l_bj);
    if (l == 0u) {
        for (int d = 0; d < NDOF; ++d) comb[d] = xc[d];
    }
#if FUSED_PER_CAMERA
    for (uint c = l; c < ncam; c += LR_WG) fused_project(xc, 0u, c, body, cams, ncam, rec);
#else
    if (l == 0u) fused_project(xc, 0u, 0u, body, cams, ncam, rec);
#endif
}

/* One work-group after the last round: its outcome (lr_choice) is the best pose, its fitness
 * f = fit_combine of its per-camera fitness (camw, scale: the evaluator's camera weights and 1 / mean_over).
 * Adopted when the estimate record est is finite, the pose differs from it and f < est[NDOF] - margin: written
 * to est (pose, fitness) and to the first ``rows`` rows of p_best (``npart`` rows a sequence); with
 * LR_SHARE_LIMBS the other rows take its changed limb DOFs (PF-PSO's next prediction starts from every p_best)
 * (reference.trk_limb_finish, trk_limb_share).  out = (adopted 0/1, the estimate's fitness before, f). */
__kernel __attribute__((reqd_work_group_size(LR_WG, 1, 1)))
void limb_finish(__global const float *px, __global const float *fsel, __global const float *comb,
                 __global const float *combf, __global const int *sel, __global const float *gsingle,
                 const uint nrows, __global float *est, __global float *pbest, __global float *pbest_f,
                 const uint rows, const uint npart, __global const float *camw, const float scale,
                 const float margin, const uint ncam, __global float *out)
{
    __local int l_adopt;
    __local float l_f;
#if LR_SHARE_LIMBS
    __local int l_changed[NDOF];    /* the DOFs in which the adopted pose differs from the estimate */
#endif
    BATCH_SHIFT(px, nrows * NDOF); BATCH_SHIFT(fsel, 2 * ncam); BATCH_SHIFT(comb, NDOF); BATCH_SHIFT(combf, ncam);
    BATCH_SHIFT(sel, 2); BATCH_SHIFT(gsingle, 1); BATCH_SHIFT(est, NDOF + 3); BATCH_SHIFT(pbest, npart * NDOF);
    BATCH_SHIFT(pbest_f, npart); BATCH_SHIFT(out, 4);
    const uint l = get_local_id(0);
    const int c = lr_choice(fsel, combf, sel, gsingle, ncam);
    __global const float *best = c < 0 ? comb : px + (size_t)c * NDOF;
    __global const float *bf = c < 0 ? combf : (c == 0 ? fsel : fsel + ncam);
    if (l == 0u) {
        int finite = 1, same = 1;
        for (int d = 0; d < NDOF; ++d) {
            const int changed = best[d] != est[d];
            finite = finite && isfinite(est[d]);
            same = same && !changed;
#if LR_SHARE_LIMBS
            l_changed[d] = changed;
#endif
        }
        float f = 0.0f;
        for (uint q = 0; q < ncam; ++q) f += camw[q] * bf[q];
        f *= scale;
        const float f0 = est[NDOF];
        const int adopt = finite && !same && f < f0 - margin;
        l_adopt = adopt;
        l_f = f;
        out[0] = adopt ? 1.0f : 0.0f;
        out[1] = f0;
        out[2] = f;
    }
    barrier(CLK_LOCAL_MEM_FENCE);   /* est is read above by item 0 only, written below */
    if (!l_adopt) return;           /* the same for every item */
    for (uint e = l; e < rows * NDOF; e += LR_WG) pbest[e] = best[e % NDOF];
    for (uint r = l; r < rows; r += LR_WG) pbest_f[r] = l_f;
#if LR_SHARE_LIMBS
    /* the other rows take the changed limbs, their trunk kept (reference.trk_limb_share) */
    for (uint e = rows * NDOF + l; e < npart * NDOF; e += LR_WG)
        if (e % NDOF >= LARM0 && l_changed[e % NDOF]) pbest[e] = best[e % NDOF];
#endif
    for (uint d = l; d < NDOF; d += LR_WG) est[d] = best[d];
    if (l == 0u) est[NDOF] = l_f;
}

/* ----- the same steps without the projection (tests/test_refine.py compares them with their twins) --------- */
__kernel void limb_candidates(__global float *x, __global const float *px, __global const float *fsel,
                              __global const float *comb, __global const float *combf, __global const int *sel,
                              __global const float *gsingle, __global const float *est,
                              __constant const float *lower, __constant const float *upper, const uint key_lo,
                              const uint key_hi, __global const uint *framep, const uint round_,
                              const uint stream, const uint k, const uint nu, const float spread,
                              const uint ncam)
{
    const uint i = get_global_id(0);
    if (i > LR_NLIMB * k) return;
    __global const float *base = lr_base(round_, est, px, fsel, comb, combf, sel, gsingle, ncam);
    float xn[NDOF];
    lr_row(xn, i, base, k, nu, spread, lower, upper, (uint2)(key_lo, key_hi), framep[0], round_, stream);
    for (int d = 0; d < NDOF; ++d) x[(size_t)i * NDOF + d] = xn[d];
}

__kernel __attribute__((reqd_work_group_size(LR_WG, 1, 1)))
void limb_select(__global const float *x, __global const float *f, const uint k, const uint ncam,
                 __global float *comb, __global int *sel, __global float *gsingle, __global float *fsel)
{
    __local float l_g[LR_WG];
    __local uint l_j[LR_WG];
    __local float l_bg[LR_NLIMB];
    __local uint l_bj[LR_NLIMB];
    lr_select(f, k, ncam, sel, gsingle, fsel, l_g, l_j, l_bg, l_bj);
    float xc[NDOF];
    lr_comb(xc, x, k, l_bg, l_bj);
    if (get_local_id(0) == 0u) {
        for (int d = 0; d < NDOF; ++d) comb[d] = xc[d];
    }
}

#endif

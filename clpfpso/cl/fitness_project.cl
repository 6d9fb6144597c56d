// clpfpso-requires: kinematics.cl project.cl
/* fitness_project.cl -- projection stage of the fitness: per particle the 11 truncated cones -> per camera the
 * 11 image trapezoids, sorted front to back, with their column ranges and the model's bounding-box columns.
 *
 * Program: list kinematics.cl and project.cl before this file (it calls body_forward and camera_project).
 *
 * Geometry (paper sec. 3): cone s has base centre A, top centre B, radii r1 (at A) and r2 (at B).  With the
 * camera centre C, n = normalize(AB x AC) is normal to the plane through A, B and C; the trapezoid
 *     P0 = A + r1 n,  P1 = A - r1 n,  P2 = B - r2 n,  P3 = B + r2 n
 * (corners in this cyclic order) is projected with the camera model (the 4 corners at once, camera_project4:
 * camera_project's bits on PoCL) and drawn as its two
 * triangles (P0 P1 P2) and (P0 P2 P3); raster.cl fills the pair as one convex quad.  When AB is (nearly)
 * parallel to AC (the cone points at the camera, |AB x AC| <= 1e-6 |AB| |AC|) n is taken perpendicular to AC
 * instead, along AC x e with e the world axis least aligned with AC; the trapezoid then degenerates to a
 * sliver, a limitation of the trapezoid model itself.
 *
 * Dropping: a trapezoid with any corner that the camera cannot image (project.cl returns 0: at or behind the
 * near plane, outside the lens model's one-to-one field, or non-finite -- e.g. a non-finite state) is dropped
 * whole, and so is one whose corners' bounding box holds no pixel centre of the image.  Dropped trapezoids
 * never draw; everything written stays finite.
 *
 * Skirt panel (slot FIT_NSEG = 11, clpfpso/body.py "Skirt panel"): with the body's hem h = body[BODY_HEM] > 0
 * the quad P0 = left hip, P1 = right hip, P2 = the right leg's hem point, P3 = the left leg's (h <= 1: hip +
 * h (knee - hip); h > 1: knee + (h - 1) (ankle - knee)), projected corner by corner and put in a convex cyclic
 * order (fit_convex_quad: legs that cross in the image would give a self-intersecting quad, which the
 * half-plane raster cannot draw); its depth is the camera z of the four points' mean.  With h = 0 the slot
 * is empty: not drawable, not dropped, corners 0.
 * Skirt cone (clpfpso/body.py "Skirt cone"): with h > 0 and the hem radius R = body[BODY_FLARE] > 0 the slot
 * holds a truncated cone that hangs from the hips instead, drawn as the segments are (fit_cone_corners): top
 * centre c0 = the hips' midpoint, top radius half the hips' distance + the thighs' mean r1, axis u = the
 * pelvis's down axis plus the thighs' mean unit direction, normalised (the pelvis's alone when that sum is
 * near zero), length L = h times the thighs' mean length (h <= 1) or the thighs' plus (h - 1) times the
 * shanks' (h > 1).  Spreading the legs does not widen it, as it widens the panel: a garment's outline no
 * longer pays legs to splay into it.
 *
 * Depth: the camera z of the trapezoid's centre (A + B) / 2, used only for the front-to-back order (ties keep
 * segment order).
 *
 * Column range of a drawable trapezoid: the image columns x in [0, W-1] with min u <= x <= max u (pixel
 * centres at integer coordinates, camera.py's convention), i.e. x0 = max(ceil(min u), 0),
 * x1 = min(floor(max u), W - 1): the constrained rasterisation area of the paper.
 *
 * Record per (particle, camera), FIT_REC_FLOATS floats (whole numbers stored exactly as float):
 *   [0] nvalid (drawable trapezoids, stored first), [1] bx0, [2] bx1 (model bounding-box columns: min x0 and
 *   max x1 over the drawable ones; 0 and -1 when there is none), [3] ndropped (trapezoids dropped for a
 *   corner the camera cannot image), [4] by0, [5] by1 (bounding-box rows, the same way from the corners'
 *   rows clipped to the image), [6], [7] 0 (padding: trapezoids start 16-byte aligned)
 *   then FIT_NTRAP (the FIT_NSEG cones and the skirt panel) trapezoids of FIT_TRAP_FLOATS: u0 v0 u1 v1 u2 v2
 *   u3 v3, x0, x1, depth, segment index (11: the panel),
 *   drawable ones sorted by depth ascending, then the others in segment order with x0 = 0, x1 = -1 (their
 *   corners may be the finite sentinel CLPFPSO_UV_INVALID and their depth 0 when not finite).
 *
 * Functions for fusing into other kernels
 *   void fit_project_camera(const float3 *A, const float3 *B, __constant const float *body,
 *                           __constant const float *cam, __global float *rec)
 *   void project_particle(const float *x, __constant const float *body, __constant const float *cams,
 *                         uint ncam, __global float *out)   out = the ncam records of this particle
 * Kernels (same arguments, same records)
 *   fitness_project(states (n, 26), n, body, cams (ncam, 32), ncam, rec (n * ncam, FIT_REC_FLOATS)):
 *   one work-item per (particle, camera) (the kinematics is recomputed per camera: more parallel work, for
 *   GPUs);  fitness_project_particles: one work-item per particle (kinematics once, for CPUs).
 */
#ifndef CLPFPSO_FITNESS_PROJECT_CL
#define CLPFPSO_FITNESS_PROJECT_CL

#ifndef FIT_IMG_W
#define FIT_IMG_W 480
#endif
#ifndef FIT_IMG_H
#define FIT_IMG_H 270
#endif
/* record layout: the same defaults as raster.cl and clpfpso/fitness.py */
#ifndef FIT_NSEG
#define FIT_NSEG 11
#endif
#ifndef FIT_NTRAP
#define FIT_NTRAP (FIT_NSEG + 1)
#endif
#ifndef FIT_HDR_FLOATS
#define FIT_HDR_FLOATS 8
#endif
#ifndef FIT_TRAP_FLOATS
#define FIT_TRAP_FLOATS 12
#endif
#ifndef FIT_REC_FLOATS
#define FIT_REC_FLOATS (FIT_HDR_FLOATS + FIT_NTRAP * FIT_TRAP_FLOATS)
#endif
#ifndef NDOF
#define NDOF 26
#endif
#define FIT_NDOF NDOF
#ifndef CAMERA_FLOATS
#define CAMERA_FLOATS 32
#endif
#define FIT_CAMERA_FLOATS CAMERA_FLOATS
#if NDOF != 26 || CAMERA_FLOATS != 32
#error "fitness_project.cl is written for 26 DOFs and 32-float camera blocks (clpfpso/layout.py disagrees)"
#endif
#if FIT_NSEG != 11 || FIT_NTRAP != 12 || FIT_HDR_FLOATS != 8 || FIT_TRAP_FLOATS != 12
#error "fitness_project.cl is written for 11 segments + 1 panel, 8 header, 12 trapezoid floats (clpfpso/layout.py disagrees)"
#endif
#if FIT_REC_FLOATS != FIT_HDR_FLOATS + FIT_NTRAP * FIT_TRAP_FLOATS
#error "FIT_REC_FLOATS must be FIT_HDR_FLOATS + FIT_NTRAP * FIT_TRAP_FLOATS"
#endif

/* twice the signed area of the triangle a b c (> 0: a left turn in image coordinates) */
inline float fit_turn(float2 a, float2 b, float2 c)
{
    return (b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x);
}

/* 1 when the cyclic quad q turns the same way at all four corners (a zero turn counts as either) */
inline int fit_is_convex(const float2 *q)
{
    const float t0 = fit_turn(q[0], q[1], q[2]), t1 = fit_turn(q[1], q[2], q[3]);
    const float t2 = fit_turn(q[2], q[3], q[0]), t3 = fit_turn(q[3], q[0], q[1]);
    return (t0 >= 0.0f && t1 >= 0.0f && t2 >= 0.0f && t3 >= 0.0f)
        || (t0 <= 0.0f && t1 <= 0.0f && t2 <= 0.0f && t3 <= 0.0f);
}

/* Four points in a convex cyclic order (reference.fitness_convex_quad is the twin): the first of the orders
 * 0123, 0132, 0213 that is convex; when none is, one point lies inside the triangle of the other three and is
 * dropped (the quad becomes that triangle, its last corner repeated: a zero-length edge bounds nothing). */
void fit_convex_quad(float2 *q)
{
    const float2 p0 = q[0], p1 = q[1], p2 = q[2], p3 = q[3];
    if (fit_is_convex(q)) return;
    q[2] = p3; q[3] = p2;
    if (fit_is_convex(q)) return;
    q[1] = p2; q[2] = p1; q[3] = p3;
    if (fit_is_convex(q)) return;
    const float2 p[4] = {p0, p1, p2, p3};
    for (int k = 0; k < 4; ++k) {
        const float2 a = p[(k + 1) & 3], b = p[(k + 2) & 3], c = p[(k + 3) & 3];
        const float ta = fit_turn(a, b, p[k]), tb = fit_turn(b, c, p[k]), tc = fit_turn(c, a, p[k]);
        if ((ta >= 0.0f && tb >= 0.0f && tc >= 0.0f) || (ta <= 0.0f && tb <= 0.0f && tc <= 0.0f)) {
            q[0] = a; q[1] = b; q[2] = c; q[3] = c;
            return;
        }
    }
    q[0] = p0; q[1] = p1; q[2] = p2; q[3] = p3;  /* not reached for finite points */
}

/* the world corners of a cone a -> b with radii r1, r2 as camera centre c sees it: a + r1 n, a - r1 n,
 * b - r2 n, b + r2 n with n = normalize((b - a) x (c - a)), or, for a cone pointing at the camera, n along
 * (c - a) x the world axis least aligned with c - a */
inline void fit_cone_corners(float3 a, float3 b, float r1, float r2, float3 c, float3 *w)
{
    const float3 ab = b - a, ac = c - a;
    float3 nn = cross(ab, ac);
    if (!(dot(nn, nn) > 1e-12f * dot(ab, ab) * dot(ac, ac))) {
        const float3 m = fabs(ac);
        const float3 e = (m.x <= m.y && m.x <= m.z) ? (float3)(1.0f, 0.0f, 0.0f)
                       : ((m.y <= m.z) ? (float3)(0.0f, 1.0f, 0.0f) : (float3)(0.0f, 0.0f, 1.0f));
        nn = cross(ac, e);
    }
    const float3 n = nn * rsqrt(dot(nn, nn));  /* non-finite only for non-finite input: then dropped */
    w[0] = a + r1 * n; w[1] = a - r1 * n; w[2] = b - r2 * n; w[3] = b + r2 * n;
}

/* the skirt cone's axis ends and top radius (header comment, "Skirt cone") from the segment endpoints */
inline void fit_skirt_cone(const float3 *A, const float3 *B, __constant const float *body, float h,
                           float3 *c0, float3 *c1, float *rtop)
{
    const float3 hip_l = A[7], hip_r = A[9];
    const float lt = 0.5f * (length(B[7] - A[7]) + length(B[9] - A[9]));
    const float ls = 0.5f * (length(B[8] - A[8]) + length(B[10] - A[10]));
    const float L = (h <= 1.0f) ? h * lt : lt + (h - 1.0f) * ls;
    const float3 down = normalize(A[0] - B[0]);
    const float3 v = down + 0.5f * (normalize(B[7] - A[7]) + normalize(B[9] - A[9]));
    const float3 u = (dot(v, v) > 1e-6f) ? normalize(v) : down;  /* thighs straight up (a handstand): the pelvis's */
    *c0 = 0.5f * (hip_l + hip_r);
    *c1 = *c0 + L * u;
    *rtop = 0.5f * length(hip_r - hip_l) + 0.5f * (body[BODY_R1(7)] + body[BODY_R1(9)]);
}

/* the skirt panel's hem point on a leg: hip + h (knee - hip) for h <= 1, else knee + (h - 1) (ankle - knee) */
inline float3 fit_hem_point(float3 hip, float3 knee, float3 ankle, float h)
{
    return (h <= 1.0f) ? hip + h * (knee - hip) : knee + (h - 1.0f) * (ankle - knee);
}

/* (int)ceil(f) and (int)floor(f) for |f| < 2^31 without the library calls (PoCL does not inline ceil/floor):
 * the truncation toward zero, moved by one where it lies on the wrong side of f */
inline int fit_ceil_int(float f) { const int t = (int)f; return t + ((float)t < f); }
inline int fit_floor_int(float f) { const int t = (int)f; return t - ((float)t > f); }

/* column and row range of trapezoid q in a cw x ch image (x0 > x1 when it holds no pixel centre) */
inline void fit_trap_range(const float2 *q, int cw, int ch, int *x0, int *x1, int *y0, int *y1)
{
    const float umin = fmin(fmin(q[0].x, q[1].x), fmin(q[2].x, q[3].x));
    const float umax = fmax(fmax(q[0].x, q[1].x), fmax(q[2].x, q[3].x));
    const float vmin = fmin(fmin(q[0].y, q[1].y), fmin(q[2].y, q[3].y));
    const float vmax = fmax(fmax(q[0].y, q[1].y), fmax(q[2].y, q[3].y));
    /* clamp in float before converting (valid pixels can be far outside the image) */
    *x0 = max(fit_ceil_int(clamp(umin, -1.0f, (float)cw)), 0);
    *x1 = min(fit_floor_int(clamp(umax, -1.0f, (float)cw)), cw - 1);
    *y0 = max(fit_ceil_int(clamp(vmin, -1.0f, (float)ch)), 0);
    *y1 = min(fit_floor_int(clamp(vmax, -1.0f, (float)ch)), ch - 1);
    if (*x0 > *x1 || *y0 > *y1) { *x0 = 0; *x1 = -1; *y0 = 0; *y1 = -1; }
}

void fit_project_camera(const float3 *A, const float3 *B, __constant const float *body,
                        __constant const float *cam, __global float *rec)
{
    const clpfpso_camera k = camera_load_constant(cam);
    /* this camera's own image size (a rig may mix sizes): at the canvas' top left, never past it */
    const int cw = clamp((int)k.width, 1, FIT_IMG_W), ch = clamp((int)k.height, 1, FIT_IMG_H);
    float2 q[FIT_NTRAP][4];
    float key[FIT_NTRAP], depth[FIT_NTRAP];
    int cx0[FIT_NTRAP], cx1[FIT_NTRAP], cy0[FIT_NTRAP], cy1[FIT_NTRAP];
    int ndropped = 0;

    for (int s = 0; s < FIT_NSEG; ++s) {
        const float3 a = A[s], b = B[s];
        const float r1 = body[BODY_R1(s)], r2 = body[BODY_R2(s)];  /* kinematics.cl's packed layout */
        float3 w[4];  /* the corners P0..P3 in the world */
        fit_cone_corners(a, b, r1, r2, k.center, w);
        const int ok = all(camera_project4(&k, (float4)(w[0].x, w[1].x, w[2].x, w[3].x),
                                           (float4)(w[0].y, w[1].y, w[2].y, w[3].y),
                                           (float4)(w[0].z, w[1].z, w[2].z, w[3].z), q[s]));
        const float3 mid = 0.5f * (a + b);
        float d = dot(k.r2, mid) + k.t.z;
        depth[s] = isfinite(d) ? d : 0.0f;
        int x0 = 0, x1 = -1, y0 = 0, y1 = -1;
        if (ok)
            fit_trap_range(q[s], cw, ch, &x0, &x1, &y0, &y1);
        else
            ++ndropped;
        cx0[s] = x0;
        cx1[s] = x1;
        cy0[s] = y0;
        cy1[s] = y1;
        key[s] = (x0 <= x1) ? depth[s] : INFINITY;
    }
    {   /* the skirt panel (header comment) */
        const int s = FIT_NSEG;
        const float h = body[BODY_HEM];
        int x0 = 0, x1 = -1, y0 = 0, y1 = -1;
        for (int j = 0; j < 4; ++j) q[s][j] = (float2)(0.0f, 0.0f);
        depth[s] = 0.0f;
        if (h > 0.0f) {
            float3 w[4];
            const float flare = body[BODY_FLARE];
            if (flare > 0.0f) {  /* the skirt cone */
                float3 c0, c1;
                float rtop;
                fit_skirt_cone(A, B, body, h, &c0, &c1, &rtop);
                fit_cone_corners(c0, c1, rtop, flare, k.center, w);
            } else {  /* the flat panel: the thighs' bases (segments luleg, ruleg) and the hem points */
                w[0] = A[7]; w[1] = A[9];
                w[2] = fit_hem_point(A[9], B[9], B[10], h); w[3] = fit_hem_point(A[7], B[7], B[8], h);
            }
            const int ok = all(camera_project4(&k, (float4)(w[0].x, w[1].x, w[2].x, w[3].x),
                                               (float4)(w[0].y, w[1].y, w[2].y, w[3].y),
                                               (float4)(w[0].z, w[1].z, w[2].z, w[3].z), q[s]));
            const float d = dot(k.r2, 0.25f * (w[0] + w[1] + w[2] + w[3])) + k.t.z;
            depth[s] = isfinite(d) ? d : 0.0f;
            if (ok) {
                fit_convex_quad(q[s]);
                fit_trap_range(q[s], cw, ch, &x0, &x1, &y0, &y1);
            } else {
                ++ndropped;
            }
        }
        cx0[s] = x0;
        cx1[s] = x1;
        cy0[s] = y0;
        cy1[s] = y1;
        key[s] = (x0 <= x1) ? depth[s] : INFINITY;
    }

    int nvalid = 0, bx0 = FIT_IMG_W, bx1 = -1, by0 = FIT_IMG_H, by1 = -1;
    for (int s = 0; s < FIT_NTRAP; ++s) {
        /* rank = number of trapezoids that come before s: smaller key, or equal key and lower index */
        int rank = 0;
        for (int t = 0; t < FIT_NTRAP; ++t)
            rank += (key[t] < key[s]) || (key[t] == key[s] && t < s);
        __global float *o = rec + FIT_HDR_FLOATS + rank * FIT_TRAP_FLOATS;
        for (int j = 0; j < 4; ++j) {
            o[2 * j] = q[s][j].x;
            o[2 * j + 1] = q[s][j].y;
        }
        o[8] = (float)cx0[s];
        o[9] = (float)cx1[s];
        o[10] = depth[s];
        o[11] = (float)s;
        if (cx0[s] <= cx1[s]) {
            ++nvalid;
            bx0 = min(bx0, cx0[s]);
            bx1 = max(bx1, cx1[s]);
            by0 = min(by0, cy0[s]);
            by1 = max(by1, cy1[s]);
        }
    }
    if (nvalid == 0) { bx0 = 0; by0 = 0; }
    rec[0] = (float)nvalid;
    rec[1] = (float)bx0;
    rec[2] = (float)bx1;
    rec[3] = (float)ndropped;
    rec[4] = (float)by0;
    rec[5] = (float)by1;
    rec[6] = (float)cw;  /* the raster clips and finds the image border by these */
    rec[7] = (float)ch;
}

void project_particle(const float *x, __constant const float *body, __constant const float *cams, uint ncam,
                      __global float *out)
{
    float3 A[FIT_NSEG], B[FIT_NSEG];
    body_forward(x, body, A, B);
    for (uint c = 0; c < ncam; ++c)
        fit_project_camera(A, B, body, cams + c * FIT_CAMERA_FLOATS, out + (size_t)c * FIT_REC_FLOATS);
}

__kernel void fitness_project(__global const float *states, const uint n, __constant const float *body,
                              __constant const float *cams, const uint ncam, __global float *rec)
{
    const uint gid = get_global_id(0);
    if (gid >= n * ncam) return;
    const uint p = gid / ncam, c = gid % ncam;
    float x[FIT_NDOF];
    for (int i = 0; i < FIT_NDOF; ++i) x[i] = states[(size_t)p * FIT_NDOF + i];
    float3 A[FIT_NSEG], B[FIT_NSEG];
    body_forward(x, body, A, B);
    fit_project_camera(A, B, body, cams + c * FIT_CAMERA_FLOATS, rec + (size_t)gid * FIT_REC_FLOATS);
}

/* The same records with one work-item per particle (kinematics once for all cameras: less work, less
 * parallelism; the better choice on CPUs). */
__kernel void fitness_project_particles(__global const float *states, const uint n, __constant const float *body,
                                        __constant const float *cams, const uint ncam, __global float *rec)
{
    const uint p = get_global_id(0);
    if (p >= n) return;
    float x[FIT_NDOF];
    for (int i = 0; i < FIT_NDOF; ++i) x[i] = states[(size_t)p * FIT_NDOF + i];
    project_particle(x, body, cams, ncam, rec + (size_t)p * ncam * FIT_REC_FLOATS);
}

#endif /* CLPFPSO_FITNESS_PROJECT_CL */

// project.cl: device twin of clpfpso.camera.Camera.project (OpenCV and Tsai models), float32.
//
// The camera is the CLPFPSO_CAMERA_FLOATS (32) float block written by Camera.packed(); its layout is in the
// docstring of clpfpso/camera.py (model id, width, height, R row-major, t, near plane, intrinsics, r2_max,
// center, focal lengths in pixels).  Validity is the host's: finite camera coordinates, z_cam > near plane,
// r^2 <= r2_max (the one-to-one field of the lens model), finite pixels.  An invalid point gets uv =
// (CLPFPSO_UV_INVALID, CLPFPSO_UV_INVALID), a finite number far outside every image, and the return value 0,
// so nothing non-finite ever leaves these functions.  (Build without -cl-finite-math-only /
// -cl-fast-relaxed-math if inputs may hold NaN/inf: those options let the compiler drop isfinite().)
//
// Fusing: list this file before a kernel file in one program.  Kernels that project many points with one
// camera should load it once (camera_load_constant / camera_load_global) and call camera_project; the
// plain project_point(cam, X, &uv) wrapper loads on every call.
#ifndef CLPFPSO_PROJECT_CL
#define CLPFPSO_PROJECT_CL

// Newton steps of the Tsai undistorted -> distorted inversion; must equal camera.TSAI_NEWTON_ITERS.
#ifndef CLPFPSO_TSAI_NEWTON_ITERS
#define CLPFPSO_TSAI_NEWTON_ITERS 6
#endif

#define CLPFPSO_CAMERA_FLOATS 32
#ifndef CAMERA_FLOATS
#define CAMERA_FLOATS CLPFPSO_CAMERA_FLOATS
#endif
#if CAMERA_FLOATS != CLPFPSO_CAMERA_FLOATS
#error "project.cl reads a 32-float camera block, CAMERA_FLOATS (clpfpso/layout.py) disagrees"
#endif
#define CLPFPSO_UV_INVALID (-1.0e6f)
#define CLPFPSO_MODEL_OPENCV 0
#define CLPFPSO_MODEL_TSAI 1

// slots of the packed block (camera.py SLOT_*)
#define CAM_SLOT_MODEL 0
#define CAM_SLOT_WIDTH 1
#define CAM_SLOT_HEIGHT 2
#define CAM_SLOT_R 3
#define CAM_SLOT_T 12
#define CAM_SLOT_NEAR 15
#define CAM_SLOT_INTR 16
#define CAM_SLOT_R2MAX 26
#define CAM_SLOT_CENTER 27
#define CAM_SLOT_FOCAL 30

typedef struct {
    int model;
    float width, height;
    float3 r0, r1, r2;   // rows of R
    float3 t;
    float near_z;
    float p[10];         // opencv: fx fy cx cy skew k1 k2 p1 p2 k3; tsai: f kappa1 cx cy sx dx dy sx/dx 1/dy 0
    float r2max;
    float3 center;       // world position of the camera (mm)
    float fx, fy;        // effective focal lengths in pixels
} clpfpso_camera;

#define CLPFPSO_CAMERA_LOAD_BODY(c)                                                              \
    clpfpso_camera k;                                                                            \
    k.model = (int)c[CAM_SLOT_MODEL];                                                            \
    k.width = c[CAM_SLOT_WIDTH];                                                                 \
    k.height = c[CAM_SLOT_HEIGHT];                                                               \
    k.r0 = (float3)(c[CAM_SLOT_R + 0], c[CAM_SLOT_R + 1], c[CAM_SLOT_R + 2]);                    \
    k.r1 = (float3)(c[CAM_SLOT_R + 3], c[CAM_SLOT_R + 4], c[CAM_SLOT_R + 5]);                    \
    k.r2 = (float3)(c[CAM_SLOT_R + 6], c[CAM_SLOT_R + 7], c[CAM_SLOT_R + 8]);                    \
    k.t = (float3)(c[CAM_SLOT_T + 0], c[CAM_SLOT_T + 1], c[CAM_SLOT_T + 2]);                     \
    k.near_z = c[CAM_SLOT_NEAR];                                                                 \
    for (int i = 0; i < 10; ++i) k.p[i] = c[CAM_SLOT_INTR + i];                                  \
    k.r2max = c[CAM_SLOT_R2MAX];                                                                 \
    k.center = (float3)(c[CAM_SLOT_CENTER + 0], c[CAM_SLOT_CENTER + 1], c[CAM_SLOT_CENTER + 2]); \
    k.fx = c[CAM_SLOT_FOCAL + 0];                                                                \
    k.fy = c[CAM_SLOT_FOCAL + 1];                                                                \
    return k;

clpfpso_camera camera_load_constant(__constant const float *c) { CLPFPSO_CAMERA_LOAD_BODY(c) }
clpfpso_camera camera_load_global(__global const float *c) { CLPFPSO_CAMERA_LOAD_BODY(c) }

// Camera coordinates R Xw + t (mm).
float3 camera_transform(const clpfpso_camera *k, float3 Xw) {
    return (float3)(dot(k->r0, Xw) + k->t.x, dot(k->r1, Xw) + k->t.y, dot(k->r2, Xw) + k->t.z);
}

// w with s w^3 + w - 1 = 0 (Tsai: xd = w xu for s = kappa1 ru^2); same start and steps as
// camera.tsai_distort_factor.  s < 0: start 1 - s + 3 s^2 below the root of a concave function; s >= 0:
// start min(1, s^(-1/3)) above the root of a convex one, so Newton is monotone and never overshoots.
float tsai_distort_factor(float s) {
    float w = (s < 0.0f) ? (1.0f - s + 3.0f * s * s) : ((s > 1.0f) ? cbrt(1.0f / s) : 1.0f);
    for (int i = 0; i < CLPFPSO_TSAI_NEWTON_ITERS; ++i) {
        float w2 = w * w;
        w -= (s * w2 * w + w - 1.0f) / (3.0f * s * w2 + 1.0f);
    }
    return w;
}

// 1 and the pixel coordinates of world point Xw (mm) if it is valid, else 0 and the finite sentinel.
int camera_project(const clpfpso_camera *k, float3 Xw, float2 *uv) {
    float3 Xc = camera_transform(k, Xw);
    int ok = isfinite(Xc.x) && isfinite(Xc.y) && isfinite(Xc.z) && (Xc.z > k->near_z);
    float zs = ok ? Xc.z : 1.0f;  // keep the arithmetic below finite for rejected points
    float x = ok ? Xc.x / zs : 0.0f;
    float y = ok ? Xc.y / zs : 0.0f;
    float u, v;
    if (k->model == CLPFPSO_MODEL_TSAI) {
        float xu = k->p[0] * x, yu = k->p[0] * y;
        float ru2 = xu * xu + yu * yu;
        ok = ok && (ru2 <= k->r2max);
        float w = tsai_distort_factor(ok ? k->p[1] * ru2 : 0.0f);
        u = k->p[7] * (w * xu) + k->p[2];
        v = k->p[8] * (w * yu) + k->p[3];
    } else {
        float r2 = x * x + y * y;
        ok = ok && (r2 <= k->r2max);
        if (!ok) r2 = 0.0f;
        float k1 = k->p[5], k2 = k->p[6], p1 = k->p[7], p2 = k->p[8], k3 = k->p[9];
        float radial = 1.0f + r2 * (k1 + r2 * (k2 + r2 * k3));
        float xd = x * radial + 2.0f * p1 * x * y + p2 * (r2 + 2.0f * x * x);
        float yd = y * radial + p1 * (r2 + 2.0f * y * y) + 2.0f * p2 * x * y;
        u = k->p[0] * xd + k->p[4] * yd + k->p[2];
        v = k->p[1] * yd + k->p[3];
    }
    ok = ok && isfinite(u) && isfinite(v);
    *uv = ok ? (float2)(u, v) : (float2)(CLPFPSO_UV_INVALID, CLPFPSO_UV_INVALID);
    return ok;
}

// dot(r, (X, Y, Z)) per lane, rounded as PoCL's builtin float3 dot is (no fused multiply-add; other drivers may
// fuse theirs, and then camera_project4 is within an ulp of camera_project there instead of bit-identical)
inline float4 camera_dot4(const float3 r, const float4 X, const float4 Y, const float4 Z) {
#pragma OPENCL FP_CONTRACT OFF
    return r.x * X + r.y * Y + r.z * Z;
}

// camera_project for 4 points at once (their x, y, z in the lanes of X, Y, Z): the same operations lane by lane,
// so the same bits on PoCL (tests/test_project.py), in 4-wide vector arithmetic that a CPU's SIMD units take
// (the fitness projects a trapezoid's 4 corners together: its projection ran ~35 % faster on PoCL 3.1).
// uv[j] = point j's pixel or the sentinel; returns each lane's validity (-1 valid, 0 not; all(): all 4 valid).
int4 camera_project4(const clpfpso_camera *k, const float4 X, const float4 Y, const float4 Z, float2 *uv) {
    const float4 cx = camera_dot4(k->r0, X, Y, Z) + k->t.x;
    const float4 cy = camera_dot4(k->r1, X, Y, Z) + k->t.y;
    const float4 cz = camera_dot4(k->r2, X, Y, Z) + k->t.z;
    int4 ok = isfinite(cx) & isfinite(cy) & isfinite(cz) & (cz > (float4)(k->near_z));
    const float4 zs = select((float4)(1.0f), cz, ok);  // keep the arithmetic below finite for rejected points
    const float4 x = select((float4)(0.0f), cx / zs, ok);
    const float4 y = select((float4)(0.0f), cy / zs, ok);
    float4 u, v;
    if (k->model == CLPFPSO_MODEL_TSAI) {
        const float4 xu = k->p[0] * x, yu = k->p[0] * y;
        const float4 ru2 = xu * xu + yu * yu;
        ok &= (ru2 <= (float4)(k->r2max));
        const float4 s = select((float4)(0.0f), k->p[1] * ru2, ok);
        // one lane at a time: the Newton start's cbrt is a library call whose vector form may round otherwise
        const float4 w = (float4)(tsai_distort_factor(s.x), tsai_distort_factor(s.y), tsai_distort_factor(s.z),
                                  tsai_distort_factor(s.w));
        u = k->p[7] * (w * xu) + k->p[2];
        v = k->p[8] * (w * yu) + k->p[3];
    } else {
        float4 r2 = x * x + y * y;
        ok &= (r2 <= (float4)(k->r2max));
        r2 = select((float4)(0.0f), r2, ok);
        const float k1 = k->p[5], k2 = k->p[6], p1 = k->p[7], p2 = k->p[8], k3 = k->p[9];
        const float4 radial = 1.0f + r2 * (k1 + r2 * (k2 + r2 * k3));
        const float4 xd = x * radial + 2.0f * p1 * x * y + p2 * (r2 + 2.0f * x * x);
        const float4 yd = y * radial + p1 * (r2 + 2.0f * y * y) + 2.0f * p2 * x * y;
        u = k->p[0] * xd + k->p[4] * yd + k->p[2];
        v = k->p[1] * yd + k->p[3];
    }
    ok &= isfinite(u) & isfinite(v);
    const float2 bad = (float2)(CLPFPSO_UV_INVALID, CLPFPSO_UV_INVALID);
    uv[0] = ok.x ? (float2)(u.x, v.x) : bad;
    uv[1] = ok.y ? (float2)(u.y, v.y) : bad;
    uv[2] = ok.z ? (float2)(u.z, v.z) : bad;
    uv[3] = ok.w ? (float2)(u.w, v.w) : bad;
    return ok;
}

int project_point(__constant const float *cam, float3 Xw, float2 *uv) {
    clpfpso_camera k = camera_load_constant(cam);
    return camera_project(&k, Xw, uv);
}

int project_point_global(__global const float *cam, float3 Xw, float2 *uv) {
    clpfpso_camera k = camera_load_global(cam);
    return camera_project(&k, Xw, uv);
}

// Test kernel: pts (n, 3) float32, uv (n, 2), valid (n); one work-item per point.
__kernel void project_points_kernel(__global const float *pts, __constant const float *cam,
                                    __global float *uv, __global int *valid, const uint n) {
    uint i = get_global_id(0);
    if (i >= n) return;
    float3 X = (float3)(pts[3 * i], pts[3 * i + 1], pts[3 * i + 2]);
    float2 q;
    int ok = project_point(cam, X, &q);
    uv[2 * i] = q.x;
    uv[2 * i + 1] = q.y;
    valid[i] = ok;
}

// Test kernel: camera_project4 on pts (n, 3), 4 points per work-item (the last group's missing points are
// (0, 0, 0), not written); the outputs as project_points_kernel's.
__kernel void project_points4_kernel(__global const float *pts, __constant const float *cam,
                                     __global float *uv, __global int *valid, const uint n) {
    const uint i = 4 * get_global_id(0);
    if (i >= n) return;
    float4 X = (float4)(0.0f), Y = (float4)(0.0f), Z = (float4)(0.0f);
    for (uint j = 0; j < 4 && i + j < n; ++j) {
        X[j] = pts[3 * (i + j)];
        Y[j] = pts[3 * (i + j) + 1];
        Z[j] = pts[3 * (i + j) + 2];
    }
    clpfpso_camera k = camera_load_constant(cam);
    float2 q[4];
    const int4 ok = camera_project4(&k, X, Y, Z, q);
    for (uint j = 0; j < 4 && i + j < n; ++j) {
        uv[2 * (i + j)] = q[j].x;
        uv[2 * (i + j) + 1] = q[j].y;
        valid[i + j] = ok[j] != 0;
    }
}

#endif  // CLPFPSO_PROJECT_CL

/* kinematics.cl -- forward kinematics of the 11-cone, 26-DOF body (device twin of clpfpso/body.py).
 *
 * Helper file: programs that draw or score the body list it before their own file and call
 *   void body_forward(const float *x, __constant const float *body, float3 *A, float3 *B)
 * with x = the 26 state values in private memory, body = BodyModel.packed() (40 floats), and A, B private
 * arrays of BODY_N_SEGMENTS: A[s] / B[s] = base / top centre of segment s (mm, world), in the segment order of
 * CONTRIBUTING.md.  The cone radii are body[BODY_R1(s)] and body[BODY_R2(s)].
 * All conventions (frames, rotation order, signs, packed layout) are documented in clpfpso/body.py, whose
 * forward_packed() is the float64 oracle.  A state with any non-finite value gives all-NaN endpoints, so a bad
 * particle is never half drawn (the caller sees NaN in every segment, not a missing limb).
 * Maths: sin/cos/sqrt at full precision (no native_*): the fused projection needs sub-0.1 mm endpoints.
 *
 * Macros read (with defaults):
 *   KINEMATICS_KERNELS (0)  1 also compiles forward_kernel (clpfpso.body.forward_on_device); fused programs
 *                           that only need body_forward leave it at 0 and compile no extra kernel.
 */
#ifndef CLPFPSO_KINEMATICS_CL
#define CLPFPSO_KINEMATICS_CL

#ifndef KINEMATICS_KERNELS
#define KINEMATICS_KERNELS 0
#endif

/* Fixed layout constants (mirrors of clpfpso/body.py; not meant to be overridden). */
#define BODY_N_DOF 26
#define BODY_N_SEGMENTS 11
#define BODY_PACKED_SIZE 40
#define BODY_LIMBS 7          /* body[7..14]: luarm, llarm, ruarm, rlarm, luleg, llleg, ruleg, rlleg lengths */
#define BODY_RADII 16
#define BODY_R1(s) (BODY_RADII + 2 * (s))
#define BODY_R2(s) (BODY_RADII + 2 * (s) + 1)
#define BODY_HEM 38           /* the skirt panel's hem (clpfpso.body PACKED_HEM; 0: no panel) */
#define BODY_FLARE 39         /* the skirt cone's hem radius, mm (clpfpso.body PACKED_FLARE; 0: the flat panel) */
/* clpfpso/layout.py passes its values to every build: they must be the ones this file is written for */
#ifndef NDOF
#define NDOF BODY_N_DOF
#endif
#if NDOF != BODY_N_DOF
#error "kinematics.cl is written for 26 DOFs, NDOF (clpfpso/layout.py) disagrees"
#endif
#ifndef BODY_NSEG
#define BODY_NSEG BODY_N_SEGMENTS
#endif
#if BODY_NSEG != BODY_N_SEGMENTS
#error "kinematics.cl is written for 11 segments, BODY_NSEG (clpfpso/layout.py) disagrees"
#endif
#ifndef BODY_PACKED_FLOATS
#define BODY_PACKED_FLOATS BODY_PACKED_SIZE
#endif
#if BODY_PACKED_FLOATS != BODY_PACKED_SIZE
#error "kinematics.cl reads a 40-float body block, BODY_PACKED_FLOATS (clpfpso/layout.py) disagrees"
#endif

/* 3x3 rotation as three columns: M v = c0 v.x + c1 v.y + c2 v.z. */
typedef struct { float3 c0, c1, c2; } kin_mat3;

float3 kin_apply(kin_mat3 M, float3 v)
{
    return M.c0 * v.x + M.c1 * v.y + M.c2 * v.z;
}

kin_mat3 kin_mul(kin_mat3 P, kin_mat3 Q)
{
    kin_mat3 R;
    R.c0 = kin_apply(P, Q.c0);
    R.c1 = kin_apply(P, Q.c1);
    R.c2 = kin_apply(P, Q.c2);
    return R;
}

/* P Rx(a), P Ry(a), P Rz(a): rotating two columns of P is cheaper than a full product. */
kin_mat3 kin_mul_rx(kin_mat3 P, float a)
{
    float c = cos(a), s = sin(a);
    kin_mat3 R = P;
    R.c1 = P.c1 * c + P.c2 * s;
    R.c2 = P.c2 * c - P.c1 * s;
    return R;
}

kin_mat3 kin_mul_ry(kin_mat3 P, float a)
{
    float c = cos(a), s = sin(a);
    kin_mat3 R = P;
    R.c0 = P.c0 * c - P.c2 * s;
    R.c2 = P.c0 * s + P.c2 * c;
    return R;
}

kin_mat3 kin_mul_rz(kin_mat3 P, float a)
{
    float c = cos(a), s = sin(a);
    kin_mat3 R = P;
    R.c0 = P.c0 * c + P.c1 * s;
    R.c1 = P.c1 * c - P.c0 * s;
    return R;
}

/* sin(t)/t; the Taylor series below 1e-2 avoids 0/0 (its truncation error, t^4/120, is below float eps). */
float kin_sinc(float t)
{
    return fabs(t) < 1e-2f ? 1.0f - t * t * (1.0f / 6.0f) : sin(t) / t;
}

/* Rodrigues: R = I + sinc(t) [w]x + 0.5 sinc(t/2)^2 [w]x^2, t = |w| (half-angle form: no cancellation). */
kin_mat3 kin_rotvec(float3 w)
{
    float t = sqrt(dot(w, w));
    float a = kin_sinc(t);
    float h = kin_sinc(0.5f * t);
    float b = 0.5f * h * h;
    float xx = w.x * w.x, yy = w.y * w.y, zz = w.z * w.z;
    float xy = w.x * w.y, xz = w.x * w.z, yz = w.y * w.z;
    kin_mat3 R;
    R.c0 = (float3)(1.0f - b * (yy + zz), a * w.z + b * xy, -a * w.y + b * xz);
    R.c1 = (float3)(-a * w.z + b * xy, 1.0f - b * (xx + zz), a * w.x + b * yz);
    R.c2 = (float3)(a * w.y + b * xz, -a * w.x + b * yz, 1.0f - b * (xx + yy));
    return R;
}

/* One limb: ball joint at `top` (rotation vector w in the parent frame), hinge `bend_angle` about the upper
 * segment's y axis (elbows pass -flexion: forearm forward; knees +flexion: shank backward). */
void kin_limb(kin_mat3 Rparent, float3 top, float3 w, float bend_angle, float len_upper, float len_lower,
              float3 *A, float3 *B, int s)
{
    kin_mat3 Ru = kin_mul(Rparent, kin_rotvec(w));
    float3 mid = top - len_upper * Ru.c2;
    kin_mat3 Rl = kin_mul_ry(Ru, bend_angle);
    A[s] = top;
    B[s] = mid;
    A[s + 1] = mid;
    B[s + 1] = mid - len_lower * Rl.c2;
}

void body_forward(const float *x, __constant const float *body, float3 *A, float3 *B)
{
    int finite = 1;
    for (int i = 0; i < BODY_N_DOF; ++i)
        finite &= isfinite(x[i]) ? 1 : 0;
    if (!finite) {
        float3 q = (float3)(NAN, NAN, NAN);
        for (int s = 0; s < BODY_N_SEGMENTS; ++s) {
            A[s] = q;
            B[s] = q;
        }
        return;
    }
    const float hh = body[0], pl = body[1], tl = body[2], hl = body[3];
    const float sh = body[4], drop = body[5], fwd = body[6];

    kin_mat3 I;
    I.c0 = (float3)(1.0f, 0.0f, 0.0f);
    I.c1 = (float3)(0.0f, 1.0f, 0.0f);
    I.c2 = (float3)(0.0f, 0.0f, 1.0f);
    /* R_pelvis = Rz(yaw) Ry(pitch) Rx(roll); R_torso = R_pelvis Ry(flex) Rx(lateral) Rz(twist). */
    kin_mat3 Rp = kin_mul_rx(kin_mul_ry(kin_mul_rz(I, x[3]), x[4]), x[5]);
    kin_mat3 Rt = kin_mul_rz(kin_mul_rx(kin_mul_ry(Rp, x[6]), x[7]), x[8]);
    kin_mat3 Rh = kin_mul_ry(Rt, x[9]);

    float3 root = (float3)(x[0], x[1], x[2]);
    float3 waist = root + pl * Rp.c2;
    float3 thorax = waist + tl * Rt.c2;
    A[0] = root;   B[0] = waist;
    A[1] = waist;  B[1] = thorax;
    A[2] = thorax; B[2] = thorax + hl * Rh.c2;

    /* Left limbs: w = (abduction, -flexion, rotation); right limbs: the mirror (-abduction, -flexion, -rotation). */
    kin_limb(Rt, thorax + kin_apply(Rt, (float3)(fwd, sh, -drop)), (float3)(x[10], -x[11], x[12]), -x[13],
             body[BODY_LIMBS + 0], body[BODY_LIMBS + 1], A, B, 3);
    kin_limb(Rt, thorax + kin_apply(Rt, (float3)(fwd, -sh, -drop)), (float3)(-x[14], -x[15], -x[16]), -x[17],
             body[BODY_LIMBS + 2], body[BODY_LIMBS + 3], A, B, 5);
    kin_limb(Rp, root + hh * Rp.c1, (float3)(x[18], -x[19], x[20]), x[21],
             body[BODY_LIMBS + 4], body[BODY_LIMBS + 5], A, B, 7);
    kin_limb(Rp, root - hh * Rp.c1, (float3)(-x[22], -x[23], -x[24]), x[25],
             body[BODY_LIMBS + 6], body[BODY_LIMBS + 7], A, B, 9);
}

#if KINEMATICS_KERNELS
/* endpoints[((i * 11 + s) * 2 + e) * 3 + k]: state i, segment s, e = 0 (A) / 1 (B), coordinate k. */
__kernel void forward_kernel(__global const float *states, __constant const float *body,
                             __global float *endpoints, const uint n)
{
    const uint i = get_global_id(0);
    if (i >= n)
        return;
    float x[BODY_N_DOF];
    for (int d = 0; d < BODY_N_DOF; ++d)
        x[d] = states[(size_t)i * BODY_N_DOF + d];
    float3 A[BODY_N_SEGMENTS], B[BODY_N_SEGMENTS];
    body_forward(x, body, A, B);
    __global float *o = endpoints + (size_t)i * (BODY_N_SEGMENTS * 6);
    for (int s = 0; s < BODY_N_SEGMENTS; ++s) {
        vstore3(A[s], 2 * s, o);
        vstore3(B[s], 2 * s + 1, o);
    }
}
#endif

#endif /* CLPFPSO_KINEMATICS_CL */

/* philox.cl -- Philox4x32-10 counter-based RNG (Salmon et al., SC'11; constants of Random123).
 *
 * Helper file: other programs list it first and call the plain functions below.
 *   uint4  philox4x32_10(uint4 ctr, uint2 key)    the 4 x 32-bit words of one counter (bit-exact vs Random123)
 *   uint2  philox_key(uint seed_lo, uint seed_hi)  key of a 64-bit seed, = (seed & 0xffffffff, seed >> 32)
 *   float  u01_from_u32(uint w)                    ((w >> 9) + 0.5f) * 2^-23, strictly inside (0, 1)
 *   float4 philox_uniform4(uint2 key, uint4 ctr)   4 uniforms of one counter (exact: no rounding happens)
 *   float4 philox_normal4(uint2 key, uint4 ctr)    4 standard normals, Box-Muller on (u0,u1) and (u2,u3)
 *
 * Counter layout (CONTRIBUTING.md): ctr = (x: dimension block, y: particle, z: frame/iteration, w: stream),
 * stream ids are the STREAM_* constants of clpfpso/primitives.py.
 *
 * With -DPHILOX_KERNELS=1 the file also defines the kernels behind clpfpso.primitives.philox4x32 / uniform /
 * normal; programs that only need the functions leave it at the default 0 and compile no extra kernels.
 */
#ifndef CLPFPSO_PHILOX_CL
#define CLPFPSO_PHILOX_CL

#ifndef PHILOX_KERNELS
#define PHILOX_KERNELS 0
#endif

#define PHILOX_M4x32_0 0xD2511F53u
#define PHILOX_M4x32_1 0xCD9E8D57u
#define PHILOX_W32_0 0x9E3779B9u
#define PHILOX_W32_1 0xBB67AE85u

inline uint4 philox4x32_round(uint4 c, uint2 k)
{
    uint hi0 = mul_hi(PHILOX_M4x32_0, c.x), lo0 = PHILOX_M4x32_0 * c.x;
    uint hi1 = mul_hi(PHILOX_M4x32_1, c.z), lo1 = PHILOX_M4x32_1 * c.z;
    return (uint4)(hi1 ^ c.y ^ k.x, lo1, hi0 ^ c.w ^ k.y, lo0);
}

inline uint4 philox4x32_10(uint4 ctr, uint2 key)
{
    /* 10 rounds, the key bumped by the Weyl constants between rounds (9 bumps), as Random123 does. */
    const uint2 w = (uint2)(PHILOX_W32_0, PHILOX_W32_1);
    ctr = philox4x32_round(ctr, key); key += w;
    ctr = philox4x32_round(ctr, key); key += w;
    ctr = philox4x32_round(ctr, key); key += w;
    ctr = philox4x32_round(ctr, key); key += w;
    ctr = philox4x32_round(ctr, key); key += w;
    ctr = philox4x32_round(ctr, key); key += w;
    ctr = philox4x32_round(ctr, key); key += w;
    ctr = philox4x32_round(ctr, key); key += w;
    ctr = philox4x32_round(ctr, key); key += w;
    ctr = philox4x32_round(ctr, key);
    return ctr;
}

inline uint2 philox_key(uint seed_lo, uint seed_hi) { return (uint2)(seed_lo, seed_hi); }

inline float u01_from_u32(uint w)
{
    /* 23 high bits + 1/2: every step is exact in float32, so the result is the same on every device and in
     * numpy; min 2^-24, max 1 - 2^-24, never 0 or 1 (log() in Box-Muller stays finite). */
    return ((float)(w >> 9) + 0.5f) * 0x1.0p-23f;
}

inline float4 philox_uniform4(uint2 key, uint4 ctr)
{
    uint4 r = philox4x32_10(ctr, key);
    return (float4)(u01_from_u32(r.x), u01_from_u32(r.y), u01_from_u32(r.z), u01_from_u32(r.w));
}

inline float2 philox_box_muller(float u0, float u1)
{
    /* u0 >= 2^-24 so r <= sqrt(48 ln 2) ~ 5.77: always finite. cospi/sinpi take 2*u1 exactly (no 2*pi
     * rounding); transcendental ulp errors differ per device, hence the tolerance in tests/tolerances.py. */
    float r = sqrt(-2.0f * log(u0));
    float t = 2.0f * u1;
    return (float2)(r * cospi(t), r * sinpi(t));
}

inline float4 philox_normal4(uint2 key, uint4 ctr)
{
    float4 u = philox_uniform4(key, ctr);
    float2 a = philox_box_muller(u.x, u.y);
    float2 b = philox_box_muller(u.z, u.w);
    return (float4)(a.x, a.y, b.x, b.y);
}

#if PHILOX_KERNELS
/* Raw words for explicit counters; key_stride 0 = one key for all, 1 = one key per counter. */
__kernel void philox_words(__global const uint4 *ctr, __global const uint2 *key, const uint key_stride,
                           const uint n, __global uint4 *out)
{
    uint i = get_global_id(0);
    if (i < n) out[i] = philox4x32_10(ctr[i], key[i * key_stride]);
}

/* Flat generation: element i is word i % 4 of block b = i / 4, ctr = (b lo32, b hi32, counter, stream).
 * One work-item per block, so the result does not depend on the work-group size. */
__kernel void philox_flat(__global float *out, const uint n, const uint seed_lo, const uint seed_hi,
                          const uint counter, const uint stream, const uint normal)
{
    size_t b = get_global_id(0);
    size_t i0 = b * 4;
    if (i0 >= n) return;
    uint2 key = philox_key(seed_lo, seed_hi);
    uint4 ctr = (uint4)((uint)(b & 0xffffffffu), (uint)((ulong)b >> 32), counter, stream);
    float4 v = normal ? philox_normal4(key, ctr) : philox_uniform4(key, ctr);
    if (i0 + 4 <= n) {
        vstore4(v, 0, out + i0);
    } else {
        out[i0] = v.x;
        if (i0 + 1 < n) out[i0 + 1] = v.y;
        if (i0 + 2 < n) out[i0 + 2] = v.z;
    }
}
#endif

#endif /* CLPFPSO_PHILOX_CL */

/* observe.cl -- image observations on the device (clpfpso/observe_device.py; numpy twins in
 * clpfpso/reference.py, section "observe.cl"; the OpenCV path clpfpso/observe.py is the reference).
 *
 * All cameras of a frame are processed together: images are stacked (C, H, W[, CH]) and the kernels run over
 * a (W, H, C) range (x fastest), any work-group shape (every kernel checks its bounds).  Raw frames are the one
 * uchar input (uploading them as uint32 would quadruple the 6 MB per 1920x1080 BGR frame); everything else is
 * uint32 (masks, maps) or float32.
 *
 *   obs_resize_area   cv2.INTER_AREA down-sampling (exact box means for integer factors; overlap weights else),
 *                     rounded to integers like cv2's uint8 result; also the grey image (cv2's fixed-point
 *                     BGR2GRAY: (9798 R + 19235 G + 3735 B + 16384) >> 15).
 *   obs_blur          separable binomial/Gaussian blur with integer weights (sum 2^BLUR_SHIFT each way),
 *                     BORDER_REFLECT_101, rounded half up: bit-exact with cv2.GaussianBlur of uint8 for
 *                     kernels 3, 5, 7 (OpenCV's fixed tables are dyadic).
 *   obs_lab           BGR (blurred, integers 0..255) -> CIE Lab scaled like cv2's 8-bit Lab (L * 255/100,
 *                     a + 128, b + 128), rounded; sRGB linearisation from a 256-entry table.
 *   obs_colour_bins   the colour class of each working pixel (clpfpso.appearance.colour_bins; the fitness's colour
 *                     term): obs_lab of the un-blurred resized frame, binned COLOUR_L_BINS x COLOUR_AB_BINS^2.
 *   obs_ratio_hist    histogram of log2((f_L + 1) / (b_L + 1)) (the gain's median), local then global atomics.
 *   obs_diff          d = |f - g b| (grey) or sqrt(w_L^2 (f_L - g b_L)^2 + da^2 + db^2) (Lab), plus the
 *                     histogram of d (the noise median).
 *   obs_threshold     mask = d > thr[c]; or, for ready-made masks, mask = value >= 128.
 *   obs_morph         erosion (op 0) / dilation (op 1) with a structuring element (KS x KS, uint); pixels
 *                     outside the image are ignored (cv2's default morphology border), or -- with
 *                     outside_zero = 1 -- count as 0 (cv2.erode with BORDER_CONSTANT 0, the contour's erosion).
 *   obs_canny_nms     cv2.Canny (aperture 3, L1 gradient): Sobel with BORDER_REPLICATE, OpenCV's integer
 *                     sector test, map 0 / 1 (weak) / 2 (strong).
 *   obs_hysteresis    one in-place sweep: a weak pixel with a strong 8-neighbour becomes strong; sets *changed.
 *                     Monotone (weak -> strong only), so the fixed point (every weak pixel 8-connected to a
 *                     strong one) does not depend on the order; the host repeats until nothing changed.
 *   obs_edges         edges = contour | (canny == 2 & near), contour = sil & !eroded, near = dilated sil.
 *   obs_edt_cols      exact squared Euclidean distance transform (Felzenszwalb & Huttenlocher 2012), pass 1:
 *                     per column, the squared distance to the nearest edge pixel of the column.
 *   obs_edt_rows      pass 2: per row, the lower envelope of parabolas; out = min(sqrt(d2), dmax) / dmax, or 1
 *                     everywhere for a camera whose has_edge[c] is 0.
 */
#ifndef CLPFPSO_OBSERVE_CL
#define CLPFPSO_OBSERVE_CL

#ifndef RATIO_BINS          /* histogram of log2 ratios, bin i centred on -1 + 2 i / RATIO_BINS (0 = ratio 1 exactly) */
#define RATIO_BINS 1024
#endif
#ifndef DIFF_BINS           /* histogram of d over [0, DIFF_BINS / DIFF_BIN_SCALE) */
#define DIFF_BINS 1024
#endif
#ifndef DIFF_BIN_SCALE      /* bins per unit of d */
#define DIFF_BIN_SCALE 16.0f
#endif
#ifndef COLOUR_L_BINS       /* colour classes: lightness bins (clpfpso.appearance.L_BINS) */
#define COLOUR_L_BINS 4
#endif
#ifndef COLOUR_AB_BINS      /* colour classes: bins of each chroma axis (clpfpso.appearance.AB_BINS) */
#define COLOUR_AB_BINS 12
#endif
#ifndef BLUR_MAX_K          /* largest blur kernel */
#define BLUR_MAX_K 15
#endif

inline int obs_reflect101(int i, int n)
{
    if (n == 1) return 0;
    while (i < 0 || i >= n) {
        if (i < 0) i = -i;
        if (i >= n) i = 2 * n - 2 - i;
    }
    return i;
}

/* One destination pixel of INTER_AREA, channel ch: src (C, sh, sw, nch) uchar -> float (an integer value). */
inline float obs_area_pixel(__global const uchar *src, int sw, int sh, int nch, int c, int x, int y, int ch,
                            float sx, float sy)
{
    const float fx0 = x * sx, fx1 = fx0 + sx, fy0 = y * sy, fy1 = fy0 + sy;
    const int x0 = (int)floor(fx0), y0 = (int)floor(fy0);
    const int x1 = min((int)ceil(fx1), sw), y1 = min((int)ceil(fy1), sh);
    __global const uchar *img = src + (size_t)c * sh * sw * nch;
    float acc = 0.0f, wsum = 0.0f;
    for (int yy = y0; yy < y1; ++yy) {
        const float wy = fmin((float)(yy + 1), fy1) - fmax((float)yy, fy0);
        float row = 0.0f, rw = 0.0f;
        for (int xx = x0; xx < x1; ++xx) {
            const float wx = fmin((float)(xx + 1), fx1) - fmax((float)xx, fx0);
            row += wx * (float)img[((size_t)yy * sw + xx) * nch + ch];
            rw += wx;
        }
        acc += wy * row;
        wsum += wy * rw;
    }
    return acc / wsum;
}

/* src (C, sh, sw, nch) uchar -> dst (C, h, w, nch) float (integers), grey (C, h, w) float (integers).
 * integer_factor: sw = fx * w and sh = fy * h exactly -> box sums rounded half up (cv2's fast area path). */
__kernel void obs_resize_area(__global const uchar *src, int sw, int sh, int nch, int w, int h,
                              int integer_factor, __global float *dst, __global float *grey)
{
    const int x = get_global_id(0), y = get_global_id(1), c = get_global_id(2);
    if (x >= w || y >= h) return;
    float v[3];
    if (integer_factor) {
        const int fx = sw / w, fy = sh / h, area = fx * fy;
        __global const uchar *img = src + (size_t)c * sh * sw * nch;
        for (int ch = 0; ch < nch; ++ch) {
            uint s = 0;
            for (int yy = y * fy; yy < (y + 1) * fy; ++yy)
                for (int xx = x * fx; xx < (x + 1) * fx; ++xx)
                    s += img[((size_t)yy * sw + xx) * nch + ch];
            v[ch] = (float)((s + (uint)(area / 2)) / (uint)area);
        }
    } else {
        const float sx = (float)sw / (float)w, sy = (float)sh / (float)h;
        for (int ch = 0; ch < nch; ++ch)
            v[ch] = clamp(rint(obs_area_pixel(src, sw, sh, nch, c, x, y, ch, sx, sy)), 0.0f, 255.0f);
    }
    const size_t p = ((size_t)c * h + y) * w + x;
    for (int ch = 0; ch < nch; ++ch) dst[p * nch + ch] = v[ch];
    if (nch == 3) {
        const uint b = (uint)v[0], g = (uint)v[1], r = (uint)v[2];
        grey[p] = (float)((r * 9798u + g * 19235u + b * 3735u + 16384u) >> 15);
    } else {
        grey[p] = v[0];
    }
}

/* src (C, h, w, nch) float integers -> dst, separable integer kernel wk[0..k-1] (sum 2^shift each way). */
__kernel void obs_blur(__global const float *src, int w, int h, int nch, __global const int *wk, int k,
                       int shift, __global float *dst)
{
    const int x = get_global_id(0), y = get_global_id(1), c = get_global_id(2);
    if (x >= w || y >= h) return;
    const int r = k / 2;
    __global const float *img = src + (size_t)c * h * w * nch;
    for (int ch = 0; ch < nch; ++ch) {
        long acc = 0;
        for (int j = 0; j < k; ++j) {
            const int yy = obs_reflect101(y + j - r, h);
            long row = 0;
            for (int i = 0; i < k; ++i) {
                const int xx = obs_reflect101(x + i - r, w);
                row += (long)wk[i] * (long)img[((size_t)yy * w + xx) * nch + ch];
            }
            acc += (long)wk[j] * row;
        }
        const int s2 = 2 * shift;
        dst[(((size_t)c * h + y) * w + x) * nch + ch] = (float)(s2 ? (acc + (1L << (s2 - 1))) >> s2 : acc);
    }
}

/* cube root for t in (0.008856, 1.1]: native exp2/log2 guess and two Newton steps (relative error ~1e-7; PoCL's
 * cbrt is a slow scalar call and this kernel is a large part of the frame) */
inline float obs_cbrt(float t)
{
    float y = native_exp2(native_log2(t) * (1.0f / 3.0f));
    y = y - (y * y * y - t) / (3.0f * y * y);
    return y - (y * y * y - t) / (3.0f * y * y);
}

inline float obs_labf(float t)
{
    return t > 0.008856f ? obs_cbrt(t) : 7.787f * t + 16.0f / 116.0f;
}

/* one pixel's 8-bit-scaled Lab (x: L * 255/100, y: a + 128, z: b + 128), rounded and clamped to 0..255, of
 * BGR integers 0..255; lin: sRGB table */
inline float3 obs_lab_px(int b, int g, int r, __global const float *lin)
{
    const float B = lin[b], G = lin[g], R = lin[r];
    const float X = (0.412453f * R + 0.357580f * G + 0.180423f * B) / 0.950456f;
    const float Y = 0.212671f * R + 0.715160f * G + 0.072169f * B;
    const float Z = (0.019334f * R + 0.119193f * G + 0.950227f * B) / 1.088754f;
    const float fX = obs_labf(X), fY = obs_labf(Y), fZ = obs_labf(Z);
    const float L = Y > 0.008856f ? 116.0f * fY - 16.0f : 903.3f * Y;  /* fY is the cube root there */
    return (float3)(clamp(rint(L * (255.0f / 100.0f)), 0.0f, 255.0f),
                    clamp(rint(500.0f * (fX - fY) + 128.0f), 0.0f, 255.0f),
                    clamp(rint(200.0f * (fY - fZ) + 128.0f), 0.0f, 255.0f));
}

/* src (C, h, w, 3) BGR float integers -> dst (C, h, w, 3) Lab, 8-bit scaling, rounded; lin: sRGB table. */
__kernel void obs_lab(__global const float *src, int w, int h, __global const float *lin, __global float *dst)
{
    const int x = get_global_id(0), y = get_global_id(1), c = get_global_id(2);
    if (x >= w || y >= h) return;
    const size_t p = (((size_t)c * h + y) * w + x) * 3;
    const float3 v = obs_lab_px((int)src[p], (int)src[p + 1], (int)src[p + 2], lin);
    dst[p] = v.x;
    dst[p + 1] = v.y;
    dst[p + 2] = v.z;
}

/* src (C, h, w, nch) BGR (nch 3) or grey (nch 1: B = G = R, cv2's GRAY2BGR) float integers -> bins (C, h, w)
 * the colour class of each pixel's Lab (clpfpso.appearance.colour_bins): (L COLOUR_L_BINS / 256 * COLOUR_AB_BINS
 * + a COLOUR_AB_BINS / 256) * COLOUR_AB_BINS + b COLOUR_AB_BINS / 256, integer divisions; with use_gain the
 * Lab is first taken back to the background's light, L' = rint((L + 1) / gain[c] - 1), a' = rint((a - 128) /
 * gain[c] + 128), b' alike, clamped (clpfpso.appearance.relit_lab). */
__kernel void obs_colour_bins(__global const float *src, int w, int h, int nch, __global const float *lin,
                              __global const float *gain, int use_gain, __global ushort *bins)
{
    const int x = get_global_id(0), y = get_global_id(1), c = get_global_id(2);
    if (x >= w || y >= h) return;
    const size_t q = ((size_t)c * h + y) * w + x, p = q * nch;
    const int b = (int)src[p], g = nch == 3 ? (int)src[p + 1] : b, r = nch == 3 ? (int)src[p + 2] : b;
    float3 v = obs_lab_px(b, g, r, lin);
    if (use_gain && gain[c] != 1.0f) {
        const float k = gain[c];
        v = clamp(rint((float3)((v.x + 1.0f) / k - 1.0f, (v.y - 128.0f) / k + 128.0f, (v.z - 128.0f) / k + 128.0f)),
                  0.0f, 255.0f);
    }
    const int L = (int)v.x * COLOUR_L_BINS / 256, A = (int)v.y * COLOUR_AB_BINS / 256;
    const int B = (int)v.z * COLOUR_AB_BINS / 256;
    bins[q] = (ushort)((L * COLOUR_AB_BINS + A) * COLOUR_AB_BINS + B);
}

inline int obs_ratio_bin(float f, float b)
{
    const float t = log2((f + 1.0f) / (b + 1.0f));
    return clamp((int)floor((t + 1.0f) * (RATIO_BINS / 2) + 0.5f), 0, RATIO_BINS - 1);
}

/* Work-group histogram in local memory, then added to the global one (uniform control flow: out-of-range
 * work-items still reach every barrier). */
#define OBS_HIST_FLUSH(lh, nb_, gh)                                                                    \
    do {                                                                                              \
        barrier(CLK_LOCAL_MEM_FENCE);                                                                 \
        for (int i_ = lid; i_ < (nb_); i_ += lsz) {                                                    \
            const uint v_ = lh[i_];                                                                   \
            if (v_) atomic_add(&(gh)[i_], v_);                                                        \
        }                                                                                             \
    } while (0)

#define OBS_HIST_INIT(lh, nb_)                                                                         \
    const int lid = get_local_id(0) + get_local_size(0) * (get_local_id(1) + get_local_size(1) * get_local_id(2)); \
    const int lsz = get_local_size(0) * get_local_size(1) * get_local_size(2);                        \
    for (int i_ = lid; i_ < (nb_); i_ += lsz) lh[i_] = 0u;                                             \
    barrier(CLK_LOCAL_MEM_FENCE)

/* f, b: (C, h, w, nch) (Lab or grey); channel 0 is the lightness.  hist: (C, RATIO_BINS) uint, zeroed. */
__kernel void obs_ratio_hist(__global const float *f, __global const float *b, int w, int h, int nch,
                             __global uint *hist, __local uint *lh)
{
    const int x = get_global_id(0), y = get_global_id(1), c = get_global_id(2);
    OBS_HIST_INIT(lh, RATIO_BINS);
    if (x < w && y < h) {
        const size_t p = (((size_t)c * h + y) * w + x) * nch;
        atomic_inc(&lh[obs_ratio_bin(f[p], b[p])]);
    }
    /* a work-group never spans two cameras when local size 2 is 1 (the host launches it so) */
    OBS_HIST_FLUSH(lh, RATIO_BINS, hist + (size_t)c * RATIO_BINS);
}

/* d (C, h, w) = the difference to the background with gain[c] on channel 0; hist (C, DIFF_BINS), zeroed. */
__kernel void obs_diff(__global const float *f, __global const float *b, int w, int h, int nch,
                       __global const float *gain, float luma_weight, __global float *d, __global uint *hist,
                       __local uint *lh)
{
    const int x = get_global_id(0), y = get_global_id(1), c = get_global_id(2);
    OBS_HIST_INIT(lh, DIFF_BINS);
    if (x < w && y < h) {
        const size_t q = ((size_t)c * h + y) * w + x, p = q * nch;
        const float g = gain[c];
        float v;
        if (nch == 1) {
            v = fabs(f[p] - b[p] * g);
        } else {
            const float dl = (f[p] - b[p] * g) * luma_weight, da = f[p + 1] - b[p + 1], db = f[p + 2] - b[p + 2];
            v = sqrt(dl * dl + da * da + db * db);
        }
        d[q] = v;
        atomic_inc(&lh[min((int)(v * DIFF_BIN_SCALE), DIFF_BINS - 1)]);
    }
    OBS_HIST_FLUSH(lh, DIFF_BINS, hist + (size_t)c * DIFF_BINS);
}

/* mode 0: mask = d > thr[c]; mode 1: mask = d >= 128 (a resized 0/255 mask: area majority). */
__kernel void obs_threshold(__global const float *d, int w, int h, __global const float *thr, int mode,
                            __global uint *mask)
{
    const int x = get_global_id(0), y = get_global_id(1), c = get_global_id(2);
    if (x >= w || y >= h) return;
    const size_t q = ((size_t)c * h + y) * w + x;
    mask[q] = mode == 0 ? (d[q] > thr[c] ? 1u : 0u) : (d[q] >= 128.0f ? 1u : 0u);
}

/* op 0 erode, 1 dilate; se (ks, ks) uint, anchor at the centre; outside_zero: pixels outside count as 0. */
__kernel void obs_morph(__global const uint *src, int w, int h, __global const uint *se, int ks, int op,
                        int outside_zero, __global uint *dst)
{
    const int x = get_global_id(0), y = get_global_id(1), c = get_global_id(2);
    if (x >= w || y >= h) return;
    const int r = ks / 2;
    __global const uint *img = src + (size_t)c * h * w;
    const uint done = op == 0 ? 0u : 1u;   /* the value that settles the result: stop there */
    uint v = 1u - done;
    for (int j = 0; j < ks && v != done; ++j) {
        const int yy = y + j - r;
        for (int i = 0; i < ks && v != done; ++i) {
            if (!se[j * ks + i]) continue;
            const int xx = x + i - r;
            uint s;
            if (yy < 0 || yy >= h || xx < 0 || xx >= w) {
                if (!outside_zero || op == 1) continue;
                s = 0u;
            } else {
                s = img[(size_t)yy * w + xx];
            }
            v = op == 0 ? (v & s) : (v | s);
        }
    }
    dst[((size_t)c * h + y) * w + x] = v;
}

inline int obs_sobel_mag(__global const float *g, int w, int h, int x, int y, int *dxo, int *dyo)
{
    /* BORDER_REPLICATE, as cv2.Canny's Sobel */
    int v[3][3];
    for (int j = -1; j <= 1; ++j)
        for (int i = -1; i <= 1; ++i)
            v[j + 1][i + 1] = (int)g[(size_t)clamp(y + j, 0, h - 1) * w + clamp(x + i, 0, w - 1)];
    const int dx = (v[0][2] + 2 * v[1][2] + v[2][2]) - (v[0][0] + 2 * v[1][0] + v[2][0]);
    const int dy = (v[2][0] + 2 * v[2][1] + v[2][2]) - (v[0][0] + 2 * v[0][1] + v[0][2]);
    *dxo = dx;
    *dyo = dy;
    return abs(dx) + abs(dy);
}

inline int obs_mag_at(__global const float *g, int w, int h, int x, int y)
{
    if (x < 0 || x >= w || y < 0 || y >= h) return 0;
    int dx, dy;
    return obs_sobel_mag(g, w, h, x, y, &dx, &dy);
}

/* g (C, h, w) blurred grey -> map (C, h, w): 0 none, 1 weak, 2 strong (cv2.Canny's thresholds: m > floor). */
__kernel void obs_canny_nms(__global const float *grey, int w, int h, int low, int high, __global uint *map)
{
    const int x = get_global_id(0), y = get_global_id(1), c = get_global_id(2);
    if (x >= w || y >= h) return;
    __global const float *g = grey + (size_t)c * h * w;
    int dx, dy;
    const int m = obs_sobel_mag(g, w, h, x, y, &dx, &dy);
    uint out = 0u;
    if (m > low) {
        const long ax = abs(dx), ay = (long)abs(dy) << 15;
        const long tg22x = ax * 13573L;
        int keep;
        if (ay < tg22x) {
            keep = m > obs_mag_at(g, w, h, x - 1, y) && m >= obs_mag_at(g, w, h, x + 1, y);
        } else {
            const long tg67x = tg22x + (ax << 16);
            if (ay > tg67x) {
                keep = m > obs_mag_at(g, w, h, x, y - 1) && m >= obs_mag_at(g, w, h, x, y + 1);
            } else {
                const int s = (dx ^ dy) < 0 ? -1 : 1;
                keep = m > obs_mag_at(g, w, h, x - s, y - 1) && m > obs_mag_at(g, w, h, x + s, y + 1);
            }
        }
        if (keep) out = m > high ? 2u : 1u;
    }
    map[((size_t)c * h + y) * w + x] = out;
}

__kernel void obs_hysteresis(__global uint *map, int w, int h, __global uint *changed)
{
    const int x = get_global_id(0), y = get_global_id(1), c = get_global_id(2);
    if (x >= w || y >= h) return;
    __global uint *m = map + (size_t)c * h * w;
    if (m[(size_t)y * w + x] != 1u) return;
    for (int j = max(y - 1, 0); j <= min(y + 1, h - 1); ++j)
        for (int i = max(x - 1, 0); i <= min(x + 1, w - 1); ++i)
            if (m[(size_t)j * w + i] == 2u) {
                m[(size_t)y * w + x] = 2u;
                *changed = 1u;
                return;
            }
}

/* edges = (sil & !eroded) | (canny == 2 & near); use_canny 0: contour only. */
__kernel void obs_edges(__global const uint *sil, __global const uint *eroded, __global const uint *near,
                        __global const uint *canny, int w, int h, int use_canny, __global uint *edges)
{
    const int x = get_global_id(0), y = get_global_id(1), c = get_global_id(2);
    if (x >= w || y >= h) return;
    const size_t q = ((size_t)c * h + y) * w + x;
    uint e = sil[q] & (1u - eroded[q]);
    if (use_canny && canny[q] == 2u && near[q]) e = 1u;
    edges[q] = e;
}

/* pass 1, global (w, C): g2 (C, h, w) = squared distance to the nearest edge pixel in the column, or
 * (w + h)^2 -- more than any true squared distance in the image, exact in float32 -- when it has none. */
__kernel void obs_edt_cols(__global const uint *edges, int w, int h, __global float *g2)
{
    const int x = get_global_id(0), c = get_global_id(1);
    if (x >= w) return;
    __global const uint *e = edges + (size_t)c * h * w;
    __global float *o = g2 + (size_t)c * h * w;
    const int inf = w + h;
    int dist = inf;
    for (int y = 0; y < h; ++y) {
        dist = e[(size_t)y * w + x] ? 0 : min(dist + 1, inf);
        o[(size_t)y * w + x] = (float)dist;
    }
    dist = inf;
    for (int y = h - 1; y >= 0; --y) {
        dist = e[(size_t)y * w + x] ? 0 : min(dist + 1, inf);
        const int m = min((int)o[(size_t)y * w + x], dist);
        o[(size_t)y * w + x] = (float)(m * m);
    }
}

/* pass 2, global (h, C): lower envelope of the parabolas g2(q) + (x - q)^2 per row; v (C, h, w) int and
 * z (C, h, w + 1) float scratch.  out = min(sqrt(d2), dmax) / dmax; 1 everywhere when has_edge[c] == 0. */
__kernel void obs_edt_rows(__global const float *g2, int w, int h, __global int *vbuf, __global float *zbuf,
                           __global const uint *has_edge, float dmax, __global float *out)
{
    const int y = get_global_id(0), c = get_global_id(1);
    if (y >= h) return;
    const size_t row = ((size_t)c * h + y) * w;
    __global const float *f = g2 + row;
    __global float *o = out + row;
    if (!has_edge[c]) {
        for (int x = 0; x < w; ++x) o[x] = 1.0f;
        return;
    }
    __global int *v = vbuf + row;
    __global float *z = zbuf + ((size_t)c * h + y) * (w + 1);
    int k = 0;
    v[0] = 0;
    z[0] = -INFINITY;
    z[1] = INFINITY;
    for (int q = 1; q < w; ++q) {
        float s;
        for (;;) {
            const int p = v[k];
            s = ((f[q] + (float)q * q) - (f[p] + (float)p * p)) / (2.0f * (q - p));
            if (s <= z[k] && k > 0) { --k; continue; }
            break;
        }
        if (s <= z[k]) {  /* k == 0 and the new parabola is lower everywhere */
            v[0] = q;
            z[0] = -INFINITY;
            z[1] = INFINITY;
            continue;
        }
        ++k;
        v[k] = q;
        z[k] = s;
        z[k + 1] = INFINITY;
    }
    k = 0;
    for (int q = 0; q < w; ++q) {
        while (z[k + 1] < (float)q) ++k;
        const float dq = (float)(q - v[k]);
        const float d = sqrt(dq * dq + f[v[k]]);
        o[q] = fmin(d, dmax) / dmax;
    }
}

#endif /* CLPFPSO_OBSERVE_CL */

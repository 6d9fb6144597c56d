"""Every numeric tolerance the tests use, in one place, each with the reason it is what it is.

Bit-exact comparisons (Philox words, integer scans, resampled indices, search indices) use no tolerance
and are not listed here.
"""
# ---- primitives -------------------------------------------------------------------------------------------
# Box-Muller normals (philox.cl) vs the float64 twin computed from the same (bit-exact) uniforms.  OpenCL C
# allows log 3 ulp, sqrt 3 ulp, cospi/sinpi 4 ulp (2*u1 is exact, so no argument error); r = sqrt(-2 log u0)
# is then within ~5.4e-7 relative, the product r*cos adds 4 ulp + 1 rounding: ~1.2e-6 relative in all.
# NORMAL_ATOL covers results near 0 where cos(2 pi u1) ~ 0 and device cospi may be only absolutely accurate.
NORMAL_RTOL = 2e-6
NORMAL_ATOL = 1e-6
# Statistical tests use a two-sided z bound of STAT_Z standard errors: false-failure rate 5.7e-7 per bound
# for a fresh seed (the tests use fixed seeds, so a pass is reproducible).  KS tests: p > STAT_KS_P, which a
# correct generator violates with probability STAT_KS_P.  Chi-square: p > STAT_CHI2_P (same meaning).
STAT_Z = 5.0
STAT_KS_P = 1e-6
STAT_CHI2_P = 1e-6
# Portable weight exponential (reduce.cl clpfpso_exp_weight) vs float64 exp on [-87, 0]: degree-7 Taylor on
# |r| <= ln2/2 (truncation 5e-9) plus ~10 float32 roundings; measured max 1.6 * 2^-24 relative over 3e6 points.
EXP_WEIGHT_RTOL = 2.0 ** -22
# ESS (float32 sums of w and w^2 on the device) vs float64 twin from the same weights: each sum passes through
# at most n/W + log2(W * groups) ~ 260 roundings for the test sizes (n <= 4097, W >= 4): gamma ~ 1.6e-5 per
# sum, s1^2 / s2 about three times that.
ESS_RTOL = 1e-4
# Segmented log-sum-exp (built-in exp/log, float32 sums of <= 1024 terms, values within +-60):
# exp 3 ulp + summation <= 1.7e-5 relative on s -> absolute on log s; log 3 ulp of <= 7; final add 0.5 ulp.
LSE_ATOL = 2e-5
LSE_RTOL = 1e-6
# float32 scans have no tuned tolerance: they are bit-exact vs reference.blelloch_scan, and the accuracy test
# uses the proved bound reference.scan_error_bound ((2 ceil(log2 n) + 1) 2^-24 sum|x|).

# ---- body (kinematics.cl vs clpfpso.body.forward_packed) --------------------------------------------------
# The kernel works in float32 on the same float32 states and body; the oracle in float64.  Errors come from
# (a) rounding of world coordinates: up to 20 m from the origin one float32 ulp is 2^-9 mm ~ 0.002 mm, and the
# endpoint of a limb is a sum of ~8 rounded terms; (b) ~10 chained rotations, each ~2 ulp relative, applied to
# lever arms up to ~1.5 m (~1e-4 mm); (c) sin/cos of float32 angles up to 4 pi (<= 4 ulp, OpenCL spec).
# Bound: 0.004 mm + 2e-6 * |coordinate|.  Measured on PoCL (CPU), 20000 random states within the limits:
# 0.0006 mm worst within +-3 m, 0.0044 mm worst over +-20 m, i.e. <= 0.12 of the bound.
BODY_FORWARD_ATOL_MM = 0.004
BODY_FORWARD_RTOL = 2e-6

# ---- trackers ---------------------------------------------------------------------------------------------
# propagate adds sigma * Box-Muller normals; the device's float32 log/sqrt/cospi differ from numpy's float64
# reference by a few ulp (|N| <= 5.8, sigma <= 0.5): 1e-5 absolute covers that with room.
TRK_NORMAL_ATOL = 1e-5
# the pelvis tilt (trackers.cl tilt_row) chains float32 sin/cos of 9 angles, three 3x3 products, atan2/asin and a
# rotation log (acos, near 0 ill-conditioned to ~sqrt(eps) = 3e-4 rad) against a float64 numpy twin: 2e-3 rad
# covers it; a wrong axis or sign is off by tenths.
TRK_TILT_ATOL = 2e-3
# weighted mean: float32 tree sums of up to 10^3 terms vs float64 numpy: relative error ~ log2(n) * eps.
TRK_MEAN_RTOL = 2e-5
# apf_beta: float32 bisection (40 steps on log beta) vs float64: relative 1e-3 of beta.
TRK_APF_BETA_RTOL = 1e-3

# ---- camera (project.cl vs reference.project_points / Camera.project) ---------------------------------------
# The kernel computes R X + t, x/z, the distortion polynomial and K in float32 from float32 points; the oracle
# does the same in float64 from the same float32 block.  Camera coordinates of points up to ~10 m carry
# ~1e-3 mm of rounding (a few ulp of 1e4), i.e. ~3e-7 relative to the depth; x/z adds 1-2 ulp; with focal
# lengths up to ~2500 px that is < 1e-3 px near the principal point.  Away from it the error scales with
# |uv| (one float32 ulp of 2000 px is 1.2e-4), and Tsai's Newton steps add a few ulp of w.  Measured worst
# case over 40 random cameras x 4096 points: 3e-4 px near the image, 5e-6 relative for far-off pixels.
# Points compared are those whose image lies within one image size of the image; farther ones (r^2 up to
# R2_CAP, where the float32 polynomial may lose relative accuracy to cancellation) are checked for
# validity agreement and finiteness only.
CAMERA_UV_ATOL_PX = 2e-3
CAMERA_UV_RTOL = 1e-5

# ---- fitness (fitness_project.cl + raster.cl vs reference "fitness" section) -------------------------------
# Trapezoid corners: float32 kinematics (BODY_FORWARD_*) and projection (CAMERA_UV_*) on the device vs the
# float64 oracle (body.forward + Camera.project); the normal n = AB x AC adds a few ulp of the radius.
# Measured 1.7e-5 px at 160 px width (focal 128 px, 3.5 m); the bound is the camera one with room.
FITNESS_UV_ATOL_PX = 2e-3
# Masks: a pixel whose centre lies within FITNESS_UV_ATOL_PX of a trapezoid edge may fall on either side
# between kernel and oracle (expected count ~ perimeter * 2 * error ~ 0.01 per mask at the test sizes).
# Painting the *same* float32 corners differs only where the kernel's float32 edge bound and the oracle's
# float64 cross product round differently (centre within ~1e-5 px of an edge).  Either way a few pixels.
FITNESS_MASK_MISMATCH_PX = 2
# Per-camera fitness from identical masks: the integer terms are exact; f1, f2 are float32 ratios (a few ulp)
# and the edge sum is a float32 tree reduction of <= ~1000 terms in [0, 1] (relative error <= ~1e-6 * log2).
FITNESS_SAME_MASK_ATOL = 1e-5
# Whole pipeline vs oracle (masks may differ by FITNESS_MASK_MISMATCH_PX): one pixel moves f1 by at most
# ~1/|M| and f2 by ~1/|O|; the test models have |M| >= ~100 and |O| >= ~80 pixels, so 2 pixels -> < 0.03.
# Most cases are identical masks and agree to FITNESS_SAME_MASK_ATOL; this bound is for the rare others.
# The colour term without a model (every level at the top: f3 = 1 exactly) against the fitness of w3 = 0:
# f_cam = 1 - f1^w1 f2^w2 f3^w3 is one more product, which the compiler may contract into a different fused
# multiply-add than 1 - f1^w1 f2^w2: one rounding of a value in [0, 1], at most 2^-24 apart.
FITNESS_COLOUR_NEUTRAL_ATOL = 2.0 ** -23
FITNESS_PIPELINE_ATOL = 0.03
# Front-most trapezoid per pixel (contours="internal"): besides the mask's mismatches, a pixel whose centre
# lies within the corner error of the edge of a nearer trapezoid *inside* a farther one may take either rank
# (the same band as FITNESS_MASK_MISMATCH_PX, along the internal boundaries too: about twice the length).
FITNESS_RANK_MISMATCH_PX = 4
# cv2.fillConvexPoly is inclusive (it also draws the polygon's outline), so it is run on a grid supersampled
# FITNESS_CV2_SUPERSAMPLE (odd) times and read at the pixel centres: its boundary band shrinks to ~0.5/127 px,
# worth ~1 pixel per model at the test sizes; the IoU bound is the one the design asks for.
FITNESS_CV2_SUPERSAMPLE = 127
FITNESS_CV2_MIN_IOU = 0.99

# observe.cl twins vs OpenCV (tests/test_observe_device.py)
# cv2's INTER_AREA rounds non-integer factors with float32 weights and integer ones half to even in places:
# one grey level at rounding ties.
OBS_AREA_LEVELS = 1
# cv2's 8-bit Lab uses interpolated tables (fixed point); the float formula rounded differs by up to this.
OBS_LAB_UNITS = 2
# the colour classes (clpfpso.appearance, 4 x 12 x 12 Lab bins) of that float Lab against cv2's: a pixel within
# OBS_LAB_UNITS of a class border (every 21.3 units of a and b) may land in the neighbouring class.  Measured:
# 0.8 % of uniformly random colours; 1.0-1.4 % of the pixels of the synthetic walk's frames, device observer
# against the OpenCV one (the INTER_AREA resize's rounding ties add a little).
OBS_COLOUR_BINS_MISMATCH = 0.03
# cv2.distanceTransform(DIST_L2, DIST_MASK_PRECISE) is exact Euclidean in float32; the twin is float64.
OBS_EDT_PX = 1e-3

# Observer fast path (fast=True) vs its reference (fast=False), tests/test_observe_fast.py.  Silhouettes, edges
# and images are compared bit for bit (the fast path reorders no arithmetic); the edge distance map is not: on a
# crop cv2.distanceTransform(DIST_MASK_PRECISE) rounds a few distances differently, measured 1 float32 ulp of
# d (<= 2^-20 px for d <= 16 px, 2^-24 after normalising), so the bound is 1e-4 px, far inside the 1 px
# (1/d_max normalised) the tracker could notice.
OBS_FAST_EDT_PX = 1e-4

# ---- decoding (clpfpso.sequence.FrameSource) --------------------------------------------------------------
# PyAV and OpenCV's VideoCapture each bundle their own FFmpeg; the synthetic mp4v (MPEG-4 part 2) streams
# decode to the same pixels with both here (measured max difference 0), but MPEG-4 part 2 allows an IDCT
# mismatch of +-1 per coefficient between conforming decoders, and the yuv420p -> BGR conversion may round
# differently between swscale versions: a couple of levels per pixel.
PYAV_VS_OPENCV_MAX_LEVELS = 3
# ---- trackers --------------------------------------------------------------------------------------------
# A p_best's fitness against the oracle's fitness plus motion / joint-limit prior terms: the device adds them in
# float32, the sum reaching ~12 where a prior bites hard, so a few ulp of the sum (2^-20 relative) on top of the
# 1e-6 absolute of the fitness itself.
TRACKER_PRIOR_RTOL = 2.0 ** -20

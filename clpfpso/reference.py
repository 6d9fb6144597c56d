"""Plain numpy oracles of the OpenCL kernels: each section is the numpy twin of one ``clpfpso/cl/*.cl`` file.

The tests compare every kernel with its twin here.  Where the kernel's arithmetic is fully specified (integer
work, exact float steps, correctly rounded float + - * / in a fixed order) the twin reproduces the same float32
operations in the same order and the tests demand identical bits; where the kernel uses transcendental
built-ins whose ulp error differs per device, the twin computes in float64 and the test uses a tolerance from
``tests/tolerances.py``.  These functions are slow-but-obvious by design; nothing in the package calls them on
a hot path.

Sections: philox.cl, scan.cl, reduce.cl, search.cl (more are appended by the modules that own them; observe.cl last).
"""
from __future__ import annotations

import numpy as np

_F32 = np.float32
_U32 = np.uint32
_M32 = np.uint64(0xFFFFFFFF)


def _f32(hexfloat: str) -> np.float32:
    """A float32 constant given as a C99 hex float, so the twin uses exactly the bits the kernel uses."""
    v = _F32(float.fromhex(hexfloat))
    assert float(v) == float.fromhex(hexfloat), hexfloat  # representable: no rounding happened
    return v


# =============================================================================================================
# philox.cl -- Philox4x32-10 (Random123 constants), uniforms, Box-Muller normals
# =============================================================================================================
PHILOX_M0, PHILOX_M1 = np.uint64(0xD2511F53), np.uint64(0xCD9E8D57)
PHILOX_W0, PHILOX_W1 = np.uint64(0x9E3779B9), np.uint64(0xBB67AE85)


def philox4x32_10(counters, keys) -> np.ndarray:
    """Philox4x32-10 of ``counters`` (n, 4) uint32 under ``keys`` (n, 2) or (2,) uint32 -> (n, 4) uint32."""
    ctr = np.asarray(counters, dtype=_U32).reshape(-1, 4).astype(np.uint64)
    key = np.broadcast_to(np.asarray(keys, dtype=_U32).reshape(-1, 2), (ctr.shape[0], 2)).astype(np.uint64)
    c0, c1, c2, c3 = ctr[:, 0], ctr[:, 1], ctr[:, 2], ctr[:, 3]
    k0, k1 = key[:, 0].copy(), key[:, 1].copy()
    for r in range(10):
        if r:
            k0 = (k0 + PHILOX_W0) & _M32
            k1 = (k1 + PHILOX_W1) & _M32
        p0 = PHILOX_M0 * c0  # 32 x 32 -> 64 bits: exact in uint64
        p1 = PHILOX_M1 * c2
        c0, c1, c2, c3 = (p1 >> np.uint64(32)) ^ c1 ^ k0, p1 & _M32, (p0 >> np.uint64(32)) ^ c3 ^ k1, p0 & _M32
    return np.stack([c0, c1, c2, c3], axis=1).astype(_U32)


def seed_key(seed: int) -> np.ndarray:
    """Philox key of a 64-bit seed: (seed & 0xffffffff, seed >> 32) as uint32."""
    seed = int(seed)
    return np.array([seed & 0xFFFFFFFF, (seed >> 32) & 0xFFFFFFFF], dtype=_U32)


def u01_from_u32(w) -> np.ndarray:
    """((w >> 9) + 0.5) * 2^-23 in float32: exact, strictly inside (0, 1)."""
    w = np.asarray(w, dtype=_U32)
    return ((w >> _U32(9)).astype(_F32) + _F32(0.5)) * _F32(2.0 ** -23)


def box_muller(u) -> np.ndarray:
    """Normals from uniforms taken in consecutive pairs (u0, u1): r = sqrt(-2 ln u0), (r cos 2pi u1, r sin 2pi u1).

    Computed in float64 from the exact float32 uniforms and rounded once: the reference value the device's
    float32 transcendentals are compared with (tolerance NORMAL_* in tests/tolerances.py).
    """
    u = np.asarray(u, dtype=np.float64).reshape(-1, 2)
    r = np.sqrt(-2.0 * np.log(u[:, 0]))
    t = 2.0 * np.pi * u[:, 1]
    return np.stack([r * np.cos(t), r * np.sin(t)], axis=1).reshape(-1).astype(_F32)


def flat_counters(n: int, counter: int = 0, stream: int = 0) -> np.ndarray:
    """Counters of flat generation: element i is word i % 4 of block b = i // 4, ctr = (b lo32, b hi32, counter,
    stream)."""
    b = np.arange((int(n) + 3) // 4, dtype=np.uint64)
    ctr = np.empty((b.size, 4), dtype=_U32)
    ctr[:, 0] = (b & _M32).astype(_U32)
    ctr[:, 1] = (b >> np.uint64(32)).astype(_U32)
    ctr[:, 2] = counter
    ctr[:, 3] = stream
    return ctr


def uniform(n: int, seed: int, stream: int = 0, counter: int = 0) -> np.ndarray:
    """Twin of primitives.uniform: n float32 uniforms in (0, 1), bit-exact."""
    words = philox4x32_10(flat_counters(n, counter, stream), seed_key(seed)).reshape(-1)[:n]
    return u01_from_u32(words)


def normal(n: int, seed: int, stream: int = 0, counter: int = 0) -> np.ndarray:
    """Twin of primitives.normal (float64 Box-Muller of the same uniforms, rounded to float32)."""
    nb = (int(n) + 3) // 4
    return box_muller(uniform(4 * nb, seed, stream, counter))[:n]


# =============================================================================================================
# scan.cl -- Blelloch tree prefix sums
# =============================================================================================================
def blelloch_scan(x, inclusive: bool = True, op: str = "add") -> np.ndarray:
    """Prefix sums in exactly the kernel's order: one Blelloch tree over x zero-padded to a power of two.

    ``op="max"`` (uint32 only, identity 0) is the twin of scan.cl built with SCAN_OP_MAX=1.

    float32: every addition is a float32 addition of the same two operands as in scan.cl, so the result is
    bit-identical to the kernel for every power-of-two work-group size.  int32 / uint32: computed on the uint32
    bit pattern, wrapping modulo 2^32 (equal to ``np.cumsum(x, dtype=x.dtype)``).

    Error bound (float32).  Let m = ceil(log2 n).  An element in a tree node of height h passes through h
    roundings while that node's sum is formed, one when the node joins the running value of the down-sweep and
    at most h more there (the running value is only added to at lower heights), so <= 2h + 1 <= 2m - 1; the
    inclusive add makes it 2m.  The standard bound gives |err_i| <= gamma_2m * sum_{j<=i} |x_j| with
    gamma_k = k u / (1 - k u), u = 2^-24, and gamma_2m <= (2m + 1) u for any n <= 2^22.
    """
    x = np.asarray(x)
    if x.ndim != 1:
        raise ValueError("blelloch_scan takes a 1-D array")
    n = x.size
    if x.dtype == np.float32:
        work_dtype = _F32
        a_in = x
    elif x.dtype in (np.int32, np.uint32):
        work_dtype = _U32
        a_in = x.view(_U32)
    else:
        raise ValueError(f"blelloch_scan: dtype {x.dtype} is not float32, int32 or uint32")
    if op == "max" and x.dtype != np.uint32:
        raise ValueError("blelloch_scan: op='max' needs uint32")
    comb = np.maximum if op == "max" else np.add
    if n == 0:
        return x.copy()
    big = 1 << max(0, (n - 1).bit_length())
    a = np.zeros(big, dtype=work_dtype)
    a[:n] = a_in
    step = 1
    while step < big:  # up-sweep: a[right] += a[left]
        a[2 * step - 1::2 * step] = comb(a[2 * step - 1::2 * step], a[step - 1::2 * step])
        step *= 2
    a[big - 1] = 0
    while step > 1:  # down-sweep: left <- parent, right <- parent + left
        step //= 2
        left = a[step - 1::2 * step].copy()
        a[step - 1::2 * step] = a[2 * step - 1::2 * step]
        a[2 * step - 1::2 * step] = comb(a[2 * step - 1::2 * step], left)
    out = a[:n]
    if inclusive:
        out = comb(out, a_in)
    out = np.ascontiguousarray(out, dtype=work_dtype)
    return out.view(x.dtype) if work_dtype is _U32 else out


def scan_error_bound(x) -> np.ndarray:
    """Per-element bound (float64) on |inclusive float32 scan - exact prefix sum|, see blelloch_scan."""
    x = np.asarray(x, dtype=np.float64)
    m = max(0, (x.size - 1).bit_length())
    return (2 * m + 1) * 2.0 ** -24 * np.cumsum(np.abs(x))


# =============================================================================================================
# reduce.cl -- portable weight exponential, segmented max / argmin / weight sums / log-sum-exp
# =============================================================================================================
from .layout import FLAG_ALL_NEGINF as REDUCE_FLAG_ALL_NEGINF  # noqa: E402  (one source: clpfpso/layout.py)
from .layout import FLAG_NAN as REDUCE_FLAG_NAN  # noqa: E402
from .layout import FLAG_POSINF as REDUCE_FLAG_POSINF  # noqa: E402
REDUCE_FLAG_UNUSABLE = REDUCE_FLAG_POSINF | REDUCE_FLAG_ALL_NEGINF

_EXP_L2E = _f32("0x1.715476p+0")
_EXP_LN2_HI = _f32("0x1.63p-1")
_EXP_LN2_LO = _f32("-0x1.bd0106p-13")
_EXP_C = [_f32(h) for h in ("0x1.a01a02p-13", "0x1.6c16c2p-10", "0x1.111112p-7", "0x1.555556p-5",
                            "0x1.555556p-3", "0x1.0p-1", "0x1.0p+0", "0x1.0p+0")]


def exp_weight(x) -> np.ndarray:
    """Twin of clpfpso_exp_weight (reduce.cl): exp(x) for x <= 0, bit-identical to the kernel.

    x < -87 (and NaN) -> 0; x > 0 is clamped to 0.  Same float32 operations in the same order.
    """
    x = np.asarray(x, dtype=_F32)
    with np.errstate(invalid="ignore", over="ignore"):
        keep = x >= _F32(-87.0)
        xc = np.where(keep, np.minimum(x, _F32(0.0)), _F32(0.0)).astype(_F32)
        k = np.rint(xc * _EXP_L2E).astype(_F32)
        r = (xc - k * _EXP_LN2_HI).astype(_F32)
        r = (r - k * _EXP_LN2_LO).astype(_F32)
        p = _EXP_C[0]
        for c in _EXP_C[1:]:
            p = (p * r).astype(_F32) + c
        scale = ((k.astype(np.int32) + 127).astype(_U32) << _U32(23)).view(_F32)
        y = (p * scale).astype(_F32)
    return np.where(keep, y, _F32(0.0)).astype(_F32)


def segmented_max(values, segment: int):
    """Per segment: max of non-NaN values (-inf if none) and flags (NAN, POSINF bits)."""
    v = np.asarray(values, dtype=_F32)
    out_m, out_f = [], []
    for lo in range(0, v.size, segment):
        s = v[lo:lo + segment]
        nan = np.isnan(s)
        m = _F32(s[~nan].max()) if (~nan).any() else _F32(-np.inf)
        out_m.append(m)
        out_f.append((REDUCE_FLAG_NAN if nan.any() else 0) | (REDUCE_FLAG_POSINF if m == np.inf else 0))
    return np.array(out_m, dtype=_F32), np.array(out_f, dtype=_U32)


def weight_max_flags(log_weights):
    """(max, flags) of a whole log-weight set as the two-pass device reduction gives them."""
    m, f = segmented_max(log_weights, max(1, np.asarray(log_weights).size))
    flags = int(f[0]) | (REDUCE_FLAG_ALL_NEGINF if m[0] == -np.inf else 0)
    return m[0], flags


def weights(log_weights) -> np.ndarray:
    """Twin of clpfpso_weight over a set: w = exp_weight(lw - max), NaN -> 0; all ones when unusable."""
    lw = np.asarray(log_weights, dtype=_F32)
    m, flags = weight_max_flags(lw)
    if flags & REDUCE_FLAG_UNUSABLE:
        return np.ones(lw.size, dtype=_F32)
    with np.errstate(invalid="ignore"):
        return np.where(np.isnan(lw), _F32(0.0), exp_weight((lw - m).astype(_F32))).astype(_F32)


def segmented_argmin(values, segment: int):
    """Per segment: global index of the minimum (NaN as +inf, ties -> lowest index) and that minimum."""
    v = np.asarray(values, dtype=_F32)
    v = np.where(np.isnan(v), _F32(np.inf), v)
    idx, val = [], []
    for lo in range(0, v.size, segment):
        j = lo + int(np.argmin(v[lo:lo + segment]))  # argmin returns the first occurrence
        idx.append(j)
        val.append(v[j])
    return np.array(idx, dtype=np.int32), np.array(val, dtype=_F32)


def ess(log_weights) -> float:
    """Effective sample size (sum w)^2 / sum w^2 of the kernel's weights, summed in float64."""
    w = weights(log_weights).astype(np.float64)
    return float(w.sum() ** 2 / np.square(w).sum())


def segmented_logsumexp(values, segment: int) -> np.ndarray:
    """Per segment log(sum exp(v)) in float64 (NaN as -inf; all -inf -> -inf; +inf -> +inf), as float32."""
    v = np.asarray(values, dtype=np.float64)
    out = []
    for lo in range(0, v.size, segment):
        s = v[lo:lo + segment]
        s = s[~np.isnan(s)]
        m = s.max() if s.size else -np.inf
        out.append(m if not np.isfinite(m) else m + np.log(np.exp(s - m).sum()))
    return np.array(out, dtype=_F32)


# =============================================================================================================
# search.cl -- binary search and resampling
# =============================================================================================================
from .layout import RESAMPLE_SCHEMES  # noqa: E402,F401  (search.cl scheme codes)


def upper_bound(a, v) -> np.ndarray:
    """The kernel's binary search, vectorised: the same probes as std::upper_bound (count of a[j] <= v).

    For sorted ``a`` this equals ``np.searchsorted(a, v, side="right")``; for an unsorted array it still equals
    the kernel's answer, which matters only for float CDFs that dip by an ulp.
    """
    a = np.asarray(a)
    v = np.asarray(v)
    lo = np.zeros(v.shape, dtype=np.int64)
    length = np.full(v.shape, a.size, dtype=np.int64)
    while True:
        active = length > 0
        if not active.any():
            return lo
        half = length >> 1
        mid = lo + half
        go_right = active & (a[np.minimum(mid, a.size - 1)] <= v)
        lo = np.where(go_right, mid + 1, lo)
        length = np.where(active, np.where(go_right, length - half - 1, half), 0)


def searchsorted_clamped(a, v) -> np.ndarray:
    """Twin of search_sorted: upper_bound clamped to n - 1, int32."""
    return np.minimum(upper_bound(a, v), np.asarray(a).size - 1).astype(np.int32)


def resample_cdf(w) -> np.ndarray:
    """Twin of scan + resample_normalise: inclusive Blelloch scan of w, / last entry (last = 1), < FLT_MIN -> 0."""
    cdf = blelloch_scan(np.asarray(w, dtype=_F32), inclusive=True)
    c = (cdf / cdf[-1]).astype(_F32)  # IEEE division, as the kernel built with correctly rounded divide
    c[-1] = _F32(1.0)
    c[c < np.finfo(_F32).tiny] = _F32(0.0)
    return c


def resample_uniforms(seed: int, n_out: int, scheme: str, counter: int = 0, stream: int = 1) -> np.ndarray:
    """The raw uniforms U the kernel draws: U_i from ctr (0, i, counter, stream) word x; systematic: only U_0."""
    m = 1 if scheme == "systematic" else int(n_out)
    ctr = np.zeros((m, 4), dtype=_U32)
    ctr[:, 1] = np.arange(m, dtype=_U32)
    ctr[:, 2] = counter
    ctr[:, 3] = stream
    return u01_from_u32(philox4x32_10(ctr, seed_key(seed))[:, 0])


def resample_positions(uniforms, scheme: str, n_out: int) -> np.ndarray:
    """Search positions from raw uniforms: multinomial U_i; stratified (i + U_i)/M; systematic (i + U_0)/M."""
    u = np.asarray(uniforms, dtype=_F32).reshape(-1)
    if scheme == "multinomial":
        return u[:n_out].copy()
    i = np.arange(n_out, dtype=_F32)
    base = np.full(n_out, u[0], dtype=_F32) if scheme == "systematic" else u[:n_out]
    return ((i + base).astype(_F32) / _F32(n_out)).astype(_F32)


def resample(log_weights, scheme: str, uniforms, n_out: int | None = None) -> np.ndarray:
    """Twin of primitives.Resampler: indices (int32) for the given raw uniforms (see resample_uniforms).

    Same float32 steps as the device: portable exp weights, Blelloch CDF, IEEE division, kernel binary search,
    then a pick of weight 0 (a rounding sliver of the CDF) moves to the previous non-zero-weight particle.
    """
    lw = np.asarray(log_weights, dtype=_F32)
    n_out = lw.size if n_out is None else int(n_out)
    w = weights(lw)
    c = resample_cdf(w)
    j = searchsorted_clamped(c, resample_positions(uniforms, scheme, n_out))
    prev = np.maximum.accumulate(np.where(w > 0, np.arange(1, w.size + 1), 0))  # = the device's max-scan
    zero = (w[j] == 0) & (prev[j] > 0)
    return np.where(zero, prev[j] - 1, j).astype(np.int32)


# =============================================================================================================
# fitness_project.cl + raster.cl -- trapezoid projection, rasterisation, fitness terms (clpfpso/fitness.py)
# =============================================================================================================
import warnings  # noqa: E402  (this section's own import; the top of the file belongs to its owner)

from .layout import FIT_NSEG as FITNESS_NSEG  # noqa: E402
from .layout import FIT_NTRAP as FITNESS_NTRAP  # noqa: E402
from .body import SEGMENT_PARENT as _SEGMENT_PARENT  # noqa: E402

#: parent of each trapezoid slot (raster.cl FIT_SEG_PARENT): the body's segments, and the skirt panel hangs from
#: the pelvis
FITNESS_SLOT_PARENT = tuple(_SEGMENT_PARENT) + (0,)


def _turn(a, b, c):
    return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])


def _is_convex(q):
    t = np.stack([_turn(q[..., j, :], q[..., (j + 1) % 4, :], q[..., (j + 2) % 4, :]) for j in range(4)])
    return np.all(t >= 0, axis=0) | np.all(t <= 0, axis=0)


def fitness_convex_quad(q) -> np.ndarray:
    """Twin of fitness_project.cl fit_convex_quad: the quads ``q`` ``(..., 4, 2)`` with their corners in a convex
    cyclic order (the first convex one of the orders 0123, 0132, 0213; else the triangle of the three corners
    around the fourth, its last corner repeated)."""
    q = np.asarray(q, dtype=np.float64)
    out = q.copy()
    done = _is_convex(q)
    for order in ((0, 1, 3, 2), (0, 2, 1, 3)):
        qo = q[..., list(order), :]
        pick = ~done & _is_convex(qo)
        out[pick] = qo[pick]
        done |= pick
    for k in range(4):
        a, b, c = ((k + 1) % 4, (k + 2) % 4, (k + 3) % 4)
        t = np.stack([_turn(q[..., a, :], q[..., b, :], q[..., k, :]), _turn(q[..., b, :], q[..., c, :], q[..., k, :]),
                      _turn(q[..., c, :], q[..., a, :], q[..., k, :])])
        pick = ~done & (np.all(t >= 0, axis=0) | np.all(t <= 0, axis=0))
        out[pick] = q[..., [a, b, c, c], :][pick]
        done |= pick
    return out


def skirt_panel_points(E, hem: float) -> np.ndarray:
    """The skirt panel's corners ``(n, 4, 3)`` (left hip, right hip, right hem point, left hem point; clpfpso/body.py
    "Skirt panel") from segment endpoints ``E`` ``(n, 11, 2, 3)``."""
    def hem_point(thigh, shank):
        if hem <= 1.0:
            return E[:, thigh, 0] + hem * (E[:, thigh, 1] - E[:, thigh, 0])
        return E[:, shank, 0] + (hem - 1.0) * (E[:, shank, 1] - E[:, shank, 0])
    return np.stack([E[:, 7, 0], E[:, 9, 0], hem_point(9, 10), hem_point(7, 8)], axis=1)


def skirt_cone_axis(E, hem: float, radii) -> tuple:
    """The skirt cone's ``(c0 (n, 3), c1 (n, 3), rtop (n,))`` (top centre, hem centre, top radius; clpfpso/body.py
    "Skirt cone", fitness_project.cl fit_skirt_cone) from segment endpoints ``E`` ``(n, 11, 2, 3)`` and the body's
    ``radii`` ``(11, 2)``."""
    A, B = E[:, :, 0], E[:, :, 1]
    seg = np.linalg.norm(B - A, axis=-1)  # (n, 11)
    lt, ls = 0.5 * (seg[:, 7] + seg[:, 9]), 0.5 * (seg[:, 8] + seg[:, 10])
    L = hem * lt if hem <= 1.0 else lt + (hem - 1.0) * ls

    def unit(v):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)
    down = unit(A[:, 0] - B[:, 0])
    v = down + 0.5 * (unit(B[:, 7] - A[:, 7]) + unit(B[:, 9] - A[:, 9]))
    vv = np.sum(v * v, -1, keepdims=True)
    u = np.where(vv > 1e-6, v / np.sqrt(np.where(vv > 0, vv, 1.0)), down)
    c0 = 0.5 * (A[:, 7] + A[:, 9])
    rtop = 0.5 * np.linalg.norm(A[:, 9] - A[:, 7], axis=-1) + 0.5 * (radii[7][0] + radii[9][0])
    return c0, c0 + L[:, None] * u, rtop


def _cone_corners(A, B, r1, r2, center):
    """fitness_project.cl fit_cone_corners: the world corners ``(..., 4, 3)`` ``A + r1 n, A - r1 n, B - r2 n,
    B + r2 n`` of cones ``A -> B`` (``(..., 3)``; radii broadcast as ``(..., 1)``) seen from ``center``."""
    ab = B - A
    ac = np.asarray(center, dtype=np.float64) - A
    nn = np.cross(ab, ac)
    deg = ~(np.sum(nn * nn, -1) > 1e-12 * np.sum(ab * ab, -1) * np.sum(ac * ac, -1))
    if deg.any():  # cone pointing at the camera: n along AC x (world axis least aligned with AC)
        m = np.abs(ac)
        axis = np.where(m[..., 0] <= np.minimum(m[..., 1], m[..., 2]), 0,
                        np.where(m[..., 1] <= m[..., 2], 1, 2))
        e = np.eye(3)[axis]
        nn = np.where(deg[..., None], np.cross(ac, e), nn)
    nrm = nn / np.linalg.norm(nn, axis=-1, keepdims=True)
    return np.stack([A + r1 * nrm, A - r1 * nrm, B - r2 * nrm, B + r2 * nrm], axis=-2)


def _bounds(uv, cw: int, ch: int):
    """fitness_project.cl fit_trap_range: column range and whether the corners' box holds a pixel centre."""
    umin, umax = np.nanmin(uv[..., 0], -1), np.nanmax(uv[..., 0], -1)
    vmin, vmax = np.nanmin(uv[..., 1], -1), np.nanmax(uv[..., 1], -1)
    x0 = np.maximum(np.ceil(np.clip(umin, -1, cw)), 0)
    x1 = np.minimum(np.floor(np.clip(umax, -1, cw)), cw - 1)
    y0 = np.maximum(np.ceil(np.clip(vmin, -1, ch)), 0)
    y1 = np.minimum(np.floor(np.clip(vmax, -1, ch)), ch - 1)
    return x0, x1, (x0 <= x1) & (y0 <= y1)


def fitness_trapezoids(body, cameras, states, width: int, height: int) -> dict:
    """Twin of fitness_project.cl in float64: the projected trapezoids of every (particle, camera, slot).

    Returns a dict of arrays with leading shape ``(n, C, 12)`` in slot order (not sorted): the 11 segments,
    then the skirt panel (slot 11; empty unless ``body.skirt_hem`` > 0; the skirt cone when ``body.skirt_flare``
    > 0, :func:`skirt_cone_axis`, its corners by the segments' rule).
    ``corners`` ``(..., 4, 2)`` pixels of ``A + r1 n, A - r1 n, B - r2 n, B + r2 n`` (the panel's: its four
    points in a convex order, :func:`fitness_convex_quad`; NaN where a corner is invalid), ``ok`` (every corner
    valid for the camera; an empty panel is ok), ``x0``, ``x1`` (column range; x0 > x1 when empty),
    ``drawable`` (ok and the corners' bounding box holds a pixel centre of the image), ``depth`` (camera z of
    (A + B) / 2; the panel's: of its four points' mean), and ``order`` ``(n, C, 12)``: the slot indices front to
    back as the record stores them (drawable by depth, ties by index, then the others in slot order).
    """
    with np.errstate(invalid="ignore", over="ignore"):  # non-finite states give NaN endpoints
        E = np.asarray(body.forward(states), dtype=np.float64)  # (n, 11, 2, 3)
    A, B = E[:, :, 0], E[:, :, 1]
    r = np.asarray(body.radii, dtype=np.float64)
    hem = float(getattr(body, "skirt_hem", 0.0))
    n = E.shape[0]
    C = len(cameras)
    out = {k: np.zeros((n, C, FITNESS_NTRAP) + s, dtype=dt) for k, s, dt in (
        ("corners", (4, 2), np.float64), ("ok", (), bool), ("x0", (), np.int64), ("x1", (), np.int64),
        ("drawable", (), bool), ("depth", (), np.float64), ("order", (), np.int64))}
    out["ok"][..., FITNESS_NSEG] = True  # an empty panel slot: not drawable, not dropped
    flare = float(getattr(body, "skirt_flare", 0.0))
    panel = skirt_panel_points(E, hem) if hem > 0 and not flare > 0 else None
    cone = skirt_cone_axis(E, hem, r) if hem > 0 and flare > 0 else None

    def skirt_points(cam):
        """The skirt slot's four world points (n, 4, 3) as ``cam`` sees them (a cone's depend on the camera),
        None without a skirt."""
        return panel if cone is None else _cone_corners(cone[0], cone[1], cone[2][:, None], flare, cam.center)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN corners of a non-finite state
        for c, cam in enumerate(cameras):
            P = _cone_corners(A, B, r[None, :, 0:1], r[None, :, 1:2], cam.center)  # (n, 11, 4, 3)
            uv, valid = cam.project(P, return_valid=True)
            ok = valid.all(-1)
            # the camera's own size on the canvas (a mixed rig; fitness_project.cl's cw, ch)
            cw, ch = min(int(cam.width), width), min(int(cam.height), height)
            x0, x1, inside = _bounds(uv, cw, ch)
            drawable = ok & inside
            depth = cam.depth(0.5 * (A + B))
            out["corners"][:, c, :FITNESS_NSEG] = uv
            out["ok"][:, c, :FITNESS_NSEG] = ok
            out["x0"][:, c, :FITNESS_NSEG] = np.where(drawable, x0, 0)
            out["x1"][:, c, :FITNESS_NSEG] = np.where(drawable, x1, -1)
            out["drawable"][:, c, :FITNESS_NSEG] = drawable
            out["depth"][:, c, :FITNESS_NSEG] = np.where(np.isfinite(depth), depth, 0.0)
            pts = skirt_points(cam)
            if pts is not None:
                puv, pvalid = cam.project(pts, return_valid=True)  # (n, 4, 2)
                pok = pvalid.all(-1)
                puv = np.where(pok[:, None, None], fitness_convex_quad(np.nan_to_num(puv)), puv)
                px0, px1, pin = _bounds(puv, cw, ch)
                pdraw = pok & pin
                pdepth = cam.depth(pts.mean(axis=1))
                s_ = FITNESS_NSEG
                out["corners"][:, c, s_] = puv
                out["ok"][:, c, s_] = pok
                out["x0"][:, c, s_] = np.where(pdraw, px0, 0)
                out["x1"][:, c, s_] = np.where(pdraw, px1, -1)
                out["drawable"][:, c, s_] = pdraw
                out["depth"][:, c, s_] = np.where(np.isfinite(pdepth), pdepth, 0.0)
            key = np.where(out["drawable"][:, c], out["depth"][:, c], np.inf)
            out["order"][:, c] = np.argsort(key, axis=-1, kind="stable")
    return out


def fitness_rasterize(corners, width: int, height: int) -> np.ndarray:
    """Model mask ``(H, W)`` bool of quads ``corners`` ``(k, 4, 2)`` (pixels; pixel centres at integers).

    Pixel ``(x, y)`` is set when the point ``(x, y)`` lies inside or on the boundary of triangle
    ``(q0, q1, q2)`` or ``(q0, q2, q3)`` of a quad: a per-pixel sign test of the three edge cross products.
    """
    return fitness_rasterize_ranks(corners, width, height) >= 0


def fitness_rasterize_ranks(corners, width: int, height: int) -> np.ndarray:
    """Front-most quad per pixel ``(H, W)`` int64: the index ``k`` of the first quad of ``corners`` ``(k, 4,
    2)`` (given front to back, as the record stores them) that covers the pixel, -1 where none does (the
    pixel rule of :func:`fitness_rasterize`, whose mask is ``ranks >= 0``)."""
    rank = np.full((height, width), -1, dtype=np.int64)
    for k, q in enumerate(np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)):
        if not np.all(np.isfinite(q)):
            continue
        xa = max(int(np.ceil(q[:, 0].min())), 0)
        xb = min(int(np.floor(q[:, 0].max())), width - 1)
        ya = max(int(np.ceil(q[:, 1].min())), 0)
        yb = min(int(np.floor(q[:, 1].max())), height - 1)
        if xa > xb or ya > yb:
            continue
        py, px = np.mgrid[ya:yb + 1, xa:xb + 1].astype(np.float64)
        hit = np.zeros(px.shape, dtype=bool)
        for tri in ((0, 1, 2), (0, 2, 3)):
            d = []
            for i in range(3):
                a, b = q[tri[i]], q[tri[(i + 1) % 3]]
                d.append((b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0]))
            d = np.stack(d)
            hit |= np.all(d >= 0, axis=0) | np.all(d <= 0, axis=0)
        view = rank[ya:yb + 1, xa:xb + 1]
        view[hit & (view < 0)] = k  # nearer quads came first: only pixels not covered yet
    return rank


def fitness_outline(mask, size=None, ranks=None, rank_segments=None, silhouette=None) -> np.ndarray:
    """Outline ``(..., H, W)`` bool of model masks: model pixels with a 4-neighbour inside the image that is
    not a model pixel (pixels outside the image count as model).  ``size = (w, h)``: the image is only the
    top-left w x h of the canvas (a camera of a mixed rig): the rest counts as outside.

    ``ranks`` (same shape, :func:`fitness_rasterize_ranks`, -1 off the model): the outline with internal
    contours (clpfpso/fitness.py, ``contours="internal"``): also the model pixels with a 4-neighbour inside
    the image whose front-most quad comes later in the order (a larger rank).  ``rank_segments`` (``(..., k)``,
    the segment of each rank, -1 padding): contours="internal_nonadjacent": not where the two pixels' segments
    meet at a joint (one is the other's parent, :data:`FITNESS_SLOT_PARENT`).  ``silhouette`` (``(H, W)``,
    broadcast; contours="exposed", no ranks): only the outline pixels with a 4-neighbour inside the image that
    is neither model nor silhouette."""
    m = np.asarray(mask, dtype=bool)
    sil = None if silhouette is None else np.broadcast_to(np.asarray(silhouette) != 0, m.shape)
    if sil is not None and ranks is not None:
        raise ValueError("the exposed outline is an outer-outline mode: no ranks")
    if size is not None:
        w, h = int(size[0]), int(size[1])
        out = np.zeros_like(m)
        out[..., :h, :w] = fitness_outline(m[..., :h, :w], None,
                                           None if ranks is None else np.asarray(ranks)[..., :h, :w], rank_segments,
                                           None if sil is None else sil[..., :h, :w])
        return out
    pads = [(0, 0)] * (m.ndim - 2) + [(1, 1), (1, 1)]
    pad = np.pad(m, pads, constant_values=True)
    nbrs = (pad[..., :-2, 1:-1], pad[..., 2:, 1:-1], pad[..., 1:-1, :-2], pad[..., 1:-1, 2:])  # up, down, left, right
    if sil is not None:
        spad = np.pad(sil, pads, constant_values=True)  # outside the image is model anyway
        snbrs = (spad[..., :-2, 1:-1], spad[..., 2:, 1:-1], spad[..., 1:-1, :-2], spad[..., 1:-1, 2:])
        exposed = np.zeros_like(m)
        for a, b in zip(nbrs, snbrs):
            exposed |= ~a & ~b
        return m & exposed
    interior = nbrs[0] & nbrs[1] & nbrs[2] & nbrs[3]
    out = m & ~interior
    if ranks is not None:
        r = np.asarray(ranks, dtype=np.int64)
        rp = np.pad(r, pads, constant_values=-1)  # outside the image: never a farther part
        sl = ((slice(None, -2), slice(1, -1)), (slice(2, None), slice(1, -1)), (slice(1, -1), slice(None, -2)),
              (slice(1, -1), slice(2, None)))  # up, down, left, right
        farther = np.zeros(r.shape, dtype=bool)
        if rank_segments is None:
            for a, b in sl:
                farther |= rp[..., a, b] > r
        else:
            par = np.append(np.asarray(FITNESS_SLOT_PARENT), -2)  # par[-1] = -2: off the model has no parent
            sp = _segments_of(rp, rank_segments)  # -1 off the model
            s0 = sp[..., 1:-1, 1:-1]
            for a, b in sl:
                sq = sp[..., a, b]
                joint = (s0 >= 0) & (sq >= 0) & ((par[s0] == sq) | (par[sq] == s0))
                farther |= (rp[..., a, b] > r) & ~joint
        out |= m & farther
    return out


def _segments_of(ranks, rank_segments) -> np.ndarray:
    """Segment map of rank maps ``(..., H, W)`` (-1 off the model) from ``rank_segments`` ``(..., k)``."""
    r = np.asarray(ranks, dtype=np.int64)
    rs = np.asarray(rank_segments, dtype=np.int64)
    rs = np.broadcast_to(rs, r.shape[:-2] + rs.shape[-1:])
    lut = np.concatenate([rs, np.full(rs.shape[:-1] + (1,), -1)], -1)  # rank -1 -> the last entry, -1
    b = int(np.prod(r.shape[:-2], dtype=np.int64))
    return np.take_along_axis(lut.reshape(b, -1), r.reshape(b, -1), 1).reshape(r.shape)


def fitness_terms(masks, silhouettes, edge_dist, sizes=None, ranks=None, rank_segments=None,
                  exposed: bool = False) -> dict:
    """Terms of masks ``(n, C, H, W)`` against silhouettes / edge_dist ``(C, H, W)``: ``area``, ``overlap``,
    ``outline`` (int64, (n, C)) and ``edge`` (float64 sum of edge_dist over the outline); ``sizes``: each
    camera's ``(w, h)`` on the canvas (default: the whole canvas); ``ranks`` ``(n, C, H, W)``: the outline
    with internal contours and ``rank_segments`` ``(n, C, k)`` without the joints' (:func:`fitness_outline`);
    ``exposed``: the outline's exposed pixels only (contours="exposed")."""
    m = np.asarray(masks, dtype=bool)
    s = np.asarray(silhouettes) != 0
    e = np.asarray(edge_dist, dtype=np.float64)
    if sizes is None:
        o = fitness_outline(m, None, ranks, rank_segments, s[None] if exposed else None)
    else:
        o = np.stack([fitness_outline(m[:, c], sz, None if ranks is None else ranks[:, c],
                                      None if rank_segments is None else rank_segments[:, c],
                                      s[c] if exposed else None)
                      for c, sz in enumerate(sizes)], axis=1)
    return {"area": m.sum((-2, -1)).astype(np.int64), "overlap": (m & s[None]).sum((-2, -1)).astype(np.int64),
            "outline": o.sum((-2, -1)).astype(np.int64), "edge": (o * e[None]).sum((-2, -1))}


def fitness_colour(segments, silhouettes, colour_bins, levels) -> np.ndarray:
    """The colour term's level sum ``(n, C)`` int64 (raster.cl FIT_COLOUR, clpfpso/appearance.py): over the
    model pixels inside the silhouette, ``levels[group, class]`` of the group of the pixel's front-most slot
    (``segments`` ``(n, C, H, W)``, -1 off the model; :data:`clpfpso.appearance.SEGMENT_GROUP`) and the pixel's
    colour class (``colour_bins`` ``(C, H, W)``)."""
    from .appearance import SEGMENT_GROUP
    seg = np.asarray(segments, dtype=np.int64)
    sil = np.asarray(silhouettes) != 0
    bins = np.asarray(colour_bins, dtype=np.int64)
    lv = np.asarray(levels, dtype=np.int64)
    grp = np.append(np.asarray(SEGMENT_GROUP, np.int64), -1)[seg]  # -1 off the model
    on = (grp >= 0) & sil[None]
    val = lv[np.where(on, grp, 0), np.broadcast_to(bins[None], seg.shape)]
    return np.where(on, val, 0).sum((-2, -1)).astype(np.int64)


def colour_planes(colour_bins, silhouettes, table) -> np.ndarray:
    """colour.cl colour_planes: ``(C, P, ceil(H / 32), W)`` uint32, plane p of camera c the per-column bit words
    (clpfpso.fitness.pack_columns' order: bit b of word ``[w, x]`` is row ``32 w + b``) of the silhouette pixels
    whose class k has bit p of ``table[k]`` set (``table`` ``(NBINS,)`` uint32: ColourModel.plane_bits, P = 32)."""
    from .fitness import pack_columns
    bins = np.asarray(colour_bins, dtype=np.int64)
    sil = np.asarray(silhouettes) != 0
    t = np.asarray(table, dtype=np.uint32)
    word = np.where(sil & (bins < t.size), t[np.minimum(bins, t.size - 1)], np.uint32(0)).astype(np.uint32)
    return np.stack([pack_columns((word >> np.uint32(p)) & np.uint32(1)) for p in range(32)], axis=1)


def fitness_from_terms(area, overlap, outline, edge, silhouette_area, w1: float = 1.0, w2: float = 1.0,
                       balance: float = 0.5, colour=None, w3: float = 0.0, n_levels: int = 1):
    """f_cam = 1 - f1^w1 f2^w2 f3^w3 (float64), f1 = balance |M&S|/|M| + (1 - balance) |M&S|/|S|, with the edge
    cases of clpfpso/fitness.py: |M| = 0 -> 1; |S| = 0 -> f1 = 0; |O| = 0 -> f2 = 0; x^0 = 1.  ``colour``: the
    colour term's level sum (:func:`fitness_colour`; None: no colour term), f3 = colour / (n_levels |M&S|),
    0 when |M&S| = 0."""
    area, overlap, outline = (np.asarray(a, dtype=np.float64) for a in (area, overlap, outline))
    edge = np.asarray(edge, dtype=np.float64)
    S = np.asarray(silhouette_area, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        f1 = np.where(S > 0, balance * (overlap / np.maximum(area, 1)) + (1.0 - balance) * (overlap / np.maximum(S, 1)),
                      0.0)
        f2 = np.where(outline > 0, np.clip(1.0 - edge / np.maximum(outline, 1), 0.0, 1.0), 0.0)
    p1 = np.ones_like(f1) if w1 == 0 else f1 ** w1
    p2 = np.ones_like(f2) if w2 == 0 else f2 ** w2
    p3 = np.ones_like(f1)
    if colour is not None and w3 != 0:
        col = np.asarray(colour, dtype=np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            f3 = np.where(overlap > 0, np.clip(col / (n_levels * np.maximum(overlap, 1)), 0.0, 1.0), 0.0)
        p3 = f3 ** w3
    return np.where(area > 0, 1.0 - p1 * p2 * p3, 1.0)


def fitness_ranks(tz: dict, cameras, width: int, height: int):
    """``(ranks, rank_segments)`` of the trapezoids ``tz`` (:func:`fitness_trapezoids`) on a ``width`` x
    ``height`` canvas: ``ranks`` ``(n, C, H, W)`` int64, the rank of each pixel's front-most drawable trapezoid
    in the front-to-back order (-1 off the model; each camera's image at its own size), and ``rank_segments``
    ``(n, C, FITNESS_NTRAP)``, the slot of each rank (-1 padding)."""
    n, C = tz["corners"].shape[:2]
    ranks = np.full((n, C, height, width), -1, dtype=np.int64)
    rank_segments = np.full((n, C, FITNESS_NTRAP), -1, dtype=np.int64)
    for p in range(n):
        for c in range(C):
            order = tz["order"][p, c]
            d = order[tz["drawable"][p, c][order]]  # drawable segments, front to back
            rank_segments[p, c, :len(d)] = d
            cw, ch = min(cameras[c].width, width), min(cameras[c].height, height)  # the camera's own size
            ranks[p, c, :ch, :cw] = fitness_rasterize_ranks(tz["corners"][p, c][d], cw, ch)
    return ranks, rank_segments


def fitness_segments(body, cameras, states, width: int, height: int) -> np.ndarray:
    """Front-most trapezoid slot per pixel ``(n, C, H, W)`` int64 (-1 off the model) of ``states``, as the
    raster kernel labels its pixels (the colour term's labels)."""
    ranks, rank_segments = fitness_ranks(fitness_trapezoids(body, cameras, states, width, height), cameras,
                                         width, height)
    return _segments_of(ranks, rank_segments)


def fitness_reference(body, cameras, states, silhouettes, edge_dist, w1: float = 1.0, w2: float = 1.0,
                      mean_over: int | None = None, camera_weights=None, balance: float = 0.5,
                      contours: str = "outer", w3: float = 0.0, colour_levels=None, colour_bins=None) -> dict:
    """The whole fitness in numpy: trapezoids (Camera.project), per-pixel rasterisation, terms, f_cam, f.

    Returns ``fitness`` (n,), ``fcam`` (n, C), ``masks`` (n, C, H, W) bool, ``ranks`` (n, C, H, W) (the
    front-most drawable trapezoid's rank in the front-to-back order, -1 off the model), the ``terms`` and the
    ``trapezoids`` of :func:`fitness_trapezoids`.  ``mean_over`` defaults to the number of cameras;
    ``contours``: ``"outer"``, ``"internal"``, ``"internal_nonadjacent"`` or ``"exposed"`` (clpfpso/fitness.py).
    ``w3 > 0``: with the colour term of ``colour_levels`` (a ColourModel's ``levels``; None: every level at the
    top, f3 = 1) and ``colour_bins`` ``(C, H, W)`` (:func:`fitness_colour`; the terms then hold ``colour``)."""
    if contours not in ("outer", "internal", "internal_nonadjacent", "exposed"):
        raise ValueError("contours must be 'outer', 'internal', 'internal_nonadjacent' or 'exposed', "
                         f"got {contours!r}")
    sil = np.asarray(silhouettes)
    C, H, W = sil.shape
    tz = fitness_trapezoids(body, cameras, states, W, H)
    ranks, rank_segments = fitness_ranks(tz, cameras, W, H)
    masks = ranks >= 0
    t = fitness_terms(masks, sil, edge_dist, [(min(c.width, W), min(c.height, H)) for c in cameras],
                      None if contours in ("outer", "exposed") else ranks,
                      rank_segments if contours == "internal_nonadjacent" else None, exposed=contours == "exposed")
    S = (sil != 0).reshape(C, -1).sum(1)
    colour, nlev = None, 1
    if w3 > 0:
        from .appearance import LEVELS, NBINS, NGROUPS
        nlev = LEVELS
        lv = np.full((NGROUPS, NBINS), LEVELS) if colour_levels is None else colour_levels
        bins = np.zeros(sil.shape, np.int64) if colour_bins is None else colour_bins
        colour = t["colour"] = fitness_colour(_segments_of(ranks, rank_segments), sil, bins, lv)
    fcam = fitness_from_terms(t["area"], t["overlap"], t["outline"], t["edge"], S[None, :], w1, w2, balance,
                              colour, w3, nlev)
    cw = np.ones(C) if camera_weights is None else np.asarray(camera_weights, np.float64)
    fit = (fcam * cw[None, :]).sum(1) / (C if mean_over is None else mean_over)
    return {"fitness": fit, "fcam": fcam, "masks": masks, "ranks": ranks, "terms": t, "trapezoids": tz}


# =============================================================================================================
# trackers.cl -- particle moves of PF, PSO, PF-PSO and APF
# =============================================================================================================
from .layout import ITER_STRIDE as TRK_ITER_STRIDE  # noqa: E402


def trk_randoms(n: int, ndof: int, seed: int, frame: int, iteration: int, stream: int, block0: int = 0,
                normal: bool = False) -> np.ndarray:
    """(n, ndof) randoms of trackers.cl: particle i, DOF d uses word d % 4 of counter
    (block0 + d // 4, i, frame * 64 + iteration, stream); uniforms exact, normals by Box-Muller."""
    nb = (ndof + 3) // 4
    ctr = np.zeros((n, nb, 4), dtype=_U32)
    ctr[:, :, 0] = np.arange(nb, dtype=_U32)[None, :] + _U32(block0)
    ctr[:, :, 1] = np.arange(n, dtype=_U32)[:, None]
    ctr[:, :, 2] = _U32(frame * TRK_ITER_STRIDE + iteration)
    ctr[:, :, 3] = _U32(stream)
    u = u01_from_u32(philox4x32_10(ctr.reshape(-1, 4), seed_key(seed))).reshape(n, nb * 4)
    if normal:
        u = box_muller(u.reshape(-1)).reshape(n, nb * 4)
    return u[:, :ndof]


def trk_propagate(src, idx, sigma, scale, lower, upper, seed, frame, iteration, stream, n, drift=None) -> np.ndarray:
    """Twin of ``propagate``: x[i] = clamp(src[idx[i]] + drift + scale * sigma * N(0, 1)) (idx None: row i % rows;
    drift None: zeros)."""
    src = np.asarray(src, _F32).reshape(-1, len(sigma))
    rows = np.arange(n) % len(src) if idx is None else np.asarray(idx)
    g = trk_randoms(n, len(sigma), seed, frame, iteration, stream, normal=True)
    dr = np.zeros(len(sigma), _F32) if drift is None else np.asarray(drift, _F32)
    x = (src[rows] + dr) + _F32(scale) * np.asarray(sigma, _F32) * g
    return np.clip(x, np.asarray(lower, _F32), np.asarray(upper, _F32)).astype(_F32)


def trk_motion_update(est, last, vel, sigma, smooth, gain, adapt, cap, lower, upper, boost, corr=(0.0, 0.0)):
    """Twin of ``motion_update`` -> dict(last, vel, drift, center, spread) (float32); ``corr``: root x, y."""
    f = lambda a: np.asarray(a, _F32)  # noqa: E731
    est, last, vel, sigma = f(est), f(last), f(vel), f(sigma)
    c = np.zeros_like(est)
    c[:2] = f(corr)
    v = _F32(smooth) * vel + (_F32(1) - _F32(smooth)) * (est - last)
    drift = np.asarray(gain, _F32) * v + c   # gain: one number or one per DOF
    center = np.clip(est + drift, f(lower), f(upper))
    av = _F32(adapt) * v
    spread = _F32(boost) * np.minimum(np.sqrt(sigma * sigma + av * av), _F32(cap) * sigma)
    return {"last": est + c, "vel": v, "drift": drift, "center": center, "spread": spread.astype(_F32)}


def trk_motion_prior(x, f, center, spread, weight, free, dof_w=None) -> np.ndarray:
    """Twin of ``motion_prior``: f + weight * sum_d dof_w_d * max(0, |x - center| / (free * spread) - 1)^2
    (``dof_w`` None: all ones)."""
    x, c, s = (np.asarray(a, _F32) for a in (x, center, spread))
    w = np.ones(x.shape[1], _F32) if dof_w is None else np.asarray(dof_w, _F32)
    scale = _F32(free) * s
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(scale > 0, np.abs(x - c[None]) / scale[None] - _F32(1), _F32(0))
    return (np.asarray(f, _F32) + _F32(weight) * np.sum(w[None] * np.maximum(z, 0) ** 2, axis=1)).astype(_F32)


from .body import _limb_rotvec, _rot_axis  # noqa: E402  (the body's rotations: the same arithmetic)


def _trk_exp(w) -> np.ndarray:
    """Rodrigues in trackers.cl m3_exp's form ((1 - cos t) / t^2, not body._rotvec's half-angle one): its twin."""
    t = float(np.linalg.norm(w))
    a, b = (1.0, 0.5) if t < 1e-4 else (np.sin(t) / t, (1.0 - np.cos(t)) / (t * t))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    return np.eye(3) + a * K + b * (K @ K)


def _trk_log(R):
    """Rotation vectors ``(k, 3)`` of ``(k, 3, 3)`` rotations and a mask of the valid ones (not within 1e-3 rad
    of a half turn)."""
    t = np.arccos(np.clip(0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0), -1.0, 1.0))
    ok = t <= np.pi - 1e-3
    small = t < 1e-4
    f = np.where(small, 0.5, 0.5 * t / np.where(small | ~ok, 1.0, np.sin(t)))
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=-1)
    return f[:, None] * w, ok


def trk_tilt_rows(x, offsets, lower, upper, legs=(18, 22)) -> np.ndarray:
    """:func:`trk_tilt_row` of one state ``x`` for each ``(d_pitch, d_roll)`` of ``offsets``: ``(k, 26)``
    float64, the pelvis, torso and thigh rotations of ``x`` computed once for all of them (tilt_refine scores a
    grid of these every frame)."""
    x = np.asarray(x, np.float64)
    lo, hi = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
    d = np.asarray(offsets, np.float64).reshape(-1, 2)
    def euler(a, b, c, axes):
        return (_rot_axis(np.asarray(a, np.float64), axes[0]) @ _rot_axis(np.asarray(b, np.float64), axes[1])
                @ _rot_axis(np.asarray(c, np.float64), axes[2]))
    Rp = euler(x[3], x[4], x[5], (2, 1, 0))
    Rt = Rp @ euler(x[6], x[7], x[8], (1, 0, 2))
    out = np.repeat(x[None], len(d), axis=0)
    out[:, 4] = np.clip(x[4] + d[:, 0], lo[4], hi[4])
    out[:, 5] = np.clip(x[5] + d[:, 1], lo[5], hi[5])
    RqT = np.swapaxes(euler(np.full(len(d), x[3]), out[:, 4], out[:, 5], (2, 1, 0)), -1, -2)
    M = RqT @ Rt
    ang = np.stack([np.arctan2(M[:, 0, 2], M[:, 2, 2]), np.arcsin(np.clip(-M[:, 1, 2], -1.0, 1.0)),
                    np.arctan2(M[:, 1, 0], M[:, 1, 1])], axis=-1)
    out[:, 6:9] = np.clip(ang, lo[6:9], hi[6:9])
    for j, right in zip(legs, (False, True)):  # anatomical <-> rotation vector: _limb_rotvec is its own inverse
        U = Rp @ _trk_exp(_limb_rotvec(x[j:j + 3], right))
        w, ok = _trk_log(RqT @ U)
        an = np.clip(_limb_rotvec(w, right), lo[j:j + 3], hi[j:j + 3])
        out[ok, j:j + 3] = an[ok]
    return out


def trk_tilt_row(x, d_pitch: float, d_roll: float, lower, upper, legs=(18, 22)) -> np.ndarray:
    """Twin of ``tilt_row`` (float64; the kernel's float32 trigonometry agrees to
    tests/tolerances.TRK_TILT_ATOL): pelvis pitch += d_pitch and roll += d_roll (clamped), the torso's Y-X-Z
    angles and the hips' rotation vectors solved so that the torso and both thighs keep their world rotation,
    each clamped into its limits; a hip within 1e-3 rad of a half turn keeps its angles."""
    return trk_tilt_rows(x, [(d_pitch, d_roll)], lower, upper, legs)[0]


def trk_swap_sides(x, frac_legs, frac_arms, seed, frame, iteration, stream, limb0=(10, 14, 18, 22), width=4,
                   frac_jump=0.0, jump_scale=0.0, sigma=None, lower=None, upper=None, frac_tilt=0.0,
                   tilt_scale=0.0):
    """Twin of ``swap_sides``: particle i swaps its legs when u.x < frac_legs, its arms when u.y < frac_arms,
    u = uniforms of counter (0, i, frame * 64 + iteration, stream); then, when u.z < frac_jump, limb floor(4 u.w)
    of ``limb0`` moves by jump_scale * sigma * N(0, 1) (normals of counter block 1), clamped into the limits;
    then, when the first uniform of counter block 2 is < frac_tilt, :func:`trk_tilt_row` with tilt_scale times
    the first two normals of block 3."""
    x = np.array(x, _F32)
    u = trk_randoms(len(x), 4, seed, frame, iteration, stream)
    la, ra, ll, rl = limb0
    for sel, (p, q) in ((u[:, 0] < _F32(frac_legs), (ll, rl)), (u[:, 1] < _F32(frac_arms), (la, ra))):
        a, b = x[sel, p:p + width].copy(), x[sel, q:q + width].copy()
        x[sel, p:p + width], x[sel, q:q + width] = b, a
    jump = u[:, 2] < _F32(frac_jump)
    if jump.any():
        limb = np.minimum(3, np.floor(u[:, 3] * _F32(4)).astype(np.int64))
        g = trk_randoms(len(x), width, seed, frame, iteration, stream, block0=1, normal=True)
        s, lo, hi = (np.asarray(a, _F32) for a in (sigma, lower, upper))
        for i in np.nonzero(jump)[0]:
            d = slice(limb0[limb[i]], limb0[limb[i]] + width)
            x[i, d] = np.clip(x[i, d] + _F32(jump_scale) * s[d] * g[i], lo[d], hi[d])
    if frac_tilt > 0:
        ut = trk_randoms(len(x), 4, seed, frame, iteration, stream, block0=2)
        gt = trk_randoms(len(x), 4, seed, frame, iteration, stream, block0=3, normal=True)
        for i in np.nonzero(ut[:, 0] < _F32(frac_tilt))[0]:
            dp, dr = _F32(tilt_scale) * gt[i, 0], _F32(tilt_scale) * gt[i, 1]
            x[i] = trk_tilt_row(x[i], dp, dr, lower, upper, legs=limb0[2:]).astype(_F32)
    return x


def trk_pso_adopt(pbest, gbest_idx, swarm_size, masks, iteration):
    """Twin of ``pso_adopt``: x = own p_best on the stage's DOFs (row ``iteration`` of ``masks`` != 0), the
    swarm's g_best elsewhere."""
    pbest = np.asarray(pbest, _F32)
    g = pbest[np.asarray(gbest_idx)[np.arange(len(pbest)) // swarm_size]]
    mask = np.asarray(masks, _F32).reshape(-1, pbest.shape[1])[iteration]
    return np.where(mask[None, :] != 0, pbest, g).astype(_F32)


def trk_pso_update(x, v, pbest, gbest_idx, swarm_size, w, c1, c2, sigma, vmax_scale, mask, lower, upper, seed,
                   frame, iteration, stream):
    """Twin of ``pso_update`` (eq. 1-2, velocity clamp vmax_scale * sigma, absorbing limits, DOFs outside the
    stage's ``mask`` row ``iteration`` frozen with v = 0) -> (x, v)."""
    x = np.asarray(x, _F32)
    n, ndof = x.shape
    nb = (ndof + 3) // 4
    r1 = trk_randoms(n, ndof, seed, frame, iteration, stream, 0)
    r2 = trk_randoms(n, ndof, seed, frame, iteration, stream, nb)
    g = np.asarray(pbest, _F32)[np.asarray(gbest_idx)[np.arange(n) // swarm_size]]
    vmax = _F32(vmax_scale) * np.asarray(sigma, _F32)
    vn = _F32(w) * v + _F32(c1) * r1 * (pbest - x) + _F32(c2) * r2 * (g - x)
    vn = np.clip(vn, -vmax, vmax)
    xn = x + vn
    lo, hi = np.asarray(lower, _F32), np.asarray(upper, _F32)
    hit = (xn < lo) | (xn > hi)
    xn, vn = np.clip(xn, lo, hi).astype(_F32), np.where(hit, _F32(0), vn).astype(_F32)
    frozen = np.asarray(mask, _F32).reshape(-1, ndof)[iteration] == 0
    return np.where(frozen[None], x, xn).astype(_F32), np.where(frozen[None], _F32(0), vn).astype(_F32)


def trk_weighted_mean(states, lw, f) -> np.ndarray:
    """Twin of ``weighted_mean``: [mean state..., mean f, ESS, max lw] with w = exp(lw - max lw) by
    :func:`exp_weight` (the kernel's clpfpso_exp_weight, as resampling's weights)."""
    lw32 = np.asarray(lw, np.float32)
    mx32 = lw32.max()
    lw = lw32.astype(np.float64)
    mx = float(mx32)
    w = np.ones_like(lw) if not np.isfinite(mx) else exp_weight(lw32 - mx32).astype(np.float64)
    f = np.asarray(f, np.float64)
    s = w.sum()
    return np.concatenate([(w[:, None] * np.asarray(states, np.float64)).sum(0) / s,
                           [np.nansum(w * f) / s, s * s / (w * w).sum(), mx]])


def trk_apf_beta(f, survival: float, beta_max: float) -> float:
    """Twin of ``apf_beta``: beta with ESS(exp(-beta (f - min f))) / n = survival (bisection on log beta)."""
    f = np.asarray(f, np.float64)
    f = f[np.isfinite(f)]
    lo, hi = -12.0, np.log(beta_max)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        w = np.exp(-np.exp(mid) * (f - f.min()))
        ess = w.sum() ** 2 / (w * w).sum()
        if ess > survival * len(f):
            lo = mid
        else:
            hi = mid
    return float(np.exp(0.5 * (lo + hi)))


# =============================================================================================================
# refine.cl -- limb refinement on the device (driver: clpfpso.trackers.refine)
# =============================================================================================================
# A round's rows: row 0 is the round's base pose, row 1 + l * k + j limb l's candidate j (limbs in the order
# of LIMB_FIRST: left arm, right arm, left leg, right leg; each moves its 4 DOFs).  Gains are float32 sums in
# camera order, so the kernel's decisions and these agree bit for bit given the same fitness values.
LIMB_FIRST = (10, 14, 18, 22)   # trackers.cl LARM0, RARM0, LLEG0, RLEG0
LIMB_WIDTH = 4                  # trackers.cl LIMB_DOF


def trk_limb_candidates(base, k: int, spread: float, nu: int, lower, upper, seed: int, frame: int,
                        round_: int) -> np.ndarray:
    """Twin of ``limb_candidates``: ``(1 + 4 k, NDOF)`` float32 rows around ``base``.  Candidate c = l * k + j
    moves only limb l's DOFs: for j < ``nu`` uniformly within ``[lower, upper]`` (counter block 0), else
    ``clamp(base + spread * N(0, 1))`` (block 1); counter (block, c, frame * ITER_STRIDE + round_,
    STREAM_LIMB_REFINE)."""
    from .layout import STREAM_LIMB_REFINE
    base = np.asarray(base, _F32).reshape(-1)
    lower, upper = np.asarray(lower, _F32), np.asarray(upper, _F32)
    nl = len(LIMB_FIRST)
    out = np.repeat(base[None], 1 + nl * k, axis=0)
    u = trk_randoms(nl * k, LIMB_WIDTH, seed, frame, round_, STREAM_LIMB_REFINE)
    g = trk_randoms(nl * k, LIMB_WIDTH, seed, frame, round_, STREAM_LIMB_REFINE, block0=1, normal=True)
    for li, d0 in enumerate(LIMB_FIRST):
        sl, cr = slice(d0, d0 + LIMB_WIDTH), slice(li * k, (li + 1) * k)
        lo, hi = lower[sl], upper[sl]
        moved = np.clip(base[sl] + _F32(spread) * g[cr], lo, hi)
        moved[:nu] = lo + (hi - lo) * u[cr][:nu]
        out[1 + li * k:1 + (li + 1) * k, sl] = moved
    return out


def trk_robust_gain(f_base, f_cand) -> np.ndarray:
    """Twin of ``lr_gain``: ``(n,)`` float32 gains of candidates ``f_cand`` (n, ncam) over ``f_base`` (ncam,):
    the per-camera gains f_base - f_cand summed in camera order, less the largest one with 3+ cameras; NaN
    gives -inf (never taken)."""
    fb = np.asarray(f_base, _F32).reshape(-1)
    d = fb[None, :] - np.asarray(f_cand, _F32).reshape(-1, len(fb))
    s = np.zeros(len(d), _F32)
    for c in range(len(fb)):
        s = s + d[:, c]
    if len(fb) >= 3:
        s = s - d.max(axis=1)
    s[np.isnan(s)] = -np.inf
    return s


def trk_limb_select(x, f, k: int):
    """Twin of ``limb_select`` on a round's rows ``x`` (1 + 4 k, NDOF) and per-camera fitness ``f``
    (1 + 4 k, ncam) -> ``(comb, ngains, single, g_single)``: each limb's first best candidate by
    :func:`trk_robust_gain` over row 0; the limbs whose best gains (> 0); ``single`` the row of the one that
    gains most (the first of equals; 0 when none) and its gain ``g_single`` (-inf when none); ``comb`` row 0
    with every gaining limb's best DOFs."""
    x, f = np.asarray(x, _F32), np.asarray(f, _F32)
    nl = len(LIMB_FIRST)
    g = trk_robust_gain(f[0], f[1:]).reshape(nl, k)
    j = np.argmax(g, axis=1)
    comb = x[0].copy()
    ngains, single, g_single = 0, 0, _F32(-np.inf)
    for li, d0 in enumerate(LIMB_FIRST):
        gl = g[li, j[li]]
        if gl > 0:
            ngains += 1
            if gl > g_single:
                single, g_single = 1 + li * k + int(j[li]), gl
            comb[d0:d0 + LIMB_WIDTH] = x[1 + li * k + j[li], d0:d0 + LIMB_WIDTH]
    return comb, ngains, single, _F32(g_single)


def trk_limb_choice(f0, f_comb, ngains: int, single: int, g_single) -> int:
    """Twin of ``lr_choice``: the round's outcome as a row of its rows (0: the base kept; ``single``: the best
    limb alone) or -1 (every gaining limb at once, when it gains more than the best limb alone)."""
    if ngains == 0:
        return 0
    if ngains == 1:
        return int(single)
    return -1 if trk_robust_gain(f0, np.asarray(f_comb, _F32)[None])[0] > _F32(g_single) else int(single)


def trk_fit_combine(f_cam, camw, scale: float) -> np.float32:
    """Twin of raster.cl ``fit_combine``: sum of camw[c] * f_cam[c] in camera order, times ``scale``."""
    s = _F32(0)
    for fc, w in zip(np.asarray(f_cam, _F32).reshape(-1), np.asarray(camw, _F32)):
        s = _F32(s + _F32(w * fc))
    return _F32(s * _F32(scale))


def trk_limb_finish(est, best, f_best, camw, scale: float, margin: float):
    """Twin of ``limb_finish``'s decision: ``(adopt, f)`` for the estimate record ``est`` (NDOF + 3) and the
    rounds' best pose ``best`` with per-camera fitness ``f_best``: f its combined fitness; adopt when the
    estimate is finite, ``best`` differs from it and ``f < est[NDOF] - margin`` (float32)."""
    est, best = np.asarray(est, _F32), np.asarray(best, _F32)
    from .layout import NDOF
    f = trk_fit_combine(f_best, camw, scale)
    s = est[:NDOF]
    adopt = bool(np.all(np.isfinite(s)) and not np.array_equal(best, s) and f < _F32(est[NDOF] - _F32(margin)))
    return adopt, f


def trk_limb_share(pbest, est_state, best, rows: int, share_limbs: bool):
    """Twin of ``limb_finish``'s p_best writes when it adopts ``best`` over the estimate ``est_state``: rows
    ``[0, rows)`` of ``pbest`` (n, NDOF) become ``best``; with ``share_limbs`` every other row also takes the
    limb DOFs (``LIMB_FIRST[0]`` on) in which ``best`` differs from ``est_state``, its trunk kept.  A copy."""
    pb = np.array(pbest, _F32, copy=True)
    best, s = np.asarray(best, _F32), np.asarray(est_state, _F32)
    pb[:rows] = best
    if share_limbs:
        d = np.flatnonzero((np.arange(best.size) >= LIMB_FIRST[0]) & (best != s))
        pb[rows:, d] = best[d]
    return pb


# =============================================================================================================
# project.cl -- camera projection (OpenCV and Tsai models) from the packed camera block (clpfpso/camera.py)
# =============================================================================================================
def project_points(cam_block, points):
    """Twin of project.cl's ``project_points_kernel`` in float64: ``(uv (n, 2), valid (n,) bool)``.

    Reads the same float32 packed block the kernel reads (so parameter rounding is shared) and projects with
    :meth:`clpfpso.camera.Camera.project`; invalid rows are NaN here, the kernel's finite sentinel there.
    """
    from clpfpso.camera import Camera  # local import: reference.py stays importable on its own
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return Camera.from_packed(np.asarray(cam_block, dtype=np.float32)).project(pts, return_valid=True)


# ---- kinematics.cl ----------------------------------------------------------------------------------------------
def body_forward(states: np.ndarray, packed_body: np.ndarray) -> np.ndarray:
    """Oracle of ``forward_kernel``/``body_forward``: ``(n, 26)`` states and ``BodyModel.packed()`` ->
    float64 endpoints ``(n, 11, 2, 3)`` (rows with a non-finite value all-NaN)."""
    from clpfpso.body import forward_packed
    return forward_packed(np.asarray(states, dtype=np.float64), np.asarray(packed_body, dtype=np.float64))


# =============================================================================================================
# observe.cl -- observations: INTER_AREA resize, blur, Lab, histograms, difference, morphology, Canny, EDT
# =============================================================================================================
# Images are stacked per camera (C, H, W[, CH]); values are those the kernels hold (float32 integers for
# images, uint32 0/1/2 for masks).  Integer steps are exact; float steps are computed in float64 (the tests
# allow the rounding boundary: tests/tolerances.py OBS_*).

def obs_resize_area(src, w: int, h: int):
    """(C, sh, sw[, 3]) uint8 -> (small (C, h, w[, 3]) float32, grey (C, h, w) float32): cv2.INTER_AREA."""
    a = np.asarray(src)
    a4 = a[..., None] if a.ndim == 3 else a
    C, sh, sw, nch = a4.shape
    if sw % w == 0 and sh % h == 0:
        fx, fy = sw // w, sh // h
        s = a4.astype(np.int64).reshape(C, h, fy, w, fx, nch).sum(axis=(2, 4))
        out = (s + (fx * fy) // 2) // (fx * fy)
    else:
        def weights(n_src, n_dst):
            m = np.zeros((n_dst, n_src))
            sc = n_src / n_dst
            for d in range(n_dst):
                f0, f1 = d * sc, (d + 1) * sc
                for s_ in range(int(np.floor(f0)), min(int(np.ceil(f1)), n_src)):
                    m[d, s_] = min(s_ + 1, f1) - max(s_, f0)
            return m / m.sum(axis=1, keepdims=True)
        wy, wx = weights(sh, h), weights(sw, w)
        out = np.clip(np.rint(np.einsum("ys,csxk,wx->cywk", wy, a4.astype(np.float64), wx)), 0, 255)
    out = out.astype(np.int64)
    if nch == 3:
        b, g, r = out[..., 0], out[..., 1], out[..., 2]
        grey = (r * 9798 + g * 19235 + b * 3735 + 16384) >> 15
    else:
        grey = out[..., 0]
    small = out if a.ndim == 4 else out[..., 0]
    return small.astype(_F32), grey.astype(_F32)


def _reflect101(i, n):
    i = np.abs(np.asarray(i))
    if n == 1:
        return np.zeros_like(i)
    i = i % (2 * n - 2)
    return np.where(i >= n, 2 * n - 2 - i, i)


def obs_blur(src, wk, shift: int):
    """Separable integer blur (weights ``wk``, sum 2^shift each way), BORDER_REFLECT_101, rounded half up."""
    a = np.asarray(src, dtype=np.float64).astype(np.int64)
    a4 = a[..., None] if a.ndim == 3 else a
    C, h, w, nch = a4.shape
    wk = np.asarray(wk, dtype=np.int64)
    r = len(wk) // 2
    xs = _reflect101(np.arange(w)[:, None] + np.arange(len(wk))[None] - r, w)   # (w, k)
    ys = _reflect101(np.arange(h)[:, None] + np.arange(len(wk))[None] - r, h)
    rows = (a4[:, :, xs, :] * wk[None, None, None, :, None]).sum(axis=3)       # (C, h, w, nch)
    acc = (rows[:, ys, :, :] * wk[None, None, :, None, None]).sum(axis=2)
    s2 = 2 * shift
    out = (acc + (1 << (s2 - 1) if s2 else 0)) >> s2
    return (out if a.ndim == 4 else out[..., 0]).astype(_F32)


def obs_lab(src, lin):
    """(C, h, w, 3) BGR integers -> Lab with cv2's 8-bit scaling, rounded (float64 formula)."""
    a = np.asarray(src).astype(np.int64)
    lin = np.asarray(lin, dtype=np.float64)
    B, G, R = lin[a[..., 0]], lin[a[..., 1]], lin[a[..., 2]]
    X = (0.412453 * R + 0.357580 * G + 0.180423 * B) / 0.950456
    Y = 0.212671 * R + 0.715160 * G + 0.072169 * B
    Z = (0.019334 * R + 0.119193 * G + 0.950227 * B) / 1.088754
    f = lambda t: np.where(t > 0.008856, np.cbrt(t), 7.787 * t + 16.0 / 116.0)  # noqa: E731
    fX, fY, fZ = f(X), f(Y), f(Z)
    L = np.where(Y > 0.008856, 116.0 * fY - 16.0, 903.3 * Y)
    out = np.stack([L * 255.0 / 100.0, 500.0 * (fX - fY) + 128.0, 200.0 * (fY - fZ) + 128.0], axis=-1)
    return np.clip(np.rint(out), 0, 255).astype(_F32)


def obs_colour_bins(src, lin, gains=None):
    """(C, h, w) uint16 colour classes (clpfpso.appearance.lab_classes) of obs_lab of (C, h, w, 3) BGR or
    (C, h, w) grey integers (grey as B = G = R, cv2's GRAY2BGR), camera c's lightness first taken back by its
    gain ``gains[c]`` (clpfpso.appearance.relit_lab; None: 1)."""
    from .appearance import lab_classes, relit_lab
    a = np.asarray(src)
    if a.ndim == 3:
        a = np.repeat(a[..., None], 3, axis=-1)
    lab = obs_lab(a, lin).astype(np.uint8)
    g = np.ones(len(a), np.float32) if gains is None else np.asarray(gains, np.float32)
    return np.stack([lab_classes(*relit_lab(lab[c, ..., 0], lab[c, ..., 1], lab[c, ..., 2], g[c]))
                     for c in range(len(a))])


def obs_ratio_hist(f, b, bins: int = 1024):
    """(C, bins) histogram of log2((f_L + 1) / (b_L + 1)), bin i centred on -1 + 2 i / bins (clamped), channel 0
    of (C, h, w[, ch])."""
    f0 = np.asarray(f, np.float64)
    b0 = np.asarray(b, np.float64)
    if f0.ndim == 4:
        f0, b0 = f0[..., 0], b0[..., 0]
    t = np.log2((f0 + 1.0) / (b0 + 1.0))
    idx = np.clip(np.floor((t + 1.0) * (bins // 2) + 0.5), 0, bins - 1).astype(np.int64)
    return np.stack([np.bincount(i.ravel(), minlength=bins) for i in idx]).astype(_U32)


def obs_diff(f, b, gain, luma_weight: float, bins: int = 1024, scale: float = 16.0):
    """(d (C, h, w), histogram (C, bins) of d with ``scale`` bins per unit, the last bin open)."""
    f = np.asarray(f, np.float64)
    b = np.asarray(b, np.float64)
    g = np.asarray(gain, np.float64)
    if f.ndim == 3:
        d = np.abs(f - b * g[:, None, None])
    else:
        dl = (f[..., 0] - b[..., 0] * g[:, None, None]) * luma_weight
        d = np.sqrt(dl * dl + ((f[..., 1:] - b[..., 1:]) ** 2).sum(axis=-1))
    idx = np.minimum((d * scale).astype(np.int64), bins - 1)
    hist = np.stack([np.bincount(i.ravel(), minlength=bins) for i in idx]).astype(_U32)
    return d.astype(_F32), hist


def obs_threshold(d, thr, mode: int):
    """mode 0: d > thr[c]; mode 1: d >= 128 -> uint32 {0, 1}."""
    d = np.asarray(d, _F32)
    if mode == 0:
        return (d > np.asarray(thr, _F32)[:, None, None]).astype(_U32)
    return (d >= 128).astype(_U32)


def obs_morph(src, se, op: int, outside_zero: bool = False):
    """Erosion (op 0) / dilation (op 1) of (C, h, w) {0, 1} with structuring element ``se`` (centre anchor);
    outside pixels ignored, or (``outside_zero``) counted as 0."""
    a = np.asarray(src).astype(bool)
    se = np.asarray(se).astype(bool)
    k = se.shape[0]
    r = k // 2
    C, h, w = a.shape
    pad_val = False if (op == 1 or outside_zero) else True
    p = np.full((C, h + 2 * r, w + 2 * r), pad_val)
    p[:, r:r + h, r:r + w] = a
    out = np.full(a.shape, op == 0)
    for j in range(k):
        for i in range(k):
            if se[j, i]:
                s = p[:, j:j + h, i:i + w]
                out = (out & s) if op == 0 else (out | s)
    return out.astype(_U32)


def obs_canny_nms(grey, low: int, high: int):
    """cv2.Canny's first stage (aperture 3, L1): (C, h, w) map 0 / 1 (weak) / 2 (strong)."""
    g = np.asarray(grey).astype(np.int64)
    C, h, w = g.shape
    p = np.pad(g, ((0, 0), (1, 1), (1, 1)), mode="edge")
    v = lambda j, i: p[:, 1 + j:1 + j + h, 1 + i:1 + i + w]  # noqa: E731
    dx = (v(-1, 1) + 2 * v(0, 1) + v(1, 1)) - (v(-1, -1) + 2 * v(0, -1) + v(1, -1))
    dy = (v(1, -1) + 2 * v(1, 0) + v(1, 1)) - (v(-1, -1) + 2 * v(-1, 0) + v(-1, 1))
    m = np.abs(dx) + np.abs(dy)
    mp = np.pad(m, ((0, 0), (1, 1), (1, 1)))
    n = lambda j, i: mp[:, 1 + j:1 + j + h, 1 + i:1 + i + w]  # noqa: E731
    ax, ay = np.abs(dx), np.abs(dy) << 15
    tg22x = ax * 13573
    tg67x = tg22x + (ax << 16)
    horiz = ay < tg22x
    vert = ~horiz & (ay > tg67x)
    diag = ~horiz & ~vert
    s = np.where((dx ^ dy) < 0, -1, 1)
    keep_h = (m > n(0, -1)) & (m >= n(0, 1))
    keep_v = (m > n(-1, 0)) & (m >= n(1, 0))
    keep_d = np.where(s < 0, (m > n(-1, 1)) & (m > n(1, -1)), (m > n(-1, -1)) & (m > n(1, 1)))
    keep = (m > low) & ((horiz & keep_h) | (vert & keep_v) | (diag & keep_d))
    return np.where(keep, np.where(m > high, 2, 1), 0).astype(_U32)


def obs_hysteresis(canny_map):
    """The fixed point of obs_hysteresis: every weak pixel 8-connected (through weak pixels) to a strong one
    becomes strong."""
    m = np.asarray(canny_map).astype(np.int64).copy()
    while True:
        strong = np.pad(m == 2, ((0, 0), (1, 1), (1, 1)))
        h, w = m.shape[1:]
        nb = np.zeros(m.shape, bool)
        for j in range(3):
            for i in range(3):
                nb |= strong[:, j:j + h, i:i + w]
        grow = (m == 1) & nb
        if not grow.any():
            return m.astype(_U32)
        m[grow] = 2


def obs_edges(sil, eroded, near, canny, use_canny: bool = True):
    e = np.asarray(sil).astype(bool) & ~np.asarray(eroded).astype(bool)
    if use_canny:
        e |= (np.asarray(canny) == 2) & np.asarray(near).astype(bool)
    return e.astype(_U32)


def obs_edt(edges, has_edge, d_max: float):
    """min(d, d_max) / d_max of the exact Euclidean distance to the nearest edge pixel (brute force, float64);
    1 everywhere for a camera with has_edge 0."""
    e = np.asarray(edges).astype(bool)
    C, h, w = e.shape
    out = np.ones(e.shape, _F32)
    yy, xx = np.mgrid[0:h, 0:w]
    for c in range(C):
        if not has_edge[c]:
            continue
        ey, ex = np.nonzero(e[c])
        d2 = np.full((h, w), np.inf)
        for k in range(0, ey.size, 256):
            d2 = np.minimum(d2, ((yy[..., None] - ey[k:k + 256]) ** 2 + (xx[..., None] - ex[k:k + 256]) ** 2).min(-1))
        out[c] = (np.minimum(np.sqrt(d2), d_max) / d_max).astype(_F32)
    return out

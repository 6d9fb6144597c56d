"""Device primitives: Philox RNG, prefix scan, binary search, resampling, segmented reductions.

Two layers:

* Classes that work on device buffers with no host round trip and set their kernel arguments once:
  :class:`Scanner`, :class:`Resampler`, :class:`SegmentedArgmin`, :class:`EffectiveSampleSize`,
  :class:`SegmentedLogSumExp`.  Each ``enqueue(...)`` queues its kernels on ``dev.queue`` (in order) and returns
  the last event; ``last_events`` holds every event of the call (profiling: first start .. last end).
* Functions taking and returning numpy arrays (:func:`philox4x32`, :func:`uniform`, :func:`normal`,
  :func:`inclusive_scan`, :func:`exclusive_scan`, :func:`searchsorted`, :func:`resample`, :func:`ess`,
  :func:`segmented_argmin`, :func:`segmented_logsumexp`): thin wrappers over the classes that validate their
  arguments and raise :class:`clpfpso.errors.InputError` (a ``ValueError``) naming the bad argument.

Randomness (CONTRIBUTING.md): key = (seed lo32, seed hi32); counter = (x: dimension block, y: particle,
z: frame/iteration, w: stream).  Flat generation (:func:`uniform`, :func:`normal`): element i is word i % 4 of
block b = i // 4 with counter (b lo32, b hi32, ``counter``, ``stream``); one work-item per block, so the
numbers do not depend on the work-group size or the device (uniforms bit-exact; normals within the
transcendental tolerance).  Resampling draws U_i from counter (0, i, ``counter``, ``stream``) word x.

Numeric contracts are stated in the kernel files and proved/mirrored in :mod:`clpfpso.reference`:
float32 scans follow one Blelloch tree independent of the work-group size (bit-exact vs the oracle, error
<= (2 ceil(log2 n) + 1) 2^-24 sum|x|); resampling indices are bit-exact vs the oracle on devices with
correctly rounded division (all common OpenCL CPUs and GPUs; see :attr:`Resampler.bit_exact`).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import pyopencl as cl

from . import layout
from .device import Device
from .errors import InputError
from .launch import Launch, batched, cover, elementwise_local

__all__ = [
    "STREAM_FLAT", "STREAM_RESAMPLE", "STREAM_PF_NOISE", "STREAM_PSO_INIT", "STREAM_PSO_VELOCITY",
    "STREAM_PSO_R", "STREAM_DIVERSIFY", "STREAM_APF", "STREAM_SYNTH", "STREAM_SWAP", "STREAM_PSO_STAGE",
    "STREAMS",
    "MAX_SCAN_LENGTH", "RESAMPLE_SCHEMES", "FLAG_NAN", "FLAG_POSINF", "FLAG_ALL_NEGINF",
    "Scanner", "Resampler", "SegmentedArgmin", "EffectiveSampleSize", "SegmentedLogSumExp",
    "philox4x32", "uniform", "normal", "inclusive_scan", "exclusive_scan", "searchsorted", "resample", "ess",
    "segmented_argmin", "segmented_logsumexp", "seed_key", "enqueue_flat",
]

# ---- stream ids, scheme codes, flag bits: one source, clpfpso/layout.py (also the -D defines of every program)
from .layout import (  # noqa: E402  (re-exported: the public names of this module)
    FLAG_ALL_NEGINF, FLAG_NAN, FLAG_POSINF, RESAMPLE_SCHEMES, STREAM_APF, STREAM_DIVERSIFY, STREAM_FLAT,
    STREAM_PF_NOISE, STREAM_PSO_INIT, STREAM_PSO_R, STREAM_PSO_STAGE, STREAM_PSO_VELOCITY, STREAM_RESAMPLE,
    STREAM_SWAP, STREAM_SYNTH, STREAMS)

MAX_SCAN_LENGTH = 1 << 22  # largest n of scans, searches and resampling (stratified i + U stays exact-ish)
_FLAG_UNUSABLE = FLAG_POSINF | FLAG_ALL_NEGINF

_RNG_FILES = ("philox.cl",)
_RNG_DEFINES = {"PHILOX_KERNELS": 1}
_RESAMPLE_FILES = ("philox.cl", "reduce.cl", "search.cl")
_CR_DIVIDE = "-cl-fp32-correctly-rounded-divide-sqrt"
_DEFAULT_WG = 256


# =============================================================================================================
# helpers
# =============================================================================================================
def _bad(field: str, message: str) -> InputError:
    return InputError(message, field=field)


def _check_int(field: str, value, lo: int, hi: int) -> int:
    """Integer in [lo, hi); numpy integers accepted, bools and floats refused."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise _bad(field, f"must be an integer, got {type(value).__name__} {value!r}")
    v = int(value)
    if not lo <= v < hi:
        raise _bad(field, f"must be in [{lo}, {hi}), got {v}")
    return v


def _check_seed(seed) -> int:
    return _check_int("seed", seed, 0, 1 << 64)


def seed_key(seed: int) -> tuple[np.uint32, np.uint32]:
    """Philox key words (seed & 0xffffffff, seed >> 32) of a 64-bit seed, as kernel scalar arguments."""
    s = _check_seed(seed)
    return np.uint32(s & 0xFFFFFFFF), np.uint32(s >> 32)


def _check_array(field: str, x, dtypes: Sequence, ndim: int | None = 1, max_len: int | None = None) -> np.ndarray:
    if not isinstance(x, np.ndarray):
        raise _bad(field, f"must be a numpy array, got {type(x).__name__}")
    if x.dtype not in [np.dtype(d) for d in dtypes]:
        names = " or ".join(np.dtype(d).name for d in dtypes)
        raise _bad(field, f"must have dtype {names}, got {x.dtype}")
    if ndim is not None and x.ndim != ndim:
        raise _bad(field, f"must be {ndim}-D, got shape {x.shape}")
    if x.size == 0:
        raise _bad(field, "is empty")
    if max_len is not None and x.size > max_len:
        raise _bad(field, f"has {x.size} elements, more than the supported {max_len}")
    return np.ascontiguousarray(x)


def _check_n(field: str, n, hi: int = MAX_SCAN_LENGTH + 1) -> int:
    return _check_int(field, n, 1, hi)


def _kernel_wg_limit(dev: Device, kernel: cl.Kernel) -> int:
    return int(kernel.get_work_group_info(cl.kernel_work_group_info.WORK_GROUP_SIZE, dev.cl_device))


def _pow2_floor(v: int) -> int:
    return 1 << (max(1, int(v)).bit_length() - 1)


def _pick_wg(dev: Device, kernels: Sequence[cl.Kernel], requested: int | None, local_bytes_per_item: int,
             field: str = "work_group_size") -> int:
    """A power-of-two work-group size allowed by the device, the kernels and local memory.

    ``requested`` (tests force small groups) must itself be a power of two within those limits.
    """
    limit = min([dev.max_work_group_size] + [_kernel_wg_limit(dev, k) for k in kernels])
    if local_bytes_per_item:
        limit = min(limit, dev.local_mem_size // local_bytes_per_item)
    limit = _pow2_floor(limit)
    if requested is None:
        return min(limit, _DEFAULT_WG)
    wg = _check_int(field, requested, 1, limit + 1)
    if wg & (wg - 1):
        raise _bad(field, f"must be a power of two, got {wg}")
    return wg


def _cr_divide_supported(dev: Device) -> bool:
    cfg = int(dev.cl_device.single_fp_config)
    return bool(cfg & int(cl.device_fp_config.CORRECTLY_ROUNDED_DIVIDE_SQRT))


def _resample_program(dev: Device, defines=None) -> tuple[cl.Program, bool]:
    """philox + reduce + search, with IEEE division when the device offers it (needed for bit-exact indices)."""
    if _cr_divide_supported(dev):
        return dev.program(_RESAMPLE_FILES, defines, extra_options=(_CR_DIVIDE,)), True
    return dev.program(_RESAMPLE_FILES, defines), False


def _ceil_div(a: int, b: int) -> int:
    return -(-a // b)


def _buf_check(field: str, buf, min_bytes: int) -> None:
    if not isinstance(buf, cl.Buffer):
        raise _bad(field, f"must be a pyopencl Buffer, got {type(buf).__name__}")
    if buf.size < min_bytes:
        raise _bad(field, f"holds {buf.size} bytes, needs at least {min_bytes}")


def _elementwise(dev: Device, kernel: cl.Kernel, n: int, *args) -> Launch:
    """Launch of a one-item-per-element kernel (it checks i < n): explicit groups of up to 64 so a prime n
    does not leave the implementation to pick groups of 1."""
    wg = elementwise_local(dev, kernel)
    return Launch(dev, kernel, kernel.function_name, cover(n, wg), wg, *args)


def _run(launches: Sequence[Launch], wait_for=None) -> list:
    return [launch(wait_for if i == 0 else None) for i, launch in enumerate(launches)]


# =============================================================================================================
# Scanner
# =============================================================================================================
class Scanner:
    """Inclusive / exclusive prefix sums of ``n`` float32, int32 or uint32 values on the device.

    ``op="max"`` (uint32 only) scans with max instead of + (identity 0).

    ``work_group_size`` W (a power of two; default min(256, device limits)) gives blocks of 2W elements;
    lengths above 2W use ceil(log_{2W} n) levels of recursive block sums.  The float32 result does not depend
    on W (one Blelloch tree, see scan.cl), int results wrap modulo 2^32.  ``enqueue`` needs distinct input and
    output buffers of at least 4n bytes; only their two level-0 arguments are re-set when they change.
    """

    def __init__(self, dev: Device, n: int, dtype=np.float32, work_group_size: int | None = None,
                 op: str = "add"):
        self.dev = dev
        self.n = _check_n("n", n)
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.dtype(np.float32), np.dtype(np.int32), np.dtype(np.uint32)):
            raise _bad("dtype", f"must be float32, int32 or uint32, got {self.dtype}")
        if op not in ("add", "max") or (op == "max" and self.dtype != np.uint32):
            raise _bad("op", f"must be 'add', or 'max' with dtype uint32; got {op!r} with {self.dtype}")
        self.op = op
        scan_t = "float" if self.dtype == np.float32 else "uint"
        prg = dev.program("scan.cl", {"SCAN_T": scan_t, "SCAN_OP_MAX": int(op == "max")})
        probe = [cl.Kernel(prg, "scan_upsweep"), cl.Kernel(prg, "scan_downsweep")]
        # 2 elements per item plus one bank-conflict pad slot per 32
        self.work_group_size = wg = _pick_wg(dev, probe, work_group_size, 4 * 2 + 1)
        block = 2 * wg
        local = cl.LocalMemory(4 * ((block - 1) + ((block - 1) >> 5) + 1))
        lens = [self.n]
        while lens[-1] > block:
            lens.append(_ceil_div(lens[-1], block))
        self.levels = len(lens)
        # level k >= 1 input: block sums of level k-1; output: their exclusive scan (the offsets of level k-1)
        self._sums = [dev.empty(4 * L) for L in lens[1:]]
        self._offs = [dev.empty(4 * L) for L in lens[1:]]
        self._no_offsets = dev.empty(4)  # placeholder argument of the top level (never read); kept alive here
        ups, downs = [], []
        for k, L in enumerate(lens):
            nb = _ceil_div(L, block)
            src = None if k == 0 else self._sums[k - 1]
            dst = None if k == 0 else self._offs[k - 1]
            if k + 1 < len(lens):
                ups.append(Launch(dev, prg, "scan_upsweep", nb * wg, wg, src, np.uint32(L), self._sums[k], local,
                                  names=("x", "n", "sums", "tmp")))
            has_offs = k + 1 < len(lens)
            downs.append(Launch(dev, prg, "scan_downsweep", nb * wg, wg, src, np.uint32(L),
                                self._offs[k] if has_offs else self._no_offsets, np.uint32(1 if has_offs else 0),
                                np.uint32(0), dst, local,
                                names=("x", "n", "offsets", "use_offsets", "inclusive", "out", "tmp")))
        self._up0 = ups[0] if ups else None
        self._down0 = downs[0]
        self._launches = ups + downs[::-1]
        self._bound = (None, None)
        self.last_events: list = []

    def enqueue(self, x_buf: cl.Buffer, out_buf: cl.Buffer, inclusive: bool = True, wait_for=None) -> cl.Event:
        """Queue the scan of ``x_buf[0:n]`` into ``out_buf[0:n]``; returns the last event."""
        if (x_buf, out_buf) != self._bound:
            _buf_check("x_buf", x_buf, 4 * self.n)
            _buf_check("out_buf", out_buf, 4 * self.n)
            if x_buf is out_buf or x_buf.int_ptr == out_buf.int_ptr:
                raise _bad("out_buf", "must not be the input buffer (the scan is not in place)")
            if self._up0 is not None:
                self._up0.rebind("x", x_buf)
            self._down0.rebind("x", x_buf)
            self._down0.rebind("out", out_buf)
            self._bound = (x_buf, out_buf)
        self._down0.set("inclusive", 1 if inclusive else 0)
        self.last_events = _run(self._launches, wait_for)
        return self.last_events[-1]

    def scan(self, x: np.ndarray, inclusive: bool = True) -> np.ndarray:
        """Numpy in, numpy out (x must have length n and this scanner's dtype)."""
        x = np.ascontiguousarray(x, dtype=self.dtype)
        xb = self.dev.to_device(x, read_only=True)
        ob = self.dev.empty(x.nbytes)
        ev = self.enqueue(xb, ob, inclusive)
        return self.dev.from_device(ob, self.n, self.dtype, wait_for=[ev])


def _scan(dev, x, inclusive: bool, work_group_size) -> np.ndarray:
    x = _check_array("x", x, (np.float32, np.int32, np.uint32), max_len=MAX_SCAN_LENGTH)
    return Scanner(dev, x.size, x.dtype, work_group_size).scan(x, inclusive)


def inclusive_scan(dev: Device, x: np.ndarray, work_group_size: int | None = None) -> np.ndarray:
    """out[i] = x[0] + ... + x[i] (float32 / int32 / uint32, 1 <= n <= 2^22); see :class:`Scanner`."""
    return _scan(dev, x, True, work_group_size)


def exclusive_scan(dev: Device, x: np.ndarray, work_group_size: int | None = None) -> np.ndarray:
    """out[i] = x[0] + ... + x[i-1], out[0] = 0; see :class:`Scanner`."""
    return _scan(dev, x, False, work_group_size)


# =============================================================================================================
# RNG
# =============================================================================================================
def philox4x32(dev: Device, counters: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """Raw Philox4x32-10 words: counters (n, 4) uint32, keys (n, 2) or (2,) uint32 -> (n, 4) uint32."""
    ctr = _check_array("counters", counters, (np.uint32,), ndim=2)
    if ctr.shape[1] != 4:
        raise _bad("counters", f"must have shape (n, 4), got {ctr.shape}")
    key = _check_array("keys", keys, (np.uint32,), ndim=None)
    if key.shape == (2,):
        stride = 0
    elif key.shape == (ctr.shape[0], 2):
        stride = 1
    else:
        raise _bad("keys", f"must have shape (2,) or ({ctr.shape[0]}, 2), got {key.shape}")
    n = ctr.shape[0]
    if n >= 1 << 32:
        raise _bad("counters", "too many rows")
    k = dev.kernel(_RNG_FILES, "philox_words", _RNG_DEFINES)
    out = dev.empty(16 * n)
    # named: pyopencl kernels hold no reference to argument buffers, so temporaries could be freed too early
    ctr_buf, key_buf = dev.to_device(ctr, read_only=True), dev.to_device(key, read_only=True)
    ev = _elementwise(dev, k, n, ctr_buf, key_buf, np.uint32(stride), np.uint32(n), out)()
    return dev.from_device(out, (n, 4), np.uint32, wait_for=[ev])


def enqueue_flat(dev: Device, out_buf: cl.Buffer, n: int, seed: int, stream: int = STREAM_FLAT,
                 counter: int = 0, normal: bool = False, work_group_size: int | None = None,
                 wait_for=None) -> cl.Event:
    """Queue flat generation of n uniforms (or normals) into ``out_buf`` (float32); returns the event."""
    n = _check_int("n", n, 1, 1 << 32)
    stream = _check_int("stream", stream, 0, 1 << 32)
    counter = _check_int("counter", counter, 0, 1 << 32)
    lo, hi = seed_key(seed)
    _buf_check("out_buf", out_buf, 4 * n)
    k = dev.kernel(_RNG_FILES, "philox_flat", _RNG_DEFINES)
    args = (out_buf, np.uint32(n), lo, hi, np.uint32(counter), np.uint32(stream), np.uint32(bool(normal)))
    blocks = _ceil_div(n, 4)
    if work_group_size is None:
        return _elementwise(dev, k, blocks, *args)(wait_for)
    wg = _pick_wg(dev, [k], work_group_size, 0)
    return Launch(dev, k, "philox_flat", cover(blocks, wg), wg, *args)(wait_for)


def _flat(dev, n, seed, stream, counter, normal, work_group_size) -> np.ndarray:
    n = _check_int("n", n, 1, 1 << 32)
    out = dev.empty(4 * n)
    ev = enqueue_flat(dev, out, n, seed, stream, counter, normal, work_group_size)
    return dev.from_device(out, n, np.float32, wait_for=[ev])


def uniform(dev: Device, n: int, seed: int, stream: int = STREAM_FLAT, counter: int = 0,
            work_group_size: int | None = None) -> np.ndarray:
    """n float32 uniforms strictly inside (0, 1); element i = word i % 4 of counter (i//4, 0, counter, stream)."""
    return _flat(dev, n, seed, stream, counter, False, work_group_size)


def normal(dev: Device, n: int, seed: int, stream: int = STREAM_FLAT, counter: int = 0,
           work_group_size: int | None = None) -> np.ndarray:
    """n float32 standard normals (finite, |z| < 5.8): Box-Muller of the uniforms of :func:`uniform`."""
    return _flat(dev, n, seed, stream, counter, True, work_group_size)


# =============================================================================================================
# search
# =============================================================================================================
def searchsorted(dev: Device, a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``numpy.searchsorted(a, v, side="right")`` clamped to n - 1, int32; a sorted float32, no NaN."""
    a = _check_array("a", a, (np.float32,), max_len=MAX_SCAN_LENGTH)
    v = _check_array("v", v, (np.float32,), max_len=1 << 31)
    if np.isnan(a).any():
        raise _bad("a", "contains NaN")
    if np.isnan(v).any():
        raise _bad("v", "contains NaN")
    if a.size > 1 and (a[1:] < a[:-1]).any():
        raise _bad("a", "must be sorted in non-decreasing order")
    prg, _ = _resample_program(dev)
    k = cl.Kernel(prg, "search_sorted")
    out = dev.empty(4 * v.size)
    a_buf, v_buf = dev.to_device(a, read_only=True), dev.to_device(v, read_only=True)  # named: kept alive
    ev = _elementwise(dev, k, v.size, a_buf, np.uint32(a.size), v_buf, np.uint32(v.size), out)()
    return dev.from_device(out, v.size, np.int32, wait_for=[ev])


# =============================================================================================================
# reductions
# =============================================================================================================
class _MaxFlags:
    """Two-pass max + flags of n float32 values into 1-element buffers ``max_buf`` / ``flags_buf``."""

    def __init__(self, dev: Device, prg: cl.Program, n: int, wg: int):
        groups = min(_ceil_div(n, wg), wg)
        seg = _ceil_div(n, groups)
        groups = _ceil_div(n, seg)
        self.part_max, self.part_flags = dev.empty(4 * groups), dev.empty(4 * groups)
        self.max_buf, self.flags_buf = dev.empty(4), dev.empty(4)
        lm, lf = cl.LocalMemory(4 * wg), cl.LocalMemory(4 * wg)
        self.first = Launch(dev, prg, "segmented_max", groups * wg, wg, None, np.uint32(n), np.uint32(seg),
                            self.part_flags, np.uint32(0), np.uint32(0), self.part_max, self.part_flags, lm, lf)
        second = Launch(dev, prg, "segmented_max", wg, wg, self.part_max, np.uint32(groups), np.uint32(groups),
                        self.part_flags, np.uint32(1), np.uint32(1), self.max_buf, self.flags_buf, lm, lf)
        self.launches = [self.first, second]


def _reduce_wg(dev: Device, prg: cl.Program, names: Sequence[str], requested, per_item: int) -> int:
    return _pick_wg(dev, [cl.Kernel(prg, nm) for nm in names], requested, per_item)


class SegmentedArgmin:
    """Per segment of ``segment`` consecutive values (last one may be shorter): the global index (int32) of the
    minimum, ties to the lowest index, NaN as +inf, and the minimum (float32; +inf for an all-NaN segment).

    ``enqueue(values_buf, out_index_buf, out_value_buf)``: buffers of n float32, n_segments int32 and
    n_segments float32.  One work-group per segment; the result does not depend on the work-group size.
    """

    def __init__(self, dev: Device, n: int, segment: int, work_group_size: int | None = None):
        self.dev = dev
        self.n = _check_n("n", n, 1 << 31)
        self.segment = _check_int("segment", segment, 1, 1 << 31)
        self.n_segments = _ceil_div(self.n, self.segment)
        prg = dev.program(("reduce.cl",))
        wg = _reduce_wg(dev, prg, ["segmented_argmin"], work_group_size, 8)
        if work_group_size is None:  # no more items than a segment has values
            wg = min(wg, 1 << (self.segment - 1).bit_length())
        self.work_group_size = wg
        self._launch = Launch(dev, prg, "segmented_argmin", self.n_segments * wg, wg, None, np.uint32(self.n),
                              np.uint32(self.segment), None, None, cl.LocalMemory(4 * wg), cl.LocalMemory(4 * wg))
        self._bound = (None, None, None)
        self.last_events: list = []

    def enqueue(self, values_buf: cl.Buffer, out_index_buf: cl.Buffer, out_value_buf: cl.Buffer,
                wait_for=None) -> cl.Event:
        bufs = (values_buf, out_index_buf, out_value_buf)
        if bufs != self._bound:
            _buf_check("values_buf", values_buf, 4 * self.n)
            _buf_check("out_index_buf", out_index_buf, 4 * self.n_segments)
            _buf_check("out_value_buf", out_value_buf, 4 * self.n_segments)
            for i, b in ((0, values_buf), (3, out_index_buf), (4, out_value_buf)):
                self._launch.rebind(i, b)
            self._bound = bufs
        self.last_events = [self._launch(wait_for)]
        return self.last_events[0]


def segmented_argmin(dev: Device, values: np.ndarray, segment: int,
                     work_group_size: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(index int32, value float32) per segment; see :class:`SegmentedArgmin`."""
    v = _check_array("values", values, (np.float32,), max_len=1 << 31)
    sa = SegmentedArgmin(dev, v.size, segment, work_group_size)
    ib, vb = dev.empty(4 * sa.n_segments), dev.empty(4 * sa.n_segments)
    ev = sa.enqueue(dev.to_device(v, read_only=True), ib, vb)
    return (dev.from_device(ib, sa.n_segments, np.int32, wait_for=[ev]),
            dev.from_device(vb, sa.n_segments, np.float32))


class SegmentedLogSumExp:
    """Per segment log(sum exp(v)) in float32 (NaN as -inf, all -inf -> -inf, +inf -> +inf); built-in exp/log."""

    def __init__(self, dev: Device, n: int, segment: int, work_group_size: int | None = None):
        self.dev = dev
        self.n = _check_n("n", n, 1 << 31)
        self.segment = _check_int("segment", segment, 1, 1 << 31)
        self.n_segments = _ceil_div(self.n, self.segment)
        prg = dev.program(("reduce.cl",))
        self.work_group_size = wg = _reduce_wg(dev, prg, ["segmented_logsumexp"], work_group_size, 4)
        self._launch = Launch(dev, prg, "segmented_logsumexp", self.n_segments * wg, wg, None, np.uint32(self.n),
                              np.uint32(self.segment), None, cl.LocalMemory(4 * wg))
        self._bound = (None, None)
        self.last_events: list = []

    def enqueue(self, values_buf: cl.Buffer, out_buf: cl.Buffer, wait_for=None) -> cl.Event:
        if (values_buf, out_buf) != self._bound:
            _buf_check("values_buf", values_buf, 4 * self.n)
            _buf_check("out_buf", out_buf, 4 * self.n_segments)
            self._launch.rebind(0, values_buf)
            self._launch.rebind(3, out_buf)
            self._bound = (values_buf, out_buf)
        self.last_events = [self._launch(wait_for)]
        return self.last_events[0]


def segmented_logsumexp(dev: Device, values: np.ndarray, segment: int,
                        work_group_size: int | None = None) -> np.ndarray:
    """log-sum-exp per segment of finite-or--inf float32 values (NaN and +inf are refused)."""
    v = _check_array("values", values, (np.float32,), max_len=1 << 31)
    if np.isnan(v).any():
        raise _bad("values", "contains NaN")
    if np.isposinf(v).any():
        raise _bad("values", "contains +inf")
    sl = SegmentedLogSumExp(dev, v.size, segment, work_group_size)
    ob = dev.empty(4 * sl.n_segments)
    ev = sl.enqueue(dev.to_device(v, read_only=True), ob)
    return dev.from_device(ob, sl.n_segments, np.float32, wait_for=[ev])


class EffectiveSampleSize:
    """ESS = (sum w)^2 / sum w^2 of w = exp(lw - max lw) over n log-weights, into a 1-element float32 buffer.

    Device-side rules for bad input (no exception can leave a kernel): NaN log-weights count as weight 0; when
    some log-weight is +inf or none is above -inf, every weight is taken as 1 (ESS = n).  ``flags_buf`` /
    :meth:`status` report FLAG_* bits of the last call.  The weights are bit-exact (portable exp); the two
    float32 sums are per-item then tree sums, so their last bits depend on the work-group size (ESS_RTOL).
    """

    def __init__(self, dev: Device, n: int, work_group_size: int | None = None):
        self.dev = dev
        self.n = _check_n("n", n)
        prg, _ = _resample_program(dev)
        self.work_group_size = wg = _reduce_wg(dev, prg, ["segmented_max", "weight_sums", "ess_final"],
                                               work_group_size, 8)
        self._mx = _MaxFlags(dev, prg, self.n, wg)
        groups = min(_ceil_div(self.n, wg), wg)
        seg = _ceil_div(self.n, groups)
        groups = _ceil_div(self.n, seg)
        self._parts = s1, s2 = dev.empty(4 * groups), dev.empty(4 * groups)  # kept alive with the kernels
        l1, l2 = cl.LocalMemory(4 * wg), cl.LocalMemory(4 * wg)
        self._ks = Launch(dev, prg, "weight_sums", groups * wg, wg, None, np.uint32(self.n), np.uint32(seg),
                          self._mx.max_buf, self._mx.flags_buf, s1, s2, l1, l2)
        self._kf = Launch(dev, prg, "ess_final", wg, wg, s1, s2, np.uint32(groups), None, l1, l2)
        self._launches = self._mx.launches + [self._ks, self._kf]
        self.flags_buf = self._mx.flags_buf
        self._bound = (None, None)
        self.last_events: list = []

    def enqueue(self, log_w_buf: cl.Buffer, out_buf: cl.Buffer, wait_for=None) -> cl.Event:
        if (log_w_buf, out_buf) != self._bound:
            _buf_check("log_w_buf", log_w_buf, 4 * self.n)
            _buf_check("out_buf", out_buf, 4)
            self._mx.first.rebind(0, log_w_buf)
            self._ks.rebind(0, log_w_buf)
            self._kf.rebind(3, out_buf)
            self._bound = (log_w_buf, out_buf)
        self.last_events = _run(self._launches, wait_for)
        return self.last_events[-1]

    def status(self) -> int:
        """FLAG_* bits of the last enqueue (waits for it)."""
        return int(self.dev.from_device(self.flags_buf, 1, np.uint32)[0])


def _check_log_weights(log_weights) -> np.ndarray:
    lw = _check_array("log_weights", log_weights, (np.float32,), max_len=MAX_SCAN_LENGTH)
    if np.isnan(lw).any():
        raise _bad("log_weights", f"contains NaN (first at index {int(np.flatnonzero(np.isnan(lw))[0])})")
    if np.isposinf(lw).any():
        raise _bad("log_weights", "contains +inf")
    if np.isneginf(lw).all():
        raise _bad("log_weights", "all weights are zero (every log-weight is -inf)")
    return lw


def ess(dev: Device, log_weights: np.ndarray) -> float:
    """Effective sample size (sum w)^2 / sum w^2, w = exp(lw - max), of float32 log-weights; in [1, n]."""
    lw = _check_log_weights(log_weights)
    e = EffectiveSampleSize(dev, lw.size)
    ob = dev.empty(4)
    ev = e.enqueue(dev.to_device(lw, read_only=True), ob)
    return float(dev.from_device(ob, 1, np.float32, wait_for=[ev])[0])


# =============================================================================================================
# resampling
# =============================================================================================================
def _check_scheme(scheme) -> str:
    if not isinstance(scheme, str) or scheme not in RESAMPLE_SCHEMES:
        raise _bad("scheme", f"must be one of {', '.join(RESAMPLE_SCHEMES)}, got {scheme!r}")
    return scheme


class Resampler:
    """Resample n particles from log-weights into ``n_out`` (default n) int32 parent indices, all on the device.

    ``enqueue(log_w_buf, out_index_buf, seed, counter, wait_for=None)`` queues: two-pass max of the log-weights
    (NaN ignored) -> w = exp(lw - max) (portable exp, reduce.cl) -> inclusive Blelloch scan -> CDF / last entry
    (last = 1) -> per output i the position u_i of ``scheme`` (multinomial U_i, stratified (i + U_i)/M,
    systematic (i + U_0)/M; U from Philox counter (0, i, counter, stream)) -> binary search (side "right",
    clamped to n - 1).  A particle of weight exactly 0 is never returned (a position in the rounding sliver of
    its CDF entry goes to the previous non-zero particle, found by a max-scan; see search.cl).  No host
    synchronisation; returns the last event.

    ``weights_buf`` (w, largest exactly 1) and ``cdf_buf`` (normalised CDF) hold the last call's intermediates
    for a tracker's estimate.  Device-side rules for bad log-weights: NaN -> weight 0; +inf present or all -inf
    -> every weight 1 (uniform resampling); :meth:`status` reads the FLAG_* bits of the last call.
    ``bit_exact`` is True when the device has IEEE division, which makes indices identical to
    :func:`clpfpso.reference.resample` for the same seed and counter.

    ``fused=True`` (the trackers' fused path): everything up to the positions in one launch of one work-group
    (search.cl ``resample_prepare``: the same Blelloch tree in local memory), then the pick: 2 launches instead
    of 7 (n <= 512) to 11 (n = 4000), the same bits in every buffer read afterwards (indices, ``weights_buf``,
    ``cdf_buf``, flags).  Only where a tree of the next power of two >= n floats and uints fits the device's
    local memory (``self.fused`` says; else the multi-launch path).
    """

    def __init__(self, dev: Device, n: int, scheme: str = "systematic", n_out: int | None = None,
                 work_group_size: int | None = None, stream: int = STREAM_RESAMPLE, counter_buf=None,
                 counter_stride: int = 1, fused: bool = False, batch: int = 1):
        self.dev = dev
        # batch (clpfpso/cl/batch.cl): B independent resamplings in the same 2 fused launches, one work-group
        # per sequence; sequence s's log-weights, outputs and counter word (stride BATCH_FRAME_WORDS, the
        # tracker's frame block, which holds its key) are its blocks
        self.batch = int(batch)
        self.n = _check_n("n", n)
        self.n_out = self.n if n_out is None else _check_n("n_out", n_out)
        self.scheme = _check_scheme(scheme)
        self.stream = _check_int("stream", stream, 0, 1 << 32)
        prg, self.bit_exact = _resample_program(dev)
        wg = _reduce_wg(dev, prg, ["segmented_max"], work_group_size, 8)
        self.work_group_size = wg
        self._mx = _MaxFlags(dev, prg, self.n, wg)
        self.flags_buf = self._mx.flags_buf
        self.weights_buf = dev.empty(4 * self.n)
        self._cdf_raw = dev.empty(4 * self.n)
        self.cdf_buf = dev.empty(4 * self.n)
        self._scanner = Scanner(dev, self.n, np.float32, work_group_size)
        self._nz, self._prev = dev.empty(4 * self.n), dev.empty(4 * self.n)
        self._max_scanner = Scanner(dev, self.n, np.uint32, work_group_size, op="max")
        self._prg = prg
        if self.batch > 1:
            self._prg = prg = _resample_program(dev, {"CLPFPSO_BATCH": 1})[0]
            Bt = self.batch
            self.weights_buf, self.cdf_buf = dev.empty(Bt * 4 * self.n), dev.empty(Bt * 4 * self.n)
            self._prev = dev.empty(Bt * 4 * self.n)
            self._bmax, self.flags_buf = dev.empty(Bt * 4), dev.empty(Bt * 4)
        self._kw = _elementwise(dev, cl.Kernel(prg, "resample_weights"), self.n, None, np.uint32(self.n),
                                self._mx.max_buf, self._mx.flags_buf, self.weights_buf, self._nz)
        self._kn = _elementwise(dev, cl.Kernel(prg, "resample_normalise"), self.n, self._cdf_raw,
                                np.uint32(self.n), self.cdf_buf)
        # the counter of the positions' uniforms is counter + counter_stride * counter_buf[0]: with a device
        # counter (a tracker's frame word) nothing is re-set per frame; one search launch per counter offset
        if counter_buf is None:
            self._counter_buf, self._counter_stride = dev.to_device(np.zeros(1, np.uint32)), 0
        else:
            _buf_check("counter_buf", counter_buf, 4)
            self._counter_buf = counter_buf
            self._counter_stride = _check_int("counter_stride", counter_stride, 0, 1 << 32)
        self._searches: dict = {}
        self._pre = self._mx.launches + [self._kw]
        self._bound = (None, None)
        self._seed = None
        self.last_events: list = []
        # fused (issue 11 item 4): max, weights, both scans, normalisation and the positions in one launch of
        # one work-group (search.cl resample_prepare), then the pick: 2 launches, the same bits; only where
        # the whole tree (P >= n floats and uints) fits the group's local memory
        self._tree = 1 << max(0, (self.n - 1).bit_length())
        k = cl.Kernel(prg, "resample_prepare")
        pwg = min(_pow2_floor(min(dev.max_work_group_size, _kernel_wg_limit(dev, k))), wg)
        self.fused = bool(fused) and 8 * self._tree + 8 * pwg + 64 <= dev.local_mem_size
        if self.batch > 1 and not self.fused:
            raise InputError(f"a batched resampling runs the fused launches only (fused=True, and the tree of "
                             f"{self.n} particles in one work-group's local memory on '{dev.name}')",
                             field="fused")
        if self.fused:
            self._prep_wg = pwg
            self._pos = dev.empty(self.batch * 4 * self.n_out)
            self._preps: dict = {}
            k = cl.Kernel(prg, "resample_pick")
            wg_pick = elementwise_local(dev, k)
            self._pick = Launch(dev, k, "resample_pick", *batched(cover(self.n_out, wg_pick), wg_pick, self.batch),
                                self.cdf_buf, self.weights_buf, self._prev, np.uint32(self.n),
                                np.uint32(self.n_out), self._pos, None)

    def _prepare(self, counter: int) -> Launch:
        """The resample_prepare launch for this counter offset (as _search)."""
        key = counter if self._counter_stride else 0
        launch = self._preps.get(key)
        if launch is None:
            lo, hi = seed_key(self._seed)
            wg, P = self._prep_wg, self._tree
            mx, fl = (self._mx.max_buf, self._mx.flags_buf) if self.batch == 1 else (self._bmax, self.flags_buf)
            launch = Launch(self.dev, cl.Kernel(self._prg, "resample_prepare"), "resample_prepare",
                            *batched(wg, wg, self.batch), self._bound[0], np.uint32(self.n), np.uint32(P), mx, fl,
                            self.weights_buf, self.cdf_buf, self._prev, np.uint32(self.n_out),
                            np.uint32(RESAMPLE_SCHEMES[self.scheme]), lo, hi, np.uint32(counter), self._counter_buf,
                            np.uint32(self._counter_stride), np.uint32(self.stream), self._pos,
                            cl.LocalMemory(4 * P), cl.LocalMemory(4 * P), cl.LocalMemory(4 * wg),
                            cl.LocalMemory(4 * wg))
            self._preps[key] = launch
        launch.set(12, counter)
        launch.rebind(0, self._bound[0])
        return launch

    def _search(self, counter: int) -> Launch:
        """The resample_search launch for this counter (offset): one per offset with a device counter (a
        tracker's few per-frame offsets), else one whose counter argument is re-set when it changes."""
        key = counter if self._counter_stride else 0
        launch = self._searches.get(key)
        if launch is None:
            lo, hi = seed_key(self._seed)
            launch = _elementwise(self.dev, cl.Kernel(self._prg, "resample_search"), self.n_out,
                                  self.cdf_buf, self.weights_buf, self._prev, np.uint32(self.n),
                                  np.uint32(self.n_out), np.uint32(RESAMPLE_SCHEMES[self.scheme]), lo, hi,
                                  np.uint32(counter), self._counter_buf, np.uint32(self._counter_stride),
                                  np.uint32(self.stream), self._bound[1])
            self._searches[key] = launch
        launch.set(8, counter)
        launch.rebind(12, self._bound[1])
        return launch

    def enqueue(self, log_w_buf: cl.Buffer, out_index_buf: cl.Buffer, seed: int, counter: int = 0,
                wait_for=None) -> cl.Event:
        if (log_w_buf, out_index_buf) != self._bound:
            _buf_check("log_w_buf", log_w_buf, 4 * self.n)
            _buf_check("out_index_buf", out_index_buf, 4 * self.n_out)
            self._mx.first.rebind(0, log_w_buf)
            self._kw.rebind(0, log_w_buf)
            self._bound = (log_w_buf, out_index_buf)
        if seed != self._seed:
            lo, hi = seed_key(seed)
            self._seed = int(seed)
            for launch in self._searches.values():
                launch.set(6, lo)
                launch.set(7, hi)
            for launch in getattr(self, "_preps", {}).values():
                launch.set(10, lo)
                launch.set(11, hi)
        if self.fused:
            prep = self._prepare(_check_int("counter", counter, 0, 1 << 32))
            self._pick.rebind(6, out_index_buf)
            self.last_events = _run([prep, self._pick], wait_for)
            return self.last_events[-1]
        search = self._search(_check_int("counter", counter, 0, 1 << 32))
        ev = _run(self._pre, wait_for)
        self._scanner.enqueue(self.weights_buf, self._cdf_raw, inclusive=True)
        ev += self._scanner.last_events
        self._max_scanner.enqueue(self._nz, self._prev, inclusive=True)
        ev += self._max_scanner.last_events
        ev += _run([self._kn, search])
        self.last_events = ev
        return ev[-1]

    def status(self) -> int:
        """FLAG_* bits of the last enqueue (waits for it)."""
        return int(self.dev.from_device(self.flags_buf, 1, np.uint32)[0])


def resample(dev: Device, log_weights: np.ndarray, scheme: str, seed: int, n_out: int | None = None,
             counter: int = 0) -> np.ndarray:
    """Parent indices (int32, n_out of them) resampled from float32 log-weights; see :class:`Resampler`."""
    lw = _check_log_weights(log_weights)
    _check_seed(seed)
    _check_int("counter", counter, 0, 1 << 32)
    r = Resampler(dev, lw.size, _check_scheme(scheme), n_out)
    out = dev.empty(4 * r.n_out)
    ev = r.enqueue(dev.to_device(lw, read_only=True), out, seed, counter)
    return dev.from_device(out, r.n_out, np.int32, wait_for=[ev])

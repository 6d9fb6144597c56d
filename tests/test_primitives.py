"""Kernels of philox.cl, scan.cl, search.cl, reduce.cl vs their numpy twins in clpfpso.reference."""
from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest
from scipy import stats

from clpfpso import primitives as P
from clpfpso import reference as R
from clpfpso.device import load_source
from clpfpso.errors import InputError
from tolerances import (ESS_RTOL, LSE_ATOL, LSE_RTOL, NORMAL_ATOL, NORMAL_RTOL, STAT_CHI2_P, STAT_KS_P,
                        STAT_Z)

SIZES = [1, 2, 3, 7, 8, 9, 63, 64, 65, 255, 256, 257, 1023, 1024, 1025]
SMALL_WG = [1, 4, 8, 32, None]
KAT = [
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF,) * 2, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    ((0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344), (0xA4093822, 0x299F31D0),
     (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1)),
]


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).view(np.uint32)


# ---- philox.cl ----------------------------------------------------------------------------------------------
def test_philox_kat_on_device(dev):
    ctr = np.array([k[0] for k in KAT], np.uint32)
    key = np.array([k[1] for k in KAT], np.uint32)
    got = P.philox4x32(dev, ctr, key)
    assert [tuple(int(w) for w in row) for row in got] == [k[2] for k in KAT]


def test_philox_device_equals_numpy_on_1e5_counters(dev):
    rng = np.random.default_rng(100)
    n = 100_003
    ctr = rng.integers(0, 2**32, (n, 4), dtype=np.uint32)
    keys = rng.integers(0, 2**32, (n, 2), dtype=np.uint32)
    assert np.array_equal(P.philox4x32(dev, ctr, keys), R.philox4x32_10(ctr, keys))
    key = np.array([0xDEADBEEF, 0x12345678], np.uint32)
    assert np.array_equal(P.philox4x32(dev, ctr, key), R.philox4x32_10(ctr, key))


@pytest.mark.parametrize("n", [1, 3, 4, 5, 1023, 1024, 1025])
@pytest.mark.parametrize("wg", [1, 4, 64, None])
def test_uniform_bit_exact_any_work_group(dev, n, wg):
    seed = (0x9E3779B97F4A7C15 + n) % 2**64
    got = P.uniform(dev, n, seed, stream=P.STREAM_PF_NOISE, counter=17, work_group_size=wg)
    assert got.dtype == np.float32 and got.shape == (n,)
    assert np.array_equal(bits(got), bits(R.uniform(n, seed, stream=P.STREAM_PF_NOISE, counter=17)))


@pytest.mark.parametrize("n", [1, 5, 1023, 4096])
@pytest.mark.parametrize("wg", [1, 32, None])
def test_normal_matches_float64_box_muller(dev, n, wg):
    got = P.normal(dev, n, 42 + n, stream=3, counter=2, work_group_size=wg)
    want = R.normal(n, 42 + n, stream=3, counter=2)
    assert np.isfinite(got).all()
    assert np.allclose(got, want, rtol=NORMAL_RTOL, atol=NORMAL_ATOL), np.abs(got - want).max()


def _helper_program(dev):
    src = load_source("philox.cl") + """
__kernel void t_u01(__global const uint *w, __global float *u) {
    uint i = get_global_id(0); u[i] = u01_from_u32(w[i]); }
__kernel void t_bm(__global const float *u, __global float *z) {
    uint i = get_global_id(0); float2 r = philox_box_muller(u[2 * i], u[2 * i + 1]); z[2 * i] = r.x; z[2 * i + 1] = r.y; }
__kernel void t_fns(__global const uint4 *c, __global const uint2 *k, __global float4 *u, __global float4 *z) {
    uint i = get_global_id(0); u[i] = philox_uniform4(k[i], c[i]); z[i] = philox_normal4(k[i], c[i]); }
"""
    return dev.build_source(src, "philox-helpers")


def test_device_functions_at_the_extremes(dev):
    prg = _helper_program(dev)
    w = np.array([0, 1, 511, 512, 1 << 31, 0xFFFFFE00, 0xFFFFFFFF, 12345], np.uint32)
    wb, ub = dev.to_device(w), dev.empty(4 * w.size)
    k = cl.Kernel(prg, "t_u01")
    k.set_args(wb, ub)
    cl.enqueue_nd_range_kernel(dev.queue, k, (w.size,), None)
    u = dev.from_device(ub, w.size, np.float32)
    assert np.array_equal(bits(u), bits(R.u01_from_u32(w)))
    assert u.min() == np.float32(2.0 ** -24) and u.max() == np.float32(1 - 2.0 ** -24)
    # Box-Muller at the most extreme uniforms stays finite
    uu = np.array([2.0 ** -24, 2.0 ** -24, 2.0 ** -24, 0.25, 1 - 2.0 ** -24, 1 - 2.0 ** -24, 0.5, 0.125],
                  np.float32)
    ubuf, zbuf = dev.to_device(uu), dev.empty(4 * uu.size)
    k2 = cl.Kernel(prg, "t_bm")
    k2.set_args(ubuf, zbuf)
    cl.enqueue_nd_range_kernel(dev.queue, k2, (uu.size // 2,), None)
    z = dev.from_device(zbuf, uu.size, np.float32)
    assert np.isfinite(z).all()
    assert np.allclose(z, R.box_muller(uu), rtol=NORMAL_RTOL, atol=NORMAL_ATOL)
    # philox_uniform4 / philox_normal4 (key, ctr) argument order as documented
    rng = np.random.default_rng(3)
    c = rng.integers(0, 2**32, (16, 4), dtype=np.uint32)
    kk = rng.integers(0, 2**32, (16, 2), dtype=np.uint32)
    cb, kb, u4, z4 = dev.to_device(c), dev.to_device(kk), dev.empty(16 * 16), dev.empty(16 * 16)
    k3 = cl.Kernel(prg, "t_fns")
    k3.set_args(cb, kb, u4, z4)
    cl.enqueue_nd_range_kernel(dev.queue, k3, (16,), None)
    uw = R.u01_from_u32(R.philox4x32_10(c, kk).reshape(-1))
    assert np.array_equal(bits(dev.from_device(u4, 64, np.float32)), bits(uw))
    assert np.allclose(dev.from_device(z4, 64, np.float32), R.box_muller(uw), rtol=NORMAL_RTOL, atol=NORMAL_ATOL)


def _z_mean(x, mu, sigma):
    return abs(x.mean() - mu) / (sigma / np.sqrt(x.size))


def test_uniform_statistics(dev):
    n = 1 << 18
    u = P.uniform(dev, n, 2024).astype(np.float64)
    assert u.min() > 0 and u.max() < 1
    assert _z_mean(u, 0.5, np.sqrt(1 / 12)) < STAT_Z                       # false-failure 5.7e-7
    # sample variance: Var(s^2) ~ (mu4 - sigma^4) / n with mu4 = 1/80, sigma^4 = 1/144
    assert abs(u.var() - 1 / 12) / np.sqrt((1 / 80 - 1 / 144) / n) < STAT_Z  # false-failure 5.7e-7
    assert stats.kstest(u, "uniform").pvalue > STAT_KS_P                   # false-failure 1e-6
    # neighbouring words and two streams are uncorrelated: |r| sqrt(n) ~ N(0, 1)
    assert abs(np.corrcoef(u[:-1], u[1:])[0, 1]) * np.sqrt(n) < STAT_Z      # false-failure 5.7e-7
    u2 = P.uniform(dev, n, 2024, stream=1).astype(np.float64)
    assert abs(np.corrcoef(u, u2)[0, 1]) * np.sqrt(n) < STAT_Z              # false-failure 5.7e-7


def test_normal_statistics(dev):
    n = 1 << 18
    z = P.normal(dev, n, 7).astype(np.float64)
    assert np.isfinite(z).all() and np.abs(z).max() < 5.8
    assert _z_mean(z, 0.0, 1.0) < STAT_Z                                   # false-failure 5.7e-7
    assert abs(z.var() - 1) / np.sqrt(2 / n) < STAT_Z                      # Var(s^2) = 2/n; 5.7e-7
    assert stats.kstest(z, "norm").pvalue > STAT_KS_P                      # false-failure 1e-6
    # the two outputs of one Box-Muller pair are uncorrelated
    assert abs(np.corrcoef(z[0::2], z[1::2])[0, 1]) * np.sqrt(n / 2) < STAT_Z


def test_rng_seed_key_counter_and_stream_all_matter(dev):
    base = P.uniform(dev, 64, 5)
    for other in (P.uniform(dev, 64, 5 + (1 << 32)), P.uniform(dev, 64, 6), P.uniform(dev, 64, 5, counter=1),
                  P.uniform(dev, 64, 5, stream=1)):
        assert not np.array_equal(base, other)
    assert np.array_equal(base, P.uniform(dev, 64, 5))


def test_stream_ids_are_distinct():
    assert len(set(P.STREAMS.values())) == len(P.STREAMS) >= 8
    assert all(0 <= v < 2**32 for v in P.STREAMS.values())


# ---- scan.cl ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("wg", SMALL_WG)
def test_scan_float_bit_exact_all_sizes(dev, wg):
    rng = np.random.default_rng(0 if wg is None else wg)
    for n in SIZES:
        x = (rng.standard_normal(n) * 3).astype(np.float32)
        for inclusive, fn in ((True, P.inclusive_scan), (False, P.exclusive_scan)):
            got = fn(dev, x, work_group_size=wg)
            assert np.array_equal(bits(got), bits(R.blelloch_scan(x, inclusive))), (n, inclusive)


@pytest.mark.parametrize("wg", SMALL_WG)
def test_scan_int_exact_and_wrapping(dev, wg):
    rng = np.random.default_rng(1)
    for n in SIZES:
        x = rng.integers(-2**31, 2**31, n, dtype=np.int32)  # sums overflow int32: wraps like numpy
        assert np.array_equal(P.inclusive_scan(dev, x, wg), np.cumsum(x, dtype=np.int32))
        excl = P.exclusive_scan(dev, x, wg)
        assert excl[0] == 0 and np.array_equal(excl[1:], np.cumsum(x, dtype=np.int32)[:-1])
    xu = rng.integers(0, 2**32, 300, dtype=np.uint32)
    assert np.array_equal(P.inclusive_scan(dev, xu, wg), np.cumsum(xu, dtype=np.uint32))


def test_scan_multilevel_depth(dev):
    # levels = 1 + ceil(log_{2W} n) - ...: W = 1 (blocks of 2) on 1025 -> 11; W = 4 (blocks of 8): 4096 -> 4, 4097 -> 5
    s = P.Scanner(dev, 1025, np.float32, work_group_size=1)
    assert s.levels == 11
    assert P.Scanner(dev, 4096, np.int32, work_group_size=4).levels == 4
    assert P.Scanner(dev, 4097, np.int32, work_group_size=4).levels == 5
    x = np.ones(1025, np.float32)
    assert np.array_equal(s.scan(x), np.arange(1, 1026, dtype=np.float32))


def test_scan_result_independent_of_work_group_size(dev):
    x = np.random.default_rng(3).random(5000).astype(np.float32)
    ref = P.inclusive_scan(dev, x, work_group_size=2)
    for wg in (8, 64, None):
        assert np.array_equal(bits(P.inclusive_scan(dev, x, work_group_size=wg)), bits(ref))


def test_scan_float_cdf_accuracy_1e6_weights(dev):
    n = 1_000_000
    w = np.random.default_rng(4).random(n).astype(np.float32)
    w /= w.astype(np.float64).sum().astype(np.float32)  # normalised weights
    got = P.inclusive_scan(dev, w).astype(np.float64)
    exact = np.cumsum(w.astype(np.float64))
    err = np.abs(got - exact)
    assert (err <= R.scan_error_bound(w)).all()
    # the bound is (2*20+1) * 2^-24 ~ 2.4e-6 of the total; a sequential float32 cumsum is far worse
    assert err.max() <= 41 * 2.0 ** -24 * exact[-1]
    seq = np.abs(np.cumsum(w, dtype=np.float32) - exact).max()
    assert err.max() < seq


def test_scanner_reuses_buffers_and_rejects_aliasing(dev):
    s = P.Scanner(dev, 100, np.int32, work_group_size=8)
    xb, ob = dev.to_device(np.arange(100, dtype=np.int32)), dev.empty(400)
    ev = s.enqueue(xb, ob, inclusive=False)
    assert np.array_equal(dev.from_device(ob, 100, np.int32, wait_for=[ev]), np.cumsum(np.arange(100))
                          - np.arange(100))
    ev = s.enqueue(xb, ob, inclusive=True)
    assert np.array_equal(dev.from_device(ob, 100, np.int32, wait_for=[ev]), np.cumsum(np.arange(100)))
    with pytest.raises(InputError, match="out_buf"):
        s.enqueue(xb, xb)
    with pytest.raises(InputError, match="x_buf"):
        s.enqueue(dev.empty(40), ob)


# ---- search.cl ----------------------------------------------------------------------------------------------
def test_searchsorted_matches_numpy(dev):
    rng = np.random.default_rng(6)
    for n in SIZES:
        a = np.sort(rng.integers(0, 20, n).astype(np.float32))  # duplicates
        v = np.concatenate([rng.integers(-2, 22, 300).astype(np.float32), a,
                            np.array([-np.inf, np.inf], np.float32)])
        got = P.searchsorted(dev, a, v)
        assert got.dtype == np.int32
        assert np.array_equal(got, np.minimum(np.searchsorted(a, v, side="right"), n - 1)), n


def _lw(rng, n, spread=3.0):
    return (rng.standard_normal(n) * spread).astype(np.float32)


@pytest.mark.parametrize("scheme", ["multinomial", "stratified", "systematic"])
@pytest.mark.parametrize("wg", [4, 32, None])
@pytest.mark.parametrize("fused", [False, True])
def test_resample_bit_exact_vs_reference(dev, scheme, wg, fused):
    """Both paths: the multi-launch one and the fused one (search.cl resample_prepare + resample_pick)."""
    rng = np.random.default_rng(hash((scheme, wg)) % 2**32)
    for n in [1, 2, 7, 8, 9, 255, 256, 257, 1000]:
        for n_out in sorted({n, max(1, n // 3), 2 * n + 1}):
            lw = _lw(rng, n)
            lw[rng.random(n) < 0.1] = -np.inf
            lw[rng.integers(n)] = 0.5  # at least one finite
            if n > 2:
                lw[rng.integers(n)] = np.nan  # NaN -> weight 0
            r = P.Resampler(dev, n, scheme, n_out, work_group_size=wg, fused=fused)
            assert r.fused == fused
            assert r.bit_exact  # PoCL and mainstream GPUs offer IEEE division
            out = dev.empty(4 * n_out)
            ev = r.enqueue(dev.to_device(lw), out, seed=n * 1000 + n_out, counter=9)
            got = dev.from_device(out, n_out, np.int32, wait_for=[ev])
            u = R.resample_uniforms(n * 1000 + n_out, n_out, scheme, counter=9, stream=P.STREAM_RESAMPLE)
            want = R.resample(lw, scheme, u, n_out)
            assert np.array_equal(got, want), (n, n_out)
            assert not np.isin(got, np.flatnonzero(np.isneginf(lw))).any()  # zero weight never drawn
            # intermediates are the oracle's bit for bit
            assert np.array_equal(bits(dev.from_device(r.weights_buf, n, np.float32)), bits(R.weights(lw)))
            assert np.array_equal(bits(dev.from_device(r.cdf_buf, n, np.float32)),
                                  bits(R.resample_cdf(R.weights(lw))))


def test_resample_wrapper_same_seed_same_indices_and_counter_changes_them(dev):
    lw = np.zeros(512, np.float32)
    a = P.resample(dev, lw, "multinomial", seed=3, counter=0)
    assert np.array_equal(a, P.resample(dev, lw, "multinomial", seed=3, counter=0))
    assert not np.array_equal(a, P.resample(dev, lw, "multinomial", seed=3, counter=1))
    assert np.array_equal(a, R.resample(lw, "multinomial", R.resample_uniforms(3, 512, "multinomial", 0)))


def test_resample_statistics(dev):
    rng = np.random.default_rng(12)
    n, m = 64, 1 << 15
    lw = _lw(rng, n, 1.0)
    p = np.exp(lw.astype(np.float64) - lw.max())
    p /= p.sum()
    expect = m * p
    counts = {s: np.bincount(P.resample(dev, lw, s, seed=77, n_out=m), minlength=n)
              for s in ("multinomial", "stratified", "systematic")}
    # multinomial: chi-square goodness of fit, false-failure rate STAT_CHI2_P = 1e-6
    assert stats.chisquare(counts["multinomial"], expect).pvalue > STAT_CHI2_P
    # systematic: every count is floor or ceil of M w_i (exact property; slack for float32 positions)
    assert (np.abs(counts["systematic"] - expect) < 1 + 1e-2).all()
    # stratified: each of a particle's strata adds at most one extra: |count - M w_i| < 2
    assert (np.abs(counts["stratified"] - expect) < 2 + 1e-2).all()


def test_resample_never_returns_a_zero_weight_particle_from_a_cdf_sliver(dev):
    # Tree-scan rounding gives some zero-weight entries c[j] > c[j-1] (by ~1 ulp).  This fixed case has 44 such
    # slivers and seed 0's 2^19 multinomial positions hit one: the raw search would return a weight-0 particle.
    rng = np.random.default_rng(21)
    n, m = 1000, 1 << 19
    lw = (rng.standard_normal(n) * 3).astype(np.float32)
    lw[rng.random(n) < 0.5] = -np.inf
    w = R.weights(lw)
    raw = R.searchsorted_clamped(R.resample_cdf(w), R.resample_positions(R.resample_uniforms(0, m, "multinomial"),
                                                                         "multinomial", m))
    assert (w[raw] == 0).sum() >= 1  # the case really exercises the sliver rule
    got = P.resample(dev, lw, "multinomial", seed=0, n_out=m)
    assert (w[got] > 0).all()
    r = P.Resampler(dev, n, "multinomial", m, fused=True)  # the fused path's pick follows the same rule
    out = dev.empty(4 * m)
    ev = r.enqueue(dev.to_device(lw), out, seed=0)
    assert np.array_equal(dev.from_device(out, m, np.int32, wait_for=[ev]), got)
    assert np.array_equal(got, R.resample(lw, "multinomial", R.resample_uniforms(0, m, "multinomial"), m))


@pytest.mark.parametrize("wg", [1, 8, None])
def test_max_scan(dev, wg):
    rng = np.random.default_rng(22)
    for n in SIZES:
        x = np.where(rng.random(n) < 0.3, np.arange(1, n + 1), 0).astype(np.uint32)
        s = P.Scanner(dev, n, np.uint32, work_group_size=wg, op="max")
        assert np.array_equal(s.scan(x), np.maximum.accumulate(x))
        assert np.array_equal(s.scan(x, inclusive=False), R.blelloch_scan(x, False, op="max"))
    with pytest.raises(InputError, match="op"):
        P.Scanner(dev, 4, np.float32, op="max")


def test_resample_degenerate_weights(dev):
    lw = np.full(300, -np.inf, np.float32)
    lw[123] = -1e30  # the only non-zero weight, however small in absolute terms
    for s in ("multinomial", "stratified", "systematic"):
        assert (P.resample(dev, lw, s, seed=1) == 123).all()
    lw = np.zeros(100, np.float32)
    lw[50:] = -88.0  # relative weight below FLT_MIN: exactly 0, never drawn
    assert P.resample(dev, lw, "multinomial", seed=2, n_out=5000).max() < 50


@pytest.mark.parametrize("fused", [False, True])
def test_resampler_device_rules_for_bad_log_weights(dev, fused):
    r = P.Resampler(dev, 8, "systematic", fused=fused)
    assert r.fused == fused
    out = dev.empty(32)
    lw = np.zeros(8, np.float32)
    lw[3] = np.nan
    ev = r.enqueue(dev.to_device(lw), out, seed=1)
    got = dev.from_device(out, 8, np.int32, wait_for=[ev])
    assert r.status() == P.FLAG_NAN and 3 not in got
    for bad, flag in ((np.full(8, -np.inf, np.float32), P.FLAG_ALL_NEGINF),
                      (np.array([0, np.inf, 0, 0, 0, 0, 0, 0], np.float32), P.FLAG_POSINF)):
        ev = r.enqueue(dev.to_device(bad), out, seed=1)
        got = dev.from_device(out, 8, np.int32, wait_for=[ev])
        assert r.status() & flag
        assert np.array_equal(np.sort(got), np.arange(8))  # uniform weights + systematic -> each once
        assert (dev.from_device(r.weights_buf, 8, np.float32) == 1).all()


@pytest.mark.parametrize("wg", [4, None])
def test_ess(dev, wg):
    rng = np.random.default_rng(13)
    for n in [1, 2, 255, 256, 257, 4097]:
        lw = _lw(rng, n, 2.0)
        e = P.EffectiveSampleSize(dev, n, work_group_size=wg)
        ob = dev.empty(4)
        ev = e.enqueue(dev.to_device(lw), ob)
        got = float(dev.from_device(ob, 1, np.float32, wait_for=[ev])[0])
        assert got == pytest.approx(R.ess(lw), rel=ESS_RTOL) and e.status() == 0
    assert P.ess(dev, np.zeros(100, np.float32)) == pytest.approx(100, rel=ESS_RTOL)
    one = np.full(100, -np.inf, np.float32)
    one[7] = 0
    assert P.ess(dev, one) == 1.0


# ---- reduce.cl ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("wg", [1, 4, 32, None])
def test_segmented_argmin_bit_exact(dev, wg):
    rng = np.random.default_rng(14)
    for n in [1, 7, 8, 9, 255, 256, 257, 1000]:
        for seg in sorted({1, 3, 8, 33, n, n + 5}):
            v = rng.integers(0, 5, n).astype(np.float32)  # many ties
            v[rng.random(n) < 0.1] = np.nan
            idx, val = P.segmented_argmin(dev, v, seg, work_group_size=wg)
            ridx, rval = R.segmented_argmin(v, seg)
            assert np.array_equal(idx, ridx) and np.array_equal(bits(val), bits(rval)), (n, seg)


def test_segmented_argmin_all_nan_and_infinite_segments(dev):
    v = np.array([np.nan, np.nan, np.inf, np.nan, -np.inf, 1, -0.0, 0.0], np.float32)
    idx, val = P.segmented_argmin(dev, v, 2)
    assert idx.tolist() == [0, 2, 4, 6]
    assert val[0] == np.inf and val[1] == np.inf and val[2] == -np.inf and val[3] == 0


def test_segmented_argmin_class_no_host_round_trip(dev):
    sa = P.SegmentedArgmin(dev, 1000, 100, work_group_size=16)
    v = np.random.default_rng(15).random(1000).astype(np.float32)
    vb, ib, ob = dev.to_device(v), dev.empty(40), dev.empty(40)
    for k in range(2):  # arguments stay bound between calls
        v2 = v + k
        dev.write(vb, v2)
        ev = sa.enqueue(vb, ib, ob)
        assert np.array_equal(dev.from_device(ib, 10, np.int32, wait_for=[ev]), R.segmented_argmin(v2, 100)[0])


@pytest.mark.parametrize("wg", [1, 8, None])
def test_segmented_logsumexp(dev, wg):
    rng = np.random.default_rng(16)
    for n, seg in [(1, 1), (9, 4), (1000, 33), (1024, 1024)]:
        v = (rng.standard_normal(n) * 20).astype(np.float32)
        v[rng.random(n) < 0.1] = -np.inf
        got = P.segmented_logsumexp(dev, v, seg, work_group_size=wg)
        want = R.segmented_logsumexp(v, seg)
        fin = np.isfinite(want)
        assert np.array_equal(got[~fin], want[~fin])
        assert np.allclose(got[fin], want[fin], rtol=LSE_RTOL, atol=LSE_ATOL)
    assert P.segmented_logsumexp(dev, np.full(4, -np.inf, np.float32), 2).tolist() == [-np.inf, -np.inf]


# ---- argument checking --------------------------------------------------------------------------------------
def test_bad_arguments_raise_value_errors_naming_the_argument(dev):
    lw = np.zeros(8, np.float32)
    cases = [
        (lambda: P.resample(dev, lw, "residual", 1), "scheme"),
        (lambda: P.resample(dev, lw.astype(np.float64), "systematic", 1), "float32"),
        (lambda: P.resample(dev, np.array([0, np.nan], np.float32), "systematic", 1), "NaN"),
        (lambda: P.resample(dev, np.full(3, -np.inf, np.float32), "systematic", 1), "-inf"),
        (lambda: P.resample(dev, np.array([np.inf], np.float32), "systematic", 1), r"\+inf"),
        (lambda: P.resample(dev, np.zeros(0, np.float32), "systematic", 1), "empty"),
        (lambda: P.resample(dev, np.zeros((2, 2), np.float32), "systematic", 1), "1-D"),
        (lambda: P.resample(dev, lw, "systematic", -1), "seed"),
        (lambda: P.resample(dev, lw, "systematic", 1, counter=2**32), "counter"),
        (lambda: P.resample(dev, lw, "systematic", 1, n_out=0), "n_out"),
        (lambda: P.ess(dev, np.array([np.nan], np.float32)), "NaN"),
        (lambda: P.inclusive_scan(dev, np.zeros(4, np.float64)), "dtype"),
        (lambda: P.inclusive_scan(dev, np.zeros(4, np.float32), work_group_size=3), "power of two"),
        (lambda: P.inclusive_scan(dev, np.zeros(0, np.int32)), "empty"),
        (lambda: P.inclusive_scan(dev, [1, 2, 3]), "numpy array"),
        (lambda: P.searchsorted(dev, np.array([2, 1], np.float32), np.zeros(1, np.float32)), "sorted"),
        (lambda: P.searchsorted(dev, np.array([1, 2], np.float32), np.array([np.nan], np.float32)), "NaN"),
        (lambda: P.philox4x32(dev, np.zeros((3, 3), np.uint32), np.zeros(2, np.uint32)), r"\(n, 4\)"),
        (lambda: P.philox4x32(dev, np.zeros((3, 4), np.uint32), np.zeros((2, 2), np.uint32)), "keys"),
        (lambda: P.philox4x32(dev, np.zeros((3, 4), np.int64), np.zeros(2, np.uint32)), "uint32"),
        (lambda: P.uniform(dev, 0, 1), "n"),
        (lambda: P.normal(dev, 4, 2**64), "seed"),
        (lambda: P.uniform(dev, 4, 1.5), "seed"),
        (lambda: P.segmented_argmin(dev, np.zeros(4, np.float32), 0), "segment"),
        (lambda: P.segmented_argmin(dev, np.zeros(4, np.int32), 2), "float32"),
        (lambda: P.segmented_logsumexp(dev, np.array([np.nan], np.float32), 1), "NaN"),
    ]
    for fn, msg in cases:
        with pytest.raises(ValueError, match=msg) as info:
            fn()
        assert isinstance(info.value, InputError) and info.value.field, msg

"""Self-checks of the numpy oracles in clpfpso.reference (no device): known answers, agreement with plain
numpy where the oracle claims it, and the stated error bounds."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from clpfpso import reference as R
from tolerances import EXP_WEIGHT_RTOL, STAT_KS_P

# Random123 known-answer vectors for Philox4x32-10 (kat_vectors): counter, key, expected words.
KAT = [
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF,) * 2, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    ((0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344), (0xA4093822, 0x299F31D0),
     (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1)),
]
SIZES = [1, 2, 3, 7, 8, 9, 31, 32, 33, 255, 256, 257, 1000]


@pytest.mark.parametrize("ctr,key,want", KAT)
def test_philox_kat(ctr, key, want):
    got = R.philox4x32_10(np.array([ctr], np.uint32), np.array(key, np.uint32))
    assert got.dtype == np.uint32
    assert tuple(int(w) for w in got[0]) == want


def test_philox_per_row_keys_equal_single_key_calls():
    rng = np.random.default_rng(11)
    ctr = rng.integers(0, 2**32, (64, 4), dtype=np.uint32)
    key = rng.integers(0, 2**32, (64, 2), dtype=np.uint32)
    rows = np.vstack([R.philox4x32_10(ctr[i:i + 1], key[i]) for i in range(64)])
    assert np.array_equal(R.philox4x32_10(ctr, key), rows)


def test_seed_key_layout():
    assert R.seed_key(0x0123456789ABCDEF).tolist() == [0x89ABCDEF, 0x01234567]


def test_u01_extremes_and_exactness():
    w = np.array([0, 1, 511, 512, 0xFFFFFE00, 0xFFFFFFFF], np.uint32)
    u = R.u01_from_u32(w)
    assert u.dtype == np.float32
    assert u[0] == u[1] == u[2] == np.float32(2.0 ** -24)
    assert u[3] == np.float32(1.5 * 2.0 ** -23)
    assert u[4] == u[5] == np.float32(1 - 2.0 ** -24)
    assert ((u > 0) & (u < 1)).all()
    # exact: equals the float64 formula without rounding
    assert np.array_equal(u.astype(np.float64), ((w >> 9).astype(np.float64) + 0.5) * 2.0 ** -23)


def test_flat_layout_word_order():
    n = 13
    ctr = R.flat_counters(n, counter=5, stream=9)
    assert ctr.shape == (4, 4) and ctr[:, 0].tolist() == [0, 1, 2, 3] and (ctr[:, 1] == 0).all()
    assert (ctr[:, 2] == 5).all() and (ctr[:, 3] == 9).all()
    words = R.philox4x32_10(ctr, R.seed_key(77))
    assert np.array_equal(R.uniform(n, 77, stream=9, counter=5), R.u01_from_u32(words.reshape(-1)[:n]))


def test_box_muller_is_standard_normal_and_finite():
    z = R.normal(1 << 16, 3)
    assert np.isfinite(z).all() and np.abs(z).max() < 5.8
    assert stats.kstest(z.astype(np.float64), "norm").pvalue > STAT_KS_P
    # extreme uniform: u0 = 2^-24 gives the largest radius sqrt(48 ln 2)
    zz = R.box_muller(np.array([2.0 ** -24, 0.0], np.float32))
    assert np.isclose(zz[0], np.sqrt(48 * np.log(2)), rtol=1e-6)


@pytest.mark.parametrize("n", SIZES + [4096, 4097])
def test_blelloch_int_equals_wrapping_cumsum(n):
    rng = np.random.default_rng(n)
    x = rng.integers(-2**31, 2**31, n, dtype=np.int32)
    assert np.array_equal(R.blelloch_scan(x, True), np.cumsum(x, dtype=np.int32))
    excl = R.blelloch_scan(x, False)
    assert excl[0] == 0 and np.array_equal(excl[1:], np.cumsum(x, dtype=np.int32)[:-1])
    xu = x.view(np.uint32)
    assert np.array_equal(R.blelloch_scan(xu), np.cumsum(xu, dtype=np.uint32))


@pytest.mark.parametrize("n", SIZES + [1 << 16, (1 << 16) + 1])
def test_blelloch_float_within_proved_bound(n):
    rng = np.random.default_rng(n + 1)
    x = (rng.standard_normal(n) * 10).astype(np.float32)  # mixed signs: bound uses sum |x|
    exact = np.cumsum(x.astype(np.float64))
    incl = R.blelloch_scan(x, True).astype(np.float64)
    assert (np.abs(incl - exact) <= R.scan_error_bound(x)).all()
    excl = R.blelloch_scan(x, False).astype(np.float64)
    assert excl[0] == 0
    assert (np.abs(excl[1:] - exact[:-1]) <= R.scan_error_bound(x)[:-1]).all()


def test_blelloch_small_case_by_hand():
    x = np.array([1, 2, 3, 4, 5], np.float32)
    assert R.blelloch_scan(x).tolist() == [1, 3, 6, 10, 15]
    assert R.blelloch_scan(x, inclusive=False).tolist() == [0, 1, 3, 6, 10]


def test_exp_weight_accuracy_and_edges():
    x = np.concatenate([np.linspace(-87, 0, 400001, dtype=np.float32),
                        -np.random.default_rng(0).exponential(3.0, 100000).astype(np.float32)])
    x = x[x >= -87]
    got = R.exp_weight(x).astype(np.float64)
    want = np.exp(x.astype(np.float64))
    assert (np.abs(got / want - 1) <= EXP_WEIGHT_RTOL).all()
    edge = R.exp_weight(np.array([0.0, -0.0, -1e-30, -87.0, -87.01, np.nan, -np.inf, 3.0], np.float32))
    assert edge[:3].tolist() == [1.0, 1.0, 1.0]
    assert edge[3] >= np.finfo(np.float32).tiny  # normal, not denormal
    assert edge[4:7].tolist() == [0.0, 0.0, 0.0] and edge[7] == 1.0  # x > 0 is clamped to 0


def test_upper_bound_equals_searchsorted_on_sorted_input():
    rng = np.random.default_rng(5)
    for n in SIZES:
        a = np.sort(rng.integers(0, 10, n).astype(np.float32))  # many duplicates
        v = rng.integers(-1, 11, 500).astype(np.float32)
        assert np.array_equal(R.upper_bound(a, v), np.searchsorted(a, v, side="right"))
        assert np.array_equal(R.searchsorted_clamped(a, v),
                              np.minimum(np.searchsorted(a, v, side="right"), n - 1))


def test_segmented_argmin_ties_and_nan():
    v = np.array([3, 1, 1, np.nan, np.nan, 2, 2, 5], np.float32)
    idx, val = R.segmented_argmin(v, 3)
    assert idx.tolist() == [1, 5, 6] and val.tolist() == [1, 2, 2]
    idx, val = R.segmented_argmin(np.array([np.nan, np.nan], np.float32), 2)
    assert idx.tolist() == [0] and val[0] == np.inf


def test_resample_oracle_properties():
    rng = np.random.default_rng(8)
    lw = rng.standard_normal(300).astype(np.float32)
    w = np.exp(lw.astype(np.float64) - lw.max())
    c = R.resample_cdf(R.weights(lw))
    assert c[-1] == 1.0 and np.abs(c - np.cumsum(w) / w.sum()).max() < 1e-6
    for scheme in R.RESAMPLE_SCHEMES:
        u = R.resample_uniforms(4, 300, scheme, counter=2)
        assert u.shape == ((1,) if scheme == "systematic" else (300,))
        pos = R.resample_positions(u, scheme, 300)
        assert ((pos > 0) & (pos <= 1)).all()
        if scheme != "multinomial":
            assert (np.diff(pos) > 0).all()
        idx = R.resample(lw, scheme, u)
        assert idx.dtype == np.int32 and idx.min() >= 0 and idx.max() < 300
        assert np.array_equal(idx, np.minimum(np.searchsorted(c, pos, side="right"), 299))


def test_weights_rules_for_bad_values():
    w = R.weights(np.array([0.0, np.nan, -np.inf, -1.0], np.float32))
    assert w[0] == 1.0 and w[1] == 0.0 and w[2] == 0.0 and 0.36 < w[3] < 0.37
    assert R.weight_max_flags(np.array([np.nan, 1.0], np.float32))[1] == R.REDUCE_FLAG_NAN
    assert (R.weights(np.array([-np.inf, -np.inf], np.float32)) == 1).all()
    assert (R.weights(np.array([np.inf, 0.0], np.float32)) == 1).all()


def test_zero_weight_sliver_goes_to_previous_nonzero_particle():
    # weights whose tree CDF has an entry for a zero weight above its predecessor: find one, aim a position at it
    rng = np.random.default_rng(21)
    lw = (rng.standard_normal(1000) * 3).astype(np.float32)
    lw[rng.random(1000) < 0.5] = -np.inf
    w = R.weights(lw)
    c = R.resample_cdf(w)
    slivers = np.flatnonzero((w[1:] == 0) & (c[1:] > c[:-1])) + 1
    assert slivers.size > 0
    j = int(slivers[0])
    u = np.array([c[j - 1]], np.float32)  # c[j-1] <= u < c[j]: the raw search returns j
    assert R.searchsorted_clamped(c, u)[0] == j
    want = int(np.flatnonzero(w[:j] > 0)[-1])
    assert R.resample(lw, "multinomial", u, 1)[0] == want


def test_max_scan_oracle():
    x = np.array([0, 3, 0, 0, 7, 2, 0], np.uint32)
    assert R.blelloch_scan(x, op="max").tolist() == [0, 3, 3, 3, 7, 7, 7]
    assert R.blelloch_scan(x, False, op="max").tolist() == [0, 0, 3, 3, 3, 7, 7]

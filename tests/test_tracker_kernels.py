"""trackers.cl kernels against their numpy twins (clpfpso.reference, section "trackers")."""
from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

from clpfpso import reference as R
from tolerances import TRK_NORMAL_ATOL, TRK_MEAN_RTOL, TRK_APF_BETA_RTOL

NDOF = 26
FILES = ("philox.cl", "trackers.cl")


def _prog(dev):
    return dev.program(FILES, {"NDOF": NDOF, "ITER_STRIDE": 64})


def _limits():
    lo = np.full(NDOF, -1.0, np.float32)
    hi = np.full(NDOF, 1.0, np.float32)
    return lo, hi


@pytest.mark.parametrize("n", [1, 31, 32, 33])
@pytest.mark.parametrize("use_idx", [False, True])
def test_propagate_matches_reference(dev, n, use_idx):
    rng = np.random.default_rng(n + 7 * use_idx)
    src = rng.uniform(-0.9, 0.9, (n, NDOF)).astype(np.float32)
    idx = rng.integers(0, n, n).astype(np.int32)
    sigma = rng.uniform(0.01, 0.5, NDOF).astype(np.float32)
    lo, hi = _limits()
    k = cl.Kernel(_prog(dev), "propagate")
    d_x = dev.empty(n * NDOF * 4)
    args = [d_x, dev.to_device(src), dev.to_device(idx), np.int32(use_idx), np.int32(n), dev.to_device(sigma),
            np.float32(0.7), dev.to_device(lo), dev.to_device(hi), np.uint32(12345), np.uint32(6),
            dev.to_device(np.array([3], np.uint32)),
            np.uint32(2), np.uint32(5), np.uint32(n)]
    k.set_args(*args)  # the list keeps the buffers alive until the kernel ran
    cl.enqueue_nd_range_kernel(dev.queue, k, (n,), (1,))  # forced work-group of 1
    got = dev.from_device(d_x, (n, NDOF), np.float32)
    want = R.trk_propagate(src, idx if use_idx else None, sigma, 0.7, lo, hi, (6 << 32) | 12345, 3, 2, 5, n)
    np.testing.assert_allclose(got, want, atol=TRK_NORMAL_ATOL, rtol=0)
    assert np.all(got >= lo) and np.all(got <= hi)


@pytest.mark.parametrize("n,swarm", [(1, 1), (63, 16), (64, 16), (65, 16)])
def test_pso_update_matches_reference(dev, n, swarm):
    rng = np.random.default_rng(n)
    x = rng.uniform(-1, 1, (n, NDOF)).astype(np.float32)
    v = rng.normal(0, 0.3, (n, NDOF)).astype(np.float32)
    pbest = np.clip(x + rng.normal(0, 0.2, (n, NDOF)), -1, 1).astype(np.float32)
    nsw = -(-n // swarm)
    gidx = np.array([rng.integers(s * swarm, min(n, (s + 1) * swarm)) for s in range(nsw)], np.int32)
    vmax = np.full(NDOF, 0.4, np.float32)
    lo, hi = _limits()
    k = cl.Kernel(_prog(dev), "pso_update")
    d_x, d_v = dev.to_device(x), dev.to_device(v)
    args = [d_x, d_v, dev.to_device(pbest), dev.to_device(gidx), np.uint32(swarm), np.float32(0.7),
            np.float32(1.5), np.float32(1.5), dev.to_device(vmax), dev.to_device(lo), dev.to_device(hi),
            np.uint32(99), np.uint32(0), dev.to_device(np.array([4], np.uint32)), np.uint32(3), np.uint32(5),
            np.uint32(n)]
    k.set_args(*args)
    cl.enqueue_nd_range_kernel(dev.queue, k, (n,), None)
    gx = dev.from_device(d_x, (n, NDOF), np.float32)
    gv = dev.from_device(d_v, (n, NDOF), np.float32)
    wx, wv = R.trk_pso_update(x, v, pbest, gidx, swarm, 0.7, 1.5, 1.5, vmax, lo, hi, 99, 4, 3, 5)
    # uniforms are exact; the arithmetic may be contracted to fma on a device: a few ulp
    np.testing.assert_allclose(gx, wx, atol=1e-6, rtol=1e-5)
    np.testing.assert_allclose(gv, wv, atol=1e-6, rtol=1e-5)
    assert np.all(np.abs(gv) <= 0.4 + 1e-7)


@pytest.mark.parametrize("n", [1, 255, 256, 257, 1000])
def test_weighted_mean_matches_reference(dev, n):
    rng = np.random.default_rng(n)
    states = rng.normal(0, 100, (n, NDOF)).astype(np.float32)
    lw = (rng.normal(0, 3, n) - 50).astype(np.float32)
    f = rng.uniform(0, 1, n).astype(np.float32)
    k = cl.Kernel(_prog(dev), "weighted_mean")
    d_out = dev.empty((NDOF + 3) * 4)
    args = [dev.to_device(states), dev.to_device(lw), dev.to_device(f), d_out, np.uint32(n)]
    k.set_args(*args)
    cl.enqueue_nd_range_kernel(dev.queue, k, (256,), (256,))
    got = dev.from_device(d_out, NDOF + 3, np.float32)
    want = R.trk_weighted_mean(states, lw, f)
    np.testing.assert_allclose(got[:NDOF], want[:NDOF], rtol=TRK_MEAN_RTOL, atol=TRK_MEAN_RTOL * 100)
    np.testing.assert_allclose(got[NDOF:], want[NDOF:], rtol=TRK_MEAN_RTOL)
    # all weights zero (-inf) falls back to the plain mean, never NaN
    args = [dev.to_device(states), dev.to_device(np.full(n, -np.inf, np.float32)), dev.to_device(f), d_out,
            np.uint32(n)]
    k.set_args(*args)
    cl.enqueue_nd_range_kernel(dev.queue, k, (256,), (256,))
    got = dev.from_device(d_out, NDOF + 3, np.float32)
    np.testing.assert_allclose(got[:NDOF], states.astype(np.float64).mean(0), rtol=TRK_MEAN_RTOL, atol=1e-2)


@pytest.mark.parametrize("n", [7, 256, 2049])
def test_apf_beta_gives_the_survival_rate(dev, n):
    rng = np.random.default_rng(n)
    f = rng.uniform(0.2, 0.6, n).astype(np.float32)
    k = cl.Kernel(_prog(dev), "apf_beta")
    d_out = dev.empty(4)
    args = [dev.to_device(f), np.float32(0.5), np.float32(1e4), d_out, np.uint32(n)]
    k.set_args(*args)
    cl.enqueue_nd_range_kernel(dev.queue, k, (256,), (256,))
    beta = float(dev.from_device(d_out, 1, np.float32)[0])
    want = R.trk_apf_beta(f, 0.5, 1e4)
    assert beta == pytest.approx(want, rel=TRK_APF_BETA_RTOL)
    w = np.exp(-beta * (f - f.min()))
    assert w.sum() ** 2 / (w * w).sum() / n == pytest.approx(0.5, abs=0.02)


def test_pso_pbest_and_select_best(dev):
    n, nsw = 40, 4
    rng = np.random.default_rng(3)
    x = rng.normal(size=(n, NDOF)).astype(np.float32)
    pb = rng.normal(size=(n, NDOF)).astype(np.float32)
    f = rng.uniform(size=n).astype(np.float32)
    pf = rng.uniform(size=n).astype(np.float32)
    f[5] = np.nan
    prg = _prog(dev)
    d_pb, d_pf = dev.to_device(pb), dev.to_device(pf)
    k = cl.Kernel(prg, "pso_pbest")
    args = [dev.to_device(x), dev.to_device(f), d_pb, d_pf, np.uint32(n)]
    k.set_args(*args)
    cl.enqueue_nd_range_kernel(dev.queue, k, (n,), None)
    got_pb = dev.from_device(d_pb, (n, NDOF), np.float32)
    got_pf = dev.from_device(d_pf, n, np.float32)
    better = f < pf  # NaN compares False: never wins
    assert np.array_equal(got_pf, np.where(better, f, pf))
    assert np.array_equal(got_pb, np.where(better[:, None], x, pb))
    gidx = np.array([3, 12, 25, 33], np.int32)
    gf = got_pf[gidx]
    k2 = cl.Kernel(prg, "select_best")
    d_out = dev.empty((NDOF + 3) * 4)
    args2 = [d_pb, dev.to_device(gidx), dev.to_device(gf), np.uint32(nsw), d_out]
    k2.set_args(*args2)
    cl.enqueue_nd_range_kernel(dev.queue, k2, (1,), None)
    out = dev.from_device(d_out, NDOF + 3, np.float32)
    b = int(np.argmin(gf))
    assert np.array_equal(out[:NDOF], got_pb[gidx[b]]) and out[NDOF] == gf[b] and out[NDOF + 1] == gidx[b]

"""trackers.cl kernels against their numpy twins (clpfpso.reference, section "trackers")."""
from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

from clpfpso import reference as R
from tolerances import TRK_NORMAL_ATOL, TRK_MEAN_RTOL, TRK_APF_BETA_RTOL, TRK_TILT_ATOL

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
    drift = rng.normal(0, 0.1, NDOF).astype(np.float32) * use_idx
    lo, hi = _limits()
    k = cl.Kernel(_prog(dev), "propagate")
    d_x = dev.empty(n * NDOF * 4)
    args = [d_x, dev.to_device(src), dev.to_device(idx), np.int32(use_idx), np.int32(n), dev.to_device(drift),
            dev.to_device(sigma), np.float32(0.7), dev.to_device(lo), dev.to_device(hi), np.uint32(12345),
            np.uint32(6), dev.to_device(np.array([3, 0], np.uint32)),
            np.uint32(2), np.uint32(5), np.uint32(n)]
    k.set_args(*args)  # the list keeps the buffers alive until the kernel ran
    cl.enqueue_nd_range_kernel(dev.queue, k, (n,), (1,))  # forced work-group of 1
    got = dev.from_device(d_x, (n, NDOF), np.float32)
    want = R.trk_propagate(src, idx if use_idx else None, sigma, 0.7, lo, hi, (6 << 32) | 12345, 3, 2, 5, n,
                           drift=drift)
    np.testing.assert_allclose(got, want, atol=TRK_NORMAL_ATOL, rtol=0)
    assert np.all(got >= lo) and np.all(got <= hi)


def _masks(rng, iters):
    m = (rng.uniform(size=(iters, NDOF)) < 0.6).astype(np.float32)
    m[0] = 1.0
    return m


@pytest.mark.parametrize("n,swarm", [(1, 1), (63, 16), (64, 16), (65, 16)])
def test_pso_update_matches_reference(dev, n, swarm):
    rng = np.random.default_rng(n)
    x = rng.uniform(-1, 1, (n, NDOF)).astype(np.float32)
    v = rng.normal(0, 0.3, (n, NDOF)).astype(np.float32)
    pbest = np.clip(x + rng.normal(0, 0.2, (n, NDOF)), -1, 1).astype(np.float32)
    nsw = -(-n // swarm)
    gidx = np.array([rng.integers(s * swarm, min(n, (s + 1) * swarm)) for s in range(nsw)], np.int32)
    sigma = rng.uniform(0.05, 0.2, NDOF).astype(np.float32)
    masks = _masks(rng, 5)
    lo, hi = _limits()
    k = cl.Kernel(_prog(dev), "pso_update")
    for it in (0, 3):  # all DOFs; a partial stage (frozen DOFs keep x, get v = 0)
        d_x, d_v = dev.to_device(x), dev.to_device(v)
        args = [d_x, d_v, dev.to_device(pbest), dev.to_device(gidx), np.uint32(swarm), np.float32(0.7),
                np.float32(1.5), np.float32(1.5), dev.to_device(sigma), np.float32(2.5), dev.to_device(masks),
                dev.to_device(lo), dev.to_device(hi), np.uint32(99), np.uint32(0),
                dev.to_device(np.array([4, 0], np.uint32)), np.uint32(it), np.uint32(5), np.uint32(n)]
        k.set_args(*args)
        cl.enqueue_nd_range_kernel(dev.queue, k, (n,), None)
        gx = dev.from_device(d_x, (n, NDOF), np.float32)
        gv = dev.from_device(d_v, (n, NDOF), np.float32)
        wx, wv = R.trk_pso_update(x, v, pbest, gidx, swarm, 0.7, 1.5, 1.5, sigma, 2.5, masks, lo, hi, 99, 4, it, 5)
        # uniforms are exact; the arithmetic may be contracted to fma on a device: a few ulp
        np.testing.assert_allclose(gx, wx, atol=1e-6, rtol=1e-5)
        np.testing.assert_allclose(gv, wv, atol=1e-6, rtol=1e-5)
        assert np.all(np.abs(gv) <= 2.5 * sigma + 1e-6)
        frozen = masks[it] == 0
        assert np.array_equal(gx[:, frozen], x[:, frozen]) and np.all(gv[:, frozen] == 0)
        if it == 0:
            assert np.any(gx != x)


@pytest.mark.parametrize("n,swarm", [(1, 1), (31, 8), (32, 8), (33, 8)])
def test_pso_adopt_matches_reference(dev, n, swarm):
    rng = np.random.default_rng(100 + n)
    pbest = rng.normal(size=(n, NDOF)).astype(np.float32)
    nsw = -(-n // swarm)
    gidx = np.array([rng.integers(s * swarm, min(n, (s + 1) * swarm)) for s in range(nsw)], np.int32)
    masks = _masks(rng, 4)
    d_x = dev.empty(n * NDOF * 4)
    k = cl.Kernel(_prog(dev), "pso_adopt")
    args = [d_x, dev.to_device(pbest), dev.to_device(gidx), np.uint32(swarm), dev.to_device(masks), np.uint32(2),
            np.uint32(n)]
    k.set_args(*args)
    cl.enqueue_nd_range_kernel(dev.queue, k, (n,), (1,))
    got = dev.from_device(d_x, (n, NDOF), np.float32)
    want = R.trk_pso_adopt(pbest, gidx, swarm, masks, 2)
    assert np.array_equal(got, want)
    # each swarm's best particle becomes exactly its g_best
    assert np.array_equal(got[gidx], pbest[gidx])


@pytest.mark.parametrize("boost,corr", [(1.0, (0.0, 0.0)), (2.5, (0.0, 0.0)), (2.0, (250.0, -120.5))])
def test_motion_update_matches_reference(dev, boost, corr):
    rng = np.random.default_rng(int(boost * 10))
    est, last = rng.normal(size=(2, NDOF)).astype(np.float32)
    vel = rng.normal(0, 0.5, NDOF).astype(np.float32)
    sigma = rng.uniform(0.01, 0.3, NDOF).astype(np.float32)
    gain = rng.uniform(0.0, 1.5, NDOF).astype(np.float32)   # one gain per DOF
    gain[::3] = 0.0                                           # DOFs without a velocity term
    lo, hi = _limits()
    lo[:2], hi[:2] = -1e4, 1e4     # the root position has room for the correction
    bufs = {k: dev.to_device(v) for k, v in dict(last=last, vel=vel).items()}
    out = {k: dev.empty(NDOF * 4) for k in ("drift", "center", "spread")}
    k = cl.Kernel(_prog(dev), "motion_update")
    frame = np.concatenate([[7], np.array([boost, *corr], np.float32).view(np.uint32)]).astype(np.uint32)
    args = [dev.to_device(est), bufs["last"], bufs["vel"], out["drift"], out["center"], out["spread"],
            dev.to_device(sigma), np.float32(0.3), dev.to_device(gain), np.float32(1.5), np.float32(3.0),
            dev.to_device(lo), dev.to_device(hi), dev.to_device(frame)]
    k.set_args(*args)
    cl.enqueue_nd_range_kernel(dev.queue, k, (32,), (32,))  # more work-items than DOFs
    want = R.trk_motion_update(est, last, vel, sigma, 0.3, gain, 1.5, 3.0, lo, hi, boost, corr)
    for name, buf in {**bufs, **out}.items():
        np.testing.assert_allclose(dev.from_device(buf, NDOF, np.float32), want[name], rtol=1e-6, atol=1e-7,
                                   err_msg=name)
    assert np.all(want["spread"] <= boost * 3.0 * sigma + 1e-7) and np.all(want["spread"] >= boost * sigma - 1e-7)


@pytest.mark.parametrize("jump", [0.0, 0.6])
@pytest.mark.parametrize("n", [1, 127, 128, 129])
def test_swap_sides_matches_reference(dev, n, jump):
    rng = np.random.default_rng(n)
    x = rng.normal(size=(n, NDOF)).astype(np.float32)
    sigma = rng.uniform(0.01, 0.2, NDOF).astype(np.float32)
    lo, hi = np.full(NDOF, -1.5, np.float32), np.full(NDOF, 1.5, np.float32)   # some jumps hit the limits
    d_x = dev.to_device(x)
    k = cl.Kernel(_prog(dev), "swap_sides")
    args = [d_x, np.float32(0.3), np.float32(0.5), np.float32(jump), np.float32(5.0), np.float32(0.0),
            np.float32(0.5), dev.to_device(sigma), dev.to_device(lo), dev.to_device(hi), np.uint32(5), np.uint32(0),
            dev.to_device(np.array([2, 0], np.uint32)), np.uint32(0), np.uint32(9), np.uint32(n)]
    k.set_args(*args)
    cl.enqueue_nd_range_kernel(dev.queue, k, (n,), None)
    got = dev.from_device(d_x, (n, NDOF), np.float32)
    want = R.trk_swap_sides(x, 0.3, 0.5, 5, 2, 0, 9, frac_jump=jump, jump_scale=5.0, sigma=sigma, lower=lo, upper=hi)
    jumped = R.trk_randoms(n, 4, 5, 2, 0, 9)[:, 2] < np.float32(jump)
    assert np.array_equal(got[~jumped], want[~jumped])    # swaps are exact; jumps add Box-Muller normals
    np.testing.assert_allclose(got, want, atol=TRK_NORMAL_ATOL, rtol=0)
    assert np.array_equal(got[:, :10], x[:, :10])   # trunk untouched
    if n > 100 and jump == 0:  # the swapped fractions are near 0.3 (legs) and 0.5 (arms): 6 binomial sigma
        legs = np.mean(np.any(got[:, 18:22] != x[:, 18:22], axis=1))
        arms = np.mean(np.any(got[:, 10:14] != x[:, 10:14], axis=1))
        assert abs(legs - 0.3) < 6 * np.sqrt(0.21 / n) and abs(arms - 0.5) < 6 * np.sqrt(0.25 / n)
    if n > 100 and jump > 0:
        # against the swaps alone: a jumped particle differs in exactly one limb's 4 DOFs, at a rate near
        # `jump` (6 binomial sigma), spread over all four limbs
        only_swap = R.trk_swap_sides(x, 0.3, 0.5, 5, 2, 0, 9)
        moved = got != only_swap
        per_limb = np.stack([moved[:, a:a + 4].any(1) for a in (10, 14, 18, 22)], 1)
        assert per_limb.sum(1).max() <= 1
        assert abs(per_limb.any(1).mean() - jump) < 6 * np.sqrt(jump * (1 - jump) / n)
        assert per_limb.any(0).all()
        assert np.all((got >= lo)[moved]) and np.all((got <= hi)[moved])


def _tilt_limits():
    from clpfpso.body import LOWER, UPPER
    return LOWER.astype(np.float32), UPPER.astype(np.float32)


def _poses(rng, n, lo, hi):
    """Everyday poses well inside the limits (|angles| <= 0.6 of each half-range around the middle)."""
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    x = (mid + 0.6 * half * rng.uniform(-1, 1, (n, NDOF))).astype(np.float32)
    x[:, :3] = rng.normal(0, 500, (n, 3))
    x[:, 3] = rng.uniform(-3, 3, n)          # any heading
    return x


@pytest.mark.parametrize("n", [1, 63, 64, 65])
def test_pelvis_tilt_matches_reference_and_keeps_torso_and_thighs(dev, n):
    from clpfpso.body import BodyModel
    rng = np.random.default_rng(40 + n)
    lo, hi = _tilt_limits()
    x = _poses(rng, n, lo, hi)
    sigma = np.full(NDOF, 0.05, np.float32)
    d_x = dev.to_device(x)
    k = cl.Kernel(_prog(dev), "swap_sides")
    args = [d_x, np.float32(0.0), np.float32(0.0), np.float32(0.0), np.float32(4.0), np.float32(0.6),
            np.float32(0.3), dev.to_device(sigma), dev.to_device(lo), dev.to_device(hi), np.uint32(7), np.uint32(1),
            dev.to_device(np.array([3, 0], np.uint32)), np.uint32(2), np.uint32(9), np.uint32(n)]
    k.set_args(*args)
    cl.enqueue_nd_range_kernel(dev.queue, k, (n,), (1,))   # forced work-group of 1
    got = dev.from_device(d_x, (n, NDOF), np.float32)
    want = R.trk_swap_sides(x, 0.0, 0.0, (1 << 32) | 7, 3, 2, 9, lower=lo, upper=hi, frac_tilt=0.6, tilt_scale=0.3)
    tilted = R.trk_randoms(n, 4, (1 << 32) | 7, 3, 2, 9, block0=2)[:, 0] < np.float32(0.6)
    assert np.array_equal(got[~tilted], x[~tilted])           # the others untouched, bit for bit
    np.testing.assert_allclose(got, want, atol=TRK_TILT_ATOL, rtol=0)
    moved = [4, 5, 6, 7, 8, 18, 19, 20, 22, 23, 24]
    same = np.setdiff1d(np.arange(NDOF), moved)
    assert np.array_equal(got[:, same], x[:, same])
    assert np.all(got >= lo) and np.all(got <= hi)
    if n < 60:
        return
    assert abs(tilted.mean() - 0.6) < 6 * np.sqrt(0.24 / n)   # 6 binomial sigma
    # what the move is for: the pelvis turned, the torso and thigh segments point where they pointed before
    # (where no clamp intervened), so the upper body and the legs still fit
    body = BodyModel()
    E0, E1 = body.forward(x.astype(np.float64)), body.forward(got.astype(np.float64))
    unit = lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True)  # noqa: E731
    direction = lambda E, s: unit(E[:, s, 1] - E[:, s, 0])          # noqa: E731
    free = tilted & np.all((got[:, moved] > lo[moved] + 1e-3) & (got[:, moved] < hi[moved] - 1e-3), axis=1)
    assert free.sum() > 5
    assert np.all(np.linalg.norm(direction(E0, 0)[free] - direction(E1, 0)[free], axis=-1) > 1e-3)  # pelvis turned
    for seg in (1, 7, 9):   # torso, left thigh, right thigh
        np.testing.assert_allclose(direction(E1, seg)[free], direction(E0, seg)[free], atol=2e-4, err_msg=str(seg))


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
    d_lw = dev.empty(4 * n)
    args = [dev.to_device(f), np.float32(0.5), np.float32(1e4), d_out, np.uint32(n), d_lw, np.int32(1)]
    k.set_args(*args)
    cl.enqueue_nd_range_kernel(dev.queue, k, (256,), (256,))
    beta = float(dev.from_device(d_out, 1, np.float32)[0])
    # with write_lw the layer's log-weights, apf_log_weights' rule (-beta f, NaN -> -inf), bit for bit
    lw = dev.from_device(d_lw, n, np.float32)
    assert lw.tobytes() == (-np.float32(beta) * f).astype(np.float32).tobytes()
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


@pytest.mark.parametrize("n", [1, 63, 64, 65])
def test_motion_prior_matches_reference(dev, n):
    rng = np.random.default_rng(200 + n)
    center = rng.normal(size=NDOF).astype(np.float32)
    spread = rng.uniform(0.01, 0.2, NDOF).astype(np.float32)
    spread[3] = 0.0                                   # a DOF with no spread adds nothing
    x = (center + rng.normal(0, 1.0, (n, NDOF)) * spread * rng.choice([1.0, 8.0], (n, 1))).astype(np.float32)
    f = rng.uniform(0, 1, n).astype(np.float32)
    f[0] = np.nan
    d_f = dev.to_device(f)
    k = cl.Kernel(_prog(dev), "motion_prior")
    args = [dev.to_device(x), d_f, dev.to_device(center), dev.to_device(spread), dev.to_device(np.ones(NDOF, np.float32)),
            np.float32(0.01), np.float32(4.0), np.uint32(n)]
    k.set_args(*args)
    cl.enqueue_nd_range_kernel(dev.queue, k, (n,), None)
    got = dev.from_device(d_f, n, np.float32)
    want = R.trk_motion_prior(x, f, center, spread, 0.01, 4.0)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
    assert np.isnan(got[0])
    near = np.all(np.abs(x - center) <= 4.0 * spread, axis=1)
    assert np.array_equal(got[near][1:] if near[0] else got[near], f[near][1:] if near[0] else f[near])
    # a DOF mask (prior_dofs="trunk"): only DOFs 0-9 count, limbs far off add nothing
    trunk = np.zeros(NDOF, np.float32)
    trunk[:10] = 1
    x2 = x.copy()
    x2[:, 10:] += 100 * spread[10:]
    d_f = dev.to_device(f)
    args[0], args[1], args[4] = dev.to_device(x2), d_f, dev.to_device(trunk)
    k.set_args(*args)
    cl.enqueue_nd_range_kernel(dev.queue, k, (n,), None)
    got = dev.from_device(d_f, n, np.float32)
    np.testing.assert_allclose(got, R.trk_motion_prior(x2, f, center, spread, 0.01, 4.0, trunk), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(got, R.trk_motion_prior(x[:, :10], f, center[:10], spread[:10], 0.01, 4.0),
                               rtol=1e-6, atol=1e-7)

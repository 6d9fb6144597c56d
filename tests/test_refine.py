"""clpfpso.trackers.refine and refine.cl: the limb candidates (Philox, within the limits), the robust gain, the
round's selection and the finish, each kernel against its numpy twin (clpfpso.reference, section "refine.cl") on
random inputs with forced small work-groups, and the host driver against a separable numpy fitness whose optimum
is known."""
from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

from clpfpso import reference as R
from clpfpso.body import LOWER, UPPER
from clpfpso.layout import NDOF, STREAM_LIMB_REFINE
from clpfpso.trackers.refine import LIMB_FIRST, LIMB_WIDTH, refine_limbs, robust_gain

from tolerances import TRK_NORMAL_ATOL

LO, HI = LOWER.astype(np.float32), UPPER.astype(np.float32)


def _base(rng):
    x = (LO + (HI - LO) * rng.uniform(0.3, 0.7, NDOF)).astype(np.float32)
    x[:3] = (0.0, 0.0, 900.0)
    x[3] = 0.2
    return x


@pytest.mark.parametrize("k", [7, 8, 9])
def test_limb_candidates_move_one_limb_each_within_the_limits(k):
    rng = np.random.default_rng(k)
    base = _base(rng)
    nu = int(round(0.25 * k))
    c = R.trk_limb_candidates(base, k, 0.6, nu, LO, HI, seed=5, frame=3, round_=1)
    assert c.shape == (1 + len(LIMB_FIRST) * k, NDOF) and c.dtype == np.float32
    assert np.array_equal(c[0], base)                                  # row 0: the round's base
    assert np.all(c >= LO) and np.all(c <= HI)
    g = R.trk_randoms(len(LIMB_FIRST) * k, LIMB_WIDTH, 5, 3, 1, STREAM_LIMB_REFINE, block0=1, normal=True)
    u = R.trk_randoms(len(LIMB_FIRST) * k, LIMB_WIDTH, 5, 3, 1, STREAM_LIMB_REFINE)
    for li, d0 in enumerate(LIMB_FIRST):
        rows, cr = slice(1 + li * k, 1 + (li + 1) * k), slice(li * k, (li + 1) * k)
        other = np.ones(NDOF, bool)
        other[d0:d0 + LIMB_WIDTH] = False
        assert np.all(c[rows][:, other] == base[other])              # the rest of the body is held
        sl = slice(d0, d0 + LIMB_WIDTH)
        lo, hi = LO[sl], HI[sl]
        np.testing.assert_array_equal(c[rows][:nu, sl], lo + (hi - lo) * u[cr][:nu])             # uniform share
        np.testing.assert_array_equal(c[rows][nu:, sl],
                                      np.clip(base[sl] + np.float32(0.6) * g[cr][nu:], lo, hi))
        assert np.any(c[rows][:, sl] != base[sl])
    # Philox by (seed, frame, round): the same numbers again, others for another frame or round
    assert np.array_equal(c, R.trk_limb_candidates(base, k, 0.6, nu, LO, HI, 5, 3, 1))
    assert not np.array_equal(c, R.trk_limb_candidates(base, k, 0.6, nu, LO, HI, 5, 4, 1))
    assert not np.array_equal(c, R.trk_limb_candidates(base, k, 0.6, nu, LO, HI, 5, 3, 2))


def test_robust_gain_ignores_a_move_that_one_camera_alone_asks_for():
    fb = np.array([0.20, 0.20, 0.20, 0.20], np.float32)
    one = np.array([[0.05, 0.21, 0.21, 0.21]], np.float32)   # one view gains much, the others lose a little
    assert float(np.mean(fb - one[0])) > 0          # the plain mean would take it
    assert robust_gain(fb, one)[0] < 0
    all_ = np.array([[0.18, 0.19, 0.18, 0.17]], np.float32)
    d = fb - all_[0]
    np.testing.assert_array_equal(robust_gain(fb, all_), [((d[0] + d[1]) + d[2]) + d[3] - d[3]])
    # two cameras: no majority to compare with, the plain sum; a NaN fitness never gains
    np.testing.assert_array_equal(robust_gain(fb[:2], one[:, :2]), [(fb[0] - one[0, 0]) + (fb[1] - one[0, 1])])
    assert robust_gain(fb, np.array([[0.1, np.nan, 0.1, 0.1]], np.float32))[0] == -np.inf


# ----- kernels against their twins ---------------------------------------------------------------------------
def _program(dev, wg, share_limbs=0):
    return dev.program(("refine.cl",), {"LR_WG": wg, "LR_SHARE_LIMBS": share_limbs})


def _work_groups(dev):
    return sorted({1, 3, 8, min(64, dev.max_work_group_size)})


def _round_outcome_inputs(rng, k, ncam, kind):
    """Rows, per-camera fitness and limb_select outputs of a previous round whose outcome is ``kind``."""
    px = np.repeat(_base(rng)[None], 1 + 4 * k, axis=0)
    px[1:] += rng.normal(0, 0.1, px[1:].shape).astype(np.float32)
    pf = rng.uniform(0.1, 0.3, (1 + 4 * k, ncam)).astype(np.float32)
    comb = _base(rng)
    combf = rng.uniform(0.1, 0.3, ncam).astype(np.float32)
    single = int(rng.integers(1, 1 + 4 * k))
    ng = {"keep": 0, "single": 1, "comb": 3, "comb-loses": 3}[kind]
    g_comb = R.trk_robust_gain(pf[0], combf[None])[0]
    gs = {"keep": -np.inf, "single": 0.01, "comb": g_comb - 0.01, "comb-loses": g_comb + 0.01}[kind]
    return px, pf, comb, combf, np.array([ng, single if ng else 0], np.int32), np.float32(gs)


@pytest.mark.parametrize("k", [7, 8, 9])
@pytest.mark.parametrize("round_", [0, 1])
def test_limb_candidates_kernel_matches_its_twin(dev, k, round_):
    rng = np.random.default_rng(10 * k + round_)
    ncam = 4
    u32, f32 = np.uint32, np.float32
    prg = _program(dev, 8)
    est = np.concatenate([_base(rng), [0.2, 0.0, 0.0]]).astype(np.float32)
    lo, hi = dev.to_device(LO, read_only=True), dev.to_device(HI, read_only=True)
    frame = dev.to_device(np.array([7, 0, 0, 0], np.uint32))
    nrows = 1 + 4 * k
    nu = int(round(0.25 * k)) if round_ == 0 else 0
    for kind in (["keep"] if round_ == 0 else ["keep", "single", "comb", "comb-loses"]):
        px, pf, comb, combf, sel, gs = _round_outcome_inputs(rng, k, ncam, kind)
        c = R.trk_limb_choice(pf[0], combf, int(sel[0]), int(sel[1]), gs)
        base = est[:NDOF] if round_ == 0 else (comb if c < 0 else px[c])
        want = R.trk_limb_candidates(base, k, 0.25, nu, LO, HI, seed=(3 << 32) | 9, frame=7, round_=round_)
        d_x = dev.empty(nrows * NDOF * 4)
        fsel = np.concatenate([pf[0], pf[sel[1]]])                  # limb_select's (row 0, single row)
        bufs = [dev.to_device(a) for a in (px, fsel, comb, combf, sel, np.array([gs], np.float32), est)]
        knl = cl.Kernel(prg, "limb_candidates")
        for ls in (1, 8):
            knl(dev.queue, (-(-nrows // ls) * ls,), (ls,), d_x, *bufs, lo, hi, u32(9), u32(3),
                                frame, u32(round_), u32(STREAM_LIMB_REFINE), u32(k), u32(nu), f32(0.25), u32(ncam))
            got = dev.from_device(d_x, (nrows, NDOF), np.float32)
            np.testing.assert_array_equal(got[0], base)
            np.testing.assert_array_equal(got[:, :10], want[:, :10])         # the trunk: copied bits
            for li, d0 in enumerate(LIMB_FIRST):
                rows = slice(1 + li * k, 1 + li * k + nu)
                np.testing.assert_array_equal(got[rows], want[rows])           # uniforms: exact
            np.testing.assert_allclose(got, want, rtol=0, atol=TRK_NORMAL_ATOL)  # normals: the device's ulps


def _select_inputs(rng, k, ncam):
    x = np.repeat(_base(rng)[None], 1 + 4 * k, axis=0)
    x[1:] += rng.normal(0, 0.2, x[1:].shape).astype(np.float32)
    # fitness on a coarse grid: equal gains happen (the lower index must win), some candidates NaN, and a limb
    # whose candidates all lose
    f = (np.round(rng.uniform(0.1, 0.3, (1 + 4 * k, ncam)) * 64) / 64).astype(np.float32)
    f[rng.random(f.shape) < 0.05] = np.nan
    f[0] = np.float32(0.2)
    f[1 + 2 * k:1 + 3 * k] = np.float32(0.3)
    return x, f


@pytest.mark.parametrize("k", [7, 8, 9, 65])
@pytest.mark.parametrize("ncam", [1, 2, 4])
def test_limb_select_kernel_matches_its_twin_bit_for_bit(dev, k, ncam):
    rng = np.random.default_rng(100 * k + ncam)
    x, f = _select_inputs(rng, k, ncam)
    comb, ng, single, gs = R.trk_limb_select(x, f, k)
    assert ng > 0
    for wg in _work_groups(dev):
        d_comb, d_sel, d_gs, d_fsel = dev.empty(NDOF * 4), dev.empty(8), dev.empty(4), dev.empty(8 * ncam)
        cl.Kernel(_program(dev, wg), "limb_select")(dev.queue, (wg,), (wg,), dev.to_device(x), dev.to_device(f),
                                                    np.uint32(k), np.uint32(ncam), d_comb, d_sel, d_gs, d_fsel)
        assert dev.from_device(d_comb, NDOF, np.float32).tobytes() == comb.tobytes(), wg
        fsel = dev.from_device(d_fsel, 2 * ncam, np.float32)
        assert fsel.tobytes() == np.concatenate([f[0], f[single]]).tobytes(), wg
        assert list(dev.from_device(d_sel, 2, np.int32)) == [ng, single], wg
        assert dev.from_device(d_gs, 1, np.float32)[0] == gs, wg
    # nothing gains: sel (0, 0), the base as the combination
    f2 = f.copy()
    f2[1:] = np.float32(0.5)
    comb, ng, single, gs = R.trk_limb_select(x, f2, k)
    assert (ng, single, gs) == (0, 0, -np.inf) and np.array_equal(comb, x[0])
    d_comb, d_sel, d_gs, d_fsel = dev.empty(NDOF * 4), dev.empty(8), dev.empty(4), dev.empty(8 * ncam)
    cl.Kernel(_program(dev, 8), "limb_select")(dev.queue, (8,), (8,), dev.to_device(x), dev.to_device(f2),
                                               np.uint32(k), np.uint32(ncam), d_comb, d_sel, d_gs, d_fsel)
    assert list(dev.from_device(d_sel, 2, np.int32)) == [0, 0]
    assert dev.from_device(d_gs, 1, np.float32)[0] == -np.inf


@pytest.mark.parametrize("share", [0, 1])
@pytest.mark.parametrize("kind", ["keep", "single", "comb", "comb-loses"])
def test_limb_finish_kernel_matches_its_twin(dev, kind, share):
    """limb_finish's decision (trk_limb_finish) and its p_best writes (trk_limb_share: the first rows take the
    pose; with LR_SHARE_LIMBS the others its changed limbs) bit for bit, at several work-group sizes."""
    rng = np.random.default_rng(["keep", "single", "comb", "comb-loses"].index(kind))
    k, ncam, n, rows = 9, 4, 33, 8
    px, pf, comb, combf, sel, gs = _round_outcome_inputs(rng, k, ncam, kind)
    c = R.trk_limb_choice(pf[0], combf, int(sel[0]), int(sel[1]), gs)
    best, fbest = (comb, combf) if c < 0 else (px[c], pf[c])
    camw = rng.uniform(0.5, 1.5, ncam).astype(np.float32)
    f_best = R.trk_fit_combine(fbest, camw, 1.0 / ncam)
    cases = {"better": f_best + 0.01, "worse": f_best - 0.01, "margin": f_best + 0.01}
    other = best + np.float32(0.05)                         # an estimate with another pose
    for case, f0 in cases.items():
        margin = 0.02 if case == "margin" else 0.0
        one_limb = best.copy()
        one_limb[14:18] += np.float32(0.05)                  # an estimate that differs in the right arm only
        for which, est_state in (("other", other), ("limb", one_limb), ("same", best),
                                 ("nan", np.where(np.arange(NDOF) == 5, np.nan, other))):
            est = np.concatenate([est_state, [f0, 3.0, 4.0]]).astype(np.float32)
            adopt, f = R.trk_limb_finish(est, best, fbest, camw, 1.0 / ncam, margin)
            assert f == f_best and adopt == (which in ("other", "limb") and case == "better"), (case, which)
            for wg in _work_groups(dev):
                knl = cl.Kernel(_program(dev, wg, share), "limb_finish")
                pbest0 = rng.normal(size=(n, NDOF)).astype(np.float32)
                pbf0 = rng.uniform(size=n).astype(np.float32)
                d_est, d_pb, d_pbf, d_out = (dev.to_device(a) for a in (est, pbest0, pbf0, np.zeros(4, np.float32)))
                fsel = np.concatenate([pf[0], pf[sel[1]]])
                bufs = [dev.to_device(a) for a in (px, fsel, comb, combf, sel, np.array([gs], np.float32))]
                knl(dev.queue, (wg,), (wg,), *bufs, np.uint32(len(px)), d_est, d_pb, d_pbf, np.uint32(rows),
                    np.uint32(n), dev.to_device(camw), np.float32(1.0 / ncam), np.float32(margin), np.uint32(ncam),
                    d_out)
                out = dev.from_device(d_out, 4, np.float32)
                e, pb, pbf = (dev.from_device(b, s, np.float32) for b, s in ((d_est, NDOF + 3), (d_pb, (n, NDOF)),
                                                                             (d_pbf, n)))
                assert (out[0] == 1) == adopt and out[1] == f0 and out[2] == f, (case, which, wg)
                if adopt:
                    assert e[:NDOF].tobytes() == best.tobytes() and e[NDOF] == f
                    assert np.all(pbf[:rows] == f)
                    want = R.trk_limb_share(pbest0, est_state, best, rows, bool(share))
                    assert pb.tobytes() == want.tobytes(), (case, which, wg)
                    # the twin itself: the other rows keep their trunk and unchanged limbs and, shared, take
                    # the changed limbs' DOFs (all of them for "other", the right arm's for "limb")
                    moved = np.arange(10, NDOF) if which == "other" else np.arange(14, 18)
                    kept = np.setdiff1d(np.arange(NDOF), moved) if share else np.arange(NDOF)
                    assert np.array_equal(want[rows:, kept], pbest0[rows:, kept])
                    if share:
                        assert np.all(want[rows:, moved] == best[moved])
                else:
                    assert e.tobytes() == est.tobytes() and pb.tobytes() == pbest0.tobytes()
                assert e[NDOF + 1:].tobytes() == est[NDOF + 1:].tobytes()            # the rest of the record
                assert pbf[rows:].tobytes() == pbf0[rows:].tobytes()


# ----- the host driver ------------------------------------------------------------------------------------------
class _Separable:
    """Per-camera fitness: each camera's squared distance of the four limbs from a target pose (camera 0 can be
    given a target of its own); counts the rows evaluated."""

    def __init__(self, target, ncam=4, target0=None):
        self.target, self.ncam, self.rows = np.asarray(target, np.float64), ncam, 0
        self.target0 = self.target if target0 is None else np.asarray(target0, np.float64)

    def __call__(self, states):
        x = np.asarray(states, np.float64).reshape(-1, NDOF)
        self.rows += len(x)
        limbs = np.r_[LIMB_FIRST[0]:LIMB_FIRST[-1] + LIMB_WIDTH]
        d = np.sum((x[:, limbs] - self.target[limbs]) ** 2, axis=1)
        d0 = np.sum((x[:, limbs] - self.target0[limbs]) ** 2, axis=1)
        return np.stack([d0] + [d] * (self.ncam - 1), axis=1) * 0.01


def test_refine_limbs_moves_lost_limbs_toward_the_optimum_and_never_to_a_worse_pose():
    rng = np.random.default_rng(1)
    base = _base(rng)
    target = base.copy()
    target[10:14] = np.clip(base[10:14] + [0.8, -0.7, 0.3, 0.9], LO[10:14], HI[10:14])   # left arm far off
    target[22:26] = np.clip(base[22:26] + [0.3, 0.5, -0.2, 0.6], LO[22:26], HI[22:26])   # right leg off
    ev = _Separable(target)
    f0 = ev(base[None])[0]
    ev.rows = 0
    best, fb = refine_limbs(base, ev, LO, HI, seed=2, frame=7, k=32)
    assert ev.rows <= 3 * (1 + 4 * 32 + 1)                       # rounds x (base + candidates + a combination)
    assert np.all(fb <= f0) and float(fb.mean()) < 0.25 * float(f0.mean())
    np.testing.assert_array_equal(fb, ev(best[None])[0].astype(np.float32))   # the fitness returned: the pose's
    assert np.all(best[:10] == base[:10]) and np.all(best[14:22] == base[14:22])   # trunk and limbs in place kept
    assert np.linalg.norm(best[10:14] - target[10:14]) < 0.5 * np.linalg.norm(base[10:14] - target[10:14])
    assert np.linalg.norm(best[22:26] - target[22:26]) < 0.5 * np.linalg.norm(base[22:26] - target[22:26])
    # at the optimum nothing gains: the base comes back unchanged
    b2, f2 = refine_limbs(target, ev, LO, HI, seed=2, frame=7, k=32)
    assert np.array_equal(b2, target) and np.all(f2 == 0)


def test_refine_limbs_does_not_follow_one_camera():
    """Camera 0 wants the left arm elsewhere, the other three want it where it is: the arm stays; the same
    search under the plain mean gain would move it."""
    rng = np.random.default_rng(4)
    base = _base(rng)
    t0 = base.copy()
    t0[10:14] = np.clip(base[10:14] + [0.9, 0.9, 0.0, 0.5], LO[10:14], HI[10:14])
    ev = _Separable(base, target0=t0)
    best, fb = refine_limbs(base, ev, LO, HI, seed=3, frame=1, k=32)
    assert np.array_equal(best, base)
    # control: scored as a plain mean (each row's mean copied into every camera) the move is taken
    mean_ev = lambda s: np.repeat(ev(s).mean(axis=1, keepdims=True), 4, axis=1)     # noqa: E731
    moved, _ = refine_limbs(base, mean_ev, LO, HI, seed=3, frame=1, k=32)
    assert not np.array_equal(moved[10:14], base[10:14])

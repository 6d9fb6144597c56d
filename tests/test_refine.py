"""clpfpso.trackers.refine: limb candidates (Philox, within the limits), the robust gain, and the limb search
against a separable numpy fitness whose optimum is known."""
from __future__ import annotations

import numpy as np
import pytest

from clpfpso import reference as R
from clpfpso.body import LOWER, UPPER
from clpfpso.layout import NDOF, STREAM_LIMB_REFINE
from clpfpso.trackers.refine import LIMB_FIRST, LIMB_WIDTH, limb_candidates, refine_limbs, robust_gain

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
    c = limb_candidates(base, k, 0.6, 0.25, LO, HI, seed=5, frame=3, round_=1)
    assert c.shape == (len(LIMB_FIRST) * k, NDOF) and c.dtype == np.float32
    assert np.all(c >= LO) and np.all(c <= HI)
    nu = int(round(0.25 * k))
    g = R.trk_randoms(len(LIMB_FIRST) * k, LIMB_WIDTH, 5, 3, 1, STREAM_LIMB_REFINE, block0=1, normal=True)
    u = R.trk_randoms(len(LIMB_FIRST) * k, LIMB_WIDTH, 5, 3, 1, STREAM_LIMB_REFINE)
    for li, d0 in enumerate(LIMB_FIRST):
        rows = slice(li * k, (li + 1) * k)
        other = np.ones(NDOF, bool)
        other[d0:d0 + LIMB_WIDTH] = False
        assert np.all(c[rows][:, other] == base[other])              # the rest of the body is held
        sl = slice(d0, d0 + LIMB_WIDTH)
        lo, hi = LO[sl], HI[sl]
        np.testing.assert_array_equal(c[rows][:nu, sl], lo + (hi - lo) * u[rows][:nu])           # uniform share
        np.testing.assert_array_equal(c[rows][nu:, sl],
                                      np.clip(base[sl] + np.float32(0.6) * g[rows][nu:], lo, hi))
        assert np.any(c[rows][:, sl] != base[sl])
    # Philox by (seed, frame, round): the same numbers again, others for another frame or round
    assert np.array_equal(c, limb_candidates(base, k, 0.6, 0.25, LO, HI, 5, 3, 1))
    assert not np.array_equal(c, limb_candidates(base, k, 0.6, 0.25, LO, HI, 5, 4, 1))
    assert not np.array_equal(c, limb_candidates(base, k, 0.6, 0.25, LO, HI, 5, 3, 2))


def test_robust_gain_ignores_a_move_that_one_camera_alone_asks_for():
    fb = np.array([0.20, 0.20, 0.20, 0.20])
    one = np.array([[0.05, 0.21, 0.21, 0.21]])      # one view gains much, the others lose a little
    assert float(np.mean(fb - one[0])) > 0          # the plain mean would take it
    assert robust_gain(fb, one)[0] < 0
    all_ = np.array([[0.18, 0.19, 0.18, 0.17]])
    np.testing.assert_allclose(robust_gain(fb, all_), [(0.02 + 0.01 + 0.02) / 4])
    # two cameras: no majority to compare with, the plain mean gain
    np.testing.assert_allclose(robust_gain(fb[:2], one[:, :2]), [np.mean(fb[:2] - one[0, :2])])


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
    best, fb = refine_limbs(base, f0, ev, LO, HI, seed=2, frame=7, k=32)
    assert ev.rows <= 3 * (4 * 32 + 1)                              # rounds x (candidates + a combination)
    assert np.all(fb <= f0) and float(fb.mean()) < 0.25 * float(f0.mean())
    np.testing.assert_array_equal(fb, ev(best[None])[0])            # the fitness returned is the pose's
    assert np.all(best[:10] == base[:10]) and np.all(best[14:22] == base[14:22])   # trunk and limbs in place kept
    assert np.linalg.norm(best[10:14] - target[10:14]) < 0.5 * np.linalg.norm(base[10:14] - target[10:14])
    assert np.linalg.norm(best[22:26] - target[22:26]) < 0.5 * np.linalg.norm(base[22:26] - target[22:26])
    # at the optimum nothing gains: the base comes back unchanged
    b2, f2 = refine_limbs(target, ev(target[None])[0], ev, LO, HI, seed=2, frame=7, k=32)
    assert np.array_equal(b2, target) and np.all(f2 == 0)


def test_refine_limbs_does_not_follow_one_camera():
    """Camera 0 wants the left arm elsewhere, the other three want it where it is: the arm stays; the same
    search under the plain mean gain would move it."""
    rng = np.random.default_rng(4)
    base = _base(rng)
    t0 = base.copy()
    t0[10:14] = np.clip(base[10:14] + [0.9, 0.9, 0.0, 0.5], LO[10:14], HI[10:14])
    ev = _Separable(base, target0=t0)
    best, fb = refine_limbs(base, ev(base[None])[0], ev, LO, HI, seed=3, frame=1, k=32)
    assert np.array_equal(best, base)
    # control: scored as a plain mean (each row's mean copied into every camera) the move is taken
    mean_ev = lambda s: np.repeat(ev(s).mean(axis=1, keepdims=True), 4, axis=1)     # noqa: E731
    moved, _ = refine_limbs(base, mean_ev(base[None])[0], mean_ev, LO, HI, seed=3, frame=1, k=32)
    assert not np.array_equal(moved[10:14], base[10:14])

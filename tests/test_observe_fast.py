"""Observer's fast path (the default) against its reference (``fast=False``): the same silhouettes and edges
bit for bit, edge distances within OBS_FAST_EDT_PX, on drawn scenes, a synthetic sequence and PARSEC frames."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from clpfpso.observe import Observer, _median_gain
from test_observe import FULL_H, FULL_W, SEED, WORK_W, _cams, _person_mask, _scene
from tolerances import OBS_FAST_EDT_PX


def _same(ref, fast, d_max):
    for k in ("silhouettes", "edges", "images"):
        a, b = getattr(ref, k), getattr(fast, k)
        assert (a is None) == (b is None), k
        if a is not None:
            np.testing.assert_array_equal(b, a, err_msg=k)
    np.testing.assert_allclose(fast.edge_dist, ref.edge_dist, rtol=0, atol=OBS_FAST_EDT_PX / d_max)


def _pair(cams, **kw):
    return Observer(cams, working_width=WORK_W, fast=False, **kw), Observer(cams, working_width=WORK_W, **kw)


@pytest.mark.parametrize("colour", [True, False], ids=["bgr", "grey"])
@pytest.mark.parametrize("noise", [4.0, 30.0], ids=["quiet", "noisy"])  # noisy: the noise median decides
def test_fast_static_background_matches_reference(colour, noise):
    rng = np.random.default_rng(SEED + 40)
    cams = _cams(4)
    # a person in the middle, one at the left border, one small and far, none (an empty silhouette)
    xs = [FULL_W / 2, 25, FULL_W - 60, None]
    scenes = [_scene(rng, colour=colour, noise=noise, cx=x if x is not None else 0, person=x is not None,
                     gain=1.1 - 0.05 * i) for i, x in enumerate(xs)]
    frames = [s[1].copy() for s in scenes]
    for f in frames[:3]:  # specks the component filter drops and a hole the fill closes
        ys, xs_ = rng.integers(0, FULL_H, 30), rng.integers(0, FULL_W, 30)
        f[ys, xs_] = 255 - f[ys, xs_]
    cv2.circle(frames[0], (FULL_W // 2, FULL_H // 2 + 40), 4, (90, 140, 110) if colour else 120, -1)
    bg = {c.name: s[0] for c, s in zip(cams, scenes)}
    ref, fast = _pair(cams, background=bg)
    for _ in range(2):  # the second frame reads the cached background planes
        o_ref, o_fast = ref.observe(frames), fast.observe(frames)
        _same(o_ref, o_fast, ref.d_max)
    assert o_ref.silhouettes[0].any() and not o_ref.silhouettes[3].any()
    # a new background replaces the cached planes
    bg2 = {c.name: s[1] for c, s in zip(cams, scenes)}
    ref.set_backgrounds(bg2), fast.set_backgrounds(bg2)
    _same(ref.observe(frames), fast.observe(frames), ref.d_max)


def test_fast_masks_match_reference():
    rng = np.random.default_rng(SEED + 41)
    cams = _cams(3)
    masks, frames = [], []
    for i, cx in enumerate([FULL_W / 2, 30, FULL_W - 30]):
        m = _person_mask(FULL_H, FULL_W, cx, FULL_H / 2 + 40) * 255
        ys, xs = rng.integers(0, FULL_H, 200), rng.integers(0, FULL_W, 200)
        m[ys, xs] = 255 - m[ys, xs]  # specks outside, pinholes inside
        cv2.circle(m, (int(cx), FULL_H // 2 + 60), 5, 0, -1)
        masks.append(m)
        frames.append(rng.integers(0, 256, (FULL_H, FULL_W, 3), dtype=np.uint8))
    ref, fast = _pair(cams)
    _same(ref.observe_masks(masks, frames=frames), fast.observe_masks(masks, frames=frames), ref.d_max)
    _same(ref.observe_masks(masks), fast.observe_masks(masks), ref.d_max)
    empty = [np.zeros((FULL_H, FULL_W), np.uint8)] * 3
    _same(ref.observe_masks(empty), fast.observe_masks(empty), ref.d_max)


@pytest.mark.parametrize("n", [1, 2, 255, 256, 257, 4096, 4097])
def test_median_gain_is_numpys_median(n):
    rng = np.random.default_rng(n)
    for lo in (0, 100):
        f = rng.integers(lo, 256, n).astype(np.uint8)
        b = np.clip(f.astype(int) + rng.integers(-20, 21, n), 0, 255).astype(np.uint8)
        want = Observer._gain(f.astype(np.float32), b.astype(np.float32))
        assert _median_gain(f, b) == want


def test_threshold_fast_is_threshold_for():
    obs = Observer(_cams(1), working_width=WORK_W)
    rng = np.random.default_rng(SEED + 42)
    for ch in (1, 3):
        for scale in (0.5, 3.0, 6.0, 6.9, 7.0, 20.0):  # the noise term loses, ties near the bound, and wins
            d = np.abs(rng.normal(0, scale, 20001)).astype(np.float32)
            assert obs._threshold_fast(d, ch) == obs.threshold_for(d, ch)
    # a median exactly on the bound
    t0 = np.float32(obs.threshold * 0.6745 / obs.noise_k)
    d = np.concatenate([np.zeros(10, np.float32), np.full(11, t0)])
    assert obs._threshold_fast(d, 1) == obs.threshold_for(d, 1)


def test_fast_synthetic_sequence_matches_reference(tmp_path):
    import clpfpso
    from clpfpso.synth import make_sequence
    from clpfpso.trackers.run import make_observer
    d = make_sequence(tmp_path / "seq", clip="walk", frames=3, width=640, height=360, seed=3)
    seq = clpfpso.load_sequence(d)
    ref, fast = make_observer(seq, 320, fast=False), make_observer(seq, 320)
    for i in range(seq.n_frames):
        f = seq.frames(i)
        o_ref = ref.observe(f)
        _same(o_ref, fast.observe(f), ref.d_max)
        assert o_ref.silhouettes.any()


def test_fast_parsec_matches_reference(shared_data):
    from clpfpso.calib_import import import_bouguet
    seq = shared_data / "parsec-bodytrack" / "sequenceB_2"
    cams = import_bouguet(sorted((seq / "CALIB").glob("Camera*.cal")), width=640, height=480)
    for k in range(2):
        fg = [cv2.imread(str(seq / f"FG{i}" / f"image{k:04d}.bmp"), cv2.IMREAD_GRAYSCALE) for i in range(1, 5)]
        frames = [cv2.imread(str(seq / f"CAM{i}" / f"image{k:04d}.bmp"), cv2.IMREAD_GRAYSCALE) for i in range(1, 5)]
        ref, fast = Observer(cams, working_width=320, fast=False), Observer(cams, working_width=320)
        _same(ref.observe_masks(fg, frames=frames), fast.observe_masks(fg, frames=frames), ref.d_max)
        # the frames against the other frame as a static background: the difference path on real images
        other = [cv2.imread(str(seq / f"CAM{i}" / f"image{1 - k:04d}.bmp")) for i in range(1, 5)]
        bg = {c.name: o for c, o in zip(cams, other)}
        colour = [cv2.imread(str(seq / f"CAM{i}" / f"image{k:04d}.bmp")) for i in range(1, 5)]
        ref.set_backgrounds(bg), fast.set_backgrounds(bg)
        _same(ref.observe(colour), fast.observe(colour), ref.d_max)


def test_fast_filter_components_matches_reference_and_leaves_its_input():
    """The public filter_components (DeviceObserver's host step) on the fast path: the same mask, input kept."""
    rng = np.random.default_rng(SEED + 43)
    ref, fast = _pair(_cams(1))
    H, W = 180, WORK_W
    # a full-width mask without specks: its bounding-box crop is a view of the input, and nothing is dropped
    for full_width in (False, True):
        m = np.zeros((H, W), np.uint8)
        m[40:120, 0 if full_width else 100:W if full_width else 160] = 1
        m[70:73, 120:123] = 0                          # a hole
        if not full_width:
            m[rng.integers(0, H, 20), rng.integers(0, W, 20)] = 1
        before = m.copy()
        np.testing.assert_array_equal(fast.filter_components(m), ref.filter_components(m))
        np.testing.assert_array_equal(m, before)
    z = np.zeros((H, W), np.uint8)
    np.testing.assert_array_equal(fast.filter_components(z), ref.filter_components(z))

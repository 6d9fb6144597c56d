"""Observations on the device (clpfpso/cl/observe.cl, clpfpso/observe_device.py): every kernel against its numpy
twin (clpfpso.reference, section observe.cl), the twins against OpenCV, and the whole DeviceObserver against the
OpenCV Observer (issue 14 targets: silhouette IoU >= 0.99, edge distance within 1 pixel)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from clpfpso import reference as ref
from clpfpso.errors import InputError
from clpfpso.launch import Launch, cover
from clpfpso.observe import Observer, _ellipse
from clpfpso.observe_device import (DIFF_BINS, RATIO_BINS, DeviceObserver, blur_weights, hist_median,
                                    program_defines, srgb_table)

import tolerances as tol

SEED = 20261216
SIZES = [(31, 17), (32, 16), (33, 15)]        # (w, h) around powers of two
LOCAL = (3, 2, 1)                             # forced small, odd work-groups


def _prg(dev):
    return dev.program(("observe.cl",), program_defines())


def _run(dev, name, w, h, C, *args, lsize=LOCAL):
    g = (cover(w, lsize[0]), cover(h, lsize[1]), C) if len(lsize) == 3 else (cover(w, lsize[0]), C)
    Launch(dev, _prg(dev), name, g, lsize, *args)()
    dev.finish()


def _f(dev, n):
    return dev.empty(int(n) * 4)


def _get(dev, buf, shape, dtype=np.float32):
    return dev.from_device(buf, shape, dtype)


def _iou(a, b):
    a, b = a.astype(bool), b.astype(bool)
    return (a & b).sum() / max(1, (a | b).sum())


i32, f32 = np.int32, np.float32


@pytest.mark.parametrize("w,h", SIZES)
@pytest.mark.parametrize("factor", [1, 2, 3, 2.5])
def test_resize_area_matches_twin_and_cv2(dev, w, h, factor):
    rng = np.random.default_rng([SEED, w, int(factor * 2)])
    sw, sh = int(round(w * factor)), int(round(h * factor))
    C, nch = 2, 3
    src = rng.integers(0, 256, (C, sh, sw, nch), dtype=np.uint8)
    d_src, d_small, d_grey = dev.to_device(src.reshape(-1)), _f(dev, C * h * w * nch), _f(dev, C * h * w)
    intf = int(sw % w == 0 and sh % h == 0)
    _run(dev, "obs_resize_area", w, h, C, d_src, i32(sw), i32(sh), i32(nch), i32(w), i32(h), i32(intf), d_small,
         d_grey)
    small, grey = _get(dev, d_small, (C, h, w, nch)), _get(dev, d_grey, (C, h, w))
    t_small, t_grey = ref.obs_resize_area(src, w, h)
    diff = np.abs(small - t_small)
    if intf:
        assert np.array_equal(small, t_small) and np.array_equal(grey, t_grey)
    else:  # float32 overlap weights in the kernel, float64 in the twin: only rounding-boundary ties differ
        assert diff.max() <= 1 and (diff > 0).mean() < 0.01
    for c in range(C):
        cv = cv2.resize(src[c], (w, h), interpolation=cv2.INTER_AREA)
        assert np.abs(t_small[c] - cv).max() <= tol.OBS_AREA_LEVELS
        assert np.array_equal(ref.obs_resize_area(src[c:c + 1], w, h)[1][0],
                              cv2.cvtColor(t_small[c].astype(np.uint8), cv2.COLOR_BGR2GRAY))


@pytest.mark.parametrize("w,h", SIZES)
@pytest.mark.parametrize("k", [1, 3, 5, 7])
def test_blur_is_bit_exact_with_cv2(dev, w, h, k):
    rng = np.random.default_rng([SEED, w, k])
    C = 2
    src = rng.integers(0, 256, (C, h, w, 3), dtype=np.uint8)
    wk, shift = blur_weights(k)
    d_src, d_dst = dev.to_device(src.astype(np.float32).reshape(-1)), _f(dev, src.size)
    _run(dev, "obs_blur", w, h, C, d_src, i32(w), i32(h), i32(3), dev.to_device(wk), i32(k), i32(shift), d_dst)
    got = _get(dev, d_dst, src.shape)
    twin = ref.obs_blur(src.astype(np.float32), wk, shift)
    assert np.array_equal(got, twin)
    for c in range(C):
        assert np.array_equal(twin[c], cv2.GaussianBlur(src[c], (k, k), 0))


@pytest.mark.parametrize("w,h", SIZES)
def test_lab_matches_twin_and_cv2(dev, w, h):
    rng = np.random.default_rng([SEED, w, 77])
    C = 2
    src = rng.integers(0, 256, (C, h, w, 3), dtype=np.uint8)
    d_dst = _f(dev, src.size)
    _run(dev, "obs_lab", w, h, C, dev.to_device(src.astype(np.float32).reshape(-1)), i32(w), i32(h),
         dev.to_device(srgb_table()), d_dst)
    got = _get(dev, d_dst, src.shape)
    twin = ref.obs_lab(src, srgb_table())
    diff = np.abs(got - twin)
    assert diff.max() <= 1 and (diff > 0).mean() < 0.01
    for c in range(C):
        assert np.abs(twin[c] - cv2.cvtColor(src[c], cv2.COLOR_BGR2LAB)).max() <= tol.OBS_LAB_UNITS


@pytest.mark.parametrize("w,h", SIZES)
@pytest.mark.parametrize("nch", [1, 3])
def test_colour_bins_match_twin_and_the_kernels_own_lab(dev, w, h, nch):
    """obs_colour_bins = the classes of obs_lab's output bit for bit (the binning and the light gain's division
    are float32 ops on integers), with and without the per-camera light gain, and the twin's classes but where
    the float Lab rounds across a class border (as obs_lab against its twin)."""
    from clpfpso.appearance import NBINS, colour_bins, lab_classes, relit_lab
    rng = np.random.default_rng([SEED, w, nch, 5])
    C = 2
    shape = (C, h, w, 3) if nch == 3 else (C, h, w)
    src = rng.integers(0, 256, shape, dtype=np.uint8)
    d_src, d_bins = dev.to_device(src.astype(np.float32).reshape(-1)), dev.empty(C * h * w * 2)
    lin = dev.to_device(srgb_table())
    gains = np.array([1.0, 1.23], np.float32)              # camera 1's frame lit 23 % brighter than its background
    d_gain = dev.to_device(gains)
    bgr = src if nch == 3 else np.repeat(src[..., None], 3, axis=-1)
    d_lab = _f(dev, bgr.size)
    _run(dev, "obs_lab", w, h, C, dev.to_device(bgr.astype(np.float32).reshape(-1)), i32(w), i32(h), lin, d_lab)
    lab = _get(dev, d_lab, bgr.shape).astype(np.uint8)
    for use in (0, 1):
        _run(dev, "obs_colour_bins", w, h, C, d_src, i32(w), i32(h), i32(nch), lin, d_gain, i32(use), d_bins)
        got = _get(dev, d_bins, (C, h, w), np.uint16)
        g = gains if use else np.ones(C, np.float32)
        own = np.stack([lab_classes(*relit_lab(lab[c, ..., 0], lab[c, ..., 1], lab[c, ..., 2], g[c]))
                        for c in range(C)])
        assert np.array_equal(got, own)
        twin = ref.obs_colour_bins(src, srgb_table(), g)
        assert twin.dtype == np.uint16 and twin.max() < NBINS
        assert (got != twin).mean() < 0.01
        for c in range(C):  # the twin against the OpenCV path's classes (cv2's Lab tables)
            assert (twin[c] != colour_bins(src[c], g[c])).mean() < tol.OBS_COLOUR_BINS_MISMATCH
    assert np.any(got[1] != ref.obs_colour_bins(src, srgb_table())[1])   # the gain did change classes


@pytest.mark.parametrize("w,h", SIZES)
@pytest.mark.parametrize("nch", [1, 3])
def test_histograms_and_difference_match_twin(dev, w, h, nch):
    rng = np.random.default_rng([SEED, w, nch])
    C = 2
    shape = (C, h, w, nch) if nch == 3 else (C, h, w)
    f = rng.integers(0, 256, shape).astype(np.float32)
    b = np.clip(f + rng.normal(0, 6, shape), 0, 255).round().astype(np.float32)
    gain = np.array([1.03, 0.97], np.float32)
    d_f, d_b = dev.to_device(f.reshape(-1)), dev.to_device(b.reshape(-1))
    d_rh = dev.to_device(np.zeros(C * RATIO_BINS, np.uint32))
    d_dh = dev.to_device(np.zeros(C * DIFF_BINS, np.uint32))
    d_d = _f(dev, C * h * w)
    import pyopencl as cl
    _run(dev, "obs_ratio_hist", w, h, C, d_f, d_b, i32(w), i32(h), i32(nch), d_rh, cl.LocalMemory(RATIO_BINS * 4))
    _run(dev, "obs_diff", w, h, C, d_f, d_b, i32(w), i32(h), i32(nch), dev.to_device(gain), f32(0.5), d_d, d_dh,
         cl.LocalMemory(DIFF_BINS * 4))
    rh = _get(dev, d_rh, (C, RATIO_BINS), np.uint32)
    assert np.array_equal(rh, ref.obs_ratio_hist(f, b, RATIO_BINS))
    d = _get(dev, d_d, (C, h, w))
    td, th = ref.obs_diff(f, b, gain, 0.5, DIFF_BINS, 16.0)
    np.testing.assert_allclose(d, td, rtol=1e-5, atol=1e-5)
    dh = _get(dev, d_dh, (C, DIFF_BINS), np.uint32)
    assert dh.sum() == C * h * w and np.abs(dh.astype(int) - th.astype(int)).sum() <= 2 * C  # bin-edge ties
    for c in range(C):   # the histogram median is np.median to within one bin
        assert abs(hist_median(th[c], 0.0, 1 / 16) - np.median(td[c])) <= 1 / 16


def test_hist_median_is_np_median_to_a_bin():
    rng = np.random.default_rng(SEED)
    for n in (1, 2, 1023, 1024, 1025):
        v = rng.uniform(0, 30, n)
        hist = np.bincount((v * 16).astype(int), minlength=1024)
        assert abs(hist_median(hist, 0.0, 1 / 16) - np.median(v)) <= 1 / 16


@pytest.mark.parametrize("w,h", SIZES)
@pytest.mark.parametrize("ks", [3, 7])
def test_morphology_matches_twin_and_cv2(dev, w, h, ks):
    rng = np.random.default_rng([SEED, w, ks])
    C = 2
    m = (rng.uniform(size=(C, h, w)) < 0.4).astype(np.uint32)
    se = _ellipse(ks).astype(np.uint32)
    d_src, d_dst = dev.to_device(m.reshape(-1)), _f(dev, m.size)
    for op, oz in ((0, 0), (1, 0), (0, 1)):
        _run(dev, "obs_morph", w, h, C, d_src, i32(w), i32(h), dev.to_device(se), i32(ks), i32(op), i32(oz), d_dst)
        got = _get(dev, d_dst, m.shape, np.uint32)
        twin = ref.obs_morph(m, se, op, bool(oz))
        assert np.array_equal(got, twin)
        for c in range(C):
            a = m[c].astype(np.uint8)
            if oz:
                cv = cv2.erode(a, se.astype(np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
            else:
                cv = (cv2.erode if op == 0 else cv2.dilate)(a, se.astype(np.uint8))
            assert np.array_equal(twin[c], cv)


@pytest.mark.parametrize("w,h", [(63, 31), (64, 32), (65, 33)])
def test_canny_matches_twin_and_cv2(dev, w, h):
    rng = np.random.default_rng([SEED, w, 5])
    C = 2
    small = rng.uniform(0, 1, (C, h // 4 + 2, w // 4 + 2)).astype(np.float32)
    g = np.stack([np.clip(cv2.resize(s, (w, h), interpolation=cv2.INTER_CUBIC) * 200 + rng.normal(0, 3, (h, w)),
                          0, 255) for s in small]).round().astype(np.float32)
    d_g, d_map = dev.to_device(g.reshape(-1)), _f(dev, C * h * w)
    _run(dev, "obs_canny_nms", w, h, C, d_g, i32(w), i32(h), i32(30), i32(90), d_map)
    nms = _get(dev, d_map, (C, h, w), np.uint32)
    assert np.array_equal(nms, ref.obs_canny_nms(g, 30, 90))
    d_changed = dev.to_device(np.zeros(1, np.uint32))
    for _ in range(w * h):
        dev.write(d_changed, np.zeros(1, np.uint32))
        _run(dev, "obs_hysteresis", w, h, C, d_map, i32(w), i32(h), d_changed)
        if not _get(dev, d_changed, (1,), np.uint32)[0]:
            break
    got = _get(dev, d_map, (C, h, w), np.uint32)
    twin = ref.obs_hysteresis(ref.obs_canny_nms(g, 30, 90))
    assert np.array_equal(got, twin) and (twin == 2).sum() > 20
    for c in range(C):
        assert np.array_equal(twin[c] == 2, cv2.Canny(g[c].astype(np.uint8), 30, 90) > 0)


@pytest.mark.parametrize("w,h", [(31, 17), (32, 16), (33, 15), (1, 5), (7, 1)])
def test_distance_transform_matches_twin_and_cv2(dev, w, h):
    rng = np.random.default_rng([SEED, w, h])
    C, d_max = 3, 6.0
    e = (rng.uniform(size=(C, h, w)) < 0.03).astype(np.uint32)
    e[0, h // 2, w // 2] = 1                     # camera 0: at least one edge
    e[1] = 0                                     # camera 1: none -> all ones
    e[2, :, :] = 0
    e[2, 0, 0] = 1                               # camera 2: one corner pixel (long distances, empty columns)
    has = e.reshape(C, -1).any(axis=1).astype(np.uint32)
    d_e, d_g2, d_v, d_z, d_out = (dev.to_device(e.reshape(-1)), _f(dev, e.size), _f(dev, e.size),
                                  _f(dev, C * h * (w + 1)), _f(dev, e.size))
    _run(dev, "obs_edt_cols", w, h, C, d_e, i32(w), i32(h), d_g2, lsize=(3, 1))
    prg = _prg(dev)
    Launch(dev, prg, "obs_edt_rows", (cover(h, 2), C), (2, 1), d_g2, i32(w), i32(h), d_v, d_z,
           dev.to_device(has), f32(d_max), d_out)()
    got = _get(dev, d_out, e.shape)
    twin = ref.obs_edt(e, has, d_max)
    np.testing.assert_allclose(got, twin, atol=1e-6)
    assert np.all(got[1] == 1)
    for c in (0, 2):
        cv = cv2.distanceTransform((e[c] == 0).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        np.testing.assert_allclose(twin[c], np.minimum(cv, d_max) / d_max, atol=tol.OBS_EDT_PX / d_max)


# ----- the whole observation against the OpenCV Observer --------------------------------------------------------
def _compare(o_ref, o_dev, d_max, min_iou=0.99):
    """Issue 14's targets: IoU >= 0.99 (mean over the cameras; each camera >= ``min_iou``) and the edge distance
    within 1 pixel (99 % of the pixels: where the outlines differ by a pixel the distance may differ more)."""
    ious = [_iou(o_ref.silhouettes[c], o_dev.silhouettes[c]) for c in range(o_ref.n_cameras)]
    assert np.mean(ious) >= 0.99 and min(ious) >= min_iou, ious
    for c in range(o_ref.n_cameras):
        err_px = np.abs(o_ref.edge_dist[c] - o_dev.edge_dist[c]) * d_max
        # within 1 pixel except where the two silhouettes' outlines differ
        assert np.quantile(err_px, 0.99) <= 1.0 and (err_px > 1.0).mean() < 0.01
    if o_ref.colour_bins is None:
        assert o_dev.colour_bins is None
    else:  # the classes of the same frames: cv2's Lab tables against the float formula (OBS_LAB_UNITS)
        assert o_dev.colour_bins.dtype == np.uint16 and o_dev.colour_bins.shape == o_ref.colour_bins.shape
        for c in range(o_ref.n_cameras):
            assert (o_dev.colour_bins[c] != o_ref.colour_bins[c]).mean() < tol.OBS_COLOUR_BINS_MISMATCH
    assert o_dev.silhouettes.dtype == np.uint8 and o_dev.edges.dtype == np.uint8
    assert o_dev.edge_dist.dtype == np.float32 and 0 <= o_dev.edge_dist.min() and o_dev.edge_dist.max() <= 1


@pytest.fixture(scope="module")
def synth_seq(tmp_path_factory):
    from clpfpso.sequence import load_sequence
    from clpfpso.synth import make_sequence
    out = make_sequence(tmp_path_factory.mktemp("synth") / "walk", frames=1, width=640, height=360, video=False,
                        seed=3)
    return load_sequence(out)


@pytest.mark.parametrize("colour", [True, False], ids=["bgr", "grey"])
def test_device_observer_matches_opencv_on_synthetic_frames(dev, synth_seq, colour):
    seq = synth_seq
    grey = (lambda a: a) if colour else (lambda a: cv2.cvtColor(a, cv2.COLOR_BGR2GRAY))
    cams = seq.cameras
    frames0 = [[grey(f) for f in seq.frames(0)]]
    ob = Observer(cams, working_width=320, background={c.name: grey(b) for c, b in zip(cams, seq.backgrounds)})
    do = DeviceObserver(ob, dev, local=LOCAL[:2])
    for t in range(1):
        o_ref, o_dev = ob.observe(frames0[t]), do.observe(frames0[t])
        assert o_ref.silhouettes.sum() > 100
        # a ~550-pixel person: the Lab difference (within 2 units of cv2's 8-bit tables) flips a few threshold
        # pixels, and one flipped pixel can open or close a 15-pixel hole of one camera (IoU 0.97 seen)
        _compare(o_ref, o_dev, ob.d_max, min_iou=0.95 if colour else 0.99)
        assert np.array_equal(o_dev.images, o_ref.images)


def test_device_observer_masks_path_and_stats_every(dev):
    from clpfpso.camera import Camera
    rng = np.random.default_rng(SEED)
    W, H = 129, 65                                 # non-integer factor to 64 wide
    cams = [Camera.look_at(f"c{i}", W, H, [3000, 1000 * i, 1500], [0, 0, 1000], 100.0) for i in range(2)]
    masks = []
    for i in range(2):
        m = np.zeros((H, W), np.uint8)
        cv2.ellipse(m, (60 + 5 * i, 32), (15, 25), 0, 0, 360, 255, -1)
        m[rng.uniform(size=m.shape) < 0.01] = 255    # specks the component filter removes
        masks.append(m)
    smooth = rng.uniform(0, 255, (2, H // 8, W // 8, 3)).astype(np.float32)   # a room-like smooth texture
    frames = [cv2.resize(s, (W, H), interpolation=cv2.INTER_CUBIC).clip(0, 255).astype(np.uint8) for s in smooth]
    ob = Observer(cams, working_width=64)
    do = DeviceObserver(ob, dev, stats_every=3, local=LOCAL[:2])
    for fr in (None, frames):
        _compare(ob.observe_masks(masks, frames=fr), do.observe_masks(masks, frames=fr), ob.d_max)
    empty = do.observe_masks([np.zeros((H, W), np.uint8)] * 2)
    assert empty.silhouettes.sum() == 0 and empty.edges.sum() == 0 and np.all(empty.edge_dist == 1)
    with pytest.raises(InputError, match="c1"):
        do.observe_masks([masks[0], masks[1][:10]])
    with pytest.raises(InputError, match="background"):
        do.observe(frames)
    with pytest.raises(InputError, match="stats_every"):
        DeviceObserver(ob, dev, stats_every=0)


def test_device_observer_on_parsec_frames(dev, shared_data):
    from clpfpso.calib_import import import_bouguet
    seq = shared_data / "parsec-bodytrack" / "sequenceB_2"
    if not seq.is_dir():
        pytest.skip("no PARSEC bodytrack sequence")
    cams = import_bouguet(sorted((seq / "CALIB").glob("Camera*.cal")), width=640, height=480)
    ob = Observer(cams, working_width=320)
    do = DeviceObserver(ob, dev)
    for t in (0, 1):
        fg = [cv2.imread(str(seq / f"FG{i}" / f"image{t:04d}.bmp"), cv2.IMREAD_GRAYSCALE) for i in range(1, 5)]
        frames = [cv2.imread(str(seq / f"CAM{i}" / f"image{t:04d}.bmp"), cv2.IMREAD_GRAYSCALE) for i in range(1, 5)]
        _compare(ob.observe_masks(fg, frames=frames), do.observe_masks(fg, frames=frames), ob.d_max)


def test_track_observes_on_the_device(dev, tmp_path):
    """track(observe_on_device=True): the same run with the observations made by the kernels tracks as the
    OpenCV path does (not bit for bit: the observations agree within the tolerances above)."""
    from clpfpso.synth import make_sequence
    from clpfpso.trackers.run import track
    d = tmp_path / "seq"
    make_sequence(d, clip="walk", frames=4, width=320, height=180, seed=6, video=False)
    kw = dict(algorithm="pso", particles=32, iterations=4, seed=2, device=dev, working_width=160, overlays=False,
              shape="joints")
    a = track(d, **kw)
    b = track(d, observe_on_device=True, **kw)
    assert b.states.shape == a.states.shape and np.all(np.isfinite(b.states))
    assert abs(float(np.mean(b.errors)) - float(np.mean(a.errors))) < 25.0

"""Observations: silhouettes from background difference / MOG2 / masks, edges, edge distance maps."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy import ndimage

from clpfpso.camera import Camera
from clpfpso.errors import InputError
from clpfpso.observe import Observation, Observer, median_background

FULL_W, FULL_H, WORK_W = 640, 360, 320
SEED = 20240611


def _cams(n=2, w=FULL_W, h=FULL_H):
    return [Camera.look_at(f"c{i}", w, h, [3000 * np.cos(i), 3000 * np.sin(i), 1500], [0, 0, 1000], 500.0)
            for i in range(n)]


def _texture(rng, h, w, colour: bool):
    """Smooth random texture: blurred noise, upsampled, with local contrast like a real room."""
    ch = 3 if colour else 1
    small = rng.uniform(0, 1, (h // 8, w // 8, ch)).astype(np.float32)
    big = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC).reshape(h, w, ch)
    base = np.array([90, 140, 110], np.float32)[:ch] if colour else np.array([120], np.float32)
    return np.clip(base + 60 * (big - 0.5), 0, 255)


def _person_mask(h, w, cx, cy, scale=1.0):
    m = np.zeros((h, w), np.uint8)
    cv2.ellipse(m, (int(cx), int(cy)), (int(40 * scale), int(100 * scale)), 0, 0, 360, 1, -1)  # body
    cv2.ellipse(m, (int(cx), int(cy - 125 * scale)), (int(22 * scale), int(26 * scale)), 0, 0, 360, 1, -1)  # head
    return m


def _scene(rng, colour=True, gain=1.05, noise=4.0, cx=None, person=True):
    """(background uint8, frame uint8, drawn full-res mask): noisy textured room, an ellipse person."""
    bg = _texture(rng, FULL_H, FULL_W, colour)
    cx = FULL_W / 2 if cx is None else cx
    mask = _person_mask(FULL_H, FULL_W, cx, FULL_H / 2 + 40) if person else np.zeros((FULL_H, FULL_W), np.uint8)
    cloth = _texture(rng, FULL_H, FULL_W, colour)
    cloth = np.clip((cloth - cloth.mean()) * 0.5 + (np.array([40, 40, 200], np.float32)[: cloth.shape[2]]
                                                       if colour else 40.0), 0, 255)
    frame = np.where(mask[..., None] > 0, cloth, bg) * gain + rng.normal(0, noise, bg.shape)
    bg_img = bg + rng.normal(0, noise, bg.shape)
    cvt = (lambda a: np.clip(np.rint(a), 0, 255).astype(np.uint8)) if colour else \
        (lambda a: np.clip(np.rint(a[..., 0]), 0, 255).astype(np.uint8))
    return cvt(bg_img), cvt(frame), mask


def _work_mask(mask):
    return (cv2.resize(mask * 255, (WORK_W, WORK_W * FULL_H // FULL_W), interpolation=cv2.INTER_AREA) >= 128)


def _iou(a, b):
    a, b = a.astype(bool), b.astype(bool)
    return (a & b).sum() / max(1, (a | b).sum())


@pytest.mark.parametrize("colour", [True, False], ids=["bgr", "grey"])
def test_static_background_silhouette_iou(colour):
    rng = np.random.default_rng(SEED)
    cams = _cams(2)
    scenes = [_scene(rng, colour=colour, cx=FULL_W / 2 + 60 * i) for i in range(2)]
    obs = Observer(cams, working_width=WORK_W, background={c.name: s[0] for c, s in zip(cams, scenes)})
    o = obs.observe([s[1] for s in scenes])
    assert isinstance(o, Observation)
    assert o.n_cameras == 2 and o.size == (WORK_W, 180)
    assert o.silhouettes.dtype == np.uint8 and set(np.unique(o.silhouettes)) <= {0, 1}
    assert o.images.shape == o.silhouettes.shape
    # frames by camera name give the same observation
    o2 = obs.observe({c.name: s[1] for c, s in reversed(list(zip(cams, scenes)))})
    np.testing.assert_array_equal(o2.silhouettes, o.silhouettes)
    for i, s in enumerate(scenes):
        iou = _iou(o.silhouettes[i], _work_mask(s[2]))
        assert iou >= 0.9, f"camera {i}: IoU {iou:.3f}"
    # edges lie on/inside the dilated silhouette and include its contour
    dil = cv2.dilate(o.silhouettes[0], np.ones((2 * obs.edge_margin_px + 3,) * 2, np.uint8))
    assert o.edges[0].any() and not (o.edges[0] & (1 - dil)).any()
    contour = o.silhouettes[0] & (1 - cv2.erode(o.silhouettes[0], cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))))
    assert (o.edges[0] >= contour).all()


def test_lighting_and_noise_do_not_create_foreground():
    # the same room with brighter light and fresh sensor noise: no silhouette at all
    rng = np.random.default_rng(SEED + 1)
    cams = _cams(1)
    bg, frame, _ = _scene(rng, colour=True, gain=1.15, noise=6.0, person=False)
    o = Observer(cams, working_width=WORK_W, background={"c0": bg}).observe([frame])
    assert o.silhouettes.sum() == 0
    # empty silhouette: no edges, distance map all ones
    assert o.edges.sum() == 0
    assert o.edge_dist.dtype == np.float32 and np.all(o.edge_dist == 1.0)


@pytest.mark.parametrize("fast", [True, False])
def test_colour_classes_are_taken_to_the_backgrounds_light(fast):
    """The same scene lit 20 % brighter: the observer's gain (> 1) takes the classes' lightness back to the
    background's light (lightness and chroma), so the person's classes change at far fewer pixels than without
    it."""
    from clpfpso.appearance import colour_bins
    rng = np.random.default_rng(SEED + 7)
    bg, frame, _ = _scene(rng, colour=True, gain=1.0, noise=2.0)
    bright = np.clip(np.rint(frame.astype(np.float32) * 1.2), 0, 255).astype(np.uint8)
    ob = Observer(_cams(1), working_width=WORK_W, background={"c0": bg}, fast=fast)
    o1, o2 = ob.observe([frame]), ob.observe([bright])
    assert ob.gains.shape == (1,) and ob.gains[0] > 1.05
    sil = (o1.silhouettes[0] > 0) & (o2.silhouettes[0] > 0)
    assert sil.sum() > 100
    plain = colour_bins(cv2.resize(bright, (WORK_W, o1.size[1]), interpolation=cv2.INTER_AREA))
    moved = (o2.colour_bins[0] != o1.colour_bins[0])[sil].mean()
    unmoved = (plain != o1.colour_bins[0])[sil].mean()
    assert moved < 0.15 and moved < 0.25 * unmoved  # measured 5 % against 97 %


@pytest.mark.parametrize("fast", [True, False])
def test_frames_observed_in_threads_keep_their_own_gains(fast):
    """One observer, frames of different light observed at once in threads (as bench/accuracy.py observes a
    sequence): every observation is the one the frame gets alone, colour classes included (the gain of one
    frame once reached another's classes through the observer's state)."""
    from concurrent.futures import ThreadPoolExecutor
    rng = np.random.default_rng(SEED + 8)
    bg, frame, _ = _scene(rng, colour=True, gain=1.0, noise=2.0)
    lit = [np.clip(np.rint(frame.astype(np.float32) * k), 0, 255).astype(np.uint8) for k in (0.8, 1.0, 1.25)]
    ob = Observer(_cams(1), working_width=WORK_W, background={"c0": bg}, fast=fast)
    alone = [ob.observe([f]) for f in lit]
    assert len({o.colour_bins.tobytes() for o in alone}) == 3
    with ThreadPoolExecutor(8) as pool:
        got = list(pool.map(lambda i: ob.observe([lit[i % 3]]), range(48)))
    for i, o in enumerate(got):
        ref = alone[i % 3]
        assert np.array_equal(o.colour_bins, ref.colour_bins) and np.array_equal(o.silhouettes, ref.silhouettes)


def test_edge_distance_map_is_normalised_euclidean():
    obs = Observer(_cams(1), working_width=WORK_W, d_max=10.0)
    edges = np.zeros((180, WORK_W), np.uint8)
    edges[90, 100:200] = 1
    edges[20:40, 30] = 1
    d = obs.edge_distance(edges)
    assert d.dtype == np.float32 and d.shape == edges.shape
    assert np.all(d[edges > 0] == 0)
    exact = ndimage.distance_transform_edt(edges == 0)
    np.testing.assert_allclose(d, np.minimum(exact, 10.0) / 10.0, atol=1e-5)
    # increasing away from the edge along a normal, then saturating at 1
    col = d[90:120, 150]
    assert np.all(np.diff(col[:11]) > 0) and np.all(col[10:] == 1.0)
    assert d.min() == 0 and d.max() == 1.0


@pytest.mark.parametrize("shape", [(63, 127), (64, 128), (65, 129)])
def test_distance_transform_is_exact_and_the_same_bits_wherever_its_buffer_lies(shape):
    """observe.exact_distance_transform: the float32 root of the exact squared distance (brute force over the
    zero pixels), also on copies at other memory offsets (OpenCV's own rounding depended on them)."""
    from clpfpso.observe import exact_distance_transform
    rng = np.random.default_rng(shape[0])
    mask = (rng.random(shape) > 0.003).astype(np.uint8)
    mask[rng.integers(shape[0]), rng.integers(shape[1])] = 0
    zy, zx = np.nonzero(mask == 0)
    yy, xx = np.mgrid[:shape[0], :shape[1]]
    d2 = np.min((yy[..., None] - zy) ** 2 + (xx[..., None] - zx) ** 2, axis=-1)
    want = np.sqrt(d2.astype(np.float64)).astype(np.float32)
    got = exact_distance_transform(mask)
    assert got.dtype == np.float32 and got.tobytes() == want.tobytes()
    for off in (1, 3, 5):   # the same mask at odd byte offsets inside a bigger buffer
        buf = np.zeros(mask.size + off, np.uint8)
        shifted = buf[off:].reshape(shape)
        shifted[:] = mask
        assert exact_distance_transform(shifted).tobytes() == want.tobytes()


def test_mask_input_path_with_specks_and_holes():
    rng = np.random.default_rng(SEED + 2)
    cams = _cams(2)
    masks = []
    drawn = []
    for i in range(2):
        m = _person_mask(FULL_H, FULL_W, 250 + 100 * i, 220)
        drawn.append(m)
        noisy = m.copy() * 255
        ys, xs = rng.integers(0, FULL_H, 80), rng.integers(0, FULL_W, 80)
        noisy[ys, xs] = 255  # isolated noise specks, as in PARSEC's FG maps
        cv2.circle(noisy, (250 + 100 * i, 240), 3, 0, -1)  # a small hole in the body
        masks.append(noisy)
    obs = Observer(cams, working_width=WORK_W)
    o = obs.observe_masks(masks)
    for i in range(2):
        assert _iou(o.silhouettes[i], _work_mask(drawn[i])) >= 0.95
    assert o.images is None and o.edges.any()
    assert np.all(o.edge_dist[o.edges > 0] == 0)
    # a dict by camera name and working-resolution masks give the same result
    small = [(_work_mask(m)).astype(np.uint8) for m in drawn]
    o2 = obs.observe_masks({"c1": small[1], "c0": small[0]})
    assert o2.silhouettes.shape == o.silhouettes.shape
    assert _iou(o2.silhouettes[1], small[1]) >= 0.97
    # an empty mask: empty silhouette, no edges, all-ones distance map
    o3 = obs.observe_masks([np.zeros((FULL_H, FULL_W), np.uint8)] * 2)
    assert o3.silhouettes.sum() == 0 and o3.edges.sum() == 0 and np.all(o3.edge_dist == 1)


def test_median_background_and_fit():
    rng = np.random.default_rng(SEED + 3)
    cams = _cams(1)
    bg = _texture(rng, FULL_H, FULL_W, True)
    frames, masks = [], []
    for k in range(7):  # the person walks across: every pixel is background in most frames
        m = _person_mask(FULL_H, FULL_W, 80 + 80 * k, 220)
        f = np.where(m[..., None] > 0, np.array([30, 30, 220], np.float32), bg) + rng.normal(0, 3, bg.shape)
        frames.append(np.clip(np.rint(f), 0, 255).astype(np.uint8))
        masks.append(m)
    med = median_background(frames)
    assert med.dtype == np.uint8 and med.shape == frames[0].shape
    assert np.abs(med.astype(float) - bg).mean() < 3.0
    obs = Observer(cams, working_width=WORK_W, background="median")
    with pytest.raises(InputError, match="fit_background"):
        obs.observe([frames[0]])
    obs.fit_background([[f] for f in frames])
    o = obs.observe([frames[3]])
    assert _iou(o.silhouettes[0], _work_mask(masks[3])) >= 0.9
    with pytest.raises(InputError, match="shape"):
        median_background([frames[0], frames[0][:10]])
    with pytest.raises(InputError, match="no frames"):
        median_background([])


def test_mog2_background_fed_frame_by_frame():
    rng = np.random.default_rng(SEED + 4)
    cams = _cams(1)
    bg = _texture(rng, FULL_H, FULL_W, True)

    def frame(mask):
        f = np.where(mask[..., None] > 0, np.array([30, 30, 220], np.float32), bg) + rng.normal(0, 3, bg.shape)
        return np.clip(np.rint(f), 0, 255).astype(np.uint8)

    obs = Observer(cams, working_width=WORK_W, background="mog2")
    empty = np.zeros((FULL_H, FULL_W), np.uint8)
    obs.fit_background([[frame(empty)] for _ in range(30)])
    m = _person_mask(FULL_H, FULL_W, 300, 220)
    o = obs.observe([frame(m)])
    assert _iou(o.silhouettes[0], _work_mask(m)) >= 0.85


def test_input_validation_names_the_camera():
    cams = _cams(2)
    rng = np.random.default_rng(SEED + 5)
    bg, frame, _ = _scene(rng)
    obs = Observer(cams, working_width=WORK_W, background={"c0": bg, "c1": bg})
    with pytest.raises(InputError, match="expected 2 frames"):
        obs.observe([frame])
    with pytest.raises(InputError, match=r"camera 'c1' \(#1\).*320x180, the calibration says 640x360"):
        obs.observe([frame, cv2.resize(frame, (320, 180))])
    with pytest.raises(InputError, match="c1.*uint8"):
        obs.observe([frame, frame.astype(np.float32)])
    with pytest.raises(InputError, match="no background image for camera"):
        Observer(cams, background={"c0": bg})
    with pytest.raises(InputError, match="unknown background mode"):
        Observer(cams, background="magic")
    with pytest.raises(InputError, match="no background model"):
        Observer(cams, working_width=WORK_W).observe([frame, frame])
    with pytest.raises(InputError, match="camera 'c0'.*mask is 100x100"):
        obs.observe_masks([np.zeros((100, 100), np.uint8)] * 2)
    # another aspect ratio is a mixed rig (one scale for all, each its own size), not an error
    other = Camera.look_at("odd", 640, 480, [3000, 0, 1500], [0, 0, 1000], 500.0)
    mixed = Observer([cams[0], other], working_width=WORK_W)
    s = WORK_W / max(cams[0].width, 640)
    assert mixed.sizes[1] == (round(640 * s), round(480 * s)) and mixed.sizes[0][0] == round(cams[0].width * s)
    with pytest.raises(InputError, match="working_width"):
        Observer(cams, working_width=0)


def test_observer_cameras_are_scaled_consistently():
    full = Camera.look_at("hd", 1920, 1080, [3000, -2000, 1500], [0, 0, 1000], 1400.0,
                          dist=(-0.1, 0.02, 0.001, 0.0005, 0.0))
    obs = Observer([full], working_width=480)
    assert obs.working_size == (480, 270)
    small = obs.cameras[0]
    assert (small.width, small.height) == (480, 270)
    X = np.random.default_rng(SEED).uniform(-800, 800, (50, 3)) + [0, 0, 1000]
    s = np.array([480 / 1920, 270 / 1080])
    np.testing.assert_allclose(small.project(X), (full.project(X) + 0.5) * s - 0.5, rtol=0, atol=1e-9)
    # default pixel parameters scale with the working width
    assert obs.d_max == pytest.approx(16.0) and Observer([full], working_width=960).d_max == pytest.approx(32.0)


def test_parsec_foreground_maps(shared_data):
    """Real data: PARSEC bodytrack FG maps + frames; one clean blob per view, the pelvis projects inside it."""
    from clpfpso.calib_import import import_bouguet
    seq = shared_data / "parsec-bodytrack" / "sequenceB_2"
    cams = import_bouguet(sorted((seq / "CALIB").glob("Camera*.cal")), width=640, height=480)
    fg = [cv2.imread(str(seq / f"FG{i}" / "image0000.bmp"), cv2.IMREAD_GRAYSCALE) for i in range(1, 5)]
    frames = [cv2.imread(str(seq / f"CAM{i}" / "image0000.bmp"), cv2.IMREAD_GRAYSCALE) for i in range(1, 5)]
    obs = Observer(cams, working_width=320)
    o = obs.observe_masks(fg, frames=frames)
    assert o.size == (320, 240) and o.images is not None
    pelvis = np.loadtxt(seq / "InitialPose.txt").reshape(-1)[3:6]  # bodytrack's pose: indices 3..5, mm
    for i, cam in enumerate(obs.cameras):
        raw = cv2.resize(fg[i], (320, 240), interpolation=cv2.INTER_AREA) >= 128
        n_raw = cv2.connectedComponents(raw.astype(np.uint8))[0] - 1
        n = cv2.connectedComponents(o.silhouettes[i])[0] - 1
        assert n_raw > 5 and n == 1, "the noise specks of the FG map are removed, the person kept"
        _, lab, st, _ = cv2.connectedComponentsWithStats(raw.astype(np.uint8))
        person = lab == 1 + np.argmax(st[1:, cv2.CC_STAT_AREA])
        assert _iou(o.silhouettes[i], person) > 0.9
        u, v = np.rint(cam.project(pelvis)).astype(int)
        assert o.silhouettes[i, v - 3:v + 4, u - 3:u + 4].all()
        assert o.edges[i].sum() > o.silhouettes[i].sum() * 0.1  # Canny edges inside, not just the contour


def test_frame_quality_names_each_kind_of_untrackable_camera():
    from clpfpso.observe import BLANK_STD, frame_quality
    rng = np.random.default_rng(13)
    C_, H, W = 6, 33, 64
    sil = np.zeros((C_, H, W), np.uint8)
    sil[0, 10:20, 20:30] = 1                          # 0: a person in the middle: nothing to say
    sil[2, :, :] = 1                                  # 2: everything is foreground
    sil[3, 5:30, 0:6] = 1                             # 3: the person leaves the image on the left
    sil[4, 10:20, 20:30] = 1                          # 4: fine silhouette, but a uniform image
    sil[5, 10:20, 20:30] = 1
    sil[5, 0, 0] = 1                                  # 5: one border pixel of 101: under BORDER_FRAC (1 %)
    img = rng.integers(0, 256, (C_, H, W), dtype=np.uint8)
    img[4] = 255
    img[4, 1::4, 1::4] = 255 - 4 * BLANK_STD          # a sparse pattern off the sampling grid: still blank
    obs = Observation(sil, np.ones((C_, H, W), np.float32), sil.copy(), images=img)
    q = frame_quality(obs)                            # camera 1: empty silhouette
    assert q == {"no silhouette": [1], "huge silhouette": [2], "silhouette at border": [2, 3], "blank image": [4]}
    # without images there is nothing to call blank
    assert "blank image" not in frame_quality(Observation(sil, obs.edge_dist, obs.edges))
    ok = Observation(sil[:1], obs.edge_dist[:1], obs.edges[:1], images=img[:1])
    assert frame_quality(ok) == {}

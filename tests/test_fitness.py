"""Device fitness (fitness_project.cl + raster.cl + clpfpso.fitness) vs the numpy oracle and cv2."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from clpfpso import reference as ref
from clpfpso.body import LOWER, UPPER, BodyModel
from clpfpso.camera import Camera
from clpfpso.errors import InputError
from clpfpso.fitness import (HDR_FLOATS, REC_FLOATS, TRAP_FLOATS, FitnessEvaluator, pack_columns,
                             unpack_columns)
from tolerances import (FITNESS_COLOUR_NEUTRAL_ATOL, FITNESS_CV2_MIN_IOU, FITNESS_CV2_SUPERSAMPLE,
                        FITNESS_MASK_MISMATCH_PX,
                        FITNESS_PIPELINE_ATOL, FITNESS_RANK_MISMATCH_PX, FITNESS_SAME_MASK_ATOL,
                        FITNESS_UV_ATOL_PX)

SEED = 20240611
BODY = BodyModel()


class Obs:
    """The two maps the evaluator reads (clpfpso.observe.Observation has more)."""

    def __init__(self, silhouettes, edge_dist):
        self.silhouettes, self.edge_dist = silhouettes, edge_dist


def cameras(W, H, n=3, radius=3500.0):
    """Cameras around the subject: plain, radially distorted, and a Tsai camera (when n >= 3)."""
    out = []
    dists = [(0, 0, 0, 0, 0), (-0.12, 0.02, 0.001, -0.001, 0.0)]
    for i in range(n):
        a = 0.3 + 2.0 * np.pi * i / n
        eye = (radius * np.cos(a), radius * np.sin(a), 1400.0)
        c = Camera.look_at(f"c{i}", W, H, eye=eye, target=(0, 0, 900), focal_px=0.8 * W, dist=dists[i % 2])
        if i == 2:  # same pose, Tsai model: f = 8 mm, pitch so that f/dx = 0.8 W px, mild kappa1
            px = 8.0 / (0.8 * W)
            c = Camera.tsai(f"c{i}", W, H, 8.0, 2e-4, (W - 1) / 2, (H - 1) / 2, 1.0, px, px, c.R, c.t)
        out.append(c)
    return out


def poses(rng, n, spread=200.0):
    """Random valid poses near the origin (angles within the limits, moderate range)."""
    x = np.tile(BODY.neutral_state((0.0, 0.0)), (n, 1))
    x[:, 6:] = rng.uniform(np.maximum(LOWER[6:], -1.2), np.minimum(UPPER[6:], 1.5), (n, 20))
    x[:, 3] = rng.uniform(-np.pi, np.pi, n)
    x[:, 4:6] = rng.uniform(-0.2, 0.2, (n, 2))
    x[:, :3] += rng.normal(0.0, spread, (n, 3))
    return x


def observation(cams, W, H, rng, empty=()):
    """Silhouettes = oracle masks of one pose plus a blob; edge_dist random in [0, 1] (catches any mix-up of
    pixel indices); cameras in `empty` get an empty silhouette."""
    C = len(cams)
    r = ref.fitness_reference(BODY, cams, poses(rng, 1), np.zeros((C, H, W), np.uint8),
                              np.zeros((C, H, W), np.float32))
    sil = r["masks"][0].astype(np.uint8)
    for c in range(C):
        cv2.circle(sil[c], (int(rng.integers(0, W)), int(rng.integers(0, H))), max(2, W // 16), 1, -1)
    for c in empty:
        sil[c] = 0
    edt = rng.random((C, H, W)).astype(np.float32)
    edt[:, ::7] = 0.0  # exact zeros and ones occur in real maps
    edt[:, 3::11] = 1.0
    return Obs(sil, edt)


def drawable_corners(rec_pc):
    """(k, 4, 2) corners of the drawable trapezoids of one record."""
    nv = int(rec_pc[0])
    t = rec_pc[HDR_FLOATS:HDR_FLOATS + nv * TRAP_FLOATS].reshape(nv, TRAP_FLOATS)
    return t[:, :8].reshape(nv, 4, 2).astype(np.float64)


def oracle_on_records(rec, obs, W, H, w1=1.0, w2=1.0, balance=0.5):
    """Oracle masks and f_cam from the kernel's own corners (isolates the raster stage)."""
    n, C = rec.shape[:2]
    masks = np.zeros((n, C, H, W), bool)
    for p in range(n):
        for c in range(C):
            masks[p, c] = ref.fitness_rasterize(drawable_corners(rec[p, c]), W, H)
    t = ref.fitness_terms(masks, obs.silhouettes, obs.edge_dist)
    S = (obs.silhouettes != 0).reshape(C, -1).sum(1)
    fcam = ref.fitness_from_terms(t["area"], t["overlap"], t["outline"], t["edge"], S[None], w1, w2, balance)
    return masks, t, fcam


# ---------------------------------------------------------------------------------------------------------
def test_pack_columns_layout_and_roundtrip():
    rng = np.random.default_rng(SEED)
    for H in (1, 31, 32, 33, 65):
        m = (rng.random((2, H, 7)) < 0.4).astype(np.uint8)
        w = pack_columns(m)
        assert w.shape == (2, (H + 31) // 32, 7) and w.dtype == np.uint32
        np.testing.assert_array_equal(unpack_columns(w, H), m)
        c, y, x = 1, H - 1, 3
        m2 = np.zeros_like(m)
        m2[c, y, x] = 1
        w2 = pack_columns(m2)
        assert w2[c, y // 32, x] == np.uint32(1 << (y % 32)) and int(w2.sum()) == 1 << (y % 32)


@pytest.mark.parametrize("per_camera", [False, True])
def test_projection_records_match_oracle(dev, per_camera):
    W, H = 160, 90
    rng = np.random.default_rng(SEED + 1)
    cams = cameras(W, H)
    st = poses(rng, 9)
    ev = FitnessEvaluator(dev, BODY, cams, (W, H), project_per_camera=per_camera)
    rec = ev.records(st)
    assert rec.shape == (9, 3, REC_FLOATS) and np.all(np.isfinite(rec))
    tz = ref.fitness_trapezoids(BODY, cams, st, W, H)
    checked = 0
    for p in range(9):
        for c in range(3):
            r = rec[p, c]
            draw = tz["drawable"][p, c]
            nv = int(r[0])
            assert nv == draw.sum()
            assert int(r[3]) == int((~tz["ok"][p, c]).sum())
            t = r[HDR_FLOATS:].reshape(12, TRAP_FLOATS)
            segs = t[:, 11].astype(int)
            assert sorted(segs) == list(range(12))  # the 11 cones and the (here empty) skirt panel
            # drawable first, sorted front to back (depth non-decreasing), then the rest in segment order
            assert set(segs[:nv]) == set(np.nonzero(draw)[0])
            assert np.all(np.diff(t[:nv, 10]) >= 0)
            assert list(segs[nv:]) == sorted(segs[nv:])
            for k in range(nv):
                s = segs[k]
                np.testing.assert_allclose(t[k, :8].reshape(4, 2), tz["corners"][p, c, s], rtol=0,
                                           atol=FITNESS_UV_ATOL_PX)
                np.testing.assert_allclose(t[k, 10], tz["depth"][p, c, s], rtol=1e-5)
                # column ranges agree unless a corner lies within the tolerance of a pixel centre column
                u = tz["corners"][p, c, s, :, 0]
                if np.min(np.abs(u - np.round(u))) > FITNESS_UV_ATOL_PX:
                    assert (t[k, 8], t[k, 9]) == (tz["x0"][p, c, s], tz["x1"][p, c, s])
                    checked += 1
            if nv:
                assert r[1] == t[:nv, 8].min() and r[2] == t[:nv, 9].max()
                assert 0 <= r[4] <= r[5] <= H - 1
            else:
                assert (r[1], r[2]) == (0, -1)
    assert checked > 100


def test_raster_masks_match_cv2_fill(dev):
    """Kernel masks vs an independent rasterisation of the same projected trapezoids with cv2.fillConvexPoly.

    cv2 puts pixel centres at integers like clpfpso but its fill is inclusive (it also draws the edges), so it
    is run on a grid FITNESS_CV2_SUPERSAMPLE (odd) times finer and read at the pixel centres."""
    W, H = 160, 90
    k = FITNESS_CV2_SUPERSAMPLE
    rng = np.random.default_rng(SEED + 2)
    cams = cameras(W, H)
    ev = FitnessEvaluator(dev, BODY, cams, (W, H), work_group_size=16)
    ev.set_observation(observation(cams, W, H, rng))
    st = poses(rng, 6)
    masks = ev.render(st)
    rec = ev.records(st)
    for p in range(6):
        for c in range(3):
            want = np.zeros((H, W), np.uint8)
            for q in drawable_corners(rec[p, c]):
                x0, x1 = max(int(np.floor(q[:, 0].min())), 0), min(int(np.ceil(q[:, 0].max())) + 1, W)
                y0, y1 = max(int(np.floor(q[:, 1].min())), 0), min(int(np.ceil(q[:, 1].max())) + 1, H)
                big = np.zeros(((y1 - y0) * k, (x1 - x0) * k), np.uint8)
                # fine pixel j has its centre at coarse coordinate (j - (k - 1) / 2) / k
                pts = np.round(((q - [x0, y0]) * k + (k - 1) / 2) * 256).astype(np.int32)
                cv2.fillConvexPoly(big, pts, 1, lineType=cv2.LINE_8, shift=8)
                want[y0:y1, x0:x1] |= big[k // 2::k, k // 2::k]
            got = masks[p, c]
            union = np.count_nonzero(got | want)
            assert union > 50, "the test pose must be visible"
            iou = np.count_nonzero(got & want) / union
            assert iou >= FITNESS_CV2_MIN_IOU, (p, c, iou)


def test_raster_and_terms_match_oracle_on_kernel_trapezoids(dev):
    W, H = 160, 90
    rng = np.random.default_rng(SEED + 3)
    cams = cameras(W, H)
    obs = observation(cams, W, H, rng)
    ev = FitnessEvaluator(dev, BODY, cams, (W, H), work_group_size=32, w1=1.5, w2=0.7)
    ev.set_observation(obs)
    st = poses(rng, 8)
    rec = ev.records(st)
    masks, terms, fcam = oracle_on_records(rec, obs, W, H, 1.5, 0.7)
    got = ev.terms(st)
    gm = ev.render(st)
    go = ev.render(st, outline=True)
    np.testing.assert_array_equal(got["area"], gm.sum((2, 3)))
    for p in range(8):
        for c in range(3):
            bad = np.count_nonzero(gm[p, c] != masks[p, c])
            assert bad <= FITNESS_MASK_MISMATCH_PX, (p, c, bad)
            if bad == 0:
                np.testing.assert_array_equal(go[p, c], ref.fitness_outline(masks[p, c]))
                for key in ("area", "overlap", "outline"):
                    assert got[key][p, c] == terms[key][p, c], key
                np.testing.assert_allclose(got["edge"][p, c], terms["edge"][p, c], rtol=2e-6, atol=1e-4)
                np.testing.assert_allclose(got["fcam"][p, c], fcam[p, c], atol=FITNESS_SAME_MASK_ATOL)
    assert np.all((got["fcam"] >= 0) & (got["fcam"] <= 1))
    # the cheap path (no debug outputs) gives the same per-camera fitness
    np.testing.assert_array_equal(ev.evaluate_per_camera(st), got["fcam"])


def test_fitness_matches_full_numpy_oracle(dev):
    W, H = 160, 90
    rng = np.random.default_rng(SEED + 4)
    cams = cameras(W, H)
    obs = observation(cams, W, H, rng)
    ev = FitnessEvaluator(dev, BODY, cams, (W, H))
    ev.set_observation(obs)
    st = poses(rng, 8)
    r = ref.fitness_reference(BODY, cams, st, obs.silhouettes, obs.edge_dist)
    fcam = ev.evaluate_per_camera(st)
    fit = ev.evaluate(st)
    masks = ev.render(st)
    mism = np.count_nonzero(masks != r["masks"], axis=(2, 3))
    assert mism.max() <= FITNESS_MASK_MISMATCH_PX
    same = mism == 0
    np.testing.assert_allclose(fcam[same], r["fcam"][same], atol=FITNESS_SAME_MASK_ATOL)
    np.testing.assert_allclose(fcam, r["fcam"], atol=FITNESS_PIPELINE_ATOL)
    np.testing.assert_allclose(fit, fcam.mean(1), rtol=1e-6, atol=1e-7)
    assert fit.dtype == np.float32 and fit.shape == (8,)
    # the fitness ranks: the silhouette's own pose is far better than random ones
    assert r["fcam"].std() > 0.01


# (W, H, variants (work-group size, vector_spans, project_per_camera)); two variants per size keep the number
# of program builds (the slow part on a cold PoCL cache) down while every variant meets several sizes
WG_CASES = [(63, 48, ((3, False, True), (64, True, True))),
            (64, 32, ((5, True, False), (16, False, False))),
            (65, 33, ((3, False, True), (16, True, False)))]


@pytest.mark.parametrize("W,H,variants", WG_CASES)
def test_work_group_sizes_and_widths(dev, W, H, variants):
    """Identical masks and terms for work-group sizes that do and do not divide the width, a box wider than
    the group (loop over chunks), both span code paths and both projection kernels; widths 2^k - 1, 2^k,
    2^k + 1 and heights that are and are not whole words."""
    rng = np.random.default_rng(SEED + 5 + W)
    cams = cameras(W, H, n=2, radius=2200.0 * max(1.0, 48.0 / H))  # close: the model spans most of the width
    obs = observation(cams, W, H, rng)
    st = poses(rng, 4, spread=150.0)
    results = []
    for wg, vec, ppc in variants:
        ev = FitnessEvaluator(dev, BODY, cams, (W, H), work_group_size=wg, vector_spans=vec,
                              project_per_camera=ppc)
        ev.set_observation(obs)
        t = ev.terms(st)
        results.append((wg, ev.render(st), t, ev.evaluate(st)))
    _, m0, t0, f0 = results[0]
    assert m0.any()
    for wg, m, t, f in results[1:]:
        np.testing.assert_array_equal(m, m0, err_msg=f"wg {wg}")
        for key in ("area", "overlap", "outline"):
            np.testing.assert_array_equal(t[key], t0[key], err_msg=f"wg {wg} {key}")
        np.testing.assert_allclose(t["edge"], t0["edge"], rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(f, f0, atol=FITNESS_SAME_MASK_ATOL)
    rec = FitnessEvaluator(dev, BODY, cams, (W, H)).records(st)
    masks, terms, fcam = oracle_on_records(rec, obs, W, H)
    assert np.count_nonzero(m0 != masks, axis=(2, 3)).max() <= FITNESS_MASK_MISMATCH_PX
    assert (rec[:, :, 2] - rec[:, :, 1] + 1).max() > 16 - 2, "a box wider than the small groups (chunk loop)"


@pytest.mark.parametrize("W,H,wg,contours", [(63, 31, 3, "outer"), (64, 32, 32, "exposed"), (65, 33, 5, "outer"),
                                             (33, 64, 16, "exposed"), (31, 65, 4, "outer")])
def test_serial_raster_gives_the_group_bits(dev, W, H, wg, contours):
    """The serial raster (raster.cl FIT_SERIAL: one work-item walks a record's columns) gives the work-group
    raster's masks, outlines, terms and fitness bit for bit for the same FIT_WG: boxes wider than the group
    (its chunk loop), models cut by the image border, widths and heights around powers of two."""
    rng = np.random.default_rng(SEED + 70 + W + wg)
    cams = cameras(W, H, n=2, radius=2200.0 * max(1.0, 48.0 / H))
    obs = observation(cams, W, H, rng)
    st = poses(rng, 7, spread=250.0)
    st[:3, 1] += np.array([-1.0, 1.0, -1.0]) * 2000.0  # three models cut by the image's left or right border
    got = {}
    for serial in (False, True):
        ev = FitnessEvaluator(dev, BODY, cams, (W, H), work_group_size=wg, vector_spans=True, contours=contours,
                              serial=serial)
        assert ev.serial is serial
        ev.set_observation(obs)
        got[serial] = ev._debug(st), ev.evaluate(st)
    (dg, fg), (ds, fs) = got[False], got[True]
    assert dg["masks"].any() and dg["outlines"].any()
    for key in ("masks", "outlines", "terms", "fcam"):
        assert ds[key].tobytes() == dg[key].tobytes(), key
    assert fs.tobytes() == fg.tobytes()
    rec = ev.records(st)
    if wg <= 16:
        assert (rec[:, :, 2] - rec[:, :, 1] + 1).max() > wg - 2, "a box wider than the group (chunk loop)"
    assert (rec[:, :, 1] == 0).any() or (rec[:, :, 2] == W - 1).any(), "a model at the image border"


@pytest.mark.parametrize("vec", [True, False])
def test_the_probe_s_constant_trip_rewrite_still_applies(dev, vec):
    """bench/pocl_probe.py --rewrite constant-trip (run on the GPU machine's PoCL 5.0 by bench/gpu_session.sh)
    edits raster.cl by exact snippets: they still match it, and the rewritten work-group raster gives the
    same fitness bits."""
    import sys
    from pathlib import Path
    from clpfpso.device import load_source, open_device
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    import pocl_probe
    alt = open_device(dev.info.spec)
    alt.source_overrides["raster.cl"] = pocl_probe.constant_trip_raster(load_source("raster.cl"))
    W, H = 64, 48
    rng = np.random.default_rng(SEED + 90)
    cams = cameras(W, H, n=2, radius=2200.0)
    obs = observation(cams, W, H, rng)
    st = poses(rng, 9, spread=250.0)
    got = []
    for d in (dev, alt):
        ev = FitnessEvaluator(d, BODY, cams, (W, H), work_group_size=8, vector_spans=vec, serial=False)
        ev.set_observation(obs)
        got.append(ev.evaluate_per_camera(st))
    assert got[0].tobytes() == got[1].tobytes()


def test_serial_raster_needs_its_path(dev):
    cams = cameras(32, 24, n=1)
    with pytest.raises(InputError, match="serial"):
        FitnessEvaluator(dev, BODY, cams, (32, 24), vector_spans=False, serial=True)
    with pytest.raises(InputError, match="serial"):
        FitnessEvaluator(dev, BODY, cams, (32, 24), contours="internal", serial=True)
    assert FitnessEvaluator(dev, BODY, cams, (32, 24), contours="internal").serial is False
    assert FitnessEvaluator(dev, BODY, cams, (32, 24)).serial is (not dev.is_gpu)


def test_partly_outside_behind_and_nonfinite(dev):
    W, H = 64, 48
    rng = np.random.default_rng(SEED + 6)
    cams = cameras(W, H, n=2)
    # a third camera inside the scene, between the body's legs: some cones are behind it, some in front
    cams.append(Camera.look_at("inside", W, H, eye=(0.0, 0.0, 600.0), target=(3000.0, 0.0, 600.0),
                               focal_px=40.0))
    obs = observation(cams, W, H, rng)
    ev = FitnessEvaluator(dev, BODY, cams, (W, H), work_group_size=8)
    ev.set_observation(obs)
    st = poses(rng, 6, spread=100.0)
    st[0, :2] = (1200.0, 0.0)      # far to one side: partly outside some images
    st[1, :3] = (0.0, 0.0, 5000.0)  # far above: outside (or barely in) the images
    st[2, :2] = (-4000.0, -4000.0)  # behind camera 0's image plane / far off
    st[3, 0] = np.nan               # a non-finite state: nothing is drawn
    st[4, 5] = np.inf
    fcam = ev.evaluate_per_camera(st)
    fit = ev.evaluate(st)
    assert np.all(np.isfinite(fcam)) and np.all(np.isfinite(fit))
    assert np.all((fcam >= 0) & (fcam <= 1))
    np.testing.assert_array_equal(fcam[3:5], 1.0)
    rec = ev.records(st)
    assert np.all(np.isfinite(rec))
    assert rec[:, 2, 3].max() > 0, "some cones must be dropped for the camera inside the scene"
    assert rec[:, 2, 0].max() > 0, "and some drawn"
    r = ref.fitness_reference(BODY, cams, st, obs.silhouettes, obs.edge_dist)
    masks = ev.render(st)
    mism = np.count_nonzero(masks != r["masks"], axis=(2, 3))
    assert mism.max() <= FITNESS_MASK_MISMATCH_PX
    np.testing.assert_allclose(fcam[mism == 0], r["fcam"][mism == 0], atol=FITNESS_SAME_MASK_ATOL)
    # an empty model is the worst score
    empty = r["terms"]["area"] == 0
    assert empty.any()
    np.testing.assert_array_equal(fcam[empty], 1.0)


def test_empty_silhouette_camera(dev):
    W, H = 64, 48
    rng = np.random.default_rng(SEED + 7)
    cams = cameras(W, H)
    obs = observation(cams, W, H, rng, empty=(1,))
    ev = FitnessEvaluator(dev, BODY, cams, (W, H))
    ev.set_observation(obs)
    assert ev.silhouette_area[1] == 0 and ev.silhouette_area[0] > 0
    st = poses(rng, 5)
    fcam = ev.evaluate_per_camera(st)
    np.testing.assert_array_equal(fcam[:, 1], 1.0)  # documented: f1 = 0 -> f_cam = 1 for every pose
    r = ref.fitness_reference(BODY, cams, st, obs.silhouettes, obs.edge_dist)
    np.testing.assert_array_equal(r["fcam"][:, 1], 1.0)
    np.testing.assert_allclose(fcam, r["fcam"], atol=FITNESS_PIPELINE_ATOL)
    assert np.all(np.isfinite(ev.evaluate(st)))
    # all silhouettes empty: still finite, every camera 1
    ev.set_observation(Obs(np.zeros_like(obs.silhouettes), np.ones_like(obs.edge_dist)))
    np.testing.assert_array_equal(ev.evaluate(st), 1.0)


@pytest.mark.parametrize("w1,w2,balance", [(0.0, 1.0, 0.5), (1.0, 0.0, 0.5), (2.0, 0.5, 0.5), (1.0, 0.5, 0.8),
                                            (1.0, 1.0, 0.0), (1.0, 1.0, 1.0)])
def test_weights(dev, w1, w2, balance):
    W, H = 64, 48
    rng = np.random.default_rng(SEED + 8)
    cams = cameras(W, H, n=2)
    obs = observation(cams, W, H, rng)
    ev = FitnessEvaluator(dev, BODY, cams, (W, H), w1=w1, w2=w2, balance=balance)
    ev.set_observation(obs)
    st = poses(rng, 4)
    rec = ev.records(st)
    masks, terms, fcam = oracle_on_records(rec, obs, W, H, w1, w2, balance)
    got = ev.evaluate_per_camera(st)
    same = np.count_nonzero(ev.render(st) != masks, axis=(2, 3)) == 0
    np.testing.assert_allclose(got[same], fcam[same], atol=FITNESS_SAME_MASK_ATOL)


def test_balance_weighs_the_two_overlap_directions():
    """f1 = b |M&S|/|M| + (1 - b) |M&S|/|S|: a model inside a larger silhouette (precision 1, recall 1/2)
    scores better as b grows; b = 0.5 is the paper's symmetric mean."""
    f = [float(ref.fitness_from_terms(100, 100, 40, 0.0, 200, 1.0, 0.0, b)) for b in (0.0, 0.5, 0.8, 1.0)]
    np.testing.assert_allclose(f, [0.5, 0.25, 0.1, 0.0], atol=1e-12)


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan"), "x"])
def test_balance_outside_0_1_is_an_error(dev, bad):
    from clpfpso.errors import InputError
    with pytest.raises(InputError, match="balance"):
        FitnessEvaluator(dev, BODY, cameras(32, 24, n=1), (32, 24), balance=bad)


def test_device_api_and_chunking(dev):
    W, H = 64, 48
    rng = np.random.default_rng(SEED + 9)
    cams = cameras(W, H)
    obs = observation(cams, W, H, rng)
    st = poses(rng, 12).astype(np.float32)
    big = FitnessEvaluator(dev, BODY, cams, (W, H), max_particles=16)
    big.set_observation(obs)
    small = FitnessEvaluator(dev, BODY, cams, (W, H), max_particles=5)  # host calls go in chunks of 5
    small.set_observation(obs)
    want = big.evaluate(st)
    np.testing.assert_array_equal(small.evaluate(st), want)
    np.testing.assert_array_equal(small.evaluate_per_camera(st), big.evaluate_per_camera(st))
    # enqueue on user buffers, twice with different buffers (arguments re-bound), no host sync in between
    d_st = dev.to_device(st)
    outs = [dev.empty(12 * 4), dev.empty(12 * 4)]
    e1 = big.enqueue(d_st, 12, outs[0])
    e2 = big.enqueue(d_st, 7, outs[1], wait_for=[e1])
    np.testing.assert_array_equal(dev.from_device(outs[0], 12, np.float32, wait_for=[e2]), want)
    np.testing.assert_array_equal(dev.from_device(outs[1], 7, np.float32), want[:7])
    d_pc = dev.empty(12 * 3 * 4)
    e = big.enqueue_per_camera(d_st, 12, d_pc)
    pc = dev.from_device(d_pc, (12, 3), np.float32, wait_for=[e])
    np.testing.assert_array_equal(pc, big.evaluate_per_camera(st))
    # the fused path: records written elsewhere (here: records()) -> raster -> combine
    d_rec = dev.to_device(big.records(st))
    d_pc2, d_f = dev.empty(12 * 3 * 4), dev.empty(12 * 4)
    e = big.enqueue_raster(d_rec, 12, d_pc2)
    e = big.enqueue_combine(d_pc2, 12, d_f, wait_for=[e])
    np.testing.assert_array_equal(dev.from_device(d_pc2, (12, 3), np.float32, wait_for=[e]), pc)
    np.testing.assert_array_equal(dev.from_device(d_f, 12, np.float32), want)
    # n = 0 is a no-op event; too many is an error
    big.enqueue(d_st, 0, outs[0]).wait()
    with pytest.raises(InputError, match="max_particles"):
        big.enqueue(d_st, 17, outs[0])
    assert small.evaluate(np.zeros((0, 26))).shape == (0,)


def test_camera_subsets_sum_to_the_whole(dev):
    """Cameras spread over evaluators (devices): partial sums with mean_over add up to the full fitness."""
    W, H = 64, 48
    rng = np.random.default_rng(SEED + 10)
    cams = cameras(W, H)
    obs = observation(cams, W, H, rng)
    st = poses(rng, 6)
    full = FitnessEvaluator(dev, BODY, cams, (W, H))
    full.set_observation(obs)
    a = FitnessEvaluator(dev, BODY, cams[:1], (W, H), mean_over=3, camera_index=[0])
    b = FitnessEvaluator(dev, BODY, cams[1:], (W, H), mean_over=3, camera_index=[1, 2])
    a.set_observation(obs)
    b.set_observation(obs)
    np.testing.assert_allclose(a.evaluate(st) + b.evaluate(st), full.evaluate(st), rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(b.evaluate_per_camera(st), full.evaluate_per_camera(st)[:, 1:])


@pytest.mark.parametrize("sizes", [[(64, 48), (47, 63)], [(33, 31), (64, 48), (64, 36)],
                                   [(31 + 4 * i, 65 - 3 * i) for i in range(8)], [(41, 33)]])
def test_mixed_rig_matches_the_oracle(dev, sizes):
    """A rig of cameras of different sizes and aspect ratios (1, 2, 3 and 8 cameras) on one canvas: the
    kernel against the numpy oracle, and each camera scores as it does alone on a canvas of its own size
    (padding never counts: no model past a camera's image, no outline at its border)."""
    rng = np.random.default_rng(SEED + 21 + len(sizes))
    cams = [Camera.look_at(f"m{i}", w, h, eye=(3500 * np.cos(0.4 + 6.28 * i / len(sizes)),
                                               3500 * np.sin(0.4 + 6.28 * i / len(sizes)), 1400.0),
                           target=(0, 0, 900), focal_px=0.8 * max(w, h)) for i, (w, h) in enumerate(sizes)]
    W, H = max(w for w, _ in sizes), max(h for _, h in sizes)
    obs = observation(cams, W, H, rng)
    for c, (w, h) in enumerate(sizes):  # what an Observer gives: nothing past a camera's own image
        obs.silhouettes[c, h:], obs.silhouettes[c, :, w:] = 0, 0
        obs.edge_dist[c, h:], obs.edge_dist[c, :, w:] = 1.0, 1.0
    ev = FitnessEvaluator(dev, BODY, cams, work_group_size=5)
    assert (ev.width, ev.height) == (W, H)
    ev.set_observation(obs)
    st = poses(rng, 9)
    got = ev.evaluate_per_camera(st)
    want = ref.fitness_reference(BODY, cams, st, obs.silhouettes, obs.edge_dist)
    same = np.count_nonzero(ev.render(st) != want["masks"], axis=(2, 3)) == 0
    assert same.mean() > 0.8
    np.testing.assert_allclose(got[same], want["fcam"][same], atol=FITNESS_SAME_MASK_ATOL)
    for c, (w, h) in enumerate(sizes):
        alone = FitnessEvaluator(dev, BODY, [cams[c]], work_group_size=5)
        alone.set_observation(Obs(np.ascontiguousarray(obs.silhouettes[c:c + 1, :h, :w]),
                                  np.ascontiguousarray(obs.edge_dist[c:c + 1, :h, :w])))
        np.testing.assert_array_equal(alone.evaluate_per_camera(st)[:, 0], got[:, c])


def test_bad_input(dev):
    W, H = 64, 48
    cams = cameras(W, H, n=2)
    with pytest.raises(InputError, match="resized"):
        FitnessEvaluator(dev, BODY, cams, (60, 48))  # a canvas smaller than the cameras
    with pytest.raises(InputError, match="w1"):
        FitnessEvaluator(dev, BODY, cams, (W, H), w1=-1.0)
    with pytest.raises(InputError, match="work_group_size"):
        FitnessEvaluator(dev, BODY, cams, (W, H), work_group_size=2)
    with pytest.raises(InputError, match="camera_index"):
        FitnessEvaluator(dev, BODY, cams, (W, H), camera_index=[0, 0])
    ev = FitnessEvaluator(dev, BODY, cams, (W, H))
    with pytest.raises(RuntimeError, match="set_observation"):
        ev.evaluate(np.zeros((1, 26)))
    sil = np.zeros((2, H, W), np.uint8)
    with pytest.raises(InputError, match="edge_dist"):
        ev.set_observation(Obs(sil, np.full((2, H, W), 1.5, np.float32)))
    with pytest.raises(InputError, match="edge_dist"):
        ev.set_observation(Obs(sil, np.full((2, H, W), np.nan, np.float32)))
    with pytest.raises(InputError, match="silhouettes"):
        ev.set_observation(Obs(np.zeros((2, H, W + 1), np.uint8), np.zeros((2, H, W), np.float32)))
    ev.set_observation(Obs(sil, np.zeros((2, H, W), np.float32)))
    with pytest.raises(InputError, match="states"):
        ev.evaluate(np.zeros((3, 25)))


def test_camera_weights_weight_the_mean_over_cameras(dev):
    W, H = 64, 48
    rng = np.random.default_rng(SEED + 12)
    cams = cameras(W, H)
    obs = observation(cams, W, H, rng)
    ev = FitnessEvaluator(dev, BODY, cams, (W, H))
    ev.set_observation(obs)
    st = poses(rng, 5)
    fcam = ev.evaluate_per_camera(st)
    plain = ev.evaluate(st)
    w = rng.uniform(0.0, 2.0, len(cams)).astype(np.float32)
    ev.set_camera_weights(w)
    np.testing.assert_allclose(ev.evaluate(st), (fcam * w).sum(1) / len(cams), rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(ev.evaluate_per_camera(st), fcam)     # per-camera values are unweighted
    r = ref.fitness_reference(BODY, cams, st, obs.silhouettes, obs.edge_dist, camera_weights=w)
    np.testing.assert_allclose(r["fitness"], (r["fcam"] * w).sum(1) / len(cams))
    ev.set_camera_weights(np.ones(len(cams)))
    np.testing.assert_array_equal(ev.evaluate(st), plain)
    with pytest.raises(InputError, match="camera weights"):
        ev.set_camera_weights([1.0, np.nan] + [1.0] * (len(cams) - 2))


def test_tracker_camera_weights_lower_a_view_that_disagrees():
    from clpfpso.trackers.model import camera_weights
    w = camera_weights([0.15, 0.16, 0.72, 0.14])
    assert w.sum() == pytest.approx(4.0, rel=1e-6)
    assert w[2] < 0.2 * w[0] and abs(w[0] - w[1]) < 0.01
    np.testing.assert_array_equal(camera_weights([0.2, 0.21, 0.19, 0.2]), np.ones(4, np.float32))
    np.testing.assert_array_equal(camera_weights([0.1, 0.9]), np.ones(2, np.float32))  # no majority of 2


# ---- internal contours (contours="internal") -------------------------------------------------------------
def oracle_ranks_on_records(rec, W, H):
    """Oracle front-most ranks (n, C, H, W) from the kernel's own corners, in the record's order."""
    n, C = rec.shape[:2]
    return np.stack([np.stack([ref.fitness_rasterize_ranks(drawable_corners(rec[p, c]), W, H) for c in range(C)])
                     for p in range(n)])


def oracle_rank_segments(rec):
    """(n, C, 12) slot of each rank of the records (-1 past the drawable ones)."""
    t = rec[..., HDR_FLOATS:].reshape(rec.shape[:2] + (12, TRAP_FLOATS))
    return np.where(np.arange(12) < rec[..., :1], t[..., 11], -1).astype(np.int64)


# (W, H, variants (work-group size, vector_spans, contours)): both span code paths (the CPU's float16 lanes and
# the GPU's scalar loop), both internal rules, groups that do and do not divide the box, widths 2^k - 1, 2^k,
# 2^k + 1
CONTOUR_CASES = [(63, 48, ((3, False, "internal"), (16, True, "internal_nonadjacent"))),
                 (64, 32, ((5, True, "internal"), (16, False, "internal_nonadjacent"))),
                 (65, 33, ((3, True, "internal_nonadjacent"), (7, False, "internal")))]


@pytest.mark.parametrize("W,H,variants", CONTOUR_CASES)
def test_internal_contours_match_oracle_on_kernel_trapezoids(dev, W, H, variants):
    """Ranks, outline and terms of the internal contours against the oracle painting the kernel's corners in
    the record's order: identical where the ranks agree, for both span code paths, both rules and small
    groups; the mask, area and overlap are those of the outer outline, whose outline is a subset of the
    internal one (and "internal_nonadjacent"'s of "internal"'s)."""
    rng = np.random.default_rng(SEED + 30 + W)
    cams = cameras(W, H, n=2, radius=2200.0 * max(1.0, 48.0 / H))
    obs = observation(cams, W, H, rng)
    st = poses(rng, 5, spread=150.0)
    results = []
    for wg, vec, contours in variants:
        ev = FitnessEvaluator(dev, BODY, cams, (W, H), work_group_size=wg, vector_spans=vec, contours=contours)
        ev.set_observation(obs)
        results.append((wg, vec, ev, ev.ranks(st), ev.render(st, outline=True), ev.terms(st)))
    rec = results[0][2].records(st)
    want_r = oracle_ranks_on_records(rec, W, H)
    segs = oracle_rank_segments(rec)
    want = {c: np.stack([[ref.fitness_outline(want_r[p, k] >= 0, None, want_r[p, k],
                                              segs[p, k] if c == "internal_nonadjacent" else None)
                          for k in range(2)] for p in range(5)]) for c in ("internal", "internal_nonadjacent")}
    assert np.all(want["internal"] >= want["internal_nonadjacent"])
    assert want["internal"].sum() > want["internal_nonadjacent"].sum(), "joints exist"
    S = (obs.silhouettes != 0).reshape(2, -1).sum(1)
    exact = 0
    for (wg, vec, ev, rk, o, t), (_, _, contours) in zip(results, variants):
        want_o = want[contours]
        m = rk >= 0
        np.testing.assert_array_equal(t["area"], m.sum((2, 3)))
        np.testing.assert_array_equal(t["overlap"], (m & (obs.silhouettes[None] != 0)).sum((2, 3)))
        o_out = ref.fitness_outline(m)
        assert np.all(o >= o_out), "the outer outline is part of the internal one"
        assert (o.sum((2, 3)) > o_out.sum((2, 3))).sum() >= 3, "parts overlap: internal contours exist"
        np.testing.assert_array_equal(rk, results[0][3], err_msg=f"wg {wg} vec {vec}: ranks differ by variant")
        np.testing.assert_allclose(ev.evaluate_per_camera(st), t["fcam"], atol=0)  # the cheap path
        for p in range(5):
            for c in range(2):
                bad = np.count_nonzero(rk[p, c] != want_r[p, c])
                assert bad <= FITNESS_RANK_MISMATCH_PX, (wg, vec, p, c, bad)
                if bad:
                    continue
                exact += 1
                np.testing.assert_array_equal(o[p, c], want_o[p, c])
                assert t["outline"][p, c] == want_o[p, c].sum()
                e = float((want_o[p, c] * obs.edge_dist[c].astype(np.float64)).sum())
                np.testing.assert_allclose(t["edge"][p, c], e, rtol=2e-6, atol=1e-4)
                f = ref.fitness_from_terms(t["area"][p, c], t["overlap"][p, c], want_o[p, c].sum(), e, S[c])
                np.testing.assert_allclose(t["fcam"][p, c], f, atol=FITNESS_SAME_MASK_ATOL)
    assert exact >= len(variants) * 8
    assert (rec[:, :, 2] - rec[:, :, 1] + 1).max() > 16 - 2, "a box wider than the small groups (chunk loop)"


def _two_quads_record(W, H, front, back, segments=(0, 2)):
    """A record of two axis-aligned rectangles (x0, y0, x1, y1) (pixel centres, closed), front one first."""
    r = np.zeros(REC_FLOATS, np.float32)
    boxes = [front, back]
    r[0] = 2
    r[1], r[2] = min(b[0] for b in boxes), max(b[2] for b in boxes)
    r[4], r[5] = min(b[1] for b in boxes), max(b[3] for b in boxes)
    r[6], r[7] = W, H
    for k, (x0, y0, x1, y1) in enumerate(boxes):
        t = r[HDR_FLOATS + k * TRAP_FLOATS:HDR_FLOATS + (k + 1) * TRAP_FLOATS]
        # corners a little outside the closed pixel rectangle, so no pixel centre lies on an edge
        t[:8] = [x0 - 0.25, y0 - 0.25, x1 + 0.25, y0 - 0.25, x1 + 0.25, y1 + 0.25, x0 - 0.25, y1 + 0.25]
        t[8], t[9], t[10], t[11] = x0, x1, 1000.0 * (k + 1), segments[k]
    return r


@pytest.mark.parametrize("vec", [True, False])
def test_internal_contours_of_a_part_in_front_of_another(dev, vec):
    """A small rectangle in front of a big one: the outer outline is the big one's border only; the internal
    outline adds the small one's border (its own pixels next to the big one), also without the joints when
    the two are not adjacent (pelvis and head), but not then when they are (pelvis and torso).  With the big
    one in front the small one is hidden and adds nothing; rows and columns cross word boundaries."""
    W, H = 48, 70
    cams = cameras(W, H, n=1)
    sil = np.zeros((1, H, W), np.uint8)
    edt = np.ones((1, H, W), np.float32)
    small, big = (20, 30, 27, 40), (5, 20, 40, 60)
    edt[0, 30:41, 20:28] = 0.0  # the small part's pixels lie on image edges
    evs = {c: FitnessEvaluator(dev, BODY, cams, (W, H), work_group_size=5, vector_spans=vec, contours=c)
           for c in ("outer", "internal", "internal_nonadjacent")}
    for ev in evs.values():
        ev.set_observation(Obs(sil, edt))
    box = np.zeros((H, W), bool)
    box[big[1]:big[3] + 1, big[0]:big[2] + 1] = True
    ring_big = ref.fitness_outline(box)
    sm = np.zeros((H, W), bool)
    sm[small[1]:small[3] + 1, small[0]:small[2] + 1] = True
    ring_small = ref.fitness_outline(sm)
    both = ring_big | ring_small
    for front, back, segments, want_int, want_na in ((small, big, (0, 2), both, both),
                                                      (small, big, (0, 1), both, ring_big),
                                                      (small, big, (1, 0), both, ring_big),
                                                      (big, small, (0, 2), ring_big, ring_big)):
        rec = _two_quads_record(W, H, front, back, segments)[None, None]
        d_out, d_int = evs["outer"]._debug(records=rec), evs["internal"]._debug(records=rec)
        d_na = evs["internal_nonadjacent"]._debug(records=rec)
        np.testing.assert_array_equal(d_na["outlines"][0, 0], want_na)
        np.testing.assert_array_equal(d_out["masks"][0, 0], box)
        np.testing.assert_array_equal(d_out["outlines"][0, 0], ring_big)
        np.testing.assert_array_equal(d_int["outlines"][0, 0], want_int)
        np.testing.assert_array_equal(d_int["ranks"][0, 0], ref.fitness_rasterize_ranks(
            drawable_corners(rec[0, 0]), W, H))
        # edge term: the small part's pixels lie on edges (0), the rest not (1)
        assert d_int["terms"][0, 0, 2] == want_int.sum()
        np.testing.assert_allclose(d_int["terms"][0, 0, 3], (want_int & ~sm).sum(), atol=1e-4)


@pytest.mark.parametrize("contours", ["internal", "internal_nonadjacent"])
def test_internal_contours_full_pipeline_matches_the_oracle(dev, contours):
    """fitness_reference(contours="internal") against the whole device pipeline (its own float64 trapezoids and
    depth order): identical f_cam where the ranks agree; a mixed rig (cameras of different sizes)."""
    sizes = [(64, 48), (47, 63)]
    rng = np.random.default_rng(SEED + 40)
    cams = [Camera.look_at(f"m{i}", w, h, eye=(3000 * np.cos(0.4 + 3.1 * i), 3000 * np.sin(0.4 + 3.1 * i), 1400.0),
                           target=(0, 0, 900), focal_px=0.8 * max(w, h)) for i, (w, h) in enumerate(sizes)]
    W, H = 64, 63
    obs = observation(cams, W, H, rng)
    for c, (w, h) in enumerate(sizes):
        obs.silhouettes[c, h:], obs.silhouettes[c, :, w:] = 0, 0
        obs.edge_dist[c, h:], obs.edge_dist[c, :, w:] = 1.0, 1.0
    ev = FitnessEvaluator(dev, BODY, cams, work_group_size=8, contours=contours)
    ev.set_observation(obs)
    st = poses(rng, 8)
    got = ev.evaluate_per_camera(st)
    want = ref.fitness_reference(BODY, cams, st, obs.silhouettes, obs.edge_dist, contours=contours)
    outer = ref.fitness_reference(BODY, cams, st, obs.silhouettes, obs.edge_dist)
    assert np.all(want["terms"]["outline"] >= outer["terms"]["outline"])
    assert np.any(want["fcam"] != outer["fcam"])
    same = np.all(ev.ranks(st) == want["ranks"], axis=(2, 3))
    assert same.mean() > 0.8
    np.testing.assert_allclose(got[same], want["fcam"][same], atol=FITNESS_SAME_MASK_ATOL)
    np.testing.assert_allclose(ev.evaluate(st), got.mean(1), rtol=1e-6, atol=1e-7)


def _two_camera_case(rng, W, H):
    """Two cameras (at W == 47 the second smaller than the canvas: a mixed rig) and their observation, the
    silhouettes cut to each camera's own size."""
    cams = cameras(W, H, n=2, radius=2200.0 * max(1.0, 48.0 / H))
    if W == 47:
        cams[1] = Camera.look_at("small", 40, 50, eye=(2600.0, -900.0, 1400.0), target=(0, 0, 900), focal_px=36.0)
    obs = observation(cams, W, H, rng)
    for c, cam in enumerate(cams):
        obs.silhouettes[c, cam.height:], obs.silhouettes[c, :, cam.width:] = 0, 0
    return cams, obs


# ---- the exposed outline (contours="exposed") ---------------------------------------------------------------
@pytest.mark.parametrize("W,H,wg,vec", [(63, 31, 3, True), (64, 32, 5, False), (65, 33, 16, True),
                                        (47, 63, 7, False)])
def test_exposed_outline_matches_the_oracle_on_the_kernels_masks(dev, W, H, wg, vec):
    """contours="exposed": the outline pixels with a non-model, non-silhouette 4-neighbour inside the image.
    On the kernel's own painted masks (so float rounding at corners cannot differ) the outline and all four
    terms equal the oracle's bit for bit, for both span paths, small groups, sizes around powers of two and a
    camera smaller than the canvas; the exposed outline is a strict subset of the outer one where a silhouette
    lies next to the model."""
    rng = np.random.default_rng(SEED + 50 + W + wg)
    cams, obs = _two_camera_case(rng, W, H)
    st = poses(rng, 6, spread=150.0)
    ev = FitnessEvaluator(dev, BODY, cams, (W, H), work_group_size=wg, vector_spans=vec, contours="exposed")
    ev.set_observation(obs)
    d = ev._debug(st)
    m = d["masks"].astype(bool)
    sizes = [(min(c.width, W), min(c.height, H)) for c in cams]
    want = ref.fitness_terms(m, obs.silhouettes, obs.edge_dist, sizes, exposed=True)
    want_o = np.stack([ref.fitness_outline(m[:, c], sizes[c], silhouette=obs.silhouettes[c]) for c in range(2)], 1)
    np.testing.assert_array_equal(d["outlines"].astype(bool), want_o)
    np.testing.assert_array_equal(d["terms"][..., 0], want["area"])
    np.testing.assert_array_equal(d["terms"][..., 1], want["overlap"])
    np.testing.assert_array_equal(d["terms"][..., 2], want["outline"])
    np.testing.assert_allclose(d["terms"][..., 3], want["edge"], rtol=1e-5, atol=1e-4)
    outer = np.stack([ref.fitness_outline(m[:, c], sizes[c]) for c in range(2)], 1)
    assert np.all(outer >= want_o) and (outer & ~want_o).sum() > 0, "the silhouette hides some outline pixels"
    assert want_o.sum() > 0
    np.testing.assert_allclose(ev.evaluate_per_camera(st), d["fcam"], atol=0)  # the fitness path = debug path


def test_exposed_outline_full_pipeline_matches_the_oracle(dev):
    """fitness_reference(contours="exposed") against the whole device pipeline, where the masks agree."""
    W, H = 64, 48
    rng = np.random.default_rng(SEED + 60)
    cams = cameras(W, H, n=3)
    obs = observation(cams, W, H, rng)
    ev = FitnessEvaluator(dev, BODY, cams, (W, H), work_group_size=8, contours="exposed")
    ev.set_observation(obs)
    st = poses(rng, 8)
    got = ev.evaluate_per_camera(st)
    want = ref.fitness_reference(BODY, cams, st, obs.silhouettes, obs.edge_dist, contours="exposed")
    outer = ref.fitness_reference(BODY, cams, st, obs.silhouettes, obs.edge_dist)
    assert np.all(want["terms"]["outline"] <= outer["terms"]["outline"])
    assert np.any(want["fcam"] != outer["fcam"])
    same = np.all(ev.render(st) == want["masks"], axis=(2, 3))
    assert same.mean() > 0.8
    np.testing.assert_allclose(got[same], want["fcam"][same], atol=FITNESS_SAME_MASK_ATOL)


def test_seg_parent_table_matches_the_body():
    import re
    from importlib import resources

    from clpfpso.body import SEGMENT_PARENT
    src = resources.files("clpfpso.cl").joinpath("raster.cl").read_text()
    table = re.search(r"#define FIT_SEG_PARENT \{([^}]*)\}", src).group(1)
    assert tuple(int(v) for v in table.split(",")) == ref.FITNESS_SLOT_PARENT
    assert ref.FITNESS_SLOT_PARENT == SEGMENT_PARENT + (0,)  # the skirt panel hangs from the pelvis


def test_contours_setting_is_checked(dev):
    with pytest.raises(InputError, match="contours"):
        FitnessEvaluator(dev, BODY, cameras(32, 24, n=1), (32, 24), contours="inner")
    ev = FitnessEvaluator(dev, BODY, cameras(32, 24, n=1), (32, 24))
    assert ev.contours == "outer"
    with pytest.raises(RuntimeError, match="internal"):
        ev.ranks(np.zeros((1, 26)))


@pytest.mark.parametrize("vec", [True, False])
def test_outer_outline_is_the_one_before_internal_contours(dev, vec):
    """The default outline (contours="outer") keeps the terms of the raster kernel as it was before the
    internal contours were added (these integers come from that kernel, commit 4f67020, 2-core PoCL; its
    fcam were bit-identical to today's on 4 size/group cases), on both span code paths."""
    W, H = 64, 48
    rng = np.random.default_rng(SEED + 50)
    cams = cameras(W, H, n=2)
    obs = observation(cams, W, H, rng)
    st = poses(rng, 6)
    ev = FitnessEvaluator(dev, BODY, cams, (W, H), work_group_size=16, vector_spans=vec, contours="outer")
    ev.set_observation(obs)
    t = ev.terms(st)
    np.testing.assert_array_equal(t["area"], [[102, 91], [60, 84], [70, 102], [76, 72], [67, 91], [74, 75]])
    np.testing.assert_array_equal(t["outline"], [[85, 72], [46, 57], [50, 71], [58, 54], [48, 68], [50, 45]])
    np.testing.assert_array_equal(t["overlap"], [[28, 26], [21, 28], [5, 6], [13, 6], [23, 25], [8, 16]])
    np.testing.assert_array_equal(ev.render(st, outline=True), ref.fitness_outline(ev.render(st)))


# ---- the skirt panel (clpfpso/body.py "Skirt panel") -----------------------------------------------------
def test_convex_quad_twin_orders_bowties_and_drops_inner_points():
    square = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])
    np.testing.assert_array_equal(ref.fitness_convex_quad(square), square)  # already convex: kept
    bowtie = square[[0, 1, 3, 2]]  # legs crossed in the image: the hem corners swapped
    out = ref.fitness_convex_quad(bowtie)
    assert ref._is_convex(out) and sorted(map(tuple, out)) == sorted(map(tuple, square))
    assert ref.fitness_rasterize(out[None], 6, 6).sum() == 25  # the whole square, not two triangles
    dart = np.array([[0.0, 0.0], [4.0, 0.0], [1.0, 1.0], [0.0, 4.0]])  # (1, 1) inside the other three
    out = ref.fitness_convex_quad(dart)
    assert ref._is_convex(out) and (1.0, 1.0) not in map(tuple, out)
    assert ref.fitness_rasterize(out[None], 6, 6).sum() == ref.fitness_rasterize(dart[[0, 1, 3, 3]][None], 6, 6).sum()


def _skirt_slot_matches_oracle(dev, body, cams, st, obs, W, H):
    """The skirt slot (panel or cone) of every record against the float64 twin, then the masks and fitness
    against the oracle, and that the slot only adds pixels to the bare body's; returns the twin's trapezoids."""
    ev = FitnessEvaluator(dev, body, cams, (W, H), work_group_size=16)
    ev.set_observation(obs)
    rec = ev.records(st)
    tz = ref.fitness_trapezoids(body, cams, st, W, H)
    assert tz["drawable"][:, :, 11].any()
    for p in range(len(st)):
        for c in range(len(cams)):
            t = rec[p, c, HDR_FLOATS:].reshape(12, TRAP_FLOATS)
            k = int(np.nonzero(t[:, 11] == 11)[0][0])
            assert (k < int(rec[p, c, 0])) == bool(tz["drawable"][p, c, 11])
            if tz["drawable"][p, c, 11]:
                np.testing.assert_allclose(t[k, :8].reshape(4, 2), tz["corners"][p, c, 11], atol=FITNESS_UV_ATOL_PX)
                np.testing.assert_allclose(t[k, 10], tz["depth"][p, c, 11], rtol=1e-5)
    r = ref.fitness_reference(body, cams, st, obs.silhouettes, obs.edge_dist)
    masks = ev.render(st)
    mism = np.count_nonzero(masks != r["masks"], axis=(2, 3))
    assert mism.max() <= FITNESS_MASK_MISMATCH_PX
    fcam = ev.evaluate_per_camera(st)
    np.testing.assert_allclose(fcam[mism == 0], r["fcam"][mism == 0], atol=FITNESS_SAME_MASK_ATOL)
    plain = FitnessEvaluator(dev, BODY, cams, (W, H), work_group_size=16)
    plain.set_observation(obs)
    bare = plain.render(st)
    assert np.all(masks >= bare) and masks.sum() > bare.sum()  # the slot adds pixels, removes none
    return tz


def _crossed_legs(rng, n):
    st = poses(rng, n)
    m = (n + 1) // 2
    st[::2, 18] = rng.uniform(0.3, 0.5, m)    # the left hip abducted, the right adducted: the legs cross
    st[::2, 22] = rng.uniform(-0.5, -0.3, m)
    return st


@pytest.mark.parametrize("hem", [0.5, 1.0, 1.9])
def test_skirt_panel_matches_oracle(dev, hem):
    """The panel's record slot, masks and fitness against the float64 twin, on poses whose legs cross (so
    that the convex ordering is exercised); the panel only adds pixels."""
    W, H = 160, 90
    rng = np.random.default_rng(SEED + 40 + int(10 * hem))
    cams = cameras(W, H)
    body = BODY.with_skirt(hem)
    st = _crossed_legs(rng, 12)
    obs = observation(cams, W, H, rng)
    tz = _skirt_slot_matches_oracle(dev, body, cams, st, obs, W, H)
    raw = np.stack([cam.project(ref.skirt_panel_points(body.forward(st), hem)) for cam in cams], 1)
    drawn = tz["drawable"][:, :, 11]
    assert not np.allclose(tz["corners"][:, :, 11][drawn], raw[drawn])  # some panels were bowties or darts


@pytest.mark.parametrize("hem,flare", [(0.6, 200.0), (1.0, 320.0), (1.7, 150.0)])
def test_skirt_cone_matches_oracle(dev, hem, flare):
    """The skirt cone's record slot, masks and fitness against the float64 twin (clpfpso/body.py "Skirt cone"), on
    poses with the legs spread and crossed; the cone only adds pixels."""
    W, H = 160, 90
    rng = np.random.default_rng(SEED + 60 + int(10 * hem))
    cams = cameras(W, H)
    st = _crossed_legs(rng, 13)
    _skirt_slot_matches_oracle(dev, BODY.with_skirt(hem, flare), cams, st, observation(cams, W, H, rng), W, H)


def test_skirt_cone_does_not_widen_with_the_legs_spread():
    """The point of the cone (clpfpso/body.py "Skirt cone"): spreading both hips by the same angle leaves its
    axis and radii where they were, while the flat panel's hem corners move apart with the knees; its length
    follows the hem and the thighs' direction tilts it."""
    body = BODY.with_skirt(1.0, 300.0)
    st = body.neutral_state()[None].repeat(3, 0)
    st[1, 18] = st[1, 22] = 0.4             # both hips abducted
    st[2, 19] = st[2, 23] = 0.5             # both thighs flexed
    E = body.forward(st)
    c0, c1, rtop = ref.skirt_cone_axis(E, 1.0, body.radii)
    np.testing.assert_allclose(c1[1], c1[0], atol=1e-6)
    np.testing.assert_allclose(rtop, rtop[0])
    assert np.linalg.norm(c1[2] - c1[0]) > 100.0   # thighs forward: the skirt falls forward with them
    thigh = body.segment_lengths[7]
    np.testing.assert_allclose(np.linalg.norm(c1[0] - c0[0]), thigh, rtol=1e-6)
    panel = ref.skirt_panel_points(E, 1.0)
    assert np.linalg.norm(panel[1, 2] - panel[1, 3]) > np.linalg.norm(panel[0, 2] - panel[0, 3]) + 200.0


def test_no_skirt_panel_is_the_body_without_it(dev):
    """hem 0 draws nothing: the record's panel slot is empty and sorts last, and the fitness is that of a fresh
    evaluator of the body, bit for bit, after the same evaluator drew a panel."""
    W, H = 64, 48
    rng = np.random.default_rng(SEED + 50)
    cams = cameras(W, H)
    obs = observation(cams, W, H, rng)
    st = poses(rng, 8)
    ev = FitnessEvaluator(dev, BODY.with_skirt(0.0), cams, (W, H))
    ev.set_observation(obs)
    rec = ev.records(st)
    assert np.all(rec[..., HDR_FLOATS + 11 * TRAP_FLOATS + 11] == 11)  # the panel's slot is the last one
    assert np.all(rec[..., HDR_FLOATS + 11 * TRAP_FLOATS:][..., :10] == np.array([0] * 8 + [0, -1]))
    fresh = FitnessEvaluator(dev, BODY, cams, (W, H))
    fresh.set_observation(obs)
    ev.set_body(BODY.with_skirt(1.2))
    with_panel = ev.evaluate(st)
    ev.set_body(BODY.with_skirt(0.0))
    again = ev.evaluate(st)
    np.testing.assert_array_equal(again, fresh.evaluate(st))
    assert not np.array_equal(with_panel, again)


def test_truncation_ceil_floor_match_the_builtins(dev):
    """fitness_project.cl's fit_ceil_int / fit_floor_int and raster.cl's raster_ceil_int16 / raster_floor_int16
    (the column ranges' and the spans' conversions without PoCL's library calls) give the builtins' bits on the
    values the kernels pass them (clamped to [-1, image size]): integers, halves, ulps either side of both,
    -0.0, and random floats."""
    import pyopencl as cl
    from clpfpso import layout
    from clpfpso.device import _define_options, load_source, with_requirements
    src = "\n".join(load_source(f) for f in with_requirements(["fitness_project.cl", "raster.cl"])) + r"""
    __kernel void conv(__global const float *x, __global int *out)
    {
        const uint g = get_global_id(0);
        const float16 v = vload16(g, x);
        vstore16(raster_ceil_int16(v), 4 * g, out);
        vstore16(convert_int16(ceil(v)), 4 * g + 1, out);
        vstore16(raster_floor_int16(v), 4 * g + 2, out);
        vstore16(convert_int16(floor(v)), 4 * g + 3, out);
        for (int i = 0; i < 16; ++i) {
            const float f = x[16 * g + i];
            if (fit_ceil_int(f) != (int)ceil(f) || fit_floor_int(f) != (int)floor(f)) out[64 * g + i] = 0x7fffffff;
        }
    }
    """
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pyopencl warns on non-empty build logs (as dev.program does)
        prg = cl.Program(dev.ctx, src).build(options=list(_define_options(dict(layout.DEFINES))))
    rng = np.random.default_rng(SEED)
    k = np.arange(-1, 541, dtype=np.float32)
    vals = np.concatenate([k, k + 0.5, np.nextafter(k, -np.inf), np.nextafter(k, np.inf), [-0.0, -1e-30, 1e-30],
                           rng.uniform(-1, 540, 4096).astype(np.float32)]).astype(np.float32)
    vals = np.clip(vals, -1.0, 540.0).astype(np.float32)
    vals = np.concatenate([vals, np.zeros((-len(vals)) % 16, np.float32)])
    n = len(vals) // 16
    out = np.zeros(64 * n, np.int32)
    d_x = dev.to_device(vals)
    d_o = dev.to_device(out)
    prg.conv(dev.queue, (n,), None, d_x, d_o)
    got = dev.from_device(d_o, (n, 4, 16), np.int32)
    assert np.array_equal(got[:, 0], got[:, 1]) and np.array_equal(got[:, 2], got[:, 3])
    assert np.array_equal(got[:, 1].ravel(), np.ceil(vals).astype(np.int32))
    assert np.array_equal(got[:, 3].ravel(), np.floor(vals).astype(np.int32))


# ---- the colour term (w3 > 0, raster.cl FIT_COLOUR; clpfpso/appearance.py) -----------------------------------
def _colour_case(rng, C, H, W):
    from clpfpso import appearance as ap
    levels = rng.integers(0, ap.LEVELS + 1, (ap.NGROUPS, ap.NBINS))
    bins = rng.integers(0, ap.NBINS, (C, H, W)).astype(np.uint16)
    return ap.ColourModel(levels), bins


def _kernel_segments(ev, st, ranks):
    """Slot per pixel from the kernel's own ranks and records (-1 off the model)."""
    rec = ev.records(st)
    seg = np.full(ranks.shape, -1, np.int64)
    for p in range(rec.shape[0]):
        for c in range(rec.shape[1]):
            nv = int(rec[p, c, 0])
            slots = rec[p, c, HDR_FLOATS:HDR_FLOATS + nv * TRAP_FLOATS].reshape(nv, TRAP_FLOATS)[:, 11].astype(int)
            r = ranks[p, c].astype(np.int64)
            seg[p, c] = np.where(r >= 0, np.append(slots, -1)[np.where(r >= 0, r, nv)], -1)
    return seg


@pytest.mark.parametrize("W,H,wg,vec,serial", [(63, 31, 3, True, False), (64, 32, 5, False, False),
                                               (65, 33, 16, True, True), (47, 63, 7, True, None),
                                               (33, 17, 4, False, False)])
def test_colour_term_matches_the_oracle_on_the_kernels_ranks(dev, W, H, wg, vec, serial):
    """The colour sum (raster.cl FIT_COLOUR) equals clpfpso.reference.fitness_colour on the kernel's own ranks
    bit for bit, on the group path (both span paths) and the serial one, small groups, sizes around powers
    of two and a camera smaller than the canvas; its f_cam is the oracle's formula of those terms; the other
    four terms are those of the evaluator without it; the fitness path gives the debug path's bits."""
    from clpfpso import appearance as ap
    rng = np.random.default_rng(SEED + 70 + W + wg)
    cams, obs = _two_camera_case(rng, W, H)
    model, obs.colour_bins = _colour_case(rng, 2, H, W)
    st = poses(rng, 6, spread=150.0)
    ev = FitnessEvaluator(dev, BODY, cams, (W, H), work_group_size=wg, vector_spans=vec, serial=serial, w3=0.7)
    assert ev.serial is (bool(serial) if serial is not None else not dev.is_gpu)
    ev.set_colour_model(model)
    ev.set_observation(obs)
    d = ev._debug(st)
    seg = _kernel_segments(ev, st, d["ranks"])
    want = ref.fitness_colour(seg, obs.silhouettes, obs.colour_bins, model.levels)
    assert want.sum() > 0
    np.testing.assert_array_equal(d["terms"][..., 4], want)
    t = d["terms"].astype(np.float64)
    S = (obs.silhouettes != 0).reshape(2, -1).sum(1)
    fc = ref.fitness_from_terms(t[..., 0], t[..., 1], t[..., 2], t[..., 3], S[None], 1.0, 1.0, 0.5, t[..., 4], 0.7,
                                ap.LEVELS)
    np.testing.assert_allclose(d["fcam"], fc, atol=1e-6)
    plain = FitnessEvaluator(dev, BODY, cams, (W, H), work_group_size=wg, vector_spans=vec, serial=serial)
    plain.set_observation(obs)
    dp = plain._debug(st)
    np.testing.assert_array_equal(dp["terms"][..., :4], d["terms"][..., :4])
    assert np.all(dp["terms"][..., 4] == 0)
    np.testing.assert_array_equal(dp["masks"], d["masks"])
    assert np.any(dp["fcam"] != d["fcam"])
    np.testing.assert_array_equal(ev.evaluate_per_camera(st), d["fcam"])


def test_colour_term_full_pipeline_matches_the_oracle(dev):
    """fitness_reference(w3=...) against the whole device pipeline, where the masks agree; without a model the
    term is 1 (the fitness of w3 = 0)."""
    W, H = 64, 48
    rng = np.random.default_rng(SEED + 80)
    cams = cameras(W, H, n=3)
    obs = observation(cams, W, H, rng)
    model, obs.colour_bins = _colour_case(rng, 3, H, W)
    st = poses(rng, 8)
    ev = FitnessEvaluator(dev, BODY, cams, (W, H), work_group_size=8, w3=1.5)
    ev.set_colour_model(model)
    ev.set_observation(obs)
    got = ev.evaluate_per_camera(st)
    want = ref.fitness_reference(BODY, cams, st, obs.silhouettes, obs.edge_dist, w3=1.5, colour_levels=model.levels,
                                 colour_bins=obs.colour_bins)
    same = np.all(ev.render(st) == want["masks"], axis=(2, 3))
    assert same.mean() > 0.8
    np.testing.assert_allclose(got[same], want["fcam"][same], atol=FITNESS_SAME_MASK_ATOL)
    plain = ref.fitness_reference(BODY, cams, st, obs.silhouettes, obs.edge_dist)
    assert np.all(want["fcam"] >= plain["fcam"] - 1e-12)  # f3 <= 1 only ever worsens a camera's fitness
    ev.set_colour_model(None)
    ev.set_observation(obs)
    plain_ev = FitnessEvaluator(dev, BODY, cams, (W, H), work_group_size=8)
    plain_ev.set_observation(obs)
    np.testing.assert_allclose(ev.evaluate_per_camera(st), plain_ev.evaluate_per_camera(st), rtol=0,
                               atol=FITNESS_COLOUR_NEUTRAL_ATOL)


@pytest.mark.parametrize("W,H,local", [(31, 31, (3, 1, 1)), (32, 32, (4, 2, 1)), (33, 33, (5, 2, 2)),
                                         (17, 65, (1, 1, 1)), (64, 96, None)])
def test_colour_planes_kernel_matches_the_twin(dev, W, H, local):
    """colour.cl colour_planes = reference.colour_planes bit for bit (sizes around powers of two, forced small
    work-groups, a camera with no silhouette, words at the block offset of a second sequence); plane 0, the
    first block and a third block after it are left as they were (a work-group range rounded up past the
    cameras writes nothing)."""
    from clpfpso import appearance as ap
    from clpfpso.launch import Launch, cover
    rng = np.random.default_rng([SEED, 95, W, H])
    C, nw, P = 3, (H + 31) // 32, ap.NGROUPS * ap.LEVELS
    model, bins = _colour_case(rng, C, H, W)
    sil = (rng.random((C, H, W)) < 0.5).astype(np.uint8)
    sil[1] = 0
    sil[2, :H // 2] = 0                            # words of the top half empty
    block = C * (1 + P) * nw * W
    buf = rng.integers(0, 2**32, 3 * block, dtype=np.uint64).astype(np.uint32)  # garbage the kernel must overwrite
    view = buf[block:2 * block].reshape(C, 1 + P, nw, W)
    view[:, 0] = pack_columns(sil)
    before = buf.copy()
    other, _ = _colour_case(rng, C, H, W)           # block 0's model and classes: must not be read for block 1
    d_sil = dev.to_device(buf)
    noise = lambda: rng.integers(0, ap.NBINS, bins.shape).astype(np.uint16)  # noqa: E731
    d_bins = dev.to_device(np.concatenate([noise(), bins, noise()]))
    d_table = dev.to_device(np.concatenate([other.plane_bits, model.plane_bits, other.plane_bits]))
    k = dev.kernel(("colour.cl",), "colour_planes", {"COLOUR_PLANES": P, "COLOUR_NBINS": ap.NBINS})
    g = (W, nw, C) if local is None else tuple(cover(n, lz) for n, lz in zip((W, nw, C), local))
    Launch(dev, k, "colour_planes", g, local, d_bins, d_table, np.int32(W), np.int32(H), np.int32(nw),
           np.int32(C), np.int32(1), np.int32(1), d_sil)()
    got = dev.from_device(d_sil, buf.shape, np.uint32)
    np.testing.assert_array_equal(got[:block], before[:block])
    np.testing.assert_array_equal(got[2 * block:], before[2 * block:])
    out = got[block:2 * block].reshape(C, 1 + P, nw, W)
    np.testing.assert_array_equal(out[:, 0], pack_columns(sil))
    want = ref.colour_planes(bins, sil, model.plane_bits)
    assert want[0].any() and not want[1].any()
    np.testing.assert_array_equal(out[:, 1:], want)


def test_colour_planes_of_set_observation_are_the_twins(dev):
    """set_observation with the colour term writes each sequence block's planes (silhouette, then the twin's
    colour planes of that block's model) into the raster's buffer; a neutral model gives the silhouette in
    every plane; out-of-range classes are refused before anything is written."""
    from clpfpso import appearance as ap
    W, H = 40, 33
    rng = np.random.default_rng(SEED + 96)
    cams, obs = _two_camera_case(rng, W, H)
    model, obs.colour_bins = _colour_case(rng, 2, H, W)
    ev = FitnessEvaluator(dev, BODY, cams, (W, H), work_group_size=4, w3=1.0, batch=2)
    ev.set_colour_model(model, seq=1)
    ev.set_colour_model(ap.ColourModel.neutral(), seq=0)
    ev.set_observation(obs, seq=0)
    ev.set_observation(obs, seq=1)
    P, nw = ap.NGROUPS * ap.LEVELS, (H + 31) // 32
    got = dev.from_device(ev._d_sil, (2, 2, 1 + P, nw, W), np.uint32)
    packed = pack_columns(obs.silhouettes)
    np.testing.assert_array_equal(got[0], np.repeat(packed[:, None], 1 + P, axis=1))
    np.testing.assert_array_equal(got[1, :, 0], packed)
    np.testing.assert_array_equal(got[1, :, 1:], ref.colour_planes(obs.colour_bins, obs.silhouettes,
                                                                   model.plane_bits))
    # deferred: both blocks' planes in one launch give the same buffer
    from clpfpso import launch
    ev2 = FitnessEvaluator(dev, BODY, cams, (W, H), work_group_size=4, w3=1.0, batch=2)
    ev2.set_colour_model(model, seq=1)
    ev2.set_colour_model(ap.ColourModel.neutral(), seq=0)
    with launch.record() as rec:
        ev2.set_observation(obs, seq=0, planes=False)
        ev2.set_observation(obs, seq=1, planes=False)
        ev2.make_colour_planes()
    assert rec.counts["colour_planes"] == 1
    np.testing.assert_array_equal(dev.from_device(ev2._d_sil, got.shape, np.uint32), got)
    with pytest.raises(InputError, match="blocks"):
        ev2.make_colour_planes(1, 2)
    bad = Obs(obs.silhouettes, obs.edge_dist)
    bad.colour_bins = np.full_like(obs.colour_bins, ap.NBINS)
    with pytest.raises(InputError, match="colour classes"):
        ev.set_observation(bad, seq=1)
    np.testing.assert_array_equal(dev.from_device(ev._d_sil, got.shape, np.uint32), got)


def test_colour_term_needs_colour_bins(dev):
    from clpfpso import appearance as ap
    W, H = 32, 24
    cams = cameras(W, H, n=1)
    ev = FitnessEvaluator(dev, BODY, cams, (W, H), w3=1.0)
    ev.set_colour_model(ap.ColourModel(np.zeros((ap.NGROUPS, ap.NBINS), np.uint8)))
    obs = Obs(np.zeros((1, H, W), np.uint8), np.ones((1, H, W), np.float32))
    with pytest.raises(InputError, match="colour_bins"):
        ev.set_observation(obs)
    obs.colour_bins = np.zeros((1, H, W - 1), np.uint16)
    with pytest.raises(InputError, match="colour_bins"):
        ev.set_observation(obs)
    with pytest.raises(InputError, match="ColourModel"):
        ev.set_colour_model(np.zeros((8, 576)))

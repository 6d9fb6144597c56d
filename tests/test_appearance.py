"""The colour cue (clpfpso.appearance): colour classes, the colour model, its bit planes, and the colour term
through the whole chain (learn -> planes -> raster kernel) ranking the pose whose parts show their colours."""
from __future__ import annotations

import re
from importlib import resources
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from clpfpso import appearance as ap
from clpfpso import layout
from clpfpso.body import BodyModel
from clpfpso.errors import InputError
from clpfpso.fitness import FitnessEvaluator, pack_columns

SEED = 20261218


def test_segment_group_table_is_the_kernels():
    src = resources.files("clpfpso.cl").joinpath("raster.cl").read_text()
    table = re.search(r"#define FIT_SEG_GROUP \{([^}]*)\}", src).group(1)
    assert tuple(int(v) for v in table.split(",")) == ap.SEGMENT_GROUP
    assert ap.NGROUPS == layout.FIT_COLOUR_GROUPS == layout.DEFINES["FIT_COLOUR_GROUPS"] == len(ap.GROUPS)
    # left and right limbs share a group; every segment and the skirt panel has one
    assert len(ap.SEGMENT_GROUP) == layout.FIT_NTRAP
    assert ap.SEGMENT_GROUP[3] == ap.SEGMENT_GROUP[5] and ap.SEGMENT_GROUP[8] == ap.SEGMENT_GROUP[10]


def test_colour_bins_are_the_quantised_lab_values():
    rng = np.random.default_rng(SEED)
    img = rng.integers(0, 256, (33, 65, 3), dtype=np.uint8)
    lab = cv2.cvtColor(img, cv2.COLOR_BGR2LAB).astype(np.int64)
    want = ((lab[..., 0] * ap.L_BINS // 256) * ap.AB_BINS + lab[..., 1] * ap.AB_BINS // 256) * ap.AB_BINS \
        + lab[..., 2] * ap.AB_BINS // 256
    got = ap.colour_bins(img)
    assert got.dtype == np.uint16 and got.shape == (33, 65)
    np.testing.assert_array_equal(got, want)
    assert got.max() < ap.NBINS
    # grey images: lightness classes only, a and b at their neutral bins (128 of 256)
    grey = rng.integers(0, 256, (9, 7), dtype=np.uint8)
    g = ap.colour_bins(grey).astype(np.int64)
    assert np.all(g % ap.AB_BINS == 128 * ap.AB_BINS // 256)
    assert np.all((g // ap.AB_BINS) % ap.AB_BINS == 128 * ap.AB_BINS // 256)
    np.testing.assert_array_equal(g, ap.colour_bins(grey[..., None]))
    # red and green differ in class; two shades of one colour mostly not in chroma
    red, green = np.zeros((1, 1, 3), np.uint8), np.zeros((1, 1, 3), np.uint8)
    red[..., 2], green[..., 1] = 200, 200
    assert ap.colour_bins(red)[0, 0] != ap.colour_bins(green)[0, 0]
    with pytest.raises(InputError, match="uint8"):
        ap.colour_bins(img.astype(np.float32))


def test_colour_bins_at_the_backgrounds_light():
    """colour_bins(image, gain): the lightness taken back by the frame's light gain before binning, so the same
    scene lit brighter by g gives (nearly) the classes of the original with gain g, and far fewer changed
    classes than without it; gain 1 is the plain classes; a bad gain is refused."""
    rng = np.random.default_rng(SEED + 5)
    img = rng.integers(30, 170, (40, 60, 3), dtype=np.uint8)
    lab = cv2.cvtColor(img, cv2.COLOR_BGR2LAB)
    np.testing.assert_array_equal(ap.colour_bins(img, 1.0), ap.colour_bins(img))
    L, A, B = (lab[..., i].astype(np.float32) for i in range(3))
    g = np.float32(1.25)
    want = [np.clip(np.rint((L + 1) / g - 1), 0, 255), np.clip(np.rint((A - 128) / g + 128), 0, 255),
            np.clip(np.rint((B - 128) / g + 128), 0, 255)]
    for got, w in zip(ap.relit_lab(lab[..., 0], lab[..., 1], lab[..., 2], 1.25), want):
        np.testing.assert_array_equal(got, w)
    # the same colours 25 % brighter (lightness and chroma scaled alike, as a change of light does)
    bright = np.stack([np.rint((L + 1) * g - 1), np.rint((A - 128) * g + 128), np.rint((B - 128) * g + 128)],
                      axis=-1).clip(0, 255).astype(np.uint8)
    b_img = cv2.cvtColor(bright, cv2.COLOR_LAB2BGR)
    plain, relit = ap.colour_bins(b_img), ap.colour_bins(b_img, 1.25)
    base = ap.colour_bins(cv2.cvtColor(cv2.cvtColor(img, cv2.COLOR_BGR2LAB), cv2.COLOR_LAB2BGR))
    assert (relit != base).mean() < 0.5 * (plain != base).mean()
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError, match="gain"):
            ap.colour_bins(img, bad)


@pytest.mark.parametrize("H,W", [(31, 5), (32, 8), (33, 3), (70, 17)])
def test_plane_twin_is_the_packed_level_masks(H, W):
    """reference.colour_planes with the model's plane bits: plane g * LEVELS + j of camera c =
    pack_columns((levels[g, class] > j) & silhouette) (the kernel is tested against this twin in test_fitness)."""
    from clpfpso.reference import colour_planes
    rng = np.random.default_rng(SEED + H * W)
    m = ap.ColourModel(rng.integers(0, ap.LEVELS + 1, (ap.NGROUPS, ap.NBINS)))
    bins = rng.integers(0, ap.NBINS, (2, H, W)).astype(np.uint16)
    sil = (rng.random((2, H, W)) < 0.6).astype(np.uint8)
    sil[1] = 0
    got = colour_planes(bins, sil, m.plane_bits)
    assert got.shape == (2, ap.NGROUPS * ap.LEVELS, (H + 31) // 32, W) and got.dtype == np.uint32
    for c in range(2):
        lv = m.levels[:, bins[c]]
        want = np.stack([(lv[g] > j) & (sil[c] != 0) for g in range(ap.NGROUPS) for j in range(ap.LEVELS)])
        np.testing.assert_array_equal(got[c], pack_columns(want))
    assert not got[1].any() and got[0].any()
    # a neutral model's bits (all set): every plane is the silhouette
    full = colour_planes(bins, sil, ap.ColourModel.neutral().plane_bits)
    np.testing.assert_array_equal(full, np.repeat(pack_columns(sil)[:, None], ap.NGROUPS * ap.LEVELS, axis=1))


def test_model_from_counts_is_the_quantised_posterior():
    counts = np.zeros((ap.NGROUPS, ap.NBINS))
    for g in range(ap.NGROUPS - 1):          # each group but the skirt shows its own class only
        counts[g, 10 * g] = 500.0
    counts[1, 0] = 500.0                     # the torso also shows the pelvis's colour (a shirt and trousers alike)
    m = ap.ColourModel.from_counts(counts)
    assert m.pooled == (ap.NGROUPS - 1,)     # the skirt panel had no pixels
    assert m.levels.dtype == np.uint8 and m.levels.max() <= ap.LEVELS
    for g in (2, 3, 4, 5, 6):
        # its own class is its own; the unseen skirt takes the top level of every class
        assert m.levels[g, 10 * g] == ap.LEVELS and m.levels[ap.NGROUPS - 1, 10 * g] == ap.LEVELS
        assert all(m.levels[h, 10 * g] == 0 for h in range(ap.NGROUPS - 1) if h != g)
    # shared by pelvis and torso: the pelvis (all its pixels) at the top, the torso (half its pixels) below it
    # but far above a group that never showed the colour
    assert m.levels[0, 0] == ap.LEVELS and ap.LEVELS // 2 <= m.levels[1, 0] < ap.LEVELS
    assert m.levels[2:ap.NGROUPS - 1, 0].max() == 0
    assert np.all(m.levels[:, 5] == ap.LEVELS)  # a class nobody showed: no evidence against any group
    assert np.all(m.levels[ap.NGROUPS - 1] == ap.LEVELS)
    # nothing seen (a subject out of view or too small): every level at the top, a neutral term
    none = ap.ColourModel.from_counts(np.zeros((ap.NGROUPS, ap.NBINS)))
    assert none.pooled == tuple(range(ap.NGROUPS)) and np.all(none.levels == ap.LEVELS)
    with pytest.raises(InputError, match="counts"):
        ap.ColourModel.from_counts(-np.ones((ap.NGROUPS, ap.NBINS)))
    with pytest.raises(InputError, match="levels"):
        ap.ColourModel(np.full((ap.NGROUPS, ap.NBINS), ap.LEVELS + 1))


def test_a_shared_colour_is_no_evidence_between_the_groups_that_share_it():
    """A dress over the trunk and legs, a jacket with long sleeves: groups that show one colour alike all get
    the top level for it, so the term cannot prefer labelling those pixels with one of them rather than
    another; only a group that never showed it is penalised."""
    counts = np.zeros((ap.NGROUPS, ap.NBINS))
    dress = [0, 1, 5, 6]                 # pelvis, torso, thighs, shins
    counts[dress, 100] = [300, 900, 600, 400]
    counts[2, 200] = 150                 # the face
    counts[3, 100], counts[3, 200] = 200, 30   # upper arms: sleeves, a little skin
    counts[4, 200] = 120                 # forearms: skin
    m = ap.ColourModel.from_counts(counts)
    assert np.all(m.levels[dress, 100] == ap.LEVELS)
    assert m.levels[3, 100] == ap.LEVELS - 1   # 87 % of the sleeves' pixels: a little below
    assert m.levels[2, 100] == m.levels[4, 100] == 0
    assert m.levels[2, 200] == m.levels[4, 200] == ap.LEVELS and m.levels[0, 200] == 0


# ---- the colour term through the chain ---------------------------------------------------------------------
W, H, FOCAL = 160, 120, 200.0  # a person ~100 px tall: every part keeps pixels off its border
GROUP_BGR = [(40, 40, 200), (200, 60, 40), (140, 170, 220), (40, 200, 40), (200, 200, 40), (200, 40, 200),
             (30, 30, 30), (120, 120, 120)]


def _cameras(k=3):
    """Cameras around the subject at chest height, looking at the pelvis."""
    from clpfpso.camera import Camera
    return [Camera.look_at(f"c{i}", W, H, eye=(3500.0 * np.cos(a), 3500.0 * np.sin(a), 1400.0), target=(0, 0, 900),
                           focal_px=FOCAL) for i, a in enumerate(0.3 + 2 * np.pi * np.arange(k) / k)]


def _scene(body, cams, state):
    """Colour frames of ``state`` with each part group painted in its own colour, its silhouettes and bins."""
    seg = ap.segment_maps(body, cams, state, W, H)
    grp = np.append(np.asarray(ap.SEGMENT_GROUP), -1)[seg]
    img = np.full((len(cams), H, W, 3), 235, np.uint8)        # a light background
    for g, bgr in enumerate(GROUP_BGR):
        img[grp == g] = bgr
    return SimpleNamespace(silhouettes=(seg >= 0).astype(np.uint8), edge_dist=np.full((len(cams), H, W), 0.5,
                                                                                         np.float32),
                           colour_bins=np.stack([ap.colour_bins(i) for i in img]))


def _pose(body, arm_flex):
    s = np.zeros(26)
    s[2] = 900.0
    s[10] = s[14] = 0.5                        # arms away from the trunk,
    s[11] = s[15] = arm_flex                   # both shoulders' flexion,
    s[13] = s[17] = 0.5                        # elbows a little bent
    return np.clip(s, body.lower, body.upper)


def test_learned_model_gives_each_part_its_colour(dev):
    body = BodyModel()
    cams = _cameras()
    x = _pose(body, 0.6)
    obs = _scene(body, cams, x)
    m = ap.learn(body, cams, x, obs, (W, H))
    assert m.pooled == (ap.NGROUPS - 1,)  # every part shows itself; the body has no skirt panel
    for g in range(ap.NGROUPS - 1):
        k = int(ap.colour_bins(np.array([[GROUP_BGR[g]]], np.uint8))[0, 0])
        if m.counts[g].sum() >= ap.MIN_PIXELS:
            assert m.levels[g, k] >= ap.LEVELS - 1, ap.GROUPS[g]
            assert max(m.levels[h, k] for h in range(ap.NGROUPS - 1) if h != g) == 0, ap.GROUPS[g]
    with pytest.raises(InputError, match="colour_bins"):
        ap.learn(body, cams, x, SimpleNamespace(silhouettes=obs.silhouettes, edge_dist=obs.edge_dist), (W, H))
    # a subject a few pixels wide (parts the erosion would empty) still gets its colours, from all its pixels
    small = [c.resized(W // 4, H // 4) for c in cams]
    seg = ap.segment_maps(body, small, x, W // 4, H // 4)
    grp = np.append(np.asarray(ap.SEGMENT_GROUP), -1)[seg]
    img = np.full((3, H // 4, W // 4, 3), 235, np.uint8)
    for g, bgr in enumerate(GROUP_BGR):
        img[grp == g] = bgr
    tiny = SimpleNamespace(silhouettes=(seg >= 0).astype(np.uint8),
                           colour_bins=np.stack([ap.colour_bins(i) for i in img]))
    mt = ap.learn(body, small, x, tiny, (W // 4, H // 4))
    k = int(ap.colour_bins(np.array([[GROUP_BGR[1]]], np.uint8))[0, 0])
    # the torso's colour is the torso's (fewer pixels: the prior keeps it a little less sure)
    assert 1 not in mt.pooled and mt.levels[1, k] >= ap.LEVELS - 1
    assert all(mt.levels[h, k] == 0 for h in range(ap.NGROUPS - 1) if h not in (1,) + mt.pooled)


def test_colour_term_prefers_the_pose_whose_parts_show_their_colours(dev):
    """The forearms held in front of the trunk fit the silhouette of the trunk in several poses; the colour
    term (alone: w1 = w2 = 0) tells the true one, where the forearms cover the pixels painted in their
    colour, from poses that put them elsewhere inside the same silhouette; without it (w3 = 0) the shape-only
    term cannot prefer the truth by colour."""
    body = BodyModel()
    cams = _cameras()
    truth = _pose(body, 0.6)
    obs = _scene(body, cams, truth)
    m = ap.learn(body, cams, truth, obs, (W, H))
    others = np.stack([_pose(body, f) for f in (0.2, 0.35, 0.9, 1.1)])
    ev = FitnessEvaluator(dev, body, cams, (W, H), w1=0.0, w2=0.0, w3=1.0)
    ev.set_colour_model(m)
    ev.set_observation(obs)
    f = ev.evaluate(np.vstack([truth[None], others]))
    assert np.all(f[0] < f[1:]), f
    t = ev.terms(np.vstack([truth[None], others]))
    f3 = t["colour"] / (ap.LEVELS * np.maximum(t["overlap"], 1))
    assert np.all(f3[0] > 0.9)
    # without a model the term is 1 for every pose (nothing learned: no preference)
    ev.set_colour_model(None)
    ev.set_observation(obs)
    assert np.all(ev.evaluate(np.vstack([truth[None], others])) == 0.0)
    with pytest.raises(InputError, match="w3"):
        FitnessEvaluator(dev, body, cams, (W, H)).set_colour_model(m)
    with pytest.raises(InputError, match="w3"):
        FitnessEvaluator(dev, body, cams, (W, H), w3=-1.0)

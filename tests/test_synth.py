"""Synthetic sequences: they load, their ground truth lies in the rendered silhouettes, they are deterministic."""
from __future__ import annotations

import hashlib
import json

import cv2
import numpy as np
import pytest

from clpfpso.camera import load_calibration
from clpfpso.sequence import load_sequence
from clpfpso.synth import make_sequence
from clpfpso.synth.rig import default_rig, parse_calib_error, perturb_cameras

W, H = 160, 90


def _foreground(img, bg, thresh=30):
    d = np.abs(img.astype(np.int16) - bg.astype(np.int16)).max(axis=2)
    return d > thresh


def _inside_fraction(seq):
    hits = total = 0
    for i in range(seq.n_frames):
        for cam, img, bg in zip(seq.cameras, seq.frames(i), seq.backgrounds):
            fg = cv2.dilate(_foreground(img, bg).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
            uv = cam.project(seq.ground_truth[i])
            for u, v in uv:
                total += 1
                x, y = int(round(u)), int(round(v))
                hits += bool(0 <= x < W and 0 <= y < H and fg[y, x])
    return hits / total


@pytest.mark.parametrize("tsai, seed", [(False, 3), (True, 5)])
def test_ground_truth_inside_rendered_silhouettes(tmp_path, tsai, seed):
    out = make_sequence(tmp_path / "s", clip="walk", frames=4, width=W, height=H, seed=seed, tsai=tsai)
    seq = load_sequence(out)
    assert seq.n_frames == 4 and len(seq.cameras) == 4
    assert {c.model for c in seq.cameras} == {"tsai" if tsai else "opencv"}
    assert seq.init_frame == 0 and seq.body is not None
    frac = _inside_fraction(seq)
    assert frac >= 0.95, frac
    # the silhouette is a person, not noise: a few hundred pixels at this size, and the clean background
    # differs from a frame only around the person
    fg = _foreground(seq.frames(0)[0], seq.backgrounds[0])
    assert 30 < fg.sum() < 0.2 * W * H


def test_body_json_matches_the_skeleton(tmp_path):
    out = make_sequence(tmp_path / "s", frames=1, width=W, height=H, seed=0)
    seq = load_sequence(out)
    J = seq.init_joints
    d = seq.body.dims
    np.testing.assert_allclose(d["luleg_length"], np.linalg.norm(J[9] - J[10]), rtol=1e-6)
    np.testing.assert_allclose(d["llarm_length"], np.linalg.norm(J[4] - J[5]), rtol=1e-6)
    assert d["luleg_r1"] == 75.0                    # radii are the renderer's, not the default's


def _digest(folder):
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(p.relative_to(folder).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def test_same_seed_same_files_other_seed_differs(tmp_path):
    kw = dict(clip="turn", frames=3, width=W, height=H, shadows=True, holes=True, occluder=True, video=False)
    a = make_sequence(tmp_path / "a", seed=7, **kw)
    b = make_sequence(tmp_path / "b", seed=7, **kw)
    c = make_sequence(tmp_path / "c", seed=8, **kw)
    assert _digest(a) == _digest(b)
    assert _digest(a) != _digest(c)
    meta = json.loads((a / "sequence.json").read_text())["meta"]
    assert meta["occluder"] is not None and meta["holes"] and meta["shadows"]
    load_sequence(a)


def test_calibration_error_changes_only_the_saved_calibration(tmp_path):
    clean = make_sequence(tmp_path / "a", frames=2, width=W, height=H, seed=5)
    bad = make_sequence(tmp_path / "b", frames=2, width=W, height=H, seed=5, calib_error="20mm,0.5deg")
    for k in (1, 2, 3, 4):
        assert (clean / f"c{k}" / "000001.png").read_bytes() == (bad / f"c{k}" / "000001.png").read_bytes()
    ca, cb = load_calibration(clean / "calibration.json"), load_calibration(bad / "calibration.json")
    for x, y in zip(ca, cb):
        np.testing.assert_allclose(np.linalg.norm(x.center - y.center), 20.0, rtol=1e-9)
        ang = np.degrees(np.arccos(np.clip((np.trace(x.R.T @ y.R) - 1) / 2, -1, 1)))
        np.testing.assert_allclose(ang, 0.5, rtol=1e-6)
    assert parse_calib_error("3") == (3.0, 0.0) and parse_calib_error("0.2deg") == (0.0, 0.2)
    with pytest.raises(Exception, match="calib-error"):
        parse_calib_error("3 furlongs")
    assert perturb_cameras(default_rig(W, H), 0.0, 0.0)[0].R.tolist() == default_rig(W, H)[0].R.tolist()


def test_rig_pairs_are_perpendicular():
    cams = default_rig(W, H, seed=0)
    axes = [c.R[2, :2] / np.linalg.norm(c.R[2, :2]) for c in cams]   # horizontal viewing directions
    assert np.dot(axes[0], axes[1]) < -0.95 and np.dot(axes[2], axes[3]) < -0.95   # pairs face each other
    assert abs(np.dot(axes[0], axes[2])) < 0.2                                    # pairs perpendicular


def test_video_output_loads(tmp_path):
    out = make_sequence(tmp_path / "v", frames=3, width=W, height=H, seed=1, video=True)
    seq = load_sequence(out)
    meta = json.loads((out / "sequence.json").read_text())["meta"]
    if "video_fallback" in meta:
        pytest.skip(meta["video_fallback"])
    assert seq.views[0].kind == "video" and seq.n_frames == 3
    assert _inside_fraction(seq) >= 0.9              # lossy codec at 160x90: a little slack


# ----- model mismatch --------------------------------------------------------------------------------------
WS, HS = 96, 64


def _bones(J):
    from clpfpso.synth.deepmimic import JOINT_NAMES
    ix = {n: i for i, n in enumerate(JOINT_NAMES)}
    pairs = {"luleg": ("lhip", "lknee"), "llleg": ("lknee", "lankle"), "ruleg": ("rhip", "rknee"),
             "rlleg": ("rknee", "rankle"), "luarm": ("lshoulder", "lelbow"), "llarm": ("lelbow", "lwrist"),
             "ruarm": ("rshoulder", "relbow"), "rlarm": ("relbow", "rwrist"), "head": ("thorax", "head"),
             "hip_width": ("lhip", "rhip"), "shoulder_width": ("lshoulder", "rshoulder")}
    return {k: np.linalg.norm(J[:, ix[a]] - J[:, ix[b]], axis=-1) for k, (a, b) in pairs.items()}


def test_shape_jitter_scales_the_ground_truth_skeleton_within_bounds(tmp_path):
    kw = dict(clip="walk", frames=2, width=WS, height=HS, video=False)
    plain = load_sequence(make_sequence(tmp_path / "p", seed=4, **kw)).ground_truth
    a = make_sequence(tmp_path / "a", seed=4, shape_jitter=0.15, **kw)
    b = make_sequence(tmp_path / "b", seed=4, shape_jitter=0.15, **kw)
    c = make_sequence(tmp_path / "c", seed=5, shape_jitter=0.15, **kw)
    assert (a / "joints.csv").read_bytes() == (b / "joints.csv").read_bytes()      # reproducible from the seed
    assert (a / "joints.csv").read_bytes() != (c / "joints.csv").read_bytes()
    seq = load_sequence(a)
    meta = json.loads((a / "sequence.json").read_text())["meta"]["model_mismatch"]["shape_scales"]
    r0, r1 = _bones(plain), _bones(seq.ground_truth)
    ratios = {k: r1[k] / r0[k] for k in r0}
    for k, v in ratios.items():
        assert np.all((v >= 0.85 - 1e-4) & (v <= 1.15 + 1e-4)), (k, v)    # joints.csv keeps 1 um
        want = meta["length"][k]
        np.testing.assert_allclose(v, want, rtol=1e-4)                       # the recorded factor is the truth
    assert max(abs(v[0] - 1.0) for v in ratios.values()) > 0.03                # it did change the body
    assert all(0.85 <= f <= 1.15 for f in meta["radius"].values())
    # longer or shorter legs: the root height follows, the stance foot stays on the floor
    low0, low1 = plain[..., 2].min(axis=1), seq.ground_truth[..., 2].min(axis=1)
    np.testing.assert_allclose(low1, low0, atol=15.0)
    # without mismatch a body.json is still written, sized to the jittered skeleton
    np.testing.assert_allclose(seq.body.dims["luleg_length"], r1["luleg"][0], rtol=1e-6)
    with pytest.raises(Exception, match="shape_jitter"):
        make_sequence(tmp_path / "x", seed=4, shape_jitter=0.7, **kw)


def test_mismatch_sequence_gives_only_the_first_pose(tmp_path):
    kw = dict(clip="walk+kick", frames=3, width=WS, height=HS, mismatch=True, video=False)
    a = make_sequence(tmp_path / "a", seed=2, **kw)
    b = make_sequence(tmp_path / "b", seed=2, **kw)
    assert _digest(a) == _digest(b)
    assert not (a / "body.json").exists()
    obj = json.loads((a / "sequence.json").read_text())
    assert "body" not in obj and obj["init"] == {"frame": 0, "joints": "init.csv"}
    seq = load_sequence(a)
    assert seq.body is None and seq.init_frame == 0 and seq.n_frames == 3
    np.testing.assert_array_equal(seq.init_joints, seq.ground_truth[0])
    init_rows = (a / "init.csv").read_text().splitlines()
    gt_rows = (a / "joints.csv").read_text().splitlines()
    assert init_rows == [r for r in gt_rows if r.split(",")[0] in ("frame", "0")]
    m = obj["meta"]["model_mismatch"]
    assert m["mismatch"] and m["shape_jitter"] == 0.15 and m["clothing"] == "loose" and not m["body_json"]
    assert {"shape_scales", "outfit", "prop", "cameras"} <= set(m)
    assert m["prop"]["clearance_mm"] >= m["prop"]["half_size_mm"] + 350.0
    # the jittered cameras still see the whole subject
    for cam in seq.cameras:
        uv = cam.project(seq.ground_truth.reshape(-1, 3))
        assert np.all(np.isfinite(uv)) and uv[:, 0].min() > 0 and uv[:, 0].max() < WS - 1
        assert uv[:, 1].min() > 0 and uv[:, 1].max() < HS - 1


def test_jittered_rig_varies_placement_and_sees_the_capture_volume():
    from clpfpso.synth.rig import JITTER_DISTANCE, JITTER_HEIGHT, JITTER_ROOM_HALF, capture_volume, jittered_rig
    for seed in (0, 1, 2):
        cams, info = jittered_rig(W, H, seed=seed)
        assert [c.name for c in cams] == ["c1", "c2", "c3", "c4"]
        for c, i in zip(cams, info):
            ctr = c.center
            assert JITTER_HEIGHT[0] <= ctr[2] <= JITTER_HEIGHT[1]
            assert JITTER_DISTANCE[0] - 1e-6 <= np.hypot(*ctr[:2]) <= JITTER_DISTANCE[1] + 1e-6
            assert np.all(np.abs(ctr[:2]) < JITTER_ROOM_HALF)
            assert c.dist[0] != 0.0                                  # lens distortion stays on
            uv = c.project(capture_volume())
            assert np.all(np.isfinite(uv)) and uv.min() >= 0 and uv[:, 0].max() < W and uv[:, 1].max() < H
            np.testing.assert_allclose(ctr, i["center_mm"], atol=0.1)
        heights = [c.center[2] for c in cams]
        assert max(heights) - min(heights) > 100.0                    # not the tidy studio
    assert jittered_rig(W, H, seed=3)[1] == jittered_rig(W, H, seed=3)[1]


def test_loose_clothing_enlarges_the_silhouette():
    from clpfpso.synth import deepmimic, mismatch, render
    hum = deepmimic.load_humanoid()
    motion = deepmimic.plan_motion("walk", 12)
    fk = deepmimic.forward_kinematics(hum, motion.poses)
    cams = default_rig(W, H, seed=0)
    look = render.random_appearance(np.random.default_rng(0))
    kinds = set()
    for seed in range(24):
        o = mismatch.draw_outfit(np.random.default_rng(seed), look)[0]
        kinds |= {o.bottom, o.top, o.sleeves, o.hair}
    assert {"skirt", "dress", "wide_trousers", "loose_shirt", "jacket", "wide_short", "wide_long", "big",
            "long"} <= kinds
    for seed in range(6):
        outfit, dressed = mismatch.draw_outfit(np.random.default_rng(seed), look)
        i = 2 * seed
        body = render.person_primitives(fk, i)
        clothes = mismatch.garment_primitives(fk, i, outfit)
        assert {p[0] for p in clothes} >= {"top", "hair_loose"}
        for cam in cams:
            m0, m1 = np.zeros((H, W), np.uint8), np.zeros((H, W), np.uint8)
            img = np.zeros((H, W, 3), np.uint8)
            render.draw_scene(img, cam, body, look, None, person_mask=m0)
            render.draw_scene(img, cam, body + clothes, dressed, None, person_mask=m1)
            a0, a1 = int((m0 > 0).sum()), int((m1 > 0).sum())
            assert a1 > 1.1 * a0, (seed, cam.name, a0, a1)
            assert np.all(m1[m0 > 0] > 0)                             # clothes cover the body, add to it
            assert a1 < 2.5 * a0                                      # a person in clothes, not a blob


def test_prop_is_drawn_near_the_path(tmp_path):
    kw = dict(clip="turn", frames=2, width=WS, height=HS, seed=6, video=False)
    a = make_sequence(tmp_path / "a", **kw)
    b = make_sequence(tmp_path / "b", prop=True, **kw)
    info = json.loads((b / "sequence.json").read_text())["meta"]["model_mismatch"]["prop"]
    assert info["kind"] in ("pole", "chair") and np.hypot(*info["xy_mm"]) < 2200.0
    assert info["half_size_mm"] + 350.0 <= info["clearance_mm"] <= info["half_size_mm"] + 750.0
    changed = [k for k in (1, 2, 3, 4)
               if (a / "bg" / f"c{k}.png").read_bytes() != (b / "bg" / f"c{k}.png").read_bytes()]
    assert len(changed) >= 3                                          # it stands in the scene, seen by the cameras
    assert (a / "body.json").exists() and (b / "body.json").exists()


def test_colour_cast_scales_each_cameras_channels_by_its_gains(tmp_path):
    """colour_cast: every camera's frames and background are the uncast ones times that camera's BGR gains
    (before the sensor noise, so within the noise and rounding), the gains are recorded and differ between
    cameras, 0 leaves the files as they were, and a bad value is refused."""
    from clpfpso.errors import InputError
    kw = dict(clip="walk", frames=1, width=WS, height=HS, seed=4, video=False)
    plain = make_sequence(tmp_path / "plain", **kw)
    assert _digest(make_sequence(tmp_path / "zero", colour_cast=0.0, **kw)) == _digest(plain)
    cast = make_sequence(tmp_path / "cast", colour_cast=0.2, **kw)
    gains = json.loads((cast / "sequence.json").read_text())["meta"]["model_mismatch"]["colour_cast"]["gains_bgr"]
    a, b = load_sequence(plain), load_sequence(cast)
    assert len({tuple(g) for g in gains.values()}) == 4
    for cam, fa, fb, ba, bb in zip(a.cameras, a.frames(0), b.frames(0), a.backgrounds, b.backgrounds):
        g = np.asarray(gains[cam.name])
        assert np.all((g >= 0.8) & (g <= 1.2))
        for x, y in ((fa, fb), (ba, bb)):
            ok = (x > 20) & (x < 200)                        # away from black and from clipping
            ratios = [y[..., ch][ok[..., ch]].astype(float).sum() / x[..., ch][ok[..., ch]].astype(float).sum()
                      for ch in range(3)]
            np.testing.assert_allclose(ratios, g, atol=0.01)
    for bad in (-0.1, 0.5, True, "0.1"):
        with pytest.raises(InputError, match="colour_cast"):
            make_sequence(tmp_path / "bad", colour_cast=bad, **kw)


def test_light_ramp_brightens_the_scene_over_the_sequence(tmp_path):
    """light_ramp r: the first frame and the backgrounds are those without it, the last frame's light is 1 + r
    times (within the sensor noise and rounding); it is recorded, and a bad value is refused."""
    from clpfpso.errors import InputError
    kw = dict(clip="walk", frames=2, width=WS, height=HS, seed=4, video=False)
    a = load_sequence(make_sequence(tmp_path / "plain", **kw))
    out = make_sequence(tmp_path / "ramp", light_ramp=0.25, **kw)
    b = load_sequence(out)
    assert json.loads((out / "sequence.json").read_text())["meta"]["model_mismatch"]["light_ramp"] == 0.25
    for i in range(4):
        np.testing.assert_array_equal(a.backgrounds[i], b.backgrounds[i])
        np.testing.assert_array_equal(a.frames(0)[i], b.frames(0)[i])
        x, y = a.frames(1)[i].astype(float), b.frames(1)[i].astype(float)
        ok = (x > 20) & (x < 180)
        assert abs(y[ok].sum() / x[ok].sum() - 1.25) < 0.01
    for bad in (0.5, -0.5, False, None):
        with pytest.raises(InputError, match="light_ramp"):
            make_sequence(tmp_path / "bad", light_ramp=bad, **kw)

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

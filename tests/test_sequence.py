"""Sequence folders: round trips and the specific error of each malformed input."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from clpfpso.camera import Camera, save_calibration
from clpfpso.errors import InputError
from clpfpso.sequence import (JOINT_NAMES, SequenceError, load_sequence, read_joints_csv, write_joints_csv)

W, H, N = 34, 18, 5   # not powers of two; even, because video codecs round odd sizes


def _cams():
    return [Camera.look_at(f"c{k}", W, H, (3000.0 * np.cos(a), 3000.0 * np.sin(a), 2000.0), (0, 0, 900), 30.0)
            for k, a in enumerate((0.3, 1.9), start=1)]


def _joints(rng, n=N):
    return rng.normal(0, 300, (n, 15, 3)) + np.array([0, 0, 1000.0])


def _make(tmp_path, rng, *, first=0, n=N, masks=True, video=False):
    """A valid two-camera sequence folder; returns (folder, ground truth)."""
    save_calibration(_cams(), tmp_path / "calibration.json")
    views = []
    for cam in ("c1", "c2"):
        if video:
            w = cv2.VideoWriter(str(tmp_path / f"{cam}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (W, H))
            assert w.isOpened()
            for i in range(n):
                w.write(np.full((H, W, 3), 10 * i, np.uint8))
            w.release()
            views.append({"camera": cam, "video": f"{cam}.avi"})
        else:
            (tmp_path / cam).mkdir()
            for i in range(n):
                cv2.imwrite(str(tmp_path / cam / f"{first + i:04d}.png"), rng.integers(0, 255, (H, W, 3), np.uint8))
            views.append({"camera": cam, "frames": f"{cam}/%04d.png"})
        (tmp_path / "bg").mkdir(exist_ok=True)
        cv2.imwrite(str(tmp_path / "bg" / f"{cam}.png"), np.zeros((H, W, 3), np.uint8))
        if masks:
            (tmp_path / f"m{cam}").mkdir()
            for i in range(n):
                cv2.imwrite(str(tmp_path / f"m{cam}" / f"{i}.png"), (rng.random((H, W)) > 0.5).astype(np.uint8) * 255)
    gt = _joints(rng, n)
    gt[0, 4] = np.nan          # frame 0 incomplete -> init comes from frame 1
    write_joints_csv(tmp_path / "joints.csv", np.arange(n), gt)
    seq = {"fps": 25, "calibration": "calibration.json", "views": views, "ground_truth": "joints.csv",
           "background": {"c1": "bg/c1.png", "c2": "bg/c2.png"}}
    if masks:
        seq["masks"] = [{"camera": c, "frames": f"m{c}/%d.png"} for c in ("c2", "c1")]  # order by name match
    (tmp_path / "sequence.json").write_text(json.dumps(seq))
    return tmp_path, gt


def _edit(folder, **changes):
    p = folder / "sequence.json"
    d = json.loads(p.read_text())
    for k, v in changes.items():
        if v is None:
            d.pop(k, None)
        else:
            d[k] = v
    p.write_text(json.dumps(d))


def test_joint_csv_round_trip_with_missing_joints_and_frames(tmp_path):
    rng = np.random.default_rng(11)
    J = _joints(rng, 4)
    J[1, 3] = np.nan
    frames = np.array([0, 2, 7, 8])
    write_joints_csv(tmp_path / "j.csv", frames, J)
    f2, J2 = read_joints_csv(tmp_path / "j.csv")
    assert f2.tolist() == frames.tolist()
    np.testing.assert_allclose(J2, J, atol=5e-4, equal_nan=True)   # 3 decimals written
    assert np.isnan(J2[1, 3]).all() and np.isfinite(J2[1, 2]).all()


def test_load_valid_sequence(tmp_path):
    rng = np.random.default_rng(12)
    folder, gt = _make(tmp_path, rng, first=1)         # numbering starts at 1: frame 0 = file 0001
    s = load_sequence(folder)
    assert s.n_frames == N and s.fps == 25.0 and s.camera_names == ["c1", "c2"]
    assert [(c.width, c.height) for c in s.cameras] == [(W, H)] * 2
    imgs = s.frames(2)
    assert len(imgs) == 2 and imgs[0].shape == (H, W, 3) and imgs[0].dtype == np.uint8
    np.testing.assert_array_equal(imgs[1], cv2.imread(str(folder / "c2" / "0003.png")))
    m = s.masks(3)
    assert m[0].dtype == bool and m[0].shape == (H, W)
    np.testing.assert_array_equal(m[1], cv2.imread(str(folder / "mc2" / "3.png"), 0) > 127)
    assert s.ground_truth.shape == (N, 15, 3)
    np.testing.assert_allclose(s.ground_truth, gt, atol=5e-4, equal_nan=True)
    assert s.init_frame == 1
    np.testing.assert_allclose(s.init_joints, gt[1], atol=5e-4)
    assert len(s.backgrounds) == 2 and s.body is None
    got = [i for i, fr in s.iter_frames(1, 4)]
    assert got == [1, 2, 3]


def test_video_views_iterate_sequentially(tmp_path):
    rng = np.random.default_rng(13)
    folder, _ = _make(tmp_path, rng, masks=False, video=True)
    s = load_sequence(folder)
    assert s.n_frames == N and not s.has_masks
    means = [float(fr[0].mean()) for _, fr in s.iter_frames()]
    assert np.all(np.diff(means) > 5)                   # frames come in order (10 grey levels apart)
    assert abs(float(s.frames(3)[1].mean()) - means[3]) < 2   # random access seeks


def test_init_file_and_body(tmp_path):
    rng = np.random.default_rng(14)
    folder, gt = _make(tmp_path, rng)
    from clpfpso.body import BodyModel
    BodyModel().save(folder / "body.json")
    write_joints_csv(folder / "init.csv", [2], gt[2:3])
    _edit(folder, init={"frame": 2, "joints": "init.csv"}, body="body.json")
    s = load_sequence(folder)
    assert s.init_frame == 2 and isinstance(s.body, BodyModel)
    np.testing.assert_allclose(s.init_joints, gt[2], atol=5e-4)


@pytest.mark.parametrize("case, expect", [
    ("no_sequence_json", "sequence.json not found"),
    ("bad_json", "not valid JSON"),
    ("missing_calibration", "calibration file 'nope.json' not found"),
    ("unknown_camera", "camera 'c9' is not in the calibration"),
    ("frame_count", "has 4 frames"),
    ("mask_count", "mask frames"),
    ("image_size", "calibration camera 'c1' is 34x18"),
    ("gap", "number 2 is missing"),
    ("missing_folder", "not found"),
    ("bad_pattern", "exactly one %d"),
    ("bg_missing_camera", "missing ['c2']"),
    ("gt_out_of_range", "outside the sequence"),
    ("init_incomplete", "lacks joint(s) lelbow"),
    ("no_init", "no initial pose"),
    ("bad_fps", "must be a number > 0"),
])
def test_malformed_sequence_errors(tmp_path, case, expect):
    rng = np.random.default_rng(15)
    folder, gt = _make(tmp_path, rng)
    field = None
    if case == "no_sequence_json":
        (folder / "sequence.json").unlink()
    elif case == "bad_json":
        (folder / "sequence.json").write_text("{\"fps\": 25,")
    elif case == "missing_calibration":
        _edit(folder, calibration="nope.json")
        field = "calibration"
    elif case == "unknown_camera":
        d = json.loads((folder / "sequence.json").read_text())
        d["views"][1]["camera"] = "c9"
        (folder / "sequence.json").write_text(json.dumps(d))
        field = "views[1].camera"
    elif case == "frame_count":
        (folder / "c2" / f"{N - 1:04d}.png").unlink()
        field = "views[1]"
    elif case == "mask_count":
        (folder / "mc1" / f"{N - 1}.png").unlink()
        field = "masks"
    elif case == "image_size":
        for i in range(N):
            cv2.imwrite(str(folder / "c1" / f"{i:04d}.png"), np.zeros((H + 1, W, 3), np.uint8))
        field = "views[0].frames"
    elif case == "gap":
        (folder / "c1" / "0002.png").unlink()
    elif case == "missing_folder":
        d = json.loads((folder / "sequence.json").read_text())
        d["views"][0]["frames"] = "nowhere/%04d.png"
        (folder / "sequence.json").write_text(json.dumps(d))
    elif case == "bad_pattern":
        d = json.loads((folder / "sequence.json").read_text())
        d["views"][0]["frames"] = "c1/%04d_%d.png"
        (folder / "sequence.json").write_text(json.dumps(d))
    elif case == "bg_missing_camera":
        _edit(folder, background={"c1": "bg/c1.png"})
        field = "background"
    elif case == "gt_out_of_range":
        write_joints_csv(folder / "joints.csv", [0, N], gt[:2])
    elif case == "init_incomplete":
        write_joints_csv(folder / "init.csv", [0], gt[0:1])      # gt[0] lacks lelbow
        _edit(folder, init={"frame": 0, "joints": "init.csv"})
    elif case == "no_init":
        _edit(folder, ground_truth=None)
        field = "init"
    elif case == "bad_fps":
        _edit(folder, fps=0)
        field = "fps"
    with pytest.raises(SequenceError) as ei:
        load_sequence(folder)
    assert expect in str(ei.value)
    assert isinstance(ei.value, InputError)
    assert ei.value.path is not None
    if field:
        assert ei.value.field == field


@pytest.mark.parametrize("text, expect, line", [
    ("frame,joint,x,y,z\n0,pelvis,1,2,3\n0,pelvis,1,2,3\n", "duplicate row", 3),
    ("frame,joint,x,y,z\n0,nose,1,2,3\n", "unknown joint 'nose'", 2),
    ("frame,joint,x,y,z\n0,head,1,abc,3\n", "y must be a number", 2),
    ("frame,joint,x,y,z\n0,head,1,nan,3\n", "must be finite", 2),
    ("frame,joint,x,y,z\n1.5,head,1,2,3\n", "frame must be an integer", 2),
    ("frame,joint,x,y,z\n-1,head,1,2,3\n", "frame must be >= 0", 2),
    ("frame,joint,x,y,z\n0,head,1,2\n", "expected 5 columns", 2),
    ("0,head,1,2,3\n", "expected the header", 1),
    ("", "empty joint file", None),
])
def test_joint_csv_errors(tmp_path, text, expect, line):
    p = tmp_path / "j.csv"
    p.write_text(text)
    with pytest.raises(SequenceError) as ei:
        read_joints_csv(p)
    msg = str(ei.value)
    assert expect in msg and str(p) in msg
    if line is not None:
        assert f"line {line}:" in msg


def test_csv_subset_and_names(tmp_path):
    p = tmp_path / "j.csv"
    p.write_text("frame,joint,x,y,z\n\n3,rankle,1,2,3\n")
    f, J = read_joints_csv(p)
    assert f.tolist() == [3]
    assert np.isnan(J[0, :14]).all()
    np.testing.assert_array_equal(J[0, JOINT_NAMES.index("rankle")], [1, 2, 3])


def test_unknown_keys_warn_and_are_ignored(tmp_path):
    folder, gt = _make(tmp_path, np.random.default_rng(16))
    _edit(folder, ground_truh="joints.csv")
    with pytest.warns(UserWarning, match="unknown key.*ground_truh"):
        s = load_sequence(folder)
    assert s.n_frames == N


def test_all_nan_row_is_a_missing_joint(tmp_path):
    p = tmp_path / "j.csv"
    p.write_text("frame,joint,x,y,z\n0,head,nan,nan,nan\n0,pelvis,1,2,3\n")
    frames, J = read_joints_csv(p)
    assert list(frames) == [0] and np.isnan(J[0, 2]).all() and np.allclose(J[0, 0], [1, 2, 3])

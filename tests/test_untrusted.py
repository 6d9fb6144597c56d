"""Untrusted sequence folders: paths that lead out of the folder, oversized images and videos, absurd frame
numbers, and no pickle anywhere (issue 13 item 4).  Fuzzing of the parsers: tests/test_fuzz.py."""
from __future__ import annotations

import json
import os
import re
import shutil
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_sequence import _edit, _make

from clpfpso.cli import main
from clpfpso.errors import InputError
from clpfpso.sequence import (MAX_FRAMES, MAX_SIDE, SequenceError, image_header_size, load_sequence,
                              read_joints_csv)


@pytest.fixture
def folder(tmp_path):
    """A valid sequence folder ``tmp_path/seq`` and an ``tmp_path/elsewhere`` folder beside it."""
    (tmp_path / "seq").mkdir()
    seq, _ = _make(tmp_path / "seq", np.random.default_rng(5))
    (tmp_path / "elsewhere").mkdir()
    return seq


def _move_out(seq: Path, rel: str) -> str:
    """Move ``seq/rel`` (file or folder) to ``elsewhere/`` and return the path to it relative to ``seq``."""
    dst = seq.parent / "elsewhere" / Path(rel).name
    shutil.move(str(seq / rel), str(dst))
    return os.path.relpath(dst, seq)


def _views(seq, key="views"):
    return json.loads((seq / "sequence.json").read_text())[key]


# each case: (field named by the error, a function editing the folder so that this field leads outside it)
def _calibration(seq):
    _edit(seq, calibration=_move_out(seq, "calibration.json"))


def _ground_truth_absolute(seq):
    _edit(seq, ground_truth=str((seq.parent / "elsewhere" / "j.csv").resolve()))
    shutil.copy(seq / "joints.csv", seq.parent / "elsewhere" / "j.csv")


def _background(seq):
    _edit(seq, background={"c1": _move_out(seq, "bg/c1.png"), "c2": "bg/c2.png"})


def _views_folder(seq):
    v = _views(seq)
    v[1]["frames"] = _move_out(seq, "c2") + "/%04d.png"
    _edit(seq, views=v)


def _views_folder_symlink(seq):
    out = _move_out(seq, "c1")
    os.symlink(out, seq / "c1")  # the pattern still reads "c1/%04d.png": the link must be resolved


def _frame_file_symlink(seq):
    out = _move_out(seq, "c2/0003.png")
    os.symlink(os.path.relpath(seq.parent / "elsewhere" / "0003.png", seq / "c2"), seq / "c2" / "0003.png")
    assert out


def _mask_folder(seq):
    m = _views(seq, "masks")
    m[0]["frames"] = "../elsewhere/mc2/%d.png"
    _move_out(seq, "mc2")
    _edit(seq, masks=m)


def _init_joints(seq):
    _edit(seq, init={"frame": 1, "joints": "../elsewhere/joints.csv"})
    shutil.copy(seq / "joints.csv", seq.parent / "elsewhere" / "joints.csv")


def _body_symlink(seq):
    from clpfpso.body import BodyModel
    BodyModel().save(seq.parent / "elsewhere" / "body.json")
    os.symlink(seq.parent / "elsewhere" / "body.json", seq / "body.json")
    _edit(seq, body="body.json")


CASES = [("calibration", _calibration), ("ground_truth", _ground_truth_absolute), ("background.c1", _background),
         ("views[1].frames", _views_folder), ("views[0].frames", _views_folder_symlink),
         ("views[1].frames", _frame_file_symlink), ("masks[0].frames", _mask_folder), ("init.joints", _init_joints),
         ("body", _body_symlink)]


@pytest.mark.parametrize("field,edit", CASES, ids=[f"{f}-{e.__name__.strip('_')}" for f, e in CASES])
def test_paths_leading_out_of_the_folder_are_refused_unless_allowed(folder, field, edit):
    load_sequence(folder)  # valid before the edit
    edit(folder)
    with pytest.raises(SequenceError) as e:
        load_sequence(folder)
    msg = str(e.value)
    assert e.value.field == field and "outside the sequence folder" in msg and "--allow-outside" in msg
    assert "\n" not in msg and str(folder / "sequence.json") in msg
    seq = load_sequence(folder, allow_outside=True)  # the same folder loads when the user allows it
    assert seq.n_frames == 5


def test_symlinks_that_stay_inside_and_dotdot_back_in_are_fine(folder):
    os.symlink("joints.csv", folder / "gt_link.csv")
    _edit(folder, ground_truth="gt_link.csv", calibration=f"../{folder.name}/calibration.json")
    assert load_sequence(folder).ground_truth.shape == (5, 15, 3)


@pytest.mark.parametrize("command", ["track", "evaluate"])
def test_cli_refuses_an_outside_path_in_one_line_and_allow_outside_passes_that_check(folder, command, capsys):
    _ground_truth_absolute(folder)
    out = folder.parent / "out"
    argv = ["track", str(folder), "--out", str(out)] if command == "track" else \
        ["evaluate", str(folder / "joints.csv"), str(folder)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"clpfpso {command}: error: ") and "field 'ground_truth'" in err and "\n" not in err
    if command == "evaluate":  # evaluating the ground truth against itself: 0 mm once the path is allowed
        assert main(argv + ["--allow-outside", "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["mean_mm"] == pytest.approx(0.0, abs=1e-3)


def test_export_refuses_a_sequence_body_outside_its_folder(tmp_path, capsys):
    from clpfpso.body import BodyModel
    from clpfpso.export import load_result
    from clpfpso.sequence import write_joints_csv
    seq, res = tmp_path / "seq", tmp_path / "res"
    seq.mkdir(), res.mkdir(), (tmp_path / "elsewhere").mkdir()
    BodyModel().save(tmp_path / "elsewhere" / "body.json")
    (seq / "sequence.json").write_text(json.dumps({"body": "../elsewhere/body.json"}))
    write_joints_csv(res / "poses.csv", [0], np.random.default_rng(2).normal(0, 500, (1, 15, 3)))
    (res / "report.json").write_text(json.dumps({"settings": {"sequence": str(seq), "fps": 25}}))
    with pytest.raises(SequenceError, match="outside the sequence folder") as e:
        load_result(res)
    assert e.value.field == "body"
    assert "elsewhere" in load_result(res, allow_outside=True).body_source


def test_viewer_refuses_a_sequence_calibration_outside_its_folder(tmp_path):
    # the viewer's cameras come from the tracked sequence's calibration when the result has none: the same
    # inside-the-folder rule as the body's
    from clpfpso.body import DOF_NAMES, BodyModel
    from clpfpso.camera import Camera, save_calibration
    from clpfpso.export import export
    from clpfpso.sequence import write_joints_csv
    seq, res = tmp_path / "seq", tmp_path / "res"
    seq.mkdir(), res.mkdir(), (tmp_path / "elsewhere").mkdir()
    cam = Camera.look_at("c0", 64, 48, eye=[3000.0, -3000.0, 1500.0], target=[0.0, 0.0, 900.0], focal_px=60.0)
    save_calibration([cam], tmp_path / "elsewhere" / "calibration.json")
    (seq / "sequence.json").write_text(json.dumps({"calibration": "../elsewhere/calibration.json"}))
    BodyModel().save(res / "body.json")
    states = np.zeros((2, 26))
    states[:, 2] = 950.0
    write_joints_csv(res / "poses.csv", [0, 1], BodyModel().joints(states))
    (res / "states.csv").write_text("frame," + ",".join(DOF_NAMES) + "\n" +
                                    "".join(f"{k}," + ",".join(str(v) for v in states[k]) + "\n" for k in range(2)))
    (res / "report.json").write_text(json.dumps({"settings": {"sequence": str(seq), "fps": 25}}))
    with pytest.raises(SequenceError, match="outside the sequence folder") as e:
        export(res, "viewer")
    assert e.value.field == "calibration"
    assert export(res, "viewer", allow_outside=True)["viewer"]["cameras"] == 1


def _png_header(w: int, h: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr + \
        struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))


@pytest.mark.parametrize("ext", [".png", ".jpg"])
@pytest.mark.parametrize("w,h", [(1, 1), (17, 9), (255, 256), (257, 3)])
def test_image_header_size_matches_the_decoder(tmp_path, ext, w, h):
    f = tmp_path / f"x{ext}"
    cv2.imwrite(str(f), np.random.default_rng(w * h).integers(0, 255, (h, w, 3), np.uint8))
    assert image_header_size(f) == (w, h) == cv2.imread(str(f)).shape[1::-1]


def test_image_header_size_is_none_for_other_or_damaged_files(tmp_path):
    for name, data in [("a.bmp", b"BM" + bytes(60)), ("b.png", b"\x89PNG\r\n"), ("c.jpg", b"\xff\xd8\xff"),
                       ("d.jpg", b"\xff\xd8\x00\x00"), ("e", b"")]:
        (tmp_path / name).write_bytes(data)
        assert image_header_size(tmp_path / name) is None


def test_an_oversized_png_is_refused_from_its_header_before_decoding(folder):
    # a header claiming 40000 x 8 pixels with no pixel data: decoding it would fail differently (or allocate)
    (folder / "c1" / "0000.png").write_bytes(_png_header(MAX_SIDE + 1, 8) + b"\x00" * 16)
    with pytest.raises(SequenceError, match=f"{MAX_SIDE + 1}x8 pixels, more than {MAX_SIDE} a side") as e:
        load_sequence(folder)
    assert e.value.field == "views[0].frames"


def test_an_oversized_background_is_refused(folder):
    (folder / "bg" / "c2.png").write_bytes(_png_header(8, 10**6))
    with pytest.raises(SequenceError, match="more than 16384 a side") as e:
        load_sequence(folder)
    assert e.value.field == "background.c2"


def test_frame_numbers_far_apart_fail_fast_naming_the_first_gap(folder):
    os.rename(folder / "c1" / "0004.png", folder / "c1" / "999999999999999999.png")
    with pytest.raises(SequenceError, match="number 4 is missing"):
        load_sequence(folder)


def test_joint_csv_frame_numbers_are_bounded(tmp_path):
    p = tmp_path / "j.csv"
    p.write_text(f"frame,joint,x,y,z\n{MAX_FRAMES},pelvis,1,2,3\n")
    with pytest.raises(SequenceError, match="frame must be < 10000000") as e:
        read_joints_csv(p)
    assert e.value.field == "frame"
    p.write_text(f"frame,joint,x,y,z\n{MAX_FRAMES - 1},pelvis,1,2,3\n")
    assert read_joints_csv(p)[0].tolist() == [MAX_FRAMES - 1]


def test_export_refuses_a_result_that_is_mostly_gaps(tmp_path):
    from clpfpso.export import load_result
    (tmp_path / "poses.csv").write_text("frame,joint,x,y,z\n0,pelvis,1,2,3\n9999999,pelvis,1,2,3\n")
    with pytest.raises(InputError, match="span 10000000 frames but only 2"):
        load_result(tmp_path, need_body=False)


def test_no_pickle_in_the_package():
    """No module imports pickle (or a pickling loader) and every np.load says allow_pickle=False."""
    root = Path(__import__("clpfpso").__file__).parent
    for f in root.rglob("*.py"):
        text = f.read_text(encoding="utf-8")
        assert not re.search(r"^\s*(import|from)\s+(c?pickle|dill|joblib|shelve|marshal)\b", text, re.M), f
        for call in re.findall(r"np\.load\((.*?)\)", text):
            assert "allow_pickle=False" in call, (f, call)
        assert "torch.load" not in text and "pd.read_pickle" not in text, f

"""Fuzzing of every parser of user files (issue 13 item 4): the sequence loader (sequence.json), the calibration
importers (our JSON, OpenCV JSON/YAML, aniposelib TOML, Qualisys .qca.txt, Bouguet .cal), the joint CSV and
the export readers of poses.csv / states.csv.  Property: any input gives a result or a ClpfpsoError whose
message is one line; never another exception (a traceback for the user).

Inputs are valid files mutated (spliced tokens: quotes, brackets, NaN, huge and negative numbers, NUL,
'..', absolute paths, format fields) or generated from their structure.  CI runs a few dozen examples per
target; ``CLPFPSO_FUZZ_EXAMPLES=10000`` runs that many by hand.
"""
from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from test_sequence import _cams, _make

from clpfpso.errors import ClpfpsoError

EXAMPLES = int(os.environ.get("CLPFPSO_FUZZ_EXAMPLES") or 0)
FUZZ = settings(max_examples=EXAMPLES or 60, deadline=None, derandomize=not EXAMPLES, database=None,
                suppress_health_check=list(HealthCheck))

TOKENS = ['"', "'", ",", "{", "}", "[", "]", ":", "=", "0", "-1", "-0", "1e309", "-1e309", "nan", "NaN", "inf",
          "Infinity", "-Infinity", "null", "true", "1" * 5000, "9" * 20, "1.5", "\x00", "\n", "\r", "\t", " ",
          "..", "/", "../..", "/etc/passwd", "%d", "%04d", "%", "%%", "é", "\ufeff", "<", ">", "/>", "</camera>",
          "[cam_0]", "#", "!!opencv-matrix", "---", "\\", "\\u0000", "1e-400", "65536", "2147483648"]


@st.composite
def mutated(draw, template: str) -> str:
    """``template`` with 1-4 spans replaced by tokens or random text (or cut short)."""
    s = template
    for _ in range(draw(st.sampled_from([1, 1, 1, 2, 4]))):  # mostly one edit: most inputs get deep in
        i = draw(st.integers(0, len(s)))
        j = draw(st.integers(i, min(len(s), i + draw(st.sampled_from([0, 1, 3, 24])))))
        rep = draw(st.one_of(st.sampled_from(TOKENS), st.text(max_size=10)))
        s = s[:i] + rep + s[j:]
    if draw(st.integers(0, 9)) == 0:
        s = s[:draw(st.integers(0, len(s)))]
    return s


def _texts(template: str):
    return st.one_of(mutated(template), mutated(template), mutated(template), st.text(max_size=200))


def _write(path: Path, data) -> None:
    if isinstance(data, bytes):
        path.write_bytes(data)
    else:
        path.write_bytes(data.encode("utf-8", "surrogatepass"))


def _check(fn, *args, **kw):
    """``fn(*args)``: a result or a one-line ClpfpsoError (anything else fails the property)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            got = fn(*args, **kw)
        except ClpfpsoError as e:
            assert "\n" not in str(e) and "\r" not in str(e), repr(str(e))
            event(f"{fn.__name__}: {type(e).__name__}")
            return e
    event(f"{fn.__name__}: a result")  # --hypothesis-show-statistics: how many inputs got through
    return got


# ----- sequence.json ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def seq_dir(tmp_path_factory):
    """A valid sequence folder (two cameras, frames, masks, backgrounds, ground truth), a link out of it, and a
    body.json."""
    from clpfpso.body import BodyModel
    root = tmp_path_factory.mktemp("fuzzseq")
    d = root / "seq"
    d.mkdir()
    _make(d, np.random.default_rng(1))
    (root / "outside.csv").write_text("frame,joint,x,y,z\n")
    os.symlink(root / "outside.csv", d / "link_out.csv")
    BodyModel().save(d / "body.json")
    return d


PATHS = ["calibration.json", "c1/%04d.png", "c2/%04d.png", "mc1/%d.png", "c1/%d.png", "c1/%04d%d.png", "c1",
         "bg/c1.png", "bg/c2.png", "joints.csv", "body.json", "link_out.csv", "../seq/joints.csv", "/etc/passwd",
         "", " ", "c1/%05d.png", "c1/../c2/%04d.png", "missing.png", "c1/0000.png", "a\x00b", "%d/x.png",
         "sequence.json", "..", "/"]
_leaf = st.one_of(st.none(), st.booleans(), st.integers(-2, 6), st.integers(), st.floats(allow_nan=True),
                  st.sampled_from(PATHS), st.text(max_size=6), st.sampled_from(["c1", "c2", "c3"]))
_value = st.recursive(_leaf, lambda kids: st.one_of(st.lists(kids, max_size=3),
                                                    st.dictionaries(st.sampled_from(
                                                        ["camera", "frames", "video", "frame", "joints", "c1",
                                                         "c2", "x"]), kids, max_size=3)), max_leaves=8)
_view = st.fixed_dictionaries({"camera": st.one_of(st.sampled_from(["c1", "c2", "c3"]), _leaf)},
                              optional={"frames": st.one_of(st.sampled_from(PATHS), _leaf),
                                        "video": st.one_of(st.sampled_from(PATHS), _leaf), "x": _leaf})
_views = st.one_of(st.lists(_view, max_size=3), _value)
_sequence = st.fixed_dictionaries(
    {"calibration": st.one_of(st.just("calibration.json"), st.sampled_from(PATHS), _leaf),
     "views": st.one_of(st.just([{"camera": "c1", "frames": "c1/%04d.png"},
                                 {"camera": "c2", "frames": "c2/%04d.png"}]), _views)},
    optional={"fps": st.one_of(st.just(25), _leaf), "masks": _views, "ground_truth": st.one_of(
        st.sampled_from(PATHS), _leaf), "init": st.one_of(st.fixed_dictionaries(
            {"frame": _leaf, "joints": st.sampled_from(PATHS)}), _value),
        "background": st.one_of(st.fixed_dictionaries({"c1": st.sampled_from(PATHS), "c2": st.sampled_from(PATHS)}),
                                _value),
        "body": st.one_of(st.sampled_from(PATHS), _leaf), "meta": _value, "unknown": _value})


def test_valid_fuzz_bases_load(seq_dir):
    from clpfpso.sequence import load_sequence
    assert load_sequence(seq_dir).n_frames == 5   # the folder the fuzzers below start from is valid


@FUZZ
@given(obj=_sequence)
def test_fuzz_sequence_json_structure(seq_dir, obj):
    from clpfpso.sequence import Sequence, load_sequence
    _write(seq_dir / "sequence.json", json.dumps(obj))
    got = _check(load_sequence, seq_dir, require_init=False)
    if isinstance(got, Sequence):  # a folder that loads has views whose first frame reads
        assert got.frames(0)[0].shape[:2] == (got.cameras[0].height, got.cameras[0].width)


@FUZZ
@given(data=st.data())
def test_fuzz_sequence_json_text(seq_dir, data):
    from clpfpso.sequence import load_sequence
    template = json.dumps({"fps": 25, "calibration": "calibration.json", "views": [
        {"camera": "c1", "frames": "c1/%04d.png"}, {"camera": "c2", "frames": "c2/%04d.png"}],
        "masks": [{"camera": "c1", "frames": "mc1/%d.png"}, {"camera": "c2", "frames": "mc2/%d.png"}],
        "ground_truth": "joints.csv", "init": {"frame": 1, "joints": "joints.csv"}, "body": "body.json",
        "background": {"c1": "bg/c1.png", "c2": "bg/c2.png"}})
    _write(seq_dir / "sequence.json", data.draw(st.one_of(_texts(template), st.binary(max_size=64))))
    _check(load_sequence, seq_dir, require_init=False)


# ----- calibration files -----------------------------------------------------------------------------------
def _templates(tmp: Path) -> dict:
    from clpfpso.calib_import import export_bouguet, export_opencv, export_toml
    from clpfpso.camera import save_calibration
    cams = _cams()
    out = {}
    save_calibration(cams, tmp / "ours.json")
    export_opencv(cams, tmp / "cv.yml")
    export_opencv(cams[:1], tmp / "cv1.json")
    export_toml(cams, tmp / "a.toml")
    export_bouguet(cams[0], tmp / "b.cal")
    for name in ("ours.json", "cv.yml", "cv1.json", "a.toml", "b.cal"):
        out[name] = (tmp / name).read_text(encoding="utf-8")
    out["q.qca.txt"] = (Path(__file__).parent / "data" / "pose2sim_demo_Calib.qca.txt").read_text(encoding="utf-8")
    return out


@pytest.fixture(scope="module")
def calib_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzzcal")
    return d, _templates(d)


def test_calibration_templates_import(calib_dir):
    from clpfpso.calib_import import import_calibration
    d, templates = calib_dir
    for name, text in templates.items():
        _write(d / name, text)
        assert len(import_calibration(d / name, image_size=(34, 18))) >= 1, name


@pytest.mark.parametrize("name", ["ours.json", "cv.yml", "cv1.json", "a.toml", "b.cal", "q.qca.txt"])
@FUZZ
@given(data=st.data())
def test_fuzz_calibration_importers(calib_dir, name, data):
    from clpfpso.calib_import import import_calibration
    from clpfpso.camera import load_calibration
    d, templates = calib_dir
    path = d / f"fuzz_{name}"
    _write(path, data.draw(st.one_of(_texts(templates[name]), st.binary(max_size=64))))
    size = data.draw(st.sampled_from([(34, 18), (34, 18), (1, 1), (0, 5), (10**9, 10**9)]))
    units = None if name == "ours.json" else data.draw(st.sampled_from([None, None, "m", 1e-300]))  # ours: mm
    _check(import_calibration, path, image_size=size, units=units)
    if name == "ours.json":
        _check(load_calibration, path)


# ----- CSV parsers -----------------------------------------------------------------------------------------
_JOINTS_CSV = ("frame,joint,x,y,z\n0,pelvis,1.5,2,900\n0,thorax,1,2,1300.25\n1,pelvis,nan,nan,nan\n"
               "3,rankle,-10,20,30\n")


@pytest.fixture(scope="module")
def csv_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzzcsv")


@FUZZ
@given(text=_texts(_JOINTS_CSV))
def test_fuzz_joint_csv(csv_dir, text):
    from clpfpso.sequence import read_joints_csv
    _write(csv_dir / "j.csv", text)
    got = _check(read_joints_csv, csv_dir / "j.csv")
    if isinstance(got, tuple):
        frames, J = got
        assert J.shape == (len(frames), 15, 3) and np.all(np.diff(frames) > 0)


def _result_templates():
    from clpfpso.body import DOF_NAMES, JOINT_NAMES
    poses = "frame,joint,x,y,z\n" + "".join(f"{f},{j},{k},{f},1000\n" for f in (0, 1, 2)
                                             for k, j in enumerate(JOINT_NAMES))
    states = "frame," + ",".join(DOF_NAMES) + "\n" + "".join(
        f"{f}," + ",".join("0.1" for _ in DOF_NAMES) + "\n" for f in (0, 1, 2))
    report = json.dumps({"settings": {"fps": 25, "sequence": "../seq"}, "complete": True})
    return poses, states, report


@FUZZ
@given(data=st.data())
def test_fuzz_export_readers(csv_dir, data):
    from clpfpso.export import Result, load_result
    poses, states, report = _result_templates()
    d = csv_dir / "result"
    d.mkdir(exist_ok=True)
    which = data.draw(st.sampled_from(["poses", "states", "report", "all"]))
    for name, text in (("poses.csv", poses), ("states.csv", states), ("report.json", report)):
        fuzz = which == "all" or name.startswith(which)
        _write(d / name, data.draw(_texts(text)) if fuzz else text)
    got = _check(load_result, d, need_states=data.draw(st.booleans()), need_body=False)
    if isinstance(got, Result):
        assert got.joints.shape == (len(got.frames), 15, 3)

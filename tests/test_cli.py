"""The CLI against bad values, bad output folders and degenerate data (issue 13): one-line errors with exit 2
before any expensive work, and warnings plus per-frame flags for frames that cannot be tracked. No device."""
from __future__ import annotations

import io
import json
import subprocess
import sys

import numpy as np
import pytest

from clpfpso.cli import main
from clpfpso.commands import checks as C
from clpfpso.errors import InputError


@pytest.fixture(scope="module")
def seq_dir(tmp_path_factory):
    from clpfpso.synth import make_sequence
    d = tmp_path_factory.mktemp("seq")
    make_sequence(d, clip="walk", frames=5, width=160, height=90, seed=1, video=False)
    return d


@pytest.fixture
def no_expensive_work(monkeypatch):
    """Fail the test if a device is opened, a background model is built or tracking starts."""
    import clpfpso.device
    import clpfpso.trackers.run

    def forbidden(*a, **k):
        raise AssertionError("expensive work started before the bad input was reported")

    for mod, name in [(clpfpso.device, "open_device"), (clpfpso.device, "open_devices"),
                      (clpfpso.trackers.run, "track"), (clpfpso.trackers.run, "make_observer")]:
        monkeypatch.setattr(mod, name, forbidden)


def _one_line_error(capsys, *names):
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("clpfpso ") and ": error: " in lines[0] and "Traceback" not in err, err
    for n in names:
        assert n in lines[0], (n, err)
    return lines[0]


BAD_TRACK = [
    (["--particles", "0"], ["--particles", "1..100000", "got 0"]),         # 0 is a value, not "the default"
    (["--particles", "1000000000"], ["--particles", "1..100000"]),
    (["-a", "pf", "--particles", "0"], ["--particles"]),
    (["--particles", "2"], ["--particles", ">= 4", "swarms"]),           # pfpso's 4 swarms
    (["--swarms", "9", "--particles", "8"], ["--swarms", "1..8"]),
    (["--iterations", "0"], ["--iterations", "1..63"]),
    (["--iterations", "64"], ["--iterations", "1..63"]),
    (["-a", "apf", "--layers", "0"], ["--layers", "1..63"]),
    (["--seed", "-1"], ["--seed"]),
    (["--width", "7"], ["--width", "32"]),
    (["--width", "161"], ["--width", "32..160", "upscaling"]),           # the images are 160 wide
    (["--smooth", "0"], ["--smooth", "> 0"]),
    (["--frames", "3"], ["--frames", "3:", ":3"]),                       # a single number is ambiguous
    (["--frames", "0:100"], ["--frames", "5 frames", "0:"]),             # past the end: an error, not clamped
    (["--frames", "5:"], ["--frames", "5 frames"]),
    (["--frames", "3:3"], ["--frames", "empty"]),
    (["--frames=-1:"], ["--frames", ">= 0"]),
    (["--frames", "a:b"], ["--frames"]),
    (["--set", "novalue"], ["--set"]),
]


@pytest.mark.parametrize("extra,names", BAD_TRACK, ids=[" ".join(a) for a, _ in BAD_TRACK])
def test_bad_track_values_are_one_line_errors_before_any_work(seq_dir, tmp_path, capsys, no_expensive_work,
                                                             extra, names):
    assert main(["track", str(seq_dir), "--out", str(tmp_path / "o")] + extra) == 2
    _one_line_error(capsys, *names)


def test_bad_out_folders_are_one_line_errors_before_any_work(seq_dir, tmp_path, capsys, no_expensive_work,
                                                             monkeypatch):
    f = tmp_path / "a-file"
    f.write_text("x")
    assert main(["track", str(seq_dir), "--out", str(f)]) == 2
    _one_line_error(capsys, "--out", str(f), "is a file")
    assert main(["track", str(seq_dir), "--out", str(f / "below")]) == 2
    _one_line_error(capsys, "--out", str(f / "below"), "is a file")
    assert main(["demo", "--out", str(f)]) == 2
    _one_line_error(capsys, "--out", "is a file")
    assert main(["synth", "--out", str(f / "x"), "--frames", "2"]) == 2
    _one_line_error(capsys, "--out")
    assert f.read_text() == "x"

    def denied(folder):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(C, "_test_write", denied)  # (root may write anywhere, so a read-only folder is simulated)
    assert main(["track", str(seq_dir), "--out", str(tmp_path / "ro")]) == 2
    _one_line_error(capsys, "--out", "cannot write", "Permission denied")


def test_out_folder_is_created_and_left_clean(tmp_path):
    p = C.check_out_dir(tmp_path / "a" / "b")
    assert p.is_dir() and list(p.iterdir()) == []


@pytest.mark.parametrize("argv,names", [
    (["demo", "--particles", "0"], ["--particles"]),
    (["demo", "--width", "5000"], ["--width", "32..1920"]),
    (["demo", "--frames", "0"], ["--frames"]),
    (["synth", "--frames", "0"], ["--frames"]),
    (["synth", "--width", "100000"], ["--width", "16..8192"]),
    (["synth", "--fps", "0"], ["--fps"]),
    (["bench", "--frames", "1"], ["--frames", "2..1000"]),
])
def test_other_commands_check_their_values_first(tmp_path, capsys, no_expensive_work, monkeypatch, argv, names):
    import clpfpso.synth
    monkeypatch.setattr(clpfpso.synth, "make_sequence", lambda *a, **k: pytest.fail("synthesis started"))
    if "--out" not in argv and argv[0] in ("demo", "synth"):
        argv = argv + ["--out", str(tmp_path / "o")]
    assert main(argv) == 2
    _one_line_error(capsys, *names)


def test_default_budget_and_split_are_the_trackers():
    """Without -n / -k every algorithm spends the paper's 3000 evaluations a frame, PF-PSO as SWARM_SPLIT's 100 x 30,
    PSO as 300 x 10; -k alone makes PF and APF follow a 300 x k swarm (the paper's tables); the demo's help and
    the trackers' own default name the same split."""
    import argparse
    from clpfpso.commands import demo
    from clpfpso.commands.track import default_particles
    from clpfpso.trackers.base import SWARM_SPLIT, default_split
    n, k = SWARM_SPLIT["pfpso"]
    assert n * k == 3000 and SWARM_SPLIT["pso"] == (300, 10)
    assert [default_particles(a) for a in ("pfpso", "pso", "pf", "apf")] == [n, 300, 3000, 600]
    assert default_particles("pf", 20) == 6000 and default_particles("apf", 20, 4) == 1500
    assert default_particles("pfpso", 10) == n       # -k alone keeps the default particles (as Tracker does)
    assert default_split("PF-PSO") == (n, k) and default_split("pfpso", particles=8) == (8, k)
    assert default_split("pso", iterations=3) == (300, 3) and default_split("pf") == (300, 1)
    p = argparse.ArgumentParser()
    demo.add_arguments(p)
    assert f"(default {n})" in p.format_help() and f"(default {k})" in p.format_help()


def test_parse_frames():
    assert C.parse_frames(None) is None and C.parse_frames("") is None
    assert C.parse_frames("3:") == (3, None) and C.parse_frames(":3") == (0, 3) and C.parse_frames("2:4") == (2, 4)
    assert C.parse_frames("0:5", n_frames=5) == (0, 5) and C.parse_frames("4:", n_frames=5) == (4, None)
    for bad, n in [("3", None), ("2:6", 5), ("5:", 5), ("4:2", None), ("1.5:", None)]:
        with pytest.raises(InputError, match="--frames"):
            C.parse_frames(bad, n_frames=n)


def test_width_is_the_widest_cameras_and_no_upscaling():
    from clpfpso.camera import Camera
    K = np.array([[100.0, 0, 80], [0, 100, 45], [0, 0, 1]])
    small = [Camera.opencv("a", 160, 90, K, np.zeros(5), np.eye(3), np.zeros(3))]
    big = [Camera.opencv("b", 1920, 1080, K, np.zeros(5), np.eye(3), np.zeros(3))]
    assert C.check_width(None, small) == 160 and C.check_width(None, big) == 480
    assert C.check_width(32, small) == 32 and C.check_width(160, small) == 160
    for w in (31, 161):
        with pytest.raises(InputError, match="--width must be 32..160.*camera 'a'"):
            C.check_width(w, small)
    # a mixed rig: the width is the widest camera's; the others share its scale and must stay usable
    rig = small + big
    assert C.check_width(None, rig) == 480 and C.check_width(1920, rig) == 1920
    with pytest.raises(InputError, match="leaves camera 'a' 13 px wide.*at least 192"):
        C.check_width(160, rig)


def test_error_during_a_run_starts_on_a_new_line(seq_dir, tmp_path, capsys, monkeypatch):
    import clpfpso.trackers.run

    def fails_mid_run(*a, progress=None, **k):
        progress(1, 5, 0.1, 42.0)
        raise InputError("something broke on frame 1")
    monkeypatch.setattr(clpfpso.trackers.run, "track", fails_mid_run)
    assert main(["track", str(seq_dir), "--out", str(tmp_path / "o"), "--width", "160"]) == 2
    err = capsys.readouterr().err
    assert "1/5 frames" in err
    assert err.splitlines()[-1] == "clpfpso track: error: something broke on frame 1"


def test_progress_survives_a_closed_stream():
    from clpfpso.commands.track import Progress
    s = io.StringIO()
    p = Progress(s)
    p(1, 3, 0.1, None)
    assert p.line_open and not s.getvalue().endswith("\n")
    p.end_line()
    assert s.getvalue().endswith("\n") and not p.line_open
    p.end_line()
    assert s.getvalue().count("\n") == 1              # nothing to end: no empty line
    s.close()
    p(2, 3, 0.1, None)                                # a closed stream (pytest's capture after its test) is no crash
    p.end_line()


def test_warnings_are_one_line_without_source(seq_dir, tmp_path):
    """The unknown-key warning, through the real entry point: one 'clpfpso track: warning:' line, no
    'file.py:NN: UserWarning' and no source line."""
    import shutil
    d = tmp_path / "seq"
    shutil.copytree(seq_dir, d)
    meta = json.loads((d / "sequence.json").read_text())
    meta["colour"] = 1
    (d / "sequence.json").write_text(json.dumps(meta))
    r = subprocess.run([sys.executable, "-m", "clpfpso.cli", "track", str(d), "--out", str(tmp_path / "o"),
                        "--frames", "0:99"], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 2
    lines = r.stderr.splitlines()
    assert len(lines) == 2, r.stderr
    assert lines[0].startswith("clpfpso track: warning: ") and "colour" in lines[0]
    assert lines[1].startswith("clpfpso track: error: --frames 0:99")
    assert "UserWarning" not in r.stderr and "warnings.warn" not in r.stderr


def test_init_pose_outside_the_cameras_is_a_warning(seq_dir, capsys):
    from clpfpso.sequence import load_sequence
    seq = load_sequence(seq_dir)
    j = seq.ground_truth[0]
    assert C.init_visibility(seq.cameras, j) == {c.name: 15 for c in seq.cameras}
    C.warn_init_visibility("track", seq.cameras, j, 0)
    assert capsys.readouterr().err == ""
    far = j + np.array([0, 0, 1e5])                   # 100 m overhead: no camera sees it
    assert set(C.init_visibility(seq.cameras, far).values()) == {0}
    C.warn_init_visibility("track", seq.cameras, far, 0)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "do not see the initial pose" in err and "c1, c2, c3, c4" in err


def test_evaluate_says_how_many_frames_lie_beyond_the_ground_truth(seq_dir, tmp_path):
    from clpfpso.commands.evaluate import evaluate
    from clpfpso.sequence import load_sequence, write_joints_csv
    seq = load_sequence(seq_dir)
    gt = seq.ground_truth
    write_joints_csv(tmp_path / "poses.csv", range(7), np.concatenate([gt, gt[:2]]))
    with pytest.warns(UserWarning, match="2 of 7 frames lie outside the ground truth's frames 0..4"):
        s = evaluate(tmp_path, seq)
    assert s["frames"] == 5 and s["frames_outside_ground_truth"] == 2 and s["mean_mm"] == pytest.approx(0, abs=1e-3)

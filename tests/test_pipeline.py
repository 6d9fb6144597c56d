"""The pipelined frame loop (issue 14 items 2-3): decoders per view (clpfpso.sequence.FrameSource), the
observation thread (clpfpso.trackers.run.FrameFeed), the writer thread (clpfpso.output.AsyncWriter): the same
results as the serial loop, every failure raised where the user sees it, nothing tracked lost."""
from __future__ import annotations

import json
import threading

import cv2
import numpy as np
import pytest

from clpfpso.errors import InputError
from clpfpso.sequence import FrameSource, SequenceError, load_sequence
from tolerances import PYAV_VS_OPENCV_MAX_LEVELS

FRAMES = 7  # 2^3 - 1: the queues fill and drain at odd and even offsets


def _make(tmp_path_factory, video: bool):
    from clpfpso.synth import make_sequence
    d = tmp_path_factory.mktemp("video" if video else "png")
    make_sequence(d, clip="walk", frames=FRAMES, width=160, height=90, seed=3, video=video)
    return d


@pytest.fixture(scope="module")
def png_seq(tmp_path_factory):
    return _make(tmp_path_factory, False)


@pytest.fixture(scope="module")
def video_seq(tmp_path_factory):
    d = _make(tmp_path_factory, True)
    if "video" not in json.loads((d / "sequence.json").read_text())["views"][0]:
        pytest.skip("no working video codec here: the synthetic sequence was written as PNG")
    return d


def _threads():
    return {t.name for t in threading.enumerate() if t.name.startswith("clpfpso-")}


@pytest.mark.parametrize("depth", [1, 2, 3])
@pytest.mark.parametrize("start", [0, 1, 4])
def test_frame_source_gives_the_serial_frames(png_seq, video_seq, depth, start):
    for d in (png_seq, video_seq):
        seq = load_sequence(d)
        with FrameSource(seq, start, FRAMES, depth=depth, decoder="opencv") as src:  # Sequence.frames' decoder
            for i in range(start, FRAMES):
                k, frames, masks, secs = src.get()
                assert k == i and masks is None and secs >= 0
                ref = seq.frames(i)
                assert len(frames) == len(ref) == 4
                assert all(np.array_equal(a, b) for a, b in zip(frames, ref)), (d, i)
            with pytest.raises(IndexError):
                src.get()
    assert not _threads()  # every decoder ended


def test_pyav_decodes_the_same_frames(video_seq):
    pytest.importorskip("av")
    seq = load_sequence(video_seq)
    for start in (0, 3):
        with FrameSource(seq, start, FRAMES, decoder="pyav") as src:
            for i in range(start, FRAMES):
                k, frames, _, _ = src.get()
                assert k == i
                for a, b in zip(frames, seq.frames(i)):
                    assert a.shape == b.shape and a.dtype == np.uint8
                    assert int(np.abs(a.astype(int) - b).max()) <= PYAV_VS_OPENCV_MAX_LEVELS


def test_masks_are_decoded_with_the_frames(tmp_path, png_seq):
    import shutil
    d = tmp_path / "m"
    shutil.copytree(png_seq, d)
    spec = json.loads((d / "sequence.json").read_text())
    seq0 = load_sequence(d)
    spec["masks"] = []
    for v, cam in zip(seq0.views, seq0.cameras):
        (d / f"mask_{cam.name}").mkdir()
        for i in range(FRAMES):
            m = np.zeros((90, 160), np.uint8)
            m[10 + i:40 + i, 20:60] = 255
            cv2.imwrite(str(d / f"mask_{cam.name}" / f"{i:06d}.png"), m)
        spec["masks"].append({"camera": cam.name, "frames": f"mask_{cam.name}/%06d.png"})
    (d / "sequence.json").write_text(json.dumps(spec))
    seq = load_sequence(d)
    with FrameSource(seq, 2, FRAMES) as src:
        for i in range(2, FRAMES):
            _, _, masks, _ = src.get()
            ref = seq.masks(i)
            assert len(masks) == 4 and all(np.array_equal(a, b) for a, b in zip(masks, ref))
            assert masks[0].dtype == bool and masks[0][10 + i, 20] and not masks[0][9 + i, 20]


def _broken_copy(tmp_path, png_seq, frame: int, how: str):
    import shutil
    d = tmp_path / how
    shutil.copytree(png_seq, d)
    seq = load_sequence(d)
    f = seq.views[1].files[frame]
    if how == "garbage":
        f.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 40)
    else:
        cv2.imwrite(str(f), np.zeros((45, 80, 3), np.uint8))
    return d, f


@pytest.mark.parametrize("how", ["garbage", "size"])
def test_a_decoder_failure_is_an_input_error_naming_file_and_frame(tmp_path, png_seq, how):
    d, f = _broken_copy(tmp_path, png_seq, 4, how)
    seq = load_sequence(d)
    with FrameSource(seq, 0, FRAMES, depth=2) as src:
        for _ in range(4):
            src.get()
        with pytest.raises(SequenceError) as e:
            src.get()
    msg = str(e.value)
    assert (f.name in msg) if how == "garbage" else ("frame 4" in msg)
    assert "views[1]" in msg
    assert not _threads()


def test_a_decoder_failure_stops_track_without_hanging(dev, tmp_path, png_seq):
    from clpfpso.trackers.run import track
    d, f = _broken_copy(tmp_path, png_seq, 5, "garbage")
    out = tmp_path / "out"
    with pytest.raises(InputError) as e:
        track(d, algorithm="pso", particles=8, iterations=2, device=dev, out=out, working_width=80,
              overlays=False, shape="joints")
    assert f.name in str(e.value)
    rep = json.loads((out / "report.json").read_text())
    assert rep["complete"] is False and rep["frames_done"] == 5  # the frames before the bad one are written
    assert len((out / "frames.jsonl").read_text().splitlines()) == 5
    assert not _threads()


def _run(d, dev, out, **kw):
    from clpfpso.trackers.run import track
    kw = {"algorithm": "pfpso", "particles": 16, "iterations": 2, "swarms": 2, "device": dev, "out": out,
          "working_width": 80, "seed": 11, **kw}
    return track(d, **kw)


@pytest.mark.parametrize("depth, decoder", [(1, "opencv"), (3, "pyav")])
def test_pipelined_results_are_the_serial_bytes(dev, tmp_path, png_seq, video_seq, depth, decoder):
    if decoder == "pyav":
        pytest.importorskip("av")
    for d in (png_seq, video_seq):
        a = _run(d, dev, tmp_path / f"serial{depth}{d.name}", prefetch=False, decoder=decoder)
        b = _run(d, dev, tmp_path / f"pipe{depth}{d.name}", prefetch=True, queue_depth=depth, snapshot_every=2,
                 decoder=decoder)
        assert a.states.tobytes() == b.states.tobytes() and a.fitness.tobytes() == b.fitness.tobytes()
        for name in ("poses.csv", "states.csv"):
            assert (tmp_path / f"serial{depth}{d.name}" / name).read_bytes() == \
                (tmp_path / f"pipe{depth}{d.name}" / name).read_bytes()
        ra = json.loads((tmp_path / f"serial{depth}{d.name}" / "report.json").read_text())
        rb = json.loads((tmp_path / f"pipe{depth}{d.name}" / "report.json").read_text())
        assert [f["fitness"] for f in ra["frames"]] == [f["fitness"] for f in rb["frames"]]
        assert rb["complete"] and set(rb["seconds_per_frame_by_stage"]) >= {"decode", "observe", "track", "write"}
        assert "wait" in rb["seconds_per_frame_by_stage"] and "wait" not in ra["seconds_per_frame_by_stage"]
        assert any(p.name.startswith("overlay_c2") for p in (tmp_path / f"pipe{depth}{d.name}").iterdir())
    assert not _threads()


def test_interrupt_writes_every_tracked_frame_and_resumes_identically(dev, tmp_path, png_seq, monkeypatch):
    import time
    from clpfpso import output
    ref = _run(png_seq, dev, tmp_path / "ref", prefetch=False, overlays=False)
    out = tmp_path / "cut"
    real = output.ResultWriter.add

    def slow_disk(self, *a, **kw):  # frames are still queued for the writer when the interrupt comes
        time.sleep(0.3)
        return real(self, *a, **kw)

    monkeypatch.setattr(output.ResultWriter, "add", slow_disk)

    def stop_at_5(done, total, dt, err):
        if done == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _run(png_seq, dev, out, prefetch=True, overlays=False, progress=stop_at_5, snapshot_every=2)
    assert not _threads()
    rep = json.loads((out / "report.json").read_text())
    assert rep["complete"] is False and rep["frames_done"] == 5  # the writer thread's queue was drained
    monkeypatch.setattr(output.ResultWriter, "add", real)
    with np.load(out / "resume.npz") as z:
        assert int(z["next_frame"]) == 5  # the snapshot taken when the run stopped (after the periodic one)
    _run(png_seq, dev, out, prefetch=True, overlays=False, resume=True, snapshot_every=2)
    for name in ("poses.csv", "states.csv"):
        assert (out / name).read_bytes() == (tmp_path / "ref" / name).read_bytes()
    assert ref.states.shape == (FRAMES, 26)


def test_a_writer_failure_is_raised_and_nothing_after_it_is_written(dev, tmp_path, png_seq, monkeypatch):
    from clpfpso import output
    real = output.ResultWriter.add

    def full_disk(self, frame, *a, **kw):
        if frame == 3:
            raise OSError(28, "No space left on device")
        return real(self, frame, *a, **kw)

    monkeypatch.setattr(output.ResultWriter, "add", full_disk)
    out = tmp_path / "full"
    with pytest.raises(OSError, match="No space"):
        _run(png_seq, dev, out, prefetch=True, overlays=False, snapshot_every=2)
    assert not _threads()
    rep = json.loads((out / "report.json").read_text())
    assert rep["complete"] is False and rep["frames_done"] == 3
    with np.load(out / "resume.npz") as z:  # the periodic snapshot before the failure, none after it
        assert int(z["next_frame"]) == 2


@pytest.mark.parametrize("kw, field", [({"queue_depth": 0}, "queue_depth"), ({"queue_depth": 1.5}, "queue_depth"),
                                       ({"decoder": "gstreamer"}, "decoder"), ({"helper_nice": 20}, "helper_nice")])
def test_bad_pipeline_options_are_input_errors(png_seq, tmp_path, kw, field):
    from clpfpso.trackers.run import track
    with pytest.raises(InputError) as e:
        track(png_seq, out=tmp_path / "o", **kw)
    assert e.value.field == field
    assert not (tmp_path / "o").exists()  # refused before any work


def test_plan_defaults_follow_the_cores():
    from clpfpso.trackers.run import pipeline_plan
    small, big = pipeline_plan(cores=2), pipeline_plan(cores=16)
    assert small["threads"] and small["nice"] == 10 and big["nice"] == 0
    assert small["decode_depth"] == 2 and small["write_depth"] >= 2
    try:
        import av  # noqa: F401
        assert small["decoder"] == "pyav"  # the faster one where installed (README "End to end")
    except ImportError:
        assert small["decoder"] == "opencv"
    assert not pipeline_plan(observe_on_device=True)["observe_in_thread"]
    assert not pipeline_plan(prefetch=False)["threads"]


def test_cli_frame_loop_options(dev, png_seq, tmp_path, capsys):
    from clpfpso.cli import main
    base = ["track", str(png_seq), "--particles", "8", "--iterations", "2", "--algorithm", "pso", "--width", "80",
            "--device", dev.info.spec, "--no-overlays", "--shape", "joints", "--frames", "0:3"]
    assert main(base + ["--out", str(tmp_path / "s"), "--serial"]) == 0
    assert main(base + ["--out", str(tmp_path / "p"), "--queue-depth", "1", "--helper-nice", "0"]) == 0
    assert (tmp_path / "s" / "states.csv").read_bytes() == (tmp_path / "p" / "states.csv").read_bytes()
    capsys.readouterr()
    for opt, bad in (("--queue-depth", "0"), ("--queue-depth", "65"), ("--helper-nice", "-1")):
        assert main(base + ["--out", str(tmp_path / "x"), opt, bad]) == 2
        assert opt in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_an_interrupt_while_handing_a_frame_to_the_writer_loses_nothing(dev, tmp_path, png_seq, monkeypatch):
    from clpfpso import output
    real = output.AsyncWriter._put

    def interrupted(self, item):
        if item[0] == "add" and item[1][0] == 3:
            raise KeyboardInterrupt  # before the frame reached the queue
        return real(self, item)

    monkeypatch.setattr(output.AsyncWriter, "_put", interrupted)
    out = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        _run(png_seq, dev, out, prefetch=True, overlays=False, snapshot_every=100)
    rep = json.loads((out / "report.json").read_text())
    assert rep["complete"] is False and rep["frames_done"] == 4 and [r["frame"] for r in rep["frames"]] == [0, 1, 2, 3]
    with np.load(out / "resume.npz") as z:
        assert int(z["next_frame"]) == 4
    assert not _threads()


def test_device_observation_in_the_pipelined_loop(dev, tmp_path, png_seq):
    a = _run(png_seq, dev, tmp_path / "s", prefetch=False, observe_on_device=True, overlays=False)
    b = _run(png_seq, dev, tmp_path / "p", prefetch=True, observe_on_device=True, overlays=False)
    assert a.states.tobytes() == b.states.tobytes()
    assert b.report["frame_loop"]["observe_in_thread"] is False and "wait" in b.report["seconds_per_frame_by_stage"]
    assert not _threads()


_SLOW = ("import signal, sys, time\n"
         # Ctrl-C as in a terminal: a shell's background job (CI, a script) inherits SIGINT ignored
         "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
         "from clpfpso import output\n"
         "from clpfpso.trackers import base\n"
         "step, add = base.TrackerBase.step, output.ResultWriter.add\n"
         "base.TrackerBase.step = lambda self, obs: (time.sleep(0.15), step(self, obs))[1]\n"
         "output.ResultWriter.add = lambda self, *a, **k: (time.sleep(0.3), add(self, *a, **k))[1]\n"
         "from clpfpso.cli import main\n"
         "sys.exit(main(sys.argv[1:]))\n")


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_a_signal_writes_every_tracked_frame_and_resume_is_byte_identical(dev, tmp_path, png_seq, sig):
    import os
    import signal
    import subprocess
    import sys
    import time
    from clpfpso.cli import main
    argv = ["track", str(png_seq), "--algorithm", "pfpso", "--particles", "16", "--iterations", "2", "--swarms", "2",
            "--width", "80", "--seed", "11", "--no-overlays", "--device", dev.info.spec, "--snapshot-every", "2"]
    assert main(argv + ["--out", str(tmp_path / "ref"), "--serial"]) == 0
    out = tmp_path / "cut"
    proc = subprocess.Popen([sys.executable, "-c", _SLOW, *argv, "--out", str(out)], stderr=subprocess.PIPE,
                            env=dict(os.environ))
    t0 = time.time()
    while time.time() - t0 < 120:  # the writer (slowed down) has written 2 frames: more are tracked, queued
        log = out / "frames.jsonl"
        if log.exists() and log.read_text().count("\n") >= 2:
            break
        assert proc.poll() is None, proc.stderr.read().decode()[-500:]
        time.sleep(0.02)
    proc.send_signal(getattr(signal, sig))
    assert proc.wait(timeout=120) == 130
    assert "interrupted" in proc.stderr.read().decode()
    rep = json.loads((out / "report.json").read_text())
    done = rep["frames_done"]
    assert rep["complete"] is False and 2 <= done < FRAMES
    assert len((out / "states.csv").read_text().splitlines()) == 1 + done
    with np.load(out / "resume.npz") as z:
        assert int(z["next_frame"]) == done  # every frame tracked was written; the snapshot follows the last
    assert main(argv + ["--out", str(out), "--resume"]) == 0
    for name in ("poses.csv", "states.csv"):
        assert (out / name).read_bytes() == (tmp_path / "ref" / name).read_bytes()

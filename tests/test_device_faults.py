"""Device faults (issue 13 item 5): an OpenCL out-of-memory / out-of-resources error or a failed kernel build
ends a run in one line naming the device and what to change, exit 2, with every completed frame on disk,
report.json marked incomplete and resume.npz (the last periodic snapshot) left for --resume."""
from __future__ import annotations

import json

import numpy as np
import pyopencl as cl
import pytest

from clpfpso.cli import main
from clpfpso.device import BuildError, DeviceError, device_fault, device_faults, open_device

FRAMES = 8


def _cl_error(cls, code, routine="clEnqueueNDRangeKernel"):
    name = cl.status_code.to_string(code)
    return cls(cl._cl._ErrorRecord(msg=f"{routine} failed: {name}", code=code, routine=routine))


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    from clpfpso.synth import make_sequence
    d = tmp_path_factory.mktemp("faults")
    make_sequence(d, clip="walk", frames=FRAMES, width=160, height=90, seed=3, video=False)
    return d


def _argv(seq, out, *extra):
    return ["track", str(seq), "--out", str(out), "--algorithm", "pf", "--particles", "16", "--width", "64",
            "--shape", "joints", "--no-overlays", "--snapshot-every", "2", *extra]


@pytest.mark.parametrize("cls,code,words", [
    (cl.MemoryError, cl.status_code.MEM_OBJECT_ALLOCATION_FAILURE, "out of memory or resources"),
    (cl.RuntimeError, cl.status_code.OUT_OF_RESOURCES, "out of memory or resources"),
    (cl.LogicError, cl.status_code.INVALID_BUFFER_SIZE, "out of memory or resources"),
    (cl.LogicError, cl.status_code.INVALID_KERNEL_ARGS, "OpenCL error on"),
])
def test_device_fault_names_the_device_the_code_and_what_to_change(cls, code, words):
    dev = open_device()
    f = device_fault(_cl_error(cls, code), dev, particles=300, width=480)
    msg = str(f)
    assert isinstance(f, DeviceError) and "\n" not in msg and words in msg
    assert dev.info.name in msg and cl.status_code.to_string(code) in msg and "300 particles" in msg
    assert "--particles" in msg and "--width" in msg


def test_device_fault_of_a_build_error_is_one_line_with_the_first_error_of_the_log():
    e = BuildError(["raster.cl"], ["-DX=1"], "dev", "line 1: warning: w\nraster.cl:3:1: error: undeclared 'x'\nmore")
    msg = str(device_fault(e, None))
    assert "\n" not in msg and "raster.cl:3:1: error: undeclared 'x'" in msg and "--device" in msg


def test_device_faults_leaves_other_exceptions_alone():
    assert device_fault(ValueError("x"), None) is None
    with pytest.raises(KeyError):
        with device_faults(None):
            raise KeyError("k")
    with pytest.raises(DeviceError) as e:
        with device_faults(None, particles=5):
            raise _cl_error(cl.MemoryError, cl.status_code.OUT_OF_HOST_MEMORY)
    assert isinstance(e.value.__cause__, cl.MemoryError)


@pytest.mark.parametrize("fail_at", [5, 1])  # 5: after the snapshot at frame 4; 1: before any snapshot
def test_out_of_memory_mid_run_keeps_the_frames_done_and_resume_continues(seq, tmp_path, monkeypatch, capsys,
                                                                            fail_at):
    from clpfpso.trackers.base import TrackerBase
    out = tmp_path / "out"
    real_step, calls = TrackerBase.step, []

    def step(self, obs):
        calls.append(1)
        if len(calls) == fail_at + 1:  # frames 0..fail_at-1 done, frame fail_at fails on the device
            raise _cl_error(cl.MemoryError, cl.status_code.MEM_OBJECT_ALLOCATION_FAILURE)
        return real_step(self, obs)
    monkeypatch.setattr(TrackerBase, "step", step)
    assert main(_argv(seq, out)) == 2
    err = capsys.readouterr().err.strip().split("\n")[-1:]  # the last line, after the progress bar's
    assert "\r" not in err[0] and err[0].startswith("clpfpso track: error: ") and "ran out of memory" in err[0]
    assert "16 particles, working width 64" in err[0] and "--particles" in err[0] and "--width" in err[0]
    assert open_device().info.name in err[0]
    poses = (out / "poses.csv").read_text().splitlines()
    states = (out / "states.csv").read_text().splitlines()
    assert len(poses) == 1 + 15 * fail_at and len(states) == 1 + fail_at
    assert [int(r.split(",")[0]) for r in states[1:]] == list(range(fail_at))
    rep = json.loads((out / "report.json").read_text())
    assert rep["complete"] is False and rep["frames_done"] == fail_at
    assert not list(out.glob("*.tmp"))
    if fail_at >= 2:  # the periodic snapshot (every 2 frames) before the fault is kept, not one taken after it
        with np.load(out / "resume.npz", allow_pickle=False) as z:
            assert int(z["next_frame"]) == fail_at - fail_at % 2
    else:
        assert not (out / "resume.npz").exists()
    monkeypatch.setattr(TrackerBase, "step", real_step)
    assert main(_argv(seq, out, "--resume")) == 0  # the lock was released; the run completes
    capsys.readouterr()
    assert len((out / "states.csv").read_text().splitlines()) == 1 + FRAMES
    assert json.loads((out / "report.json").read_text())["complete"] is True


def test_a_kernel_build_failure_ends_in_one_line(seq, tmp_path, monkeypatch, capsys):
    from clpfpso import device as D
    open_device()  # the device's self-test is cached first: only the tracker's builds fail below

    def fail(self, src, files, options):
        raise BuildError(files, options, self.info.describe(), "<source>:7:3: error: use of undeclared 'q'\n"
                                                               "1 error generated.")
    monkeypatch.setattr(D.Device, "_build", fail)
    assert main(_argv(seq, tmp_path / "out")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "failed to build on" in err[0] and "error: use of undeclared 'q'" in err[0]
    assert open_device().info.name in err[0] and "--device" in err[0]

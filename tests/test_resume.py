"""Crash-safe output and --resume: a run killed with SIGKILL and resumed gives byte-identical result files."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from clpfpso.errors import InputError
from clpfpso.output import OutputLock

FRAMES = 14


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    from clpfpso.synth import make_sequence
    d = tmp_path_factory.mktemp("resume")
    make_sequence(d, clip="walk", frames=FRAMES, width=320, height=180, seed=2, video=False)
    return d


def _cmd(seq, out, *extra):
    return [sys.executable, "-c", "import sys; from clpfpso.cli import main; sys.exit(main(sys.argv[1:]))",
            "track", str(seq), "--out", str(out), "--algorithm", "pfpso", "--particles", "24", "--iterations", "3",
            "--width", "160", "--no-overlays", "--seed", "5", *extra]


def _env():
    return dict(os.environ)  # CLPFPSO_DEVICE, when set, picks the device of the runs as for every test


def _rows(path):
    return path.read_bytes()


def _kill_after(proc, out, frames: int, timeout: float = 120.0):
    """SIGKILL ``proc`` once frames.jsonl holds ``frames`` records."""
    t0 = time.time()
    log = out / "frames.jsonl"
    while time.time() - t0 < timeout:
        if log.exists() and log.read_text().count("\n") >= frames:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return
        if proc.poll() is not None:
            pytest.fail(f"the run ended before frame {frames}: {proc.stderr.read().decode()[-500:]}")
        time.sleep(0.02)
    proc.kill()
    pytest.fail("timed out waiting for the run")


@pytest.mark.parametrize("kill_at", [3, 6, 12])  # 3: before the first snapshot (frame 4): a fresh start
def test_sigkill_then_resume_is_byte_identical(walk, tmp_path, kill_at):
    ref = tmp_path / "ref"
    r = subprocess.run(_cmd(walk, ref, "--snapshot-every", "4"), env=_env(), capture_output=True, timeout=300)
    assert r.returncode == 0, r.stderr.decode()[-800:]
    assert not (ref / "resume.npz").exists()  # a complete run keeps no snapshot
    cut = tmp_path / "cut"
    p = subprocess.Popen(_cmd(walk, cut, "--snapshot-every", "4"), env=_env(), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    _kill_after(p, cut, kill_at)
    had_snapshot = (cut / "resume.npz").exists()
    assert had_snapshot == (kill_at > 4)
    r = subprocess.run(_cmd(walk, cut, "--snapshot-every", "4", "--resume"), env=_env(), capture_output=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr.decode()[-800:]
    for f in ("poses.csv", "states.csv"):
        assert _rows(cut / f) == _rows(ref / f), f
    a = [json.loads(x) for x in (ref / "frames.jsonl").read_text().splitlines()]
    b = [json.loads(x) for x in (cut / "frames.jsonl").read_text().splitlines()]
    assert [(x["frame"], x["fitness"], x.get("error_mm")) for x in a] == \
        [(x["frame"], x["fitness"], x.get("error_mm")) for x in b]
    rep = json.loads((cut / "report.json").read_text())
    assert rep["complete"] and rep["frames_done"] == FRAMES
    assert ("resumed_at" in rep) == had_snapshot
    if not had_snapshot:
        assert "no snapshot yet" in r.stderr.decode()
    assert not list(cut.glob("*.tmp"))


def test_resume_refuses_other_settings_and_complete_runs(walk, tmp_path):
    out = tmp_path / "o"
    p = subprocess.Popen(_cmd(walk, out, "--snapshot-every", "2"), env=_env(), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    _kill_after(p, out, 5)
    other = [x if x != "24" else "30" for x in _cmd(walk, out, "--snapshot-every", "2", "--resume")]  # particles
    r = subprocess.run(other, env=_env(), capture_output=True, timeout=300)
    err = r.stderr.decode()
    assert r.returncode == 2 and "particles" in err and "Traceback" not in err, err
    r = subprocess.run(_cmd(walk, out, "--snapshot-every", "2", "--resume"), env=_env(), capture_output=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr.decode()[-800:]
    r = subprocess.run(_cmd(walk, out, "--resume"), env=_env(), capture_output=True, timeout=300)
    assert r.returncode == 2 and "complete" in r.stderr.decode()


def test_a_second_writer_is_refused(tmp_path):
    lock = OutputLock(tmp_path)
    code = ("import sys\nfrom clpfpso.output import OutputLock\n"
            f"try:\n    OutputLock({str(tmp_path)!r})\nexcept Exception as e:\n    print(e); sys.exit(3)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60)
    assert r.returncode == 3 and f"pid {os.getpid()}" in r.stdout.decode()
    lock.release()
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60)
    assert r.returncode == 0, r.stdout.decode()

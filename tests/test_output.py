"""clpfpso track / evaluate / demo on a tiny sequence: the files a user gets, and an interrupted run."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from clpfpso.body import BodyModel
from clpfpso.cli import main


@pytest.fixture(scope="module")
def seq_dir(tmp_path_factory):
    from clpfpso.synth import make_sequence
    d = tmp_path_factory.mktemp("seq")
    make_sequence(d, clip="walk", frames=5, width=160, height=90, seed=1, video=False)
    return d


def test_track_writes_every_result_file(dev, seq_dir, tmp_path, capsys):
    out = tmp_path / "res"
    rc = main(["track", str(seq_dir), "--out", str(out), "--algorithm", "pso", "--particles", "16",
               "--iterations", "3", "--width", "160", "--device", dev.info.spec])
    assert rc == 0
    text = capsys.readouterr().out
    assert "frames/s" in text and "15-joint error" in text
    rows = list(csv.DictReader(open(out / "poses.csv")))
    assert len(rows) == 5 * 15 and set(rows[0]) == {"frame", "joint", "x", "y", "z"}
    assert rows[0]["joint"] == "pelvis" and rows[14]["joint"] == "rankle"
    st = list(csv.reader(open(out / "states.csv")))
    assert len(st) == 6 and len(st[0]) == 27 and st[0][0] == "frame"
    rep = json.loads((out / "report.json").read_text())
    assert rep["complete"] and rep["frames_done"] == 5 and len(rep["frames"]) == 5
    assert rep["settings"]["algorithm"] == "pso" and rep["settings"]["device"]["name"] == dev.name
    assert all(np.isfinite(f["fitness"]) and f["seconds"] > 0 and f["error_mm"] > 0 for f in rep["frames"])
    e = rep["error"]
    assert e["frames"] == 5 and e["mean_mm"] == pytest.approx(np.mean([f["error_mm"] for f in rep["frames"]]))
    assert not {"no silhouette", "blank image", "huge silhouette"} & set(rep["flags_summary"])  # no false alarm
    assert (out / "error.png").stat().st_size > 0
    assert any(p.name.startswith("overlay_c1") for p in out.iterdir())
    assert BodyModel.load(out / "body.json").dims  # the tracked body, for 'clpfpso export'
    assert len((out / "frames.jsonl").read_text().splitlines()) == 5
    assert (out / "viewer.html").stat().st_size > 1000 and not (out / "resume.npz").exists()
    # evaluate recomputes the same error from poses.csv
    assert main(["evaluate", str(out), str(seq_dir), "--json"]) == 0
    ev = json.loads(capsys.readouterr().out)
    assert ev["mean_mm"] == pytest.approx(e["mean_mm"], abs=0.01)


def test_interrupted_run_keeps_finished_frames(dev, seq_dir, tmp_path, monkeypatch):
    from clpfpso.trackers import base
    from clpfpso.trackers.run import track
    real = base.TrackerBase.step
    calls = {"n": 0}

    def flaky(self, obs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(self, obs)

    monkeypatch.setattr(base.TrackerBase, "step", flaky)
    out = tmp_path / "res"
    with pytest.raises(KeyboardInterrupt):
        track(seq_dir, algorithm="pso", particles=8, iterations=2, device=dev, out=out, working_width=160)
    rep = json.loads((out / "report.json").read_text())
    assert rep["complete"] is False and rep["frames_done"] == 2
    assert len(list(csv.DictReader(open(out / "poses.csv")))) == 2 * 15


def test_bad_inputs_are_one_line_errors(seq_dir, tmp_path, capsys):
    assert main(["track", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "error" in err and "Traceback" not in err
    assert main(["track", str(seq_dir), "--out", str(tmp_path / "o"), "--frames", "x:y"]) == 2
    assert "--frames" in capsys.readouterr().err
    assert main(["track", str(seq_dir), "--out", str(tmp_path / "o"), "--device", "no-such-device"]) == 2
    assert "no OpenCL device matches" in capsys.readouterr().err


def test_track_settings_partition_and_offline_smoothing(dev, seq_dir, tmp_path, capsys):
    out = tmp_path / "res"
    rc = main(["track", str(seq_dir), "--out", str(out), "--algorithm", "pfpso", "--particles", "16",
               "--iterations", "3", "--swarms", "2", "--width", "160", "--device", dev.info.spec, "--no-overlays",
               "--partition", "all:2,arms:1", "--set", "lost_delta=0", "--set", "swap_legs=0.1", "--smooth", "4"])
    assert rc == 0
    assert "smoothed offline (4 Hz)" in capsys.readouterr().out
    rep = json.loads((out / "report.json").read_text())
    s = rep["settings"]
    assert s["partition"] == "all:2,arms:1" and s["lost_delta"] == 0 and s["swap_legs"] == 0.1
    assert rep["smoothing"]["cutoff_hz"] == 4 and rep["error_smoothed"]["frames"] == 5
    assert len(list(csv.DictReader(open(out / "poses_smoothed.csv")))) == 5 * 15
    assert len(list(csv.reader(open(out / "states_smoothed.csv")))) == 6
    # causal results are untouched by the smoother
    assert len(list(csv.DictReader(open(out / "poses.csv")))) == 5 * 15
    assert main(["track", str(seq_dir), "--out", str(tmp_path / "o2"), "--particles", "8", "--width", "160",
                 "--device", dev.info.spec, "--set", "no_such_setting=1"]) == 2
    assert "unknown setting" in capsys.readouterr().err


def test_result_writer_flags_degenerate_frames(tmp_path):
    """Per-frame flags and their summary from the observations (no device: the writer alone)."""
    from clpfpso.observe import Observation
    from clpfpso.output import ResultWriter
    H, W = 18, 32
    good = np.zeros((2, H, W), np.uint8)
    good[:, 5:12, 10:20] = 1
    empty_c2 = good.copy()
    empty_c2[1] = 0

    def obs(sil):
        return Observation(sil, np.ones(sil.shape, np.float32), sil.copy())
    w = ResultWriter(tmp_path, [f"j{k}" for k in range(15)], [f"d{k}" for k in range(26)], ["c1", "c2"], (W, H),
                     25.0, {}, overlays=False)
    sils = [good, empty_c2, empty_c2, good, empty_c2, np.zeros_like(good)]
    for f, s in enumerate(sils):
        w.add(f, np.zeros(26), np.zeros((15, 3)), 1.0 if f == 5 else 0.5, 0.01, info={"lost": f == 5},
              observation=obs(s))
    rep = w.close()
    on = json.loads((tmp_path / "report.json").read_text())
    assert on["flags_summary"] == rep["flags_summary"]
    fr = rep["frames"]
    assert "flags" not in fr[0] and "flags" not in fr[3]
    assert fr[1]["flags"] == ["no silhouette"] and fr[1]["flag_cameras"] == {"no silhouette": ["c2"]}
    assert fr[5]["flags"] == ["lost", "no overlap", "no silhouette"]
    assert fr[5]["flag_cameras"] == {"no silhouette": ["c1", "c2"]}
    assert rep["flags_summary"] == {"no silhouette": {"frames": 4, "ranges": "1-2, 4-5", "cameras": ["c2", "c1"]},
                                    "lost": {"frames": 1, "ranges": "5"}, "no overlap": {"frames": 1, "ranges": "5"}}

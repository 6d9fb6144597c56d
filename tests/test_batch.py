"""clpfpso batch (clpfpso.batch): trials found, settings merged, and on a LocalCluster of 2 worker processes a
worker SIGKILLed mid-trial whose task is retried and gives poses byte-identical to a serial track run."""
from __future__ import annotations

import csv
import json
import os
import signal
import threading
import time

import pytest

from clpfpso.errors import InputError

FRAMES = 8
TRACK = dict(algorithm="pf", particles=64, seed=3, snapshot_every=2, overlays=False)
WIDTH = 160
# limb_refine=0: the paper's PF-PSO (batched trials with the default refinement: tests/test_track_batch.py)
TRACK_BATCHED = dict(algorithm="pfpso", particles=16, iterations=3, swarms=2, seed=3, overlays=False, limb_refine=0)


def _dask():
    """distributed, or a skip (a failure under CI, where .ci/run sets CLPFPSO_REQUIRE_READERS=1 and the test
    extra installs it)."""
    try:
        import distributed
    except ImportError as e:
        if os.environ.get("CLPFPSO_REQUIRE_READERS") == "1":
            raise
        pytest.skip(f"dask.distributed is not installed (pip install 'clpfpso[batch]'): {e}")
    return distributed


def _seq(path):
    (path).mkdir(parents=True)
    (path / "sequence.json").write_text("{}")


def test_find_trials_recursive_not_inside_a_trial(tmp_path):
    from clpfpso.batch import find_trials
    for p in ("b", "a/x", "a/y", "c/deep/er", ".hidden/z"):
        _seq(tmp_path / p)
    _seq(tmp_path / "b" / "inner")  # a folder inside a trial is part of it (c1/, bg/), never another trial
    names = [n for n, _ in find_trials(tmp_path)]
    assert names == ["a/x", "a/y", "b", "c/deep/er"]
    assert [n for n, _ in find_trials(tmp_path / "b")] == ["b"]  # the root itself a trial
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no sequence folder"):
        find_trials(tmp_path / "empty")
    with pytest.raises(InputError, match="not a folder"):
        find_trials(tmp_path / "missing")


def _args(argv):
    from clpfpso.cli import build_parser
    return build_parser().parse_args(["batch", *argv])


def test_config_then_flags_win(tmp_path):
    from clpfpso.commands.batch import resolve_settings
    conf = tmp_path / "batch.toml"
    conf.write_text('particles = 64\nseed = 7\nalgorithm = "pf"\nno-overlays = true\nout = "R"\n'
                    'set = {motion_gain = 0}\nsmooth = 6\n')
    a = _args(["T", "--config", str(conf), "--seed", "0", "--iterations", "10", "--set", "lost_delta=0"])
    resolve_settings(a)
    # the flag --seed 0 (its default value, given on the command line) wins over the file's 7
    assert (a.particles, a.seed, a.algorithm, a.no_overlays, a.out, a.smooth) == (64, 0, "pf", True, "R", 6.0)
    assert a.set == ["motion_gain=0", "lost_delta=0"] and a.iterations == 10 and a.layers == 5 and a.workers is None
    a = _args(["T"])
    resolve_settings(a)
    from clpfpso.batch import GPU_BATCH
    assert (a.gpu_batch, a.cpu_batch) == (GPU_BATCH, 1)
    assert (a.particles, a.seed, a.algorithm, a.no_overlays, a.set) == (None, 0, "pfpso", False, [])


@pytest.mark.parametrize("text, field, msg", [
    ("particle = 3\n", "particle", "unknown setting"),
    ("particles = 3.5\n", "particles", "must be an integer"),
    ("seed = true\n", "seed", "must be an integer"),
    ('algorithm = "ga"\n', "algorithm", "must be one of"),
    ("no_overlays = 1\n", "no_overlays", "true or false"),
    ("set = 3\n", "set", "table"),
    ("particles = \n", None, "not valid TOML"),
])
def test_config_errors_name_file_and_key(tmp_path, text, field, msg):
    from clpfpso.commands.batch import resolve_settings
    conf = tmp_path / "batch.toml"
    conf.write_text(text)
    a = _args(["T", "--config", str(conf)])
    with pytest.raises(InputError, match=msg) as e:
        resolve_settings(a)
    assert str(conf) in str(e.value) and (field is None or field in str(e.value))


@pytest.fixture(scope="module")
def trials(tmp_path_factory):
    from clpfpso.synth import make_sequence
    root = tmp_path_factory.mktemp("trials")
    make_sequence(root / "a", clip="walk", frames=FRAMES, width=WIDTH, height=90, seed=1, video=False)
    import shutil
    shutil.copytree(root / "a", root / "sub" / "b")  # another trial (the same pictures: one synthesis less)
    (root / "bad").mkdir()
    (root / "bad" / "sequence.json").write_text("{not json")
    return root


@pytest.fixture(scope="module")
def cluster():
    _dask()
    from clpfpso import batch
    from clpfpso.device import open_device
    spec = os.environ.get("CLPFPSO_DEVICE") or open_device().info.spec
    cl, client = batch.local_cluster(workers=2, devices=[spec], dashboard=":0")
    yield client, spec
    client.close()
    cl.close()


def _rows(path):
    with open(path, newline="") as fh:
        return {r["trial"]: r for r in csv.DictReader(fh)}


def _run_killing_a_worker(client, out, task_key: str, results: list, run) -> dict:
    """``run()`` (a run_batch into ``out``) in a thread; once trial "a" has written 3 frames, SIGKILL the one
    worker holding a task whose key contains ``task_key`` (no folder of ``results`` may exist yet: a result
    folder is complete or absent); returns the rows by trial once the batch has ended."""
    got = {}
    th = threading.Thread(target=lambda: got.update(rows=run()))
    th.start()
    killed, t0 = None, time.time()
    while killed is None and time.time() - t0 < 60:
        logs = list(out.glob(".tmp-a-*/frames.jsonl"))
        if logs and logs[0].read_text().count("\n") >= 3:
            busy = [w for w, keys in client.processing().items() if any(task_key in str(k) for k in keys)]
            assert len(busy) == 1
            pid = client.run(os.getpid, workers=busy)[busy[0]]
            os.kill(pid, signal.SIGKILL)
            killed = pid
            assert not any((out / name).exists() for name in results)
        time.sleep(0.05)
    th.join(120)
    assert killed is not None and not th.is_alive() and "rows" in got
    return {r["trial"]: r for r in got["rows"]}


def _assert_same_as_serial(trials, out, tmp_path, name: str, spec, track_kw) -> None:
    """Trial ``name``'s poses and states in ``out`` are the bytes of a serial track run, same seed and device."""
    import clpfpso
    ref = tmp_path / "ref" / name
    clpfpso.track(trials / name, out=ref, working_width=WIDTH, device=spec, **track_kw)
    for f in ("poses.csv", "states.csv"):
        assert (out / name / f).read_bytes() == (ref / f).read_bytes(), (name, f)


def test_lost_worker_retried_and_equal_to_serial(trials, cluster, tmp_path):
    from clpfpso import batch
    client, spec = cluster
    # every worker pinned to the device through CLPFPSO_DEVICE (DevicePlugin)
    assert set(client.run(lambda: os.environ.get("CLPFPSO_DEVICE")).values()) == {spec}
    out = tmp_path / "R"
    seen = []
    rows = _run_killing_a_worker(client, out, "trial-a-", ["a"], lambda: batch.run_batch(
        trials, out, client=client, track_kw=TRACK, width=WIDTH, frame_delay=0.4, progress=seen.append))
    assert rows["a"]["status"] == rows["sub/b"]["status"] == "done"
    assert rows["bad"]["status"].startswith("error: ") and "sequence.json" in rows["bad"]["status"]
    assert len(seen) == 3
    assert json.loads((out / "a" / "batch.json").read_text())["resumed"] is True  # from the lost run's snapshot
    assert not list(out.glob(".tmp-*")) and not (out / "a" / "resume.npz").exists()
    assert _rows(out / "summary.csv") == {k: {f: str(v) for f, v in r.items()} for k, r in rows.items()}
    assert int(rows["a"]["frames"]) == FRAMES and float(rows["a"]["mean_error_mm"]) > 0
    for name in ("a", "sub/b"):
        _assert_same_as_serial(trials, out, tmp_path, name, spec, TRACK)

    # a re-run skips what is done (files untouched) and tries the bad trial again; here through the scheduler's
    # address, as on a user's own cluster (run_batch makes its own Client)
    before = (out / "a" / "poses.csv").stat().st_mtime_ns
    again = {r["trial"]: r for r in batch.run_batch(trials, out, scheduler=client.scheduler.address,
                                                    track_kw=TRACK, width=WIDTH)}
    assert again["a"]["status"] == again["sub/b"]["status"] == "skipped (done)"
    assert again["a"]["worker"] == rows["a"]["worker"] and again["bad"]["status"].startswith("error")
    assert (out / "a" / "poses.csv").stat().st_mtime_ns == before


def test_batched_group_lost_worker_retried_and_equal_to_serial(trials, cluster, tmp_path):
    """Trials tracked together in one task (run_group, cpu_batch=3 forces it on the CPU worker): its worker
    SIGKILLed mid-group, the scheduler's retry tracks the group again from its first frame, and each trial's
    poses are byte-identical to its own serial track run."""
    from clpfpso import batch
    client, spec = cluster
    kw = dict(TRACK_BATCHED)
    out = tmp_path / "R"
    rows = _run_killing_a_worker(client, out, "trials-3-", ["a", "sub/b"], lambda: batch.run_batch(
        trials, out, client=client, track_kw=kw, width=WIDTH, frame_delay=0.4, cpu_batch=3))
    assert rows["a"]["status"] == rows["sub/b"]["status"] == "done"
    assert rows["bad"]["status"].startswith("error: ") and "sequence.json" in rows["bad"]["status"]
    for name in ("a", "sub/b"):
        info = json.loads((out / name / "batch.json").read_text())
        assert info["batched_with"] == 2 and info["resumed"] is False
        assert json.loads((out / name / "report.json").read_text())["batch"]["sequences"] == 2
        _assert_same_as_serial(trials, out, tmp_path, name, spec, kw)
    assert not list(out.glob(".tmp-*"))


def test_tasks_are_sized_by_each_workers_device(trials, cluster, tmp_path, monkeypatch):
    """_Feeder asks each worker for its device's kind and sizes its tasks by it: a worker that says "gpu" gets
    gpu_batch trials a task (run_group), a "cpu" one cpu_batch (run_trial), each task pinned to its worker;
    every trial is tracked once.  The kinds are faked here (both workers are PoCL), the tracking is real."""
    import uuid
    from clpfpso import batch
    client, spec = cluster
    workers = sorted(client.scheduler_info()["workers"])
    kinds = {workers[0]: "gpu", workers[1]: "cpu"}
    asked = []

    def fake_run(func, *args, workers=None, **kw):
        assert func is batch.worker_kind
        asked.extend(workers)
        return {w: kinds[w] for w in workers}
    monkeypatch.setattr(client, "run", fake_run)
    out = tmp_path / "R"
    out.mkdir()
    todo = [(f"t{i}", trials / "a", batch.tmp_name(f"t{i}") + uuid.uuid4().hex[:12]) for i in range(5)]
    feeder = batch._Feeder(client, todo, out, dict(TRACK_BATCHED), None, WIDTH, 0.0, gpu_batch=3, cpu_batch=1)
    assert sorted(asked) == workers
    first = sorted((len(names), addr) for addr, names in feeder.inflight.values())
    assert first == [(1, workers[1]), (3, workers[0])]
    rows = list(feeder)
    assert sorted(r["trial"] for r in rows) == [f"t{i}" for i in range(5)]
    assert all(r["status"] == "done" for r in rows), rows
    ref = (out / "t0" / "poses.csv").read_bytes()
    assert all((out / f"t{i}" / "poses.csv").read_bytes() == ref for i in range(5))  # one trial, five times
    with pytest.raises(InputError, match="positive integer"):
        batch._Feeder(client, [], out, {}, None, None, 0.0, gpu_batch=0, cpu_batch=1)


def test_cli_all_done_needs_no_cluster(tmp_path, capsys):
    """Every trial done: the command reads the results, starts no cluster, and says so; bad input is one line."""
    _dask()
    from clpfpso import batch
    from clpfpso.cli import main
    out, trials = tmp_path / "R", tmp_path / "T"
    for name in ("a", "sub/b"):  # results as a finished batch leaves them
        _seq(trials / name)
        (out / name).mkdir(parents=True)
        (out / name / "report.json").write_text(json.dumps(
            {"complete": True, "frames_done": 5, "error": {"mean_mm": 12.345}, "time": {"frames_per_second": 2.0},
             "settings": {"device": {"name": "devX"}}}))
    conf = tmp_path / "b.toml"
    conf.write_text(f'out = "{out}"\nparticles = 64\n')
    assert main(["batch", str(trials), "--config", str(conf)]) == 0
    cap = capsys.readouterr()
    assert "0 tracked, 2 already done, 0 failed" in cap.out and "dashboard" not in cap.err
    rows = _rows(out / batch.SUMMARY_NAME)
    assert rows["a"] == {"trial": "a", "frames": "5", "mean_error_mm": "12.35", "frames_per_second": "2.000",
                         "device": "devX", "worker": "", "status": "skipped (done)"}
    # a result folder that is not complete (an interrupted `clpfpso track` there) is not replaced nor skipped
    _seq(trials / "c")
    (out / "c").mkdir()
    (out / "c" / "report.json").write_text(json.dumps({"complete": False}))
    assert main(["batch", str(trials), "--out", str(out)]) == 1
    cap = capsys.readouterr()
    assert "trial c: error: " in cap.err and "holds no complete result" in cap.err and "dashboard" not in cap.err
    assert _rows(out / batch.SUMMARY_NAME)["c"]["status"].startswith("error: ")
    assert main(["batch", str(trials), "--out", str(out), "--workers", "0"]) == 2
    assert main(["batch", str(trials), "--out", str(out), "--gpu-batch", "0"]) == 2
    assert main(["batch", str(trials), "--out", str(out), "--scheduler", "tcp://x:1", "--workers", "2"]) == 2
    err = capsys.readouterr().err
    assert "--gpu-batch must be >= 1" in err
    assert "--workers must be >= 1" in err and "--workers is for the local cluster" in err
    assert "Traceback" not in err


def test_without_dask_one_line(tmp_path, monkeypatch, capsys):
    """dask is optional: without it `batch` says how to get it (one line) and `track`'s modules never need it."""
    import sys
    from clpfpso.cli import main
    _seq(tmp_path / "T" / "a")
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    assert main(["batch", str(tmp_path / "T"), "--out", str(tmp_path / "R")]) == 2
    err = capsys.readouterr().err
    assert "pip install 'clpfpso[batch]'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "R").exists()  # nothing written before the check

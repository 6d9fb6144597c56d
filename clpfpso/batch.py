"""Many trials on dask.distributed: every sequence folder under a root is one task (``clpfpso batch``).

``run_batch(trials_dir, out, client=None, scheduler=None, workers=None, ...) -> list[dict]`` (the summary rows)

* Trials: every folder under ``trials_dir`` that holds a ``sequence.json`` (found recursively; the folders
  inside a trial are not searched).  A trial's name is its path relative to ``trials_dir`` (``trials_dir``'s own
  name when it is a trial itself); its result folder is ``out/<name>``.
* Cluster: ``client`` (a ``distributed.Client``, yours), else ``scheduler`` (``tcp://HOST:8786``: your cluster,
  whose workers pick their device by their own ``CLPFPSO_DEVICE``), else a ``LocalCluster`` of one process per
  working OpenCL device (``workers=N``: N processes round the working devices, e.g. 2 on one 2-core PoCL
  device), each worker pinned to its device by ``CLPFPSO_DEVICE`` (:class:`DevicePlugin`).  One code path: a
  Client.
* Results: each task tracks into ``out/.tmp-<name>-<uuid>`` and renames it to ``out/<name>`` when complete, so a
  result folder is complete or absent; a trial whose result folder exists is skipped.  A task whose worker is
  lost is rescheduled by the scheduler on another worker (dask: ``distributed.scheduler.allowed-failures``)
  and resumes from the snapshot the lost run left in its temporary folder (``track(resume=True)``): the result
  files are byte-identical to a serial ``clpfpso track`` with the same seed on the same kind of device.  A
  temporary folder left by an interrupted batch is resumed the same way by the next one.
* Several trials per task (``gpu_batch`` on a worker whose device is a GPU, default :data:`GPU_BATCH`;
  ``cpu_batch`` on a CPU one, default 1): :func:`run_group` tracks them in the same launches
  (clpfpso.trackers.run.track_batch), each into its own temporary folder, with the files of its own serial
  run; tasks are handed out as workers free up, each sized to its worker (:class:`_Feeder`).  A batch keeps no
  snapshots: a lost worker's batch is tracked again from its first frame.
* ``out/summary.csv`` (:data:`SUMMARY_FIELDS`) is rewritten as each task finishes.

Dask is an optional dependency (``pip install clpfpso[batch]``); nothing else in clpfpso imports this module.
"""
from __future__ import annotations

import csv
import json
import os
import shutil
import socket
import sys
import time
import uuid
from pathlib import Path

from .errors import InputError

SUMMARY_FIELDS = ["trial", "frames", "mean_error_mm", "frames_per_second", "device", "worker", "status"]
SUMMARY_NAME = "summary.csv"
# trials per task on a GPU worker, tracked in the same launches (clpfpso.trackers.run.track_batch): one trial is
# 300 x 4 work-groups per launch, a few percent of a 132-SM GPU; on a CPU device a batch gains nothing (the
# work-groups already fill its cores), so a CPU worker takes one trial per task
GPU_BATCH = 16
TMP_PREFIX = ".tmp-"
INFO_NAME = "batch.json"  # in each result folder: where and how it was made (the summary of a skipped trial)


def require_dask():
    """Import distributed, or a one-line InputError saying how to get it."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise InputError("clpfpso batch needs dask.distributed: pip install 'clpfpso[batch]'",
                         field="batch") from None
    return distributed


def find_trials(root) -> list[tuple[str, Path]]:
    """``(name, folder)`` of every sequence folder under ``root``, sorted by name."""
    root = Path(root)
    if not root.is_dir():
        raise InputError("is not a folder", path=root, field="TRIALS_DIR")
    if (root / "sequence.json").is_file():
        return [(root.resolve().name, root)]
    found = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        if "sequence.json" in filenames:
            found.append((Path(dirpath).relative_to(root).as_posix(), Path(dirpath)))
            dirnames[:] = []  # a trial's own sub-folders (c1/, bg/) are not trials
    if not found:
        raise InputError("holds no sequence folder (a folder with sequence.json)", path=root, field="TRIALS_DIR")
    return sorted(found)


def tmp_name(name: str) -> str:
    return TMP_PREFIX + name.replace("/", "__") + "-"


def leftover_tmp(out: Path, name: str) -> Path | None:
    """The newest temporary folder an interrupted batch left for ``name`` (resumed), or None."""
    cands = [p for p in out.glob(tmp_name(name) + "*") if p.is_dir() and len(p.name) == len(tmp_name(name)) + 12]
    return max(cands, key=lambda p: p.stat().st_mtime) if cands else None


try:  # the plugin's base class; without dask the module still imports (require_dask says how to get it)
    from distributed import WorkerPlugin as _PluginBase
except ImportError:  # pragma: no cover
    _PluginBase = object


class DevicePlugin(_PluginBase):
    """A dask WorkerPlugin that pins worker i of a LocalCluster (its name) to ``specs[i % len(specs)]`` through
    ``CLPFPSO_DEVICE``, before any task opens a device."""

    name = "clpfpso-device"

    def __init__(self, specs: list[str]):
        self.specs = list(specs)

    def setup(self, worker):
        try:
            i = int(worker.name)
        except (TypeError, ValueError):
            i = sum(map(ord, str(worker.name)))
        os.environ["CLPFPSO_DEVICE"] = self.specs[i % len(self.specs)]
        _DEVICES.clear()

    def teardown(self, worker):
        pass

    def transition(self, key, start, finish, **kw):
        pass


_DEVICES: dict = {}  # spec -> Device of this worker process (kernels built once per worker, not per trial)


def _worker_device(spec):
    from .device import open_device
    key = spec or os.environ.get("CLPFPSO_DEVICE") or "best"
    if key not in _DEVICES:
        _DEVICES[key] = open_device(spec)
    return _DEVICES[key]


def _worker_name() -> str:
    try:
        from distributed import get_worker
        w = get_worker()
        return f"{w.name}@{socket.gethostname()}"
    except Exception:  # noqa: BLE001  (not on a dask worker: a serial call)
        return f"pid{os.getpid()}@{socket.gethostname()}"


def _row_from_result(name: str, folder: Path, status: str, worker: str | None = None) -> dict:
    rep = json.loads((folder / "report.json").read_text())
    info = {}
    if (folder / INFO_NAME).exists():
        info = json.loads((folder / INFO_NAME).read_text())
    err = (rep.get("error") or {}).get("mean_mm")
    fps = (rep.get("time") or {}).get("frames_per_second")
    return {"trial": name, "frames": rep.get("frames_done", len(rep.get("frames", []))),
            "mean_error_mm": "" if err is None else f"{err:.2f}",
            "frames_per_second": "" if fps is None else f"{fps:.3f}",
            "device": ((rep.get("settings") or {}).get("device") or {}).get("name", ""),
            "worker": worker if worker is not None else info.get("worker", ""), "status": status}


def run_trial(name: str, sequence: str, out: str, tmp: str, track_kw: dict, frames=None, width=None,
              frame_delay: float = 0.0) -> dict:
    """One task: track ``sequence`` into ``out/tmp`` (resuming what a lost attempt left there), rename it to
    ``out/name`` when complete; returns the trial's summary row.  A bad trial is a row with status
    ``error: ...`` (the batch goes on); a worker's death is the scheduler's to retry."""
    from .commands import checks as C
    from .sequence import load_sequence
    from .trackers.run import track
    out, worker = Path(out), _worker_name()
    final, tmpdir = out / name, out / tmp
    if _complete(final):  # another attempt finished it
        shutil.rmtree(tmpdir, ignore_errors=True)
        return _row_from_result(name, final, "done")
    try:
        seq = load_sequence(sequence, require_init=False)
        rng = C.parse_frames(frames, seq.n_frames)
        w = C.check_width(width, seq.cameras)
        kw = dict(track_kw)
        kw["device"] = _worker_device(kw.get("device"))
        progress = None if not frame_delay else (lambda done, total, dt, err: time.sleep(frame_delay))
        t0 = time.perf_counter()
        resume = _resumable(tmpdir)
        try:
            res = track(seq, frames=rng, out=tmpdir, working_width=w, progress=progress, resume=resume, **kw)
        except InputError as e:
            # what an earlier attempt left is unusable (other settings, a damaged snapshot); never when another
            # process holds the folder (field 'out': a duplicate attempt still writing)
            inside = e.path is not None and Path(e.path).resolve().is_relative_to(tmpdir.resolve())
            if not resume or e.field == "out" or not inside:
                raise
            # what an older batch left cannot be resumed with these settings: start again
            shutil.rmtree(tmpdir, ignore_errors=True)
            res = track(seq, frames=rng, out=tmpdir, working_width=w, progress=progress, **kw)
        return _finish(name, sequence, res, tmpdir, final, worker, resumed=bool(resume), t0=t0)
    except Exception as e:  # noqa: BLE001  (one bad trial must not stop the batch; its row says why)
        return _error_row(name, e, worker)


def _error_row(name: str, e: BaseException, worker: str = "") -> dict:
    msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return {"trial": name, "frames": "", "mean_error_mm": "", "frames_per_second": "", "device": "",
            "worker": worker, "status": f"error: {msg}"}


def _finish(name: str, sequence, res, tmpdir: Path, final: Path, worker: str, resumed: bool, t0: float,
            batched: int = 1) -> dict:
    """A tracked trial's temporary folder renamed into place (when complete); its summary row."""
    if not res.report.get("complete", True):
        raise InputError("the run did not complete", path=tmpdir)
    info = {"trial": name, "sequence": str(sequence), "worker": worker, "resumed": resumed,
            "batched_with": batched, "wall_seconds": time.perf_counter() - t0}
    (tmpdir / INFO_NAME).write_text(json.dumps(info, indent=1) + "\n")
    final.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.rename(tmpdir, final)
    except OSError:
        if not _complete(final):
            raise
        shutil.rmtree(tmpdir, ignore_errors=True)  # a duplicate attempt won the rename
    return _row_from_result(name, final, "done", worker)


def run_group(trials: list, out: str, track_kw: dict, frames=None, width=None, frame_delay: float = 0.0) -> list:
    """One task of several trials ``[(name, sequence, tmp), ...]`` tracked together in the same launches
    (clpfpso.trackers.run.track_batch: B sequences per launch, for a GPU worker); returns their summary rows.

    A trial already complete is skipped; one whose temporary folder holds a snapshot (a serial attempt that
    was lost) is resumed by itself (:func:`run_trial`); the others are tracked in lock-step, grouped by frame
    range and working width, each into its temporary folder, renamed into place when complete.  A batch keeps
    no snapshots: when its worker is lost, the scheduler's retry tracks its trials again from their first
    frame, and their files are still those of a serial ``clpfpso track`` with the same seed on the same kind
    of device (track_batch's contract)."""
    from .commands import checks as C
    from .sequence import load_sequence
    from .trackers.run import track_batch
    out, worker = Path(out), _worker_name()
    rows, todo = {}, {}
    kw = dict(track_kw)
    for name, sequence, tmp in trials:
        final, tmpdir = out / name, out / tmp
        try:
            if _complete(final):  # another attempt finished it
                shutil.rmtree(tmpdir, ignore_errors=True)
                rows[name] = _row_from_result(name, final, "done")
                continue
            if (tmpdir / "resume.npz").exists():
                rows[name] = run_trial(name, sequence, str(out), tmp, track_kw, frames, width, frame_delay)
                continue
            shutil.rmtree(tmpdir, ignore_errors=True)  # what a lost batch left: tracked again from the start
            seq = load_sequence(sequence, require_init=False)
            rng = C.parse_frames(frames, seq.n_frames)
            w = C.check_width(width, seq.cameras)
            todo.setdefault((rng, w), []).append((name, sequence, seq, tmpdir))
        except Exception as e:  # noqa: BLE001
            rows[name] = _error_row(name, e, worker)
    if todo:
        kw["device"] = _worker_device(kw.get("device"))
        kw.pop("snapshot_every", None)
        progress = None if not frame_delay else (lambda done, total, dt: time.sleep(frame_delay))
    for (rng, w), group in todo.items():
        t0 = time.perf_counter()
        try:
            results = track_batch([g[2] for g in group], [g[3] for g in group], progress=progress, frames=rng,
                                  working_width=w, **kw)
        except Exception as e:  # noqa: BLE001  (a device fault of the whole group: every trial's row says it)
            results = [e] * len(group)
        for (name, sequence, _, tmpdir), res in zip(group, results):
            try:
                if isinstance(res, BaseException):
                    raise res
                n = (res.report.get("batch") or {}).get("sequences", 1)
                rows[name] = _finish(name, sequence, res, tmpdir, out / name, worker, resumed=False, t0=t0,
                                     batched=n)
            except Exception as e:  # noqa: BLE001
                rows[name] = _error_row(name, e, worker)
    return [rows[name] for name, _, _ in trials]


def worker_kind(spec=None) -> str:
    """``"gpu"`` or ``"cpu"``: the kind of this worker's device (a batch sizes its tasks by it); ``"none"``
    when it has none that works (its tasks then fail with the device's message)."""
    try:
        return "gpu" if _worker_device(spec).is_gpu else "cpu"
    except Exception:  # noqa: BLE001
        return "none"


def _complete(folder: Path) -> bool:
    """Whether ``folder`` holds a complete result (its report.json says so)."""
    try:
        return bool(json.loads((folder / "report.json").read_text()).get("complete"))
    except (OSError, ValueError):
        return False


def _resumable(tmpdir: Path) -> bool:
    rep = tmpdir / "report.json"
    if not rep.exists():
        return False
    try:
        return not json.loads(rep.read_text()).get("complete")
    except ValueError:
        return False


def write_summary(path: Path, rows: list[dict]) -> None:
    """The summary CSV, replaced whole (a reader never sees half a file)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=SUMMARY_FIELDS)
        wr.writeheader()
        for r in sorted(rows, key=lambda r: r["trial"]):
            wr.writerow({k: r.get(k, "") for k in SUMMARY_FIELDS})
    os.replace(tmp, path)


class TrialProgress:
    """A progress bar over trials on stderr."""

    def __init__(self, total: int, stream=None):
        self.total, self.done, self.failed, self.skipped = total, 0, 0, 0
        self.stream, self.t0 = stream or sys.stderr, time.perf_counter()

    def __call__(self, row: dict) -> None:
        self.done += 1
        self.failed += row["status"].startswith("error")
        self.skipped += row["status"].startswith("skipped")
        el = time.perf_counter() - self.t0
        bar = "#" * int(30 * self.done / max(self.total, 1))
        ran = self.done - self.skipped
        msg = (f"\r[{bar:<30}] {self.done}/{self.total} trials"
               + (f"  {3600 * ran / max(el, 1e-9):7.1f} trials/h" if ran else "")
               + (f"  {self.skipped} already done" if self.skipped else "")
               + (f"  {self.failed} failed" if self.failed else ""))
        try:
            self.stream.write(msg + ("\n" if self.done == self.total else ""))
            self.stream.flush()
        except (ValueError, OSError):
            pass


def local_cluster(workers: int | None = None, devices: list[str] | None = None, dashboard=":8787",
                  env: dict | None = None):
    """A LocalCluster of ``workers`` processes (default: one per working OpenCL device), one thread each, and a
    Client on it with :class:`DevicePlugin` registered; ``env``: more environment variables of every worker
    (e.g. ``POCL_MAX_PTHREAD_COUNT``).  Returns ``(cluster, client)``."""
    require_dask()
    from distributed import Client, LocalCluster
    if devices is None:
        from .device import working_devices
        devices = [i.spec for i in working_devices()]
        if not devices:
            from .device import HOW_TO_GET_A_DEVICE, DeviceError
            raise DeviceError(HOW_TO_GET_A_DEVICE)
    n = len(devices) if workers is None else int(workers)
    cluster = LocalCluster(n_workers=n, processes=True, threads_per_worker=1, dashboard_address=dashboard,
                           env={"OMP_NUM_THREADS": "1", **(env or {})})
    client = Client(cluster)
    client.register_plugin(DevicePlugin(devices), name=DevicePlugin.name)
    return cluster, client


class _Feeder:
    """Submits the trials to the cluster as its workers free up, each task sized to its worker's device
    (``gpu_batch`` trials on a GPU worker, ``cpu_batch`` on a CPU one: :func:`run_group`, or :func:`run_trial`
    for one) and pinned to it loosely (a lost worker's task is retried on another); iterating yields each
    trial's summary row as its task ends."""

    def __init__(self, client, todo, out, kw, frames, width, frame_delay, gpu_batch, cpu_batch):
        from collections import deque
        from distributed import as_completed
        for name, v in (("gpu_batch", gpu_batch), ("cpu_batch", cpu_batch)):
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise InputError(f"must be a positive integer, got {v!r}", field=name)
        self.client, self.out, self.kw = client, str(Path(out).resolve()), kw
        self.args = (frames, width, frame_delay)
        self.size = {"gpu": int(gpu_batch), "cpu": int(cpu_batch)}
        self.pending = deque((name, str(folder.resolve()), tmp) for name, folder, tmp in todo)
        self.kinds: dict = {}
        self.inflight: dict = {}  # future -> (worker address, trial names)
        self.done = as_completed()
        self._fill()

    def _workers(self) -> list[str]:
        live = sorted(self.client.scheduler_info().get("workers", {}))
        new = [a for a in live if a not in self.kinds]
        if new:  # a worker that joined (or a lost one's restart): ask its device's kind once
            try:
                self.kinds.update(self.client.run(worker_kind, self.kw.get("device"), workers=new))
            except Exception:  # noqa: BLE001  (it could not answer: one trial a task, as on a CPU)
                self.kinds.update({a: "unknown" for a in new})
        return [a for a in live if a in self.kinds]

    def _fill(self) -> None:
        busy = {a for a, _ in self.inflight.values()}
        for addr in self._workers():
            if self.pending and addr not in busy:
                self._submit(addr)
        if self.pending and not self.inflight:  # no worker yet (or all lost): one task for whoever comes
            self._submit(None)

    def _submit(self, addr) -> None:
        n = min(self.size.get(self.kinds.get(addr), 1), len(self.pending))
        group = [self.pending.popleft() for _ in range(n)]
        where = dict(workers=[addr], allow_other_workers=True) if addr is not None else {}
        if n == 1:
            name, seq, tmp = group[0]
            f = self.client.submit(run_trial, name, seq, self.out, tmp, self.kw, *self.args, pure=False,
                                   key=f"clpfpso-trial-{tmp[len(TMP_PREFIX):]}-{uuid.uuid4().hex[:6]}", **where)
        else:
            f = self.client.submit(run_group, group, self.out, self.kw, *self.args, pure=False,
                                   key=f"clpfpso-trials-{n}-{uuid.uuid4().hex[:12]}", **where)
        self.inflight[f] = (addr, [g[0] for g in group])
        self.done.add(f)

    def __iter__(self):
        while self.inflight:
            f = next(self.done)
            _, names = self.inflight.pop(f)
            try:
                got = f.result()
                rows = got if isinstance(got, list) else [got]
            except Exception as e:  # noqa: BLE001  (the scheduler gave up: its workers kept dying)
                rows = [_error_row(n, e) for n in names]
            self._fill()  # the next task goes out before the rows are written
            yield from rows


def run_batch(trials_dir, out, client=None, scheduler: str | None = None, workers: int | None = None,
              devices: list[str] | None = None, track_kw: dict | None = None, frames=None, width=None,
              progress=None, dashboard=":8787", log=None, frame_delay: float = 0.0, gpu_batch: int = GPU_BATCH,
              cpu_batch: int = 1) -> list[dict]:
    """Track every trial under ``trials_dir`` into ``out`` on a dask cluster (module docstring); returns the
    summary rows (also in ``out/summary.csv``).  ``progress(row)`` is called as each trial ends; ``log(text)``
    gets the dashboard address; ``frame_delay``: seconds each worker sleeps after every frame (a slow trial for
    the tests that kill a worker mid-trial); ``gpu_batch`` / ``cpu_batch``: trials per task on a worker whose
    device is a GPU / a CPU, tracked together in the same launches (:func:`run_group`)."""
    require_dask()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    trials = find_trials(trials_dir)
    kw = dict(track_kw or {})
    kw.setdefault("overlays", False)
    rows, todo = {}, []
    for name, folder in trials:
        final = out / name
        if _complete(final):
            rows[name] = _row_from_result(name, final, "skipped (done)")
        elif final.exists():  # not ours to replace (a batch renames only complete results into place)
            rows[name] = {"trial": name, "status": f"error: {final} exists but holds no complete result; remove "
                                                    "it (or finish it with clpfpso track --resume)"}
        else:
            left = leftover_tmp(out, name)
            todo.append((name, folder, left.name if left else tmp_name(name) + uuid.uuid4().hex[:12]))
    summary = out / SUMMARY_NAME
    write_summary(summary, list(rows.values()))
    if progress is not None:
        for r in rows.values():
            progress(r)
    if not todo:
        return [rows[n] for n, _ in trials]
    own = client is None
    cluster = None
    if own:
        if scheduler:
            from distributed import Client
            try:
                client = Client(scheduler, timeout="20s")
            except OSError as e:
                raise InputError(f"cannot reach the dask scheduler: {e}", field="scheduler") from None
        else:
            cluster, client = local_cluster(workers, devices, dashboard)
    try:
        if log is not None and client.dashboard_link:
            try:
                import bokeh  # noqa: F401  (the dashboard's pages; dask[distributed] does not bring it)
                note = ""
            except ImportError:
                note = " (its pages need bokeh: pip install bokeh)"
            log(f"dask dashboard: {client.dashboard_link}{note}")
        feeder = _Feeder(client, todo, out, kw, frames, width, frame_delay, gpu_batch, cpu_batch)
        for row in feeder:
            rows[row["trial"]] = row
            write_summary(summary, list(rows.values()))
            if progress is not None:
                progress(row)
    finally:
        if own:
            client.close()
            if cluster is not None:
                cluster.close()
    return [rows[n] for n, _ in trials]

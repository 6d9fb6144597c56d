"""Results on disk: poses.csv, states.csv, report.json, per-camera overlays, error.png.

Everything is written as frames complete, so an interrupted run keeps what it had done: each frame's CSV rows
are one write, flushed (a file's last row is always a whole frame's, or is cut by a kill mid-write and dropped
on resume); each frame's record is appended to frames.jsonl (flushed); report.json, the summary, is replaced
atomically at most every REPORT_EVERY_S seconds (without the per-frame records, which frames.jsonl holds) and
at the end (with them) (rewriting it whole per frame cost 725 ms at
30,000 frames); overlay videos are Matroska, readable up to the last written cluster when a run is killed.
A lock file (``.clpfpso.lock``, an flock held while the writer lives) refuses a second writer into the same
folder.  ``clpfpso track --resume`` continues an interrupted run from its last tracker snapshot
(``resume.npz``, clpfpso.trackers.snapshot, written every few frames): rows after the snapshot are dropped and
tracked again, bit for bit as the uninterrupted run would have.

Files in the output folder:
  poses.csv    ``frame,joint,x,y,z`` (mm, world, z up; the sequence format's joint names)
  states.csv   ``frame`` + the 26 named DOF of the estimate
  body.json    the tracked body model (:meth:`clpfpso.body.BodyModel.save`), which ``clpfpso export`` needs for
               BVH offsets
  report.json  settings, device, per-frame fitness and time, and with ground truth the mean/std of the
               15-joint error in mm, per frame and overall; per frame ``flags`` (absent when none), kinds:
               "lost" (the tracker's lost-track test), "no overlap" (fitness 1: the model overlaps no
               silhouette in any camera) and those of clpfpso.observe.frame_quality ("no silhouette",
               "huge silhouette", "silhouette at border", "blank image"; their cameras in ``flag_cameras``),
               and ``flags_summary``: {kind: {"frames": count, "ranges": "3-5, 9", "cameras": [...]}}
  frames.jsonl one JSON record per frame (what report.json's ``frames`` holds), appended as frames complete
  overlay_<camera>.mkv (or overlay_<camera>/NNNNNN.png when no video codec works): the model outline drawn
               on the working-resolution frames; a resumed run adds overlay_<camera>_from<NNNNNN>.mkv
  resume.npz   the tracker's last snapshot while a run is incomplete (removed when it completes)
  error.png    error per frame (with ground truth)
"""
from __future__ import annotations

import contextlib
import json
import os
import time
from pathlib import Path

import cv2
import numpy as np

JOINT_ERROR_DEFINITION = ("mean over the 15 joints of the Euclidean distance (mm) between the estimated and "
                          "ground-truth joint; 'std' is the standard deviation of that per-frame error over frames")


def joint_error(est_joints: np.ndarray, gt_joints: np.ndarray) -> float:
    """Mean 15-joint Euclidean error in mm; NaN where ground truth has no finite joint."""
    d = np.linalg.norm(np.asarray(est_joints, float) - np.asarray(gt_joints, float), axis=-1)
    d = d[np.isfinite(d)]
    return float(d.mean()) if d.size else float("nan")


def error_summary(errors) -> dict:
    e = np.asarray([x for x in errors if x is not None and np.isfinite(x)], float)
    if e.size == 0:
        return {"frames": 0, "mean_mm": None, "std_mm": None, "median_mm": None, "max_mm": None}
    return {"frames": int(e.size), "mean_mm": float(e.mean()), "std_mm": float(e.std()),
            "median_mm": float(np.median(e)), "max_mm": float(e.max())}


REPORT_EVERY_S = 5.0   # report.json is rewritten at most this often during a run (and at its end)
LOCK_NAME = ".clpfpso.lock"


def _tmp_name(path: Path) -> Path:
    """A temporary name next to ``path`` that no other process or thread uses (two writers never share one)."""
    import threading
    return path.with_name(f"{path.name}.{os.getpid()}.{threading.get_native_id()}.tmp")


def _atomic_json(path: Path, obj) -> None:
    tmp = _tmp_name(path)
    try:
        tmp.write_text(json.dumps(obj, indent=1, allow_nan=False, default=_jsonable))
        os.replace(tmp, path)
    finally:
        if tmp.exists():  # e.g. the disk was full: no half-written temporary is left behind
            tmp.unlink()


class OutputLock:
    """An exclusive lock on an output folder, held while this object lives (``fcntl.flock`` on LOCK_NAME: the
    kernel releases it when the process dies, so a crash never leaves a stale lock).  A second writer gets an
    InputError naming the folder and the holder's pid."""

    _held: dict = {}  # resolved folder -> OutputLock of this process (one flock per folder per process)

    def __init__(self, out_dir):
        import fcntl
        from .errors import InputError
        self.path = Path(out_dir) / LOCK_NAME
        self.fh = open(self.path, "a+")
        try:
            fcntl.flock(self.fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.fh.seek(0)
            holder = self.fh.read().strip() or "?"
            self.fh.close()
            raise InputError(f"another clpfpso run (pid {holder}) is writing into this folder; wait for it to end "
                             f"or choose another --out", path=Path(out_dir), field="out") from None
        self.fh.seek(0)
        self.fh.truncate()
        self.fh.write(str(os.getpid()))
        self.fh.flush()

    @classmethod
    def acquire(cls, out_dir) -> "OutputLock":
        key = str(Path(out_dir).resolve())
        lock = cls._held.get(key)
        if lock is None or lock.fh.closed:
            lock = cls._held[key] = cls(out_dir)
        return lock

    def release(self) -> None:
        if not self.fh.closed:
            self.fh.close()  # closing the file releases the flock
        for k, v in list(self._held.items()):
            if v is self:
                del self._held[k]


def check_unlocked(out_dir) -> None:
    """Raise the InputError of :class:`OutputLock` now if another process writes into ``out_dir`` (a cheap
    check before any expensive work; the writer takes the lock for real)."""
    if Path(out_dir, LOCK_NAME).exists():
        OutputLock(out_dir).fh.close()


def _frame_of(line: str) -> int | None:
    head = line.split(",", 1)[0]
    return int(head) if head.isascii() and head.isdigit() else None


def _keep_rows_before(path: Path, frame: int, header: bool = True) -> None:
    """Cut a CSV to its header and the whole rows of frames < ``frame`` (a row cut by a kill is dropped)."""
    if not path.exists():
        return
    lines = path.read_text().splitlines(keepends=True)
    keep = lines[:1] if header else []
    for ln in lines[1 if header else 0:]:
        f = _frame_of(ln)
        if ln.endswith("\n") and f is not None and f < frame:
            keep.append(ln)
    path.write_text("".join(keep))


def _records_before(path: Path, frame: int) -> list:
    """frames.jsonl's whole records of frames < ``frame``; the file is cut to them."""
    recs, keep = [], []
    if path.exists():
        for ln in path.read_text().splitlines(keepends=True):
            if not ln.endswith("\n"):
                continue
            try:
                r = json.loads(ln)
            except ValueError:
                continue
            if int(r.get("frame", -1)) < frame:
                recs.append(r)
                keep.append(ln)
        path.write_text("".join(keep))
    return recs


def _jsonable(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


class OverlayWriter:
    """Per camera, the model outline drawn on the frame; an mp4 when a codec works, else PNG frames."""

    def __init__(self, out_dir: Path, names, size, fps: float, enabled: bool = True, suffix: str = ""):
        self.out_dir, self.names, self.size, self.fps = out_dir, list(names), tuple(size), float(fps)
        self.enabled, self.suffix = enabled, suffix
        self.writers: dict = {}
        self.png = False

    def add(self, frame: int, images, masks) -> None:
        if not self.enabled:
            return
        for name, img, mask in zip(self.names, images, masks):
            canvas = img if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
            canvas = np.ascontiguousarray(canvas.copy())
            contours, _ = cv2.findContours((mask > 0).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(canvas, contours, -1, (0, 255, 0), 1, cv2.LINE_AA)
            cv2.putText(canvas, f"{name} #{frame}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 255, 255), 1,
                        cv2.LINE_AA)
            self._write(name, frame, canvas)

    def _write(self, name: str, frame: int, canvas) -> None:
        if not self.png and name not in self.writers:
            # Matroska: a file cut by a kill stays readable (an mp4 without its closing index is not)
            w = cv2.VideoWriter(str(self.out_dir / f"overlay_{name}{self.suffix}.mkv"),
                                cv2.VideoWriter_fourcc(*"mp4v"), self.fps, self.size)
            if w.isOpened():
                self.writers[name] = w
            else:
                self.png = True
        if self.png:
            d = self.out_dir / f"overlay_{name}"
            d.mkdir(exist_ok=True)
            cv2.imwrite(str(d / f"{frame:06d}.png"), canvas)
        else:
            self.writers[name].write(canvas)

    def close(self) -> None:
        for w in self.writers.values():
            w.release()
        self.writers.clear()


def plot_errors(path: Path, frames, errors, title: str = "") -> None:
    """error.png: joint error (mm) per frame, drawn with OpenCV (no plotting library needed)."""
    fr = np.asarray(frames, float)
    er = np.asarray(errors, float)
    ok = np.isfinite(er)
    W, H, L, R, T, B = 800, 360, 60, 20, 30, 40
    img = np.full((H, W, 3), 255, np.uint8)
    cv2.rectangle(img, (L, T), (W - R, H - B), (0, 0, 0), 1)
    if ok.any():
        ymax = max(10.0, float(np.nanmax(er[ok])) * 1.1)
        x0, x1 = float(fr.min()), float(max(fr.max(), fr.min() + 1))
        px = L + (fr - x0) / (x1 - x0) * (W - L - R)
        py = (H - B) - er / ymax * (H - B - T)
        pts = np.stack([px[ok], py[ok]], 1).astype(np.int32)
        cv2.polylines(img, [pts], False, (200, 60, 0), 2, cv2.LINE_AA)
        for q in range(5):
            v = ymax * q / 4
            y = int((H - B) - v / ymax * (H - B - T))
            cv2.line(img, (L - 4, y), (L, y), (0, 0, 0), 1)
            cv2.putText(img, f"{v:.0f}", (5, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        for q in range(5):
            v = x0 + (x1 - x0) * q / 4
            x = int(L + (v - x0) / (x1 - x0) * (W - L - R))
            cv2.putText(img, f"{v:.0f}", (x - 10, H - B + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                        cv2.LINE_AA)
        m = float(np.nanmean(er[ok]))
        ym = int((H - B) - m / ymax * (H - B - T))
        cv2.line(img, (L, ym), (W - R, ym), (0, 0, 200), 1, cv2.LINE_AA)
        cv2.putText(img, f"mean {m:.1f} mm", (W - R - 130, ym - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 200), 1,
                    cv2.LINE_AA)
    cv2.putText(img, title or "15-joint error [mm] per frame", (L, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1,
                cv2.LINE_AA)
    cv2.putText(img, "frame", (W // 2 - 20, H - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)


def frame_flags(fitness: float, info: dict | None, observation, camera_names) -> tuple[list, dict]:
    """(flags, {flag: [camera names]}) of one frame: see the module docstring for the kinds."""
    flags, cams = [], {}
    if info and info.get("lost"):
        flags.append("lost")
    if fitness is not None and fitness >= 1.0 - 1e-6:
        flags.append("no overlap")
    if observation is not None:
        from .observe import frame_quality
        for kind, idx in frame_quality(observation).items():
            flags.append(kind)
            cams[kind] = [camera_names[i] if i < len(camera_names) else str(i) for i in idx]
    return flags, cams


class FlagSummary:
    """Per flag kind: frame count, runs of consecutive frames and the cameras involved (O(1) per frame)."""

    MAX_RANGES = 8

    def __init__(self):
        self.kinds: dict = {}

    def add(self, frame: int, flags, cams: dict) -> None:
        for kind in flags:
            k = self.kinds.setdefault(kind, {"frames": 0, "runs": [], "cameras": []})
            k["frames"] += 1
            if k["runs"] and k["runs"][-1][1] == frame - 1:
                k["runs"][-1][1] = frame
            else:
                k["runs"].append([frame, frame])
            for c in cams.get(kind, []):
                if c not in k["cameras"]:
                    k["cameras"].append(c)

    def summary(self) -> dict:
        out = {}
        for kind, k in self.kinds.items():
            runs = [f"{a}" if a == b else f"{a}-{b}" for a, b in k["runs"][:self.MAX_RANGES]]
            if len(k["runs"]) > self.MAX_RANGES:
                runs.append(f"... {len(k['runs']) - self.MAX_RANGES} more")
            out[kind] = {"frames": k["frames"], "ranges": ", ".join(runs)}
            if k["cameras"]:
                out[kind]["cameras"] = list(k["cameras"])
        return out


class ResultWriter:
    """Writes one tracking run's results as frames complete (module docstring).

    ``resume_from=k``: continue the run in ``out_dir`` at frame k: rows and records of frames >= k are dropped
    (they are tracked again), the rest kept and counted in the report."""

    def __init__(self, out_dir, joint_names, dof_names, camera_names, size, fps: float, settings: dict,
                 overlays: bool = True, body=None, resume_from: int | None = None):
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self._lock = OutputLock.acquire(self.out)
        for stale in self.out.glob("*.tmp"):  # temporaries of a killed run (we hold the lock: none is live)
            stale.unlink()
        if body is not None and resume_from is None:
            body.save(self.out / "body.json")
        self.joint_names, self.dof_names = list(joint_names), list(dof_names)
        self.report = {"settings": settings, "frames": [], "error_definition": JOINT_ERROR_DEFINITION,
                       "complete": False}
        self.camera_names = list(camera_names)
        self._errors: list = []
        self._flags = FlagSummary()
        self.report["flags_summary"] = {}
        names = ("poses.csv", "states.csv", "frames.jsonl")
        if resume_from is None:
            for f in names + ("resume.npz",):
                if (self.out / f).exists():
                    (self.out / f).unlink()
            mode = "w"
        else:
            k = int(resume_from)
            _keep_rows_before(self.out / "poses.csv", k)
            _keep_rows_before(self.out / "states.csv", k)
            for r in _records_before(self.out / "frames.jsonl", k):
                self._count(r)
            self.report["resumed_at"] = self.report.get("resumed_at", []) + [k]
            mode = "a"
        self._poses = open(self.out / "poses.csv", mode, newline="")
        self._states = open(self.out / "states.csv", mode, newline="")
        self._log = open(self.out / "frames.jsonl", mode)
        if self._poses.tell() == 0:
            self._poses.write("frame,joint,x,y,z\n")
        if self._states.tell() == 0:
            self._states.write("frame," + ",".join(self.dof_names) + "\n")
        self.overlay = OverlayWriter(self.out, camera_names, size, fps, overlays,
                                     suffix="" if resume_from is None else f"_from{int(resume_from):06d}")
        # report.json from the start: a run stopped at any point after this is a run --resume recognises
        self._summarise()
        _atomic_json(self.out / "report.json", self.report)
        self._last_report = time.monotonic()

    def _count(self, rec: dict) -> None:
        """Fold one frame record into the report (errors, flags)."""
        self.report["frames"].append(rec)
        if "error_mm" in rec:
            self._errors.append((rec["frame"], rec["error_mm"]))
        if rec.get("flags"):
            self._flags.add(int(rec["frame"]), rec["flags"], rec.get("flag_cameras", {}))

    def save_snapshot(self, next_frame: int, snap: dict) -> None:
        """The tracker's state after the frames before ``next_frame`` (clpfpso.trackers.snapshot), atomically."""
        path = self.out / "resume.npz"
        tmp = _tmp_name(path)
        try:
            with open(tmp, "wb") as fh:
                np.savez(fh, next_frame=np.asarray(int(next_frame)), **snap)
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()

    def add(self, frame: int, state, joints, fitness: float, seconds: float, error: float | None = None,
            images=None, masks=None, info: dict | None = None, observation=None) -> None:
        """One finished frame; ``observation`` (the frame's clpfpso.observe.Observation), when given, is
        checked for degenerate data (frame_quality) and the findings go into the record's ``flags``."""
        # one write per file and frame: a kill leaves whole frames plus at most one cut row (dropped on resume)
        self._poses.write("".join(f"{frame},{name},{p[0]:.3f},{p[1]:.3f},{p[2]:.3f}\n"
                                  for name, p in zip(self.joint_names, joints)))
        self._states.write(f"{frame}," + ",".join(f"{v:.6g}" for v in state) + "\n")
        self._poses.flush()
        self._states.flush()
        rec = {"frame": int(frame), "fitness": float(fitness), "seconds": float(seconds)}
        if error is not None and np.isfinite(error):
            rec["error_mm"] = float(error)
        if info:
            rec.update({k: v for k, v in info.items() if isinstance(v, (int, float, str))})
        flags, cams = frame_flags(fitness, info, observation, self.camera_names)
        if flags:
            rec["flags"] = flags
            if cams:
                rec["flag_cameras"] = cams
        self._count(rec)
        self._log.write(json.dumps(rec, allow_nan=False, default=_jsonable) + "\n")
        self._log.flush()
        if images is not None and masks is not None:
            self.overlay.add(frame, images, masks)
        now = time.monotonic()
        if now - self._last_report >= REPORT_EVERY_S:
            self._last_report = now
            self._summarise()
            # the summary without the per-frame records (they are in frames.jsonl; close() writes them too):
            # rewriting them took 1.2-1.7 s at 10,000 frames (bench/soak.py), every REPORT_EVERY_S
            _atomic_json(self.out / "report.json", {**{k: v for k, v in self.report.items() if k != "frames"},
                                                    "frames_log": "frames.jsonl"})

    def _summarise(self) -> None:
        fr = self.report["frames"]
        secs = np.array([r["seconds"] for r in fr], float)
        self.report["frames_done"] = len(fr)
        if secs.size:
            self.report["time"] = {"mean_seconds_per_frame": float(secs.mean()),
                                   "median_seconds_per_frame": float(np.median(secs)),
                                   "frames_per_second": float(1.0 / secs.mean()) if secs.mean() > 0 else None}
        if self._errors:
            self.report["error"] = error_summary([e for _, e in self._errors])
        self.report["flags_summary"] = self._flags.summary()

    def close(self, extra: dict | None = None, complete: bool = True) -> dict:
        """Finish the files; ``complete`` False marks an interrupted run (what was done stays, and resume.npz
        for ``--resume``).  A second Ctrl-C or a SIGTERM during this is held back until it is done."""
        with held_signals():
            try:
                for fh in (self._poses, self._states, self._log):
                    fh.close()
                self.overlay.close()
                if extra:
                    self.report.update(extra)
                self.report["complete"] = bool(complete)
                self._summarise()
                _atomic_json(self.out / "report.json", self.report)
                if complete and (self.out / "resume.npz").exists():
                    (self.out / "resume.npz").unlink()
                if self._errors:
                    f, e = zip(*self._errors)
                    plot_errors(self.out / "error.png", f, e)
            finally:
                self._lock.release()
        return self.report


@contextlib.contextmanager
def held_signals():
    """Ctrl-C and SIGTERM are ignored inside (in the main thread; elsewhere nothing changes): what runs there
    (closing the result files, writing the frames already tracked) is not cut short by a second interrupt."""
    import signal
    import threading
    held = []
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            held.append((sig, signal.signal(sig, lambda *a: None)))
    try:
        yield
    finally:
        for sig, old in held:
            signal.signal(sig, old)


class AsyncWriter:
    """A :class:`ResultWriter` fed through a bounded queue and written by a thread of its own, so that the
    tracking loop does not wait for the disk or the overlay encoder (issue 14 item 3).

    The same calls as ResultWriter (:meth:`add`, :meth:`save_snapshot`), done in the order given: a snapshot
    is on disk only after the rows of every frame before it.  A failure in the thread (a full disk) is raised
    by the next :meth:`add` / :meth:`save_snapshot` / :meth:`drain` in the caller's thread, and nothing after
    the failed item is written.  :meth:`drain` waits until everything queued is written (signals held: an
    interrupt never drops frames already tracked); :meth:`close` drains, then closes the ResultWriter.
    ``seconds``: the thread's busy time (the "write" stage of the report)."""

    def __init__(self, writer: "ResultWriter", depth: int = 4, nice: int = 0):
        import queue
        import threading
        self.writer = writer
        self.q: "queue.Queue" = queue.Queue(maxsize=max(1, int(depth)))
        self.error: BaseException | None = None
        self.seconds = 0.0
        self.written = -1   # the last frame whose rows are on disk
        self._nice = nice
        self._thread = threading.Thread(target=self._run, name="clpfpso-writer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from .sequence import lower_priority
        lower_priority(self._nice)
        while True:
            item = self.q.get()
            try:
                if item is None:
                    return
                if self.error is not None:
                    continue  # after a failure nothing more is written (a later snapshot would skip frames)
                t0 = time.perf_counter()
                kind, args, kw = item
                try:
                    getattr(self.writer, kind)(*args, **kw)
                    if kind == "add":
                        self.written = int(args[0])
                except BaseException as e:  # noqa: BLE001  (handed to the caller's thread)
                    self.error = e
                self.seconds += time.perf_counter() - t0
            finally:
                self.q.task_done()

    def _raise(self) -> None:
        if self.error is not None:
            raise self.error

    def _put(self, item) -> None:
        self._raise()
        if not self._thread.is_alive():
            raise RuntimeError("the result writer thread has stopped")
        self.q.put(item)

    def add(self, frame: int, state, joints, fitness, seconds, error=None, images=None, masks=None, info=None,
            observation=None) -> None:
        # copies of what the caller may reuse for the next frame (small: a state, joints, the overlay masks)
        copy = (lambda a: None if a is None else np.array(a, copy=True))
        self._put(("add", (frame, copy(state), copy(joints), fitness, seconds, error),
                   {"images": images, "masks": copy(masks), "info": dict(info) if info else info,
                    "observation": observation}))

    def save_snapshot(self, next_frame: int, snap: dict) -> None:
        self._put(("save_snapshot", (next_frame, snap), {}))

    def drain(self, check: bool = True) -> None:
        """Wait until everything queued is written; ``check``: raise the thread's failure, if any."""
        with held_signals():
            if self._thread.is_alive():
                self.q.join()
        if check:
            self._raise()

    def close(self, extra: dict | None = None, complete: bool = True) -> dict:
        self.drain(check=False)
        if self._thread.is_alive():
            self.q.put(None)
            self._thread.join()
        return self.writer.close(extra, complete=complete and self.error is None)

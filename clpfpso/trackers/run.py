"""A whole sequence, end to end: sequence folder -> observations -> tracker -> results on disk.

``track(sequence, algorithm="pfpso", particles=None, iterations=None, swarms=None, seed=0, device=None,
frames=None, out=None, working_width=480, overlays=True, progress=None, **tuning) -> TrackResult``

* ``sequence``: a folder path or a loaded :class:`clpfpso.sequence.Sequence`.
* The initial pose: the sequence's ``init`` joints, else its ground truth at the first tracked frame; the body:
  the sequence's body.json, else sized from those joints (BodyModel.from_joints) with, when ``shape="auto"``
  (the default; ``"joints"`` keeps the joint-sized radii), radii fitted to the start frame's silhouettes
  (clpfpso.shape.estimate_at_start) and a skirt cone where one explains them (``"radii"``: the radii only),
  and with ``shape="skirt"`` the flat skirt panel as another candidate; the report's
  ``settings["body_shape"]`` says which, the scales, the hem and the cone's hem radius.
* Observations: the sequence's masks when it ships them, else background subtraction against its
  background images, else a per-camera median background estimated from (up to 100 of) its frames.
* ``frames``: ``(start, stop)`` half-open, or None for all. Tracking starts at ``start`` from the initial pose
  (which must then be given for that frame: init at ``start`` or ground truth there).
* With ``out``, results are written frame by frame (clpfpso.output.ResultWriter).
* ``prefetch`` (default True): the pipelined frame loop (:func:`pipeline_plan`, :class:`FrameFeed`): one
  decoder thread per view reading ``queue_depth`` frames ahead (``decoder``: "opencv" or "pyav"), the
  observation of frame k+1 in a thread while frame k is tracked, results and overlays written by a thread
  (clpfpso.output.AsyncWriter); the estimates are the same bytes as the serial loop's (``prefetch=False``).
  The report's ``seconds_per_frame_by_stage`` is each stage's work (summed over its threads, so more than the
  wall time per frame), and ``wait`` the tracking thread's wait for observations.
"""
from __future__ import annotations

import os
import queue
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..output import AsyncWriter, ResultWriter, error_summary, joint_error
from ..sequence import get_unless_dead, lower_priority, put_unless_halted

#: track()'s ``shape`` choices (its docstring; clpfpso.shape.estimate_at_start)
SHAPES = ("auto", "skirt", "radii", "joints")


@dataclass
class TrackResult:
    frames: list = field(default_factory=list)
    states: np.ndarray | None = None       # (F, 26)
    joints: np.ndarray | None = None       # (F, 15, 3)
    fitness: np.ndarray | None = None      # (F,)
    seconds: np.ndarray | None = None      # (F,) wall time of tracking (observation excluded)
    errors: np.ndarray | None = None       # (F,) mm, NaN without ground truth
    report: dict = field(default_factory=dict)
    body: object = None                    # the BodyModel that was tracked (sized, shape-fitted)
    smoothed: dict | None = None           # with smooth=HZ: {"states", "joints", "errors"} of the offline smoother

    @property
    def error(self) -> dict:
        return error_summary(self.errors if self.errors is not None else [])


def _initial_joints(seq, start: int, missing_ok: bool = False):
    """``(joints, source)`` of the start pose: the sequence's ``init`` at that frame, else its ground truth;
    with neither, ``(None, None)`` when ``missing_ok`` (track() then finds the pose: clpfpso.autoinit)."""
    if seq.init_joints is not None and seq.init_frame == start:
        return seq.init_joints, "init"
    if seq.ground_truth is not None and start < len(seq.ground_truth):
        gt = seq.ground_truth[start]
        if np.all(np.isfinite(gt)):
            return gt, "ground_truth"
    if missing_ok:
        return None, None
    if seq.init_joints is not None:
        raise InputError(f"the initial pose is given for frame {seq.init_frame}, but tracking starts at frame "
                         f"{start} and there is no complete ground truth there", path=seq.path, field="init")
    raise InputError("no initial pose: the sequence has neither 'init' joints nor ground truth at frame "
                     f"{start}", path=seq.path, field="init")


def make_observer(seq, working_width: int | None = 480, **observer_kw):
    """An Observer for the sequence: masks, given backgrounds, or a median of its frames."""
    from ..observe import Observer
    if seq.has_masks:
        return Observer(seq.cameras, working_width=working_width, **observer_kw)
    if seq.backgrounds is not None:
        return Observer(seq.cameras, working_width=working_width,
                        background=dict(zip(seq.camera_names, seq.backgrounds)), **observer_kw)
    obs = Observer(seq.cameras, working_width=working_width, background="median", **observer_kw)
    step = max(1, seq.n_frames // 100)
    obs.fit_background((seq.frames(i) for i in range(0, seq.n_frames, step)), max_frames=100)
    return obs


def observe_frame(seq, observer, i: int, frames=None):
    frames = seq.frames(i) if frames is None else frames
    if seq.has_masks:
        return observer.observe_masks(seq.masks(i), frames=frames)
    return observer.observe(frames)


def pipeline_plan(prefetch: bool = True, queue_depth: int | None = None, decoder: str | None = None,
                  helper_nice: int | None = None, observe_on_device: bool = False, cores: int | None = None) -> dict:
    """How track()'s frame loop runs (issue 14 item 3), from the options and the number of cores.

    ``threads`` (``prefetch``): decoders (one thread per view), the observation of the next frame and the
    writing in threads of their own, the tracking in the caller's; False: one thread, frame after frame (the
    reference: the same estimates bytes either way).  ``decode_depth``: frames each decoder reads ahead
    (default 2: frame k+2 decodes while k+1 is observed and k tracked); ``write_depth``: frames queued for the
    writer; ``nice``: added to the helper threads' nice value (default 10 on <= 4 cores, where they would
    otherwise take the cores from the OpenCL device's worker threads at every launch, 0 above);
    ``observe_in_thread``: False with ``observe_on_device`` (the device observation shares the tracker's
    queue and buffers, so it runs between the tracker's frames in the tracking thread)."""
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    depth = 2 if queue_depth is None else queue_depth
    if isinstance(depth, bool) or int(depth) != depth or not 1 <= depth <= 64:
        raise InputError(f"must be an integer in 1..64, got {queue_depth!r}", field="queue_depth")
    nice = (10 if cores <= 4 else 0) if helper_nice is None else helper_nice
    if isinstance(nice, bool) or int(nice) != nice or not 0 <= nice <= 19:
        raise InputError(f"must be an integer in 0..19, got {helper_nice!r}", field="helper_nice")
    from ..sequence import DECODERS, default_decoder
    decoder = decoder or default_decoder()
    if decoder not in DECODERS:
        raise InputError(f"must be one of {', '.join(DECODERS)}, got {decoder!r}", field="decoder")
    return {"threads": bool(prefetch), "decode_depth": int(depth), "write_depth": max(2, 2 * int(depth)),
            "nice": int(nice), "decoder": decoder, "observe_in_thread": not observe_on_device, "cores": cores}


class FrameFeed:
    """Observations of frames ``start..stop-1`` in order for the tracking loop: a FrameSource decoding ahead
    (one thread per view) and, unless ``plan["observe_in_thread"]`` is off, a thread observing frame k+1
    while the caller tracks frame k (a queue of one); with ``plan["threads"]`` off, the same decoding and
    observation in the caller's thread (the serial loop).  A failure in any of them is raised by :meth:`get`;
    :meth:`close` stops them all.  ``wait_seconds``: how long the caller waited for observations (the
    pipeline's stall: zero when tracking is the slowest stage)."""

    def __init__(self, seq, observer, start: int, stop: int, plan: dict):
        from ..sequence import FrameSource
        self.seq, self.observer = seq, observer
        self.source = FrameSource(seq, start, stop, depth=plan["decode_depth"], decoder=plan["decoder"],
                                  nice=plan["nice"], threads=plan["threads"])
        self.wait_seconds = 0.0
        self.halt = threading.Event()
        self.q: queue.Queue = queue.Queue(maxsize=1)
        self.thread = None
        self.nice = plan["nice"]
        self.stop = stop
        if plan["threads"] and plan["observe_in_thread"]:
            self.thread = threading.Thread(target=self._run, name="clpfpso-observe", daemon=True)
            self.thread.start()

    def _observe(self):
        i, frames, masks, t_dec = self.source.get()
        t0 = time.perf_counter()
        if masks is not None:
            o = self.observer.observe_masks(masks, frames=frames)
        else:
            o = self.observer.observe(frames)
        return i, o, t_dec, time.perf_counter() - t0

    def _run(self) -> None:
        lower_priority(self.nice)
        try:
            for _ in range(self.source.next, self.stop):
                if not put_unless_halted(self.q, self._observe(), self.halt):
                    return
        except BaseException as e:  # noqa: BLE001  (raised by get() in the tracking thread)
            put_unless_halted(self.q, e, self.halt)

    def get(self, i: int):
        """``(observation, decode seconds, observe seconds)`` of frame ``i`` (the next one)."""
        t0 = time.perf_counter()
        if self.thread is None:
            k, o, t_dec, t_obs = self._observe()
            t_wait = time.perf_counter() - t0 - t_obs
        else:
            item = get_unless_dead(self.q, self.thread,
                                   lambda: RuntimeError(f"the observation thread stopped before frame {i}"))
            if isinstance(item, BaseException):
                raise item
            k, o, t_dec, t_obs = item
            t_wait = time.perf_counter() - t0
        if k != i:
            raise RuntimeError(f"observation of frame {k} arrived for frame {i}")
        self.wait_seconds += t_wait
        return o, t_dec, t_obs

    def close(self) -> None:
        self.halt.set()
        self.source.close()
        if self.thread is not None:
            try:
                while True:
                    self.q.get_nowait()
            except queue.Empty:
                pass
            self.thread.join(timeout=10.0)


def track(sequence, algorithm: str = "pfpso", particles: int | None = None, iterations: int | None = None, swarms=None,
          seed: int = 0, device=None, frames=None, out=None, working_width: int | None = 480,
          overlays: bool = True, progress=None, observer_kw: dict | None = None, prefetch: bool = True,
          shape: str = "auto", smooth: float | None = None, init: str = "given", height_mm: float | None = None,
          resume: bool = False, snapshot_every: int = 10, observe_on_device: bool = False,
          allow_outside: bool = False, queue_depth: int | None = None, decoder: str | None = None,
          helper_nice: int | None = None, settle_frames: int | None = None, **tuning) -> TrackResult:
    """Track ``sequence`` (a folder or a loaded Sequence) and return a TrackResult (and write ``out``).

    The start pose: ``init="given"`` takes the sequence's ``init`` joints at the start frame, else its ground
    truth there, else finds it (clpfpso.autoinit: visual hull, global heading and pose search, PSO
    refinement); ``init="auto"`` always finds it.  ``height_mm``: the subject's stature, a hint for the
    automatic start (default: the visual hull's height).  ``shape="auto"`` fits the body's radii to the start
    frame's silhouettes when the sequence has no body.json, and a skirt cone (clpfpso/body.py "Skirt cone": a
    skirt, a dress or a long coat) when one explains them; ``shape="skirt"`` tries the flat skirt panel too
    (clpfpso/body.py "Skirt panel"), ``shape="radii"`` neither.
    ``settle_frames`` (default clpfpso.autoinit.SETTLE_FRAMES, 8; 0: off): a found start pose is tracked
    through that many frames from the start and back, and the pose it comes back with is kept when it fits the
    start frame better (clpfpso.autoinit.settle_start; the report's ``auto_init.settle``).

    ``resume=True`` continues an interrupted run in ``out`` (same sequence and settings; ``clpfpso track
    --resume``): the tracker is restored from the last snapshot (``resume.npz``, written every
    ``snapshot_every`` frames and when a run is interrupted between frames) and the frames after it are tracked
    again, so the result files are byte-identical to an uninterrupted run on the same device.

    ``allow_outside=True``: the sequence folder's paths may point outside it (an imported session's videos;
    clpfpso.sequence.load_sequence).  ``observe_on_device=True``: the observations are made by OpenCL kernels
    on the tracking device (clpfpso.observe_device.DeviceObserver; the same Observation as the OpenCV path
    within IoU 0.99), with
    frames then observed in the tracking thread between its frames (one queue), still decoded ahead."""
    run = _TrialRun(sequence, algorithm=algorithm, particles=particles, iterations=iterations, swarms=swarms,
                    seed=seed, device=device, frames=frames, out=out, working_width=working_width,
                    overlays=overlays, observer_kw=observer_kw, prefetch=prefetch, shape=shape, smooth=smooth,
                    init=init, height_mm=height_mm, resume=resume, snapshot_every=snapshot_every,
                    observe_on_device=observe_on_device, allow_outside=allow_outside, queue_depth=queue_depth,
                    decoder=decoder, helper_nice=helper_nice, settle_frames=settle_frames, tuning=tuning)
    return _run_one(run, progress)


def _run_one(run: "_TrialRun", progress=None, extra: dict | None = None) -> TrackResult:
    """Track a prepared run with its own Tracker, frame after frame (track()'s loop)."""
    from . import Tracker
    from ..device import device_fault, device_faults
    from .snapshot import restore
    particles = run.tracker_kwargs()["particles"]
    with device_faults(run.device, particles, run.size[0]):  # a failed build or allocation: one line
        tracker = Tracker(run.body, run.cameras, **run.tracker_kwargs())
        tracker.initialize(state=run.init_state, joints=run.init_joints, frame=run.start)
    run.open(tracker.settings(), tracker.dev.describe(), restore=lambda snap: restore(tracker, snap),
             render=lambda state, obs: tracker.fitness.render(state[None].astype(np.float32))[0],
             snapshot=lambda: _snapshot(tracker), extra=extra)
    completed, fault = False, None
    try:
        run.begin()
        for i in range(run.first, run.stop):
            obs = run.observation(i)
            t0 = time.perf_counter()
            est = tracker.step(obs)
            dt = time.perf_counter() - t0
            err = run.record(i, est, dt, obs)
            if progress is not None:
                progress(i - run.start + 1, run.stop - run.start, dt, err)
        run.drain()
        completed = True
    except Exception as e:  # out of device memory or resources mid-run: one line; the frames done are on disk
        fault = device_fault(e, tracker.dev, particles, run.size[0])
        if fault is None:
            raise
        raise fault from e
    finally:
        run.close(completed, fault, tracker_frame=tracker.frame)
    return run.result


def track_batch(sequences, outs=None, progress=None, **options) -> list:
    """Track several sequences in the same launches (issue 15 item 4: one BatchTracker,
    clpfpso.trackers.batch, so that one GPU's throughput grows with the number of sequences).

    Each sequence's result is what ``track(sequence, out=outs[s], **options)`` gives on the same device: the
    same estimates, bit for bit (the same bytes of poses.csv and states.csv), the same report apart from its
    times and its ``batch`` entry.

    * ``sequences``: folders or loaded Sequences; ``outs``: one output folder each (or None: no files).
    * ``options``: :func:`track`'s, the same for every sequence (``seed`` too).  Not ``resume``: a batch's
      tracker state is shared by its sequences, so it keeps no snapshots (``snapshot_every`` is ignored) and a
      lost batch is tracked again from its first frame.
    * Sequences are batched together where they share the number of cameras, the working canvas, the frame
      rate (the motion model's) and the first frame; each such group runs in one BatchTracker.  A group of one,
      or an algorithm or settings the batch tracker does not take (PF, APF, partitioned stages, camera
      weighting, several devices), runs as :func:`track` does, one sequence after the other.  Each report's
      ``batch`` says which: ``{"sequences": B, "index": s}``, or ``{"sequences": 1, "why": ...}``.
    * Unequal lengths: a sequence that has ended is fed its last observation until its group's longest ends
      (those estimates are discarded: the sequences are independent); its files are closed when it ends.
    * ``progress(done, total, seconds)``: after every lock-step frame of a group (``done`` of ``total``), and
      after every frame of a sequence tracked by itself.
    * Returns one entry per sequence, in order: its TrackResult, or the exception that stopped it (a bad
      sequence does not stop the others; a fault of a group's shared tracker stops that group)."""
    import inspect
    from ..device import DeviceSet, open_device
    sequences = list(sequences)
    outs = [None] * len(sequences) if outs is None else list(outs)
    if len(outs) != len(sequences):
        raise InputError(f"{len(outs)} output folders for {len(sequences)} sequences", field="outs")
    if options.get("resume"):
        raise InputError("a batched run keeps no snapshots and cannot resume: resume each with track()",
                         field="resume")
    # track()'s named options with its defaults (the rest is tuning, as in track())
    named = {k: options.pop(k, p.default) for k, p in inspect.signature(track).parameters.items()
             if p.default is not p.empty and k != "progress"}
    named["resume"] = False
    device = named["device"]
    if not (isinstance(device, DeviceSet) and len(device) > 1):
        device = open_device(device[0] if isinstance(device, DeviceSet) else device)
    named["device"] = device
    results: list = [None] * len(sequences)
    runs: dict = {}
    for s, (seq, out) in enumerate(zip(sequences, outs)):
        try:
            runs[s] = _TrialRun(seq, **{**named, "out": out}, tuning=dict(options))
        except Exception as e:  # noqa: BLE001  (this sequence's failure is its entry; the others go on)
            results[s] = e
    groups: dict = {}
    for s, r in runs.items():
        groups.setdefault((len(r.cameras), tuple(r.size), float(r.seq.fps), r.start), []).append(s)
    for members in groups.values():
        why = None if len(members) > 1 else "alone in its group (cameras, working canvas, fps, first frame)"
        bt = None
        if why is None:
            try:
                bt, why = _batch_tracker([runs[s] for s in members])
            except Exception as e:  # noqa: BLE001  (a device fault building the group's tracker: its entries)
                for s in members:
                    results[s] = e
                continue
        if bt is None:
            for s in members:
                try:
                    results[s] = _run_one(runs[s], extra={"batch": {"sequences": 1, "why": why}},
                                          progress=None if progress is None else
                                          (lambda done, total, dt, err: progress(done, total, dt)))
                except Exception as e:  # noqa: BLE001
                    results[s] = e
            continue
        for s, res in zip(members, _run_lockstep([runs[s] for s in members], bt, progress)):
            results[s] = res
    return results


def _batch_tracker(runs):
    """``(BatchTracker, None)`` for the prepared runs, or ``(None, why)`` where the batch tracker does not take
    their settings (an InputError of its own); a device fault is raised (one line)."""
    from ..device import DeviceSet, device_faults
    from .batch import BatchTracker
    kw = runs[0].tracker_kwargs()
    if isinstance(kw["device"], DeviceSet):
        return None, "several devices"
    seed = kw.pop("seed")
    try:
        with device_faults(kw["device"], kw["particles"], runs[0].size[0]):
            bt = BatchTracker([r.body for r in runs], [r.cameras for r in runs], len(runs),
                              seeds=[seed] * len(runs), **kw)
    except InputError as e:
        return None, str(e)
    if any(r.init_state is not None for r in runs):  # a settled start (clpfpso.autoinit.settle_start)
        bt.initialize(states=[r.init_state if r.init_state is not None else r.body.fit_state(r.init_joints)
                              for r in runs], frame=runs[0].start)
    else:
        bt.initialize(joints=[r.init_joints for r in runs], frame=runs[0].start)
    return bt, None


class _OverlayRenderer:
    """The overlay masks of batched sequences: one single-sequence evaluator on the batch's canvas whose body,
    cameras and observation are switched to the sequence's (the masks depend on nothing else), so each
    sequence's overlays are those of its own track() run."""

    def __init__(self, bt):
        from .base import make_fitness
        ev = bt.trk.fitness
        self.ev = make_fitness(bt.dev, bt.bodies[0], bt.rigs[0], size=(ev.width, ev.height), max_particles=1,
                               contours=ev.contours)
        self.bodies, self.rigs, self.current = bt.bodies, bt.rigs, 0

    def masks(self, s: int, state, obs):
        if s != self.current:
            self.ev.set_body(self.bodies[s])
            self.ev.set_cameras(self.rigs[s])
            self.current = s
        self.ev.set_observation(obs)
        return self.ev.render(state[None].astype(np.float32))[0]


def _run_lockstep(runs, bt, progress=None) -> list:
    """Track the prepared runs in lock-step with BatchTracker ``bt`` (track_batch); one result or exception
    per run.  A run whose observation or writing fails stops alone (its sequence is then fed another's
    observation, its estimates discarded); a failure of the shared step stops every run still going."""
    from ..device import device_fault
    B = len(runs)
    renderer = [None]
    def render(s):
        def paint(state, obs):
            if renderer[0] is None:
                renderer[0] = _OverlayRenderer(bt)
            return renderer[0].masks(s, state, obs)
        return paint
    out: list = [None] * B
    going = [True] * B
    last: list = [None] * B
    start, stop = runs[0].start, max(r.stop for r in runs)

    def stop_run(s, exc=None):
        going[s] = False
        try:
            runs[s].close(exc is None, None)
            out[s] = runs[s].result if exc is None else exc
        except Exception as e:  # noqa: BLE001
            out[s] = exc if exc is not None else e
    try:
        for s, r in enumerate(runs):
            try:  # (an output folder that cannot be written stops that run alone)
                r.open(bt.trk.settings(), bt.dev.describe(), render=render(s), snapshot=None,
                       extra={"batch": {"sequences": B, "index": s}})
                r.begin()
            except Exception as e:  # noqa: BLE001
                stop_run(s, e)
        for i in range(start, stop):
            for s, r in enumerate(runs):
                if going[s] and i < r.stop:
                    try:
                        last[s] = r.observation(i)
                    except Exception as e:  # noqa: BLE001
                        stop_run(s, e)
            if not any(going):
                break
            fill = next(o for o in last if o is not None)  # for a run stopped before its first observation
            t0 = time.perf_counter()
            ests = bt.step([o if o is not None else fill for o in last])
            dt = time.perf_counter() - t0
            for s, r in enumerate(runs):
                if going[s] and i < r.stop:
                    try:
                        r.record(i, ests[s], dt, last[s])
                        if i + 1 == r.stop:
                            r.drain()
                            stop_run(s)
                    except Exception as e:  # noqa: BLE001
                        stop_run(s, e)
            if progress is not None:
                progress(i - start + 1, stop - start, dt)
    except Exception as e:  # the shared step failed: every run still going stops with it (a fault: one line)
        fault = device_fault(e, bt.dev, bt.trk.n, runs[0].size[0]) or e
        for s in range(B):
            if going[s]:
                stop_run(s, fault)
    finally:
        for s in range(B):  # an interrupt (KeyboardInterrupt): what was tracked is written, run by run
            if going[s]:
                going[s] = False
                try:
                    runs[s].close(False, None)
                except Exception:  # noqa: BLE001  (the interrupt is the exception to show)
                    pass
    return out


class _TrialRun:
    """One sequence's run around a tracker: everything :func:`track` does before, around and after the
    tracker's ``step`` -- the sequence, the frame range, the observer, the start pose and the body (before a
    tracker exists), then the result writer, the frame feed and the TrackResult.  :func:`track` drives one with
    its own Tracker; :func:`track_batch` drives several in lock-step with one BatchTracker.

    Order: construct, build the tracker from ``body``, ``cameras`` and :meth:`tracker_kwargs`, initialize it
    at ``start`` from ``init_joints``, :meth:`open`, then (inside a ``try``) :meth:`begin` and per frame ``i`` in
    ``first..stop-1``:
    :meth:`observation`, the tracker's step, :meth:`record`; then :meth:`drain` and, always (a ``finally``),
    :meth:`close`, which leaves the TrackResult in ``result``."""

    def __init__(self, sequence, *, algorithm, particles, iterations, swarms, seed, device, frames, out,
                 working_width, overlays, observer_kw, prefetch, shape, smooth, init, height_mm, resume,
                 snapshot_every, observe_on_device, allow_outside, queue_depth, decoder, helper_nice, tuning,
                 settle_frames=None):
        from ..body import BodyModel
        from ..sequence import Sequence, load_sequence
        from .base import default_split

        # the split not given, as the Tracker would take it, so that the report and every check see the numbers
        particles, iterations = default_split(algorithm, particles, iterations)
        # a sequence without init or ground truth is tracked too: the start pose is then found (clpfpso.autoinit)
        seq = sequence if isinstance(sequence, Sequence) else load_sequence(sequence, require_init=False,
                                                                             allow_outside=allow_outside)
        start, stop = (0, seq.n_frames) if frames is None else frames
        start = int(start)
        stop = seq.n_frames if stop is None else min(int(stop), seq.n_frames)
        if not (0 <= start < stop):
            raise InputError(f"frame range {start}:{stop} is empty or outside 0:{seq.n_frames}", field="frames",
                             path=seq.path)
        if init not in ("given", "auto"):
            raise InputError(f"must be 'given' or 'auto', got {init!r}", field="init")
        from ..autoinit import SETTLE_FRAMES
        settle_k = SETTLE_FRAMES if settle_frames is None else settle_frames
        if isinstance(settle_k, bool) or not isinstance(settle_k, (int, np.integer)) or settle_k < 0:
            raise InputError(f"must be a non-negative integer, got {settle_frames!r}", field="settle_frames")
        settle_k = int(settle_k)
        if isinstance(snapshot_every, bool) or int(snapshot_every) != snapshot_every or snapshot_every < 1:
            raise InputError(f"must be a positive integer, got {snapshot_every!r}", field="snapshot_every")
        plan = pipeline_plan(prefetch, queue_depth, decoder, helper_nice, observe_on_device)
        saved = _resume_state(out) if resume else None
        init_joints, init_source = (None, None) if init == "auto" else _initial_joints(seq, start, missing_ok=True)
        observer = make_observer(seq, working_width, **(observer_kw or {}))
        if observe_on_device:
            from ..device import DeviceSet, open_device
            from ..observe_device import DeviceObserver
            device = device if isinstance(device, DeviceSet) else open_device(device)
            observer = DeviceObserver(observer, device[0] if isinstance(device, DeviceSet) else device)
        size = observer.working_size
        auto_info = None
        if saved is not None:  # the resumed run's start pose and body are the interrupted run's
            init_joints, init_source = saved["body"].joints(saved["state"])[0], saved["settings"].get("init")
            auto_info = saved["settings"].get("auto_init")
        if init_joints is None:  # no pose given: find the subject (clpfpso.autoinit)
            from ..autoinit import auto_initial_pose
            from ..device import DeviceSet, open_device
            device = device if isinstance(device, DeviceSet) else open_device(device)
            # the start frame and up to 8 after it (front or back is told by which start follows them better)
            first = [observe_frame(seq, observer, i) for i in range(start, min(start + 9, seq.n_frames))]
            found = auto_initial_pose(observer.cameras, first, device=device, size=size,
                                      height_mm=height_mm, body=seq.body, seed=seed, fps=seq.fps, frame=start,
                                      path=seq.path)
            init_joints, init_source, auto_info = found.joints, "auto", found.info
        body = seq.body if seq.body is not None else BodyModel.from_joints(init_joints)
        if shape not in SHAPES:
            raise InputError(f"must be one of {', '.join(map(repr, SHAPES))}, got {shape!r}", field="shape")
        body_shape = {"method": "body.json" if seq.body is not None else "joints"}
        if saved is not None:
            body, body_shape = saved["body"], saved["settings"].get("body_shape", body_shape)
        elif seq.body is None and shape != "joints":  # radii from the start frame's silhouettes (clpfpso.shape)
            from ..shape import estimate_at_start
            device, body, body_shape = estimate_at_start(
                body, observer.cameras, observe_frame(seq, observer, start), init_joints, device=device,
                size=size, w1=tuning.get("w1"), w2=tuning.get("w2"), balance=tuning.get("balance"),
                skirt=shape == "skirt", cone=shape != "radii")
        tracker_kw = dict(algorithm=algorithm, particles=particles, iterations=iterations, swarms=swarms,
                          seed=seed, fps=seq.fps, size=size, **tuning)
        # a found start, checked by tracking there and back (clpfpso.autoinit.settle_start)
        init_state = None
        if init_source == "auto" and saved is None and settle_k >= 2:
            from ..autoinit import settle_start
            from ..device import DeviceSet, open_device
            device = device if isinstance(device, DeviceSet) else open_device(device)
            init_state, settle = settle_start(body, observer.cameras, first[:settle_k], init_joints,
                                              device=device, tracker_kw=tracker_kw)
            auto_info = {**auto_info, "settle": settle}
            if init_state is not None:
                init_joints = body.joints(init_state)[0]
        self.init_state = init_state  # the start state when settled (else None: from init_joints)
        self.seq, self.start, self.stop, self.plan, self.saved = seq, start, stop, plan, saved
        self.observer, self.size, self.cameras, self.device = observer, size, observer.cameras, device
        self.init_joints, self.init_source, self.auto_info = init_joints, init_source, auto_info
        self.body, self.body_shape = body, body_shape
        self.out, self.overlays, self.smooth, self.snapshot_every = out, overlays, smooth, int(snapshot_every)
        self._tracker_kw = tracker_kw
        self.result = None

    def tracker_kwargs(self) -> dict:
        """The keyword arguments of the Tracker for this run (besides body, cameras and device)."""
        return {**self._tracker_kw, "device": self.device}

    def open(self, tracker_settings: dict, device_description, restore=None, render=None, snapshot=None,
             extra: dict | None = None) -> None:
        """Start the result writer (:meth:`begin` then starts the frame feed).  ``restore(snapshot)`` puts a resumed run's tracker state
        back; ``render(state, obs) -> masks`` paints the overlays; ``snapshot() -> dict`` saves the tracker's state
        every ``snapshot_every`` frames (None: no snapshots, the run restarts from its first frame if lost);
        ``extra``: more entries of the report."""
        seq, start, size = self.seq, self.start, self.size
        settings = {**tracker_settings, "sequence": str(seq.path), "frames": [start, self.stop], "fps": seq.fps,
                    "working_size": list(size), "cameras": [c.name for c in seq.cameras], "init": self.init_source,
                    **({"auto_init": self.auto_info} if self.auto_info is not None else {}),
                    "device": device_description, "body_shape": self.body_shape,
                    "observation": "masks" if seq.has_masks else ("background images" if seq.backgrounds is not None
                                                                  else "median background")}
        self.first = start
        if self.saved is not None:
            if restore is None:
                raise InputError("this run cannot be resumed from a snapshot", path=self.out, field="resume")
            _check_same_run(self.saved["settings"], settings, self.out)
            restore(self.saved["snapshot"])
            self.first = self.saved["next_frame"]
            settings = self.saved["settings"]
        self.settings, self._render, self._snapshot, self._extra = settings, render, snapshot, dict(extra or {})
        self.writer = None
        if self.out is not None:
            self.writer = ResultWriter(self.out, self.body.joint_names, self.body.dof_names,
                                       [c.name for c in self.cameras], size, seq.fps, settings,
                                       overlays=self.overlays, body=self.body,
                                       resume_from=self.first if self.saved is not None else None)
        self.res = TrackResult()
        self._rows = ([], [], [], [], [])  # states, joints, fitness, seconds, errors
        self._t_all, self._cpu_all = time.perf_counter(), time.process_time()
        self.stages = {"decode": 0.0, "observe": 0.0, "track": 0.0, "write": 0.0}
        self.last_done = self.first - 1
        self.feed, self.sink, self.pending = None, self.writer, None

    def begin(self) -> None:
        """Start the frame feed and the writer thread (inside the caller's ``try``: :meth:`close` stops them)."""
        # threads: decoders (one per view), the observation and the writing beside the tracking (issue 14 item 3)
        self.feed = FrameFeed(self.seq, self.observer, self.first, self.stop, self.plan)
        if self.plan["threads"] and self.writer is not None:
            self.sink = AsyncWriter(self.writer, depth=self.plan["write_depth"], nice=self.plan["nice"])

    def observation(self, i: int):
        """The observation of frame ``i`` (the next one)."""
        obs, t_dec, t_obs = self.feed.get(i)
        self.stages["decode"] += t_dec
        self.stages["observe"] += t_obs
        return obs

    def record(self, i: int, est, dt: float, obs):
        """Keep and write frame ``i``'s estimate (``dt``: the seconds its tracking took; ``obs``: the frame's
        observation, for the overlays); returns its joint error (mm, None without ground truth)."""
        t0 = time.perf_counter()
        self.stages["track"] += dt
        seq = self.seq
        err = joint_error(est.joints, seq.ground_truth[i]) if seq.ground_truth is not None else None
        for rows, v in zip(self._rows, (est.state, est.joints, est.fitness, dt, np.nan if err is None else err)):
            rows.append(v)
        self.res.frames.append(i)
        if self.sink is not None:
            masks = self._render(est.state, obs) if self.overlays else None
            images = obs.images if obs.images is not None else None
            if images is None and self.overlays:
                images = [(s * 255).astype(np.uint8) for s in obs.silhouettes]
            self.pending = ((i, est.state, est.joints, est.fitness, dt, err),
                            {"images": images, "masks": masks, "info": est.info, "observation": obs})
            self.sink.add(*self.pending[0], **self.pending[1])
            self.pending, self.last_done = None, i
            if self._snapshot is not None and (i + 1 - self.start) % self.snapshot_every == 0 and i + 1 < self.stop:
                self.sink.save_snapshot(i + 1, self._snapshot())
        self.stages["write"] += time.perf_counter() - t0
        return err

    def drain(self) -> None:
        """Wait for the writer thread: a failure of the last frames' writing is the run's failure."""
        if self.sink is not self.writer:
            self.sink.drain()

    def close(self, completed: bool, fault=None, tracker_frame: int | None = None) -> None:
        """Stop the feed, write every tracked frame, the report (and, stopped between frames, a snapshot),
        and leave the TrackResult in ``result``; ``tracker_frame``: the tracker's frame counter (the snapshot
        is taken only when it is the frame after the last one written)."""
        res, sink, writer, stages = self.res, self.sink, self.writer, self.stages
        if self.feed is not None:
            self.feed.close()
        written_ok = True
        if sink is not None and sink is not writer:
            sink.drain(check=False)  # every frame tracked is written before the files close
            written_ok = sink.error is None
            self.last_done = max(self.last_done, sink.written)  # (an interrupt may come between the add and last_done)
            pending = self.pending
            if pending is not None and written_ok and sink.written < pending[0][0]:
                # interrupted while handing a tracked frame to the writer: written here
                try:
                    writer.add(*pending[0], **pending[1])
                    self.last_done = pending[0][0]
                except Exception:  # noqa: BLE001  (the run's own exception is the one to show)
                    written_ok = False
            stages["write"] += sink.seconds  # the writer thread's work (the loop's share is the overlay render)
        if self.feed is not None and self.plan["threads"]:
            stages["wait"] = self.feed.wait_seconds
        states, joints, fits, secs, errs = self._rows
        res.states = np.asarray(states).reshape(-1, 26)
        res.joints = np.asarray(joints).reshape(-1, 15, 3)
        res.fitness = np.asarray(fits, float)
        res.seconds = np.asarray(secs, float)
        res.errors = np.asarray(errs, float)
        wall = time.perf_counter() - self._t_all
        done = max(len(res.frames), 1)
        extra = {"wall_seconds": wall, "end_to_end_frames_per_second": len(res.frames) / wall if wall > 0 else None,
                 # the process's CPU time (all threads, the OpenCL CPU device's too) per frame: what the frame loop
                 # costs the machine, whatever else runs on it
                 "cpu_seconds_per_frame": (time.process_time() - self._cpu_all) / done, "frame_loop": self.plan,
                 "seconds_per_frame_by_stage": {k: v / done for k, v in stages.items()}, **self._extra}
        res.body = self.body
        if self.smooth is not None and len(res.frames):
            extra.update(_smoothed(res, self.seq, self.body, float(self.smooth), self.out))
        res.report = {"settings": self.settings, "error": res.error, **extra}
        if writer is not None:
            if not completed and fault is None and written_ok and self._snapshot is not None \
                    and tracker_frame == self.last_done + 1 and self.last_done >= self.first:
                # stopped between frames (the tracker's frame counter moves last): its state is whole
                try:
                    writer.save_snapshot(self.last_done + 1, self._snapshot())
                except Exception:  # noqa: BLE001  (the periodic snapshot stays; the files must still close)
                    pass
            res.report = sink.close(extra, complete=completed)
            if res.report.get("frames"):
                _write_viewer(self.out)
        self.result = res


def _write_viewer(out) -> None:
    """viewer.html from the result folder (all its frames, a resumed run's too); a failure is a warning: it
    must not hide the run's own outcome."""
    import warnings
    try:
        from ..viewer import viewer_from_result
        viewer_from_result(out)
    except Exception as e:  # noqa: BLE001
        warnings.warn(f"viewer.html was not written: {e}")


def _snapshot(tracker) -> dict:
    from .snapshot import snapshot
    return snapshot(tracker)


def _resume_state(out) -> dict | None:
    """What ``track(resume=True)`` needs from ``out``: settings, body, snapshot and its next frame; None (a
    fresh start, with a warning) when the interrupted run saved no snapshot yet."""
    import json
    import warnings
    from pathlib import Path
    from ..body import BodyModel
    if out is None:
        raise InputError("resume needs the output folder of the interrupted run", field="out")
    out = Path(out)
    rep_path, snap_path, body_path = out / "report.json", out / "resume.npz", out / "body.json"
    if not rep_path.exists():  # stopped before its first frame was written (or never started): start afresh
        warnings.warn(f"{out}: no interrupted run to resume here; starting from the first frame")
        return None
    try:
        report = json.loads(rep_path.read_text())
    except ValueError as e:
        raise InputError(f"cannot be read ({e})", path=rep_path) from None
    if report.get("complete"):
        raise InputError("nothing to resume: this run is complete", path=rep_path, field="complete")
    if not snap_path.exists():
        warnings.warn(f"{out}: the interrupted run saved no snapshot yet; starting again from its first frame")
        return None
    try:
        with np.load(snap_path, allow_pickle=False) as z:
            snap = {k: z[k] for k in z.files}
    except Exception as e:  # noqa: BLE001  (any damage: name the file)
        raise InputError(f"cannot be read ({e})", path=snap_path) from None
    nxt = int(snap.pop("next_frame"))
    return {"settings": report.get("settings", {}), "body": BodyModel.load(body_path), "snapshot": snap,
            "next_frame": nxt, "state": np.asarray(snap["host:state"], np.float64)}


# settings that may differ between an interrupted run and its resumption (descriptions, not parameters)
_RESUME_FREE = {"device", "auto_init", "body_shape", "init", "observation"}


def _check_same_run(old: dict, new: dict, out) -> None:
    """InputError naming the first setting in which the resumed run differs from the interrupted one."""
    import json
    from pathlib import Path

    def norm(k, v):
        if k == "sequence" and v is not None:
            return str(Path(v).resolve())
        return json.loads(json.dumps(v, default=str))
    first = ["algorithm", "particles", "iterations", "swarms", "seed", "sequence", "frames"]  # named first
    rest = sorted((set(old) | set(new)) - _RESUME_FREE - set(first))
    for k in first + rest:
        if norm(k, old.get(k)) != norm(k, new.get(k)):
            raise InputError(f"the interrupted run had {k} = {old.get(k)!r}, this one {new.get(k)!r}: resume with "
                             f"the same settings", path=out, field=k)


def _smoothed(res: TrackResult, seq, body, cutoff_hz: float, out) -> dict:
    """The offline smoother's refinement (clpfpso.smooth), kept apart from the causal estimates: res.smoothed,
    ``poses_smoothed.csv`` / ``states_smoothed.csv`` in ``out``, and the report entries it returns."""
    from ..sequence import write_joints_csv
    from ..smooth import smooth_states
    st = smooth_states(res.states, seq.fps, cutoff_hz, body.lower, body.upper)
    jt = body.joints(st)
    errs = np.array([joint_error(j, seq.ground_truth[i]) if seq.ground_truth is not None else np.nan
                     for j, i in zip(jt, res.frames)], float)
    res.smoothed = {"states": st, "joints": jt, "errors": errs}
    if out is not None:
        from pathlib import Path
        write_joints_csv(Path(out) / "poses_smoothed.csv", res.frames, jt)
        with open(Path(out) / "states_smoothed.csv", "w", newline="") as fh:
            fh.write("frame," + ",".join(body.dof_names) + "\n")
            for i, x in zip(res.frames, st):
                fh.write(f"{i}," + ",".join(f"{v:.6g}" for v in x) + "\n")
    return {"smoothing": {"method": "zero-lag 4th-order Butterworth low-pass (clpfpso.smooth)",
                          "cutoff_hz": cutoff_hz}, "error_smoothed": error_summary(errs)}

"""Tracker snapshots: everything a tracker carries from one frame to the next, to resume a run exactly.

``snapshot(tracker) -> dict[str, np.ndarray]`` and ``restore(tracker, snap)``.

The trackers' randomness is counter-based (Philox keyed by the seed, counted by particle, frame and iteration),
so a tracker's future depends only on its device buffers (particles, weights, personal and swarm bests,
velocities, the motion model's state, the estimate record) and a few host fields (frame number, last state,
search boost, lost-track detector).  A snapshot holds all of them: every ``pyopencl.Buffer`` reachable from the
tracker through its attributes and those of the clpfpso objects it owns (stages, resamplers, scanners, launch
records), and every plain host value of the trackers' own objects (numbers, booleans, tuples and lists of
numbers, numpy arrays; not the primitives', which hold configuration and caches of kernel arguments).
The fitness evaluator is left out: it is re-filled from each frame's observation.  A tracker built with the
same arguments on the same device and restored from a snapshot continues bit for bit as the original would
have (tests/test_snapshot.py).

Paths are attribute chains (``stage.d_pbest``, ``resampler._sums[1]``): the same arguments build the same
objects, so the paths of a new tracker match those of the saved one; a mismatch is an error naming the path.
"""
from __future__ import annotations

import ast

import numpy as np
import pyopencl as cl

from ..errors import InputError

# objects not walked into: the fitness (its buffers are the frame's observation), the device, the body and
# cameras (immutable configuration)
_SKIP_ATTRS = {"fitness", "dev", "devices", "body", "cameras", "queue", "ctx",
               "_bound",  # _bound: which buffers a primitive last bound (a cache, filled lazily)
               "colour_model"}  # the colour term's model: saved whole as "colour_levels" (below)
_SKIP_TYPES = ("FitnessEvaluator", "MultiDeviceFitness", "Device", "DeviceSet", "BodyModel", "Camera")
FORMAT = 1


def _walk(obj, path: str, seen: set, bufs: dict, host: dict) -> None:
    if isinstance(obj, cl.Buffer):
        bufs.setdefault(path, obj)
        return
    if isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            _walk(v, f"{path}[{i}]", seen, bufs, host)
        return
    if isinstance(obj, dict):
        for k in sorted(obj, key=str):
            if isinstance(obj[k], (cl.Buffer, list, tuple, dict)) or _is_ours(obj[k]):
                _walk(obj[k], f"{path}[{k!r}]", seen, bufs, host)
        return
    if not _is_ours(obj) or id(obj) in seen:
        return
    seen.add(id(obj))
    # host values only of the trackers' own objects (tracker, stages, model): the primitives' host fields are
    # configuration and caches of their kernels' argument state (Scanner._inclusive), which must stay as the
    # new object's kernels are
    keep_host = type(obj).__module__.startswith("clpfpso.trackers")
    names = sorted(vars(obj)) if hasattr(obj, "__dict__") else []
    names += sorted(s for s in getattr(type(obj), "__slots__", ()) if hasattr(obj, s))
    for name in names:
        if name in _SKIP_ATTRS:
            continue
        v = getattr(obj, name)
        p = f"{path}.{name}" if path else name
        if isinstance(v, (cl.Buffer, list, tuple, dict)) or _is_ours(v):
            if isinstance(v, (tuple, list)) and all(isinstance(e, (int, float, np.number)) for e in v):
                if keep_host:
                    host[p] = np.asarray(v, np.float64 if isinstance(v, list) else None)  # e.g. a fitness history
            else:
                _walk(v, p, seen, bufs, host)
        elif not keep_host:
            continue
        elif isinstance(v, (bool, int, float, np.number)) and not isinstance(v, type):
            host[p] = np.asarray(v)
        elif isinstance(v, np.ndarray):
            host[p] = v


def _is_ours(obj) -> bool:
    t = type(obj)
    return t.__module__.startswith("clpfpso") and t.__name__ not in _SKIP_TYPES and not isinstance(obj, type)


def _parts(tracker):
    """``(primary path -> buffer, host path -> value)``.  A buffer is reachable under several paths (its owner's
    attribute, the launches that use it); its primary path is the owner's: not inside a launch's argument
    list, then the shortest, then the first by name.  Launch argument lists fill in as kernels are first
    bound, so only primary paths are compared between a snapshot and a new tracker."""
    bufs, host = {}, {}
    _walk(tracker, "", set(), bufs, host)
    # the fitness evaluator's buffers (the frame's observation, records, camera blocks) are left out also where
    # a fused launch's arguments reach them (clpfpso.trackers.base, fused launches)
    fit = getattr(tracker, "fitness", None)
    skip = {id(v) for v in (vars(fit).values() if hasattr(fit, "__dict__") else ()) if isinstance(v, cl.Buffer)}
    by_id: dict = {}
    for p, b in bufs.items():
        if id(b) not in skip:
            by_id.setdefault(id(b), (b, []))[1].append(p)
    primary = {min(ps, key=lambda p: ("args[" in p, p.count(".") + p.count("["), p)): b for b, ps in by_id.values()}
    return primary, host


def snapshot(tracker) -> dict:
    """``{"buf:PATH": uint8 array, "host:PATH": array, "format": ..., "algorithm": ...}`` of the tracker after its
    last frame."""
    tracker.dev.queue.finish()
    bufs, host = _parts(tracker)
    out = {"format": np.asarray(FORMAT), "algorithm": np.asarray(tracker.algorithm)}
    for p, b in bufs.items():
        a = np.empty(b.size, np.uint8)
        cl.enqueue_copy(tracker.dev.queue, a, b)
        out[f"buf:{p}"] = a
    for p, v in host.items():
        out[f"host:{p}"] = np.array(v, copy=True)
    model = getattr(tracker, "colour_model", None)
    if model is not None:  # learned at the first frame: a resumed run must not learn another
        out["colour_levels"] = np.array(model.levels, copy=True)
    return out


def _set_host(tracker, path: str, value) -> None:
    obj, name = tracker, path
    while "." in name:
        head, name = name.split(".", 1)
        obj = _resolve(obj, head)
    # only fields that a snapshot of this tracker can hold: plain attributes of the trackers' own objects that
    # exist already (a crafted resume.npz must not add attributes or reach into other objects)
    if (not type(obj).__module__.startswith("clpfpso.trackers") or name.startswith("__") or "[" in name
            or not hasattr(obj, name) or callable(getattr(obj, name))):
        raise AttributeError(f"{path!r} is not a host field of this tracker")
    if getattr(obj, name, None) is None:  # a field set on the first frames (or None now): take the saved type
        v = np.asarray(value)
        setattr(obj, name, v.item() if v.ndim == 0 else np.array(v))
        return
    cur = getattr(obj, name)
    if isinstance(cur, np.ndarray):
        setattr(obj, name, np.array(value, dtype=cur.dtype))
    elif isinstance(cur, list):
        setattr(obj, name, [float(v) for v in np.asarray(value, np.float64).reshape(-1)])
    elif isinstance(cur, tuple):
        setattr(obj, name, tuple(type(c)(v) for c, v in zip(cur, np.asarray(value).tolist())))
    elif isinstance(cur, np.number):
        setattr(obj, name, type(cur)(value))
    else:
        setattr(obj, name, type(cur)(np.asarray(value).item()))


def _resolve(obj, head: str):
    if "[" in head:
        name, rest = head.split("[", 1)
        obj = getattr(obj, name) if name else obj
        for k in ("[" + rest).strip("[]").split("]["):
            # dict keys are repr()s of str/int keys: read back as literals, never evaluated (a resume.npz is a
            # file on disk, and its key names must not run code)
            obj = obj[int(k)] if k.lstrip("-").isdigit() else obj[ast.literal_eval(k)]
        return obj
    return getattr(obj, head)


def restore(tracker, snap) -> None:
    """Put a :func:`snapshot` back into ``tracker`` (built with the same arguments, on the same device)."""
    snap = dict(snap)
    if int(np.asarray(snap.get("format", -1))) != FORMAT:
        raise InputError(f"snapshot format {snap.get('format')!r}, this version reads {FORMAT}", field="format")
    if str(np.asarray(snap.get("algorithm"))) != tracker.algorithm:
        raise InputError(f"the snapshot is of a {np.asarray(snap.get('algorithm'))} tracker, not "
                         f"{tracker.algorithm}", field="algorithm")
    # initialize() first sets up whatever an algorithm prepares at the start (host fields, reset kernels);
    # then every saved buffer and host value overwrites it
    tracker.initialize(state=np.asarray(snap["host:state"], np.float64), frame=int(np.asarray(snap["host:frame"])))
    bufs, host = _parts(tracker)
    want = {k[4:] for k in snap if k.startswith("buf:")}
    if set(bufs) != want:
        diff = sorted(set(bufs) ^ want)
        raise InputError(f"the snapshot's device buffers differ from this tracker's ({', '.join(diff[:4])}): "
                         "it was made with other settings", field="buffers")
    q = tracker.dev.queue
    for p, b in bufs.items():
        a = np.ascontiguousarray(snap[f"buf:{p}"], np.uint8)
        if a.size != b.size:
            raise InputError(f"buffer {p}: {a.size} bytes in the snapshot, {b.size} here", field=p)
        cl.enqueue_copy(q, b, a)
    for key, v in snap.items():
        if key.startswith("host:"):
            try:
                _set_host(tracker, key[5:], v)
            except (ValueError, SyntaxError, KeyError, IndexError, AttributeError, TypeError) as e:
                raise InputError(f"the snapshot's host value {key[5:]!r} does not fit this tracker ({e})",
                                 field=key) from None
    if "colour_levels" in snap:
        from ..appearance import ColourModel
        if not getattr(tracker, "colour", False):
            raise InputError("the snapshot has a colour model, this tracker no colour term (w3 = 0)", field="w3")
        tracker.set_colour_model(ColourModel(np.asarray(snap["colour_levels"])))
    q.finish()
    tracker.initialized = True

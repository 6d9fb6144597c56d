"""Many sequences per device (issue 15 item 4): B independent sequences -- trials or subjects -- advanced in the
same launches, so one GPU's work per launch grows B-fold while the launches per frame stay those of one
sequence.

``BatchTracker(body, cameras, B, seeds=[...], algorithm="pfpso", particles=None, iterations=None, swarms=None,
device=None, **tuning)``; ``initialize([state_1..state_B])`` (or ``joints=[...]``), then ``step([obs_1..obs_B])
-> [Estimate_1..Estimate_B]`` per frame.  ``body`` is one BodyModel or B of them (each trial its own subject);
``cameras`` one rig (a list of cameras) or B rigs with the same number of cameras (each trial its own
calibration), all at the working size and within one canvas (``size``, default the largest camera).  Sequence
``s`` gives the bits of a separate ``Tracker(body_s, cameras_s, algorithm, ..., seed=seeds[s])`` on the same
device with that canvas (tests/test_batch_tracker.py).

How: one tracker of the algorithm built with ``batch=B`` (clpfpso.trackers.base): every per-sequence buffer
holds B blocks (particles, swarms, motion model, estimate record, frame word with the sequence's Philox key,
and the fitness evaluator's observation and records), and every fused launch runs over (items, B) with
clpfpso/cl/batch.cl's define, each sequence's work-items shifted to its blocks.  The host part of a frame
(initial state, lost-track detector, search boost, hull correction, the Estimate) is the tracker's own code,
run once per sequence with that sequence's host state swapped in (``_SeqState``).

Limits (InputError): PSO and PF-PSO, on their fused path (one device, iterations >= 2, no partitioned stages,
no motion prior); the same number of cameras, working canvas, fps and settings for all B sequences; no
``camera_weighting`` or ``tilt_refine``; every sequence advances one frame per ``step``.  The limb refinement
(``limb_refine``, on by default with 3+ cameras as for one sequence) runs batched on the device (refine.cl).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from ..errors import InputError
from ..fitness import canvas_size
from ..layout import NDOF
from .base import Estimate, algorithm_key

BATCH_ALGORITHMS = ("pso", "pfpso")


@dataclass
class _SeqState:
    """One sequence's host state: what TrackerBase keeps on ``self`` for its one sequence."""

    state: np.ndarray
    lost: object
    frame: int = 0
    boost: float = 1.0
    corr: tuple = (0.0, 0.0)
    camw: object = None
    body: object = None
    cameras: object = None
    colour_model: object = None   # the colour term's, learned at the sequence's first step (TrackerBase.step)
    colour_note: object = None


def _per_sequence(body, cameras, B: int):
    """(B bodies, B rigs) from one body or B, one rig or B."""
    from ..body import BodyModel
    bodies = [body] * B if isinstance(body, BodyModel) else list(body)
    if len(bodies) != B or not all(isinstance(b, BodyModel) for b in bodies):
        raise InputError(f"body must be a BodyModel or {B} of them", field="body")
    cams = list(cameras)
    rigs = [list(r) for r in cams] if cams and isinstance(cams[0], (list, tuple)) else [cams] * B
    if len(rigs) != B:
        raise InputError(f"{len(rigs)} camera rigs for {B} sequences: give one rig or {B}", field="cameras")
    for s, r in enumerate(rigs):
        if len(r) != len(rigs[0]) or not r:
            raise InputError(f"rig {s} has {len(r)} cameras, rig 0 {len(rigs[0])}: batched sequences need the same "
                             "number of cameras", field=f"cameras[{s}]")
    return bodies, rigs


class BatchTracker:
    """B sequences of one algorithm (PSO or PF-PSO) in the same launches; see the module docstring."""

    def __init__(self, body, cameras, B: int, seeds, algorithm: str = "pfpso", particles: int | None = None,
                 iterations: int | None = None, swarms: int | None = None, device=None, **tuning):
        from . import Tracker
        algo = algorithm_key(algorithm)
        if algo not in BATCH_ALGORITHMS:
            raise InputError(f"a batch tracker runs {', '.join(BATCH_ALGORITHMS)}, not {algorithm!r}",
                             field="algorithm")
        if isinstance(B, bool) or int(B) != B or int(B) < 1:
            raise InputError(f"B must be a positive integer, got {B!r}", field="B")
        self.B = int(B)
        seeds = [int(s) for s in seeds]
        if len(seeds) != self.B:
            raise InputError(f"{len(seeds)} seeds for {self.B} sequences", field="seeds")
        for name in ("camera_weighting", "tilt_refine", "limb_propose"):
            if tuning.get(name):
                raise InputError(f"{name} is not batched", field=name)
        self.seeds = seeds
        bodies, rigs = _per_sequence(body, cameras, self.B)
        if tuning.get("size") is None:  # one canvas that holds every rig's cameras
            tuning["size"] = canvas_size(c for r in rigs for c in r)
        self.trk = trk = Tracker(bodies[0], rigs[0], algorithm=algo, particles=particles, iterations=iterations,
                                 swarms=swarms, seed=seeds[0], device=device, batch=self.B, **tuning)
        if not trk.fused or trk.iterations < 2:
            raise InputError("a batch tracker needs the fused path: one device, iterations >= 2, no partitioned "
                             "stages, no motion prior, fused on", field="fused")
        for s in range(1, self.B):  # the other sequences' subjects and rigs into their blocks
            if bodies[s] != bodies[0]:
                trk.fitness.set_body(bodies[s], seq=s)
            if rigs[s] != rigs[0]:
                trk.fitness.set_cameras(rigs[s], seq=s)
        self.bodies, self.rigs = bodies, rigs
        self.algorithm, self.dev, self.body, self.cameras = algo, trk.dev, bodies[0], trk.cameras
        self._seqs: list[_SeqState] = []
        self.initialized = False

    # ----- the frame word block: [frame, boost, corr x, corr y, key lo, key hi, 0, 0] per sequence (batch.cl)
    def _swap_in(self, s: int) -> None:
        q, t = self._seqs[s], self.trk
        t.state, t.lost, t.frame, t._boost, t._corr, t._camw = q.state, q.lost, q.frame, q.boost, q.corr, q.camw
        t.body, t.cameras = q.body, q.cameras
        t.colour_model, t._colour_note = q.colour_model, q.colour_note

    def _swap_out(self, s: int) -> None:
        q, t = self._seqs[s], self.trk
        q.state, q.lost, q.frame, q.boost, q.corr, q.camw = t.state, t.lost, t.frame, t._boost, t._corr, t._camw
        q.colour_model, q.colour_note = t.colour_model, t._colour_note

    def _write_frames(self):
        block = np.zeros((self.B, self.trk.frame_words), np.uint32)
        for s in range(self.B):
            self._swap_in(s)
            block[s, :4] = self.trk._frame_words()
            if self.B > 1:  # B = 1 runs the single-sequence kernels: the key is their scalar argument (seeds[0])
                block[s, 4:6] = (self.seeds[s] & 0xFFFFFFFF, self.seeds[s] >> 32)
        self._frame_block = block  # kept alive for the non-blocking write
        return cl.enqueue_copy(self.dev.queue, self.trk.d_frame, block, is_blocking=False)

    # ----- public API --------------------------------------------------------------------------------------
    def initialize(self, states=None, joints=None, frame: int = 0) -> list[np.ndarray]:
        """Start every sequence from its known pose: ``states`` (B 26-D states) or ``joints`` (B (15, 3))."""
        given = states if states is not None else joints
        if given is None or len(given) != self.B:
            raise InputError(f"initialize() needs {self.B} states or joints", field="states")
        t = self.trk
        out = []
        for s in range(self.B):
            t.body = self.bodies[s]  # joints are fitted with the sequence's own body
            out.append(t._initial_state(given[s], None) if states is not None else t._initial_state(None, given[s]))
        s32 = np.stack(out).astype(np.float32)
        for buf in (t.d_center, t.d_last):
            self.dev.write(buf, s32)
        self.dev.write(t.d_est, np.concatenate([s32, np.zeros((self.B, 3), np.float32)], axis=1))
        self.dev.write(t.d_vel, np.zeros((self.B, NDOF), np.float32))
        self._seqs = []
        for s, st in enumerate(out):
            lost = copy.deepcopy(t.lost)
            lost.reset()
            self._seqs.append(_SeqState(state=st, lost=lost, frame=int(frame), body=self.bodies[s],
                                        cameras=self.rigs[s]))
        self._write_frames()
        t._c_motion()
        t._reset(None)
        t.initialized = self.initialized = True
        return out

    def step(self, observations) -> list[Estimate]:
        """Track one frame of every sequence: ``observations[s]`` is sequence s's; returns B estimates."""
        if not self.initialized:
            raise InputError("call initialize() before step()")
        if len(observations) != self.B:
            raise InputError(f"{len(observations)} observations for {self.B} sequences", field="observations")
        t = self.trk
        for s, obs in enumerate(observations):
            q = self._seqs[s]
            if t.colour and q.colour_model is None:  # each sequence's own colours, as its own tracker learns them
                self._swap_in(s)
                model, q.colour_note = t._learn_colour(obs)
                t.fitness.set_colour_model(model, seq=s)
                q.colour_model = model
            t.fitness.set_observation(obs, seq=s, planes=False)
            if q.boost > 1.0 and t.recover_mm > 0:
                self._swap_in(s)
                q.corr = t._hull_correction(obs)   # the numpy oracle's: needs no device planes
        t.fitness.make_colour_planes()             # every sequence's colour planes in one launch
        start = self._write_frames()
        t._c_motion()
        t._enqueue_frame(self._seqs[0].frame)
        limbs = t._limb_dev
        if limbs is not None:   # every sequence's limbs in the same launches (refine.cl, batched)
            limbs.enqueue()
        rec = np.empty((self.B, NDOF + 3), np.float32)
        done = cl.enqueue_copy(self.dev.queue, rec, t.d_est, is_blocking=False)
        done.wait()
        self.last_frame_events = (start, done)
        ests = []
        for s in range(self.B):
            self._swap_in(s)
            if limbs is not None:
                t._limb_gain = limbs.outcome(s)
            ests.append(t._finish_frame(rec[s]))
            self._swap_out(s)
        return ests

    def device_seconds_of_last_frame(self) -> float:
        start, done = self.last_frame_events
        return (done.profile.end - start.profile.start) * 1e-9

    def settings(self) -> dict:
        return {**self.trk.settings(), "batch": self.B, "seeds": list(self.seeds)}

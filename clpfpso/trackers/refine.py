"""Limb refinement after a frame's search: each limb searched on its own, the rest of the body held.

The swarm searches all 26 DOFs at once with a spread made for the motion model; a limb that moved several
spreads in one frame (a dance's wrist at 6-8 m/s moves 25-30 cm a frame at 25 fps) is rarely found there, because
a particle must get every other DOF right too.  With the trunk in place (the trunk's error is a third of the
limbs' on the motion test set) the fitness of one limb given the rest is nearly separable from the other limbs',
so four small searches of 4 DOFs each (shoulder or hip abduction, flexion, rotation; elbow or knee) find what one
search of 26 does not.  Rounds go from wide to narrow; each round scores every limb's candidates in one
evaluation around the best pose so far and keeps the best limb alone or, when it gains more, every gaining
limb's best at once (scored once more: limbs overlap in the silhouettes, so the combination is checked, not
assumed).

Two drivers of the same rounds: :class:`DeviceLimbRefiner` enqueues them on the tracker's device (refine.cl, no
host round trip inside a frame); :func:`refine_limbs` runs them on the host with any ``evaluate`` (a fitness
spread over devices) from the numpy twins of refine.cl's kernels (clpfpso.reference, section "refine.cl").
Both score a candidate by its robust gain, a float32 sum in camera order (reference.trk_robust_gain).

Randomness: Philox (counter: DOF block (0 uniforms, 1 normals), candidate, frame * 64 + round, stream
layout.STREAM_LIMB_REFINE), so the candidates are the same on every device for a seed (the normals within the
devices' transcendental ulps).
"""
from __future__ import annotations

import numpy as np
import pyopencl as cl

from .. import launch as L
from ..layout import NDOF, STREAM_LIMB_REFINE
from ..reference import (LIMB_FIRST, LIMB_WIDTH, trk_limb_candidates, trk_limb_choice, trk_limb_select,  # noqa: F401
                         trk_limb_share, trk_robust_gain)

# the spread of each round [rad] and the share of a round's candidates drawn uniformly within the limits
# (only in the first round: a limb lost for several frames is not near its last estimate any more)
LIMB_SPREADS = (0.6, 0.25, 0.1)
LIMB_UNIFORM = 0.25
_PROGRAM = ("refine.cl",)   # requires fused.cl and what it requires

robust_gain = trk_robust_gain


def round_rows(k: int) -> int:
    """Rows a round scores with ``k`` candidates per limb: the base and ``k`` per limb (the combination, when
    scored, is one more)."""
    return 1 + len(LIMB_FIRST) * int(k)


def uniform_count(k: int, round_: int, uniform: float = LIMB_UNIFORM) -> int:
    """How many of a limb's ``k`` candidates round ``round_`` draws uniformly within the limits."""
    return int(round(uniform * k)) if round_ == 0 else 0


def refine_limbs(base, evaluate, lower, upper, seed: int, frame: int, k: int, spreads=LIMB_SPREADS,
                 uniform: float = LIMB_UNIFORM):
    """The rounds of :data:`LIMB_SPREADS` from ``base`` on the host: ``(best (NDOF,) float32, its per-camera
    fitness)``; ``base`` itself when nothing gains.  ``evaluate``: (n, NDOF) float32 -> (n, ncam) per-camera
    fitness.  Round by round what :class:`DeviceLimbRefiner` does on the device (the same twins)."""
    best = np.asarray(base, np.float32).reshape(NDOF).copy()
    fb = None
    for r, spread in enumerate(spreads):
        rows = trk_limb_candidates(best, k, spread, uniform_count(k, r, uniform), lower, upper, seed, frame, r)
        f = np.asarray(evaluate(rows), np.float32).reshape(len(rows), -1)
        comb, ngains, single, g_single = trk_limb_select(rows, f, k)
        f_comb = np.asarray(evaluate(comb[None]), np.float32).reshape(-1) if ngains > 1 else None
        c = trk_limb_choice(f[0], f_comb, ngains, single, g_single)
        best, fb = (comb, f_comb) if c < 0 else (rows[c].copy(), f[c])
    return best, fb


class DeviceLimbRefiner:
    """The limb refinement of a tracker on its device (refine.cl): :meth:`enqueue` adds the rounds after the
    frame's search (they read the estimate record ``est`` and, when the best pose fits better by ``margin``,
    write it and the first ``rows`` of the ``npart`` rows of p_best, and with ``share_limbs`` its changed limbs
    into the other rows: reference.trk_limb_share); :meth:`outcome` reads what the last frame's refinement did.  ``batch`` sequences in the same launches (batch.cl) as the tracker's.

    Launches per frame, fused with the fitness (FitnessEvaluator.fused_kernel / fused_raster_launch): per round
    the rows projected, their raster, the selection with the combination projected, its raster; then the finish:
    3 x 4 + 1.  Needs a FitnessEvaluator that holds ``1 + 4 k`` particles."""

    def __init__(self, fitness, k: int, *, lower, upper, key, frame_buf, est, pbest, pbest_f, rows: int,
                 npart: int, margin: float, batch: int = 1, spreads=LIMB_SPREADS,
                 uniform: float = LIMB_UNIFORM, work_group: int | None = None, share_limbs: bool = False):
        dev = fitness.dev
        self.dev, self.fitness, self.k, self.spreads, self.B = dev, fitness, int(k), tuple(spreads), int(batch)
        self.nrows = nrows = round_rows(self.k)
        ncam, B = fitness.ncam, self.B
        wg = int(work_group or max(1, min(64, dev.max_work_group_size)))
        defines = {"LR_WG": wg, "LR_SHARE_LIMBS": int(bool(share_limbs))}
        fb = fitness.fused_buffers
        f4 = 4
        self.d_x = [dev.empty(B * nrows * NDOF * f4) for _ in range(2)]   # a round's rows, alternating
        self.d_comb, self.d_fsel = dev.empty(B * NDOF * f4), dev.empty(B * 2 * ncam * f4)
        self.d_sel = dev.to_device(np.zeros(2 * B, np.int32))
        self.d_gsingle = dev.to_device(np.zeros(B, np.float32))
        self.d_fout = dev.empty(B * nrows * f4)      # the rasters' combined fitness (not used: fcam is)
        self.d_out = dev.to_device(np.zeros(4 * B, np.float32))
        # the fused rasters' last-block-done counters (batch.cl: 2 n + 1 a sequence; zero between launches)
        counts = dev.to_device(np.zeros(B * (2 * nrows + 1), np.uint32))
        self.out = np.zeros((B, 4), np.float32)
        u32, f32 = np.uint32, np.float32
        names = ("x", "px", "fsel", "comb", "combf", "sel", "gsingle", "est", "lower", "upper", "key_lo", "key_hi",
                 "framep", "round", "stream", "k", "nu", "spread", "n")
        self._launches = []
        for r, spread in enumerate(self.spreads):
            x, px = self.d_x[r % 2], self.d_x[(r + 1) % 2]
            cand = fitness.fused_project_launch(
                "limb_candidates_project", nrows, x, px, self.d_fsel, self.d_comb, fb["fcam"], self.d_sel,
                self.d_gsingle, est, lower, upper, key[0], key[1], frame_buf, u32(r), u32(STREAM_LIMB_REFINE),
                u32(self.k), u32(uniform_count(self.k, r, uniform)), f32(spread), u32(nrows), names=names,
                files=_PROGRAM, defines=defines)
            raster = fitness.fused_raster_launch("combine", nrows, counts=counts, f_out=self.d_fout,
                                                 label="fitness_raster+limbs")
            select = L.Launch(dev, fitness.fused_kernel(_PROGRAM, "limb_select_project", defines),
                              "limb_select_project", *L.batched(wg, wg, B), x, fb["fcam"],
                              u32(self.k), u32(nrows), self.d_comb, self.d_sel, self.d_gsingle, self.d_fsel,
                              fb["body"], fb["cams"], u32(ncam), fb["rec"])
            raster1 = fitness.fused_raster_launch("combine", 1, counts=counts, f_out=self.d_fout,
                                                  label="fitness_raster+limbs")
            self._launches += [cand, raster, select, raster1]
        last = self.d_x[(len(self.spreads) - 1) % 2]
        camw, scale = fitness.combine_weights
        self._launches.append(L.Launch(dev, fitness.fused_kernel(_PROGRAM, "limb_finish", defines), "limb_finish",
                                       *L.batched(wg, wg, B), last, self.d_fsel, self.d_comb, fb["fcam"], self.d_sel,
                                       self.d_gsingle, u32(nrows), est, pbest, pbest_f, u32(rows), u32(npart),
                                       camw, f32(scale), f32(margin), u32(ncam), self.d_out))

    def enqueue(self):
        """Enqueue the rounds, the finish and the non-blocking read of its (adopted, fitness before, fitness
        after) per sequence into ``self.out`` (no wait); returns the read's event."""
        for launch in self._launches:
            launch()
        return cl.enqueue_copy(self.dev.queue, self.out, self.d_out, is_blocking=False)

    def outcome(self, seq: int = 0) -> float | None:
        """The fitness gain the last frame's refinement adopted for sequence ``seq``, None when it kept the
        estimate (after the event of :meth:`enqueue` completed)."""
        o = self.out[seq]
        return float(o[1]) - float(o[2]) if o[0] > 0 else None

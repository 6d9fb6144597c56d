"""Stages that the algorithms compose over a tracker's shared device state (clpfpso.trackers.base).

The prediction, weighting and resampling stages are one launch each and live on :class:`TrackerBase`
(``_propagate_call``, ``_swap_call``, ``_log_weights_call``, ``Resampler``, ``_weighted_mean_call``); the swarm
stage below owns the PSO state, so PSO and PF-PSO both compose it instead of one algorithm overwriting the
other's launches.
"""
from __future__ import annotations

import math

import numpy as np
import pyopencl as cl

from .. import launch as L
from .. import primitives as P
from ..errors import InputError
from .model import DOF_GROUPS, NDOF, dof_mask, iteration_masks, parse_partition


class SwarmStage:
    """S synchronous PSO swarms over the tracker's particles ``trk.d_x`` (paper sec. 4, eq. 1-2), optionally
    partitioned into search stages (clpfpso.trackers.model.parse_partition).

    Settings read from ``trk.tuning``: ``w`` (inertia, Clerc's 0.7298), ``w_end`` (linear decrease to it, default
    off), ``c1``, ``c2`` (1.49618), ``vmax_scale`` (velocity clamp in units of the frame's spread; default
    ``vmax_default``), ``partition`` (default "none"), ``stage_vscale`` (velocity at a stage start, 0.5),
    ``prior_weight`` / ``prior_free`` (the motion prior added to the fitness of every swarm evaluation,
    trackers.cl ``motion_prior``: zero within ``prior_free`` spreads of the predicted pose, then quadratic
    with weight ``prior_weight``; 0 switches it off; ``prior_dofs``: the DOF groups it holds, default ``"all"``),
    ``limit_prior`` / ``limit_free`` (the joint-limit prior, the same kernel centred on the middle of each body
    DOF's range with the half-range as its spread: zero within ``limit_free`` of the half-range; 0: off;
    ``limit_dofs``: DOF groups or DOF names it holds, default ``"torso+limbs"``, never the root).

    Use: ``start_call(f_buf, vscale, stream)`` makes the launch that sets p_best = x (with fitness ``f_buf``) and
    fresh velocities; after it ``begin()`` finds each swarm's g_best, ``iterate()`` runs iterations 2..K and
    writes the best swarm's best into ``trk.d_est``.

    Fused (``self.fused``: ``trk.fused`` and no stage starts and no prior): the frame starts with
    ``start_gather_call`` (gather, start and g_best in one launch) and each iteration is 2 launches
    (``_build_fused``); the last one writes the estimate too.  Else 4-6 launches per iteration."""

    def __init__(self, trk, vmax_default: float = 2.0):
        t = trk.tuning
        self.trk = trk
        self.w = float(t.setdefault("w", 0.7298))
        self.w_end = t.setdefault("w_end", None)
        self.c1 = float(t.setdefault("c1", 1.49618))
        self.c2 = float(t.setdefault("c2", 1.49618))
        self.vmax_scale = float(t.setdefault("vmax_scale", vmax_default))
        self.partition = t.setdefault("partition", "none")
        self.stage_vscale = float(t.setdefault("stage_vscale", 0.5))
        # Off by default.  With 0.05 a 180-degree flip of the heading (a person seen from behind fits the
        # silhouettes of one seen from the front) costs ~1, far more than any fitness difference, and it
        # removed those flips (turn seed 3: 168 -> 66 mm), but over the mismatched test set it cost more than
        # it saved: PF-PSO 300x10, 2-core PoCL, 5 seeds, walk..punch 139 mm mean with it, 130 without
        # (bench/results/accuracy-final-*).  A prior that keeps each swarm's own mode is the next try.
        self.prior_weight = float(t.setdefault("prior_weight", 0.0))
        self.prior_free = float(t.setdefault("prior_free", 4.0))
        # which DOFs the prior holds (DOF groups of clpfpso.trackers.model, '+'-joined): "trunk" leaves the limbs
        # free to follow a punch or a kick while the pelvis and torso, which a lost limb drags along to explain
        # its silhouette, keep near the prediction
        self.prior_dofs = str(t.setdefault("prior_dofs", "all"))
        prior_w = dof_mask(self.prior_dofs, "prior_dofs")   # checked even while the prior is off
        if self.prior_weight > 0:
            self.d_prior_w = trk.dev.to_device(np.tile(prior_w, trk.B))
        # joint-limit prior (the same kernel, centred on the middle of each body DOF's range): zero within
        # ``limit_free`` of the half-range, quadratic beyond, weight ``limit_prior``.  A pose at the edge of
        # anatomy is rare, but the search parks DOFs there to make up for another one (a torso twisted to
        # its limit against a pelvis yaw that drifted); 0 switches it off.
        self.limit_prior = float(t.setdefault("limit_prior", 0.0))
        self.limit_free = float(t.setdefault("limit_free", 0.8))
        # which DOFs it holds: DOF groups or single DOF names; not the root (its position is unbounded, its roll
        # free, its yaw a turn counter)
        self.limit_dofs = str(t.setdefault("limit_dofs", "torso+limbs"))
        limit_w = dof_mask(self.limit_dofs, "limit_dofs", dof_names=True)   # checked even while the prior is off
        if limit_w[list(DOF_GROUPS["root"])].any():
            raise InputError(f"limit_dofs {self.limit_dofs!r} names a root DOF; the joint-limit prior holds the "
                             f"torso, head and limbs only", field="limit_dofs")
        if not (math.isfinite(self.limit_prior) and self.limit_prior >= 0):
            raise InputError(f"limit_prior must be >= 0, got {self.limit_prior}", field="limit_prior")
        if not (math.isfinite(self.limit_free) and 0 < self.limit_free <= 1):
            raise InputError(f"limit_free is a fraction of each DOF's half-range, in (0, 1]; got {self.limit_free}",
                             field="limit_free")
        if self.limit_prior > 0:
            lo, hi = trk.lower.astype(np.float64), trk.upper.astype(np.float64)
            self.d_limit_mid = trk.dev.to_device(np.tile(((lo + hi) / 2).astype(np.float32), trk.B))
            self.d_limit_half = trk.dev.to_device(np.tile(((hi - lo) / 2).astype(np.float32), trk.B))
            self.d_limit_w = trk.dev.to_device(np.tile(limit_w, trk.B))
        self.stages = parse_partition(self.partition, trk.iterations)
        masks, self.stage_start = iteration_masks(self.stages)
        dev, n, swarms, B = trk.dev, trk.n, trk.swarms, trk.B
        self.swarm_size = -(-n // swarms)
        self.d_v = dev.empty(B * n * NDOF * 4)
        self.d_pbest = dev.empty(B * n * NDOF * 4)
        self.d_pbest_f = dev.empty(B * n * 4)
        gblock = swarms if B == 1 else n  # batched: a sequence's swarm block has stride n (batch.cl)
        self.d_gidx = dev.empty(B * gblock * 4)
        self.d_gf = dev.empty(B * gblock * 4)
        self.d_masks = dev.to_device(masks)
        self.argmin = P.SegmentedArgmin(dev, n, self.swarm_size)
        x, call, u32 = trk.d_x, trk._call, np.uint32
        self._c_pbest = call("pso_pbest", n, x, trk.d_f, self.d_pbest, self.d_pbest_f, u32(n))
        self._c_update = {it: call("pso_update", n, x, self.d_v, self.d_pbest, self.d_gidx, u32(self.swarm_size),
                                   np.float32(self._inertia(it)), np.float32(self.c1), np.float32(self.c2),
                                   trk.d_spread, np.float32(self.vmax_scale), self.d_masks, trk.d_lower, trk.d_upper,
                                   trk.key[0], trk.key[1], trk.d_frame, u32(it), u32(P.STREAM_PSO_R), u32(n))
                          for it in range(1, trk.iterations) if not self.stage_start[it]}
        # stage starts: adopt the swarm's best outside the stage's DOFs, evaluate, restart p_best and velocities
        self._c_adopt = {it: (call("pso_adopt", n, x, self.d_pbest, self.d_gidx, u32(self.swarm_size), self.d_masks,
                                   u32(it), u32(n)),
                              self.start_call(trk.d_f, self.stage_vscale, P.STREAM_PSO_STAGE, it))
                         for it in range(1, trk.iterations) if self.stage_start[it]}
        self._c_select = call("select_best", 1, self.d_pbest, self.d_gidx, self.d_gf, u32(swarms), trk.d_est)
        self._c_prior = self.prior_call(x, trk.d_f)
        # fused iterations: two launches each (see iterate); not with stage starts or the motion prior, whose
        # launches sit between the update and the evaluation
        self.fused = trk.fused = bool(trk.fused and not any(self.stage_start[1:]) and self._c_prior is None)
        if self.fused:
            self._build_fused()

    def _build_fused(self) -> None:
        """Iteration ``it``: fused.cl pso_move_project (pso_update of the rows in X[(it - 1) % 2], V[..] into
        X[it % 2], V[it % 2], then their projection; X = (trk.d_x, trk.d_x2), V = (d_v, d_v2): a camera's
        work-item may still read a row that camera 0's item writes) and the raster with the "pbest" epilogue
        (combine, pso_pbest, g_best per swarm).  The frame's start (``start_gather_call``) leaves its rows in
        trk.d_x and d_v, X[0] and V[0]."""
        trk = self.trk
        n, u32, f32 = trk.n, np.uint32, np.float32
        self.d_v2 = trk.dev.empty(trk.B * n * NDOF * 4)
        X, V = (trk.d_x, trk.d_x2), (self.d_v, self.d_v2)
        names = ("x", "v", "xo", "vo", "pbest", "gbest_idx", "swarm_size", "w", "c1", "c2", "sigma", "vmax_scale",
                 "mask", "lower", "upper", "key_lo", "key_hi", "framep", "iter", "stream", "n")
        self._f_move, self._f_raster = {}, {}
        for it in range(1, trk.iterations):
            a, b = (it - 1) % 2, it % 2
            self._f_move[it] = trk.fitness.fused_project_launch(
                "pso_move_project", n, X[a], V[a], X[b], V[b], self.d_pbest, self.d_gidx, u32(self.swarm_size),
                f32(self._inertia(it)), f32(self.c1), f32(self.c2), trk.d_spread, f32(self.vmax_scale), self.d_masks,
                trk.d_lower, trk.d_upper, trk.key[0], trk.key[1], trk.d_frame, u32(it), u32(P.STREAM_PSO_R), u32(n),
                names=names)
            last = it == trk.iterations - 1  # the last iteration writes the estimate too (select_best)
            self._f_raster[it] = trk._raster_call("pbest", trk.d_f, xs=X[b], pbest=self.d_pbest,
                                                  pbest_f=self.d_pbest_f, gbest_idx=self.d_gidx, gbest_f=self.d_gf,
                                                  swarm_size=self.swarm_size,
                                                  select=(trk.swarms, trk.d_est) if last else None)

    def start_gather_call(self, dst, dst_f, vscale: float, stream: int, src=None, src_f=None, idx=None):
        """trackers.cl pso_gather_start: (rows src[idx], fitness src_f[idx] gathered into dst, dst_f when idx is
        given) p_best = the rows, v = vscale * spread * N(0, 1), and each swarm's g_best: start_call + begin
        (and the gather before them) in one launch, one work-group per swarm."""
        trk = self.trk
        use_idx = idx is not None
        wg = min(64, trk.dev.max_work_group_size, 1 << max(0, (self.swarm_size - 1).bit_length()))
        u32 = np.uint32
        return L.Launch(trk.dev, trk._prg, "pso_gather_start", *trk._grid(trk.swarms * wg, wg), dst,
                        src if use_idx else dst, dst_f, src_f if use_idx else dst_f,
                        idx if use_idx else trk.d_zero_idx, np.int32(use_idx), self.d_v, self.d_pbest,
                        self.d_pbest_f, trk.d_spread, np.float32(vscale), trk.key[0], trk.key[1], trk.d_frame,
                        u32(0), u32(stream), u32(self.swarm_size), u32(trk.n), self.d_gidx, self.d_gf,
                        cl.LocalMemory(4 * wg), cl.LocalMemory(4 * wg))

    def prior_call(self, x_buf, f_buf):
        """The prior launches adding to ``f_buf`` for the states in ``x_buf``: the motion prior, then the
        joint-limit prior (None when both are off).
        Only the swarm iterations use the motion prior: PF-PSO's prediction is drawn from the motion model
        already, and its particles come from every swarm's mode, so a prior centred on the best swarm's
        estimate there would weigh the other modes out (measured: turn seed 3 192 mm with it, 66 without).
        The joint-limit prior is centred on no estimate; PF-PSO adds it to its predictions too
        (:meth:`limit_call`), else an iteration's pose, which pays it, could never displace a prediction's p_best,
        which did not."""
        trk = self.trk
        f32, launches = np.float32, []
        if self.prior_weight > 0:
            launches.append(trk._call("motion_prior", trk.n, x_buf, f_buf, trk.d_center, trk.d_spread,
                                      self.d_prior_w, f32(self.prior_weight), f32(self.prior_free),
                                      np.uint32(trk.n)))
        limit = self.limit_call(x_buf, f_buf)
        if limit is not None:
            launches.append(limit)
        if not launches:
            return None
        return launches[0] if len(launches) == 1 else (lambda: [c() for c in launches])

    def limit_call(self, x_buf, f_buf):
        """The joint-limit prior's launch adding to ``f_buf`` for the states in ``x_buf`` (None when off)."""
        if not self.limit_prior > 0:
            return None
        f32 = np.float32
        return self.trk._call("motion_prior", self.trk.n, x_buf, f_buf, self.d_limit_mid, self.d_limit_half,
                              self.d_limit_w, f32(self.limit_prior), f32(self.limit_free), np.uint32(self.trk.n))

    def evaluate(self) -> None:
        """Fitness of the swarm particles ``trk.d_x`` into ``trk.d_f``, with the priors that are on."""
        self.trk._evaluate(self.trk.d_x, self.trk.d_f)
        if self._c_prior is not None:
            self._c_prior()

    def _inertia(self, it: int) -> float:
        k = self.trk.iterations
        if self.w_end is None or k < 2:
            return self.w
        return self.w + (float(self.w_end) - self.w) * (it - 1) / (k - 1)

    def start_call(self, f_buf, vscale: float, stream: int, iteration: int = 0):
        """pso_start: p_best = x, p_best_f = f_buf, v = vscale * spread * N(0, 1) (counter iteration, stream)."""
        trk = self.trk
        return trk._call("pso_start", trk.n, trk.d_x, f_buf, self.d_v, self.d_pbest, self.d_pbest_f, trk.d_spread,
                         np.float32(vscale), trk.key[0], trk.key[1], trk.d_frame, np.uint32(iteration),
                         np.uint32(stream), np.uint32(trk.n))

    def begin(self) -> None:
        """Each swarm's g_best after a start_call launch."""
        self.argmin.enqueue(self.d_pbest_f, self.d_gidx, self.d_gf)

    def iterate(self) -> None:
        """Iterations 2..K: an update (eq. 1-2) or a stage start, evaluate, p_best, g_best per swarm; then the
        best swarm's best into ``trk.d_est``."""
        trk = self.trk
        if self.fused:
            for it in range(1, trk.iterations):
                self._f_move[it]()
                self._f_raster[it]()
            if trk.iterations == 1:
                self._c_select()
            return
        for it in range(1, trk.iterations):
            if it in self._c_adopt:
                adopt, start = self._c_adopt[it]
                adopt()
                self.evaluate()
                start()
            else:
                self._c_update[it]()
                self.evaluate()
                self._c_pbest()
            self.begin()
        self._c_select()

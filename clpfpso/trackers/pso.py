"""Synchronous PSO (paper section 4, eq. 1-2) with g_best found by a parallel reduction on the device.

Per frame, K iterations = K fitness evaluations per particle:
  1. particles drawn around the predicted pose (clpfpso.trackers.model: the previous estimate plus the motion
     model's velocity term), x = clamp(centre + init_scale * spread * N(0, 1)), v = 0; a fraction of them with
     their left and right legs (``swap_legs``) or arms (``swap_arms``) exchanged, and a fraction
     (``limb_jump``) with one limb moved ``limb_jump_scale`` spreads further (trackers.cl swap_sides: the fast
     limbs of a punch or a kick), and a fraction (``pelvis_tilt``) with the pelvis pitch and roll moved by
     ``pelvis_tilt_scale`` rad (0.5) while the torso and thighs keep their world orientation (trackers.cl
     tilt_row); evaluated; p_best = x;
  2. K-1 times: update (eq. 1-2, velocity clamp, limits), evaluate, p_best, g_best (segmented argmin);
  3. estimate = g_best. With ``swarms`` > 1 the particles form independent swarms of equal size and the
     estimate is the best of their g_best.
Steps 2-3 are the swarm stage (clpfpso.trackers.stages.SwarmStage), shared with PF-PSO; it also holds the
partitioned (hierarchical) search, ``partition`` (clpfpso.trackers.model.parse_partition): the K iterations
split into stages that each move only some DOFs (e.g. ``"all:4,arms:3,legs:3"``, preset ``"hierarchical"``); a
stage starts with every particle taking its swarm's best pose outside the stage's DOFs (``pso_adopt``), an
evaluation, and fresh velocities ``stage_vscale * spread * N(0, 1)``.  Default ``"none"``.
Inertia: constant ``w`` or, with ``w_end`` set, decreasing linearly from ``w`` to ``w_end`` over the
iterations. Defaults are Clerc's constriction values (w = 0.7298, c1 = c2 = 1.49618); ``vmax`` is
``vmax_scale * spread`` per DOF (default 2).
"""
from __future__ import annotations

import math

from .. import primitives as P
from ..errors import InputError
from .base import NDOF, TrackerBase
from .stages import SwarmStage


class SwarmTracker(TrackerBase):
    """A tracker whose estimate comes from a :class:`SwarmStage` (PSO, PF-PSO); exposes the stage's buffers."""

    def _build_swarm(self, vmax_default: float) -> None:
        t = self.tuning
        self.init_scale = float(t.setdefault("init_scale", 1.0))
        self.swap_legs = float(t.setdefault("swap_legs", 0.0))
        self.swap_arms = float(t.setdefault("swap_arms", 0.0))
        self.limb_jump = float(t.setdefault("limb_jump", 0.0))
        self.limb_jump_scale = float(t.setdefault("limb_jump_scale", 4.0))
        self.pelvis_tilt = float(t.setdefault("pelvis_tilt", 0.0))
        self.pelvis_tilt_scale = float(t.setdefault("pelvis_tilt_scale", 0.5))
        for name in ("swap_legs", "swap_arms", "limb_jump", "pelvis_tilt"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise InputError(f"{name} is a fraction of the particles, in [0, 1]; got {v}", field=name)
        for name in ("limb_jump_scale", "pelvis_tilt_scale"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"{name} must be >= 0, got {v}", field=name)
        # (legs, arms, jump, jump scale, tilt, tilt scale, iteration, stream) of trackers.cl swap_sides
        # (base._swap_call)
        self.swap = (self.swap_legs, self.swap_arms, self.limb_jump, self.limb_jump_scale, self.pelvis_tilt,
                     self.pelvis_tilt_scale, 0, P.STREAM_SWAP)
        self.swarm = sw = SwarmStage(self, vmax_default)
        self.swarm_size, self.d_pbest, self.d_pbest_f, self.d_gidx = sw.swarm_size, sw.d_pbest, sw.d_pbest_f, sw.d_gidx

    def _frame_info(self, rec) -> dict:
        return {"best_particle": int(rec[NDOF + 1])}


class PSOTracker(SwarmTracker):
    algorithm = "pso"

    def _build_algorithm(self) -> None:
        self._build_swarm(vmax_default=2.0)
        if self.fused:  # 3 launches: initialisation + swap + projection, raster + combine, pso_start + g_best
            self._f_init = self._propagate_project_call(self.d_x, self.d_center, None, 1, self.init_scale, 0,
                                                        P.STREAM_PSO_INIT,
                                                        swap=self.swap)
            self._f_raster = self._raster_call("combine", self.d_f)
            self._f_start = self.swarm.start_gather_call(self.d_x, self.d_f, 0.0, P.STREAM_PSO_INIT)
            return
        self._c_init = self._propagate_call(self.d_x, self.d_center, None, 1, self.init_scale, 0, P.STREAM_PSO_INIT)
        self._c_swap = self._swap_call(self.d_x, self.swap)
        self._c_start = self.swarm.start_call(self.d_f, 0.0, P.STREAM_PSO_INIT)

    def _reset(self, state) -> None:
        pass

    def _enqueue_frame(self, k: int) -> None:
        # the motion model (TrackerBase) has put the predicted pose in d_center and this frame's spread in d_spread
        if self.fused:
            self._f_init()
            self._f_raster()
            self._f_start()
            self.swarm.iterate()
            return
        self._c_init()
        if self._c_swap is not None:
            self._c_swap()
        self.swarm.evaluate()
        self._c_start()
        self.swarm.begin()
        self.swarm.iterate()

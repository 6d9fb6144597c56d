"""Synchronous PSO (paper section 4, eq. 1-2) with g_best found by a parallel reduction on the device.

Per frame, K iterations = K fitness evaluations per particle:
  1. particles drawn around the previous estimate, x = clamp(x_prev + init_scale * sigma * N(0, 1)), v = 0;
     evaluated; p_best = x;
  2. K-1 times: update (eq. 1-2, velocity clamp, limits), evaluate, p_best, g_best (segmented argmin);
  3. estimate = g_best. With ``swarms`` > 1 the particles form independent swarms of equal size and the
     estimate is the best of their g_best (PF-PSO uses this).
Inertia: constant ``w`` or, with ``w_end`` set, decreasing linearly from ``w`` to ``w_end`` over the
iterations. Defaults are Clerc's constriction values (w = 0.7298, c1 = c2 = 1.49618); ``vmax`` is
``vmax_scale * sigma`` per DOF.
"""
from __future__ import annotations

import numpy as np
import pyopencl as cl

from .. import primitives as P
from .base import NDOF, TrackerBase


class PSOTracker(TrackerBase):
    algorithm = "pso"

    def _build_algorithm(self) -> None:
        t = self.tuning
        self.w = float(t.setdefault("w", 0.7298))
        self.w_end = t.setdefault("w_end", None)
        self.c1 = float(t.setdefault("c1", 1.49618))
        self.c2 = float(t.setdefault("c2", 1.49618))
        self.vmax_scale = float(t.setdefault("vmax_scale", 2.0))
        self.init_scale = float(t.setdefault("init_scale", 1.0))
        dev, n = self.dev, self.n
        self.swarm_size = -(-n // self.swarms)
        self.d_v = dev.empty(n * NDOF * 4)
        self.d_pbest = dev.empty(n * NDOF * 4)
        self.d_pbest_f = dev.empty(n * 4)
        self.d_gidx = dev.empty(self.swarms * 4)
        self.d_gf = dev.empty(self.swarms * 4)
        ro = cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR
        self.d_vmax = cl.Buffer(dev.ctx, ro, hostbuf=(self.sigma * self.vmax_scale).astype(np.float32))
        self.argmin = P.SegmentedArgmin(dev, n, self.swarm_size)
        self._build_launches()
        self._c_init = self._propagate_call(self.d_x, self.d_center, None, 1, self.init_scale, 0, P.STREAM_PSO_INIT)
        self._c_start = self._start_call(self.d_f, 0.0, P.STREAM_PSO_INIT)

    def _inertia(self, it: int) -> float:
        if self.w_end is None or self.iterations < 2:
            return self.w
        return self.w + (float(self.w_end) - self.w) * (it - 1) / (self.iterations - 1)

    def _build_launches(self) -> None:
        """Every launch of a frame with its arguments set once; x = d_x throughout."""
        n, x = self.n, self.d_x
        self._c_pbest = self._call("pso_pbest", n, x, self.d_f, self.d_pbest, self.d_pbest_f, np.uint32(n))
        self._c_update = [self._call("pso_update", n, x, self.d_v, self.d_pbest, self.d_gidx,
                                     np.uint32(self.swarm_size), np.float32(self._inertia(it)), np.float32(self.c1),
                                     np.float32(self.c2), self.d_vmax, self.d_lower, self.d_upper, self.key[0],
                                     self.key[1], self.d_frame, np.uint32(it), np.uint32(P.STREAM_PSO_R),
                                     np.uint32(n))
                          for it in range(1, self.iterations)]
        self._c_select = self._call("select_best", 1, self.d_pbest, self.d_gidx, self.d_gf, np.uint32(self.swarms),
                                    self.d_est)

    def _start_call(self, f_buf, vscale: float, stream: int):
        return self._call("pso_start", self.n, self.d_x, f_buf, self.d_v, self.d_pbest, self.d_pbest_f,
                          self.d_sigma, np.float32(vscale), self.key[0], self.key[1], self.d_frame,
                          np.uint32(stream), np.uint32(self.n))

    def _reset(self, state) -> None:
        pass

    # -- pieces shared with PF-PSO ------------------------------------------------------------------------
    def _iterate(self) -> None:
        """Iterations 2..K: update (eq. 1-2), evaluate, p_best, g_best per swarm; then the best swarm's best."""
        for update in self._c_update:
            update()
            self._evaluate(self.d_x, self.d_f)
            self._c_pbest()
            self.argmin.enqueue(self.d_pbest_f, self.d_gidx, self.d_gf)
        self._c_select()

    def _enqueue_frame(self, k: int) -> None:
        self._c_init()
        self._evaluate(self.d_x, self.d_f)
        self._c_start()
        self.argmin.enqueue(self.d_pbest_f, self.d_gidx, self.d_gf)
        self._iterate()
        # the next frame's particles are drawn around this estimate
        cl.enqueue_copy(self.dev.queue, self.d_center, self.d_est, byte_count=NDOF * 4)

    def _frame_info(self, rec) -> dict:
        return {"best_particle": int(rec[NDOF + 1])}

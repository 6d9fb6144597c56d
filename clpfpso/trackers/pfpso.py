"""PF-PSO (paper section 6, Fig. 4): a particle filter step with parallel resampling, diversification,
then S swarms (default 4) each running its own PSO; the estimate is the best swarm's g_best, and the swarms'
p_best particles are propagated to the next frame.

Per frame, with N particles and K iterations (K fitness evaluations per particle, the same budget as PSO):
  1. prediction: x = clamp(p_best_prev + drift + init_scale * spread * N(0, 1)) (the motion model of
     clpfpso.trackers.model: velocity term and adaptive spread; at the first frame p_best is the initial pose);
     a fraction of the predictions with left and right legs (``swap_legs``, default 0) or arms (``swap_arms``)
     exchanged, so a swapped mode (crossing legs, the other knee down) competes in the weights, and a
     fraction (``limb_jump``) with one limb moved ``limb_jump_scale`` spreads further (a fast or lost limb),
     and a fraction (``pelvis_tilt``) with the pelvis re-tilted under a torso and thighs that keep their world
     orientation (a pelvis tilted the wrong way under a compensating torso, as in a kick);
  2. evaluation (the PSO's first iteration) and PF weights  log w = -f^2 / (2 sigma_l^2);
  3. parallel resampling (scan + binary search, scheme selectable; systematic by default);
  4. diversification: each resampled particle gets a random initial velocity div_scale * sigma * N(0, 1),
     and its p_best is its (already evaluated) resampled position;
  5. the particles are split into S contiguous swarms (velocity clamp ``vmax_scale`` = 4 sigma by default,
     wider than plain PSO's 2: see _build_algorithm); systematic/stratified resampling returns sorted
     ancestor indices, so a swarm holds the descendants of neighbouring ancestors and different swarms can
     follow different modes; each swarm runs K-1 PSO iterations with its own g_best (partitioned into stages
     with ``partition``, as PSO);
  6. estimate = best g_best over the swarms.
"""
from __future__ import annotations

from .. import primitives as P
from .pso import SwarmTracker


class PFPSOTracker(SwarmTracker):
    algorithm = "pfpso"

    def _build_algorithm(self) -> None:
        t = self.tuning
        self.sigma_l = float(t.setdefault("sigma_l", 0.1))
        self.div_scale = float(t.setdefault("div_scale", 0.5))
        self.scheme = str(t.setdefault("resample", "systematic"))
        # Swarms of N/S particles seeded from resampled (mostly similar) particles need room to spread: with
        # the PSO's clamp of 2 sigma they stalled in the previous frame's mode (measured on frames 0-99 of the
        # synthetic walk, 4 seeds: 49 mm mean error at 2 sigma, 42 at 3, 36 at 4, 40 at 5; PSO alone is best at 2).
        self._build_swarm(vmax_default=4.0)
        self.resampler = P.Resampler(self.dev, self.n, self.scheme, counter_buf=self.d_frame,  # counter = frame
                                     fused=self.fused, batch=self.B)
        if self.fused:  # prediction + swap + projection, raster + combine + log-weights, resampling,
            # gather + diversification + p_best + g_best
            self._f_init = self._propagate_project_call(self.d_x2, self.d_pbest, None, self.n, self.init_scale, 0,
                                                        P.STREAM_PF_NOISE, drift=True,
                                                        swap=self.swap)
            self._f_raster = self._raster_call("logw", self.d_f, lw=self.d_lw, beta=1.0 / self.sigma_l ** 2)
            self._f_start = self.swarm.start_gather_call(self.d_x, self.d_f2, self.div_scale, P.STREAM_DIVERSIFY,
                                                         src=self.d_x2, src_f=self.d_f, idx=self.d_idx)
            return
        # prediction into d_x2 from last frame's p_best; resampled particles gathered into d_x (the swarms')
        self._c_init = self._propagate_call(self.d_x2, self.d_pbest, None, self.n, self.init_scale, 0,
                                            P.STREAM_PF_NOISE, drift=True)
        self._c_swap = self._swap_call(self.d_x2, self.swap)
        # the joint-limit prior on the predictions as on the iterations (SwarmStage.prior_call); a prior turns
        # the fused launches off, so only this path needs it
        self._c_limit = self.swarm.limit_call(self.d_x2, self.d_f)
        self._c_lw = self._log_weights_call(self.d_f, 1.0 / self.sigma_l ** 2, 0, False)
        self._c_gather = self._gather_call(self.d_x, self.d_x2, self.d_f2, self.d_f, self.d_idx)
        self._c_start = self.swarm.start_call(self.d_f2, self.div_scale, P.STREAM_DIVERSIFY)

    def _reset(self, state) -> None:
        # every particle starts at the initial pose; the first prediction spreads them
        self._propagate_call(self.d_pbest, self.d_center, None, 1, 0.0, 0, P.STREAM_PF_NOISE)()

    def _enqueue_frame(self, k: int) -> None:
        if self.fused:
            self._f_init()
            self._f_raster()
            self.resampler.enqueue(self.d_lw, self.d_idx, self.seed)
            self._f_start()
            self.swarm.iterate()
            return
        self._c_init()
        if self._c_swap is not None:
            self._c_swap()
        self._evaluate(self.d_x2, self.d_f)
        if self._c_limit is not None:
            self._c_limit()
        self._c_lw()
        self.resampler.enqueue(self.d_lw, self.d_idx, self.seed)
        self._c_gather()
        self._c_start()
        self.swarm.begin()
        self.swarm.iterate()

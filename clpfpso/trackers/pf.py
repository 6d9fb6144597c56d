"""Particle filter (paper section 5): M particles, random-walk prediction within joint limits, weights
p(z|x) = exp(-f(x)^2 / (2 sigma_l^2)) kept in log space, estimate = weighted mean, parallel resampling.

Per frame (M fitness evaluations):
  1. if the previous frame asked for it, resample (scan + binary search on the device, scheme selectable:
     multinomial, stratified, systematic) and reset the weights; otherwise keep particles and weights;
  2. prediction x = clamp(x + drift + spread * N(0, 1)) (the motion model of clpfpso.trackers.model),
     evaluation, log w += -f^2 / (2 sigma_l^2);
  3. estimate = sum w x / sum w (max-subtracted before exp), with the effective sample size (ESS).
Resampling policy: ``resample_every_frame=True`` (default, as in the paper's pseudo-code), or resample when
ESS < ``ess_threshold * M``. The ESS arrives with the estimate that is read back anyway, so the decision costs
no extra synchronisation: it is applied at the start of the next frame.
The estimate's fitness is the weighted mean fitness of the particles (the mean state is not re-evaluated).
"""
from __future__ import annotations

from .. import primitives as P
from .base import NDOF, TrackerBase


class PFTracker(TrackerBase):
    algorithm = "pf"

    def _build_algorithm(self) -> None:
        t = self.tuning
        self.sigma_l = float(t.setdefault("sigma_l", 0.1))
        self.scheme = str(t.setdefault("resample", "systematic"))
        self.every_frame = bool(t.setdefault("resample_every_frame", True))
        self.ess_threshold = float(t.setdefault("ess_threshold", 0.5))
        self.resampler = P.Resampler(self.dev, self.n, self.scheme, counter_buf=self.d_frame,  # counter = frame
                                     fused=self.fused)
        self.ess = float(self.n)
        beta = 1.0 / self.sigma_l ** 2
        # prediction into d_x2 (from resampled ancestors or from the particles themselves), copied back to d_x
        self._c_prop_resampled = self._propagate_call(self.d_x2, self.d_x, self.d_idx, self.n, 1.0, 0,
                                                      P.STREAM_PF_NOISE, drift=True)
        self._c_prop_kept = self._propagate_call(self.d_x2, self.d_x, None, self.n, 1.0, 0, P.STREAM_PF_NOISE,
                                                 drift=True)
        if self.fused:  # prediction + projection, raster + combine + log-weights
            self._c_prop_resampled = self._propagate_project_call(self.d_x2, self.d_x, self.d_idx, self.n, 1.0, 0,
                                                                  P.STREAM_PF_NOISE, drift=True)
            self._c_prop_kept = self._propagate_project_call(self.d_x2, self.d_x, None, self.n, 1.0, 0,
                                                             P.STREAM_PF_NOISE, drift=True)
            self._f_lw = {acc: self._raster_call("logw", self.d_f, lw=self.d_lw, beta=beta, accumulate=acc)
                          for acc in (False, True)}
        self._c_lw_new = self._log_weights_call(self.d_f, beta, 0, False)
        self._c_lw_acc = self._log_weights_call(self.d_f, beta, 0, True)
        self._c_mean = self._weighted_mean_call(self.d_x)

    def _reset(self, state) -> None:
        self._propagate_call(self.d_x, self.d_center, None, 1, 0.0, 0, P.STREAM_PF_NOISE)()
        self._need_resample = False
        self._started = False

    def _enqueue_frame(self, k: int) -> None:
        if self._need_resample:
            self.resampler.enqueue(self.d_lw, self.d_idx, self.seed)
            self._c_prop_resampled()
            lw = self._c_lw_new
        else:
            self._c_prop_kept()
            lw = self._c_lw_acc if self._started else self._c_lw_new
        self._copy_states(self.d_x, self.d_x2)
        if self.fused:  # the prediction launch projected the rows: raster, combine and log-weights
            self._f_lw[lw is self._c_lw_acc]()
        else:
            self._evaluate(self.d_x, self.d_f)
            lw()
        self._c_mean()
        self._started = True

    def _frame_info(self, rec) -> dict:
        self.ess = float(rec[NDOF + 1])
        self._need_resample = self.every_frame or self.ess < self.ess_threshold * self.n
        return {"ess": self.ess}

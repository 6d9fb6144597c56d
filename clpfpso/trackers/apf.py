"""Annealed particle filter (Deutscher, Blake and Reid 2000), which the paper cites but does not compare.

Per frame, M particles and L layers (M * L fitness evaluations):
  layer 0: resample the previous frame's final weights and predict x = clamp(x + drift + spread * N(0, 1))
  (the motion model of clpfpso.trackers.model);
  each layer l: evaluate; choose beta_l on the device (bisection) so that the survival rate
  ESS / M = ``survival`` (default 0.5, as Deutscher et al.); log w = -beta_l * f; if l < L-1, resample and
  diffuse with noise ``sigma * decay^(l+1)`` (the annealing narrows the search layer by layer);
  estimate = weighted mean of the last layer.
"""
from __future__ import annotations

import numpy as np

from .. import primitives as P
from ..layout import ITER_STRIDE
from .base import NDOF, TrackerBase


class APFTracker(TrackerBase):
    algorithm = "apf"

    def __init__(self, body, cameras, *, layers: int = 5, **kw):
        self.layers = int(layers)
        super().__init__(body, cameras, **kw)

    def _build_algorithm(self) -> None:
        t = self.tuning
        if self.layers < 1 or self.layers >= ITER_STRIDE:
            from ..errors import InputError
            raise InputError(f"layers must be in 1..{ITER_STRIDE - 1}, got {self.layers}", field="layers")
        self.survival = float(t.setdefault("survival", 0.5))
        self.decay = float(t.setdefault("decay", 0.6))
        self.beta_max = float(t.setdefault("beta_max", 1e4))
        self.scheme = str(t.setdefault("resample", "systematic"))
        # counter = frame * ITER_STRIDE + layer, the frame from the device frame word
        self.resampler = P.Resampler(self.dev, self.n, self.scheme, counter_buf=self.d_frame,
                                     counter_stride=ITER_STRIDE, fused=self.fused)
        self.d_beta = self.dev.empty(4)
        n = self.n
        self._c_prop_resampled = self._propagate_call(self.d_x2, self.d_x, self.d_idx, n, 1.0, 0, P.STREAM_PF_NOISE,
                                                      drift=True)
        self._c_prop_kept = self._propagate_call(self.d_x2, self.d_x, None, n, 1.0, 0, P.STREAM_PF_NOISE, drift=True)
        # fused: apf_beta writes the log-weights too (one launch for apf_beta + apf_log_weights)
        self._c_beta = self._call("apf_beta", 256, self.d_f, np.float32(self.survival), np.float32(self.beta_max),
                                  self.d_beta, np.uint32(n), self.d_lw, np.int32(self.fused), local=256)
        self._c_lw = self._call("apf_log_weights", n, self.d_lw, self.d_f, self.d_beta, np.uint32(n))
        self._c_diffuse = [self._propagate_call(self.d_x2, self.d_x, self.d_idx, n, self.decay ** (layer + 1),
                                                layer + 1, P.STREAM_APF) for layer in range(self.layers - 1)]
        self._c_mean = self._weighted_mean_call(self.d_x)
        if self.fused:  # each move projects its rows; the layer's evaluation is the raster + combine
            self._c_prop_resampled = self._propagate_project_call(self.d_x2, self.d_x, self.d_idx, n, 1.0, 0,
                                                                  P.STREAM_PF_NOISE, drift=True)
            self._c_prop_kept = self._propagate_project_call(self.d_x2, self.d_x, None, n, 1.0, 0,
                                                             P.STREAM_PF_NOISE, drift=True)
            self._c_diffuse = [self._propagate_project_call(self.d_x2, self.d_x, self.d_idx, n,
                                                            self.decay ** (layer + 1), layer + 1, P.STREAM_APF)
                               for layer in range(self.layers - 1)]
            self._f_raster = self._raster_call("combine", self.d_f)

    @property
    def evaluations_per_frame(self) -> int:
        return self.n * self.layers

    def settings(self) -> dict:
        return {**super().settings(), "layers": self.layers}

    def _reset(self, state) -> None:
        self._propagate_call(self.d_x, self.d_center, None, 1, 0.0, 0, P.STREAM_PF_NOISE)()
        self._started = False

    def _enqueue_frame(self, k: int) -> None:
        if self._started:
            self.resampler.enqueue(self.d_lw, self.d_idx, self.seed, 0)
            self._c_prop_resampled()
        else:
            self._c_prop_kept()
        self._copy_states(self.d_x, self.d_x2)
        for layer in range(self.layers):
            if self.fused:
                self._f_raster()
            else:
                self._evaluate(self.d_x, self.d_f)
            self._c_beta()
            if not self.fused:
                self._c_lw()
            if layer < self.layers - 1:
                self.resampler.enqueue(self.d_lw, self.d_idx, self.seed, layer + 1)
                self._c_diffuse[layer]()
                self._copy_states(self.d_x, self.d_x2)
        self._c_mean()
        self._started = True

    def _frame_info(self, rec) -> dict:
        return {"ess": float(rec[NDOF + 1])}

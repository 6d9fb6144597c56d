"""Offline refinement of a tracked sequence: a zero-lag (two-pass) low-pass smoother over the estimates.

The causal tracker sees each frame once; a recorded sequence can be refined afterwards.  ``smooth_states`` runs
a 4th-order Butterworth low-pass filter forward and backward over every DOF (scipy ``sosfiltfilt``: zero phase
lag, the squared magnitude of the filter), the usual treatment of marker trajectories in biomechanics
(D. A. Winter, *Biomechanics and Motor Control of Human Movement*, 4th ed., 2009, sec. 3.4: cut-offs of about
6 Hz for walking; faster motion wants more).  Angles are filtered as unwrapped values (the tracker's yaw is
kept unwrapped) and the result is clipped to the joint limits.  It is reported separately from the causal
tracker (``poses_smoothed.csv``, ``report.json`` ``error_smoothed``) and never replaces it.
"""
from __future__ import annotations

import math

import numpy as np

from .errors import InputError

DEFAULT_CUTOFF_HZ = 6.0


def smooth_states(states, fps: float, cutoff_hz: float = DEFAULT_CUTOFF_HZ, lower=None, upper=None) -> np.ndarray:
    """Zero-lag low-pass filtered copy of ``states`` ``(F, D)`` sampled at ``fps``.

    Rows with a non-finite value are left out of the filter and filled by linear interpolation before it, then
    restored as they were (a lost frame stays lost).  Sequences shorter than the filter's padding use a shorter
    padding; fewer than 4 frames are returned unchanged.  ``lower``/``upper``: clip to these limits."""
    x = np.array(states, dtype=np.float64)
    if x.ndim != 2:
        raise InputError(f"states must be (frames, dof), got shape {x.shape}", field="states")
    fps, cutoff_hz = float(fps), float(cutoff_hz)
    if not (math.isfinite(fps) and fps > 0):
        raise InputError(f"fps must be > 0, got {fps}", field="fps")
    if not (math.isfinite(cutoff_hz) and 0 < cutoff_hz < fps / 2):
        raise InputError(f"cut-off must be in (0, fps/2 = {fps / 2:g}) Hz, got {cutoff_hz:g}", field="smooth")
    good = np.all(np.isfinite(x), axis=1)
    if good.sum() < 4:
        return x
    from scipy.signal import butter, sosfiltfilt
    t = np.arange(len(x))
    filled = np.stack([np.interp(t, t[good], x[good, d]) for d in range(x.shape[1])], axis=1)
    sos = butter(4, cutoff_hz / (fps / 2), output="sos")
    pad = min(3 * (2 * len(sos) + 1), len(x) - 1)
    y = sosfiltfilt(sos, filled, axis=0, padlen=pad)
    if lower is not None or upper is not None:
        y = np.clip(y, -np.inf if lower is None else lower, np.inf if upper is None else upper)
    y[~good] = x[~good]
    return y

"""The offline smoother (clpfpso.smooth) on noisy known trajectories."""
from __future__ import annotations

import numpy as np
import pytest

from clpfpso.errors import InputError
from clpfpso.smooth import smooth_states


def _noisy(frames=120, fps=25.0, seed=0):
    t = np.arange(frames) / fps
    truth = np.stack([np.sin(2 * np.pi * 1.0 * t + p) for p in np.linspace(0, 3, 26)], axis=1)
    return truth, truth + np.random.default_rng(seed).normal(0, 0.1, truth.shape)


def test_smoothing_brings_a_noisy_trajectory_closer_to_the_truth():
    truth, noisy = _noisy()
    out = smooth_states(noisy, 25.0, 3.0)
    rms = lambda a: float(np.sqrt(np.mean((a - truth) ** 2)))  # noqa: E731
    # white noise keeps about sqrt(3 / 12.5) = 0.49 of its RMS below a 3 Hz cut-off at 25 fps
    assert rms(out) < 0.6 * rms(noisy)
    # zero lag: a 1 Hz motion is not delayed (the best-matching shift of the smoothed curve is 0 frames)
    lag = [float(np.sqrt(np.mean((np.roll(out, s, axis=0) - truth)[5:-5] ** 2))) for s in (-2, -1, 0, 1, 2)]
    assert int(np.argmin(lag)) == 2


def test_lost_frames_stay_and_limits_hold():
    truth, noisy = _noisy(60)
    noisy[10] = np.nan
    out = smooth_states(noisy, 25.0, 5.0, lower=-0.9, upper=0.9)
    assert np.all(np.isnan(out[10])) and np.all(np.isfinite(np.delete(out, 10, axis=0)))
    assert np.nanmax(out) <= 0.9 and np.nanmin(out) >= -0.9


@pytest.mark.parametrize("frames", [1, 3, 4, 7, 13])
def test_short_sequences(frames):
    _, noisy = _noisy(frames)
    out = smooth_states(noisy, 25.0)
    assert out.shape == noisy.shape and np.all(np.isfinite(out))
    if frames < 4:
        assert np.array_equal(out, noisy)


def test_bad_arguments():
    with pytest.raises(InputError, match="cut-off"):
        smooth_states(np.zeros((10, 26)), 25.0, 13.0)
    with pytest.raises(InputError, match="states"):
        smooth_states(np.zeros(10), 25.0)

"""clpfpso.fitness.edge_prefix (the fitness's per-frame host prep of the edge distance maps) against its
definition: per-word inclusive prefix sums in float64, bit for bit."""
from __future__ import annotations

import numpy as np
import pytest

from clpfpso.fitness import edge_prefix, words_per_column


def _definition(e):
    e = np.asarray(e, dtype=np.float64)
    C, H, W = e.shape
    nw = words_per_column(H)
    pad = np.zeros((C, W, nw * 32))
    pad[:, :, :H] = e.transpose(0, 2, 1)
    return np.cumsum(pad.reshape(C, W, nw, 32), axis=-1).astype(np.float32)


@pytest.mark.parametrize("H", [1, 31, 32, 33, 63, 64, 65, 270])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_edge_prefix_is_the_definition(H, dtype):
    rng = np.random.default_rng(H)
    e = rng.random((3, H, 17)).astype(dtype)
    got = edge_prefix(e)
    assert got.dtype == np.float32 and got.shape == (3, 17, words_per_column(H), 32) and got.flags.c_contiguous
    np.testing.assert_array_equal(got, _definition(e))
    # rows past H count 0: the last word's tail repeats its last prefix
    tail = H % 32
    if tail:
        assert np.all(got[:, :, -1, tail:] == got[:, :, -1, tail - 1:tail])

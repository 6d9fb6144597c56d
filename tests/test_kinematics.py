"""kinematics.cl (forward_kernel / body_forward) against its numpy oracle clpfpso.reference.body_forward."""
from __future__ import annotations

import math

import numpy as np
import pyopencl as cl
import pytest

from clpfpso import reference
from clpfpso.body import DEFAULT_DIMS, LOWER, UPPER, BodyModel, forward_on_device
from tolerances import BODY_FORWARD_ATOL_MM, BODY_FORWARD_RTOL

SEED = 424242


def _states(rng, n):
    """Random states within the limits, positions over the whole +-20 m range (float32, as the kernel reads)."""
    return rng.uniform(LOWER, UPPER, (n, 26)).astype(np.float32)


def _check(got, states, body):
    want = reference.body_forward(states, body.packed())
    assert got.shape == want.shape == (len(states), 11, 2, 3) and got.dtype == np.float32
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, want, rtol=BODY_FORWARD_RTOL, atol=BODY_FORWARD_ATOL_MM)


@pytest.mark.parametrize("n", [1, 31, 32, 33, 255, 256, 257])
@pytest.mark.parametrize("local_size", [None, 1, 4, 7])
def test_forward_kernel_matches_oracle(dev, n, local_size):
    rng = np.random.default_rng([SEED, n, local_size or 0])
    body = BodyModel()
    X = _states(rng, n)
    _check(forward_on_device(dev, X, body, local_size=local_size), X, body)


def test_forward_kernel_custom_body_and_limit_corners(dev):
    rng = np.random.default_rng(SEED + 1)
    d = {k: v * rng.uniform(0.8, 1.2) for k, v in DEFAULT_DIMS.items()}
    d["shoulder_forward"] = -15.0
    body = BodyModel(d)
    corners = np.where(rng.random((64, 26)) < 0.5, LOWER, UPPER).astype(np.float32)
    tiny = np.zeros((4, 26), np.float32)  # exactly zero and denormal-small rotation vectors (sinc branch)
    tiny[1, 10:13] = 1e-30
    tiny[2, 18:21] = 1e-4
    tiny[3, 3] = 4 * math.pi
    X = np.concatenate([corners, tiny, _states(rng, 60)])
    got = body.forward_device(dev, X, local_size=8)
    _check(got, X, body)
    # the float32 kernel keeps segment lengths (a check independent of the oracle)
    L = np.linalg.norm(got[:, :, 1].astype(np.float64) - got[:, :, 0], axis=-1)
    np.testing.assert_allclose(L, np.broadcast_to(body.segment_lengths, L.shape), atol=4 * BODY_FORWARD_ATOL_MM)


def test_forward_kernel_nonfinite_state_gives_nan_row(dev):
    rng = np.random.default_rng(SEED + 2)
    body = BodyModel()
    X = _states(rng, 5)
    X[1, 21] = np.nan
    X[3, 0] = np.inf
    got = forward_on_device(dev, X, body)
    assert np.all(np.isnan(got[[1, 3]]))
    _check(got[[0, 2, 4]], X[[0, 2, 4]], body)


def test_helper_file_builds_alone_and_twice(dev):
    # fused programs list kinematics.cl with other files: the default build has no kernel, the guard works
    prg = dev.program(["kinematics.cl", "kinematics.cl"])
    assert prg.get_info(cl.program_info.NUM_KERNELS) == 0
    prg = dev.program("kinematics.cl", {"KINEMATICS_KERNELS": 1})
    assert prg.get_info(cl.program_info.KERNEL_NAMES).split(";") == ["forward_kernel"]


def test_forward_on_device_empty_and_shape_errors(dev):
    body = BodyModel()
    assert forward_on_device(dev, np.zeros((0, 26), np.float32), body).shape == (0, 11, 2, 3)
    one = body.neutral_state((0, 0))
    np.testing.assert_allclose(forward_on_device(dev, one, body)[0], body.forward(one)[0],
                               atol=BODY_FORWARD_ATOL_MM)
    with pytest.raises(ValueError):
        forward_on_device(dev, np.zeros((3, 25), np.float32), body)

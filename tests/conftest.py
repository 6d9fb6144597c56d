"""Shared fixtures: tests run on every working OpenCL device, or on $CLPFPSO_DEVICE alone when it is set."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _device_specs() -> list[str]:
    from clpfpso.device import working_devices
    if os.environ.get("CLPFPSO_DEVICE"):
        return [os.environ["CLPFPSO_DEVICE"]]
    specs = [i.spec for i in working_devices()]
    return specs


def pytest_generate_tests(metafunc):
    if "dev" in metafunc.fixturenames:
        specs = _device_specs()
        metafunc.parametrize("dev", specs or [None], indirect=True, ids=[f"dev{s}" for s in specs] or ["nodev"],
                             scope="session")


_opened: dict = {}


@pytest.fixture(scope="session")
def dev(request):
    """An open clpfpso.Device (one per spec for the whole session: programs stay cached)."""
    from clpfpso.device import open_device
    spec = request.param
    if spec is None:
        pytest.fail("no working OpenCL device: run 'clpfpso devices' (install pocl-opencl-icd)")
    if spec not in _opened:
        _opened[spec] = open_device(spec)
    return _opened[spec]


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data beside the checkout; tests using it skip when it is absent (a user's clone)."""
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is not present")
    return SHARED_DATA

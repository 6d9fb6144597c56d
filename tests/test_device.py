"""Host layer: device listing and choice, one context per device, program cache, build errors, kernel files."""
from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

import clpfpso
from clpfpso import device as D


def test_list_devices_sees_a_working_device():
    infos = clpfpso.list_devices()
    assert infos, "pyopencl lists no device"
    assert D.working_devices(), "no listed device passes the build-and-run check"
    for i in infos:
        assert i.spec == f"{i.platform_index}:{i.device_index}"
        assert i.max_work_group_size >= 1 and i.compute_units >= 1


def test_open_device_specs(dev):
    # the index spec of a working device opens that very device
    again = clpfpso.open_device(dev.info.spec)
    assert again.info == dev.info
    assert again.ctx is not dev.ctx  # a new context each time
    assert again.queue.properties & cl.command_queue_properties.PROFILING_ENABLE
    assert clpfpso.open_device(dev) is dev
    # the type spec gives a device of that type
    assert clpfpso.open_device(dev.type).type == dev.type


def test_open_device_env_var(monkeypatch, dev):
    monkeypatch.setenv("CLPFPSO_DEVICE", dev.info.spec)
    assert clpfpso.open_device().info == dev.info


def test_unknown_device_is_a_clear_error():
    with pytest.raises(D.DeviceError, match="no OpenCL device matches 'no-such-vendor-xyz'"):
        clpfpso.open_device("no-such-vendor-xyz")
    with pytest.raises(D.DeviceError, match="matches '97:3'"):
        clpfpso.open_device("97:3")


def test_broken_candidates_are_skipped_with_a_warning(monkeypatch, dev):
    monkeypatch.delenv("CLPFPSO_DEVICE", raising=False)
    real = D._works
    infos = D.list_devices()
    if len(infos) < 2:
        # one device only: the broken one must give the how-to-get-a-device message
        monkeypatch.setattr(D, "_works", lambda info: (False, "unknown target CPU 'generic'"))
        with pytest.warns(RuntimeWarning, match="skipping OpenCL device"):
            with pytest.raises(D.DeviceError, match="pocl-opencl-icd"):
                clpfpso.open_device()
    else:
        # the device open_device() would try first is broken (every time it is asked: _works is cached, so
        # breaking only the first call would let the cached real answer through on the second)
        first = D._candidates("best", infos)[0]
        monkeypatch.setattr(D, "_works", lambda info: (False, "unknown target CPU 'generic'") if info == first
                            else real(info))
        with pytest.warns(RuntimeWarning, match="unknown target CPU"):
            if any(real(i)[0] for i in D._candidates("best", infos)[1:]):
                assert clpfpso.open_device().info != first
            else:  # the other devices do not work either
                with pytest.raises(D.DeviceError, match="pocl-opencl-icd"):
                    clpfpso.open_device()


def test_device_set_has_one_context_per_device(dev):
    ds = clpfpso.open_devices([dev.info.spec, dev.info.spec])
    assert len(ds) == 2 and ds[0].ctx is not ds[1].ctx
    # the same kernel runs independently in both contexts
    for i, d in enumerate(ds):
        ok, msg = d.self_test(1000 + i)
        assert ok, msg
    with pytest.raises(D.DeviceError):
        D.DeviceSet([])


def test_program_cache_keyed_by_files_and_defines(dev):
    p1 = dev.program("philox.cl")
    assert dev.program(["philox.cl"]) is p1
    assert dev.program("philox.cl", {"CLPFPSO_UNUSED_TEST_MACRO": 3}) is not p1


def test_source_overrides_change_only_their_own_device(dev):
    """bench/fused.py --source: a second context of the same device builds a kernel file from another text."""
    alt = D.open_device(dev.info.spec)
    alt.source_overrides["philox.cl"] = D.load_source("philox.cl") + (
        "\n__kernel void override_marker(__global int *o) { o[0] = 1234; }\n")
    names = lambda d: {k.function_name for k in d.program("philox.cl").all_kernels()}
    assert "override_marker" in names(alt)
    assert "override_marker" not in names(dev)
    o = alt.empty(4)
    k = alt.kernel("philox.cl", "override_marker")
    k.set_args(o)
    cl.enqueue_nd_range_kernel(alt.queue, k, (1,), None)
    assert alt.from_device(o, 1, np.int32)[0] == 1234


def test_build_error_names_file_options_device_and_log(dev, monkeypatch):
    monkeypatch.setattr(D, "load_source", lambda name: "__kernel void f(__global float *a) { a[0] = undefined_x; }")
    with pytest.raises(D.BuildError) as ei:
        dev.program("broken.cl", {"FOO": 2})
    msg = str(ei.value)
    assert "broken.cl" in msg and "-DFOO=2" in msg and dev.name in msg and "undefined_x" in msg


def test_define_options():
    assert D._define_options({"A": 1, "B": 2.5, "C": None}) == ("-DA=1", "-DB=2.5f", "-DC")
    with pytest.raises(ValueError):
        D._define_options({"bad name": 1})


def test_every_kernel_file_builds_from_the_installed_package(dev):
    files = D.kernel_files()
    for must in ("philox.cl", "scan.cl", "search.cl"):
        assert must in files
    for f in files:
        dev.program(f)  # each file builds on its own with its #ifndef defaults


def test_buffers_round_trip(dev):
    a = np.arange(17, dtype=np.float32)
    assert np.array_equal(dev.from_device(dev.to_device(a), a.shape, a.dtype), a)


def test_cli_devices(capsys):
    from clpfpso.cli import main
    assert main(["devices"]) == 0
    out = capsys.readouterr().out
    assert "self-test: PASS" in out and "compute_units=" in out and "local_mem=" in out


def test_requirements_are_prepended_once_in_order():
    assert D.with_requirements(["trackers.cl"]) == ["philox.cl", "reduce.cl", "batch.cl", "trackers.cl"]
    got = D.with_requirements(["philox.cl", "fitness_project.cl", "trackers.cl"])
    assert got == ["philox.cl", "kinematics.cl", "project.cl", "fitness_project.cl", "reduce.cl", "batch.cl",
                   "trackers.cl"]


_OPENCL_BUILTIN_MACROS = {"INFINITY", "NAN", "FLT_MIN", "FLT_MAX", "FLT_EPSILON", "CLK_LOCAL_MEM_FENCE",
                          "CLK_GLOBAL_MEM_FENCE", "FP_CONTRACT", "OFF", "ON", "OPENCL", "M_PI_F", "MAXFLOAT"}


def test_every_macro_a_kernel_file_uses_is_defined_in_it():
    """Each .cl file (with its declared prerequisites) builds with no -D at all: every macro it uses is
    #define'd in it, so each -D the host passes overrides an '#ifndef' default (checked by a build without
    defines in test_every_kernel_file_builds_from_the_installed_package, and here for macros only read by
    '#if', which a build would not catch)."""
    import re
    for f in D.kernel_files():
        src = "\n".join(D.load_source(x) for x in D.with_requirements([f]))
        code = re.sub(r"//[^\n]*", " ", re.sub(r"/\*.*?\*/", " ", src, flags=re.S))
        defined = set(re.findall(r"#\s*define\s+(\w+)", code))
        used = set(re.findall(r"\b([A-Z][A-Z0-9_]+)\b", code))
        missing = sorted(used - defined - _OPENCL_BUILTIN_MACROS)
        assert not missing, f"{f}: macros used but never defined: {missing}"
        # a macro the host may pass with -D must be defaulted under #ifndef, not #define'd unconditionally
        for m in re.findall(r"#\s*if\s+(\w+)", code):
            if m in defined and not m.startswith("CLPFPSO_"):
                assert re.search(rf"#ifndef\s+{m}\s*\n\s*#define\s+{m}\b", code), f"{f}: {m} has no #ifndef default"

"""OpenCL devices: one context and one in-order profiling queue per device, plus a program cache.

Contract
--------
* :func:`list_devices` enumerates every (platform, device) pair pyopencl sees, without building anything.
* :func:`open_device` picks one device from a *spec* and returns a :class:`Device`.  A candidate device is only
  accepted after a tiny kernel builds *and* runs on it (some PoCL builds list a CPU whose LLVM cannot compile
  for it); broken candidates are skipped with a one-line warning.
* :class:`Device` owns exactly one context and one queue.  Programs are cached per device, keyed by
  (source files, -D defines), so every caller that asks for the same build gets the same ``cl.Program``.
* :class:`DeviceSet` holds several :class:`Device` objects, one context each (never one shared context), so
  work can be split across devices.  Opening the same physical device twice gives two independent contexts,
  which is how the multi-device code paths are tested on one PoCL CPU.

Kernel sources live in ``clpfpso/cl`` as package data and are read with :mod:`importlib.resources`, so an
installed wheel works.  A program is the concatenation of the requested files in order; each file has an
include guard, so the same helper file may be listed by several programs.
"""
from __future__ import annotations

import os
import re
import threading
import warnings
from dataclasses import dataclass
from importlib import resources
from typing import Iterable, Mapping, Sequence

import numpy as np
import pyopencl as cl

from . import layout
from .errors import ClpfpsoError

__all__ = [
    "DeviceInfo", "Device", "DeviceSet", "DeviceError", "BuildError",
    "list_devices", "open_device", "open_devices", "load_source", "device_fault", "device_faults",
]

HOW_TO_GET_A_DEVICE = (
    "No working OpenCL device was found. To get a CPU device install your distribution's PoCL "
    "(Debian/Ubuntu: 'sudo apt-get install pocl-opencl-icd'), or conda-forge's 'pocl', or install a GPU "
    "driver with OpenCL support (NVIDIA, AMD ROCm, Intel compute-runtime). 'clpfpso devices' lists what "
    "pyopencl sees and whether each device builds kernels."
)


class DeviceError(ClpfpsoError, RuntimeError):
    """No device matches, or a device cannot be used."""


class BuildError(ClpfpsoError, RuntimeError):
    """An OpenCL program failed to build; the message names files, options, device and the build log."""

    def __init__(self, files: Sequence[str], options: Sequence[str], device: str, log: str):
        self.files, self.options, self.device, self.log = list(files), list(options), device, log
        super().__init__(
            f"OpenCL build failed for {', '.join(files)} on device '{device}' with options "
            f"{' '.join(options) or '(none)'}:\n{log.strip()}"
        )


@dataclass(frozen=True)
class DeviceInfo:
    """What pyopencl reports about one device, before any context is made."""

    platform_index: int
    device_index: int
    platform_name: str
    platform_version: str
    name: str
    vendor: str
    driver_version: str
    type: str  # "gpu", "cpu", "accelerator" or "other"
    compute_units: int
    max_work_group_size: int
    local_mem_size: int
    global_mem_size: int

    @property
    def spec(self) -> str:
        return f"{self.platform_index}:{self.device_index}"

    @property
    def is_pocl(self) -> bool:
        return "portable computing language" in self.platform_name.lower() or "pocl" in self.platform_version.lower()

    def describe(self) -> str:
        return (f"[{self.spec}] {self.name} ({self.platform_name}, {self.type}, {self.compute_units} CUs, "
                f"max WG {self.max_work_group_size}, local mem {self.local_mem_size // 1024} KiB)")


def _type_name(t: int) -> str:
    if t & cl.device_type.GPU:
        return "gpu"
    if t & cl.device_type.CPU:
        return "cpu"
    if t & cl.device_type.ACCELERATOR:
        return "accelerator"
    return "other"


def _platforms() -> list:
    try:
        return cl.get_platforms()
    except cl.Error:  # e.g. PLATFORM_NOT_FOUND_KHR from the ICD loader when no vendor is installed
        return []


def list_devices() -> list[DeviceInfo]:
    """Every device pyopencl can see, in (platform, device) index order. Builds nothing."""
    out: list[DeviceInfo] = []
    for pi, p in enumerate(_platforms()):
        try:
            devs = p.get_devices()
        except cl.Error:
            continue
        for di, d in enumerate(devs):
            out.append(DeviceInfo(
                platform_index=pi, device_index=di, platform_name=p.name.strip(),
                platform_version=p.version.strip(), name=d.name.strip(), vendor=d.vendor.strip(),
                driver_version=d.driver_version.strip(), type=_type_name(d.type),
                compute_units=int(d.max_compute_units), max_work_group_size=int(d.max_work_group_size),
                local_mem_size=int(d.local_mem_size), global_mem_size=int(d.global_mem_size),
            ))
    return out


def _cl_device(info: DeviceInfo):
    return _platforms()[info.platform_index].get_devices()[info.device_index]


def load_source(name: str) -> str:
    """Text of kernel file ``name`` (e.g. ``"philox.cl"``) from the installed package."""
    try:
        return resources.files("clpfpso.cl").joinpath(name).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"kernel source clpfpso/cl/{name} is not in the installed package") from None


_REQUIRES = re.compile(r"^//\s*clpfpso-requires:(.*)$", re.M)


def requirements(name: str) -> list[str]:
    """Files that ``name`` declares it needs before it (a ``// clpfpso-requires: a.cl b.cl`` line)."""
    return [r for m in _REQUIRES.finditer(load_source(name)) for r in m.group(1).split()]


def with_requirements(files: Sequence[str]) -> list[str]:
    """``files`` with every declared requirement placed before its first user, each file once, in order."""
    out: list[str] = []

    def add(f: str, stack: tuple) -> None:
        if f in out:
            return
        if f in stack:
            raise ValueError(f"kernel files require each other in a cycle: {' -> '.join(stack + (f,))}")
        for r in requirements(f):
            add(r, stack + (f,))
        out.append(f)

    for f in files:
        add(f, ())
    return out


def kernel_files() -> list[str]:
    """Names of every .cl file shipped with the package."""
    return sorted(p.name for p in resources.files("clpfpso.cl").iterdir() if p.name.endswith(".cl"))


def _define_options(defines: Mapping[str, object] | None) -> tuple[str, ...]:
    opts = []
    for k, v in sorted((defines or {}).items()):
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", k):
            raise ValueError(f"bad -D macro name {k!r}")
        if v is None or v is True:
            opts.append(f"-D{k}")
        elif isinstance(v, float):
            opts.append(f"-D{k}={v!r}f")
        else:
            opts.append(f"-D{k}={v}")
    return tuple(opts)


_SELF_TEST_SRC = """
__kernel void clpfpso_self_test(__global float *a, __global const float *b, const uint n) {
    uint i = get_global_id(0);
    if (i < n) a[i] = fma(a[i], b[i], (float)i);
}
"""


class Device:
    """One OpenCL device with its own context, in-order profiling queue and program cache."""

    def __init__(self, info: DeviceInfo):
        self.info = info
        self.cl_device = _cl_device(info)
        self.ctx = cl.Context([self.cl_device])
        self.queue = cl.CommandQueue(self.ctx, properties=cl.command_queue_properties.PROFILING_ENABLE)
        self._programs: dict[tuple, cl.Program] = {}
        self._lock = threading.Lock()
        # kernel file name -> source text used instead of the package's (bench/: a rewrite timed against the
        # landed code in one run, on a Device of its own); empty for every other use
        self.source_overrides: dict[str, str] = {}

    # ----- description -------------------------------------------------------------------------------------
    name = property(lambda self: self.info.name)
    platform_name = property(lambda self: self.info.platform_name)
    type = property(lambda self: self.info.type)
    is_cpu = property(lambda self: self.info.type == "cpu")
    is_gpu = property(lambda self: self.info.type == "gpu")
    compute_units = property(lambda self: self.info.compute_units)
    max_work_group_size = property(lambda self: self.info.max_work_group_size)
    local_mem_size = property(lambda self: self.info.local_mem_size)

    def __repr__(self) -> str:
        return f"<clpfpso.Device {self.info.describe()}>"

    def describe(self) -> dict:
        i = self.info
        return {"name": i.name, "platform": i.platform_name, "platform_version": i.platform_version,
                "vendor": i.vendor, "driver": i.driver_version, "type": i.type, "spec": i.spec,
                "compute_units": i.compute_units, "max_work_group_size": i.max_work_group_size,
                "local_mem_size": i.local_mem_size}

    # ----- programs ----------------------------------------------------------------------------------------
    def program(self, files: str | Sequence[str], defines: Mapping[str, object] | None = None,
                extra_options: Sequence[str] = ()) -> cl.Program:
        """Built program from the concatenation of ``files`` (each preceded by the files it declares with
        ``// clpfpso-requires:``) with ``-D`` ``defines``; cached."""
        files = (files,) if isinstance(files, str) else tuple(files)
        # clpfpso.layout's constants go to every build; each .cl checks them against what it is written for
        options = _define_options({**layout.DEFINES, **(defines or {})}) + tuple(extra_options)
        key = (files, options)
        with self._lock:
            prg = self._programs.get(key)
            if prg is not None:
                return prg
            src = "\n".join(f"// ---- {f} ----\n#line 1\n" + (self.source_overrides.get(f) or load_source(f))
                            for f in with_requirements(files))
            prg = self._build(src, files, options)
            self._programs[key] = prg
            return prg

    def build_source(self, src: str, name: str = "<inline>", options: Sequence[str] = ()) -> cl.Program:
        """Build an inline source (self-tests); not cached."""
        return self._build(src, (name,), tuple(options))

    def _build(self, src: str, files: Sequence[str], options: Sequence[str]) -> cl.Program:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # pyopencl warns on non-empty build logs
                return cl.Program(self.ctx, src).build(options=list(options))
        except Exception as e:  # pyopencl raises its own RuntimeError/LogicError subclasses of cl.Error
            if not isinstance(e, (cl.Error, RuntimeError)):
                raise
            log = str(e)
            raise BuildError(files, options, self.info.describe(), log) from None

    def kernel(self, files: str | Sequence[str], name: str, defines: Mapping[str, object] | None = None) -> cl.Kernel:
        """A fresh ``cl.Kernel`` object (own argument state) from a cached program."""
        return cl.Kernel(self.program(files, defines), name)

    # ----- buffers -----------------------------------------------------------------------------------------
    def to_device(self, arr: np.ndarray, read_only: bool = False) -> cl.Buffer:
        arr = np.ascontiguousarray(arr)
        mf = cl.mem_flags
        flags = (mf.READ_ONLY if read_only else mf.READ_WRITE) | mf.COPY_HOST_PTR
        if arr.nbytes == 0:
            return cl.Buffer(self.ctx, mf.READ_WRITE, 4)
        return cl.Buffer(self.ctx, flags, hostbuf=arr)

    def empty(self, nbytes: int) -> cl.Buffer:
        return cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, max(int(nbytes), 4))

    def from_device(self, buf: cl.Buffer, shape, dtype, wait_for=None) -> np.ndarray:
        out = np.empty(shape, dtype=dtype)
        if out.nbytes:
            cl.enqueue_copy(self.queue, out, buf, wait_for=wait_for)
        return out

    def write(self, buf: cl.Buffer, arr: np.ndarray, is_blocking: bool = True):
        return cl.enqueue_copy(self.queue, buf, np.ascontiguousarray(arr), is_blocking=is_blocking)

    def finish(self) -> None:
        self.queue.finish()

    # ----- checks ------------------------------------------------------------------------------------------
    def self_test(self, n: int = 1 << 16) -> tuple[bool, str]:
        """Build and run a small kernel; compare with numpy. Returns (passed, message)."""
        try:
            prg = self.build_source(_SELF_TEST_SRC, "self-test")
            rng = np.random.default_rng(1)
            a = rng.random(n, dtype=np.float32)
            b = rng.random(n, dtype=np.float32)
            da, db = self.to_device(a), self.to_device(b, read_only=True)
            k = cl.Kernel(prg, "clpfpso_self_test")
            k.set_args(da, db, np.uint32(n))
            cl.enqueue_nd_range_kernel(self.queue, k, (n,), None)
            got = self.from_device(da, n, np.float32)
            want = a.astype(np.float64) * b + np.arange(n)
            if not np.allclose(got, want, rtol=1e-5, atol=1e-3):
                return False, "self-test kernel gave wrong results"
            return True, "ok"
        except Exception as e:  # any failure means the device is unusable
            first = str(e).strip().splitlines()
            return False, (first[0] if first else type(e).__name__)[:300]


class DeviceSet:
    """Several devices, one context each, for work split across devices (e.g. cameras per device)."""

    def __init__(self, devices: Iterable[Device]):
        self.devices = list(devices)
        if not self.devices:
            raise DeviceError("a DeviceSet needs at least one device")

    def __len__(self) -> int:
        return len(self.devices)

    def __iter__(self):
        return iter(self.devices)

    def __getitem__(self, i) -> Device:
        return self.devices[i]

    def __repr__(self) -> str:
        return f"<clpfpso.DeviceSet {[d.name for d in self.devices]}>"

    def finish(self) -> None:
        for d in self.devices:
            d.finish()


_working: dict[str, tuple[bool, str]] = {}


def _works(info: DeviceInfo) -> tuple[bool, str]:
    key = f"{info.platform_name}|{info.platform_version}|{info.name}|{info.spec}"
    if key not in _working:
        try:
            ok, msg = Device(info).self_test(1024)
        except Exception as e:
            ok, msg = False, str(e).strip().splitlines()[0][:300] if str(e).strip() else type(e).__name__
        _working[key] = (ok, msg)
    return _working[key]


def _candidates(spec: str, infos: list[DeviceInfo]) -> list[DeviceInfo]:
    s = spec.strip().lower()
    m = re.fullmatch(r"(\d+)(?::(\d+))?", s)
    if m:
        pi, di = int(m.group(1)), int(m.group(2) or 0)
        return [i for i in infos if i.platform_index == pi and i.device_index == di]
    if s == "gpu":
        return [i for i in infos if i.type == "gpu"]
    if s == "cpu":
        return [i for i in infos if i.type == "cpu"]
    if s == "pocl":
        return [i for i in infos if i.is_pocl]
    if s in ("any", "best", ""):
        return _default_order(infos)
    return [i for i in infos if s in i.name.lower() or s in i.platform_name.lower() or s in i.vendor.lower()]


def _default_order(infos: list[DeviceInfo]) -> list[DeviceInfo]:
    gpus = [i for i in infos if i.type == "gpu"]
    pocl = [i for i in infos if i.is_pocl and i.type != "gpu"]
    rest = [i for i in infos if i not in gpus and i not in pocl]
    return gpus + pocl + rest


def open_device(spec: str | Device | None = None) -> Device:
    """Open one working device.

    ``spec``: ``None`` (``$CLPFPSO_DEVICE`` if set, else the first GPU, else PoCL, else anything that works),
    ``"cpu"``, ``"pocl"``, ``"gpu"``, a substring of the device/platform/vendor name (``"nvidia"``), or
    ``"P:D"`` platform/device indices as in ``PYOPENCL_CTX``.  A :class:`Device` is returned as it is.
    """
    if isinstance(spec, Device):
        return spec
    if spec is None:
        spec = os.environ.get("CLPFPSO_DEVICE") or "best"
    infos = list_devices()
    if not infos:
        raise DeviceError(HOW_TO_GET_A_DEVICE)
    cands = _candidates(spec, infos)
    if not cands:
        listing = "\n  ".join(i.describe() for i in infos)
        raise DeviceError(f"no OpenCL device matches {spec!r}. Devices seen:\n  {listing}")
    for info in cands:
        ok, msg = _works(info)
        if ok:
            return Device(info)
        warnings.warn(f"clpfpso: skipping OpenCL device {info.describe()}: {msg}", RuntimeWarning, stacklevel=2)
    if spec == "best":
        raise DeviceError(HOW_TO_GET_A_DEVICE)
    raise DeviceError(f"no working OpenCL device matches {spec!r} (all candidates failed a test build). "
                      + HOW_TO_GET_A_DEVICE)


def open_devices(specs: Sequence[str | Device] | str) -> DeviceSet:
    """A :class:`DeviceSet` from several specs (``"gpu,cpu"`` or a list); repeats give separate contexts."""
    if isinstance(specs, str):
        specs = [s for s in specs.split(",") if s.strip()]
    return DeviceSet(open_device(s) for s in specs)


def working_devices() -> list[DeviceInfo]:
    """Devices that pass the build-and-run check (cached per process)."""
    return [i for i in list_devices() if _works(i)[0]]


# ----- device faults during a run --------------------------------------------------------------------------
# OpenCL status codes that mean "this much work does not fit this device" (what to change: fewer particles, a
# smaller working width) rather than a bug: allocation failures, out of resources, sizes the device refuses
_MEMORY_CODES = ("MEM_OBJECT_ALLOCATION_FAILURE", "OUT_OF_RESOURCES", "OUT_OF_HOST_MEMORY", "INVALID_BUFFER_SIZE",
                 "INVALID_WORK_GROUP_SIZE", "INVALID_GLOBAL_WORK_SIZE", "INVALID_WORK_ITEM_SIZE")
SMALLER_RUN_HINT = "try fewer particles (--particles), a smaller working width (--width) or another device (--device)"


def _device_name(dev) -> str:
    if dev is None:
        return "the OpenCL device"
    if isinstance(dev, DeviceSet):
        return " + ".join(_device_name(d) for d in dev)
    info = getattr(dev, "info", None)
    if isinstance(info, DeviceInfo):
        return f"'{info.name}' ({info.platform_name}, {info.spec})"
    return f"'{dev}'"


def _status_name(code) -> str:
    try:
        return cl.status_code.to_string(int(code))
    except Exception:  # noqa: BLE001  (an unknown code)
        return str(code)


def device_fault(exc: BaseException, dev=None, particles: int | None = None, width: int | None = None):
    """A one-line :class:`DeviceError` for an OpenCL failure ``exc`` on ``dev`` (a build failure, out of
    resources or memory, any other pyopencl error) naming the device, what failed and what to change; None when
    ``exc`` is not a device fault (the caller re-raises it).  ``particles`` / ``width``: the run's, quoted."""
    run = ", ".join(x for x in (f"{particles} particles" if particles else "",
                                f"working width {width}" if width else "") if x)
    run = f" with {run}" if run else ""
    where = _device_name(dev)
    if isinstance(exc, BuildError):
        if not isinstance(dev, (Device, DeviceSet)):  # a spec or None: the error knows the device it built for
            where = f"device {exc.device}"
        first = next((ln.strip() for ln in exc.log.splitlines() if "error" in ln.lower()),
                     exc.log.strip().splitlines()[0] if exc.log.strip() else "no build log")
        return DeviceError(f"OpenCL kernels ({', '.join(exc.files)}) failed to build on {where}: {first[:200]}; "
                           "try another device (--device; 'clpfpso devices' tests each) or a newer OpenCL driver")
    if isinstance(exc, cl.Error):
        code = getattr(exc, "code", None)
        name = _status_name(code) if code is not None else type(exc).__name__
        routine = getattr(exc, "routine", None) or "an OpenCL call"
        if isinstance(exc, cl.MemoryError) or name in _MEMORY_CODES:
            return DeviceError(f"{where} ran out of memory or resources{run} ({routine}: {name}); "
                               + SMALLER_RUN_HINT)
        return DeviceError(f"OpenCL error on {where}{run} ({routine}: {name}); " + SMALLER_RUN_HINT
                           + "; if it persists, report it with 'clpfpso devices' output")
    if isinstance(exc, MemoryError):
        return DeviceError(f"the host ran out of memory{run} on {where}; " + SMALLER_RUN_HINT)
    return None


class device_faults:
    """``with device_faults(dev, particles=..., width=...):`` re-raises an OpenCL failure inside as the one-line
    DeviceError of :func:`device_fault` (chained to the original); other exceptions pass unchanged."""

    def __init__(self, dev=None, particles: int | None = None, width: int | None = None):
        self.dev, self.particles, self.width = dev, particles, width

    def __enter__(self):
        return self

    def __exit__(self, et, exc, tb):
        if exc is None or isinstance(exc, DeviceError):
            return False
        fault = device_fault(exc, self.dev, self.particles, self.width)
        if fault is None:
            return False
        raise fault from exc

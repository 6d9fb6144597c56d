"""One launch layer for every kernel of the package (CONTRIBUTING.md, "Device conventions").

:class:`Launch` is one kernel with its global/local sizes and its arguments, set once:

* arguments by position or by name (``names=``), scalars as numpy scalars whose dtype is declared by the value
  given at construction (``np.uint32(0)``); :meth:`Launch.set` converts later values to that dtype and calls
  ``set_arg`` only when the value changed;
* buffers are referenced by the launch (pyopencl's ``set_args`` does not keep them alive), and
  :meth:`Launch.rebind` re-sets a buffer argument only when it is another buffer;
* calling the launch only enqueues it; ``last_event`` is its last profiling event, ``label`` its name in
  launch records.

:func:`record` counts launches (and the copies queued through :func:`copy`) while it is active, so a test can
count what one tracker frame enqueues::

    with record() as rec:
        trk.track_frame()
    rec.counts  # Counter {label: launches}
"""
from __future__ import annotations

from collections import Counter
from contextlib import contextmanager
from typing import Sequence

import numpy as np
import pyopencl as cl

__all__ = ["Launch", "LaunchRecord", "record", "copy", "cover", "batched", "elementwise_local"]

_RECORDS: list = []  # active LaunchRecord objects (record())


class LaunchRecord:
    """Launch labels seen while active: ``counts`` (Counter), ``labels`` (in order), ``total``."""

    def __init__(self):
        self.labels: list[str] = []

    def add(self, label: str) -> None:
        self.labels.append(label)

    @property
    def counts(self) -> Counter:
        return Counter(self.labels)

    @property
    def kernels(self) -> int:
        """Kernel launches (copies excluded)."""
        return sum(1 for lb in self.labels if not lb.startswith("copy:"))

    @property
    def copies(self) -> int:
        return sum(1 for lb in self.labels if lb.startswith("copy:"))

    @property
    def total(self) -> int:
        return len(self.labels)


@contextmanager
def record():
    """Record every :class:`Launch` call and :func:`copy` of this process while the block runs."""
    rec = LaunchRecord()
    _RECORDS.append(rec)
    try:
        yield rec
    finally:
        _RECORDS.remove(rec)


def _note(label: str) -> None:
    for rec in _RECORDS:
        rec.add(label)


def cover(n: int, local: int) -> int:
    """Smallest multiple of ``local`` that is >= ``n`` (at least ``local``)."""
    local = int(local)
    return max(1, -(-int(n) // local)) * local


def batched(gsize: int, lsize, batch: int):
    """(global, local) sizes of a launch over ``gsize`` items for ``batch`` sequences (clpfpso/cl/batch.cl):
    ``(gsize, batch)``, ``(lsize, 1)``; unchanged for one sequence."""
    if batch == 1:
        return gsize, lsize
    return (gsize, int(batch)), (None if lsize is None else (lsize, 1))


def elementwise_local(dev, kernel: cl.Kernel | None = None, cap: int = 64) -> int:
    """Work-group size of a one-item-per-element kernel: ``cap`` (64) or less where the device or the kernel
    allows fewer, so a prime n does not leave the implementation to pick groups of 1."""
    wg = min(int(cap), int(dev.max_work_group_size))
    if kernel is not None:
        lim = int(kernel.get_work_group_info(cl.kernel_work_group_info.WORK_GROUP_SIZE, dev.cl_device))
        wg = min(wg, 1 << (max(1, lim).bit_length() - 1))
    return max(1, wg)


def copy(dev, dst, src, nbytes: int | None = None, label: str = "copy", wait_for=None, **kw):
    """``cl.enqueue_copy`` on ``dev.queue`` that launch records count (label ``copy:<label>``)."""
    _note("copy:" + label)
    if nbytes is not None:
        kw["byte_count"] = int(nbytes)
    return cl.enqueue_copy(dev.queue, dst, src, wait_for=wait_for, **kw)


class Launch:
    """``Launch(dev, program_or_kernel, name, gsize, lsize, *args, names=None, label=None)``.

    ``program_or_kernel``: a built ``cl.Program`` (a fresh kernel ``name`` is made from it) or a ``cl.Kernel``
    (used as is; ``name`` is then only the label).  ``gsize`` / ``lsize``: int or tuple (``lsize`` None lets
    the implementation choose).  ``args``: the kernel's arguments in order; ``None`` for a buffer bound later
    (:meth:`rebind`).  ``names``: optional argument names, one per argument, for :meth:`set` / :meth:`rebind`.
    """

    __slots__ = ("dev", "queue", "kernel", "name", "label", "gsize", "lsize", "args", "_index", "last_event")

    def __init__(self, dev, program_or_kernel, name: str, gsize, lsize, *args, names: Sequence[str] | None = None,
                 label: str | None = None):
        self.dev, self.queue = dev, dev.queue
        if isinstance(program_or_kernel, cl.Kernel):
            self.kernel = program_or_kernel
        else:
            self.kernel = cl.Kernel(program_or_kernel, name)
        self.name = name
        self.label = label or name
        self.gsize = self._size(gsize)
        self.lsize = None if lsize is None else self._size(lsize)
        if names is not None and len(names) != len(args):
            raise ValueError(f"{name}: {len(names)} argument names for {len(args)} arguments")
        self._index = {nm: i for i, nm in enumerate(names or ())}
        self.args = list(args)
        for i, a in enumerate(self.args):
            if a is not None:
                self.kernel.set_arg(i, a)
        self.last_event = None

    @staticmethod
    def _size(s) -> tuple:
        return tuple(int(v) for v in s) if isinstance(s, (tuple, list)) else (int(s),)

    def _pos(self, key) -> int:
        if isinstance(key, str):
            try:
                return self._index[key]
            except KeyError:
                raise KeyError(f"{self.name} has no argument {key!r}; it has {', '.join(self._index)}") from None
        return int(key)

    def set(self, key, value) -> None:
        """Set argument ``key`` (position or name): scalars are converted to the dtype the argument was
        declared with; ``set_arg`` runs only when the value (or, for buffers, the object) changed."""
        i = self._pos(key)
        old = self.args[i]
        if isinstance(old, np.generic):
            value = old.dtype.type(value)
            if value == old and value.tobytes() == old.tobytes():
                return
        elif old is value:
            return
        self.args[i] = value
        self.kernel.set_arg(i, value)

    def rebind(self, key, buf) -> None:
        """Point buffer argument ``key`` at ``buf`` (only a changed buffer is re-set; the launch keeps it)."""
        i = self._pos(key)
        if self.args[i] is not buf:
            self.args[i] = buf
            self.kernel.set_arg(i, buf)

    def arg(self, key):
        """The value or buffer argument ``key`` holds."""
        return self.args[self._pos(key)]

    def __call__(self, wait_for=None, gsize=None):
        """Enqueue on ``dev.queue`` (``gsize`` overrides the global size for this call); returns the event."""
        g = self.gsize if gsize is None else self._size(gsize)
        if _RECORDS:
            _note(self.label)
        self.last_event = cl.enqueue_nd_range_kernel(self.queue, self.kernel, g, self.lsize, wait_for=wait_for)
        return self.last_event

"""Checks of command-line values shared by the commands, run before any expensive work (background model,
device, kernel builds): a bad value is an :class:`~clpfpso.errors.InputError` whose one-line message names the
option and the allowed range; the CLI prints it and exits 2.

This is not a command (cli.py's ``COMMANDS`` does not list it).
"""
from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from clpfpso.errors import InputError

# Allowed ranges of the tracking options. particles: the fitness keeps ~100 floats per particle and camera on
# the device, so 10^5 particles x 4 cameras is already 160 MB; iterations and layers: the RNG counter keeps
# 64 slots per frame (trackers.base.ITER_STRIDE); width: below 32 pixels a limb is under a pixel wide and
# the fitness cannot tell poses apart.
MAX_PARTICLES = 100_000
MAX_ITERATIONS = 63
MAX_LAYERS = 63
MIN_WIDTH = 32


def check_int(option: str, value, lo: int, hi: int | None = None) -> None:
    """``value`` (None = not given, fine) must be an integer in ``lo..hi``; else an error naming ``option``."""
    if value is None:
        return
    if not lo <= value <= (hi if hi is not None else value):
        allowed = f"{lo}..{hi}" if hi is not None else f">= {lo}"
        raise InputError(f"{option} must be {allowed}, got {value}")


def check_positive(option: str, value) -> None:
    """``value`` (None = not given) must be a finite number > 0."""
    if value is not None and not (np.isfinite(value) and value > 0):
        raise InputError(f"{option} must be a number > 0, got {value}")


def check_out_dir(path, option: str = "--out") -> Path:
    """Make sure ``path`` is (or can be made) a folder we can write into: create it, write and delete a test
    file. A file in its place, a file above it or a folder we may not write gives one line naming it."""
    p = Path(path)
    for q in [p, *p.parents]:
        if q.exists() and not q.is_dir():
            where = "is a file, not a folder" if q == p else f"cannot be a folder: {q} is a file"
            raise InputError(f"{option} {where}", path=p)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{option}: cannot create the folder: {e.strerror or e}", path=p) from None
    try:
        _test_write(p)
    except OSError as e:
        raise InputError(f"{option}: cannot write into the folder: {e.strerror or e}", path=p) from None
    return p


def _test_write(folder: Path) -> None:
    fd, name = tempfile.mkstemp(prefix=".clpfpso-write-test-", dir=folder)
    try:
        os.write(fd, b"clpfpso")
    finally:
        os.close(fd)
        os.unlink(name)


ALLOW_OUTSIDE_HELP = ("read files that sequence.json's paths lead to outside the sequence folder (absolute paths, "
                      "'..', symlinks); refused by default, as a folder from elsewhere could point at any file")


def add_allow_outside(p) -> None:
    """The ``--allow-outside`` flag of every command that loads a sequence folder (clpfpso.sequence)."""
    p.add_argument("--allow-outside", action="store_true", help=ALLOW_OUTSIDE_HELP)


FRAMES_HELP = ("A:B half-open range of frame numbers, e.g. 10:50 (frames 10..49), 10: (from 10 to the end) or "
               ":50 (the first 50); a single number is an error (write N: or :N), and so is a range that "
               "reaches past the sequence's last frame (default: all frames)")


def parse_frames(text, n_frames: int | None = None):
    """``--frames`` text -> ``(start, stop)`` (stop None = to the end) or None for all frames; with
    ``n_frames`` the range must lie inside the sequence (see :data:`FRAMES_HELP`)."""
    if text is None or not str(text).strip():
        return None
    text = str(text).strip()
    a, sep, b = text.partition(":")
    if not sep:
        try:
            n = int(text)
        except ValueError:
            n = None
        if n is not None:
            raise InputError(f"--frames {text} is ambiguous: write {n}: (from frame {n} to the end) or :{n} "
                             f"(the first {n} frames)")
        raise InputError(f"--frames must look like A:B, A: or :B, got {text!r}")
    try:
        start, stop = (int(a) if a.strip() else 0), (int(b) if b.strip() else None)
    except ValueError:
        raise InputError(f"--frames must look like A:B, A: or :B with whole numbers, got {text!r}") from None
    if start < 0 or (stop is not None and stop < 0):
        raise InputError(f"--frames takes frame numbers >= 0, got {text!r}")
    if stop is not None and stop <= start:
        raise InputError(f"--frames {text} is empty (A:B is frames A..B-1)")
    if n_frames is not None:
        if start >= n_frames:
            raise InputError(f"--frames {text} starts after the sequence's last frame ({n_frames} frames: "
                             f"0..{n_frames - 1})")
        if stop is not None and stop > n_frames:
            raise InputError(f"--frames {text} reaches past the sequence's last frame ({n_frames} frames: "
                             f"0..{n_frames - 1}); write {start}: for all frames from {start} on")
    return start, stop


def check_width(width: int | None, cameras, option: str = "--width") -> int:
    """The working width of the widest camera (the others get the same scale: clpfpso.observe.Observer):
    ``width`` (must be in ``MIN_WIDTH..`` that camera's width, no upscaling, and leave the narrowest camera
    at least ``MIN_WIDTH // 2`` wide) or, when None, 480 or the widest camera's width when that is smaller."""
    wide = max(cameras, key=lambda c: c.width)
    narrow = min(cameras, key=lambda c: c.width)
    if width is None:
        return min(480, int(wide.width))
    if not MIN_WIDTH <= width <= wide.width:
        raise InputError(f"{option} must be {MIN_WIDTH}..{wide.width} (at least {MIN_WIDTH} for the fitness to "
                         f"tell poses apart; at most the width of camera '{wide.name}': no upscaling), got {width}")
    if narrow.width * width / wide.width < MIN_WIDTH // 2:
        lo = -(-MIN_WIDTH // 2 * wide.width // narrow.width)
        raise InputError(f"{option} {width} leaves camera '{narrow.name}' {narrow.width * width // wide.width} px "
                         f"wide (the rig's cameras share one scale); use at least {lo}")
    return int(width)


def init_visibility(cameras, joints) -> dict:
    """{camera name: joints of ``joints`` (15, 3) that project inside that camera's image}."""
    out = {}
    for c in cameras:
        uv = c.project(np.asarray(joints, float))
        ok = np.isfinite(uv).all(axis=1)
        ok[ok] = (uv[ok, 0] >= -0.5) & (uv[ok, 0] < c.width - 0.5) & (uv[ok, 1] >= -0.5) & \
            (uv[ok, 1] < c.height - 0.5)
        out[c.name] = int(ok.sum())
    return out


def warn(command: str, message: str) -> None:
    """One warning line on stderr, in the CLI's format."""
    print(f"clpfpso {command}: warning: {message}", file=sys.stderr, flush=True)


def warn_init_visibility(command: str, cameras, joints, frame: int) -> None:
    """A warning for each camera that does not see the whole initial pose (a wrong calibration, units or
    camera order shows up here before minutes of tracking)."""
    seen = init_visibility(cameras, joints)
    n = len(joints)
    blind = [k for k, v in seen.items() if v == 0]
    part = {k: v for k, v in seen.items() if 0 < v < n}
    if blind:
        warn(command, f"camera(s) {', '.join(blind)} do not see the initial pose (frame {frame}): none of its {n} "
                      "joints projects inside the image; check the calibration and the init joints (units: mm)")
    if part:
        warn(command, f"the initial pose (frame {frame}) is partly outside the image of camera(s) "
                      + ", ".join(f"{k} ({v} of {n} joints inside)" for k, v in part.items()))


def warn_flags(command: str, report: dict) -> None:
    """One warning per kind of degenerate frame in ``report["flags_summary"]`` (clpfpso.output), with the
    frame ranges; "lost" alone is left to the report (the tracker's own recovery handles it)."""
    total = report.get("frames_done") or len(report.get("frames", [])) or 0
    for kind, s in (report.get("flags_summary") or {}).items():
        if kind == "lost":
            continue
        cams = f" in camera(s) {', '.join(s['cameras'])}" if s.get("cameras") else ""
        why = f" ({FLAG_CAUSES[kind]})" if kind in FLAG_CAUSES else ""
        warn(command, f"{kind}{cams} on {s['frames']} of {total} frames: {s['ranges']}{why}; see report.json "
                      "'flags' per frame")


FLAG_CAUSES = {"no silhouette": "frames equal to the background, empty masks, or the subject out of view",
               "huge silhouette": "a lighting change, or frames unlike the background",
               "silhouette at border": "the subject is leaving the image",
               "blank image": "a uniform black or white frame",
               "no overlap": "fitness 1: the model overlaps no silhouette in any camera"}

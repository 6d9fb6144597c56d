"""Sequence folders: loading and validating everything up front, and the joint CSV format.

Sequence folder
---------------
A folder holding ``sequence.json``; every path in it is relative to the folder::

    {"fps": 25,
     "calibration": "calibration.json",
     "views": [{"camera": "c1", "video": "c1.mp4"}, {"camera": "c2", "frames": "c2/%06d.png"}, ...],
     "masks": [...],                                  optional
     "background": {"c1": "bg/c1.png", ...},          optional
     "body": "body.json",                             optional
     "init": {"frame": 0, "joints": "init.csv"},      optional
     "ground_truth": "joints.csv",                    optional
     "meta": {...}}                                   optional, free-form (provenance), not read

* ``fps`` (number > 0, optional, default 25): frame rate of the views.
* ``calibration``: a calibration JSON (:mod:`clpfpso.camera`); cameras keep their full resolution.
* ``views``: one entry per camera used, ``"camera"`` naming a camera of the calibration (each at most once) and
  either ``"video"`` (any file OpenCV's ``VideoCapture`` reads) or ``"frames"``, a printf-style pattern with
  one ``%d`` / ``%0Nd`` field (``%%`` is a literal ``%``).  Frame ``i`` of the sequence is file number
  ``first + i``, where ``first`` is the lowest number present (0 for files written by clpfpso); the numbers must
  be contiguous.  Images are read in colour: :meth:`Sequence.frames` gives ``(H, W, 3)`` uint8 BGR
  (a grey file gives three equal channels).
* ``masks`` (optional): ready-made foreground masks instead of background subtraction, the same shape as
  ``views`` (one entry per view camera, matched by name); a pixel is foreground when its grey value > 127, or,
  for a mask image whose values are only 0 and 1 (some tools write those), when it is 1.
* ``background`` (optional): a clean background image per view camera (every view camera listed); without it
  backgrounds are estimated from the frames by the observation code.
* ``body`` (optional): a body.json (:meth:`clpfpso.body.BodyModel.save`); without it the body is sized from the
  initial joints (``BodyModel.from_joints``).
* ``init`` (optional): the initial pose, the 15 joints at ``frame`` read from the joint CSV ``joints`` (rows of
  other frames in that file are ignored).  Without it the initial pose is the first ground-truth frame that has
  all 15 joints.
* ``ground_truth`` (optional): a joint CSV.
* Every path must stay inside the sequence folder once symlinks are resolved (absolute paths, ``..`` and
  links pointing out are refused) unless ``load_sequence(..., allow_outside=True)`` (``--allow-outside``):
  a sequence folder from elsewhere cannot make clpfpso read other files of the machine.
* Limits checked before anything is allocated: images and videos at most ``MAX_SIDE`` (16384) pixels a side
  (a PNG's or JPEG's header is read before decoding it), at most ``MAX_FRAMES`` (10^7) frames per view and
  frame numbers below that in joint CSVs.
* Unknown keys are ignored with a warning that names them (a misspelt optional key is then visible, and a
  sequence written by a newer or other tool with extra fields still loads).

Validation (:func:`load_sequence`) happens before any tracking: missing files, cameras not in the calibration,
frame counts that differ between views (or masks), image sizes that disagree with the calibration, unreadable
or malformed joint files, an init frame outside the sequence.  Every problem raises :class:`SequenceError`
(an :class:`~clpfpso.errors.InputError`) naming the file and the field or line.  Only the first image of each
frame pattern (and each video's header) is read up front; a later image that is unreadable or has another size
raises :class:`SequenceError` when it is read.

Decoding ahead
--------------
:class:`FrameSource` reads frames ``start..stop-1`` with one thread per view (and per mask view), each a
bounded queue of ``depth`` frames, for the pipelined frame loop of :func:`clpfpso.trackers.run.track`; it
gives the images of :meth:`Sequence.frames`.  Videos decode with PyAV when it is installed (``pip install av``;
faster here, :func:`default_decoder`), else OpenCV's VideoCapture (``decoder="opencv"``, what
:meth:`Sequence.frames` uses; the two gave the same pixels on the synthetic videos).  PyAV does not apply a
video's rotation metadata (OpenCV does): such a video is refused with a hint to use the opencv decoder.  A decoder's failure is raised by
:meth:`FrameSource.get` in the caller's thread as a :class:`SequenceError` naming the file and the frame.

Joint CSV
---------
Header ``frame,joint,x,y,z`` (exactly these columns, in this order), then one row per (frame, joint):
``frame`` an integer >= 0 (the sequence frame index), ``joint`` one of the 15 names of
:attr:`clpfpso.body.BodyModel.joint_names` (``pelvis, thorax, head, lshoulder, lelbow, lwrist, rshoulder,
relbow, rwrist, lhip, lknee, lankle, rhip, rknee, rankle``), ``x, y, z`` finite numbers in mm, world frame,
z up.  A file may hold any subset of frames and of joints per frame: a missing (frame, joint) is NaN in the
arrays returned, and so is a row whose x, y and z are all ``nan`` (how some mocap exports mark an occluded
marker); any other non-finite value is rejected.  A duplicate (frame, joint)
row, an unknown joint name, a non-numeric or non-finite value, a wrong column count or a missing header is an
error naming the file and line.  Blank lines are ignored.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import queue
import re
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from clpfpso.errors import InputError, read_text

__all__ = ["SequenceError", "Sequence", "View", "load_sequence", "read_joints_csv", "write_joints_csv",
           "FrameSource", "DECODERS", "JOINT_NAMES", "CSV_HEADER", "DEFAULT_FPS", "MAX_SIDE", "MAX_FRAMES", "image_header_size"]

JOINT_NAMES = ("pelvis", "thorax", "head", "lshoulder", "lelbow", "lwrist", "rshoulder", "relbow", "rwrist",
               "lhip", "lknee", "lankle", "rhip", "rknee", "rankle")
CSV_HEADER = ("frame", "joint", "x", "y", "z")
DEFAULT_FPS = 25.0
_KEYS = {"fps", "calibration", "views", "masks", "background", "body", "init", "ground_truth", "meta"}
_JOINT_INDEX = {n: i for i, n in enumerate(JOINT_NAMES)}
MAX_SIDE = 16384         # pixels a side of any image or video read (a bigger one is refused before decoding)
MAX_FRAMES = 10_000_000  # frames per view, and the bound on frame numbers (27 hours at 100 frames/s)
OUTSIDE_HINT = "pass --allow-outside (load_sequence(..., allow_outside=True)) to read files outside the folder"


def _foreground(img: np.ndarray) -> np.ndarray:
    """Foreground of a mask image: > 127 (0/255 masks, tolerant of compression noise), or == 1 for 0/1 masks."""
    g = img if img.ndim == 2 else img.max(axis=2)
    return g > 127 if g.max() > 1 else g > 0


def _warn_unknown(keys, seq_path, where, hint: str = "") -> None:
    import warnings
    at = f" in '{where}'" if where else ""
    warnings.warn(f"{seq_path}: ignoring unknown key(s) {', '.join(map(str, keys))}{at}{hint}", UserWarning,
                  stacklevel=3)


class SequenceError(InputError):
    """A sequence folder or one of its files is missing, malformed or inconsistent."""


# ----- joint CSV -------------------------------------------------------------------------------------------
def read_joints_csv(path) -> tuple[np.ndarray, np.ndarray]:
    """``(frames, joints)``: sorted distinct frame numbers ``(n,)`` int64 and ``(n, 15, 3)`` float64 mm with
    NaN for joints absent in a frame.  Format and errors: module docstring."""
    path = Path(path)
    text = read_text(path, "joint file", SequenceError, encoding="utf-8-sig")
    rows = csv.reader(io.StringIO(text))
    header = None
    data: dict[tuple[int, int], tuple[float, float, float]] = {}
    lineno = 0
    while True:
        try:
            row = next(rows)
        except StopIteration:
            break
        except csv.Error as e:  # e.g. a field over csv's size limit, a stray quote at the end of the file
            raise SequenceError(f"line {rows.line_num}: not CSV: {e}", path=path) from None
        lineno = rows.line_num
        if not row or all(not c.strip() for c in row):
            continue
        cells = [c.strip() for c in row]
        if header is None:
            if tuple(c.lower() for c in cells) != CSV_HEADER:
                raise SequenceError(f"line {lineno}: expected the header '{','.join(CSV_HEADER)}', got "
                                    f"{','.join(cells)[:80]!r}", path=path, field="header")
            header = cells
            continue
        if len(cells) != 5:
            raise SequenceError(f"line {lineno}: expected 5 columns (frame,joint,x,y,z), got {len(cells)}",
                                path=path)
        try:
            frame = int(cells[0])
        except ValueError:
            raise SequenceError(f"line {lineno}: frame must be an integer, got {cells[0][:40]!r}", path=path,
                                field="frame") from None
        if frame < 0:
            raise SequenceError(f"line {lineno}: frame must be >= 0, got {cells[0][:40]}", path=path, field="frame")
        if frame >= MAX_FRAMES:
            raise SequenceError(f"line {lineno}: frame must be < {MAX_FRAMES}, got {cells[0][:40]}", path=path,
                                field="frame")
        j = _JOINT_INDEX.get(cells[1])
        if j is None:
            raise SequenceError(f"line {lineno}: unknown joint {cells[1]!r} (known: {', '.join(JOINT_NAMES)})",
                                path=path, field="joint")
        xyz = []
        if all(c.lower() == "nan" for c in cells[2:]):
            continue  # an occluded / unlabelled marker written as nan,nan,nan: the joint is missing
        for name, c in zip("xyz", cells[2:]):
            try:
                v = float(c)
            except ValueError:
                raise SequenceError(f"line {lineno}: {name} must be a number, got {c!r}", path=path,
                                    field=name) from None
            if not math.isfinite(v):
                raise SequenceError(f"line {lineno}: {name} must be finite, got {c!r} (leave the row out "
                                    "for a missing joint)", path=path, field=name)
            xyz.append(v)
        if (frame, j) in data:
            raise SequenceError(f"line {lineno}: duplicate row for frame {frame}, joint {cells[1]}", path=path)
        data[(frame, j)] = tuple(xyz)
    if header is None:
        raise SequenceError(f"empty joint file (expected the header '{','.join(CSV_HEADER)}')", path=path,
                            field="header")
    frames = np.array(sorted({f for f, _ in data}), dtype=np.int64)
    out = np.full((len(frames), len(JOINT_NAMES), 3), np.nan)
    index = {int(f): i for i, f in enumerate(frames)}
    for (f, j), xyz in data.items():
        out[index[f], j] = xyz
    return frames, out


def write_joints_csv(path, frames, joints) -> Path:
    """Write joints ``(n, 15, 3)`` (mm) for frame numbers ``frames`` ``(n,)`` as a joint CSV.

    Non-finite joints are left out (that is how the format says "missing"); values get 3 decimals (um).
    """
    frames = np.asarray(frames).reshape(-1)
    J = np.asarray(joints, dtype=np.float64)
    if J.ndim == 2:
        J = J[None]
    if J.shape != (len(frames), len(JOINT_NAMES), 3):
        raise InputError(f"joints must have shape ({len(frames)}, {len(JOINT_NAMES)}, 3), got {J.shape}",
                         field="joints")
    if len(set(int(f) for f in frames)) != len(frames) or np.any(frames < 0):
        raise InputError("frame numbers must be distinct and >= 0", field="frames")
    path = Path(path)
    lines = [",".join(CSV_HEADER)]
    for f, Jf in zip(frames, J):
        for name, p in zip(JOINT_NAMES, Jf):
            if np.all(np.isfinite(p)):
                lines.append(f"{int(f)},{name},{p[0]:.3f},{p[1]:.3f},{p[2]:.3f}")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


# ----- image sources ---------------------------------------------------------------------------------------
_PATTERN = re.compile(r"%(0?)(\d*)d")


def _pattern_regex(pattern: str, where: str, path) -> tuple[str, re.Pattern]:
    """Directory part and a regex (one group: the number) of a printf-style frame pattern."""
    dirname, base = os.path.split(pattern)
    if "%" in dirname.replace("%%", ""):
        raise SequenceError("the frame number may appear only in the file name, not in a folder name", path,
                            where)
    fields = _PATTERN.findall(base.replace("%%", ""))
    if len(fields) != 1 or "%" in _PATTERN.sub("", base.replace("%%", "")):
        raise SequenceError(f"a frame pattern needs exactly one %d or %0Nd field, got {pattern!r}", path, where)
    out = ""
    b = base
    i = 0
    while i < len(b):
        if b.startswith("%%", i):
            out += re.escape("%")
            i += 2
            continue
        m = _PATTERN.match(b, i)
        if m:
            width = int(m.group(2)) if m.group(2) else 0
            out += r"(\d{%d,})" % max(width, 1) if m.group(1) else r"(\d+)"
            i = m.end()
            continue
        out += re.escape(b[i])
        i += 1
    return dirname, re.compile(out + r"\Z")


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def image_header_size(file) -> tuple[int, int] | None:
    """``(width, height)`` read from a PNG's IHDR or a JPEG's frame header without decoding the image; None for
    another format or a header that cannot be read (the decoder then says what is wrong)."""
    try:
        with open(file, "rb") as fh:
            head = fh.read(24)
            if head[:8] == _PNG_SIGNATURE and head[12:16] == b"IHDR" and len(head) == 24:
                w, h = struct.unpack(">II", head[16:24])
                return int(w), int(h)
            if head[:2] != b"\xff\xd8":
                return None
            fh.seek(2)
            for _ in range(256):  # markers before the frame header (APPn, DQT, DHT, ...)
                b = fh.read(2)
                if len(b) < 2 or b[0] != 0xFF:
                    return None
                marker = b[1]
                while marker == 0xFF:  # fill bytes
                    nb = fh.read(1)
                    if not nb:
                        return None
                    marker = nb[0]
                if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:
                    continue
                if marker == 0xD9:
                    return None
                seg = fh.read(2)
                if len(seg) < 2:
                    return None
                length = struct.unpack(">H", seg)[0]
                if marker in _JPEG_SOF:
                    d = fh.read(5)
                    if len(d) < 5:
                        return None
                    h, w = struct.unpack(">HH", d[1:5])
                    return int(w), int(h)
                if length < 2:
                    return None
                fh.seek(length - 2, os.SEEK_CUR)
    except OSError:
        return None
    return None


def _check_side(w: int, h: int, what: str, seq_path, where) -> None:
    if w > MAX_SIDE or h > MAX_SIDE:
        raise SequenceError(f"{what} is {w}x{h} pixels, more than {MAX_SIDE} a side (refused before decoding)",
                            seq_path, where)


def read_image(file: Path, flags: int, seq_path, where, what: str = "image"):
    """``cv2.imread`` of ``file`` after checking the size in its header (:data:`MAX_SIDE`); a file that cannot
    be read or is too large is a SequenceError naming ``where``."""
    import cv2
    size = image_header_size(file)
    if size is not None:
        _check_side(*size, f"{what} {str(file)!r}", seq_path, where)
    try:
        img = cv2.imread(str(file), flags)
    except cv2.error:
        img = None
    if img is None:
        raise SequenceError(f"cannot read image {str(file)!r}", seq_path, where)
    _check_side(img.shape[1], img.shape[0], f"{what} {str(file)!r}", seq_path, where)
    return img


def inside_folder(root: Path, rel: str, seq_path, field: str, allow_outside: bool = False,
                  what: str = "path") -> Path:
    """``root / rel``, refused (SequenceError naming ``field``) when it resolves, symlinks followed, outside
    ``root`` and ``allow_outside`` is off."""
    p = root / rel
    try:
        real = Path(os.path.realpath(p))
        base = Path(os.path.realpath(root))
        p.exists()  # ENAMETOOLONG and the like raise here, not later from is_file() / is_dir()
    except (OSError, ValueError) as e:  # an embedded NUL, a name the file system cannot encode, too long
        raise SequenceError(f"{what} {_short(rel, 100)} is not a usable path "
                            f"({getattr(e, 'strerror', None) or e})", seq_path, field) from None
    if not allow_outside and real != base and base not in real.parents:
        raise SequenceError(f"{what} {_short(rel, 100)} resolves to {str(real)!r}, outside the sequence folder "
                            f"{base}; " + OUTSIDE_HINT, seq_path, field)
    return p


class View:
    """One camera's images: a frame pattern or a video file.  Frames are read on demand."""

    def __init__(self, camera: str, kind: str, spec: str, root: Path, where: str, seq_path: Path,
                 grey: bool = False, allow_outside: bool = False):
        self.camera, self.kind, self.spec, self.where, self.grey = camera, kind, spec, where, grey
        self._seq = seq_path
        self._cap = None
        self._cap_next = 0
        if kind == "frames":
            dirname, rx = _pattern_regex(spec, where, seq_path)
            folder = inside_folder(root, dirname or ".", seq_path, where, allow_outside, "folder")
            if not folder.is_dir():
                raise SequenceError(f"folder {dirname!r} of frame pattern {spec!r} not found", seq_path, where)
            numbered = {}
            for name in os.listdir(folder):
                m = rx.match(name)
                if m:
                    if os.path.islink(folder / name):  # a link in the folder may point out of it
                        inside_folder(root, os.path.join(dirname, name), seq_path, where, allow_outside,
                                      "frame file")
                    numbered[int(m.group(1))] = folder / name
                    if len(numbered) > MAX_FRAMES:
                        raise SequenceError(f"frame pattern {spec!r} matches more than {MAX_FRAMES} files",
                                            seq_path, where)
            if not numbered:
                raise SequenceError(f"no files match frame pattern {spec!r} in {folder}", seq_path, where)
            nums = sorted(numbered)
            self.first = nums[0]
            if nums[-1] - nums[0] + 1 != len(nums):  # (not a scan of the range: numbers may be far apart)
                gap = next(a + 1 for a, b in zip(nums, nums[1:]) if b != a + 1)
                raise SequenceError(f"frame pattern {spec!r}: file for number {gap} is missing (frames must be "
                                    f"contiguous from {nums[0]})", seq_path, where)
            self.files = [numbered[n] for n in nums]
            self.n_frames = len(nums)
            img = self._imread(self.files[0])
            self.height, self.width = img.shape[:2]
        else:
            import cv2
            self.file = inside_folder(root, spec, seq_path, where, allow_outside, "video file")
            if not self.file.is_file():
                raise SequenceError(f"video file {spec!r} not found", seq_path, where)
            cap = cv2.VideoCapture(str(self.file))
            if not cap.isOpened():
                raise SequenceError(f"OpenCV cannot open video {spec!r} (codec or container not supported)",
                                    seq_path, where)
            self.width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
            self.height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
            try:
                _check_side(self.width, self.height, f"video {spec!r}", seq_path, where)
                count = cap.get(cv2.CAP_PROP_FRAME_COUNT)
                n = int(count) if math.isfinite(count) else 0
                if n > MAX_FRAMES:
                    raise SequenceError(f"video {spec!r} says it has {n} frames, more than {MAX_FRAMES}", seq_path,
                                        where)
                if n <= 0:  # some containers do not store a count: decode to count (at most MAX_FRAMES)
                    n = 0
                    while n <= MAX_FRAMES and cap.grab():
                        n += 1
                    if n > MAX_FRAMES:
                        raise SequenceError(f"video {spec!r} has more than {MAX_FRAMES} frames", seq_path, where)
            finally:
                cap.release()
            if n <= 0:
                raise SequenceError(f"video {spec!r} has no frames", seq_path, where)
            self.n_frames, self.first = n, 0

    def _imread(self, file: Path) -> np.ndarray:
        import cv2
        return read_image(file, cv2.IMREAD_GRAYSCALE if self.grey else cv2.IMREAD_COLOR, self._seq, self.where)

    def _check(self, img: np.ndarray, i: int) -> np.ndarray:
        if img.shape[:2] != (self.height, self.width):
            raise SequenceError(f"frame {i} is {img.shape[1]}x{img.shape[0]}, the first frame is "
                                f"{self.width}x{self.height}", self._seq, self.where)
        return img

    def read(self, i: int) -> np.ndarray:
        """Frame ``i`` (0-based).  Videos seek only when ``i`` is not the next frame."""
        if not 0 <= i < self.n_frames:
            raise IndexError(f"frame {i} outside 0..{self.n_frames - 1}")
        if self.kind == "frames":
            return self._check(self._imread(self.files[i]), i)
        import cv2
        if self._cap is None:
            self._cap = cv2.VideoCapture(str(self.file))
            self._cap_next = 0
        if i != self._cap_next:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, i)
        ok, img = self._cap.read()
        if not ok or img is None:
            raise SequenceError(f"cannot decode frame {i} of video {self.spec!r}", self._seq, self.where)
        self._cap_next = i + 1
        if self.grey:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        return self._check(img, i)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


# ----- decoding ahead: one thread per view ----------------------------------------------------------------
DECODERS = ("opencv", "pyav")   # video backends of FrameSource (image-folder views always use cv2.imread)


def default_decoder() -> str:
    """The faster video backend that is installed: PyAV when it is (4 threads decoding 4 1920x1080 mp4v videos
    on 2 cores: 12-15 frames/s and 39-47 ms of CPU a frame, against OpenCV's 10-11 frames/s and 46-51 ms; README
    "End to end"), else OpenCV's VideoCapture; either is selectable (``decoder=``, ``--decoder``)."""
    try:
        import av  # noqa: F401
    except ImportError:
        return "opencv"
    return "pyav"


def _pyav():
    try:
        import av
    except ImportError:
        raise InputError("the 'pyav' decoder needs PyAV: pip install av (or clpfpso[video])",
                         field="decoder") from None
    return av


def _view_frames(view: "View", start: int, stop: int, decoder: str):
    """Frames ``start..stop-1`` of ``view`` in order, as the view's :meth:`View.read` gives them, from a reader
    of their own (a new VideoCapture / PyAV container: the view's cached one stays the main thread's)."""
    import cv2
    if view.kind == "frames":
        for i in range(start, stop):
            yield view._check(view._imread(view.files[i]), i)
        return
    if decoder == "pyav":
        av = _pyav()
        try:
            container = av.open(str(view.file))
        except Exception as e:  # noqa: BLE001  (any FFmpeg failure: name the file)
            raise SequenceError(f"PyAV cannot open video {view.spec!r}: {e}", view._seq, view.where) from None
        try:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            i = 0
            for frame in container.decode(stream):
                if i >= stop:
                    break
                if i == 0 and (frame.width, frame.height) == (view.height, view.width) != (view.width, view.height):
                    raise SequenceError(f"PyAV decodes video {view.spec!r} as {frame.width}x{frame.height}, OpenCV "
                                        f"as {view.width}x{view.height} (rotation metadata, which PyAV does not "
                                        "apply): use the opencv decoder (--decoder opencv)", view._seq, view.where)
                if i >= start:  # (frames before start are decoded and dropped: exact indices, no seeking)
                    img = frame.to_ndarray(format="gray" if view.grey else "bgr24")
                    yield view._check(img, i)
                i += 1
            if i < stop:
                raise SequenceError(f"cannot decode frame {i} of video {view.spec!r} (PyAV: the stream ended)",
                                    view._seq, view.where)
        finally:
            container.close()
        return
    cap = cv2.VideoCapture(str(view.file))
    try:
        if not cap.isOpened():
            raise SequenceError(f"OpenCV cannot open video {view.spec!r}", view._seq, view.where)
        if start:
            cap.set(cv2.CAP_PROP_POS_FRAMES, start)
        for i in range(start, stop):
            ok, img = cap.read()
            if not ok or img is None:
                raise SequenceError(f"cannot decode frame {i} of video {view.spec!r}", view._seq, view.where)
            if view.grey:
                img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            yield view._check(img, i)
    finally:
        cap.release()


class _Decoder(threading.Thread):
    """One view's frames ``start..stop-1`` into a bounded queue: ``(i, image, seconds)``, then None; a failure
    is put as ``(i, exception, 0)`` and ends the thread."""

    def __init__(self, view: "View", start: int, stop: int, depth: int, decoder: str, halt: threading.Event,
                 mask: bool, nice: int):
        super().__init__(name=f"clpfpso-decode-{view.camera}{'-mask' if mask else ''}", daemon=True)
        self.view, self.start_, self.stop_, self.decoder, self.halt, self.mask = view, start, stop, decoder, halt, mask
        self.nice = nice
        self.q: queue.Queue = queue.Queue(maxsize=max(1, int(depth)))

    def _put(self, item) -> bool:
        return put_unless_halted(self.q, item, self.halt)

    def run(self) -> None:
        lower_priority(self.nice)
        i = self.start_
        try:
            it = _view_frames(self.view, self.start_, self.stop_, self.decoder)
            while i < self.stop_:
                t0 = time.perf_counter()
                img = next(it)
                if self.mask:
                    img = _foreground(img)
                if not self._put((i, img, time.perf_counter() - t0)):
                    it.close()
                    return
                i += 1
            it.close()
            self._put(None)
        except BaseException as e:  # noqa: BLE001  (handed to the reader, which raises it)
            self._put((i, e, 0.0))


def put_unless_halted(q: queue.Queue, item, halt: threading.Event) -> bool:
    """Put ``item`` into the bounded queue ``q``, waiting while it is full, unless ``halt`` is set first (then
    False): a producer thread never blocks for ever on a consumer that stopped."""
    while not halt.is_set():
        try:
            q.put(item, timeout=0.1)
            return True
        except queue.Full:
            continue
    return False


def get_unless_dead(q: queue.Queue, producer: threading.Thread, dead_error):
    """The next item of ``q``, waiting while it is empty; when the ``producer`` thread has ended and left the
    queue empty, ``dead_error()`` (an exception) is raised: a consumer never blocks for ever on a producer that
    died without a word."""
    while True:
        try:
            return q.get(timeout=0.2)
        except queue.Empty:
            if not producer.is_alive() and q.empty():
                raise dead_error() from None


def lower_priority(nice: int) -> None:
    """Raise the calling thread's nice value by ``nice`` (Linux: a thread's own priority; threads it starts
    inherit it), so that helper threads give way to the OpenCL device's worker threads on a small CPU."""
    if nice and hasattr(os, "setpriority"):
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), int(nice))
        except (OSError, AttributeError):
            pass


class FrameSource:
    """Frames ``start..stop-1`` of a sequence decoded ahead: one thread per view (and per mask view), each
    with a bounded queue of ``depth`` frames.  :meth:`get` returns the frames of the next index in order; a
    decoder's failure is raised there as the :class:`SequenceError` naming the file and frame (any other
    exception as a SequenceError naming them); :meth:`close` stops the threads (also on an interrupt).

    ``decoder``: ``"opencv"`` (VideoCapture) or ``"pyav"`` for video views (image folders: cv2.imread).
    ``nice``: added to each decoder thread's nice value (0: unchanged).  ``threads=False``: the same decoding
    in the caller's thread, frame by frame (the serial frame loop: the same frames, no read-ahead)."""

    def __init__(self, seq: "Sequence", start: int, stop: int, depth: int = 2, decoder: str | None = None,
                 nice: int = 0, threads: bool = True):
        decoder = decoder or default_decoder()
        if decoder not in DECODERS:
            raise InputError(f"must be one of {', '.join(DECODERS)}, got {decoder!r}", field="decoder")
        if decoder == "pyav":
            _pyav()
        if isinstance(depth, bool) or int(depth) != depth or depth < 1:
            raise InputError(f"must be a positive integer, got {depth!r}", field="queue_depth")
        self.seq, self.next, self.stop = seq, int(start), int(stop)
        self.halt = threading.Event()
        self.views = [_Decoder(v, self.next, self.stop, depth, decoder, self.halt, False, nice) for v in seq.views]
        self.masks = [_Decoder(v, self.next, self.stop, depth, decoder, self.halt, True, nice)
                      for v in (seq.mask_views or [])]
        self.decode_seconds = 0.0   # summed over views (the decoders' work, not the wait)
        self.threads = bool(threads)
        for d in self.views + self.masks:
            if self.threads:
                d.start()
            else:
                d.frames = _view_frames(d.view, self.next, self.stop, decoder)

    def _take(self, d: _Decoder, i: int):
        if not self.threads:
            t0 = time.perf_counter()
            try:
                img = next(d.frames)
                item = (i, _foreground(img) if d.mask else img, time.perf_counter() - t0)
            except BaseException as e:  # noqa: BLE001  (named below as the threads' failures are)
                item = (i, e, 0.0)
        else:  # a decoder that ended without a word cannot happen; never hang on one
            item = get_unless_dead(d.q, d, lambda: SequenceError(
                f"the decoder of camera {d.view.camera!r} stopped before frame {i}", d.view._seq, d.view.where))
        if item is None:
            raise IndexError(f"frame {i} is past the decoded range (stop {self.stop})")
        k, img, dt = item
        if isinstance(img, BaseException):
            self.close()
            if isinstance(img, InputError) or not isinstance(img, Exception):  # (an interrupt stays one)
                raise img
            name = str(d.view.files[k]) if d.view.kind == "frames" and k < len(d.view.files) else d.view.spec
            raise SequenceError(f"cannot decode frame {k} of {name!r}: {type(img).__name__}: {img}",
                                d.view._seq, d.view.where) from img
        if k != i:
            raise RuntimeError(f"decoder of camera {d.view.camera!r} gave frame {k}, expected {i}")
        self.decode_seconds += dt
        return img

    def get(self) -> tuple[int, list, list | None, float]:
        """``(i, frames, masks, seconds)`` of the next frame: BGR images in views order, foreground masks or
        None, and the seconds its decoders spent on it (summed over views)."""
        i = self.next
        if i >= self.stop:
            raise IndexError(f"frame {i} is past the decoded range (stop {self.stop})")
        before = self.decode_seconds
        frames = [self._take(d, i) for d in self.views]
        masks = [self._take(d, i) for d in self.masks] if self.masks else None
        self.next = i + 1
        return i, frames, masks, self.decode_seconds - before

    def close(self) -> None:
        self.halt.set()
        for d in self.views + self.masks:
            if self.threads:
                d.join(timeout=5.0)
            elif getattr(d, "frames", None) is not None:
                d.frames.close()  # releases its VideoCapture / container

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ----- the sequence ----------------------------------------------------------------------------------------
@dataclass
class Sequence:
    """A validated sequence (see the module docstring).

    ``cameras``: the view cameras in ``views`` order (full resolution); ``fps``; ``n_frames``; ``body``
    (BodyModel or None); ``init_frame`` and ``init_joints`` ``(15, 3)`` (None only when neither ``init`` nor a
    complete ground-truth frame exists and ``require_init=False`` was passed); ``ground_truth``
    ``(n_frames, 15, 3)`` with NaN where absent, or None; ``backgrounds``: list of BGR images (views order) or
    None; ``has_masks``.
    """

    path: Path
    fps: float
    cameras: list
    views: list
    mask_views: list | None
    backgrounds: list | None
    body: object
    init_frame: int | None
    init_joints: np.ndarray | None
    ground_truth: np.ndarray | None
    meta: dict

    @property
    def n_frames(self) -> int:
        return self.views[0].n_frames

    @property
    def camera_names(self) -> list[str]:
        return [c.name for c in self.cameras]

    @property
    def has_masks(self) -> bool:
        return self.mask_views is not None

    def frames(self, i: int) -> list[np.ndarray]:
        """The ``(H, W, 3)`` uint8 BGR image of every view at frame ``i``, in views order."""
        self._index(i)
        return [v.read(i) for v in self.views]

    def masks(self, i: int) -> list[np.ndarray] | None:
        """Foreground masks ``(H, W)`` bool of every view at frame ``i``, or None without masks."""
        if self.mask_views is None:
            return None
        self._index(i)
        return [_foreground(v.read(i)) for v in self.mask_views]

    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, list[np.ndarray]]]:
        """``(i, frames(i))`` for ``start <= i < stop`` (default: to the end); videos decode sequentially
        (one seek at ``start``)."""
        stop = self.n_frames if stop is None else min(int(stop), self.n_frames)
        if start < 0 or start > self.n_frames:
            raise IndexError(f"start {start} outside 0..{self.n_frames}")
        for i in range(int(start), stop):
            yield i, [v.read(i) for v in self.views]

    def _index(self, i: int) -> None:
        if not 0 <= int(i) < self.n_frames:
            raise IndexError(f"frame {i} outside 0..{self.n_frames - 1}")

    def close(self) -> None:
        for v in self.views + (self.mask_views or []):
            v.close()


def _as_float(v) -> float:
    try:
        return float(v)
    except OverflowError:  # an integer beyond float range
        return math.inf


def _short(v, n: int = 60) -> str:
    """``repr(v)`` cut to ``n`` characters (and safe for integers of any size)."""
    try:
        r = repr(v)
    except ValueError:  # an integer of more than 4300 digits (Python refuses to print it) somewhere inside
        return f"a {type(v).__name__} holding a huge integer"
    return r if len(r) <= n else r[:n - 3] + "..."


def _rel_file(root: Path, value, seq_path: Path, field: str, what: str, allow_outside: bool = False) -> Path:
    if not isinstance(value, str) or not value.strip():
        raise SequenceError(f"must be a relative file path (string), got {_short(value)}", seq_path, field)
    p = inside_folder(root, value, seq_path, field, allow_outside, what)
    if not p.is_file():
        raise SequenceError(f"{what} {value!r} not found", seq_path, field)
    return p


def _parse_views(obj, field: str, root: Path, seq_path: Path, cams: dict, grey: bool,
                 allow_outside: bool = False) -> list[View]:
    if not isinstance(obj, list) or not obj:
        raise SequenceError("must be a non-empty list of {\"camera\": ..., \"video\"|\"frames\": ...}", seq_path,
                            field)
    out, seen = [], set()
    for k, v in enumerate(obj):
        where = f"{field}[{k}]"
        if not isinstance(v, dict):
            raise SequenceError(f"must be an object, got {_short(v)}", seq_path, where)
        extra = sorted(set(v) - {"camera", "video", "frames"})
        if extra:
            _warn_unknown(extra, seq_path, where)
        cam = v.get("camera")
        if not isinstance(cam, str):
            raise SequenceError("'camera' (a camera name) is missing", seq_path, where + ".camera")
        if cam not in cams:
            raise SequenceError(f"camera {cam!r} is not in the calibration (cameras: {', '.join(cams)})",
                                seq_path, where + ".camera")
        if cam in seen:
            raise SequenceError(f"camera {cam!r} is listed twice", seq_path, where + ".camera")
        seen.add(cam)
        kinds = [x for x in ("video", "frames") if x in v]
        if len(kinds) != 1:
            raise SequenceError("give exactly one of 'video' or 'frames'", seq_path, where)
        spec = v[kinds[0]]
        if not isinstance(spec, str) or not spec:
            raise SequenceError("must be a relative path (string)", seq_path, f"{where}.{kinds[0]}")
        view = View(cam, kinds[0], spec, root, f"{where}.{kinds[0]}", seq_path, grey=grey,
                    allow_outside=allow_outside)
        c = cams[cam]
        if (view.width, view.height) != (c.width, c.height):
            raise SequenceError(f"images are {view.width}x{view.height} but calibration camera {cam!r} is "
                                f"{c.width}x{c.height}", seq_path, f"{where}.{kinds[0]}")
        out.append(view)
    return out


def load_sequence(path, require_init: bool = True, allow_outside: bool = False) -> Sequence:
    """Load and validate a sequence folder (or its ``sequence.json``); see the module docstring.

    With ``require_init`` (default) a sequence without an initial pose (no ``init`` and no complete
    ground-truth frame) is an error.  ``allow_outside``: accept paths that lead out of the folder (refused by
    default: the folder may come from someone else).
    """
    import cv2

    from clpfpso.camera import CalibrationError, load_calibration

    p = Path(path)
    seq_path = p / "sequence.json" if p.is_dir() else p
    root = seq_path.parent
    if not seq_path.is_file():
        raise SequenceError("sequence.json not found", seq_path)
    try:
        obj = json.loads(seq_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise SequenceError(f"not valid JSON: {e.msg} at line {e.lineno} column {e.colno}", seq_path) from None
    except (OSError, UnicodeDecodeError) as e:
        raise SequenceError(f"cannot read: {e}", seq_path) from None
    except (ValueError, RecursionError) as e:  # a number of > 4300 digits, nesting deeper than Python's stack
        raise SequenceError(f"not usable JSON: {str(e)[:120]}", seq_path) from None
    if not isinstance(obj, dict):
        raise SequenceError("must be a JSON object", seq_path)
    unknown = sorted(set(obj) - _KEYS)
    if unknown:
        _warn_unknown(unknown, seq_path, None, f" (known: {', '.join(sorted(_KEYS))})")
    fps = obj.get("fps", DEFAULT_FPS)
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < _as_float(fps) < math.inf:
        raise SequenceError(f"must be a number > 0, got {_short(fps)}", seq_path, "fps")
    if "calibration" not in obj:
        raise SequenceError("missing", seq_path, "calibration")
    calib_path = _rel_file(root, obj["calibration"], seq_path, "calibration", "calibration file", allow_outside)
    try:
        cams = {c.name: c for c in load_calibration(calib_path)}
    except CalibrationError:
        raise
    for c in cams.values():
        _check_side(int(c.width), int(c.height), f"calibration camera {c.name!r}", calib_path, "width")
    if "views" not in obj:
        raise SequenceError("missing", seq_path, "views")
    views = _parse_views(obj["views"], "views", root, seq_path, cams, grey=False, allow_outside=allow_outside)
    n = views[0].n_frames
    for k, v in enumerate(views[1:], start=1):
        if v.n_frames != n:
            raise SequenceError(f"camera {v.camera!r} has {v.n_frames} frames, camera {views[0].camera!r} has {n}",
                                seq_path, f"views[{k}]")
    order = [v.camera for v in views]
    masks = None
    if obj.get("masks") is not None:
        mlist = _parse_views(obj["masks"], "masks", root, seq_path, cams, grey=True, allow_outside=allow_outside)
        by_cam = {m.camera: m for m in mlist}
        missing = [c for c in order if c not in by_cam]
        extra = [c for c in by_cam if c not in order]
        if missing or extra:
            raise SequenceError(f"masks must cover exactly the view cameras; missing {missing}, extra {extra}",
                                seq_path, "masks")
        masks = [by_cam[c] for c in order]
        for k, m in enumerate(masks):
            if m.n_frames != n:
                raise SequenceError(f"camera {m.camera!r} has {m.n_frames} mask frames but {n} view frames",
                                    seq_path, "masks")
    backgrounds = None
    if obj.get("background") is not None:
        bg = obj["background"]
        if not isinstance(bg, dict):
            raise SequenceError("must be an object {camera: image path}", seq_path, "background")
        missing = [c for c in order if c not in bg]
        extra = [c for c in bg if c not in order]
        if missing or extra:
            raise SequenceError(f"must give one image per view camera; missing {missing}, extra {extra}",
                                seq_path, "background")
        backgrounds = []
        for c in order:
            f = _rel_file(root, bg[c], seq_path, f"background.{c}", "background image", allow_outside)
            img = read_image(f, cv2.IMREAD_COLOR, seq_path, f"background.{c}", "background image")
            if (img.shape[1], img.shape[0]) != (cams[c].width, cams[c].height):
                raise SequenceError(f"image is {img.shape[1]}x{img.shape[0]} but calibration camera {c!r} is "
                                    f"{cams[c].width}x{cams[c].height}", seq_path, f"background.{c}")
            backgrounds.append(img)
    body = None
    if obj.get("body") is not None:
        from clpfpso.body import BodyModel
        bpath = _rel_file(root, obj["body"], seq_path, "body", "body file", allow_outside)
        try:
            body = BodyModel.load(bpath)
        except SequenceError:
            raise
        except InputError as e:
            raise SequenceError(str(e), None) from None
    gt = None
    if obj.get("ground_truth") is not None:
        gpath = _rel_file(root, obj["ground_truth"], seq_path, "ground_truth", "ground-truth file", allow_outside)
        frames, J = read_joints_csv(gpath)
        if len(frames) and frames[-1] >= n:
            raise SequenceError(f"frame {int(frames[-1])} is outside the sequence's {n} frames (0..{n - 1})",
                                gpath, "frame")
        gt = np.full((n, len(JOINT_NAMES), 3), np.nan)
        gt[frames] = J
    init_frame, init_joints = None, None
    if obj.get("init") is not None:
        ini = obj["init"]
        if not isinstance(ini, dict) or "joints" not in ini:
            raise SequenceError("must be {\"frame\": F, \"joints\": \"init.csv\"}", seq_path, "init")
        extra = sorted(set(ini) - {"frame", "joints"})
        if extra:
            _warn_unknown(extra, seq_path, "init")
        f = ini.get("frame", 0)
        if isinstance(f, bool) or not isinstance(f, int) or not 0 <= f < n:
            raise SequenceError(f"must be an integer frame in 0..{n - 1}, got {_short(f)}", seq_path, "init.frame")
        ipath = _rel_file(root, ini["joints"], seq_path, "init.joints", "init joint file", allow_outside)
        frames, J = read_joints_csv(ipath)
        hit = np.nonzero(frames == f)[0]
        if not len(hit):
            raise SequenceError(f"has no rows for the init frame {f}", ipath, "frame")
        Jf = J[hit[0]]
        absent = [JOINT_NAMES[k] for k in range(len(JOINT_NAMES)) if not np.all(np.isfinite(Jf[k]))]
        if absent:
            raise SequenceError(f"init frame {f} lacks joint(s) {', '.join(absent)}; the initial pose needs all 15",
                                ipath, "joint")
        init_frame, init_joints = int(f), Jf
    elif gt is not None:
        complete = np.nonzero(np.all(np.isfinite(gt), axis=(1, 2)))[0]
        if len(complete):
            init_frame, init_joints = int(complete[0]), gt[complete[0]].copy()
    if init_joints is None and require_init:
        raise SequenceError("no initial pose: give 'init' or a 'ground_truth' with a frame holding all 15 joints",
                            seq_path, "init")
    meta = obj.get("meta") or {}
    if not isinstance(meta, dict):
        raise SequenceError("must be an object", seq_path, "meta")
    return Sequence(path=root, fps=float(fps), cameras=[cams[c] for c in order], views=views, mask_views=masks,
                    backgrounds=backgrounds, body=body, init_frame=init_frame, init_joints=init_joints,
                    ground_truth=gt, meta=meta)

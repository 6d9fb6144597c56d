"""Tracking results in the formats biomechanics and animation tools read: TRC, MOT, C3D, BVH.

``export(result_dir, formats=("trc", "mot", "c3d", "bvh"), out=None, smoothed=False) -> dict`` reads a folder
written by ``clpfpso track`` (:func:`load_result`) and writes one file per format into ``out`` (default: the
result folder); the returned dict has, per format, the file and what was done about missing data.  Each
format has its own function ``write_<format>(result, path) -> dict`` taking a :class:`Result`.

The result folder
-----------------
``poses.csv`` (required; the 15 joints per frame, mm, world z up, the sequence joint-CSV format, a missing
joint is absent or ``nan,nan,nan``), ``states.csv`` (``frame`` + the 26 DOF of
:attr:`clpfpso.body.BodyModel.dof_names`; needed by MOT and BVH), ``report.json`` (``settings.fps``, default 25
when absent, and ``settings.sequence``), ``body.json`` (the tracked body, written by ``track`` since the
export command exists).  For an older result without ``body.json`` the body is the tracked sequence's
``body.json`` (``settings.sequence`` -> its ``sequence.json`` ``"body"``), else sized from the first complete
frame of ``poses.csv`` (:meth:`BodyModel.from_joints`); both fallbacks are warned about, and every BVH export
reports how far the BVH's joints are from ``poses.csv`` (``bvh_vs_poses_max_mm``).  With ``smoothed`` the
offline-smoothed ``poses_smoothed.csv`` / ``states_smoothed.csv`` are read instead.

The frames exported are every frame number from the lowest to the highest one in ``poses.csv`` (and
``states.csv``); a frame absent from a file, a missing joint, or a row with a non-finite value is a gap.

Axes
----
Our world is right-handed, millimetres, z up; a subject at yaw 0 faces +x and its left is +y.  TRC and BVH
use the Y-up convention of OpenSim and of animation tools: ``(X, Y, Z) = (x, z, -y)`` (:data:`AXIS_MAP`, a
proper rotation), so the subject at yaw 0 faces +X, up is +Y and its right is +Z (OpenSim's ground frame).
C3D stays in our lab frame (z up, mm), the C3D convention.  MOT holds joint coordinates, whose meaning is
the body model's (:mod:`clpfpso.body`): the pelvis translations are our world x, y, z (in metres).

Formats (each function's docstring gives its contract)
-------------------------------------------------------
* TRC (:func:`write_trc`): OpenSim markers, metres, Y up, the 15 joint names as marker names, never a NaN.
* MOT (:func:`write_mot`): OpenSim storage of the 26 coordinates, degrees (translations metres).
* C3D (:func:`write_c3d`): the 15 points in mm with residual -1 where missing, through the ``c3d`` package
  (``pip install clpfpso[export]``).
* BVH (:func:`write_bvh`): our own 26-DOF chain as the rig, offsets from the body model, mm, Y up.
* viewer (:func:`write_viewer_page`): viewer.html, the result in 3D in one static page (:mod:`clpfpso.viewer`).
"""
from __future__ import annotations

import json
import math
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from clpfpso.body import DOF_NAMES, JOINT_NAMES, BodyModel
from clpfpso.errors import InputError, read_text
from clpfpso.sequence import MAX_FRAMES

__all__ = ["AXIS_MAP", "FORMATS", "FILE_NAMES", "Result", "load_result", "export", "fill_gaps",
           "write_trc", "write_mot", "write_c3d", "write_bvh", "write_viewer_page", "bvh_motion", "BVH_JOINTS"]

FORMATS = ("trc", "mot", "c3d", "bvh", "viewer")
FILE_NAMES = {"trc": "poses.trc", "mot": "angles.mot", "c3d": "poses.c3d", "bvh": "motion.bvh",
              "viewer": "viewer.html"}
# ours (x forward, y left, z up) -> OpenSim / BVH (X forward, Y up, Z right): rows are the new axes
AXIS_MAP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
AXIS_MAP.setflags(write=False)
DEFAULT_FPS = 25.0
# a result's frames may have gaps (filled or cut by each writer), but its arrays span first..last frame: refuse a
# span more than MAX_SPAN_RATIO times the frames present (and over MAX_SPAN_MIN), e.g. frames 0 and 10^6 only
MAX_SPAN_RATIO, MAX_SPAN_MIN = 10, 10_000


def _note(msg: str) -> None:
    print(f"clpfpso export: {msg}", file=sys.stderr)


# ---- reading a result folder -------------------------------------------------------------------------------
@dataclass
class Result:
    """A tracking result on a contiguous frame range: ``frames`` ``(n,)``, ``joints`` ``(n, 15, 3)`` mm with
    NaN for missing joints, ``states`` ``(n, 26)`` (NaN rows missing) or None, ``fps``, ``body``, and where the
    body came from (``body_source``)."""
    path: Path
    frames: np.ndarray
    joints: np.ndarray
    states: np.ndarray | None
    fps: float
    body: BodyModel
    body_source: str
    warnings: list = field(default_factory=list)
    allow_outside: bool = False  # files the tracked sequence names may lie outside its folder (--allow-outside)

    @property
    def times(self) -> np.ndarray:
        """Seconds of every frame: the sequence frame number / fps (so a run over frames 10.. starts at 10/fps)."""
        return self.frames / self.fps


def _read_states_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    text = read_text(path, "states file", encoding="utf-8-sig")
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines:
        raise InputError("empty states file", path=path, field="header")
    header = [c.strip() for c in lines[0].split(",")]
    if header != ["frame", *DOF_NAMES]:
        raise InputError(f"line 1: expected the header 'frame' + the {len(DOF_NAMES)} DOF names "
                         f"({','.join(DOF_NAMES[:3])},...), got {lines[0][:80]!r}", path=path, field="header")
    frames, rows = [], []
    for lineno, ln in enumerate(lines[1:], start=2):
        cells = ln.split(",")
        if len(cells) != len(header):
            raise InputError(f"line {lineno}: expected {len(header)} columns, got {len(cells)}", path=path)
        try:
            frames.append(int(cells[0]))
        except ValueError:
            raise InputError(f"line {lineno}: frame must be an integer, got {cells[0][:40]!r}", path=path,
                             field="frame") from None
        if not 0 <= frames[-1] < MAX_FRAMES:
            raise InputError(f"line {lineno}: frame must be in 0..{MAX_FRAMES - 1}, got {cells[0][:40]}",
                             path=path, field="frame")
        try:
            rows.append([float(c) for c in cells[1:]])
        except ValueError:
            bad = next(i for i, c in enumerate(cells[1:]) if not _is_float(c))
            raise InputError(f"line {lineno}: not a number: {cells[1 + bad][:40]!r}", path=path,
                             field=DOF_NAMES[bad]) from None
    f = np.array(frames, dtype=np.int64)
    if len(np.unique(f)) != len(f):
        raise InputError("duplicate frame rows", path=path, field="frame")
    return f, np.array(rows, dtype=np.float64).reshape(-1, len(DOF_NAMES))


def _is_float(c: str) -> bool:
    try:
        float(c)
        return True
    except ValueError:
        return False


def tracked_sequence_file(report: dict, result_dir: Path, key: str, allow_outside: bool = False):
    """``(sequence folder, relative path)`` of the file that the sequence a result was tracked from names under
    ``key`` in its sequence.json (``"body"``, ``"calibration"``), found through report.json's
    ``settings.sequence`` (relative to the result folder when it does not exist as given); None when the
    sequence, its sequence.json or that file is not there.  The file must stay inside that sequence's folder
    unless ``allow_outside`` (InputError otherwise, as clpfpso.sequence.load_sequence)."""
    from clpfpso.sequence import inside_folder
    settings = report.get("settings") if isinstance(report.get("settings"), dict) else {}
    seq = settings.get("sequence")
    if not isinstance(seq, str):
        return None
    seq_dir = Path(seq)
    if not seq_dir.is_absolute() and not seq_dir.exists():
        seq_dir = Path(result_dir) / seq
    try:
        obj = json.loads((seq_dir / "sequence.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    rel = obj.get(key) if isinstance(obj, dict) else None
    if not isinstance(rel, str) or not (seq_dir / rel).is_file():
        return None
    inside_folder(seq_dir, rel, seq_dir / "sequence.json", key, allow_outside, f"{key} file")
    return seq_dir, rel


def _sequence_body(report: dict, result_dir: Path, allow_outside: bool = False):
    """The body.json of the sequence the result was tracked from, or None (:func:`tracked_sequence_file`)."""
    found = tracked_sequence_file(report, result_dir, "body", allow_outside)
    if found is None:
        return None
    seq_dir, rel = found
    return BodyModel.load(seq_dir / rel), f"the sequence's {seq_dir / rel}"


def load_result(result_dir, smoothed: bool = False, need_states: bool = False, need_body: bool = True,
                allow_outside: bool = False) -> Result:
    """Read a ``clpfpso track`` output folder (see the module docstring); problems raise InputError naming the
    file and field.  Without ``need_body`` a missing body.json is not looked for elsewhere (nor warned about):
    the body is then the default one.  ``allow_outside``: the tracked sequence's body.json (looked for when the
    result has none) may lie outside that sequence's folder."""
    from clpfpso.sequence import read_joints_csv
    root = Path(result_dir)
    if not root.is_dir():
        raise InputError("result folder not found" if not root.exists() else "not a folder", path=root)
    suffix = "_smoothed" if smoothed else ""
    poses_path = root / f"poses{suffix}.csv"
    if not poses_path.is_file():
        raise InputError(f"no poses{suffix}.csv: not a folder written by 'clpfpso track'"
                         + (" --smooth" if smoothed else ""), path=poses_path)
    pf, pj = read_joints_csv(poses_path)
    states_path = root / f"states{suffix}.csv"
    sf = st = None
    if states_path.is_file():
        sf, st = _read_states_csv(states_path)
    elif need_states:
        raise InputError("states file not found (MOT and BVH need the 26 DOF per frame)", path=states_path)
    report: dict = {}
    rp = root / "report.json"
    notes = []
    if rp.is_file():
        try:
            report = json.loads(rp.read_text(encoding="utf-8"))
        except ValueError as e:
            raise InputError(f"not valid JSON: {e}", path=rp) from None
    fps = (report.get("settings") or {}).get("fps") if isinstance(report, dict) else None
    if fps is None:
        fps = DEFAULT_FPS
        notes.append(f"{rp}: no settings.fps; assuming {DEFAULT_FPS:g} frames/s")
    elif isinstance(fps, bool) or not isinstance(fps, (int, float)) or not (math.isfinite(fps) and fps > 0):
        raise InputError(f"must be a number > 0, got {fps!r}", path=rp, field="settings.fps")
    all_frames = [pf] + ([sf] if sf is not None else [])
    nonempty = [f for f in all_frames if f.size]
    if not nonempty:
        raise InputError("no frame with a joint in the result", path=poses_path)
    lo = int(min(f.min() for f in nonempty))
    hi = int(max(f.max() for f in nonempty))
    held = len(np.union1d(pf, sf if sf is not None else pf))
    if hi - lo + 1 > max(MAX_SPAN_RATIO * held, MAX_SPAN_MIN):  # the arrays below span lo..hi
        raise InputError(f"frames {lo}..{hi} span {hi - lo + 1} frames but only {held} are present: refused "
                         f"(more than {MAX_SPAN_RATIO}x gaps)", path=poses_path, field="frame")
    frames = np.arange(lo, hi + 1)
    joints = np.full((len(frames), len(JOINT_NAMES), 3), np.nan)
    joints[pf - lo] = pj
    states = None
    if st is not None:
        states = np.full((len(frames), len(DOF_NAMES)), np.nan)
        states[sf - lo] = st
        states[~np.all(np.isfinite(states), axis=1)] = np.nan
    body_path = root / "body.json"
    if body_path.is_file():
        body, source = BodyModel.load(body_path), str(body_path)
    elif not need_body:
        body, source = BodyModel(), "the default body"
    else:
        got = _sequence_body(report, root, allow_outside)
        if got is not None:
            body, source = got
            notes.append(f"{body_path} not found (a result from before body.json was saved); using {source}")
        else:
            full = np.nonzero(np.all(np.isfinite(joints), axis=(1, 2)))[0]
            if full.size:
                body = BodyModel.from_joints(joints[full[0]])
                source = f"sized from frame {int(frames[full[0]])} of {poses_path.name}"
            else:
                body, source = BodyModel(), "the default body"
            notes.append(f"{body_path} not found and no sequence body; BVH offsets are {source} "
                         "(approximate: see bvh_vs_poses_max_mm)")
    for n in notes:
        _note(n)
    return Result(root, frames, joints, states, float(fps), body, source, notes, allow_outside=bool(allow_outside))


# ---- gaps ----------------------------------------------------------------------------------------------------
def fill_gaps(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear interpolation of interior gaps along axis 0, per trailing element.

    ``values`` ``(n, ...)``: a gap is a non-finite entry.  Returns ``(filled, interpolated, edge)``: ``filled``
    has interior gaps (finite samples on both sides) replaced by straight-line values between the two
    nearest finite samples and edge gaps (before the first / after the last finite sample, or a column with
    no finite sample) left NaN; the two boolean masks say which entries were interpolated / left empty."""
    v = np.asarray(values, dtype=np.float64)
    flat = v.reshape(v.shape[0], -1)
    out = flat.copy()
    interp = np.zeros(flat.shape, dtype=bool)
    t = np.arange(flat.shape[0], dtype=np.float64)
    for k in range(flat.shape[1]):
        ok = np.isfinite(flat[:, k])
        if ok.all() or not ok.any():
            continue
        first, last = np.nonzero(ok)[0][[0, -1]]
        inner = ~ok & (t > first) & (t < last)
        if inner.any():
            out[inner, k] = np.interp(t[inner], t[ok], flat[ok, k])
            interp[inner, k] = True
    edge = ~np.isfinite(out)
    return out.reshape(v.shape), interp.reshape(v.shape), edge.reshape(v.shape)


def _filled_states(res: Result) -> tuple[np.ndarray, slice, dict]:
    """States with interior gap frames interpolated and the frames before the first / after the last tracked
    state cut off: ``(states, kept frame slice, stats)``."""
    if res.states is None:
        raise InputError("states file not found (MOT and BVH need the 26 DOF per frame)",
                         path=res.path / "states.csv")
    ok = np.all(np.isfinite(res.states), axis=1)
    if not ok.any():
        raise InputError("no frame with a finite state", path=res.path / "states.csv")
    first, last = np.nonzero(ok)[0][[0, -1]]
    keep = slice(int(first), int(last) + 1)
    st, interp, _ = fill_gaps(res.states[keep])
    n_interp = int(np.any(interp, axis=1).sum())
    n_cut = int(len(ok) - (last + 1 - first))
    return st, keep, {"frames": int(last + 1 - first), "frames_interpolated": n_interp, "frames_cut": n_cut}


def _report_gaps(fmt: str, stats: dict, unit: str) -> None:
    i, e = stats.get(f"{unit}_interpolated", 0), stats.get(f"{unit}_left_empty", stats.get("frames_cut", 0))
    if i or e:
        what = "left empty" if f"{unit}_left_empty" in stats else "cut at the ends"
        _note(f"{fmt}: {i} {unit.replace('_', ' ')} interpolated in gaps, {e} {what}")


# ---- TRC -----------------------------------------------------------------------------------------------------
def write_trc(res: Result, path) -> dict:
    """OpenSim marker file (``PathFileType 4``, tab-separated), read by OpenSim's TRCFileAdapter.

    Header: ``PathFileType 4 (X/Y/Z) <name>``, then ``DataRate CameraRate NumFrames NumMarkers Units
    OrigDataRate OrigDataStartFrame OrigNumFrames`` and their values (rates = the result's fps, ``Units m``,
    OrigDataStartFrame = the first sequence frame + 1), the marker names (the 15 joint names) and
    ``X1 Y1 Z1 ...``, a blank line, then one row per frame: ``Frame#`` (1, 2, ...), ``Time`` (sequence
    frame / fps, s) and the markers in metres, Y up (:data:`AXIS_MAP`), 6 decimals (1 um, the precision of
    poses.csv).  Never a NaN: a marker's gap with tracked frames on both sides is linearly interpolated; at
    the start or end of the run it is left empty (blank fields, which OpenSim reads as a missing marker).
    Returns ``{"path", "frames", "markers", "marker_frames_interpolated", "marker_frames_left_empty"}``."""
    path = Path(path)
    J = res.joints @ AXIS_MAP.T / 1000.0
    filled, interp, edge = fill_gaps(J)
    n, m = filled.shape[:2]
    interp_mk = np.any(interp, axis=2)
    edge_mk = np.any(edge, axis=2)
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{res.fps:g}\t{res.fps:g}\t{n}\t{m}\tm\t{res.fps:g}\t{int(res.frames[0]) + 1}\t{n}",
        "Frame#\tTime\t" + "\t".join(f"{name}\t\t" for name in JOINT_NAMES).rstrip("\t"),
        "\t\t" + "\t".join(f"X{k}\tY{k}\tZ{k}" for k in range(1, m + 1)),
        "",
    ]
    for i in range(n):
        cells = [str(i + 1), f"{res.times[i]:.6f}"]
        for k in range(m):
            if edge_mk[i, k]:
                cells += ["", "", ""]
            else:
                cells += [f"{c:.6f}" for c in filled[i, k]]
        lines.append("\t".join(cells))
    _write_text(path, "\n".join(lines) + "\n")
    stats = {"path": str(path), "frames": n, "markers": m,
             "marker_frames_interpolated": int(interp_mk.sum()), "marker_frames_left_empty": int(edge_mk.sum())}
    _report_gaps("trc", stats, "marker_frames")
    return stats


# ---- MOT -----------------------------------------------------------------------------------------------------
def write_mot(res: Result, path) -> dict:
    """OpenSim storage (``.mot``) of the 26 coordinates, read by OpenSim's Storage / STOFileAdapter.

    Header lines: the file name, ``version=1``, ``nRows=N``, ``nColumns=27``, ``inDegrees=yes``,
    ``endheader``; then a tab-separated row of column labels, ``time`` and :data:`clpfpso.body.DOF_NAMES`;
    then one row per frame (time = sequence frame / fps).  Angles are in degrees, the pelvis translations in
    metres (our world frame, z up: they are the body model's coordinates).  The shoulder and hip values are
    the components of the body model's anatomical rotation vector (exactly the anatomical angle when only one
    is non-zero, see :mod:`clpfpso.body`), not Euler angles.  Frames without a state between tracked frames
    are linearly interpolated; frames before the first / after the last tracked state are left out.
    Returns ``{"path", "frames", "frames_interpolated", "frames_cut"}``."""
    path = Path(path)
    st, keep, stats = _filled_states(res)
    vals = st.copy()
    vals[:, :3] /= 1000.0
    vals[:, 3:] = np.degrees(vals[:, 3:])
    t = res.times[keep]
    lines = [path.name, "version=1", f"nRows={len(vals)}", f"nColumns={len(DOF_NAMES) + 1}", "inDegrees=yes",
             "endheader", "\t".join(("time",) + DOF_NAMES)]
    lines += ["\t".join([f"{ti:.6f}"] + [f"{v:.8f}" for v in row]) for ti, row in zip(t, vals)]
    _write_text(path, "\n".join(lines) + "\n")
    stats = {"path": str(path), **stats}
    _report_gaps("mot", stats, "frames")
    return stats


# ---- C3D -----------------------------------------------------------------------------------------------------
def write_c3d(res: Result, path) -> dict:
    """C3D of the 15 joints as points (``POINT:LABELS`` = the joint names), written by the ``c3d`` package
    (the optional extra ``export``).

    Our lab frame (mm, z up) with ``POINT:UNITS mm``, float storage (``POINT:SCALE -1``), ``POINT:RATE`` the
    result's fps, first frame = the sequence frame + 1 (C3D counts from 1), no analog channels.  A missing
    joint is not interpolated: it is written as a point with residual -1 (and coordinates 0), the C3D mark of
    an invalid sample; valid points have residual 0.  Returns ``{"path", "frames", "points",
    "points_missing"}``."""
    try:
        import c3d
    except ImportError:
        raise InputError("C3D export needs the 'c3d' package: pip install 'clpfpso[export]'",
                         field="format") from None
    path = Path(path)
    J = res.joints
    n, m = J.shape[:2]
    bad = ~np.all(np.isfinite(J), axis=2)
    w = c3d.Writer(point_rate=float(res.fps), analog_rate=0.0, point_scale=-1.0, point_units="mm  ")
    w.set_point_labels(list(JOINT_NAMES))
    w.set_start_frame(int(res.frames[0]) + 1)
    empty_analog = np.zeros((0, 0), dtype=np.float32)
    frames = []
    for i in range(n):
        p = np.zeros((m, 5), dtype=np.float32)
        p[:, :3] = np.where(bad[i][:, None], 0.0, J[i])
        p[:, 3] = np.where(bad[i], -1.0, 0.0)
        frames.append((p, empty_analog))
    w.add_frames(frames)
    _check_writable(path)
    try:
        with open(path, "wb") as fh, warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "No analog data found": there is none, on purpose
            w.write(fh)
    except OSError as e:
        raise InputError(f"cannot write: {e.strerror or e}", path=path) from None
    stats = {"path": str(path), "frames": n, "points": m, "points_missing": int(bad.sum())}
    if bad.any():
        _note(f"c3d: {int(bad.sum())} missing point samples written with residual -1")
    return stats


# ---- BVH -----------------------------------------------------------------------------------------------------
# The rig: (name, parent, channel letters in file order).  Each joint's frame is its body-model frame; the
# chain is the body model's (clpfpso.body): pelvis (root) -> waist (torso rotation) -> thorax (head rotation,
# end site = head top); the shoulders hang from the waist joint (torso frame, at the thorax offset);
# the hips from the pelvis.  End sites: head (of thorax), lwrist/rwrist (of the elbows), lankle/rankle (of the
# knees).  Channel order = the body model's rotation order mapped to Y-up axes (our x, y, z -> X, -Z, Y):
# pelvis Rz(yaw) Ry(pitch) Rx(roll) -> "Y Z X"; torso Ry Rx Rz -> "Z X Y"; head/elbow/knee Ry -> "Z" (first
# of "Z X Y", the other two 0); shoulders/hips (rotation vectors) as intrinsic Z X Y Euler angles (our
# flexion axis, abduction axis, limb axis), exact for every rotation, singular only at 90 deg about the
# middle (abduction) axis, where the angles may jump but the pose is still exact.
BVH_JOINTS = (
    ("pelvis", None, "YZX"), ("waist", "pelvis", "ZXY"), ("thorax", "waist", "ZXY"),
    ("lshoulder", "waist", "ZXY"), ("lelbow", "lshoulder", "ZXY"),
    ("rshoulder", "waist", "ZXY"), ("relbow", "rshoulder", "ZXY"),
    ("lhip", "pelvis", "ZXY"), ("lknee", "lhip", "ZXY"),
    ("rhip", "pelvis", "ZXY"), ("rknee", "rhip", "ZXY"),
)
BVH_END_SITES = {"thorax": "head", "lelbow": "lwrist", "relbow": "rwrist", "lknee": "lankle", "rknee": "rankle"}


def _bvh_offsets(body: BodyModel) -> tuple[dict, dict]:
    """Joint offsets and end-site offsets (mm, in the parent's frame, our axes) of the rig."""
    d = body.dims
    hh, pl, tl, hl = 0.5 * d["hip_width"], d["pelvis_length"], d["torso_length"], d["head_length"]
    sh, drop, fwd = 0.5 * d["shoulder_width"], d["shoulder_drop"], d["shoulder_forward"]
    off = {"pelvis": (0.0, 0.0, 0.0), "waist": (0.0, 0.0, pl), "thorax": (0.0, 0.0, tl),
           "lshoulder": (fwd, sh, tl - drop), "lelbow": (0.0, 0.0, -d["luarm_length"]),
           "rshoulder": (fwd, -sh, tl - drop), "relbow": (0.0, 0.0, -d["ruarm_length"]),
           "lhip": (0.0, hh, 0.0), "lknee": (0.0, 0.0, -d["luleg_length"]),
           "rhip": (0.0, -hh, 0.0), "rknee": (0.0, 0.0, -d["ruleg_length"])}
    end = {"thorax": (0.0, 0.0, hl), "lelbow": (0.0, 0.0, -d["llarm_length"]),
           "relbow": (0.0, 0.0, -d["rlarm_length"]), "lknee": (0.0, 0.0, -d["llleg_length"]),
           "rknee": (0.0, 0.0, -d["rlleg_length"])}
    return off, end


def bvh_motion(states: np.ndarray) -> np.ndarray:
    """BVH motion rows ``(n, 6 + 3 * 10)`` for ``(n, 26)`` states: root position (mm, Y up) and every joint's
    three rotation channels (degrees) in :data:`BVH_JOINTS` order and channel order."""
    from scipy.spatial.transform import Rotation

    from clpfpso.body import _limb_rotvec, _rotvec
    x = np.asarray(states, dtype=np.float64)
    n = x.shape[0]
    M = AXIS_MAP
    cols = [x[:, 0:3] @ M.T]
    z = np.zeros(n)
    # our Rz(a) = Y-up Ry(a); our Ry(a) = Y-up Rz(-a); our Rx(a) = Y-up Rx(a)
    per = {
        "pelvis": np.stack([x[:, 3], -x[:, 4], x[:, 5]], 1),          # Y Z X
        "waist": np.stack([-x[:, 6], x[:, 7], x[:, 8]], 1),           # Z X Y
        "thorax": np.stack([-x[:, 9], z, z], 1),
        "lelbow": np.stack([x[:, 13], z, z], 1),                      # our Ry(-flex)
        "relbow": np.stack([x[:, 17], z, z], 1),
        "lknee": np.stack([-x[:, 21], z, z], 1),                      # our Ry(+flex)
        "rknee": np.stack([-x[:, 25], z, z], 1),
    }
    for name, d, right in (("lshoulder", 10, False), ("rshoulder", 14, True), ("lhip", 18, False),
                           ("rhip", 22, True)):
        R = M @ _rotvec(_limb_rotvec(x[:, d:d + 3], right)) @ M.T
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # gimbal lock: scipy still returns angles that give R exactly
            per[name] = Rotation.from_matrix(R).as_euler("ZXY")
    cols += [np.degrees(per[name]) for name, _, _ in BVH_JOINTS]
    return np.concatenate(cols, axis=1)


def write_bvh(res: Result, path) -> dict:
    """Biovision hierarchy with our own 26-DOF chain as the rig (:data:`BVH_JOINTS`).

    ``HIERARCHY``: joints pelvis (ROOT; ``Xposition Yposition Zposition`` + 3 rotations), waist, thorax,
    l/rshoulder, l/relbow, l/rhip, l/rknee, with OFFSETs from the result's body model (mm, Y up); end sites
    at the head top, wrists and ankles.  Rest pose (all channels 0) = the body model's zero pose facing +X.
    Every joint has three rotation channels (``CHANNELS 3``, intrinsic: the first listed is the outermost),
    in the body model's rotation order mapped to Y-up axes (see :data:`BVH_JOINTS`); the one-axis joints
    (head, elbows, knees) use the first and keep the other two at 0.  ``MOTION``: ``Frame Time`` 1/fps, one
    row per frame; frames without a state between tracked frames are interpolated (in the states), frames
    before the first / after the last tracked state are left out.  The joints of this file under standard BVH
    forward kinematics are the body model's joints (mapped to Y up); ``bvh_vs_poses_max_mm`` in the returned
    dict says how far they are from poses.csv (0 up to rounding when body.json was saved with the result).
    Returns ``{"path", "frames", "first_frame", "frames_interpolated", "frames_cut", "body",
    "bvh_vs_poses_max_mm"}``."""
    path = Path(path)
    st, keep, stats = _filled_states(res)
    off, end = _bvh_offsets(res.body)
    M = AXIS_MAP
    children: dict = {}
    for name, parent, _ in BVH_JOINTS:
        children.setdefault(parent, []).append(name)
    chan = {name: c for name, _, c in BVH_JOINTS}
    out = ["HIERARCHY"]

    def vec(v) -> str:
        return " ".join(f"{c:.6f}" for c in (M @ np.asarray(v, float)) + 0.0)

    def emit(name: str, depth: int) -> None:
        ind = "  " * depth
        out.append(f"{ind}{'ROOT' if depth == 0 else 'JOINT'} {name}")
        out.append(f"{ind}{{")
        out.append(f"{ind}  OFFSET {vec(off[name])}")
        rot = " ".join(f"{c}rotation" for c in chan[name])
        out.append(f"{ind}  CHANNELS 6 Xposition Yposition Zposition {rot}" if depth == 0
                   else f"{ind}  CHANNELS 3 {rot}")
        for c in children.get(name, []):
            emit(c, depth + 1)
        if name in end:
            out.extend([f"{ind}  End Site", f"{ind}  {{", f"{ind}    OFFSET {vec(end[name])}", f"{ind}  }}"])
        out.append(f"{ind}}}")

    emit("pelvis", 0)
    motion = bvh_motion(st)
    out += ["MOTION", f"Frames: {len(motion)}", f"Frame Time: {1.0 / res.fps:.8f}"]
    out += [" ".join(f"{v:.6f}" for v in row + 0.0) for row in motion]
    _write_text(path, "\n".join(out) + "\n")
    ours = res.body.joints(st)
    d = np.linalg.norm(ours - res.joints[keep], axis=-1)
    d = d[np.isfinite(d)]
    stats = {"path": str(path), "first_frame": int(res.frames[keep][0]), **stats, "body": res.body_source,
             "bvh_vs_poses_max_mm": float(d.max()) if d.size else None}
    _report_gaps("bvh", stats, "frames")
    return stats


# ---- driver ----------------------------------------------------------------------------------------------------
def write_viewer_page(res: Result, path) -> dict:
    """viewer.html (:mod:`clpfpso.viewer`): the result in 3D with the tracked cameras, in one static page."""
    from clpfpso.viewer import load_viewer_inputs, write_viewer
    kw = load_viewer_inputs(res.path, smoothed="_smoothed" in Path(path).name, result=res)
    p = write_viewer(res.path, path=path, **kw)
    return {"path": str(p), "frames": len(res.frames), "cameras": len(kw["cameras"]), "bytes": p.stat().st_size}


_WRITERS = {"trc": write_trc, "mot": write_mot, "c3d": write_c3d, "bvh": write_bvh, "viewer": write_viewer_page}


def _check_writable(path: Path) -> None:
    if path.exists() and path.is_dir():
        raise InputError("is a folder, cannot write the export there", path=path)


def _write_text(path: Path, text: str) -> None:
    _check_writable(path)
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as e:
        raise InputError(f"cannot write: {e.strerror or e}", path=path) from None


def parse_formats(spec) -> tuple[str, ...]:
    """``"trc"``, ``"trc,bvh"``, ``"all"`` or a list of those -> the formats, in :data:`FORMATS` order."""
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    names = set()
    for it in items:
        it = str(it).strip().lower()
        if it == "all":
            names.update(FORMATS)
        elif it in FORMATS:
            names.add(it)
        else:
            raise InputError(f"unknown format {it!r}; known: {', '.join(FORMATS)}, all", field="format")
    if not names:
        raise InputError("no format given", field="format")
    return tuple(f for f in FORMATS if f in names)


def export(result_dir, formats=FORMATS, out=None, smoothed: bool = False, allow_outside: bool = False) -> dict:
    """Write the chosen formats of a result folder into ``out`` (default: the result folder); returns
    ``{format: stats}`` (each writer's dict) plus ``"warnings"``."""
    fmts = parse_formats(formats)
    res = load_result(result_dir, smoothed=smoothed, need_states=bool({"mot", "bvh", "viewer"} & set(fmts)),
                      need_body=bool({"bvh", "viewer"} & set(fmts)), allow_outside=allow_outside)
    out_dir = Path(out) if out is not None else res.path
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"cannot create the output folder: {e.strerror or e}", path=out_dir) from None
    if not out_dir.is_dir():
        raise InputError("not a folder", path=out_dir)
    suffix = "_smoothed" if smoothed else ""
    done = {}
    for f in fmts:
        name = FILE_NAMES[f]
        stem, ext = name.rsplit(".", 1)
        done[f] = _WRITERS[f](res, out_dir / f"{stem}{suffix}.{ext}")
    done["warnings"] = list(res.warnings)
    return done

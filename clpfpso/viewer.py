"""``viewer.html``: one static page that shows a tracking result in 3D, with no server and no network.

``write_viewer(result_dir, body, cameras, states, errors=None, fps=25.0, frames=None, flags=None)`` writes
``result_dir/viewer.html``; :func:`viewer_from_result` builds the same page from a folder written by
``clpfpso track`` (what ``clpfpso export RESULT --format viewer`` runs).

The page
--------
Everything is inside the one HTML file: the data as JSON (``<script type="application/json" id="data">``) and a
small hand-written 2D-canvas renderer (perspective projection, painter's sort of flat-shaded faces, near-plane
clipping of lines; no WebGL, no library, nothing fetched). It shows the body's 11 truncated cones (and its skirt
panel, when it has one) per frame, the cameras' frusta (image corners back-projected to :func:`frustum_depth` in
front of each camera, pinhole intrinsics, distortion ignored), the ground grid (z = 0, 0.5 m cells), the pelvis
path, play/pause, a frame slider, a view pick (a free orbit view, mouse drag to turn, shift-drag or right-drag to
pan, wheel to zoom, or any calibrated camera's own view, letterboxed to its image), and with ground truth the
error-per-frame curve (click it to seek; frames flagged "lost" are red ticks under it). Keys: space play/pause,
left/right a frame, 0 orbit, 1-9 a camera.

The URL's hash (or query) sets the start: ``#frame=N`` (a frame number as in poses.csv; the page then starts
paused, by setting the slider and firing its ``input`` event, the same path as a user's drag), ``view=NAME``
(``orbit`` or a camera name), ``play=1``, ``cams=0`` (frusta hidden).  Status for scripts and tests: after each drawing the ``<body>``
carries ``data-frame`` (the frame number drawn), ``data-faces`` (cone faces drawn), ``data-view``,
``data-scene`` (the 3D canvas's x,y,width,height in CSS pixels), ``data-ready="1"``
once the page is set up; any script error or ``console.error`` is written into ``<pre id="errors">`` and the
title (starting ``clpfpso viewer: ERROR``), so ``chromium --headless --dump-dom`` shows it.

Data (``data`` JSON; millimetres, world z up, rounded to :data:`DECIMALS` = 0.1 mm)
--------------------------------------------------------------------------------
``first`` (frame number of index 0), ``n``, ``fps``, ``title``, ``segments`` (11 names), ``radii`` (11 x
[r1, r2]), ``skirt_hem`` (the body's skirt panel, drawn between the legs when > 0), ``skirt_flare`` (> 0: the
skirt cone instead), ``endpoints`` (per frame 66 numbers, segment-major A xyz then B xyz, or null for an
untracked frame), ``errors`` (per frame mm or null; absent without ground truth), ``flags`` ({index: [kinds]}),
``cameras`` ([{name, width, height, R (world -> camera rows), t, fx, fy, cx, cy, center, corners (4 x xyz:
image corners at the frustum depth, clockwise from top-left)}]), ``center`` (scene centre), ``extent`` (scene
radius), ``grid`` ({min: [x, y], max: [x, y], step}).  A 1000-frame run is about 0.5 MB.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from clpfpso.body import SEGMENT_NAMES, BodyModel
from clpfpso.errors import InputError

__all__ = ["VIEWER_FILE", "DECIMALS", "viewer_data", "render_html", "write_viewer", "load_viewer_inputs",
           "viewer_from_result", "frustum", "frustum_depth"]

VIEWER_FILE = "viewer.html"
DECIMALS = 1
GRID_STEP_MM = 500.0


def _note(msg: str) -> None:
    print(f"clpfpso viewer: {msg}", file=sys.stderr)


def _r(a, nd: int = DECIMALS):
    """A nested list of numbers rounded to ``nd`` decimals, non-finite values as None; whole numbers as ints."""
    a = np.asarray(a, dtype=np.float64)
    out = np.round(a, nd)
    flat = [None if not math.isfinite(v) else (int(v) if v == int(v) else v) for v in out.reshape(-1).tolist()]
    if a.ndim == 0:
        return flat[0]
    it = iter(flat)

    def build(shape):
        if len(shape) == 1:
            return [next(it) for _ in range(shape[0])]
        return [build(shape[1:]) for _ in range(shape[0])]
    return build(a.shape)


def frustum_depth(cameras, center) -> float:
    """Depth (mm) at which the frusta are drawn: a fifth of the median camera-to-scene distance, 200-2000 mm."""
    if not cameras:
        return 1000.0
    d = np.median([np.linalg.norm(np.asarray(c.center) - center) for c in cameras])
    return float(np.clip(0.2 * d, 200.0, 2000.0))


def frustum(cam, depth: float) -> np.ndarray:
    """``(4, 3)`` world points: the image corners (top-left, top-right, bottom-right, bottom-left pixel edges)
    back-projected by the pinhole part of ``cam`` (distortion ignored) to camera depth ``depth`` mm."""
    u = np.array([-0.5, cam.width - 0.5, cam.width - 0.5, -0.5])
    v = np.array([-0.5, -0.5, cam.height - 0.5, cam.height - 0.5])
    xc = np.stack([(u - cam.cx) / cam.fx * depth, (v - cam.cy) / cam.fy * depth, np.full(4, depth)], axis=1)
    return (xc - np.asarray(cam.t)) @ np.asarray(cam.R)  # R^T (x_cam - t), row-wise


def viewer_data(body: BodyModel, cameras, states, errors=None, fps: float = 25.0, frames=None, flags=None,
                title: str = "") -> dict:
    """The page's data (module docstring).  ``states`` ``(n, 26)``, NaN rows for untracked frames;
    ``frames``: the frame numbers, contiguous (default 0..n-1; only the first is kept); ``errors``: ``(n,)``
    mm, NaN where unknown (all NaN or None: no curve); ``flags``: {frame number: [kinds]}."""
    st = np.asarray(states, dtype=np.float64).reshape(-1, body.n_dof)
    n = len(st)
    if n == 0:
        raise InputError("no frame to show", field="states")
    fr = np.arange(n) if frames is None else np.asarray(frames, dtype=np.int64).reshape(-1)
    if len(fr) != n:
        raise InputError(f"{len(fr)} frame numbers for {n} states", field="frames")
    if n > 1 and not np.all(np.diff(fr) == 1):
        raise InputError("frame numbers must be contiguous (fill untracked frames with NaN states)",
                         field="frames")
    ok = np.all(np.isfinite(st), axis=1)
    E = np.full((n, len(SEGMENT_NAMES), 2, 3), np.nan)
    if ok.any():
        E[ok] = body.forward(st[ok])
    pts = E[ok].reshape(-1, 3)
    cams = list(cameras or [])
    center = pts.mean(axis=0) if len(pts) else np.array([0.0, 0.0, 900.0])
    depth = frustum_depth(cams, center)
    cam_data, spread = [], [pts[:, :2]] if len(pts) else [np.zeros((1, 2))]
    for c in cams:
        corners = frustum(c, depth)
        spread.append(np.vstack([np.asarray(c.center)[None, :2], corners[:, :2]]))
        cam_data.append({"name": c.name, "width": int(c.width), "height": int(c.height),
                         "R": _r(c.R, 9), "t": _r(c.t, 3), "fx": _r(c.fx, 3), "fy": _r(c.fy, 3),
                         "cx": _r(c.cx, 3), "cy": _r(c.cy, 3), "center": _r(c.center), "corners": _r(corners)})
    xy = np.vstack(spread)
    lo = np.floor((xy.min(axis=0) - GRID_STEP_MM) / GRID_STEP_MM) * GRID_STEP_MM
    hi = np.ceil((xy.max(axis=0) + GRID_STEP_MM) / GRID_STEP_MM) * GRID_STEP_MM
    far = [np.linalg.norm(np.asarray(c.center) - center) for c in cams] + \
          ([float(np.max(np.linalg.norm(pts - center, axis=1)))] if len(pts) else []) + [1500.0]
    data = {"version": 1, "title": str(title), "first": int(fr[0]), "n": int(n), "fps": float(fps),
            "segments": list(SEGMENT_NAMES), "radii": _r(body.radii), "skirt_hem": float(body.skirt_hem),
            "skirt_flare": float(body.skirt_flare),
            "endpoints": [(_r(e.reshape(-1)) if k else None) for e, k in zip(E, ok)],
            "cameras": cam_data, "center": _r(center), "extent": _r(max(far)),
            "grid": {"min": _r(lo), "max": _r(hi), "step": GRID_STEP_MM}, "flags": {}}
    if errors is not None:
        er = np.asarray(errors, dtype=np.float64).reshape(-1)
        if len(er) != n:
            raise InputError(f"{len(er)} errors for {n} states", field="errors")
        if np.isfinite(er).any():
            data["errors"] = _r(er)
    for f, kinds in (flags or {}).items():
        i = int(f) - int(fr[0])
        if 0 <= i < n and kinds:
            data["flags"][str(i)] = [str(k) for k in kinds]
    return data


def render_html(data: dict) -> str:
    """The page with ``data`` embedded (``<`` escaped so no string can close the script element)."""
    blob = json.dumps(data, separators=(",", ":"), allow_nan=False).replace("<", "\\u003c")
    title = str(data.get("title") or "")
    safe = title.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    head, tail = TEMPLATE_PATH.read_text(encoding="utf-8").split("@DATA@")
    return head.replace("@TITLE@", safe + (" - " if safe else "") + "clpfpso viewer") + blob + tail


def write_viewer(result_dir, body: BodyModel, cameras, states, errors=None, fps: float = 25.0, frames=None,
                 flags=None, title: str = "", path=None) -> Path:
    """Write ``result_dir/viewer.html`` (or ``path``) and return its path; arguments as :func:`viewer_data`."""
    out = Path(path) if path is not None else Path(result_dir) / VIEWER_FILE
    html = render_html(viewer_data(body, cameras, states, errors=errors, fps=fps, frames=frames, flags=flags,
                                   title=title))
    if out.is_dir():
        raise InputError("is a folder, cannot write the viewer there", path=out)
    try:
        out.write_text(html, encoding="utf-8")
    except OSError as e:
        raise InputError(f"cannot write: {e.strerror or e}", path=out) from None
    return out


# ---- from a result folder --------------------------------------------------------------------------------------
def _result_cameras(root: Path, report: dict, allow_outside: bool = False) -> tuple[list, str]:
    """The calibrated cameras of a result: ``calibration.json`` in the result folder, else the tracked
    sequence's calibration (``settings.sequence`` -> its sequence.json ``"calibration"``, inside that folder
    unless ``allow_outside``), restricted to the ``settings.cameras`` tracked; ``([], why)`` when neither is
    found."""
    from clpfpso.camera import load_calibration
    settings = report.get("settings") if isinstance(report.get("settings"), dict) else {}
    calib = root / "calibration.json"
    if not calib.is_file():
        from clpfpso.export import tracked_sequence_file
        found = tracked_sequence_file(report, root, "calibration", allow_outside)
        calib = None if found is None else found[0] / found[1]
    if calib is None:
        return [], "no calibration.json in the result and the tracked sequence's calibration was not found"
    cams = load_calibration(calib)
    names = settings.get("cameras")
    if isinstance(names, list) and names:
        by_name = {c.name: c for c in cams}
        cams = [by_name[n] for n in names if n in by_name]
    return cams, str(calib)


def load_viewer_inputs(result_dir, smoothed: bool = False, result=None) -> dict:
    """Keyword arguments of :func:`write_viewer` read from a ``clpfpso track`` folder: body and states
    (:func:`clpfpso.export.load_result`), per-frame ``error_mm`` and ``flags`` from report.json (the smoothed
    result has no per-frame error there: no curve), the cameras (:func:`_result_cameras`; none, with a note,
    when not found).  ``result``: the folder's :class:`clpfpso.export.Result`, when already loaded."""
    from clpfpso.export import load_result
    res = result if result is not None else load_result(result_dir, smoothed=smoothed, need_states=True)
    if res.states is None:
        raise InputError("states file not found (the viewer needs the 26 DOF per frame)", path=res.path / "states.csv")
    report = {}
    rp = res.path / "report.json"
    if rp.is_file():
        report = json.loads(rp.read_text(encoding="utf-8"))  # load_result has checked it is valid JSON
    errors = np.full(len(res.frames), np.nan)
    flags = {}
    records = report.get("frames", []) if isinstance(report, dict) else []
    log = res.path / "frames.jsonl"
    if not records and log.is_file():  # a run that was killed: report.json is then only the summary
        records = []
        for ln in log.read_text(encoding="utf-8", errors="replace").splitlines():
            try:
                records.append(json.loads(ln))
            except ValueError:
                continue  # a line cut by the kill
    for rec in records:
        if not isinstance(rec, dict) or not isinstance(rec.get("frame"), int):
            continue
        i = rec["frame"] - int(res.frames[0])
        if not 0 <= i < len(errors):
            continue
        e = rec.get("error_mm")
        if not smoothed and isinstance(e, (int, float)) and not isinstance(e, bool):
            errors[i] = float(e)
        if isinstance(rec.get("flags"), list):
            flags[rec["frame"]] = [str(k) for k in rec["flags"]]
    cams, source = _result_cameras(res.path, report if isinstance(report, dict) else {}, res.allow_outside)
    if not cams:
        _note(f"{res.path}: {source}; the viewer shows no cameras")
    seq = (report.get("settings") or {}).get("sequence") if isinstance(report, dict) else None
    title = Path(seq).name if isinstance(seq, str) else res.path.name
    return {"body": res.body, "cameras": cams, "states": res.states, "errors": errors, "fps": res.fps,
            "frames": res.frames, "flags": flags, "title": title + (" (smoothed)" if smoothed else "")}


def viewer_from_result(result_dir, out=None, smoothed: bool = False) -> Path:
    """``viewer.html`` (``viewer_smoothed.html`` with ``smoothed``) for a result folder, into ``out`` (a
    folder, default the result folder); returns its path."""
    kw = load_viewer_inputs(result_dir, smoothed=smoothed)
    folder = Path(out) if out is not None else Path(result_dir)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"cannot create the output folder: {e.strerror or e}", path=folder) from None
    name = VIEWER_FILE.replace(".html", "_smoothed.html") if smoothed else VIEWER_FILE
    return write_viewer(folder, path=folder / name, **kw)


TEMPLATE_PATH = Path(__file__).parent / "data" / "viewer.html"  # the page, with @TITLE@ and @DATA@ to fill

"""Recording sessions of other tools -> sequence folders: Pose2Sim session/trial folders and anipose projects.

Both write ``OUT/sequence.json`` and ``OUT/calibration.json`` (:mod:`clpfpso.sequence`); the views point at
the tool's own videos by paths relative to ``OUT`` (nothing is copied unless ``copy_videos=True``, or the
videos are on another drive, where no relative path exists).  Cameras are matched to videos by name; a
camera without a video, a video without a camera, two videos of one camera, and videos whose frame counts or
frame rates differ are errors (:class:`SessionError`) that name the files.  The world frame and origin are the
calibration's (Qualisys and Pose2Sim scene calibrations are z up; our tracker assumes z up).

Pose2Sim (:func:`import_pose2sim`)
----------------------------------
A trial folder holds ``videos/`` (one video per camera, ``cam01.mp4``, ...; extensions as Pose2Sim's
``is_video_file``).  The calibration is found as Pose2Sim's triangulation finds it: in the folder of the
session (the trial's parent when that holds a ``Config.toml``, the batch layout; else the trial itself) the
sub-folder whose name contains ``calib``, in it the ``*.toml`` files (the newest, as Pose2Sim takes, when
there are several), else a Qualisys ``*.qca.txt`` (what the Pose2Sim demos ship before their calibration
step converts it).  Pose2Sim's TOML holds metres (``units="m"``); camera names ``cam01`` or, from its
intrinsics folders, ``int_cam01_img``: the ``int_`` / ``_img`` wrapping is ignored when matching video stems;
names that still differ but carry one number each (``cam_1`` and ``cam01.mp4``) are matched by that number when
the numbers are the same distinct set on both sides.

anipose (:func:`import_anipose`)
--------------------------------
A project holds ``config.toml`` and sessions (``nesting`` folder levels below it; we take every folder below
the given one that holds ``videos-raw/``, at any depth) with ``videos-raw/`` (or ``[pipeline] videos_raw``).  A video's camera is the first group of ``[triangulation] cam_regex`` (default
``-cam([A-Z])``) searched in its file stem; the trial is the stem with the match removed (anipose's
``get_cam_name`` / ``get_video_name``).  The calibration is ``calibration/calibration.toml`` in the session or
the nearest folder above it up to the project (anipose's ``find_calibration_folder``; without a config, up to
three folders above the session), in the calibration
board's unit (``units``, default mm).  Videos have the extension ``video_extension`` of the config (anipose's
default: avi; without a config, .avi and .mp4).  As in anipose, calibrated cameras without a video in the
trial are left out (with a warning); a video whose camera is not calibrated is an error.

Image sizes: a video whose size differs from its calibrated camera's by a codec's padding (at most 16 pixels
per side, as 1080 vs 1088) keeps the calibration's K with the video's size (the pixel origin, top-left, is
the same; this is what Pose2Sim does implicitly, it never reads the size), with a warning; a video that is the
calibrated image scaled by one factor gets the camera :meth:`~clpfpso.camera.Camera.resized`; any other
difference is an error.
"""
from __future__ import annotations

import json
import math
import os
import re
import shutil
import sys
import warnings
from pathlib import Path

from clpfpso.camera import Camera, save_calibration
from clpfpso.errors import InputError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

__all__ = ["SessionError", "import_pose2sim", "import_anipose", "VIDEO_EXTENSIONS", "PAD_TOLERANCE_PX"]

# Pose2Sim's common.is_video_file
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".wmv", ".flv", ".webm", ".m4v", ".mpeg", ".mpg")
PAD_TOLERANCE_PX = 16  # codecs pad to multiples of 16 pixels (1080 -> 1088)
FPS_RTOL = 1e-3


class SessionError(InputError):
    """A recording session folder is missing a part or its parts disagree."""


# ----- shared: videos, matching, writing ---------------------------------------------------------------------
def _video_info(path: Path) -> dict:
    import cv2
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise SessionError("OpenCV cannot open this video (codec or container not supported)", path=path)
    try:
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        n, fps = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), float(cap.get(cv2.CAP_PROP_FPS))
        if n <= 0:  # some containers store no count
            n = 0
            while cap.grab():
                n += 1
    finally:
        cap.release()
    if n <= 0:
        raise SessionError("video has no frames", path=path)
    return {"width": w, "height": h, "frames": n, "fps": fps}


def _fit_camera(cam: Camera, w: int, h: int, video: Path) -> Camera:
    """The camera for a video of ``w`` x ``h`` (module docstring, "Image sizes")."""
    if (w, h) == (cam.width, cam.height):
        return cam
    if abs(w - cam.width) <= PAD_TOLERANCE_PX and abs(h - cam.height) <= PAD_TOLERANCE_PX:
        warnings.warn(f"{video}: video is {w}x{h}, calibrated camera {cam.name!r} is {cam.width}x{cam.height}: "
                      "keeping its K with the video's size (codec padding or cropping)", UserWarning, stacklevel=3)
        return Camera.opencv(cam.name, w, h, cam.K, cam.dist, cam.R, cam.t)
    sx, sy = w / cam.width, h / cam.height
    if abs(sx - sy) <= 1e-9 * max(sx, sy):
        warnings.warn(f"{video}: video is {w}x{h}, calibrated camera {cam.name!r} is {cam.width}x{cam.height}: "
                      f"scaling the camera by {sx:g}", UserWarning, stacklevel=3)
        return cam.resized(w, h)
    raise SessionError(f"video is {w}x{h} but calibrated camera {cam.name!r} is {cam.width}x{cam.height} "
                       f"(neither a codec's padding of <= {PAD_TOLERANCE_PX} px nor one scale factor)", path=video)


def _check_videos(pairs: list[tuple[Camera, Path]]) -> list[dict]:
    infos = [_video_info(v) for _, v in pairs]
    (c0, v0), i0 = pairs[0], infos[0]
    for (cam, v), info in zip(pairs[1:], infos[1:]):
        if info["frames"] != i0["frames"]:
            raise SessionError(f"has {info['frames']} frames, {v0.name} (camera {c0.name!r}) has {i0['frames']}: "
                               "the views must be synchronised and trimmed to the same frames", path=v)
        a, b = info["fps"], i0["fps"]
        if a > 0 and b > 0 and abs(a - b) > FPS_RTOL * max(a, b):
            raise SessionError(f"runs at {a:g} fps, {v0.name} (camera {c0.name!r}) at {b:g} fps", path=v)
    return infos


def _write_sequence(out, pairs: list[tuple[Camera, Path]], meta: dict, copy_videos: bool) -> Path:
    """Check the videos, fit the cameras to them, write calibration.json and sequence.json into ``out``."""
    out = Path(out)
    infos = _check_videos(pairs)
    cams = [_fit_camera(c, i["width"], i["height"], v) for (c, v), i in zip(pairs, infos)]
    out.mkdir(parents=True, exist_ok=True)
    views = []
    for cam, (_, video) in zip(cams, pairs):
        rel = None
        if not copy_videos:
            try:
                rel = os.path.relpath(video.resolve(), out.resolve())
            except ValueError:  # another drive (Windows): no relative path exists
                rel = None
        if rel is None:
            dest = out / "videos" / video.name
            dest.parent.mkdir(exist_ok=True)
            if video.resolve() != dest.resolve():
                shutil.copy2(video, dest)
            rel = f"videos/{video.name}"
        views.append({"camera": cam.name, "video": Path(rel).as_posix()})
    save_calibration(cams, out / "calibration.json")
    fps = infos[0]["fps"]
    seq = {"fps": fps if fps > 0 and math.isfinite(fps) else 25, "calibration": "calibration.json",
           "views": views, "meta": meta}
    (out / "sequence.json").write_text(json.dumps(seq, indent=2) + "\n", encoding="utf-8")
    return out


def _videos_in(folder: Path, exts) -> list[Path]:
    return sorted((p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in exts),
                  key=lambda p: _natural_key(p.name))


def _natural_key(s: str) -> list:
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", s)]


def _pair(cams: list[Camera], videos: list[tuple[str, Path]], calib: Path, video_dir: Path, key,
          missing_video_ok: bool = False) -> list[tuple[Camera, Path]]:
    """Match cameras to ``(camera name, video)`` pairs by ``key(camera name) == key(video's camera name)``."""
    by_key = {}
    for name, v in videos:
        k = key(name)
        if k in by_key:
            raise SessionError(f"two videos for one camera: {by_key[k].name} and {v.name}", path=video_dir)
        by_key[k] = v
    pairs, used = [], set()
    for cam in cams:
        v = by_key.get(key(cam.name))
        if v is None:
            if missing_video_ok:
                warnings.warn(f"{calib}: camera {cam.name!r} has no video in {video_dir}; left out",
                              UserWarning, stacklevel=3)
                continue
            raise SessionError(f"camera {cam.name!r} has no video in {video_dir} (videos: "
                               f"{', '.join(v.name for _, v in videos) or 'none'})", path=calib,
                               field=cam.name)
        used.add(key(cam.name))
        pairs.append((cam, v))
    extra = [v for k, v in by_key.items() if k not in used]
    if extra:
        raise SessionError(f"video {extra[0].name} has no camera in {calib} (cameras: "
                           f"{', '.join(c.name for c in cams)})", path=extra[0])
    if not pairs:
        raise SessionError(f"no camera of {calib} has a video", path=video_dir)
    return pairs


def _as_name(cam: Camera, name: str) -> Camera:
    return cam if cam.name == name else cam.renamed(name)


# ----- Pose2Sim ----------------------------------------------------------------------------------------------
def _p2s_key(name: str) -> str:
    n = name.strip().lower()
    n = n[4:] if n.startswith("int_") else n
    return n[:-4] if n.endswith("_img") else n


def _camera_number(name: str) -> int | None:
    nums = re.findall(r"\d+", name)
    return int(nums[0]) if len(nums) == 1 else None


def find_pose2sim_calibration(trial: Path) -> Path:
    """The calibration file Pose2Sim would use for ``trial`` (module docstring)."""
    parent = trial.parent
    session = parent if (parent / "Config.toml").is_file() else trial
    dirs = sorted(d for d in session.iterdir() if d.is_dir() and "calib" in d.name.lower())
    if not dirs and session is not trial:
        dirs = sorted(d for d in trial.iterdir() if d.is_dir() and "calib" in d.name.lower())
    if not dirs:
        raise SessionError("no calibration folder (a folder whose name contains 'calib', e.g. calibration/) "
                           f"in {session}", path=session)
    calib_dir = dirs[0]
    tomls = sorted(calib_dir.glob("*.toml"))
    if tomls:
        if len(tomls) > 1:
            newest = max(tomls, key=lambda f: f.stat().st_mtime)
            warnings.warn(f"{calib_dir}: {len(tomls)} calibration files ({', '.join(f.name for f in tomls)}); using "
                          f"the newest, {newest.name}, as Pose2Sim does (--calibration FILE to choose)", UserWarning,
                          stacklevel=3)
            return newest
        return tomls[0]
    qca = sorted(calib_dir.glob("*.qca.txt"))
    if qca:
        return qca[0]
    raise SessionError("no calibration file (*.toml, or a Qualisys *.qca.txt) in the calibration folder",
                       path=calib_dir)


def import_pose2sim(trial_dir, out, *, calibration=None, units="m", copy_videos: bool = False) -> Path:
    """A Pose2Sim trial (or single-trial session) folder -> a sequence folder ``out`` (module docstring).

    ``calibration``: a calibration file to use instead of the one found; ``units``: the unit of a TOML
    calibration's translations (Pose2Sim writes metres; a ``.qca.txt`` is always mm)."""
    from clpfpso.calib_import import import_calibration, import_qualisys
    trial = Path(trial_dir)
    if not trial.is_dir():
        raise SessionError("not a folder", path=trial)
    video_dir = trial / "videos"
    if not video_dir.is_dir():
        subs = sorted((d.name for d in trial.iterdir() if (d / "videos").is_dir()), key=_natural_key)
        hint = f"; this looks like a batch session: pass one of its trials ({', '.join(subs)})" if subs else ""
        raise SessionError(f"no videos/ folder (a Pose2Sim trial holds videos/cam01.mp4, ...){hint}", path=trial)
    calib = Path(calibration) if calibration is not None else find_pose2sim_calibration(trial)
    if calib.name.lower().endswith(".qca.txt"):
        cams = import_qualisys(calib)
    else:
        cams = import_calibration(calib, units=units)
    videos = _videos_in(video_dir, VIDEO_EXTENSIONS)
    if not videos:
        raise SessionError(f"no video files ({' '.join(VIDEO_EXTENSIONS)})", path=video_dir)
    named = [(v.stem, v) for v in videos]
    try:
        pairs = _pair(cams, named, calib, video_dir, _p2s_key)
    except SessionError:
        # names that differ only in spelling of the same numbers (cam_1 / cam01.mp4): match by number when
        # every name has exactly one and the numbers are the same distinct set on both sides
        nums_c = [_camera_number(c.name) for c in cams]
        nums_v = [_camera_number(n) for n, _ in named]
        if None in nums_c or None in nums_v or len(set(nums_c)) != len(cams) or sorted(nums_c) != sorted(nums_v):
            raise
        pairs = _pair(cams, named, calib, video_dir, _camera_number)
    pairs = [(_as_name(c, v.stem), v) for c, v in pairs]
    meta = {"source": "pose2sim", "trial": str(trial.resolve()), "calibration": str(calib.resolve())}
    return _write_sequence(out, pairs, meta, copy_videos)


# ----- anipose -----------------------------------------------------------------------------------------------
ANIPOSE_CAM_REGEX = "-cam([A-Z])"


def _find_config(start: Path) -> Path | None:
    for d in [start, *start.parents][:4]:
        if (d / "config.toml").is_file():
            return d / "config.toml"
    return None


def _anipose_config(path: Path | None) -> dict:
    if path is None:
        return {}
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise SessionError(f"not valid TOML: {e}", path=path) from None


def import_anipose(path, out, *, trial: str | None = None, units=None, copy_videos: bool = False) -> Path:
    """One trial of an anipose project or session folder -> a sequence folder ``out`` (module docstring).

    ``trial``: ``SESSION/NAME`` or a ``NAME`` that is unique; required when there are several trials (the
    error lists them).  ``units``: the calibration's unit (anipose: the board's unit, default mm)."""
    from clpfpso.calib_import import import_toml
    root = Path(path)
    if not root.is_dir():
        raise SessionError("not a folder", path=root)
    config_path = _find_config(root)
    config = _anipose_config(config_path)
    project = config_path.parent if config_path else root
    pipeline = config.get("pipeline", {}) if isinstance(config.get("pipeline"), dict) else {}
    raw_name = str(pipeline.get("videos_raw", "videos-raw"))
    calib_name = str(pipeline.get("calibration_results", "calibration"))
    tri = config.get("triangulation", {}) if isinstance(config.get("triangulation"), dict) else {}
    regex_text = tri.get("cam_regex", ANIPOSE_CAM_REGEX)
    try:
        cam_rx = re.compile(str(regex_text))
    except re.error as e:
        raise SessionError(f"not a valid regular expression ({e}): {regex_text!r}", path=config_path,
                           field="triangulation.cam_regex") from None
    if cam_rx.groups < 1:
        raise SessionError(f"needs a group for the camera name, e.g. '-cam([A-Z])'; got {regex_text!r}",
                           path=config_path, field="triangulation.cam_regex")
    ext = config.get("video_extension")
    exts = ("." + str(ext).lower().lstrip("."),) if ext else (".avi", ".mp4")
    # sessions: the folder itself, or every folder below it holding videos-raw/
    if (root / raw_name).is_dir():
        sessions = [root]
    else:
        sessions = sorted({p.parent for p in root.rglob(raw_name) if p.is_dir()}, key=lambda p: _natural_key(str(p)))
    if not sessions:
        raise SessionError(f"no {raw_name}/ folder in it or below it (an anipose session holds "
                           f"{raw_name}/<trial>-camA.avi, ...)", path=root)
    trials: dict[str, tuple[Path, dict[str, Path]]] = {}
    for s in sessions:
        for v in _videos_in(s / raw_name, exts):
            m = cam_rx.search(v.stem)
            if not m:
                continue
            name = cam_rx.sub("", v.stem).strip()
            label = name if s == root else f"{s.relative_to(root).as_posix()}/{name}"
            cams = trials.setdefault(label, (s, {}))[1]
            cam = m.group(1).strip()
            if cam in cams:
                raise SessionError(f"two videos for camera {cam!r} of trial {name!r}: {cams[cam].name} and {v.name}",
                                   path=s / raw_name)
            cams[cam] = v
    if not trials:
        raise SessionError(f"no video ({' '.join(exts)}) whose name matches the camera pattern {regex_text!r} in "
                           f"{', '.join(str(s / raw_name) for s in sessions)}", path=config_path or root,
                           field="triangulation.cam_regex")
    labels = sorted(trials, key=_natural_key)
    if trial is None:
        if len(labels) > 1:
            raise SessionError(f"{len(labels)} trials here; choose one with --trial: {', '.join(labels)}", path=root)
        label = labels[0]
    else:
        hits = [lb for lb in labels if lb == trial] or [lb for lb in labels if lb.rsplit("/", 1)[-1] == trial]
        if len(hits) != 1:
            why = "no trial" if not hits else f"{len(hits)} trials"
            raise SessionError(f"{why} named {trial!r}; trials: {', '.join(labels)}", path=root, field="--trial")
        label = hits[0]
    session, videos = trials[label]
    calib = None
    # up to the project folder (with a config), else up to 3 folders above the session
    above = [session, *session.parents][:4]
    if config_path is not None and project in above:
        above = above[:above.index(project) + 1]
    for d in above:
        if (d / calib_name / "calibration.toml").is_file():
            calib = d / calib_name / "calibration.toml"
            break
    if calib is None:
        raise SessionError(f"no {calib_name}/calibration.toml in the session or above it up to the project "
                           f"(run 'anipose calibrate' first)", path=session)
    cams = import_toml(calib, units=units)
    pairs = _pair(cams, list(videos.items()), calib, session / raw_name, lambda n: n.strip(), missing_video_ok=True)
    meta = {"source": "anipose", "trial": label, "session": str(session.resolve()),
            "calibration": str(calib.resolve())}
    return _write_sequence(out, pairs, meta, copy_videos)

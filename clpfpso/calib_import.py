"""Calibration importers (and matching exporters) for other tools' files; every importer returns list[Camera].

Formats
-------
* **OpenCV** (:func:`import_opencv`): ``cv2.FileStorage`` YAML / XML / JSON (``!!opencv-matrix`` nodes, ROS
  ``camera_info`` style ``{rows, cols, data}`` maps) and plain JSON dicts.  Keys (first found wins):
  intrinsics ``K`` / ``camera_matrix`` / ``cameraMatrix`` / ``intrinsic_matrix`` / ``mtx``; distortion
  ``dist`` / ``distortion_coefficients`` / ``dist_coeffs`` / ``distCoeffs`` / ``D``; rotation ``rvec`` /
  ``rotation_vector`` (Rodrigues) or ``R`` / ``rotation_matrix`` (``rotation`` is read by its shape);
  translation ``tvec`` / ``t`` / ``T`` / ``translation``; image size ``image_width`` + ``image_height``, or
  ``width`` + ``height``, or ``image_size`` / ``imageSize`` / ``size`` / ``resolution`` as ``[width, height]``;
  name ``name`` / ``camera_name`` (else the file stem).  Sub-maps ``intrinsics`` / ``extrinsics`` are merged
  into their parent.  One camera per file, or several as top-level maps keyed by camera name.
* **aniposelib / Pose2Sim TOML** (:func:`import_toml`): one table per camera (``[cam_0]``, ``[cam_1]``, ...
  or any table holding ``matrix``) with ``name``, ``size = [width, height]``, ``matrix`` (3x3),
  ``distortions`` (4 or 5), ``rotation`` (Rodrigues, world -> camera), ``translation``; ``[metadata]`` is
  ignored; ``fisheye = true`` is refused (the fisheye model is not implemented).
* **Qualisys ``.qca.txt``** (:func:`import_qualisys`): QTM's exported calibration, XML:
  ``<calibration><cameras><camera serial=.. model=.. avg-residual=..>`` each with ``<fov_video left right top
  bottom>`` (pixels, inclusive), ``<transform x y z r11 .. r33>`` (the camera's position in mm and its
  orientation) and ``<intrinsic focalLengthU focalLengthV centerPointU centerPointV radialDistortion1..3
  tangentalDistortion1/2 skew ...>`` in QTM's subpixel units (1/64 pixel).  The conversion mirrors Pose2Sim's
  ``calib_qca_fun`` / ``read_qca`` (Pose2Sim/calibration.py, the reference its users rely on): image size
  ``(right - left + 1, bottom - top + 1) / binning``; ``fx, fy = focalLengthU/V / 64 / binning``; ``cx, cy =
  centerPointU/V / 64 / binning - left/top``; ``k1, k2, p1, p2 = radialDistortion1/2, tangentalDistortion1/2
  / 64 / binning`` (``radialDistortion3`` and ``skew`` are not used, as in Pose2Sim); with ``M[i][j] = r(i+1)(j+1)``
  and ``p = (x, y, z)``: ``R = Rx(pi) M``, ``t = -Rx(pi) M p`` (world -> camera, mm).  Only video cameras
  (``model`` containing "video" or "none", as Pose2Sim keeps) are returned, in natural order of ``serial``;
  ``video_only=False`` keeps the marker cameras too.
* **Bouguet / Caltech ``.cal``** (:func:`import_bouguet`), as shipped with PARSEC bodytrack: 25 numbers
  ``fc(2) cc(2) alpha_c(1) kc(5: k1 k2 p1 p2 k3) Rc_ext(9, row-major) Tc_ext(3, mm) omc_ext(3, Rodrigues)``,
  world -> camera, so that ``cv2.projectPoints(X, omc_ext, Tc_ext, K, kc)`` reproduces the camera.  The file
  has no image size: the caller gives it (bodytrack frames are 640x480).  ``R`` is taken from ``omc_ext``
  (what cv2 uses); ``Rc_ext`` must agree with it to 1e-4.

Units
-----
Our cameras are in millimetres.  Other tools store translations in whatever unit the calibration target
was measured in (aniposelib: the board's unit, often mm; Pose2Sim: metres).  Every importer takes
``units``: ``None`` (default) keeps the numbers as they are (they are taken to be mm), ``"mm"``, ``"cm"``,
``"m"``, or a number: the factor that turns the file's unit into mm.  Exporters take the same argument
for the unit to write.
"""
from __future__ import annotations

import json
import math
import re
import sys
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from clpfpso.camera import (Camera, CalibrationError, ORTHONORMAL_TOL, _Ctx, _check_unique, cameras_from_json,
                            rodrigues, rotation_to_rvec)
from clpfpso.errors import parse_json, read_text

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

__all__ = [
    "import_calibration", "import_opencv", "import_toml", "import_bouguet", "import_qualisys",
    "export_opencv", "export_toml", "export_bouguet", "units_to_mm",
]

_UNITS = {"mm": 1.0, "cm": 10.0, "m": 1000.0}

_K_KEYS = ("K", "camera_matrix", "cameraMatrix", "intrinsic_matrix", "mtx")
_DIST_KEYS = ("dist", "distortion_coefficients", "dist_coeffs", "distCoeffs", "D", "distortion")
_RVEC_KEYS = ("rvec", "rotation_vector")
_RMAT_KEYS = ("R", "rotation_matrix")
_TVEC_KEYS = ("tvec", "t", "T", "translation", "translation_vector")
_SIZE_KEYS = ("image_size", "imageSize", "size", "resolution")
_NAME_KEYS = ("name", "camera_name")


def units_to_mm(units) -> float:
    """Factor from ``units`` (None, "mm", "cm", "m" or a positive number) to millimetres."""
    if units is None:
        return 1.0
    if isinstance(units, str):
        if units not in _UNITS:
            raise CalibrationError(f"unknown unit {units!r} (known: {', '.join(_UNITS)} or a number)", field="units")
        return _UNITS[units]
    if isinstance(units, bool) or not isinstance(units, (int, float)) or not math.isfinite(units) or units <= 0:
        raise CalibrationError(f"must be a positive number or one of {', '.join(_UNITS)}, got {units!r}",
                               field="units")
    return float(units)


def _read_text(path: Path) -> str:
    return read_text(path, "file", CalibrationError)


# ----- dispatcher ------------------------------------------------------------------------------------------
def import_calibration(path, *, image_size: Sequence[int] | None = None, units=None) -> list[Camera]:
    """Cameras from any supported file, chosen by extension: ``.json`` (ours when it has a ``"cameras"``
    list, else OpenCV), ``.yml`` / ``.yaml`` / ``.xml`` (OpenCV), ``.toml`` (aniposelib / Pose2Sim),
    ``.qca.txt`` (Qualisys), ``.cal`` (Bouguet; needs ``image_size=(width, height)``).  ``units`` as in the
    module docstring; it is not applied to our own JSON, which is mm by definition."""
    path = Path(path)
    ext = path.suffix.lower()
    if path.name.lower().endswith(".qca.txt"):
        return import_qualisys(path, units=units)
    if ext == ".json":
        text = _read_text(path)
        obj = parse_json(text, path, CalibrationError)
        if isinstance(obj, Mapping) and isinstance(obj.get("cameras"), list):
            if units not in (None, "mm", 1, 1.0):
                raise CalibrationError("our calibration JSON is in mm; 'units' does not apply", path=path,
                                       field="units")
            return cameras_from_json(obj, path=path)
        return _opencv_from_obj(obj, path, image_size, units)
    if ext in (".yml", ".yaml", ".xml"):
        return import_opencv(path, image_size=image_size, units=units)
    if ext == ".toml":
        return import_toml(path, units=units)
    if ext == ".cal":
        if image_size is None:
            raise CalibrationError("a Bouguet .cal file has no image size: pass image_size=(width, height)",
                                   path=path, field="image_size")
        return import_bouguet(path, width=image_size[0], height=image_size[1], units=units)
    raise CalibrationError(f"unknown calibration file type {ext!r} (known: .json .yml .yaml .xml .toml .qca.txt .cal)",
                           path=path)


# ----- OpenCV ----------------------------------------------------------------------------------------------
def import_opencv(path, *, image_size: Sequence[int] | None = None, units=None,
                  name: str | None = None) -> list[Camera]:
    """Cameras of an OpenCV calibration file (YAML / XML / JSON; see the module docstring).

    ``image_size`` = ``(width, height)`` is used when the file has none; ``name`` overrides the name of a
    single-camera file.
    """
    path = Path(path)
    if path.suffix.lower() == ".json":
        text = _read_text(path)
        obj = parse_json(text, path, CalibrationError)
    else:
        obj = _read_filestorage(path)
    return _opencv_from_obj(obj, path, image_size, units, name)


def _read_filestorage(path: Path) -> dict:
    import cv2
    if not path.is_file():
        raise CalibrationError("file not found", path=path)
    _read_text(path)  # cv2 would raise UnicodeDecodeError deep inside for a file that is not UTF-8 text
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as e:
        msg = str(e).strip().splitlines()
        cause = getattr(e, "__cause__", None)
        if cause is not None:
            msg = str(cause).strip().splitlines()
        raise CalibrationError(f"cv2.FileStorage cannot parse it: {msg[-1] if msg else type(e).__name__}",
                               path=path) from None
    try:
        if not fs.isOpened():
            raise CalibrationError("cv2.FileStorage cannot open it", path=path)
        root = fs.root()
        if not root.isMap():
            raise CalibrationError("the top level must be a map of named entries", path=path)
        return {k: _fs_node(root.getNode(k)) for k in root.keys()}
    finally:
        fs.release()


def _fs_node(node) -> Any:
    if node.isMap():
        return _matrix_or_dict({k: _fs_node(node.getNode(k)) for k in node.keys()})
    if node.isSeq():
        return [_fs_node(node.at(i)) for i in range(node.size())]
    if node.isInt():
        return int(node.real())
    if node.isReal():
        return float(node.real())
    if node.isString():
        return node.string()
    return None


def _matrix_or_dict(d: dict) -> Any:
    """``{rows, cols, data}`` (opencv-matrix or ROS style) -> ndarray; other dicts unchanged."""
    if {"rows", "cols", "data"} <= set(d) and isinstance(d["data"], list):
        try:
            return np.asarray(d["data"], dtype=np.float64).reshape(int(d["rows"]), int(d["cols"]))
        except (ValueError, TypeError, OverflowError):  # OverflowError: rows: 1e3093 (inf) in a YAML
            return d  # reported by the field check with its shape
    return d


def _normalise(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return _matrix_or_dict({k: _normalise(v) for k, v in obj.items()})
    if isinstance(obj, list):
        return [_normalise(v) for v in obj]
    return obj


def _first(d: Mapping, keys: Sequence[str]):
    for k in keys:
        if k in d:
            return k, d[k]
    return None, None


def _is_camera_map(d: Any) -> bool:
    if not isinstance(d, Mapping):
        return False
    flat = _flatten(d)
    return any(k in flat for k in _K_KEYS)


def _flatten(d: Mapping) -> dict:
    out = dict(d)
    for sub in ("intrinsics", "extrinsics", "intrinsic", "extrinsic"):
        if isinstance(out.get(sub), Mapping):
            inner = out.pop(sub)
            for k, v in inner.items():
                out.setdefault(k, v)
    return out


def _opencv_from_obj(obj: Any, path: Path, image_size, units, name: str | None = None) -> list[Camera]:
    scale = units_to_mm(units)
    obj = _normalise(obj)
    if not isinstance(obj, Mapping):
        raise CalibrationError("the top level must be a map (dict) of named entries", path=path)
    if _is_camera_map(obj):
        entries = [(name, obj)]
    else:
        entries = [(k, v) for k, v in obj.items() if _is_camera_map(v)]
        if not entries:
            raise CalibrationError(f"no camera found: expected one of the keys {', '.join(_K_KEYS)} at the top "
                                   "level or in maps keyed by camera name", path=path, field=_K_KEYS[1])
        if name is not None and len(entries) > 1:
            raise CalibrationError("'name' can only rename a single-camera file", path=path, field="name")
        if name is not None:
            entries = [(name, entries[0][1])]
    cams = [_opencv_camera(_flatten(d), path, i, nm, image_size, scale,
                           default_name=path.stem if len(entries) == 1 else f"cam{i}")
            for i, (nm, d) in enumerate(entries)]
    _check_unique(cams, path)
    return cams


def _opencv_camera(d: Mapping, path: Path, index: int, name: str | None, image_size, scale: float,
                   default_name: str) -> Camera:
    c = _Ctx(path=path, index=index)
    if name is None:
        _, name = _first(d, _NAME_KEYS)
        if name is not None and not isinstance(name, str):
            name = str(name)
    c.name = name or default_name
    kk, K = _first(d, _K_KEYS)
    dk, dist = _first(d, _DIST_KEYS)
    if dk is None:
        raise c.error(_DIST_KEYS[1], f"missing (one of {', '.join(_DIST_KEYS)})")
    w, h = _image_size(d, c, image_size)
    R = _opencv_rotation(d, c)
    tk, t = _first(d, _TVEC_KEYS)
    if tk is None:
        raise c.error("tvec", f"missing (one of {', '.join(_TVEC_KEYS)})")
    t = c.array(t, tk, (3,)) * scale
    c.aliases = {"K": kk, "dist": dk}  # errors name the file's own keys
    return Camera.opencv(c.name, w, h, K, dist, R, t, _ctx=c)


def _image_size(d: Mapping, c: _Ctx, image_size) -> tuple[int, int]:
    if "image_width" in d or "image_height" in d:
        return c.size(d.get("image_width"), "image_width"), c.size(d.get("image_height"), "image_height")
    if "width" in d or "height" in d:
        return c.size(d.get("width"), "width"), c.size(d.get("height"), "height")
    sk, size = _first(d, _SIZE_KEYS)
    if sk is not None:
        a = c.array(size, sk, (2,))
        return c.size(a[0], f"{sk}[0] (width)"), c.size(a[1], f"{sk}[1] (height)")
    if image_size is not None:
        return c.size(image_size[0], "image_size (width)"), c.size(image_size[1], "image_size (height)")
    raise c.error("image_size", "the file gives no image size (image_width/image_height or image_size): pass "
                                "image_size=(width, height)")


def _opencv_rotation(d: Mapping, c: _Ctx) -> np.ndarray:
    rk, rv = _first(d, _RVEC_KEYS)
    if rk is not None:
        return rodrigues(c.array(rv, rk, (3,)))
    mk, R = _first(d, _RMAT_KEYS)
    if mk is not None:
        return c.rotation(R, mk)
    if "rotation" in d:
        a = np.asarray(d["rotation"]) if not isinstance(d["rotation"], str) else None
        if a is not None and a.size == 3:
            return rodrigues(c.array(d["rotation"], "rotation", (3,)))
        return c.rotation(d["rotation"], "rotation")
    raise c.error("rvec", f"missing rotation (one of {', '.join(_RVEC_KEYS + _RMAT_KEYS)} or rotation)")


def export_opencv(cameras: Iterable[Camera], path, *, units=None) -> Path:
    """Write OpenCV cameras with cv2.FileStorage (format by extension: .yml/.yaml, .xml or .json).

    One camera: flat keys (``camera_name``, ``image_width``, ``image_height``, ``camera_matrix``,
    ``distortion_coefficients``, ``R``, ``t``); several: one map per camera keyed by its name (names must
    then be identifiers).  Tsai cameras cannot be written (the models differ).
    """
    import cv2
    cams = list(cameras)
    path = Path(path)
    if not cams:
        raise CalibrationError("no cameras to export", path=path)
    _check_unique(cams, path)
    inv = 1.0 / units_to_mm(units)
    for i, cam in enumerate(cams):
        if cam.model != "opencv":
            raise CalibrationError(f"is a {cam.model} camera; only opencv cameras can be written in OpenCV's "
                                   "format", path=path, camera=f"'{cam.name}'", field="model")
        if len(cams) > 1 and not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", cam.name):
            raise CalibrationError("must be an identifier to be a FileStorage key", path=path,
                                   camera=f"'{cam.name}'", field="name")
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if not fs.isOpened():
        raise CalibrationError("cannot open for writing", path=path)
    try:
        for cam in cams:
            if len(cams) > 1:
                fs.startWriteStruct(cam.name, cv2.FileNode_MAP)
            fs.write("camera_name", cam.name)
            fs.write("image_width", int(cam.width))
            fs.write("image_height", int(cam.height))
            fs.write("camera_matrix", np.asarray(cam.K, dtype=np.float64))
            fs.write("distortion_coefficients", np.asarray(cam.dist, dtype=np.float64).reshape(1, 5))
            fs.write("R", np.asarray(cam.R, dtype=np.float64))
            fs.write("t", (np.asarray(cam.t, dtype=np.float64) * inv).reshape(3, 1))
            if len(cams) > 1:
                fs.endWriteStruct()
    finally:
        fs.release()
    return path


# ----- aniposelib / Pose2Sim TOML ----------------------------------------------------------------------------
def import_toml(path, *, units=None) -> list[Camera]:
    """Cameras of an aniposelib / Pose2Sim calibration TOML (module docstring), in file order."""
    path = Path(path)
    scale = units_to_mm(units)
    text = _read_text(path)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CalibrationError(f"not valid TOML: {e}", path=path) from None
    except (ValueError, RecursionError) as e:  # an integer of > 4300 digits, nesting past the stack
        raise CalibrationError(f"not usable TOML: {str(e)[:120] or type(e).__name__}", path=path) from None
    cams = []
    for key, table in doc.items():
        if not isinstance(table, Mapping) or key == "metadata":
            continue
        if not (key.startswith("cam") or "matrix" in table):
            continue
        index = len(cams)
        c = _Ctx(path=path, index=index)
        nm = table.get("name", key)
        c.name = str(nm)
        for field in ("size", "matrix", "distortions", "rotation", "translation"):
            if field not in table:
                raise c.error(field, f"missing (table [{key}])")
        if table.get("fisheye", False) is True:
            raise c.error("fisheye", "fisheye cameras are not supported (only the OpenCV pinhole model)")
        size = c.array(table["size"], "size", (2,))
        w, h = c.size(size[0], "size[0] (width)"), c.size(size[1], "size[1] (height)")
        R = rodrigues(c.array(table["rotation"], "rotation", (3,)))
        t = c.array(table["translation"], "translation", (3,)) * scale
        c.aliases = {"K": "matrix", "dist": "distortions"}
        cam = Camera.opencv(c.name, w, h, table["matrix"], table["distortions"], R, t, _ctx=c)
        cams.append(cam)
    if not cams:
        raise CalibrationError("no camera tables ([cam_0], ... with 'matrix') found", path=path)
    _check_unique(cams, path)
    return cams


def _toml_value(v) -> str:
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string uses JSON's escapes
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[ " + ", ".join(_toml_value(x) for x in list(v)) + ",]"
    f = float(v)
    if not math.isfinite(f):
        raise ValueError(f"non-finite number {f} cannot be written")
    return repr(f)


def export_toml(cameras: Iterable[Camera], path, *, units=None) -> Path:
    """Write OpenCV cameras as an aniposelib / Pose2Sim calibration TOML (``[cam_0]``, ... and
    ``[metadata]``); translations divided by ``units_to_mm(units)`` (``units="m"`` for Pose2Sim)."""
    cams = list(cameras)
    path = Path(path)
    if not cams:
        raise CalibrationError("no cameras to export", path=path)
    _check_unique(cams, path)
    inv = 1.0 / units_to_mm(units)
    lines = []
    for i, cam in enumerate(cams):
        if cam.model != "opencv":
            raise CalibrationError(f"is a {cam.model} camera; only opencv cameras can be written to TOML",
                                   path=path, camera=f"'{cam.name}'", field="model")
        lines += [f"[cam_{i}]", f"name = {_toml_value(cam.name)}",
                  f"size = {_toml_value([float(cam.width), float(cam.height)])}",
                  f"matrix = {_toml_value([list(r) for r in cam.K])}",
                  f"distortions = {_toml_value(cam.dist)}",
                  f"rotation = {_toml_value(rotation_to_rvec(cam.R))}",
                  f"translation = {_toml_value(np.asarray(cam.t) * inv)}",
                  "fisheye = false", ""]
    lines += ["[metadata]", "adjusted = false", "error = 0.0", ""]
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


# ----- Qualisys .qca.txt ------------------------------------------------------------------------------------
QCA_SUBPIXELS = 64  # QTM stores intrinsics in 1/64 pixel


def _natural_key(s: str) -> list:
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", s)]


def import_qualisys(path, *, units=None, binning_factor: int = 1, video_only: bool = True) -> list[Camera]:
    """Cameras of a Qualisys QTM ``.qca.txt`` calibration (module docstring: conversions as Pose2Sim's
    ``calib_qca_fun``).  ``units``: the file's unit (QTM writes mm, so the default keeps the numbers);
    ``binning_factor``: 2 when the videos were recorded binned (Pose2Sim's option of the same name)."""
    import xml.etree.ElementTree as ET
    path = Path(path)
    scale = units_to_mm(units)
    if isinstance(binning_factor, bool) or not isinstance(binning_factor, int) or binning_factor < 1:
        raise CalibrationError(f"must be an integer >= 1, got {binning_factor!r}", path=path, field="binning_factor")
    text = _read_text(path)
    try:
        # the declaration (QTM writes encoding='ASCII') is dropped: ElementTree refuses it on a str
        root = ET.fromstring(re.sub(r"\A\s*<\?xml[^>]*\?>", "", text))
    except ET.ParseError as e:
        raise CalibrationError(f"not valid XML: {e}", path=path) from None
    tags = root.findall("cameras/camera")
    if not tags:
        raise CalibrationError("no <cameras><camera> elements (not a QTM calibration export?)", path=path,
                               field="cameras")
    keep = [t for t in tags if not video_only or any(m in t.get("model", "").lower() for m in ("video", "none"))]
    if not keep:
        models = sorted({t.get("model", "") for t in tags})
        raise CalibrationError(f"no video camera (model containing 'video' or 'none'); models here: "
                               f"{', '.join(map(repr, models))}; pass video_only=False to import the marker cameras",
                               path=path, field="camera.model")
    keep.sort(key=lambda t: _natural_key(t.get("serial", "")))
    Rx = np.diag([1.0, -1.0, -1.0])  # Pose2Sim's rotate_cam(ang_x=pi), exactly
    cams = []
    for i, tag in enumerate(keep):
        c = _Ctx(path=path, index=i)
        c.name = tag.get("serial") or f"cam{i}"

        def num(elem_name, attr, positive=False):
            elem = tag.find(elem_name)
            if elem is None:
                raise c.error(elem_name, f"missing <{elem_name}> element")
            if attr not in elem.attrib:
                raise c.error(f"{elem_name}.{attr}", "missing attribute")
            try:
                v = float(elem.get(attr))
            except ValueError:
                raise c.error(f"{elem_name}.{attr}", f"not a number: {elem.get(attr)[:40]!r}") from None
            if not math.isfinite(v) or (positive and v <= 0):
                raise c.error(f"{elem_name}.{attr}", f"must be {'> 0' if positive else 'finite'}, got {v!r}")
            return v

        left, right = num("fov_video", "left"), num("fov_video", "right")
        top, bottom = num("fov_video", "top"), num("fov_video", "bottom")
        w = (right - left + 1) / binning_factor
        h = (bottom - top + 1) / binning_factor
        if w < 1 or h < 1 or w != int(w) or h != int(h):
            raise c.error("fov_video", f"gives a {w:g}x{h:g} image (right - left + 1, bottom - top + 1, over the "
                                       f"binning factor {binning_factor}); it must be whole pixels >= 1")
        q = float(QCA_SUBPIXELS * binning_factor)
        fx, fy = num("intrinsic", "focalLengthU", True) / q, num("intrinsic", "focalLengthV", True) / q
        cx = num("intrinsic", "centerPointU") / q - left
        cy = num("intrinsic", "centerPointV") / q - top
        dist = [num("intrinsic", "radialDistortion1") / q, num("intrinsic", "radialDistortion2") / q,
                num("intrinsic", "tangentalDistortion1") / q, num("intrinsic", "tangentalDistortion2") / q, 0.0]
        M = np.array([[num("transform", f"r{a}{b}") for b in (1, 2, 3)] for a in (1, 2, 3)])
        pos = np.array([num("transform", k) for k in "xyz"]) * scale
        c.aliases = {"K": "intrinsic", "dist": "intrinsic"}
        R = Rx @ c.rotation(M, "transform.r11..r33")
        cam = Camera.opencv(c.name, int(w), int(h), [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dist, R,
                            -(R @ pos), _ctx=c)
        cams.append(cam)
    _check_unique(cams, path)
    return cams


# ----- Bouguet / Caltech .cal ------------------------------------------------------------------------------
_CAL_FIELDS = [("fc", 2), ("cc", 2), ("alpha_c", 1), ("kc", 5), ("Rc_ext", 9), ("Tc_ext", 3), ("omc_ext", 3)]


def import_bouguet(paths, *, width: int, height: int, units=None, names: Sequence[str] | None = None) -> list[Camera]:
    """Cameras of one or several Bouguet ``.cal`` files (module docstring), named by file stem unless
    ``names`` is given.  ``width`` x ``height`` is the image size (640 x 480 for PARSEC bodytrack)."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    paths = [Path(p) for p in paths]
    if names is not None and len(names) != len(paths):
        raise CalibrationError(f"{len(names)} names for {len(paths)} files", field="names")
    scale = units_to_mm(units)
    cams = [_bouguet_one(p, width, height, scale, names[i] if names else p.stem, i) for i, p in enumerate(paths)]
    _check_unique(cams, paths[0] if len(paths) == 1 else None)
    return cams


def _bouguet_one(path: Path, width: int, height: int, scale: float, name: str, index: int) -> Camera:
    c = _Ctx(path=path, name=name)
    text = _read_text(path)
    tokens = text.split()
    vals = []
    for i, tok in enumerate(tokens):
        try:
            vals.append(float(tok))
        except ValueError:
            raise c.error(_cal_field(i), f"number {i + 1} is not a number: {tok[:40]!r}") from None
    if len(vals) != 25:
        raise c.error(None, f"a Bouguet .cal file holds 25 numbers (fc, cc, alpha_c, kc, Rc_ext, Tc_ext, "
                            f"omc_ext), got {len(vals)}")
    v = np.asarray(vals)
    bad = np.flatnonzero(~np.isfinite(v))
    if bad.size:
        raise c.error(_cal_field(int(bad[0])), "must be finite")
    fc, cc, alpha, kc = v[0:2], v[2:4], v[4], v[5:10]
    Rc, Tc, om = v[10:19].reshape(3, 3), v[19:22], v[22:25]
    R = rodrigues(om)
    if np.max(np.abs(R - Rc)) > ORTHONORMAL_TOL:
        raise c.error("Rc_ext", f"disagrees with Rodrigues(omc_ext) by {np.max(np.abs(R - Rc)):.3g} "
                                f"(> {ORTHONORMAL_TOL:g})")
    if fc[0] <= 0 or fc[1] <= 0:
        raise c.error("fc", f"focal lengths must be > 0, got {fc.tolist()}")
    K = [[fc[0], alpha * fc[0], cc[0]], [0.0, fc[1], cc[1]], [0.0, 0.0, 1.0]]
    return Camera.opencv(name, width, height, K, kc, R, Tc * scale, _ctx=c)


def _cal_field(i: int) -> str:
    start = 0
    for name, n in _CAL_FIELDS:
        if i < start + n:
            return name if n == 1 else f"{name}[{i - start}]"
        start += n
    return f"number {i + 1}"


def export_bouguet(camera: Camera, path, *, units=None) -> Path:
    """Write one OpenCV camera as a Bouguet ``.cal`` file (25 numbers, one per line, full precision)."""
    path = Path(path)
    if camera.model != "opencv":
        raise CalibrationError(f"is a {camera.model} camera; only opencv cameras can be written as .cal",
                               path=path, camera=f"'{camera.name}'", field="model")
    K = camera.K
    vals = [K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1] / K[0, 0], *camera.dist, *camera.R.reshape(-1),
            *(np.asarray(camera.t) / units_to_mm(units)), *rotation_to_rvec(camera.R)]
    path.write_text("".join(f"{float(x)!r}\n" for x in vals), encoding="utf-8")
    return path

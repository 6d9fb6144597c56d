"""Calibrated cameras (OpenCV and Tsai models), their packed device block, and the calibration JSON.

Conventions (every model)
-------------------------
* World -> camera: ``x_cam = R @ x_world + t``, millimetres; camera axes x right, y down, z forward (OpenCV).
  ``center`` is the camera position in the world, ``-R^-1 t``.
* Pixel coordinates: ``u`` along the image width, ``v`` down; pixel *centres* are at integer coordinates
  (OpenCV's convention: the top-left pixel covers ``[-0.5, 0.5)``).
* :meth:`Camera.project` returns ``(..., 2)`` float64 pixels.  A point is *valid* when

  1. its camera depth ``z_cam > NEAR_Z_MM`` (1 mm; a point at or behind this near plane has no image), and
  2. it lies inside the field where the lens model is a one-to-one map.  For OpenCV this is
     ``x'^2 + y'^2 <= r2_max`` (normalised coordinates ``x' = x/z``) where ``r2_max`` is the first radius at
     which the radial distortion ``r (1 + k1 r^2 + k2 r^4 + k3 r^6)`` stops increasing (beyond it
     cv2.projectPoints folds far-away points back into the image); for Tsai it is where the undistorted ->
     distorted inversion is well posed (``kappa1 * r_u^2 >= TSAI_S_MIN``, see below).  Both are capped at a
     normalised radius of ``sqrt(R2_CAP)`` = 100 (89.4 degrees off axis), which also keeps float32 device
     arithmetic far from overflow.
  3. the input and the result are finite.

  Invalid rows are NaN on the host (never a garbage number); :mod:`clpfpso/cl/project.cl` returns 0 and the
  finite sentinel :data:`UV_INVALID` instead.  Points in front but outside the image are valid (their pixel
  coordinates are simply outside ``[0, width)``).

OpenCV model
------------
``K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]``, ``dist = (k1, k2, p1, p2, k3)``; exactly cv2.projectPoints
(which ignores ``skew``; with ``skew == 0`` the two agree to float64 rounding).

Tsai model (Tsai 1987)
----------------------
``Xc = R Xw + T``; undistorted sensor coordinates (mm) ``xu = f Xc/Zc``, ``yu = f Yc/Zc``; radial distortion
``xu = xd (1 + kappa1 rd^2)``, ``yu = yd (1 + kappa1 rd^2)``, ``rd^2 = xd^2 + yd^2``; pixels
``u = sx xd / dx + cx``, ``v = yd / dy + cy`` (``dx`` is Tsai's effective ``dx'``).
Projection must invert the distortion.  With ``xd = w xu`` and ``s = kappa1 ru^2`` the cubic
``kappa1 rd^3 + rd - ru = 0`` becomes ``s w^3 + w - 1 = 0``, whose root ``w(s)`` depends on ``s`` alone.  It is
solved by :data:`TSAI_NEWTON_ITERS` = 6 fixed Newton steps (no data-dependent loop, the same on the device)
from a start that brackets the root: ``w0 = 1 - s + 3 s^2`` for ``s < 0`` (a lower bound: the series of
``w(s)`` has only positive terms there, and the function is concave, so Newton rises monotonically) and
``w0 = min(1, s^(-1/3))`` for ``s >= 0`` (an upper bound on a convex function: Newton falls monotonically).
Six steps reach float64 rounding (relative error < 1e-15) for every ``s >= TSAI_S_MIN = -0.14``.  For
``kappa1 < 0`` the map ``rd -> ru`` has a fold at ``s = -4/27`` (no distorted point exists beyond it, and
the root becomes ill-conditioned as it is approached), so points with ``s < TSAI_S_MIN`` (94.5 % of the
fold's ``ru^2``) are invalid.

Packed block (:meth:`Camera.packed`, read by ``project.cl``), :data:`CAMERA_FLOATS` = 32 float32:

====== =========================================================================================
slot   meaning
====== =========================================================================================
0      model id: 0 = opencv, 1 = tsai
1, 2   width, height (pixels)
3-11   R, row-major
12-14  t (mm)
15     near plane ``NEAR_Z_MM`` (mm)
16-25  opencv: fx, fy, cx, cy, skew, k1, k2, p1, p2, k3
       tsai:   f, kappa1, cx, cy, sx, dx, dy, sx/dx, 1/dy, 0
26     r2_max: opencv: bound on x'^2+y'^2 (normalised); tsai: bound on ru^2 (mm^2); the point is valid
       when r^2 <= r2_max
27-29  center (world position of the camera, mm)
30, 31 effective focal lengths in pixels (opencv fx, fy; tsai f sx/dx, f/dy), for approximate scales
====== =========================================================================================

Calibration JSON (:func:`load_calibration`, :func:`save_calibration`), world -> camera, mm::

    {"cameras": [
      {"name": "c1", "model": "opencv", "width": 1920, "height": 1080,
       "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], "dist": [k1, k2, p1, p2, k3],
       "R": [[...], [...], [...]], "t": [tx, ty, tz]},
      {"name": "c2", "model": "tsai", "width": 640, "height": 480, "f": 8.0, "kappa1": 1e-3,
       "cx": 320, "cy": 240, "sx": 1.0, "dx": 0.01, "dy": 0.01, "R": [[...]], "T": [...]}]}

``"rvec"`` (Rodrigues, 3) may replace ``"R"``; ``"dist"`` may have 4 entries (k3 = 0) or more than 5 when the
extra ones (OpenCV's rational/thin-prism terms) are all zero.  Unknown fields are kept in ``Camera.extra``
and written back.  Problems raise :class:`CalibrationError` naming the file, the camera and the field.
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from clpfpso.errors import InputError, parse_json, read_text

__all__ = [
    "Camera", "CalibrationError", "load_calibration", "save_calibration", "cameras_from_json",
    "CAMERA_FLOATS", "NEAR_Z_MM", "R2_CAP", "TSAI_S_MIN", "TSAI_NEWTON_ITERS", "UV_INVALID",
    "ORTHONORMAL_TOL", "MODEL_IDS",
]

from .layout import CAMERA_FLOATS  # noqa: E402  (one source: clpfpso/layout.py)
NEAR_Z_MM = 1.0
R2_CAP = 1.0e4
TSAI_S_MIN = -0.14
TSAI_NEWTON_ITERS = 6
UV_INVALID = -1.0e6  # the device's finite sentinel for an invalid projection (the host uses NaN)
ORTHONORMAL_TOL = 1e-4  # max |R R^T - I|: 4-5 printed decimals pass, a wrong matrix does not
MODEL_IDS = {"opencv": 0, "tsai": 1}

# slots of the packed block (see the module docstring); project.cl uses the same numbers
SLOT_MODEL, SLOT_WIDTH, SLOT_HEIGHT, SLOT_R, SLOT_T, SLOT_NEAR = 0, 1, 2, 3, 12, 15
SLOT_INTR, SLOT_R2MAX, SLOT_CENTER, SLOT_FOCAL = 16, 26, 27, 30

_OPENCV_FIELDS = ("name", "model", "width", "height", "K", "dist", "R", "t")
_TSAI_FIELDS = ("name", "model", "width", "height", "f", "kappa1", "cx", "cy", "sx", "dx", "dy", "R", "T")
_POSE_ALIASES = ("R", "rvec", "t", "T")


class CalibrationError(InputError):
    """A calibration file or camera description is wrong; the message names file, camera and field."""

    def __init__(self, message: str, path=None, camera=None, field: str | None = None):
        self.path, self.field, self.camera = path, field, camera
        where = []
        if path is not None:
            where.append(str(path))
        if camera is not None:
            where.append(f"camera {camera}")
        if field:
            where.append(f"field '{field}'")
        # ValueError.__init__ directly: InputError would format the location without the camera
        ValueError.__init__(self, ": ".join(where + [message]) if where else message)


def _ident(name, index) -> str | None:
    if name is not None and index is not None:
        return f"'{name}' (#{index})"
    if name is not None:
        return f"'{name}'"
    if index is not None:
        return f"#{index}"
    return None


class _Ctx:
    """Where a value came from, so every validation error says file, camera and field."""

    def __init__(self, path=None, name=None, index=None, aliases: Mapping[str, str] | None = None):
        # aliases: our field name -> the name the file uses (importers report the file's own keys)
        self.path, self.name, self.index, self.aliases = path, name, index, dict(aliases or {})

    def error(self, field: str | None, message: str) -> CalibrationError:
        field = self.aliases.get(field, field) if field else field
        return CalibrationError(message, path=self.path, camera=_ident(self.name, self.index), field=field)

    def number(self, value, field: str, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise self.error(field, f"expected a number, got {_short(value)}")
        v = float(value)
        if not math.isfinite(v):
            raise self.error(field, f"must be finite, got {v}")
        if positive and v <= 0:
            raise self.error(field, f"must be > 0, got {v}")
        return v

    def size(self, value, field: str) -> int:
        v = self.number(value, field)
        if v != int(v):
            raise self.error(field, f"must be a whole number of pixels, got {v}")
        if v <= 0:
            raise self.error(field, f"must be > 0, got {int(v)}")
        return int(v)

    def array(self, value, field: str, shape: tuple) -> np.ndarray:
        try:
            if isinstance(value, (str, bytes)) or value is None:
                raise ValueError
            a = np.asarray(value)
            if a.dtype == object or a.dtype.kind not in "iuf" or a.dtype == bool:
                raise ValueError
            a = a.astype(np.float64)
        except (ValueError, TypeError):
            raise self.error(field, f"expected numbers of shape {_shape_str(shape)}, got {_short(value)}") from None
        if a.shape != shape:
            # accept a flat list of the right length for matrices (several tools write K flat)
            if a.ndim == 1 and a.size == int(np.prod(shape)) and len(shape) > 1:
                a = a.reshape(shape)
            elif a.size == int(np.prod(shape)) and len(shape) == 1 and a.ndim == 2 and 1 in a.shape:
                a = a.reshape(shape)  # column / row vectors from OpenCV files
            else:
                raise self.error(field, f"expected shape {_shape_str(shape)}, got {_shape_str(a.shape)}")
        if not np.all(np.isfinite(a)):
            raise self.error(field, "must be finite (contains NaN or inf)")
        return a

    def rotation(self, value, field: str) -> np.ndarray:
        R = self.array(value, field, (3, 3))
        err = float(np.max(np.abs(R @ R.T - np.eye(3))))
        if err > ORTHONORMAL_TOL:
            raise self.error(field, f"is not orthonormal: max |R R^T - I| = {err:.3g} > {ORTHONORMAL_TOL:g}")
        if np.linalg.det(R) <= 0:
            raise self.error(field, "is a reflection (det < 0), not a rotation")
        return R


def _short(v, n: int = 60) -> str:
    s = repr(v)
    return s if len(s) <= n else s[: n - 3] + "..."


def _shape_str(shape) -> str:
    return "(" + ", ".join(str(int(s)) for s in shape) + ")"


def rodrigues(rvec) -> np.ndarray:
    """Rotation matrix of a Rodrigues vector (axis * angle, radians); same as cv2.Rodrigues."""
    r = np.asarray(rvec, dtype=np.float64).reshape(3)
    theta = float(np.linalg.norm(r))
    if theta < 1e-12:
        # first-order expansion keeps tiny rotations exact to rounding
        kx, ky, kz = r
        return np.array([[1.0, -kz, ky], [kz, 1.0, -kx], [-ky, kx, 1.0]])
    k = r / theta
    Kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * Kx + (1.0 - math.cos(theta)) * (Kx @ Kx)


def rotation_to_rvec(R) -> np.ndarray:
    """Rodrigues vector of a rotation matrix (inverse of :func:`rodrigues`), via cv2."""
    import cv2
    rv, _ = cv2.Rodrigues(np.asarray(R, dtype=np.float64))
    return rv.reshape(3)


def _opencv_r2max(k1: float, k2: float, k3: float) -> float:
    """First s = r^2 > 0 where d/dr [r (1 + k1 r^2 + k2 r^4 + k3 r^6)] = 1 + 3k1 s + 5k2 s^2 + 7k3 s^3 = 0."""
    coeffs = [7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0]  # highest power first for np.roots
    while coeffs and coeffs[0] == 0.0:
        coeffs.pop(0)
    best = R2_CAP
    if len(coeffs) > 1:
        for z in np.roots(coeffs):
            if abs(z.imag) <= 1e-9 * max(1.0, abs(z.real)) and z.real > 0:
                best = min(best, float(z.real))
    return best


def tsai_distort_factor(s: np.ndarray) -> np.ndarray:
    """``w`` with ``s w^3 + w - 1 = 0`` (``xd = w xu`` for ``s = kappa1 ru^2``): fixed Newton steps.

    Exactly the algorithm of ``project.cl`` (start and step count), in float64.  Meaningful for
    ``s >= TSAI_S_MIN``; callers mark other points invalid.
    """
    s = np.asarray(s, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # s > 1 <=> s^(-1/3) < 1: the same start as min(1, s^(-1/3)) without dividing by zero
        w = np.where(s < 0.0, 1.0 - s + 3.0 * s * s, np.where(s > 1.0, np.cbrt(1.0 / np.maximum(s, 1.0)), 1.0))
        for _ in range(TSAI_NEWTON_ITERS):
            w = w - (s * w * w * w + w - 1.0) / (3.0 * s * w * w + 1.0)
    return w


class Camera:
    """One calibrated camera.  Build with :meth:`opencv`, :meth:`tsai`, :meth:`look_at` or :meth:`from_dict`.

    Attributes (read-only): ``name``, ``model`` ("opencv" / "tsai"), ``width``, ``height``, ``R`` (3, 3),
    ``t`` (3,) mm, ``center`` (3,) world position, ``extra`` (unknown calibration fields, kept for
    round trips), ``fx``, ``fy`` (effective focal lengths in pixels), ``cx``, ``cy``; OpenCV: ``K``, ``dist``
    (5: k1 k2 p1 p2 k3); Tsai: ``f``, ``kappa1``, ``sx``, ``dx``, ``dy``, ``T`` (= ``t``).
    """

    __slots__ = ("_name", "_model", "_width", "_height", "_R", "_t", "_center", "_p", "_extra", "_r2max")

    def __init__(self, name: str, model: str, width: int, height: int, R: np.ndarray, t: np.ndarray,
                 params: Mapping[str, Any], extra: Mapping[str, Any] | None = None):
        """Internal: use the named constructors, which validate.  Arrays are copied and made read-only."""
        self._name, self._model, self._width, self._height = str(name), model, int(width), int(height)
        self._R = _frozen(R)
        self._t = _frozen(t)
        self._center = _frozen(-np.linalg.solve(self._R, self._t))
        self._p = {k: (_frozen(v) if isinstance(v, np.ndarray) else float(v)) for k, v in params.items()}
        self._extra = dict(extra or {})
        if model == "opencv":
            k1, k2, _, _, k3 = self._p["dist"]
            self._r2max = _opencv_r2max(k1, k2, k3)
        else:
            f2 = self._p["f"] ** 2
            k = self._p["kappa1"]
            self._r2max = min(R2_CAP * f2, TSAI_S_MIN / k) if k < 0 else R2_CAP * f2

    # ----- constructors ------------------------------------------------------------------------------------
    @classmethod
    def opencv(cls, name: str, width: int, height: int, K, dist, R, t, extra: Mapping | None = None,
               _ctx: _Ctx | None = None) -> "Camera":
        """An OpenCV pinhole camera: ``K`` (3, 3), ``dist`` (4, 5, or longer with zero extras), ``R``, ``t`` (mm)."""
        c = _ctx or _Ctx(name=name)
        width, height = c.size(width, "width"), c.size(height, "height")
        K = c.array(K, "K", (3, 3))
        scale = max(1.0, float(np.max(np.abs(K))))
        if abs(K[1, 0]) > 1e-9 * scale or abs(K[2, 0]) > 1e-9 or abs(K[2, 1]) > 1e-9 or abs(K[2, 2] - 1.0) > 1e-9:
            raise c.error("K", f"must be [[fx, skew, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise c.error("K", f"focal lengths must be > 0, got fx={K[0, 0]}, fy={K[1, 1]}")
        d = _dist5(dist, c)
        R = c.rotation(R, "R")
        t = c.array(t, "t", (3,))
        return cls(name, "opencv", width, height, R, t, {"K": K, "dist": d}, extra)

    @classmethod
    def tsai(cls, name: str, width: int, height: int, f: float, kappa1: float, cx: float, cy: float,
             sx: float, dx: float, dy: float, R, T, extra: Mapping | None = None,
             _ctx: _Ctx | None = None) -> "Camera":
        """A Tsai (1987) camera: focal ``f`` (mm), ``kappa1`` (1/mm^2), principal point ``cx, cy`` (px), scale
        factor ``sx``, pixel pitch ``dx, dy`` (mm/px), ``R``, ``T`` (mm)."""
        c = _ctx or _Ctx(name=name)
        width, height = c.size(width, "width"), c.size(height, "height")
        params = {"f": c.number(f, "f", positive=True), "kappa1": c.number(kappa1, "kappa1"),
                  "cx": c.number(cx, "cx"), "cy": c.number(cy, "cy"), "sx": c.number(sx, "sx", positive=True),
                  "dx": c.number(dx, "dx", positive=True), "dy": c.number(dy, "dy", positive=True)}
        R = c.rotation(R, "R")
        T = c.array(T, "T", (3,))
        return cls(name, "tsai", width, height, R, T, params, extra)

    @classmethod
    def look_at(cls, name: str, width: int, height: int, eye, target, focal_px: float, up=(0.0, 0.0, 1.0),
                dist=(0.0, 0.0, 0.0, 0.0, 0.0), cx: float | None = None, cy: float | None = None) -> "Camera":
        """An OpenCV camera at world point ``eye`` looking at ``target`` with world ``up`` (z by default)
        towards the top of the image; principal point at the image centre unless given."""
        eye, target, up = (np.asarray(v, dtype=np.float64).reshape(3) for v in (eye, target, up))
        z = target - eye
        if np.linalg.norm(z) == 0:
            raise InputError("look_at: eye and target coincide")
        z /= np.linalg.norm(z)
        x = np.cross(z, up)
        if np.linalg.norm(x) < 1e-9:
            raise InputError("look_at: viewing direction is parallel to 'up'")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        cx = (width - 1) / 2.0 if cx is None else cx
        cy = (height - 1) / 2.0 if cy is None else cy
        K = [[focal_px, 0.0, cx], [0.0, focal_px, cy], [0.0, 0.0, 1.0]]
        return cls.opencv(name, width, height, K, dist, R, -R @ eye)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], path=None, index: int | None = None) -> "Camera":
        """A camera from one entry of the calibration JSON (see the module docstring)."""
        c = _Ctx(path=path, index=index)
        if not isinstance(d, Mapping):
            raise c.error(None, f"a camera must be a JSON object, got {_short(d)}")
        if "name" not in d:
            raise c.error("name", "missing")
        if not isinstance(d["name"], str) or not d["name"].strip():
            raise c.error("name", f"must be a non-empty string, got {_short(d['name'])}")
        c.name = d["name"]
        model = d.get("model")
        if model is None:
            raise c.error("model", "missing (one of 'opencv', 'tsai')")
        if model not in MODEL_IDS:
            raise c.error("model", f"unknown camera model {_short(model)} (known: 'opencv', 'tsai')")
        known = _OPENCV_FIELDS if model == "opencv" else _TSAI_FIELDS
        for k in known:
            if k in ("R", "t", "T"):
                continue
            if k not in d:
                raise c.error(k, "missing")
        R = _rotation_field(d, c)
        if model == "opencv":
            t = _translation_field(d, c, ("t", "T"))
            extra = {k: v for k, v in d.items() if k not in known and k not in _POSE_ALIASES}
            return cls.opencv(c.name, d["width"], d["height"], d["K"], d["dist"], R, t, extra, _ctx=c)
        T = _translation_field(d, c, ("T", "t"))
        extra = {k: v for k, v in d.items() if k not in known and k not in _POSE_ALIASES}
        return cls.tsai(c.name, d["width"], d["height"], d["f"], d["kappa1"], d["cx"], d["cy"], d["sx"],
                        d["dx"], d["dy"], R, T, extra, _ctx=c)

    @classmethod
    def from_packed(cls, block, name: str = "packed") -> "Camera":
        """The camera a :meth:`packed` block describes (float32 rounding of its numbers included)."""
        b = np.asarray(block, dtype=np.float64).reshape(-1)
        if b.size != CAMERA_FLOATS:
            raise InputError(f"a packed camera has {CAMERA_FLOATS} floats, got {b.size}")
        R = b[SLOT_R:SLOT_R + 9].reshape(3, 3)
        t = b[SLOT_T:SLOT_T + 3]
        w, h = int(round(b[SLOT_WIDTH])), int(round(b[SLOT_HEIGHT]))
        p = b[SLOT_INTR:SLOT_INTR + 10]
        if int(b[SLOT_MODEL]) == MODEL_IDS["opencv"]:
            K = [[p[0], p[4], p[2]], [0.0, p[1], p[3]], [0.0, 0.0, 1.0]]
            return cls.opencv(name, w, h, K, p[5:10], R, t)
        if int(b[SLOT_MODEL]) == MODEL_IDS["tsai"]:
            return cls.tsai(name, w, h, p[0], p[1], p[2], p[3], p[4], p[5], p[6], R, t)
        raise InputError(f"unknown camera model id {b[SLOT_MODEL]} in a packed block")

    # ----- attributes --------------------------------------------------------------------------------------
    name = property(lambda self: self._name)
    model = property(lambda self: self._model)
    width = property(lambda self: self._width)
    height = property(lambda self: self._height)
    R = property(lambda self: self._R)
    t = property(lambda self: self._t)
    center = property(lambda self: self._center)
    extra = property(lambda self: dict(self._extra))
    r2_max = property(lambda self: self._r2max, doc="validity bound on r^2 (see the module docstring)")

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self._width, self._height

    def _need(self, model: str, attr: str):
        if self._model != model:
            raise AttributeError(f"{attr} is defined for {model} cameras; camera '{self._name}' is {self._model}")
        return self._p

    K = property(lambda self: self._need("opencv", "K")["K"])
    dist = property(lambda self: self._need("opencv", "dist")["dist"])
    f = property(lambda self: self._need("tsai", "f")["f"])
    kappa1 = property(lambda self: self._need("tsai", "kappa1")["kappa1"])
    sx = property(lambda self: self._need("tsai", "sx")["sx"])
    dx = property(lambda self: self._need("tsai", "dx")["dx"])
    dy = property(lambda self: self._need("tsai", "dy")["dy"])

    @property
    def T(self) -> np.ndarray:
        """Tsai's name for ``t``."""
        self._need("tsai", "T")
        return self._t

    @property
    def fx(self) -> float:
        p = self._p
        return float(p["K"][0, 0]) if self._model == "opencv" else p["f"] * p["sx"] / p["dx"]

    @property
    def fy(self) -> float:
        p = self._p
        return float(p["K"][1, 1]) if self._model == "opencv" else p["f"] / p["dy"]

    @property
    def cx(self) -> float:
        return float(self._p["K"][0, 2]) if self._model == "opencv" else self._p["cx"]

    @property
    def cy(self) -> float:
        return float(self._p["K"][1, 2]) if self._model == "opencv" else self._p["cy"]

    def __repr__(self) -> str:
        return (f"<Camera '{self._name}' {self._model} {self._width}x{self._height} "
                f"f=({self.fx:.1f}, {self.fy:.1f}) px center={np.round(self._center, 1).tolist()} mm>")

    # ----- geometry ----------------------------------------------------------------------------------------
    def to_camera(self, points) -> np.ndarray:
        """Camera coordinates ``R X + t`` of world points ``(..., 3)`` (mm)."""
        X = np.asarray(points, dtype=np.float64)
        if X.shape[-1:] != (3,):
            raise InputError(f"points must have shape (..., 3), got {X.shape}")
        return X @ self._R.T + self._t

    def depth(self, points) -> np.ndarray:
        """Camera depth ``z_cam`` (mm) of world points ``(..., 3)``; ``> NEAR_Z_MM`` means in front."""
        return self.to_camera(points)[..., 2]

    def project(self, points, return_valid: bool = False):
        """Pixels ``(..., 2)`` of world points ``(..., 3)`` (mm); invalid rows are NaN (module docstring).

        With ``return_valid=True`` returns ``(uv, valid)``, ``valid`` a bool array of shape ``(...)``.
        """
        Xc = self.to_camera(points)
        shape = Xc.shape[:-1]
        Xc = Xc.reshape(-1, 3)
        z = Xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            valid = np.isfinite(Xc).all(axis=1) & (z > NEAR_Z_MM)
            zs = np.where(valid, z, 1.0)
            x, y = Xc[:, 0] / zs, Xc[:, 1] / zs
            p = self._p
            if self._model == "opencv":
                r2 = x * x + y * y
                valid &= r2 <= self._r2max
                k1, k2, p1, p2, k3 = p["dist"]
                radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
                xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
                yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
                K = p["K"]
                u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
                v = K[1, 1] * yd + K[1, 2]
            else:
                xu, yu = p["f"] * x, p["f"] * y
                ru2 = xu * xu + yu * yu
                valid &= ru2 <= self._r2max
                w = tsai_distort_factor(p["kappa1"] * ru2)
                u = p["sx"] * (w * xu) / p["dx"] + p["cx"]
                v = (w * yu) / p["dy"] + p["cy"]
            uv = np.stack([u, v], axis=1)
            valid &= np.isfinite(uv).all(axis=1)
        uv[~valid] = np.nan
        uv = uv.reshape(shape + (2,))
        valid = valid.reshape(shape)
        return (uv, valid) if return_valid else uv

    # ----- derived cameras ---------------------------------------------------------------------------------
    def resized(self, width: int, height: int) -> "Camera":
        """The camera for this image resized to ``width x height`` (as cv2.resize does it).

        cv2.resize maps the destination pixel centre ``x'`` to source ``(x' + 0.5) / s - 0.5`` with
        ``s = width / self.width``, so a source pixel coordinate ``u`` becomes ``u' = (u + 0.5) s - 0.5``.
        Hence ``fx, skew -> s fx, s skew``, ``cx -> s (cx + 0.5) - 0.5`` (``fy``, ``cy`` with the height
        ratio).  For Tsai the physical sensor (``f``, ``kappa1``, ``sx``) is unchanged and the pixel terms
        scale: ``dx -> dx / s``, ``dy -> dy / s_y``, ``cx, cy`` as above.  Extrinsics are unchanged.
        """
        c = _Ctx(name=self._name)
        width, height = c.size(width, "width"), c.size(height, "height")
        sx_, sy_ = width / self._width, height / self._height
        p = self._p
        if self._model == "opencv":
            K = p["K"].copy()
            K[0, 0] *= sx_
            K[0, 1] *= sx_
            K[0, 2] = (K[0, 2] + 0.5) * sx_ - 0.5
            K[1, 1] *= sy_
            K[1, 2] = (K[1, 2] + 0.5) * sy_ - 0.5
            return Camera.opencv(self._name, width, height, K, p["dist"], self._R, self._t, self._extra)
        return Camera.tsai(self._name, width, height, p["f"], p["kappa1"], (p["cx"] + 0.5) * sx_ - 0.5,
                           (p["cy"] + 0.5) * sy_ - 0.5, p["sx"], p["dx"] / sx_, p["dy"] / sy_, self._R,
                           self._t, self._extra)

    def renamed(self, name: str) -> "Camera":
        """The same camera under another name."""
        d = self.to_dict()
        d["name"] = name
        return Camera.from_dict(d)

    # ----- serialisation -----------------------------------------------------------------------------------
    def packed(self) -> np.ndarray:
        """The float32 block of :data:`CAMERA_FLOATS` numbers read by ``project.cl`` (module docstring)."""
        b = np.zeros(CAMERA_FLOATS, dtype=np.float64)
        b[SLOT_MODEL] = MODEL_IDS[self._model]
        b[SLOT_WIDTH], b[SLOT_HEIGHT] = self._width, self._height
        b[SLOT_R:SLOT_R + 9] = self._R.reshape(-1)
        b[SLOT_T:SLOT_T + 3] = self._t
        b[SLOT_NEAR] = NEAR_Z_MM
        p = self._p
        if self._model == "opencv":
            K = p["K"]
            b[SLOT_INTR:SLOT_INTR + 5] = [K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]]
            b[SLOT_INTR + 5:SLOT_INTR + 10] = p["dist"]
        else:
            b[SLOT_INTR:SLOT_INTR + 9] = [p["f"], p["kappa1"], p["cx"], p["cy"], p["sx"], p["dx"], p["dy"],
                                          p["sx"] / p["dx"], 1.0 / p["dy"]]
        # float32 rounding of the bound must not admit a point the float64 bound rejects by much; the
        # relative change (6e-8) is far below the margin TSAI_S_MIN keeps from the fold
        b[SLOT_R2MAX] = self._r2max
        b[SLOT_CENTER:SLOT_CENTER + 3] = self._center
        b[SLOT_FOCAL], b[SLOT_FOCAL + 1] = self.fx, self.fy
        return b.astype(np.float32)

    def to_dict(self) -> dict:
        """The calibration-JSON entry of this camera (plain Python numbers; extras appended)."""
        d: dict[str, Any] = {"name": self._name, "model": self._model, "width": self._width, "height": self._height}
        p = self._p
        if self._model == "opencv":
            d["K"] = p["K"].tolist()
            d["dist"] = p["dist"].tolist()
            d["R"] = self._R.tolist()
            d["t"] = self._t.tolist()
        else:
            for k in ("f", "kappa1", "cx", "cy", "sx", "dx", "dy"):
                d[k] = p[k]
            d["R"] = self._R.tolist()
            d["T"] = self._t.tolist()
        for k, v in self._extra.items():
            d.setdefault(k, v)
        return d


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


def _dist5(dist, c: _Ctx) -> np.ndarray:
    try:
        if isinstance(dist, (str, bytes)) or dist is None:
            raise ValueError
        d = np.asarray(dist, dtype=np.float64).reshape(-1)
    except (ValueError, TypeError):
        raise c.error("dist", f"expected 4 or 5 numbers (k1, k2, p1, p2[, k3]), got {_short(dist)}") from None
    if not np.all(np.isfinite(d)):
        raise c.error("dist", "must be finite (contains NaN or inf)")
    if d.size == 4:
        return np.concatenate([d, [0.0]])
    if d.size == 5:
        return d
    if d.size > 5 and np.all(d[5:] == 0.0):
        return d[:5]  # OpenCV writes 8/12/14 coefficients; only the first five are modelled
    if d.size > 5:
        raise c.error("dist", f"only k1, k2, p1, p2, k3 are supported; the extra coefficients {d[5:].tolist()} "
                              "must be zero")
    raise c.error("dist", f"expected 4 or 5 numbers (k1, k2, p1, p2[, k3]), got {d.size}")


def _rotation_field(d: Mapping, c: _Ctx) -> np.ndarray:
    if "R" in d:
        R = c.rotation(d["R"], "R")
        if "rvec" in d:
            Rv = rodrigues(c.array(d["rvec"], "rvec", (3,)))
            if np.max(np.abs(Rv - R)) > 1e-6:
                raise c.error("rvec", "disagrees with 'R' (give one of them)")
        return R
    if "rvec" in d:
        return rodrigues(c.array(d["rvec"], "rvec", (3,)))
    raise c.error("R", "missing (give 'R' (3x3) or 'rvec' (Rodrigues, 3))")


def _translation_field(d: Mapping, c: _Ctx, names: Sequence[str]) -> np.ndarray:
    present = [n for n in names if n in d]
    if not present:
        raise c.error(names[0], "missing")
    v = c.array(d[present[0]], present[0], (3,))
    for other in present[1:]:
        if not np.allclose(c.array(d[other], other, (3,)), v, rtol=0, atol=1e-9):
            raise c.error(other, f"disagrees with '{present[0]}' (give one of them)")
    return v


# ----- calibration files -----------------------------------------------------------------------------------
def cameras_from_json(obj: Any, path=None) -> list[Camera]:
    """Cameras from a parsed calibration JSON object ``{"cameras": [...]}`` (a bare list is also accepted)."""
    c = _Ctx(path=path)
    if isinstance(obj, Mapping):
        if "cameras" not in obj:
            raise c.error("cameras", "missing (a calibration file is {\"cameras\": [...]})")
        entries = obj["cameras"]
    else:
        entries = obj
    if not isinstance(entries, list):
        raise c.error("cameras", f"must be a list of cameras, got {_short(entries)}")
    if not entries:
        raise c.error("cameras", "is empty")
    cams = [Camera.from_dict(e, path=path, index=i) for i, e in enumerate(entries)]
    _check_unique(cams, path)
    return cams


def _check_unique(cams: Sequence[Camera], path=None) -> None:
    seen: dict[str, int] = {}
    for i, cam in enumerate(cams):
        if cam.name in seen:
            raise CalibrationError(f"duplicate camera name (also camera #{seen[cam.name]})", path=path,
                                   camera=_ident(cam.name, i), field="name")
        seen[cam.name] = i


def load_calibration(path) -> list[Camera]:
    """Cameras of a calibration JSON file (module docstring), in file order; raises :class:`CalibrationError`."""
    path = Path(path)
    text = read_text(path, "file", CalibrationError)
    obj = parse_json(text, path, CalibrationError)
    return cameras_from_json(obj, path=path)


def save_calibration(cameras: Iterable[Camera], path) -> Path:
    """Write cameras as calibration JSON (floats in full precision, so a reload is exact); returns the path.

    Written to a temporary file beside ``path`` and renamed, so a crash never leaves half a file.
    """
    cams = list(cameras)
    if not cams:
        raise InputError("save_calibration: no cameras to save")
    _check_unique(cams, path)
    path = Path(path)
    text = json.dumps({"cameras": [c.to_dict() for c in cams]}, indent=2, allow_nan=False) + "\n"
    try:
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent or ".")
    except OSError as e:
        raise CalibrationError(f"cannot write: {e.strerror or e}", path=path) from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path

"""The synthetic studio: four calibrated cameras in a 6 m x 6 m room, and calibration error for tests.

Room: floor ``z = 0`` over ``|x|, |y| <= ROOM_HALF`` (mm), walls at ``x, y = +-ROOM_HALF`` up to ``ROOM_HEIGHT``.
Cameras (world mm, z up): one near each corner, ``CAMERA_HEIGHT`` up, aimed at a point above the room centre,
each jittered a little (seeded).  c1 and c2 sit in opposite corners and face each other along one diagonal;
c3 and c4 do the same along the other diagonal, so the first pair's viewing direction is perpendicular to the
second pair's (the layout of the paper's studio).  Focal length ``FOCAL_FRACTION * width`` pixels (about 95
degrees horizontal field of view): a subject anywhere within 2 m of the centre is fully visible in every
view.  OpenCV cameras get a small barrel distortion (k1 about -0.05); Tsai cameras the equivalent kappa1 on a
3 um-pitch sensor.

:func:`jittered_rig` is a less tidy studio for model-mismatch tests: each camera at its own height
(``JITTER_HEIGHT``) and horizontal distance from the centre (``JITTER_DISTANCE``), its azimuth +-15 degrees
off its corner diagonal, its aim moved, and its focal length chosen so that the whole capture volume (a
cylinder ``capture_radius + 0.3 m`` wide, 0-2 m high) is in the image; the room is then
``2 * JITTER_ROOM_HALF`` wide so that the farthest cameras still stand inside it.
"""
from __future__ import annotations

import math
import re

import numpy as np

from clpfpso.camera import Camera, rodrigues
from clpfpso.errors import InputError

__all__ = ["ROOM_HALF", "ROOM_HEIGHT", "CAMERA_HEIGHT", "FOCAL_FRACTION", "JITTER_ROOM_HALF", "default_rig",
           "jittered_rig", "perturb_cameras", "parse_calib_error"]

ROOM_HALF = 3000.0
ROOM_HEIGHT = 3000.0
CAMERA_HEIGHT = 2500.0
CORNER = 2800.0            # camera x/y distance from the centre (just inside the corner)
AIM_HEIGHT = 850.0         # cameras look at a point this high above the room centre (the walker's middle)
FOCAL_FRACTION = 0.46
PIXEL_PITCH_MM = 0.003     # Tsai sensor pitch
JITTER_HEIGHT = (1200.0, 3000.0)      # mm, uniform
JITTER_DISTANCE = (2500.0, 5000.0)    # mm from the room centre (horizontal), uniform
JITTER_ROOM_HALF = 4500.0             # a 5 m camera 15 degrees off its diagonal stands at |x| or |y| <= 4.33 m
_CORNERS = [(-1, -1), (1, 1), (-1, 1), (1, -1)]     # c1 <-> c2 on one diagonal, c3 <-> c4 on the other


def default_rig(width: int = 1920, height: int = 1080, seed: int = 0, tsai: bool = False) -> list[Camera]:
    """The four studio cameras ``c1..c4`` for ``width x height`` images (module docstring); deterministic."""
    if int(width) < 8 or int(height) < 8:
        raise InputError(f"image size must be at least 8x8, got {width}x{height}", field="width")
    rng = np.random.default_rng([int(seed), 0x51C])
    cams = []
    for k, (sx, sy) in enumerate(_CORNERS):
        eye = np.array([sx * CORNER, sy * CORNER, CAMERA_HEIGHT]) + rng.normal(0.0, [60.0, 60.0, 40.0])
        target = np.array([0.0, 0.0, AIM_HEIGHT]) + rng.normal(0.0, [80.0, 80.0, 40.0])
        f = FOCAL_FRACTION * width * (1.0 + rng.normal(0.0, 0.01))
        cams.append(_camera(f"c{k + 1}", width, height, eye, target, f, rng, tsai))
    return cams


def _camera(name, width, height, eye, target, f, rng, tsai, lens=None) -> Camera:
    """Principal point, roll and lens drawn from ``rng`` (in this order; ``lens`` = (k1, k2, p1, p2) skips the
    lens draws), then the camera at ``eye`` looking at ``target`` with focal length ``f`` px."""
    cx = (width - 1) / 2.0 + rng.normal(0.0, 0.004 * width)
    cy = (height - 1) / 2.0 + rng.normal(0.0, 0.004 * height)
    # a small roll about the optical axis, as a hand-mounted camera has
    base = Camera.look_at(name, width, height, eye, target, f, cx=cx, cy=cy)
    roll = rodrigues(np.array([0.0, 0.0, rng.normal(0.0, math.radians(0.7))]))
    R = roll @ base.R
    t = -R @ eye
    k1 = -0.05 + rng.normal(0.0, 0.005) if lens is None else lens[0]
    if tsai:
        fmm = f * PIXEL_PITCH_MM
        return Camera.tsai(name, width, height, fmm, -k1 / fmm ** 2, cx, cy, 1.0, PIXEL_PITCH_MM, PIXEL_PITCH_MM,
                           R, t)
    rest = [0.01 + rng.normal(0.0, 0.002), rng.normal(0.0, 2e-4), rng.normal(0.0, 2e-4)] if lens is None \
        else list(lens[1:])
    K = [[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]]
    return Camera.opencv(name, width, height, K, [k1] + rest + [0.0], R, t)


def capture_volume(capture_radius: float = 1600.0) -> np.ndarray:
    """Points (mm) on the capture cylinder that a jittered camera must see: radius ``capture_radius + 300``,
    rings at heights 0, 1000 and 2000 mm, and its axis."""
    ph = np.linspace(0.0, 2.0 * math.pi, 36, endpoint=False)
    r = capture_radius + 300.0
    ring = np.stack([r * np.cos(ph), r * np.sin(ph)], axis=1)
    pts = [np.c_[ring, np.full(len(ph), z)] for z in (0.0, 1000.0, 2000.0)]
    return np.concatenate(pts + [np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 2000.0]])])


def jittered_rig(width: int = 1920, height: int = 1080, seed: int = 0, tsai: bool = False,
                 capture_radius: float = 1600.0) -> tuple[list[Camera], list[dict]]:
    """Four cameras ``c1..c4`` with varied placement (module docstring) and what was drawn for each
    (``center_mm``, ``height_mm``, ``distance_mm``, ``azimuth_deg``, ``target_mm``, ``focal_px``).

    The aim is the mean direction to the capture volume's points plus a random offset (sigma 150 mm at 3 m);
    the focal length is the largest that keeps every volume point 3% of the width inside the image (with the
    lens distortion), shrunk 3% at a time until it does.  Deterministic for a seed."""
    if int(width) < 8 or int(height) < 8:
        raise InputError(f"image size must be at least 8x8, got {width}x{height}", field="width")
    rng = np.random.default_rng([int(seed), 0x51D])
    vol = capture_volume(capture_radius)
    margin = 0.03 * width
    cams, info = [], []
    for k, (sx, sy) in enumerate(_CORNERS):
        az = math.atan2(sy, sx) + math.radians(rng.uniform(-15.0, 15.0))
        dist = rng.uniform(*JITTER_DISTANCE)
        hgt = rng.uniform(*JITTER_HEIGHT)
        eye = np.array([dist * math.cos(az), dist * math.sin(az), hgt])
        eye[:2] = np.clip(eye[:2], -(JITTER_ROOM_HALF - 150.0), JITTER_ROOM_HALF - 150.0)
        d = vol - eye
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        aim = d.mean(axis=0)
        target = eye + 3000.0 * aim / np.linalg.norm(aim) + rng.normal(0.0, 150.0, 3)
        lens = (-0.05 + rng.normal(0.0, 0.005), 0.01 + rng.normal(0.0, 0.002), rng.normal(0.0, 2e-4),
                rng.normal(0.0, 2e-4))
        state = rng.bit_generator.state
        # pinhole bound: |f x/z| <= half-width - margin (barrel distortion only pulls points inwards)
        probe = Camera.look_at("probe", width, height, eye, target, 1.0)
        pc = probe.to_camera(vol)
        if np.any(pc[:, 2] <= 1.0):
            raise InputError(f"camera c{k + 1}: the capture volume is not in front of it", field="rig")
        xn, yn = np.abs(pc[:, 0] / pc[:, 2]), np.abs(pc[:, 1] / pc[:, 2])
        f = 0.97 * min((0.5 * width - margin) / xn.max(), (0.5 * height - margin) / yn.max())
        for _ in range(60):
            rng.bit_generator.state = state                  # same principal point and roll at every try
            cam = _camera(f"c{k + 1}", width, height, eye, target, f, rng, tsai, lens)
            uv = cam.project(vol)
            if np.all(np.isfinite(uv)) and uv[:, 0].min() >= margin and uv[:, 0].max() <= width - 1 - margin \
                    and uv[:, 1].min() >= margin and uv[:, 1].max() <= height - 1 - margin:
                break
            f *= 0.97
        else:
            raise InputError(f"camera c{k + 1}: no focal length shows the whole capture volume", field="rig")
        cams.append(cam)
        info.append({"camera": cam.name, "center_mm": [round(float(v), 1) for v in eye],
                     "height_mm": round(float(hgt), 1), "distance_mm": round(float(np.hypot(*eye[:2])), 1),
                     "azimuth_deg": round(math.degrees(math.atan2(eye[1], eye[0])), 2),
                     "target_mm": [round(float(v), 1) for v in target], "focal_px": round(float(f), 2),
                     "lens_k1": round(float(lens[0]), 5)})
    return cams, info


def parse_calib_error(text) -> tuple[float, float]:
    """``(mm, deg)`` from ``"5mm"``, ``"0.5deg"``, ``"5mm,0.5deg"`` or a bare number (mm)."""
    if text is None:
        return 0.0, 0.0
    if isinstance(text, (int, float)):
        return float(text), 0.0
    mm = deg = 0.0
    for part in str(text).split(","):
        m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(mm|deg)?\s*", part)
        if not m:
            raise InputError(f"expected e.g. '5mm', '0.5deg' or '5mm,0.5deg', got {text!r}", field="calib-error")
        v = float(m.group(1))
        if m.group(2) == "deg":
            deg = v
        else:
            mm = v
    return mm, deg


def perturb_cameras(cameras, mm: float = 0.0, deg: float = 0.0, seed: int = 0) -> list[Camera]:
    """Cameras with calibration error: each camera centre moved by exactly ``mm`` (random direction) and its
    orientation turned by exactly ``deg`` about a random axis through the centre; intrinsics unchanged."""
    rng = np.random.default_rng([int(seed), 0xCA1B])
    out = []
    for c in cameras:
        d = rng.normal(size=3)
        d *= mm / np.linalg.norm(d)
        a = rng.normal(size=3)
        a *= math.radians(deg) / np.linalg.norm(a)
        R = rodrigues(a) @ c.R
        t = -R @ (c.center + d)
        if c.model == "opencv":
            out.append(Camera.opencv(c.name, c.width, c.height, c.K, c.dist, R, t, c.extra))
        else:
            out.append(Camera.tsai(c.name, c.width, c.height, c.f, c.kappa1, c.cx, c.cy, c.sx, c.dx, c.dy, R, t,
                                   c.extra))
    return out

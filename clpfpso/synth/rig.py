"""The synthetic studio: four calibrated cameras in a 6 m x 6 m room, and calibration error for tests.

Room: floor ``z = 0`` over ``|x|, |y| <= ROOM_HALF`` (mm), walls at ``x, y = +-ROOM_HALF`` up to ``ROOM_HEIGHT``.
Cameras (world mm, z up): one near each corner, ``CAMERA_HEIGHT`` up, aimed at a point above the room centre,
each jittered a little (seeded).  c1 and c2 sit in opposite corners and face each other along one diagonal;
c3 and c4 do the same along the other diagonal, so the first pair's viewing direction is perpendicular to the
second pair's (the layout of the paper's studio).  Focal length ``FOCAL_FRACTION * width`` pixels (about 95
degrees horizontal field of view): a subject anywhere within 2 m of the centre is fully visible in every
view.  OpenCV cameras get a small barrel distortion (k1 about -0.05); Tsai cameras the equivalent kappa1 on a
3 um-pitch sensor.
"""
from __future__ import annotations

import math
import re

import numpy as np

from clpfpso.camera import Camera, rodrigues
from clpfpso.errors import InputError

__all__ = ["ROOM_HALF", "ROOM_HEIGHT", "CAMERA_HEIGHT", "FOCAL_FRACTION", "default_rig", "perturb_cameras",
           "parse_calib_error"]

ROOM_HALF = 3000.0
ROOM_HEIGHT = 3000.0
CAMERA_HEIGHT = 2500.0
CORNER = 2800.0            # camera x/y distance from the centre (just inside the corner)
AIM_HEIGHT = 850.0         # cameras look at a point this high above the room centre (the walker's middle)
FOCAL_FRACTION = 0.46
PIXEL_PITCH_MM = 0.003     # Tsai sensor pitch


def default_rig(width: int = 1920, height: int = 1080, seed: int = 0, tsai: bool = False) -> list[Camera]:
    """The four studio cameras ``c1..c4`` for ``width x height`` images (module docstring); deterministic."""
    if int(width) < 8 or int(height) < 8:
        raise InputError(f"image size must be at least 8x8, got {width}x{height}", field="width")
    rng = np.random.default_rng([int(seed), 0x51C])
    corners = [(-1, -1), (1, 1), (-1, 1), (1, -1)]     # c1 <-> c2 on one diagonal, c3 <-> c4 on the other
    cams = []
    for k, (sx, sy) in enumerate(corners):
        eye = np.array([sx * CORNER, sy * CORNER, CAMERA_HEIGHT]) + rng.normal(0.0, [60.0, 60.0, 40.0])
        target = np.array([0.0, 0.0, AIM_HEIGHT]) + rng.normal(0.0, [80.0, 80.0, 40.0])
        f = FOCAL_FRACTION * width * (1.0 + rng.normal(0.0, 0.01))
        cx = (width - 1) / 2.0 + rng.normal(0.0, 0.004 * width)
        cy = (height - 1) / 2.0 + rng.normal(0.0, 0.004 * height)
        # a small roll about the optical axis, as a hand-mounted camera has
        base = Camera.look_at(f"c{k + 1}", width, height, eye, target, f, cx=cx, cy=cy)
        roll = rodrigues(np.array([0.0, 0.0, rng.normal(0.0, math.radians(0.7))]))
        R = roll @ base.R
        t = -R @ eye
        k1 = -0.05 + rng.normal(0.0, 0.005)
        if tsai:
            fmm = f * PIXEL_PITCH_MM
            cams.append(Camera.tsai(f"c{k + 1}", width, height, fmm, -k1 / fmm ** 2, cx, cy, 1.0, PIXEL_PITCH_MM,
                                    PIXEL_PITCH_MM, R, t))
        else:
            dist = [k1, 0.01 + rng.normal(0.0, 0.002), rng.normal(0.0, 2e-4), rng.normal(0.0, 2e-4), 0.0]
            K = [[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]]
            cams.append(Camera.opencv(f"c{k + 1}", width, height, K, dist, R, t))
    return cams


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

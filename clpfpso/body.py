"""Articulated body model: 11 truncated cones on a kinematic chain with 26 degrees of freedom.

Everything is in millimetres and radians; the world frame is right-handed with z up.
The device twin of :meth:`BodyModel.forward` is ``body_forward`` in ``clpfpso/cl/kinematics.cl``; its numpy oracle
is :func:`forward_packed` (also exposed through ``clpfpso.reference``).

Segments (CONTRIBUTING.md order) and what their endpoints are
------------------------------------------------------------
======  ==========================  ============================
index   segment                     A (base, radius r1) -> B (top, radius r2)
======  ==========================  ============================
0       ``pelvis``                  root (hip midpoint) -> waist
1       ``torso``                   waist -> thorax (base of neck)
2       ``head``                    thorax -> top of head
3, 4    ``luarm``, ``llarm``        lshoulder -> lelbow -> lwrist
5, 6    ``ruarm``, ``rlarm``        rshoulder -> relbow -> rwrist
7, 8    ``luleg``, ``llleg``        lhip -> lknee -> lankle
9, 10   ``ruleg``, ``rlleg``        rhip -> rknee -> rankle
======  ==========================  ============================

The 15 joints are endpoints of these segments (:data:`JOINT_ENDPOINTS`), so joints and cones always agree.

Frames and the zero pose
------------------------
Every body frame has x = the subject's forward, y = the subject's left, z = up (along the spine).  In the zero
pose (state = 0 apart from the pelvis position) the subject stands upright facing world +x, arms hanging straight
down beside the body, legs straight down, head straight up.  ``R @ v`` maps a frame's local vector to its parent.

DOF (index: name, meaning, positive direction)
----------------------------------------------
* 0-2 ``pelvis_x/y/z``: the root (midpoint of the hip joints) in world mm.
* 3-5 ``pelvis_yaw/pitch/roll``: ``R_pelvis = Rz(yaw) Ry(pitch) Rx(roll)`` (intrinsic z-y'-x'').  yaw > 0 turns
  the subject to its left (counter-clockwise seen from above; heading = yaw, 0 faces +x); pitch > 0 tilts the
  pelvis forward; roll > 0 tilts it toward the subject's right.  Gimbal lock would be at pitch = +-90 deg (lying
  down), outside the limits.  Yaw is unwrapped (a turning subject's yaw keeps counting turns) and limited to
  +-64 pi, 32 turns either way, only so that it stays a float32 angle with sub-0.001 deg steps; +-4 pi, the old
  limit, clamped a pirouette or a dance that turns one way within seconds.
* 6-8 ``torso_flexion/lateral/twist``: the torso rotates about the waist, ``R_torso = R_pelvis Ry(flex)
  Rx(lateral) Rz(twist)``; flexion > 0 bends forward, lateral > 0 leans to the subject's right, twist > 0 turns
  the chest to the subject's left.  The middle (lock) angle is the lateral bend, limited to +-0.6 rad.
* 9 ``head_flexion``: ``R_head = R_torso Ry(flex)`` about the base of the neck; > 0 nods forward.
* 10-12 / 14-16 ``l/rshoulder_abduction/flexion/rotation`` and 18-20 / 22-24 ``l/rhip_...``: ball joints
  parametrised by a rotation vector (axis * angle, exponential map) in the parent frame (torso for shoulders,
  pelvis for hips), written in anatomical components: a single non-zero component is exactly that anatomical
  rotation by that angle, combinations rotate about the combined axis.  abduction > 0 moves the limb away from
  the midline (sideways, outward), flexion > 0 moves it forward, rotation > 0 is external (lateral) rotation
  about the limb's own axis.  The rotation vector of a left limb is (abduction, -flexion, rotation); a right limb
  uses the mirror image (-abduction, -flexion, -rotation) so that equal values give mirror-symmetric poses.  The
  exponential map has no gimbal lock: it is smooth, and a small change is a small motion, everywhere inside
  |w| < 2 pi, which contains the whole box of limits.
* 13 / 17 ``l/relbow_flexion`` (rotation of the forearm about the upper arm's -y axis) and 21 / 25
  ``l/rknee_flexion`` (shank about the thigh's +y axis): one-sided, 0 = straight limb, > 0 bends; the forearm
  swings forward (anterior), the shank backward (posterior), as anatomy allows.

States are rows of 26 values in this order; ``forward``/``joints`` take ``(n, 26)`` or a single ``(26,)`` state
(which gives a leading axis of 1: shapes never depend on how the input was spelled).  A row with any non-finite
value gives all-NaN endpoints for that row (both here and on the device), so a bad state is never half drawn.

Dimensions (``BodyModel.dims``, millimetres)
--------------------------------------------
``hip_width`` (between hip joint centres), ``pelvis_length`` (root to waist), ``torso_length`` (waist to
thorax), ``head_length`` (thorax to top of head), ``shoulder_width`` (between shoulder joint centres),
``shoulder_drop`` and ``shoulder_forward`` (the shoulder midpoint below / in front of the thorax, in the torso
frame; these two may be zero or negative), ``<segment>_length`` for the eight limb segments, and
``<segment>_r1`` / ``<segment>_r2`` for all 11 segments.  The default is an adult of 1.75 m (standing root height
915 mm with a 75 mm ankle height that the model does not represent).

Packed layout (``BodyModel.packed()``, float32, read by kinematics.cl and fused kernels)
---------------------------------------------------------------------------------------
``[0]`` hip_width/2, ``[1]`` pelvis_length, ``[2]`` torso_length, ``[3]`` head_length, ``[4]`` shoulder_width/2,
``[5]`` shoulder_drop, ``[6]`` shoulder_forward, ``[7:15]`` limb lengths luarm, llarm, ruarm, rlarm, luleg, llleg,
ruleg, rlleg, ``[15]`` 0, ``[16 + 2 s]`` / ``[17 + 2 s]`` r1 / r2 of segment s, ``[38]`` the skirt hem
(:attr:`BodyModel.skirt_hem`, 0: no skirt), ``[39]`` the skirt cone's hem radius (:attr:`BodyModel.skirt_flare`, 0:
the flat panel); 40 floats in all (:data:`PACKED_SIZE`, offsets
:data:`PACKED_RADII`, :data:`PACKED_HEM` etc.).

Skirt panel: clothes that hang between the legs (a skirt, a dress, a long coat) make a silhouette that no pose
of the cones explains: the fitness then prefers legs spread to the garment's outline (bench/accuracy.py, dressed
subjects).  ``skirt_hem`` h in (0, :data:`SKIRT_HEM_MAX`] adds one flat panel to what the fitness draws: the
quad between the two hip joints and a point on each leg's axis, h of the way down the thigh (h <= 1: hip + h
(knee - hip)) or 1 - h past the knee down the shank (h > 1: knee + (h - 1) (ankle - knee)).  It moves with the
legs (a skirt drapes from the hips over both thighs), adds no DOF, and is drawn only by the fitness (the joints
and the kinematics are unchanged).  :func:`clpfpso.shape.estimate_shape` picks it from the start frame's
silhouettes when asked to (``shape="skirt"``); 0 (the default) draws nothing: the record's panel slot stays
empty.

Skirt cone: the panel above widens as the legs spread (its corners are on the legs), so a wide garment still
pays the fitness to splay the legs into its outline (the dressed run's legs were spread across the dress).
``skirt_flare`` R > 0 (mm, with ``skirt_hem`` h > 0) draws in the panel's slot a truncated cone that hangs from
the hips instead: from the hips' midpoint, with the hips' half distance plus the thighs' mean r1 as its top
radius and R at its hem, along the pelvis's down axis plus the thighs' mean direction (a skirt falls from the
waist over the thighs), as long as h of the thighs (h <= 1) or the thighs and h - 1 of the shanks (h > 1).
Legs spread or together under it draw the same garment, so what decides them is what shows below the hem.
clpfpso/cl/fitness_project.cl "Skirt cone" is the definition; ``reference.skirt_cone_axis`` its twin.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Mapping

import numpy as np

from clpfpso.errors import InputError

__all__ = [
    "BodyModel", "SEGMENT_NAMES", "SEGMENT_PARENT", "JOINT_NAMES", "DOF_NAMES", "JOINT_ENDPOINTS", "LOWER", "UPPER",
    "DEFAULT_DIMS", "PACKED_SIZE", "PACKED_LIMBS", "PACKED_RADII", "PACKED_HEM", "PACKED_FLARE", "SKIRT_HEM_MAX",
    "SKIRT_FLARE_MAX", "forward_packed",
    "forward_on_device", "validate_skirt_hem",
]

from .layout import NDOF as N_DOF  # noqa: E402  (one source: clpfpso/layout.py)
from .layout import NSEG as N_SEGMENTS  # noqa: E402
N_JOINTS = 15

SEGMENT_NAMES = ("pelvis", "torso", "head", "luarm", "llarm", "ruarm", "rlarm", "luleg", "llleg", "ruleg", "rlleg")
# the segment each one hangs from (-1: the root): torso, legs on the pelvis; head, upper arms on the torso; the
# lower limbs on the upper ones (raster.cl FIT_SEG_PARENT: the parts that meet at a joint)
SEGMENT_PARENT = (-1, 0, 1, 1, 3, 1, 5, 0, 7, 0, 9)
JOINT_NAMES = ("pelvis", "thorax", "head", "lshoulder", "lelbow", "lwrist", "rshoulder", "relbow", "rwrist",
               "lhip", "lknee", "lankle", "rhip", "rknee", "rankle")
# (segment index, 0 = A / 1 = B) of every joint: joints are segment endpoints, never computed separately.
JOINT_ENDPOINTS = ((0, 0), (1, 1), (2, 1), (3, 0), (3, 1), (4, 1), (5, 0), (5, 1), (6, 1),
                   (7, 0), (7, 1), (8, 1), (9, 0), (9, 1), (10, 1))
LIMB_SEGMENTS = ("luarm", "llarm", "ruarm", "rlarm", "luleg", "llleg", "ruleg", "rlleg")

_PI = math.pi
# turns of the unwrapped yaw either way (module docstring): 32 keeps float32 steps at 2e-5 rad (1e-3 deg)
_YAW_TURNS = 32
# name, lower, upper (rad; mm for translations).  Anatomical ranges of motion (AAOS tables: Greene & Heckman,
# "The Clinical Measurement of Joint Motion", 1994), rounded and slightly widened so real subjects are not
# clipped; hips and knees use the passive ranges (Kapandji, "The Physiology of the Joints", vol. 2: hip flexion
# 140 deg with the knee bent, knee flexion 160 deg, hip rotation ~60 deg), which a kneel, a squat or a kick
# reaches.  The pelvis roll (the last Euler angle) is free: a side kick or a cartwheel tilts the pelvis far
# beyond anatomy, and only the pitch (the middle angle) has a singularity, kept outside the limits.
_DOF_TABLE = (
    ("pelvis_x", -20000.0, 20000.0), ("pelvis_y", -20000.0, 20000.0), ("pelvis_z", -20000.0, 20000.0),
    ("pelvis_yaw", -_YAW_TURNS * 2 * _PI, _YAW_TURNS * 2 * _PI),
    ("pelvis_pitch", -1.0, 1.4), ("pelvis_roll", -_PI, _PI),
    ("torso_flexion", -0.5, 1.6), ("torso_lateral", -0.6, 0.6), ("torso_twist", -0.8, 0.8),
    ("head_flexion", -1.0, 0.9),
    ("lshoulder_abduction", -0.6, 3.0), ("lshoulder_flexion", -1.0, 3.0), ("lshoulder_rotation", -1.5, 1.5),
    ("lelbow_flexion", 0.0, 2.6),
    ("rshoulder_abduction", -0.6, 3.0), ("rshoulder_flexion", -1.0, 3.0), ("rshoulder_rotation", -1.5, 1.5),
    ("relbow_flexion", 0.0, 2.6),
    ("lhip_abduction", -0.5, 1.05), ("lhip_flexion", -0.5, 2.45), ("lhip_rotation", -1.05, 1.05),
    ("lknee_flexion", 0.0, 2.8),
    ("rhip_abduction", -0.5, 1.05), ("rhip_flexion", -0.5, 2.45), ("rhip_rotation", -1.05, 1.05),
    ("rknee_flexion", 0.0, 2.8),
)
DOF_NAMES = tuple(r[0] for r in _DOF_TABLE)
LOWER = np.array([r[1] for r in _DOF_TABLE], dtype=np.float64)
UPPER = np.array([r[2] for r in _DOF_TABLE], dtype=np.float64)
LOWER.setflags(write=False)
UPPER.setflags(write=False)

# Typical RMS rates of change, per second (mm/s, rad/s); motion_sigma divides by fps.
# Translation: walking ~1.2 m/s horizontally, ~0.3 m/s vertical bounce (+-25 mm at 2 steps/s).  Arm swing +-30 deg
# and hip swing +-25 deg at ~1 Hz (peak ~3 rad/s); the knee sweeps 0-60 deg in ~0.3 s of swing phase; torso sway a
# few degrees at the stride frequency.  The pelvis orientation is set for everyday motion beyond walking: a walk
# turns at ~90 deg/s, but a pivot, a spin or a dance turns at 300-500 deg/s (the spin and dance clips of the motion
# test set peak at 350 and 540 deg/s) and a kick rolls the pelvis ~1.9 rad in 0.3 s, so yaw 6 rad/s (340 deg/s) and
# pitch / roll 1.5 rad/s.  Measured (PF-PSO 300x10, 2-core PoCL, 2 seeds, bench/results/accuracy-s6*): against the
# walking rates (yaw 1.6, pitch / roll 0.6) the mean error over the nine everyday motions fell 215 -> 186 mm on
# nine subjects, 144 -> 135 on one subject and 155 -> 148 on the nine without loose clothes; yaw 4 / 6 / 8 alone
# gave 200 / 192 / 194 mm on the nine subjects.
_MOTION_RATES = np.array([
    1200.0, 1200.0, 300.0, 6.0, 1.5, 1.5,
    0.6, 0.5, 1.0, 1.0,
    1.0, 2.0, 1.0, 2.0,
    1.0, 2.0, 1.0, 2.0,
    0.5, 2.0, 0.5, 3.5,
    0.5, 2.0, 0.5, 3.5,
])

_LENGTH_KEYS = ("hip_width", "pelvis_length", "torso_length", "head_length", "shoulder_width")
_SIGNED_KEYS = ("shoulder_drop", "shoulder_forward")
_LIMB_KEYS = tuple(f"{s}_length" for s in LIMB_SEGMENTS)
_RADIUS_KEYS = tuple(f"{s}_r{k}" for s in SEGMENT_NAMES for k in (1, 2))
DIM_KEYS = _LENGTH_KEYS + _SIGNED_KEYS + _LIMB_KEYS + _RADIUS_KEYS

_DEFAULT_RADII = {"pelvis": (140.0, 130.0), "torso": (125.0, 150.0), "head": (55.0, 90.0),
                  "uarm": (50.0, 40.0), "larm": (40.0, 30.0), "uleg": (80.0, 55.0), "lleg": (55.0, 40.0)}
DEFAULT_DIMS: dict[str, float] = {
    "hip_width": 200.0, "pelvis_length": 130.0, "torso_length": 435.0, "head_length": 270.0,
    "shoulder_width": 360.0, "shoulder_drop": 40.0, "shoulder_forward": 0.0,
    **{f"{s}_length": {"uarm": 300.0, "larm": 250.0, "uleg": 420.0, "lleg": 420.0}[s[1:]] for s in LIMB_SEGMENTS},
    **{f"{s}_r{k + 1}": _DEFAULT_RADII[s if s in _DEFAULT_RADII else s[1:]][k] for s in SEGMENT_NAMES
       for k in (0, 1)},
}
# The model ends at the ankle joints; stature adds the ankle height, a fixed fraction of stature (75 mm of 1.75 m).
ANKLE_FRACTION = 75.0 / 1750.0
_STATURE_RANGE = (300.0, 3500.0)  # mm; outside it the numbers are almost surely not millimetres

PACKED_SIZE = 40
PACKED_LIMBS = 7
PACKED_RADII = 16
PACKED_HEM = 38        # kinematics.cl BODY_HEM
PACKED_FLARE = 39      # kinematics.cl BODY_FLARE
SKIRT_HEM_MAX = 2.0    # the hem at the ankles
SKIRT_FLARE_MAX = 1500.0  # mm: a hem 3 m across


# ---- rotations (vectorised over a leading axis, float64) -----------------------------------------------------
def _rot_axis(angle: np.ndarray, axis: int) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def _sinc(x: np.ndarray) -> np.ndarray:
    """sin(x)/x, with the Taylor series near 0 (the kernel uses the same split)."""
    small = np.abs(x) < 1e-3
    xs = np.where(small, 1.0, x)
    return np.where(small, 1.0 - x * x / 6.0 + x ** 4 / 120.0, np.sin(xs) / xs)


def _rotvec(w: np.ndarray) -> np.ndarray:
    """Rodrigues: (n, 3) rotation vectors -> (n, 3, 3), R = I + sinc(t) [w]x + 0.5 sinc(t/2)^2 [w]x^2.

    The half-angle form of (1 - cos t)/t^2 has no cancellation for small t."""
    t = np.sqrt(np.sum(w * w, axis=-1))
    a = _sinc(t)
    b = 0.5 * _sinc(0.5 * t) ** 2
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -w[..., 2], w[..., 1]
    K[..., 1, 0], K[..., 1, 2] = w[..., 2], -w[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -w[..., 1], w[..., 0]
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def _limb_rotvec(x3: np.ndarray, right: bool) -> np.ndarray:
    """Anatomical (abduction, flexion, rotation) -> rotation vector in the parent frame (see module doc)."""
    abd, flex, rot = x3[..., 0], x3[..., 1], x3[..., 2]
    if right:
        return np.stack([-abd, -flex, -rot], axis=-1)
    return np.stack([abd, -flex, rot], axis=-1)


def _limb_anatomical(w: np.ndarray, right: bool) -> np.ndarray:
    """Inverse of :func:`_limb_rotvec`."""
    if right:
        return np.array([-w[0], -w[1], -w[2]])
    return np.array([w[0], -w[1], w[2]])


# ---- forward kinematics ------------------------------------------------------------------------------------------
def _geometry_from_packed(packed: np.ndarray) -> np.ndarray:
    p = np.asarray(packed, dtype=np.float64).reshape(-1)
    if p.size != PACKED_SIZE:
        raise ValueError(f"packed body has {p.size} values, expected {PACKED_SIZE}")
    return p


def _trunk(x: np.ndarray, g: np.ndarray):
    """The trunk of ``(n, 26)`` states for body geometry ``g``: ``((root, waist, thorax, head), chains)``, each
    point (n, 3); ``chains`` per limb (left arm, right arm, left leg, right leg): (parent rotation (n, 3, 3),
    attachment point (n, 3), first DOF, right side, bend sign, upper segment, limb-length index).  Bend sign:
    elbows flex about the upper arm's -y (forearm forward), knees about +y (shank backward)."""
    hh, pl, tl, hl, sh, drop, fwd = g[:7]
    Rp = _rot_axis(x[:, 3], 2) @ _rot_axis(x[:, 4], 1) @ _rot_axis(x[:, 5], 0)
    Rt = Rp @ _rot_axis(x[:, 6], 1) @ _rot_axis(x[:, 7], 0) @ _rot_axis(x[:, 8], 2)
    Rh = Rt @ _rot_axis(x[:, 9], 1)
    root = x[:, 0:3]
    waist = root + pl * Rp[:, :, 2]
    thorax = waist + tl * Rt[:, :, 2]
    head = thorax + hl * Rh[:, :, 2]
    chains = (
        (Rt, thorax + Rt @ np.array([fwd, sh, -drop]), 10, False, -1.0, 3, 0),
        (Rt, thorax + Rt @ np.array([fwd, -sh, -drop]), 14, True, -1.0, 5, 2),
        (Rp, root + hh * Rp[:, :, 1], 18, False, 1.0, 7, 4),
        (Rp, root - hh * Rp[:, :, 1], 22, True, 1.0, 9, 6),
    )
    return (root, waist, thorax, head), chains


def forward_packed(states: np.ndarray, packed: np.ndarray) -> np.ndarray:
    """Segment endpoints ``(n, 11, 2, 3)`` float64 of ``(n, 26)`` states for a packed body (float64 maths).

    This is the numpy oracle of ``forward_kernel``/``body_forward`` and the core of :meth:`BodyModel.forward`.
    Rows with any non-finite value come out all-NaN."""
    g = _geometry_from_packed(packed)
    x = np.asarray(states, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != N_DOF:
        raise InputError(f"states must have shape (n, {N_DOF}), got {x.shape}", field="states")
    n = x.shape[0]
    L = g[PACKED_LIMBS:PACKED_LIMBS + 8]
    (root, waist, thorax, head), chains = _trunk(x, g)

    E = np.empty((n, N_SEGMENTS, 2, 3))
    E[:, 0, 0], E[:, 0, 1] = root, waist
    E[:, 1, 0], E[:, 1, 1] = waist, thorax
    E[:, 2, 0], E[:, 2, 1] = thorax, head
    for Rparent, top, d, right, bend, s, li in chains:
        Ru = Rparent @ _rotvec(_limb_rotvec(x[:, d:d + 3], right))
        mid = top - L[li] * Ru[:, :, 2]
        Rl = Ru @ _rot_axis(bend * x[:, d + 3], 1)
        end = mid - L[li + 1] * Rl[:, :, 2]
        E[:, s, 0], E[:, s, 1] = top, mid
        E[:, s + 1, 0], E[:, s + 1, 1] = mid, end

    bad = ~np.all(np.isfinite(x), axis=1)
    if bad.any():
        E[bad] = np.nan
    return E


def _validate_dims(d, path, prefix: str, partial: bool) -> dict[str, float]:
    if not isinstance(d, Mapping):
        raise InputError(f"expected an object of named dimensions (mm), got {type(d).__name__}",
                         path=path, field=prefix.rstrip(".") or None)
    unknown = sorted(set(d) - set(DIM_KEYS))
    if unknown:
        raise InputError(f"unknown body dimension(s) {', '.join(map(str, unknown))}; known: {', '.join(DIM_KEYS)}",
                         path=path, field=prefix + str(unknown[0]))
    if not partial:
        missing = [k for k in DIM_KEYS if k not in d]
        if missing:
            raise InputError(f"missing body dimension(s) {', '.join(missing)}", path=path, field=prefix + missing[0])
    out = {}
    for k, v in d.items():
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise InputError(f"must be a number (mm), got {v!r}", path=path, field=prefix + k)
        v = float(v)
        if not math.isfinite(v):
            raise InputError(f"must be finite, got {v!r}", path=path, field=prefix + k)
        if k not in _SIGNED_KEYS and v <= 0.0:
            raise InputError(f"must be positive (mm), got {v!r}", path=path, field=prefix + k)
        out[k] = v
    return out


def validate_skirt_hem(h, path=None, field: str = "skirt_hem") -> float:
    """``h`` as a float when it is a skirt panel hem (a number in [0, SKIRT_HEM_MAX]), else InputError."""
    if isinstance(h, bool) or not isinstance(h, (int, float, np.integer, np.floating)) or not math.isfinite(h) \
            or not 0.0 <= float(h) <= SKIRT_HEM_MAX:
        raise InputError(f"must be a number in [0, {SKIRT_HEM_MAX:g}] (0: no skirt panel), got {h!r}", path=path,
                         field=field)
    return float(h)


def validate_skirt_flare(r, hem: float, path=None, field: str = "skirt_flare") -> float:
    """``r`` as a float when it is a skirt cone's hem radius (mm in [0, SKIRT_FLARE_MAX], and 0 unless the hem
    ``hem`` > 0), else InputError."""
    if isinstance(r, bool) or not isinstance(r, (int, float, np.integer, np.floating)) or not math.isfinite(r) \
            or not 0.0 <= float(r) <= SKIRT_FLARE_MAX:
        raise InputError(f"must be a hem radius in [0, {SKIRT_FLARE_MAX:g}] mm (0: the flat skirt panel), got {r!r}",
                         path=path, field=field)
    if float(r) > 0 and not hem > 0:
        raise InputError(f"a skirt cone ({r!r} mm) needs a skirt_hem > 0 (its length)", path=path, field=field)
    return float(r)


def _stature(dims: Mapping[str, float]) -> float:
    leg = 0.5 * (dims["luleg_length"] + dims["llleg_length"] + dims["ruleg_length"] + dims["rlleg_length"])
    modelled = leg + dims["pelvis_length"] + dims["torso_length"] + dims["head_length"]
    return modelled / (1.0 - ANKLE_FRACTION)


class BodyModel:
    """The 11-cone, 26-DOF body (see the module docstring for every convention).

    ``BodyModel(dims=None, *, skirt_hem=0.0, skirt_flare=0.0)``: ``dims`` overrides any subset of
    :data:`DEFAULT_DIMS` (mm); unknown names, non-numbers, non-finite values or non-positive sizes raise
    :class:`~clpfpso.errors.InputError`, and so does a stature outside 0.3-3.5 m (numbers that are not
    millimetres).  ``skirt_hem``: the skirt panel the fitness draws between the legs (module docstring), 0 for
    none; ``skirt_flare`` > 0 makes it the skirt cone with that hem radius (mm).  Instances are immutable.
    """

    segment_names = SEGMENT_NAMES
    joint_names = JOINT_NAMES
    dof_names = DOF_NAMES
    lower = LOWER
    upper = UPPER
    n_dof = N_DOF

    def __init__(self, dims: Mapping[str, float] | None = None, *, skirt_hem: float = 0.0, skirt_flare: float = 0.0,
                 _path=None, _prefix: str = "dims."):
        self._skirt_hem = validate_skirt_hem(skirt_hem, _path)
        self._skirt_flare = validate_skirt_flare(skirt_flare, self._skirt_hem, _path)
        merged = dict(DEFAULT_DIMS)
        if dims is not None:
            merged.update(_validate_dims(dims, _path, _prefix, partial=True))
        self._dims = {k: merged[k] for k in DIM_KEYS}
        st = _stature(self._dims)
        if not (_STATURE_RANGE[0] <= st <= _STATURE_RANGE[1]):
            raise InputError(f"the dimensions give a stature of {st:.1f} mm, outside {_STATURE_RANGE[0]:.0f}-"
                             f"{_STATURE_RANGE[1]:.0f} mm: body dimensions must be in millimetres",
                             path=_path, field=_prefix.rstrip("."))
        self._packed64 = self._pack()

    # ---- description ----------------------------------------------------------------------------------------
    @property
    def dims(self) -> dict[str, float]:
        """A copy of the named dimensions (mm)."""
        return dict(self._dims)

    @property
    def skirt_hem(self) -> float:
        """The skirt panel's hem (module docstring "Skirt panel"); 0: none."""
        return self._skirt_hem

    @property
    def skirt_flare(self) -> float:
        """The skirt cone's hem radius in mm (module docstring "Skirt cone"); 0: the flat panel (or none)."""
        return self._skirt_flare

    def with_skirt(self, hem: float, flare: float = 0.0) -> "BodyModel":
        """This body with the skirt panel's hem at ``hem`` (0: none), a skirt cone with hem radius ``flare`` mm
        when ``flare`` > 0."""
        return BodyModel(self._dims, skirt_hem=hem, skirt_flare=flare)

    @property
    def radii(self) -> np.ndarray:
        """``(11, 2)`` float64: r1 (at A) and r2 (at B) of every segment, mm."""
        return np.array([[self._dims[f"{s}_r1"], self._dims[f"{s}_r2"]] for s in SEGMENT_NAMES])

    @property
    def segment_lengths(self) -> np.ndarray:
        """``(11,)`` |B - A| of every segment, the same for every state."""
        d = self._dims
        return np.array([d["pelvis_length"], d["torso_length"], d["head_length"]]
                        + [d[k] for k in _LIMB_KEYS])

    @property
    def stature(self) -> float:
        """Standing height (mm): legs + pelvis + torso + head, plus the unmodelled ankle height."""
        return _stature(self._dims)

    @property
    def standing_height(self) -> float:
        """Height of the root above the floor when standing in the zero pose (mm)."""
        d = self._dims
        leg = max(d["luleg_length"] + d["llleg_length"], d["ruleg_length"] + d["rlleg_length"])
        return leg + ANKLE_FRACTION * self.stature

    def __repr__(self) -> str:
        skirt = f", skirt hem {self._skirt_hem:g}" if self._skirt_hem else ""
        skirt += f" cone {self._skirt_flare:g} mm" if self._skirt_flare else ""
        return f"<clpfpso.BodyModel stature {self.stature:.0f} mm{skirt}>"

    def __eq__(self, other) -> bool:
        return (isinstance(other, BodyModel) and self._dims == other._dims
                and self._skirt_hem == other._skirt_hem and self._skirt_flare == other._skirt_flare)

    def __hash__(self) -> int:
        return hash(tuple(self._dims.values()) + (self._skirt_hem, self._skirt_flare))

    # ---- serialisation ------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """``{"dims": {...}}`` (and ``"skirt_hem"`` when there is a skirt panel, ``"skirt_flare"`` when it is a
        cone): a sequence's body.json."""
        return {"dims": self.dims, **({"skirt_hem": self._skirt_hem} if self._skirt_hem else {}),
                **({"skirt_flare": self._skirt_flare} if self._skirt_flare else {})}

    @classmethod
    def from_dict(cls, d, path=None) -> "BodyModel":
        """Inverse of :meth:`to_dict`.  Every dimension must be present; errors name ``path`` and the field."""
        if not isinstance(d, Mapping):
            raise InputError(f"expected a JSON object with a 'dims' object, got {type(d).__name__}", path=path)
        extra = sorted(set(d) - {"dims", "skirt_hem", "skirt_flare"})
        if extra:
            raise InputError(f"unknown key(s) {', '.join(map(str, extra))}; a body file holds 'dims' and "
                             "optionally 'skirt_hem' and 'skirt_flare'", path=path, field=str(extra[0]))
        if "dims" not in d:
            raise InputError("missing 'dims' object", path=path, field="dims")
        dims = _validate_dims(d["dims"], path, "dims.", partial=False)
        return cls(dims, skirt_hem=d.get("skirt_hem", 0.0), skirt_flare=d.get("skirt_flare", 0.0), _path=path)

    def save(self, path) -> None:
        """Write :meth:`to_dict` as JSON (a sequence's body.json)."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2, sort_keys=False) + "\n", encoding="utf-8")

    @classmethod
    def load(cls, path) -> "BodyModel":
        """Read a body.json written by :meth:`save`; any problem raises InputError naming the file."""
        try:
            text = Path(path).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise InputError(f"cannot read body file: {getattr(e, 'strerror', None) or e}", path=path) from None
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise InputError(f"not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})", path=path) from None
        except (ValueError, RecursionError) as e:  # > 4300 digits, too deep
            raise InputError(f"not usable JSON: {str(e)[:120]}", path=path) from None
        return cls.from_dict(d, path=path)

    # ---- device layout ------------------------------------------------------------------------------------
    def _pack(self) -> np.ndarray:
        d = self._dims
        p = np.zeros(PACKED_SIZE)
        p[:7] = [0.5 * d["hip_width"], d["pelvis_length"], d["torso_length"], d["head_length"],
                 0.5 * d["shoulder_width"], d["shoulder_drop"], d["shoulder_forward"]]
        p[PACKED_LIMBS:PACKED_LIMBS + 8] = [d[k] for k in _LIMB_KEYS]
        p[PACKED_RADII:PACKED_RADII + 2 * N_SEGMENTS] = self.radii.reshape(-1)
        p[PACKED_HEM] = self._skirt_hem
        p[PACKED_FLARE] = self._skirt_flare
        p.setflags(write=False)
        return p

    def packed(self) -> np.ndarray:
        """float32 ``(40,)`` parameter block for kinematics.cl (layout in the module docstring)."""
        return self._packed64.astype(np.float32)

    # ---- kinematics ---------------------------------------------------------------------------------------
    @staticmethod
    def _as_states(states) -> np.ndarray:
        x = np.asarray(states, dtype=np.float64)
        if x.ndim == 1:
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != N_DOF:
            raise InputError(f"states must have shape ({N_DOF},) or (n, {N_DOF}), got {np.shape(states)}",
                             field="states")
        return x

    def forward(self, states) -> np.ndarray:
        """Segment endpoints ``(n, 11, 2, 3)`` float64 (mm, world); ``[:, s, 0]`` = A, ``[:, s, 1]`` = B.

        ``states``: ``(n, 26)`` or one ``(26,)`` state (-> n = 1)."""
        return forward_packed(self._as_states(states), self._packed64)

    def joints(self, states) -> np.ndarray:
        """The 15 joints ``(n, 15, 3)`` float64 in :data:`JOINT_NAMES` order (endpoints of the segments)."""
        E = self.forward(states)
        seg, end = zip(*JOINT_ENDPOINTS)
        return E[:, list(seg), list(end)]

    def limb_parents(self, state) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per limb (left arm, right arm, left leg, right leg) of one state: ``(R, top)``, the rotation (3, 3)
        of the segment it hangs from (torso, pelvis) and its attachment point (3,) mm.  A limb's joints are
        ``top + R @ d``, ``d`` their offsets from the attachment point at the same limb angles and zero pelvis and
        torso angles (where R = I): the limb's shape depends on its own 4 DOFs only."""
        x = self._as_states(state)[:1].astype(np.float64)
        _, chains = _trunk(x, _geometry_from_packed(self._packed64))
        return [(R[0], top[0]) for R, top, *_ in chains]

    def neutral_state(self, position=(0.0, 0.0), heading: float = 0.0) -> np.ndarray:
        """The zero pose at ``position`` facing ``heading`` (rad, 0 = world +x, counter-clockwise).

        ``position``: the root ``(x, y, z)`` in mm, or ``(x, y)`` to stand on the floor z = 0 (root at
        :attr:`standing_height`)."""
        p = np.asarray(position, dtype=np.float64).reshape(-1)
        if p.size == 2:
            p = np.array([p[0], p[1], self.standing_height])
        if p.size != 3 or not np.all(np.isfinite(p)):
            raise InputError(f"position must be 2 or 3 finite numbers, got {position!r}", field="position")
        if not math.isfinite(heading):
            raise InputError(f"heading must be finite, got {heading!r}", field="heading")
        x = np.zeros(N_DOF)
        x[0:3], x[3] = p, heading
        return x

    def clip(self, states) -> np.ndarray:
        """States clipped to [lower, upper] (same shape as given)."""
        return np.clip(np.asarray(states, dtype=np.float64), LOWER, UPPER)

    def motion_sigma(self, fps: float = 25.0) -> np.ndarray:
        """Per-frame standard deviation of every DOF, ``(26,)`` (mm, rad), for people walking, turning, kicking.

        It is a typical RMS rate of change of each DOF (horizontal 1.2 m/s, vertical 0.3 m/s, yaw 6 rad/s for
        pivots and spins, pelvis pitch / roll 1.5 rad/s, arm and leg swing ~2 rad/s, knee 3.5 rad/s, trunk and
        head 0.5-1 rad/s)
        divided by ``fps``: the spread a zero-velocity (random walk) motion model needs from one frame to the
        next.  Trackers scale it to their own taste."""
        fps = float(fps)
        if not (math.isfinite(fps) and fps > 0):
            raise InputError(f"fps must be positive, got {fps!r}", field="fps")
        return _MOTION_RATES / fps

    # ---- sizing and fitting to 3D joints ------------------------------------------------------------------
    @classmethod
    def from_joints(cls, joints, radii=None) -> "BodyModel":
        """A body sized to a subject from one frame of the 15 joints ``(15, 3)`` (mm, JOINT_NAMES order).

        Limb lengths are joint distances (per side), hip and shoulder widths are joint distances, the head
        length is thorax-head.  The frame should show the torso straight over the pelvis (standing or walking):
        the root->thorax distance is split between pelvis and torso in the default ratio, and the shoulder
        offsets (drop, forward) are measured in the torso frame z = root->thorax, y = rshoulder->lshoulder.
        Radii are the default radii scaled by stature ratio, unless ``radii`` gives them: an ``(11, 2)`` array
        or a mapping of ``<segment>_r1/_r2`` names (a subset overrides only those)."""
        J = np.asarray(joints, dtype=np.float64)
        if J.shape == (1, N_JOINTS, 3):
            J = J[0]
        if J.shape != (N_JOINTS, 3):
            raise InputError(f"joints must have shape ({N_JOINTS}, 3), got {J.shape}", field="joints")
        if not np.all(np.isfinite(J)):
            bad = [JOINT_NAMES[i] for i in np.nonzero(~np.all(np.isfinite(J), axis=1))[0]]
            raise InputError(f"sizing a body needs every joint; non-finite: {', '.join(bad)}", field="joints")
        j = {n: J[i] for i, n in enumerate(JOINT_NAMES)}
        dist = lambda a, b: float(np.linalg.norm(j[a] - j[b]))  # noqa: E731
        root = 0.5 * (j["lhip"] + j["rhip"])
        spine = float(np.linalg.norm(j["thorax"] - root))
        dd = DEFAULT_DIMS
        frac = dd["pelvis_length"] / (dd["pelvis_length"] + dd["torso_length"])
        d = {
            "hip_width": dist("lhip", "rhip"), "pelvis_length": frac * spine, "torso_length": (1 - frac) * spine,
            "head_length": dist("thorax", "head"), "shoulder_width": dist("lshoulder", "rshoulder"),
            "luarm_length": dist("lshoulder", "lelbow"), "llarm_length": dist("lelbow", "lwrist"),
            "ruarm_length": dist("rshoulder", "relbow"), "rlarm_length": dist("relbow", "rwrist"),
            "luleg_length": dist("lhip", "lknee"), "llleg_length": dist("lknee", "lankle"),
            "ruleg_length": dist("rhip", "rknee"), "rlleg_length": dist("rknee", "rankle"),
        }
        z = (j["thorax"] - root) / max(spine, 1e-9)
        y = j["lshoulder"] - j["rshoulder"]
        y = y - (y @ z) * z
        ny = np.linalg.norm(y)
        if spine < 1e-6 or ny < 1e-6:
            raise InputError("joints are degenerate (thorax on the root, or shoulders on the spine axis)",
                             field="joints")
        y /= ny
        xf = np.cross(y, z)
        mid = 0.5 * (j["lshoulder"] + j["rshoulder"]) - j["thorax"]
        d["shoulder_drop"], d["shoulder_forward"] = float(-(mid @ z)), float(mid @ xf)
        for k in ("hip_width", "pelvis_length", "head_length", "shoulder_width") + _LIMB_KEYS:
            if d[k] < 1e-6:
                raise InputError(f"joints give a zero {k}", field="joints")
        scale = _stature({**DEFAULT_DIMS, **d}) / _stature(DEFAULT_DIMS)
        for k in _RADIUS_KEYS:
            d[k] = DEFAULT_DIMS[k] * scale
        if radii is not None:
            if isinstance(radii, Mapping):
                bad = sorted(set(radii) - set(_RADIUS_KEYS))
                if bad:
                    raise InputError(f"unknown radius name(s) {', '.join(map(str, bad))}", field="radii")
                d.update(radii)
            else:
                r = np.asarray(radii, dtype=np.float64)
                if r.shape != (N_SEGMENTS, 2):
                    raise InputError(f"radii must have shape ({N_SEGMENTS}, 2), got {r.shape}", field="radii")
                d.update({f"{s}_r{k + 1}": float(r[i, k]) for i, s in enumerate(SEGMENT_NAMES) for k in (0, 1)})
        return cls(d, _prefix="")

    def fit_state(self, joints, init=None, return_info: bool = False):
        """The state ``(26,)`` within [lower, upper] whose joints best match ``joints`` ``(15, 3)`` (mm).

        Least squares (scipy ``least_squares``, bounded) on the joint positions, started from an analytic
        inverse-kinematics guess (root from the pelvis joint, heading from the hip line, each limb from its two
        bone directions, both pelvis-tilt solutions that put the thorax within reach), from ``init`` when given
        (the result's yaw is then the equivalent angle nearest ``init``'s, so a turning subject's yaw stays
        unwrapped; without ``init`` it lies in [-pi, pi]), and from a few perturbed
        starts when the best fit is still poor.  NaN rows in ``joints`` (missing markers) are left out; with up
        to two missing joints noise-free joints are matched exactly (stress-tested), but with the pelvis and a
        hip both missing the pelvis is only weakly determined and the fit may stop a few mm off (check
        ``return_info``).
        With ``return_info`` returns ``(state, {"rms": joint RMS error mm, "max": max joint error mm})``."""
        return _fit_state(self, joints, init, return_info)

    def forward_device(self, dev, states, local_size: int | None = None) -> np.ndarray:
        """Endpoints ``(n, 11, 2, 3)`` float32 computed by ``forward_kernel`` on ``dev`` (see
        :func:`forward_on_device`)."""
        return forward_on_device(dev, states, self, local_size=local_size)


# ---- device wrapper ----------------------------------------------------------------------------------------------
KINEMATICS_DEFINES = {"KINEMATICS_KERNELS": 1}


def forward_on_device(dev, states, body: BodyModel, local_size: int | None = None) -> np.ndarray:
    """Run ``forward_kernel`` of kinematics.cl on ``dev`` for ``(n, 26)`` states -> float32 ``(n, 11, 2, 3)``.

    ``local_size`` forces a work-group size (the global size is rounded up to a multiple of it; the kernel
    ignores the excess work-items).  A convenience for tests and one-off use: hot loops fuse ``body_forward``
    into their own kernels instead."""
    import pyopencl as cl

    x = np.ascontiguousarray(BodyModel._as_states(states), dtype=np.float32)
    n = x.shape[0]
    out = np.empty((n, N_SEGMENTS, 2, 3), dtype=np.float32)
    if n == 0:
        return out
    k = dev.kernel("kinematics.cl", "forward_kernel", KINEMATICS_DEFINES)
    d_states = dev.to_device(x, read_only=True)
    d_body = dev.to_device(body.packed(), read_only=True)
    d_out = dev.empty(out.nbytes)
    k.set_args(d_states, d_body, d_out, np.uint32(n))
    if local_size is None:
        gsize, lsize = (n,), None
    else:
        ls = int(local_size)
        gsize, lsize = (((n + ls - 1) // ls) * ls,), (ls,)
    ev = cl.enqueue_nd_range_kernel(dev.queue, k, gsize, lsize)
    cl.enqueue_copy(dev.queue, out, d_out, wait_for=[ev])
    return out


# ---- fitting a state to 3D joints --------------------------------------------------------------------------------
def _unit(v: np.ndarray) -> np.ndarray | None:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 and math.isfinite(n) else None


def _orthogonal_unit(v: np.ndarray | None, axis: np.ndarray) -> np.ndarray | None:
    """v with its component along unit ``axis`` removed, normalised (None when v is missing or parallel)."""
    if v is None:
        return None
    return _unit(v - (v @ axis) * axis)


def _frame(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    return np.stack([x, y, z], axis=1)


def _limb_ik(Rparent, top, mid, end, right: bool, bend: float, lo, hi, len_upper: float, len_lower: float):
    """Anatomical (abduction, flexion, rotation) and bend angle of one limb from its three joints.

    ``top`` is always given (measured, or predicted by the model); ``mid``/``end`` may be None (missing).  The
    upper segment points along mid - top; the lower one bends in the plane of the two bones.  Without ``mid``
    the bend angle comes from the top-end distance and the middle joint is put on its circle of possible
    places where the joint limits are met best.  When the limb is straight (or ``end`` is missing too) the
    rotation about the bone is undetermined and is chosen likewise (the minimal swing when that is within
    limits).  Of the two rotation vectors of a rotation (w and w - 2 pi w/|w|) the one inside, or nearest to,
    the limits wins."""
    if mid is not None:
        a, th, _ = _limb_ik_known(Rparent, top, mid, end, right, bend, lo, hi)
        return a, th
    if end is None:
        return np.zeros(3), 0.0
    e = _unit(Rparent.T @ (end - top))
    if e is None:
        return np.zeros(3), 0.0
    D = float(np.linalg.norm(end - top))
    cb = (len_upper ** 2 + D * D - len_lower ** 2) / (2 * len_upper * D)
    beta = math.acos(float(np.clip(cb, -1.0, 1.0)))  # angle at the top joint in the limb triangle
    p0 = _orthogonal_unit(np.array([1.0, 0.0, 0.0]), e)
    if p0 is None:
        p0 = _orthogonal_unit(np.array([0.0, 0.0, 1.0]), e)
    q0 = np.cross(e, p0)
    best = (np.zeros(3), 0.0, np.inf)
    for psi in np.linspace(0.0, 2 * _PI, 12, endpoint=False):  # psi = 0: elbow behind / knee in front
        p = math.cos(psi) * p0 + math.sin(psi) * q0
        mid = top + Rparent @ (len_upper * (math.cos(beta) * e + bend * math.sin(beta) * p))
        r = _limb_ik_known(Rparent, top, mid, end, right, bend, lo, hi)
        if r[2] < best[2] - 1e-12:
            best = r
        if best[2] == 0.0:
            break
    return best[0], best[1]


def _limb_ik_known(Rparent, top, mid, end, right, bend, lo, hi):
    """:func:`_limb_ik` with the middle joint known: (anatomical 3, bend angle, limit violation)."""
    u = _unit(Rparent.T @ (mid - top))
    if u is None:
        return np.zeros(3), 0.0, np.inf
    theta, xl = 0.0, None
    v = _unit(Rparent.T @ (end - mid)) if end is not None else None
    if v is not None:
        c = float(np.clip(u @ v, -1.0, 1.0))
        theta = math.acos(c)
        s = math.sin(theta)
        if s > 1e-4:
            xl = -bend * (v - c * u) / s
    zl = -u
    if xl is None:
        # rotation about the bone undetermined: try rotations about it from the minimal swing (twist 0 first)
        axis = np.cross([0.0, 0.0, -1.0], u)
        sa, ca = float(np.linalg.norm(axis)), float(-u[2])
        w = axis / sa * math.atan2(sa, ca) if sa > 1e-12 else (np.zeros(3) if ca > 0 else np.array([_PI, 0, 0]))
        x0 = _rotvec(w[None])[0][:, 0]
        x0 = _unit(x0 - (x0 @ u) * u)
        y0 = np.cross(zl, x0)
        twists = np.concatenate([[0.0], np.linspace(-_PI, _PI, 24, endpoint=False)])
        frames = [_frame(math.cos(t) * x0 + math.sin(t) * y0, math.cos(t) * y0 - math.sin(t) * x0, zl)
                  for t in twists]
    else:
        frames = [_frame(xl, np.cross(zl, xl), zl)]
    from scipy.spatial.transform import Rotation
    best, best_v = np.zeros(3), np.inf
    for R in frames:
        w = Rotation.from_matrix(R).as_rotvec()
        cands = [w]
        nw = float(np.linalg.norm(w))
        if nw > 1e-9:
            cands.append(w - 2 * _PI * w / nw)
        for c in cands:
            a = _limb_anatomical(c, right)
            viol = float(np.sum(np.maximum(lo - a, 0) + np.maximum(a - hi, 0)))
            if viol < best_v - 1e-12:
                best, best_v = a, viol
        if best_v == 0.0:
            break
    return best, theta, best_v


def _ik_candidates(body: BodyModel, J: np.ndarray) -> list[np.ndarray]:
    """Analytic inverse-kinematics guesses (exact for joints the model produced, up to the pelvis-tilt choice)."""
    g = body._packed64
    pl, tl = g[1], g[2]
    jt = {n: (J[i] if np.all(np.isfinite(J[i])) else None) for i, n in enumerate(JOINT_NAMES)}
    lh, rh = jt["lhip"], jt["rhip"]
    ls, rs = jt["lshoulder"], jt["rshoulder"]
    y_sh = _unit(ls - rs) if ls is not None and rs is not None else None
    if jt["pelvis"] is not None:
        root = jt["pelvis"]
    elif lh is not None and rh is not None:
        root = 0.5 * (lh + rh)
    elif (lh is not None or rh is not None) and y_sh is not None:
        # one hip and no root: step half a hip width along the shoulder line (torso twist assumed small)
        root = lh - g[0] * y_sh if lh is not None else rh + g[0] * y_sh
    else:
        root = np.nanmean(J, axis=0)
    if jt["pelvis"] is not None:  # the root is the hip midpoint: one hip gives the other
        if lh is None and rh is not None:
            lh = 2 * jt["pelvis"] - rh
        elif rh is None and lh is not None:
            rh = 2 * jt["pelvis"] - lh
    y = _unit(lh - rh) if lh is not None and rh is not None else None
    if y is None and lh is not None:
        y = _unit(lh - root)
    if y is None and rh is not None:
        y = _unit(root - rh)
    if y is None:
        y = y_sh
    if y is None:
        y = np.array([0.0, 1.0, 0.0])
    e1 = _orthogonal_unit(np.array([0.0, 0.0, 1.0]), y)
    if e1 is None:  # hip line vertical: the subject lies on its side
        e1 = _orthogonal_unit(np.array([1.0, 0.0, 0.0]), y)
    e2 = np.cross(y, e1)
    thorax = jt["thorax"]
    if thorax is None and ls is not None and rs is not None:
        # missing thorax: above the shoulder midpoint by the shoulder drop, along the root->shoulders line
        mid_sh = 0.5 * (ls + rs)
        z_guess = _unit(mid_sh - root)
        if z_guess is not None:
            thorax = mid_sh + g[5] * z_guess
    phis = [0.0]
    if thorax is not None:
        # Pelvis tilt phi about the hip line such that the thorax is exactly torso_length from the waist:
        # (thorax - root) . z_pelvis = (|v|^2 + pl^2 - tl^2) / (2 pl); two solutions in general.
        v = thorax - root
        c = (v @ v + pl * pl - tl * tl) / (2 * pl)
        v1, v2 = v @ e1, v @ e2
        rho = math.hypot(v1, v2)
        if rho > 1e-9:
            alpha = math.atan2(v2, v1)
            delta = math.acos(float(np.clip(c / rho, -1.0, 1.0)))
            phis = [alpha + delta] if delta < 1e-9 else [alpha + delta, alpha - delta]
    lo, hi = LOWER, UPPER
    out = []
    for phi in phis:
        x = np.zeros(N_DOF)
        x[0:3] = root
        zp = math.cos(phi) * e1 + math.sin(phi) * e2
        Rp = _frame(np.cross(y, zp), y, zp)
        x[3] = math.atan2(Rp[1, 0], Rp[0, 0])
        x[4] = math.asin(float(np.clip(-Rp[2, 0], -1.0, 1.0)))
        x[5] = math.atan2(Rp[2, 1], Rp[2, 2])
        waist = root + pl * zp
        zt = _unit(thorax - waist) if thorax is not None else None
        zt = zp if zt is None else zt
        yt = _orthogonal_unit(ls - rs, zt) if ls is not None and rs is not None else None
        if yt is None and jt["thorax"] is not None and (ls is not None or rs is not None):
            # one shoulder: its offset from the thorax, (fwd, +-sh) in the torso's horizontal plane, gives y
            q = _orthogonal_unit(ls - jt["thorax"] if ls is not None else jt["thorax"] - rs, zt)
            if q is not None:
                a = math.atan2(g[6] if ls is not None else -g[6], g[4])
                yt = math.cos(a) * q + math.sin(a) * np.cross(zt, q)
        yt = _orthogonal_unit(y, zt) if yt is None else yt
        if yt is None:
            yt = _orthogonal_unit(np.cross(zt, [1.0, 0.0, 0.0]), zt)
        Rt = _frame(np.cross(yt, zt), yt, zt)
        Rr = Rp.T @ Rt  # = Ry(flex) Rx(lateral) Rz(twist)
        x[7] = math.asin(float(np.clip(-Rr[1, 2], -1.0, 1.0)))
        x[6] = math.atan2(Rr[0, 2], Rr[2, 2])
        x[8] = math.atan2(Rr[1, 0], Rr[1, 1])
        # where the model puts the thorax and the limb roots for this pelvis and torso (used for missing joints)
        thorax_m = waist + tl * zt
        if jt["head"] is not None:
            h = _unit(Rt.T @ (jt["head"] - (jt["thorax"] if jt["thorax"] is not None else thorax_m)))
            if h is not None:
                x[9] = math.atan2(h[0], h[2])
        tops = {"lshoulder": thorax_m + Rt @ np.array([g[6], g[4], -g[5]]),
                "rshoulder": thorax_m + Rt @ np.array([g[6], -g[4], -g[5]]),
                "lhip": root + g[0] * y, "rhip": root - g[0] * y}
        for d, Rpar, (t, m, e), right, bend, li in (
                (10, Rt, ("lshoulder", "lelbow", "lwrist"), False, -1.0, 0),
                (14, Rt, ("rshoulder", "relbow", "rwrist"), True, -1.0, 2),
                (18, Rp, ("lhip", "lknee", "lankle"), False, 1.0, 4),
                (22, Rp, ("rhip", "rknee", "rankle"), True, 1.0, 6)):
            top = jt[t] if jt[t] is not None else tops[t]
            L = g[PACKED_LIMBS + li:PACKED_LIMBS + li + 2]
            a, th = _limb_ik(Rpar, top, jt[m], jt[e], right, bend, lo[d:d + 3], hi[d:d + 3], L[0], L[1])
            x[d:d + 3], x[d + 3] = a, th
        out.append(np.clip(x, lo, hi))
    return out


def _fit_state(body: BodyModel, joints, init, return_info: bool):
    from scipy.optimize import least_squares

    J = np.asarray(joints, dtype=np.float64)
    if J.shape == (1, N_JOINTS, 3):
        J = J[0]
    if J.shape != (N_JOINTS, 3):
        raise InputError(f"joints must have shape ({N_JOINTS}, 3), got {J.shape}", field="joints")
    mask = np.all(np.isfinite(J), axis=1)
    if mask.sum() < 3:
        raise InputError(f"fitting a state needs at least 3 finite joints, got {int(mask.sum())}", field="joints")
    target = J[mask]
    seg, end = (np.array(t)[mask] for t in zip(*JOINT_ENDPOINTS))

    def model_joints(X: np.ndarray) -> np.ndarray:
        return forward_packed(X, body._packed64)[:, seg, end]

    # Central differences, all 52 perturbed states in one vectorised forward pass.
    h = np.where(np.arange(N_DOF) < 3, 1e-3, 1e-6)
    D = np.diag(h)

    def residual(x):
        return (model_joints(x[None])[0] - target).ravel()

    def jac(x):
        P = model_joints(np.concatenate([x + D, x - D]))
        return ((P[:N_DOF] - P[N_DOF:]).reshape(N_DOF, -1) / (2 * h[:, None])).T

    def solve(x0):
        r = least_squares(residual, np.clip(x0, LOWER, UPPER), jac=jac, bounds=(LOWER, UPPER), method="trf",
                          x_scale="jac", ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=200)
        return r.x, float(np.sqrt(np.mean(np.sum(r.fun.reshape(-1, 3) ** 2, axis=1))))

    starts = _ik_candidates(body, J)
    x_init = None
    if init is not None:
        x_init = np.asarray(init, dtype=np.float64).reshape(-1)
        if x_init.shape != (N_DOF,) or not np.all(np.isfinite(x_init)):
            raise InputError(f"init must be {N_DOF} finite numbers", field="init")
        for s in starts:  # continue the init's yaw turn count instead of jumping back to (-pi, pi]
            s[3] += 2 * _PI * round((x_init[3] - s[3]) / (2 * _PI))
        starts.append(np.clip(x_init, LOWER, UPPER))
    best_x, best_rms = None, np.inf
    for s in starts:
        x, rms = solve(s)
        if rms < best_rms - 1e-9:
            best_x, best_rms = x, rms
    if best_rms > 10.0:  # poor: the IK guess sat in a wrong basin (noisy or missing joints); perturb the angles
        rng = np.random.default_rng(0)
        for _ in range(4):
            s = best_x.copy()
            s[3:] += rng.normal(0.0, 0.3, N_DOF - 3)
            x, rms = solve(s)
            if rms < best_rms - 1e-9:
                best_x, best_rms = x, rms
    # yaw: nearest the init's turn count, else wrapped into [-pi, pi] (the optimiser may have crossed +-pi)
    ref_yaw = x_init[3] if x_init is not None else 0.0
    best_x[3] += 2 * _PI * round((ref_yaw - best_x[3]) / (2 * _PI))
    best_x = np.clip(best_x, LOWER, UPPER)
    if not return_info:
        return best_x
    err = np.linalg.norm(model_joints(best_x[None])[0] - target, axis=1)
    return best_x, {"rms": float(np.sqrt(np.mean(err ** 2))), "max": float(err.max())}

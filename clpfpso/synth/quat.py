"""Unit quaternions ``(w, x, y, z)`` as numpy arrays ``(..., 4)``, vectorised; used by the mocap loader.

Convention: ``q`` rotates a vector ``v`` as ``q v q*``; ``qmul(a, b)`` applies ``b`` first, then ``a``
(the same order as matrix products ``A @ B``).
"""
from __future__ import annotations

import numpy as np

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def normalize(q) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def conj(q) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def mul(a, b) -> np.ndarray:
    a, b = np.broadcast_arrays(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def from_axis_angle(axis, angle) -> np.ndarray:
    """Quaternion(s) of rotation by ``angle`` (radians, ``(...)``) about unit ``axis`` (3,)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    half = 0.5 * np.asarray(angle, dtype=np.float64)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def to_matrix(q) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of (not necessarily normalised) quaternions."""
    q = normalize(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def angle_between(a, b) -> np.ndarray:
    """Rotation angle (radians, in [0, pi]) between orientations ``a`` and ``b`` (sign-insensitive)."""
    d = np.abs(np.sum(normalize(a) * normalize(b), axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def slerp(a, b, u) -> np.ndarray:
    """Spherical interpolation from ``a`` (u = 0) to ``b`` (u = 1), shortest arc; ``u`` broadcasts."""
    a, b = normalize(a), normalize(b)
    u = np.asarray(u, dtype=np.float64)[..., None]
    d = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(d < 0.0, -b, b)  # q and -q are the same rotation: take the short way round
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    s = np.sin(theta)
    near = s < 1e-9  # (nearly) equal: linear interpolation is exact to rounding
    with np.errstate(invalid="ignore", divide="ignore"):
        wa = np.where(near, 1.0 - u, np.sin((1.0 - u) * theta) / np.where(near, 1.0, s))
        wb = np.where(near, u, np.sin(u * theta) / np.where(near, 1.0, s))
    return normalize(wa * a + wb * b)


def power(q, u) -> np.ndarray:
    """``q`` raised to the (fractional) power ``u``: slerp from the identity."""
    q = np.asarray(q, dtype=np.float64)
    return slerp(np.broadcast_to(IDENTITY, q.shape), q, u)


def yaw_z(q) -> np.ndarray:
    """Heading (radians) of the body x axis of rotation ``q`` projected on the world xy plane (z up)."""
    R = to_matrix(q)
    return np.arctan2(R[..., 1, 0], R[..., 0, 0])

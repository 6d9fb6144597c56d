"""The visual hull of the silhouettes: where in the room the subject is, without a body model or a pose.

``visual_hull(cameras, silhouettes)`` carves a voxel grid: a voxel centre is kept when every camera that images
it sees it inside its (slightly dilated) silhouette, and at least ``min_views`` cameras image it.  Cameras that
do not image a voxel (outside their field of view) do not carve it, so a rig whose views overlap only partly
still gives a hull.  The grid is carved coarse first and refined only around what survived; the largest
26-connected blob is the subject (specks of silhouette noise carve to nothing or to small blobs).

Uses: the pelvis position of a track that was lost (clpfpso.trackers: the search is pulled back onto the
subject), and a start without a hand-made initial pose.  The hull over-estimates the body (it is the
intersection of the viewing cones, larger than the person where few cameras agree), so its centroid is a
position estimate good to about a hand's width, its top to a few centimetres: enough to put a search back on
the subject, not to replace the fitness.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .errors import InputError


@dataclass
class Hull:
    """Voxel centres ``points`` (N, 3) mm of the subject's blob, the voxel size, and how many voxels were tried."""

    points: np.ndarray
    voxel_mm: float
    tried: int

    @property
    def empty(self) -> bool:
        return len(self.points) == 0

    @property
    def centroid(self) -> np.ndarray:
        return self.points.mean(axis=0) if len(self.points) else np.full(3, np.nan)

    @property
    def top(self) -> float:
        return float(self.points[:, 2].max() + 0.5 * self.voxel_mm) if len(self.points) else float("nan")

    @property
    def volume_l(self) -> float:
        """Volume in litres."""
        return len(self.points) * self.voxel_mm ** 3 * 1e-6


def default_bounds(cameras, height_mm: float = 2500.0) -> tuple[np.ndarray, np.ndarray]:
    """The box the rig surrounds: the camera centres' horizontal bounding box (a single camera: 4 m around the
    point 3 m in front of it) from the floor (z = 0) to ``height_mm``."""
    c = np.array([cam.center for cam in cameras], float)
    if len(c) == 1:
        cam = cameras[0]
        ahead = c[0] + 3000.0 * cam.R[2]          # the optical axis in world coordinates
        lo, hi = ahead[:2] - 2000.0, ahead[:2] + 2000.0
    else:
        lo, hi = c[:, :2].min(axis=0), c[:, :2].max(axis=0)
    return np.array([lo[0], lo[1], 0.0]), np.array([hi[0], hi[1], float(height_mm)])


def _carve(cameras, masks, centres: np.ndarray, min_views: int) -> np.ndarray:
    inside = np.ones(len(centres), bool)
    views = np.zeros(len(centres), np.int32)
    for cam, m in zip(cameras, masks):
        uv = cam.project(centres)
        h, w = m.shape
        ok = np.isfinite(uv).all(axis=1)
        u = np.rint(np.where(ok, uv[:, 0], -1)).astype(np.int64)
        v = np.rint(np.where(ok, uv[:, 1], -1)).astype(np.int64)
        ok &= (u >= 0) & (u < w) & (v >= 0) & (v < h)
        hit = np.zeros(len(centres), bool)
        hit[ok] = m[v[ok], u[ok]] > 0
        inside &= hit | ~ok
        views += ok
    return inside & (views >= min_views)


def _grid(lo, hi, step) -> np.ndarray:
    axes = [np.arange(lo[k] + 0.5 * step, hi[k], step) for k in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)


def _dilated(silhouettes, cameras, step: float, bounds) -> list:
    """Each silhouette dilated by about half a voxel's image size at the rig's distance, so that thin limbs
    survive carving at voxel centres."""
    mid = 0.5 * (bounds[0] + bounds[1])
    out = []
    for cam, s in zip(cameras, silhouettes):
        depth = max(float(cam.depth(mid[None])[0]), 500.0)
        r = int(np.clip(round(0.5 * step * cam.fx / depth), 0, 25))
        m = (np.asarray(s) > 0).astype(np.uint8)
        out.append(cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))) if r else m)
    return out


def visual_hull(cameras, silhouettes, bounds=None, voxel_mm: float = 40.0, coarse_mm: float = 120.0,
                min_views: int | None = None) -> Hull:
    """The subject's visual hull (module docstring).

    ``cameras``: Camera objects at the silhouettes' resolution; ``silhouettes``: (C, H, W) non-zero = subject
    (a canvas at least as large as each camera: camera i's image is the top left of silhouette i);
    ``bounds``: ``(lo, hi)`` world corners in mm (default :func:`default_bounds`); ``min_views``: cameras that
    must image a voxel (default min(2, number of cameras))."""
    cams = list(cameras)
    sil = [np.asarray(s) for s in silhouettes]
    if len(cams) != len(sil) or not cams:
        raise InputError(f"{len(cams)} cameras but {len(sil)} silhouettes", field="silhouettes")
    for i, (cam, s) in enumerate(zip(cams, sil)):
        # a mixed rig's observation holds every camera on one canvas, each at the top left (clpfpso.observe)
        if s.ndim != 2 or s.shape[1] < cam.size[0] or s.shape[0] < cam.size[1]:
            raise InputError(f"silhouette of camera {cam.name!r} is {s.shape}, the camera {cam.size}",
                             field="silhouettes")
        sil[i] = s[:cam.size[1], :cam.size[0]]
    if not (voxel_mm > 0 and coarse_mm >= voxel_mm):
        raise InputError(f"need 0 < voxel_mm <= coarse_mm, got {voxel_mm}, {coarse_mm}", field="voxel_mm")
    lo, hi = default_bounds(cams) if bounds is None else (np.asarray(bounds[0], float), np.asarray(bounds[1], float))
    min_views = min(2, len(cams)) if min_views is None else int(min_views)
    g = _grid(lo, hi, coarse_mm)
    keep = _carve(cams, _dilated(sil, cams, coarse_mm, (lo, hi)), g.reshape(-1, 3), min_views).reshape(g.shape[:3])
    tried = keep.size
    if not keep.any():
        return Hull(np.zeros((0, 3)), float(voxel_mm), tried)
    from scipy import ndimage
    lab, n = ndimage.label(keep, structure=np.ones((3, 3, 3)))
    big = np.argmax(np.bincount(lab.ravel())[1:]) + 1
    sel = np.argwhere(lab == big)
    # refine inside the blob's box, grown by one coarse voxel
    flo = lo + (sel.min(axis=0) - 1) * coarse_mm
    fhi = lo + (sel.max(axis=0) + 2) * coarse_mm
    flo, fhi = np.maximum(flo, lo), np.minimum(fhi, hi)
    fg = _grid(flo, fhi, voxel_mm)
    fk = _carve(cams, _dilated(sil, cams, voxel_mm, (flo, fhi)), fg.reshape(-1, 3), min_views).reshape(fg.shape[:3])
    tried += fk.size
    if not fk.any():
        return Hull(np.zeros((0, 3)), float(voxel_mm), tried)
    lab, n = ndimage.label(fk, structure=np.ones((3, 3, 3)))
    big = np.argmax(np.bincount(lab.ravel())[1:]) + 1
    return Hull(fg[lab == big], float(voxel_mm), tried)

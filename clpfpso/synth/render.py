"""An independent renderer for synthetic sequences: a textured room, a shaded person, sensor effects.

Independent of the tracker on purpose: it shares no code with clpfpso's kernels or its truncated-cone body.
The person is built from capsules (limbs, neck), ellipsoids (pelvis, abdomen, chest, head, hands, feet) attached
to the DeepMimic humanoid's links (:data:`BODY_SHAPES`, metres in link frames: y along the bone, x forward).

Outlines are exact for perspective: an ellipsoid ``c + A s`` (``|s| = 1``) seen from the camera centre ``C``
has the contour generator ``c + A (m + rho (cos p e1 + sin p e2))`` with ``C' = A^-1 (C - c)``,
``m = C' / |C'|^2``, ``rho = sqrt(1 - 1/|C'|^2)`` and ``e1, e2`` orthonormal to ``C'``; a tapered capsule is the
convex hull of its two end spheres, so its outline is the hull of their two projected contours; a frustum
(flat elliptic ends: loose clothing, props) is the hull of its two end ellipses; a box is the hull of its
corners (faces shaded separately).  The 3D contour points go through the camera's full projection
(lens distortion included) and the convex hull is filled with ``cv2.fillConvexPoly`` (anti-aliased,
sub-pixel).  Primitives are painted far to near (painter's order by the distance of their centres), each as a
darker rim and a lit core offset toward the light, which gives a cheap shading.  A primitive may name the
parts it encloses (a skirt its thighs): it is painted after them.  A :class:`Prop` is painted as a whole
before or after the person, whichever is nearer the camera (horizontal distance of the prop and the pelvis).

The room (floor tiles with grout and texture, painted walls with posters and a skirting board, a ceiling) is
ray cast per pixel with numpy (rays from the camera's exact inverse lens model), textures sampled with
``cv2.remap``.  Sensor noise comes from a per-camera noise bank cropped at a random offset per frame.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from clpfpso.synth import rig

__all__ = ["BODY_SHAPES", "RENDER_RADII_MM", "Appearance", "Occluder", "Prop", "room_image", "undistorted_rays",
           "person_primitives", "frustum", "draw_scene", "NoiseBank", "random_appearance"]

# (name, link, kind, params, material); capsule params: (a (3,), b (3,), ra, rb); ellipsoid: (centre, semi-axes)
BODY_SHAPES = [
    ("pelvis", "root", "ellipsoid", ((0.0, 0.02, 0.0), (0.10, 0.10, 0.155)), "trousers"),
    ("abdomen", "root", "ellipsoid", ((0.0, 0.16, 0.0), (0.095, 0.13, 0.14)), "shirt"),
    ("chest", "chest", "ellipsoid", ((-0.005, 0.12, 0.0), (0.11, 0.16, 0.165)), "shirt"),
    ("neck", "neck", "capsule", ((0.0, -0.02, 0.0), (0.0, 0.09, 0.0), 0.05, 0.045), "skin"),
    ("head", "neck", "ellipsoid", ((0.01, 0.177, 0.0), (0.10, 0.112, 0.085)), "skin"),
    ("hair", "neck", "ellipsoid", ((-0.01, 0.20, 0.0), (0.095, 0.09, 0.088)), "hair"),
    ("luarm", "left_shoulder", "capsule", ((0, 0, 0), (0, -0.2748, 0), 0.048, 0.039), "shirt"),
    ("llarm", "left_elbow", "capsule", ((0, 0, 0), (0, -0.259, 0), 0.038, 0.029), "skin"),
    ("lhand", "left_wrist", "ellipsoid", ((0.0, -0.055, 0.0), (0.045, 0.07, 0.024)), "skin"),
    ("ruarm", "right_shoulder", "capsule", ((0, 0, 0), (0, -0.2748, 0), 0.048, 0.039), "shirt"),
    ("rlarm", "right_elbow", "capsule", ((0, 0, 0), (0, -0.259, 0), 0.038, 0.029), "skin"),
    ("rhand", "right_wrist", "ellipsoid", ((0.0, -0.055, 0.0), (0.045, 0.07, 0.024)), "skin"),
    ("luleg", "left_hip", "capsule", ((0, 0, 0), (0, -0.4215, 0), 0.075, 0.052), "trousers"),
    ("llleg", "left_knee", "capsule", ((0, 0, 0), (0, -0.41, 0), 0.052, 0.038), "trousers"),
    ("lfoot", "left_ankle", "ellipsoid", ((0.05, -0.022, 0.0), (0.115, 0.038, 0.048)), "shoes"),
    ("ruleg", "right_hip", "capsule", ((0, 0, 0), (0, -0.4215, 0), 0.075, 0.052), "trousers"),
    ("rlleg", "right_knee", "capsule", ((0, 0, 0), (0, -0.41, 0), 0.052, 0.038), "trousers"),
    ("rfoot", "right_ankle", "ellipsoid", ((0.05, -0.022, 0.0), (0.115, 0.038, 0.048)), "shoes"),
]

#: radii (mm) of clpfpso's 11 cones that match this renderer's thickness (r1 at A, r2 at B); the trunk cones
#: use the mean of the ellipsoids' forward and lateral half-widths
RENDER_RADII_MM = {
    "pelvis_r1": 128.0, "pelvis_r2": 118.0, "torso_r1": 118.0, "torso_r2": 120.0, "head_r1": 55.0,
    "head_r2": 85.0, "luarm_r1": 48.0, "luarm_r2": 39.0, "llarm_r1": 38.0, "llarm_r2": 30.0,
    "ruarm_r1": 48.0, "ruarm_r2": 39.0, "rlarm_r1": 38.0, "rlarm_r2": 30.0, "luleg_r1": 75.0, "luleg_r2": 52.0,
    "llleg_r1": 52.0, "llleg_r2": 40.0, "ruleg_r1": 75.0, "ruleg_r2": 52.0, "rlleg_r1": 52.0, "rlleg_r2": 40.0,
}

_LIGHT = np.array([0.35, -0.25, 0.9]) / np.linalg.norm([0.35, -0.25, 0.9])   # overhead light, world
_N_CONTOUR = 40


@dataclass
class Appearance:
    """Clothing and skin colours (BGR, 0-255) of the person."""

    colors: dict


def random_appearance(rng: np.random.Generator) -> Appearance:
    """Seeded clothing colours, chosen to stand apart from the room's colours."""
    # saturated or dark colours: the room's tiles and walls are mid greys and pastel tints, so a grey pair of
    # trousers would vanish into the floor (that is a test of robustness, not of tracking)
    shirts = [(40, 40, 170), (150, 70, 30), (40, 140, 40), (30, 150, 200), (120, 40, 120), (20, 90, 230)]
    trousers = [(90, 40, 15), (35, 35, 35), (25, 55, 95), (40, 85, 25)]
    skins = [(140, 170, 220), (110, 140, 190), (70, 95, 140), (160, 185, 225)]
    pick = lambda lst: np.clip(np.array(lst[rng.integers(len(lst))], float) + rng.normal(0, 8, 3), 0, 255)  # noqa: E731
    return Appearance({"shirt": pick(shirts), "trousers": pick(trousers), "skin": pick(skins),
                       "hair": pick([(20, 25, 35), (30, 60, 100), (60, 60, 60)]),
                       "shoes": pick([(25, 25, 25), (200, 200, 200), (40, 30, 90)])})


@dataclass
class Occluder:
    """A static box: centre ``(x, y)`` mm, size ``(sx, sy, sz)`` mm, BGR colour; its bottom at ``z0`` mm
    (0: on the floor)."""

    center: np.ndarray
    size: np.ndarray
    color: np.ndarray
    z0: float = 0.0

    def corners(self) -> np.ndarray:
        sx, sy, sz = self.size / 2.0
        c = np.array([self.center[0], self.center[1], self.z0 + sz])
        return np.array([c + [dx * sx, dy * sy, dz * sz] for dx in (-1, 1) for dy in (-1, 1) for dz in (-1, 1)])


# ----- the room --------------------------------------------------------------------------------------------
def undistorted_rays(cam) -> np.ndarray:
    """World ray directions ``(H, W, 3)`` (float32, not normalised) through every pixel centre."""
    H, W = cam.height, cam.width
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    if cam.model == "opencv":
        pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        n = cv2.undistortPoints(pts, np.asarray(cam.K), np.asarray(cam.dist), None, None,
                                criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-9)).reshape(H, W, 2)
        xn, yn = n[..., 0], n[..., 1]
    else:
        xd = (u - cam.cx) * cam.dx / cam.sx
        yd = (v - cam.cy) * cam.dy
        g = 1.0 + cam.kappa1 * (xd * xd + yd * yd)   # Tsai's distortion maps distorted -> undistorted directly
        xn, yn = xd * g / cam.f, yd * g / cam.f
    d = np.stack([xn, yn, np.ones_like(xn)], axis=-1) @ np.asarray(cam.R)   # R^T applied to each row
    return d.astype(np.float32)


def _texture(rng, size=256, blur=3.0) -> np.ndarray:
    """Tileable smooth noise (zero mean, unit std): white noise blurred periodically (in Fourier space), so
    sampling it with BORDER_WRAP shows no seams."""
    t = rng.normal(0.0, 1.0, (size, size))
    f = np.fft.fftfreq(size)
    g = np.exp(-2.0 * (math.pi * blur) ** 2 * (f[:, None] ** 2 + f[None, :] ** 2))
    t = np.real(np.fft.ifft2(np.fft.fft2(t) * g))
    t -= t.mean()
    return (t / max(float(t.std()), 1e-9)).astype(np.float32)


def _sample(tex: np.ndarray, a: np.ndarray, b: np.ndarray, mm_per_texel: float) -> np.ndarray:
    n = tex.shape[0]
    mx = np.mod(a / mm_per_texel, n).astype(np.float32)
    my = np.mod(b / mm_per_texel, n).astype(np.float32)
    return cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


def room_image(cam, seed: int, half: float = rig.ROOM_HALF) -> np.ndarray:
    """The empty room seen by ``cam`` (BGR uint8, noise-free); the scene is the same for every camera.  Walls
    at ``x, y = +-half`` mm (the camera must be inside)."""
    srng = np.random.default_rng([int(seed), 0x500])      # the scene: identical across cameras
    tex_fine, tex_coarse = _texture(srng, 256, 1.5), _texture(srng, 256, 6.0)
    tile_a = np.array([175, 185, 190.0]) + srng.normal(0, 10, 3)
    tile_b = np.array([120, 130, 140.0]) + srng.normal(0, 10, 3)
    tile_tint = srng.normal(0.0, 7.0, (64, 64, 3))
    # cool wall colours (blue >= red in BGR) so that skin tones stand out against them
    palette = np.array([(190, 170, 150), (165, 180, 150), (200, 195, 185), (185, 160, 160), (175, 190, 175.0)])
    walls = [np.clip(palette[srng.integers(len(palette))] + srng.normal(0, 8, 3), 30, 235) for _ in range(4)]
    posters = []                                           # (wall, u0, u1, z0, z1, colour)
    for w in range(4):
        for _ in range(2):
            u0 = srng.uniform(-2500, 1500)
            z0 = srng.uniform(900, 1600)
            posters.append((w, u0, u0 + srng.uniform(400, 900), z0, z0 + srng.uniform(300, 800),
                            srng.uniform(30, 230, 3)))
    d = undistorted_rays(cam)
    C = np.asarray(cam.center, dtype=np.float32)
    half, top = np.float32(half), np.float32(rig.ROOM_HEIGHT)
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        # the camera is inside the box: the ray leaves it through the nearest exit plane of each axis
        tx = np.where(dx != 0, (np.where(dx > 0, half, -half) - C[0]) / dx, np.inf)
        ty = np.where(dy != 0, (np.where(dy > 0, half, -half) - C[1]) / dy, np.inf)
        tz = np.where(dz != 0, (np.where(dz > 0, top, 0) - C[2]) / dz, np.inf)
    t = np.minimum(np.minimum(tx, ty), tz)
    x, y, z = C[0] + dx * t, C[1] + dy * t, C[2] + dz * t
    img = np.empty(d.shape, dtype=np.float32)
    on_z = (tz <= tx) & (tz <= ty)
    floor, ceil = on_z & (dz < 0), on_z & (dz >= 0)
    wall_x = ~on_z & (tx <= ty)
    wall_y = ~on_z & ~wall_x
    # floor: 500 mm tiles, alternating base colours, per-tile tint, grout, fine and coarse texture
    fx_, fy_ = x[floor], y[floor]
    ix, iy = np.floor(fx_ / 500.0).astype(np.int64), np.floor(fy_ / 500.0).astype(np.int64)
    base = np.where(((ix + iy) % 2 == 0)[:, None], tile_a, tile_b) + tile_tint[ix % 64, iy % 64]
    gx, gy = fx_ - 500.0 * ix, fy_ - 500.0 * iy
    grout = (np.minimum(gx, 500.0 - gx) < 6.0) | (np.minimum(gy, 500.0 - gy) < 6.0)
    base[grout] = (70.0, 75.0, 80.0)
    fine = _sample(tex_fine, x, y, 6.0)[floor]
    coarse = _sample(tex_coarse, x, y, 40.0)[floor]
    img[floor] = base * (1.0 + 0.05 * fine + 0.06 * coarse)[:, None]
    # walls: paint per wall, coarse texture, skirting board, posters
    for sel, along_full, wid in ((wall_x, y, np.where(dx > 0, 0, 1)), (wall_y, x, np.where(dy > 0, 2, 3))):
        along, zz, w_ids = along_full[sel], z[sel], wid[sel]
        col = np.asarray(walls, dtype=np.float32)[w_ids]
        tex = _sample(tex_coarse, along_full, z, 15.0)[sel]
        col *= (1.0 + 0.07 * tex)[:, None]
        col[zz < 100.0] = (60.0, 60.0, 65.0)
        for (w, u0, u1, z0, z1, pc) in posters:
            col[(w_ids == w) & (along > u0) & (along < u1) & (zz > z0) & (zz < z1)] = pc
        img[sel] = col
    img[ceil] = (215.0, 215.0, 215.0)
    # distance falloff, so brightness is not flat
    img *= np.clip(1.15 - 0.06e-3 * t * np.sqrt(dx * dx + dy * dy + dz * dz), 0.7, 1.1)[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


# ----- the person ------------------------------------------------------------------------------------------
def person_primitives(fk: dict, i: int, shapes: list | None = None) -> list:
    """World primitives (mm) at frame ``i`` of :func:`~clpfpso.synth.deepmimic.forward_kinematics` output:
    ``(name, kind, params, material)`` with ellipsoid ``(centre, A)`` (A's columns = semi-axes) and capsule
    ``(a, b, ra, rb)``; ``shapes`` in the format of :data:`BODY_SHAPES` (default)."""
    out = []
    for name, link, kind, params, mat in (BODY_SHAPES if shapes is None else shapes):
        R, p = fk[link][0][i], fk[link][1][i]
        if kind == "ellipsoid":
            c, semi = params
            out.append((name, kind, (p + R @ (np.array(c) * 1000.0), R * (np.array(semi) * 1000.0)), mat))
        else:
            a, b, ra, rb = params
            out.append((name, kind, (p + R @ (np.array(a, float) * 1000.0), p + R @ (np.array(b, float) * 1000.0),
                                     ra * 1000.0, rb * 1000.0), mat))
    return out


def frustum(a: np.ndarray, b: np.ndarray, ra: float, rb: float, up=None) -> tuple:
    """``("frustum", params)`` of a truncated cone with circular ends of radius ``ra`` at ``a`` and ``rb`` at
    ``b`` (mm).  Frustum params: ``(c0, U0, c1, U1)``, end centres and ``(3, 2)`` semi-axis columns."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ax = b - a
    ax = ax / max(float(np.linalg.norm(ax)), 1e-9)
    ref = np.array([1.0, 0.0, 0.0]) if up is None else np.asarray(up, float)
    if abs(float(ref @ ax)) > 0.9:
        ref = np.array([0.0, 1.0, 0.0]) if abs(ax[1]) < 0.9 else np.array([0.0, 0.0, 1.0])
    e1 = np.cross(ax, ref)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(ax, e1)
    E = np.stack([e1, e2], axis=1)
    return "frustum", (a, E * float(ra), b, E * float(rb))


def _ellipse(c: np.ndarray, U: np.ndarray, n: int) -> np.ndarray:
    ph = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    return c + np.stack([np.cos(ph), np.sin(ph)], axis=1) @ U.T


def _contour(centre: np.ndarray, A: np.ndarray, C: np.ndarray, n: int = _N_CONTOUR) -> np.ndarray | None:
    Cs = np.linalg.solve(A, C - centre)
    r2 = float(Cs @ Cs)
    if r2 <= 1.0 + 1e-9:
        return None                                  # camera inside the primitive
    m = Cs / r2
    rho = math.sqrt(1.0 - 1.0 / r2)
    e1 = np.cross(Cs, [1.0, 0.0, 0.0] if abs(Cs[0]) < 0.9 * math.sqrt(r2) else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(Cs / math.sqrt(r2), e1)
    ph = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    s = m + rho * (np.cos(ph)[:, None] * e1 + np.sin(ph)[:, None] * e2)
    return centre + s @ A.T


def _outline_points(kind: str, params, C: np.ndarray, shrink: float = 1.0, shift=None) -> np.ndarray | None:
    if kind == "ellipsoid":
        c, A = params
        c = c if shift is None else c + shift * np.linalg.norm(A, axis=0).mean()
        return _contour(c, A * shrink, C)
    if kind == "frustum":
        c0, U0, c1, U1 = params
        r = 0.5 * (np.linalg.norm(U0, axis=0).mean() + np.linalg.norm(U1, axis=0).mean())
        d = 0.0 if shift is None else shift * r
        return np.concatenate([_ellipse(c0 + d, U0 * shrink, _N_CONTOUR // 2),
                               _ellipse(c1 + d, U1 * shrink, _N_CONTOUR // 2)])
    a, b, ra, rb = params
    parts = []
    for c, r in ((a, ra), (b, rb)):
        c = c if shift is None else c + shift * r
        q = _contour(c, np.eye(3) * r * shrink, C, n=_N_CONTOUR // 2)
        if q is not None:
            parts.append(q)
    return np.concatenate(parts) if parts else None


def _fill(img, mask, pts2d: np.ndarray, color, mask_value: int = 255) -> None:
    if pts2d is None or len(pts2d) < 3 or not np.all(np.isfinite(pts2d)):
        return
    hull = cv2.convexHull(np.round(pts2d * 16.0).astype(np.int32))
    cv2.fillConvexPoly(img, hull, tuple(float(c) for c in color), lineType=cv2.LINE_AA, shift=4)
    if mask is not None:
        cv2.fillConvexPoly(mask, hull, mask_value, lineType=cv2.LINE_8, shift=4)


def _centre(kind, params) -> np.ndarray:
    if kind == "ellipsoid":
        return params[0]
    if kind == "frustum":
        return 0.5 * (params[0] + params[2])
    return 0.5 * (params[0] + params[1])


def _paint(img, mask, cam, C, kind, params, base, mask_value: int = 255) -> None:
    """One primitive: a darker rim (its outline, also written to ``mask``), then a lit core."""
    rim = _outline_points(kind, params, C)
    if rim is None:
        return
    _fill(img, mask, cam.project(rim), base * 0.62, mask_value)
    # the lit core: a smaller copy moved toward the light
    core = _outline_points(kind, params, C, shrink=0.72, shift=0.22 * _LIGHT)
    if core is not None:
        _fill(img, None, cam.project(core), np.clip(base * 1.0, 0, 255))


@dataclass
class Prop:
    """A static object standing at ``xy`` (mm): ``parts``, each ``("box", Occluder)`` or ``("prim", kind,
    params, BGR colour)`` (world mm), painted far to near.  ``kind`` and ``info`` describe it (for reports)."""

    kind: str
    xy: np.ndarray
    parts: list
    info: dict

    def draw(self, img, cam, gain: float, person_mask=None) -> None:
        """Paint onto ``img``; ``person_mask`` (optional) is cleared where the prop covers it."""
        C = np.asarray(cam.center, dtype=np.float64)

        def dist(part):
            if part[0] == "box":
                b = part[1]
                return float(np.linalg.norm(np.r_[b.center, b.z0 + b.size[2] / 2] - C))
            return float(np.linalg.norm(_centre(part[1], part[2]) - C))

        for part in sorted(self.parts, key=lambda q: -dist(q)):
            if part[0] == "box":
                _draw_box(img, cam, part[1], gain, person_mask)
            else:
                _paint(img, person_mask, cam, C, part[1], part[2], np.asarray(part[3], float) * gain, 0)


def draw_scene(img: np.ndarray, cam, prims: list, appearance: Appearance | None, occluder: Occluder | None,
               light_gain: float = 1.0, person_mask: np.ndarray | None = None, props=()) -> None:
    """Paint ``prims`` (person) and ``occluder`` onto ``img`` in place, far to near; ``person_mask`` (uint8,
    optional) receives the visible person pixels (set to 255, cleared where the occluder or a prop covers
    them).  A primitive ``(name, kind, params, material, inside)`` with a fifth entry (names of primitives it
    encloses) is painted after all of those.  ``props``: :class:`Prop` objects (module docstring)."""
    C = np.asarray(cam.center, dtype=np.float64)
    items = []
    key = {p[0]: float(np.linalg.norm(_centre(p[1], p[2]) - C)) for p in prims}
    for p in prims:
        d = key[p[0]]
        if len(p) > 4:
            d = min([d] + [key[q] for q in p[4] if q in key]) - 1e-6
        items.append((d, "p", (p[1], p[2], p[3])))
    if occluder is not None:
        items.append((float(np.linalg.norm(np.r_[occluder.center, occluder.size[2] / 2] - C)), "o", occluder))
    items.sort(key=lambda it: -it[0])
    after = []
    anchor = [p for p in prims if p[0] == "pelvis"]
    px = _centre(anchor[0][1], anchor[0][2])[:2] if anchor else None
    for pr in props:
        if px is not None and np.hypot(*(pr.xy - C[:2])) < np.hypot(*(px - C[:2])):
            after.append(pr)                     # nearer than the person: painted over it
        else:
            pr.draw(img, cam, light_gain, None)
    for _, what, obj in items:
        if what == "o":
            _draw_box(img, cam, obj, light_gain, person_mask)
            continue
        kind, params, mat = obj
        _paint(img, person_mask, cam, C, kind, params, appearance.colors[mat] * light_gain)
    for pr in after:
        pr.draw(img, cam, light_gain, person_mask)


def _draw_box(img, cam, box: Occluder, gain: float, person_mask) -> None:
    P = box.corners()
    C = np.asarray(cam.center)
    faces = [((0, 1, 3, 2), (-1, 0, 0)), ((4, 5, 7, 6), (1, 0, 0)), ((0, 1, 5, 4), (0, -1, 0)),
             ((2, 3, 7, 6), (0, 1, 0)), ((1, 3, 7, 5), (0, 0, 1))]
    uv = cam.project(P)
    if not np.all(np.isfinite(uv)):
        return
    for idx, nrm in faces:
        centre = P[list(idx)].mean(axis=0)
        if np.dot(nrm, C - centre) <= 0:
            continue
        shade = 0.55 + 0.45 * max(0.0, float(np.dot(nrm, _LIGHT)))
        poly = np.round(uv[list(idx)] * 16.0).astype(np.int32)
        cv2.fillConvexPoly(img, poly, tuple(float(c) for c in box.color * shade * gain), lineType=cv2.LINE_AA,
                           shift=4)
        if person_mask is not None:
            cv2.fillConvexPoly(person_mask, poly, 0, lineType=cv2.LINE_8, shift=4)


def draw_shadow(img: np.ndarray, cam, fk: dict, i: int, strength: float = 0.35) -> None:
    """Darken the floor under the person: a soft blob around the pelvis and one under each foot."""
    H, W = img.shape[:2]
    mask = np.zeros((H, W), np.uint8)
    R, p = fk["root"][0][i], fk["root"][1][i]
    fwd = R[:, 0].copy()
    fwd[2] = 0.0
    fwd /= max(np.linalg.norm(fwd), 1e-9)
    side = np.array([-fwd[1], fwd[0], 0.0])
    ph = np.linspace(0, 2 * math.pi, 32, endpoint=False)
    blobs = [(np.array([p[0], p[1], 1.0]), 330.0, 230.0)]
    for foot in ("left_ankle", "right_ankle"):
        q = fk[foot][1][i]
        blobs.append((np.array([q[0], q[1], 1.0]), 150.0, 90.0))
    for c, a, b in blobs:
        ring = c + np.cos(ph)[:, None] * a * fwd + np.sin(ph)[:, None] * b * side
        uv = cam.project(ring)
        if np.all(np.isfinite(uv)):
            cv2.fillConvexPoly(mask, cv2.convexHull(np.round(uv * 16).astype(np.int32)), 255, cv2.LINE_AA, 4)
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return
    sigma = max(1.0, 0.012 * W)
    pad = int(3 * sigma) + 1
    x0, x1 = max(0, xs.min() - pad), min(W, xs.max() + pad + 1)
    y0, y1 = max(0, ys.min() - pad), min(H, ys.max() + pad + 1)
    m = cv2.GaussianBlur(mask[y0:y1, x0:x1].astype(np.float32) / 255.0, (0, 0), sigma)
    roi = img[y0:y1, x0:x1].astype(np.float32)
    img[y0:y1, x0:x1] = np.clip(roi * (1.0 - strength * m[..., None]), 0, 255).astype(np.uint8)


class NoiseBank:
    """Gaussian sensor noise (sigma DN) for one camera: one large noise image, cropped at a random offset per
    frame (cheap, and still a different noise field every frame)."""

    PAD = 64

    def __init__(self, width: int, height: int, sigma: float, rng: np.random.Generator):
        n = rng.normal(0.0, sigma, (height + self.PAD, width + self.PAD, 3))
        self.pos = np.clip(n, 0, 255).astype(np.uint8)
        self.neg = np.clip(-n, 0, 255).astype(np.uint8)
        self.w, self.h = width, height

    def apply(self, img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        dx, dy = (int(v) for v in rng.integers(0, self.PAD, 2))
        sl = (slice(dy, dy + self.h), slice(dx, dx + self.w))
        return cv2.subtract(cv2.add(img, self.pos[sl]), self.neg[sl])

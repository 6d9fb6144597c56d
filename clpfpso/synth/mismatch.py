"""Model mismatch for synthetic sequences: a rendered person that clpfpso's truncated cones do not describe.

Everything here is drawn from a seeded ``numpy.random.Generator`` the caller passes (``make_sequence`` gives
each feature its own stream of the sequence seed), and every drawn number is returned for ``meta``.

* Body proportions (:func:`draw_shape_scales`): per-segment factors in ``[1 - j, 1 + j]`` for the bone
  lengths (:func:`scaled_humanoid` scales the DeepMimic humanoid's link offsets, so the ground-truth joints
  follow the changed skeleton), the limb and trunk thicknesses and the trunk widths (hip and shoulder joint
  spacing).  Left and right limbs share a factor for their kind, each then varied by up to ``j / 5`` (and kept
  inside the bounds).  Hands and feet keep their size (no cone models them).  The mocap's root height is
  shifted per frame (:func:`floor_offset`) so that the lowest body point stays where the original skeleton
  had it: longer legs do not sink into the floor.
* Loose clothing (:func:`draw_outfit`, :func:`garment_primitives`): a skirt, a dress or wide flared
  trousers; a loose shirt or a longer jacket hanging beyond the torso; sleeves wider than the arm (short or
  long); big or long hair.  Garments are frustums (flat-ended truncated cones) and ellipsoids attached to the
  skeleton, painted after the body parts they enclose.  Colours come from the seed.
* Props (:func:`make_prop`, :func:`place_prop`): a pole (a column or a lamp stand on a round foot) or a
  chair, placed near the subject's path but clear of every joint of the whole sequence.

Geometry is metres in link frames (y along the bone, x forward, z lateral: the DeepMimic convention), as in
:data:`clpfpso.synth.render.BODY_SHAPES`; world primitives are millimetres.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from clpfpso.errors import InputError
from clpfpso.synth import deepmimic, render

__all__ = ["LENGTH_KEYS", "RADIUS_KEYS", "ShapeScales", "draw_shape_scales", "scaled_humanoid", "floor_offset",
           "scaled_body_shapes", "scaled_render_radii", "Outfit", "draw_outfit", "garment_primitives",
           "make_prop", "place_prop"]

SEGMENTS = ("pelvis", "torso", "head", "luarm", "llarm", "ruarm", "rlarm", "luleg", "llleg", "ruleg", "rlleg")
LENGTH_KEYS = ("spine", "head", "hip_width", "shoulder_width", "luarm", "llarm", "ruarm", "rlarm", "luleg",
               "llleg", "ruleg", "rlleg")
RADIUS_KEYS = SEGMENTS
#: the humanoid joint whose offset is each limb's bone (from its parent joint)
_BONE_JOINT = {"luarm": "left_elbow", "llarm": "left_wrist", "ruarm": "right_elbow", "rlarm": "right_wrist",
               "luleg": "left_knee", "llleg": "left_ankle", "ruleg": "right_knee", "rlleg": "right_ankle"}
#: the renderer's limb capsules: shape name -> segment
_LIMB_SHAPE = {"luarm": "luarm", "llarm": "llarm", "ruarm": "ruarm", "rlarm": "rlarm", "luleg": "luleg",
               "llleg": "llleg", "ruleg": "ruleg", "rlleg": "rlleg"}
_FLOOR_SOFTNESS_M = 0.02   # soft minimum over the joints' heights: smooth when the lowest joint changes


@dataclass(frozen=True)
class ShapeScales:
    """Length factors (:data:`LENGTH_KEYS`) and radius factors (:data:`RADIUS_KEYS`, clpfpso's segments)."""

    jitter: float
    length: dict
    radius: dict

    def as_meta(self) -> dict:
        r = lambda d: {k: round(float(v), 5) for k, v in d.items()}  # noqa: E731
        return {"jitter": self.jitter, "length": r(self.length), "radius": r(self.radius)}


def draw_shape_scales(rng: np.random.Generator, jitter: float) -> ShapeScales:
    """Factors in ``[1 - jitter, 1 + jitter]`` (module docstring); ``0 <= jitter < 0.5``."""
    j = float(jitter)
    if not 0.0 <= j < 0.5:
        raise InputError(f"must be in [0, 0.5), got {jitter!r}", field="shape_jitter")
    lo, hi = 1.0 - j, 1.0 + j

    def one():
        return float(rng.uniform(lo, hi))

    def pair():
        base = one()
        return [float(np.clip(base * (1.0 + rng.uniform(-j / 5, j / 5)), lo, hi)) for _ in range(2)]

    length = {"spine": one(), "head": one(), "hip_width": one(), "shoulder_width": one()}
    for a, b in (("luarm", "ruarm"), ("llarm", "rlarm"), ("luleg", "ruleg"), ("llleg", "rlleg")):
        length[a], length[b] = pair()
    radius = {"pelvis": one(), "torso": one(), "head": one()}
    for a, b in (("luarm", "ruarm"), ("llarm", "rlarm"), ("luleg", "ruleg"), ("llleg", "rlleg")):
        radius[a], radius[b] = pair()
    return ShapeScales(jitter=j, length={k: length[k] for k in LENGTH_KEYS},
                       radius={k: radius[k] for k in RADIUS_KEYS})


def scaled_humanoid(hum: deepmimic.Humanoid, sc: ShapeScales) -> deepmimic.Humanoid:
    """A copy of ``hum`` with its link offsets scaled by ``sc``: chest and neck offsets (and the shoulders'
    height on the chest) by ``spine``, the hips' and shoulders' lateral offsets by ``hip_width`` /
    ``shoulder_width``, each limb bone by its factor, the head (size of the neck link's sphere, which sets
    the head joint) by ``head``."""
    L = sc.length
    joints = {}
    for name, j in hum.joints.items():
        off = j.offset.copy()
        if name in ("chest", "neck"):
            off[1] *= L["spine"]
        elif name.endswith("_shoulder"):
            off[0] *= L["spine"]
            off[1] *= L["spine"]
            off[2] *= L["shoulder_width"]
        elif name.endswith("_hip"):
            off[2] *= L["hip_width"]
        else:
            for seg, jn in _BONE_JOINT.items():
                if jn == name:
                    off = off * L[seg]
        joints[name] = dataclasses.replace(j, offset=off)
    shapes = dict(hum.shapes)
    shapes["neck"] = [dataclasses.replace(s, origin=s.origin * L["head"], size=tuple(v * L["head"] for v in s.size))
                      if s.kind == "sphere" else s for s in hum.shapes.get("neck", [])]
    return deepmimic.Humanoid(joints=joints, shapes=shapes, source=f"{hum.source} (scaled)")


def floor_offset(hum0: deepmimic.Humanoid, hum1: deepmimic.Humanoid, poses: deepmimic.PoseSample) -> np.ndarray:
    """Per-frame root height change (m) that keeps the soft-lowest joint of ``hum1`` at the height ``hum0``'s
    has in ``poses`` (stance foot on the floor, hands on it in a cartwheel)."""
    def soft_low(hum):
        z = deepmimic.joints15(hum, deepmimic.forward_kinematics(hum, poses))[..., 2] / 1000.0
        m = z.min(axis=1, keepdims=True)
        return m[:, 0] - _FLOOR_SOFTNESS_M * np.log(np.exp(-(z - m) / _FLOOR_SOFTNESS_M).sum(axis=1))
    return soft_low(hum0) - soft_low(hum1)


def scaled_body_shapes(sc: ShapeScales) -> list:
    """:data:`~clpfpso.synth.render.BODY_SHAPES` with lengths and thicknesses scaled by ``sc`` (hands and feet
    unchanged)."""
    L, R = sc.length, sc.radius
    out = []
    for name, link, kind, params, mat in render.BODY_SHAPES:
        if kind == "ellipsoid":
            c, semi = np.array(params[0], float), np.array(params[1], float)
            if name == "pelvis":
                semi *= [R["pelvis"], 1.0, R["pelvis"] * L["hip_width"]]
            elif name == "abdomen":
                c[1] *= L["spine"]
                semi *= [R["torso"], L["spine"], R["torso"]]
            elif name == "chest":
                c[1] *= L["spine"]
                semi *= [R["torso"], L["spine"], R["torso"] * L["shoulder_width"]]
            elif name in ("head", "hair"):
                c *= [1.0, L["head"], 1.0]
                semi *= [R["head"], L["head"], R["head"]]
            out.append((name, link, kind, (tuple(c), tuple(semi)), mat))
        else:
            a, b, ra, rb = params
            a, b = np.array(a, float), np.array(b, float)
            if name == "neck":
                a, b, ra, rb = a * L["head"], b * L["head"], ra * R["head"], rb * R["head"]
            elif name in _LIMB_SHAPE:
                s = _LIMB_SHAPE[name]
                a, b, ra, rb = a * L[s], b * L[s], ra * R[s], rb * R[s]
            out.append((name, link, kind, (tuple(a), tuple(b), ra, rb), mat))
    return out


def scaled_render_radii(sc: ShapeScales) -> dict:
    """:data:`~clpfpso.synth.render.RENDER_RADII_MM` times each segment's radius factor."""
    return {k: v * sc.radius[k.rsplit("_", 1)[0]] for k, v in render.RENDER_RADII_MM.items()}


# ----- loose clothing --------------------------------------------------------------------------------------
_TOPS = [(40, 40, 170), (150, 70, 30), (40, 140, 40), (30, 150, 200), (120, 40, 120), (20, 90, 230),
         (160, 160, 40), (80, 30, 30)]
_BOTTOMS = [(90, 40, 15), (35, 35, 35), (25, 55, 95), (40, 85, 25), (110, 30, 140), (30, 30, 120)]


@dataclass(frozen=True)
class Outfit:
    """What :func:`draw_outfit` chose: garment kinds and sizes (m), for :func:`garment_primitives`."""

    bottom: str            # "skirt", "dress", "wide_trousers"
    top: str               # "loose_shirt", "jacket" (a dress has its own top: "dress")
    sleeves: str           # "wide_short", "wide_long"
    hair: str              # "big", "long"
    slack: float           # how far the top hangs beyond the torso (m)
    hem: float             # top's hem below the root joint (m)
    skirt_length: float    # from the root joint along the thighs (m)
    skirt_flare: float     # hem radius (m), at least enclosing the legs
    trouser_flare: float   # trouser hem radius at the ankle (m)
    sleeve_slack: float    # sleeve radius beyond the arm (m)
    hair_scale: float

    def as_meta(self) -> dict:
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in dataclasses.asdict(self).items()}


def draw_outfit(rng: np.random.Generator, look: render.Appearance) -> tuple[Outfit, render.Appearance]:
    """A random loose outfit and the appearance with its colours (``top``, ``bottom``; the body's ``shirt``
    becomes the top's colour, and under a skirt or dress the legs are tights or skin)."""
    pick = lambda lst: np.clip(np.array(lst[rng.integers(len(lst))], float) + rng.normal(0, 8, 3), 0, 255)  # noqa: E731
    bottom = ("skirt", "dress", "wide_trousers")[int(rng.integers(3))]
    top = "dress" if bottom == "dress" else ("loose_shirt", "jacket")[int(rng.integers(2))]
    o = Outfit(bottom=bottom, top=top, sleeves=("wide_short", "wide_long")[int(rng.integers(2))],
               hair=("big", "long")[int(rng.integers(2))], slack=float(rng.uniform(0.03, 0.07)),
               hem=float(rng.uniform(0.12, 0.22) if top == "jacket" else rng.uniform(0.0, 0.06)),
               skirt_length=float(rng.uniform(0.42, 0.58)), skirt_flare=float(rng.uniform(0.26, 0.34)),
               trouser_flare=float(rng.uniform(0.085, 0.12)), sleeve_slack=float(rng.uniform(0.015, 0.035)),
               hair_scale=float(rng.uniform(1.3, 1.6)))
    colors = dict(look.colors)
    colors["top"] = pick(_TOPS)
    colors["bottom"] = colors["top"] if bottom == "dress" else pick(_BOTTOMS)
    colors["shirt"] = colors["top"]                      # arms under the sleeves
    if bottom == "wide_trousers":
        colors["trousers"] = colors["bottom"]
    elif rng.uniform() < 0.5:
        colors["trousers"] = colors["skin"]              # bare legs under the skirt
    else:
        colors["trousers"] = np.clip(np.array([30.0, 30.0, 40.0]) + rng.normal(0, 6, 3), 0, 255)   # tights
    return o, render.Appearance(colors)


def _ones() -> ShapeScales:
    return ShapeScales(0.0, {k: 1.0 for k in LENGTH_KEYS}, {k: 1.0 for k in RADIUS_KEYS})


def garment_primitives(fk: dict, i: int, outfit: Outfit, sc: ShapeScales | None = None) -> list:
    """World primitives (mm) of ``outfit`` at frame ``i``: ``(name, kind, params, material, inside)`` with
    ``inside`` the body primitives (:data:`~clpfpso.synth.render.BODY_SHAPES` names) each garment encloses."""
    sc = sc or _ones()
    L, Rf = sc.length, sc.radius
    o = outfit

    def link(name):
        return fk[name][0][i], fk[name][1][i]

    def point(name, local):
        R, p = link(name)
        return p + R @ (np.asarray(local, float) * 1000.0)

    def ring(name, centre, fwd, lat):
        R, p = link(name)
        return p + R @ (np.asarray(centre, float) * 1000.0), R[:, [0, 2]] * (np.array([fwd, lat]) * 1000.0)

    out = []
    # the top: from the shoulder line (chest link) to a hem on the hips (root link)
    c0, U0 = ring("chest", (-0.01, 0.215 * L["spine"], 0.0), 0.11 * Rf["torso"] + o.slack,
                  0.20 * L["shoulder_width"] + o.slack)
    c1, U1 = ring("root", (0.0, -o.hem, 0.0), 0.12 * Rf["torso"] + o.slack,
                  0.165 * L["hip_width"] * Rf["pelvis"] + o.slack)
    out.append(("top", "frustum", (c0, U0, c1, U1), "top", ("chest", "abdomen", "pelvis", "neck")))
    if o.bottom in ("skirt", "dress"):
        R, p = link("root")
        knees = [link(k)[1] for k in ("left_knee", "right_knee")]
        hips = [link(k)[1] for k in ("left_hip", "right_hip")]
        # the skirt hangs along the pelvis's down axis, drawn towards the thighs when they are together; a
        # leg kicked high or splayed (cartwheel) comes out under the hem instead of stretching the skirt
        u = -R[:, 1] + sum((k - h) / max(float(np.linalg.norm(k - h)), 1e-9) for k, h in zip(knees, hips)) / 2.0
        u /= max(float(np.linalg.norm(u)), 1e-9)
        hem_c = p + u * (o.skirt_length * 1000.0)
        spread = max(float(np.linalg.norm((k - hem_c) - ((k - hem_c) @ u) * u)) for k in knees)
        r_hem = min(max(o.skirt_flare * 1000.0, spread + 90.0), 1.25 * o.skirt_flare * 1000.0)
        top_c, top_U = ring("root", (0.0, 0.0, 0.0), 0.115 * Rf["pelvis"] + 0.012,
                            0.17 * L["hip_width"] * Rf["pelvis"] + 0.012)
        e1 = R[:, 0] - (R[:, 0] @ u) * u
        e1 /= max(float(np.linalg.norm(e1)), 1e-9)
        e2 = np.cross(u, e1)
        out.append(("skirt", "frustum", (top_c, top_U, hem_c, np.stack([e1, e2], axis=1) * r_hem), "bottom",
                    ("pelvis", "luleg", "ruleg")))
    else:
        for side, s in (("left", "l"), ("right", "r")):
            hip, knee, ankle = (link(f"{side}_{j}")[1] for j in ("hip", "knee", "ankle"))
            kind, params = render.frustum(hip, knee, (0.085 * Rf[f"{s}uleg"] + 0.015) * 1000.0,
                                          (0.062 * Rf[f"{s}uleg"] + 0.02) * 1000.0)
            out.append((f"{s}trouser", kind, params, "bottom", (f"{s}uleg",)))
            kind, params = render.frustum(knee, ankle, (0.062 * Rf[f"{s}lleg"] + 0.018) * 1000.0,
                                          o.trouser_flare * 1000.0)
            out.append((f"{s}trouser_low", kind, params, "bottom", (f"{s}lleg",)))
    for side, s in (("left", "l"), ("right", "r")):
        sh = point(f"{side}_shoulder", (0.0, 0.03, 0.0))
        el = link(f"{side}_elbow")[1]
        short = o.sleeves == "wide_short"
        end = sh + (el - sh) * (0.75 if short else 1.0)
        kind, params = render.frustum(sh, end, (0.05 * Rf[f"{s}uarm"] + o.sleeve_slack) * 1000.0,
                                      (0.045 * Rf[f"{s}uarm"] + 1.6 * o.sleeve_slack) * 1000.0)
        out.append((f"{s}sleeve", kind, params, "top", (f"{s}uarm",)))
        if not short:
            wr = link(f"{side}_wrist")[1]
            kind, params = render.frustum(el, el + 0.85 * (wr - el), (0.042 * Rf[f"{s}larm"] + o.sleeve_slack) * 1000.0,
                                          (0.036 * Rf[f"{s}larm"] + 2.2 * o.sleeve_slack) * 1000.0)
            out.append((f"{s}sleeve_low", kind, params, "top", (f"{s}larm",)))
    R, p = link("neck")
    hs = L["head"]
    if o.hair == "big":
        c = point("neck", (-0.03, 0.19 * hs, 0.0))
        A = R * (np.array([0.095 * o.hair_scale, 0.09 * (0.5 + 0.5 * o.hair_scale), 0.088 * o.hair_scale])
                 * Rf["head"] * 1000.0)
    else:
        c = point("neck", (-0.075, 0.06 * hs, 0.0))
        A = R * (np.array([0.06, 0.16 * hs * o.hair_scale / 1.45, 0.11]) * Rf["head"] * 1000.0)
    out.append(("hair_loose", "ellipsoid", (c, A), "hair", ()))
    return out


# ----- props -----------------------------------------------------------------------------------------------
def make_prop(rng: np.random.Generator, kind: str, xy) -> render.Prop:
    """A ``"pole"`` (radius 60-110 mm, 2.0-2.6 m high, on a round foot) or a ``"chair"`` (seat 450 mm high,
    a backrest on a random side) standing at ``xy`` (mm), coloured from ``rng``."""
    xy = np.asarray(xy, dtype=np.float64)
    color = np.clip(np.array([60.0, 100.0, 140.0]) + rng.normal(0.0, 35.0, 3), 20, 235)
    if kind == "pole":
        r, h = float(rng.uniform(60.0, 110.0)), float(rng.uniform(2000.0, 2600.0))
        parts = [("prim", *render.frustum(np.r_[xy, 0.0], np.r_[xy, h], r, r), color),
                 ("prim", *render.frustum(np.r_[xy, 0.0], np.r_[xy, 30.0], r + 130.0, r + 120.0), color * 0.7)]
        info = {"kind": kind, "xy_mm": [round(float(v), 1) for v in xy], "radius_mm": round(r, 1),
                "height_mm": round(h, 1)}
        half = r + 130.0
    elif kind == "chair":
        side = int(rng.integers(4))
        seat, leg, back = 450.0, 40.0, 450.0
        parts = [("box", render.Occluder(center=xy.copy(), size=np.array([seat, seat, 40.0]), color=color,
                                         z0=410.0))]
        for dx in (-1, 1):
            for dy in (-1, 1):
                c = xy + np.array([dx, dy]) * (seat / 2 - leg / 2)
                parts.append(("box", render.Occluder(center=c, size=np.array([leg, leg, 410.0]), color=color * 0.8)))
        d = np.array([(1, 0), (-1, 0), (0, 1), (0, -1)][side], float)
        size = np.array([40.0, seat, back]) if d[0] else np.array([seat, 40.0, back])
        parts.append(("box", render.Occluder(center=xy + d * (seat / 2 - 20.0), size=size, color=color, z0=450.0)))
        info = {"kind": kind, "xy_mm": [round(float(v), 1) for v in xy], "seat_height_mm": 450.0,
                "backrest_side": ["+x", "-x", "+y", "-y"][side]}
        half = seat / math.sqrt(2.0)
    else:
        raise InputError(f"must be 'pole' or 'chair', got {kind!r}", field="prop")
    info["half_size_mm"] = round(half, 1)
    return render.Prop(kind=kind, xy=xy, parts=parts, info=info)


def place_prop(rng: np.random.Generator, joints_xy: np.ndarray, cameras, avoid=None,
               area_radius: float = 2200.0) -> render.Prop:
    """A prop (kind from ``rng``) near the subject but clear of it: among random points within
    ``area_radius`` mm of the centre, the first whose distance to every joint of every frame
    (``joints_xy`` ``(..., 2)`` mm) is between its half size + 350 mm and that + 400 mm, at least 800 mm from
    each camera and from ``avoid`` (an Occluder); failing that, the valid point farthest from the subject."""
    kind = ("pole", "chair")[int(rng.integers(2))]
    dims = int(rng.integers(2 ** 63))                  # the prop's own stream: same sizes wherever it stands
    half = make_prop(np.random.default_rng(dims), kind, np.zeros(2)).info["half_size_mm"]
    pts = np.asarray(joints_xy, dtype=np.float64).reshape(-1, 2)
    n = 400
    rad = area_radius * np.sqrt(rng.uniform(0.0, 1.0, n))
    ang = rng.uniform(0.0, 2.0 * math.pi, n)
    cand = np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1)
    d = np.sqrt(((cand[:, None, :] - pts[None, :, :]) ** 2).sum(axis=2)).min(axis=1)
    ok = np.ones(n, bool)
    for c in cameras:
        ok &= np.hypot(*(cand - np.asarray(c.center[:2])).T) > 800.0 + half
    if avoid is not None:
        ok &= np.hypot(*(cand - np.asarray(avoid.center)).T) > 800.0 + half
    clear = half + 350.0
    near = ok & (d >= clear) & (d <= clear + 400.0)
    if np.any(near):
        k = int(np.argmax(near))
    elif np.any(ok & (d >= clear)):
        k = int(np.argmax(np.where(ok, d, -1.0)))
    else:
        k = int(np.argmax(d))
    prop = make_prop(np.random.default_rng(dims), kind, cand[k])
    prop.info["clearance_mm"] = round(float(d[k]), 1)
    return prop

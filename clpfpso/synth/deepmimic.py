"""DeepMimic motion clips and the DeepMimic humanoid: loading, looping, resampling, forward kinematics.

Input formats
-------------
* Clip (``.txt``, JSON): ``{"Loop": "wrap" | "none", "Frames": [[...], ...]}``.  Each frame is ``dt`` (s, time
  to the next frame; the last frame's ``dt`` is unused), root position (3, m), root quaternion ``(w, x, y, z)``,
  then, in this order, chest, neck, right hip, right knee, right ankle, right shoulder, right elbow, left hip,
  left knee, left ankle, left shoulder, left elbow: four numbers (a quaternion) for a spherical joint and one
  angle (rad, about the URDF joint axis) for a revolute one (knees, elbows); 44 numbers in all.  Axes: y up,
  x forward, z to the right of the character.  In a ``"wrap"`` clip the last frame ends the cycle (it is the
  first pose again, moved on by one cycle of root motion).
* Skeleton: ``humanoid.urdf``; joint offsets are its ``<joint><origin xyz>`` times :data:`URDF_SCALE` (pybullet
  loads the model with ``globalScaling=0.25``); knee/elbow axes are its ``<axis>``.  Offsets are in the parent
  link's frame; a joint's rotation is the parent's rotation times the joint's local rotation.

What this module does
---------------------
* :func:`load_clip` parses and validates a clip into a :class:`Clip`: per key frame the root *heading frame*
  (planar position and heading in the world, z up), the root height, the root *tilt* (orientation with the
  heading removed) and the twelve local joint rotations as quaternions.  The heading is the yaw of the
  pelvis's forward axis, or, in clips where that axis comes near vertical (backflip, spin), the swing-twist
  heading, which stays continuous through inverted poses.  A wrap clip's seam is closed: the mismatch
  (a few degrees) between the last and the first key pose is spread linearly over the cycle, so looping has
  no jump; for forward locomotion the per-cycle heading change is twice the angle of the root's chord over
  the cycle (the pelvis yaw of the last key frame is unreliable in these clips), otherwise the heading
  change itself.  Root motion continues across loops: each loop adds the clip's per-cycle planar
  displacement and heading change (composed in the character's heading frame).  A ``"none"`` clip (kick,
  punch) is sampled only within its duration (or held at its ends).
* :func:`plan_motion` builds a :class:`Motion` of ``n`` frames at ``fps`` by sampling clips (linear
  interpolation of positions/heading, slerp of rotations): ``"walk"`` walks straight through the centre and,
  when the next stride would leave the capture disc, turns left with the turning clip until it heads back to
  the centre; any other clip, or a '+'-joined list of clips, plays in order (non-looping clips once, the
  looping ones sharing the rest), curved round by a constant extra yaw when its path would leave the
  capture disc.  At a switch between clips the new clip starts at the phase whose pose is closest to the
  current one (gait phase kept; a non-looping clip at its start) and the remaining difference fades out over
  :data:`BLEND_S` (longer for large differences).  The path is finally centred on the origin.
* :func:`forward_kinematics` gives every link's world rotation and origin (mm, z up, right-handed: x forward of
  the clip's first frame, y left, z up); :func:`joints15` maps them to clpfpso's 15 joints.

Mapping to clpfpso joints: pelvis = root link origin (midway between the hips), thorax = neck joint (base of
the neck), head = top of the head (neck joint + the URDF head sphere's centre height + radius along the
head's up axis), shoulders/elbows/hips/knees/ankles = those joints, wrist = the URDF ``*_wrist`` joint.
"""
from __future__ import annotations

import json
import math
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from clpfpso.errors import InputError
from clpfpso.synth import quat as Q

__all__ = [
    "URDF_SCALE", "CLIP_JOINTS", "JOINT_NAMES", "BLEND_S", "MIN_SHARE_S", "CLIPS", "Humanoid", "Clip", "Motion",
    "load_humanoid", "load_clip", "packaged_clip", "parse_clip_list", "plan_motion", "forward_kinematics",
    "joints15",
]

URDF_SCALE = 0.25
#: local joints of a clip frame, in file order after the root
CLIP_JOINTS = ("chest", "neck", "right_hip", "right_knee", "right_ankle", "right_shoulder", "right_elbow",
               "left_hip", "left_knee", "left_ankle", "left_shoulder", "left_elbow")
#: clpfpso's joint order (CONTRIBUTING.md)
JOINT_NAMES = ("pelvis", "thorax", "head", "lshoulder", "lelbow", "lwrist", "rshoulder", "relbow", "rwrist",
               "lhip", "lknee", "lankle", "rhip", "rknee", "rankle")
_TURN_CLEARANCE = 1.2  # m: how far a left turn of the turning clip reaches beyond where it starts
BLEND_S = 0.3  # s: long enough to hide a pose jump of ~20 degrees, short next to a 1.2 s gait cycle
#: rad/s: the fastest a transition offset may unwind (a BLEND_S blend already hides 60 degrees at this rate;
#: larger gaps, e.g. restarting a kick from its end pose, blend for longer)
_BLEND_RATE = math.radians(200.0)
#: packaged clips (clpfpso/data, see PROVENANCE.md): name -> file.  kick and punch do not loop; the walker
#: clips (walk_forward, turn*) are one gait cycle each, "turn" turns left ~56 degrees per cycle
CLIPS = {"walk": "humanoid3d_walk.txt", "turn": "walker_turn_left1.txt", "run": "humanoid3d_run.txt",
         "jump": "humanoid3d_jump.txt", "kick": "humanoid3d_kick.txt", "punch": "humanoid3d_punch.txt",
         "spinkick": "humanoid3d_spinkick.txt", "spin": "humanoid3d_spin.txt", "dance_a": "humanoid3d_dance_a.txt",
         "dance_b": "humanoid3d_dance_b.txt", "cartwheel": "humanoid3d_cartwheel.txt",
         "backflip": "humanoid3d_backflip.txt", "walk_forward": "walker_0walk_forward.txt",
         "turn_wide": "walker_turn_left0.txt", "turn_right": "walker_turn_right1.txt",
         "turn_right_tight": "walker_turn_right0.txt"}
#: below this horizontal length of the pelvis's forward axis (some key frame) the clip's heading is taken from
#: the swing-twist decomposition instead of the forward axis's yaw (inverted or pitched poses: backflip, spin)
_MIN_FORWARD_HORIZONTAL = 0.3
#: a wrap clip's per-cycle turn is read off its root chord only when the chord is this long and agrees with
#: the pelvis heading change within _CHORD_AGREE (forward locomotion); otherwise the heading change is used
_CHORD_MIN_M = 0.5
_CHORD_AGREE = math.radians(12.0)
#: a looping clip in a '+' list plays at least this long (s)
MIN_SHARE_S = 1.0

# clip (y up, x forward, z right) -> clpfpso world (z up, x forward, y left): a +90 degree turn about x
_M = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
_QM = np.array([math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0])


# ----- skeleton --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class UrdfJoint:
    name: str
    type: str              # "fixed", "spherical", "revolute"
    parent_link: str
    child_link: str
    offset: np.ndarray     # (3,) m, scaled, in the parent link's frame
    axis: np.ndarray       # (3,) unit axis for revolute joints


@dataclass(frozen=True)
class Shape:
    """One collision shape of a URDF link (scaled, in the link's frame)."""

    kind: str              # "sphere", "capsule", "box"
    origin: np.ndarray     # (3,) m
    rpy: np.ndarray        # (3,) rad
    size: tuple            # sphere (r,), capsule (length, r), box (sx, sy, sz)


@dataclass
class Humanoid:
    """The DeepMimic humanoid: joints in topological order, link collision shapes, and derived lengths."""

    joints: dict            # name -> UrdfJoint, parents before children
    shapes: dict            # link name -> list[Shape]
    source: str = ""

    @property
    def head_top(self) -> float:
        """Height (m) of the top of the head above the neck joint along the head's up (y) axis."""
        s = [sh for sh in self.shapes.get("neck", []) if sh.kind == "sphere"]
        if not s:
            raise InputError("the humanoid has no sphere on link 'neck' to take the head size from", self.source)
        return float(s[0].origin[1] + s[0].size[0])

    def parent_joint(self, name: str) -> str | None:
        """Name of the joint whose child link is ``name``'s parent link (None for the root)."""
        pl = self.joints[name].parent_link
        for j in self.joints.values():
            if j.child_link == pl:
                return j.name
        return None


def _floats(text, n, where, path) -> np.ndarray:
    try:
        v = np.array([float(x) for x in str(text).split()])
    except ValueError:
        raise InputError(f"expected {n} numbers, got {text!r}", path, where) from None
    if v.size != n or not np.all(np.isfinite(v)):
        raise InputError(f"expected {n} finite numbers, got {text!r}", path, where)
    return v


def load_humanoid(path=None, scale: float = URDF_SCALE) -> Humanoid:
    """Parse ``humanoid.urdf`` (the packaged one by default) with :mod:`xml.etree`; lengths times ``scale``."""
    if path is None:
        text = resources.files("clpfpso.data").joinpath("humanoid.urdf").read_text(encoding="utf-8")
        src = "clpfpso/data/humanoid.urdf"
    else:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as e:
            raise InputError(f"cannot read: {e}", path) from None
        src = str(path)
    text = text.rstrip("\x00\r\n\t ")  # pybullet's humanoid.urdf ends with a NUL byte
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise InputError(f"not valid XML: {e}", src) from None
    shapes: dict = {}
    for link in root.findall("link"):
        lst = []
        for col in link.findall("collision"):
            o = col.find("origin")
            xyz = _floats(o.get("xyz", "0 0 0"), 3, "origin xyz", src) * scale if o is not None else np.zeros(3)
            rpy = _floats(o.get("rpy", "0 0 0"), 3, "origin rpy", src) if o is not None else np.zeros(3)
            g = col.find("geometry")
            if g is None:
                continue
            if g.find("sphere") is not None:
                lst.append(Shape("sphere", xyz, rpy, (float(g.find("sphere").get("radius")) * scale,)))
            elif g.find("capsule") is not None:
                c = g.find("capsule")
                lst.append(Shape("capsule", xyz, rpy, (float(c.get("length")) * scale,
                                                       float(c.get("radius")) * scale)))
            elif g.find("box") is not None:
                lst.append(Shape("box", xyz, rpy,
                                 tuple(_floats(g.find("box").get("size"), 3, "box size", src) * scale)))
        shapes[link.get("name")] = lst
    joints: dict = {}
    raw = []
    for j in root.findall("joint"):
        name, typ = j.get("name"), j.get("type")
        parent, child = j.find("parent"), j.find("child")
        if not name or parent is None or child is None:
            raise InputError("a <joint> needs a name, <parent link> and <child link>", src)
        o = j.find("origin")
        off = _floats(o.get("xyz", "0 0 0"), 3, f"joint {name} origin", src) * scale if o is not None else np.zeros(3)
        if o is not None and np.any(_floats(o.get("rpy", "0 0 0"), 3, f"joint {name} rpy", src) != 0):
            raise InputError(f"joint {name}: a non-zero origin rpy is not supported", src)
        a = j.find("axis")
        axis = _floats(a.get("xyz"), 3, f"joint {name} axis", src) if a is not None else np.array([0.0, 0.0, 1.0])
        if np.linalg.norm(axis) == 0:
            raise InputError(f"joint {name}: zero axis", src)
        raw.append(UrdfJoint(name, typ, parent.get("link"), child.get("link"), off, axis / np.linalg.norm(axis)))
    # topological order: a joint after the joint that produces its parent link
    by_child = {j.child_link: j for j in raw}
    done: set = set()

    def visit(j, depth=0):
        if j.name in done:
            return
        if depth > len(raw):
            raise InputError("the joint tree has a cycle", src)
        p = by_child.get(j.parent_link)
        if p is not None:
            visit(p, depth + 1)
        joints[j.name] = j
        done.add(j.name)

    for j in raw:
        visit(j)
    missing = [n for n in CLIP_JOINTS + ("root", "left_wrist", "right_wrist") if n not in joints]
    if missing:
        raise InputError(f"the humanoid lacks joints {missing}", src)
    return Humanoid(joints=joints, shapes=shapes, source=src)


# ----- clips -----------------------------------------------------------------------------------------------
def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Planar rigid transforms ``(..., 3)`` = (x, y, heading): ``a`` then ``b`` in ``a``'s frame."""
    ca, sa = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([a[..., 0] + ca * b[..., 0] - sa * b[..., 1],
                     a[..., 1] + sa * b[..., 0] + ca * b[..., 1], a[..., 2] + b[..., 2]], axis=-1)


def _inverse(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([-(c * a[..., 0] + s * a[..., 1]), s * a[..., 0] - c * a[..., 1], -a[..., 2]], axis=-1)


@dataclass
class PoseSample:
    """Poses at some times: planar heading frame (x, y m, heading rad), root height (m), root tilt quaternion
    (orientation with heading removed, clpfpso world axes) and local joint quaternions (``CLIP_JOINTS``)."""

    frame: np.ndarray     # (n, 3)
    height: np.ndarray    # (n,)
    tilt: np.ndarray      # (n, 4)
    local: np.ndarray     # (n, 12, 4)


@dataclass
class Clip:
    """A parsed clip. Key-frame arrays are relative to the first key frame's heading frame."""

    name: str
    times: np.ndarray      # (k,) s, times[0] = 0, times[-1] = duration
    keys: PoseSample       # k key frames (seam closed for wrap clips)
    wrap: bool
    source: str = ""
    cycle: np.ndarray = field(default_factory=lambda: np.zeros(3))  # per-cycle planar motion

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def sample(self, s, hold: bool = False) -> PoseSample:
        """Poses at clip times ``s`` (s; unwrapped: ``s`` beyond the cycle loops with root motion).  A clip that
        does not loop raises for ``s`` outside ``[0, duration]``, or with ``hold`` holds its first/last pose."""
        s = np.atleast_1d(np.asarray(s, dtype=np.float64))
        T = self.duration
        if self.wrap:
            k = np.floor(s / T)
            phase = s - k * T
        else:
            if not hold and (np.any(s < -1e-9) or np.any(s > T + 1e-9)):
                raise InputError(f"clip '{self.name}' does not loop and lasts {T:.3f} s", self.source)
            k = np.zeros_like(s)
            phase = np.clip(s, 0.0, T)
        i = np.clip(np.searchsorted(self.times, phase, side="right") - 1, 0, len(self.times) - 2)
        u = (phase - self.times[i]) / (self.times[i + 1] - self.times[i])
        kf = self.keys
        fr = kf.frame[i] + (kf.frame[i + 1] - kf.frame[i]) * u[:, None]
        # k whole cycles of root motion before this phase
        base = np.zeros((len(s), 3))
        for n in np.unique(k):
            sel = k == n
            base[sel] = _cycle_power(self.cycle, int(n))
        return PoseSample(frame=_compose(base, fr),
                          height=kf.height[i] + (kf.height[i + 1] - kf.height[i]) * u,
                          tilt=Q.slerp(kf.tilt[i], kf.tilt[i + 1], u),
                          local=Q.slerp(kf.local[i], kf.local[i + 1], u[:, None]))


def _cycle_power(c: np.ndarray, n: int) -> np.ndarray:
    out = np.zeros(3)
    step = c if n >= 0 else _inverse(c)
    for _ in range(abs(n)):
        out = _compose(out, step)
    return out


def packaged_clip(name: str) -> Clip:
    """One of :data:`CLIPS` from clpfpso/data."""
    if name not in CLIPS:
        raise InputError(f"unknown clip {name!r}; packaged clips: {', '.join(sorted(CLIPS))}", field="clip")
    text = resources.files("clpfpso.data").joinpath(CLIPS[name]).read_text(encoding="utf-8")
    return _parse_clip(text, name, f"clpfpso/data/{CLIPS[name]}", load_humanoid())


def load_clip(path, humanoid: Humanoid | None = None, name: str | None = None) -> Clip:
    """Parse and validate a DeepMimic clip file (module docstring); raises InputError naming the file."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise InputError(f"cannot read: {e}", path) from None
    return _parse_clip(text, name or Path(path).stem, str(path), humanoid or load_humanoid())


def _parse_clip(text: str, name: str, src: str, hum: Humanoid) -> Clip:
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"not valid JSON: {e.msg} at line {e.lineno}", src) from None
    if not isinstance(obj, dict) or "Frames" not in obj:
        raise InputError("missing (a clip is {\"Loop\": ..., \"Frames\": [...]})", src, "Frames")
    loop = obj.get("Loop", "wrap")
    if loop not in ("wrap", "none"):
        raise InputError(f"must be 'wrap' or 'none', got {loop!r}", src, "Loop")
    sizes = [1 if hum.joints[j].type == "revolute" else 4 for j in CLIP_JOINTS]
    width = 8 + sum(sizes)
    frames = obj["Frames"]
    if not isinstance(frames, list) or len(frames) < 2:
        raise InputError("needs at least 2 frames", src, "Frames")
    try:
        a = np.array(frames, dtype=np.float64)
    except (ValueError, TypeError):
        raise InputError(f"every frame must be a list of {width} numbers", src, "Frames") from None
    if a.ndim != 2 or a.shape[1] != width:
        raise InputError(f"every frame must have {width} numbers, got shape {a.shape}", src, "Frames")
    if not np.all(np.isfinite(a)):
        raise InputError("contains non-finite numbers", src, "Frames")
    dt = a[:-1, 0]
    if np.any(dt <= 0):
        raise InputError(f"frame {int(np.argmax(dt <= 0))}: dt must be > 0", src, "Frames")
    times = np.concatenate([[0.0], np.cumsum(dt)])
    # root: clip axes -> clpfpso world axes (positions by _M, orientations by the quaternion of _M)
    rn = np.linalg.norm(a[:, 4:8], axis=1)
    if np.any(rn < 0.5):
        raise InputError(f"frame {int(np.argmax(rn < 0.5))}: root quaternion is not unit length", src, "Frames")
    pos = a[:, 1:4] @ _M.T
    qroot = Q.mul(_QM, Q.normalize(a[:, 4:8]))
    local = np.empty((len(a), len(CLIP_JOINTS), 4))
    col = 8
    for k, (jn, n) in enumerate(zip(CLIP_JOINTS, sizes)):
        if n == 4:
            qn = np.linalg.norm(a[:, col:col + 4], axis=1)
            if np.any(qn < 0.5):
                raise InputError(f"frame {int(np.argmax(qn < 0.5))}: joint {jn} quaternion is not unit length",
                                 src, "Frames")
            local[:, k] = Q.normalize(a[:, col:col + 4])
        else:
            local[:, k] = Q.from_axis_angle(hum.joints[jn].axis, a[:, col])
        col += n
    if np.hypot(*Q.to_matrix(qroot)[:, :2, 0].T).min() >= _MIN_FORWARD_HORIZONTAL:
        heading = np.unwrap(Q.yaw_z(qroot))
    else:
        # the forward axis comes near vertical (flips, spins with the body pitched): its yaw jumps by up to
        # 180 degrees between key frames.  The swing-twist heading (the z rotation that leaves the smallest
        # tilt from upright; upright is _QM) stays continuous through such poses.
        qu = Q.mul(qroot, Q.conj(_QM))
        heading = np.unwrap(2.0 * np.arctan2(qu[:, 3], qu[:, 0]))
    world = np.stack([pos[:, 0], pos[:, 1], heading], axis=1)
    rel = _compose(_inverse(world[0])[None], world)             # heading frames relative to key frame 0
    rel[:, 2] = heading - heading[0]
    tilt = Q.mul(Q.from_axis_angle([0.0, 0.0, 1.0], -heading), qroot)
    height = pos[:, 2].copy()
    wrap = loop == "wrap"
    if wrap:
        # close the seam: spread the last-vs-first mismatch over the cycle.  For forward locomotion the
        # per-cycle heading change is taken from the root *path* (twice the chord's angle, exact for a
        # constant-curvature path), not from the pelvis yaw, whose value at the last key frame is off by
        # several degrees in these clips (the walk would otherwise curve by ~7 degrees per cycle while its root
        # moves dead straight).  The chord only means that when the clip walks forwards: where it is short
        # (dancing on the spot), points sideways or backwards (cartwheel, backflip) or disagrees with the
        # heading change by more than _CHORD_AGREE (spins; walker clips whose first pose is yawed against the
        # path), the pelvis heading change is kept.
        w = times / times[-1]
        chord = rel[-1, :2]
        if np.hypot(*chord) > _CHORD_MIN_M:
            turn = 2.0 * math.atan2(chord[1], chord[0])
            if abs(turn - rel[-1, 2]) <= _CHORD_AGREE:
                rel[:, 2] -= w * (rel[-1, 2] - turn)
        height += w * (height[0] - height[-1])
        tilt = Q.mul(Q.power(Q.mul(tilt[0], Q.conj(tilt[-1])), w), tilt)
        d = Q.mul(local[0], Q.conj(local[-1]))                   # (12, 4)
        local = Q.mul(Q.power(np.broadcast_to(d, local.shape), np.broadcast_to(w[:, None], local.shape[:2])),
                      local)
    return Clip(name=name, times=times, keys=PoseSample(rel, height, Q.normalize(tilt), Q.normalize(local)),
                wrap=wrap, source=src, cycle=rel[-1].copy())


# ----- motions built from clips ----------------------------------------------------------------------------
@dataclass
class Motion:
    """A pose per output frame (``PoseSample`` arrays of length ``n``) and the rate they were sampled at."""

    fps: float
    poses: PoseSample
    segments: list        # (clip name, start time in the output s, clip start time s) per segment, for reports
    steering: dict | None = None   # what _steer did (None: the path fitted without steering, or plain walk)

    @property
    def n_frames(self) -> int:
        return len(self.poses.height)


@dataclass
class _Segment:
    clip: Clip
    t0: float              # output time at which the segment starts
    s0: float              # clip time at the segment start
    place: np.ndarray      # (3,) world heading frame at the segment start
    d_height: float = 0.0  # transition offsets, faded out over ``blend``
    d_tilt: np.ndarray = field(default_factory=lambda: Q.IDENTITY.copy())
    d_local: np.ndarray = field(default_factory=lambda: np.tile(Q.IDENTITY, (len(CLIP_JOINTS), 1)))
    blend: float = BLEND_S  # s over which the transition offsets fade out

    def sample(self, t) -> PoseSample:
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        s = self.s0 + (t - self.t0)
        p = self.clip.sample(s, hold=True)                 # a clip that does not loop holds its last pose
        start = self.clip.sample([self.s0]).frame[0]
        frame = _compose(np.broadcast_to(_compose(self.place, _inverse(start)), p.frame.shape), p.frame)
        fade = 1.0 - _smoothstep((t - self.t0) / self.blend)        # 1 at the switch, 0 after the blend
        height = p.height + fade * self.d_height
        tilt = Q.mul(Q.power(np.broadcast_to(self.d_tilt, p.tilt.shape), fade), p.tilt)
        dl = np.broadcast_to(self.d_local, p.local.shape)
        local = Q.mul(Q.power(dl, np.broadcast_to(fade[:, None], p.local.shape[:2])), p.local)
        return PoseSample(frame, height, tilt, local)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _pose_distance(a: PoseSample, b: PoseSample) -> np.ndarray:
    """Squared angle distance of local joints and tilt between ``a`` (one pose) and each pose of ``b``."""
    d = Q.angle_between(a.local[0][None], b.local) ** 2
    return d.sum(axis=1) + Q.angle_between(a.tilt[0][None], b.tilt) ** 2


def _switch(prev: _Segment, t: float, clip: Clip, s0: float | None = None) -> _Segment:
    """A segment of ``clip`` starting at output time ``t`` at the gait phase nearest ``prev``'s pose (or at
    clip time ``s0`` when given).  The pose difference at the switch fades out over :data:`BLEND_S`, or
    longer when it is large (see :data:`_BLEND_RATE`)."""
    now = prev.sample([t])
    if s0 is None:
        soon = prev.sample([t + 0.1])
        cand = clip.times[:-1]
        here, ahead = clip.sample(cand, hold=True), clip.sample(cand + 0.1, hold=True)
        cost = _pose_distance(now, here) + _pose_distance(soon, ahead)   # pose and its direction of motion
        s0 = float(cand[int(np.argmin(cost))])
    b = clip.sample([s0])
    seg = _Segment(clip=clip, t0=t, s0=float(s0), place=now.frame[0],
                   d_height=float(now.height[0] - b.height[0]),
                   d_tilt=Q.mul(now.tilt[0], Q.conj(b.tilt[0])),
                   d_local=Q.mul(now.local[0], Q.conj(b.local[0])))
    gap = float(max(Q.angle_between(seg.d_local, Q.IDENTITY).max(), Q.angle_between(seg.d_tilt, Q.IDENTITY)))
    seg.blend = max(BLEND_S, gap / _BLEND_RATE)
    return seg


def parse_clip_list(kind) -> list[str]:
    """The clip names of ``kind`` (one name of :data:`CLIPS`, or several joined by '+'); InputError
    (field ``clip``) naming an unknown one."""
    if not isinstance(kind, str) or not kind.strip():
        raise InputError(f"must be a clip name, got {kind!r}", field="clip")
    names = [k.strip() for k in kind.split("+")]
    for k in names:
        if k not in CLIPS:
            raise InputError(f"unknown clip {k!r} in {kind!r}; choose from {', '.join(sorted(CLIPS))}, or join "
                             "several with '+' (e.g. 'walk+kick+turn')", field="clip")
    return names


def plan_motion(kind: str, n_frames: int, fps: float = 25.0, capture_radius: float = 1.6) -> Motion:
    """``n_frames`` poses at ``fps`` from the packaged clips (module docstring).

    ``kind``: a name of :data:`CLIPS` or several joined by '+' (``"walk+kick+turn"``).

    * ``"walk"`` alone walks straight through the centre when the whole walk fits in a disc of
      ``capture_radius`` m; a longer walk starts near the edge and turns with the turning clip to stay inside
      (see :func:`_plan_turns`).
    * Anything else plays the clips in order (:func:`_plan_list`): a clip that does not loop (kick, punch)
      plays once, from its first to its last key frame; the looping clips share the rest of the sequence
      equally (each at least :data:`MIN_SHARE_S`, so a short sequence may end before the last ones), looping
      with their root motion.  A list of only non-looping clips repeats until the sequence is filled.  At each
      switch the next clip starts at the phase nearest the current pose (a non-looping clip at its start)
      and the pose difference fades out (:func:`_switch`).  If the path does not fit in the capture disc
      it is steered (:func:`_steer`): a constant extra yaw rate curves it round (feet slide a little);
      ``Motion.steering`` says how much.
      ``"turn"`` (a circle of ~1.1 m radius) needs none.

    The path's bounding box is centred on the origin.  Deterministic.
    """
    names = parse_clip_list(kind)
    if int(n_frames) < 1:
        raise InputError(f"must be >= 1, got {n_frames}", field="frames")
    if not fps > 0:
        raise InputError(f"must be > 0, got {fps}", field="fps")
    total = (int(n_frames) - 1) / fps
    times = np.arange(int(n_frames)) / fps
    if names == ["walk"]:
        walk, turn = packaged_clip("walk"), packaged_clip("turn")
        segs = [_Segment(clip=walk, t0=0.0, s0=0.0, place=np.zeros(3))]
        path = segs[0].sample(times).frame[:, :2]
        if np.max(np.ptp(path, axis=0)) > 2.0 * capture_radius:
            segs = [_Segment(clip=walk, t0=0.0, s0=0.0, place=np.array([0.3 - capture_radius, 0.0, 0.0]))]
            _plan_turns(segs, walk, turn, total, capture_radius)
    else:
        clips = {k: packaged_clip(k) for k in dict.fromkeys(names)}   # parse each file once
        segs = _plan_list([clips[k] for k in names], total)
    starts = np.array([s.t0 for s in segs])
    which = np.searchsorted(starts, times, side="right") - 1
    n = len(times)
    out = PoseSample(np.zeros((n, 3)), np.zeros(n), np.zeros((n, 4)), np.zeros((n, len(CLIP_JOINTS), 4)))
    for k, s in enumerate(segs):
        sel = which == k
        if np.any(sel):
            p = s.sample(times[sel])
            out.frame[sel], out.height[sel], out.tilt[sel], out.local[sel] = p.frame, p.height, p.tilt, p.local
    steering = None
    if names != ["walk"]:
        out.frame, steering = _steer(out.frame, float(fps), capture_radius)
    lo, hi = out.frame[:, :2].min(axis=0), out.frame[:, :2].max(axis=0)
    out.frame[:, :2] -= 0.5 * (lo + hi)
    if steering is not None:
        reach = float(np.hypot(out.frame[:, 0], out.frame[:, 1]).max())
        steering["max_radius_m"] = round(reach, 3)
        if reach > capture_radius + 0.1:
            warnings.warn(f"motion {kind!r}: the path reaches {reach:.2f} m from the centre even with steering "
                          f"(capture radius {capture_radius} m)", RuntimeWarning, stacklevel=2)
    return Motion(fps=float(fps), poses=out, segments=[(s.clip.name, s.t0, s.s0) for s in segs],
                  steering=steering)


def _plan_list(clips: list, total: float) -> list:
    """Segments playing ``clips`` in order over ``total`` s (the rules in :func:`plan_motion`)."""
    loops = [c for c in clips if c.wrap]
    once = sum(c.duration for c in clips if not c.wrap)
    share = max((total - once) / len(loops), MIN_SHARE_S) if loops else 0.0
    segs: list = []
    t, k = 0.0, 0
    while t <= total or not segs:
        if loops and k == len(clips):
            break
        clip = clips[k % len(clips)]
        if not segs:
            segs.append(_Segment(clip=clip, t0=0.0, s0=0.0, place=np.zeros(3)))
        else:
            segs.append(_switch(segs[-1], t, clip, s0=None if clip.wrap else 0.0))
        t += share if clip.wrap else clip.duration
        k += 1
    return segs


#: steering (see _steer): the yaw-rate grid searched (rad/s)
_STEER_STEP = 0.05
_STEER_MAX = 4.0


def _steer(frame: np.ndarray, fps: float, capture_radius: float) -> tuple[np.ndarray, dict | None]:
    """Planar heading frames ``(n, 3)`` curved to stay inside the capture disc by a constant added yaw rate.

    Unchanged (and None returned) when the path already fits: every point within ``capture_radius`` of its
    bounding box's centre.  Otherwise the path is rebuilt from its local steps (each frame-to-frame motion in
    the subject's own heading frame, so the clip's own stepping is kept) with an extra yaw of ``rate`` per
    second: steady locomotion at speed v then runs round a circle of radius v / rate, and erratic drift (a
    dance, a spin) is turned back on itself.  ``|rate|`` is the smallest on a ``_STEER_STEP`` grid up to
    ``_STEER_MAX`` at which a path fits (of the two signs, the one reaching less far); if none fits, the rate
    whose path reaches least far (and plan_motion warns).
    A constant rate adds no angular acceleration.  This is our planning rule, not mocap: the body yaws
    without leaning into the turn, and feet slide a little (rate x stance time x foot distance from the root).
    """
    n = len(frame)
    if n < 2 or _reach(frame[:, :2]) <= capture_radius:
        return frame, None
    step = _compose(_inverse(frame[:-1]), frame[1:])               # (n-1, 3) local steps
    best = None
    for k in range(1, int(round(_STEER_MAX / _STEER_STEP)) + 1):
        for sign in (1.0, -1.0):
            rate = sign * k * _STEER_STEP
            out = _curve(frame[0, 2], step, rate / fps)
            r = _reach(out[:, :2])
            if best is None or r < best[0] - 1e-9:
                best = (r, rate, out)
        if best[0] <= capture_radius:
            break
    r, rate, out = best
    return out, {"rate_deg_s": round(math.degrees(rate), 2),
                 "turned_deg": round(math.degrees(rate) * (n - 1) / fps, 1)}


def _reach(xy: np.ndarray) -> float:
    """Largest distance of the points ``(n, 2)`` from their bounding box's centre."""
    c = 0.5 * (xy.min(axis=0) + xy.max(axis=0))
    return float(np.hypot(*(xy - c).T).max())


def _curve(h0: float, step: np.ndarray, dyaw: float) -> np.ndarray:
    """Integrate local steps ``(n-1, 3)`` from heading ``h0`` at the origin, turning by ``dyaw`` before each."""
    turn = step[:, 2] + dyaw
    head = h0 + np.concatenate([[0.0], np.cumsum(turn)])
    rot = head[:-1] + dyaw
    c, s = np.cos(rot), np.sin(rot)
    d = np.stack([c * step[:, 0] - s * step[:, 1], s * step[:, 0] + c * step[:, 1]], axis=1)
    xy = np.concatenate([np.zeros((1, 2)), np.cumsum(d, axis=0)])
    return np.concatenate([xy, head[:, None]], axis=1)


def _plan_turns(segs: list, walk: Clip, turn: Clip, total: float, capture_radius: float) -> None:
    """Greedy path inside the capture disc, appended to ``segs``: walk; switch to the (left) turning clip once
    the next half stride would take the walker, heading outwards, beyond ``capture_radius - 1.2 m`` (the
    turning clip's circle has a ~1.1 m radius); switch back to walking once facing the centre within 30
    degrees (or after turning 200 degrees).  Decisions every quarter gait cycle."""
    step = 0.25 * walk.duration
    t = 0.0
    while t < total:
        t_next = t + step
        cur = segs[-1]
        end = cur.sample([t_next]).frame[0]
        if cur.clip is walk:
            after = _compose(end, walk.cycle * 0.5)
            outwards = math.cos(after[2]) * after[0] + math.sin(after[2]) * after[1] > 0
            if outwards and np.hypot(after[0], after[1]) > capture_radius - _TURN_CLEARANCE:
                segs.append(_switch(cur, t_next, turn))
        else:
            to_centre = math.atan2(-end[1], -end[0])
            off = (to_centre - end[2] + math.pi) % (2 * math.pi) - math.pi
            if abs(off) < math.radians(30) or end[2] - cur.place[2] > math.radians(200):
                segs.append(_switch(cur, t_next, walk))
        t = t_next


# ----- forward kinematics ----------------------------------------------------------------------------------
def forward_kinematics(hum: Humanoid, poses: PoseSample) -> dict:
    """World rotation ``(n, 3, 3)`` and origin ``(n, 3)`` (mm, z up) of every link, keyed by joint name
    (the link a joint moves); ``"root"`` is the pelvis link."""
    n = len(poses.height)
    qroot = Q.mul(Q.from_axis_angle([0.0, 0.0, 1.0], poses.frame[:, 2]), poses.tilt)
    p_root = np.stack([poses.frame[:, 0], poses.frame[:, 1], poses.height], axis=1)
    out = {"root": (Q.to_matrix(qroot), p_root)}
    idx = {j: k for k, j in enumerate(CLIP_JOINTS)}
    for name, j in hum.joints.items():
        if name == "root":
            continue
        parent = hum.parent_joint(name)
        if parent is None or parent not in out:
            continue                         # "base" chain above the root: nothing to place
        Rp, pp = out[parent]
        p = pp + np.einsum("nij,j->ni", Rp, j.offset)
        if name in idx:
            R = Rp @ Q.to_matrix(poses.local[:, idx[name]])
        else:
            R = Rp.copy()                    # fixed joint
        out[name] = (R, p)
    return {k: (R, p * 1000.0) for k, (R, p) in out.items()} | {"_n": n}


def joints15(hum: Humanoid, fk: dict) -> np.ndarray:
    """clpfpso's 15 joints ``(n, 15, 3)`` (mm, world, z up) from :func:`forward_kinematics` output."""
    Rn, pn = fk["neck"]
    head = pn + Rn[:, :, 1] * (hum.head_top * 1000.0)
    src = {"pelvis": "root", "thorax": "neck", "lshoulder": "left_shoulder", "lelbow": "left_elbow",
           "lwrist": "left_wrist", "rshoulder": "right_shoulder", "relbow": "right_elbow", "rwrist": "right_wrist",
           "lhip": "left_hip", "lknee": "left_knee", "lankle": "left_ankle", "rhip": "right_hip",
           "rknee": "right_knee", "rankle": "right_ankle"}
    return np.stack([head if j == "head" else fk[src[j]][1] for j in JOINT_NAMES], axis=1)

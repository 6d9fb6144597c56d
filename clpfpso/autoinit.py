"""Automatic initial pose: find the subject in one frame's silhouettes, with no hand-made pose (issue 12).

``auto_initial_pose(cameras, observations, *, device=None, size=None, height_mm=None, body=None, seed=0,
fps=25.0, headings=36, keep=4, rounds=8, particles=600, radius_scales=(1.0, 1.3, 1.6, 1.9), finalists=3,
limb_restarts=2, restart_rounds=3, restart_passes=2) -> AutoInit``  (``observations``: the start frame's
observation, or a list of it and the frames that follow)

1. **Where and how tall**: the visual hull of the silhouettes (:mod:`clpfpso.hull`) gives the pelvis position
   (the hull's centroid on the floor plane), the stature (the hull's top; ``height_mm`` overrides it) and the
   floor or the feet (the hull's bottom).  With no ``body``, the default body is scaled to that stature.
2. **Build**: clothes and build make people thicker than the default cones, and a body too thin prefers wrong
   poses (limbs pulled into the silhouette): the radii scale of ``radius_scales`` whose best simple pose
   (every start pose at every other heading) fits best is kept for the search.
3. **Global search** over what the silhouettes cannot tell at a glance: the heading (``headings`` steps over
   the full turn), 17 start poses (:func:`start_poses`: standing, A-pose, strides, arms forward, raised or
   out, a crouch, a knee lifted, a kick, a lunge, bent over, a punch), the pelvis height and a small
   horizontal offset, all scored with the tracker's fitness on the device.
4. **Refinement**: the ``keep`` best headings at least 45 degrees apart, and the opposite heading of the best
   (front and back give nearly the same silhouettes), are each refined by the PSO tracker run ``rounds`` times
   on this one frame with a wide search spread (``noise_scale`` 3).
5. **Finalists**: the ``finalists`` best of those (headings 45 degrees apart, one facing the other way among
   them), each in two rounds: the body ``clpfpso.track`` will build from the pose's joints
   (``BodyModel.from_joints``) with its radii fitted to the silhouettes (:func:`clpfpso.shape.estimate_shape`),
   then the pose refined for that body (trunk, arms and legs in turn: the hierarchical partition, with 10 %
   of the particles' legs or arms swapped left for right).  Between the rounds the body is put on the floor:
   the model has no feet and the fitness lets it sink until its shanks cover them, so the body's lengths are
   scaled to span the hull (lower sole at the hull's bottom, highest point at its top; not when the stature
   is given), the root is placed so, and the second round refines trunk and limbs with the root held.  The
   round that fits better is kept (the hull's bottom is a guess: placed on it, the held root was often worse).
6. **Limb restarts**: the global search's 17 start poses hold few limb positions, and the PSO moves a limb
   only locally, so an arm held against the body while it was raised, or a leg on the wrong side, stays
   wrong.  Per finalist, each limb in turn is set to every configuration of :func:`limb_grid` (504 over its
   range of motion) with the rest of the pose held and scored, and each of its ``limb_restarts`` best is a
   start refined by the PSO (``restart_rounds`` runs, the hierarchical partition) with everything free:
   with the trunk a little off, the right arm alone does not fit better than a wrong one, but the arm and the
   trunk moved together do.  A refined start that fits better replaces the finalist; ``restart_passes``
   passes while one does.  (A limb replaced on its own, the trunk held, was tried first: on the punch's start
   30 no grid configuration fit better than the wrong arm.)
7. **Front or back**: a person seen from the front and from the back casts nearly the same silhouettes, so the
   best finalist and the best one facing the other way (more than 90 degrees off) compete over the following
   observations, when given.  When the subject moves (the visual hull's centroid, 0.3 m/s or more) along the
   heading of one of them (within :data:`WALK_CONE_DEG`) and against the other's, the one facing the way it
   moves wins (people walk and run forwards); otherwise both are tracked through those frames and the one whose
   track fits better (mean fitness) wins (knees and elbows bend one way only).

8. **Settle** (:func:`settle_start`, run by ``clpfpso.track`` with the run's own tracker, ``settle_frames``):
   the found pose is tracked through the start frame and the frames after it and back again; the pose it comes
   back with replaces the found one when it fits the start frame better than the first frame tracked from the
   found one.  A limb found wrong often comes right once it moves: without model mismatch 17 of 27 starts
   within 60 mm instead of 16, 22 within 100 mm instead of 20, mean 78 mm instead of 85 (the spin's start 60
   169 -> 52 mm, the turn's 0 and 30 42 -> 17 and 44 -> 26; the walk's 0 and 30 21 -> 30 and 28 -> 41); with
   clothes the same (mean 192.5 against 192.3; bench/results/autoinit-*s16settle*).  It costs 15 tracked
   frames (8 ahead, 7 back), ~0.6 s on 2 CPU cores.

Cost (bench/autoinit.py): about 15-20 s per start on 2 CPU cores (PoCL), half of it the limb restarts; a start
runs once per sequence.  The limb restarts (bench/results/autoinit-*s15*): without model mismatch 16 of 27
starts within 60 mm instead of 11, mean 85 mm instead of 116; with clothes the mismatch misleads them (7 of 27
within 100 mm instead of 8, mean 192 instead of 184).
``particles`` (600) is the PSO refinement's swarm: with the body given and no clothes (where the truth always
fits better than what was found) 200 found 6 of 27 starts within 60 mm, 600 11 and 1200 11 (more heading flips);
on the clothed test set 3 of 14 at both 200 and 600 (bench/results/autoinit-*s9*).

The answer is an estimate, not a measurement: a standing person seen by few cameras can still be turned by
180 degrees, and arms held against the body are often placed wrong; ``info["runner_up"]`` says how close the
best other heading came (fitness difference at the start frame, and over the followed frames), and
``info["finalists"]`` the finalists' fitness after each round (and each pass of limb restarts) and stature.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .body import ANKLE_FRACTION, DEFAULT_DIMS, DOF_NAMES, BodyModel
from .errors import InputError

_I = {n: i for i, n in enumerate(DOF_NAMES)}
# typical adult stature and the range an automatic estimate is clipped to (a hull top outside it is noise)
_STATURE_DEFAULT = BodyModel().stature
_STATURE_CLIP = (1000.0, 2200.0)
# The walking-direction rule of step 7 holds only for a subject that moves the way a walker does: along its
# heading.  The test set's walks, turns and runs move within 0-24 deg of the true heading (the pelvis's path
# over the 8 followed frames), and the finalists' headings are 1-15 deg off; its jumps, kicks, punches, dances
# and spins move at any angle (14 of their 18 starts 40-162 deg off, sideways or backwards, at up to 1.7 m/s).
# So the start facing the movement wins only within this cone (24 deg plus the headings' 15), and otherwise
# the followed frames' fitness decides.  Without the mismatch this moved 3 of the 27 starts to the fitness,
# each to the same pose; with it 3 too (dance_a's start 0 261 -> 123 mm, the kick's start 60 365 -> 434, one
# the same; mean 193.7 -> 191.1).  The kick's start 60 without the mismatch, which steps sideways at 1.3 m/s,
# still goes wrong: its hull moved 38 deg off the heading of a start turned 140 deg from the truth
# (bench/results/autoinit-*s18walkcone*).
WALK_CONE_DEG = 40.0


@dataclass
class AutoInit:
    """The found start: ``body`` (sized), ``state`` (26,), ``joints`` (15, 3) mm, ``fitness`` and ``info``."""

    body: BodyModel
    state: np.ndarray
    joints: np.ndarray
    fitness: float
    info: dict = field(default_factory=dict)


def scaled_body(stature_mm: float) -> BodyModel:
    """The default body with every length and radius scaled to ``stature_mm``."""
    s = float(stature_mm) / _STATURE_DEFAULT
    return BodyModel({k: v * s for k, v in DEFAULT_DIMS.items()})


def _is_radius(k: str) -> bool:
    return k.endswith("_r1") or k.endswith("_r2")


def with_radii(body: BodyModel, scale: float) -> BodyModel:
    """``body`` with every cone radius times ``scale`` (lengths and skirt kept): a clothed or heavier build."""
    return BodyModel({k: v * scale if _is_radius(k) else v for k, v in body.dims.items()},
                     skirt_hem=body.skirt_hem, skirt_flare=body.skirt_flare)


def with_lengths(body: BodyModel, scale: float) -> BodyModel:
    """``body`` with every length and width times ``scale`` (radii and skirt kept): a taller or shorter
    person."""
    return BodyModel({k: v if _is_radius(k) else v * scale for k, v in body.dims.items()},
                     skirt_hem=body.skirt_hem, skirt_flare=body.skirt_flare)


def model_top(body: BodyModel, state) -> float:
    """The highest point of the body's segment axes at ``state`` (mm above the floor): the head's top in an
    upright pose, the hands when raised.  In the zero pose it is the stature (BodyModel.stature's definition)."""
    return float(body.forward(np.asarray(state, np.float64)[None])[0][..., 2].max())


def lowest_foot(body: BodyModel, state) -> float:
    """The height of the lower foot's sole at ``state`` (mm): the lower ankle less the ankle height, which the
    model does not model (``ANKLE_FRACTION`` of the stature); 0 for a body standing on the floor."""
    J = body.joints(np.asarray(state, np.float64)[None])[0]
    return float(min(J[11, 2], J[14, 2]) - ANKLE_FRACTION * body.stature)


def start_poses() -> np.ndarray:
    """``(P, 26)`` pose offsets (root at 0, heading 0) tried at every heading: standing, A-pose, a stride either
    way, arms forward, a crouch, arms raised, arms out, either knee lifted, either leg kicking forward, a lunge
    either way, bent over, a guard with one arm straight (punch) either way."""
    def pose(**kw):
        x = np.zeros(len(DOF_NAMES))
        for k, v in kw.items():
            x[_I[k]] = v
        return x

    def mirror(d):  # every key is l.. or r.. (or a trunk DOF, kept)
        return {({"l": "r", "r": "l"}[k[0]] + k[1:]) if k[0] in "lr" else k: v for k, v in d.items()}
    stride = dict(lhip_flexion=0.35, rhip_flexion=-0.3, rknee_flexion=0.3, lshoulder_flexion=-0.3,
                  rshoulder_flexion=0.3)
    knee_up = dict(lhip_flexion=1.3, lknee_flexion=1.4, lshoulder_abduction=0.4, rshoulder_abduction=0.4)
    kick = dict(lhip_flexion=1.3, lknee_flexion=0.2, torso_flexion=-0.2, lshoulder_abduction=0.6,
                rshoulder_abduction=0.6)
    lunge = dict(lhip_flexion=0.9, lknee_flexion=1.0, rhip_flexion=-0.35, rknee_flexion=0.3, pelvis_z=-150.0)
    punch = dict(lshoulder_flexion=1.5, rshoulder_flexion=1.0, relbow_flexion=2.0, lhip_flexion=0.2,
                 rhip_flexion=-0.2)
    flat = [
        pose(),
        pose(lshoulder_abduction=0.6, rshoulder_abduction=0.6),
        pose(**stride), pose(**mirror(stride)),
        pose(lshoulder_flexion=1.2, rshoulder_flexion=1.2, lelbow_flexion=0.5, relbow_flexion=0.5),
        pose(lhip_flexion=1.0, rhip_flexion=1.0, lknee_flexion=1.6, rknee_flexion=1.6, torso_flexion=0.5,
             pelvis_z=-350.0),
        pose(lshoulder_flexion=2.7, rshoulder_flexion=2.7),
        pose(lshoulder_abduction=1.5, rshoulder_abduction=1.5),
        pose(**knee_up), pose(**mirror(knee_up)),
        pose(**kick), pose(**mirror(kick)),
        pose(**lunge), pose(**mirror(lunge)),
        pose(torso_flexion=1.1, lhip_flexion=0.3, rhip_flexion=0.3, lshoulder_flexion=1.0, rshoulder_flexion=1.0),
        pose(**punch), pose(**mirror(punch)),
    ]
    return np.stack(flat)


def _angle_gap(a: float, b: float) -> float:
    d = (a - b) % (2 * math.pi)
    return min(d, 2 * math.pi - d)


def pose_grid(body: BodyModel, centre, yaws, poses, dz, offs) -> np.ndarray:
    """The global search's candidates, clipped into the limits: every heading of ``yaws`` x start pose of
    ``poses`` (:func:`start_poses`) x pelvis height offset of ``dz`` (mm, from the standing height) x
    horizontal offset of ``offs`` (mm) from ``centre`` (x, y), in that nesting order."""
    cx, cy = (float(v) for v in centre)
    out = []
    for yaw in yaws:
        for p in poses:
            for z in dz:
                for o in offs:
                    x = p.copy()
                    x[0], x[1], x[2], x[3] = cx + o[0], cy + o[1], body.standing_height + z + p[2], yaw
                    out.append(x)
    return body.clip(np.array(out))


# the global search's small horizontal offsets (mm) around the hull's centroid
_OFFSETS = np.array([[0.0, 0.0], [80.0, 0.0], [-80.0, 0.0], [0.0, 80.0], [0.0, -80.0]])


def _height_offsets(body: BodyModel) -> np.ndarray:
    return np.array([-80.0, 0.0, 60.0]) * (body.stature / _STATURE_DEFAULT)


def _distinct_headings(per: np.ndarray, yaws, keep: int) -> list[int]:
    """Of the best candidate per heading (rows of ``per``), the ``keep`` best at least 45 degrees apart, and
    the heading opposite the best (front and back cast nearly the same silhouettes)."""
    order = np.argsort(per.min(axis=1))
    chosen: list[int] = []
    for h in order:
        if all(_angle_gap(yaws[h], yaws[c]) >= math.radians(45) for c in chosen):
            chosen.append(int(h))
        if len(chosen) >= max(1, int(keep)):
            break
    opposite = int(np.argmin([_angle_gap(y, yaws[chosen[0]] + math.pi) for y in yaws]))
    if opposite not in chosen:
        chosen.append(opposite)
    return chosen


def reacquire(body: BodyModel, cameras, observation, evaluate, state, *, seed: int, device, fps: float, size,
              headings: int = 36, keep: int = 2, rounds: int = 3, particles: int = 300, fitness_kw=None):
    """A lost track found again as the automatic start finds a subject (module docstring, steps 1, 3 and 4,
    the body given): the global search around the silhouettes' visual hull scored by ``evaluate`` ((n, 26)
    float32 -> (n,) fitness: the tracker's), then the PSO refinement of the ``keep`` best headings and the
    opposite one, ``rounds`` frames of ``particles`` each.  Returns ``(fitness by evaluate, state)`` of the
    best, its heading on ``state``'s turn (the yaw is not wrapped back to one turn), or None when the
    silhouettes give no hull.  ``fitness_kw``: the tracker's fitness settings (w1, w2, balance, contours)."""
    from .hull import visual_hull
    hull = visual_hull(cameras, np.asarray(observation.silhouettes))
    if hull.empty:
        return None
    yaws = np.arange(int(headings)) * (2 * math.pi / int(headings))
    poses = start_poses()
    cand = pose_grid(body, hull.centroid[:2], yaws, poses, _height_offsets(body), _OFFSETS)
    turn = 2 * math.pi * np.round((float(state[3]) - cand[:, 3]) / (2 * math.pi))
    cand[:, 3] = np.clip(cand[:, 3] + turn, body.lower[3], body.upper[3])
    per = np.asarray(evaluate(cand.astype(np.float32)), np.float64).reshape(len(yaws), -1)
    best_per_yaw = per.argmin(axis=1)
    best = None
    for h in _distinct_headings(per, yaws, keep):
        start = cand[h * per.shape[1] + best_per_yaw[h]]
        fit, st = _refine(body, cameras, observation, start, seed=int(seed) + h, rounds=rounds,
                          particles=particles, device=device, fps=fps, size=size, **dict(fitness_kw or {}))
        if best is None or fit < best[0]:
            best = (fit, st)
    st = body.clip(best[1][None])[0].astype(np.float32)
    return float(np.asarray(evaluate(st[None]))[0]), st


# the four limbs' DOF blocks (abduction, flexion, rotation, elbow or knee), body.py's order
_LIMB_BLOCKS = tuple(tuple(range(i, i + 4)) for i in (10, 14, 18, 22))


def limb_grid() -> np.ndarray:
    """``(K, 4)`` limb configurations spread over each limb's range of motion (body.py LOWER / UPPER of the
    left arm; the other limbs use the same fractions of their own ranges): 6 abductions x 7 flexions x 3
    rotations x 4 bends, at the centres of equal cells of each range, so nothing is drawn at random and the
    same grid serves every start."""
    frac = [(np.arange(k) + 0.5) / k for k in (6, 7, 3, 4)]
    return np.stack(np.meshgrid(*frac, indexing="ij"), axis=-1).reshape(-1, 4)


def limb_restarts_from(body: BodyModel, score, state, *, per_limb: int = 2) -> list:
    """Starts for a refinement: ``state`` with one limb set to each of its ``per_limb`` best :func:`limb_grid`
    configurations (scored with the rest held), the limbs in turn."""
    from .body import LOWER, UPPER
    g = limb_grid()
    base = np.asarray(state, np.float64)
    cands = []
    for blk in _LIMB_BLOCKS:
        lo, hi = LOWER[list(blk)], UPPER[list(blk)]
        c = np.repeat(base[None], len(g), axis=0)
        c[:, list(blk)] = lo + g * (hi - lo)
        cands.append(body.clip(c))
    f = np.asarray(score(np.concatenate(cands)), np.float64).reshape(len(_LIMB_BLOCKS), len(g))
    out = []
    for li in range(len(_LIMB_BLOCKS)):
        for j in np.argsort(f[li], kind="stable")[:max(0, int(per_limb))]:
            out.append(cands[li][j])
    return out


def walking_pick(moved_mm, frames: int, fps: float, yaws) -> int | None:
    """Which of two starts (pelvis ``yaws`` [rad]) faces the way the subject moved, when it moved as a walker
    does (step 7 of the module docstring): ``moved_mm`` the hull centroid's horizontal displacement over
    ``frames`` frames (None: not seen), at 0.3 m/s or more, within :data:`WALK_CONE_DEG` of one start's heading
    and against the other's.  Returns 0 or 1, or None when the movement cannot decide (the fitness does)."""
    if moved_mm is None or frames < 1:
        return None
    d = np.asarray(moved_mm, np.float64)[:2]
    dist = float(np.hypot(*d))
    if dist * float(fps) / int(frames) < 300.0:
        return None
    face = [float(np.dot([math.cos(y), math.sin(y)], d)) / dist for y in yaws]  # cosines to the movement
    k = int(np.argmax(face))
    if min(face) < 0.0 and face[k] >= math.cos(math.radians(WALK_CONE_DEG)):
        return k
    return None


def _refine(body, cams, observation, start, *, seed, rounds, particles, device, fps, size, partition="none",
            noise_scale=3.0, swap=0.0, **fitness_kw):
    """The PSO tracker run ``rounds`` times on this one frame from ``start``: ``(fitness, state)``."""
    from .trackers import Tracker
    # limb_refine=0: the search here is tuned without the trackers' limb refinement; with it (its default) the
    # first tracked frame's error on the accuracy test set rose (walk start 0: 57 -> 158 mm, jump 56 -> 252);
    # limb_propose=0 likewise (the limb restarts, step 6, place the limbs here)
    # w3 = 0 unless given (reacquire passes the tracker's, with its colour model): a colour model learned from a
    # candidate start would score every candidate by its own colours
    tr = Tracker(body, cams, algorithm="pso", particles=int(particles), iterations=10, seed=int(seed),
                 device=device, fps=fps, size=size, noise_scale=float(noise_scale), partition=partition,
                 swap_legs=float(swap), swap_arms=float(swap), limb_refine=0, limb_propose=0,
                 **{"w3": 0.0, **fitness_kw})
    tr.initialize(state=start, frame=0)
    best = None
    for _ in range(max(1, int(rounds))):
        est = tr.step(observation)
        if best is None or est.fitness < best[0]:
            best = (float(est.fitness), np.asarray(est.state, np.float64))
    return best


def auto_initial_pose(cameras, observations, *, device=None, size=None, height_mm: float | None = None,
                      body: BodyModel | None = None, seed: int = 0, fps: float = 25.0, headings: int = 36,
                      keep: int = 4, rounds: int = 8, particles: int = 600, radius_scales=(1.0, 1.3, 1.6, 1.9),
                      finalists: int = 3, limb_restarts: int = 2, restart_rounds: int = 3, restart_passes: int = 2,
                      frame: int | None = None, path=None) -> AutoInit:
    """See the module docstring.  ``cameras`` at the observation's working size; ``observations`` a
    :class:`clpfpso.observe.Observation` of the start frame or a list of it and the following frames;
    ``frame``/``path`` only name the frame and sequence in errors."""
    from .fitness import FitnessEvaluator
    from .hull import visual_hull
    from .shape import estimate_shape
    from .trackers import Tracker

    cams = list(cameras)
    follow = list(observations) if isinstance(observations, (list, tuple)) else [observations]
    if not follow:
        raise InputError("needs the start frame's observation", field="observations")
    observation, follow = follow[0], follow[1:]
    where = f"frame {frame}" if frame is not None else "the start frame"
    sil = np.asarray(observation.silhouettes)
    if sil.shape[0] != len(cams):
        raise InputError(f"{len(cams)} cameras but {sil.shape[0]} silhouettes", field="silhouettes")
    seen = [int(np.count_nonzero(s)) for s in sil]
    if sum(1 for n in seen if n > 0) < min(2, len(cams)):
        raise InputError(f"no subject to start from: the silhouettes of {where} are empty in "
                         f"{sum(1 for n in seen if n == 0)} of {len(cams)} cameras; give the initial pose "
                         f"('init' in sequence.json) or start at another frame", path=path, field="init")
    hull = visual_hull(cams, sil)
    if hull.empty:
        raise InputError(f"no subject to start from: the silhouettes of {where} do not intersect in space "
                         f"(check the calibration, or give 'init' in sequence.json)", path=path, field="init")
    if height_mm is not None:
        if not (math.isfinite(float(height_mm)) and _STATURE_CLIP[0] / 2 <= float(height_mm) <= 2600.0):
            raise InputError(f"must be a stature in mm (500-2600), got {height_mm!r}", field="height_mm")
        stature = float(height_mm)
    else:
        stature = float(np.clip(hull.top, *_STATURE_CLIP))
    given_body = body is not None
    if body is None:
        body = scaled_body(stature)
    cx, cy = (float(v) for v in hull.centroid[:2])
    info = {"hull_centroid_mm": [round(cx, 1), round(cy, 1)], "hull_top_mm": round(float(hull.top), 1),
            "stature_source": "body" if given_body else ("height_mm" if height_mm is not None else "hull")}
    common = dict(device=device, fps=fps, size=size)
    bottom = float(hull.points[:, 2].min() - 0.5 * hull.voxel_mm)  # the lowest point: the floor unless airborne
    ev = FitnessEvaluator(device, body, cams, size=size, max_particles=1024)
    ev.set_observation(observation)

    def candidates(b, yaws, poses, dz, offs):
        return pose_grid(b, (cx, cy), yaws, poses, dz, offs)

    def score(b, cand):
        ev.set_body(b)
        return ev.evaluate(cand).astype(np.float64)

    # ---- build: clothes and build make the person thicker or thinner than the default cones, and a body
    # too thin prefers wrong poses (limbs pulled into the silhouette); a few radius scales on simple poses
    poses = start_poses()
    offs = _OFFSETS
    yaws = np.arange(int(headings)) * (2 * math.pi / int(headings))
    if not given_body and radius_scales:
        probe = candidates(body, yaws[::2], poses, [0.0], offs[:1])
        fs = [float(score(with_radii(body, r), probe).min()) for r in radius_scales]
        rscale = float(radius_scales[int(np.argmin(fs))])
        body = with_radii(body, rscale)
        info["radius_scale"] = rscale
    # ---- global search: heading x start pose x height x small offset ------------------------------------
    cand = candidates(body, yaws, poses, _height_offsets(body), offs)
    f = score(body, cand)
    per = f.reshape(len(yaws), -1)
    best_per_yaw = per.argmin(axis=1)
    chosen = _distinct_headings(per, yaws, keep)

    # ---- refinement: the PSO tracker on this one frame, from each chosen start --------------------------
    results = []
    for h in chosen:
        start = cand[h * per.shape[1] + best_per_yaw[h]]
        fit, st = _refine(body, cams, observation, start, seed=int(seed) + h, rounds=rounds, particles=particles,
                          **common)
        results.append((fit, float(yaws[h]), st, body))
    results.sort(key=lambda r: r[0])
    # ---- finalists (distinct headings, one facing the other way among them): body and pose (docstring, 5.)
    final = []
    for r in results:  # the best ones at least 45 degrees apart
        if len(final) < max(1, int(finalists)) and all(_angle_gap(r[1], q[1]) >= math.radians(45) for q in final):
            final.append(r)
    back = next((r for r in results if _angle_gap(r[1], final[0][1]) > math.radians(90)), None)
    if back is not None and not any(_angle_gap(q[1], final[0][1]) > math.radians(90) for q in final):
        final[-1 if len(final) > 1 else len(final):] = [back]  # front or back: one of the other way competes
    refined = []
    for i, (fit, yaw, st, b) in enumerate(final):
        steps, kept = [], None
        for it in range(2):
            if not given_body:
                # the body clpfpso.track builds from the joints found (lengths from the joints, default radii),
                # refitted to the silhouettes (clpfpso.shape): the pose is refined for the body it is tracked with
                J = b.joints(st)[0]
                b = BodyModel.from_joints(J)
                if height_mm is not None:  # the hint is the stature
                    b = with_lengths(b, float(height_mm) / b.stature)
                st = b.fit_state(J)
                b, sinfo = estimate_shape(b, cams, [observation], st, device=device, size=size, seed=int(seed) + i)
                st = np.asarray(sinfo["states"][0], np.float64)
            part = "hierarchical"
            if it > 0:
                # the model has no feet and the fitness lets it sink (its shanks then cover the feet): the
                # body spans the hull, its lowest foot at the hull's bottom and its top at the hull's top
                # (the stature, unless given), then the limbs and trunk are refined with the root held
                if not given_body and height_mm is None:
                    sc = float(np.clip((hull.top - bottom) / (model_top(b, st) - lowest_foot(b, st)), 0.85, 1.2))
                    b = with_lengths(b, sc)
                st = st.copy()
                st[2] += bottom - lowest_foot(b, st)
                part = "torso+arms:4,legs:3,torso+arms+legs:3"
            fit, st = _refine(b, cams, observation, st, seed=int(seed) + 100 + 10 * i + it, rounds=rounds,
                              particles=particles, partition=part, noise_scale=2.0, swap=0.1, **common)
            steps.append(round(fit, 5))
            # the second round's floor placement is a guess from the hull's bottom (which a shadow or a hull
            # wider than the person moves): it is kept only when it fits better than the first round
            if kept is None or fit < kept[0]:
                kept = (fit, st, b)
        # ---- limb restarts (docstring, 6.): each limb's best configurations over its whole range, the rest
        # held, each refined with the rest free (a limb found on the wrong side often needs the trunk to move)
        kb = kept[2]
        for ps in range(int(restart_passes) if int(limb_restarts) > 0 else 0):
            before = kept[0]
            for k, st0 in enumerate(limb_restarts_from(kb, lambda c: score(kb, c), kept[1],
                                                       per_limb=int(limb_restarts))):
                fit3, st3 = _refine(kb, cams, observation, st0, seed=int(seed) + 200 + 100 * ps + 10 * i + k,
                                    rounds=restart_rounds, particles=particles, partition="hierarchical",
                                    noise_scale=2.0, swap=0.1, **common)
                if fit3 < kept[0]:
                    kept = (fit3, st3, kb)
            steps.append(round(kept[0], 5))
            if not kept[0] < before:
                break
        refined.append((kept[0], yaw, kept[1], kept[2], steps))
    refined.sort(key=lambda r: r[0])
    fit, yaw0, state, body = refined[0][:4]
    runner = next((r for r in refined[1:] if _angle_gap(r[1], yaw0) > math.radians(90)), None)
    followed = None
    if runner is not None and follow:  # front or back
        # people walk and run forwards: when the subject moves (the hull's centroid, 0.3 m/s or more over the
        # followed frames), the start that faces the way it moves wins
        moved = visual_hull(cams, np.asarray(follow[-1].silhouettes))
        d = None if moved.empty else np.asarray(moved.centroid[:2]) - np.array([cx, cy])
        speed = 0.0 if d is None else float(np.hypot(*d)) * float(fps) / len(follow)
        pick = walking_pick(d, len(follow), fps, (state[_I["pelvis_yaw"]], runner[2][_I["pelvis_yaw"]]))
        win = refined[0]
        if pick is not None:
            followed = {"frames": len(follow), "decided_by": "walking direction", "speed_mm_s": round(speed, 1)}
            if pick == 1:
                win, runner = runner, win
                followed["swapped"] = True
        else:  # in place (or ambiguous): which start explains the following frames better
            def track_mean(r, k):
                tr = Tracker(r[3], cams, algorithm="pso", particles=int(particles), iterations=10,
                             seed=int(seed) + 1000 + k, device=device, fps=fps, size=size, limb_refine=0,
                             limb_propose=0, w3=0.0)  # both starts scored by one fitness, not each by its own colours
                tr.initialize(state=r[2], frame=0)
                return float(np.mean([tr.step(o).fitness for o in follow]))
            m_best, m_run = track_mean(win, 0), track_mean(runner, 1)
            followed = {"frames": len(follow), "decided_by": "fitness", "speed_mm_s": round(speed, 1),
                        "mean_fitness": round(m_best, 5), "runner_up_mean_fitness": round(m_run, 5)}
            if m_run < m_best:
                win, runner = runner, win
                followed.update(mean_fitness=round(m_run, 5), runner_up_mean_fitness=round(m_best, 5), swapped=True)
        fit, yaw0, state, body = win[:4]
    info.update({"stature_mm": round(body.stature, 1), "coarse_candidates": int(len(cand)),
                 "refined_headings_deg": [round(math.degrees(r[1]), 1) for r in results],
                 "refined_fitness": [round(r[0], 5) for r in results],
                 "finalists": [{"heading_deg": round(math.degrees(r[1]), 1), "fitness": r[4],
                                "stature_mm": round(r[3].stature, 1)} for r in refined],
                 "runner_up": None if runner is None else {"heading_deg": round(math.degrees(runner[1]), 1),
                                                           "fitness_gap": round(runner[0] - fit, 5)},
                 "followed": followed})
    return AutoInit(body, state, body.joints(state)[0], fit, info)


SETTLE_FRAMES = 8  # clpfpso.track's default settle_frames (bench/results/autoinit-*s16*)


def settle_start(body: BodyModel, cameras, observations, joints, *, device, tracker_kw: dict):
    """The settle pass of a found start: the run's own tracker (``tracker_kw``: its Tracker keywords besides
    body, cameras and device) follows the found ``joints`` through ``observations`` (the start frame and the
    ones after it) and a second tracker with the same settings goes back from the last frame's estimate to the
    start frame.  A limb the search placed wrong is often found once it moves; a few frames tracked there and
    back bring that to the start frame.  The pose it comes back with is kept only when it fits the start frame
    better than the first frame tracked from the found pose (which is what the run gives without the pass).

    Returns ``(state, info)``: the settled 26-D state, or None to keep ``joints``, and what was compared
    (``info["kept"]`` is ``"settled"`` or ``"found"``; the two start-frame fitnesses; the frames used)."""
    from .trackers import Tracker
    obs = list(observations)
    if len(obs) < 2:
        return None, {"frames": len(obs), "kept": "found"}
    ahead = Tracker(body, cameras, device=device, **tracker_kw)
    ahead.initialize(joints=joints)
    found = last = None
    for o in obs:
        last = ahead.step(o)
        if found is None:
            found = last  # the start frame, tracked from the found pose
    # the colour term (the trackers' default): the way back scores with the colour model learned at the start
    # frame, so its fitness there is comparable with the found pose's (one it learned at the last frame from
    # an estimate would score another fitness)
    kw = dict(tracker_kw, colour_model=ahead.colour_model) if getattr(ahead, "colour", False) else tracker_kw
    back = Tracker(body, cameras, device=device, **kw)
    back.initialize(state=last.state)
    for o in reversed(obs[:-1]):
        settled = back.step(o)
    keep = bool(settled.fitness < found.fitness)
    info = {"frames": len(obs), "kept": "settled" if keep else "found",
            "fitness_found": round(float(found.fitness), 6), "fitness_settled": round(float(settled.fitness), 6)}
    return (np.asarray(settled.state, float) if keep else None), info

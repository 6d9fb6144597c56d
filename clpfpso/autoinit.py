"""Automatic initial pose: find the subject in one frame's silhouettes, with no hand-made pose (issue 12).

``auto_initial_pose(cameras, observations, *, device=None, size=None, height_mm=None, body=None, seed=0,
fps=25.0, headings=24, keep=4, rounds=8, particles=200) -> AutoInit``  (``observations``: the start frame's
observation, or a list of it and the frames that follow)

1. **Where and how tall**: the visual hull of the silhouettes (:mod:`clpfpso.hull`) gives the pelvis position
   (the hull's centroid on the floor plane) and the stature (the hull's top; ``height_mm`` overrides it, a
   hint for a subject who starts crouched).  With no ``body``, the default body is scaled to that stature.
2. **Global search** over what the silhouettes cannot tell at a glance: the heading (``headings`` steps over
   the full turn), a few start poses (standing, A-pose, a stride either way, arms forward, a crouch), the
   pelvis height and a small horizontal offset, all scored with the tracker's fitness on the device.
3. **Refinement**: the ``keep`` best headings at least 45 degrees apart, and the opposite heading of the best
   (front and back give nearly the same silhouettes), are each refined by the PSO tracker run ``rounds`` times
   on this one frame with a wide search spread (``noise_scale`` 3); the best fitness wins.
4. **Front or back**: a person seen from the front and from the back casts nearly the same silhouettes, so the
   best start and the best one facing the other way (more than 90 degrees off) compete over the following
   observations, when given.  When the subject moves (the visual hull's centroid, 0.3 m/s or more), the one
   facing the way it moves wins (people walk and run forwards); otherwise both are tracked through those
   frames and the one whose track fits better (mean fitness) wins (knees and elbows bend one way only).

The answer is an estimate, not a measurement: a standing person seen by few cameras can still be turned by
180 degrees; ``info["runner_up"]`` says how close the best other heading came (fitness difference at the start
frame, and over the followed frames).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .body import DEFAULT_DIMS, DOF_NAMES, BodyModel
from .errors import InputError

_I = {n: i for i, n in enumerate(DOF_NAMES)}
# typical adult stature and the range an automatic estimate is clipped to (a hull top outside it is noise)
_STATURE_DEFAULT = BodyModel().stature
_STATURE_CLIP = (1000.0, 2200.0)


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


def start_poses() -> np.ndarray:
    """``(P, 26)`` pose offsets (root at 0, heading 0) tried at every heading: standing, A-pose, a stride either
    way, arms forward, a crouch."""
    def pose(**kw):
        x = np.zeros(len(DOF_NAMES))
        for k, v in kw.items():
            x[_I[k]] = v
        return x
    stride = dict(lhip_flexion=0.35, rhip_flexion=-0.3, rknee_flexion=0.3, lshoulder_flexion=-0.3,
                  rshoulder_flexion=0.3)
    mirror = {{"l": "r", "r": "l"}[k[0]] + k[1:]: v for k, v in stride.items()}  # every key is l.. or r..
    return np.stack([
        pose(),
        pose(lshoulder_abduction=0.6, rshoulder_abduction=0.6),
        pose(**stride),
        pose(**mirror),
        pose(lshoulder_flexion=1.2, rshoulder_flexion=1.2, lelbow_flexion=0.5, relbow_flexion=0.5),
        pose(lhip_flexion=1.0, rhip_flexion=1.0, lknee_flexion=1.6, rknee_flexion=1.6, torso_flexion=0.5,
             pelvis_z=-350.0),
    ])


def _angle_gap(a: float, b: float) -> float:
    d = (a - b) % (2 * math.pi)
    return min(d, 2 * math.pi - d)


def auto_initial_pose(cameras, observations, *, device=None, size=None, height_mm: float | None = None,
                      body: BodyModel | None = None, seed: int = 0, fps: float = 25.0, headings: int = 24,
                      keep: int = 4, rounds: int = 8, particles: int = 200, frame: int | None = None,
                      path=None) -> AutoInit:
    """See the module docstring.  ``cameras`` at the observation's working size; ``observations`` a
    :class:`clpfpso.observe.Observation` of the start frame or a list of it and the following frames;
    ``frame``/``path`` only name the frame and sequence in errors."""
    from .fitness import FitnessEvaluator
    from .hull import visual_hull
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
    if body is None:
        body = scaled_body(stature)
    cx, cy = (float(v) for v in hull.centroid[:2])
    z0 = body.standing_height
    info = {"hull_centroid_mm": [round(cx, 1), round(cy, 1)], "hull_top_mm": round(float(hull.top), 1),
            "stature_mm": round(body.stature, 1), "stature_source": "height_mm" if height_mm is not None else "hull"}

    # ---- global search: heading x start pose x height x small offset ------------------------------------
    yaws = np.arange(int(headings)) * (2 * math.pi / int(headings))
    poses = start_poses()
    dz = np.array([-80.0, 0.0, 60.0]) * (body.stature / _STATURE_DEFAULT)
    offs = np.array([[0.0, 0.0], [80.0, 0.0], [-80.0, 0.0], [0.0, 80.0], [0.0, -80.0]])
    cand = []
    for yaw in yaws:
        for p in poses:
            for z in dz:
                for o in offs:
                    x = p.copy()
                    x[0], x[1], x[2], x[3] = cx + o[0], cy + o[1], z0 + z + p[2], yaw
                    cand.append(x)
    cand = body.clip(np.array(cand))
    ev = FitnessEvaluator(device, body, cams, size=size, max_particles=min(len(cand), 1024))
    ev.set_observation(observation)
    f = ev.evaluate(cand).astype(np.float64)
    per = f.reshape(len(yaws), -1)
    best_per_yaw = per.argmin(axis=1)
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

    # ---- refinement: the PSO tracker on this one frame, from each chosen start --------------------------
    results = []
    for h in chosen:
        start = cand[h * per.shape[1] + best_per_yaw[h]]
        tr = Tracker(body, cams, algorithm="pso", particles=int(particles), iterations=10, seed=int(seed) + h,
                     device=device, fps=fps, size=size, noise_scale=3.0)
        tr.initialize(state=start, frame=0)
        est = None
        for _ in range(max(1, int(rounds))):
            est = tr.step(observation)
        results.append((float(est.fitness), float(yaws[h]), np.asarray(est.state, np.float64)))
    results.sort(key=lambda r: r[0])
    fit, yaw0, state = results[0]
    runner = next((r for r in results[1:] if _angle_gap(r[1], yaw0) > math.radians(90)), None)
    followed = None
    if runner is not None and follow:  # front or back
        # people walk and run forwards: when the subject moves (the hull's centroid, 0.3 m/s or more over the
        # followed frames), the start that faces the way it moves wins
        moved = visual_hull(cams, np.asarray(follow[-1].silhouettes))
        d = None if moved.empty else np.asarray(moved.centroid[:2]) - np.array([cx, cy])
        speed = 0.0 if d is None else float(np.hypot(*d)) * float(fps) / len(follow)
        face = [float(np.dot([math.cos(x[3]), math.sin(x[3])], d)) if d is not None else 0.0
                for x in (state, runner[2])]
        if speed >= 300.0 and face[0] * face[1] < 0:
            followed = {"frames": len(follow), "decided_by": "walking direction", "speed_mm_s": round(speed, 1)}
            if face[1] > 0:
                (fit, yaw0, state), runner = runner[:3], (fit, yaw0, state)
                followed["swapped"] = True
        else:  # in place (or ambiguous): which start explains the following frames better
            def track_mean(x0, h):
                tr = Tracker(body, cams, algorithm="pso", particles=int(particles), iterations=10,
                             seed=int(seed) + 1000 + h, device=device, fps=fps, size=size)
                tr.initialize(state=x0, frame=0)
                return float(np.mean([tr.step(o).fitness for o in follow]))
            m_best, m_run = track_mean(state, 0), track_mean(runner[2], 1)
            followed = {"frames": len(follow), "decided_by": "fitness", "speed_mm_s": round(speed, 1),
                        "mean_fitness": round(m_best, 5), "runner_up_mean_fitness": round(m_run, 5)}
            if m_run < m_best:
                (fit, yaw0, state), runner = runner[:3], (fit, yaw0, state)
                followed.update(mean_fitness=round(m_run, 5), runner_up_mean_fitness=round(m_best, 5), swapped=True)
    info.update({"coarse_candidates": int(len(cand)), "refined_headings_deg": [round(math.degrees(r[1]), 1)
                                                                               for r in results],
                 "refined_fitness": [round(r[0], 5) for r in results],
                 "runner_up": None if runner is None else {"heading_deg": round(math.degrees(runner[1]), 1),
                                                           "fitness_gap": round(runner[0] - fit, 5)},
                 "followed": followed})
    return AutoInit(body, state, body.joints(state)[0], fit, info)

"""Body shape from silhouettes: per-group radius scales (and optional length corrections) of the cone model.

``estimate_shape(body, cameras, observations, states, device=None, size=None, groups=DEFAULT_GROUPS,
bounds=(0.6, 1.8), lengths=(), length_bounds=(0.85, 1.2), refine_pose=True, rounds=3, seed=0, w1=None, w2=None,
balance=None, hems=(), hem_margin=None, flares=(0.0,)) -> (BodyModel, info)``

Why: a body sized from joints alone (:meth:`clpfpso.body.BodyModel.from_joints`) has default radii scaled by
stature; a clothed or differently built person is thicker or thinner than those cones, and the fitness then
prefers wrong poses (a too-thick torso is better served by a pose that pulls the arms into the silhouette).
Given one or a few frames whose pose is known (e.g. the initial pose fitted with ``body.fit_state``), this
module finds the body that minimises the device fitness (:class:`clpfpso.fitness.FitnessEvaluator`) summed
over those frames.

Parameters searched (all relative to the input body, as log scale factors):

* one radius scale per group of :data:`DEFAULT_GROUPS` (both sides together: left and right are assumed the
  same build), multiplying the named radii; the bounds ``bounds`` apply to these factors;
* optional length corrections ``lengths`` (within ``length_bounds``): ``"pelvis_split"`` moves the waist along
  the spine (pelvis length scaled, torso length changed so that their sum stays: the joints do not move),
  ``"head_length"`` scales the head cone (this moves the model's head joint, so it is off by default: a
  user's head joint follows its own definition, and the limb lengths always come from the joints);
* with ``hems``, a garment the cones cannot describe: at each hem, the skirt shapes of ``flares`` (the flat
  panel, 0, or a skirt cone of that many :func:`cone_top_radius`; clpfpso/body.py "Skirt panel", "Skirt cone"),
  picked once the radii are found, kept when it beats no garment by ``hem_margin``, the radii then searched
  again with it.  track()'s default tries the cones of :data:`SKIRT_CONE_FLARES` (``estimate_at_start``).

Optimiser (derivative-free, deterministic): the fitness is a sum of pixel counts, piecewise constant in the
parameters, so gradients are useless; a compass (coordinate) search in log-scale space with halving steps,
which extends along a direction that keeps improving, needs ~10^2 fitness calls of a few states each (a body is
per evaluator, so candidate bodies cannot share a batch: each is one :meth:`FitnessEvaluator.set_body`
plus one evaluate per frame).  With ``refine_pose`` the known pose (good to ~10 mm) is refined between body
rounds by a seeded (1 + 63) evolution strategy per frame with the body fixed, one evaluate of 64 poses per
generation; the next body round then runs at the refined poses.  The first body round runs at the given
poses (refining them first, for a wrong body, would move them to make up for the body).

Guard: when every silhouette is empty, or the best body at its poses does not lower the fitness below
the input body's at the poses refined for it, the input body is returned unchanged and ``info["warning"]``
says why.
"""
from __future__ import annotations

import math
import time
from typing import Mapping, Sequence

import numpy as np

from clpfpso.body import DIM_KEYS, SEGMENT_NAMES, SKIRT_FLARE_MAX, BodyModel, validate_skirt_hem
from clpfpso.errors import InputError

__all__ = ["estimate_shape", "DEFAULT_GROUPS", "SKIRT_HEMS", "SKIRT_CONE_FLARES", "SKIRT_FLARES", "HEM_MARGIN",
           "LENGTH_PARAMS", "cone_top_radius"]

#: radius groups: name -> radius names (``<segment>_r1`` / ``_r2``) or segment names (both radii).  The trunk
#: is split at its natural landmarks (hips, waist, chest) because people differ most there and the default
#: cones taper in one fixed way; the waist group holds both radii that meet at the waist so the trunk stays
#: continuous.
DEFAULT_GROUPS: dict[str, tuple[str, ...]] = {
    "hips": ("pelvis_r1",),
    "waist": ("pelvis_r2", "torso_r1"),
    "chest": ("torso_r2",),
    "head": ("head",),
    "upper_arms": ("luarm", "ruarm"),
    "lower_arms": ("llarm", "rlarm"),
    "thighs": ("luleg", "ruleg"),
    "shanks": ("llleg", "rlleg"),
}
LENGTH_PARAMS = ("pelvis_split", "head_length")

# (1 + LAMBDA) pose search: candidates per generation (plus the current pose = 64 states per evaluate)
_LAMBDA = 63
# pose search spread: translation mm, angles rad; a few pixels at 480 px for a subject ~4 m away
_POSE_SIGMA_MM = 8.0
_POSE_SIGMA_RAD = 0.03
_POSE_GENERATIONS = 12
#: the skirt panel hems that ``shape="skirt"`` tries (clpfpso.body "Skirt panel"): above the knee, at it,
#: mid-shank, near the ankles
SKIRT_HEMS = (0.6, 1.0, 1.4, 1.8)
#: the skirt cones that track's default ``shape="auto"`` tries at each hem, as hem radii in units of the cone's
#: top radius (the hips' half distance + the thighs' r1; clpfpso.body "Skirt cone"): a straight skirt to a wide
#: dress
SKIRT_CONE_FLARES = (1.2, 1.6, 2.0)
#: what ``shape="skirt"`` tries at each hem: the flat panel (0) and the cones
SKIRT_FLARES = (0.0,) + SKIRT_CONE_FLARES
#: the mean fitness a panel must gain over none to be kept
HEM_MARGIN = 0.003
# body search: first step x1.25, stop below x1.01 (about a pixel of radius at 480 px)
_STEP0 = math.log(1.25)
_MIN_STEP = math.log(1.01)


def _radius_keys(names, where: str) -> tuple[str, ...]:
    keys = []
    for n in names:
        if n in SEGMENT_NAMES:
            keys += [f"{n}_r1", f"{n}_r2"]
        elif n.endswith(("_r1", "_r2")) and n in DIM_KEYS:
            keys.append(n)
        else:
            raise InputError(f"{n!r} is neither a segment ({', '.join(SEGMENT_NAMES)}) nor a radius name "
                             "(<segment>_r1/_r2)", field=where)
    return tuple(keys)


def _check_bounds(b, field) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in b)
    except (TypeError, ValueError):
        raise InputError(f"must be (low, high), got {b!r}", field=field) from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= 1 <= hi):
        raise InputError(f"must satisfy 0 < low <= 1 <= high, got {b!r}", field=field)
    return lo, hi


class _Problem:
    """The parameter vector (log factors) -> body mapping and the summed fitness over the frames."""

    def __init__(self, body: BodyModel, groups, lengths, bounds, length_bounds):
        self.base = body
        self.hem = body.skirt_hem
        self.flare = body.skirt_flare
        self.names = list(groups) + list(lengths)
        self.keys = [groups[g] for g in groups]
        self.lengths = list(lengths)
        lo, hi = bounds
        llo, lhi = length_bounds
        self.lo = np.log([lo] * len(groups) + [llo] * len(lengths))
        self.hi = np.log([hi] * len(groups) + [lhi] * len(lengths))

    def body(self, u: np.ndarray) -> BodyModel:
        d = self.base.dims
        s = np.exp(u)
        new = {}
        for keys, f in zip(self.keys, s):
            for k in keys:
                new[k] = d[k] * f
        for name, f in zip(self.lengths, s[len(self.keys):]):
            if name == "pelvis_split":
                spine = d["pelvis_length"] + d["torso_length"]
                pl = min(d["pelvis_length"] * f, 0.9 * spine)
                new["pelvis_length"], new["torso_length"] = pl, spine - pl
            else:  # head_length
                new["head_length"] = d["head_length"] * f
        return BodyModel({**d, **new}, skirt_hem=self.hem, skirt_flare=self.flare)


def cone_top_radius(body: BodyModel) -> float:
    """The skirt cone's top radius for ``body`` (mm): the hips' half distance plus the thighs' mean r1."""
    d = body.dims
    return 0.5 * d["hip_width"] + 0.5 * (d["luleg_r1"] + d["ruleg_r1"])


def _pose_sigma(n: int = 26) -> np.ndarray:
    s = np.full(n, _POSE_SIGMA_RAD)
    s[:3] = _POSE_SIGMA_MM
    return s


def estimate_shape(body: BodyModel, cameras, observations, states, device=None, size=None,
                   groups: Mapping[str, Sequence[str]] | None = None, bounds=(0.6, 1.8),
                   lengths: Sequence[str] = (), length_bounds=(0.85, 1.2), refine_pose: bool = True,
                   rounds: int = 3, seed: int = 0, w1: float | None = None, w2: float | None = None,
                   balance: float | None = None, hems: Sequence[float] = (), hem_margin: float | None = None,
                   flares: Sequence[float] = (0.0,)):
    """The body (radius scales per group, optional length corrections) that best explains the silhouettes.

    * ``body``: the starting :class:`~clpfpso.body.BodyModel` (e.g. ``BodyModel.from_joints``); the result
      keeps its limb lengths, widths and shoulder offsets.
    * ``cameras``: cameras at the working size ``size`` (default their common size); ``observations``: one
      :class:`clpfpso.observe.Observation` (or ``(silhouettes, edge_dist)``) per frame; ``states``: the known
      ``(F, 26)`` (or one ``(26,)``) pose of those frames, in the same order.
    * ``device``: spec, :class:`clpfpso.device.Device`, or a DeviceSet (its first device is used).
    * ``groups``: name -> segment or radius names (default :data:`DEFAULT_GROUPS`); each gets one scale factor
      within ``bounds``.  ``lengths``: any of :data:`LENGTH_PARAMS` (module docstring), within
      ``length_bounds``.
    * ``refine_pose``: alternate body search and a local pose search per frame (``rounds`` alternations).
    * ``seed``: the pose search's generator seed (the body search is deterministic); same inputs and seed on
      the same device give the same result.  ``w1``/``w2``/``balance``: fitness weights (FitnessEvaluator defaults).
    * ``hems``: the skirt panel's hems to try (:attr:`clpfpso.body.BodyModel.skirt_hem`, e.g.
      :data:`SKIRT_HEMS`; the default ``()`` keeps the input body's): after the radius rounds each is scored at
      the final poses; the best one is kept when it lowers the mean fitness by more than ``hem_margin`` (default
      :data:`HEM_MARGIN`) against no panel (a panel must explain garment pixels, not a pixel or two of the
      legs' outline), and then the radii are searched once more with it (a dress no longer has to be
      explained by fat thighs) and the hem picked again.  ``flares``: at each hem, the skirt shapes to try, as
      hem radii in units of :func:`cone_top_radius` (0: the flat panel; > 0: the skirt cone,
      :attr:`clpfpso.body.BodyModel.skirt_flare`; e.g. :data:`SKIRT_FLARES`).

    Returns ``(body, info)``; ``info``: ``fitness_before`` (mean over frames of the fitness of the input body
    at the input poses), ``fitness_input_body`` (input body at the input poses refined for it, the baseline
    of the guard), ``fitness_after`` (returned body at the final poses), ``scales`` {group: factor}, ``lengths`` {name: factor}, ``at_bound`` (parameter
    names that ended on a bound: the data wanted more), ``states`` (F, 26) final poses, ``evaluations``
    (fitness calls), ``seconds``, ``changed`` (bool), ``warning`` (None, or why the input body was kept) and
    ``skirt_hem``, ``skirt_flare`` with ``hem_fitness`` {hem or "hem/flare mm": mean fitness} of the last pick.
    """
    from clpfpso.device import DeviceSet, open_device
    from clpfpso.fitness import FitnessEvaluator

    t0 = time.perf_counter()
    if not isinstance(body, BodyModel):
        raise InputError(f"must be a BodyModel, got {type(body).__name__}", field="body")
    groups = DEFAULT_GROUPS if groups is None else groups
    if not isinstance(groups, Mapping) or not groups:
        raise InputError("must be a non-empty mapping of group name -> segment/radius names", field="groups")
    gkeys = {str(g): _radius_keys(v if not isinstance(v, str) else (v,), f"groups.{g}") for g, v in groups.items()}
    seen: dict[str, str] = {}
    for g, ks in gkeys.items():
        for k in ks:
            if k in seen:
                raise InputError(f"{k} is in groups {seen[k]!r} and {g!r}", field=f"groups.{g}")
            seen[k] = g
    lengths = [str(n) for n in lengths]
    bad = [n for n in lengths if n not in LENGTH_PARAMS] + [n for n in set(lengths) if lengths.count(n) > 1]
    if bad:
        raise InputError(f"unknown or repeated length parameter {bad[0]!r}; known: {', '.join(LENGTH_PARAMS)}",
                         field="lengths")
    bounds = _check_bounds(bounds, "bounds")
    length_bounds = _check_bounds(length_bounds, "length_bounds")
    if isinstance(rounds, bool) or int(rounds) != rounds or rounds < 1:
        raise InputError(f"must be a positive integer, got {rounds!r}", field="rounds")
    obs = list(observations) if not hasattr(observations, "silhouettes") else [observations]
    X = np.asarray(states, dtype=np.float64)
    if X.ndim == 1:
        X = X[None]
    if X.ndim != 2 or X.shape[1] != body.n_dof or not np.all(np.isfinite(X)):
        raise InputError(f"must be finite (F, {body.n_dof}) states, got shape {np.shape(states)}", field="states")
    if len(obs) != X.shape[0] or not obs:
        raise InputError(f"{X.shape[0]} states but {len(obs)} observations: one observation per state",
                         field="observations")
    X = body.clip(X)
    hems = tuple(validate_skirt_hem(h, field="hems") for h in hems)
    flares = tuple(flares)
    if not flares or any(isinstance(f, bool) or not isinstance(f, (int, float)) or not math.isfinite(f) or f < 0
                         for f in flares):
        raise InputError(f"must be a non-empty list of numbers >= 0, got {flares!r}", field="flares")
    hem_margin = HEM_MARGIN if hem_margin is None else float(hem_margin)
    if not (math.isfinite(hem_margin) and hem_margin >= 0):
        raise InputError(f"must be a number >= 0, got {hem_margin!r}", field="hem_margin")

    dev = device[0] if isinstance(device, DeviceSet) else open_device(device)
    kw = {k: v for k, v in (("w1", w1), ("w2", w2), ("balance", balance)) if v is not None}
    evs = []
    for o in obs:
        fe = FitnessEvaluator(dev, body, cameras, size=size, max_particles=_LAMBDA + 1, **kw)
        fe.set_observation(o)
        evs.append(fe)

    prob = _Problem(body, gkeys, lengths, bounds, length_bounds)
    n_eval = [0]

    def set_body(b):
        for fe in evs:
            fe.set_body(b)

    def total(b, poses) -> float:
        set_body(b)
        n_eval[0] += 1
        return float(sum(float(fe.evaluate(p[None].astype(np.float32))[0]) for fe, p in zip(evs, poses)))

    F = len(evs)
    f_before = total(body, X) / F
    info = {"fitness_before": f_before, "fitness_input_body": f_before, "fitness_after": f_before,
            "scales": {g: 1.0 for g in gkeys}, "lengths": {n: 1.0 for n in lengths}, "at_bound": [],
            "states": X.copy(), "evaluations": n_eval[0], "seconds": 0.0, "changed": False, "warning": None}
    if all(int(np.sum(fe.silhouette_area)) == 0 for fe in evs):
        info["warning"] = "every silhouette is empty: the body is left as given"
        info["seconds"] = time.perf_counter() - t0
        return body, info

    rng = np.random.default_rng([int(seed), 0x5A4E])
    sigma0 = _pose_sigma(body.n_dof)
    lo, hi = body.lower, body.upper

    def refine(b, poses):
        set_body(b)
        out = poses.copy()
        for i, fe in enumerate(evs):
            x = out[i]
            fx = float(fe.evaluate(x[None].astype(np.float32))[0])
            sig = sigma0.copy()
            for _ in range(_POSE_GENERATIONS):
                # sparse moves (about a third of the DOF each): in 26-D a full random step is mostly harm
                m = rng.random((_LAMBDA, x.size)) < 0.33
                cand = np.clip(x + m * rng.normal(0.0, 1.0, (_LAMBDA, x.size)) * sig, lo, hi)
                f = fe.evaluate(np.vstack([x[None], cand]).astype(np.float32))
                n_eval[0] += 1
                j = int(np.argmin(f[1:]))
                if f[1 + j] < fx:
                    x, fx = cand[j], float(f[1 + j])
                else:
                    sig *= 0.6
            out[i] = x
        return out

    def search(u, f, step):
        """Compass search from ``u`` (value ``f``): each parameter tries +-step, keeps extending a direction
        that improves; the step halves after a sweep without improvement, down to _MIN_STEP."""
        while step >= _MIN_STEP:
            improved = False
            for g in range(u.size):
                for sgn in (1.0, -1.0):
                    moved = False
                    while True:
                        v = u.copy()
                        v[g] = np.clip(u[g] + sgn * step, prob.lo[g], prob.hi[g])
                        if v[g] == u[g]:
                            break
                        fv = total(prob.body(v), X)
                        if not fv < f:
                            break
                        u, f, moved = v, fv, True
                    if moved:
                        improved = True
                        break
            if not improved:
                step *= 0.5
        return u, f

    # baseline: the input body at the poses that suit it best nearby, so that a body is never preferred only
    # because the poses were refined for it.  The search itself starts from the given poses: poses refined
    # for a wrong body drift to make up for it, and the body search would then start from that drift.
    f_input = total(body, refine(body, X) if refine_pose else X)
    u, f = np.zeros(len(prob.names)), total(body, X)
    for r in range(int(rounds)):
        if refine_pose and r > 0:
            X = refine(prob.body(u), X)
            f = total(prob.body(u), X)
        u, f = search(u, f, _STEP0 if r == 0 else _STEP0 / 2)
    hem_fitness = {}
    if hems:
        margin = hem_margin * F

        def pick():
            b = prob.body(u)
            rtop = cone_top_radius(b)
            shapes = sorted({(0.0, 0.0)} | {(h, min(fl * rtop, SKIRT_FLARE_MAX)) for h in hems for fl in flares})
            scores = {k: total(b.with_skirt(*k), X) for k in shapes}
            k = min(scores, key=lambda k: (scores[k], k))
            return (k if scores[k] < scores[(0.0, 0.0)] - margin else (0.0, 0.0)), scores

        k, scores = pick()
        if k != (prob.hem, prob.flare):
            (prob.hem, prob.flare), f = k, scores[k]
            if k[0] > 0:  # the radii again, with the panel explaining the garment
                u, f = search(u, f, _STEP0 / 2)
                k, scores = pick()
                (prob.hem, prob.flare), f = k, scores[k]
        hem_fitness = {(f"{h:g}/{fl:.0f}" if fl else h): v / F for (h, fl), v in scores.items()}
    best = prob.body(u)
    info.update(skirt_hem=best.skirt_hem, skirt_flare=best.skirt_flare, hem_fitness=hem_fitness)
    info.update(fitness_input_body=f_input / F, fitness_after=f / F, states=X.copy(),
                scales={g: float(s) for g, s in zip(gkeys, np.exp(u[:len(gkeys)]))},
                lengths={n: float(s) for n, s in zip(lengths, np.exp(u[len(gkeys):]))},
                at_bound=[n for n, v, a, b in zip(prob.names, u, prob.lo, prob.hi)
                          if v != 0 and (math.isclose(v, a) or math.isclose(v, b))])
    set_body(body)
    info["evaluations"] = n_eval[0]
    info["seconds"] = time.perf_counter() - t0
    if not f < f_input:
        info["warning"] = (f"the searched body does not lower the fitness ({f / F:.4f} vs {f_input / F:.4f} "
                           "for the input body): the body is left as given")
        info["fitness_after"] = f_input / F
        info["scales"] = {g: 1.0 for g in gkeys}
        info["lengths"] = {n: 1.0 for n in lengths}
        info["at_bound"] = []
        info["skirt_hem"], info["skirt_flare"] = body.skirt_hem, body.skirt_flare
        return body, info
    info["changed"] = True
    return best, info


def estimate_at_start(body: BodyModel, cameras, observation, joints, device=None, size=None, skirt: bool = False,
                      cone: bool = True, **kw):
    """The hook of :func:`clpfpso.trackers.run.track`: fit the start pose to ``joints`` with ``body``, run
    :func:`estimate_shape` on that one frame, trying the skirt cones of :data:`SKIRT_CONE_FLARES` (``cone``;
    track's ``shape="auto"``) and the flat panel (``skirt``; ``shape="skirt"``) at :data:`SKIRT_HEMS`
    (neither: ``shape="radii"``), and return ``(device, body, summary)``: the opened device (so the tracker reuses its
    context and program cache), the body to track with, and a JSON-ready summary for the report's
    ``settings["body_shape"]``.  ``kw`` goes to :func:`estimate_shape` (``w1``/``w2``/``balance`` included)."""
    from clpfpso.device import DeviceSet, open_device

    dev = device if isinstance(device, DeviceSet) else open_device(device)
    state = body.fit_state(joints)
    flares = ((0.0,) if skirt else ()) + (SKIRT_CONE_FLARES if cone else ())
    new, info = estimate_shape(body, cameras, [observation], state, device=dev, size=size,
                               hems=SKIRT_HEMS if flares else (), flares=flares or (0.0,), **kw)
    summary = {"method": "silhouettes at the start frame" if info["changed"] else "joints",
               "scales": {k: round(v, 4) for k, v in info["scales"].items()},
               "lengths": {k: round(v, 4) for k, v in info["lengths"].items()},
               "at_bound": info["at_bound"], "fitness_before": round(info["fitness_before"], 5),
               "fitness_input_body": round(info["fitness_input_body"], 5),
               "fitness_after": round(info["fitness_after"], 5), "seconds": round(info["seconds"], 3),
               "warning": info["warning"], "skirt_hem": new.skirt_hem, "skirt_flare": round(new.skirt_flare, 1),
               "hem_fitness": {(k if isinstance(k, str) else f"{k:g}"): round(v, 5)
                    for k, v in info.get("hem_fitness", {}).items()}}
    return dev, new, summary

"""The tracking model, kept apart from the search algorithms (as the ``particles`` library keeps the Feynman-Kac
model apart from the SMC algorithm): how the pose moves between frames (:class:`MotionModel`), which degrees of
freedom a search stage explores (:func:`parse_partition`), and when a track is lost (:class:`LostTrackDetector`).
Body, cameras, fitness and joint limits are the other parts of the model; the trackers in this package compose
the stages of an algorithm (predict, weight, resample, swarm iterations, anneal, partition) over them.

Motion model (device twin ``motion_update`` in clpfpso/cl/trackers.cl, numpy twin
:func:`clpfpso.reference.trk_motion_update`), run at the start of every frame k from the estimates of frames
k-1 and k-2::

    vel_k    = smooth * vel_{k-1} + (1 - smooth) * (est_{k-1} - est_{k-2})     per DOF, per frame
    drift_k  = gain * vel_k       (gain per DOF)                             added to every predicted particle
    centre_k = clamp(est_{k-1} + drift_k)                                     PSO's swarm centre
    spread_k = boost_k * min(sqrt(sigma^2 + (adapt * vel_k)^2), cap * sigma)  per-DOF noise of the prediction

``sigma`` is the at-rest spread (:meth:`clpfpso.body.BodyModel.motion_sigma` times ``noise_scale``); the
velocity term follows a moving subject (a kneel or a jump moves the pelvis at 1-2 m/s, far beyond a random
walk's spread), and ``adapt`` widens the search in the DOFs that just moved fast, where the next frame's
acceleration is largest.  ``boost`` widens every DOF after a frame the :class:`LostTrackDetector` flagged.
``gain = adapt = 0`` gives the plain random walk ``x_k = x_{k-1} + N(0, sigma^2)`` of the paper.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import layout as _layout
from ..body import DOF_NAMES
from ..errors import InputError

NDOF = len(DOF_NAMES)
assert NDOF == _layout.NDOF, "body.DOF_NAMES and clpfpso/layout.py disagree"

#: named DOF groups for partitioned (hierarchical) search; '+' joins groups in a partition spec
DOF_GROUPS: dict[str, tuple[int, ...]] = {
    "all": tuple(range(NDOF)),
    "root": tuple(range(0, 6)),           # pelvis position and orientation
    "torso": tuple(range(6, 10)),         # torso and head
    "trunk": tuple(range(0, 10)),         # root + torso + head
    "larm": tuple(range(10, 14)), "rarm": tuple(range(14, 18)), "arms": tuple(range(10, 18)),
    "lleg": tuple(range(18, 22)), "rleg": tuple(range(22, 26)), "legs": tuple(range(18, 26)),
    "limbs": tuple(range(10, 26)),
}


def _group_mask(expr: str, spec: str, field: str = "partition", dof_names: bool = False) -> np.ndarray:
    mask = np.zeros(NDOF, np.float32)
    for name in expr.split("+"):
        name = name.strip().lower()
        if dof_names and name in DOF_NAMES:
            mask[DOF_NAMES.index(name)] = 1.0
            continue
        if name not in DOF_GROUPS:
            also = " or DOF names (clpfpso.body.DOF_NAMES)" if dof_names else ""
            raise InputError(f"unknown DOF group {name!r} in {field} {spec!r}; groups: "
                             f"{', '.join(DOF_GROUPS)}{also}", field=field)
        mask[list(DOF_GROUPS[name])] = 1.0
    return mask


def dof_mask(expr: str, field: str, dof_names: bool = False) -> np.ndarray:
    """``(26,)`` float32 1/0 mask of a '+'-joined list of :data:`DOF_GROUPS` names (e.g. ``"root+torso"``);
    with ``dof_names`` single DOFs by their clpfpso.body.DOF_NAMES name too (``"torso_twist+torso_lateral"``)."""
    return _group_mask(str(expr), str(expr), field, dof_names)


def partition_preset(name: str, iterations: int) -> str:
    """The partition spec of a named preset for ``iterations`` iterations per frame.

    * ``"none"``: one stage over all DOFs (the paper's PSO).
    * ``"hierarchical"``: all DOFs first (40 %), then the arms alone (30 %), then the legs alone (the rest), each
      stage starting from the best pose so far: the small, fast limbs get search of their own once the trunk is
      placed (Kwolek et al.'s hierarchical PSO searches trunk, then limbs, the same way).  With fewer than 3
      iterations it is ``"none"``."""
    k = int(iterations)
    if name == "none" or (name == "hierarchical" and k < 3):
        return f"all:{k}"
    if name == "hierarchical":
        a = max(1, int(round(0.4 * k)))
        b = max(1, int(round(0.3 * k)))
        c = k - a - b
        if c < 1:
            a, c = a - 1, 1
        return f"all:{a},arms:{b},legs:{c}"
    raise InputError(f"unknown partition preset {name!r}; use 'none', 'hierarchical' or a spec such as "
                     f"'all:4,arms:3,legs:3'", field="partition")


def parse_partition(spec: str | None, iterations: int) -> list[tuple[str, np.ndarray, int]]:
    """``[(group expression, DOF mask (26,) float32, iterations), ...]`` of a partition spec.

    ``spec``: None or a preset name (:func:`partition_preset`), or ``"GROUPS:K,GROUPS:K,..."`` with GROUPS a
    '+'-joined list of :data:`DOF_GROUPS` names; the K must add up to ``iterations``.  Each stage's first
    iteration evaluates the stage's starting particles (every particle takes its swarm's best pose outside the
    stage's DOFs), its other iterations are PSO updates of the stage's DOFs only."""
    spec = "none" if spec is None else str(spec).strip()
    if ":" not in spec:
        spec = partition_preset(spec, iterations)
    stages = []
    for part in spec.split(","):
        if ":" not in part:
            raise InputError(f"partition stage {part!r} needs GROUPS:ITERATIONS", field="partition")
        expr, k = part.rsplit(":", 1)
        try:
            k = int(k)
        except ValueError:
            raise InputError(f"partition stage {part!r}: iterations must be an integer", field="partition") from None
        if k < 1:
            raise InputError(f"partition stage {part!r}: iterations must be >= 1", field="partition")
        stages.append((expr.strip(), _group_mask(expr, spec), k))
    total = sum(k for _, _, k in stages)
    if total != int(iterations):
        raise InputError(f"partition {spec!r} has {total} iterations, the tracker {iterations}", field="partition")
    return stages


def iteration_masks(stages) -> tuple[np.ndarray, list[bool]]:
    """Per-iteration DOF masks ``(K, 26)`` and whether each iteration starts a stage (iteration 0 always does)."""
    rows, starts = [], []
    for _, mask, k in stages:
        for j in range(k):
            rows.append(mask)
            starts.append(j == 0)
    return np.stack(rows).astype(np.float32), starts


@dataclass
class MotionModel:
    """Parameters of the motion model (module docstring).  ``sigma``: at-rest spread per DOF per frame."""

    sigma: np.ndarray
    gain: object = 0.0     # one number for every DOF, a (26,) array, or {DOF or group name: gain} (others 0)
    smooth: float = 0.0
    adapt: float = 0.0
    cap: float = 4.0

    def __post_init__(self):
        self.sigma = np.asarray(self.sigma, np.float32).reshape(-1)
        if self.sigma.shape != (NDOF,) or not np.all(np.isfinite(self.sigma)) or np.any(self.sigma < 0):
            raise InputError(f"motion sigma must be {NDOF} finite values >= 0", field="sigma")
        self.gain = _per_dof_gain(self.gain)
        for name, lo, hi in (("smooth", 0.0, 0.99), ("adapt", 0.0, 10.0), ("cap", 1.0, 100.0)):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and lo <= v <= hi):
                raise InputError(f"motion {name} must be in [{lo}, {hi}], got {v}", field=f"motion_{name}")
            setattr(self, name, v)

    @classmethod
    def for_body(cls, body, fps: float, noise_scale: float = 1.0, rates=None, **kw) -> "MotionModel":
        """The model of ``body`` at ``fps``: ``sigma = body.motion_sigma(fps) * noise_scale``, with the DOFs named
        in ``rates`` (:func:`motion_rates`) at their own rate of change per second instead."""
        if not (math.isfinite(float(noise_scale)) and float(noise_scale) > 0):
            raise InputError(f"noise_scale must be > 0, got {noise_scale}", field="noise_scale")
        sigma = np.asarray(body.motion_sigma(fps), np.float64).copy()
        per_second = motion_rates(rates)
        given = np.isfinite(per_second)
        sigma[given] = per_second[given] / float(fps)
        return cls(sigma=sigma * float(noise_scale), **kw)


_GAIN_MAX = 1.5  # a drift above 1.5x the smoothed last velocity predicts more than the motion seen


def _per_dof_gain(gain) -> np.ndarray:
    """``(26,)`` float32 velocity gains of ``MotionModel.gain`` (a number, 26 numbers, or a mapping), each in
    [0, 1.5]."""
    if isinstance(gain, dict):
        g = np.nan_to_num(_per_dof(gain, "motion_gain", "gain"), nan=0.0)
    else:
        try:
            g = np.broadcast_to(np.asarray(gain, np.float64), (NDOF,)).copy()
        except (TypeError, ValueError):
            raise InputError(f"motion gain must be a number, {NDOF} numbers or a mapping of DOF or group names to "
                             f"gains, got {gain!r}", field="motion_gain") from None
    if not np.all(np.isfinite(g)) or np.any(g < 0) or np.any(g > _GAIN_MAX):
        raise InputError(f"motion gain must be in [0, {_GAIN_MAX}], got {gain!r}", field="motion_gain")
    return g.astype(np.float32)


def motion_rates(rates) -> np.ndarray:
    """``(26,)`` rates of change per second (mm/s, rad/s) from ``{DOF name or DOF_GROUPS name: rate}``, NaN where
    none is given (the body's default rate stays).  Group names set every DOF of the group; a DOF name given
    after its group overrides it.  ``None`` or ``{}``: all NaN."""
    if rates is None:
        return np.full(NDOF, np.nan)
    return _per_dof(rates, "motion_rates", "rate >= 0 per second")


def _per_dof(values, field: str, what: str) -> np.ndarray:
    """``(26,)`` from ``{DOF or DOF_GROUPS name: number >= 0}``, NaN where none is given; groups first, then single
    DOFs, so ``{"root": 2, "pelvis_yaw": 5}`` means what it says."""
    out = np.full(NDOF, np.nan)
    if not isinstance(values, dict):
        raise InputError(f"{field} must be a mapping of DOF or group names to numbers, got "
                         f"{type(values).__name__}", field=field)
    for name, value in sorted(values.items(), key=lambda kv: str(kv[0]) in DOF_NAMES):
        key = str(name).strip()
        if key in DOF_NAMES:
            idx = [DOF_NAMES.index(key)]
        elif key.lower() in DOF_GROUPS:
            idx = list(DOF_GROUPS[key.lower()])
        else:
            raise InputError(f"{field}: unknown DOF or group {key!r}; DOFs: {', '.join(DOF_NAMES)}; groups: "
                             f"{', '.join(DOF_GROUPS)}", field=f"{field}.{key}")
        try:
            v = float(value)
        except (TypeError, ValueError):
            v = float("nan")
        if not (math.isfinite(v) and v >= 0):
            raise InputError(f"{field}.{key} must be a finite {what}, got {value!r}", field=f"{field}.{key}")
        out[idx] = v
    return out


class LostTrackDetector:
    """Flags a frame whose best fitness jumps above the recent ones: ``f > median(last `window`) + delta``.

    The fitness of a tracked subject changes slowly (pose, occlusions); a jump means the estimate left the
    subject (a limb or the whole body in a wrong mode).  While lost, the next frame's search spread is
    multiplied by ``boost`` (the motion model's ``boost_k``), for at most ``max_frames`` frames in a row; the
    flag is reported in every estimate's ``info["lost"]``.  ``delta <= 0`` switches detection off."""

    def __init__(self, delta: float = 0.05, boost: float = 2.0, window: int = 10, max_frames: int = 5):
        self.delta, self.boost, self.window, self.max_frames = float(delta), float(boost), int(window), int(max_frames)
        if not (math.isfinite(self.boost) and self.boost >= 1.0):
            raise InputError(f"lost_boost must be >= 1, got {boost}", field="lost_boost")
        self.reset()

    def reset(self) -> None:
        self.history: list[float] = []
        self.run = 0

    def update(self, f: float) -> tuple[bool, float]:
        """Feed one frame's fitness; returns (lost, boost for the next frame)."""
        lost = False
        if self.delta > 0 and len(self.history) >= 3 and math.isfinite(f):
            lost = f > float(np.median(self.history[-self.window:])) + self.delta
        self.run = self.run + 1 if lost else 0
        # lost frames do not raise the reference level, unless the new level lasts: then it is the new normal
        # (an occlusion began, a view got worse), and it must not be flagged for ever
        if math.isfinite(f) and (not lost or self.run > self.max_frames):
            self.history.append(f)
            del self.history[:-self.window]
        return lost, (self.boost if 0 < self.run <= self.max_frames else 1.0)


def camera_weights(f_cam, margin: float = 0.1, power: float = 2.0) -> np.ndarray:
    """Per-camera weights of the combined fitness from each camera's fitness of the predicted pose.

    A camera whose view the predicted pose explains much worse than the others' (the subject occluded by a
    prop or another person, a silhouette lost to a background of the subject's colour) would otherwise pull
    every particle toward poses that fit its broken silhouette.  ``w_c = min(1, (median(f) + margin) / f_c) **
    power``, scaled to add up to the number of cameras (so the fitness stays a weighted mean in [0, 1]).  With
    fewer than three cameras there is no majority to compare with: all weights are 1."""
    f = np.asarray(f_cam, np.float64).reshape(-1)
    if len(f) < 3 or not np.all(np.isfinite(f)):
        return np.ones(len(f), np.float32)
    ref = float(np.median(f)) + float(margin)
    w = np.minimum(1.0, ref / np.maximum(f, 1e-6)) ** float(power)
    return (w * (len(f) / w.sum())).astype(np.float32)

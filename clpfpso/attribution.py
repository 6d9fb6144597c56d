"""Attribution of tracking errors: is a wrong estimate the model's fault or the search's?

At a frame where the estimate is far from the ground truth, two explanations exist:

* **model**: the fitness prefers the wrong pose (``f(estimate) <= f(truth)``): more search cannot help, the
  body model, observation or fitness must change;
* **search**: the true pose scores better (``f(truth) < f(estimate)``) but the tracker did not find it.

"Truth" here is the body state fitted to the ground-truth joints (``body.fit_state``) with the body the
tracker used, so its joint residual (non-zero when the rendered person's shape differs from the model) is part
of what is reported.  A third question is whether the truth is a local optimum of the fitness at all: it is
compared with random poses about ``distance_mm`` (mean joint displacement) away from it.

``tracking_setup(seq, start=0, observer=None, device=None, shape="auto", w1=None, w2=None, balance=None) -> (body,
init_joints, body_shape)``: the body and initial joints clpfpso.track uses.
``neighbours(body, state, n=16, distance_mm=50.0, rng=None, fps=25.0) -> (states (n, 26), distances_mm (n,))``.
``attribute(seq, body, observer, runs, frames, device=None, seed=0, n_neighbours=16, distance_mm=50.0,
far_mm=50.0, w1=None, w2=None, observations=None, balance=None, contours=None, w3=None, colour_model=None) -> dict``
(per-frame records and a summary per run label).
``summarize(records, far_mm=50.0) -> dict``.
"""
from __future__ import annotations

import numpy as np

from .errors import InputError

from .layout import NDOF as N_DOF  # noqa: E402  (clpfpso/layout.py)


def tracking_setup(seq, start: int = 0, observer=None, device=None, shape: str = "auto", w1=None, w2=None,
                   balance=None):
    """``(body, init_joints, body_shape)`` as :func:`clpfpso.trackers.run.track` builds them for ``seq``
    tracked from frame ``start``: the sequence's body.json, else a body sized from the initial joints, and then,
    where this checkout's track() has the silhouette shape hook (``clpfpso.shape.estimate_at_start``) and
    ``shape="auto"`` (radii and a skirt cone; ``"skirt"``: a skirt panel too; ``"radii"``: no garment), that body
    refitted to the start frame's observation by
    ``observer`` on ``device``
    (skipped without an observer: ``body_shape`` then says ``"joints"``).  ``body_shape`` mirrors the
    report's ``settings["body_shape"]``.  bench/accuracy.py checks the result against track() itself."""
    from .body import BodyModel
    from .trackers.run import _initial_joints, observe_frame
    init, _ = _initial_joints(seq, start)
    if seq.body is not None:
        return seq.body, init, {"method": "body.json"}
    body = BodyModel.from_joints(init)
    try:
        from .shape import estimate_at_start
    except ImportError:  # a checkout without the shape hook: track() sizes the body from the joints only
        estimate_at_start = None
    if shape not in ("auto", "skirt", "radii") or observer is None or estimate_at_start is None:
        return body, init, {"method": "joints"}
    _, body, info = estimate_at_start(body, observer.cameras, observe_frame(seq, observer, start), init,
                                      device=device, size=observer.working_size, w1=w1, w2=w2,
                                      balance=balance, skirt=shape == "skirt", cone=shape != "radii")
    return body, init, info


def neighbours(body, state, n: int = 16, distance_mm: float = 50.0, rng=None, fps: float = 25.0):
    """``n`` random poses whose 15 joints lie ``distance_mm`` (mean Euclidean joint distance) from the joints
    of ``state``.

    Each is ``clip(state + s * d)`` with a random direction ``d = N(0, 1) * body.motion_sigma(fps)`` (the
    trackers' per-DOF scale, so mm of root translation and radians of joint angles are balanced as in the
    motion model) and ``s`` found by bisection.  Returns ``(states (n, 26), distances_mm (n,))``; a pose whose
    direction runs into joint limits before reaching the distance keeps the farthest one found (its distance
    tells).  ``rng``: a numpy Generator or a seed."""
    if n < 1:
        raise InputError(f"must be >= 1, got {n}", field="n")
    if not distance_mm > 0:
        raise InputError(f"must be > 0, got {distance_mm}", field="distance_mm")
    rng = np.random.default_rng(rng)
    x = body.clip(np.asarray(state, np.float64).reshape(N_DOF))
    j0 = body.joints(x)[0]
    d = rng.standard_normal((n, N_DOF)) * body.motion_sigma(fps)

    def dist(s):
        return np.linalg.norm(body.joints(body.clip(x + s[:, None] * d)) - j0, axis=-1).mean(axis=1)

    lo, hi = np.zeros(n), np.ones(n)
    for _ in range(30):  # grow the bracket until every direction reaches the distance (or limits stop it)
        short = dist(hi) < distance_mm
        if not short.any():
            break
        hi[short] *= 2.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        short = dist(mid) < distance_mm
        lo[short], hi[~short] = mid[short], mid[~short]
    return body.clip(x + hi[:, None] * d), dist(hi)


def _as_runs(runs) -> dict:
    out = {}
    for label, r in dict(runs).items():
        arrs = [np.asarray(a, np.float64) for a in (r if isinstance(r, (list, tuple)) else [r])]
        for a in arrs:
            if a.ndim != 2 or a.shape[1] != N_DOF:
                raise InputError(f"states must have shape (frames, {N_DOF}), got {a.shape}", field=f"runs.{label}")
        out[str(label)] = arrs
    return out


def attribute(seq, body, observer, runs, frames, device=None, seed: int = 0, n_neighbours: int = 16,
              distance_mm: float = 50.0, far_mm: float = 50.0, w1=None, w2=None, observations=None,
              balance=None, contours=None, w3=None, colour_model=None) -> dict:
    """Fitness of the fitted truth, of each run's estimate and of ``n_neighbours`` poses ``distance_mm`` from
    the truth, at each of ``frames`` (sequence frame indices).

    * ``seq``: a loaded sequence with ground truth; ``body``: the body the tracker used
      (:func:`tracking_setup`); ``observer``: made as the tracker made it
      (``clpfpso.trackers.run.make_observer(seq, working_width)``): each frame's observation is
      ``observe_frame(seq, observer, i)`` and the evaluator is ``FitnessEvaluator(dev, body,
      observer.cameras, size=observer.working_size)`` (``w1``/``w2``/``balance``/``contours`` as given to the
      tracker, if any); ``w3 > 0``: with the colour term of ``colour_model`` (the tracker's: the one
      clpfpso.appearance.learn made from the initial pose and the start frame; None: learned so from the
      fitted truth of the first of ``frames``);
      ``observations``: those observations already made (a list indexed by frame), to save the host work.
    * ``runs``: ``{label: states}`` with ``states`` ``(F, 26)`` (row i = sequence frame i, i.e. tracked from
      frame 0) or a list of such arrays (one per seed).
    * Neighbours are seeded by ``(seed, frame)``; the truth at frame i is fitted starting from the previous
      sampled frame's fit (yaw continuity), so results depend only on the arguments.

    Returns ``{"frames": [...], "truth": {"fit_rms_mm", "fit_max_mm", "f", "f_neighbours" (frames x n),
    "neighbour_mm" (frames x n)}, "runs": {label: [{"f_est": [...], "error_mm": [...]} per run]},
    "summary": summarize(...)}``; frames without enough finite ground truth are left out.
    """
    from .device import DeviceSet, open_device
    from .fitness import FitnessEvaluator
    from .output import joint_error
    from .trackers.run import observe_frame

    if seq.ground_truth is None:
        raise InputError("attribution needs ground truth", path=getattr(seq, "path", None), field="ground_truth")
    gt = np.asarray(seq.ground_truth, np.float64)
    R = _as_runs(runs)
    frames = [int(i) for i in frames]
    for label, arrs in R.items():
        for a in arrs:
            if frames and max(frames) >= a.shape[0]:
                raise InputError(f"frame {max(frames)} is beyond the {a.shape[0]} tracked frames",
                                 field=f"runs.{label}")
    dev = device if isinstance(device, DeviceSet) else open_device(device)
    dev = dev[0] if isinstance(dev, DeviceSet) else dev
    kw = {k: v for k, v in (("w1", w1), ("w2", w2), ("balance", balance), ("contours", contours), ("w3", w3))
          if v is not None}
    n_runs = sum(len(a) for a in R.values())
    ev = FitnessEvaluator(dev, body, observer.cameras, size=observer.working_size,
                          max_particles=max(64, 1 + n_neighbours + n_runs), **kw)
    if ev.colour and colour_model is not None:
        ev.set_colour_model(colour_model)
    fps = float(getattr(seq, "fps", 25.0) or 25.0)
    truth = {"fit_rms_mm": [], "fit_max_mm": [], "f": [], "f_neighbours": [], "neighbour_mm": []}
    out_runs = {label: [{"f_est": [], "error_mm": []} for _ in arrs] for label, arrs in R.items()}
    kept, prev = [], None
    for i in frames:
        if i >= len(gt) or np.count_nonzero(np.all(np.isfinite(gt[i]), axis=1)) < 3:
            continue
        x, info = body.fit_state(gt[i], init=prev, return_info=True)
        prev = x
        nb, nd = neighbours(body, x, n_neighbours, distance_mm, np.random.default_rng([int(seed), i, 0xA77]), fps)
        est = [a[i] for arrs in R.values() for a in arrs]
        obs = observe_frame(seq, observer, i) if observations is None else observations[i]
        if ev.colour and ev.colour_models[0] is None:
            from .appearance import learn
            ev.set_colour_model(learn(body, observer.cameras, x, obs, observer.working_size))
        ev.set_observation(obs)
        f = ev.evaluate(np.vstack([x[None], nb] + [e[None] for e in est])).astype(np.float64)
        kept.append(i)
        truth["fit_rms_mm"].append(info["rms"])
        truth["fit_max_mm"].append(info["max"])
        truth["f"].append(float(f[0]))
        truth["f_neighbours"].append(f[1:1 + n_neighbours].tolist())
        truth["neighbour_mm"].append(nd.tolist())
        k = 1 + n_neighbours
        for label, arrs in R.items():
            for r, a in enumerate(arrs):
                out_runs[label][r]["f_est"].append(float(f[k]))
                out_runs[label][r]["error_mm"].append(joint_error(body.joints(a[i])[0], gt[i]))
                k += 1
    rec = {"frames": kept, "n_neighbours": int(n_neighbours), "distance_mm": float(distance_mm),
           "far_mm": float(far_mm), "truth": truth, "runs": out_runs}
    rec["summary"] = summarize(rec, far_mm)
    return rec


def _frac(mask) -> float | None:
    m = np.asarray(mask, bool)
    return float(m.mean()) if m.size else None


def _med(x) -> float | None:
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else None


def summarize(records: dict, far_mm: float = 50.0) -> dict:
    """Summary of :func:`attribute`'s records.

    ``truth``: frames, fit residual (mean and max of the per-frame joint RMS, mm), how often the truth beats
    all / more than half of its neighbours (a local optimum of the fitness, as seen from ``distance_mm``),
    the mean fraction of neighbours it beats, median fitness of the truth and of the neighbours.
    Per run label (samples = frames x runs): ``far`` samples (error > ``far_mm``), ``truth_better_far`` the
    fraction of them where ``f(truth) < f(estimate)`` (search errors; the rest are model errors),
    ``truth_better_all`` the same over all samples, the mean error of the far samples of each kind and each
    kind's share of the far samples' summed error, median fitness of the estimates.
    """
    t = records["truth"]
    ft = np.asarray(t["f"], np.float64)
    fn = np.asarray(t["f_neighbours"], np.float64).reshape(len(ft), -1)
    beaten = (ft[:, None] < fn).mean(axis=1) if len(ft) else np.zeros(0)
    out = {"truth": {"frames": len(ft),
                     "fit_rms_mm_mean": float(np.mean(t["fit_rms_mm"])) if len(ft) else None,
                     "fit_rms_mm_max": float(np.max(t["fit_rms_mm"])) if len(ft) else None,
                     "beats_all_neighbours": _frac(beaten == 1.0),
                     "beats_most_neighbours": _frac(beaten > 0.5),
                     "neighbours_beaten_mean": float(beaten.mean()) if len(ft) else None,
                     "neighbour_mm_mean": float(np.mean(t["neighbour_mm"])) if len(ft) else None,
                     "f_truth_median": _med(ft), "f_neighbours_median": _med(fn)},
           "runs": {}}
    for label, runs in records["runs"].items():
        fe = np.concatenate([np.asarray(r["f_est"], np.float64) for r in runs]) if runs else np.zeros(0)
        err = np.concatenate([np.asarray(r["error_mm"], np.float64) for r in runs]) if runs else np.zeros(0)
        ftr = np.tile(ft, len(runs))
        better = ftr < fe
        far = err > far_mm
        search, model = far & better, far & ~better
        total = float(err[far].sum())
        out["runs"][label] = {
            "samples": int(err.size), "far": int(far.sum()), "far_frac": _frac(far),
            "truth_better_far": _frac(better[far]), "truth_better_all": _frac(better),
            "target_met": (None if not far.any() else bool(better[far].mean() >= 0.95)),
            "search_error_mm_mean": float(err[search].mean()) if search.any() else None,
            "model_error_mm_mean": float(err[model].mean()) if model.any() else None,
            "search_error_share": float(err[search].sum() / total) if total > 0 else None,
            "model_error_share": float(err[model].sum() / total) if total > 0 else None,
            "f_est_median": _med(fe), "error_mm_median": _med(err)}
    return out

"""Accuracy per motion and algorithm, with each error attributed to the model or to the search (issue 10).

  python bench/accuracy.py [--device gpu] [--motions walk,kick] [--acrobatics] [--no-mismatch] [--frames 100]
                           [--seeds 5] [--budget 3000] [--algorithms pf,pso,pfpso,apf] [--set key=value ...]
                           [--attribute pfpso|all|none|ALGO,ALGO] [--sweep] [--quick]

1. One synthetic 4-camera sequence per motion (clpfpso.synth.make_sequence; cached in bench/.cache keyed by
   every synth argument and a hash of the synth code), 960x540 at the clip's natural speed (25 fps), by
   default with ``mismatch=True`` (the rendered person differs from our body model: shape, loose clothes, a
   prop, a varied rig; the sequence then has no body.json, only the frame-0 joints).  One synth seed draws one
   subject (body, outfit, prop, rig) for every motion; ``--vary-subject`` gives motion i seed + i (i its place in the
   full list, whatever ``--motions`` picks: :func:`subject_index`), so the test set holds as many people and
   outfits as motions (each motion's outfit is in the results).
2. PF, PSO, PF-PSO, APF at an equal budget of ``--budget`` evaluations per frame (3000: PF 3000, PSO and PF-PSO
   300 x 10, APF 600 x 5 layers), ``--seeds`` seeds, working width 480. Each run is what
   ``clpfpso.track(seq, ..., working_width=480, overlays=False)`` does (same body, initial pose, tracker
   arguments), but over observations made once per motion instead of once per run (at 960x540 the host's
   decoding and background subtraction cost ~10x the GPU's tracking); the first run is repeated through
   clpfpso.track and must give bit-identical states (``--via-track``: every run through clpfpso.track).
   ``--set key=value`` (or ``--set pfpso.key=value`` for one algorithm) passes tracker keywords through;
   values are JSON (``3``, ``true``, ``"systematic"``) or plain strings.
3. Per (motion, algorithm): mean, median, p95 of the per-frame 15-joint mean error (mm), the fraction of frames
   over 100 mm, per-joint mean errors; each the mean over seeds (the mean error also with its std over seeds);
   the mean over the everyday motions per algorithm.
4. Attribution (clpfpso.attribution): every ``--attribute-every``-th frame the ground truth is fitted with the
   tracker's body and scored with the tracker's fitness on that frame's observation, against the estimate and
   16 poses 50 mm (mean joint distance) from the truth. Per motion: the truth's fitting residual; among frames
   where the estimate is > 50 mm off, the fraction where the truth scores better (a *search* error; else a
   *model* error; the issue's target is >= 95 % search); how often the truth beats all / most neighbours.
5. ``--sweep``: PF-PSO and PSO at 3000, 10000, 30000, 100000 evaluations per frame (300x10, 500x20, 1000x30,
   2500x40) on the everyday motions, all seeds: error and device ms per frame (OpenCL profiling events of
   every frame, tracker.device_seconds_of_last_frame); the best error within 2, 5 and 10 ms per frame.
6. ``--quick``: a smoke run (walk and turn unless --motions, 1 seed, 20 frames, 160x90 renders, sweep of
   300x10 and 500x20 only). At 160x90 the fitness is too coarse for the attribution to mean anything.

Long runs: ``--resume`` keeps what a stopped run with the same settings saved (whole motions, sweep rows), so
a benchmark can be run in several commands; ``--jobs`` renders several sequences at once.

Writes bench/results/accuracy[-quick][-nomismatch][-TAG]-<device>.json (everything, saved after every
configuration with "complete": false until the end), .md (README-ready tables), .png (error per frame per
motion, seed mean) and, with --sweep, -sweep.png.
"""
from __future__ import annotations

import argparse
import hashlib
import importlib
import inspect
import json
import os
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

import common  # noqa: F401  (puts the checkout on sys.path)
from common import CACHE, ROOT, RESULTS, device_slug, environment, save_json

EVERYDAY = ("walk", "turn", "run", "jump", "kick", "punch", "spin", "dance_a", "dance_b")
ACROBATICS = ("cartwheel", "backflip")


def subject_index(motion: str, motions) -> int:
    """``--vary-subject``'s offset of ``motion``'s synth seed: its place in EVERYDAY + ACROBATICS, so that a run of
    some motions (``--motions kick,dance_a``) shows each the subject of the full run; any other motion (a
    concatenation) its place in ``motions`` after those."""
    catalogue = EVERYDAY + ACROBATICS
    if motion in catalogue:
        return catalogue.index(motion)
    return len(catalogue) + list(motions).index(motion)
ALGORITHMS = ("pf", "pso", "pfpso", "apf")
LABEL = {"pf": "PF", "pso": "PSO", "pfpso": "PF-PSO", "apf": "APF"}


def base(algo: str) -> str:
    """The tracker algorithm of a run name: ``pfpso`` or a variant ``pfpso~TAG`` (its own ``--set`` scope)."""
    return algo.split("~", 1)[0]


def label(algo: str) -> str:
    b, _, tag = algo.partition("~")
    return LABEL[b] + (f" [{tag}]" if tag else "")
SWEEP_BUDGETS = ((300, 10), (500, 20), (1000, 30), (2500, 40))
QUICK_SWEEP_BUDGETS = ((300, 10), (500, 20))
TIME_LIMITS_MS = (2.0, 5.0, 10.0)


# ----- configuration ---------------------------------------------------------------------------------------
def budget_config(algo: str, budget: int) -> tuple[int, int]:
    """(particles, iterations or layers) of ``algo`` at ``budget`` evaluations per frame: the trackers' default
    iterations (clpfpso.trackers.base.SWARM_SPLIT: PF-PSO 30, PSO the paper's 10), APF's 5 layers."""
    from clpfpso.trackers.base import SWARM_SPLIT
    algo = base(algo)
    if algo == "pf":
        return budget, 1
    if algo in ("pso", "pfpso"):
        k = SWARM_SPLIT[algo][1]
        return max(1, budget // k), k
    if algo == "apf":
        return max(1, budget // 5), 5
    raise SystemExit(f"unknown algorithm {algo!r}; choose from {', '.join(ALGORITHMS)}")


def parse_value(text: str):
    try:
        return json.loads(text)
    except ValueError:
        return text


def key_values(items, option: str) -> dict:
    """``KEY=VALUE`` strings of a repeated option -> {key: parsed value}."""
    out = {}
    for item in items or []:
        k, sep, v = item.partition("=")
        if not sep:
            raise SystemExit(f"{option} {item!r}: expected key=value")
        out[k] = parse_value(v)
    return out


def parse_sets(items, algorithms) -> dict:
    """``--set key=value`` (every algorithm) / ``--set algo.key=value`` -> {algo: {key: value}}."""
    out = {a: {} for a in (*ALGORITHMS, *algorithms)}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"--set {item!r}: expected key=value or algorithm.key=value")
        scope, dot, name = key.partition(".")
        targets = [scope] if dot and scope in out else list(algorithms)
        name = name if dot and scope in out else key
        for a in targets:
            out[a][name] = parse_value(value)
    return out


def synth_function():
    """The real make_sequence (clpfpso.synth.make_sequence is a lazy wrapper taking *args, **kwargs)."""
    try:
        return importlib.import_module("clpfpso.synth.make").make_sequence
    except (ImportError, AttributeError):
        from clpfpso.synth import make_sequence
        return make_sequence


def check_synth_options(kw: dict) -> None:
    """Fail early, naming the options, when this checkout's synth does not take some of ``kw``."""
    params = inspect.signature(inspect.unwrap(synth_function())).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return
    missing = [k for k in kw if k not in params]
    if missing:
        raise SystemExit(f"clpfpso.synth.make_sequence does not take {', '.join(missing)} in this checkout "
                         f"(it takes {', '.join(params)}); run with --no-mismatch and without those --synth "
                         f"options, or update the synth")


def synth_code_hash() -> str:
    """Hash of the synth's code and packaged clips, so a changed renderer never reuses a stale cached render."""
    h = hashlib.sha256()
    for p in sorted(list((ROOT / "clpfpso" / "synth").rglob("*.py")) + list((ROOT / "clpfpso" / "data").rglob("*"))):
        # the viewer's page template lives in data/ too but is no input of the renderer
        if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".html":
            h.update(p.relative_to(ROOT).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()[:10]


def build_sequence(clip: str, frames: int, width: int, height: int, seed: int, kw: dict):
    """A cached sequence folder. Unlike common.sequence the key includes the synth code hash, and the render
    goes to a temporary folder renamed when complete, so an interrupted render is never reused."""
    from clpfpso.errors import InputError
    from clpfpso.synth import make_sequence
    tag = "-".join(["acc", clip, str(frames), f"{width}x{height}", f"s{seed}"]
                   + [f"{k}{v}" for k, v in sorted(kw.items())] + [f"synth{synth_code_hash()}"])
    d = CACHE / tag
    if not (d / "sequence.json").exists():
        tmp = CACHE / (tag + ".partial")
        shutil.rmtree(tmp, ignore_errors=True)
        t0 = time.perf_counter()
        try:
            make_sequence(tmp, clip=clip, frames=frames, width=width, height=height, seed=seed, **kw)
        except InputError as e:
            shutil.rmtree(tmp, ignore_errors=True)
            raise SystemExit(f"motion {clip!r}: the synth refused it: {e}") from None
        shutil.rmtree(d, ignore_errors=True)
        tmp.rename(d)
        print(f"  synthesised {d.name} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return d


def subject_of(d: Path) -> dict:
    """What the synth drew for the person in sequence folder ``d``: outfit pieces, prop, shape jitter."""
    mm = json.loads((d / "sequence.json").read_text()).get("meta", {}).get("model_mismatch") or {}
    o, prop = mm.get("outfit") or {}, mm.get("prop")
    return {"outfit": "+".join(str(o[k]) for k in ("bottom", "top", "sleeves", "hair") if k in o) or "none",
            "prop": prop.get("kind") if isinstance(prop, dict) else prop, "shape_jitter": mm.get("shape_jitter")}


# ----- statistics --------------------------------------------------------------------------------------------
def run_stats(res, gt) -> dict:
    """Per-run statistics of a tracking result (``errors``, ``joints``, ``frames``, ``seconds`` and, from a
    direct run, ``device_seconds``) against the ground truth (mm)."""
    e = np.asarray(res.errors, float)
    pj = np.linalg.norm(np.asarray(res.joints, float) - gt[np.asarray(res.frames)], axis=-1)  # (F, 15)
    ok = e[np.isfinite(e)]
    out = {"mean_mm": float(ok.mean()), "median_mm": float(np.median(ok)),
           "p95_mm": float(np.percentile(ok, 95)), "over_100_frac": float(np.mean(ok > 100.0)),
           "max_mm": float(ok.max()), "per_joint_mm": np.nanmean(pj, axis=0).tolist(),
           # the first frames include first-touch allocations (clpfpso.benchmark drops 2 as warm-up)
           "host_ms_per_frame": 1e3 * float(np.median(np.asarray(res.seconds)[2:] if len(e) > 2 else res.seconds)),
           "per_frame_mm": [round(float(x), 2) for x in e],
           # the limb refinement's evaluations besides the swarm's budget (0 when off; unknown via track())
           "limb_evaluations_per_frame": int(getattr(res, "limb_evaluations", 0))}
    dsec = getattr(res, "device_seconds", None)
    if dsec is not None and len(dsec):
        out["device_ms_per_frame"] = 1e3 * float(np.median(dsec[2:] if len(dsec) > 2 else dsec))
    return out


SCALARS = ("mean_mm", "median_mm", "p95_mm", "over_100_frac", "max_mm", "host_ms_per_frame", "device_ms_per_frame")


def aggregate(algo: str, n: int, k: int, per_seed: list, seconds: float) -> dict:
    row = {"algorithm": algo, "particles": n, "iterations": k, "evaluations_per_frame": n * k,
           "limb_evaluations_per_frame": max((int(r.get("limb_evaluations_per_frame", 0)) for r in per_seed),
                                             default=0),
           "seeds": len(per_seed), "seconds": seconds}
    for s in SCALARS:
        if not all(s in r for r in per_seed):
            continue
        v = np.array([r[s] for r in per_seed])
        row[s] = float(v.mean())
        row[s.replace("_mm", "") + "_seed_std" + ("_mm" if s.endswith("_mm") else "")] = float(v.std())
    row["per_joint_mm"] = np.mean([r["per_joint_mm"] for r in per_seed], axis=0).tolist()
    row["per_frame_mm"] = [round(float(x), 2) for x in np.nanmean([r["per_frame_mm"] for r in per_seed], axis=0)]
    row["per_seed"] = per_seed
    return row


def everyday_means(motions: dict, algorithms) -> dict:
    """Mean over the everyday motions present, per algorithm (std over seeds of the motion-averaged means)."""
    out = {}
    names = [m for m in motions if m in EVERYDAY] or list(motions)
    for a in algorithms:
        rows = [motions[m]["runs"][a] for m in names if a in motions[m].get("runs", {})]
        if not rows:
            continue
        seed_means = np.mean([[r["mean_mm"] for r in row["per_seed"]] for row in rows], axis=0)
        out[a] = {"motions": [m for m in names if a in motions[m].get("runs", {})],
                  **{s: float(np.mean([r[s] for r in rows])) for s in ("mean_mm", "median_mm", "p95_mm",
                                                                       "over_100_frac")},
                  "mean_seed_std_mm": float(np.std(seed_means))}
    return out


# ----- tracking ------------------------------------------------------------------------------------------------
class Motion:
    """One motion's sequence with what every run on it shares: its observer, the observations of all frames
    (made once, not once per run) and the body and initial joints clpfpso.track would use."""

    def __init__(self, name: str, seq_dir, working_width, observer_kw=None):
        import clpfpso
        from clpfpso.trackers.run import make_observer, observe_frame
        self.name, self.dir = name, seq_dir
        self.seq = clpfpso.load_sequence(seq_dir)
        self.gt = np.asarray(self.seq.ground_truth, float)
        self.observer_kw = dict(observer_kw or {})
        self.observer = make_observer(self.seq, working_width, **self.observer_kw)
        # frames observed in threads (OpenCV releases the GIL; a static-background observer keeps no state);
        # a video view decodes sequentially, so videos are read in one thread
        from concurrent.futures import ThreadPoolExecutor
        videos = any(getattr(v, "kind", None) == "video" for v in getattr(self.seq, "views", []))
        with ThreadPoolExecutor(1 if videos else max(1, min(16, os.cpu_count() or 1))) as pool:
            self.obs = list(pool.map(lambda i: observe_frame(self.seq, self.observer, i), range(self.seq.n_frames)))
        self._setups: dict = {}

    def setup(self, dev, tuning: dict):
        """``(body, init_joints, body_shape, tracker_tuning)`` for a run with ``tuning`` (``shape`` is
        track()'s own keyword, the rest goes to the Tracker); cached per distinct shape / w1 / w2 / balance."""
        from clpfpso.attribution import tracking_setup
        t = dict(tuning)
        shape = t.pop("shape", "auto")
        key = (shape, t.get("w1"), t.get("w2"), t.get("balance"))
        if key not in self._setups:
            self._setups[key] = tracking_setup(self.seq, 0, self.observer, dev, shape, t.get("w1"), t.get("w2"),
                                                  t.get("balance"))
        return (*self._setups[key], t)


def tracker_kw(algo: str, k: int, tuning: dict) -> dict:
    algo = base(algo)
    kw = dict(tuning)
    if algo == "apf":
        kw["layers"] = k
    return {"iterations": k if algo in ("pso", "pfpso") else 1, **kw}


def track_direct(mo: Motion, algo, n, k, seed, dev, tuning):
    """The same run as clpfpso.track(mo.seq, ...) (same body, initial pose, tracker arguments and
    observations; checked by check_equivalence) over the precomputed observations; also records the device
    time of every frame."""
    from types import SimpleNamespace
    from clpfpso.output import joint_error
    from clpfpso.trackers import Tracker
    body, init, _, t = mo.setup(dev, tuning)
    tr = Tracker(body, mo.observer.cameras, algorithm=base(algo), particles=n, seed=seed, device=dev, fps=mo.seq.fps,
                 size=mo.observer.working_size, **tracker_kw(algo, k, t))
    tr.initialize(joints=init, frame=0)
    r = SimpleNamespace(frames=[], states=[], joints=[], fitness=[], errors=[], seconds=[], device_seconds=[],
                        limb_evaluations=tr.limb_evaluations_per_frame)
    for i, o in enumerate(mo.obs):
        t0 = time.perf_counter()
        est = tr.step(o)
        r.seconds.append(time.perf_counter() - t0)
        r.device_seconds.append(tr.device_seconds_of_last_frame())
        r.frames.append(i)
        r.states.append(est.state)
        r.joints.append(est.joints)
        r.fitness.append(est.fitness)
        r.errors.append(joint_error(est.joints, mo.gt[i]))
    for f in ("states", "joints", "fitness", "errors", "seconds", "device_seconds"):
        setattr(r, f, np.asarray(getattr(r, f), float))
    return r


def track_via_track(mo: Motion, algo, n, k, seed, dev, working_width, tuning):
    """The run through clpfpso.track itself (re-observes every frame: slow at 960x540)."""
    import clpfpso
    return clpfpso.track(mo.seq, algorithm=base(algo), particles=n, seed=seed, device=dev, working_width=working_width,
                         overlays=False, observer_kw=mo.observer_kw, **tracker_kw(algo, k, tuning))


def check_equivalence(mo: Motion, algo, n, k, dev, working_width, tuning, direct) -> None:
    """Stop unless clpfpso.track gives bit-identical states to the direct run (same seed and device)."""
    ref = track_via_track(mo, algo, n, k, 0, dev, working_width, tuning)
    if not np.array_equal(np.asarray(ref.states), direct.states):
        d = float(np.max(np.abs(np.asarray(ref.states) - direct.states)))
        raise SystemExit(f"{mo.name} {algo} seed 0: the direct run differs from clpfpso.track (max |state "
                         f"difference| {d:g}): track() changed how it sets up a run; update track_direct or use "
                         f"--via-track")


# ----- markdown and plots --------------------------------------------------------------------------------------
def _pct(x) -> str:
    return "" if x is None else f"{100 * x:.0f} %"


def _limb(row) -> str:
    """' + N' for a row whose trackers spent N limb-refinement evaluations a frame besides its budget."""
    n = int(row.get("limb_evaluations_per_frame", 0) or 0)
    return f" + {n}" if n else ""


def _f(x, fmt=".1f") -> str:
    return "" if x is None else format(x, fmt)


def markdown(out: dict) -> str:
    from clpfpso.body import JOINT_NAMES
    st, motions = out["settings"], out["motions"]
    names = [m for m in motions if motions[m].get("runs")]
    algos = [a for a in st["algorithms"] if any(a in motions[m]["runs"] for m in names)]
    # what the runs spent (a --set iterations splits the budget otherwise than budget_config)
    evals = " / ".join(str(e) for e in sorted({motions[m]["runs"][a]["evaluations_per_frame"] for m in names
                                               for a in motions[m]["runs"]})) or str(st["budget"])
    lines = [f"Accuracy per motion (`bench/accuracy.py`): mean 15-joint error [mm] +- std over {st['seeds']} "
             f"seeds of the per-seed mean; {st['frames']} frames at {st['fps']:g} fps, 4 cameras, "
             f"{st['width']}x{st['height']} rendered {'with' if st['mismatch'] else 'without'} model mismatch"
             f"{' (' + ', '.join(f'{k}={v}' for k, v in st['synth_extra'].items()) + ')' if st['synth_extra'] else ''}"
             f"{'; each motion its own subject (synth seed + motion index)' if st.get('vary_subject') else ''}"
             f", tracked at {st['working_width'] or st['width']} px wide; {evals} evaluations per frame; tracker settings "
             f"{st['tracker_settings'] or 'default'}; device {out['device'].get('name', out['device'])}; {out['environment']['date']}"
             f"{'' if out.get('complete') else ' (PARTIAL)'}.", ""]
    subj = {m: motions[m].get("subject") for m in names if motions[m].get("subject")}
    if subj:
        lines += ["Subjects (outfit, prop): " + "; ".join(f"{m} {v['outfit']}, {v['prop']}" for m, v in subj.items()), ""]
    ev = out.get("everyday_mean", {})
    lines += ["| algorithm | particles x it. | " + " | ".join(names) + " | everyday mean |",
              "|" + "---|" * (3 + len(names))]
    for a in algos:
        ran = [motions[m]["runs"][a] for m in names if a in motions[m]["runs"]]
        n, k = (ran[0]["particles"], ran[0]["iterations"]) if ran else budget_config(a, st["budget"])
        cfg = str(n) if base(a) == "pf" else (f"{n} x {k} layers" if base(a) == "apf" else f"{n} x {k}")
        lev = max((motions[m]["runs"][a].get("limb_evaluations_per_frame", 0) for m in names
                   if a in motions[m]["runs"]), default=0)
        cfg += f" + {lev} limb ev." if lev else ""    # the refinement's evaluations besides the budget
        cells = [label(a), cfg]
        for m in names:
            r = motions[m]["runs"].get(a)
            cells.append("" if r is None else f"{r['mean_mm']:.1f} +- {r['mean_seed_std_mm']:.1f}")
        e = ev.get(a)
        cells.append("" if e is None else f"{e['mean_mm']:.1f} +- {e['mean_seed_std_mm']:.1f}")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Per motion and algorithm (means over seeds): per-frame error statistics [mm], share of frames "
              "over 100 mm, the worst joint.", "",
              "| motion | algorithm | mean | median | p95 | max | > 100 mm | worst joint [mm] |",
              "|---|---|---|---|---|---|---|---|"]
    for m in names:
        for a in algos:
            r = motions[m]["runs"].get(a)
            if r is None:
                continue
            j = int(np.argmax(r["per_joint_mm"]))
            lines.append(f"| {m} | {label(a)} | {r['mean_mm']:.1f} | {r['median_mm']:.1f} | {r['p95_mm']:.1f} | "
                         f"{r['max_mm']:.1f} | {_pct(r['over_100_frac'])} | {JOINT_NAMES[j]} "
                         f"{r['per_joint_mm'][j]:.1f} |")
    lines += ["", "Per-joint mean error [mm], mean over the motions above:", "",
              "| algorithm | " + " | ".join(JOINT_NAMES) + " |", "|" + "---|" * (1 + len(JOINT_NAMES))]
    for a in algos:
        pj = np.mean([motions[m]["runs"][a]["per_joint_mm"] for m in names if a in motions[m]["runs"]], axis=0)
        lines.append(f"| {label(a)} | " + " | ".join(f"{v:.0f}" for v in pj) + " |")
    att = [(m, motions[m]["attribution"]) for m in names if motions[m].get("attribution")]
    if att:
        a0 = att[0][1]
        lines += ["", f"Attribution (`clpfpso.attribution`, every {st['attribute_every']}th frame, all seeds): the "
                  f"ground truth fitted with the tracker's body (fit residual = joint RMS) and scored with the "
                  f"tracker's fitness; *far* = estimate more than {a0['far_mm']:g} mm off; *truth better* = "
                  f"f(truth) < f(estimate) among far samples (a search error; otherwise the fitness prefers the "
                  f"wrong pose: a model error; target >= 95 %); the truth against {a0['n_neighbours']} random "
                  f"poses {a0['distance_mm']:g} mm away (mean joint distance): does it beat all / more than "
                  f"half of them (is it a local optimum of the fitness)?", "",
                  "| motion | algorithm | fit residual [mm] | far samples | truth better (far) | target met | "
                  "truth better (all) | beats all neighbours | beats most | median f truth / est. / neighbours | "
                  "far error share search / model |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for m, rec in att:
            for algo, s in rec["summary"]["runs"].items():
                t = rec["summary"].get("truth_by_run", {}).get(algo, rec["summary"]["truth"])
                tm = "" if s["target_met"] is None else ("yes" if s["target_met"] else "no")
                lines.append(
                    f"| {m} | {label(algo)} | {_f(t['fit_rms_mm_mean'])} (max {_f(t['fit_rms_mm_max'])}) | "
                    f"{s['far']} / {s['samples']} | {_pct(s['truth_better_far'])} | {tm} | "
                    f"{_pct(s['truth_better_all'])} | {_pct(t['beats_all_neighbours'])} | "
                    f"{_pct(t['beats_most_neighbours'])} | {_f(t['f_truth_median'], '.3f')} / "
                    f"{_f(s['f_est_median'], '.3f')} / {_f(t['f_neighbours_median'], '.3f')} | "
                    f"{_pct(s['search_error_share'])} / {_pct(s['model_error_share'])} |")
        cross = [(m, rec["summary"]["scored_by"]) for m, rec in att if rec["summary"].get("scored_by")]
        if cross:
            outlines = list(cross[0][1])
            lines += ["", "The same estimates scored with each outline of the edge term (`contours`): truth better "
                      "(far) per run and outline; truth beats all neighbours per outline.", "",
                      "| motion | algorithm | " + " | ".join(f"truth better (far), {c}" for c in outlines) + " |",
                      "|---|---|" + "---|" * len(outlines)]
            for m, sb in cross:
                for algo in sb[outlines[0]]["runs"]:
                    lines.append(f"| {m} | {label(algo)} | " + " | ".join(
                        _pct(sb[c]["runs"][algo]["truth_better_far"]) for c in outlines) + " |")
                lines.append(f"| {m} | (truth beats all neighbours) | " + " | ".join(
                    _pct(sb[c]["truth"]["beats_all_neighbours"]) for c in outlines) + " |")
    sw = out.get("sweep")
    if sw and sw.get("rows"):
        lines += ["", f"Budget sweep: error = mean over {', '.join(sw['motions'])} and {st['seeds']} seeds; device "
                  f"time per frame = OpenCL profiling (frame start to estimate read-back), median over the runs "
                  f"of each run's median over its frames from the third on; host = wall time of tracker.step() "
                  f"(observation upload included).", "",
                  "| algorithm | particles x it. | evaluations/frame | device [ms] | host [ms] | error [mm] |",
                  "|---|---|---|---|---|---|"]
        for r in sw["rows"]:
            lines.append(f"| {label(r['algorithm'])} | {r['particles']} x {r['iterations']} | "
                         f"{r['evaluations_per_frame']}{_limb(r)} | {_f(r.get('device_ms'), '.2f')} | "
                         f"{_f(r.get('host_ms'), '.2f')} | {_f(r.get('error_mm'))} |")
        lines += ["", "| device time per frame | best error [mm] | by |", "|---|---|---|"]
        for lim, b in sw.get("best_within_ms", {}).items():
            by = "(no configuration this fast)" if not b else f"{label(b['algorithm'])} {b['particles']} x {b['iterations']}"
            lines.append(f"| <= {lim} ms | {_f(b and b['error_mm'])} | {by} |")
    return "\n".join(lines)


def plots(out: dict, stem: str) -> None:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib missing: no plot")
        return
    names = [m for m in out["motions"] if out["motions"][m].get("runs")]
    if names:
        cols = min(3, len(names))
        rows = -(-len(names) // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.4 * rows), squeeze=False)
        for ax in axes.flat[len(names):]:
            ax.set_visible(False)
        for ax, m in zip(axes.flat, names):
            for a, r in out["motions"][m]["runs"].items():
                ax.plot(r["per_frame_mm"], label=f"{label(a)} {r['particles']}x{r['iterations']}")
            ax.set_title(f"{m}: error per frame (mean of {out['settings']['seeds']} seeds)", fontsize=9)
            ax.set_xlabel("frame")
            ax.set_ylabel("mm")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(RESULTS / f"{stem}.png", dpi=100)
        plt.close(fig)
    sw = out.get("sweep")
    if sw and sw.get("rows"):
        fig, ax = plt.subplots(figsize=(6, 4))
        for a in sorted({r["algorithm"] for r in sw["rows"]}):
            rs = [r for r in sw["rows"] if r["algorithm"] == a and r.get("device_ms") is not None]
            ax.plot([r["device_ms"] for r in rs], [r["error_mm"] for r in rs], "o-", label=label(a))
            for r in rs:
                ax.annotate(f"{r['particles']}x{r['iterations']}", (r["device_ms"], r["error_mm"]), fontsize=7)
        for lim in TIME_LIMITS_MS:
            ax.axvline(lim, color="grey", lw=0.5, ls="--")
        ax.set_xscale("log")
        ax.set_xlabel("device ms per frame")
        ax.set_ylabel("mean error [mm]")
        ax.grid(True, alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(RESULTS / f"{stem}-sweep.png", dpi=100)
        plt.close(fig)


# ----- main ----------------------------------------------------------------------------------------------------
def main(argv=None) -> int:
    import clpfpso
    from clpfpso.attribution import attribute
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None, help="device spec (clpfpso.open_device); a comma list spreads cameras")
    ap.add_argument("--motions", default=None, help=f"comma list (default: {','.join(EVERYDAY)})")
    ap.add_argument("--acrobatics", action="store_true", help=f"add {', '.join(ACROBATICS)}")
    ap.add_argument("--algorithms", default=",".join(ALGORITHMS),
                    help="comma list; ALGO~TAG is a variant of ALGO with its own --set ALGO~TAG.key=value scope")
    ap.add_argument("--frames", type=int, default=None, help="frames per sequence (100; quick 20)")
    ap.add_argument("--seeds", type=int, default=None, help="tracker seeds 0..N-1 (5; quick 1)")
    ap.add_argument("--width", type=int, default=None, help="render width (960; quick 160); height = 9/16")
    ap.add_argument("--fps", type=float, default=25.0)
    ap.add_argument("--synth-seed", type=int, default=0)
    ap.add_argument("--vary-subject", action="store_true",
                    help="render motion i with synth seed + i: its own body, outfit, prop and rig (by default "
                         "every motion shows the same subject, the one synth seed draws)")
    ap.add_argument("--mismatch", dest="mismatch", action="store_true", default=True,
                    help="render a person unlike the body model (default)")
    ap.add_argument("--no-mismatch", dest="mismatch", action="store_false")
    ap.add_argument("--synth", action="append", default=[], metavar="KEY=VALUE",
                    help="extra make_sequence keyword (JSON value), e.g. --synth clothing=0.5")
    ap.add_argument("--budget", type=int, default=3000, help="evaluations per frame (3000)")
    ap.add_argument("--set", action="append", default=[], metavar="[ALGO.]KEY=VALUE",
                    help="tracker keyword for every algorithm, or for ALGO only")
    ap.add_argument("--working-width", type=int, default=480)
    ap.add_argument("--observer", action="append", default=[], metavar="KEY=VALUE",
                    help="clpfpso.observe.Observer setting for every motion (e.g. close_px=3)")
    ap.add_argument("--attribute", default="pfpso", help="pfpso (default), all, none, or a comma list")
    ap.add_argument("--attribute-every", type=int, default=5)
    ap.add_argument("--neighbours", type=int, default=16)
    ap.add_argument("--distance-mm", type=float, default=50.0)
    ap.add_argument("--far-mm", type=float, default=50.0)
    ap.add_argument("--sweep", action="store_true", help="budget sweep of PF-PSO and PSO with device time")
    ap.add_argument("--sweep-algorithms", default="pfpso,pso")
    ap.add_argument("--sweep-budgets", default=None, help="e.g. 300x10,500x20,1000x30,2500x40")
    ap.add_argument("--via-track", action="store_true",
                    help="every run through clpfpso.track (re-observes every frame per run: slow)")
    ap.add_argument("--no-check", action="store_true", help="skip the one clpfpso.track equivalence check")
    ap.add_argument("--resume", action="store_true",
                    help="keep the motions and sweep rows the saved results (same settings) already have")
    ap.add_argument("--jobs", type=int, default=None, help="sequences rendered at once (default: cores / 2)")
    ap.add_argument("--quick", action="store_true", help="smoke run: 2 motions, 1 seed, 20 frames, 160 px")
    ap.add_argument("--tag", default="", help="extra part of the result file names")
    args = ap.parse_args(argv)

    q = args.quick
    frames = args.frames or (20 if q else 100)
    seeds = args.seeds or (1 if q else 5)
    width = args.width or (160 if q else 960)
    height = width * 9 // 16
    ww = min(args.working_width, width) if args.working_width else None
    if args.motions:
        motions = [m.strip() for m in args.motions.split(",") if m.strip()]
    else:
        motions = ["walk", "turn"] if q else list(EVERYDAY)
    if args.acrobatics:
        motions += [m for m in ACROBATICS if m not in motions]
    algorithms = [a.strip().lower().replace("-", "") for a in args.algorithms.split(",") if a.strip()]
    for a in algorithms:
        budget_config(a, args.budget)  # validates the name
    attr = args.attribute.strip().lower()
    attr_algos = (list(algorithms) if attr == "all" else [] if attr == "none"
                  else [a for a in (x.strip().replace("-", "") for x in attr.split(",")) if a in algorithms])
    sets = parse_sets(args.set, algorithms)
    synth_extra = key_values(args.synth, "--synth")
    observer_kw = key_values(args.observer, "--observer")
    synth_kw = {"fps": args.fps, **({"mismatch": True} if args.mismatch else {}), **synth_extra}
    check_synth_options(synth_kw)
    if args.sweep_budgets:
        try:
            sweep_budgets = [tuple(int(v) for v in b.lower().split("x")) for b in args.sweep_budgets.split(",")]
        except ValueError:
            raise SystemExit(f"--sweep-budgets {args.sweep_budgets!r}: expected e.g. 300x10,500x20") from None
    else:
        sweep_budgets = list(QUICK_SWEEP_BUDGETS if q else SWEEP_BUDGETS)

    dev = clpfpso.open_devices(args.device) if args.device and "," in args.device else clpfpso.open_device(args.device)
    dev0 = dev[0] if isinstance(dev, clpfpso.DeviceSet) else dev
    stem = "-".join(["accuracy"] + (["quick"] if q else []) + ([] if args.mismatch else ["nomismatch"])
                    + ([args.tag] if args.tag else []) + [device_slug(dev0)])
    settings = {"motions": motions, "algorithms": algorithms, "frames": frames, "seeds": seeds,
                "width": width, "height": height, "fps": args.fps, "synth_seed": args.synth_seed,
                "vary_subject": bool(args.vary_subject),
                "mismatch": args.mismatch, "synth_extra": synth_extra, "synth_code": synth_code_hash(),
                "budget": args.budget, "working_width": ww, "observer": observer_kw,
                "tracker_settings": {a: s for a, s in sets.items() if s and a in algorithms},
                "attribute": attr_algos, "attribute_every": args.attribute_every, "neighbours": args.neighbours,
                "distance_mm": args.distance_mm, "far_mm": args.far_mm, "quick": q,
                "runs": "clpfpso.track" if args.via_track else "direct (checked against clpfpso.track)",
                "sweep": [list(b) for b in sweep_budgets] if args.sweep else None}
    out = {"device": dev0.describe(), "environment": environment(), "complete": False, "settings": settings,
           "motions": {}}
    prev = None
    if args.resume and (RESULTS / f"{stem}.json").exists():
        prev = json.loads((RESULTS / f"{stem}.json").read_text())
        if json.loads(json.dumps(prev.get("settings"))) != json.loads(json.dumps(settings)):
            print("--resume: the saved results have other settings; starting afresh")
            prev = None

    def save(final=False):
        out["everyday_mean"] = everyday_means(out["motions"], algorithms)
        out["complete"] = final
        save_json(f"{stem}.json", out)
        (RESULTS / f"{stem}.md").write_text(markdown(out) + "\n")

    # 1. sequences (rendering is host work and single-threaded: several at once with --jobs)
    t0 = time.perf_counter()
    jobs = max(1, min(args.jobs or max(1, (os.cpu_count() or 2) // 2), len(motions)))
    synth_seeds = [args.synth_seed + (subject_index(m, motions) if args.vary_subject else 0) for m in motions]
    if jobs > 1:
        with ProcessPoolExecutor(jobs) as pool:
            dirs = list(pool.map(build_sequence, motions, [frames] * len(motions), [width] * len(motions),
                                 [height] * len(motions), synth_seeds, [synth_kw] * len(motions)))
    else:
        dirs = [build_sequence(m, frames, width, height, s, synth_kw) for m, s in zip(motions, synth_seeds)]
    print(f"{len(motions)} sequences ready in {time.perf_counter() - t0:.1f} s ({jobs} job(s))")

    cache: dict = {}   # (motion, algo, n, k, seed) -> run stats, reused by the sweep
    loaded: dict = {}
    checked = args.via_track or args.no_check
    for m, d in zip(motions, dirs):
        done = prev and prev["motions"].get(m)
        if done and all(a in done.get("runs", {}) for a in algorithms) and (not attr_algos or done.get("attribution")):
            out["motions"][m] = done
            for a, row in done["runs"].items():
                for st in row["per_seed"]:
                    cache[(m, a, row["particles"], row["iterations"], st["seed"])] = st
            print(f"{m}: resumed from the saved results")
            continue
        t0 = time.perf_counter()
        mo = loaded[m] = Motion(m, d, ww, observer_kw)
        print(f"{m}: {mo.seq.n_frames} frames observed in {time.perf_counter() - t0:.1f} s ({d.name})")
        entry = {"sequence": d.name, "subject": subject_of(d), "runs": {}}
        out["motions"][m] = entry
        states = {}
        for a in algorithms:
            n, k = budget_config(a, args.budget)
            if base(a) in ("pso", "pfpso"):   # --set ALGO.iterations=K splits the budget otherwise: name what ran
                k = int(sets[a].get("iterations", k))
            t0 = time.perf_counter()
            per_seed = []
            for s in range(seeds):
                if args.via_track:
                    res = track_via_track(mo, a, n, k, s, dev, ww, sets[a])
                else:
                    res = track_direct(mo, a, n, k, s, dev, sets[a])
                    if not checked:
                        check_equivalence(mo, a, n, k, dev, ww, sets[a], res)
                        checked = True
                        print(f"  checked: clpfpso.track gives the same states ({m}, {label(a)}, seed 0)")
                st = {"seed": s, **run_stats(res, mo.gt)}
                per_seed.append(st)
                cache[(m, a, n, k, s)] = st
                if a in attr_algos:
                    states.setdefault(a, []).append((np.asarray(res.states), np.asarray(res.fitness)))
                print(f"  {label(a):6s} {n:5d} x {k:2d} seed {s}: mean {st['mean_mm']:6.1f} mm, "
                      f"p95 {st['p95_mm']:6.1f}, >100 mm {100 * st['over_100_frac']:4.0f} %")
            entry["runs"][a] = aggregate(a, n, k, per_seed, time.perf_counter() - t0)
            save()  # partial, in case of a stop
        if states:
            t0 = time.perf_counter()
            att_frames = list(range(0, mo.seq.n_frames, max(1, args.attribute_every)))
            setups = {id(mo.setup(dev, sets[a])[0]) for a in states}
            if len(setups) > 1:
                raise SystemExit(f"--attribute {','.join(states)}: these algorithms track with different bodies "
                                 f"(--set shape/w1/w2/balance differ); attribute them in separate runs")
            body, init, body_shape, t = mo.setup(dev, sets[next(iter(states))])
            entry["body"] = {"dims": body.dims, "shape": body_shape}
            if len({sets[a].get("w3") for a in states}) > 1:
                raise SystemExit(f"--attribute {','.join(states)}: these algorithms' colour terms differ (--set "
                                 f"w3); attribute them in separate runs")
            colour_model = None
            from clpfpso.trackers.base import COLOUR_WEIGHT
            w3 = t.get("w3", COLOUR_WEIGHT)  # the tracker's own (the default unless --set)
            if w3:  # the tracker's colour model: its initial state at frame 0 (TrackerBase.step)
                from clpfpso.appearance import learn
                x0 = np.clip(body.fit_state(init), body.lower, body.upper)
                colour_model = learn(body, mo.observer.cameras, x0, mo.obs[0], mo.observer.working_size)
            # the same body, but the fitness's outline may differ (--set ALGO.contours=internal): each algorithm
            # is attributed with its own fitness (the truth's summary then per algorithm), and with several
            # outlines every run's estimates are also scored with every outline ("scored_by": does the truth
            # rank better under one outline than under another, for the same estimates?)
            groups: dict = {}
            for a in states:
                groups.setdefault(sets[a].get("contours"), []).append(a)
            rec, scored_by = None, {}
            for contours, algos in groups.items():
                scored = algos if len(groups) == 1 else list(states)
                r = attribute(mo.seq, body, mo.observer, {a: [x for x, _ in states[a]] for a in scored},
                              att_frames, device=dev, seed=args.synth_seed, n_neighbours=args.neighbours,
                              distance_mm=args.distance_mm, far_mm=args.far_mm, observations=mo.obs,
                              w1=t.get("w1"), w2=t.get("w2"), balance=t.get("balance"), contours=contours,
                              w3=w3 or None, colour_model=colour_model)
                if len(groups) == 1:
                    rec = r
                    break
                scored_by[contours or "outer"] = r["summary"]
                own = {"runs": {a: r["runs"][a] for a in algos}, "truth_by_run": {a: r["truth"] for a in algos}}
                own_s = {"runs": {a: r["summary"]["runs"][a] for a in algos},
                         "truth_by_run": {a: r["summary"]["truth"] for a in algos}}
                if rec is None:
                    rec = {**r, **own, "summary": {**r["summary"], **own_s}}
                else:
                    for key in own:
                        rec[key].update(own[key])
                        rec["summary"][key].update(own_s[key])
            if scored_by:
                rec["summary"]["scored_by"] = scored_by
            # sanity: PSO and PF-PSO report the fitness of their estimate (g_best); our evaluator must agree
            check = {}
            for a, v in states.items():
                if base(a) in ("pso", "pfpso"):
                    diffs = [abs(r["f_est"][j] - float(f[i])) for (_, f), r in zip(v, rec["runs"][a])
                             for j, i in enumerate(rec["frames"])]
                    check[a] = float(max(diffs)) if diffs else None
            rec["evaluator_check_max_abs_diff"] = check
            entry["attribution"] = rec
            print(f"  attribution ({time.perf_counter() - t0:.1f} s):")
            for a, s in rec["summary"]["runs"].items():
                t = rec["summary"].get("truth_by_run", {}).get(a, rec["summary"]["truth"])
                print(f"    {label(a)}: fit residual {_f(t['fit_rms_mm_mean'])} mm; far {s['far']}/{s['samples']}; "
                      f"truth better (far) {_pct(s['truth_better_far'])}; truth beats all neighbours "
                      f"{_pct(t['beats_all_neighbours'])}, most {_pct(t['beats_most_neighbours'])}; "
                      f"evaluator check {check.get(a)}")
            save()
        plots(out, stem)
        if not args.sweep:
            loaded.pop(m, None)  # observations are large; the sweep needs them again

    if args.sweep:
        sweep_algos = [a.strip().replace("-", "") for a in args.sweep_algorithms.split(",") if a.strip()]
        ev_names = [m for m in motions if m in EVERYDAY] or motions
        sw = {"motions": ev_names, "rows": []}
        out["sweep"] = sw
        done_rows = {(r["algorithm"], r["particles"], r["iterations"]): r
                     for r in ((prev or {}).get("sweep") or {}).get("rows", [])}
        for a in sweep_algos:
            for (n, k) in sweep_budgets:
                t0 = time.perf_counter()
                row = done_rows.get((a, n, k))
                if row is None:
                    per_motion, dms, hms, lev = {}, [], [], 0
                    for m in ev_names:
                        errs = []
                        for s in range(seeds):
                            st = cache.get((m, a, n, k, s))
                            if st is None or "device_ms_per_frame" not in st:
                                if m not in loaded:
                                    loaded[m] = Motion(m, dirs[motions.index(m)], ww, observer_kw)
                                mo = loaded[m]
                                st = cache[(m, a, n, k, s)] = {"seed": s, **run_stats(
                                    track_direct(mo, a, n, k, s, dev, sets.get(a, {})), mo.gt)}
                            errs.append(st["mean_mm"])
                            lev = max(lev, int(st.get("limb_evaluations_per_frame", 0)))
                            dms.append(st["device_ms_per_frame"])
                            hms.append(st["host_ms_per_frame"])
                        per_motion[m] = float(np.mean(errs))
                    row = {"algorithm": a, "particles": n, "iterations": k, "evaluations_per_frame": n * k,
                           "limb_evaluations_per_frame": lev, "device_ms": float(np.median(dms)), "host_ms": float(np.median(hms)),
                           "error_mm": float(np.mean(list(per_motion.values()))), "per_motion_mm": per_motion,
                           "seconds": time.perf_counter() - t0}
                sw["rows"].append(row)
                print(f"  sweep {label(a):6s} {n:5d} x {k:2d}: device {row['device_ms']:.2f} ms, host "
                      f"{row['host_ms']:.2f} ms, error {row['error_mm']:.1f} mm")
                best = {}
                for lim in TIME_LIMITS_MS:
                    ok = [r for r in sw["rows"] if r["device_ms"] <= lim]
                    b = min(ok, key=lambda r: r["error_mm"]) if ok else None
                    best[f"{lim:g}"] = None if b is None else {x: b[x] for x in ("algorithm", "particles",
                                                                               "iterations", "device_ms", "error_mm")}
                sw["best_within_ms"] = best
                save()
    save(final=True)
    plots(out, stem)
    print((RESULTS / f"{stem}.md").read_text())
    return 0


if __name__ == "__main__":
    from clpfpso.errors import InputError
    try:
        raise SystemExit(main())
    except InputError as e:  # a bad --set / --synth value or sequence: the message names the field
        raise SystemExit(f"accuracy.py: {e}") from None

"""Timing of the trackers as in the paper's Table 1: time per frame of PF, PSO and PF-PSO at equal budgets.

Used by ``bench/table1.py`` (the full table, results committed under bench/results/) and by
``clpfpso bench`` (a short version on this machine's devices).

What is timed (as in the paper: "tracking only", the observation maps already on the device): for each frame
the observation is uploaded first (untimed), the queue drained, then ``tracker.track_frame()`` runs: every
kernel of the frame enqueued without host synchronisation, and the one read-back of the estimate. Two times
per frame: the host wall time of ``track_frame()``, and the device time from OpenCL profiling events (from a
marker enqueued before the frame's first kernel to the end of the read-back). The first ``warmup`` frames
are dropped (program builds, first-touch allocations); the figure is the median over the remaining frames.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

# The paper's Table 1 (ms per frame, 4 cameras at 480x270): GTX 590 (4 GPUs) and Xeon X5690 (4 cores), Seq. 1.
PAPER_TABLE1 = {
    ("pf", 1000, 1): (14.5, 143.1), ("pf", 2000, 1): (26.7, 264.6), ("pf", 3000, 1): (40.0, 387.1),
    ("pf", 4000, 1): (52.2, 515.8),
    ("pso", 100, 10): (30.7, 138.7), ("pso", 200, 10): (41.5, 253.3), ("pso", 300, 10): (58.5, 368.0),
    ("pso", 400, 10): (70.8, 484.0),
    ("pfpso", 100, 10): (33.3, 139.3), ("pfpso", 200, 10): (45.8, 255.5), ("pfpso", 300, 10): (57.7, 371.3),
    ("pfpso", 400, 10): (67.8, 487.1),
}
FULL_CONFIGS = [(a, n, k) for (a, n, k) in PAPER_TABLE1]
SHORT_CONFIGS = [("pf", 1000, 1), ("pso", 100, 10), ("pfpso", 100, 10), ("pfpso", 300, 10)]


@dataclass
class Timing:
    algorithm: str
    particles: int
    iterations: int
    host_ms: float        # median host wall time per frame
    device_ms: float      # median device time per frame (profiling events)
    frames: int           # frames timed
    error_mm: float       # mean 15-joint error over the timed frames (sanity: the tracker really tracked)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def time_config(dev, body, cameras, observations, ground_truth, init_joints, algorithm: str, particles: int,
                iterations: int, warmup: int = 2, seed: int = 0, **tuning) -> Timing:
    """Time one tracker configuration on ``dev`` over ``observations`` (a list, one per frame)."""
    from .output import joint_error
    from .trackers import Tracker
    W, H = cameras[0].width, cameras[0].height
    # the paper's two-cue fitness unless w3 is given, and no limb proposals (a host stage): Table 1 is the
    # paper's speed (the colour term's and the proposals' costs are measured in README, Accuracy)
    tuning = {"w3": 0.0, "limb_propose": 0, **tuning}
    tr = Tracker(body, cameras, algorithm=algorithm, particles=particles, iterations=iterations, seed=seed,
                 device=dev, size=(W, H), **tuning)
    tr.initialize(joints=init_joints)
    host, devt, errs = [], [], []
    q = tr.dev.queue
    for i, obs in enumerate(observations):
        tr.fitness.set_observation(obs)
        q.finish()
        t0 = time.perf_counter()
        est = tr.track_frame()
        t1 = time.perf_counter()
        if i >= warmup:
            host.append(t1 - t0)
            devt.append(tr.device_seconds_of_last_frame())
            if ground_truth is not None:
                errs.append(joint_error(est.joints, ground_truth[i]))
    return Timing(algorithm, particles, iterations, 1e3 * float(np.median(host)), 1e3 * float(np.median(devt)),
                  len(host), float(np.nanmean(errs)) if errs else float("nan"))


def run_table(devices, seq_dir, configs=FULL_CONFIGS, frames: int | None = None, warmup: int = 2,
              working_width: int = 480, progress=print, limb_refine: int = 0, limb_on_device: bool = True) -> dict:
    """Time every configuration on every device, on the same observations. Returns a JSON-ready dict.
    ``limb_refine``: the swarms' limb refinement (clpfpso.trackers.refine); 0, the default, times the paper's
    algorithms (the trackers' own default refines); ``limb_on_device=False``: its host driver instead."""
    import clpfpso
    from .device import open_device
    from .trackers.run import make_observer, observe_frame
    seq = clpfpso.load_sequence(seq_dir)
    n = seq.n_frames if frames is None else min(frames, seq.n_frames)
    observer = make_observer(seq, working_width)
    t0 = time.perf_counter()
    obs = [observe_frame(seq, observer, i) for i in range(n)]
    prep = time.perf_counter() - t0
    gt = seq.ground_truth
    init = seq.init_joints if seq.init_joints is not None else gt[0]
    body = seq.body if seq.body is not None else clpfpso.BodyModel.from_joints(init)
    out = {"sequence": str(seq_dir), "frames": n, "warmup": warmup, "working_size": list(observer.working_size),
           "limb_refine": int(limb_refine), "limb_on_device": bool(limb_on_device),
           "cameras": len(observer.cameras), "host_observation_seconds_per_frame": prep / n, "devices": []}
    for spec in devices:
        dev = open_device(spec)
        rows = []
        for (a, p, k) in configs:
            kw = ({"limb_refine": int(limb_refine), "limb_on_device": bool(limb_on_device)}
                  if a in ("pso", "pfpso") else {})
            t = time_config(dev, body, observer.cameras, obs, gt, init, a, p, k, warmup=warmup, **kw)
            rows.append(t.as_dict())
            if progress:
                progress(f"  {dev.name[:40]:40s} {a:6s} {p:5d} x {k:2d}: host {t.host_ms:8.2f} ms  "
                         f"device {t.device_ms:8.2f} ms  error {t.error_mm:6.1f} mm")
        out["devices"].append({"device": dev.describe(), "rows": rows})
    return out


def markdown_table(result: dict, reference_cpu: int | None = None) -> str:
    """The paper's Table 1 layout: per configuration our ms per frame per device, speedups over the reference
    (a CPU device of the run), and the paper's GTX 590 / Xeon figures."""
    devs = result["devices"]
    if reference_cpu is None:
        cpus = [i for i, d in enumerate(devs) if d["device"]["type"] == "cpu"]
        reference_cpu = cpus[0] if cpus else None
    head = ["algorithm", "#particles", "it."]
    for d in devs:
        head.append(f"{d['device']['name'][:28]} [ms]")
    if reference_cpu is not None:
        for i, d in enumerate(devs):
            if i != reference_cpu:
                head.append(f"speedup {d['device']['name'][:16]}")
    head += ["paper GTX590 [ms]", "paper Xeon CPU [ms]", "paper speedup"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r, row in enumerate(devs[0]["rows"]):
        key = (row["algorithm"], row["particles"], row["iterations"])
        cells = [row["algorithm"].upper().replace("PFPSO", "PF-PSO"), str(row["particles"]),
                 str(row["iterations"]) if row["algorithm"] != "pf" else ""]
        for d in devs:
            cells.append(f"{d['rows'][r]['device_ms']:.2f}")
        if reference_cpu is not None:
            ref = devs[reference_cpu]["rows"][r]["device_ms"]
            for i, d in enumerate(devs):
                if i != reference_cpu:
                    cells.append(f"{ref / d['rows'][r]['device_ms']:.1f}")
        p = PAPER_TABLE1.get(key)
        cells += [f"{p[0]:.1f}", f"{p[1]:.1f}", f"{p[1] / p[0]:.1f}"] if p else ["", "", ""]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


# ---- Table 2: accuracy --------------------------------------------------------------------------------------
# The paper's Table 2, Seq. 1 / Seq. 2: (mean error mm, std mm); 39 markers of a real Vicon-captured subject.
PAPER_TABLE2 = {
    ("pf", 1000, 1): ((98.9, 60.5), (105.3, 69.9)), ("pf", 2000, 1): ((74.1, 46.1), (92.9, 61.6)),
    ("pf", 3000, 1): ((72.3, 41.5), (75.3, 49.0)), ("pf", 4000, 1): ((65.7, 35.7), (66.8, 40.5)),
    ("pso", 100, 10): ((51.1, 37.2), (63.0, 40.3)), ("pso", 200, 10): ((59.1, 49.6), (65.0, 48.2)),
    ("pso", 300, 10): ((59.8, 50.0), (62.7, 45.4)), ("pso", 400, 10): ((55.2, 44.1), (50.9, 27.5)),
    ("pfpso", 100, 10): ((58.8, 52.5), (71.5, 54.9)), ("pfpso", 200, 10): ((49.4, 34.8), (58.2, 39.0)),
    ("pfpso", 300, 10): ((48.6, 29.3), (58.7, 40.8)), ("pfpso", 400, 10): ((49.9, 36.0), (53.9, 35.5)),
}
# APF at the same budgets (particles x 5 layers = the PF row's evaluations)
TABLE2_CONFIGS = FULL_CONFIGS + [("apf", n, 5) for n in (200, 400, 600, 800)]


def track_errors(dev, body, cameras, observations, ground_truth, init_joints, algorithm: str, particles: int,
                 iterations: int, seed: int, **tuning) -> np.ndarray:
    """Per-frame 15-joint error (mm) of one tracking run over precomputed observations."""
    from .output import joint_error
    from .trackers import Tracker
    kw = dict(tuning)
    if algorithm == "apf":
        kw["layers"] = iterations
    tr = Tracker(body, cameras, algorithm=algorithm, particles=particles, iterations=iterations, seed=seed,
                 device=dev, size=(cameras[0].width, cameras[0].height), **kw)
    tr.initialize(joints=init_joints)
    errs = []
    for i, obs in enumerate(observations):
        est = tr.step(obs)
        errs.append(joint_error(est.joints, ground_truth[i]))
    return np.asarray(errs)

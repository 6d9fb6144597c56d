"""Benchmark of the device fitness: camera-evaluations per second (one particle scored in one camera).

Scene: ``--cameras`` cameras on a circle of radius 4.5 m around a standing subject, looking at its pelvis, at
``--size`` (default 480x270, focal 0.75 W: the subject is ~45 % of the image height).  The observation is
realistic rather than random: the silhouette is the model rendered in a reference pose (walking-like limbs),
turned into an observation by clpfpso.observe (clean-up, contour edges, normalised edge distance), and the
scored particles are the reference pose perturbed by Gaussian noise (``--sigma`` times the body's per-frame
motion spread), as a tracker sees them.

Timing: ``FitnessEvaluator.enqueue`` (projection + raster + combine, no host round trip), OpenCL profiling
events from the start of the first kernel to the end of the last, after ``--warmup`` runs; the median of
``--repeats`` runs is reported.  One JSON per device: ``bench/results/fitness-<device-slug>.json``.

    python bench/fitness.py --device pocl [--device gpu ...] [--particles 4096] [--size 480x270]
"""
from __future__ import annotations

import argparse
import json
import platform
import re
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import common  # noqa: F401  (sys.path for a checkout: the checkout's kernels, not an installed copy's)

import clpfpso
from clpfpso.body import BodyModel
from clpfpso.camera import Camera
from clpfpso.fitness import FitnessEvaluator

RESULTS = Path(__file__).resolve().parent / "results"


class _Obs:
    def __init__(self, silhouettes, edge_dist):
        self.silhouettes, self.edge_dist = silhouettes, edge_dist


def slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")[:60]


def scene(width: int, height: int, ncam: int):
    body = BodyModel()
    ref = body.neutral_state((0.0, 0.0), heading=0.4)
    names = body.dof_names
    pose = {"lshoulder_flexion": 0.5, "rshoulder_flexion": -0.4, "lelbow_flexion": 0.6, "relbow_flexion": 0.3,
            "lhip_flexion": -0.3, "rhip_flexion": 0.35, "lknee_flexion": 0.5, "rknee_flexion": 0.1,
            "lshoulder_abduction": 0.2, "rshoulder_abduction": 0.25}
    for k, v in pose.items():
        ref[names.index(k)] = v
    target = (0.0, 0.0, 900.0)
    cams = []
    for i in range(ncam):
        a = 2.0 * np.pi * i / ncam + 0.3
        cams.append(Camera.look_at(f"c{i}", width, height, eye=(4500 * np.cos(a), 4500 * np.sin(a), 1600.0),
                                   target=target, focal_px=0.75 * width))
    return body, cams, ref


def observe(cams, sil: np.ndarray):
    """The package's observation of the rendered silhouettes (clean-up, contour edges, edge distance map)."""
    from clpfpso.observe import Observer
    W = cams[0].width
    return Observer(cams, working_width=W).observe_masks(list(sil))


def bench_device(spec: str, args) -> dict:
    dev = clpfpso.open_device(spec)
    W, H = args.size
    body, cams, ref = scene(W, H, args.cameras)
    opt = {"auto": None, "0": False, "1": True}
    ev = FitnessEvaluator(dev, body, cams, (W, H), max_particles=args.particles, work_group_size=args.wg,
                          vector_spans=opt[args.vector_spans], project_per_camera=opt[args.project_per_camera])
    ev.set_observation(_Obs(np.zeros((len(cams), H, W), np.uint8), np.zeros((len(cams), H, W), np.float32)))
    sil = ev.render(ref[None])[0]
    ev.set_observation(observe(cams, sil))
    rng = np.random.default_rng(args.seed)
    sigma = args.sigma * body.motion_sigma(25.0)
    states = body.clip(ref + rng.normal(size=(args.particles, ref.size)) * sigma).astype(np.float32)
    d_states = dev.to_device(states, read_only=True)
    d_out = dev.empty(args.particles * 4)
    n = args.particles

    def run_once():
        ev.enqueue(d_states, n, d_out)
        dev.finish()
        e1, e2, e3 = ev.last_events
        return (e3.profile.end - e1.profile.start) * 1e-9, [(e.profile.end - e.profile.start) * 1e-9
                                                            for e in (e1, e2, e3)]

    for _ in range(args.warmup):
        run_once()
    times, stages = [], []
    t_wall = time.perf_counter()
    for _ in range(args.repeats):
        t, s = run_once()
        times.append(t)
        stages.append(s)
    t_wall = (time.perf_counter() - t_wall) / args.repeats
    med = statistics.median(times)
    per_stage = [statistics.median(s[i] for s in stages) for i in range(3)]
    fit = dev.from_device(d_out, n, np.float32)
    rec = ev.records(states[: min(n, 256)])
    bbox_w = (rec[:, :, 2] - rec[:, :, 1] + 1).clip(0)
    result = {
        "benchmark": "fitness", "device": dev.describe(), "host": platform.node(),
        "python": sys.version.split()[0], "clpfpso": clpfpso.__version__,
        "size": [W, H], "cameras": len(cams), "particles": n, "work_group_size": ev.work_group_size,
        "vector_spans": ev.vector_spans, "project_per_camera": ev.project_per_camera,
        "repeats": args.repeats, "warmup": args.warmup, "sigma_scale": args.sigma,
        "median_s": med, "times_s": times, "median_stage_s": dict(zip(("project", "raster", "combine"), per_stage)),
        "wall_per_run_s": t_wall,
        "camera_evaluations_per_s": n * len(cams) / med,
        "particle_evaluations_per_s": n / med,
        "mean_bbox_columns": float(bbox_w.mean()),
        "mean_silhouette_area": float(ev.silhouette_area.mean()),
        "fitness_min_median": [float(fit.min()), float(np.median(fit))],
    }
    return result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", action="append", help="device spec (repeatable); default: clpfpso's default")
    p.add_argument("--size", default="480x270", help="working image size WxH")
    p.add_argument("--cameras", type=int, default=4)
    p.add_argument("--particles", type=int, default=4096)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--sigma", type=float, default=3.0, help="perturbation, in per-frame motion sigmas")
    p.add_argument("--wg", type=int, default=None, help="force the raster work-group size")
    p.add_argument("--vector-spans", choices=("auto", "0", "1"), default="auto")
    p.add_argument("--project-per-camera", choices=("auto", "0", "1"), default="auto")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--out", type=Path, default=RESULTS)
    args = p.parse_args(argv)
    m = re.fullmatch(r"(\d+)x(\d+)", args.size)
    if not m:
        p.error("--size must be WxH")
    args.size = (int(m.group(1)), int(m.group(2)))
    args.out.mkdir(parents=True, exist_ok=True)
    for spec in args.device or [None]:
        r = bench_device(spec, args)
        name = r["device"]["name"]
        path = args.out / f"fitness-{slug(name)}.json"
        path.write_text(json.dumps(r, indent=2) + "\n")
        print(f"{name}: {r['camera_evaluations_per_s'] / 1e6:.3f} M camera-evaluations/s "
              f"({r['particles']} particles x {r['cameras']} cameras at {r['size'][0]}x{r['size'][1]}, "
              f"WG {r['work_group_size']}, vec {int(r['vector_spans'])}, ppc {int(r['project_per_camera'])}, median {r['median_s'] * 1e3:.2f} ms; stages "
              + ", ".join(f"{k} {v * 1e3:.2f} ms" for k, v in r["median_stage_s"].items())
              + f"; mean bbox {r['mean_bbox_columns']:.0f} columns) -> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

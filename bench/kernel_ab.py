"""Kernel variants of one tracker compared frame by frame (issue 11's CPU frame): per-kernel device time per
frame (OpenCL profiling events) and host time, with the variants' trackers stepped in turn on each frame of
the same observations, so the load of a shared machine hits them alike (alternating whole runs, as
bench/fused.py does, left 20-50 % of spread on a shared 2-core host).

  python bench/kernel_ab.py [--device pocl] [--rev HEAD~2 --files project.cl,fitness_project.cl]
                            [--limb-refine 0] [--rounds 3] [--frames 22] [--json NAME]

Variants: ``serial`` (the checkout, the raster's default on this device), ``group`` (the checkout with the
work-group raster, ``FitnessEvaluator(serial=False)``), and with ``--rev`` also ``rev`` (the work-group raster
with the ``--files`` kernel sources of that git revision: the code before a kernel change, against the same
host code).  Prints whether the variants' estimates are identical, the medians per frame of device time,
host time and the raster / projection launches, and the median of the per-frame ratios serial / first.
"""
from __future__ import annotations

import argparse
import collections
import subprocess
import sys
import time

import numpy as np

import common  # noqa: F401  (sys.path for a checkout)
from common import ROOT, add_tracker_arguments, environment, observations, save_json, sequence, start_pose


def main(argv=None) -> int:
    from clpfpso import launch
    from clpfpso.device import open_device
    from clpfpso.fitness import FitnessEvaluator
    from clpfpso.trackers import Tracker
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_tracker_arguments(ap, frames=22)
    ap.add_argument("--limb-refine", type=int, default=0, help="limb refinement candidates (0: Table 1's algorithms)")
    ap.add_argument("--rev", default=None, help="git revision of the 'rev' variant's kernel sources")
    ap.add_argument("--files", default="project.cl,fitness_project.cl", help="the .cl files taken from --rev")
    ap.add_argument("--json", default=None, help="also write bench/results/NAME.json")
    args = ap.parse_args(argv)
    sources = {}
    if args.rev:
        for f in args.files.split(","):
            sources[f] = subprocess.run(["git", "show", f"{args.rev}:clpfpso/cl/{f}"], cwd=ROOT, check=True,
                                        capture_output=True, text=True).stdout
    variants = (["rev"] if args.rev else []) + ["group", "serial"]
    seq, observer, obs = observations(sequence("walk", frames=max(12, args.frames), width=1920, height=1080, seed=0),
                                      frames=(0, args.frames))
    cams = observer.cameras
    init, body = start_pose(seq)
    events = []
    plain_call, plain_init = launch.Launch.__call__, FitnessEvaluator.__init__

    def recorded(self, wait_for=None, gsize=None):
        e = plain_call(self, wait_for, gsize)
        events.append((self.label, e))
        return e

    def tracker(v):
        dev = open_device(args.device)
        if v == "rev":
            dev.source_overrides.update(sources)
        if v != "serial":  # the work-group raster (the others keep the device's default)
            def group(self, *a, **kw):
                kw["serial"] = False
                plain_init(self, *a, **kw)
            FitnessEvaluator.__init__ = group
        try:
            kw = dict(iterations=args.iterations, limb_refine=args.limb_refine) if args.algorithm in ("pso", "pfpso") \
                else {}
            tr = Tracker(body, cams, algorithm=args.algorithm, particles=args.particles, seed=0, device=dev,
                         size=(cams[0].width, cams[0].height), **kw)
        finally:
            FitnessEvaluator.__init__ = plain_init
        tr.initialize(joints=init)
        return tr

    per, states = collections.defaultdict(list), collections.defaultdict(list)
    launch.Launch.__call__ = recorded
    try:
        for _ in range(args.rounds):
            trs = {v: tracker(v) for v in variants}
            for i, o in enumerate(obs):
                for v, tr in trs.items():
                    q = tr.dev.queue
                    tr.fitness.set_observation(o)
                    q.finish()
                    events.clear()
                    t0 = time.perf_counter()
                    est = tr.track_frame()
                    q.finish()
                    t1 = time.perf_counter()
                    states[v].append(np.asarray(est.state).tobytes())
                    if i < args.warmup:
                        continue
                    tot = collections.Counter()
                    for label, e in events:
                        kind = "raster" if "raster" in label else ("project" if "project" in label else "other")
                        tot[kind] += (e.profile.end - e.profile.start) * 1e-6
                    for kind in ("raster", "project", "other"):
                        per[v, kind].append(tot[kind])
                    per[v, "device"].append(sum(tot.values()))
                    per[v, "host"].append(1e3 * (t1 - t0))
    finally:
        launch.Launch.__call__ = plain_call
    same = all(states[v] == states[variants[0]] for v in variants)
    ratio = float(np.median(np.array(per["serial", "device"]) / np.array(per[variants[0], "device"])))
    out = {"algorithm": args.algorithm, "particles": args.particles, "iterations": args.iterations,
           "limb_refine": args.limb_refine, "frames": args.frames, "warmup": args.warmup, "rounds": args.rounds,
           "rev": args.rev, "rev_files": list(sources), "device": open_device(args.device).describe(),
           "environment": environment(), "estimates_identical": same,
           "median_ms": {f"{v}/{k}": float(np.median(per[v, k])) for v in variants
                         for k in ("device", "host", "raster", "project", "other")},
           f"serial_over_{variants[0]}_device": ratio}
    size = f"{args.particles}x{args.iterations}" if args.algorithm in ("pso", "pfpso") else f"{args.particles}"
    print(f"{args.algorithm} {size} limb_refine={args.limb_refine}, "
          f"{len(per[variants[0], 'device'])} frames per variant; estimates identical: {same}")
    for k in ("device", "host", "raster", "project", "other"):
        print(f"  {k:8s} " + ", ".join(f"{v} {np.median(per[v, k]):6.2f}" for v in variants) + " ms/frame (median)")
    print(f"  device time per frame, serial / {variants[0]}: {ratio:.3f} (median of the per-frame ratios)")
    if args.json:
        save_json(f"{args.json}.json", out)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())

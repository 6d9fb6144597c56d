"""Launch paths compared (issue 11): ms per frame and kernel launches per frame of one tracker configuration
on each path of ``--paths``, all in one process on the same observations, alternating, so a shared machine's
load hits them alike.  Paths (:data:`PATHS`): ``fused`` / ``unfused`` launches (item 4), and the limb
refinement off (``norefine``), on the device (``refine``, refine.cl) or on the host (``refine-host``).

  python bench/fused.py [--algorithm pfpso] [--particles 300] [--iterations 10] [--frames 10] [--rounds 3]
                        [--paths unfused,fused | norefine,refine,refine-host] [--json NAME]

Tracking time only (clpfpso.benchmark.time_config: observation uploaded untimed, median over frames after
the warm-up). Prints one line per path: host and device ms per frame (median over rounds) and launches.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import common  # noqa: F401  (sys.path for a checkout)
from common import add_tracker_arguments, environment, observations, save_json, sequence, start_pose

# path -> tracker settings (the defaults otherwise: fused launches, the limb refinement on the device)
PATHS = {"unfused": {"fused": False}, "fused": {"fused": True}, "norefine": {"limb_refine": 0},
         "refine": {"limb_refine": 32}, "refine-host": {"limb_refine": 32, "limb_on_device": False}}


def main(argv=None) -> int:
    from clpfpso import launch
    from clpfpso.benchmark import time_config
    from clpfpso.device import open_device
    from clpfpso.trackers import Tracker
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_tracker_arguments(ap, frames=10)
    ap.add_argument("--paths", default="unfused,fused", help=f"comma list of {', '.join(PATHS)} (old code: unfused)")
    ap.add_argument("--json", default=None, help="also write bench/results/NAME.json")
    ap.add_argument("--source", action="append", default=[], metavar="FILE.cl=PATH",
                    help="also run every path as PATH@alt on a second context of the same device whose FILE.cl "
                         "is read from PATH (a kernel rewrite against the landed code, in one run; repeatable)")
    args = ap.parse_args(argv)
    dev = open_device(args.device)
    devs = {"": dev}
    if args.source:
        alt = open_device(args.device)
        for s in args.source:
            name, _, path = s.partition("=")
            alt.source_overrides[name] = Path(path).read_text(encoding="utf-8")
        devs["@alt"] = alt
    seq, observer, obs = observations(sequence("walk", frames=max(12, args.frames), width=1920, height=1080, seed=0),
                                      frames=(0, args.frames))
    cams = observer.cameras
    init, body = start_pose(seq)
    # label -> (tuning, device): "unfused" alone is the old code's default (it has no "fused" setting)
    paths = {p + d: ({} if p == "unfused" and args.paths == "unfused" else dict(PATHS[p]), pdev)
             for p in args.paths.split(",") for d, pdev in devs.items()}
    res = {p: ([], [], []) for p in paths}
    kw = dict(iterations=args.iterations) if args.algorithm != "pf" else {}
    for _ in range(args.rounds):
        for pd, (tuning, pdev) in paths.items():
            t = time_config(pdev, body, cams, obs, seq.ground_truth[:args.frames], init,
                            args.algorithm, args.particles, args.iterations, warmup=args.warmup, **tuning)
            res[pd][0].append(t.host_ms)
            res[pd][1].append(t.device_ms)
            res[pd][2].append(t.error_mm)
    out = {"algorithm": args.algorithm, "particles": args.particles, "iterations": args.iterations,
           "frames": args.frames, "warmup": args.warmup, "rounds": args.rounds, "device": dev.describe(),
           "environment": environment(), "sources": dict(s.split("=", 1) for s in args.source), "paths": {}}
    for pd, (tuning, pdev) in paths.items():
        W, H = cams[0].width, cams[0].height
        tr = Tracker(body, cams, algorithm=args.algorithm, particles=args.particles, device=pdev, size=(W, H),
                     **kw, **tuning)
        tr.initialize(joints=init)
        tr.fitness.set_observation(obs[0])
        tr.track_frame()
        tr.fitness.set_observation(obs[1])
        with launch.record() as rec:
            tr.track_frame()
        r = res[pd]
        print(f"{args.algorithm} {args.particles}x{args.iterations} {pd:12s} host {np.median(r[0]):7.2f} ms  "
              f"device {np.median(r[1]):7.2f} ms per frame (median of {args.rounds} rounds, "
              f"{args.frames - args.warmup} frames each; rounds {', '.join(f'{v:.1f}' for v in r[0])})  "
              f"{rec.kernels} kernel launches + {rec.copies} copies  error {r[2][0]:.6f} mm  [{dev.name}]")
        out["paths"][pd] = {"tuning": tuning, "host_ms": float(np.median(r[0])),
                            "device_ms": float(np.median(r[1])), "host_ms_rounds": r[0],
                            "device_ms_rounds": r[1], "kernel_launches": rec.kernels, "error_mm": r[2][0]}
    if args.json:
        save_json(f"{args.json}.json", out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

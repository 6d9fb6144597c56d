"""Many sequences per device (issue 15 item 4): sequence-frames per second of one BatchTracker against B.

  python bench/batch_gpu.py --device 0:0 [--B 1,4,16,32,64] [--algorithm pfpso] [--particles 300] [--iterations 10]
                            [--frames 6] [--warmup 2] [--working-width 480] [--one-subject] [--tag NAME]

B sequences = the synthetic walk's observations for each (the work per sequence does not depend on which
images they are) with seeds 0..B-1 and, unless ``--one-subject``, each its own body (radii x0.9 .. x1.1: the
per-sequence body blocks of a batch of trials), in one clpfpso.trackers.batch.BatchTracker.  Per B: the device time of a
frame (OpenCL profiling, frame-word write to estimate read-back: tracking only), the wall time of a
``step`` (also the B observations' host packing and uploads), and the kernel launches per frame (the same for
every B).  Sequence-frames/s = B / time, and the speed-up over B = 1.  Writes
bench/results/batchgpu-<device>[-<tag>].json and .md.
"""
from __future__ import annotations

import argparse
import time

import common  # noqa: F401  (sys.path for a checkout)
from common import RESULTS, device_slug, environment, median, observations, save_json, sequence, start_pose


def subjects(body, B):
    """B subjects: the body with its radii scaled by 0.9 .. 1.1 (each sequence its own body block)."""
    from clpfpso import BodyModel
    d = body.dims
    return [BodyModel({**d, **{k: v * (0.9 + 0.2 * s / max(B - 1, 1)) for k, v in d.items()
                               if k.endswith(("_r1", "_r2"))}}) for s in range(B)]


def run_B(dev, body, cams, obs, init, B, args):
    from clpfpso import launch
    from clpfpso.trackers.batch import BatchTracker
    W, H = cams[0].width, cams[0].height
    kw = dict(swarms=args.swarms) if args.swarms else {}
    bodies = body if args.one_subject else subjects(body, B)
    bt = BatchTracker(bodies, cams, B, seeds=list(range(B)), algorithm=args.algorithm, particles=args.particles,
                      iterations=args.iterations, device=dev, size=(W, H), **kw)
    bt.initialize(joints=[init] * B)
    dev_s, wall_s, launches = [], [], None
    for k in range(args.warmup + args.frames):
        o = obs[k % len(obs)]
        t0 = time.perf_counter()
        if k == args.warmup:
            with launch.record() as rec:
                bt.step([o] * B)
            launches = rec.kernels
        else:
            bt.step([o] * B)
        t1 = time.perf_counter()
        if k >= args.warmup:
            wall_s.append(t1 - t0)
            dev_s.append(bt.device_seconds_of_last_frame())
    d, w = median(dev_s), median(wall_s)
    return {"B": B, "device_ms_per_frame": 1e3 * d, "wall_ms_per_step": 1e3 * w,
            "seq_frames_per_s_device": B / d, "seq_frames_per_s_wall": B / w, "launches_per_frame": launches,
            "frames_timed": len(dev_s)}


def main(argv=None) -> int:
    from clpfpso.device import open_device
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None)
    ap.add_argument("--B", default="1,4,16,32,64", help="comma list of batch sizes")
    ap.add_argument("--algorithm", default="pfpso", choices=["pfpso", "pso"])
    ap.add_argument("--particles", type=int, default=300)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--swarms", type=int, default=None)
    ap.add_argument("--frames", type=int, default=6, help="timed frames per B (median)")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--working-width", type=int, default=480)
    ap.add_argument("--one-subject", action="store_true",
                    help="every sequence tracks the same body (default: B subjects of different build)")
    ap.add_argument("--tag", default="")
    args = ap.parse_args(argv)
    dev = open_device(args.device)
    n_obs = min(12, args.warmup + args.frames)
    seq, observer, obs = observations(sequence("walk", frames=12, width=1920, height=1080, seed=0),
                                      working_width=args.working_width, frames=(0, n_obs))
    cams = observer.cameras
    init, body = start_pose(seq)
    rows = []
    for B in (int(b) for b in args.B.split(",")):
        r = run_B(dev, body, cams, obs, init, B, args)
        rows.append(r)
        print(f"B={B:3d}  device {r['device_ms_per_frame']:9.2f} ms/frame  {r['seq_frames_per_s_device']:8.2f} "
              f"seq-frames/s   wall {r['wall_ms_per_step']:9.2f} ms/step  {r['seq_frames_per_s_wall']:8.2f} "
              f"seq-frames/s   launches {r['launches_per_frame']}", flush=True)
    base = rows[0]
    for r in rows:
        r["speedup_device_vs_first"] = r["seq_frames_per_s_device"] / base["seq_frames_per_s_device"]
        r["speedup_wall_vs_first"] = r["seq_frames_per_s_wall"] / base["seq_frames_per_s_wall"]
    name = f"batchgpu-{device_slug(dev)}" + (f"-{args.tag}" if args.tag else "")
    out = {"device": dev.describe(), "environment": environment(), "settings": vars(args),
           "cameras": len(cams), "working_size": [cams[0].width, cams[0].height], "rows": rows}
    p = save_json(name + ".json", out)
    lines = [f"# Sequences per device: {args.algorithm} {args.particles}x{args.iterations}, {len(cams)} cameras "
             f"{cams[0].width}x{cams[0].height}, {dev.name}", "",
             f"{environment()['date']}; median of {args.frames} frames after {args.warmup} warm-up; speed-up "
             f"against B = {base['B']}.", "",
             "| B | device ms/frame | seq-frames/s (device) | speed-up | wall ms/step | seq-frames/s (wall) | "
             "speed-up | launches/frame |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['B']} | {r['device_ms_per_frame']:.2f} | {r['seq_frames_per_s_device']:.2f} | "
                     f"{r['speedup_device_vs_first']:.2f}x | {r['wall_ms_per_step']:.2f} | "
                     f"{r['seq_frames_per_s_wall']:.2f} | {r['speedup_wall_vs_first']:.2f}x | "
                     f"{r['launches_per_frame']} |")
    (RESULTS / (name + ".md")).write_text("\n".join(lines) + "\n")
    print(f"wrote {p} and {name}.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

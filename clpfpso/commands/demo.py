"""``clpfpso demo``: synthesise a short 4-camera sequence from the packaged walk clip, track it with PF-PSO on
the best available device, print frames/s and the error in mm, and say where the results are."""
from __future__ import annotations

import time
from pathlib import Path

from clpfpso.commands import checks as C

MAX_FRAMES = 10_000
MAX_WIDTH = 1920  # synthesised frames are 4x the working width: 7680 x 4320 at most


def add_arguments(p) -> None:
    p.add_argument("--out", default="demo-out", help="folder for the sequence and the results (default demo-out)")
    p.add_argument("--frames", type=int, default=30,
                   help=f"frames to synthesise and track, 1..{MAX_FRAMES} (default 30)")
    # defaults: PF-PSO's (clpfpso.trackers.base.SWARM_SPLIT), resolved in run() so that --help imports no tracker
    p.add_argument("--particles", type=int, default=None, help=f"4..{C.MAX_PARTICLES} (default 100)")
    p.add_argument("--iterations", type=int, default=None, help=f"1..{C.MAX_ITERATIONS} (default 30)")
    p.add_argument("--device", default=None)
    p.add_argument("--seed", type=int, default=0, help="0..2^64-1 (default 0)")
    p.add_argument("--width", type=int, default=480,
                   help=f"working width, {C.MIN_WIDTH}..{MAX_WIDTH} (default 480; frames are 4x that)")


def run(args) -> int:
    from clpfpso.commands.track import Progress
    from clpfpso.device import open_device
    from clpfpso.synth import make_sequence
    from clpfpso.trackers.base import default_split
    from clpfpso.trackers.run import track
    args.particles, args.iterations = default_split("pfpso", args.particles, args.iterations)
    C.check_int("--frames", args.frames, 1, MAX_FRAMES)
    C.check_int("--particles", args.particles, 4, C.MAX_PARTICLES)  # PF-PSO's 4 swarms
    C.check_int("--iterations", args.iterations, 1, C.MAX_ITERATIONS)
    C.check_int("--seed", args.seed, 0, 2**64 - 1)
    C.check_int("--width", args.width, C.MIN_WIDTH, MAX_WIDTH)
    out = C.check_out_dir(args.out)
    dev = open_device(args.device)  # fail before synthesising anything when there is no working device
    seq_dir, res_dir = out / "sequence", out / "result"
    t0 = time.perf_counter()
    w = args.width * 4
    h = int(round(w * 9 / 16))
    print(f"synthesising {args.frames} frames of the packaged walk clip, 4 cameras at {w}x{h} -> {seq_dir}")
    make_sequence(seq_dir, clip="walk", frames=args.frames, width=w, height=h, seed=args.seed)
    print(f"  done in {time.perf_counter() - t0:.1f} s; tracking with PF-PSO "
          f"{args.particles} particles x {args.iterations} iterations")
    progress = Progress()
    try:
        res = track(seq_dir, algorithm="pfpso", particles=args.particles, iterations=args.iterations,
                    seed=args.seed, device=dev, out=res_dir, working_width=args.width, progress=progress)
    finally:
        progress.end_line()
    rep = res.report
    C.warn_flags("demo", rep)
    e = res.error
    dev = rep["settings"]["device"]["name"]
    print(f"device: {dev}")
    print(f"tracking: {rep['time']['frames_per_second']:.2f} frames/s "
          f"({1000 * rep['time']['median_seconds_per_frame']:.1f} ms per frame, median)")
    if e["mean_mm"] is not None:
        print(f"15-joint error: mean {e['mean_mm']:.1f} mm, std {e['std_mm']:.1f} mm over {e['frames']} frames")
    print(f"results: {res_dir} (poses.csv, states.csv, report.json, overlay videos, error.png)")
    return 0

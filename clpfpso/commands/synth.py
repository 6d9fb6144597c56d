"""``clpfpso synth``: render a synthetic 4-camera sequence from real motion capture (clpfpso.synth)."""
from __future__ import annotations

import time


def add_arguments(p) -> None:
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--clip", default="walk", choices=["walk", "turn"], help="motion (default: walk)")
    p.add_argument("--frames", type=int, default=200, help="number of frames (default: 200)")
    p.add_argument("--width", type=int, default=1920, help="image width (default: 1920)")
    p.add_argument("--height", type=int, default=1080, help="image height (default: 1080)")
    p.add_argument("--fps", type=float, default=25.0, help="frame rate (default: 25)")
    p.add_argument("--seed", type=int, default=0, help="random seed: same seed, same files (default: 0)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--video", dest="video", action="store_true", default=None, help="write mp4v videos")
    g.add_argument("--png", dest="video", action="store_false",
                   help="write PNG frames (default: PNG up to 60 Mpixel of frames per camera, video above)")
    p.add_argument("--shadows", action="store_true", help="a soft shadow on the floor under the person")
    p.add_argument("--holes", action="store_true", help="background-coloured patches on the person")
    p.add_argument("--occluder", action="store_true", help="a static box between camera c1 and the subject")
    p.add_argument("--calib-error", default=None, metavar="MM_OR_DEG",
                   help="perturb the saved calibration: '5mm', '0.5deg', '5mm,0.5deg' or a number (mm)")
    p.add_argument("--tsai", action="store_true", help="Tsai-model cameras instead of OpenCV ones")


def run(args) -> int:
    from clpfpso.synth import make_sequence
    t0 = time.perf_counter()
    out = make_sequence(args.out, clip=args.clip, frames=args.frames, width=args.width, height=args.height,
                        seed=args.seed, fps=args.fps, video=args.video, shadows=args.shadows, holes=args.holes,
                        occluder=args.occluder, calib_error=args.calib_error, tsai=args.tsai, progress=True)
    print(f"wrote {out} ({args.frames} frames x 4 cameras, {args.width}x{args.height}) in "
          f"{time.perf_counter() - t0:.1f} s")
    return 0

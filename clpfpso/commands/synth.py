"""``clpfpso synth``: render a synthetic 4-camera sequence from real motion capture (clpfpso.synth)."""
from __future__ import annotations

import time

MAX_FRAMES = 100_000
MAX_SIZE = 8192


def add_arguments(p) -> None:
    from clpfpso.synth.deepmimic import CLIPS
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--clip", default="walk", metavar="NAME[+NAME...]",
                   help=f"motion: one of {', '.join(CLIPS)}, or several joined by '+' (e.g. walk+kick+turn), "
                        "played in order and blended at the switches (default: walk)")
    p.add_argument("--frames", type=int, default=200, help=f"number of frames, 1..{MAX_FRAMES} (default: 200)")
    p.add_argument("--width", type=int, default=1920, help=f"image width, 16..{MAX_SIZE} (default: 1920)")
    p.add_argument("--height", type=int, default=1080, help=f"image height, 16..{MAX_SIZE} (default: 1080)")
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
    m = p.add_argument_group("model mismatch (every drawn value is recorded in sequence.json meta)")
    m.add_argument("--mismatch", action="store_true",
                   help="all of the below (shape jitter 0.15, loose clothing, a prop, rig jitter) and no "
                        "body.json: only the frame-0 joints are given (init.csv); joints.csv stays for evaluation")
    m.add_argument("--shape-jitter", type=float, default=None, metavar="J",
                   help="scale limb lengths, radii and trunk widths per segment by factors in [1-J, 1+J] "
                        "(default: 0.15 with --mismatch, else 0)")
    m.add_argument("--clothing", choices=["none", "loose"], default=None,
                   help="loose clothing the cones do not model (default: loose with --mismatch, else none)")
    m.add_argument("--prop", action="store_true", default=None, help="a pole or a chair near the path")
    m.add_argument("--rig-jitter", action="store_true", default=None,
                   help="camera heights 1.2-3 m, distances 2.5-5 m and aims varied per camera")
    m.add_argument("--colour-cast", type=float, default=0.0, metavar="C",
                   help="each camera's blue, green and red gains drawn in [1-C, 1+C]: a rig of differently "
                        "white-balanced cameras (default 0, also with --mismatch)")
    m.add_argument("--light-ramp", type=float, default=0.0, metavar="R",
                   help="the scene's light changes by the factor 1+R from the first frame to the last (default 0)")


def run(args) -> int:
    from clpfpso.commands import checks as C
    from clpfpso.synth import make_sequence
    from clpfpso.synth.deepmimic import parse_clip_list
    parse_clip_list(args.clip)                      # an unknown name fails before anything is written
    C.check_int("--frames", args.frames, 1, MAX_FRAMES)
    C.check_int("--width", args.width, 16, MAX_SIZE)
    C.check_int("--height", args.height, 16, MAX_SIZE)
    C.check_positive("--fps", args.fps)
    C.check_int("--seed", args.seed, 0, 2**64 - 1)
    C.check_out_dir(args.out)
    t0 = time.perf_counter()
    out = make_sequence(args.out, clip=args.clip, frames=args.frames, width=args.width, height=args.height,
                        seed=args.seed, fps=args.fps, video=args.video, shadows=args.shadows, holes=args.holes,
                        occluder=args.occluder, calib_error=args.calib_error, tsai=args.tsai, progress=True,
                        mismatch=args.mismatch, shape_jitter=args.shape_jitter, clothing=args.clothing,
                        prop=args.prop, rig_jitter=args.rig_jitter, colour_cast=args.colour_cast,
                        light_ramp=args.light_ramp)
    print(f"wrote {out} ({args.frames} frames x 4 cameras, {args.width}x{args.height}) in "
          f"{time.perf_counter() - t0:.1f} s")
    return 0

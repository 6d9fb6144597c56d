"""``clpfpso track SEQ --out OUT``: track a sequence folder and write poses, states, report, overlays."""
from __future__ import annotations

import sys
import time

from clpfpso.commands import checks as C


def add_tracking_arguments(p) -> None:
    p.add_argument("--algorithm", "-a", default="pfpso", choices=["pf", "pso", "pfpso", "apf"])
    p.add_argument("--particles", "-n", type=int, default=None,
                   help=f"particles, 1..{C.MAX_PARTICLES} (default: 100 for pfpso, 300 for pso, 3000 for pf, 600 "
                        "for apf = equal budget; the paper's PF-PSO is -n 300 -k 10)")
    p.add_argument("--iterations", "-k", type=int, default=None,
                   help=f"PSO iterations per frame (pso, pfpso), 1..{C.MAX_ITERATIONS} (default: 30 for pfpso, 10 "
                        "for pso)")
    p.add_argument("--swarms", type=int, default=None, help="swarms, 1..particles (pfpso default 4, pso 1)")
    p.add_argument("--layers", type=int, default=5, help=f"annealing layers (apf), 1..{C.MAX_LAYERS} (default 5)")
    p.add_argument("--seed", type=int, default=0, help="random seed, 0..2^64-1 (default 0)")
    p.add_argument("--device", default=None, help="OpenCL device: cpu, gpu, pocl, nvidia, P:D, or comma list")
    p.add_argument("--width", type=int, default=None,
                   help=f"working image width, {C.MIN_WIDTH}..the images' width (default 480 as the paper, or the "
                        "images' width when they are narrower)")
    p.add_argument("--partition", default=None, metavar="SPEC",
                   help="search stages of pso/pfpso: 'none', 'hierarchical' or e.g. 'all:4,arms:3,legs:3'")
    p.add_argument("--shape", choices=["auto", "skirt", "radii", "joints"], default="auto",
                   help="body without body.json: radii fitted to the start frame's silhouettes and a skirt cone "
                        "when one explains them (auto, default: a skirt, a dress or a long coat), the same with "
                        "the flat skirt panel as another candidate (skirt), the radii only (radii), or scaled "
                        "from the joints (joints)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any tracker setting (e.g. motion_gain=0, lost_delta=0, swap_legs=0.05; see the "
                        "algorithm's docstring); repeat for several")


def default_particles(algorithm: str, iterations: int | None = None, layers: int = 5) -> int:
    """Equal budgets as in the paper: PSO 300 x 10 = PF-PSO 100 x 30 (clpfpso.trackers.base.SWARM_SPLIT) = PF
    3000 = APF 600 x 5; with ``iterations`` given PF and APF follow a swarm of 300 x ``iterations``, as the
    paper's tables do; PSO and PF-PSO keep their default particles."""
    from clpfpso.trackers.base import PARTICLES, SWARM_SPLIT
    if algorithm in SWARM_SPLIT:
        return SWARM_SPLIT[algorithm][0]
    n, k = SWARM_SPLIT["pso"]  # the paper's swarm, 300 x 10, that PF and APF match
    k = k if iterations is None else iterations
    return {"pf": n * k, "apf": n * k // layers}.get(algorithm, PARTICLES)


def check_tracking_arguments(args) -> None:
    """The tracking options' ranges (clpfpso.commands.checks), before anything expensive happens."""
    from clpfpso.errors import InputError
    C.check_int("--particles", args.particles, 1, C.MAX_PARTICLES)
    C.check_int("--iterations", args.iterations, 1, C.MAX_ITERATIONS)
    C.check_int("--layers", args.layers, 1, C.MAX_LAYERS)
    n = args.particles if args.particles is not None else default_particles(args.algorithm, args.iterations,
                                                                             args.layers)
    if args.algorithm in ("pso", "pfpso"):
        swarms = args.swarms if args.swarms is not None else (4 if args.algorithm == "pfpso" else 1)
        if args.swarms is None and n < swarms:
            raise InputError(f"--particles must be >= {swarms} for {args.algorithm} ({swarms} swarms; fewer "
                             f"with --swarms), got {n}")
        C.check_int("--swarms", args.swarms, 1, n)
    C.check_int("--seed", args.seed, 0, 2**64 - 1)
    if getattr(args, "width", None) is not None and args.width < C.MIN_WIDTH:
        C.check_int("--width", args.width, C.MIN_WIDTH)
    parse_settings(getattr(args, "set", []))


def tracking_kwargs(args) -> dict:
    particles = args.particles if args.particles is not None else \
        default_particles(args.algorithm, args.iterations, args.layers)  # 0 is a value (an error), not "default"
    kw = dict(algorithm=args.algorithm, iterations=args.iterations, swarms=args.swarms, seed=args.seed,
              particles=particles)
    if args.algorithm == "apf":
        kw["layers"] = args.layers
    if getattr(args, "partition", None):
        kw["partition"] = args.partition
    kw.update(parse_settings(getattr(args, "set", [])))
    if args.device and "," in args.device:
        from clpfpso.device import open_devices
        kw["device"] = open_devices(args.device)
    else:
        kw["device"] = args.device
    return kw


def parse_settings(items) -> dict:
    """``KEY=VALUE`` strings -> {key: value}; values are read as JSON when they parse (numbers, true, null),
    else kept as strings."""
    import json
    from clpfpso.errors import InputError
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--set expects KEY=VALUE, got {item!r}", field="set")
        try:
            out[key.strip()] = json.loads(value)
        except ValueError:
            out[key.strip()] = value
    return out


parse_frames = C.parse_frames


class Progress:
    """A one-line progress bar on stderr with frames/s and the running error."""

    def __init__(self, stream=None):
        # sys.stderr looked up now, not when the module was imported (it may have been replaced and closed since)
        self.stream, self.t0, self.errs = stream or sys.stderr, time.perf_counter(), []
        self.line_open = False

    def end_line(self) -> None:
        """End an unfinished bar line, so that what is printed next (an error, a warning) starts a line."""
        if self.line_open:
            self._write("\n")
            self.line_open = False

    def _write(self, text: str) -> None:
        try:
            self.stream.write(text)
            self.stream.flush()
        except (ValueError, OSError):  # the stream was closed or its reader went away: a bar is not worth a crash
            pass

    def __call__(self, done: int, total: int, dt: float, err) -> None:
        if err is not None and err == err:
            self.errs.append(err)
        el = time.perf_counter() - self.t0
        bar = "#" * int(30 * done / total)
        msg = f"\r[{bar:<30}] {done}/{total} frames  {done / el:5.2f} frames/s (tracking {1 / max(dt, 1e-9):6.1f})"
        if self.errs:
            msg += f"  error {sum(self.errs) / len(self.errs):6.1f} mm"
        self.line_open = done != total
        self._write(msg + ("" if self.line_open else "\n"))


def add_arguments(p) -> None:
    p.add_argument("sequence", help="sequence folder (with sequence.json)")
    p.add_argument("--out", "-o", required=True, help="output folder")
    add_tracking_arguments(p)
    p.add_argument("--frames", default=None, metavar="A:B", help=C.FRAMES_HELP)
    p.add_argument("--no-overlays", action="store_true", help="do not write overlay videos")
    p.add_argument("--smooth", type=float, default=None, metavar="HZ",
                   help="also write an offline zero-lag smoothed result (poses_smoothed.csv) with this cut-off, "
                        "e.g. 6; reported apart from the causal tracker")
    p.add_argument("--init", choices=("given", "auto"), default="given",
                   help="start pose: 'given' = the sequence's init joints, else its ground truth, else found "
                        "automatically; 'auto' = always found from the start frame's silhouettes (visual hull, "
                        "heading and pose search)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted run in --out (same sequence and options): from its last "
                        "snapshot, with results byte-identical to an uninterrupted run on the same device")
    p.add_argument("--observe-on-device", action="store_true",
                   help="make the observations (silhouettes, edges, distance maps) with OpenCL kernels on the "
                        "tracking device instead of OpenCV on the host (same result within IoU 0.99)")
    g = p.add_argument_group("frame loop (decoding, observation and writing in threads beside the tracking)")
    g.add_argument("--serial", action="store_true",
                   help="one thread, frame after frame (the same results; for measuring or a very small CPU)")
    g.add_argument("--queue-depth", type=int, default=None, metavar="N",
                   help="frames each camera's decoder reads ahead, 1..64 (default 2)")
    g.add_argument("--decoder", choices=("opencv", "pyav"), default=None,
                   help="video decoder: PyAV (default when installed: pip install av; faster here) or OpenCV's "
                        "VideoCapture (default otherwise; applies rotation metadata)")
    g.add_argument("--helper-nice", type=int, default=None, metavar="N",
                   help="nice value added to the decoder, observation and writer threads, 0..19 (default 10 on "
                        "<= 4 cores, where they would take the cores from the OpenCL device's threads; else 0)")
    p.add_argument("--snapshot-every", type=int, default=10, metavar="N",
                   help="save the tracker's state for --resume every N frames (default 10)")
    C.add_allow_outside(p)
    p.add_argument("--height-mm", type=float, default=None, metavar="MM",
                   help="the subject's stature, a hint for the automatic start (default: from the visual hull)")
    p.add_argument("--settle-frames", type=int, default=None, metavar="N",
                   help="the automatic start's settle pass: track N frames from the found pose and back, and keep "
                        "the pose it comes back with when it fits the start frame better (default 8; 0: off)")


def prepare_sequence(args, command: str = "track"):
    """The cheap checks that need the sequence: load it, then the frame range and the width against it, and
    whether the cameras see the initial pose (a warning). Returns (sequence, (start, stop) or None, width)."""
    from clpfpso.sequence import load_sequence
    from clpfpso.trackers.run import _initial_joints
    seq = load_sequence(args.sequence, require_init=False,  # no start pose: track() finds it (clpfpso.autoinit)
                        allow_outside=getattr(args, "allow_outside", False))
    frames = C.parse_frames(args.frames, seq.n_frames)
    width = C.check_width(args.width, seq.cameras)
    start = frames[0] if frames else 0
    joints = None if getattr(args, "init", "given") == "auto" else _initial_joints(seq, start, missing_ok=True)[0]
    if joints is not None:
        C.warn_init_visibility(command, seq.cameras, joints, start)
    return seq, frames, width


def run(args) -> int:
    from clpfpso.trackers.run import track
    # every check that costs no more than reading sequence.json comes before the background model, the
    # device and the kernel builds (which take seconds to minutes on real video)
    check_tracking_arguments(args)
    C.parse_frames(args.frames)
    C.check_positive("--smooth", args.smooth)
    C.check_positive("--snapshot-every", args.snapshot_every)
    C.check_int("--queue-depth", args.queue_depth, 1, 64)
    C.check_int("--helper-nice", args.helper_nice, 0, 19)
    C.check_int("--settle-frames", args.settle_frames, 0, 64)
    if args.decoder == "pyav":
        from clpfpso.sequence import _pyav
        _pyav()  # not installed: say so before any work
    C.check_out_dir(args.out)
    from clpfpso.output import check_unlocked
    check_unlocked(args.out)  # another run writing there: say so before any work
    seq, frames, width = prepare_sequence(args)
    progress = Progress()
    from clpfpso.device import device_faults
    kw = tracking_kwargs(args)
    try:  # device faults outside the tracking loop too (automatic start, shape fitting): one line
        with device_faults(kw["device"], kw["particles"], width):
            res = track(seq, frames=frames, out=args.out, working_width=width, overlays=not args.no_overlays,
                        progress=progress, shape=args.shape, smooth=args.smooth, init=args.init,
                        height_mm=args.height_mm, resume=args.resume, snapshot_every=args.snapshot_every,
                        observe_on_device=args.observe_on_device, prefetch=not args.serial,
                        queue_depth=args.queue_depth, decoder=args.decoder, helper_nice=args.helper_nice,
                        settle_frames=args.settle_frames, **kw)
    finally:
        progress.end_line()
    rep = res.report
    C.warn_flags("track", rep)
    t = rep.get("time", {})
    print(f"tracked {len(res.frames)} frames with {args.algorithm} on {rep['settings']['device']['name']}: "
          f"{t.get('frames_per_second', float('nan')):.2f} frames/s (tracking only)")
    e = res.error
    if e["mean_mm"] is not None:
        print(f"15-joint error: mean {e['mean_mm']:.1f} mm, std {e['std_mm']:.1f} mm over {e['frames']} frames")
        es = rep.get("error_smoothed") or {}
        if es.get("mean_mm") is not None:
            print(f"smoothed offline ({args.smooth:g} Hz): mean {es['mean_mm']:.1f} mm, std {es['std_mm']:.1f} mm")
    print(f"results in {args.out}")
    return 0

"""``clpfpso track SEQ --out OUT``: track a sequence folder and write poses, states, report, overlays."""
from __future__ import annotations

import sys
import time


def add_tracking_arguments(p, particles_default=300) -> None:
    p.add_argument("--algorithm", "-a", default="pfpso", choices=["pf", "pso", "pfpso", "apf"])
    p.add_argument("--particles", "-n", type=int, default=None,
                   help="particles (default: 300 for pso/pfpso, 3000 for pf, 600 for apf = equal budget)")
    p.add_argument("--iterations", "-k", type=int, default=10, help="PSO iterations per frame (pso, pfpso)")
    p.add_argument("--swarms", type=int, default=None, help="swarms (pfpso default 4, pso 1)")
    p.add_argument("--layers", type=int, default=5, help="annealing layers (apf)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default=None, help="OpenCL device: cpu, gpu, pocl, nvidia, P:D, or comma list")
    p.add_argument("--width", type=int, default=480, help="working image width (default 480, as the paper)")
    p.add_argument("--partition", default=None, metavar="SPEC",
                   help="search stages of pso/pfpso: 'none', 'hierarchical' or e.g. 'all:4,arms:3,legs:3'")
    p.add_argument("--shape", choices=["auto", "joints"], default="auto",
                   help="body radii without body.json: fitted to the start frame's silhouettes (auto, default) "
                        "or scaled from the joints")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any tracker setting (e.g. motion_gain=0, lost_delta=0, swap_legs=0.05; see the "
                        "algorithm's docstring); repeat for several")


def default_particles(algorithm: str, iterations: int = 10, layers: int = 5) -> int:
    """Equal budgets as in the paper: PSO/PF-PSO 300 x 10 = PF 3000 = APF 600 x 5."""
    return {"pf": 300 * iterations, "apf": 300 * iterations // layers}.get(algorithm, 300)


def tracking_kwargs(args) -> dict:
    kw = dict(algorithm=args.algorithm, iterations=args.iterations, swarms=args.swarms, seed=args.seed,
              particles=args.particles or default_particles(args.algorithm, args.iterations, args.layers))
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


def parse_frames(text):
    if not text:
        return None
    a, _, b = text.partition(":")
    try:
        return (int(a) if a else 0, int(b) if b else None)
    except ValueError:
        from clpfpso.errors import InputError
        raise InputError(f"--frames must look like A:B, got {text!r}", field="frames") from None


class Progress:
    """A one-line progress bar on stderr with frames/s and the running error."""

    def __init__(self, stream=None):
        # sys.stderr looked up now, not when the module was imported (it may have been replaced and closed since)
        self.stream, self.t0, self.errs = stream or sys.stderr, time.perf_counter(), []

    def __call__(self, done: int, total: int, dt: float, err) -> None:
        if err is not None and err == err:
            self.errs.append(err)
        el = time.perf_counter() - self.t0
        bar = "#" * int(30 * done / total)
        msg = f"\r[{bar:<30}] {done}/{total} frames  {done / el:5.2f} frames/s (tracking {1 / max(dt, 1e-9):6.1f})"
        if self.errs:
            msg += f"  error {sum(self.errs) / len(self.errs):6.1f} mm"
        self.stream.write(msg)
        if done == total:
            self.stream.write("\n")
        self.stream.flush()


def add_arguments(p) -> None:
    p.add_argument("sequence", help="sequence folder (with sequence.json)")
    p.add_argument("--out", "-o", required=True, help="output folder")
    add_tracking_arguments(p)
    p.add_argument("--frames", default=None, help="A:B half-open frame range (default: all)")
    p.add_argument("--no-overlays", action="store_true", help="do not write overlay videos")
    p.add_argument("--smooth", type=float, default=None, metavar="HZ",
                   help="also write an offline zero-lag smoothed result (poses_smoothed.csv) with this cut-off, "
                        "e.g. 6; reported apart from the causal tracker")
    p.add_argument("--init", choices=("given", "auto"), default="given",
                   help="start pose: 'given' = the sequence's init joints, else its ground truth, else found "
                        "automatically; 'auto' = always found from the start frame's silhouettes (visual hull, "
                        "heading and pose search)")
    p.add_argument("--height-mm", type=float, default=None, metavar="MM",
                   help="the subject's stature, a hint for the automatic start (default: from the visual hull)")


def run(args) -> int:
    from clpfpso.trackers.run import track
    res = track(args.sequence, frames=parse_frames(args.frames), out=args.out, working_width=args.width,
                overlays=not args.no_overlays, progress=Progress(), shape=args.shape, smooth=args.smooth,
                init=args.init, height_mm=args.height_mm, **tracking_kwargs(args))
    rep = res.report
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

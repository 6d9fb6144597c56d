"""End to end (issue 14 item 4): frames/s of the whole ``clpfpso track`` frame loop on synthetic 1920x1080 videos
(decode + background subtraction + edge distance maps + tracking + writing results and overlays) with 4 and 8
cameras, against decoding the same frames alone, for every device given, and where the time goes.

Per device and rig it runs:
  * decode alone: the frames read by one thread frame after frame (``Sequence.frames``), by the decoder threads
    (``clpfpso.sequence.FrameSource``, one per camera) with OpenCV and with PyAV when installed;
  * ``track`` serial (``prefetch=False``: one thread; its per-stage times are the stages without contention);
  * ``track`` pipelined (the default) with the default plan, and with the variants given by ``--variants``
    (helper thread priority, read-ahead depth, decoder).
Each track run tracks the same frames with the same seed; the estimates are checked to be the same bytes.
"End to end" is the frame loop's frames/s (``report["end_to_end_frames_per_second"]``: the observer's
background and the kernels are set up before it; the whole call's seconds are recorded too).

  python bench/pipeline.py [--device pocl --device gpu] [--frames 40] [--cameras 4 8]
                           [--algorithm pfpso --particles 300 --iterations 10] [--variants]

Writes bench/results/pipeline-<device>.json and .md (the device named in both).
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import common  # noqa: F401
from common import CACHE, RESULTS, device_slug, environment, save_json, sequence


def rig(base: Path, cameras: int) -> Path:
    """The 4-camera synthetic sequence ``base`` as a rig of ``cameras`` (8: each camera twice, the copies named
    c5..c8 and reading the same videos: the same decoding and observation work as 8 distinct cameras)."""
    if cameras == 4:
        return base
    if cameras != 8:
        raise SystemExit("--cameras: 4 or 8")
    d = CACHE / f"{base.name}-8cam"
    if (d / "sequence.json").exists():
        return d
    d.mkdir(parents=True, exist_ok=True)
    spec = json.loads((base / "sequence.json").read_text())
    cal = json.loads((base / spec["calibration"]).read_text())
    cams = cal["cameras"] if isinstance(cal, dict) and "cameras" in cal else cal
    extra = []
    for c in list(cams):
        c2 = json.loads(json.dumps(c))
        c2["name"] = f"c{int(c['name'][1:]) + 4}"
        extra.append(c2)
    cams.extend(extra)
    (d / "calibration.json").write_text(json.dumps(cal))
    for f in base.iterdir():
        if f.name not in ("calibration.json", "sequence.json"):
            (d / f.name).symlink_to(f.resolve())
    spec["calibration"] = "calibration.json"
    spec["views"] += [{"camera": f"c{int(v['camera'][1:]) + 4}", "video": v["video"]} for v in spec["views"]]
    spec["background"].update({f"c{int(k[1:]) + 4}": v for k, v in list(spec["background"].items())})
    (d / "sequence.json").write_text(json.dumps(spec, indent=1))
    return d


def decode_alone(seq_dir: Path, frames: int) -> dict:
    from clpfpso.sequence import DECODERS, FrameSource, load_sequence
    out = {}
    cpu = {}
    seq = load_sequence(seq_dir, allow_outside=True)
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(frames):
        seq.frames(i)
    out["serial_opencv"], cpu["serial_opencv"] = time.perf_counter() - t0, time.process_time() - c0
    seq.close()
    for dec in DECODERS:
        try:
            __import__("av") if dec == "pyav" else None
        except ImportError:
            continue
        seq = load_sequence(seq_dir, allow_outside=True)
        t0, c0 = time.perf_counter(), time.process_time()
        with FrameSource(seq, 0, frames, depth=2, decoder=dec) as src:
            for _ in range(frames):
                src.get()
        out[f"threads_{dec}"], cpu[f"threads_{dec}"] = time.perf_counter() - t0, time.process_time() - c0
    return {k: {"seconds": v, "frames_per_second": frames / v, "cpu_seconds_per_frame": cpu[k] / frames}
            for k, v in out.items()}


def track_run(seq_dir: Path, dev, args, **kw) -> tuple[dict, bytes]:
    from clpfpso.sequence import load_sequence
    from clpfpso.trackers.run import track
    seq = load_sequence(seq_dir, allow_outside=True)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = track(seq, algorithm=args.algorithm, particles=args.particles, iterations=args.iterations,
                    device=dev, out=tmp, frames=(0, args.frames), **kw)
        total = time.perf_counter() - t0
    rep = res.report
    row = {"options": {k: v for k, v in kw.items()}, "end_to_end_fps": rep["end_to_end_frames_per_second"],
           "loop_seconds": rep["wall_seconds"], "call_seconds": total,
           "cpu_seconds_per_frame": rep["cpu_seconds_per_frame"],
           "tracking_only_fps": rep["time"]["frames_per_second"],
           "seconds_per_frame_by_stage": rep["seconds_per_frame_by_stage"], "error_mm": rep["error"]["mean_mm"]}
    return row, res.states.tobytes()


def fmt_stages(st: dict) -> str:
    return ", ".join(f"{k} {1e3 * v:.0f}" for k, v in st.items())


def main(argv=None) -> int:
    import clpfpso
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", action="append", default=None, help="an OpenCL device spec; repeat for several")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--cameras", type=int, nargs="+", default=[4, 8])
    ap.add_argument("--algorithm", default="pfpso")
    ap.add_argument("--particles", type=int, default=300)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--variants", action="store_true",
                    help="also the pipelined loop with helper_nice 0 and 10, queue_depth 1 and 4, and the other decoder")
    ap.add_argument("--observe-on-device", action="store_true",
                    help="also the runs with the observations on the device (clpfpso.observe_device), serial and "
                         "pipelined (their estimates differ from the OpenCV observations' within IoU 0.99)")
    ap.add_argument("--no-serial", action="store_true", help="skip the serial track run")
    ap.add_argument("--tag", default="", help="prefix of the result files' names (pipeline-TAG-DEVICE)")
    args = ap.parse_args(argv)
    base = sequence("walk", frames=max(40, args.frames), width=1920, height=1080, seed=0, video=True)
    cores = len(os.sched_getaffinity(0))
    for spec in args.device or [None]:
        dev = clpfpso.open_device(spec)
        out = {"device": dev.describe(), "cores": cores, "frames": args.frames, "environment": environment(),
               "load_average_at_start": os.getloadavg(), "tracker": f"{args.algorithm} {args.particles}x"
               f"{args.iterations}", "rigs": []}
        md = [f"# bench/pipeline.py on {dev.name} ({dev.compute_units} compute units), {cores} host cores",
              "", f"{args.algorithm} {args.particles}x{args.iterations}, {args.frames} frames of the synthetic "
              f"walk at 1920x1080, overlays on, working width 480; load average at start "
              f"{out['load_average_at_start'][0]:.1f} (the machine's other users run beside it).", ""]
        for ncam in args.cameras:
            seq_dir = rig(base, ncam)
            r = {"cameras": ncam, "decode_alone": decode_alone(seq_dir, args.frames), "runs": []}
            best_decode = min(v["seconds"] for k, v in r["decode_alone"].items() if k.startswith("threads"))
            variants = [] if args.no_serial else [{"prefetch": False}]
            variants.append({})
            if args.variants:
                from clpfpso.sequence import DECODERS, default_decoder
                variants += [{"helper_nice": 0}, {"helper_nice": 10}, {"queue_depth": 1}, {"queue_depth": 4}]
                variants += [{"decoder": d} for d in DECODERS if d != default_decoder()]
            if args.observe_on_device:
                variants += [{"observe_on_device": True, "prefetch": False}, {"observe_on_device": True}]
            refs = {}
            for kw in variants:
                row, states = track_run(seq_dir, dev, args, **kw)
                kind = bool(kw.get("observe_on_device"))
                refs.setdefault(kind, states)
                row["same_estimates_as_first_run"] = states == refs[kind]  # (of the same observation kind)
                row["end_to_end_over_decode_alone"] = row["loop_seconds"] / best_decode
                r["runs"].append(row)
                print(f"{ncam} cameras {kw or 'pipelined (defaults)'}: {row['end_to_end_fps']:.2f} frames/s end to "
                      f"end ({row['end_to_end_over_decode_alone']:.1f}x decode alone); per frame ms: "
                      f"{fmt_stages(row['seconds_per_frame_by_stage'])}; same estimates "
                      f"{row['same_estimates_as_first_run']}", flush=True)
            out["rigs"].append(r)
            md += [f"## {ncam} cameras", "", "| decode alone | frames/s | CPU ms a frame |", "| --- | --- | --- |"]
            md += [f"| {k} | {v['frames_per_second']:.1f} | {1e3 * v['cpu_seconds_per_frame']:.0f} |"
                   for k, v in r["decode_alone"].items()]
            md += ["", "| frame loop | end to end frames/s | x decode alone (threads, faster decoder) | CPU ms a frame "
                   "(all threads) | per frame ms: decode, observe, track, write (work; wait = tracking thread "
                   "idle) | same estimates |", "| --- | --- | --- | --- | --- | --- |"]
            for row in r["runs"]:
                name = "serial" if row["options"].get("prefetch") is False else \
                    ("pipelined " + ", ".join(f"{k}={v}" for k, v in row["options"].items())).strip()
                md.append(f"| {name} | {row['end_to_end_fps']:.2f} | {row['end_to_end_over_decode_alone']:.1f} | "
                          f"{1e3 * row['cpu_seconds_per_frame']:.0f} | "
                          f"{fmt_stages(row['seconds_per_frame_by_stage'])} | {row['same_estimates_as_first_run']} |")
            md.append("")
        name = f"pipeline-{args.tag + '-' if args.tag else ''}{device_slug(dev)}"
        save_json(name + ".json", out)
        (RESULTS / (name + ".md")).write_text("\n".join(md) + "\n")
        print(f"wrote bench/results/{name}.json and .md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

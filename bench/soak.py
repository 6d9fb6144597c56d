"""Soak benchmark (not in CI): track a long sequence end to end and watch memory and the per-frame write time.

A short synthetic sequence (clpfpso.synth, small images) is played forwards and backwards (ping-pong, so the
motion stays continuous) to ``--frames`` frames and tracked by ``clpfpso.trackers.run.track`` into a result
folder, overlays included, exactly as ``clpfpso track`` would.  Recorded: the process's resident memory (RSS)
and the time of every ``ResultWriter.add`` (CSV rows, frames.jsonl, overlay videos, the periodic report.json),
summarised over windows at the start (from frame 100) and at the end.

    python bench/soak.py                       # 10,000 frames, PF 100 particles, 160x120 images
    python bench/soak.py --frames 3000         # a shorter soak

Writes bench/results/soak-<device>.json and .md.  Target (issue 13): write time per frame flat within 2x from
frame 100 to the end.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import common  # noqa: F401  (sys.path for a checkout: the checkout's kernels, not an installed copy's)

from common import RESULTS, device_slug, environment, save_json, sequence


def rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for ln in fh:
            if ln.startswith("VmRSS:"):
                return int(ln.split()[1]) / 1024.0
    return float("nan")


class _LoopedView:
    """A view played ping-pong to ``n`` frames (0..m-1, m-2..1, 0.., so consecutive frames stay neighbours)."""

    def __init__(self, view, n: int):
        self.v, self.n_frames, self.first = view, n, 0
        self.camera, self.width, self.height = view.camera, view.width, view.height

    def source(self, i: int) -> int:
        m = self.v.n_frames
        k = i % (2 * m - 2) if m > 1 else 0
        return k if k < m else 2 * m - 2 - k

    def read(self, i: int):
        return self.v.read(self.source(i))

    def close(self):
        self.v.close()


def looped(seq, n: int):
    from dataclasses import replace
    views = [_LoopedView(v, n) for v in seq.views]
    masks = [_LoopedView(v, n) for v in seq.mask_views] if seq.mask_views else None
    gt = None
    if seq.ground_truth is not None:
        gt = seq.ground_truth[[views[0].source(i) for i in range(n)]]
    return replace(seq, views=views, mask_views=masks, ground_truth=gt)


def window(xs, a: int, b: int) -> dict:
    w = np.asarray(xs[a:b], float) * 1e3
    return {"frames": [a, a + len(w)], "median_ms": float(np.median(w)), "mean_ms": float(w.mean()),
            "p99_ms": float(np.percentile(w, 99)), "max_ms": float(w.max())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--loop", type=int, default=60, help="frames of the synthetic sequence that is looped")
    ap.add_argument("--width", type=int, default=160)
    ap.add_argument("--height", type=int, default=120)
    ap.add_argument("--particles", type=int, default=100)
    ap.add_argument("--algorithm", default="pf")
    ap.add_argument("--device", default=None)
    ap.add_argument("--no-overlays", action="store_true")
    ap.add_argument("--out", default=None, help="result folder (default: a temporary one, removed)")
    args = ap.parse_args()

    import clpfpso
    from clpfpso import output
    from clpfpso.trackers.run import track
    dev = clpfpso.open_device(args.device)
    seq = looped(clpfpso.load_sequence(sequence("walk", frames=args.loop, width=args.width, height=args.height)),
                 args.frames)
    add_times: list = []
    orig_add = output.ResultWriter.add

    def timed_add(self, *a, **kw):
        t0 = time.perf_counter()
        orig_add(self, *a, **kw)
        add_times.append(time.perf_counter() - t0)
    output.ResultWriter.add = timed_add
    rss: list = []
    t_start = time.perf_counter()

    def progress(done, total, dt, err):
        if done == 1 or done % 100 == 0 or done == total:
            rss.append((done, rss_mb(), time.perf_counter() - t_start))
        if done % 1000 == 0:
            print(f"  {done}/{total} frames, RSS {rss[-1][1]:.0f} MB, {rss[-1][2]:.0f} s", file=sys.stderr)

    tmp = None
    out = args.out
    if out is None:
        tmp = tempfile.TemporaryDirectory(prefix="clpfpso-soak-")
        out = tmp.name
    try:
        res = track(seq, algorithm=args.algorithm, particles=args.particles, device=dev, out=out,
                    working_width=args.width, overlays=not args.no_overlays, progress=progress, prefetch=True)
        sizes = {p.name: p.stat().st_size for p in Path(out).iterdir() if p.is_file()}
    finally:
        output.ResultWriter.add = orig_add
        if tmp is not None:
            tmp.cleanup()
    wall = time.perf_counter() - t_start
    n = len(add_times)
    w = min(500, max(50, n // 20))
    start, end = window(add_times, 100, 100 + w), window(add_times, n - w, n)
    ratio = end["median_ms"] / start["median_ms"]
    rss_at = {f: m for f, m, _ in rss}
    first_rss = next(m for f, m, _ in rss if f >= 100)
    result = {
        "benchmark": "soak", "device": dev.describe(), "environment": environment(),
        "settings": {"frames": args.frames, "looped_sequence_frames": args.loop, "image_size": [args.width, args.height],
                     "algorithm": args.algorithm, "particles": args.particles, "overlays": not args.no_overlays,
                     "cameras": len(seq.cameras)},
        "frames_tracked": len(res.frames), "wall_seconds": wall, "frames_per_second": len(res.frames) / wall,
        "write_ms_start": start, "write_ms_end": end, "write_median_ratio_end_to_start": ratio,
        "rss_mb": {"frame_1": rss[0][1], "frame_100": first_rss, "end": rss[-1][1],
                   "max": max(m for _, m, _ in rss)},
        "rss_mb_every_100_frames": rss_at, "output_bytes": sizes,
        "mean_error_mm": res.error.get("mean_mm"),
        "target": "write time per frame flat within 2x from frame 100 to the end",
        "target_met": bool(ratio <= 2.0),
    }
    name = f"soak-{device_slug(dev)}" + ("" if args.frames == 10_000 else f"-{args.frames}")
    save_json(name + ".json", result)
    md = [f"# Soak: {len(res.frames)} frames on {dev.name} ({'PoCL' if dev.info.is_pocl else dev.platform_name})", "",
          f"{args.algorithm} {args.particles} particles, {len(seq.cameras)} cameras {args.width}x{args.height}, "
          f"a {args.loop}-frame synthetic walk played ping-pong, overlays {'on' if not args.no_overlays else 'off'}; "
          f"{wall:.0f} s wall ({len(res.frames) / wall:.1f} frames/s end to end).", "",
          "| | frames | median ms | mean ms | p99 ms | max ms |", "| --- | --- | --- | --- | --- | --- |"]
    for label, s in (("ResultWriter.add, start", start), ("ResultWriter.add, end", end)):
        md.append(f"| {label} | {s['frames'][0]}-{s['frames'][1] - 1} | {s['median_ms']:.2f} | {s['mean_ms']:.2f} | "
                  f"{s['p99_ms']:.2f} | {s['max_ms']:.1f} |")
    md += ["", f"Median write time end / start: {ratio:.2f} (target <= 2: {'met' if ratio <= 2 else 'NOT met'}).",
           f"RSS: {rss[0][1]:.0f} MB at frame 1, {first_rss:.0f} MB at frame 100, {rss[-1][1]:.0f} MB at the end "
           f"(max {result['rss_mb']['max']:.0f} MB).", ""]
    (RESULTS / (name + ".md")).write_text("\n".join(md))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())

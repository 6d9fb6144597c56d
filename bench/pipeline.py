"""End to end: frames/s of the whole ``clpfpso track`` path on synthetic 1920x1080 videos (decode + background
subtraction + edge distance map + tracking + writing results and overlays), with and without overlapping the
host preprocessing of frame i+1 with the device tracking of frame i, and where the time goes.

  python bench/pipeline.py [--device gpu] [--frames 40] [--algorithm pfpso --particles 300 --iterations 10]
"""
from __future__ import annotations

import argparse
import tempfile

import common  # noqa: F401
from common import device_slug, environment, save_json, sequence


def main(argv=None) -> int:
    import clpfpso
    from clpfpso.trackers.run import track
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--algorithm", default="pfpso")
    ap.add_argument("--particles", type=int, default=300)
    ap.add_argument("--iterations", type=int, default=10)
    args = ap.parse_args(argv)
    seq = sequence("walk", frames=args.frames, width=1920, height=1080, seed=0, video=True)
    dev = clpfpso.open_device(args.device)
    out = {"device": dev.describe(), "frames": args.frames, "environment": environment(), "runs": []}
    for prefetch in (False, True):
        with tempfile.TemporaryDirectory() as tmp:
            res = track(seq, algorithm=args.algorithm, particles=args.particles, iterations=args.iterations,
                        device=dev, out=tmp, prefetch=prefetch)
        rep = res.report
        row = {"prefetch": prefetch, "end_to_end_fps": rep["end_to_end_frames_per_second"],
               "tracking_only_fps": rep["time"]["frames_per_second"],
               "seconds_per_frame_by_stage": rep["seconds_per_frame_by_stage"], "error_mm": rep["error"]["mean_mm"]}
        out["runs"].append(row)
        st = ", ".join(f"{k} {1e3 * v:.1f} ms" for k, v in row["seconds_per_frame_by_stage"].items())
        print(f"prefetch={prefetch!s:5}: end-to-end {row['end_to_end_fps']:.2f} frames/s, tracking only "
              f"{row['tracking_only_fps']:.2f} frames/s; per frame: {st}; error {row['error_mm']:.1f} mm")
    save_json(f"pipeline-{device_slug(dev)}.json", out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

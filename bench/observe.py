"""Per-frame observation time: the OpenCV path (clpfpso.observe.Observer) against the device path
(clpfpso.observe_device.DeviceObserver), 4 cameras at 1920x1080 -> 480x270, static backgrounds.

Frames come from a cached synthetic sequence (bench/common.py). Both paths observe the same frames (already
decoded, in memory: decoding is not timed); the device path's time includes the upload of the full-resolution
frames and the read-back of the Observation. Also reports the agreement (silhouette IoU, edge-distance error in
pixels) and the device path's per-stage split from OpenCL profiling events. Writes
bench/results/observe-<device>.json. Usage: python bench/observe.py [--device SPEC] [--frames 6] [--repeat 3]
"""
from __future__ import annotations

import argparse
import os
import time
from collections import defaultdict

import numpy as np

from common import device_slug, environment, save_json, sequence


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default=None)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--repeat", type=int, default=3, help="passes over the frames (the first one warms up)")
    ap.add_argument("--width", type=int, default=1920)
    ap.add_argument("--height", type=int, default=1080)
    ap.add_argument("--stats-every", type=int, default=1)
    a = ap.parse_args(argv)

    import clpfpso
    from clpfpso.launch import record
    from clpfpso.observe_device import DeviceObserver
    from clpfpso.trackers.run import make_observer

    seq = clpfpso.load_sequence(sequence("walk", frames=a.frames, width=a.width, height=a.height))
    frames = [seq.frames(i) for i in range(seq.n_frames)]
    ob = make_observer(seq, 480)
    dev = clpfpso.open_device(a.device)
    do = DeviceObserver(ob, dev, stats_every=a.stats_every)
    t_host, t_dev, iou, err, launches = [], [], [], [], []
    stage = defaultdict(float)
    for rep in range(a.repeat):
        for fr in frames:
            t0 = time.perf_counter()
            o_ref = ob.observe(fr)
            t1 = time.perf_counter()
            with record() as rec:
                o_dev = do.observe(fr)
            t2 = time.perf_counter()
            if rep == 0:
                for c in range(o_ref.n_cameras):
                    s, d = o_ref.silhouettes[c].astype(bool), o_dev.silhouettes[c].astype(bool)
                    iou.append((s & d).sum() / max(1, (s | d).sum()))
                    err.append(float(np.quantile(np.abs(o_ref.edge_dist[c] - o_dev.edge_dist[c]) * ob.d_max, 0.99)))
                continue
            t_host.append(t1 - t0)
            t_dev.append(t2 - t1)
            launches.append(rec.kernels)
            for k in vars(do).values():        # kernel times of this frame from the launches' last events
                ev = getattr(k, "last_event", None)
                if ev is not None:
                    stage[k.label] += (ev.profile.end - ev.profile.start) * 1e-9
    n = len(t_dev)
    res = {"bench": "observe", "device": dev.describe(), "environment": environment(),
           "cameras": len(seq.cameras), "frame_size": [a.width, a.height], "working_size": list(ob.working_size),
           "frames_timed": n, "load_average_1_5_15": list(os.getloadavg()), "stats_every": a.stats_every,
           "host_opencv_ms": {"median": 1e3 * float(np.median(t_host)), "min": 1e3 * float(np.min(t_host))},
           "device_ms": {"median": 1e3 * float(np.median(t_dev)), "min": 1e3 * float(np.min(t_dev))},
           "speedup_median": float(np.median(t_host) / np.median(t_dev)),
           "device_kernel_ms_per_frame_last_launch": {k: 1e3 * v / n for k, v in sorted(stage.items())},
           "kernel_launches_per_frame": int(np.median(launches)),
           "hysteresis_sweeps_last_frame": do.hysteresis_sweeps,
           "agreement": {"silhouette_iou_min": float(np.min(iou)), "edge_dist_err_px_q99_max": float(np.max(err))}}
    p = save_json(f"observe-{device_slug(dev)}.json", res)
    print(f"observe: host OpenCV {res['host_opencv_ms']['median']:.1f} ms/frame, device "
          f"{res['device_ms']['median']:.1f} ms/frame ({res['speedup_median']:.2f}x), IoU >= "
          f"{res['agreement']['silhouette_iou_min']:.4f}, edge dist q99 <= "
          f"{res['agreement']['edge_dist_err_px_q99_max']:.2f} px -> {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Per-frame observation time: the OpenCV path (clpfpso.observe.Observer, its fast path and its reference
``fast=False``) against the device path (clpfpso.observe_device.DeviceObserver), 4 cameras at 1920x1080 ->
480x270, static backgrounds.  ``--host-only`` leaves the device path out.

Frames come from a cached synthetic sequence (bench/common.py). Both paths observe the same frames (already
decoded, in memory: decoding is not timed); the device path's time includes the upload of the full-resolution
frames and the read-back of the Observation. Also reports the agreement (silhouette IoU, edge-distance error in
pixels) and the device path's per-stage split from OpenCL profiling events. Writes
bench/results/observe-<device>.json (observe-host.json with --host-only), with the host paths' time per step
(cProfile, one extra pass each).
Usage: python bench/observe.py [--device SPEC] [--frames 6] [--repeat 3] [--host-only]
"""
from __future__ import annotations

import argparse
import os
import time
from collections import defaultdict

import numpy as np

import common  # noqa: F401  (sys.path for a checkout: the checkout's kernels, not an installed copy's)

from common import device_slug, environment, save_json, sequence


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default=None)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--repeat", type=int, default=3, help="passes over the frames (the first one warms up)")
    ap.add_argument("--width", type=int, default=1920)
    ap.add_argument("--height", type=int, default=1080)
    ap.add_argument("--stats-every", type=int, default=1)
    ap.add_argument("--host-only", action="store_true", help="the OpenCV paths only (fast and reference)")
    a = ap.parse_args(argv)

    import clpfpso
    from clpfpso.launch import record
    from clpfpso.observe_device import DeviceObserver
    from clpfpso.trackers.run import make_observer

    seq = clpfpso.load_sequence(sequence("walk", frames=a.frames, width=a.width, height=a.height))
    frames = [seq.frames(i) for i in range(seq.n_frames)]
    ob = make_observer(seq, 480)
    ob_ref = make_observer(seq, 480, fast=False)
    fast_vs_ref = host_paths(ob, ob_ref, frames, a.repeat)
    if a.host_only:
        res = {"bench": "observe", "device": "host (OpenCV) only", "environment": environment(),
               "cameras": len(seq.cameras), "frame_size": [a.width, a.height], "working_size": list(ob.working_size),
               "load_average_1_5_15": list(os.getloadavg()), "cv2_threads": cv2_threads(), **fast_vs_ref}
        p = save_json("observe-host.json", res)
        print(f"observe: host fast {res['host_fast_ms']['median']:.1f} ms/frame, reference "
              f"{res['host_reference_ms']['median']:.1f} ms/frame -> {p}")
        return 0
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
           "cv2_threads": cv2_threads(), **fast_vs_ref,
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


def cv2_threads() -> int:
    import cv2
    return int(cv2.getNumThreads())


# the Observer methods timed per step (cProfile cumulative seconds), both paths' names for each step
STEPS = {"resize": ("_frames",), "difference": ("_difference_mask", "_difference_mask_fast"),
         "clean-up": ("clean",), "edges": ("edges_for",), "edge distance": ("edge_distance",), "pad": ("pad",)}


def host_paths(fast, ref, frames, repeat: int) -> dict:
    """Fast and reference host observation of the same frames, interleaved (which runs first alternates), then
    one profiled pass each for the per-step split; the agreement of the two (silhouettes and edges bit for bit,
    the largest edge distance difference in pixels)."""
    import cProfile
    import pstats
    times = {"fast": [], "reference": []}
    same, edt_px = True, 0.0
    for rep in range(repeat):
        for k, fr in enumerate(frames):
            order = [("fast", fast), ("reference", ref)][::1 if (k + rep) % 2 else -1]
            outs = {}
            for name, o in order:
                t0 = time.perf_counter()
                outs[name] = o.observe(fr)
                times[name].append(time.perf_counter() - t0)
            a, b = outs["fast"], outs["reference"]
            same &= bool(np.array_equal(a.silhouettes, b.silhouettes) and np.array_equal(a.edges, b.edges))
            edt_px = max(edt_px, float(np.abs(a.edge_dist - b.edge_dist).max()) * ref.d_max)
    warm = len(frames)                      # the first pass warms up
    steps = {}
    for name, o in (("fast", fast), ("reference", ref)):
        pr = cProfile.Profile()
        pr.enable()
        for fr in frames:
            o.observe(fr)
        pr.disable()
        st = pstats.Stats(pr).stats
        steps[name] = {step: 1e3 * sum(v[3] for (f, _, fn), v in st.items() if fn in fns and f.endswith("observe.py"))
                       / len(frames) for step, fns in STEPS.items()}
    ms = {k: {"median": 1e3 * float(np.median(v[warm:] or v)), "min": 1e3 * float(np.min(v))}
          for k, v in times.items()}
    return {"host_fast_ms": ms["fast"], "host_reference_ms": ms["reference"],
            "host_speedup_median": ms["reference"]["median"] / ms["fast"]["median"],
            "host_steps_ms_profiled": steps,
            "host_fast_vs_reference": {"silhouettes_and_edges_identical": same, "edge_dist_max_diff_px": edt_px}}


if __name__ == "__main__":
    raise SystemExit(main())

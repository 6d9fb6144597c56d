"""Trials per hour of ``clpfpso batch`` (clpfpso.batch on a dask LocalCluster) against the number of worker
processes on this machine's device(s), as issue 15 item 5 asks.

  python bench/batch.py [--workers 1,2] [--trials 8] [--frames 20] [--device SPEC] [--pocl-threads N] [--batches 1,4]

Each trial is a small synthetic walk (320x180, 4 cameras, working width 160) tracked with PF-PSO 100 x 5; every
trial is a different seed of the renderer.  For each worker count a LocalCluster is started (its start-up time
is reported apart), warmed by one batch of one trial per worker (kernel builds, imports), and then timed over the
whole batch: trials/h = trials / wall time from submission to the last summary row.  All workers share the
device(s) given (default: every working device, round robin), e.g. 2 processes on a 2-core PoCL CPU;
``--pocl-threads N`` caps each worker's PoCL threads (POCL_MAX_PTHREAD_COUNT), a row "Nw, P threads" apiece.
``--batches 1,4``: each row again with that many trials per task tracked in the same launches
(clpfpso.batch.run_group; ``gpu_batch`` and ``cpu_batch`` both set to it; default 1, one trial per task).
"""
from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import common  # noqa: F401
from common import RESULTS, device_slug, environment, save_json, sequence

# the trackers' defaults (the limb refinement on, batched with the swarm)
TRACK = dict(algorithm="pfpso", particles=100, iterations=5, seed=0, overlays=False)
WIDTH = 160


def main(argv=None) -> int:
    from clpfpso import batch
    from clpfpso.device import open_device, working_devices
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", default="1,2", help="worker counts, comma-separated (default 1,2)")
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--device", default=None, help="device specs, comma-separated, given to the workers round "
                    "robin (default: all working devices)")
    ap.add_argument("--pocl-threads", default="", help="also with POCL_MAX_PTHREAD_COUNT=N per worker: worker "
                    "counts 'W:N,...' (e.g. 2:1 = 2 workers of 1 PoCL thread each)")
    ap.add_argument("--batches", default="1", help="trials per task, comma-separated (default 1)")
    args = ap.parse_args(argv)
    batches = [int(x) for x in args.batches.split(",") if x]
    specs = [d for d in args.device.split(",") if d] if args.device else [i.spec for i in working_devices()]
    dev = open_device(specs[0])
    work = Path(tempfile.mkdtemp(prefix="clpfpso-bench-batch-"))
    trials = work / "trials"
    for k in range(args.trials):
        src = sequence("walk", frames=args.frames, width=320, height=180, seed=100 + k, video=False)
        shutil.copytree(src, trials / f"t{k:02d}")
    res = {"what": "clpfpso batch: trials per hour against worker processes (LocalCluster, processes=True, "
                   "threads_per_worker=1)",
           "trial": {"clip": "walk", "frames": args.frames, "size": [320, 180], "cameras": 4, "working_width": WIDTH,
                     **{k: v for k, v in TRACK.items() if k != "overlays"}},
           "trials": args.trials, "devices": specs, "device": dev.describe(), "environment": environment(),
           "cpu_count": os.cpu_count(), "rows": []}
    runs = [(int(x), None) for x in args.workers.split(",") if x]
    runs += [(int(w), int(t)) for w, t in (x.split(":") for x in args.pocl_threads.split(",") if x)]
    runs = [(n, t, b) for n, t in runs for b in batches]
    for r_i, (n, threads, per_task) in enumerate(runs):
        load = os.getloadavg()[0]
        t0 = time.perf_counter()
        env = {"POCL_MAX_PTHREAD_COUNT": str(threads)} if threads else None
        cluster, client = batch.local_cluster(workers=n, devices=specs, dashboard=":0", env=env)
        startup = time.perf_counter() - t0
        try:
            warm = work / f"warm-{r_i}"
            for k in range(min(n * per_task, args.trials)):  # every worker's first task, at this size
                shutil.copytree(trials / f"t{k:02d}", warm / "in" / f"w{k}")
            batch.run_batch(warm / "in", warm / "out", client=client, track_kw=TRACK, width=WIDTH,
                            gpu_batch=per_task, cpu_batch=per_task)
            out = work / f"out-{r_i}"
            t0 = time.perf_counter()
            rows = batch.run_batch(trials, out, client=client, track_kw=TRACK, width=WIDTH, gpu_batch=per_task,
                                   cpu_batch=per_task)
            wall = time.perf_counter() - t0
        finally:
            client.close()
            cluster.close()
        bad = [r for r in rows if r["status"] != "done"]
        if bad:  # recorded, and the other rows go on (a device that aborts must not cost the rows before it)
            res.setdefault("failed", []).append({"workers": n, "trials_per_task": per_task, "first": bad[0]})
            print(f"{n} worker(s), {per_task} per task: {len(bad)} trial(s) failed: {bad[0]['status']}")
            continue
        fps = [float(r["frames_per_second"]) for r in rows]
        row = {"workers": n, "pocl_threads_per_worker": threads or "default", "trials_per_task": per_task,
               "trials": len(rows), "wall_s": wall, "trials_per_hour": 3600 * len(rows) / wall,
               "cluster_startup_s": startup, "mean_tracking_frames_per_second_per_trial": sum(fps) / len(fps),
               "load_average_1min_before": load}
        res["rows"].append(row)
        print(f"{n} worker(s), PoCL threads {threads or 'default'}, {per_task} per task: {len(rows)} trials in {wall:6.1f} s = {row['trials_per_hour']:7.1f} trials/h "
              f"(cluster start {startup:4.1f} s, tracking {row['mean_tracking_frames_per_second_per_trial']:.1f} "
              f"frames/s per trial, load {load:.2f})")
        write(res, dev, args)  # after every row: a run stopped by a time limit keeps the rows it finished
    shutil.rmtree(work, ignore_errors=True)
    write(res, dev, args)
    return 0


def write(res: dict, dev, args) -> None:
    """bench/results/batch-<device>.json and .md of the rows so far."""
    name = f"batch-{device_slug(dev)}"
    save_json(name + ".json", res)
    if not res["rows"]:
        return
    base = res["rows"][0]["trials_per_hour"]
    lines = [f"# clpfpso batch: trials per hour ({dev.name}, {os.cpu_count()} cores)", "",
             f"{args.trials} trials, each a {args.frames}-frame synthetic walk, 4 cameras 320x180, working width "
             f"{WIDTH}, PF-PSO {TRACK['particles']} x {TRACK['iterations']}; kernels built before timing; cluster "
             f"start-up apart. Workers round robin over: {', '.join(res['devices'])} ({dev.name} first).", "",
             "| workers | PoCL threads each | trials per task | wall (s) | trials/h | vs first row | cluster start (s) | tracking frames/s "
             "per trial | load avg before |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in res["rows"]:
        lines.append(f"| {r['workers']} | {r['pocl_threads_per_worker']} | {r['trials_per_task']} | {r['wall_s']:.1f} | {r['trials_per_hour']:.0f} | "
                     f"{r['trials_per_hour'] / base:.2f}x | {r['cluster_startup_s']:.1f} | "
                     f"{r['mean_tracking_frames_per_second_per_trial']:.1f} | {r['load_average_1min_before']:.2f} |")
    busy = max(r["load_average_1min_before"] for r in res["rows"])
    if busy > (os.cpu_count() or 1):
        lines += ["", f"The 1-minute load average before a row reached {busy:.1f} on {os.cpu_count()} cores: other "
                      "users of the machine, or this benchmark's own earlier rows (the average decays over about a "
                      "minute)."]
    if any(r["trials_per_task"] > 1 for r in res["rows"]):
        lines += ["", "With several trials per task a trial's tracking frames/s counts the lock-step frames, each "
                      "of which advances every trial of the task: B trials at f frames/s each are B f "
                      "sequence-frames/s."]
    for f in res.get("failed", []):
        lines += ["", f"Failed: {f['workers']} worker(s), {f['trials_per_task']} per task: {f['first']['status']}"]
    (RESULTS / (name + ".md")).write_text("\n".join(lines) + "\n")
    print(f"wrote {RESULTS / (name + '.json')} and .md")


if __name__ == "__main__":
    raise SystemExit(main())

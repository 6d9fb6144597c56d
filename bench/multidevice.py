"""Cameras spread over several devices (a DeviceSet, one context per device) vs all cameras on one device:
time per frame of Table 1's PF-PSO and PF rows, as issue 7 asks; here with the devices given (e.g. two
contexts on the same PoCL CPU, or a GPU plus the CPU).

  python bench/multidevice.py --device pocl --device pocl [--frames 8]

Layout "cameras": camera c on device c % D (the paper's one camera per GPU); each evaluation copies the
particle states to every other device and the partial fitness sums back (clpfpso.trackers.multi).
"""
from __future__ import annotations

import argparse

import common  # noqa: F401
from common import environment, save_json, sequence, slug


def main(argv=None) -> int:
    import clpfpso
    from clpfpso.benchmark import time_config
    from clpfpso.device import open_devices
    from clpfpso.trackers.run import make_observer, observe_frame
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", action="append", required=True, help="device spec, repeat for each device")
    ap.add_argument("--frames", type=int, default=8)
    args = ap.parse_args(argv)
    seq = clpfpso.load_sequence(sequence("walk", frames=args.frames, width=1920, height=1080, seed=0))
    observer = make_observer(seq, 480)
    obs = [observe_frame(seq, observer, i) for i in range(seq.n_frames)]
    gt = seq.ground_truth
    body = seq.body
    configs = [("pfpso", 300, 10), ("pf", 3000, 1)]
    layouts = {"1 device": open_devices(args.device[:1]), f"{len(args.device)} devices": open_devices(args.device)}
    out = {"devices": args.device, "frames": seq.n_frames, "environment": environment(), "rows": []}
    for name, ds in layouts.items():
        for a, n, k in configs:
            dev = ds if len(ds) > 1 else ds[0]
            t = time_config(dev, body, observer.cameras, obs, gt, gt[0], a, n, k)
            row = {"layout": name, **t.as_dict()}
            out["rows"].append(row)
            print(f"{name:10s} {a:6s} {n:5d} x {k:2d}: host {t.host_ms:8.2f} ms  error {t.error_mm:5.1f} mm")
    save_json(f"multidevice-{slug('-'.join(args.device))}.json", out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

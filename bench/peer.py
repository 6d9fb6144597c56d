"""Against the open CPU peer: PARSEC bodytrack (C++, annealed particle filter, 4 cameras at 640x480).

Imports the PARSEC sequence with ``clpfpso import-parsec``, then runs our APF with bodytrack's budget
(4000 particles x 5 layers) and our PF-PSO with the same number of fitness evaluations (2000 x 10), and
reports the time per frame on each device given, next to bodytrack's own figures measured on our 2-core
machines (0.11 s per frame with 2 threads, 0.195 s with 1), plus, for our estimates of frames 0 and 1, the IoU
of the projected model with the sequence's foreground masks per camera.

How to read it: bodytrack samples its likelihood sparsely (edge and silhouette terms at a few hundred points
per body part), while our fitness rasterises every pixel of the model in every camera at 640x480, so per
evaluation ours does far more work; the honest comparison is time per frame at equal evaluations, with the
IoU showing both end up on the person. The PARSEC sequence has only 2 frames and no ground truth.

  python bench/peer.py [--device pocl --device gpu] [--parsec ../shared/data/parsec-bodytrack/sequenceB_2]
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import common  # noqa: F401
from common import CACHE, device_slug, environment, save_json

BODYTRACK_2CORE = {"threads_2_s_per_frame": 0.11, "threads_1_s_per_frame": 0.195, "particles": 4000, "layers": 5}


def main(argv=None) -> int:
    import clpfpso
    from clpfpso.parsec import import_parsec
    from clpfpso.trackers import Tracker
    from clpfpso.trackers.run import make_observer, observe_frame
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", action="append", default=None)
    ap.add_argument("--parsec", type=Path,
                    default=common.ROOT.parent / "shared" / "data" / "parsec-bodytrack" / "sequenceB_2")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats of the 2-frame sequence")
    args = ap.parse_args(argv)
    if not args.parsec.is_dir():
        print(f"PARSEC sequence not found at {args.parsec}: nothing to compare")
        return 0
    dst = CACHE / "parsec-sequenceB_2"
    if not (dst / "sequence.json").exists():
        import_parsec(args.parsec, dst)
    seq = clpfpso.load_sequence(dst)
    observer = make_observer(seq, None)  # track at the recorded 640x480, as bodytrack does
    O = [observe_frame(seq, observer, i) for i in range(seq.n_frames)]
    body = seq.body if seq.body is not None else clpfpso.BodyModel.from_joints(seq.init_joints)
    configs = [("apf", 4000, 5), ("pfpso", 2000, 10)]
    out = {"sequence": str(args.parsec), "frames": seq.n_frames, "size": list(observer.working_size),
           "bodytrack_2core": BODYTRACK_2CORE, "environment": environment(), "devices": []}
    for spec in args.device or [None]:
        dev = clpfpso.open_device(spec)
        rows = []
        for a, n, k in configs:
            kw = {"layers": k} if a == "apf" else {"iterations": k}
            times, ious = [], []
            for r in range(args.repeats + 1):  # the first pass warms up (program builds)
                tr = Tracker(body, observer.cameras, algorithm=a, particles=n, seed=r, device=dev,
                             size=observer.working_size, fps=seq.fps, **kw)
                tr.initialize(joints=seq.init_joints)
                for i, o in enumerate(O):
                    tr.fitness.set_observation(o)
                    tr.dev.finish()
                    t0 = time.perf_counter()
                    est = tr.track_frame()
                    dt = time.perf_counter() - t0
                    if r == 0:
                        continue
                    times.append(dt)
                    m = tr.fitness.render(est.state[None].astype(np.float32))[0].astype(bool)
                    s = o.silhouettes.astype(bool)
                    ious.append([(m[c] & s[c]).sum() / max((m[c] | s[c]).sum(), 1) for c in range(len(s))])
            iou = np.asarray(ious).reshape(args.repeats, seq.n_frames, -1).mean(0)
            row = {"algorithm": a, "particles": n, "iterations_or_layers": k, "evaluations": n * k,
                   "s_per_frame_median": float(np.median(times)),
                   "iou_per_frame_camera": iou.tolist(), "iou_mean": float(iou.mean())}
            rows.append(row)
            print(f"{dev.name[:40]:40s} {a:6s} {n} x {k}: {row['s_per_frame_median'] * 1e3:8.1f} ms/frame  "
                  f"IoU {row['iou_mean']:.3f}  (bodytrack 2 threads: {BODYTRACK_2CORE['threads_2_s_per_frame'] * 1e3:.0f} ms)")
        out["devices"].append({"device": dev.describe(), "rows": rows})
        save_json(f"peer-{device_slug(dev)}.json", {**out, "devices": [out["devices"][-1]]})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

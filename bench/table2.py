"""Table 2 of the paper: tracking accuracy (mean and std of the 15-joint error, mm) of PF, PSO, PF-PSO (and
APF, an extra row) at the paper's equal budgets, 5 runs with different seeds, on two synthetic sequences made
from real motion capture (the packaged walk clip and the walk-and-turn motion), 4 cameras, 1920x1080 frames
tracked at 480x270 with the tracker's own background subtraction.

  python bench/table2.py [--device gpu] [--frames 200] [--seeds 5] [--configs all|paper|quick]

Writes bench/results/table2-<device>.json (per run: per-frame errors), table2-<device>.md (the paper's layout,
our numbers beside the paper's), table2-<device>.png (error per frame of the 300x10 / 3000 rows).
Mean = mean over runs of each run's mean per-frame error; std = mean over runs of the per-frame std.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

import common  # noqa: F401
from common import RESULTS, device_slug, environment, observations, save_json, sequence

SEQUENCES = {"walk": "walk", "turn": "turn"}


def main(argv=None) -> int:
    import clpfpso
    from clpfpso.benchmark import PAPER_TABLE2, TABLE2_CONFIGS, track_errors
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--configs", choices=("all", "quick"), default="all")
    ap.add_argument("--width", type=int, default=1920)
    args = ap.parse_args(argv)
    configs = TABLE2_CONFIGS if args.configs == "all" else [("pf", 3000, 1), ("pso", 300, 10),
                                                            ("pfpso", 300, 10), ("apf", 600, 5)]
    dev = clpfpso.open_device(args.device)
    h = args.width * 9 // 16
    out = {"device": dev.describe(), "frames": args.frames, "seeds": args.seeds, "environment": environment(),
           "sequences": {}}
    for sname, clip in SEQUENCES.items():
        t0 = time.perf_counter()
        seq, obs, O = observations(sequence(clip, frames=args.frames, width=args.width, height=h, seed=0), 480)
        print(f"{sname}: {len(O)} frames observed in {time.perf_counter() - t0:.1f} s")
        gt = seq.ground_truth
        body = seq.body if seq.body is not None else clpfpso.BodyModel.from_joints(gt[0])
        rows = []
        for (a, n, k) in configs:
            t0 = time.perf_counter()
            runs = [track_errors(dev, body, obs.cameras, O, gt, gt[0], a, n, k, seed=s) for s in range(args.seeds)]
            R = np.stack(runs)
            row = {"algorithm": a, "particles": n, "iterations": k,
                   "mean_mm": float(np.mean(R.mean(1))), "std_mm": float(np.mean(R.std(1))),
                   "run_means_mm": R.mean(1).tolist(), "max_mm": float(R.max()),
                   "per_frame_mm": R.mean(0).tolist(), "seconds": time.perf_counter() - t0}
            rows.append(row)
            out["sequences"][sname] = rows
            save_json(f"table2-{device_slug(dev)}.json", {**out, "complete": False})  # partial, in case of a stop
            print(f"  {a:6s} {n:5d} x {k:2d}: {row['mean_mm']:6.1f} +- {row['std_mm']:5.1f} mm "
                  f"(runs {', '.join(f'{m:.1f}' for m in row['run_means_mm'])}) {row['seconds']:.1f} s")
        out["sequences"][sname] = rows
    slug = device_slug(dev)
    save_json(f"table2-{slug}.json", {**out, "complete": True})
    # Markdown in the paper's layout
    names = list(out["sequences"])
    lines = [f"Table 2: mean 15-joint error and its std over frames (mm), mean of {args.seeds} seeds, "
             f"{args.frames} frames, 4 cameras, 1920x1080 tracked at 480x270; device {dev.name}; "
             f"{out['environment']['date']}. Paper columns: 39 markers, real sequences (not the same data).", "",
             "| algorithm | #particles | it. | " + " | ".join(f"{s} error | {s} std" for s in names)
             + " | paper Seq.1 error | paper Seq.1 std | paper Seq.2 error | paper Seq.2 std |",
             "|" + "---|" * (3 + 2 * len(names) + 4)]
    for i, (a, n, k) in enumerate(configs):
        cells = [a.upper().replace("PFPSO", "PF-PSO"), str(n), "" if a == "pf" else (f"{k} layers" if a == "apf" else str(k))]
        for s in names:
            r = out["sequences"][s][i]
            cells += [f"{r['mean_mm']:.1f}", f"{r['std_mm']:.1f}"]
        p = PAPER_TABLE2.get((a, n, k))
        cells += [f"{p[0][0]}", f"{p[0][1]}", f"{p[1][0]}", f"{p[1][1]}"] if p else ["", "", "", ""]
        lines.append("| " + " | ".join(cells) + " |")
    md = "\n".join(lines)
    (RESULTS / f"table2-{slug}.md").write_text(md + "\n")
    print(md)
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, axes = plt.subplots(1, len(names), figsize=(12, 4), squeeze=False)
        for ax, s in zip(axes[0], names):
            for r in out["sequences"][s]:
                if (r["algorithm"], r["particles"]) in {("pf", 3000), ("pso", 300), ("pfpso", 300), ("apf", 600)}:
                    ax.plot(r["per_frame_mm"], label=f"{r['algorithm']} {r['particles']}")
            ax.set_title(f"{s}: error per frame (mean of {args.seeds} seeds)")
            ax.set_xlabel("frame")
            ax.set_ylabel("mm")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(RESULTS / f"table2-{slug}.png", dpi=110)
    except ImportError:
        print("matplotlib missing: no plot")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

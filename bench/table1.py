"""Table 1 of the paper: time per frame of PF (1000-4000 particles), PSO and PF-PSO (100-400 particles x 10
iterations), 4 cameras at 480x270, on a synthetic walk sequence, on every device given, with the speedup of
each device over a CPU device of the same run.

  python bench/table1.py --device gpu --device cpu [--frames 12] [--warmup 2] [--tag NAME]

Writes bench/results/table1-<device>.json per device, bench/results/table1-<tag>.md (the paper's layout,
our numbers beside the paper's GTX 590 and Xeon columns) and bench/results/table1-<tag>.png (time vs
particles per algorithm and device). Timing: see clpfpso.benchmark (OpenCL profiling events after warm-up,
median over frames; host wall time recorded too).
"""
from __future__ import annotations

import argparse

import common  # noqa: F401  (sys.path for a checkout)
from common import RESULTS, device_slug, environment, save_json, sequence


def plot(result: dict, path) -> None:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib missing: no plot (pip install clpfpso[bench])")
        return
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for ax, algo in zip(axes, ("pf", "pso", "pfpso")):
        for d in result["devices"]:
            rows = [r for r in d["rows"] if r["algorithm"] == algo]
            ax.plot([r["particles"] for r in rows], [r["device_ms"] for r in rows], "o-", label=d["device"]["name"][:30])
        ax.set_title(algo.upper().replace("PFPSO", "PF-PSO") + (" (x10 it.)" if algo != "pf" else ""))
        ax.set_xlabel("particles")
        ax.set_ylabel("ms per frame")
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    from clpfpso.benchmark import FULL_CONFIGS, SHORT_CONFIGS, markdown_table, run_table
    from clpfpso.device import open_device
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", action="append", default=None, help="device spec (repeatable); default: all working")
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--short", action="store_true", help="only a few configurations")
    ap.add_argument("--tag", default=None, help="name of the combined .md/.png (default: the device slugs)")
    ap.add_argument("--limb-refine", type=int, default=0,
                    help="PSO / PF-PSO limb refinement candidates (0, the default: the paper's algorithms)")
    ap.add_argument("--limb-host", action="store_true",
                    help="the limb refinement's host driver (one round trip per evaluation) instead of refine.cl")
    args = ap.parse_args(argv)
    if not args.device:
        from clpfpso.device import working_devices
        args.device = [i.spec for i in working_devices()]
    seq = sequence("walk", frames=args.frames, width=1920, height=1080, seed=0)
    res = run_table(args.device, seq, SHORT_CONFIGS if args.short else FULL_CONFIGS, warmup=args.warmup,
                    limb_refine=args.limb_refine, limb_on_device=not args.limb_host)
    res["environment"] = environment()
    slugs = []
    for d in res["devices"]:
        s = device_slug(open_device(d["device"]["spec"]))
        slugs.append(s)
        save_json(f"table1-{s}.json", {**{k: v for k, v in res.items() if k != "devices"}, "device": d["device"],
                                        "rows": d["rows"]})
    tag = args.tag or "+".join(slugs)
    md = markdown_table(res)
    head = (f"Table 1 (ms per frame, device time from OpenCL profiling events, median of {res['frames'] - res['warmup']}"
            f" frames after {res['warmup']} warm-up frames; 4 cameras at {res['working_size'][0]}x"
            f"{res['working_size'][1]}; {res['environment']['date']})\n\n")
    (RESULTS / f"table1-{tag}.md").write_text(head + md + "\n")
    print(head + md)
    plot(res, RESULTS / f"table1-{tag}.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

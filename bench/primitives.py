"""Throughput of the device primitives: Philox RNG (numbers/s), float32 scan (elements/s), resampling
(particles/s) and segmented argmin (values/s), per device.

Timing: OpenCL profiling events of the queued kernels (first kernel's start to last kernel's end, so launch
gaps between the kernels of a multi-kernel primitive count), after warm-up runs, median over repeats.
Results are printed as a table and written to bench/results/primitives-<device-slug>.json.

    python bench/primitives.py --device pocl --sizes 1024,65536,1048576
    python bench/primitives.py --device gpu --device cpu --repeats 20
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import platform
import re
import statistics
import sys
from pathlib import Path

import numpy as np

import common  # noqa: F401  (sys.path for a checkout: the checkout's kernels, not an installed copy's)

import clpfpso
from clpfpso import primitives as P

RESULTS = Path(__file__).resolve().parent / "results"


def slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")[:80]


def _span_s(events) -> float:
    events[-1].wait()
    return (events[-1].profile.end - events[0].profile.start) * 1e-9


def _time(run, warmup: int, repeats: int) -> float:
    """Median seconds of run() -> list of events."""
    for _ in range(warmup):
        _span_s(run())
    return statistics.median(_span_s(run()) for _ in range(repeats))


def bench_device(dev, sizes, warmup: int, repeats: int) -> list[dict]:
    rows = []
    rng = np.random.default_rng(0)
    for n in sizes:
        out = dev.empty(4 * n)
        for what, normal in (("uniform", False), ("normal", True)):
            t = _time(lambda: [P.enqueue_flat(dev, out, n, 1234, normal=normal)], warmup, repeats)
            rows.append({"primitive": f"rng_{what}", "n": n, "median_s": t, "rate": n / t, "unit": "numbers/s"})
        x = dev.to_device(rng.random(n, dtype=np.float32))
        sc = P.Scanner(dev, n, np.float32)

        def scan():
            sc.enqueue(x, out)
            return sc.last_events
        t = _time(scan, warmup, repeats)
        rows.append({"primitive": "scan_f32_inclusive", "n": n, "median_s": t, "rate": n / t,
                     "unit": "elements/s", "levels": sc.levels, "work_group_size": sc.work_group_size})
        lw = dev.to_device((rng.standard_normal(n) * 2).astype(np.float32))
        idx = dev.empty(4 * n)
        for scheme in ("systematic", "multinomial"):
            rs = P.Resampler(dev, n, scheme)

            def res(counter=[0]):
                counter[0] += 1
                rs.enqueue(lw, idx, seed=99, counter=counter[0] % (1 << 32))
                return rs.last_events
            t = _time(res, warmup, repeats)
            rows.append({"primitive": f"resample_{scheme}", "n": n, "median_s": t, "rate": n / t,
                         "unit": "particles/s", "kernels": len(rs.last_events)})
        seg = 64
        sa = P.SegmentedArgmin(dev, n, seg)
        ib, vb = dev.empty(4 * sa.n_segments), dev.empty(4 * sa.n_segments)

        def amin():
            sa.enqueue(x, ib, vb)
            return sa.last_events
        t = _time(amin, warmup, repeats)
        rows.append({"primitive": f"argmin_seg{seg}", "n": n, "median_s": t, "rate": n / t, "unit": "values/s"})
    return rows


def print_table(desc: dict, rows: list[dict]) -> None:
    print(f"\n{desc['name']} ({desc['platform']}, {desc['type']}, {desc['compute_units']} CUs)")
    print(f"{'primitive':<24}{'n':>10}{'median':>12}{'rate':>14}  unit")
    for r in rows:
        print(f"{r['primitive']:<24}{r['n']:>10}{r['median_s'] * 1e6:>10.1f}us{r['rate']:>14.3e}  {r['unit']}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", action="append", default=None,
                    help="device spec as for clpfpso.open_device (repeatable; default: best)")
    ap.add_argument("--sizes", default="1024,16384,262144,1048576",
                    help="comma-separated element counts (1 .. 2^22)")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--out-dir", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    try:
        sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    except ValueError:
        ap.error(f"--sizes must be comma-separated integers, got {args.sizes!r}")
    if not sizes or min(sizes) < 1 or max(sizes) > P.MAX_SCAN_LENGTH:
        ap.error(f"--sizes must lie in 1 .. {P.MAX_SCAN_LENGTH}")
    if args.repeats < 1 or args.warmup < 0:
        ap.error("--repeats must be >= 1 and --warmup >= 0")
    args.out_dir.mkdir(parents=True, exist_ok=True)
    for spec in args.device or [None]:
        dev = clpfpso.open_device(spec)
        desc = dev.describe()
        rows = bench_device(dev, sizes, args.warmup, args.repeats)
        print_table(desc, rows)
        doc = {"benchmark": "primitives", "device": desc, "sizes": sizes, "warmup": args.warmup,
               "repeats": args.repeats, "timing": "OpenCL profiling events, first start to last end, median",
               "clpfpso_version": clpfpso.__version__, "host": platform.node(), "python": sys.version.split()[0],
               "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), "results": rows}
        path = args.out_dir / f"primitives-{slug(desc['name'])}.json"
        path.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

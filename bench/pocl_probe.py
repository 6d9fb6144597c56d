"""Which kernel shapes a PoCL build aborts on (issue 11 item 5), each case in a process of its own.

PoCL 5.0 (LLVM 16, built with asserts) aborts in its work-group compiler on our raster kernel
(``Assertion region_entry_barrier != NULL`` in pocl::Kernel::createParallelRegionBefore) while PoCL 3.1
(LLVM 15) runs it; an abort ends the process, so every case runs in a child and the parent reports its exit
status.  Cases:

* ``shape-*``: small kernels with one control-flow shape each around barriers (a branch after a barrier that
  skips a loop of varying trip count and rejoins before the next barrier, the chunk loop of raster.cl with
  barriers in it, the same with the loops' trip counts made constant), checked against numpy;
* ``fitness-*``: the real fitness (fitness_project.cl + raster.cl through FitnessEvaluator) with each work-group
  size, span mode and contour mode, on the work-group raster (``ser0``) and, where it applies, the serial one
  (``ser1``, raster.cl FIT_SERIAL, the CPUs' default since 2026-12-18), checked against the numpy oracle.

``--source raster.cl=PATH`` runs the fitness cases on another copy of a kernel file, and ``--rewrite
constant-trip`` on the rewrite of raster.cl tried against the abort (to compare it with the landed code in one
run).  Usage::

    python bench/pocl_probe.py --device pocl [--source raster.cl=old.cl | --rewrite constant-trip] [--out FILE]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

WG = 16

# One kernel per shape; every one computes out[g] for its group g from a (int) and the scalar arguments, and
# _shape_expect gives the same in numpy.
_SHAPES = {
    # control: a strided loop from the entry, one barrier, a tree reduction
    "plain": r"""
        int acc = 0;
        for (int i = lid; i < n; i += WG) acc += a[i];
        l[lid] = acc;
        REDUCE_AND_WRITE
    """,
    # raster.cl's owner section: after a barrier, a branch that skips a loop of varying trip count and
    # rejoins before the next barrier (the shape pocl's tracker describes for this abort)
    "branch-skips-loop": r"""
        int acc = 0;
        l[lid] = a[lid];
        barrier(CLK_LOCAL_MEM_FENCE);
        if (lid >= 1 && lid <= WG - 2 && a[lid] < n) {
            for (int w = lo; w <= hi; ++w) acc += l[(lid + w) & (WG - 1)];
        }
        barrier(CLK_LOCAL_MEM_FENCE);
        l[lid] = acc;
        REDUCE_AND_WRITE
    """,
    # the same, the condition folded into the loop's bounds (a loop of varying trip count, no branch around it)
    "bounds-not-branch": r"""
        int acc = 0;
        l[lid] = a[lid];
        barrier(CLK_LOCAL_MEM_FENCE);
        const int own = lid >= 1 && lid <= WG - 2 && a[lid] < n;
        const int wl = own ? lo : 1, wh = own ? hi : 0;
        for (int w = wl; w <= wh; ++w) acc += l[(lid + w) & (WG - 1)];
        barrier(CLK_LOCAL_MEM_FENCE);
        l[lid] = acc;
        REDUCE_AND_WRITE
    """,
    # the same with a constant trip count and a masked body
    "constant-trip": r"""
        int acc = 0;
        l[lid] = a[lid];
        barrier(CLK_LOCAL_MEM_FENCE);
        const int own = lid >= 1 && lid <= WG - 2 && a[lid] < n;
        for (int w = 0; w < 8; ++w) acc += (own && w >= lo && w <= hi) ? l[(lid + w) & (WG - 1)] : 0;
        barrier(CLK_LOCAL_MEM_FENCE);
        l[lid] = acc;
        REDUCE_AND_WRITE
    """,
    # raster.cl's chunk loop: barriers inside a loop of uniform, varying trip count; in it a paint section
    # (if / else-if / else, loops of varying trip count in two arms) and an owner section (branch + loop +
    # a bit loop)
    "chunk-loop": r"""
        int acc = 0;
        const int nchunk = (n > 0 && lo <= hi) ? (hi - lo) / (WG - 2) + 1 : 0;
        for (int ci = 0, start = lo; ci < nchunk; ++ci, start += WG - 2) {
            const int x = start - 1 + lid;
            if (x > hi + 1) {
            } else if (x < 0) {
                for (int w = 0; w < (n & 3) + 1; ++w) l[lid] = -1;
            } else {
                l[lid] = 0;
                for (int t = 0; t < (n & 7); ++t) l[lid] += a[(x + t) & 63];
            }
            barrier(CLK_LOCAL_MEM_FENCE);
            if (lid >= 1 && lid <= WG - 2 && x <= hi) {
                for (int w = 0; w <= (n & 3); ++w) {
                    uint o = (uint)(l[lid - 1] ^ l[lid + 1]) + (uint)w;
                    while (o) { acc += 1; o &= o - 1u; }
                }
            }
            barrier(CLK_LOCAL_MEM_FENCE);
        }
        l[lid] = acc;
        REDUCE_AND_WRITE
    """,
    # the chunk loop with every loop between its barriers of constant trip count
    "chunk-loop-constant": r"""
        int acc = 0;
        const int nchunk = (n > 0 && lo <= hi) ? (hi - lo) / (WG - 2) + 1 : 0;
        for (int ci = 0, start = lo; ci < nchunk; ++ci, start += WG - 2) {
            const int x = start - 1 + lid;
            const int paint = x <= hi + 1, outside = x < 0;
            int v = outside ? -1 : 0;
            for (int t = 0; t < 8; ++t) v += (paint && !outside && t < (n & 7)) ? a[(x + t) & 63] : 0;
            if (paint) l[lid] = v;
            barrier(CLK_LOCAL_MEM_FENCE);
            const int own = lid >= 1 && lid <= WG - 2 && x <= hi;
            for (int w = 0; w < 4; ++w) {
                uint o = (own && w <= (n & 3)) ? (uint)(l[lid - 1] ^ l[lid + 1]) + (uint)w : 0u;
                acc += (int)popcount(o);
            }
            barrier(CLK_LOCAL_MEM_FENCE);
        }
        l[lid] = acc;
        REDUCE_AND_WRITE
    """,
}

_SHAPE_PREFIX = r"""
#define WG %d
#define REDUCE_AND_WRITE                                                   \
    barrier(CLK_LOCAL_MEM_FENCE);                                          \
    for (int s = WG / 2; s > 0; s >>= 1) {                                 \
        if (lid < s) l[lid] += l[lid + s];                                 \
        barrier(CLK_LOCAL_MEM_FENCE);                                      \
    }                                                                      \
    if (lid == 0) out[get_group_id(0)] = l[0];
__kernel __attribute__((reqd_work_group_size(WG, 1, 1)))
void shape(__global const int *a, __global int *out, const int n, const int lo, const int hi)
{
    __local int l[WG];
    const int lid = (int)get_local_id(0);
""" % WG


def _popcount(v: int) -> int:
    return bin(v & 0xFFFFFFFF).count("1")


def _shape_expect(name: str, a: np.ndarray, n: int, lo: int, hi: int) -> int:
    """numpy / Python twin of one shape kernel (every group computes the same value)."""
    W = WG
    if name == "plain":
        return int(a[:n].sum())
    if name in ("branch-skips-loop", "bounds-not-branch", "constant-trip"):
        tot = 0
        for lid in range(W):
            if 1 <= lid <= W - 2 and a[lid] < n:
                ws = range(lo, hi + 1) if name != "constant-trip" else [w for w in range(8) if lo <= w <= hi]
                tot += sum(int(a[(lid + w) & (W - 1)]) for w in ws)
        return tot
    # chunk loops
    tot = 0
    nchunk = (hi - lo) // (W - 2) + 1 if (n > 0 and lo <= hi) else 0
    for ci in range(nchunk):
        start = lo + ci * (W - 2)
        col = {}
        for lid in range(W):
            x = start - 1 + lid
            if x > hi + 1:
                continue
            if x < 0:
                col[lid] = -1
            else:
                col[lid] = sum(int(a[(x + t) & 63]) for t in range(n & 7))
        for lid in range(1, W - 1):
            x = start - 1 + lid
            if x > hi:
                continue
            for w in range((n & 3) + 1):
                tot += _popcount((col[lid - 1] ^ col[lid + 1]) + w)
    return tot


def run_shape(dev, name: str) -> str:
    import pyopencl as cl
    src = _SHAPE_PREFIX + _SHAPES[name] + "\n}\n"
    prg = dev.build_source(src, f"shape-{name}")
    rng = np.random.default_rng(7)
    a = rng.integers(0, 64, 64).astype(np.int32)
    groups = 4
    d_a = dev.to_device(a, read_only=True)
    d_out = dev.empty(4 * groups)
    bad = []
    for n, lo, hi in ((37, 2, 5), (0, 3, 1), (5, 0, 40), (63, 4, 4)):
        k = cl.Kernel(prg, "shape")
        k.set_args(d_a, d_out, np.int32(n), np.int32(lo), np.int32(hi))
        cl.enqueue_nd_range_kernel(dev.queue, k, (groups * WG,), (WG,))
        got = dev.from_device(d_out, groups, np.int32)
        want = _shape_expect(name, a, n, lo, hi)
        if not (got == want).all():
            bad.append(f"n={n} lo={lo} hi={hi}: got {got.tolist()} want {want}")
    return "ok" if not bad else "MISMATCH " + "; ".join(bad)


def run_fitness(dev, wg: int, vector_spans: bool, contours: str, serial: bool = False) -> str:
    from clpfpso import reference as ref
    from clpfpso.body import BodyModel
    from clpfpso.camera import Camera
    from clpfpso.fitness import FitnessEvaluator

    W, H = 96, 70
    body = BodyModel()
    cams = [Camera.look_at(f"c{i}", W, H, eye=(3500 * np.cos(a), 3500 * np.sin(a), 1400.0), target=(0, 0, 900),
                           focal_px=0.8 * W) for i, a in enumerate((0.3, 2.4))]
    rng = np.random.default_rng(11)
    n = 9
    x = np.tile(body.neutral_state((0.0, 0.0)), (n, 1))
    x[:, 6:] += rng.uniform(-0.6, 0.6, (n, 20))
    x[:, 3] = rng.uniform(-np.pi, np.pi, n)
    x[:, :3] += rng.normal(0.0, 150.0, (n, 3))
    x = body.clip(x).astype(np.float32)

    class Obs:
        pass

    obs = Obs()
    obs.silhouettes = (rng.random((2, H, W)) < 0.4).astype(np.uint8)
    obs.edge_dist = rng.random((2, H, W)).astype(np.float32)
    ev = FitnessEvaluator(dev, body, cams, (W, H), max_particles=n, work_group_size=wg, vector_spans=vector_spans,
                          contours=contours, serial=serial)
    ev.set_observation(obs)
    got = ev.evaluate(x)
    want = ref.fitness_reference(body, cams, x, obs.silhouettes, obs.edge_dist, w1=ev.w1, w2=ev.w2,
                                 balance=ev.balance, contours=contours)["fitness"]
    err = float(np.abs(got - want).max())
    # a few mask pixels may differ at trapezoid corners by float rounding (tests/tolerances.py); this is a
    # smoke check that the kernel ran and computed the fitness, not the oracle test
    return "ok" if err < 0.05 else f"MISMATCH max |f - oracle| = {err:.3g}"


# The raster rewrite tried against the abort: between two barriers no branch around a loop of varying trip count
# (the word and trapezoid loops run their constant counts, FIT_NWORDS and FIT_NTRAP, and skip inside).  The same
# bits on PoCL 3.1, ~10 % slower there (bench/fused.py --source, 2026-12-17), so it is not the landed code:
# made here from the landed raster.cl, each replacement checked to apply once.
_CONSTANT_TRIP = [
    ("""            if (x > bx1 + 1) {
                /* past the box and its right halo column: nobody reads this slot */
            } else if (x < 0 || x >= cw) {
                for (int w = wlo; w <= whi; ++w) lmask[w * FIT_WG + lid] = 0xffffffffu;  /* outside = model */
#if FIT_RANKS
                for (int k = 0; k < FIT_RANK_BITS; ++k)
                    for (int w = wlo; w <= whi; ++w) lrank[(k * FIT_NWORDS + w) * FIT_WG + lid] = 0u;
#endif
            } else {
                const float xc = (float)x;""",
     """            const int paint = x <= bx1 + 1, outside = x < 0 || x >= cw;
            for (int w = 0; w < FIT_NWORDS; ++w) {
                if (!paint || w < wlo || w > whi) continue;
                lmask[w * FIT_WG + lid] = outside ? 0xffffffffu : 0u;
#if FIT_RANKS
                for (int k = 0; k < FIT_RANK_BITS; ++k) lrank[(k * FIT_NWORDS + w) * FIT_WG + lid] = 0u;
#endif
            }
            {
                const float xc = (float)x;
                const int draw = paint && !outside;"""),
    ("""                for (int w = wlo; w <= whi; ++w) {
                    const uint16 bits = raster_lane_bits(r0, r1, w);""",
     """                for (int w = 0; w < FIT_NWORDS; ++w) {
                    if (!draw || w < wlo || w > whi) continue;
                    const uint16 bits = raster_lane_bits(r0, r1, w);"""),
    ("""    for (int t = 0; t < nvalid; ++t) {
        const uint nw = bl[t] & ~painted;""",
     """    for (int t = 0; t < FIT_NTRAP; ++t) {
        const uint nw = (t < nvalid) ? bl[t] & ~painted : 0u;"""),
    ("""                for (int w = wlo; w <= whi; ++w) lmask[w * FIT_WG + lid] = 0u;
#if FIT_RANKS
                for (int k = 0; k < FIT_RANK_BITS; ++k)
                    for (int w = wlo; w <= whi; ++w) lrank[(k * FIT_NWORDS + w) * FIT_WG + lid] = 0u;
#endif
                for (int t = 0; t < nvalid; ++t) {
                    __local const float *tp""",
     """                for (int t = 0; t < FIT_NTRAP; ++t) {
                    if (!draw || t >= nvalid) continue;
                    __local const float *tp"""),
    ("""            if (lid >= 1 && lid <= FIT_WG - 2 && x <= bx1) {""",
     """            {
                const int own = lid >= 1 && lid <= FIT_WG - 2 && x <= bx1;"""),
    ("""                for (int w = wlo; w <= whi; ++w) {
                    const uint m = lmask[w * FIT_WG + lid];""",
     """                for (int w = 0; w < FIT_NWORDS; ++w) {
                    if (!own || w < wlo || w > whi) continue;
                    const uint m = lmask[w * FIT_WG + lid];"""),
]


def constant_trip_raster(src: str) -> str:
    """raster.cl with the constant-trip rewrite (_CONSTANT_TRIP) applied."""
    for old, new in _CONSTANT_TRIP:
        if src.count(old) != 1:
            raise SystemExit(f"the constant-trip rewrite no longer applies to raster.cl at: {old.strip()[:60]!r}")
        src = src.replace(old, new)
    return src


def cases() -> list[str]:
    out = [f"shape-{s}" for s in _SHAPES]
    for wg in (16, 64):
        for vs in (0, 1):
            for ct in ("outer", "internal", "internal_nonadjacent"):
                out.append(f"fitness-wg{wg}-vs{vs}-{ct}-ser0")
                if vs and ct == "outer":  # the serial raster (raster.cl FIT_SERIAL, the CPUs' default)
                    out.append(f"fitness-wg{wg}-vs{vs}-{ct}-ser1")
    return out


def child(case: str, spec: str, sources: dict[str, str]) -> int:
    import clpfpso.device as device
    if sources:
        orig = device.load_source
        device.load_source = lambda name: Path(sources[name]).read_text() if name in sources else orig(name)
    dev = device.open_device(spec)
    if case.startswith("shape-"):
        msg = run_shape(dev, case[len("shape-"):])
    else:
        _, wg, vs, rest = case.split("-", 3)
        ct, _, ser = rest.rpartition("-")
        msg = run_fitness(dev, int(wg[2:]), bool(int(vs[2:])), ct, serial=ser == "ser1")
    print(msg)
    return 0 if msg == "ok" else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="pocl")
    ap.add_argument("--source", action="append", default=[], help="FILE.cl=PATH: use PATH for FILE.cl")
    ap.add_argument("--rewrite", choices=["constant-trip"], help="run the fitness cases on this rewrite of the "
                    "landed raster.cl (written to a temporary file and passed on as --source)")
    ap.add_argument("--case", help="run one case in this process")
    ap.add_argument("--only", default="", help="comma list of case name prefixes")
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--out", help="JSON file for the results")
    args = ap.parse_args(argv)
    if args.rewrite:
        import tempfile
        from clpfpso.device import load_source
        tmp = Path(tempfile.mkdtemp()) / "raster-constant-trip.cl"
        tmp.write_text(constant_trip_raster(load_source("raster.cl")))
        args.source.append(f"raster.cl={tmp}")
    sources = dict(s.split("=", 1) for s in args.source)
    if args.case:
        return child(args.case, args.device, sources)
    from clpfpso.device import open_device
    desc = open_device(args.device).describe()
    print(f"{desc['name']} | {desc['platform_version']}")
    results = []
    prefixes = [p for p in args.only.split(",") if p]
    for case in cases():
        if prefixes and not any(case.startswith(p) for p in prefixes):
            continue
        cmd = [sys.executable, __file__, "--case", case, "--device", args.device] + \
              [a for s in args.source for a in ("--source", s)]
        t = time.perf_counter()
        try:
            p = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
            rc, text = p.returncode, (p.stdout + p.stderr).strip()
        except subprocess.TimeoutExpired:
            rc, text = "timeout", ""
        lines = [s for s in text.splitlines() if s.strip()]
        what = "ok" if rc == 0 else ("ABORT (SIGABRT)" if rc == -6 else f"rc={rc}")
        detail = "" if rc == 0 else (lines[-1][:240] if lines else "")
        results.append({"case": case, "rc": rc, "status": what, "detail": detail,
                        "seconds": round(time.perf_counter() - t, 1)})
        print(f"{case:42s} {what:16s} {detail}", flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps({"device": desc, "sources": sources, "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

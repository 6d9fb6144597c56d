"""Does the colour term make the fitness rank the truth above the tracker's wrong estimates? (issue 10 item 3)

  python bench/colour_cue.py [--device pocl] [--motions walk,kick] [--no-mismatch] [--w3 0,0.5,1,2]
                             [--seed 0] [--tag NAME]

Per everyday motion (bench/accuracy.py's sequences: --vary-subject subjects, 100 frames at 960x540, tracked
at 480), PF-PSO without the colour term (w3 = 0, the default before it) tracks seed 0; then every 5th frame the
truth (fitted with the tracker's body), the estimate and 16 poses 50 mm from the truth are scored by the
fitness with the colour term at each ``--w3`` (clpfpso.attribution.attribute on the tracker's evaluator; the
colour model is learned as the tracker learns it: from the initial pose at frame 0, clpfpso.appearance.learn).
Reported per motion and weight: at how many of the frames where the estimate is > 50 mm off the truth scores
better (the issue's target is >= 95 %), and at how many frames the truth beats all 16 neighbours (a local
optimum).

This scores the estimates of a tracker without the term, so it asks whether the term would have rejected them;
bench/accuracy.py --set pfpso.w3=... measures the tracker that uses it.

Writes bench/results/colour-cue[-nomismatch][-TAG]-<device>.json and .md.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import common  # noqa: F401  (puts the checkout on sys.path)
from common import RESULTS, device_slug, environment, save_json


def main(argv=None) -> int:
    import clpfpso
    from clpfpso.appearance import learn
    from clpfpso.attribution import attribute
    import accuracy as A
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None)
    ap.add_argument("--motions", default=",".join(A.EVERYDAY))
    ap.add_argument("--no-mismatch", dest="mismatch", action="store_false", default=True)
    ap.add_argument("--w3", default="0,0.5,1,2")
    ap.add_argument("--seed", type=int, default=0, help="tracker seed")
    ap.add_argument("--every", type=int, default=5)
    ap.add_argument("--tag", default="")
    args = ap.parse_args(argv)
    motions = [m.strip() for m in args.motions.split(",") if m.strip()]
    weights = [float(w) for w in args.w3.split(",")]
    dev = clpfpso.open_device(args.device)
    synth_kw = {"fps": 25.0, **({"mismatch": True} if args.mismatch else {})}
    n, k = A.budget_config("pfpso", 3000)
    stem = "-".join(["colour-cue"] + ([] if args.mismatch else ["nomismatch"]) + ([args.tag] if args.tag else [])
                    + [device_slug(dev)])
    out = {"device": dev.describe(), "environment": environment(), "settings": {
        "motions": motions, "w3": weights, "seed": args.seed, "every": args.every, "mismatch": args.mismatch,
        "tracker": f"pfpso {n}x{k}, w3 = 0", "synth_code": A.synth_code_hash()}, "motions": {}}
    for m in motions:
        t0 = time.perf_counter()
        d = A.build_sequence(m, 100, 960, 540, A.subject_index(m, A.EVERYDAY), synth_kw)
        mo = A.Motion(m, d, 480)
        res = A.track_direct(mo, "pfpso", n, k, args.seed, dev, {"w3": 0.0})  # the fitness without the term
        body, init, _, _ = mo.setup(dev, {"w3": 0.0})
        x0 = np.clip(body.fit_state(init), body.lower, body.upper)
        model = learn(body, mo.observer.cameras, x0, mo.obs[0], mo.observer.working_size)
        frames = list(range(0, mo.seq.n_frames, args.every))
        row = {"mean_mm": float(np.nanmean(res.errors)), "subject": A.subject_of(d),
               "pooled_groups": list(model.pooled), "by_w3": {}}
        for w3 in weights:
            r = attribute(mo.seq, body, mo.observer, {"pfpso": np.asarray(res.states)}, frames, device=dev,
                          observations=mo.obs, w3=w3 if w3 > 0 else None, colour_model=model if w3 > 0 else None)
            s = r["summary"]
            run = s["runs"]["pfpso"]
            far = np.asarray(r["runs"]["pfpso"][0]["error_mm"]) > 50.0
            better = np.asarray(r["truth"]["f"]) < np.asarray(r["runs"]["pfpso"][0]["f_est"])
            local = np.all(np.asarray(r["truth"]["f"])[:, None] < np.asarray(r["truth"]["f_neighbours"]), axis=1)
            row["by_w3"][str(w3)] = {"far_frames": int(far.sum()), "truth_better_far": int((better & far).sum()),
                                     "truth_local_optimum": int(local.sum()), "frames": len(r["frames"]),
                                     "summary": run}
        out["motions"][m] = row
        print(f"{m:8s} mean {row['mean_mm']:6.1f} mm  " + "  ".join(
            f"w3={w}: {v['truth_better_far']}/{v['far_frames']} far, local {v['truth_local_optimum']}/{v['frames']}"
            for w, v in row["by_w3"].items()) + f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
        save_json(f"{stem}.json", out)
    tot = {w: [sum(out["motions"][m]["by_w3"][str(w)][key] for m in motions)
               for key in ("truth_better_far", "far_frames", "truth_local_optimum", "frames")] for w in weights}
    out["total"] = {str(w): dict(zip(("truth_better_far", "far_frames", "truth_local_optimum", "frames"), v))
                    for w, v in tot.items()}
    save_json(f"{stem}.json", out)
    kind = "dressed" if args.mismatch else "no mismatch"
    lines = [f"Colour term on the estimates of PF-PSO {n}x{k} without it ({kind}"
             f", seed {args.seed}, {out['device']['name'] if isinstance(out['device'], dict) else out['device']}):"
             " frames > 50 mm off where the truth scores better / local optimum of 16 neighbours", "",
             "| motion | mean mm | " + " | ".join(f"w3={w}" for w in weights) + " |",
             "|---|---|" + "---|" * len(weights)]
    for m in motions:
        r = out["motions"][m]
        lines.append(f"| {m} | {r['mean_mm']:.1f} | " + " | ".join(
            f"{v['truth_better_far']}/{v['far_frames']}, {v['truth_local_optimum']}/{v['frames']}"
            for v in r["by_w3"].values()) + " |")
    lines.append("| total | | " + " | ".join(f"{a}/{b}, {c}/{d}" for a, b, c, d in tot.values()) + " |")
    (RESULTS / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())

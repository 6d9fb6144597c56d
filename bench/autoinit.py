"""How often the automatic start (clpfpso.autoinit) finds the true pose (issue 12 item 2).

  python bench/autoinit.py [--device gpu] [--motions walk,run,...] [--starts 0,30,60] [--width 480]
                           [--no-mismatch] [--vary-subject] [--tag NAME]

For every motion of the accuracy test set (bench/accuracy.py's cached 960x540 renders, with model mismatch by
default: a body, clothes, prop and rig the tracker's model does not match) and every start frame: the
subject is found from the start frame and the 8 after it with no pose given, exactly as ``clpfpso track``
does without ``init``; reported: the mean 15-joint error of the found pose at the start frame, the pelvis
error, whether the heading is within 45 degrees, the time, and the share of starts within 60 mm (the issue's
target: >= 95 %) and within 100 mm, and per start whether a miss is the search's or the fitness's (the truth,
fitted with the body the start was tracked with, scored against the found pose at the start frame, as
clpfpso.attribution does for the trackers).  Writes bench/results/autoinit[-TAG]-<device>.json and .md.
Every motion shows subject 0 (one build and outfit: a jacket over wide trousers) unless ``--vary-subject`` gives
each its own, as bench/accuracy.py's ``--vary-subject`` does (skirts, dresses, other builds).
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

import common  # noqa: F401  (puts the checkout on sys.path)
from common import RESULTS, device_slug, environment, save_json


def heading(J) -> float:
    across = J[12] - J[9]  # right hip - left hip; facing = up x across
    return math.atan2(across[0], -across[1])


def start_cause(seq, observer, dev, body, state, s: int) -> dict:
    """Is a found start wrong because of the search or the fitness?  The truth fitted with the body the start
    was tracked with (clpfpso.attribution) against the found state, at the start frame, scored with the
    fitness the automatic start searches with (the two cues, w3 = 0: the colour term's model is learned from
    the start found, so it cannot judge it): ``truth_fitness``, ``found_fitness``, ``truth_fit_mm`` (the fit's
    joint RMS) and
    ``cause`` ("search": the truth fits better, so more search could find it; "fitness": the found pose fits
    at least as well; None without ground truth there)."""
    from clpfpso.attribution import attribute
    runs = np.zeros((s + 1, len(state)))
    runs[s] = state
    att = attribute(seq, body, observer, {"found": runs}, [s], device=dev, n_neighbours=1)
    if not att["frames"]:
        return {"truth_fitness": None, "found_fitness": None, "truth_fit_mm": None, "cause": None}
    ft, fe = att["truth"]["f"][0], att["runs"]["found"][0]["f_est"][0]
    return {"truth_fitness": ft, "found_fitness": fe, "truth_fit_mm": att["truth"]["fit_rms_mm"][0],
            "cause": "search" if ft < fe else "fitness"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default=None)
    ap.add_argument("--motions", default="walk,turn,run,jump,kick,punch,spin,dance_a,dance_b")
    ap.add_argument("--starts", default="0,30,60")
    ap.add_argument("--width", type=int, default=480, help="working width")
    ap.add_argument("--no-mismatch", action="store_true")
    ap.add_argument("--vary-subject", action="store_true",
                    help="each motion its own subject (bench/accuracy.py's --vary-subject: other builds and outfits)")
    ap.add_argument("--tag", default="")
    ap.add_argument("--via-track", action="store_true",
                    help="measure what clpfpso track does: the automatic start, then the body's radii fitted to "
                         "the start frame (shape='auto') and the first tracked frame (PF-PSO 300x10)")
    args = ap.parse_args(argv)
    import accuracy as A
    import clpfpso
    from clpfpso.autoinit import auto_initial_pose
    from clpfpso.output import joint_error
    from clpfpso.trackers.run import make_observer, observe_frame
    dev = clpfpso.open_device(args.device)
    starts = [int(s) for s in args.starts.split(",")]
    rows = []
    motions = args.motions.split(",")
    for m in motions:
        subject = A.subject_index(m, motions) if args.vary_subject else 0
        d = A.build_sequence(m, 100, 960, 540, subject, {"fps": 25.0, "mismatch": not args.no_mismatch})
        seq = clpfpso.load_sequence(d)
        obs = make_observer(seq, args.width)
        gt = np.asarray(seq.ground_truth, float)
        for s in starts:
            t0 = time.perf_counter()
            if args.via_track:
                from types import SimpleNamespace
                res = clpfpso.track(seq, init="auto", frames=(s, s + 1), device=dev, working_width=args.width,
                                    overlays=False)
                r = SimpleNamespace(joints=res.joints[0], fitness=float(res.fitness[0]),
                                    info=res.report["settings"]["auto_init"])
            else:
                first = [observe_frame(seq, obs, i) for i in range(s, min(s + 9, seq.n_frames))]
                r = auto_initial_pose(obs.cameras, first, device=dev, size=obs.working_size, fps=seq.fps, frame=s)
            dt = time.perf_counter() - t0
            err = joint_error(r.joints, gt[s])
            cause = start_cause(seq, obs, dev, res.body if args.via_track else r.body,
                                res.states[0] if args.via_track else r.state, s)
            turn = abs((heading(r.joints) - heading(gt[s]) + math.pi) % (2 * math.pi) - math.pi)
            row = {"motion": m, "start": s, "subject": subject, "error_mm": err, "pelvis_mm": float(np.linalg.norm(r.joints[0] - gt[s][0])),
                   "heading_off_deg": math.degrees(turn), "fitness": r.fitness, "seconds": dt, **cause,
                   "info": r.info}
            rows.append(row)
            print(f"{m:8s} start {s:3d}: {err:6.1f} mm, pelvis {row['pelvis_mm']:5.0f} mm, heading off "
                  f"{row['heading_off_deg']:5.1f} deg, {dt:5.1f} s", file=sys.stderr)
    e = np.array([r["error_mm"] for r in rows])
    summary = {"starts": len(rows), "within_60_mm": float(np.mean(e <= 60)), "within_100_mm": float(np.mean(e <= 100)),
               "mean_error_mm": float(e.mean()), "median_error_mm": float(np.median(e)),
               "heading_within_45_deg": float(np.mean([r["heading_off_deg"] <= 45 for r in rows])),
               "seconds_median": float(np.median([r["seconds"] for r in rows]))}
    missed = [r for r in rows if r["error_mm"] > 60]
    summary["missed_by_cause"] = {c: sum(1 for r in missed if r["cause"] == c) for c in ("search", "fitness", None)}
    name = (f"autoinit{'-nomismatch' if args.no_mismatch else ''}{'-track' if args.via_track else ''}"
            f"{'-' + args.tag if args.tag else ''}-{device_slug(dev)}")
    out = {"environment": environment(), "device": dev.describe(), "mismatch": not args.no_mismatch,
           "vary_subject": bool(args.vary_subject),
           "working_width": args.width, "rows": rows, "summary": summary}
    save_json(f"{name}.json", out)
    what = "the first tracked frame of `clpfpso track` without init" if args.via_track else "the automatic start"
    md = [f"Error of {what} (`bench/autoinit.py`, clpfpso.autoinit) on the accuracy test set (960x540, 4 cameras, "
          f"{'model mismatch' if not args.no_mismatch else 'no mismatch'}, working width {args.width}), device "
          f"{dev.name}: {len(rows)} starts; within 60 mm {100 * summary['within_60_mm']:.0f} %, within 100 mm "
          f"{100 * summary['within_100_mm']:.0f} %, heading within 45 deg {100 * summary['heading_within_45_deg']:.0f} %, "
          f"mean {summary['mean_error_mm']:.1f} mm, median {summary['median_error_mm']:.1f} mm, "
          f"{summary['seconds_median']:.1f} s per start (median).", "",
          f"Of the {len(missed)} starts more than 60 mm off, the fitted truth scores the better fitness at "
          f"{summary['missed_by_cause']['search']} (search: more search could find it) and at most as good at "
          f"{summary['missed_by_cause']['fitness']} (fitness: the found pose fits the frame at least as well); "
          f"f = fitness at the start frame with the body the start was tracked with (0 best), fit = the truth's "
          f"joint RMS after fitting it to that body.", "",
          "| motion | start | error [mm] | pelvis [mm] | heading off [deg] | f found / truth | truth fit [mm] | cause |",
          "|---|---|---|---|---|---|---|---|"]
    fmt = lambda v, spec: "-" if v is None else format(v, spec)  # noqa: E731
    md += [f"| {r['motion']} | {r['start']} | {r['error_mm']:.1f} | {r['pelvis_mm']:.0f} | {r['heading_off_deg']:.0f} | "
           f"{fmt(r['found_fitness'], '.4f')} / {fmt(r['truth_fitness'], '.4f')} | {fmt(r['truth_fit_mm'], '.1f')} | "
           f"{r['cause'] or '-'} |" for r in rows]
    (RESULTS / f"{name}.md").write_text("\n".join(md) + "\n")
    print("\n".join(md[:1]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

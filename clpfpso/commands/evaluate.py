"""``clpfpso evaluate OUT SEQ``: error of OUT/poses.csv against the sequence's ground truth."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def add_arguments(p) -> None:
    p.add_argument("out", help="tracking output folder (with poses.csv) or a poses.csv file")
    p.add_argument("sequence", help="sequence folder with ground truth")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    from clpfpso.commands.checks import add_allow_outside
    add_allow_outside(p)


def evaluate(poses_path, sequence, allow_outside: bool = False) -> dict:
    from clpfpso.errors import InputError
    from clpfpso.output import error_summary, joint_error
    from clpfpso.sequence import Sequence, load_sequence, read_joints_csv
    seq = sequence if isinstance(sequence, Sequence) else load_sequence(sequence, allow_outside=allow_outside)
    if seq.ground_truth is None:
        raise InputError("the sequence has no ground truth", path=seq.path, field="ground_truth")
    p = Path(poses_path)
    if p.is_dir():
        p = p / "poses.csv"
    frames, joints = read_joints_csv(p)
    keep = (frames >= 0) & (frames < len(seq.ground_truth))
    if not keep.any():
        raise InputError("no frame of the poses overlaps the ground truth", path=p)
    dropped = int((~keep).sum())
    if dropped:
        import warnings
        warnings.warn(f"{p}: {dropped} of {len(frames)} frames lie outside the ground truth's frames "
                      f"0..{len(seq.ground_truth) - 1} and are not evaluated", UserWarning, stacklevel=2)
    frames, joints = frames[keep], joints[keep]
    d = np.linalg.norm(joints - seq.ground_truth[frames], axis=-1)  # (frames, 15) mm, NaN where either is absent
    per = {int(f): joint_error(j, seq.ground_truth[f]) for f, j in zip(frames, joints)}
    summary = error_summary(list(per.values()))
    from clpfpso.body import JOINT_NAMES
    per_joint = {name: d[:, k][np.isfinite(d[:, k])] for k, name in enumerate(JOINT_NAMES)}
    per_joint = {k: v for k, v in per_joint.items() if v.size}
    summary["per_joint_mean_mm"] = {k: float(np.mean(v)) for k, v in per_joint.items()}
    summary["per_frame_mm"] = per
    summary["frames_outside_ground_truth"] = dropped
    return summary


def run(args) -> int:
    s = evaluate(args.out, args.sequence, allow_outside=args.allow_outside)
    if args.json:
        print(json.dumps(s, indent=1))
        return 0
    print(f"frames: {s['frames']}  mean {s['mean_mm']:.1f} mm  std {s['std_mm']:.1f} mm  "
          f"median {s['median_mm']:.1f} mm  max {s['max_mm']:.1f} mm")
    for k, v in s["per_joint_mean_mm"].items():
        print(f"  {k:10s} {v:7.1f} mm")
    return 0

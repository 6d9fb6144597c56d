"""Shared pieces of the bench/ scripts: synthetic sequences and their observations, device naming, results.

Nothing here is timed. Sequences are synthesised once into ``bench/.cache`` (ignored by git) and reused.
"""
from __future__ import annotations

import json
import platform
import re
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"
CACHE = HERE / ".cache"
if str(ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))


def slug(text: str) -> str:
    s = re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-").lower()
    return s[:60] or "device"


def device_slug(dev) -> str:
    name = dev.name
    for noise in ("pthread-", "(R)", "(TM)", "Processor", "NVIDIA "):
        name = name.replace(noise, "")
    return slug(f"{'pocl-' if dev.info.is_pocl else ''}{name}-{dev.compute_units}cu")


def sequence(clip: str = "walk", frames: int = 12, width: int = 1920, height: int = 1080, seed: int = 0,
             **kw) -> Path:
    """A cached synthetic sequence folder (rendered by clpfpso.synth, an independent renderer)."""
    from clpfpso.synth import make_sequence
    tag = "-".join([clip, str(frames), f"{width}x{height}", f"s{seed}"] + [f"{k}{v}" for k, v in sorted(kw.items())])
    d = CACHE / tag
    if not (d / "sequence.json").exists():
        t0 = time.perf_counter()
        make_sequence(d, clip=clip, frames=frames, width=width, height=height, seed=seed, **kw)
        print(f"  synthesised {d.name} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return d


def observations(seq_dir, working_width: int = 480, frames=None):
    """(sequence, observer, [Observation per frame]) at the working resolution (host work, not timed)."""
    import clpfpso
    from clpfpso.trackers.run import make_observer, observe_frame
    seq = clpfpso.load_sequence(seq_dir)
    obs = make_observer(seq, working_width)
    idx = range(seq.n_frames) if frames is None else range(*frames)
    return seq, obs, [observe_frame(seq, obs, i) for i in idx]


def start_pose(seq):
    """``(joints, body)`` to start a benchmark's tracker from: the sequence's init joints (else its ground truth
    at the first frame) and its body.json (else the body sized from those joints)."""
    import clpfpso
    init = seq.init_joints if seq.init_joints is not None else seq.ground_truth[0]
    return init, (seq.body if seq.body is not None else clpfpso.BodyModel.from_joints(init))


def add_tracker_arguments(ap, frames: int) -> None:
    """The tracker and timing options the frame-time scripts share (bench/fused.py, bench/kernel_ab.py)."""
    ap.add_argument("--device", default=None)
    ap.add_argument("--algorithm", default="pfpso")
    ap.add_argument("--particles", type=int, default=300)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--frames", type=int, default=frames)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)


def environment() -> dict:
    import pyopencl as cl
    return {"date": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "python": platform.python_version(),
            "pyopencl": cl.VERSION_TEXT, "host": platform.node(), "machine": platform.machine(),
            "processor": platform.processor()}


def save_json(name: str, obj) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    p = RESULTS / name
    p.write_text(json.dumps(obj, indent=1, default=lambda o: o.item() if hasattr(o, "item") else str(o)))
    return p


def median(xs) -> float:
    return float(np.median(np.asarray(xs, float))) if len(xs) else float("nan")

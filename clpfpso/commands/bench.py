"""``clpfpso bench``: a short Table 1 (PF, PSO, PF-PSO time per frame) on this machine's devices."""
from __future__ import annotations

import tempfile
from pathlib import Path


def add_arguments(p) -> None:
    p.add_argument("--device", action="append", default=None, help="device spec (repeatable); default: all working")
    p.add_argument("--frames", type=int, default=8, help="frames per configuration, 2..1000 (default 8)")
    p.add_argument("--full", action="store_true", help="all 12 configurations of the paper's Table 1")


def run(args) -> int:
    from clpfpso.benchmark import FULL_CONFIGS, SHORT_CONFIGS, markdown_table, run_table
    from clpfpso.commands.checks import check_int
    check_int("--frames", args.frames, 2, 1000)  # 2+: the first frame is a warm-up
    from clpfpso.device import working_devices
    from clpfpso.synth import make_sequence
    devices = args.device or [i.spec for i in working_devices()]
    with tempfile.TemporaryDirectory() as tmp:
        seq = Path(tmp) / "walk"
        print(f"synthesising {args.frames} frames (4 cameras, 1920x1080) ...")
        make_sequence(seq, clip="walk", frames=args.frames, width=1920, height=1080, seed=0)
        res = run_table(devices, seq, FULL_CONFIGS if args.full else SHORT_CONFIGS, warmup=min(2, args.frames - 1))
    print()
    print(markdown_table(res))
    return 0

"""``clpfpso import-parsec DIR OUT``: convert a PARSEC bodytrack sequence into a clpfpso sequence folder."""
from __future__ import annotations


def add_arguments(p) -> None:
    p.add_argument("src", metavar="DIR", help="PARSEC bodytrack sequence folder (CAMn/, FGn/, CALIB/, ...)")
    p.add_argument("out", metavar="OUT", help="output sequence folder (created)")
    p.add_argument("--frames", type=int, default=None, help="convert at most this many frames")


def run(args) -> int:
    from clpfpso.commands.checks import check_int, check_out_dir
    from clpfpso.parsec import import_parsec
    check_int("--frames", args.frames, 1)
    check_out_dir(args.out, "OUT")
    from clpfpso.sequence import load_sequence
    out = import_parsec(args.src, args.out, frames=args.frames)
    seq = load_sequence(out)  # validate what was written
    print(f"wrote {out}: {len(seq.cameras)} cameras, {seq.n_frames} frames, masks, init pose at frame "
          f"{seq.init_frame}")
    return 0

"""``clpfpso import-anipose DIR OUT``: one trial of an anipose project or session as a sequence folder."""
from __future__ import annotations


def add_arguments(p) -> None:
    p.add_argument("src", metavar="PROJECT_OR_SESSION_DIR",
                   help="anipose project (config.toml, sessions with videos-raw/) or one session folder")
    p.add_argument("out", metavar="OUT", help="output sequence folder (created; the videos are referenced, not copied)")
    p.add_argument("--trial", metavar="NAME", default=None,
                   help="trial to import: SESSION/NAME or a unique NAME (needed when there are several)")
    p.add_argument("--units", default="mm", help="unit of the calibration's translations (the calibration "
                                                 "board's unit): mm (default), cm, m or a factor to mm")
    p.add_argument("--copy-videos", action="store_true", help="copy the videos into OUT/videos/")


def run(args) -> int:
    from clpfpso.commands.checks import check_out_dir
    from clpfpso.commands.import_pose2sim import _units
    from clpfpso.sequence import load_sequence
    from clpfpso.sessions import import_anipose
    units = _units(args.units)
    check_out_dir(args.out, "OUT")
    out = import_anipose(args.src, args.out, trial=args.trial, units=units, copy_videos=args.copy_videos)
    seq = load_sequence(out, require_init=False)  # validate what was written
    print(f"wrote {out}: trial {seq.meta.get('trial')}, {len(seq.cameras)} cameras ({', '.join(seq.camera_names)}), "
          f"{seq.n_frames} frames at {seq.fps:g} fps")
    return 0

"""``clpfpso import-pose2sim TRIAL OUT``: a Pose2Sim trial (its calibration and ``videos/``) as a sequence folder.

Also holds what ``import-anipose`` shares with it (``add_session_options``, ``run_import``, ``parse_units``)."""
from __future__ import annotations


def add_arguments(p) -> None:
    p.add_argument("src", metavar="TRIAL_DIR", help="Pose2Sim trial or single-trial session folder (videos/, and "
                                                   "calibration/ in it or, in a batch, in its parent)")
    p.add_argument("--calibration", metavar="FILE", default=None,
                   help="calibration file to use (default: the one Pose2Sim would use: the newest *.toml of the "
                        "calibration folder, else its *.qca.txt)")
    add_session_options(p, "m", "m (Pose2Sim's, default), cm, mm or a factor to mm")


def add_session_options(p, units_default: str, units_help: str) -> None:
    p.add_argument("out", metavar="OUT", help="output sequence folder (created; the videos are referenced, not copied)")
    p.add_argument("--units", default=units_default, help=f"unit of the calibration's translations: {units_help}")
    p.add_argument("--copy-videos", action="store_true", help="copy the videos into OUT/videos/")


def run(args) -> int:
    from clpfpso.sessions import import_pose2sim
    return run_import(args, import_pose2sim, calibration=args.calibration)


def run_import(args, importer, **options) -> int:
    """Check OUT and --units, import, validate what was written with load_sequence, and say what it holds."""
    from clpfpso.commands.checks import check_out_dir
    from clpfpso.sequence import load_sequence
    units = parse_units(args.units)
    check_out_dir(args.out, "OUT")
    out = importer(args.src, args.out, units=units, copy_videos=args.copy_videos, **options)
    seq = load_sequence(out, require_init=False, allow_outside=True)  # videos may stay in the session (no copy)
    trial = f"trial {seq.meta['trial']}, " if seq.meta.get("source") == "anipose" else ""
    print(f"wrote {out}: {trial}{len(seq.cameras)} cameras ({', '.join(seq.camera_names)}), {seq.n_frames} frames "
          f"at {seq.fps:g} fps; calibration from {seq.meta.get('calibration')}")
    if not args.copy_videos:
        print("the videos stay in the session folder, outside the sequence folder: give 'clpfpso track' and "
              "'evaluate' --allow-outside for it (or import with --copy-videos)")
    return 0


def parse_units(text):
    """--units text: a unit name or a positive number (checked by calib_import.units_to_mm)."""
    from clpfpso.calib_import import units_to_mm
    try:
        value = float(text)
    except ValueError:
        value = text
    units_to_mm(value)
    return value

"""``clpfpso import-pose2sim TRIAL OUT``: a Pose2Sim trial (its calibration and ``videos/``) as a sequence folder."""
from __future__ import annotations


def add_arguments(p) -> None:
    p.add_argument("src", metavar="TRIAL_DIR", help="Pose2Sim trial or single-trial session folder (videos/, and "
                                                   "calibration/ in it or, in a batch, in its parent)")
    p.add_argument("out", metavar="OUT", help="output sequence folder (created; the videos are referenced, not copied)")
    p.add_argument("--calibration", metavar="FILE", default=None,
                   help="calibration file to use (default: the one Pose2Sim would use: the newest *.toml of the "
                        "calibration folder, else its *.qca.txt)")
    p.add_argument("--units", default="m", help="unit of a TOML calibration's translations: m (Pose2Sim's, "
                                                "default), cm, mm or a factor to mm")
    p.add_argument("--copy-videos", action="store_true", help="copy the videos into OUT/videos/")


def run(args) -> int:
    from clpfpso.commands.checks import check_out_dir
    from clpfpso.sequence import load_sequence
    from clpfpso.sessions import import_pose2sim
    units = _units(args.units)
    check_out_dir(args.out, "OUT")
    out = import_pose2sim(args.src, args.out, calibration=args.calibration, units=units,
                          copy_videos=args.copy_videos)
    seq = load_sequence(out, require_init=False)  # validate what was written
    print(f"wrote {out}: {len(seq.cameras)} cameras ({', '.join(seq.camera_names)}), {seq.n_frames} frames at "
          f"{seq.fps:g} fps; calibration from {seq.meta.get('calibration')}")
    return 0


def _units(text):
    """--units text: a unit name or a positive number (checked by calib_import.units_to_mm)."""
    from clpfpso.calib_import import units_to_mm
    try:
        value = float(text)
    except ValueError:
        value = text
    units_to_mm(value)
    return value

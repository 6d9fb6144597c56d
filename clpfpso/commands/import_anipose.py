"""``clpfpso import-anipose DIR OUT``: one trial of an anipose project or session as a sequence folder."""
from __future__ import annotations


def add_arguments(p) -> None:
    from clpfpso.commands.import_pose2sim import add_session_options
    p.add_argument("src", metavar="PROJECT_OR_SESSION_DIR",
                   help="anipose project (config.toml, sessions with videos-raw/) or one session folder")
    p.add_argument("--trial", metavar="NAME", default=None,
                   help="trial to import: SESSION/NAME or a unique NAME (needed when there are several)")
    add_session_options(p, "mm", "the calibration board's unit: mm (default), cm, m or a factor to mm")


def run(args) -> int:
    from clpfpso.commands.import_pose2sim import run_import
    from clpfpso.sessions import import_anipose
    return run_import(args, import_anipose, trial=args.trial)

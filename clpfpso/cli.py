"""Command line: ``clpfpso <command> ...``.

Each command lives in its own module, which provides ``add_arguments(parser)`` and ``run(args) -> int``;
this file only lists them, so adding a command is one line in ``COMMANDS``.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# (command, module, one-line help)
COMMANDS = [
    ("devices", "clpfpso.commands.devices", "list OpenCL platforms/devices and self-test each"),
    ("demo", "clpfpso.commands.demo", "synthesise a short walk and track it with PF-PSO (the main job)"),
    ("track", "clpfpso.commands.track", "track a sequence folder"),
    ("batch", "clpfpso.commands.batch", "track every sequence folder under a folder on a dask cluster (local by default)"),
    ("evaluate", "clpfpso.commands.evaluate", "error of a poses.csv against a sequence's ground truth"),
    ("bench", "clpfpso.commands.bench", "a short Table 1 (time per frame) on this machine's devices"),
    ("synth", "clpfpso.commands.synth", "render a synthetic 4-camera sequence from real motion capture"),
    ("import-parsec", "clpfpso.commands.import_parsec", "convert a PARSEC bodytrack sequence to a sequence folder"),
    ("import-pose2sim", "clpfpso.commands.import_pose2sim", "convert a Pose2Sim trial (calibration + videos/)"),
    ("import-anipose", "clpfpso.commands.import_anipose", "convert one trial of an anipose project"),
    ("export-calibration", "clpfpso.commands.export_calibration", "a calibration as aniposelib/Pose2Sim TOML or OpenCV"),
    ("export", "clpfpso.commands.export", "a result as TRC/MOT (OpenSim), C3D or BVH (our rig)"),
]


class UserError(Exception):
    """An error whose message is meant for the user (no traceback)."""


def build_parser() -> argparse.ArgumentParser:
    from clpfpso import __version__
    p = argparse.ArgumentParser(prog="clpfpso", description="Multi-camera 3D human pose tracking (PF, PSO, PF-PSO) in OpenCL")
    p.add_argument("--version", action="version", version=f"clpfpso {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name, module, help_ in COMMANDS:
        sp = sub.add_parser(name, help=help_, description=help_)
        sp.set_defaults(_module=module)
        importlib.import_module(module).add_arguments(sp)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_module", None):
        parser.print_help()
        return 2
    # warnings as one line like the errors below, not Python's "file:line: UserWarning:" and a source line
    import warnings
    warnings.formatwarning = lambda message, *_, **__: f"clpfpso {args.command}: warning: " \
        f"{str(message).removeprefix('clpfpso: ')}\n"
    from clpfpso.errors import ClpfpsoError
    # SIGTERM (a scheduler or `kill` stopping the run) ends it like Ctrl-C: files closed, a snapshot kept
    import signal

    def _term(signum, frame):
        raise KeyboardInterrupt
    try:
        old_term = signal.signal(signal.SIGTERM, _term)
    except ValueError:  # not the main thread (an embedding program): leave its handlers alone
        old_term = None
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except (ClpfpsoError, UserError) as e:
        print(f"clpfpso {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"clpfpso {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


if __name__ == "__main__":
    sys.exit(main())

"""``clpfpso batch TRIALS_DIR --out RESULTS [--scheduler tcp://HOST:8786] [--config batch.toml] [track options]``:
every sequence folder under TRIALS_DIR is one task on dask.distributed (clpfpso.batch).

Settings come from the TOML file (``--config``; keys are the long options without ``--``, ``-`` or ``_``
alike, e.g. ``particles = 64``, ``no_overlays = true``, ``set = {motion_gain = 0}``) and from the flags; a
flag given on the command line wins."""
from __future__ import annotations

import argparse
import sys

from clpfpso.commands import checks as C
from clpfpso.commands.track import add_tracking_arguments, check_tracking_arguments, tracking_kwargs

_UNSET = object()  # the default of every option here: "not given", so that the TOML file's value can apply
_NOT_SETTINGS = {"help", "config", "trials", "_module", "_defaults"}


def add_arguments(p) -> None:
    p.add_argument("trials", metavar="TRIALS_DIR", help="folder holding sequence folders (searched recursively)")
    p.add_argument("--out", "-o", default=None, help="results folder: one sub-folder per trial and summary.csv")
    p.add_argument("--config", default=None, metavar="TOML",
                   help="settings file (keys: these long options, e.g. particles = 64); flags win")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a running dask scheduler (tcp://HOST:8786); default: a local cluster, one worker per "
                        "working OpenCL device")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local cluster: N worker processes spread over the working devices (default one per "
                        "device; e.g. 2 on a 2-core CPU device)")
    p.add_argument("--gpu-batch", type=int, default=16, metavar="B",
                   help="trials tracked together in the same launches on a worker whose device is a GPU (default "
                        "16; 1: one trial per task); PSO and PF-PSO only, others run one after the other")
    p.add_argument("--cpu-batch", type=int, default=1, metavar="B",
                   help="the same on a CPU worker (default 1: a CPU device gains nothing from it)")
    p.add_argument("--dashboard", default=":8787", metavar="ADDRESS",
                   help="local cluster: the Dask dashboard's address (default :8787)")
    add_tracking_arguments(p)
    p.add_argument("--frames", default=None, metavar="A:B", help="frames of every trial: " + C.FRAMES_HELP)
    p.add_argument("--no-overlays", action="store_true", help="do not write overlay videos")
    p.add_argument("--init", choices=("given", "auto"), default="given",
                   help="start pose, as in 'clpfpso track --init'")
    p.add_argument("--smooth", type=float, default=None, metavar="HZ",
                   help="also write an offline smoothed result, as in 'clpfpso track --smooth'")
    p.add_argument("--snapshot-every", type=int, default=10, metavar="N",
                   help="save the tracker's state every N frames, from which a lost worker's trial resumes "
                        "(default 10)")
    defaults = {}
    for a in p._actions:  # every option's default -> _UNSET (argparse keeps no record of what was given)
        if a.dest not in _NOT_SETTINGS and a.default is not argparse.SUPPRESS and a.option_strings:
            defaults[a.dest] = a.default
            # an append option (--set) must start from a list or None: None there means "not given"
            a.default = None if isinstance(a, argparse._AppendAction) else _UNSET
    p.set_defaults(_defaults=defaults)
    p.set_defaults(_actions={a.dest: a for a in p._actions if a.dest in defaults})


def read_config(path, actions: dict) -> dict:
    """The TOML file's settings as {dest: value}, each checked against its option's type; an unknown key or a
    value of the wrong type is an InputError naming the file and the key."""
    from pathlib import Path
    from clpfpso.errors import InputError
    try:
        import tomllib
    except ImportError:  # Python < 3.11
        import tomli as tomllib
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as e:
        raise InputError(f"cannot be read: {e.strerror or e}", path=path) from None
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"is not valid TOML: {e}", path=path) from None
    out = {}
    for key, value in data.items():
        dest = key.replace("-", "_")
        a = actions.get(dest)
        if a is None:
            known = ", ".join(sorted(k for k in actions))
            raise InputError(f"unknown setting (known: {known})", path=path, field=key)
        if dest == "set":
            if isinstance(value, dict):
                import json
                value = [f"{k}={json.dumps(v)}" for k, v in value.items()]
            elif not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
                raise InputError("must be a table (set = {motion_gain = 0}) or a list of 'KEY=VALUE' strings",
                                 path=path, field=key)
        elif isinstance(a, argparse._StoreTrueAction):
            if not isinstance(value, bool):
                raise InputError(f"must be true or false, got {value!r}", path=path, field=key)
        elif a.type is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise InputError(f"must be an integer, got {value!r}", path=path, field=key)
        elif a.type is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InputError(f"must be a number, got {value!r}", path=path, field=key)
            value = float(value)
        elif not isinstance(value, str):
            raise InputError(f"must be a string, got {value!r}", path=path, field=key)
        if a.choices is not None and value not in a.choices:
            raise InputError(f"must be one of {', '.join(map(str, a.choices))}, got {value!r}", path=path, field=key)
        out[dest] = value
    return out


def resolve_settings(args) -> None:
    """Fill every option not given on the command line from ``--config``, else its default (in place)."""
    conf = read_config(args.config, args._actions) if args.config else {}
    for dest, default in args._defaults.items():
        value = getattr(args, dest)
        if isinstance(args._actions[dest], argparse._AppendAction):
            # --set KEY=VALUE: the file's entries, then the command line's (a key given in both: the flag's)
            setattr(args, dest, list(conf.get(dest, default or [])) + list(value or []))
        elif value is _UNSET:
            setattr(args, dest, conf.get(dest, default))


def run(args) -> int:
    from clpfpso.errors import InputError
    resolve_settings(args)
    if args.out is None:
        raise InputError("--out is required (on the command line or as 'out' in --config)", field="out")
    check_tracking_arguments(args)
    C.parse_frames(args.frames)
    C.check_positive("--smooth", args.smooth)
    C.check_positive("--snapshot-every", args.snapshot_every)
    C.check_int("--workers", args.workers, 1)
    C.check_int("--gpu-batch", args.gpu_batch, 1)
    C.check_int("--cpu-batch", args.cpu_batch, 1)
    if args.workers is not None and args.scheduler:
        raise InputError("--workers is for the local cluster; with --scheduler your cluster has its own workers",
                         field="workers")
    from clpfpso import batch
    batch.require_dask()
    trials = batch.find_trials(args.trials)
    C.check_out_dir(args.out)
    if args.device and "," in args.device:
        raise InputError("--device takes one device in a batch (each worker tracks on one)", field="device")
    kw = tracking_kwargs(args)
    kw.update(overlays=not args.no_overlays, shape=args.shape, smooth=args.smooth, init=args.init,
              snapshot_every=args.snapshot_every)
    print(f"{len(trials)} trial(s) under {args.trials}", file=sys.stderr)
    progress = batch.TrialProgress(len(trials))
    rows = batch.run_batch(args.trials, args.out, scheduler=args.scheduler, workers=args.workers, track_kw=kw,
                           frames=args.frames, width=args.width, progress=progress, dashboard=args.dashboard,
                           log=lambda text: print(text, file=sys.stderr), gpu_batch=args.gpu_batch,
                           cpu_batch=args.cpu_batch)
    failed = [r for r in rows if r["status"].startswith("error")]
    for r in failed:
        print(f"clpfpso batch: trial {r['trial']}: {r['status']}", file=sys.stderr)
    done = sum(r["status"] == "done" for r in rows)
    skipped = sum(r["status"].startswith("skipped") for r in rows)
    print(f"{done} tracked, {skipped} already done, {len(failed)} failed; summary in "
          f"{args.out}/{batch.SUMMARY_NAME}")
    return 1 if failed else 0

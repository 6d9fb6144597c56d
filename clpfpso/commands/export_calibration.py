"""``clpfpso export-calibration SRC --format toml --out FILE``: a sequence's (or any importable) calibration in
another tool's format: the aniposelib / Pose2Sim TOML, OpenCV FileStorage, or our JSON."""
from __future__ import annotations

FORMATS = ("toml", "opencv", "json")


def add_arguments(p) -> None:
    p.add_argument("src", metavar="SEQ_OR_CALIB", help="a sequence folder (its calibration) or a calibration file "
                                                       "(our JSON, OpenCV, TOML, .qca.txt)")
    p.add_argument("--format", choices=FORMATS, default="toml",
                   help="toml: aniposelib / Pose2Sim (default); opencv: FileStorage (.yml/.xml/.json by --out); "
                        "json: ours")
    p.add_argument("--out", required=True, metavar="FILE", help="file to write")
    p.add_argument("--units", default=None, help="unit to write translations in: mm (default), cm, m (Pose2Sim "
                                                 "wants m) or a factor to mm; not for --format json")
    p.add_argument("--src-units", default=None, help="unit of SRC's translations when it is a TOML / OpenCV file "
                                                     "(default: taken as mm)")
    from clpfpso.commands.checks import add_allow_outside
    add_allow_outside(p)


def run(args) -> int:
    from pathlib import Path

    from clpfpso.calib_import import export_opencv, export_toml, import_calibration
    from clpfpso.camera import save_calibration
    from clpfpso.commands.import_pose2sim import parse_units as _units
    from clpfpso.errors import InputError
    units = _units(args.units) if args.units is not None else None
    src_units = _units(args.src_units) if args.src_units is not None else None
    if args.format == "json" and units not in (None, "mm", 1.0):
        raise InputError("--units: our JSON is in mm", field="--units")
    src = Path(args.src)
    if src.is_dir():
        from clpfpso.sequence import load_sequence
        cams = load_sequence(src, require_init=False, allow_outside=args.allow_outside).cameras
    else:
        cams = import_calibration(src, units=src_units)
    out = Path(args.out)
    if out.is_dir():
        raise InputError("--out is a folder; give a file name", path=out)
    if args.format == "toml":
        export_toml(cams, out, units=units)
    elif args.format == "opencv":
        if out.suffix.lower() not in (".yml", ".yaml", ".xml", ".json"):
            raise InputError("--out for --format opencv must end in .yml, .yaml, .xml or .json", path=out)
        export_opencv(cams, out, units=units)
    else:
        save_calibration(cams, out)
    print(f"wrote {out}: {len(cams)} cameras ({', '.join(c.name for c in cams)}) as {args.format}")
    return 0

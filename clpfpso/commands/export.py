"""``clpfpso export RESULT --format trc|mot|c3d|bvh|viewer|all [--out DIR]``: a tracking result in the formats
biomechanics and animation tools read (OpenSim TRC markers and MOT coordinates, C3D points, a BVH with our own
26-DOF rig), and viewer.html (:mod:`clpfpso.viewer`).  Formats, axes and the handling of gaps: :mod:`clpfpso.export`."""
from __future__ import annotations


def add_arguments(p) -> None:
    p.add_argument("result", help="a folder written by 'clpfpso track' (poses.csv, states.csv, report.json, body.json)")
    p.add_argument("--format", "-f", default="all", metavar="FMT",
                   help="trc, mot, c3d, bvh, viewer, all, or a comma list (default: all); C3D needs "
                        "pip install 'clpfpso[export]'")
    p.add_argument("--out", "-o", default=None, help="output folder (default: the result folder)")
    p.add_argument("--smoothed", action="store_true",
                   help="export the offline-smoothed result (poses_smoothed.csv, from 'track --smooth')")
    p.add_argument("--allow-outside", action="store_true",
                   help="for a result without body.json: accept a tracked sequence's body.json outside its folder")


def _line(fmt: str, s: dict) -> str:
    if fmt == "trc":
        return (f"{s['frames']} frames, {s['markers']} markers (m, Y up); gaps: "
                f"{s['marker_frames_interpolated']} marker-frames interpolated, "
                f"{s['marker_frames_left_empty']} left empty at the ends")
    if fmt == "viewer":
        return f"{s['frames']} frames, {s['cameras']} cameras, {s['bytes'] / 1e6:.2f} MB (open it in a browser)"
    if fmt == "c3d":
        return f"{s['frames']} frames, {s['points']} points (mm, z up); {s['points_missing']} missing (residual -1)"
    text = (f"{s['frames']} frames; gaps: {s['frames_interpolated']} frames interpolated, "
            f"{s['frames_cut']} cut at the ends")
    if fmt == "bvh":
        e = s["bvh_vs_poses_max_mm"]
        text += f"; starts at frame {s['first_frame']}; body: {s['body']}" + (f"; joints vs poses.csv max {e:.3f} mm" if e is not None else "")
    return text


def run(args) -> int:
    from clpfpso.export import export
    done = export(args.result, args.format, out=args.out, smoothed=args.smoothed, allow_outside=args.allow_outside)
    for fmt, s in done.items():
        if fmt != "warnings":
            print(f"{s['path']}: {_line(fmt, s)}")
    return 0

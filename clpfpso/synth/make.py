"""Write a synthetic sequence folder (clpfpso.sequence format) rendered from real motion capture.

Output folder::

    sequence.json        fps, calibration, views, background, body, ground_truth, meta (what was made, how)
    calibration.json     the four cameras (perturbed when calib_error is given: the images use the true ones)
    c1..c4               video ``cN.mp4`` (mp4v) or PNG frames ``cN/%06d.png``
    bg/cN.png            the same scene without the person, with its own sensor noise
    body.json            clpfpso body sized from the mocap skeleton, radii matched to the renderer
                         (not written with ``mismatch``)
    init.csv             with ``mismatch`` only: the 15 joints of frame 0 (sequence.json ``init``)
    joints.csv           ground truth: the 15 joints of every frame (mm, world, z up)

Frames are PNG (lossless, exact) unless the sequence is large: ``video=None`` picks PNG when
``width * height * frames <= AUTO_PNG_PIXELS`` (60 Mpixel: e.g. 200 frames at 640x360 or 30 at 1920x1080)
and video otherwise.  If OpenCV cannot open an mp4v writer the frames fall back to PNG and
``meta.video_fallback`` says so (a warning is printed too).  There is no ``init`` entry: the initial pose is
the ground truth at frame 0.  Same arguments and seed give byte-identical files (PNG output).

Model mismatch (:mod:`clpfpso.synth.mismatch`), each feature drawn from its own stream of the seed and
recorded in ``meta.model_mismatch``: ``shape_jitter`` (body proportions), ``clothing="loose"``, ``prop`` (a
pole or a chair near the path), ``rig_jitter`` (:func:`clpfpso.synth.rig.jittered_rig`, in a larger room).
``mismatch=True`` turns all four on (shape jitter 0.15; an explicit argument still wins) and describes the
sequence as a user's would be: no body.json, an explicit ``init`` (frame 0's joints in init.csv), the ground
truth kept for evaluation.  With none of them the files are exactly those of earlier versions.
"""
from __future__ import annotations

import json
import math
import os
import sys
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from clpfpso.errors import InputError
from clpfpso.synth import deepmimic, mismatch as mm, render, rig

__all__ = ["make_sequence", "AUTO_PNG_PIXELS", "SENSOR_NOISE_DN"]

AUTO_PNG_PIXELS = 60e6
SENSOR_NOISE_DN = 2.5
MISMATCH_SHAPE_JITTER = 0.15
CLOTHING = ("none", "loose")


def _place_occluder(cams, pelvis_xy: np.ndarray, rng) -> render.Occluder:
    """A 0.6 x 0.6 x 1.3 m box on the line from camera c1 to the room centre, as far from c1 as it can be
    while staying 0.3 m clear of the walker's path."""
    size = np.array([600.0, 600.0, 1300.0])
    c1 = np.asarray(cams[0].center[:2])
    clear = 0.5 * math.hypot(size[0], size[1]) + 300.0 + 250.0      # box half-diagonal + gap + body half-width
    for frac in np.linspace(0.6, 0.2, 21):
        c = c1 * frac
        if np.min(np.linalg.norm(pelvis_xy - c, axis=1)) > clear:
            break
    return render.Occluder(center=c, size=size, color=np.array([60.0, 110.0, 150.0]) + rng.normal(0, 10, 3))


def _cast(img: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """``img`` (BGR uint8) with each channel times its gain, rounded and clipped."""
    return np.clip(np.rint(img.astype(np.float32) * gains.astype(np.float32)), 0, 255).astype(np.uint8)


def _written(future) -> None:
    if not future.result():
        raise InputError("OpenCV could not write a PNG frame", field="out")


def make_sequence(out_dir, clip: str = "walk", frames: int = 200, width: int = 1920, height: int = 1080,
                  seed: int = 0, fps: float = 25.0, video: bool | None = None, shadows: bool = False,
                  holes: bool = False, occluder: bool = False, calib_error=None, tsai: bool = False,
                  progress: bool = False, mismatch: bool = False, shape_jitter: float | None = None,
                  clothing: str | None = None, prop: bool | None = None, rig_jitter: bool | None = None,
                  colour_cast: float = 0.0, light_ramp: float = 0.0) -> Path:
    """Render a synthetic 4-camera sequence into ``out_dir`` (created; existing files are overwritten).

    ``clip``: a clip name or a '+'-joined list, e.g. "walk", "cartwheel", "walk+kick+turn"
    (:func:`clpfpso.synth.deepmimic.plan_motion`); ``video``: True (mp4v), False (PNG) or None (auto, module
    docstring); ``shadows``: a soft dark blob on the floor under the person; ``holes``: a few
    background-coloured patches on the torso and thighs each frame (silhouette holes); ``occluder``: a static
    box between camera c1 and the subject; ``calib_error``: "5mm", "0.5deg", "5mm,0.5deg" or a number (mm),
    applied to the *saved* calibration only; ``tsai``: Tsai-model cameras instead of OpenCV ones.

    Model mismatch (module docstring): ``shape_jitter`` j in [0, 0.5): segment lengths, radii and trunk widths
    scaled by factors in [1 - j, 1 + j]; ``clothing``: "none" or "loose"; ``prop``: a pole or a chair near the
    path; ``rig_jitter``: varied camera heights, distances and aims; ``mismatch``: all of these (None = the
    mismatch default: 0.15, "loose", True, True; otherwise 0, "none", False, False), no body.json, an ``init``
    entry.  ``colour_cast`` c in [0, 0.5): each camera's colour response differs, as in a rig of mixed or
    differently white-balanced cameras: its blue, green and red gains are drawn in [1 - c, 1 + c] (the frames
    and that camera's background alike, before the sensor noise); ``light_ramp`` r in (-0.5, 0.5): the light on
    the scene changes by the factor 1 + r from the first frame to the last, linearly (a cloud, a dimmer; the
    backgrounds keep the first frame's light); 0 (the defaults, also with ``mismatch``) leave the files as they
    were.  Returns the folder path.
    """
    frames, width, height = int(frames), int(width), int(height)
    if frames < 1:
        raise InputError(f"must be >= 1, got {frames}", field="frames")
    if width < 16 or height < 16:
        raise InputError(f"image size must be at least 16x16, got {width}x{height}", field="width")
    mismatch = bool(mismatch)
    jitter = (MISMATCH_SHAPE_JITTER if mismatch else 0.0) if shape_jitter is None else float(shape_jitter)
    clothing = ("loose" if mismatch else "none") if clothing is None else str(clothing)
    if clothing not in CLOTHING:
        raise InputError(f"must be one of {', '.join(CLOTHING)}, got {clothing!r}", field="clothing")
    prop = mismatch if prop is None else bool(prop)
    rig_jitter = mismatch if rig_jitter is None else bool(rig_jitter)
    if not 0.0 <= jitter < 0.5:
        raise InputError(f"must be in [0, 0.5), got {jitter!r}", field="shape_jitter")
    if isinstance(colour_cast, bool) or not isinstance(colour_cast, (int, float)) or not 0.0 <= colour_cast < 0.5:
        raise InputError(f"must be a number in [0, 0.5), got {colour_cast!r}", field="colour_cast")
    colour_cast = float(colour_cast)
    if isinstance(light_ramp, bool) or not isinstance(light_ramp, (int, float)) or not -0.5 < light_ramp < 0.5:
        raise InputError(f"must be a number in (-0.5, 0.5), got {light_ramp!r}", field="light_ramp")
    light_ramp = float(light_ramp)
    mm_err, deg_err = rig.parse_calib_error(calib_error)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    mism: dict = {}
    room_half = rig.ROOM_HALF
    if rig_jitter:
        cams, cam_info = rig.jittered_rig(width, height, seed, tsai=tsai)
        room_half = rig.JITTER_ROOM_HALF
        mism |= {"room_half_mm": room_half, "cameras": cam_info}
    else:
        cams = rig.default_rig(width, height, seed, tsai=tsai)
    hum = deepmimic.load_humanoid()
    motion = deepmimic.plan_motion(clip, frames, fps)
    shapes = scales = None
    if jitter > 0:
        scales = mm.draw_shape_scales(np.random.default_rng([int(seed), 0x5CA1E]), jitter)
        hum0, hum = hum, mm.scaled_humanoid(hum, scales)
        lift = mm.floor_offset(hum0, hum, motion.poses)
        motion.poses.height = motion.poses.height + lift
        shapes = mm.scaled_body_shapes(scales)
        shift = [round(float(lift.min()) * 1e3, 1), round(float(lift.max()) * 1e3, 1)]
        mism["shape_scales"] = scales.as_meta() | {"root_height_shift_mm": shift}
    fk = deepmimic.forward_kinematics(hum, motion.poses)
    J = deepmimic.joints15(hum, fk)
    rng = np.random.default_rng([int(seed), 0xB0D1])
    look = render.random_appearance(rng)
    box = _place_occluder(cams, fk["root"][1][:, :2], rng) if occluder else None
    outfit = None
    if clothing == "loose":
        outfit, look = mm.draw_outfit(np.random.default_rng([int(seed), 0xC107]), look)
        mism["outfit"] = outfit.as_meta() | {"colors_bgr": {
            k: [round(float(v), 1) for v in look.colors[k]] for k in ("top", "bottom", "shirt", "trousers")}}
    props = []
    if prop:
        props = [mm.place_prop(np.random.default_rng([int(seed), 0x9409]), J[..., :2], cams, box)]
        mism["prop"] = props[0].info

    if video is None:
        video = width * height * frames > AUTO_PNG_PIXELS
    fallback = None
    writers = {}
    if video:
        for c in cams:
            w = cv2.VideoWriter(str(out / f"{c.name}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), float(fps),
                                (width, height))
            if not w.isOpened():
                fallback = "OpenCV could not open an mp4v VideoWriter; frames were written as PNG"
                for ww in writers.values():
                    ww.release()
                writers = {}
                warnings.warn(f"clpfpso synth: {fallback}", RuntimeWarning, stacklevel=2)
                video = False
                break
            writers[c.name] = w
    png = [cv2.IMWRITE_PNG_COMPRESSION, 1]
    (out / "bg").mkdir(exist_ok=True)
    rooms, banks = [], []
    # per-camera colour response (colour_cast): BGR gains of each camera, from their own stream of the seed
    casts = [np.random.default_rng([int(seed), 0xCA57, k]).uniform(1.0 - colour_cast, 1.0 + colour_cast, 3)
             for k in range(len(cams))] if colour_cast else None
    if casts is not None:
        mism["colour_cast"] = {"range": colour_cast, "gains_bgr": {c.name: [round(float(v), 4) for v in g]
                                                                   for c, g in zip(cams, casts)}}
    for k, c in enumerate(cams):
        room = render.room_image(c, seed, half=room_half)
        crng = np.random.default_rng([int(seed), 0xC0, k])
        bank = render.NoiseBank(width, height, SENSOR_NOISE_DN, crng)
        bg = room.copy()
        render.draw_scene(bg, c, [], look, box, props=props)
        if casts is not None:
            bg = _cast(bg, casts[k])
        cv2.imwrite(str(out / "bg" / f"{c.name}.png"), bank.apply(bg, crng), png)
        rooms.append(room)
        banks.append((bank, crng))
        if not video:
            (out / c.name).mkdir(exist_ok=True)
    lrng = np.random.default_rng([int(seed), 0x11])
    phase = lrng.uniform(0, 2 * math.pi)
    gains = 1.0 + 0.015 * np.sin(2 * math.pi * np.arange(frames) / (3.1 * fps) + phase) \
        + lrng.normal(0.0, 0.006, frames)
    if light_ramp:
        gains = gains * (1.0 + light_ramp * np.arange(frames) / max(1, frames - 1))
        mism["light_ramp"] = light_ramp
    hrng = np.random.default_rng([int(seed), 0x401E])
    hole_parts = [n for n, *_ in render.BODY_SHAPES if n in ("chest", "abdomen", "pelvis", "luleg", "ruleg")]
    # PNG encoding of noisy frames is most of the time: encode in threads (cv2 releases the GIL); the bytes
    # do not depend on it
    pool, pending = ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1))), []
    for i in range(frames):
        prims = render.person_primitives(fk, i, shapes)
        hole_pts = []
        if holes:
            by_name = {p[0]: p for p in prims}
            for _ in range(3):
                name, kind, params, _m = by_name[hole_parts[int(hrng.integers(len(hole_parts)))]]
                c0 = params[0] if kind == "ellipsoid" else params[0] + hrng.uniform(0.2, 0.8) * (params[1] - params[0])
                r = (np.linalg.norm(params[1], axis=0).mean() if kind == "ellipsoid" else params[2])
                hole_pts.append((c0 + hrng.normal(0.0, 0.3 * r, 3), hrng.uniform(0.25, 0.45) * r))
        if outfit is not None:
            prims = prims + mm.garment_primitives(fk, i, outfit, scales)
        for k, c in enumerate(cams):
            base = cv2.convertScaleAbs(rooms[k], alpha=float(gains[i]))
            img = base.copy()
            if shadows:
                render.draw_shadow(img, c, fk, i)
            pmask = np.zeros((height, width), np.uint8) if holes else None
            render.draw_scene(img, c, prims, look, box, light_gain=float(gains[i]), person_mask=pmask,
                              props=props)
            if holes:
                hm = np.zeros_like(pmask)
                for p3, r in hole_pts:
                    uv = c.project(p3[None])[0]
                    if np.all(np.isfinite(uv)):
                        rad = c.fx * r / max(float(c.depth(p3[None])[0]), 1.0)
                        cv2.circle(hm, (int(round(uv[0])), int(round(uv[1]))), max(1, int(round(rad))), 255, -1)
                sel = (hm > 0) & (pmask > 0)
                img[sel] = base[sel]
            bank, crng = banks[k]
            if casts is not None:
                img = _cast(img, casts[k])
            img = bank.apply(img, crng)
            if video:
                writers[c.name].write(img)
            else:
                pending.append(pool.submit(cv2.imwrite, str(out / c.name / f"{i:06d}.png"), img, png))
                if len(pending) > 16:                    # bounded: at most ~16 frames in memory
                    _written(pending.pop(0))
        if progress and (i % 25 == 0 or i == frames - 1):
            print(f"  frame {i + 1}/{frames}", file=sys.stderr, flush=True)
    for f in pending:
        _written(f)
    pool.shutdown()
    for w in writers.values():
        w.release()

    from clpfpso.body import BodyModel
    from clpfpso.camera import save_calibration
    from clpfpso.sequence import write_joints_csv
    saved = rig.perturb_cameras(cams, mm_err, deg_err, seed) if (mm_err or deg_err) else cams
    save_calibration(saved, out / "calibration.json")
    if not mismatch:
        radii = render.RENDER_RADII_MM if scales is None else mm.scaled_render_radii(scales)
        BodyModel.from_joints(J[0], radii=radii).save(out / "body.json")
    else:
        write_joints_csv(out / "init.csv", [0], J[:1])
    write_joints_csv(out / "joints.csv", np.arange(frames), J)
    views = [{"camera": c.name, "video": f"{c.name}.mp4"} if video else
             {"camera": c.name, "frames": f"{c.name}/%06d.png"} for c in cams]
    meta = {"generator": "clpfpso synth", "clip": clip, "clip_segments": [
                {"clip": n, "start_s": round(t0, 4), "clip_time_s": round(s0, 4)} for n, t0, s0 in motion.segments],
            "seed": int(seed), "width": width, "height": height, "camera_model": "tsai" if tsai else "opencv",
            "shadows": bool(shadows), "holes": bool(holes), "occluder": None if box is None else {
                "center_mm": [round(float(v), 1) for v in box.center], "size_mm": box.size.tolist()},
            "calibration_error": {"mm": mm_err, "deg": deg_err}, "sensor_noise_dn": SENSOR_NOISE_DN,
            "motion_source": "DeepMimic clips from pybullet 3.2.7 (zlib), see clpfpso/data/PROVENANCE.md"}
    if motion.steering is not None:
        meta["steering"] = motion.steering
    if mism or mismatch:
        meta["model_mismatch"] = {"mismatch": mismatch, "shape_jitter": jitter, "clothing": clothing,
                                  "prop": None, "rig_jitter": bool(rig_jitter), "body_json": not mismatch} | mism
    if fallback:
        meta["video_fallback"] = fallback
    seq = {"fps": float(fps), "calibration": "calibration.json", "views": views,
           "background": {c.name: f"bg/{c.name}.png" for c in cams}}
    if mismatch:
        seq["init"] = {"frame": 0, "joints": "init.csv"}
    else:
        seq["body"] = "body.json"
    seq |= {"ground_truth": "joints.csv", "meta": meta}
    (out / "sequence.json").write_text(json.dumps(seq, indent=2) + "\n", encoding="utf-8")
    return out

"""Silhouette quality of clpfpso.observe on synthetic frames, against the renderer's own person masks.

Renders a few frames of a packaged clip with clpfpso.synth (an independent capsule/ellipsoid renderer), runs
the Observer's background subtraction on them, and reports the IoU, recall and precision of the silhouettes
at the working resolution, per camera. Usage: python bench/silhouettes.py [--frames 8] [--width 1920]
"""
from __future__ import annotations

import argparse
import json

import cv2
import numpy as np

import common  # noqa: F401  (sys.path for a checkout: the checkout's kernels, not an installed copy's)


def truth_and_frames(clip: str, frames: int, width: int, height: int, seed: int):
    from clpfpso.synth import deepmimic, render, rig
    from clpfpso.synth.make import SENSOR_NOISE_DN
    cams = rig.default_rig(width, height, seed)
    hum = deepmimic.load_humanoid()
    motion = deepmimic.plan_motion(clip, frames, 25.0)
    fk = deepmimic.forward_kinematics(hum, motion.poses)
    rng = np.random.default_rng([seed, 0xB0D1])
    look = render.random_appearance(rng)
    bgs, out = {}, []
    for k, c in enumerate(cams):
        room = render.room_image(c, seed)
        bank = render.NoiseBank(width, height, SENSOR_NOISE_DN, np.random.default_rng([seed, 0xC0, k]))
        bg = room.copy()
        render.draw_scene(bg, c, [], look, None)
        bgs[c.name] = bank.apply(bg, np.random.default_rng([seed, 1, k]))
        for i in range(frames):
            img = room.copy()
            m = np.zeros((height, width), np.uint8)
            render.draw_scene(img, c, render.person_primitives(fk, i), look, None, person_mask=m)
            out.append((k, i, bank.apply(img, np.random.default_rng([seed, 2, k, i])), m))
    return cams, bgs, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--width", type=int, default=1920)
    ap.add_argument("--clip", default="walk")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--working-width", type=int, default=480)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    from clpfpso.observe import Observer
    h = int(round(args.width * 9 / 16))
    cams, bgs, items = truth_and_frames(args.clip, args.frames, args.width, h, args.seed)
    obs = Observer(cams, working_width=args.working_width, background=bgs)
    W, H = obs.working_size
    stats = {}
    for k, i, img, m in items:
        frames = [img if j == k else bgs[c.name] for j, c in enumerate(cams)]
        sil = obs.observe(frames).silhouettes[k].astype(bool)
        t = cv2.resize(m, (W, H), interpolation=cv2.INTER_AREA) >= 128
        inter, union = np.count_nonzero(sil & t), np.count_nonzero(sil | t)
        s = stats.setdefault(cams[k].name, [])
        s.append((inter / max(union, 1), inter / max(t.sum(), 1), inter / max(sil.sum(), 1)))
    res = {}
    for name, s in stats.items():
        a = np.array(s)
        res[name] = {"iou": float(a[:, 0].mean()), "recall": float(a[:, 1].mean()), "precision": float(a[:, 2].mean())}
        print(f"{name}: IoU {a[:, 0].mean():.3f}  recall {a[:, 1].mean():.3f}  precision {a[:, 2].mean():.3f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

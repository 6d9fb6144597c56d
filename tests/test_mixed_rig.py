"""A rig that mixes resolutions and aspect ratios (issue 12 item 1): observed and tracked end to end."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

import clpfpso
from clpfpso.camera import load_calibration, save_calibration
from clpfpso.trackers.run import make_observer, observe_frame, track

FRAMES = 6
# camera -> its new full-resolution size: c2 a smaller camera of the same aspect, c3 a taller image (another
# aspect ratio, as a codec that pads or a different camera model gives), c4 as rendered
RESIZE = {"c2": (256, 144), "c3": (320, 212)}


def _resize_view(folder, cam_name, size, frames):
    for i in range(frames):
        p = folder / cam_name / f"{i:06d}.png"
        cv2.imwrite(str(p), cv2.resize(cv2.imread(str(p), cv2.IMREAD_UNCHANGED), size, interpolation=cv2.INTER_AREA))
    bg = folder / "bg" / f"{cam_name}.png"
    if bg.exists():
        cv2.imwrite(str(bg), cv2.resize(cv2.imread(str(bg), cv2.IMREAD_UNCHANGED), size, interpolation=cv2.INTER_AREA))


@pytest.fixture(scope="module")
def rigs(tmp_path_factory):
    """The same 4-camera walk twice: as rendered (320x180 each) and with two cameras' images (and
    calibrations) resized to other sizes."""
    from clpfpso.synth import make_sequence
    base = tmp_path_factory.mktemp("uniform")
    make_sequence(base, clip="walk", frames=FRAMES, width=320, height=180, seed=4, video=False)
    mixed = tmp_path_factory.mktemp("mixed")
    make_sequence(mixed, clip="walk", frames=FRAMES, width=320, height=180, seed=4, video=False)
    meta = json.loads((mixed / "sequence.json").read_text())
    cal = mixed / meta["calibration"]
    cams = load_calibration(cal)
    save_calibration([c.resized(*RESIZE[c.name]) if c.name in RESIZE else c for c in cams], cal)
    for name, size in RESIZE.items():
        _resize_view(mixed, name, size, FRAMES)
    return base, mixed


def test_observer_gives_each_camera_its_own_size(rigs):
    _, mixed = rigs
    seq = clpfpso.load_sequence(mixed)
    obs = make_observer(seq, 160)
    # one scale for all (160 / 320): c2 128x72, c3 160x106
    assert obs.sizes == [(160, 90), (128, 72), (160, 106), (160, 90)]
    assert obs.working_size == (160, 106)
    o = observe_frame(seq, obs, 0)
    assert o.silhouettes.shape == (4, 106, 160) and o.sizes == tuple(obs.sizes)
    assert not o.silhouettes[1, 72:].any() and not o.silhouettes[1, :, 128:].any()  # padding is empty
    assert np.all(o.edge_dist[1, 72:] == 1.0) and o.silhouettes[1].any()


@pytest.mark.parametrize("algorithm", ["pso"])
def test_mixed_rig_tracks_as_well_as_the_uniform_one(dev, rigs, algorithm):
    base, mixed = rigs
    kw = dict(algorithm=algorithm, particles=48, iterations=5, seed=3, device=dev, working_width=160,
              overlays=False, shape="joints")
    a = track(base, **kw)
    b = track(mixed, **kw)
    ea, eb = float(np.mean(a.errors[1:])), float(np.mean(b.errors[1:]))
    print(f"uniform rig {ea:.1f} mm, mixed rig {eb:.1f} mm")
    assert np.all(np.isfinite(b.states)) and np.all(b.fitness < 0.9)
    assert eb < 1.5 * ea + 25.0

"""DeepMimic loader and forward kinematics: skeleton sanity over whole motions, looping, clip validation."""
from __future__ import annotations

import json

import numpy as np
import pytest

from clpfpso.errors import InputError
from clpfpso.synth import deepmimic as D
from clpfpso.synth import quat as Q

IX = {n: i for i, n in enumerate(D.JOINT_NAMES)}
BONES = [("lhip", "lknee"), ("lknee", "lankle"), ("rhip", "rknee"), ("rknee", "rankle"), ("lshoulder", "lelbow"),
         ("lelbow", "lwrist"), ("rshoulder", "relbow"), ("relbow", "rwrist"), ("thorax", "head"),
         ("lhip", "rhip"), ("lshoulder", "rshoulder")]   # (pelvis-thorax bends at the chest joint)


@pytest.fixture(scope="module")
def hum():
    return D.load_humanoid()


@pytest.mark.parametrize("kind, n", [("walk", 63), ("walk", 257), ("turn", 129)])
def test_limb_lengths_constant_and_urdf_scaled(hum, kind, n):
    m = D.plan_motion(kind, n)
    J = D.joints15(hum, D.forward_kinematics(hum, m.poses))
    assert J.shape == (n, 15, 3) and np.all(np.isfinite(J))
    for a, b in BONES:
        L = np.linalg.norm(J[:, IX[a]] - J[:, IX[b]], axis=1)
        assert L.std() < 1e-6 * L.mean(), (a, b)
    # thigh = URDF knee origin 1.686184 * 0.25 m; forearm = wrist origin 1.035788 * 0.25 m
    np.testing.assert_allclose(np.linalg.norm(J[0, IX["lhip"]] - J[0, IX["lknee"]]), 1686.184 * 0.25, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(J[0, IX["relbow"]] - J[0, IX["rwrist"]]), 1035.788 * 0.25, rtol=1e-9)


def test_feet_on_floor_and_stature(hum):
    m = D.plan_motion("walk", 200)
    J = D.joints15(hum, D.forward_kinematics(hum, m.poses))
    ank = J[:, [IX["lankle"], IX["rankle"]], 2]
    # the sole is 50 mm below the ankle joint (URDF foot box): the lower ankle stays near 50 mm
    low = ank.min(axis=1)
    assert 25 < low.min() and low.max() < 110 and 40 < np.median(low) < 80
    head = J[:, IX["head"], 2]
    assert 1530 < np.median(head) < 1640            # stature ~1.58 m of the scaled humanoid
    # z up: head above thorax above pelvis above knees above ankles in every frame
    z = J[..., 2]
    assert np.all(z[:, IX["head"]] > z[:, IX["thorax"]]) and np.all(z[:, IX["thorax"]] > z[:, IX["pelvis"]])
    assert np.all(z[:, IX["pelvis"]] > z[:, [IX["lknee"], IX["rknee"]]].max(axis=1))
    # left is +y of the walker's heading (right-handed, z up)
    h = m.poses.frame[:, 2]
    left = np.stack([-np.sin(h), np.cos(h)], axis=1)
    assert np.all(np.sum((J[:, IX["lhip"], :2] - J[:, IX["rhip"], :2]) * left, axis=1) > 100)


def test_looping_is_continuous_and_moves_on(hum):
    clip = D.packaged_clip("walk")
    T = clip.duration
    eps = 1e-4
    a, b = clip.sample([T - eps]), clip.sample([T + eps])
    assert Q.angle_between(a.local, b.local).max() < 1e-2          # seam closed
    assert abs(a.height[0] - b.height[0]) < 1e-3
    # one cycle moves the walker forward ~1.24 m without turning
    c0, c1 = clip.sample([0.3]).frame[0], clip.sample([0.3 + T]).frame[0]
    assert 1.1 < np.hypot(*(c1[:2] - c0[:2])) < 1.4 and abs(c1[2] - c0[2]) < 0.1
    # the turning clip turns left ~56 degrees per cycle
    turn = D.packaged_clip("turn")
    d = turn.sample([turn.duration]).frame[0] - turn.sample([0.0]).frame[0]
    assert 45 < np.degrees(d[2]) < 65


def test_resampled_motion_is_smooth_and_stays_in_capture_disc(hum):
    m = D.plan_motion("walk", 400, fps=25.0)
    assert len(m.segments) > 1                      # long walks turn
    J = D.joints15(hum, D.forward_kinematics(hum, m.poses))
    acc = np.linalg.norm(np.diff(J, 2, axis=0), axis=-1)           # mm / frame^2
    assert acc.max() < 120                          # no jumps at loop seams or clip switches
    r = np.hypot(J[:, IX["pelvis"], 0], J[:, IX["pelvis"], 1])
    assert r.max() < 1600
    short = D.plan_motion("walk", 60)
    assert len(short.segments) == 1                 # a short walk goes straight through the centre
    Js = D.joints15(hum, D.forward_kinematics(hum, short.poses))
    assert np.hypot(*Js[:, 0, :2].T).min() < 100


def test_clip_validation(tmp_path, hum):
    p = tmp_path / "c.txt"
    p.write_text("{\"Loop\": \"wrap\", \"Frames\": [[0.03, 1, 2]]}")
    with pytest.raises(InputError, match="at least 2 frames"):
        D.load_clip(p, hum)
    p.write_text(json.dumps({"Loop": "wrap", "Frames": [[0.03] + [0.0] * 43] * 3}))
    with pytest.raises(InputError, match="not unit length"):
        D.load_clip(p, hum)
    p.write_text(json.dumps({"Loop": "sometimes", "Frames": []}))
    with pytest.raises(InputError, match="'wrap' or 'none'"):
        D.load_clip(p, hum)
    with pytest.raises(InputError, match="unknown clip"):
        D.plan_motion("dance", 10)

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


# ----- every packaged clip, '+' lists, acrobatics ----------------------------------------------------------
@pytest.mark.parametrize("kind", sorted(set(D.CLIPS) - {"walk", "turn"}))
def test_every_packaged_clip_plans_inside_the_capture_disc(hum, kind):
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")                  # no "reaches ... beyond the capture radius" warning
        m = D.plan_motion(kind, 129, fps=25.0)
    J = D.joints15(hum, D.forward_kinematics(hum, m.poses))
    assert J.shape == (129, 15, 3) and np.all(np.isfinite(J))
    for a, b in BONES:
        L = np.linalg.norm(J[:, IX[a]] - J[:, IX[b]], axis=1)
        assert L.std() < 1e-6 * L.mean(), (kind, a, b)
    assert np.hypot(*m.poses.frame[:, :2].T).max() <= 1.6 + 1e-9
    assert J[..., 2].min() > -30 and J[..., 2].max() < 2500          # on (or, in landings, just into) the floor


@pytest.mark.parametrize("kind", ["backflip", "spin", "cartwheel"])
def test_acrobatics_interpolate_the_root_orientation_without_twists(hum, kind):
    """Between key frames the root turns the short way (heading + tilt interpolate like a slerp of the root
    orientation); the forward axis's yaw, which jumps by up to 180 degrees in a flip, would not."""
    clip = D.packaged_clip(kind)
    t = clip.times
    mid = 0.5 * (t[:-1] + t[1:])

    def q(s):
        p = clip.sample(s)
        return Q.mul(Q.from_axis_angle([0.0, 0.0, 1.0], p.frame[:, 2]), p.tilt)

    qa, qb, qm = q(t[:-1]), q(t[1:]), q(mid)
    err = np.degrees(Q.angle_between(qm, Q.slerp(qa, qb, 0.5)))
    assert err.max() < 5.0, err.max()
    if kind != "spin":                                  # flips: the head goes below the pelvis
        J = D.joints15(hum, D.forward_kinematics(hum, clip.keys))
        assert np.any(J[:, IX["head"], 2] < J[:, IX["pelvis"], 2])


def _speed_and_jerk(hum, m):
    J = D.joints15(hum, D.forward_kinematics(hum, m.poses))
    acc = np.linalg.norm(np.diff(J, 2, axis=0), axis=-1).max(axis=1)        # mm / frame^2, worst joint
    return J, acc


def test_clip_list_plays_in_order_and_is_continuous_at_the_switches(hum):
    m = D.plan_motion("walk+kick+turn", 180, fps=25.0)
    names = [n for n, _, _ in m.segments]
    assert names == ["walk", "kick", "turn"]
    kick = D.packaged_clip("kick")
    (_, t_walk, _), (_, t_kick, s_kick), (_, t_turn, _) = m.segments
    assert s_kick == 0.0 and t_turn - t_kick == pytest.approx(kick.duration)    # a non-looping clip plays once
    assert t_kick == pytest.approx(t_walk + ((179 / 25.0) - kick.duration) / 2)  # looping clips share the rest
    J, acc = _speed_and_jerk(hum, m)
    for t0 in (t_kick, t_turn):
        f = int(round(t0 * 25.0))
        near = acc[max(0, f - 3):f + 3]
        # a hard cut between these poses moves joints by 100s of mm in one frame
        assert near.max() < 150, (t0, near.max())
    # a clip list of one non-looping clip repeats it, blended at each restart
    r = D.plan_motion("kick", 150, fps=25.0)
    n_plays = int(np.ceil((149 / 25.0) / kick.duration))
    assert [n for n, _, _ in r.segments] == ["kick"] * n_plays and all(s == 0.0 for _, _, s in r.segments)
    _, acc = _speed_and_jerk(hum, r)
    for _, t0, _ in r.segments[1:]:
        f = int(round(t0 * 25.0))
        assert acc[max(0, f - 3):f + 3].max() < 150


def test_clip_names_are_checked():
    assert D.parse_clip_list(" walk + kick ") == ["walk", "kick"]
    for bad in ("walk+dance", "", "walk++turn", "Walk"):
        with pytest.raises(InputError, match="clip"):
            D.plan_motion(bad, 10)
    with pytest.raises(InputError, match="does not loop"):
        D.packaged_clip("kick").sample([5.0])
    held = D.packaged_clip("kick").sample([5.0], hold=True)
    end = D.packaged_clip("kick").sample([D.packaged_clip("kick").duration])
    np.testing.assert_allclose(held.local, end.local)


def test_fast_clips_are_steered_round_not_cut(hum):
    m = D.plan_motion("run", 200, fps=25.0)          # 3.6 m/s for 8 s: 28 m of running in a 3.2 m disc
    assert m.steering is not None and abs(m.steering["rate_deg_s"]) > 60
    assert m.steering["max_radius_m"] <= 1.6
    J, acc = _speed_and_jerk(hum, m)
    free = D.packaged_clip("run")
    Jf = D.joints15(hum, D.forward_kinematics(hum, free.sample(np.arange(200) / 25.0)))
    accf = np.linalg.norm(np.diff(Jf, 2, axis=0), axis=-1).max(axis=1)
    assert acc.max() < 1.5 * accf.max()              # a constant extra yaw rate, no kinks
    assert D.plan_motion("dance_b", 60).steering is None      # dancing on the spot needs none

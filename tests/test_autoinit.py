"""The automatic start (clpfpso.autoinit): the subject found from one frame's silhouettes, no pose given."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

import clpfpso
from clpfpso.autoinit import (WALK_CONE_DEG, auto_initial_pose, limb_grid, limb_restarts_from, model_top, scaled_body,
                              settle_start, start_poses, walking_pick, with_lengths, with_radii)
from clpfpso.body import BodyModel
from clpfpso.errors import InputError
from clpfpso.output import joint_error
from clpfpso.trackers.run import make_observer, observe_frame, track

WORK = 240
# a small search, so the test stays fast on 2 cores; the bench-sized defaults search ~7x more
SMALL = dict(headings=12, keep=2, rounds=3, particles=64, finalists=1, radius_scales=(1.0, 1.5), limb_restarts=1,
             restart_rounds=3, restart_passes=1)


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    """A 4-view walk by the synthetic renderer with its init and ground truth removed from sequence.json
    (the ground truth is kept aside as the answer)."""
    from clpfpso.synth import make_sequence
    d = tmp_path_factory.mktemp("autoinit")
    make_sequence(d, clip="walk", frames=6, width=480, height=270, seed=5, video=False)
    gt = clpfpso.load_sequence(d).ground_truth
    meta = json.loads((d / "sequence.json").read_text())
    meta.pop("init", None)
    meta.pop("ground_truth", None)
    (d / "sequence.json").write_text(json.dumps(meta))
    return d, gt


def _heading(J):
    """Facing direction (rad) from the hips: forward = up x (right hip - left hip)... as the body defines it."""
    across = J[12] - J[9]  # rhip - lhip
    return math.atan2(across[0], -across[1])


def test_start_poses_and_scaled_body():
    P = start_poses()
    assert P.shape[1] == 26 and len(P) >= 4
    assert np.all(P[:, 3] == 0) and np.all(P[:, :2] == 0)  # offsets only: heading and position set later
    b = scaled_body(1600.0)
    assert abs(b.stature - 1600.0) < 1e-6
    assert b.radii[0, 0] == pytest.approx(BodyModel().radii[0, 0] * 1600.0 / BodyModel().stature)
    # the start poses are within the body's limits (clipping would silently change them)
    assert np.array_equal(b.clip(P), P)
    # build and stature are searched apart: radii alone, lengths alone
    fat, tall = with_radii(b, 1.5), with_lengths(b, 1.1)
    assert np.allclose(fat.radii, 1.5 * b.radii) and np.allclose(fat.segment_lengths, b.segment_lengths)
    assert np.allclose(tall.radii, b.radii) and np.allclose(tall.segment_lengths, 1.1 * b.segment_lengths)
    assert tall.stature == pytest.approx(1.1 * b.stature)
    # the model's top in the zero pose is its stature (what the hull's top is compared with); raised arms top it
    x = b.neutral_state()
    assert model_top(b, x) == pytest.approx(b.stature)
    up = x.copy()
    up[[10, 11, 14, 15]] = [0.0, 2.7, 0.0, 2.7]   # both shoulders flexed overhead
    assert model_top(b, up) > b.stature + 100.0


def test_walking_pick_takes_the_start_facing_a_walkers_movement():
    """Front or back by the walking direction: only for a subject moving along one start's heading (within
    WALK_CONE_DEG) and against the other's at 0.3 m/s or more; sideways, slow or unseen movement leaves the
    choice to the fitness (None)."""
    body = BodyModel()
    for yaw in (0.3, 2.0, -2.5):
        x = np.array(body.neutral_state(), float)
        x[3] = yaw  # pelvis_yaw, the DOF the rule reads
        facing = _heading(body.joints(x)[0])  # the way the body's hips say it faces, the rule's convention
        assert abs((facing - yaw + math.pi) % (2 * math.pi) - math.pi) < 1e-6
    fps, frames = 25.0, 8
    step = 1000.0 * frames / fps  # mm moved over the followed frames at 1 m/s
    yaws = (0.0, math.pi)
    assert walking_pick([step, 0.0], frames, fps, yaws) == 0
    assert walking_pick([-step, 0.0], frames, fps, yaws) == 1
    assert walking_pick([-step, 0.0], frames, fps, yaws[::-1]) == 0
    assert walking_pick([0.0, step], frames, fps, yaws) is None                 # sideways
    assert walking_pick([0.29 * step, 0.0], frames, fps, yaws) is None          # 0.29 m/s: in place
    assert walking_pick([0.31 * step, 0.0], frames, fps, yaws) == 0
    assert walking_pick(None, frames, fps, yaws) is None                        # no hull at the last frame
    for off, want in ((WALK_CONE_DEG - 1.0, 0), (WALK_CONE_DEG + 1.0, None)):  # the cone's edge
        a = math.radians(off)
        assert walking_pick([step * math.cos(a), step * math.sin(a)], frames, fps, yaws) == want
    # two starts less than 180 degrees apart: the one the movement runs against must face away from it
    assert walking_pick([step, 0.0], frames, fps, (0.0, math.radians(80))) is None
    assert walking_pick([step, 0.0], frames, fps, (0.0, math.radians(100))) == 0


def test_limb_grid_covers_each_range():
    g = limb_grid()
    assert g.shape == (6 * 7 * 3 * 4, 4)
    assert np.all((g > 0) & (g < 1)) and len(np.unique(g, axis=0)) == len(g)
    # cell centres: every DOF's values are evenly spaced, a half step in from either end of its range
    for d, k in enumerate((6, 7, 3, 4)):
        assert np.allclose(np.unique(g[:, d]), (np.arange(k) + 0.5) / k)


def test_limb_restarts_are_each_limbs_best_configurations():
    """With a score that is the distance of each limb to a target configuration, the starts are, limb by limb,
    the base pose with that limb set to the grid's nearest configurations, and nothing else changed."""
    from clpfpso.autoinit import _LIMB_BLOCKS
    from clpfpso.body import LOWER, UPPER
    b = BodyModel()
    rng = np.random.default_rng(3)
    base = b.clip(b.neutral_state() + rng.normal(0, 0.2, 26))
    target = LOWER + rng.uniform(0.1, 0.9, 26) * (UPPER - LOWER)
    span = UPPER - LOWER

    def score(states):
        d = 0.0
        for blk in _LIMB_BLOCKS:
            d = d + np.sum(((states[:, list(blk)] - target[list(blk)]) / span[list(blk)]) ** 2, axis=1)
        return d

    starts = limb_restarts_from(b, score, base, per_limb=3)
    assert len(starts) == 3 * len(_LIMB_BLOCKS)
    g = limb_grid()
    for li, blk in enumerate(_LIMB_BLOCKS):
        lo, hi = LOWER[list(blk)], UPPER[list(blk)]
        want = np.argsort(np.sum((g - (target[list(blk)] - lo) / (hi - lo)) ** 2, axis=1), kind="stable")[:3]
        for j, st in zip(want, starts[3 * li:3 * li + 3]):
            others = np.setdiff1d(np.arange(26), blk)
            assert np.array_equal(st[others], base[others])
            assert np.allclose(st[list(blk)], lo + g[j] * (hi - lo))
    assert limb_restarts_from(b, score, base, per_limb=0) == []


def test_limb_restarts_never_make_the_start_worse(dev, walk):
    """A refined restart replaces a finalist only when it fits better: with one finalist (no front / back
    decision) the start found with restarts fits at least as well as the one found without."""
    d, _ = walk
    seq = clpfpso.load_sequence(d, require_init=False)
    obs = make_observer(seq, WORK)
    o = observe_frame(seq, obs, 0)
    kw = dict(SMALL, headings=6, keep=1, rounds=1, particles=32, radius_scales=(1.0,))
    off = auto_initial_pose(obs.cameras, o, device=dev, size=obs.working_size, **dict(kw, limb_restarts=0))
    on = auto_initial_pose(obs.cameras, o, device=dev, size=obs.working_size, **kw)
    assert len(on.info["finalists"][0]["fitness"]) == len(off.info["finalists"][0]["fitness"]) + 1
    assert on.fitness <= off.fitness


def test_finds_the_subject_without_a_pose(dev, walk):
    d, gt = walk
    seq = clpfpso.load_sequence(d, require_init=False)
    assert seq.init_joints is None and seq.ground_truth is None
    obs = make_observer(seq, WORK)
    r = auto_initial_pose(obs.cameras, [observe_frame(seq, obs, i) for i in range(6)], device=dev,
                          size=obs.working_size, **SMALL)
    err = joint_error(r.joints, gt[0])
    pelvis = float(np.linalg.norm(r.joints[0] - gt[0][0]))
    turn = abs((_heading(r.joints) - _heading(gt[0]) + math.pi) % (2 * math.pi) - math.pi)
    print(f"auto start: {err:.0f} mm mean joint error, pelvis {pelvis:.0f} mm, heading off "
          f"{math.degrees(turn):.0f} deg, stature {r.body.stature:.0f} mm, {r.info}")
    assert pelvis < 120.0 and err < 130.0 and math.degrees(turn) < 60.0
    assert 0.0 <= r.fitness < 1.0 and r.info["stature_source"] == "hull"
    # the height hint sizes the body
    r2 = auto_initial_pose(obs.cameras, observe_frame(seq, obs, 0), device=dev, size=obs.working_size,
                           height_mm=1650.0, headings=6, keep=1, rounds=1, particles=16)
    assert abs(r2.body.stature - 1650.0) < 1e-6 and r2.info["stature_source"] == "height_mm"


def test_track_without_init_starts_automatically(dev, walk, tmp_path):
    d, gt = walk
    res = track(d, algorithm="pso", particles=32, iterations=4, device=dev, working_width=WORK, frames=(0, 2),
                overlays=False, out=tmp_path / "res", shape="joints")
    rep = json.loads((tmp_path / "res" / "report.json").read_text())
    auto = rep["settings"]["auto_init"]
    assert rep["settings"]["init"] == "auto" and "hull_top_mm" in auto
    assert res.states.shape == (2, 26) and np.all(np.isfinite(res.states))
    # the settle pass ran over the sequence's 6 frames (fewer than its 8) and said which pose it kept
    assert auto["settle"]["frames"] == 6 and auto["settle"]["kept"] in ("found", "settled")
    off = track(d, algorithm="pso", particles=32, iterations=4, device=dev, working_width=WORK, frames=(0, 1),
                overlays=False, shape="joints", settle_frames=0)
    assert "settle" not in off.report["settings"]["auto_init"]
    with pytest.raises(InputError, match="settle_frames"):
        track(d, device=dev, working_width=WORK, frames=(0, 1), overlays=False, settle_frames=-1)


def test_settle_keeps_the_start_pose_that_fits_better(dev, walk):
    """settle_start tracks a start there and back and keeps the pose it comes back with only when that fits
    the start frame better than the first frame tracked from the start (what a run gives without the pass):
    its "found" fitness is that frame's, bit for bit, and the fitness it reports for a kept pose is that
    pose's fitness at the start frame."""
    from clpfpso.fitness import FitnessEvaluator
    from clpfpso.trackers import Tracker
    d, gt = walk
    seq = clpfpso.load_sequence(d, require_init=False)
    obs = make_observer(seq, WORK)
    frames = [observe_frame(seq, obs, i) for i in range(6)]
    body = BodyModel.from_joints(gt[0])
    kw = dict(algorithm="pso", particles=48, iterations=5, seed=3, fps=seq.fps, size=obs.working_size)
    kept = set()
    for arm in ([0.0, 0.0], [1.2, -1.0], [-0.8, 1.4]):  # the truth, and the left arm swung wide of it
        start = body.fit_state(gt[0])
        start[[14, 15]] += arm
        joints = body.joints(start)[0]
        state, info = settle_start(body, obs.cameras, frames, joints, device=dev, tracker_kw=kw)
        assert info["frames"] == 6
        first = Tracker(body, obs.cameras, device=dev, **kw)
        first.initialize(joints=joints)
        assert info["fitness_found"] == round(float(first.step(frames[0]).fitness), 6)
        # the trackers' fitness, with the colour term's model learned at the start frame from the found pose:
        # the way back scores with it too (a model of its own would give another fitness)
        assert first.colour
        ev = FitnessEvaluator(dev, body, obs.cameras, size=obs.working_size, w3=first.fitness.w3)
        ev.set_colour_model(first.colour_model)
        ev.set_observation(frames[0])
        if info["kept"] == "settled":
            assert state is not None and np.all(np.isfinite(state))
            assert info["fitness_settled"] < info["fitness_found"]
            assert ev.evaluate(state[None].astype(np.float32))[0] == pytest.approx(info["fitness_settled"],
                                                                                   abs=2e-6)
        else:
            assert info["kept"] == "found" and state is None
            assert info["fitness_settled"] >= info["fitness_found"]
        kept.add(info["kept"])
    print("settle kept:", kept)
    # one frame: nothing to settle over
    assert settle_start(body, obs.cameras, frames[:1], gt[0], device=dev, tracker_kw=kw) == \
        (None, {"frames": 1, "kept": "found"})


def test_track_starts_from_the_settled_pose(dev, walk, monkeypatch):
    """track() starts its tracker from the pose settle_start keeps (its state, not joints fitted again)."""
    import clpfpso.autoinit as A
    d, gt = walk
    body = BodyModel.from_joints(gt[0])
    target = body.fit_state(gt[1])
    seen = {}

    def settled(body_, cameras, observations, joints, *, device, tracker_kw):
        seen["frames"] = len(observations)
        return target.copy(), {"frames": len(observations), "kept": "settled"}
    monkeypatch.setattr(A, "settle_start", settled)
    res = track(d, algorithm="pso", particles=16, iterations=2, device=dev, working_width=WORK, frames=(0, 1),
                overlays=False, shape="joints", settle_frames=3, limb_refine=0, noise_scale=0.01)
    assert seen["frames"] == 3 and res.report["settings"]["auto_init"]["settle"]["kept"] == "settled"
    # a tiny search from the settled state stays by it (the found start was elsewhere)
    assert np.max(np.abs(res.states[0][:3] - target[:3])) < 30.0


def test_empty_silhouettes_are_a_clear_error(dev, walk):
    d, _ = walk
    seq = clpfpso.load_sequence(d, require_init=False)
    obs = make_observer(seq, WORK)
    o = observe_frame(seq, obs, 0)
    o.silhouettes[:] = 0
    with pytest.raises(InputError, match="no subject to start from"):
        auto_initial_pose(obs.cameras, o, device=dev, size=obs.working_size, **SMALL)
    with pytest.raises(InputError, match="height_mm"):
        auto_initial_pose(obs.cameras, observe_frame(seq, obs, 0), device=dev, size=obs.working_size,
                          height_mm=-3, **SMALL)


def test_init_must_be_given_or_auto(walk):
    with pytest.raises(InputError, match="'given' or 'auto'"):
        track(walk[0], init="guess", frames=(0, 1))

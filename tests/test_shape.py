"""Body shape from silhouettes (clpfpso.shape) and FitnessEvaluator.set_body.

Oracle: silhouettes are the device rasteriser's own masks of a body with known radii (B_true) in known poses,
edges their contours; the estimate starts from radii 20-25 % off and must come back within 10 %."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from clpfpso.body import BodyModel
from clpfpso.camera import Camera
from clpfpso.errors import InputError
from clpfpso.fitness import FitnessEvaluator
from clpfpso.observe import Observation, Observer
from clpfpso.shape import (DEFAULT_GROUPS, SKIRT_CONE_FLARES, SKIRT_FLARES, SKIRT_HEMS, cone_top_radius,
                           estimate_shape)

SEED = 20240923
W, H = 256, 192
# true factors per group (relative to the default body) and the starting error of each group: both signs,
# 20-25 %, so that a search that only moves one way fails
TRUE = {"hips": 1.1, "waist": 0.95, "chest": 0.85, "head": 1.0, "upper_arms": 1.15, "lower_arms": 1.0,
        "thighs": 1.1, "shanks": 0.9}
START = {"hips": 1.25, "waist": 0.8, "chest": 1.25, "head": 0.8, "upper_arms": 0.8, "lower_arms": 1.25,
         "thighs": 0.8, "shanks": 1.25}
# a radius this far (relative) from the truth fails: 1 px of radius is ~10-15 % for the limbs at this size
RADIUS_RTOL = 0.10


def scaled(body, factors):
    d = body.dims
    new = {}
    for g, f in factors.items():
        for name in DEFAULT_GROUPS[g]:
            for k in ((f"{name}_r1", f"{name}_r2") if not name.endswith(("_r1", "_r2")) else (name,)):
                new[k] = d[k] * f
    return BodyModel({**d, **new})


def cameras(n=3):
    out = []
    for i in range(n):
        a = 0.4 + 2.0 * np.pi * i / n
        eye = (3200.0 * np.cos(a), 3200.0 * np.sin(a), 1500.0)
        out.append(Camera.look_at(f"c{i}", W, H, eye=eye, target=(0, 0, 900), focal_px=1.1 * W))
    return out


def poses(body, rng, n):
    """Walking-like poses with the arms away from the trunk, so that every group shows in some view."""
    x = np.tile(body.neutral_state((0.0, 0.0)), (n, 1))
    x[:, 3] = rng.uniform(-np.pi, np.pi, n)
    x[:, 10] = x[:, 14] = rng.uniform(0.35, 0.6, n)         # shoulder abduction
    x[:, 11], x[:, 15] = rng.uniform(-0.4, 0.4, (2, n))     # shoulder flexion
    x[:, 13] = x[:, 17] = rng.uniform(0.3, 0.8, n)          # elbows
    x[:, 19], x[:, 23] = rng.uniform(-0.3, 0.4, (2, n))     # hip flexion
    x[:, 21] = x[:, 25] = rng.uniform(0.1, 0.5, n)          # knees
    return x


def observe(dev, body, cams, x):
    """Observation of the rasteriser's masks of ``body`` in pose ``x`` (edges = mask contours)."""
    fe = FitnessEvaluator(dev, body, cams)
    C = len(cams)
    fe.set_observation((np.zeros((C, H, W), np.uint8), np.ones((C, H, W), np.float32)))
    sil = fe.render(x[None])[0].astype(np.uint8)
    obs = Observer(cams, working_width=W)
    edges = np.stack([obs.edges_for(s, None) for s in sil]).astype(np.uint8)
    dist = np.stack([obs.edge_distance(e) for e in edges])
    return Observation(silhouettes=sil, edge_dist=dist, edges=edges)


def test_set_body_matches_a_fresh_evaluator(dev):
    rng = np.random.default_rng(SEED)
    cams = cameras()
    a, b = BodyModel(), scaled(BodyModel(), TRUE)
    x = poses(a, rng, 5)
    o = observe(dev, b, cams, x[0])
    fa = FitnessEvaluator(dev, a, cams)
    fa.set_observation(o)
    before = fa.evaluate(x)
    fa.set_body(b)
    fb = FitnessEvaluator(dev, b, cams)
    fb.set_observation(o)
    assert np.array_equal(fa.evaluate(x), fb.evaluate(x))
    assert not np.array_equal(before, fb.evaluate(x))
    assert fa.body is b


def test_recovers_true_radii_from_silhouettes(dev):
    rng = np.random.default_rng(SEED + 1)
    cams = cameras()
    truth = scaled(BodyModel(), TRUE)
    start = scaled(truth, START)
    x = poses(truth, rng, 2)
    obs = [observe(dev, truth, cams, xi) for xi in x]
    # the known pose is only roughly known (a few mm, ~1 degree): the pose refinement has to cope
    x0 = x + np.concatenate([rng.normal(0, 5.0, (2, 3)), rng.normal(0, 0.015, (2, 23))], axis=1)
    body, info = estimate_shape(start, cams, obs, x0, device=dev, seed=3)
    assert info["changed"] and info["warning"] is None
    assert info["fitness_after"] < info["fitness_input_body"] <= info["fitness_before"] + 1e-6
    rel = body.radii / truth.radii - 1.0
    print("estimated / true radii - 1:", np.round(rel, 3).tolist(), "scales", info["scales"])
    assert np.all(np.abs(rel) < RADIUS_RTOL), np.round(rel, 3)
    # the start was 20-25 % off everywhere: the estimate must be closer for every group
    start_rel = np.abs(start.radii / truth.radii - 1.0)
    assert np.all(np.abs(rel) < start_rel - 0.05)
    # everything but the radii is the input body's (no length parameters were asked for)
    keep = {k: v for k, v in start.dims.items() if not k.endswith(("_r1", "_r2"))}
    assert {k: body.dims[k] for k in keep} == keep
    assert info["states"].shape == (2, 26)


def test_same_seed_same_result(dev):
    rng = np.random.default_rng(SEED + 2)
    cams = cameras(2)
    truth = scaled(BodyModel(), TRUE)
    x = poses(truth, rng, 1)
    o = observe(dev, truth, cams, x[0])
    kw = dict(device=dev, seed=5, rounds=2, groups={"trunk": ("pelvis", "torso"), "legs": ("luleg", "ruleg")})
    b1, i1 = estimate_shape(BodyModel(), cams, [o], x[0], **kw)
    b2, i2 = estimate_shape(BodyModel(), cams, [o], x[0], **kw)
    assert b1 == b2 and np.array_equal(i1["states"], i2["states"]) and i1["scales"] == i2["scales"]
    assert i1["changed"] and set(i1["scales"]) == {"trunk", "legs"}


def test_unchanged_when_silhouettes_are_empty_or_already_explained(dev):
    rng = np.random.default_rng(SEED + 3)
    cams = cameras(2)
    body = BodyModel()
    x = poses(body, rng, 1)
    empty = Observation(silhouettes=np.zeros((2, H, W), np.uint8), edge_dist=np.ones((2, H, W), np.float32),
                        edges=np.zeros((2, H, W), np.uint8))
    b, info = estimate_shape(body, cams, [empty], x, device=dev)
    assert b is body and not info["changed"] and "empty" in info["warning"]
    # the body's own masks and contours: fitness 0 at the true pose, nothing can do better
    b, info = estimate_shape(body, cams, [observe(dev, body, cams, x[0])], x, device=dev, rounds=1)
    assert info["fitness_before"] == 0.0
    assert b is body and not info["changed"] and "does not lower" in info["warning"]
    assert set(info["scales"].values()) == {1.0}


def test_length_parameters(dev):
    """pelvis_split moves the waist only: the joints of a pose stay where they were."""
    rng = np.random.default_rng(SEED + 4)
    cams = cameras(2)
    truth = BodyModel({"pelvis_length": 150.0, "torso_length": 415.0})
    x = poses(truth, rng, 1)
    x[:, 6] = 0.3  # torso bent forward: the waist split then shows in the outline
    o = observe(dev, truth, cams, x[0])
    start = BodyModel()
    body, info = estimate_shape(start, cams, [o], x, device=dev, groups={"trunk": ("pelvis", "torso")},
                                lengths=("pelvis_split",), refine_pose=False)
    d = body.dims
    assert d["pelvis_length"] + d["torso_length"] == pytest.approx(565.0)
    assert abs(d["pelvis_length"] - 150.0) < 5.0, d["pelvis_length"]  # started at 130
    assert set(info["lengths"]) == {"pelvis_split"}
    assert info["fitness_after"] < info["fitness_before"]


def test_bad_input(dev):
    cams = cameras(2)
    body = BodyModel()
    x = body.neutral_state((0.0, 0.0))
    o = Observation(silhouettes=np.zeros((2, H, W), np.uint8), edge_dist=np.ones((2, H, W), np.float32),
                    edges=np.zeros((2, H, W), np.uint8))
    with pytest.raises(InputError, match="observations"):
        estimate_shape(body, cams, [o, o], x, device=dev)
    with pytest.raises(InputError, match="groups.arms"):
        estimate_shape(body, cams, [o], x, device=dev, groups={"arms": ("elbow",)})
    with pytest.raises(InputError, match="pelvis_r1"):
        estimate_shape(body, cams, [o], x, device=dev, groups={"a": ("pelvis",), "b": ("pelvis_r1",)})
    with pytest.raises(InputError, match="bounds"):
        estimate_shape(body, cams, [o], x, device=dev, bounds=(1.2, 1.8))
    with pytest.raises(InputError, match="lengths"):
        estimate_shape(body, cams, [o], x, device=dev, lengths=("luarm_length",))
    with pytest.raises(InputError, match="states"):
        estimate_shape(body, cams, [o], np.full(26, np.nan), device=dev)


def test_track_hook_records_the_shape(dev, tmp_path):
    """track() on a sequence without body.json: shape="auto" estimates and records the scales, "joints"
    keeps the joint-sized body."""
    import clpfpso
    from clpfpso.synth import make_sequence
    from clpfpso.trackers.run import track
    make_sequence(tmp_path, clip="walk", frames=2, width=320, height=180, seed=2, video=False)
    seq = dataclasses.replace(clpfpso.load_sequence(tmp_path), body=None)
    kw = dict(device=dev, frames=(0, 1), working_width=160, particles=16, iterations=2, swarms=2, seed=1,
              prefetch=False)
    auto = track(seq, **kw)
    s = auto.report["settings"]["body_shape"]
    assert s["method"] == "silhouettes at the start frame" and set(s["scales"]) == set(DEFAULT_GROUPS)
    assert s["fitness_after"] < s["fitness_before"]
    # the default tries the skirt cones (not the panel) at every hem; this walker in tights wears none
    assert s["skirt_hem"] == 0.0 and s["skirt_flare"] == 0.0 and auto.body.skirt_hem == 0.0
    assert set(s["hem_fitness"]) == {"0"} | {k for k in s["hem_fitness"] if "/" in k}
    assert len(s["hem_fitness"]) == 1 + len(SKIRT_HEMS) * len(SKIRT_CONE_FLARES)
    radii = track(seq, shape="radii", **kw).report["settings"]["body_shape"]
    assert radii["hem_fitness"] == {} and radii["scales"] == s["scales"]
    res = track(seq, shape="skirt", **kw)
    skirt = res.report["settings"]["body_shape"]
    # every hem tried as a panel and as each cone, the kept one tracked
    panels = {f"{h:g}" for h in (0.0,) + SKIRT_HEMS}
    assert panels <= set(skirt["hem_fitness"]) and len(skirt["hem_fitness"]) == 1 + len(SKIRT_HEMS) * len(SKIRT_FLARES)
    assert skirt["skirt_hem"] == res.body.skirt_hem in (0.0,) + SKIRT_HEMS
    assert skirt["skirt_flare"] == round(res.body.skirt_flare, 1)
    joints = track(seq, shape="joints", **kw)
    assert joints.report["settings"]["body_shape"] == {"method": "joints"}
    with pytest.raises(InputError, match="shape"):
        track(seq, shape="fat", **kw)


def test_skirt_hem_is_found_and_not_invented(dev):
    """Silhouettes of a body with a skirt panel give a panel back; those of a body without one give none."""
    rng = np.random.default_rng(SEED + 6)
    cams = cameras(3)
    body = BodyModel()
    x = poses(body, rng, 1)
    x[:, 19], x[:, 23] = 0.45, -0.35  # a stride: the panel between the legs shows
    skirt, info = estimate_shape(body, cams, [observe(dev, body.with_skirt(1.4), cams, x[0])], x, device=dev,
                                 rounds=1, refine_pose=False, hems=SKIRT_HEMS)
    assert skirt.skirt_hem == info["skirt_hem"] == 1.4, info["hem_fitness"]
    assert info["hem_fitness"][1.4] < info["hem_fitness"][0.0]
    plain, info = estimate_shape(body, cams, [observe(dev, body, cams, x[0])], x, device=dev, rounds=1,
                                 refine_pose=False, hems=SKIRT_HEMS)
    assert plain.skirt_hem == 0.0 and info["hem_fitness"][0.0] <= min(info["hem_fitness"].values())
    none, info = estimate_shape(body, cams, [observe(dev, body.with_skirt(1.4), cams, x[0])], x, device=dev,
                                rounds=1, refine_pose=False)  # no hems: the default fits no panel
    assert none.skirt_hem == 0.0 and info["hem_fitness"] == {}
    with pytest.raises(InputError, match="hems"):
        estimate_shape(body, cams, [observe(dev, body, cams, x[0])], x, device=dev, hems=(3.0,))


def test_skirt_cone_is_found_and_told_from_the_panel(dev):
    """Silhouettes of a body in a skirt cone give a cone back, near its hem radius, and not the flat panel; the
    panel's own silhouettes still give the panel; bad flares are refused by name."""
    rng = np.random.default_rng(SEED + 7)
    cams = cameras(3)
    body = BodyModel()
    x = poses(body, rng, 1)
    x[:, 19], x[:, 23] = 0.3, -0.2
    rtop = cone_top_radius(body)
    truth = body.with_skirt(1.0, 1.6 * rtop)
    got, info = estimate_shape(body, cams, [observe(dev, truth, cams, x[0])], x, device=dev, rounds=1,
                               refine_pose=False, hems=SKIRT_HEMS, flares=SKIRT_FLARES)
    assert got.skirt_hem == 1.0 and got.skirt_flare == pytest.approx(1.6 * cone_top_radius(got), rel=1e-6), info
    x[:, 19], x[:, 23] = 0.45, -0.35
    panel, info = estimate_shape(body, cams, [observe(dev, body.with_skirt(1.4), cams, x[0])], x, device=dev,
                                 rounds=1, refine_pose=False, hems=SKIRT_HEMS, flares=SKIRT_FLARES)
    assert panel.skirt_hem == 1.4 and panel.skirt_flare == 0.0, info["hem_fitness"]
    for bad in ((), (-1.0,), (float("nan"),), ("1",)):
        with pytest.raises(InputError, match="flares"):
            estimate_shape(body, cams, [observe(dev, body, cams, x[0])], x, device=dev, hems=SKIRT_HEMS,
                           flares=bad)

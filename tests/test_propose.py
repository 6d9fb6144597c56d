"""clpfpso.trackers.propose: the limb table is each limb's own kinematics (any trunk), the proposals of a frame
hold the place of an arm that the estimate lost, and a tracker with ``limb_propose`` adopts it where the swarm
alone does not."""
from __future__ import annotations

import numpy as np
import pytest

from clpfpso.body import JOINT_NAMES, LOWER, UPPER, BodyModel
from clpfpso.errors import InputError
from clpfpso.fitness import FitnessEvaluator
from clpfpso.layout import NDOF
from clpfpso.observe import Observation, Observer
from clpfpso.reference import LIMB_FIRST, trk_robust_gain
from clpfpso.synth.rig import default_rig
from clpfpso.trackers import Tracker
from clpfpso.trackers.propose import _ALONG, _LIMB_SEGMENTS, LimbProposer, limb_table, polish_rows, propose_limbs

W, H = 480, 270
RWRIST = JOINT_NAMES.index("rwrist")


def test_the_table_is_each_limbs_own_kinematics_on_any_trunk():
    body = BodyModel()
    configs, points = limb_table(body, LOWER, UPPER, seed=11, m=33)
    assert configs.shape == (4, 33, 4) and points.shape == (4, 33, 2 * len(_ALONG), 3)
    for li, d0 in enumerate(LIMB_FIRST):
        assert np.all(configs[li] >= LOWER[d0:d0 + 4]) and np.all(configs[li] <= UPPER[d0:d0 + 4])
    # Philox by seed: the same table again, another for another seed
    again, _ = limb_table(body, LOWER, UPPER, seed=11, m=33)
    other, _ = limb_table(body, LOWER, UPPER, seed=12, m=33)
    assert np.array_equal(configs, again) and not np.array_equal(configs, other)
    rng = np.random.default_rng(4)
    for _ in range(5):
        x = LOWER + (UPPER - LOWER) * rng.uniform(0.2, 0.8, NDOF)
        x[:4] = rng.uniform(-900, 900, 4)
        x[3] = rng.uniform(-3, 3)
        parents = body.limb_parents(x)
        for li, d0 in enumerate(LIMB_FIRST):
            j = rng.integers(33)
            s = x.copy()
            s[d0:d0 + 4] = configs[li, j]
            E = body.forward(s)[0]
            up, low = _LIMB_SEGMENTS[li]
            a, b, c = E[up, 0], E[up, 1], E[low, 1]
            want = [a + t * (b - a) for t in _ALONG] + [b + t * (c - b) for t in _ALONG]
            R, top = parents[li]
            np.testing.assert_allclose(points[li, j] @ R.T + top, want, atol=1e-6)   # mm, float64 maths
            np.testing.assert_allclose(top, a, atol=1e-9)


@pytest.fixture(scope="module")
def scene():
    """Four views (480x270) of a subject with the right arm raised over the head and the left arm out to the
    side, and an estimate that has both arms hanging down; the observation from the rendered masks."""
    from clpfpso.device import open_device
    dev = open_device(None)
    cams = [c.resized(W, H) for c in default_rig(960, 540, seed=2)]
    body = BodyModel()
    truth = body.neutral_state((300.0, -200.0), heading=0.4)
    truth[14], truth[15], truth[17] = 0.3, 2.6, 0.4        # right shoulder abduction, flexion; elbow
    truth[10], truth[13] = 1.4, 0.3                        # left arm out to the side
    lost = truth.copy()
    lost[10:18] = 0.0                                      # both arms down
    lost[[13, 17]] = 0.2
    ev = FitnessEvaluator(dev, body, cams, size=(W, H), max_particles=128, w3=0.0)
    C = len(cams)
    ev.set_observation(Observation(silhouettes=np.zeros((C, H, W), np.uint8),
                                   edge_dist=np.ones((C, H, W), np.float32), edges=np.zeros((C, H, W), np.uint8)))
    masks = ev.render(truth[None].astype(np.float32))[0]
    obs = Observer(cams, working_width=W).observe_masks(masks)
    ev.set_observation(obs)
    return dev, cams, body, truth, lost, obs, ev


def test_the_proposals_hold_a_lost_arm_and_the_fitness_picks_it(scene):
    dev, cams, body, truth, lost, obs, ev = scene
    k = 16
    p = LimbProposer(body, cams, (W, H), LOWER, UPPER, seed=0, k=k)
    rows = p.rows(lost, obs)
    assert rows.shape == (1 + 4 * k, NDOF) and rows.dtype == np.float32
    assert np.array_equal(rows[0], lost.astype(np.float32))
    for li, d0 in enumerate(LIMB_FIRST):                   # each limb's rows move that limb only
        r = rows[1 + li * k:1 + (li + 1) * k]
        held = np.ones(NDOF, bool)
        held[d0:d0 + 4] = False
        assert np.all(r[:, held] == rows[0, held])
        assert np.all(r >= LOWER.astype(np.float32)) and np.all(r <= UPPER.astype(np.float32))
    want = body.joints(truth)[0, RWRIST]
    rarm = rows[1 + 1 * k:1 + 2 * k]
    near = np.linalg.norm(body.joints(rarm.astype(np.float64))[:, RWRIST] - want, axis=1)
    assert near.min() < 80.0, near.min()                   # a proposal where the raised arm is
    assert np.linalg.norm(body.joints(lost)[0, RWRIST] - want) > 500.0
    # the fitness, as the tracker chooses (robust gain over the estimate, the best few polished, the gaining
    # limbs combined): the raised arm, not a nearer wrong one
    best, changed = propose_limbs(p, lost, obs, ev.evaluate_per_camera, seed=0, frame=0)
    assert changed
    assert np.linalg.norm(body.joints(best.astype(np.float64))[0, RWRIST] - want) < 120.0
    assert ev.evaluate(best[None])[0] < ev.evaluate(lost[None].astype(np.float32))[0]
    # empty silhouettes (the subject left every view): finite proposals still, the estimate first
    empty = Observation(silhouettes=np.zeros_like(obs.silhouettes), edge_dist=np.ones_like(obs.edge_dist),
                        edges=np.zeros_like(obs.edges))
    r0 = p.rows(lost, empty)
    assert r0.shape == rows.shape and np.all(np.isfinite(r0)) and np.array_equal(r0[0], rows[0])
    # the same frame and seed propose the same rows
    assert np.array_equal(rows, LimbProposer(body, cams, (W, H), LOWER, UPPER, seed=0, k=k).rows(lost, obs))


def _tracker(scene, **kw):
    dev, cams, body, truth, lost, obs, ev = scene
    kw = {"limb_refine": 0, **kw}
    t = Tracker(body, cams, algorithm="pfpso", particles=24, iterations=3, swarms=2, seed=1, device=dev,
                size=(W, H), w3=0.0, noise_scale=0.3, **kw)
    t.initialize(state=lost)
    return t


def test_a_tracker_with_limb_propose_finds_the_raised_arm_and_says_so(scene):
    dev, cams, body, truth, lost, obs, ev = scene
    want = body.joints(truth)[0, RWRIST]
    plain = _tracker(scene, limb_propose=0).step(obs)
    found = _tracker(scene, limb_propose=16).step(obs)
    assert np.linalg.norm(plain.joints[RWRIST] - want) > 400.0       # the swarm alone does not reach it
    assert "limb_proposed" not in plain.info
    assert np.linalg.norm(found.joints[RWRIST] - want) < 150.0
    assert found.info["limb_proposed"] > 0 and found.fitness < plain.fitness


def test_with_the_device_refinement_the_same_seed_gives_the_same_frames(scene):
    """limb_propose after refine.cl's rounds (host evaluations between device launches, the adoption written
    back): two trackers of one seed agree to the bit over frames, and the evaluations are counted."""
    *_, obs, _ = scene
    a, b = (_tracker(scene, limb_refine=8, limb_propose=8) for _ in range(2))
    for _ in range(3):
        ea, eb = a.step(obs), b.step(obs)
        assert np.array_equal(ea.state, eb.state) and ea.fitness == eb.fitness
    assert a.limb_evaluations_per_frame == _tracker(scene, limb_refine=8, limb_propose=0).limb_evaluations_per_frame + 8 * 8 + 3


def test_limb_propose_is_checked(scene):
    for bad in (-1, 2.5, True, 8193):
        with pytest.raises(InputError, match="limb_propose"):
            _tracker(scene, limb_propose=bad)
    dev, cams, body, *_ = scene
    with pytest.raises(InputError, match="limb_propose"):
        Tracker(body, cams, algorithm="pf", particles=16, device=dev, size=(W, H), w3=0.0, limb_propose=8)
    with pytest.raises(InputError, match="limb_propose"):
        Tracker(body, cams, algorithm="pso", particles=16, device=dev, size=(W, H), w3=0.0, limb_refine=0,
                prior_weight=0.1, limb_propose=8)
    from clpfpso.trackers.batch import BatchTracker
    with pytest.raises(InputError, match="limb_propose is not batched"):
        BatchTracker(body, cams, 2, seeds=[0, 1], device=dev, size=(W, H), w3=0.0, limb_propose=8)
    assert _tracker(scene).limb_propose == 0                  # off unless asked for


def test_the_polish_moves_each_limbs_best_proposals_only():
    rng = np.random.default_rng(3)
    k, C = 8, 4
    base = (LOWER + (UPPER - LOWER) * rng.uniform(0.3, 0.7, NDOF)).astype(np.float32)
    rows = np.repeat(base[None], 1 + 4 * k, axis=0)
    for li, d0 in enumerate(LIMB_FIRST):
        rows[1 + li * k:1 + (li + 1) * k, d0:d0 + 4] = (LOWER + (UPPER - LOWER) * rng.uniform(0, 1, (k, NDOF)))[:, d0:d0 + 4]
    f = rng.uniform(0.2, 0.4, (1 + 4 * k, C)).astype(np.float32)
    lo, hi = LOWER.astype(np.float32), UPPER.astype(np.float32)
    pol = polish_rows(rows, f, k, seed=5, frame=9, top=3, spread=0.1, lower=lo, upper=hi)
    assert pol.shape == rows.shape and np.array_equal(pol[0], base)
    g = trk_robust_gain(f[0], f[1:]).reshape(4, k)
    for li, d0 in enumerate(LIMB_FIRST):
        r = pol[1 + li * k:1 + (li + 1) * k]
        held = np.ones(NDOF, bool)
        held[d0:d0 + 4] = False
        assert np.all(r[:, held] == base[held]) and np.all(r >= lo) and np.all(r <= hi)
        src = rows[1 + li * k + np.argsort(-g[li], kind="stable")[:3]][:, d0:d0 + 4]
        # every polished row is within a few spreads of one of the 3 best, each of those has k // 3 or more
        d = np.abs(r[:, None, d0:d0 + 4] - src[None]).max(axis=2)
        assert np.all(d.min(axis=1) < 0.6)
        assert np.all(np.bincount(d.argmin(axis=1), minlength=3) >= k // 3)
    assert np.array_equal(pol, polish_rows(rows, f, k, seed=5, frame=9, top=3, spread=0.1, lower=lo, upper=hi))
    assert not np.array_equal(pol, polish_rows(rows, f, k, seed=5, frame=10, top=3, spread=0.1, lower=lo, upper=hi))

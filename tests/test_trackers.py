"""Trackers end to end on a tiny synthetic sequence (2 cameras, 10 frames, 160x90), and their invariants."""
from __future__ import annotations

import json

import numpy as np
import pytest

import clpfpso
from clpfpso import reference as R
from clpfpso.trackers import Tracker
from clpfpso.trackers.run import make_observer, observe_frame, track
from tolerances import TRACKER_PRIOR_RTOL

FRAMES = 10
WORK = 160
SMALL = {  # small budgets so CI stays fast; each still beats standing still
    "pf": dict(particles=256),
    "pso": dict(particles=32, iterations=6),
    "pfpso": dict(particles=32, iterations=6, swarms=2),
    "apf": dict(particles=64, layers=3),
}


@pytest.fixture(scope="module")
def tiny_sequence(tmp_path_factory):
    """A 10-frame walk by the independent synthetic renderer, cut to 2 of its 4 views; rendered at 640x360 and
    tracked at a working resolution of 160x90 (WORK), as real 1920x1080 video is tracked at 480x270."""
    from clpfpso.synth import make_sequence
    d = tmp_path_factory.mktemp("tiny")
    make_sequence(d, clip="walk", frames=FRAMES, width=640, height=360, seed=3, video=False)
    meta = json.loads((d / "sequence.json").read_text())
    meta["views"] = meta["views"][:2]
    if isinstance(meta.get("background"), dict):
        keep = {v["camera"] for v in meta["views"]}
        meta["background"] = {k: v for k, v in meta["background"].items() if k in keep}
    (d / "sequence.json").write_text(json.dumps(meta))
    return clpfpso.load_sequence(d)


def _standing_still_error(seq) -> float:
    gt = seq.ground_truth
    return float(np.mean(np.linalg.norm(gt[1:] - gt[0][None], axis=-1)))


@pytest.mark.parametrize("algorithm", ["pf", "pso", "pfpso", "apf"])
def test_each_algorithm_beats_standing_still(dev, tiny_sequence, algorithm):
    res = track(tiny_sequence, algorithm=algorithm, seed=1, device=dev, working_width=WORK, **SMALL[algorithm])
    assert res.states.shape == (FRAMES, 26) and np.all(np.isfinite(res.states))
    assert np.all(np.isfinite(res.fitness)) and np.all((res.fitness >= 0) & (res.fitness <= 1))
    still = _standing_still_error(tiny_sequence)
    err = float(np.mean(res.errors[1:]))
    print(f"{algorithm}: {err:.1f} mm vs {still:.1f} mm standing still")
    assert err < 0.6 * still, f"{algorithm}: {err:.1f} mm vs {still:.1f} mm standing still"


@pytest.mark.parametrize("algorithm", ["pf", "pfpso"])
def test_same_seed_same_result_other_seed_differs(dev, tiny_sequence, algorithm):
    kw = dict(algorithm=algorithm, device=dev, working_width=WORK, frames=(0, 4), **SMALL[algorithm])
    a = track(tiny_sequence, seed=11, **kw)
    b = track(tiny_sequence, seed=11, **kw)
    c = track(tiny_sequence, seed=12, **kw)
    assert np.array_equal(a.states, b.states) and np.array_equal(a.fitness, b.fitness)
    assert not np.array_equal(a.states, c.states)


def _tracker(dev, seq, algorithm, **kw):
    obs = make_observer(seq, WORK)
    t = Tracker(seq.body if seq.body is not None else clpfpso.BodyModel.from_joints(seq.ground_truth[0]),
                obs.cameras, algorithm=algorithm, device=dev, size=obs.working_size, **kw)
    t.initialize(joints=seq.ground_truth[0])
    return t, obs


def _assert_swarm_fitness(t, states, pf):
    """Each p_best fitness is what the swarm compared for it: the fitness plus the motion prior of the last
    frame and the joint-limit prior (reference twins) when it came from an iteration; when PF-PSO's prediction
    is still the best, the fitness plus the joint-limit prior only (the prediction has no motion prior term)."""
    from clpfpso.trackers.model import dof_mask
    f = t.fitness.evaluate(states)
    sw = t.swarm

    def limit(g):   # centred on the middle of each held DOF's range (by default every DOF but the root's)
        if not sw.limit_prior > 0:
            return g
        lo, hi = t.lower.astype(np.float64), t.upper.astype(np.float64)
        return R.trk_motion_prior(states, g, ((lo + hi) / 2).astype(np.float32), ((hi - lo) / 2).astype(np.float32),
                                  sw.limit_prior, sw.limit_free, dof_mask(sw.limit_dofs, "limit_dofs", dof_names=True))
    with_prior = f
    if sw.prior_weight > 0:
        center = t.dev.from_device(t.d_center, 26, np.float32)
        spread = t.dev.from_device(t.d_spread, 26, np.float32)
        with_prior = R.trk_motion_prior(states, f, center, spread, sw.prior_weight, sw.prior_free,
                                        dof_mask(sw.prior_dofs, "prior_dofs"))
    with_prior = limit(with_prior)
    ok = np.isclose(pf, with_prior, atol=1e-6, rtol=TRACKER_PRIOR_RTOL)
    if t.algorithm == "pfpso":
        ok |= np.isclose(pf, limit(f), atol=1e-6, rtol=TRACKER_PRIOR_RTOL)
    assert ok.all(), (pf[~ok], f[~ok], with_prior[~ok])


def test_pfpso_resampling_keeps_particles_and_fitness_consistent(dev, tiny_sequence):
    """After a PF-PSO frame, every p_best fitness on the device is the fitness of its p_best state."""
    t, obs = _tracker(dev, tiny_sequence, "pfpso", particles=32, iterations=3, swarms=4, seed=5)
    for i in range(3):
        o = observe_frame(tiny_sequence, obs, i)
        est = t.step(o)
    pb = dev.from_device(t.d_pbest, (t.n, 26), np.float32)
    pf = dev.from_device(t.d_pbest_f, t.n, np.float32)
    assert np.all(np.isfinite(pb)) and np.all(np.isfinite(pf))
    assert np.all(pb >= t.lower) and np.all(pb <= t.upper)
    _assert_swarm_fitness(t, pb, pf)
    # the estimate is the best p_best, and each swarm's g_best is its own segment's minimum
    assert est.fitness == pytest.approx(float(pf.min()), abs=1e-7)
    gidx = dev.from_device(t.d_gidx, t.swarms, np.int32)
    for s in range(t.swarms):
        seg = pf[s * t.swarm_size:(s + 1) * t.swarm_size]
        assert gidx[s] == s * t.swarm_size + int(np.argmin(seg))


def test_pf_resampled_particles_are_copies_of_ancestors(dev, tiny_sequence):
    t, obs = _tracker(dev, tiny_sequence, "pf", particles=128, seed=2)
    t.step(observe_frame(tiny_sequence, obs, 0))
    before = dev.from_device(t.d_x, (t.n, 26), np.float32)
    lw = dev.from_device(t.d_lw, t.n, np.float32)
    assert np.all(np.isfinite(lw)) and lw.max() <= 0
    t.step(observe_frame(tiny_sequence, obs, 1))   # resamples (every frame) then predicts
    idx = dev.from_device(t.d_idx, t.n, np.int32)
    assert idx.min() >= 0 and idx.max() < t.n and np.all(np.diff(idx) >= 0)  # systematic: sorted
    # the resampled ancestors were the heavier particles: their mean log-weight beats the population's
    assert lw[idx].mean() >= lw.mean()
    after = dev.from_device(t.d_x, (t.n, 26), np.float32)
    # prediction moves each particle from its ancestor by at most ~6 sigma
    assert np.all(np.abs(after - before[idx]) <= 6 * t.sigma + 1e-4)


def test_empty_view_in_some_frames_gives_finite_results(dev, tiny_sequence):
    t, obs = _tracker(dev, tiny_sequence, "pfpso", particles=16, iterations=3, swarms=2, seed=0)
    for i in range(4):
        o = observe_frame(tiny_sequence, obs, i)
        if i in (1, 2):
            o.silhouettes[0][:] = 0
            o.edge_dist[0][:] = 1.0
        est = t.step(o)
        assert np.all(np.isfinite(est.state)) and np.isfinite(est.fitness)


def test_bad_arguments_are_clear_errors(dev, tiny_sequence):
    from clpfpso.errors import InputError
    body = clpfpso.BodyModel()
    cams = make_observer(tiny_sequence, WORK).cameras
    with pytest.raises(InputError, match="unknown algorithm"):
        Tracker(body, cams, algorithm="kalman", device=dev)
    with pytest.raises(InputError, match="swarms"):
        Tracker(body, cams, algorithm="pfpso", particles=4, swarms=8, device=dev)
    with pytest.raises(InputError, match="unknown setting.*sigmal"):
        Tracker(body, cams, algorithm="pf", particles=8, device=dev, sigmal=0.2)
    with pytest.raises(InputError, match="limb_jump.*fraction"):
        Tracker(body, cams, algorithm="pfpso", particles=8, device=dev, limb_jump=1.5)
    with pytest.raises(InputError, match="pelvis_tilt is a fraction"):
        Tracker(body, cams, algorithm="pfpso", particles=8, device=dev, pelvis_tilt=2.0)
    with pytest.raises(InputError, match="pelvis_tilt_scale must be >= 0"):
        Tracker(body, cams, algorithm="pso", particles=8, device=dev, pelvis_tilt=0.1, pelvis_tilt_scale=-1)
    with pytest.raises(InputError, match="tilt_margin must be >= 0"):
        Tracker(body, cams, algorithm="pfpso", particles=8, device=dev, tilt_refine=True, tilt_margin=-0.1)
    with pytest.raises(InputError, match="tilt_refine needs a swarm tracker"):
        Tracker(body, cams, algorithm="pf", particles=8, device=dev, tilt_refine=True)
    with pytest.raises(InputError, match="limb_refine needs a swarm tracker"):
        Tracker(body, cams, algorithm="apf", particles=8, device=dev, limb_refine=8)
    with pytest.raises(InputError, match="limb_refine must be an integer >= 0"):
        Tracker(body, cams, algorithm="pfpso", particles=8, device=dev, limb_refine=-1)
    with pytest.raises(InputError, match="limit_free is a fraction"):
        Tracker(body, cams, algorithm="pso", particles=8, device=dev, limit_prior=0.5, limit_free=0)
    with pytest.raises(InputError, match="unknown DOF group 'wings' in prior_dofs"):
        Tracker(body, cams, algorithm="pso", particles=8, device=dev, prior_dofs="trunk+wings")
    with pytest.raises(InputError, match="unknown DOF group 'torso_twist' in prior_dofs"):   # groups only there
        Tracker(body, cams, algorithm="pso", particles=8, device=dev, prior_dofs="torso_twist")
    with pytest.raises(InputError, match="unknown DOF group 'torso_twirl' in limit_dofs .* or DOF names"):
        Tracker(body, cams, algorithm="pso", particles=8, device=dev, limit_prior=0.1, limit_dofs="torso_twirl")
    with pytest.raises(InputError, match="names a root DOF"):
        Tracker(body, cams, algorithm="pso", particles=8, device=dev, limit_prior=0.1,
                limit_dofs="torso_twist+pelvis_yaw")
    t = Tracker(body, cams, algorithm="pso", particles=8, iterations=2, device=dev)
    with pytest.raises(InputError, match="initialize"):
        t.step(None)
    with pytest.raises(InputError, match="15, 3"):
        t.initialize(joints=np.zeros((14, 3)))


def test_cameras_spread_over_two_contexts_match_one_device(dev, tiny_sequence):
    """A DeviceSet of two contexts on the same device gives the same fitness as one evaluator."""
    from clpfpso.device import open_devices
    t1, obs = _tracker(dev, tiny_sequence, "pso", particles=16, iterations=2, seed=4)
    t2, _ = _tracker(open_devices([dev.info.spec, dev.info.spec]), tiny_sequence, "pso", particles=16,
                     iterations=2, seed=4)
    o = observe_frame(tiny_sequence, obs, 0)
    t1.fitness.set_observation(o)
    t2.fitness.set_observation(o)
    states = np.repeat(t1.state[None], 16, 0).astype(np.float32)
    states[:, :3] += np.random.default_rng(0).normal(0, 30, (16, 3)).astype(np.float32)
    np.testing.assert_allclose(t2.fitness.evaluate(states), t1.fitness.evaluate(states), atol=1e-6)
    e1, e2 = t1.step(o), t2.step(o)
    np.testing.assert_allclose(e2.state, e1.state, atol=1e-3)


@pytest.mark.parametrize("algorithm", ["pso", "pfpso", "pf"])
def test_tracker_and_track_take_the_default_split(dev, tiny_sequence, algorithm):
    """Particles x iterations not given: SWARM_SPLIT's for the swarms (PF-PSO 100 x 30), 300 particles for PF;
    track() reports the numbers it ran with."""
    from clpfpso.trackers.base import SWARM_SPLIT
    n, k = SWARM_SPLIT.get(algorithm, (300, 1))
    obs = make_observer(tiny_sequence, WORK)
    body = clpfpso.BodyModel.from_joints(tiny_sequence.ground_truth[0])
    t = Tracker(body, obs.cameras, algorithm=algorithm, device=dev, size=obs.working_size)
    assert (t.n, t.iterations) == (n, k)
    if algorithm == "pfpso":
        assert Tracker(body, obs.cameras, algorithm="PF-PSO", particles=8, device=dev,
                       size=obs.working_size).iterations == k
        res = track(tiny_sequence, algorithm=algorithm, particles=8, device=dev, frames=(0, 2),
                    working_width=WORK, overlays=False)
        assert (res.report["settings"]["particles"], res.report["settings"]["iterations"]) == (8, k)


@pytest.mark.parametrize("algorithm", ["pso", "pfpso"])
def test_partitioned_search_and_limb_swaps_keep_the_swarm_state_consistent(dev, tiny_sequence, algorithm):
    """Hierarchical stages (all, arms, legs) and left/right swaps: p_best fitness stays the fitness of p_best, the
    estimate is the best p_best, and every setting changes the search (none is silently ignored)."""
    kw = dict(particles=32, iterations=6, swarms=2, seed=5)
    t, obs = _tracker(dev, tiny_sequence, algorithm, partition="all:2,arms:2,legs:2", swap_legs=0.2,
                      swap_arms=0.2, prior_weight=0.05, prior_free=0.5, prior_dofs="trunk+larm", limb_jump=0.2,
                      limit_prior=0.5, limit_free=0.3, **kw)   # a prior that bites
    assert [s[2] for s in t.swarm.stages] == [2, 2, 2]
    for i in range(3):
        est = t.step(observe_frame(tiny_sequence, obs, i))
        assert "lost" in est.info
    pb = dev.from_device(t.d_pbest, (t.n, 26), np.float32)
    pf = dev.from_device(t.d_pbest_f, t.n, np.float32)
    _assert_swarm_fitness(t, pb, pf)
    assert est.fitness == pytest.approx(float(pf.min()), abs=1e-7)
    base, _ = _tracker(dev, tiny_sequence, algorithm, **kw)
    o = observe_frame(tiny_sequence, obs, 0)
    base.step(o)
    # the swarms' personal bests after the frame (the estimate alone can come out the same: the limb refinement
    # may reach one pose from different swarm bests)
    ref = dev.from_device(base.d_pbest, (base.n, 26), np.float32)
    for extra in (dict(partition="hierarchical"), dict(swap_legs=0.5), dict(init_scale=3.0),
                  dict(prior_weight=1.0, prior_free=0.25), dict(limb_jump=0.5), dict(pelvis_tilt=0.5),
                  dict(limit_prior=2.0, limit_free=0.1),
                  dict(motion_adapt=0.0, motion_gain=0.0, noise_scale=2.0)):
        other, _ = _tracker(dev, tiny_sequence, algorithm, **kw, **extra)
        other.step(o)
        assert not np.array_equal(dev.from_device(other.d_pbest, (other.n, 26), np.float32), ref), extra
    # the prior's DOF groups change the search too
    prior = dict(prior_weight=0.05, prior_free=0.5)
    a, _ = _tracker(dev, tiny_sequence, algorithm, **kw, **prior)
    b, _ = _tracker(dev, tiny_sequence, algorithm, **kw, **prior, prior_dofs="root")
    for i in range(2):
        a.step(observe_frame(tiny_sequence, obs, i)), b.step(observe_frame(tiny_sequence, obs, i))
    assert not np.array_equal(dev.from_device(a.d_pbest_f, a.n, np.float32), dev.from_device(b.d_pbest_f, b.n, np.float32))
    # and so do the joint-limit prior's DOFs, named by group or one by one; p_best keeps the fitness it was
    # compared with (the oracle holds only the named DOFs)
    lim = dict(limit_prior=0.5, limit_free=0.3)
    a, _ = _tracker(dev, tiny_sequence, algorithm, **kw, **lim)
    b, _ = _tracker(dev, tiny_sequence, algorithm, **kw, **lim, limit_dofs="torso_twist+rarm")
    for i in range(2):
        a.step(observe_frame(tiny_sequence, obs, i)), b.step(observe_frame(tiny_sequence, obs, i))
    pa, pb = (dev.from_device(x.d_pbest_f, x.n, np.float32) for x in (a, b))
    assert not np.array_equal(pa, pb)
    _assert_swarm_fitness(b, dev.from_device(b.d_pbest, (b.n, 26), np.float32), pb)


@pytest.mark.parametrize("algorithm", ["pso", "pfpso"])
def test_tilt_refine_adopts_a_better_retilted_pelvis_and_only_then(dev, tiny_sequence, algorithm):
    """tilt_refine: the frame's estimate with its pelvis tilted the wrong way (and the torso and thighs making
    up for it, the kick's mode) is put back; the adopted pose is one of the grid's compensated moves, it is what
    the device holds for the next frame, and a frame with no better candidate keeps the swarm's estimate."""
    from clpfpso.trackers.base import RETILT_GRID
    kw = dict(seed=2, **SMALL[algorithm])
    t, obs = _tracker(dev, tiny_sequence, algorithm, tilt_refine=True, **kw)
    plain, _ = _tracker(dev, tiny_sequence, algorithm, **kw)
    o = observe_frame(tiny_sequence, obs, 0)
    t.fitness.set_observation(o)
    truth = t.body.fit_state(tiny_sequence.ground_truth[0])
    wrong = R.trk_tilt_row(truth, 0.3, 0.6, t.lower, t.upper)           # pelvis off, upper body and thighs kept
    fw, ft = (float(v) for v in t.fitness.evaluate(np.stack([wrong, truth]).astype(np.float32)))
    assert ft < fw - 0.002                                               # the moved-back pose fits better
    rec = np.concatenate([wrong, [fw, 0.0, 0.0]]).astype(np.float32)
    out = t._retilt(rec)
    back = R.trk_tilt_rows(rec[:26].astype(np.float64), RETILT_GRID, t.lower, t.upper).astype(np.float32)
    k = RETILT_GRID.index(tuple(t._retilted))
    assert out[:26].tobytes() == back[k].tobytes() and out[26] < fw - 0.002
    assert abs(out[5] - truth[5]) < abs(wrong[5] - truth[5])             # the roll moved toward the truth
    assert t.dev.from_device(t.d_est, 29, np.float32).tobytes() == out.tobytes()
    pb = t.dev.from_device(t.d_pbest, (t.n, 26), np.float32)
    assert np.all(pb[: max(1, t.n // 4)] == out[:26])
    # the margin: a candidate must fit better by tilt_margin
    t._retilted = None
    t.tilt_margin = fw - float(out[26]) + 1e-4
    assert t._retilt(rec) is rec and t._retilted is None
    t.tilt_margin = 0.002
    # a better estimate than every candidate is kept as it is
    best = np.concatenate([truth, [0.0, 0.0, 0.0]]).astype(np.float32)   # fitness 0: nothing beats it
    assert t._retilt(best) is best and t._retilted is None
    # end to end: finite estimates, the frame info names an adopted move, and without it the run differs
    states, moved = [], 0
    for i in range(4):
        est = t.step(observe_frame(tiny_sequence, obs, i))
        states.append(est.state)
        moved += "pelvis_retilt" in est.info
        assert np.all(np.isfinite(est.state))
    ref = [plain.step(observe_frame(tiny_sequence, obs, i)).state for i in range(4)]
    assert moved == 0 or not np.array_equal(np.stack(states), np.stack(ref))


@pytest.mark.parametrize("algorithm", ["pso", "pfpso"])
def test_limb_refine_on_the_device_adopts_what_the_host_driver_adopts(dev, tiny_sequence, algorithm):
    """DeviceLimbRefiner (refine.cl, what track_frame runs on one device) and the host driver (refine_limbs over
    refine.cl's numpy twins, what runs with a fitness over several devices) adopt the same pose from the same
    estimate record; the candidates' normals differ by the device's ulps, so the poses agree within that."""
    t, obs = _tracker(dev, tiny_sequence, algorithm, limb_refine=16, seed=2, **SMALL[algorithm])
    assert t._limb_dev is not None and t._limb_dev.nrows == 65
    t.fitness.set_observation(observe_frame(tiny_sequence, obs, 0))
    truth = t.body.fit_state(tiny_sequence.ground_truth[0]).astype(np.float32)
    for limb in (10, 18):
        wrong = truth.copy()
        wrong[limb:limb + 4] = np.clip(truth[limb:limb + 4] + np.float32([0.9, 0.9, 0.0, 0.6]),
                                       t.lower[limb:limb + 4], t.upper[limb:limb + 4])
        fw = float(t.fitness.evaluate(wrong[None])[0])
        rec = np.concatenate([wrong, [fw, 5.0, 6.0]]).astype(np.float32)
        host = t._refine_limbs(rec)
        assert host is not rec and host[26] < fw
        # the host driver shared its limbs with every p_best (limb_share, the default): the limb it moved
        pb_host = t.dev.from_device(t.d_pbest, (t.n, 26), np.float32)
        moved = np.flatnonzero(host[:26] != wrong)
        assert len(moved) and np.all(moved >= 10) and np.all(pb_host[:, moved] == host[moved])
        pbest0 = np.random.default_rng(limb).normal(size=(t.n, 26)).astype(np.float32)
        t.dev.write(t.d_pbest, pbest0)
        t.dev.write(t.d_est, rec)
        t._write_frame()
        t._limb_dev.enqueue().wait()
        got = t.dev.from_device(t.d_est, 29, np.float32)
        np.testing.assert_allclose(got[:26], host[:26], rtol=0, atol=1e-4)
        assert got[26] == pytest.approx(host[26], abs=1e-6) and np.array_equal(got[27:], rec[27:])
        assert t._limb_dev.outcome() == pytest.approx(fw - float(host[26]), abs=1e-6)
        pb = t.dev.from_device(t.d_pbest, (t.n, 26), np.float32)
        rows = max(1, t.n // 4)
        assert np.all(pb[:rows] == got[:26])
        assert pb.tobytes() == R.trk_limb_share(pbest0, wrong, got[:26], rows, True).tobytes()
        assert not np.array_equal(pb[rows:], pbest0[rows:]) and np.array_equal(pb[rows:, :10], pbest0[rows:, :10])
    # an estimate nothing beats (the truth, fitness 0 claimed): kept, no gain reported
    t.dev.write(t.d_est, np.concatenate([truth, [0.0, 0.0, 0.0]]).astype(np.float32))
    t._limb_dev.enqueue().wait()
    assert t._limb_dev.outcome() is None
    assert np.array_equal(t.dev.from_device(t.d_est, 29, np.float32)[:26], truth)


def test_tilt_and_limb_refine_together_on_the_device_and_on_the_host_agree(dev, tiny_sequence):
    """tilt_refine (a host round trip) then the limb refinement: on the device (after the re-tilt is written back)
    and by the host driver the frames agree within the candidates' normals' ulps, and both refinements adopt."""
    kw = dict(seed=2, tilt_refine=True, limb_refine=16, **SMALL["pfpso"])
    a, obs = _tracker(dev, tiny_sequence, "pfpso", **kw)
    b, _ = _tracker(dev, tiny_sequence, "pfpso", limb_on_device=False, **kw)
    assert a._limb_dev is not None and b._limb_dev is None
    limbs = 0
    for i in range(4):
        o = observe_frame(tiny_sequence, obs, i)
        ea, eb = a.step(o), b.step(o)
        np.testing.assert_allclose(ea.state, eb.state, rtol=0, atol=1e-3)
        assert ("limb_gain" in ea.info) == ("limb_gain" in eb.info)
        assert ea.info.get("pelvis_retilt") == eb.info.get("pelvis_retilt")
        limbs += "limb_gain" in ea.info
        assert a.device_seconds_of_last_frame() > 0
    assert limbs > 0


@pytest.mark.parametrize("algorithm", ["pso", "pfpso"])
def test_limb_refine_adopts_a_better_pose_with_the_trunk_held_and_only_then(dev, tiny_sequence, algorithm):
    """limb_refine: an estimate whose left arm is far off (the rest right) is replaced by a better-fitting pose
    with the limbs moved and the trunk held; the adopted pose and its fitness are what the device holds for the
    next frame; the margin and an estimate nothing beats keep the record as it is; end to end the frame info says
    when a pose was adopted and the run differs from the one without it."""
    kw = dict(seed=2, **SMALL[algorithm])
    t, obs = _tracker(dev, tiny_sequence, algorithm, limb_refine=16, **kw)
    plain, _ = _tracker(dev, tiny_sequence, algorithm, **kw)
    o = observe_frame(tiny_sequence, obs, 0)
    t.fitness.set_observation(o)
    truth = t.body.fit_state(tiny_sequence.ground_truth[0]).astype(np.float32)
    wrong = truth.copy()
    wrong[10:14] = np.clip(truth[10:14] + np.float32([0.9, 0.9, 0.0, 0.6]), t.lower[10:14], t.upper[10:14])
    fw, ft = (float(v) for v in t.fitness.evaluate(np.stack([wrong, truth])))
    assert ft < fw - 0.002
    rec = np.concatenate([wrong, [fw, 0.0, 0.0]]).astype(np.float32)
    out = t._refine_limbs(rec)
    assert out is not rec and out[26] < fw - 0.002 and t._limb_gain == pytest.approx(fw - float(out[26]))
    assert float(t.fitness.evaluate(out[None, :26])[0]) == out[26]
    assert np.any(out[10:26] != wrong[10:26])   # (that it finds the right limb: tests/test_refine.py, numpy)
    assert np.array_equal(out[:10], wrong[:10])                          # the trunk is not moved
    assert t.dev.from_device(t.d_est, 29, np.float32).tobytes() == out.tobytes()
    pb = t.dev.from_device(t.d_pbest, (t.n, 26), np.float32)
    assert np.all(pb[: max(1, t.n // 4)] == out[:26])
    t._limb_gain, t.limb_margin = None, fw - float(out[26]) + 1e-4      # a gain below the margin: kept as it is
    assert t._refine_limbs(rec) is rec and t._limb_gain is None
    t.limb_margin = 0.0
    best = np.concatenate([truth, [0.0, 0.0, 0.0]]).astype(np.float32)   # fitness 0: nothing beats it
    assert t._refine_limbs(best) is best
    states, adopted = [], 0
    for i in range(4):
        est = t.step(observe_frame(tiny_sequence, obs, i))
        states.append(est.state)
        adopted += "limb_gain" in est.info
        assert np.all(np.isfinite(est.state)) and t.device_seconds_of_last_frame() > 0
    ref = [plain.step(observe_frame(tiny_sequence, obs, i)).state for i in range(4)]
    assert adopted > 0 and not np.array_equal(np.stack(states), np.stack(ref))


def test_limb_refine_default_is_on_for_a_swarm_over_three_or_more_cameras(dev):
    from clpfpso.trackers.base import LIMB_REFINE
    from rig import ring_cameras
    from clpfpso.errors import InputError
    body, cams = clpfpso.BodyModel(), ring_cameras(4, 64, 48, 30.0)
    kw = dict(particles=8, iterations=2, device=dev, size=(64, 48))
    assert Tracker(body, cams, algorithm="pfpso", **kw).limb_refine == LIMB_REFINE > 0
    assert Tracker(body, cams, algorithm="pso", **kw).settings()["limb_refine"] == LIMB_REFINE
    assert Tracker(body, cams[:2], algorithm="pfpso", **kw).limb_refine == 0        # no majority of views
    assert Tracker(body, cams, algorithm="pfpso", prior_weight=0.05, **kw).limb_refine == 0
    assert Tracker(body, cams, algorithm="pf", particles=8, device=dev, size=(64, 48)).limb_refine == 0
    assert Tracker(body, cams[:2], algorithm="pso", limb_refine=4, **kw).limb_refine == 4  # asked for: done
    with pytest.raises(InputError, match="prior_weight"):
        Tracker(body, cams, algorithm="pso", limb_refine=4, prior_weight=0.05, **kw)


def test_a_lost_track_is_moved_back_onto_the_visual_hull(dev, tiny_sequence):
    """After a lost frame, an estimate 900 mm beside the subject (and at rest there) is pulled back onto the
    silhouettes' hull; without recovery it stays beside the subject."""
    truth = tiny_sequence.ground_truth[3][0]
    for recover in (250.0, 0.0):
        t, obs = _tracker(dev, tiny_sequence, "pfpso", particles=32, iterations=4, swarms=2, seed=3,
                          recover_mm=recover)
        for i in range(3):
            t.step(observe_frame(tiny_sequence, obs, i))
        off = t.state.copy()
        off[0] += 900.0                       # the track has left the subject, and stays there...
        t.state = off
        t.dev.write(t.d_est, np.concatenate([off, np.zeros(3)]).astype(np.float32))
        t.dev.write(t.d_last, off.astype(np.float32))
        t.dev.write(t.d_vel, np.zeros(26, np.float32))
        t.dev.write(t.d_pbest, np.repeat(off[None], t.n, 0).astype(np.float32))
        t._boost = 2.0                        # ...and the detector flagged it
        est = t.step(observe_frame(tiny_sequence, obs, 3))
        miss = np.linalg.norm(est.joints[0, :2] - truth[:2])
        if recover:
            assert est.info["recovered_mm"] > 600 and miss < 200.0
        else:
            assert "recovered_mm" not in est.info and miss > 400.0


@pytest.mark.parametrize("algorithm", ["pso", "pfpso"])
def test_reacquire_finds_a_lost_subject_again_and_only_then(dev, tiny_sequence, algorithm, monkeypatch):
    """reacquire: an estimate beside the subject and facing away is replaced by the pose the global search
    finds around the visual hull, written to the estimate and every p_best row; the same seed and frame find
    the same pose; a pose that does not fit better by reacquire_margin is not taken; end to end a frame flagged
    lost runs it and says so, and a tracker without the setting stays lost."""
    import math
    kw = dict(seed=2, **SMALL[algorithm])
    t, obs = _tracker(dev, tiny_sequence, algorithm, reacquire=True, **kw)
    o = observe_frame(tiny_sequence, obs, 0)
    t.fitness.set_observation(o)
    gt = tiny_sequence.ground_truth[0]
    truth = t.body.fit_state(gt)
    lost = truth.copy()
    lost[0] += 600.0
    lost[3] += math.pi
    fl, ft = (float(v) for v in t.fitness.evaluate(np.stack([lost, truth]).astype(np.float32)))
    assert ft < fl - 0.05                                               # the lost pose is far worse
    rec = np.concatenate([lost, [fl, 0.0, 0.0]]).astype(np.float32)
    t._observation = o
    out = t._reacquire(rec)
    assert out is not None and out[26] < fl - t.reacquire_margin
    found = t.body.joints(out[:26].astype(np.float64))[0]
    assert np.linalg.norm(found[0, :2] - gt[0, :2]) < 150.0           # back on the subject
    assert t.dev.from_device(t.d_est, 29, np.float32).tobytes() == out.tobytes()
    assert np.all(t.dev.from_device(t.d_pbest, (t.n, 26), np.float32) == out[:26])
    assert np.all(t.dev.from_device(t.d_pbest_f, t.n, np.float32) == out[26])
    t2, _ = _tracker(dev, tiny_sequence, algorithm, reacquire=True, **kw)
    t2.fitness.set_observation(o)
    t2._observation = o
    assert t2._reacquire(rec).tobytes() == out.tobytes()
    # the margin: what is found must fit better than the estimate by reacquire_margin
    t2.reacquire_margin = fl - float(out[26]) + 1e-4
    assert t2._reacquire(rec) is None
    # end to end: a lost frame (the detector forced) runs it; without the setting the track stays lost
    errs = {}
    for on in (True, False):
        t3, _ = _tracker(dev, tiny_sequence, algorithm, reacquire=on, **kw)
        t3.initialize(state=lost)
        monkeypatch.setattr(t3.lost, "update", lambda f: (True, 1.0))
        est = t3.step(o)
        assert est.info.get("reacquired", False) == on and np.all(np.isfinite(est.state))
        errs[on] = float(np.linalg.norm(est.joints[0, :2] - gt[0, :2]))
    assert errs[True] < 150.0 < errs[False]


@pytest.mark.parametrize("algorithm", ["pf", "apf"])
def test_reacquire_needs_a_swarm_tracker(dev, tiny_sequence, algorithm):
    from clpfpso.errors import InputError
    with pytest.raises(InputError, match="reacquire"):
        _tracker(dev, tiny_sequence, algorithm, reacquire=True, **SMALL[algorithm])


def test_a_hull_that_is_not_the_subject_does_not_move_a_good_track(dev, tiny_sequence, monkeypatch):
    """A hull whose centroid is far from a track that is on the subject (carving artefacts where views overlap
    only partly; the spin's jump put it 474 mm from the pelvis) does not move the track: the moved pose
    explains the frame worse.  A track that has left the subject is still moved back onto the true hull."""
    import clpfpso.hull as H
    t, obs = _tracker(dev, tiny_sequence, "pfpso", particles=32, iterations=4, swarms=2, seed=3)
    o = observe_frame(tiny_sequence, obs, 3)
    on = t.body.fit_state(tiny_sequence.ground_truth[3])
    true_hull = H.visual_hull(t.cameras, o.silhouettes)
    assert np.hypot(*(true_hull.centroid[:2] - on[:2])) < 150.0
    t.state = on.copy()
    t.state[0] += 900.0  # the track has left the subject: moved back
    dx, dy = t._hull_correction(o)
    assert np.hypot(dx, dy) > 600.0 and np.hypot(*(t.state[:2] + (dx, dy) - true_hull.centroid[:2])) < 1.0
    wrong = H.Hull(points=true_hull.points + np.array([600.0, -500.0, 0.0]), voxel_mm=true_hull.voxel_mm,
                   tried=true_hull.tried)
    monkeypatch.setattr(H, "visual_hull", lambda cameras, silhouettes: wrong)
    t.state = on.copy()  # on the subject, the hull elsewhere: not moved
    assert t._hull_correction(o) == (0.0, 0.0)


def test_internal_contours_reach_the_trackers_fitness(dev, tiny_sequence):
    """Tracker(contours=...) builds its fitness with that outline: the estimate's reported fitness is what an
    evaluator with the same outline gives, the settings name it, and a wrong name is an error naming it."""
    from clpfpso.errors import InputError
    from clpfpso.fitness import FitnessEvaluator
    t, obs = _tracker(dev, tiny_sequence, "pfpso", contours="internal", seed=2, w3=0.0, **SMALL["pfpso"])
    assert t.fitness.contours == "internal" and t.settings()["contours"] == "internal"
    o = observe_frame(tiny_sequence, obs, 1)
    est = t.step(o)
    ev = FitnessEvaluator(dev, t.body, obs.cameras, size=obs.working_size, contours="internal")
    ev.set_observation(o)
    f = ev.evaluate(est.state[None])[0]
    assert abs(f - est.fitness) < 1e-6
    outer = FitnessEvaluator(dev, t.body, obs.cameras, size=obs.working_size)
    outer.set_observation(o)
    assert outer.evaluate(est.state[None])[0] != f, "the outline changes the fitness"
    assert "contours" not in _tracker(dev, tiny_sequence, "pf", particles=8)[0].settings()
    with pytest.raises(InputError, match="contours"):
        _tracker(dev, tiny_sequence, "pf", particles=8, contours="inner")


def test_colour_term_learns_its_model_at_the_first_frame_and_reaches_the_fitness(dev, tiny_sequence):
    """Tracker(w3=...) learns the colour model from the initial pose and the first frame it steps
    (clpfpso.appearance.learn on the same inputs gives the same levels), keeps it over the sequence, a new
    initialize() forgets it; the estimate's fitness is the colour evaluator's; the settings name w3; a given
    model is used as it is; observations without colour classes are a clear error."""
    from types import SimpleNamespace
    from clpfpso import appearance as ap
    from clpfpso.errors import InputError
    from clpfpso.fitness import FitnessEvaluator
    seq = tiny_sequence
    t, obs = _tracker(dev, seq, "pfpso", w3=1.0, seed=2, **SMALL["pfpso"])
    assert t.colour and t.colour_model is None and t.settings()["fitness_weights"]["w3"] == 1.0
    o0, o1 = observe_frame(seq, obs, 0), observe_frame(seq, obs, 1)
    assert o0.colour_bins is not None and o0.colour_bins.shape == o0.silhouettes.shape
    x0 = t.state.copy()
    assert t.step(o0).info["colour_model"] == "learned at frame 0"
    want = ap.learn(t.body, obs.cameras, x0, o0, obs.working_size)
    np.testing.assert_array_equal(t.colour_model.levels, want.levels)
    model = t.colour_model
    est = t.step(o1)
    assert t.colour_model is model  # kept, not re-learned
    ev = FitnessEvaluator(dev, t.body, obs.cameras, size=obs.working_size, w3=1.0)
    ev.set_colour_model(model)
    ev.set_observation(o1)
    assert abs(ev.evaluate(est.state[None])[0] - est.fitness) < 1e-6
    plain = FitnessEvaluator(dev, t.body, obs.cameras, size=obs.working_size)
    plain.set_observation(o1)
    assert plain.evaluate(est.state[None])[0] < est.fitness, "f3 < 1 worsens the fitness of the same pose"
    t.initialize(joints=seq.ground_truth[0])
    assert t.colour_model is None
    given, _ = _tracker(dev, seq, "pso", w3=0.5, colour_model=model, **SMALL["pso"])
    given.step(o1)
    assert given.colour_model is model
    given.initialize(joints=seq.ground_truth[0])
    assert given.colour_model is model  # a given model stays
    from clpfpso.trackers.base import COLOUR_WEIGHT
    default, _ = _tracker(dev, seq, "pf", particles=8)
    assert COLOUR_WEIGHT > 0 and default.settings()["fitness_weights"]["w3"] == COLOUR_WEIGHT
    assert "w3" not in _tracker(dev, seq, "pf", particles=8, w3=0.0)[0].settings()["fitness_weights"]
    grey = SimpleNamespace(silhouettes=o0.silhouettes, edge_dist=o0.edge_dist)  # masks without frames
    est = default.step(grey)  # the default term without colour frames: neutral, and said so
    assert est.info["colour_model"].startswith("none") and np.all(default.colour_model.levels == ap.LEVELS)
    assert "colour_model" not in default.step(grey).info
    bare, _ = _tracker(dev, seq, "pf", particles=8, w3=1.0)
    with pytest.raises(InputError, match="colour_bins"):  # asked for: an error
        bare.step(grey)

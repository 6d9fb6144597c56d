"""Many sequences per device (issue 15 item 4, clpfpso.trackers.batch.BatchTracker): B = 1, 2, 3 sequences with
different observations, start poses and seeds in the same launches give, sequence by sequence, the estimate
bits of separate single-sequence trackers with those seeds; the launches per frame do not depend on B."""
from __future__ import annotations

import numpy as np
import pytest

from clpfpso import launch
from clpfpso.body import BodyModel
from clpfpso.errors import InputError
from clpfpso.trackers import Tracker
from clpfpso.trackers.batch import BatchTracker
from test_fused import W, H, _cameras, _observations

FRAMES = 3
CASES = {  # odd sizes: the last swarm is short (33 / 5), a swarm count that does not divide n, stratified
    "pfpso": dict(algorithm="pfpso", particles=33, iterations=4, swarms=5, swap_legs=0.25, resample="stratified"),
    "pfpso-default": dict(algorithm="pfpso", particles=32, iterations=3, swarms=4),
    "pso": dict(algorithm="pso", particles=17, iterations=4, swarms=2, w_end=0.4),
    "pfpso-contours": dict(algorithm="pfpso", particles=16, iterations=3, swarms=2, contours="internal"),
    "pfpso-norefine": dict(algorithm="pfpso", particles=16, iterations=3, swarms=2, limb_refine=0),
}
SEEDS = [5, 2**40 + 7, 123456789]  # the high key word differs too


def _sequences(dev, body, cams, B):
    """B different sequences: their own observations (other noise seeds) and start poses."""
    out = []
    for s in range(B):
        init, obs = _observations(dev, body, cams, FRAMES, seed=s + 1)
        init = init.copy()
        init[0] += 20.0 * s
        out.append((init, obs))
    return out


def _record(est):
    return np.concatenate([est.state, [est.fitness, est.info.get("best_particle", -1), est.info["lost"],
                                       est.info.get("limb_gain", -1.0)]])


def _single(dev, body, cams, case, seed, init, obs):
    # with the same defaults as the batch (the limb refinement on: 4 cameras)
    t = Tracker(body, cams, device=dev, size=(W, H), seed=seed, **case)
    t.initialize(state=init)
    return np.array([_record(t.step(o)) for o in obs])


@pytest.mark.parametrize("B", [1, 2, 3])
@pytest.mark.parametrize("case", sorted(CASES))
def test_batch_equals_separate_runs(dev, case, B):
    body, cams = BodyModel(), _cameras()
    seqs = _sequences(dev, body, cams, B)
    bt = BatchTracker(body, cams, B, seeds=SEEDS[:B], device=dev, size=(W, H), **CASES[case])
    bt.initialize(states=[init for init, _ in seqs])
    got = np.array([[_record(e) for e in bt.step([obs[k] for _, obs in seqs])] for k in range(FRAMES)])
    for s, (init, obs) in enumerate(seqs):
        want = _single(dev, body, cams, CASES[case], SEEDS[s], init, obs)
        assert np.all(np.isfinite(want))
        assert got[:, s].tobytes() == want.tobytes(), (s, np.abs(got[:, s] - want).max())
    # the limb refinement (on by default with these 3 cameras) adopted poses, the same ones (its gain recorded)
    assert np.any(got[..., -1] > 0) == (case != "pfpso-norefine")
    # a test that cannot fail is a defect: the sequences' estimates differ from each other, and they moved
    if B > 1:
        assert got[:, 0, :26].tobytes() != got[:, 1, :26].tobytes()
    assert np.ptp(got[:, 0, 0]) > 0


@pytest.mark.parametrize("case", ["pfpso", "pso"])
def test_batch_of_subjects_and_rigs_equals_separate_runs(dev, case):
    """Each trial its own subject (body) and rig (calibration), of two camera sizes in one canvas (the smaller
    rig's observations are rendered on that canvas too): sequence s has the bits of a separate tracker with
    body s and rig s on that canvas."""
    from rig import ring_cameras
    B = 3
    d = BodyModel().dims
    bodies = [BodyModel(), BodyModel({k: v * 1.08 for k, v in d.items() if k.endswith(("_r1", "_r2"))}),
              BodyModel({**d, "luleg_length": 380.0, "ruleg_length": 380.0, "torso_length": 470.0})]
    rigs = [_cameras(), ring_cameras(3, W, H, 46.0, phase=1.1), ring_cameras(3, W - 8, H - 6, 40.0, phase=0.3)]
    seqs = []
    for s in range(B):
        init, obs = _observations(dev, bodies[s], rigs[s], FRAMES, seed=s + 1)
        seqs.append((init, obs))
    bt = BatchTracker(bodies, rigs, B, seeds=SEEDS, device=dev, size=(W, H), **CASES[case])
    bt.initialize(states=[init for init, _ in seqs])
    got = np.array([[_record(e) for e in bt.step([obs[k] for _, obs in seqs])] for k in range(FRAMES)])
    for s, (init, obs) in enumerate(seqs):
        t = Tracker(bodies[s], rigs[s], device=dev, size=(W, H), seed=SEEDS[s], **CASES[case])
        t.initialize(state=init)
        want = np.array([_record(t.step(o)) for o in obs])
        assert got[:, s].tobytes() == want.tobytes(), (s, np.abs(got[:, s] - want).max())
        # the joints come from the sequence's own body
        est_joints = bodies[s].joints(got[-1, s, :26].astype(np.float64))[0]
        assert np.allclose(est_joints, t.body.joints(t.state)[0])
    # a test that cannot fail: the same observations scored with the shared first body and rig differ
    shared = BatchTracker(bodies[0], rigs[0], B, seeds=SEEDS, device=dev, size=(W, H), **CASES[case])
    shared.initialize(states=[init for init, _ in seqs])
    other = np.array([_record(e) for e in shared.step([obs[0] for _, obs in seqs])])
    assert other[1:].tobytes() != got[0, 1:].tobytes()
    with pytest.raises(InputError, match="rig"):
        BatchTracker(bodies, [rigs[0], rigs[1][:2], rigs[2]], B, seeds=SEEDS, device=dev, size=(W, H),
                     **CASES[case])
    with pytest.raises(InputError, match="body"):
        BatchTracker(bodies[:2], rigs, B, seeds=SEEDS, device=dev, size=(W, H), **CASES[case])


def test_same_seed_same_sequence_twice(dev):
    """Two copies of one sequence with one seed in a batch give identical estimates (no cross-talk)."""
    body, cams = BodyModel(), _cameras()
    (init, obs), = _sequences(dev, body, cams, 1)
    bt = BatchTracker(body, cams, 2, seeds=[9, 9], device=dev, size=(W, H), **CASES["pfpso"])
    bt.initialize(states=[init, init])
    for o in obs:
        a, b = bt.step([o, o])
        assert _record(a).tobytes() == _record(b).tobytes()


@pytest.mark.parametrize("algorithm", ["pfpso", "pso"])
def test_launches_per_frame_do_not_depend_on_B(dev, algorithm):
    body, cams = BodyModel(), _cameras()
    kw = dict(CASES[algorithm])
    counts = {}
    for B in (1, 2, 5):
        seqs = _sequences(dev, body, cams, 1) * B
        bt = BatchTracker(body, cams, B, seeds=list(range(B)), device=dev, size=(W, H), **kw)
        bt.initialize(states=[init for init, _ in seqs])
        bt.step([obs[0] for _, obs in seqs])
        with launch.record() as rec:
            bt.step([obs[1] for _, obs in seqs])
        assert bt.trk.colour and rec.counts["colour_planes"] == 1   # every sequence's colour planes at once
        counts[B] = rec.kernels
    # one single-sequence tracker's frame, the same settings
    init, obs = _sequences(dev, body, cams, 1)[0]
    t = Tracker(body, cams, device=dev, size=(W, H), seed=0, **kw)
    t.initialize(state=init)
    t.step(obs[0])
    with launch.record() as rec:
        t.step(obs[1])
    assert counts[1] == counts[2] == counts[5] == rec.kernels > 0, (counts, rec.kernels)


def test_batch_input_errors(dev):
    body, cams = BodyModel(), _cameras()
    with pytest.raises(InputError, match="seeds"):
        BatchTracker(body, cams, 2, seeds=[1], device=dev, size=(W, H), particles=8, iterations=2)
    with pytest.raises(InputError, match="algorithm"):
        BatchTracker(body, cams, 2, seeds=[1, 2], algorithm="pf", device=dev, size=(W, H), particles=8)
    with pytest.raises(InputError, match="fused"):
        BatchTracker(body, cams, 2, seeds=[1, 2], device=dev, size=(W, H), particles=8, iterations=1)
    with pytest.raises(InputError, match="fused"):
        BatchTracker(body, cams, 2, seeds=[1, 2], device=dev, size=(W, H), particles=8, iterations=4,
                     partition="all:2,arms:2")
    with pytest.raises(InputError, match="tilt_refine is not batched"):
        BatchTracker(body, cams, 2, seeds=[1, 2], device=dev, size=(W, H), particles=8, iterations=2,
                     tilt_refine=True)
    with pytest.raises(InputError, match="limb_refine in a batch runs on the device"):
        BatchTracker(body, cams, 2, seeds=[1, 2], device=dev, size=(W, H), particles=8, iterations=2,
                     limb_refine=8, limb_on_device=False)
    bt = BatchTracker(body, cams, 2, seeds=[1, 2], device=dev, size=(W, H), particles=8, iterations=2)
    with pytest.raises(InputError):
        bt.step([None, None])
    bt.initialize(states=[np.zeros(26), np.zeros(26)])
    with pytest.raises(InputError, match="observations"):
        bt.step([None])


@pytest.mark.parametrize("n,wg", [(31, 3), (16, 5), (17, None)])
def test_batch_gpu_kernel_variants(dev, n, wg):
    """The GPU defaults' kernels (per-camera projection, group-wide swarm arg-min, scalar spans) and small
    forced raster work-groups, batched against separate runs: FitnessEvaluator built by hand for both."""
    from clpfpso.fitness import FitnessEvaluator
    body, cams = BodyModel(), _cameras()
    B = 3
    seqs = _sequences(dev, body, cams, B)
    # with the limb refinement (8 candidates: 33 rows), whose selection projects per camera here
    case = dict(algorithm="pfpso", particles=n, iterations=3, swarms=3, limb_refine=8)

    def fitness(batch):
        return FitnessEvaluator(dev, body, cams, size=(W, H), max_particles=max(n, 33), work_group_size=wg,
                                project_per_camera=True, vector_spans=False, group_argmin=True, batch=batch)
    bt = BatchTracker(body, cams, B, seeds=SEEDS, device=dev, fitness=fitness(B), **case)
    bt.initialize(states=[init for init, _ in seqs])
    got = np.array([[_record(e) for e in bt.step([obs[k] for _, obs in seqs])] for k in range(FRAMES)])
    for s, (init, obs) in enumerate(seqs):
        t = Tracker(body, cams, device=dev, seed=SEEDS[s], fitness=fitness(1), **case)
        t.initialize(state=init)
        want = np.array([_record(t.step(o)) for o in obs])
        assert got[:, s].tobytes() == want.tobytes(), (s, np.abs(got[:, s] - want).max())
    with pytest.raises(InputError, match="sequences"):
        Tracker(body, cams, device=dev, seed=1, fitness=fitness(2), **case)
    # the refinement's rows must fit the batched evaluator (one sequence falls back to the host driver)
    small = FitnessEvaluator(dev, body, cams, size=(W, H), max_particles=n, batch=B)
    with pytest.raises(InputError, match="limb_refine=8 needs a fitness evaluator for 33"):
        BatchTracker(body, cams, B, seeds=SEEDS, device=dev, fitness=small, **case)


def test_evaluator_per_sequence_blocks(dev):
    """FitnessEvaluator.set_body / set_cameras with ``seq`` write only that sequence's block (read back), and
    reject a wrong camera count, a camera larger than the canvas and a sequence outside the batch."""
    import pyopencl as cl
    from clpfpso.fitness import FitnessEvaluator
    from rig import ring_cameras
    body, cams = BodyModel(), _cameras()
    other = BodyModel({"luarm_length": 320.0})
    ev = FitnessEvaluator(dev, body, cams, size=(W, H), max_particles=4, batch=3)

    def blocks(buf, per):
        out = np.empty(buf.size // 4, np.float32)
        cl.enqueue_copy(dev.queue, out, buf)
        return out.reshape(3, per)
    ev.set_body(other, seq=1)
    got = blocks(ev._d_body, body.packed().size)
    assert got[1].tobytes() == other.packed().tobytes()
    assert got[0].tobytes() == got[2].tobytes() == body.packed().tobytes()
    assert ev.body is body and ev.bodies == [body, other, body]
    rig = ring_cameras(3, W, H, 44.0, phase=2.0)
    ev.set_cameras(rig, seq=2)
    per = ev.camera_blocks.size
    got = blocks(ev._d_cams, per)
    want = np.stack([c.packed() for c in rig]).astype(np.float32).reshape(-1)
    assert got[2].tobytes() == want.tobytes() and got[0].tobytes() == got[1].tobytes() != want.tobytes()
    ev.set_body(other)  # None: every block
    assert all(b.tobytes() == other.packed().tobytes() for b in blocks(ev._d_body, body.packed().size))
    with pytest.raises(InputError, match="2 cameras"):
        ev.set_cameras(rig[:2], seq=0)
    with pytest.raises(InputError, match="larger than the working canvas"):
        ev.set_cameras(ring_cameras(3, W + 1, H, 40.0), seq=0)
    with pytest.raises(InputError, match="seq"):
        ev.set_body(body, seq=3)


def test_batch_learns_each_sequences_colour_model_as_its_own_tracker_does(dev):
    """The colour term batched: each sequence learns its colour model from its own start pose and first frame
    (colour classes of its own), so sequence s has the bits of a separate tracker; a model given for one
    sequence is refused by a batch."""
    from types import SimpleNamespace
    from clpfpso import appearance as ap
    B, case = 2, CASES["pfpso-default"]
    body, cams = BodyModel(), _cameras()
    seqs = []
    for s, (init, obs) in enumerate(_sequences(dev, body, cams, B)):
        rng = np.random.default_rng(40 + s)
        # colour classes: the first frame's model pixels one class per part, the rest noise
        seg = ap.segment_maps(body, cams, init, W, H)
        grp = np.append(np.asarray(ap.SEGMENT_GROUP), -1)[seg]
        frames = []
        for sil, edt in obs:
            bins = rng.integers(0, ap.NBINS, sil.shape).astype(np.uint16)
            bins[grp >= 0] = (7 * grp[grp >= 0] + 3 * s).astype(np.uint16)
            frames.append(SimpleNamespace(silhouettes=sil, edge_dist=edt, colour_bins=bins))
        seqs.append((init, frames))
    bt = BatchTracker(body, cams, B, seeds=SEEDS[:B], device=dev, size=(W, H), w3=1.0, **case)
    bt.initialize(states=[init for init, _ in seqs])
    steps = [bt.step([obs[k] for _, obs in seqs]) for k in range(FRAMES)]
    assert all(e.info["colour_model"] == "learned at frame 0" for e in steps[0])
    got = np.array([[_record(e) for e in row] for row in steps])
    models = [q.colour_model for q in bt._seqs]
    assert not np.array_equal(models[0].levels, models[1].levels)
    for s, (init, obs) in enumerate(seqs):
        t = Tracker(body, cams, device=dev, size=(W, H), seed=SEEDS[s], w3=1.0, **case)
        t.initialize(state=init)
        want = np.array([_record(t.step(o)) for o in obs])
        np.testing.assert_array_equal(t.colour_model.levels, models[s].levels)
        assert got[:, s].tobytes() == want.tobytes(), (s, np.abs(got[:, s] - want).max())
    plain = BatchTracker(body, cams, B, seeds=SEEDS[:B], device=dev, size=(W, H), w3=0.0, **case)
    plain.initialize(states=[init for init, _ in seqs])
    assert np.array([_record(e) for e in plain.step([obs[0] for _, obs in seqs])]).tobytes() != got[0].tobytes()
    with pytest.raises(InputError, match="colour_model"):
        BatchTracker(body, cams, B, seeds=SEEDS[:B], device=dev, size=(W, H), colour_model=models[0], **case)

"""Fused launches (issue 11 item 4): every tracker gives the same estimate bits with tuning ``fused=True`` (the
default: moves fused with the projection, the raster with its combine / p_best / g_best / log-weight
epilogue) as with ``fused=False`` (one launch per stage); and the fused kernels against the un-fused ones at
sizes around powers of two, odd swarms and small forced work-groups."""
from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

from clpfpso import launch
from clpfpso.body import BodyModel
from clpfpso.fitness import REC_FLOATS, FitnessEvaluator
from clpfpso.trackers import Tracker
from rig import ring_cameras

W, H = 48, 36


def _cameras(k=3):
    return ring_cameras(k, W, H, 40.0, phase=0.3)


def _observations(dev, body, cams, frames, seed=0):
    """Silhouettes of a moving pose (rendered by the fitness' own raster), so the fitness has a real optimum."""
    ev = FitnessEvaluator(dev, body, cams, size=(W, H), max_particles=4)
    rng = np.random.default_rng(seed)
    base = np.zeros(26)
    base[2] = 900.0
    out = []
    for k in range(frames):
        s = base.copy()
        s[0] = 15.0 * k
        s[5] = 0.05 * k
        s[10:26] += rng.normal(0, 0.05, 16)
        s = np.clip(s, body.lower, body.upper)
        ev.set_observation((np.zeros((len(cams), H, W), np.uint8), np.ones((len(cams), H, W), np.float32)))
        sil = ev.render(s[None].astype(np.float32))[0]
        edt = np.clip(rng.random((len(cams), H, W)).astype(np.float32), 0, 1)
        out.append((sil, edt))
    return base, out


def _run(dev, algorithm, fused, frames=4, **kw):
    body = BodyModel()
    cams = _cameras()
    init, obs = _observations(dev, body, cams, frames)
    if kw.get("w3"):  # the colour term: random colour classes and a random colour model
        from types import SimpleNamespace
        from clpfpso import appearance as ap
        rng = np.random.default_rng(11)
        kw["colour_model"] = ap.ColourModel(rng.integers(0, ap.LEVELS + 1, (ap.NGROUPS, ap.NBINS)))
        obs = [SimpleNamespace(silhouettes=s, edge_dist=e,
                               colour_bins=rng.integers(0, ap.NBINS, s.shape).astype(np.uint16)) for s, e in obs]
    t = Tracker(body, cams, algorithm=algorithm, device=dev, size=(W, H), seed=5, fused=fused, **kw)
    assert t.fused == fused
    t.initialize(state=init)
    recs = []
    for o in obs:
        t.fitness.set_observation(o)
        est = t.track_frame()
        recs.append(np.concatenate([est.state, [est.fitness]]))
    return np.array(recs), t


CASES = {
    "pf": dict(particles=257),
    "pf-ess": dict(particles=64, resample_every_frame=False, ess_threshold=0.7),
    "pso": dict(particles=33, iterations=5),
    "pso-swarms": dict(particles=31, iterations=4, swarms=3, w_end=0.4),
    "pso-swap": dict(particles=16, iterations=3, swap_legs=0.3, swap_arms=0.2, limb_jump=0.3),
    "pfpso": dict(particles=40, iterations=5, swarms=4),
    "pfpso-odd": dict(particles=33, iterations=4, swarms=5, swap_legs=0.25, resample="stratified", limb_jump=0.2),
    "apf": dict(particles=65, layers=3),
    "pfpso-contours": dict(particles=24, iterations=3, swarms=2, contours="internal"),  # the rank planes too
    "pfpso-colour": dict(particles=24, iterations=3, swarms=2, w3=0.8),  # the colour planes and rank planes
    "pf-colour": dict(particles=64, w3=1.0),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_fused_and_unfused_give_the_same_bits(dev, case):
    algorithm = case.split("-")[0]
    a, ta = _run(dev, algorithm, True, **CASES[case])
    b, tb = _run(dev, algorithm, False, **CASES[case])
    assert np.all(np.isfinite(a))
    assert a.tobytes() == b.tobytes(), np.abs(a - b).max()
    # the trackers really moved (a test that cannot fail is a defect): estimates differ between frames
    assert np.ptp(a[:, 0]) > 0


@pytest.mark.parametrize("case", ["pf", "pfpso-odd", "apf", "pso-swarms", "pfpso-colour"])
def test_serial_raster_gives_the_group_bits_in_every_epilogue(dev, case, monkeypatch):
    """The serial raster (one work-item per record, raster.cl FIT_SERIAL, the default on CPUs) and the
    work-group raster give the same estimates bit for bit through the fused epilogues (combine, p_best and
    g_best, log-weights) and the limb refinement's rasters, for the same FIT_WG."""
    algorithm = case.split("-")[0]
    init = FitnessEvaluator.__init__
    out = {}
    for serial in (False, True):
        def forced(self, *a, _serial=serial, **kw):
            kw["serial"] = _serial
            init(self, *a, **kw)
        monkeypatch.setattr(FitnessEvaluator, "__init__", forced)
        out[serial], t = _run(dev, algorithm, True, **CASES[case])
        assert t.fitness.serial is serial
    assert np.all(np.isfinite(out[True])) and np.ptp(out[True][:, 0]) > 0
    assert out[True].tobytes() == out[False].tobytes(), np.abs(out[True] - out[False]).max()


@pytest.mark.parametrize("algorithm,kw", [("pso", dict(partition="hierarchical", iterations=6)),
                                          ("pfpso", dict(prior_weight=0.05, iterations=3))])
def test_fused_falls_back_where_it_cannot_apply(dev, algorithm, kw):
    """Partitioned stages and the motion prior put launches between the update and the evaluation: those
    trackers take the un-fused path although fused=True (the default) asks for it, and still track."""
    body = BodyModel()
    cams = _cameras()
    init, obs = _observations(dev, body, cams, 2)
    t = Tracker(body, cams, algorithm=algorithm, device=dev, size=(W, H), seed=5, particles=16, **kw)
    assert t.fused is False
    t.initialize(state=init)
    for o in obs:
        t.fitness.set_observation(o)
        assert np.all(np.isfinite(t.track_frame().state))


@pytest.mark.parametrize("algorithm,kw,bound", [
    ("pso", dict(particles=33, iterations=5), 1 + 3 + 2 * 4 + 1),
    ("pfpso", dict(particles=40, iterations=5, swarms=4), 1 + 2 + 7 + 1 + 2 * 4 + 1),
])
def test_fused_swarm_iteration_is_two_launches(dev, algorithm, kw, bound):
    _, t = _run(dev, algorithm, True, frames=1, limb_refine=0, **kw)   # the swarm's launches alone
    with launch.record() as rec:
        t.track_frame()
    by = rec.counts
    assert by["pso_move_project"] == kw["iterations"] - 1
    assert by["fitness_raster+pbest"] == kw["iterations"] - 1
    assert "pso_update" not in by and "pso_pbest" not in by and "segmented_argmin" not in by
    assert rec.kernels <= bound, dict(by)


def test_fused_counters_are_reset(dev):
    """The last-block-done counters are back to 0 after every frame (else the next launch miscounts)."""
    _, t = _run(dev, "pfpso", True, frames=2, particles=37, iterations=3, swarms=3)
    counts = t.dev.from_device(t.d_counts, t.n + t.swarms, np.uint32)
    assert not counts.any()


# ---- the fused kernels against the un-fused ones and the numpy twins ------------------------------------------
def _kernel_inputs(dev, n, swarm, rng, body):
    x = np.zeros((n, 26), np.float32)
    x[:, 2] = 900.0
    x += rng.normal(0, 0.2, (n, 26)).astype(np.float32) * (np.asarray(body.upper) > np.asarray(body.lower))
    x[:, :3] += rng.normal(0, 40.0, (n, 3)).astype(np.float32)
    x = np.clip(x, body.lower, body.upper).astype(np.float32)
    v = rng.normal(0, 0.05, (n, 26)).astype(np.float32)
    pbest = np.clip(x + rng.normal(0, 0.1, (n, 26)), body.lower, body.upper).astype(np.float32)
    pbest_f = rng.uniform(0.3, 1.0, n).astype(np.float32)
    pbest_f[rng.integers(0, n)] = np.inf  # a p_best never evaluated (NaN fitness at the start)
    nsw = -(-n // swarm)
    gidx = np.array([rng.integers(s * swarm, min(n, (s + 1) * swarm)) for s in range(nsw)], np.int32)
    return x, v, pbest, pbest_f, gidx


@pytest.mark.parametrize("n,swarm", [(1, 1), (15, 4), (16, 16), (17, 5)])
@pytest.mark.parametrize("per_camera,wg,group_argmin", [(True, 3, True), (False, 8, False), (True, None, True),
                                                         (False, None, False)])
def test_fused_pso_iteration_kernels(dev, n, swarm, per_camera, wg, group_argmin):
    """pso_move_project = pso_update + fitness_project, and the raster's "pbest" epilogue = fitness_combine +
    pso_pbest + segmented_argmin (+ select_best), bit for bit; the moves against the numpy twin."""
    from clpfpso import reference as R
    rng = np.random.default_rng(1000 * n + swarm)
    body = BodyModel()
    cams = _cameras(2 if n % 2 else 3)
    # group_argmin True: the GPU defaults' combination (scalar spans, per-camera projection where per_camera)
    ev = FitnessEvaluator(dev, body, cams, size=(W, H), max_particles=n, work_group_size=wg,
                          project_per_camera=per_camera, vector_spans=not group_argmin)
    _, obs = _observations(dev, body, cams, 1, seed=n)
    ev.set_observation(obs[0])
    x, v, pbest, pbest_f, gidx = _kernel_inputs(dev, n, swarm, rng, body)
    nsw = len(gidx)
    sigma = np.full(26, 0.05, np.float32)
    sigma[:3] = 30.0
    masks = np.ones((3, 26), np.float32)
    lo, hi = np.asarray(body.lower, np.float32), np.asarray(body.upper, np.float32)
    u32, f32 = np.uint32, np.float32
    frame = dev.to_device(np.array([7, 0, 0, 0], np.uint32))
    d = {k: dev.to_device(a) for k, a in dict(x=x, v=v, pbest=pbest, pbest_f=pbest_f, gidx=gidx, sigma=sigma,
                                                masks=masks, lo=lo, hi=hi).items()}
    xo, vo = dev.empty(x.nbytes), dev.empty(v.nbytes)
    move = ev.fused_project_launch(
        "pso_move_project", n, d["x"], d["v"], xo, vo, d["pbest"], d["gidx"], u32(swarm), f32(0.7), f32(1.5),
        f32(1.5), d["sigma"], f32(2.0), d["masks"], d["lo"], d["hi"], u32(11), u32(3), frame, u32(2), u32(5), u32(n),
        names=("x", "v", "xo", "vo", "pbest", "gbest_idx", "swarm_size", "w", "c1", "c2", "sigma", "vmax_scale",
               "mask", "lower", "upper", "key_lo", "key_hi", "framep", "iter", "stream", "n"))
    move()
    gx = dev.from_device(xo, (n, 26), np.float32)
    gv = dev.from_device(vo, (n, 26), np.float32)
    rec = dev.from_device(ev._d_rec, (n, len(cams), REC_FLOATS), np.float32)
    # the un-fused pso_update on copies: the same bits
    prg = dev.program(("philox.cl", "trackers.cl"))
    ux, uv = dev.to_device(x), dev.to_device(v)
    k = cl.Kernel(prg, "pso_update")
    args = [ux, uv, d["pbest"], d["gidx"], u32(swarm), f32(0.7), f32(1.5), f32(1.5), d["sigma"], f32(2.0),
            d["masks"], d["lo"], d["hi"], u32(11), u32(3), frame, u32(2), u32(5), u32(n)]
    k.set_args(*args)
    cl.enqueue_nd_range_kernel(dev.queue, k, (n,), None)
    assert gx.tobytes() == dev.from_device(ux, (n, 26), np.float32).tobytes()
    assert gv.tobytes() == dev.from_device(uv, (n, 26), np.float32).tobytes()
    wx, wv = R.trk_pso_update(x, v, pbest, gidx, swarm, 0.7, 1.5, 1.5, sigma, 2.0, masks, lo, hi,
                              (3 << 32) | 11, 7, 2, 5)
    np.testing.assert_allclose(gx, wx, atol=2e-4, rtol=1e-5)  # fma contraction on a device: a few ulp
    assert np.any(gx != x)
    # the records: those of fitness_project for the moved rows
    assert rec.tobytes() == ev.records(gx).tobytes()

    # the raster with the p_best epilogue, selecting the estimate as the last iteration does
    counts = dev.to_device(np.zeros(n + nsw + 1, np.uint32))
    f_out, gf, est = dev.empty(4 * n), dev.empty(4 * nsw), dev.empty(4 * 29)
    ev_f = ev.evaluate(gx)  # un-fused: project + raster + combine (overwrites the records: project again)
    move()
    raster = ev.fused_raster_launch("pbest", n, counts=counts, f_out=f_out, xs=xo, pbest=d["pbest"],
                                    pbest_f=d["pbest_f"], gbest_idx=d["gidx"], gbest_f=gf, swarm_size=swarm,
                                    select=(nsw, est), group_argmin=group_argmin)
    raster()
    got_f = dev.from_device(f_out, n, np.float32)
    assert got_f.tobytes() == ev_f.tobytes()
    better = ev_f < pbest_f
    want_pf = np.where(better, ev_f, pbest_f).astype(np.float32)
    want_pb = np.where(better[:, None], gx, pbest)
    got_pf = dev.from_device(d["pbest_f"], n, np.float32)
    got_pb = dev.from_device(d["pbest"], (n, 26), np.float32)
    assert got_pf.tobytes() == want_pf.tobytes() and got_pb.tobytes() == want_pb.tobytes()
    wi, wvals = R.segmented_argmin(want_pf, swarm)
    assert np.array_equal(dev.from_device(d["gidx"], nsw, np.int32), wi)
    assert dev.from_device(gf, nsw, np.float32).tobytes() == np.asarray(wvals, np.float32).tobytes()
    b = int(np.argmin(wvals))
    got_est = dev.from_device(est, 29, np.float32)
    assert got_est[:26].tobytes() == want_pb[wi[b]].tobytes() and got_est[26] == wvals[b] and got_est[27] == wi[b]
    assert not dev.from_device(counts, n + nsw + 1, np.uint32).any()  # reset for the next launch
    # a second launch on the same counters gives the same answer (nothing improves: p_best = these rows)
    raster()
    assert dev.from_device(d["pbest_f"], n, np.float32).tobytes() == want_pf.tobytes()
    assert np.array_equal(dev.from_device(d["gidx"], nsw, np.int32), wi)


@pytest.mark.parametrize("n", [1, 31, 32, 33])
def test_fused_predict_and_log_weight_kernels(dev, n):
    """propagate_project = propagate + swap_sides + fitness_project, and the raster's "logw" epilogue =
    fitness_combine + log_weights, bit for bit (forced raster work-group of 5)."""
    rng = np.random.default_rng(n)
    body = BodyModel()
    cams = _cameras()
    ev = FitnessEvaluator(dev, body, cams, size=(W, H), max_particles=n, work_group_size=5,
                          project_per_camera=bool(n % 2))
    _, obs = _observations(dev, body, cams, 1, seed=n)
    ev.set_observation(obs[0])
    src, _, _, _, _ = _kernel_inputs(dev, n, 1, rng, body)
    idx = rng.integers(0, n, n).astype(np.int32)
    sigma = np.full(26, 0.05, np.float32)
    lo, hi = np.asarray(body.lower, np.float32), np.asarray(body.upper, np.float32)
    drift = rng.normal(0, 0.01, 26).astype(np.float32)
    u32, f32, i32 = np.uint32, np.float32, np.int32
    frame = dev.to_device(np.array([4, 0, 0, 0], np.uint32))
    d = {k: dev.to_device(a) for k, a in dict(src=src, idx=idx, sigma=sigma, lo=lo, hi=hi, drift=drift).items()}
    xo = dev.empty(src.nbytes)
    names = ("x", "src", "idx", "use_idx", "src_rows", "drift", "sigma", "scale", "lower", "upper", "key_lo",
             "key_hi", "framep", "iter", "stream", "frac_legs", "frac_arms", "frac_jump", "jump_scale", "frac_tilt",
             "tilt_scale", "swap_iter", "swap_stream", "n")
    pred = ev.fused_project_launch("propagate_project", n, xo, d["src"], d["idx"], i32(1), i32(n), d["drift"],
                                   d["sigma"], f32(0.8), d["lo"], d["hi"], u32(5), u32(0), frame, u32(1), u32(2),
                                   f32(0.4), f32(0.3), f32(0.5), f32(6.0), f32(0.4), f32(0.3), u32(0), u32(9), u32(n),
                                   names=names)
    pred()
    got = dev.from_device(xo, (n, 26), np.float32)
    rec = dev.from_device(ev._d_rec, (n, len(cams), REC_FLOATS), np.float32)
    prg = dev.program(("philox.cl", "trackers.cl"))
    ux = dev.empty(src.nbytes)
    k1, k2 = cl.Kernel(prg, "propagate"), cl.Kernel(prg, "swap_sides")
    a1 = [ux, d["src"], d["idx"], i32(1), i32(n), d["drift"], d["sigma"], f32(0.8), d["lo"], d["hi"], u32(5), u32(0),
          frame, u32(1), u32(2), u32(n)]
    a2 = [ux, f32(0.4), f32(0.3), f32(0.5), f32(6.0), f32(0.4), f32(0.3), d["sigma"], d["lo"], d["hi"], u32(5),
          u32(0), frame, u32(0), u32(9), u32(n)]
    k1.set_args(*a1)
    cl.enqueue_nd_range_kernel(dev.queue, k1, (n,), None)
    k2.set_args(*a2)
    cl.enqueue_nd_range_kernel(dev.queue, k2, (n,), None)
    want = dev.from_device(ux, (n, 26), np.float32)
    assert got.tobytes() == want.tobytes()
    assert rec.tobytes() == ev.records(got).tobytes()
    # raster + combine + log-weights (accumulating onto the previous ones)
    lw0 = rng.normal(-1, 0.5, n).astype(np.float32)
    d_lw, f_out = dev.to_device(lw0), dev.empty(4 * n)
    counts = dev.to_device(np.zeros(n + 2, np.uint32))
    want_f = ev.evaluate(got)
    pred()
    ev.fused_raster_launch("logw", n, counts=counts, f_out=f_out, lw=d_lw, beta=25.0, accumulate=True)()
    assert dev.from_device(f_out, n, np.float32).tobytes() == want_f.tobytes()
    kl = cl.Kernel(prg, "log_weights")
    d_lw2 = dev.to_device(lw0)
    a3 = [d_lw2, dev.to_device(want_f), f32(25.0), i32(0), i32(1), u32(n)]
    kl.set_args(*a3)
    cl.enqueue_nd_range_kernel(dev.queue, kl, (n,), None)
    assert dev.from_device(d_lw, n, np.float32).tobytes() == dev.from_device(d_lw2, n, np.float32).tobytes()
    assert not dev.from_device(counts, n + 2, np.uint32).any()


def test_fused_snapshot_leaves_the_fitness_out_and_resumes_bit_for_bit(dev):
    """A fused launch's arguments reach the fitness evaluator's buffers (observation, records): snapshots still
    leave them out, and a restored tracker continues with the same bits."""
    from clpfpso.trackers.snapshot import _parts, restore, snapshot
    body = BodyModel()
    cams = _cameras()
    init, obs = _observations(dev, body, cams, 3)
    kw = dict(algorithm="pfpso", device=dev, size=(W, H), seed=5, particles=20, iterations=3, swarms=2)
    a = Tracker(body, cams, **kw)
    assert a.fused
    a.initialize(state=init)
    for o in obs[:2]:
        a.fitness.set_observation(o)
        a.track_frame()
    fit_ids = {id(v) for v in vars(a.fitness).values() if isinstance(v, cl.Buffer)}
    assert fit_ids and not fit_ids & {id(b) for b in _parts(a)[0].values()}
    snap = snapshot(a)
    b = Tracker(body, cams, **kw)
    restore(b, snap)
    ests = []
    for t in (a, b):
        t.fitness.set_observation(obs[2])
        e = t.track_frame()
        ests.append(np.concatenate([e.state, [e.fitness]]))
    assert ests[0].tobytes() == ests[1].tobytes()


@pytest.mark.parametrize("n,swarm", [(1, 1), (15, 4), (16, 16), (17, 5)])
@pytest.mark.parametrize("wg", [1, 4, 64])
@pytest.mark.parametrize("use_idx", [False, True])
def test_pso_gather_start_is_gather_start_and_argmin(dev, n, swarm, wg, use_idx):
    """trackers.cl pso_gather_start = gather_rows + pso_start + segmented_argmin, bit for bit (NaN fitness
    included; one work-group per swarm of any size)."""
    from clpfpso import reference as R
    rng = np.random.default_rng(7 * n + swarm + wg)
    src = rng.normal(size=(n, 26)).astype(np.float32)
    srcf = rng.uniform(size=n).astype(np.float32)
    srcf[rng.integers(0, n)] = np.nan
    idx = rng.integers(0, n, n).astype(np.int32)
    sigma = rng.uniform(0.1, 0.3, 26).astype(np.float32)
    nsw = -(-n // swarm)
    u32, f32, i32 = np.uint32, np.float32, np.int32
    frame = dev.to_device(np.array([6, 0, 0, 0], np.uint32))
    prg = dev.program(("philox.cl", "trackers.cl"))
    d_src, d_srcf, d_idx, d_sig = (dev.to_device(a) for a in (src, srcf, idx, sigma))
    outs = []
    for fused in (True, False):
        dst = dev.to_device(src) if not use_idx else dev.empty(src.nbytes)
        dstf = dev.to_device(srcf) if not use_idx else dev.empty(srcf.nbytes)
        v, pb, pf = dev.empty(src.nbytes), dev.empty(src.nbytes), dev.empty(4 * n)
        gi, gf = dev.empty(4 * nsw), dev.empty(4 * nsw)
        keep = [dst, dstf, v, pb, pf, gi, gf]
        if fused:
            k = cl.Kernel(prg, "pso_gather_start")
            args = [dst, d_src if use_idx else dst, dstf, d_srcf if use_idx else dstf, d_idx, i32(use_idx), v, pb,
                    pf, d_sig, f32(0.5), u32(3), u32(1), frame, u32(0), u32(6), u32(swarm), u32(n), gi, gf,
                    cl.LocalMemory(4 * wg), cl.LocalMemory(4 * wg)]
            k.set_args(*args)
            cl.enqueue_nd_range_kernel(dev.queue, k, (nsw * wg,), (wg,))
        else:
            if use_idx:
                kg = cl.Kernel(prg, "gather_rows")
                ag = [dst, d_src, dstf, d_srcf, d_idx, i32(1), u32(n)]
                kg.set_args(*ag)
                cl.enqueue_nd_range_kernel(dev.queue, kg, (n,), None)
            ks = cl.Kernel(prg, "pso_start")
            a_s = [dst, dstf, v, pb, pf, d_sig, f32(0.5), u32(3), u32(1), frame, u32(0), u32(6), u32(n)]
            ks.set_args(*a_s)
            cl.enqueue_nd_range_kernel(dev.queue, ks, (n,), None)
            i, val = R.segmented_argmin(dev.from_device(pf, n, np.float32), swarm)
            dev.write(gi, i)
            dev.write(gf, val)
        outs.append([dev.from_device(b, b.size // 4, np.float32).tobytes() for b in keep])
    assert outs[0] == outs[1]
    got_pf = np.frombuffer(outs[0][4], np.float32)
    f_in = srcf[idx] if use_idx else srcf
    assert np.array_equal(np.isinf(got_pf), np.isnan(f_in)) and not np.isnan(got_pf).any()  # NaN -> +inf

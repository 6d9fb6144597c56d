"""Fused launches (issue 11 item 4): every tracker gives the same estimate bits with tuning ``fused=True`` (the
default: moves fused with the projection, the raster with its combine / p_best / g_best / log-weight
epilogue) as with ``fused=False`` (one launch per stage); and the fused kernels against the un-fused ones at
sizes around powers of two, odd swarms and small forced work-groups."""
from __future__ import annotations

import numpy as np
import pytest

from clpfpso import launch
from clpfpso.body import BodyModel
from clpfpso.camera import Camera
from clpfpso.fitness import FitnessEvaluator
from clpfpso.trackers import Tracker

W, H = 48, 36


def _cameras(k=3):
    K = np.array([[40.0, 0, W / 2], [0, 40.0, H / 2], [0, 0, 1]])
    cams = []
    for i, a in enumerate(np.linspace(0, 2 * np.pi, k, endpoint=False) + 0.3):
        c = np.array([4000 * np.cos(a), 4000 * np.sin(a), 1000.0])
        z = -c / np.linalg.norm(c)
        x = np.cross(z, [0, 0, 1.0]); x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        cams.append(Camera.opencv(f"c{i}", W, H, K, np.zeros(5), R, -R @ c))
    return cams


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
    "pso-swap": dict(particles=16, iterations=3, swap_legs=0.3, swap_arms=0.2),
    "pfpso": dict(particles=40, iterations=5, swarms=4),
    "pfpso-odd": dict(particles=33, iterations=4, swarms=5, swap_legs=0.25, resample="stratified"),
    "apf": dict(particles=65, layers=3),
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
    _, t = _run(dev, algorithm, True, frames=1, **kw)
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

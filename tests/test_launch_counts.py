"""Kernel launches per tracker frame, counted with clpfpso.launch.record().  The bounds are the counts of the
fused path (tuning ``fused``, the default; issue 11 item 4): a change that adds launches to a frame fails here.
The settings are those of the benchmarks (PF 4000, PSO and PF-PSO 300 x 10, APF 5 layers); the images are tiny,
since the count does not depend on them (it does on the particle count through the scan levels)."""
from __future__ import annotations

import numpy as np
import pytest

from clpfpso import launch
from clpfpso.body import BodyModel
from clpfpso.trackers import Tracker
from rig import ring_cameras

W, H = 32, 24
# algorithm -> (settings, kernel launches per frame at most, device-to-device copies per frame at most), counted
# on 2026-12-16 at the fused-launch commit (not counted: the frame-word write and the estimate read-back, 1 each).
# Before the fusion: PF 18, PSO 62, PF-PSO 71, APF 67.  What is left per frame: motion_update 1; PSO: predict +
# projection 1, raster + combine 1, pso_start + g_best 1, 2 per further iteration (the last one also selects
# the estimate); PF-PSO: predict + projection 1, raster + combine + log-weights 1, resampling 2 (resample_prepare:
# max, weights, both scans, normalisation, positions; resample_pick), gather + start + g_best 1, 2 per
# iteration; PF: resampling 2, predict + projection 1, raster + combine + log-weights 1, weighted mean 1; APF per
# layer: resampling 2, diffuse + projection 1, raster + combine 1, beta + log-weights 1; + weighted mean 1.
# The swarms are counted without the limb refinement after the frame (limb_refine=0); "pfpso-refined" is PF-PSO
# with its default refinement on the device (refine.cl, the same launches every frame: per round the candidates
# with their projection 1, their raster 1, the selection with the combination's projection 1, its raster 1;
# the finish 1).
BOUNDS = {
    "pf": (dict(particles=4000), 6, 1),
    "pso": (dict(particles=300, iterations=10, swarms=1, limb_refine=0), 22, 0),
    "pfpso": (dict(particles=300, iterations=10, swarms=4, limb_refine=0), 24, 0),
    "pfpso-refined": (dict(algorithm="pfpso", particles=300, iterations=10, swarms=4), 24 + 3 * 4 + 1, 0),
    "apf": (dict(particles=500, layers=5), 27, 5),
}


def _cameras():
    return ring_cameras(4, W, H, 30.0)


@pytest.mark.parametrize("algorithm", sorted(BOUNDS))
def test_launches_per_frame_do_not_grow(dev, algorithm, record_property):
    kw, max_kernels, max_copies = BOUNDS[algorithm]
    kw = {"algorithm": algorithm, **kw}
    body = BodyModel()
    t = Tracker(body, _cameras(), device=dev, size=(W, H), seed=1, **kw)
    state = np.zeros(26)
    state[2] = 900.0
    t.initialize(state=state)
    rng = np.random.default_rng(0)
    sil = (rng.random((4, H, W)) < 0.2).astype(np.uint8)
    t.fitness.set_observation((sil, np.full((4, H, W), 0.5, np.float32)))
    counts = []
    for _ in range(3):  # frame 0 differs for PF and APF (nothing to resample yet): count frames 1 and 2
        with launch.record() as rec:
            t.track_frame()
        counts.append((rec.kernels, rec.copies, rec.counts))
    kernels, copies, by_name = counts[-1]
    if not t.limb_refine:   # (the refinement's combinations and adoption depend on the frame)
        assert counts[1][:2] == counts[2][:2]
    print(f"{algorithm} {kw}: {kernels} kernel launches + {copies} copies per frame: {dict(by_name)}")
    record_property("launches_per_frame", kernels)
    assert kernels > 0
    assert kernels <= max_kernels, dict(by_name)
    assert copies <= max_copies, dict(by_name)

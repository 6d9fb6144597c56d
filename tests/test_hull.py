"""The visual hull (clpfpso.hull) of silhouettes rendered from a known body pose."""
from __future__ import annotations

import numpy as np
import pytest

from clpfpso.body import BodyModel
from clpfpso.errors import InputError
from clpfpso.fitness import FitnessEvaluator
from clpfpso.hull import visual_hull
from clpfpso.observe import Observation
from clpfpso.synth.rig import default_rig

W, H = 240, 135


@pytest.fixture(scope="module")
def scene(request):
    from clpfpso.device import open_device
    dev = open_device(None)
    cams = [c.resized(W, H) for c in default_rig(960, 540, seed=2)]
    body = BodyModel()
    state = body.neutral_state((400.0, -300.0), heading=0.7)
    state[11] = 1.2                               # left arm raised forward
    ev = FitnessEvaluator(dev, body, cams, size=(W, H), max_particles=1)
    C = len(cams)
    ev.set_observation(Observation(silhouettes=np.zeros((C, H, W), np.uint8), edge_dist=np.ones((C, H, W), np.float32),
                                   edges=np.zeros((C, H, W), np.uint8)))
    masks = ev.render(state[None].astype(np.float32))[0]
    return cams, body, state, masks


def test_hull_finds_the_subject(scene):
    cams, body, state, masks = scene
    hull = visual_hull(cams, masks)
    assert not hull.empty
    # the body's points (sampled along its cones' axes) lie in the hull's box; its centroid is near the root
    E = body.forward(state)[0]
    axis_pts = (E[:, 0, None, :] * (1 - np.linspace(0, 1, 5))[None, :, None]
                + E[:, 1, None, :] * np.linspace(0, 1, 5)[None, :, None]).reshape(-1, 3)
    lo, hi = hull.points.min(0) - hull.voxel_mm, hull.points.max(0) + hull.voxel_mm
    assert np.all((axis_pts >= lo) & (axis_pts <= hi))
    assert np.linalg.norm(hull.centroid[:2] - state[:2]) < 150.0
    assert abs(hull.top - body.joints(state)[0][2, 2]) < 120.0
    assert 20.0 < hull.volume_l < 400.0       # a person is ~70 litres; the hull of 4 views is larger


def test_noise_specks_are_not_the_subject_and_empty_views_give_an_empty_hull(scene):
    cams, _, state, masks = scene
    noisy = masks.copy()
    rng = np.random.default_rng(0)
    for m in noisy:                                # a few isolated speck pixels per view
        m[rng.integers(0, H, 6), rng.integers(0, W, 6)] = 1
    hull = visual_hull(cams, noisy)
    assert np.linalg.norm(hull.centroid[:2] - state[:2]) < 150.0
    assert visual_hull(cams, np.zeros_like(masks)).empty


def test_bad_input_is_a_clear_error(scene):
    cams, _, _, masks = scene
    with pytest.raises(InputError, match="silhouettes"):
        visual_hull(cams, masks[:2])
    with pytest.raises(InputError, match="silhouette of camera"):
        visual_hull(cams, masks[:, :10, :10])

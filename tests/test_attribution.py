"""clpfpso.attribution: neighbours at a fixed joint distance, and the model/search attribution of errors."""
from __future__ import annotations

import numpy as np
import pytest

from clpfpso.attribution import attribute, neighbours, summarize, tracking_setup
from clpfpso.body import BodyModel
from clpfpso.errors import InputError


@pytest.mark.parametrize("n", [1, 7, 16, 17])
def test_neighbours_lie_at_the_distance_within_limits_and_follow_the_seed(n):
    body = BodyModel()
    x = body.neutral_state(position=(100.0, -50.0), heading=0.7)
    x[12] = 0.4  # a shoulder DOF off its neutral value
    X, d = neighbours(body, x, n, 50.0, rng=3)
    assert X.shape == (n, 26) and d.shape == (n,)
    assert np.all(X >= body.lower) and np.all(X <= body.upper)
    j0 = body.joints(x)[0]
    measured = np.linalg.norm(body.joints(X) - j0, axis=-1).mean(axis=1)
    np.testing.assert_allclose(measured, d)
    np.testing.assert_allclose(d, 50.0, atol=0.05)
    X2, _ = neighbours(body, x, n, 50.0, rng=3)
    X3, _ = neighbours(body, x, n, 50.0, rng=4)
    assert np.array_equal(X, X2)
    assert not np.allclose(X, X3)
    assert len({tuple(np.round(r, 6)) for r in X}) == n  # distinct directions


def test_neighbours_reject_bad_arguments():
    body = BodyModel()
    with pytest.raises(InputError):
        neighbours(body, body.neutral_state(), 0)
    with pytest.raises(InputError):
        neighbours(body, body.neutral_state(), 4, distance_mm=0.0)


def _records(f_truth, f_neigh, runs):
    return {"truth": {"f": f_truth, "f_neighbours": f_neigh, "fit_rms_mm": [1.0] * len(f_truth),
                      "fit_max_mm": [2.0] * len(f_truth), "neighbour_mm": [[50.0] * len(f_neigh[0])] * len(f_truth)},
            "runs": runs}


def test_summarize_splits_far_errors_into_search_and_model():
    # 3 frames, 2 runs: far samples are (run 0, frame 0: truth better -> search, 100 mm),
    # (run 0, frame 2: estimate better -> model, 300 mm), (run 1, frame 1: truth better -> search, 60 mm)
    rec = _records([0.2, 0.3, 0.4], [[0.3, 0.1], [0.5, 0.6], [0.41, 0.5]],
                   {"a": [{"f_est": [0.5, 0.1, 0.35], "error_mm": [100.0, 10.0, 300.0]},
                          {"f_est": [0.1, 0.9, 0.9], "error_mm": [20.0, 60.0, 30.0]}]})
    s = summarize(rec, far_mm=50.0)
    t, a = s["truth"], s["runs"]["a"]
    assert t["frames"] == 3
    assert t["beats_all_neighbours"] == pytest.approx(2 / 3)
    assert t["beats_most_neighbours"] == pytest.approx(2 / 3)   # frame 0 beats exactly half: not "most"
    assert t["neighbours_beaten_mean"] == pytest.approx((0.5 + 1 + 1) / 3)
    assert a["samples"] == 6 and a["far"] == 3
    assert a["truth_better_far"] == pytest.approx(2 / 3)
    assert a["target_met"] is False
    assert a["search_error_mm_mean"] == pytest.approx(80.0)
    assert a["model_error_mm_mean"] == pytest.approx(300.0)
    assert a["search_error_share"] == pytest.approx(160 / 460)
    assert a["model_error_share"] == pytest.approx(300 / 460)
    assert a["truth_better_all"] == pytest.approx(3 / 6)


def test_summarize_without_far_samples_has_no_verdict():
    rec = _records([0.2], [[0.3]], {"a": [{"f_est": [0.25], "error_mm": [10.0]}]})
    a = summarize(rec)["runs"]["a"]
    assert a["far"] == 0 and a["truth_better_far"] is None and a["target_met"] is None
    assert a["search_error_share"] is None


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    from clpfpso.sequence import load_sequence
    from clpfpso.synth import make_sequence
    d = tmp_path_factory.mktemp("attr") / "seq"
    make_sequence(d, clip="walk", frames=6, width=320, height=180, seed=2, video=False)
    return load_sequence(d)


def test_attribute_scores_truth_estimates_and_neighbours_on_the_trackers_fitness(dev, walk):
    from clpfpso.fitness import FitnessEvaluator
    from clpfpso.trackers.run import make_observer, observe_frame
    seq = walk
    body, init, how = tracking_setup(seq)
    assert body == seq.body and np.allclose(init, seq.ground_truth[0]) and how == {"method": "body.json"}
    obs = make_observer(seq, 320)
    X = np.array([body.fit_state(g) for g in seq.ground_truth])
    far = X.copy()
    far[:, 0] += 150.0  # 150 mm sideways: far, and clearly worse on a noise-free render
    rec = attribute(seq, body, obs, {"exact": X, "far": [far, far]}, [0, 5], device=dev, seed=1, n_neighbours=7)
    assert rec["frames"] == [0, 5]
    t, s = rec["truth"], rec["summary"]
    assert max(t["fit_rms_mm"]) < 5.0
    assert np.asarray(t["f_neighbours"]).shape == (2, 7)
    np.testing.assert_allclose(t["neighbour_mm"], 50.0, atol=0.05)
    # the same evaluator set-up as the tracker's: an independent evaluation agrees exactly
    ev = FitnessEvaluator(dev, body, obs.cameras, size=obs.working_size)
    ev.set_observation(observe_frame(seq, obs, 5))
    assert ev.evaluate(far[5])[0] == pytest.approx(rec["runs"]["far"][0]["f_est"][1], abs=1e-6)
    assert rec["runs"]["exact"][0]["f_est"] == pytest.approx(t["f"], abs=1e-6)
    assert s["runs"]["exact"]["far"] == 0 and s["runs"]["exact"]["truth_better_all"] == 0.0  # ties are not "better"
    fa = s["runs"]["far"]
    assert fa["samples"] == 4 and fa["far"] == 4
    assert fa["truth_better_far"] == 1.0 and fa["target_met"] is True and fa["search_error_share"] == 1.0
    # at 320x180 (noise-free render, exact body) the truth beats nearly all 50 mm neighbours (measured: 13 of
    # 14; a wrong observation frame or body would make it lose to many)
    assert s["truth"]["beats_most_neighbours"] == 1.0 and s["truth"]["neighbours_beaten_mean"] >= 0.85
    again = attribute(seq, body, obs, {"far": far}, [0, 5], device=dev, seed=1, n_neighbours=7,
                      observations=[observe_frame(seq, obs, i) for i in range(seq.n_frames)])
    assert again["truth"]["f_neighbours"] == t["f_neighbours"]


def test_attribute_rejects_runs_shorter_than_the_frames(dev, walk):
    from clpfpso.trackers.run import make_observer
    body, _, _ = tracking_setup(walk)
    with pytest.raises(InputError, match="beyond"):
        attribute(walk, body, make_observer(walk, 320), {"a": np.zeros((3, 26))}, [0, 5], device=dev)
    with pytest.raises(InputError):
        attribute(walk, body, make_observer(walk, 320), {"a": np.zeros((6, 25))}, [0], device=dev)

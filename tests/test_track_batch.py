"""Whole sequences in the same launches (issue 15 item 4, clpfpso.trackers.run.track_batch): three trials of
unequal length, one on its own rig, tracked in lock-step by one BatchTracker give the same poses.csv and
states.csv bytes as three separate track() runs; a bad trial is its own entry; settings the batch tracker does
not take fall back to one trial after the other, saying why."""
from __future__ import annotations

import json

import numpy as np
import pytest

import clpfpso
from clpfpso.errors import InputError
from clpfpso.trackers.run import track_batch

WIDTH = 160
# the trackers' defaults otherwise: the limb refinement on (4 cameras), batched as for one sequence
TRACK = dict(algorithm="pfpso", particles=16, iterations=3, swarms=2, seed=11, working_width=WIDTH)
LENGTHS = {"a": 5, "b": 3, "c": 4}  # b ends first: a and c go on with its slot fed its last observation


@pytest.fixture(scope="module")
def trials(tmp_path_factory):
    from clpfpso.synth import make_sequence
    root = tmp_path_factory.mktemp("tb")
    make_sequence(root / "a", clip="walk", frames=LENGTHS["a"], width=WIDTH, height=90, seed=1, video=False)
    make_sequence(root / "b", clip="walk", frames=LENGTHS["b"], width=WIDTH, height=90, seed=2, video=False)
    # its own subject and calibration (camera heights, distances and aims varied), the same canvas
    make_sequence(root / "c", clip="run", frames=LENGTHS["c"], width=WIDTH, height=90, seed=3, video=False,
                  rig_jitter=True, shape_jitter=0.1)
    (root / "bad").mkdir()
    (root / "bad" / "sequence.json").write_text("{not json")
    return root


def _files(folder):
    return {f: (folder / f).read_bytes() for f in ("poses.csv", "states.csv")}


def test_lockstep_equals_separate_runs(dev, trials, tmp_path):
    names = ["a", "bad", "b", "c"]
    outs = [tmp_path / "batch" / n for n in names]
    got = track_batch([trials / n for n in names], outs, device=dev, overlays=False, **TRACK)
    assert isinstance(got[1], InputError) and "sequence.json" in str(got[1])
    assert not outs[1].exists()
    for n, res, out in zip(names, got, outs):
        if n == "bad":
            continue
        assert isinstance(res, clpfpso.trackers.run.TrackResult), (n, res)
        assert res.frames == list(range(LENGTHS[n]))
        rep = json.loads((out / "report.json").read_text())
        assert rep["complete"] and rep["batch"] == {"sequences": 3, "index": ["a", "b", "c"].index(n)}
        assert rep["settings"]["limb_refine"] > 0          # the default refinement, batched
        ref = clpfpso.track(trials / n, out=tmp_path / "ref" / n, device=dev, overlays=False, **TRACK)
        assert _files(out) == _files(tmp_path / "ref" / n), n
        assert np.array_equal(res.states, ref.states) and np.array_equal(res.errors, ref.errors)
        ref_rep = json.loads((tmp_path / "ref" / n / "report.json").read_text())
        assert rep["settings"] == ref_rep["settings"]
    # a test that cannot fail is a defect: the trials' estimates differ, and c's rig is not a's
    assert _files(outs[0]) != _files(outs[3])
    assert got[0].report["settings"]["cameras"] == got[3].report["settings"]["cameras"]
    assert json.loads((trials / "c" / "calibration.json").read_text()) != \
        json.loads((trials / "a" / "calibration.json").read_text())


def test_without_limb_refine_a_batch_gives_track_s_result_too(dev, trials, tmp_path):
    """limb_refine=0 (the paper's algorithms) batched: still track()'s files, and others than with the default."""
    kw = dict(TRACK, limb_refine=0)
    got = track_batch([trials / "a", trials / "c"], [tmp_path / "a", tmp_path / "c"], device=dev, overlays=False,
                      frames=(0, 3), **kw)
    for n, res in zip("ac", got):
        assert res.report["batch"]["sequences"] == 2 and res.report["settings"]["limb_refine"] == 0
        clpfpso.track(trials / n, out=tmp_path / "ref" / n, device=dev, overlays=False, frames=(0, 3), **kw)
        assert _files(tmp_path / n) == _files(tmp_path / "ref" / n), n
        clpfpso.track(trials / n, out=tmp_path / "dflt" / n, device=dev, overlays=False, frames=(0, 3), **TRACK)
        assert _files(tmp_path / n) != _files(tmp_path / "dflt" / n), n


def _frames(path):
    import cv2
    cap, out = cv2.VideoCapture(str(path)), []
    while True:
        ok, im = cap.read()
        if not ok:
            break
        out.append(im)
    cap.release()
    return np.array(out)


def test_overlays_are_each_trials_own(dev, trials, tmp_path):
    """The overlay masks of a batched trial are painted with its own body, rig and observation (a separate
    evaluator switched per trial): the same overlay frames as its own track() run."""
    got = track_batch([trials / "a", trials / "c"], [tmp_path / "a", tmp_path / "c"], device=dev,
                      overlays=True, prefetch=False, **TRACK)
    for n in ("a", "c"):
        assert not isinstance(got[["a", "c"].index(n)], Exception)
        clpfpso.track(trials / n, out=tmp_path / "ref" / n, device=dev, overlays=True, prefetch=False, **TRACK)
        ov = sorted(p.relative_to(tmp_path / n) for p in (tmp_path / n).rglob("*") if "overlay" in p.name)
        assert ov, n
        for p in ov:
            a, b = _frames(tmp_path / n / p), _frames(tmp_path / "ref" / n / p)
            assert len(a) == LENGTHS[n] and np.array_equal(a, b), (n, p)  # (the files' headers hold a random id)


def test_unbatchable_settings_run_one_after_the_other(dev, trials, tmp_path):
    kw = dict(TRACK, algorithm="pf", particles=48)
    got = track_batch([trials / "a", trials / "b"], [tmp_path / "a", tmp_path / "b"], device=dev,
                      overlays=False, **kw)
    for n, res in zip("ab", got):
        assert res.report["batch"]["sequences"] == 1 and "pf" in res.report["batch"]["why"]
        clpfpso.track(trials / n, out=tmp_path / "ref" / n, device=dev, overlays=False, **kw)
        assert _files(tmp_path / n) == _files(tmp_path / "ref" / n)
    with pytest.raises(InputError, match="cannot resume"):
        track_batch([trials / "a"], device=dev, resume=True, **TRACK)


def test_trials_with_limb_proposals_run_one_after_the_other_as_track_does(dev, trials, tmp_path):
    """limb_propose is a host stage per sequence that the batched tracker does not run: such trials are tracked
    one after the other, each with the files of its own track()."""
    kw = dict(TRACK, limb_propose=8)
    got = track_batch([trials / "a", trials / "b"], [tmp_path / "a", tmp_path / "b"], device=dev,
                      overlays=False, **kw)
    for n, res in zip("ab", got):
        assert not isinstance(res, Exception), res
        assert res.report["batch"]["sequences"] == 1 and "limb_propose" in res.report["batch"]["why"]
        clpfpso.track(trials / n, out=tmp_path / "ref" / n, device=dev, overlays=False, **kw)
        assert _files(tmp_path / n) == _files(tmp_path / "ref" / n)
    with pytest.raises(InputError, match="2 output folders for 1"):
        track_batch([trials / "a"], [tmp_path / "x", tmp_path / "y"], device=dev, **TRACK)


def test_a_group_needs_the_same_canvas(dev, trials, tmp_path):
    """A trial at another working size is not batched with the others (its serial canvas differs): it runs by
    itself, and its result is still its own track() run's."""
    from clpfpso.synth import make_sequence
    make_sequence(tmp_path / "big", clip="walk", frames=3, width=2 * WIDTH, height=180, seed=2, video=False)
    kw = {**TRACK, "working_width": None}
    got = track_batch([trials / "a", tmp_path / "big", trials / "c"], device=dev, overlays=False, frames=(0, 3),
                      **kw)
    assert [r.report["batch"]["sequences"] for r in got] == [2, 1, 2]
    assert "alone" in got[1].report["batch"]["why"]
    ref = clpfpso.track(tmp_path / "big", device=dev, overlays=False, frames=(0, 3), **kw)
    assert np.array_equal(got[1].states, ref.states)


def test_a_trial_whose_folder_cannot_be_written_stops_alone(dev, trials, tmp_path):
    """One trial's output folder cannot be made (a file is in the way): that trial's entry is the error, and the
    other trial of the batch is tracked to the end with its own run's estimates."""
    (tmp_path / "file").write_text("not a folder")
    got = track_batch([trials / "a", trials / "b"], [tmp_path / "a", tmp_path / "file" / "b"], device=dev,
                      overlays=False, **TRACK)
    assert isinstance(got[1], Exception) and not isinstance(got[0], Exception)
    assert got[0].report["batch"] == {"sequences": 2, "index": 0} and got[0].report["complete"]
    ref = clpfpso.track(trials / "a", device=dev, overlays=False, **TRACK)
    assert np.array_equal(got[0].states, ref.states)


def test_automatic_starts_batched_are_track_s_too(dev, trials, tmp_path, monkeypatch):
    """Trials without a start pose (init="auto"): each finds its own, and a batch starts each trial where its
    own track() run does, a settled start (its state) beside a found one (its joints): the same estimates."""
    import clpfpso.autoinit as A
    plain = A.settle_start

    def settle_c_only(body, cameras, observations, joints, *, device, tracker_kw):
        if len(observations) != LENGTHS["c"]:  # trial a: the real pass, which may keep the found pose
            return plain(body, cameras, observations, joints, device=device, tracker_kw=tracker_kw)
        state = body.fit_state(joints)
        state[[14, 15]] += [0.3, -0.2]  # a start the tracker must begin from exactly
        return state, {"frames": len(observations), "kept": "settled"}
    monkeypatch.setattr(A, "settle_start", settle_c_only)
    kw = dict(TRACK, init="auto", frames=(0, 3), overlays=False)
    got = track_batch([trials / "a", trials / "c"], device=dev, **kw)
    assert [r.report["batch"]["sequences"] for r in got] == [2, 2]
    assert got[1].report["settings"]["auto_init"]["settle"]["kept"] == "settled"
    for n, res in zip("ac", got):
        ref = clpfpso.track(trials / n, device=dev, **kw)
        assert np.array_equal(res.states, ref.states), n
        assert res.report["settings"]["auto_init"] == ref.report["settings"]["auto_init"], n

"""Tracker snapshots (clpfpso.trackers.snapshot): a restored tracker continues bit for bit."""
from __future__ import annotations

import numpy as np
import pytest

from clpfpso.body import BodyModel
from clpfpso.errors import InputError
from clpfpso.trackers import Tracker
from clpfpso.trackers.run import make_observer, observe_frame
from clpfpso.trackers.snapshot import restore, snapshot

from test_trackers import SMALL, WORK, tiny_sequence  # noqa: F401  (the module's fixture)


def _tracker(seq, obs, dev, algorithm, seed=3):
    body = seq.body if seq.body is not None else BodyModel.from_joints(seq.ground_truth[0])
    return Tracker(body, obs.cameras, algorithm=algorithm, seed=seed, device=dev, fps=seq.fps,
                   size=obs.working_size, **SMALL[algorithm])


@pytest.mark.parametrize("algorithm", ["pf", "pso", "pfpso", "apf"])
def test_restored_tracker_continues_bit_for_bit(dev, tiny_sequence, algorithm):
    seq = tiny_sequence
    obs = make_observer(seq, WORK)
    frames = [observe_frame(seq, obs, i) for i in range(6)]
    a = _tracker(seq, obs, dev, algorithm)
    a.initialize(joints=seq.ground_truth[0])
    ref = [a.step(o).state for o in frames]
    b = _tracker(seq, obs, dev, algorithm)
    b.initialize(joints=seq.ground_truth[0])
    for o in frames[:3]:
        b.step(o)
    snap = snapshot(b)
    c = _tracker(seq, obs, dev, algorithm)  # a fresh tracker, as a resumed run builds it
    restore(c, snap)
    assert c.frame == 3
    got = [c.step(o).state for o in frames[3:]]
    np.testing.assert_array_equal(np.array(got), np.array(ref[3:]))
    # a tracker of another algorithm refuses the snapshot
    other = "pso" if algorithm != "pso" else "pf"
    with pytest.raises(InputError, match="snapshot is of a"):
        restore(_tracker(seq, obs, dev, other), snap)


def _pso_snapshot(seq, dev):
    """``(observer, snapshot)`` of a PSO tracker just initialised on ``seq``'s first pose."""
    obs = make_observer(seq, WORK)
    t = _tracker(seq, obs, dev, "pso")
    t.initialize(joints=seq.ground_truth[0])
    return obs, snapshot(t)


def test_snapshot_key_names_are_never_evaluated(dev, tiny_sequence, tmp_path):
    seq = tiny_sequence
    obs, snap = _pso_snapshot(seq, dev)
    target = tmp_path / "written_by_a_key"
    snap[f"host:lost[open({str(target)!r},'w')].run"] = np.asarray(1)  # code in a key: refused, not run
    assert "." not in str(target)  # the key must reach the index expression whole
    with pytest.raises(InputError, match="does not fit this tracker"):
        restore(_tracker(seq, obs, dev, "pso"), snap)
    assert not target.exists()


@pytest.mark.parametrize("key", ["host:brand_new_field", "host:fitness.w1", "host:__class__", "host:initialize",
                                 "host:swarm.trk.dev.name"])
def test_snapshot_cannot_add_or_reach_other_attributes(dev, tiny_sequence, key):
    # a crafted resume.npz may only set the host fields a snapshot of this tracker holds: not a new attribute,
    # not the fitness evaluator's or the device's, not a method or a dunder
    seq = tiny_sequence
    obs, snap = _pso_snapshot(seq, dev)
    snap[key] = np.asarray(1.0)
    c = _tracker(seq, obs, dev, "pso")
    with pytest.raises(InputError, match="does not fit this tracker"):
        restore(c, snap)
    assert not hasattr(c, "brand_new_field")


def test_snapshot_keeps_the_colour_model(dev, tiny_sequence):
    """A tracker with the colour term (w3 > 0) learned its colour model at its first frame: the snapshot keeps
    it, so the resumed tracker continues bit for bit instead of learning another from the frame it resumes at;
    a tracker without the colour term refuses such a snapshot."""
    seq = tiny_sequence
    obs = make_observer(seq, WORK)
    frames = [observe_frame(seq, obs, i) for i in range(5)]
    body = seq.body if seq.body is not None else BodyModel.from_joints(seq.ground_truth[0])

    def make(w3=1.0):
        return Tracker(body, obs.cameras, algorithm="pfpso", seed=4, device=dev, fps=seq.fps,
                       size=obs.working_size, w3=w3, **SMALL["pfpso"])
    a = make()
    a.initialize(joints=seq.ground_truth[0])
    ref = [a.step(o).state for o in frames]
    b = make()
    b.initialize(joints=seq.ground_truth[0])
    for o in frames[:2]:
        b.step(o)
    snap = snapshot(b)
    np.testing.assert_array_equal(snap["colour_levels"], b.colour_model.levels)
    c = make()
    restore(c, snap)
    np.testing.assert_array_equal(c.colour_model.levels, b.colour_model.levels)
    got = [c.step(o).state for o in frames[2:]]
    np.testing.assert_array_equal(np.array(got), np.array(ref[2:]))
    with pytest.raises(InputError, match="colour"):
        restore(make(w3=0.0), snap)

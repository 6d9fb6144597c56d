"""The tracking model's host parts (clpfpso.trackers.model): partitions, motion model settings, lost tracks."""
from __future__ import annotations

import numpy as np
import pytest

from clpfpso.errors import InputError
from clpfpso.body import DOF_NAMES, BodyModel
from clpfpso.trackers.model import (DOF_GROUPS, LostTrackDetector, MotionModel, dof_mask, iteration_masks, motion_rates,
                                    parse_partition, partition_preset)


def test_partition_spec_masks_and_stage_starts():
    stages = parse_partition("all:4,arms:3,legs+root:3", 10)
    assert [k for _, _, k in stages] == [4, 3, 3]
    masks, starts = iteration_masks(stages)
    assert masks.shape == (10, 26)
    assert starts == [True, False, False, False, True, False, False, True, False, False]
    assert np.all(masks[:4] == 1)
    assert np.flatnonzero(masks[4]).tolist() == list(DOF_GROUPS["arms"])
    assert np.flatnonzero(masks[7]).tolist() == sorted(DOF_GROUPS["legs"] + DOF_GROUPS["root"])


@pytest.mark.parametrize("k", [1, 2, 3, 4, 5, 10, 20, 63])
def test_presets_add_up_to_the_iterations(k):
    for name in ("none", "hierarchical"):
        stages = parse_partition(name, k)
        assert sum(s[2] for s in stages) == k and all(s[2] >= 1 for s in stages)
        assert np.all(stages[0][1] == 1)    # every preset starts by searching every DOF
    assert partition_preset("none", k) == f"all:{k}"


@pytest.mark.parametrize("spec,match", [("all:3,arms:3", "has 6 iterations"), ("wings:10", "unknown DOF group"),
                                        ("all:x", "integer"), ("all", "unknown partition preset"),
                                        ("all:0,arms:10", ">= 1"), ("all:5,arms", "GROUPS:ITERATIONS")])
def test_bad_partitions_are_clear_errors(spec, match):
    with pytest.raises(InputError, match=match):
        parse_partition(spec, 10)


def test_dof_masks_name_groups_and_with_dof_names_single_dofs():
    """dof_mask: '+'-joined DOF groups; with dof_names also single DOFs by name (the joint-limit prior's
    limit_dofs), which the group-only masks (partition, prior_dofs) refuse."""
    assert np.nonzero(dof_mask("torso_twist+rarm", "limit_dofs", dof_names=True))[0].tolist() == \
        [DOF_NAMES.index("torso_twist")] + list(DOF_GROUPS["rarm"])
    assert np.array_equal(dof_mask("root+legs", "x", dof_names=True), dof_mask("root+legs", "x"))
    with pytest.raises(InputError, match="unknown DOF group 'torso_twist' in prior_dofs"):
        dof_mask("torso_twist", "prior_dofs")


def test_motion_model_validates_its_settings():
    MotionModel(np.ones(26), gain=0.5, smooth=0.5, adapt=1.0, cap=4.0)
    with pytest.raises(InputError, match="gain"):
        MotionModel(np.ones(26), gain=-1)
    with pytest.raises(InputError, match="cap"):
        MotionModel(np.ones(26), cap=0.5)
    with pytest.raises(InputError, match="sigma"):
        MotionModel(np.ones(25))


def test_motion_rates_replace_the_named_dofs_spread_only():
    body = BodyModel()
    base = MotionModel.for_body(body, 25.0, 2.0).sigma
    m = MotionModel.for_body(body, 25.0, 2.0, rates={"arms": 3.0, "pelvis_yaw": 6.0, "lelbow_flexion": 5.0})
    yaw, elbow = DOF_NAMES.index("pelvis_yaw"), DOF_NAMES.index("lelbow_flexion")
    assert m.sigma[yaw] == pytest.approx(2.0 * 6.0 / 25.0)
    assert m.sigma[elbow] == pytest.approx(2.0 * 5.0 / 25.0)     # a DOF named after its group overrides it
    others_in_arms = [i for i in DOF_GROUPS["arms"] if i != elbow]
    assert np.allclose(m.sigma[others_in_arms], 2.0 * 3.0 / 25.0)
    rest = [i for i in range(26) if i not in DOF_GROUPS["arms"] and i != yaw]
    assert np.array_equal(m.sigma[rest], base[rest])
    assert np.isnan(motion_rates(None)).all() and np.isnan(motion_rates({})).all()


def test_motion_gain_per_dof():
    yaw = DOF_NAMES.index("pelvis_yaw")
    g = MotionModel(np.ones(26), gain={"pelvis_yaw": 0.9}).gain
    assert g.dtype == np.float32 and g[yaw] == np.float32(0.9) and not np.delete(g, yaw).any()
    g = MotionModel(np.ones(26), gain={"root": 0.5, "pelvis_yaw": 1.0}).gain
    assert np.allclose(g[:6], [0.5, 0.5, 0.5, 1.0, 0.5, 0.5]) and not g[6:].any()
    assert np.all(MotionModel(np.ones(26), gain=0.5).gain == np.float32(0.5))
    for bad, match in (({"pelvis_yaw": 2.0}, r"in \[0, 1.5\]"), ({"wings": 0.5}, "unknown DOF or group"),
                       ("fast", "must be a number"), (np.ones(25), "must be a number")):
        with pytest.raises(InputError, match=match):
            MotionModel(np.ones(26), gain=bad)


@pytest.mark.parametrize("rates,match", [({"wings": 1.0}, "unknown DOF or group 'wings'"),
                                         ({"pelvis_yaw": -1}, "pelvis_yaw must be a finite rate"),
                                         ({"pelvis_yaw": "fast"}, "pelvis_yaw must be a finite rate"),
                                         ([6.0], "must be a mapping")])
def test_bad_motion_rates_are_clear_errors(rates, match):
    with pytest.raises(InputError, match=match):
        MotionModel.for_body(BodyModel(), 25.0, rates=rates)


def test_lost_track_detector_flags_jumps_boosts_and_adapts_to_a_new_level():
    d = LostTrackDetector(delta=0.05, boost=2.0, window=10, max_frames=3)
    out = [d.update(f) for f in [0.20, 0.21, 0.20, 0.21, 0.20]]
    assert not any(lost for lost, _ in out) and all(b == 1.0 for _, b in out)
    assert d.update(0.30) == (True, 2.0)            # a jump: lost, search wider next frame
    assert d.update(0.21) == (False, 1.0)           # back on track
    # a lasting new level (e.g. an occlusion began) is flagged at most max_frames + a few, then accepted
    flags = [d.update(0.32)[0] for _ in range(20)]
    assert flags[0] and not flags[-1]
    assert sum(flags) <= 3 + 10
    off = LostTrackDetector(delta=0)
    assert not any(off.update(f)[0] for f in [0.1, 0.1, 0.1, 0.9])
    with pytest.raises(InputError, match="lost_boost"):
        LostTrackDetector(boost=0.5)

"""Body model (numpy): conventions, forward/joints consistency, invariants, sizing, fitting, body.json."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from clpfpso import body as B
from clpfpso.body import BodyModel, LOWER, UPPER
from clpfpso.errors import InputError

SEED = 20240611
J = {n: i for i, n in enumerate(B.JOINT_NAMES)}


def random_states(rng, n, span_mm=3000.0):
    X = rng.uniform(LOWER, UPPER, (n, 26))
    X[:, :3] = rng.uniform(-span_mm, span_mm, (n, 3))
    return X


@pytest.fixture(scope="module")
def body():
    return BodyModel()


def test_names_orders_and_limits(body):
    assert body.segment_names == ("pelvis", "torso", "head", "luarm", "llarm", "ruarm", "rlarm", "luleg",
                                  "llleg", "ruleg", "rlleg")
    assert body.joint_names == ("pelvis", "thorax", "head", "lshoulder", "lelbow", "lwrist", "rshoulder",
                                "relbow", "rwrist", "lhip", "lknee", "lankle", "rhip", "rknee", "rankle")
    assert len(body.dof_names) == 26 and len(set(body.dof_names)) == 26
    assert body.dof_names[:6] == ("pelvis_x", "pelvis_y", "pelvis_z", "pelvis_yaw", "pelvis_pitch", "pelvis_roll")
    assert body.lower.dtype == np.float64 and body.lower.shape == body.upper.shape == (26,)
    assert np.all(body.lower < body.upper)
    assert np.all(body.upper[:3] >= 20000) and np.all(body.lower[:3] <= -20000)
    # the unwrapped yaw of a pirouette or a dance turning one way (dance_a: 2.4 turns in 4 s) is not clamped,
    # and float32 still resolves 1e-3 deg at the limit
    assert body.lower[3] <= -20 * 2 * math.pi and body.upper[3] >= 20 * 2 * math.pi
    assert np.spacing(np.float32(body.upper[3])) < math.radians(1e-3)
    for name in ("lelbow_flexion", "relbow_flexion", "lknee_flexion", "rknee_flexion"):  # one-sided hinges
        i = body.dof_names.index(name)
        assert body.lower[i] == 0.0 and 2.0 < body.upper[i] < math.pi
    with pytest.raises(ValueError):
        body.lower[0] = 0.0  # the shared limits are read-only


def test_zero_pose_geometry(body):
    x = body.neutral_state((100.0, -50.0), heading=0.0)
    assert x.shape == (26,) and np.all(x[3:] == 0)
    P = body.joints(x)[0]
    d = body.dims
    np.testing.assert_allclose(P[J["pelvis"]], [100, -50, body.standing_height])
    np.testing.assert_allclose(P[J["lankle"], 2], B.ANKLE_FRACTION * body.stature, atol=1e-9)
    np.testing.assert_allclose(P[J["head"], 2], body.stature, atol=1e-9)  # default: feet on z = 0, top = stature
    assert abs(body.stature - 1750.0) < 1.0
    np.testing.assert_allclose(P[J["lhip"]] - P[J["rhip"]], [0, d["hip_width"], 0], atol=1e-9)
    np.testing.assert_allclose(P[J["lshoulder"]] - P[J["thorax"]],
                               [d["shoulder_forward"], d["shoulder_width"] / 2, -d["shoulder_drop"]], atol=1e-9)
    np.testing.assert_allclose(P[J["lwrist"]] - P[J["lshoulder"]],
                               [0, 0, -d["luarm_length"] - d["llarm_length"]], atol=1e-9)


def _moved(body, name, value, joint, base=None):
    x = body.neutral_state((0.0, 0.0)) if base is None else base.copy()
    y = x.copy()
    y[body.dof_names.index(name)] = value
    return body.joints(y)[0][J[joint]] - body.joints(x)[0][J[joint]]


def test_sign_conventions(body):
    # heading: yaw > 0 turns left (counter-clockwise from above); at +90 deg the subject faces +y, its left is -x
    P = body.joints(body.neutral_state((0, 0), heading=math.pi / 2))[0]
    assert P[J["lhip"], 0] < -99 and abs(P[J["lhip"], 1]) < 1e-9
    assert _moved(body, "pelvis_pitch", 0.3, "thorax")[0] > 100         # pelvis tilts forward
    assert _moved(body, "pelvis_roll", 0.3, "thorax")[1] < -100         # toward the subject's right
    assert _moved(body, "torso_flexion", 0.5, "thorax")[0] > 100        # bend forward
    assert _moved(body, "torso_lateral", 0.3, "thorax")[1] < -100       # lean right
    assert _moved(body, "torso_twist", 0.3, "lshoulder")[0] < -40       # chest turns left: left shoulder back
    assert _moved(body, "head_flexion", 0.5, "head")[0] > 100           # nod forward
    assert _moved(body, "lshoulder_flexion", 0.5, "lelbow")[0] > 100    # arm forward
    assert _moved(body, "rshoulder_flexion", 0.5, "relbow")[0] > 100
    assert _moved(body, "lshoulder_abduction", 0.5, "lelbow")[1] > 100  # away from the midline
    assert _moved(body, "rshoulder_abduction", 0.5, "relbow")[1] < -100
    assert _moved(body, "lelbow_flexion", 1.0, "lwrist")[0] > 150       # forearm forward
    assert _moved(body, "relbow_flexion", 1.0, "rwrist")[0] > 150
    assert _moved(body, "lhip_flexion", 0.5, "lknee")[0] > 150          # thigh forward
    assert _moved(body, "rhip_abduction", 0.3, "rknee")[1] < -100
    assert _moved(body, "lknee_flexion", 1.0, "lankle")[0] < -300       # shank backward
    assert _moved(body, "rknee_flexion", 1.0, "rankle")[0] < -300
    # external rotation with a flexed elbow moves the hand outward on both sides
    bent = body.neutral_state((0, 0))
    bent[body.dof_names.index("lelbow_flexion")] = bent[body.dof_names.index("relbow_flexion")] = math.pi / 2
    assert _moved(body, "lshoulder_rotation", 0.5, "lwrist", bent)[1] > 100
    assert _moved(body, "rshoulder_rotation", 0.5, "rwrist", bent)[1] < -100


def _mirror_state(x):
    """The state of the mirror image through the x-z plane (left and right swapped)."""
    m = x.copy()
    m[..., 1] = -x[..., 1]
    m[..., 3], m[..., 5] = -x[..., 3], -x[..., 5]   # yaw, roll
    m[..., 7], m[..., 8] = -x[..., 7], -x[..., 8]   # torso lateral, twist
    for l, r in ((10, 14), (18, 22)):               # the anatomical limb DOFs are mirror-symmetric by design
        m[..., l:l + 4], m[..., r:r + 4] = x[..., r:r + 4], x[..., l:l + 4]
    return m


def test_left_right_mirror_symmetry(body):
    rng = np.random.default_rng(SEED)
    X = random_states(rng, 64)
    P = body.joints(X)
    M = body.joints(_mirror_state(X))
    swap = [J[{"l": "r", "r": "l"}[n[0]] + n[1:]] if n[0] in "lr" else J[n] for n in B.JOINT_NAMES]
    expect = P[:, swap] * np.array([1.0, -1.0, 1.0])
    np.testing.assert_allclose(M, expect, atol=1e-9)


def test_forward_joints_and_chain_consistency(body):
    rng = np.random.default_rng(SEED + 1)
    for n in (1, 7, 8, 9):
        X = random_states(rng, n)
        E = body.forward(X)
        P = body.joints(X)
        assert E.shape == (n, 11, 2, 3) and E.dtype == np.float64 and P.shape == (n, 15, 3)
        for j, (s, e) in enumerate(B.JOINT_ENDPOINTS):
            np.testing.assert_array_equal(P[:, j], E[:, s, e])
        np.testing.assert_allclose(P[:, J["pelvis"]], X[:, :3], atol=1e-9)  # the root is the position DOF
        np.testing.assert_allclose(P[:, J["pelvis"]], 0.5 * (P[:, J["lhip"]] + P[:, J["rhip"]]), atol=1e-9)
        seg = {s: i for i, s in enumerate(B.SEGMENT_NAMES)}
        for parent, child in (("pelvis", "torso"), ("torso", "head"), ("luarm", "llarm"), ("ruarm", "rlarm"),
                              ("luleg", "llleg"), ("ruleg", "rlleg")):
            np.testing.assert_array_equal(E[:, seg[parent], 1], E[:, seg[child], 0])
    one = random_states(rng, 1)[0]
    assert body.forward(one).shape == (1, 11, 2, 3)
    np.testing.assert_array_equal(body.joints(one), body.joints(one[None]))
    with pytest.raises(InputError):
        body.forward(np.zeros(25))


def test_lengths_preserved_for_any_state(body):
    rng = np.random.default_rng(SEED + 2)
    X = random_states(rng, 200, span_mm=20000)
    X[:, 3] = rng.uniform(-4 * math.pi, 4 * math.pi, 200)
    E = body.forward(X)
    np.testing.assert_allclose(np.linalg.norm(E[:, :, 1] - E[:, :, 0], axis=-1),
                               np.broadcast_to(body.segment_lengths, (200, 11)), atol=1e-8)
    P = body.joints(X)
    d = body.dims
    np.testing.assert_allclose(np.linalg.norm(P[:, J["lhip"]] - P[:, J["rhip"]], axis=-1), d["hip_width"])
    np.testing.assert_allclose(np.linalg.norm(P[:, J["lshoulder"]] - P[:, J["rshoulder"]], axis=-1),
                               d["shoulder_width"])
    np.testing.assert_allclose(np.linalg.norm(P[:, J["head"]] - P[:, J["thorax"]], axis=-1), d["head_length"])


def test_rotation_vector_matches_rodrigues_and_is_smooth_at_zero():
    from scipy.spatial.transform import Rotation
    rng = np.random.default_rng(SEED + 3)
    w = np.concatenate([rng.normal(size=(50, 3)) * s for s in (1e-9, 1e-4, 1e-3, 0.1, 2.0)] + [np.zeros((1, 3))])
    np.testing.assert_allclose(B._rotvec(w), Rotation.from_rotvec(w).as_matrix(), atol=1e-13)


def test_small_changes_are_small_motions(body):
    # no gimbal lock near the common poses: a step of h in any angle moves no endpoint more than (reach) * h,
    # and the motion is continuous (halving h halves it).
    rng = np.random.default_rng(SEED + 4)
    bases = [body.neutral_state((0, 0))]
    walk = body.neutral_state((0, 0))
    walk[[11, 15, 19, 23, 21]] = [0.4, -0.4, -0.3, 0.3, 0.6]
    bases.append(walk)
    bases += list(random_states(rng, 4))
    h = 1e-4
    for x in bases:
        E0 = body.forward(x)
        for i in range(3, 26):
            dx = np.zeros(26)
            dx[i] = h
            m1 = np.abs(body.forward(x + dx) - E0).max()
            m2 = np.abs(body.forward(x + dx / 2) - E0).max()
            assert m1 <= 2000.0 * h
            assert m1 == 0 or abs(m2 / m1 - 0.5) < 0.01


def test_nonfinite_state_gives_all_nan_row(body):
    X = random_states(np.random.default_rng(SEED + 5), 3)
    X[1, 21] = np.nan
    E = body.forward(X)
    assert np.all(np.isnan(E[1])) and np.all(np.isfinite(E[[0, 2]]))


def test_neutral_state_and_motion_sigma(body):
    x = body.neutral_state((1.0, 2.0, 3.0), heading=0.7)
    assert list(x[:4]) == [1.0, 2.0, 3.0, 0.7] and not x[4:].any()
    with pytest.raises(InputError):
        body.neutral_state((1.0,))
    s25, s50 = body.motion_sigma(25), body.motion_sigma(fps=50)
    assert s25.shape == (26,) and np.all(s25 > 0)
    np.testing.assert_allclose(s25, 2 * s50)
    assert 20 < s25[0] < 100 and s25[2] < s25[0]  # mm per frame of a walker at 25 fps
    assert np.all(s25[3:] < 0.3)                  # no angle jumps more than ~17 deg per frame
    for bad in (0, -1, float("nan")):
        with pytest.raises(InputError):
            body.motion_sigma(bad)


def test_packed_layout(body):
    p = body.packed()
    d = body.dims
    assert p.dtype == np.float32 and p.shape == (B.PACKED_SIZE,)
    assert p[0] == np.float32(d["hip_width"] / 2) and p[4] == np.float32(d["shoulder_width"] / 2)
    assert list(p[1:4]) == [d["pelvis_length"], d["torso_length"], d["head_length"]]
    assert list(p[5:7]) == [d["shoulder_drop"], d["shoulder_forward"]]
    np.testing.assert_array_equal(p[B.PACKED_LIMBS:B.PACKED_LIMBS + 8], body.segment_lengths[3:].astype(np.float32))
    np.testing.assert_array_equal(p[B.PACKED_RADII:B.PACKED_RADII + 22].reshape(11, 2), body.radii.astype(np.float32))
    assert p[15] == 0 and not p[38:].any()  # no skirt panel


def test_skirt_hem_is_packed_compared_saved_and_checked(tmp_path):
    skirt = BodyModel().with_skirt(1.4)
    assert skirt.skirt_hem == 1.4 and BodyModel().skirt_hem == 0.0
    p = skirt.packed()
    assert p[B.PACKED_HEM] == np.float32(1.4) and p[39] == 0
    np.testing.assert_array_equal(np.delete(p, B.PACKED_HEM), np.delete(BodyModel().packed(), B.PACKED_HEM))
    assert skirt != BodyModel() and skirt == BodyModel(skirt.dims, skirt_hem=1.4) and hash(skirt) != hash(BodyModel())
    np.testing.assert_array_equal(skirt.joints(skirt.neutral_state()), BodyModel().joints(BodyModel().neutral_state()))
    skirt.save(tmp_path / "body.json")
    assert json.loads((tmp_path / "body.json").read_text())["skirt_hem"] == 1.4
    assert BodyModel.load(tmp_path / "body.json") == skirt
    assert "skirt_hem" not in BodyModel().to_dict()  # body files without a panel are as before
    for bad in (-0.1, 2.5, float("nan"), "1", True):
        d = skirt.to_dict()
        d["skirt_hem"] = bad
        (tmp_path / "bad.json").write_text(json.dumps(d))  # NaN is written as NaN, which json reads back
        with pytest.raises(InputError) as e:
            BodyModel.load(tmp_path / "bad.json")
        assert e.value.field == "skirt_hem" and "bad.json" in str(e.value)


def test_skirt_flare_is_packed_saved_and_checked(tmp_path):
    cone = BodyModel().with_skirt(1.2, 280.0)
    assert cone.skirt_flare == 280.0 and BodyModel().with_skirt(1.2).skirt_flare == 0.0
    p = cone.packed()
    assert p[B.PACKED_HEM] == np.float32(1.2) and p[B.PACKED_FLARE] == np.float32(280.0)
    assert cone != BodyModel().with_skirt(1.2) and hash(cone) != hash(BodyModel().with_skirt(1.2))
    cone.save(tmp_path / "body.json")
    assert json.loads((tmp_path / "body.json").read_text())["skirt_flare"] == 280.0
    assert BodyModel.load(tmp_path / "body.json") == cone
    assert "skirt_flare" not in BodyModel().with_skirt(1.2).to_dict()
    for bad, hem in ((-1.0, 1.2), (2000.0, 1.2), (float("nan"), 1.2), ("300", 1.2), (300.0, 0.0)):
        d = cone.to_dict()
        d["skirt_flare"], d["skirt_hem"] = bad, hem
        if not hem:
            del d["skirt_hem"]
        (tmp_path / "bad.json").write_text(json.dumps(d))
        with pytest.raises(InputError) as e:
            BodyModel.load(tmp_path / "bad.json")
        assert e.value.field == "skirt_flare" and "bad.json" in str(e.value)


def _custom_body(rng):
    d = dict(B.DEFAULT_DIMS)
    scale = rng.uniform(0.85, 1.1)
    for k in d:
        d[k] *= scale
    for k in B._LIMB_KEYS + ("hip_width", "shoulder_width", "head_length"):
        d[k] *= rng.uniform(0.95, 1.05)  # asymmetric limbs
    d["shoulder_forward"] = rng.uniform(-20, 20)
    return BodyModel(d)


def test_from_joints_reproduces_dimensions():
    rng = np.random.default_rng(SEED + 6)
    for _ in range(3):
        truth = _custom_body(rng)
        x = random_states(rng, 1)[0]
        x[6:8] = 0.0  # from_joints assumes a straight torso (twist is fine)
        sized = BodyModel.from_joints(truth.joints(x)[0])
        for k in B.DIM_KEYS:
            if not k.endswith(("_r1", "_r2")):
                assert sized.dims[k] == pytest.approx(truth.dims[k], abs=1e-6), k
        ratio = sized.stature / BodyModel().stature
        assert sized.stature == pytest.approx(truth.stature, rel=1e-9)
        np.testing.assert_allclose(sized.radii, BodyModel().radii * ratio)
        # a bent torso still gives exact limb lengths and widths
        x[6:8] = [0.8, 0.3]
        bent = BodyModel.from_joints(truth.joints(x))
        for k in B._LIMB_KEYS + ("hip_width", "shoulder_width", "head_length"):
            assert bent.dims[k] == pytest.approx(truth.dims[k], abs=1e-6), k
    r = np.arange(1.0, 23.0).reshape(11, 2) * 5
    j = BodyModel().joints(BodyModel().neutral_state((0, 0)))[0]
    np.testing.assert_array_equal(BodyModel.from_joints(j, radii=r).radii, r)
    assert BodyModel.from_joints(j, radii={"head_r2": 99.0}).dims["head_r2"] == 99.0
    with pytest.raises(InputError, match="radii"):
        BodyModel.from_joints(j, radii=np.ones((10, 2)))
    bad = j.copy()
    bad[J["lknee"]] = np.nan
    with pytest.raises(InputError, match="lknee"):
        BodyModel.from_joints(bad)
    with pytest.raises(InputError):
        BodyModel.from_joints(j[:14])


def test_fit_state_recovers_joints_of_random_poses():
    rng = np.random.default_rng(SEED + 7)
    body = _custom_body(rng)
    errs = []
    for _ in range(12):
        x = random_states(rng, 1)[0]
        target = body.joints(x)[0]
        fit = body.fit_state(target)
        assert fit.shape == (26,) and np.all(fit >= LOWER) and np.all(fit <= UPPER)
        errs.append(np.linalg.norm(body.joints(fit)[0] - target, axis=1).mean())
    assert max(errs) < 1.0, errs


def test_fit_state_noise_missing_joints_and_init_yaw():
    rng = np.random.default_rng(SEED + 8)
    body = BodyModel()
    x = random_states(rng, 1)[0]
    x[3] = 3 * math.pi - 0.2  # a subject that has turned one and a half times
    truth = body.joints(x)[0]
    # init: the yaw keeps the previous frame's turn count
    fit = body.fit_state(truth, init=x + rng.normal(0, 0.05, 26))
    assert abs(fit[3] - x[3]) < 0.01
    assert np.linalg.norm(body.joints(fit)[0] - truth, axis=1).mean() < 1.0
    # without init the yaw comes back in (-pi, pi] but the pose is the same
    fit0 = body.fit_state(truth)
    assert -math.pi <= fit0[3] <= math.pi
    assert np.linalg.norm(body.joints(fit0)[0] - truth, axis=1).mean() < 1.0
    # 5 mm marker noise: the fit lands near the true joints (closer than the noise, which it averages)
    noisy = truth + rng.normal(0, 5.0, truth.shape)
    fit_n, info = body.fit_state(noisy, return_info=True)
    assert info["rms"] < 10.0
    assert np.linalg.norm(body.joints(fit_n)[0] - truth, axis=1).mean() < 8.0
    # missing markers are left out; the others still fit exactly
    miss = truth.copy()
    miss[[J["head"], J["rwrist"]]] = np.nan
    fit_m, info = body.fit_state(miss, return_info=True)
    keep = np.all(np.isfinite(miss), axis=1)
    assert info["rms"] < 1.0
    assert np.linalg.norm(body.joints(fit_m)[0][keep] - truth[keep], axis=1).mean() < 1.0
    with pytest.raises(InputError):
        body.fit_state(np.full((15, 3), np.nan))
    with pytest.raises(InputError):
        body.fit_state(truth, init=np.zeros(25))


def test_json_round_trip(tmp_path):
    body = _custom_body(np.random.default_rng(SEED + 9))
    p = tmp_path / "body.json"
    body.save(p)
    d = json.loads(p.read_text())
    assert set(d) == {"dims"} and set(d["dims"]) == set(B.DIM_KEYS)
    again = BodyModel.load(p)
    assert again == body and again.dims == body.dims
    np.testing.assert_array_equal(again.packed(), body.packed())
    assert BodyModel.from_dict(body.to_dict()) == body
    assert BodyModel({"luarm_length": 310}).dims["luarm_length"] == 310.0  # the constructor takes a subset


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d["dims"].pop("head_length"), "dims.head_length"),
    (lambda d: d["dims"].update(neck_length=50.0), "dims.neck_length"),
    (lambda d: d["dims"].update(llarm_r1=-3.0), "dims.llarm_r1"),
    (lambda d: d["dims"].update(hip_width=0), "dims.hip_width"),
    (lambda d: d["dims"].update(torso_r2=float("nan")), "dims.torso_r2"),
    (lambda d: d["dims"].update(torso_r2=float("inf")), "dims.torso_r2"),
    (lambda d: d["dims"].update(shoulder_drop="40"), "dims.shoulder_drop"),
    (lambda d: d["dims"].update(head_r1=True), "dims.head_r1"),
    (lambda d: d.update(units="mm"), "units"),
    (lambda d: d.pop("dims"), "dims"),
    (lambda d: d.update(dims=[1, 2]), "dims"),
    (lambda d: d.update(dims={k: v / 1000 for k, v in d["dims"].items()}), "dims"),  # metres, not mm
])
def test_malformed_body_json(tmp_path, mutate, field):
    d = BodyModel().to_dict()
    mutate(d)
    p = tmp_path / "body.json"
    p.write_text(json.dumps(d))
    with pytest.raises(InputError) as e:
        BodyModel.load(p)
    assert e.value.field == field and str(p) in str(e.value)


def test_unreadable_body_files(tmp_path):
    p = tmp_path / "body.json"
    p.write_text('{"dims": {')
    with pytest.raises(InputError, match="JSON") as e:
        BodyModel.load(p)
    assert str(p) in str(e.value)
    p.write_text("[1, 2]")
    with pytest.raises(InputError, match="object"):
        BodyModel.load(p)
    with pytest.raises(InputError, match="cannot read"):
        BodyModel.load(tmp_path / "missing.json")
    with pytest.raises(InputError, match="unknown"):
        BodyModel({"arm_length": 300})

"""Cameras: OpenCV model vs cv2.projectPoints, Tsai distortion inversion, validity, resizing, packing, JSON."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from clpfpso import camera as C
from clpfpso.camera import CalibrationError, Camera, load_calibration, save_calibration

SEED = 7321


def _random_opencv(rng, w=1920, h=1080, dist_scale=1.0):
    eye = np.array([rng.uniform(-5000, 5000), rng.uniform(-5000, 5000), rng.uniform(800, 3000)])
    if np.hypot(eye[0], eye[1]) < 2000:
        eye[0] += 3000
    dist = rng.normal(0, [0.15, 0.05, 0.002, 0.002, 0.01]) * dist_scale
    cam = Camera.look_at("c", w, h, eye, rng.normal([0, 0, 1000], 200), rng.uniform(800, 2500), dist=dist)
    # an off-centre principal point and fx != fy, as real calibrations have
    K = cam.K.copy()
    K[0, 2] += rng.normal(0, 20)
    K[1, 2] += rng.normal(0, 20)
    K[1, 1] *= 1 + rng.normal(0, 0.01)
    out = Camera.opencv("c", w, h, K, cam.dist, cam.R, cam.t)
    # a real lens is one-to-one over its image: redraw until the distortion fold lies well outside it
    corner_r2 = ((0.75 * w) / out.fx) ** 2 + ((0.75 * h) / out.fy) ** 2
    return out if out.r2_max > 2.0 * corner_r2 else _random_opencv(rng, w, h, dist_scale)


def _random_tsai(rng, kappa1=None):
    base = _random_opencv(rng, 640, 480)
    k = rng.normal(0, 2e-3) if kappa1 is None else kappa1
    return Camera.tsai("t", 640, 480, rng.uniform(6, 12), k, 320 + rng.normal(0, 5), 240 + rng.normal(0, 5),
                       1 + rng.normal(0, 0.02), 0.0098, 0.0098 * (1 + rng.normal(0, 0.01)), base.R, base.t)


def _points_in_view(rng, cam, n, margin=0.25):
    """World points whose undistorted image lies within the image +- margin, at depths 1-8 m."""
    u = rng.uniform(-margin * cam.width, (1 + margin) * cam.width, n)
    v = rng.uniform(-margin * cam.height, (1 + margin) * cam.height, n)
    z = rng.uniform(1000, 8000, n)
    xc = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], axis=1)
    return (xc - cam.t) @ cam.R  # R^T (xc - t)


def test_opencv_matches_cv2_projectpoints():
    rng = np.random.default_rng(SEED)
    for _ in range(10):
        cam = _random_opencv(rng)
        X = _points_in_view(rng, cam, 500)
        uv, valid = cam.project(X, return_valid=True)
        assert valid.all()
        ref, _ = cv2.projectPoints(X, cv2.Rodrigues(cam.R)[0], cam.t, cam.K, cam.dist)
        assert np.max(np.abs(uv - ref[:, 0])) < 1e-3


def test_points_at_or_behind_the_camera_are_nan():
    rng = np.random.default_rng(SEED + 1)
    for cam in (_random_opencv(rng), _random_tsai(rng)):
        fwd = cam.R[2]  # optical axis in the world
        X = np.stack([cam.center - 500 * fwd,  # behind
                      cam.center,  # at the centre
                      cam.center + 0.5 * C.NEAR_Z_MM * fwd,  # in front of the camera but before the near plane
                      cam.center + 0.999 * C.NEAR_Z_MM * fwd,  # just before the near plane
                      cam.center + 3000 * fwd,  # well in front: valid
                      [np.nan, 0, 0], [np.inf, 0, 0]])
        uv, valid = cam.project(X, return_valid=True)
        assert valid.tolist() == [False, False, False, False, True, False, False]
        assert np.isnan(uv[~valid]).all() and np.isfinite(uv[valid]).all()
        np.testing.assert_allclose(cam.depth(X[:5]), [-500, 0, 0.5 * C.NEAR_Z_MM, 0.999 * C.NEAR_Z_MM, 3000],
                                   atol=1e-6)
        # the optical axis projects to the principal point
        np.testing.assert_allclose(uv[4], [cam.cx, cam.cy], atol=1e-6)


def test_near_plane_is_exclusive():
    cam = Camera.opencv("o", 640, 480, [[500, 0, 320], [0, 500, 240], [0, 0, 1]], [0] * 5, np.eye(3), [0, 0, 0])
    z = np.array([C.NEAR_Z_MM, np.nextafter(C.NEAR_Z_MM, 2.0)])
    valid = cam.project(np.stack([np.zeros(2), np.zeros(2), z], axis=1), return_valid=True)[1]
    assert valid.tolist() == [False, True]


def test_project_shapes():
    cam = _random_opencv(np.random.default_rng(SEED + 2))
    X = _points_in_view(np.random.default_rng(1), cam, 10)
    uv = cam.project(X)
    assert uv.shape == (10, 2) and uv.dtype == np.float64
    assert cam.project(X[0]).shape == (2,)
    uv3, v3 = cam.project(X.reshape(2, 5, 3), return_valid=True)
    assert uv3.shape == (2, 5, 2) and v3.shape == (2, 5)
    np.testing.assert_array_equal(uv3.reshape(10, 2), uv)
    with pytest.raises(C.InputError, match=r"\(\.\.\., 3\)"):
        cam.project(np.zeros((4, 2)))


def test_opencv_distortion_fold_is_invalid():
    # strong barrel distortion: r (1 + k1 r^2) peaks at r^2 = -1/(3 k1); beyond it cv2 folds points back
    k1 = -0.5
    cam = Camera.opencv("fold", 640, 480, [[500, 0, 320], [0, 500, 240], [0, 0, 1]], [k1, 0, 0, 0, 0],
                        np.eye(3), [0, 0, 0])
    r2max = -1 / (3 * k1)
    assert cam.r2_max == pytest.approx(r2max)
    x = np.array([0.5, 0.99, 1.01, 1.5]) * np.sqrt(r2max)
    X = np.stack([x * 1000, np.zeros(4), np.full(4, 1000.0)], axis=1)
    uv, valid = cam.project(X, return_valid=True)
    assert valid.tolist() == [True, True, False, False]
    ref, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), cam.K, cam.dist)
    np.testing.assert_allclose(uv[:2], ref[:2, 0], atol=1e-9)
    # the folded point would land back inside the image in cv2 -- a phantom we refuse
    assert 0 <= ref[3, 0, 0] < 640
    # no fold: the bound is the cap
    assert Camera.opencv("n", 640, 480, cam.K, [0.1, 0.01, 0, 0, 0], np.eye(3), [0, 0, 0]).r2_max == C.R2_CAP


def test_tsai_distortion_inversion_round_trip():
    # forward Tsai distortion ru = rd (1 + kappa1 rd^2); the fixed Newton steps must invert it
    s_d = np.concatenate([np.linspace(-1 / 3 + 1e-9, 0, 2000), np.geomspace(1e-9, 1e8, 2000)])  # kappa1 rd^2
    for kappa1 in (-3e-3, -1e-5, 2e-4, 5e-2):
        rd = np.sqrt(s_d[s_d / kappa1 > 0] / kappa1)
        ru = rd * (1 + kappa1 * rd * rd)
        s = kappa1 * ru * ru
        ok = s >= C.TSAI_S_MIN
        assert ok.sum() > 500
        w = C.tsai_distort_factor(s[ok])
        np.testing.assert_allclose(w * ru[ok], rd[ok], rtol=1e-12, atol=0)
    # s beyond TSAI_S_MIN is near the fold -4/27 (ru^2 at 94.5 % of the fold's)
    assert -4 / 27 < C.TSAI_S_MIN < -0.13


def test_tsai_projection_matches_its_definition():
    rng = np.random.default_rng(SEED + 3)
    for kappa1 in (-2e-3, 0.0, 3e-3):
        cam = _random_tsai(rng, kappa1)
        # pick distorted sensor points, build the world points that Tsai's model maps onto them
        xd = rng.uniform(-3.0, 3.0, 300)
        yd = rng.uniform(-2.3, 2.3, 300)
        r2 = xd * xd + yd * yd
        xu, yu = xd * (1 + kappa1 * r2), yd * (1 + kappa1 * r2)
        z = rng.uniform(1500, 6000, 300)
        Xc = np.stack([xu / cam.f * z, yu / cam.f * z, z], axis=1)
        Xw = (Xc - cam.T) @ cam.R
        uv, valid = cam.project(Xw, return_valid=True)
        assert valid.all()
        np.testing.assert_allclose(uv[:, 0], cam.sx * xd / cam.dx + cam.cx, atol=1e-8)
        np.testing.assert_allclose(uv[:, 1], yd / cam.dy + cam.cy, atol=1e-8)


def test_tsai_without_distortion_equals_pinhole():
    rng = np.random.default_rng(SEED + 4)
    t = _random_tsai(rng, 0.0)
    K = [[t.f * t.sx / t.dx, 0, t.cx], [0, t.f / t.dy, t.cy], [0, 0, 1]]
    o = Camera.opencv("o", t.width, t.height, K, [0, 0, 0, 0, 0], t.R, t.T)
    X = _points_in_view(rng, o, 200)
    np.testing.assert_allclose(t.project(X), o.project(X), atol=1e-8)
    assert (t.fx, t.fy) == pytest.approx((o.fx, o.fy))


def test_tsai_fold_is_invalid():
    cam = Camera.tsai("t", 640, 480, 8.0, -1e-2, 320, 240, 1.0, 0.01, 0.01, np.eye(3), [0, 0, 0])
    ru_lim = np.sqrt(C.TSAI_S_MIN / -1e-2)  # sensor mm
    xu = np.array([0.9, 0.999, 1.001, 3.0]) * ru_lim
    X = np.stack([xu / 8.0 * 1000, np.zeros(4), np.full(4, 1000.0)], axis=1)
    assert cam.project(X, return_valid=True)[1].tolist() == [True, True, False, False]


@pytest.mark.parametrize("model", ["opencv", "tsai"])
def test_resized_matches_scaled_projection(model):
    rng = np.random.default_rng(SEED + 5)
    cam = _random_opencv(rng) if model == "opencv" else _random_tsai(rng)
    X = _points_in_view(rng, cam, 200)
    for w, h in ((cam.width // 4, cam.height // 4), (cam.width // 3, cam.height // 2), (cam.width * 2, cam.height)):
        small = cam.resized(w, h)
        assert (small.width, small.height) == (w, h) and small.model == cam.model
        s = np.array([w / cam.width, h / cam.height])
        np.testing.assert_allclose(small.project(X), (cam.project(X) + 0.5) * s - 0.5, atol=1e-7)
        np.testing.assert_array_equal(small.R, cam.R)
    if model == "opencv":
        q = cam.resized(cam.width // 4, cam.height // 4)
        assert q.K[0, 0] == pytest.approx(cam.K[0, 0] / 4) and q.K[1, 1] == pytest.approx(cam.K[1, 1] / 4)
    else:
        q = cam.resized(cam.width // 2, cam.height // 2)
        assert (q.f, q.kappa1, q.sx) == (cam.f, cam.kappa1, cam.sx) and q.dx == pytest.approx(2 * cam.dx)


def test_resize_convention_is_cv2_resize():
    # the intensity centroid of a blob moves under cv2.resize(INTER_AREA, integer factor) exactly as
    # u' = (u + 0.5) s - 0.5 says: that is the pixel-centre convention resized() uses
    h, w = 64, 96
    yy, xx = np.mgrid[0:h, 0:w]
    u0, v0 = 41.3, 22.7
    img = np.exp(-((xx - u0) ** 2 + (yy - v0) ** 2) / (2 * 3.0 ** 2))
    small = cv2.resize(img, (w // 4, h // 4), interpolation=cv2.INTER_AREA)
    sy, sx = np.mgrid[0:h // 4, 0:w // 4]
    cu, cv_ = (small * sx).sum() / small.sum(), (small * sy).sum() / small.sum()
    cam = Camera.opencv("c", w, h, [[100, 0, u0], [0, 100, v0], [0, 0, 1]], [0] * 5, np.eye(3), [0, 0, 0])
    q = cam.resized(w // 4, h // 4)
    # 1e-4: the Gaussian's tails and cv2's arithmetic; the other common convention, u' = u s, is 0.375 px off
    assert q.project([0, 0, 1000]) == pytest.approx([cu, cv_], abs=1e-4)
    assert abs(u0 / 4 - cu) > 0.3


@pytest.mark.parametrize("model", ["opencv", "tsai"])
def test_packed_layout(model):
    rng = np.random.default_rng(SEED + 6)
    cam = _random_opencv(rng) if model == "opencv" else _random_tsai(rng)
    b = cam.packed()
    assert b.dtype == np.float32 and b.shape == (C.CAMERA_FLOATS,)
    assert b[C.SLOT_MODEL] == C.MODEL_IDS[model]
    assert (b[C.SLOT_WIDTH], b[C.SLOT_HEIGHT]) == (cam.width, cam.height)
    np.testing.assert_allclose(b[C.SLOT_R:C.SLOT_R + 9], cam.R.reshape(-1), rtol=1e-7)
    np.testing.assert_allclose(b[C.SLOT_T:C.SLOT_T + 3], cam.t, rtol=1e-7)
    np.testing.assert_allclose(b[C.SLOT_CENTER:C.SLOT_CENTER + 3], cam.center, rtol=1e-6)
    assert b[C.SLOT_NEAR] == C.NEAR_Z_MM
    assert b[C.SLOT_FOCAL] == pytest.approx(cam.fx) and b[C.SLOT_FOCAL + 1] == pytest.approx(cam.fy)
    assert b[C.SLOT_R2MAX] == pytest.approx(cam.r2_max, rel=1e-7)
    back = Camera.from_packed(b)
    X = _points_in_view(rng, cam, 100)
    # the float32 rounding of the parameters moves pixels by far less than a hundredth
    np.testing.assert_allclose(back.project(X), cam.project(X), atol=1e-2)
    assert back.model == model


def test_center_and_look_at():
    cam = Camera.look_at("c", 640, 480, [4000, 0, 1500], [0, 0, 1000], 600.0)
    np.testing.assert_allclose(cam.center, [4000, 0, 1500], atol=1e-9)
    np.testing.assert_allclose(cam.R @ cam.R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(cam.project([0, 0, 1000]), [319.5, 239.5], atol=1e-9)
    # world up is image up (smaller v); the camera's right is world +y here (looking along -x)
    uv = cam.project(np.array([[0, 0, 1500], [0, 500, 1000]]))
    assert uv[0, 1] < 239.5 and uv[1, 0] > 319.5
    with pytest.raises(C.InputError, match="parallel"):
        Camera.look_at("c", 640, 480, [0, 0, 3000], [0, 0, 0], 600.0)


def test_model_specific_attributes():
    rng = np.random.default_rng(SEED + 7)
    o, t = _random_opencv(rng), _random_tsai(rng)
    assert o.K.shape == (3, 3) and o.dist.shape == (5,)
    with pytest.raises(AttributeError, match="tsai"):
        o.kappa1
    with pytest.raises(AttributeError, match="opencv"):
        t.K
    np.testing.assert_array_equal(t.T, t.t)
    with pytest.raises(ValueError):
        o.R[0, 0] = 2.0  # read-only arrays


# ----- calibration JSON ------------------------------------------------------------------------------------
def _two_cameras(rng):
    o = _random_opencv(rng)
    o = Camera.opencv("c1", o.width, o.height, o.K, o.dist, o.R, o.t, extra={"serial": "A17", "fps": 25})
    t = _random_tsai(rng).renamed("c2")
    return [o, t]


def test_save_load_round_trip_is_exact(tmp_path):
    cams = _two_cameras(np.random.default_rng(SEED + 8))
    p = save_calibration(cams, tmp_path / "calib.json")
    back = load_calibration(p)
    assert [c.name for c in back] == ["c1", "c2"] and [c.model for c in back] == ["opencv", "tsai"]
    for a, b in zip(cams, back):
        assert a.to_dict() == b.to_dict()
        np.testing.assert_array_equal(a.packed(), b.packed())
    assert back[0].extra == {"serial": "A17", "fps": 25}
    d = json.loads(p.read_text())
    assert set(d["cameras"][1]) >= {"f", "kappa1", "cx", "cy", "sx", "dx", "dy", "R", "T"}
    assert d["cameras"][0]["dist"] == list(cams[0].dist)


def _write(tmp_path, cams_json, name="c.json"):
    p = tmp_path / name
    p.write_text(json.dumps({"cameras": cams_json}))
    return p


def _base(model="opencv"):
    if model == "opencv":
        return {"name": "c1", "model": "opencv", "width": 640, "height": 480,
                "K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]], "dist": [0.1, 0.01, 0, 0, 0],
                "R": np.eye(3).tolist(), "t": [0, 0, 3000]}
    return {"name": "c2", "model": "tsai", "width": 640, "height": 480, "f": 8, "kappa1": 1e-3, "cx": 320,
            "cy": 240, "sx": 1, "dx": 0.01, "dy": 0.01, "R": np.eye(3).tolist(), "T": [0, 0, 3000]}


def test_json_variants_rvec_and_dist4(tmp_path):
    rv = [0.1, -0.2, 0.3]
    d = _base()
    del d["R"]
    d["rvec"] = rv
    d["dist"] = [0.1, 0.01, 0.001, 0.002]
    d["notes"] = {"whatever": [1, 2]}
    cam = load_calibration(_write(tmp_path, [d]))[0]
    np.testing.assert_allclose(cam.R, cv2.Rodrigues(np.array(rv))[0], atol=1e-14)
    np.testing.assert_array_equal(cam.dist, [0.1, 0.01, 0.001, 0.002, 0.0])
    assert cam.extra == {"notes": {"whatever": [1, 2]}}
    d["dist"] = [0.1, 0.01, 0.001, 0.002, 0.0005, 0, 0, 0]  # OpenCV's 8 with zero rational terms
    assert load_calibration(_write(tmp_path, [d]))[0].dist[4] == 0.0005


BAD = [
    ("opencv", lambda d: d.pop("K"), "field 'K': missing"),
    ("opencv", lambda d: d.pop("dist"), "field 'dist': missing"),
    ("opencv", lambda d: d.pop("R"), "field 'R': missing"),
    ("opencv", lambda d: d.pop("t"), "field 't': missing"),
    ("opencv", lambda d: d.pop("name"), r"camera #1: field 'name': missing"),
    ("opencv", lambda d: d.update(model="fisheye"), "field 'model': unknown camera model"),
    ("opencv", lambda d: d.pop("model"), "field 'model': missing"),
    ("opencv", lambda d: d.update(width=0), "field 'width': must be > 0"),
    ("opencv", lambda d: d.update(height=-480), "field 'height': must be > 0"),
    ("opencv", lambda d: d.update(width=640.5), "field 'width': must be a whole number"),
    ("opencv", lambda d: d.update(t=[0, 0, float("nan")]), "field 't': must be finite"),
    ("opencv", lambda d: d.update(K=[[500, 0, 320], [0, 500, 240]]), r"field 'K': expected shape \(3, 3\)"),
    ("opencv", lambda d: d.update(K=[[500, 0, 320], [0, 500, 240], [0, 0, 2]]), "field 'K': must be"),
    ("opencv", lambda d: d.update(dist=[0.1, 0.2, 0.3]), "field 'dist': expected 4 or 5"),
    ("opencv", lambda d: d.update(dist=[0.1, 0, 0, 0, 0, 0.2]), "field 'dist': only k1"),
    ("opencv", lambda d: d.update(R=[[1, 0, 0], [0, 1, 0], [0, 0.1, 1]]), "field 'R': is not orthonormal"),
    ("opencv", lambda d: d.update(R=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]), "field 'R': is a reflection"),
    ("opencv", lambda d: d.update(t="3000"), "field 't': expected numbers"),
    ("opencv", lambda d: d.update(width=True), "field 'width': expected a number"),
    ("tsai", lambda d: d.pop("kappa1"), "field 'kappa1': missing"),
    ("tsai", lambda d: d.update(f=-8), "field 'f': must be > 0"),
    ("tsai", lambda d: d.update(dx=0), "field 'dx': must be > 0"),
    ("tsai", lambda d: d.update(sx=float("inf")), "field 'sx': must be finite"),
    ("tsai", lambda d: d.pop("T"), "field 'T': missing"),
]


@pytest.mark.parametrize("model,mutate,message", BAD, ids=[m for _, _, m in BAD])
def test_calibration_errors_name_file_camera_field(tmp_path, model, mutate, message):
    good = _base("opencv" if model == "tsai" else "tsai")
    d = _base(model)
    mutate(d)
    p = _write(tmp_path, [good, d])
    with pytest.raises(CalibrationError, match=message) as e:
        load_calibration(p)
    msg = str(e.value)
    assert msg.startswith(str(p))
    if "name" in d:
        assert f"camera '{d['name']}' (#1)" in msg
    else:
        assert "camera #1" in msg
    assert isinstance(e.value, C.InputError)


def test_calibration_file_level_errors(tmp_path):
    with pytest.raises(CalibrationError, match="file not found"):
        load_calibration(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"cameras": [')
    with pytest.raises(CalibrationError, match="not valid JSON.*line 1"):
        load_calibration(bad)
    bad.write_text('{"cams": []}')
    with pytest.raises(CalibrationError, match="field 'cameras': missing"):
        load_calibration(bad)
    bad.write_text('{"cameras": []}')
    with pytest.raises(CalibrationError, match="is empty"):
        load_calibration(bad)
    d1, d2 = _base(), _base()
    with pytest.raises(CalibrationError, match=r"camera 'c1' \(#1\): field 'name': duplicate camera name"):
        load_calibration(_write(tmp_path, [d1, d2]))
    # json allows NaN literals: they are refused as non-finite
    bad.write_text(json.dumps({"cameras": [dict(_base(), t=[0, float("nan"), 0])]}))
    assert "NaN" in bad.read_text()
    with pytest.raises(CalibrationError, match="field 't': must be finite"):
        load_calibration(bad)
    with pytest.raises(CalibrationError, match="duplicate"):
        c = Camera.from_dict(_base())
        save_calibration([c, c], tmp_path / "dup.json")


def test_save_into_missing_folder_is_a_calibration_error(tmp_path):
    with pytest.raises(CalibrationError, match="cannot write"):
        save_calibration([Camera.from_dict(_base())], tmp_path / "no" / "such" / "c.json")

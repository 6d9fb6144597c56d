"""Calibration importers: OpenCV YAML/XML/JSON, aniposelib/Pose2Sim TOML, Bouguet .cal; round trips, errors."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from clpfpso.calib_import import (export_bouguet, export_opencv, export_toml, import_bouguet, import_calibration,
                                  import_opencv, import_toml, units_to_mm)
from clpfpso.camera import CalibrationError, Camera, load_calibration, save_calibration

SEED = 5511


def _cams(rng, n=3):
    out = []
    for i in range(n):
        a = 2 * np.pi * i / n
        cam = Camera.look_at(f"cam{i + 1}", 1280, 720, [4000 * np.cos(a), 4000 * np.sin(a), rng.uniform(1200, 2500)],
                             rng.normal([0, 0, 1000], 100), rng.uniform(900, 1400),
                             dist=rng.normal(0, [0.1, 0.03, 0.001, 0.001, 0.005]))
        K = cam.K.copy()
        K[0, 2] += rng.normal(0, 10)
        K[1, 1] *= 1.003
        out.append(Camera.opencv(cam.name, 1280, 720, K, cam.dist, cam.R, cam.t))
    return out


def _scene(rng, n=200):
    return rng.uniform([-800, -800, 0], [800, 800, 1900], (n, 3))


def _assert_cv2_agrees(cam, X, rvec=None, tvec=None, K=None, dist=None, tol=1e-3):
    """Our projection equals cv2.projectPoints with the file's own numbers."""
    rvec = cv2.Rodrigues(cam.R)[0] if rvec is None else np.asarray(rvec, np.float64)
    tvec = cam.t if tvec is None else np.asarray(tvec, np.float64)
    ref, _ = cv2.projectPoints(X, rvec, tvec, cam.K if K is None else np.asarray(K, np.float64),
                               cam.dist if dist is None else np.asarray(dist, np.float64))
    uv, valid = cam.project(X, return_valid=True)
    assert valid.all()
    assert np.max(np.abs(uv - ref[:, 0])) < tol


def _same(a: Camera, b: Camera, atol=1e-9):
    assert (a.name, a.model, a.width, a.height) == (b.name, b.model, b.width, b.height)
    np.testing.assert_allclose(b.K, a.K, atol=atol)
    np.testing.assert_allclose(b.dist, a.dist, atol=atol)
    np.testing.assert_allclose(b.R, a.R, atol=atol)
    np.testing.assert_allclose(b.t, a.t, atol=atol * 1e3)


# ----- OpenCV ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("ext", [".yml", ".xml", ".json"])
def test_opencv_filestorage_round_trip(tmp_path, ext):
    rng = np.random.default_rng(SEED)
    cams = _cams(rng)
    X = _scene(rng)
    one = export_opencv(cams[:1], tmp_path / f"one{ext}")
    back = import_opencv(one)
    assert len(back) == 1
    _same(cams[0], back[0])
    _assert_cv2_agrees(back[0], X, K=cams[0].K, dist=cams[0].dist, rvec=cv2.Rodrigues(cams[0].R)[0], tvec=cams[0].t)
    several = export_opencv(cams, tmp_path / f"all{ext}")
    back = import_calibration(several) if ext != ".json" else import_opencv(several)
    assert [c.name for c in back] == ["cam1", "cam2", "cam3"]
    for a, b in zip(cams, back):
        _same(a, b)
    # and into our JSON, exactly
    p = save_calibration(back, tmp_path / "ours.json")
    assert [c.to_dict() for c in load_calibration(p)] == [c.to_dict() for c in back]
    assert [c.to_dict() for c in import_calibration(p)] == [c.to_dict() for c in back]


def test_opencv_units(tmp_path):
    cam = _cams(np.random.default_rng(SEED + 1), 1)[0]
    p = export_opencv([cam], tmp_path / "m.yml", units="m")
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    np.testing.assert_allclose(fs.getNode("t").mat().reshape(3), cam.t / 1000)
    fs.release()
    assert np.allclose(import_opencv(p, units="m")[0].t, cam.t)
    assert np.allclose(import_opencv(p)[0].t, cam.t / 1000)  # default: the numbers as they are


def test_ros_style_yaml_with_rvec_and_image_size_argument(tmp_path):
    p = tmp_path / "ros.yaml"
    p.write_text(
        "%YAML:1.0\n"
        "camera_name: \"left\"\n"
        "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [1454.03, 0, 469.791, 0, 1458.92, 380.359, 0, 0, 1]\n"
        "distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.0118792, -0.161905, -0.0028177, -0.00135465, 0]\n"
        "rvec: [0.1, -0.2, 0.05]\n"
        "tvec: [120.0, -40.0, 3100.0]\n")
    with pytest.raises(CalibrationError, match="image_size"):
        import_opencv(p)
    cam = import_opencv(p, image_size=(960, 720))[0]
    assert (cam.name, cam.width, cam.height) == ("left", 960, 720)
    _assert_cv2_agrees(cam, _scene(np.random.default_rng(3)), rvec=[0.1, -0.2, 0.05], tvec=[120.0, -40.0, 3100.0],
                       K=[[1454.03, 0, 469.791], [0, 1458.92, 380.359], [0, 0, 1]],
                       dist=[-0.0118792, -0.161905, -0.0028177, -0.00135465, 0])


def test_plain_json_dicts(tmp_path):
    rng = np.random.default_rng(SEED + 2)
    cams = _cams(rng, 2)
    X = _scene(rng)
    rv = [cv2.Rodrigues(c.R)[0].reshape(3).tolist() for c in cams]
    # nested intrinsics/extrinsics, 8 distortion terms (zeros beyond k3), image_size [w, h]
    d = {"intrinsics": {"camera_matrix": cams[0].K.tolist(), "distortion_coefficients": list(cams[0].dist) + [0, 0, 0],
                        "image_size": [1280, 720]},
         "extrinsics": {"rvec": rv[0], "tvec": cams[0].t.tolist()}, "name": "front"}
    p = tmp_path / "single.json"
    p.write_text(json.dumps(d))
    cam = import_calibration(p)[0]
    assert cam.name == "front"
    _assert_cv2_agrees(cam, X, rvec=rv[0], tvec=cams[0].t, K=cams[0].K, dist=cams[0].dist)
    # several cameras keyed by name, flat K/dist/R/t keys and width/height
    multi = {c.name: {"K": c.K.tolist(), "dist": c.dist.tolist(), "R": c.R.tolist(), "t": c.t.tolist(),
                      "width": 1280, "height": 720} for c in cams}
    multi["comment"] = "not a camera"
    p2 = tmp_path / "multi.json"
    p2.write_text(json.dumps(multi))
    back = import_calibration(p2)
    assert [c.name for c in back] == ["cam1", "cam2"]
    for a, b in zip(cams, back):
        _same(a, b)


def test_opencv_errors(tmp_path):
    with pytest.raises(CalibrationError, match="file not found"):
        import_opencv(tmp_path / "none.yml")
    bad = tmp_path / "bad.yml"
    bad.write_text("%YAML:1.0\ncamera_matrix: [1, 2\n")
    with pytest.raises(CalibrationError, match=str(bad)):
        import_opencv(bad)
    p = tmp_path / "e.json"

    def err(d, match, **kw):
        p.write_text(json.dumps(d))
        with pytest.raises(CalibrationError, match=match) as e:
            import_opencv(p, **kw)
        assert str(e.value).startswith(str(p))

    good = {"camera_matrix": [[500, 0, 320], [0, 500, 240], [0, 0, 1]], "dist": [0, 0, 0, 0, 0], "rvec": [0, 0, 0],
            "tvec": [0, 0, 1000], "image_width": 640, "image_height": 480}
    err({"foo": 1}, "no camera found")
    err({k: v for k, v in good.items() if k != "dist"}, "field 'distortion_coefficients': missing")
    err({k: v for k, v in good.items() if k != "tvec"}, "field 'tvec': missing")
    err({k: v for k, v in good.items() if k != "rvec"}, "field 'rvec': missing rotation")
    err(dict(good, camera_matrix=[[500, 0, 320], [0, 500, 240]]), r"camera 'e' \(#0\): field 'camera_matrix': expected shape")
    err(dict(good, dist=[1, 2]), "field 'dist': expected 4 or 5")
    err(dict(good, image_width=-3), "field 'image_width': must be > 0")
    err(dict({k: v for k, v in good.items() if k != "rvec"}, R=np.ones((3, 3)).tolist()), "field 'R': is not orthonormal")
    err(dict(good, tvec=[0, 0, float("nan")]), "field 'tvec': must be finite")
    err({"a": good, "b": good}, "can only rename", name="x")
    cams = _cams(np.random.default_rng(0), 1)
    tsai = Camera.tsai("ts", 640, 480, 8, 1e-3, 320, 240, 1, 0.01, 0.01, cams[0].R, cams[0].t)
    with pytest.raises(CalibrationError, match="camera 'ts': field 'model'"):
        export_opencv([tsai], tmp_path / "t.yml")


# ----- aniposelib / Pose2Sim TOML --------------------------------------------------------------------------
ANIPOSE_TOML = """\
[cam_0]
name = "A"
size = [ 1280.0, 720.0,]
matrix = [ [ 1100.5, 0.0, 641.2,], [ 0.0, 1101.0, 358.7,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.12, 0.031, 0.0004, -0.0002, 0.0,]
rotation = [ 1.2, -0.3, 0.25,]
translation = [ 310.0, 120.5, 4100.0,]

[cam_1]
name = "B"
size = [ 1280.0, 720.0,]
matrix = [ [ 1090.0, 0.0, 639.0,], [ 0.0, 1089.0, 361.0,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.11, 0.02, 0.0, 0.0,]
rotation = [ -1.1, 0.4, -0.2,]
translation = [ -250.0, 80.0, 3900.0,]
fisheye = false

[metadata]
adjusted = false
error = 0.31
"""


def test_anipose_toml_import_matches_cv2(tmp_path):
    p = tmp_path / "calibration.toml"
    p.write_text(ANIPOSE_TOML)
    cams = import_toml(p)
    assert [c.name for c in cams] == ["A", "B"] and (cams[0].width, cams[0].height) == (1280, 720)
    X = _scene(np.random.default_rng(SEED + 3))
    _assert_cv2_agrees(cams[0], X, rvec=[1.2, -0.3, 0.25], tvec=[310.0, 120.5, 4100.0],
                       K=[[1100.5, 0, 641.2], [0, 1101.0, 358.7], [0, 0, 1]], dist=[-0.12, 0.031, 0.0004, -0.0002, 0])
    np.testing.assert_array_equal(cams[1].dist, [-0.11, 0.02, 0, 0, 0])
    # Pose2Sim writes metres
    pm = tmp_path / "pose2sim.toml"
    pm.write_text(ANIPOSE_TOML.replace("4100.0", "4.1").replace("310.0", "0.31").replace("120.5", "0.1205"))
    np.testing.assert_allclose(import_toml(pm, units="m")[0].t, [310.0, 120.5, 4100.0])


def test_toml_round_trip(tmp_path):
    rng = np.random.default_rng(SEED + 4)
    cams = _cams(rng)
    for units, scale in ((None, 1.0), ("m", 1000.0)):
        p = export_toml(cams, tmp_path / f"calib_{units}.toml", units=units)
        back = import_toml(p, units=units)
        for a, b in zip(cams, back):
            _same(a, b, atol=1e-9)
        assert [c.name for c in import_calibration(p, units=units)] == [c.name for c in cams]
    save_calibration(back, tmp_path / "ours.json")
    assert len(load_calibration(tmp_path / "ours.json")) == 3


def test_toml_errors(tmp_path):
    p = tmp_path / "c.toml"

    def err(text, match):
        p.write_text(text)
        with pytest.raises(CalibrationError, match=match) as e:
            import_toml(p)
        assert str(e.value).startswith(str(p))

    err("[cam_0\nname = 1", "not valid TOML")
    err("[metadata]\nerror = 0.1\n", "no camera tables")
    err(ANIPOSE_TOML.replace("rotation = [ 1.2, -0.3, 0.25,]\n", ""), r"camera 'A' \(#0\): field 'rotation': missing")
    err(ANIPOSE_TOML.replace("size = [ 1280.0, 720.0,]", "size = [ 1280.0,]", 1), "field 'size': expected shape")
    err(ANIPOSE_TOML.replace("[ 0.0, 0.0, 1.0,],]", "[ 0.0, 0.0, 3.0,],]", 1), "field 'matrix': must be")
    err(ANIPOSE_TOML.replace("[ -0.11, 0.02, 0.0, 0.0,]", "[ -0.11,]"), r"camera 'B' \(#1\): field 'distortions'")
    err(ANIPOSE_TOML.replace("fisheye = false", "fisheye = true"), "field 'fisheye': fisheye cameras are not")
    err(ANIPOSE_TOML.replace('name = "B"', 'name = "A"'), "duplicate camera name")
    err(ANIPOSE_TOML.replace("4100.0", "nan"), "field 'translation': must be finite")
    with pytest.raises(CalibrationError, match="unknown unit"):
        import_toml(p, units="furlong")
    assert units_to_mm("cm") == 10.0 and units_to_mm(25.4) == 25.4


# ----- Bouguet .cal --------------------------------------------------------------------------------------
def _cal_text(fc, cc, alpha, kc, R, T, om):
    return "\n".join(f"{v:.10f}" for v in [*fc, *cc, alpha, *kc, *np.asarray(R).reshape(-1), *T, *om]) + "\n"


def test_bouguet_generated_file_matches_cv2(tmp_path):
    om = np.array([-1.72, 1.30, 0.29])
    R = cv2.Rodrigues(om)[0]
    T = [206.1, -197.3, 4524.5]
    p = tmp_path / "Camera7.cal"
    p.write_text(_cal_text([584.24, 583.31], [332.08, 228.58], 0.0, [-0.3173, 0.1387, 0.0, 0.0, 0.0], R, T, om))
    cam = import_bouguet(p, width=640, height=480)[0]
    assert (cam.name, cam.width, cam.height) == ("Camera7", 640, 480)
    X = _scene(np.random.default_rng(SEED + 5))
    _assert_cv2_agrees(cam, X, rvec=om, tvec=T, K=[[584.24, 0, 332.08], [0, 583.31, 228.58], [0, 0, 1]],
                       dist=[-0.3173, 0.1387, 0, 0, 0])
    # skew: alpha_c * fc[0] in K[0, 1] (cv2.projectPoints ignores skew, so check against the formula)
    p.write_text(_cal_text([584.24, 583.31], [332.08, 228.58], 0.01, [0] * 5, R, T, om))
    sk = import_bouguet(p, width=640, height=480, names=["skewed"])[0]
    assert sk.name == "skewed" and sk.K[0, 1] == pytest.approx(5.8424)
    xc = X @ sk.R.T + sk.t
    xn, yn = xc[:, 0] / xc[:, 2], xc[:, 1] / xc[:, 2]
    np.testing.assert_allclose(sk.project(X)[:, 0], 584.24 * (xn + 0.01 * yn) + 332.08, atol=1e-8)


def test_bouguet_round_trip_and_dispatch(tmp_path):
    cams = _cams(np.random.default_rng(SEED + 6), 2)
    paths = [export_bouguet(c, tmp_path / f"{c.name}.cal") for c in cams]
    back = import_bouguet(paths, width=1280, height=720)
    for a, b in zip(cams, back):
        _same(a, b, atol=1e-12)
    with pytest.raises(CalibrationError, match="image_size"):
        import_calibration(paths[0])
    assert import_calibration(paths[0], image_size=(1280, 720))[0].name == "cam1"


def test_bouguet_errors(tmp_path):
    om = np.array([0.3, 0.2, 0.1])
    R = cv2.Rodrigues(om)[0]
    good = _cal_text([500, 500], [320, 240], 0, [0] * 5, R, [0, 0, 3000], om)
    p = tmp_path / "Cam.cal"

    def err(text, match):
        p.write_text(text)
        with pytest.raises(CalibrationError, match=match) as e:
            import_bouguet(p, width=640, height=480)
        assert str(e.value).startswith(f"{p}: camera 'Cam'")

    err("\n".join(good.split("\n")[:24]), "25 numbers.*got 24")
    err(good.replace("500.0000000000", "abc", 1), r"field 'fc\[0\]': number 1 is not a number")
    err(good.replace("3000.0000000000", "nan"), r"field 'Tc_ext\[2\]': must be finite")
    err(_cal_text([500, 500], [320, 240], 0, [0] * 5, np.eye(3), [0, 0, 3000], om), "field 'Rc_ext': disagrees")
    err(_cal_text([-500, 500], [320, 240], 0, [0] * 5, R, [0, 0, 3000], om), "field 'fc': focal lengths")
    with pytest.raises(CalibrationError, match="width"):
        p.write_text(good)
        import_bouguet(p, width=0, height=480)


def test_parsec_bodytrack_calibration(shared_data, tmp_path):
    calib = shared_data / "parsec-bodytrack" / "sequenceB_2" / "CALIB"
    paths = sorted(calib.glob("Camera*.cal"))
    assert len(paths) == 4
    cams = import_bouguet(paths, width=640, height=480)
    assert [c.name for c in cams] == ["Camera1", "Camera2", "Camera3", "Camera4"]
    X = np.random.default_rng(SEED + 7).uniform([-1000, -1000, 0], [1000, 1000, 1800], (300, 3))
    for p, cam in zip(paths, cams):
        v = np.loadtxt(p)
        K = [[v[0], v[4] * v[0], v[2]], [0, v[1], v[3]], [0, 0, 1]]
        _assert_cv2_agrees(cam, X, rvec=v[22:25], tvec=v[19:22], K=K, dist=v[5:10])
        # the cameras look at the capture volume: its centre is in the image
        u, w = cam.project([0, 0, 900])
        assert 0 <= u < 640 and 0 <= w < 480
    out = save_calibration(cams, tmp_path / "parsec.json")
    assert [c.to_dict() for c in load_calibration(out)] == [c.to_dict() for c in cams]

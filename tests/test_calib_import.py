"""Calibration importers: OpenCV YAML/XML/JSON, aniposelib/Pose2Sim TOML, Qualisys .qca.txt, Bouguet .cal; round
trips, errors."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from clpfpso.calib_import import (export_bouguet, export_opencv, export_toml, import_bouguet, import_calibration,
                                  import_opencv, import_qualisys, import_toml, units_to_mm)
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


# ----- Qualisys .qca.txt ---------------------------------------------------------------------------------
DATA = Path(__file__).parent / "data"
QCA_DEMO = DATA / "pose2sim_demo_Calib.qca.txt"


def _pose2sim_qca_oracle(cam_attrs, binning=1):
    """Pose2Sim's read_qca + calib_qca_fun (Pose2Sim/calibration.py, common.py), step by step as written there,
    from the file's attribute dicts: -> (name, size, K, dist(4), rvec, T in metres), natural order of serial."""
    import re as _re
    out = []
    for a in cam_attrs:
        if not any(m in a["camera"].get("model", "").lower() for m in ("video", "none")):
            continue
        fv, it, tr = a["fov_video"], a["intrinsic"], a["transform"]
        w = (float(fv["right"]) - float(fv["left"]) + 1) / binning
        h = (float(fv["bottom"]) - float(fv["top"]) + 1) / binning
        d = np.array([float(it[k]) / 64 / binning for k in ("radialDistortion1", "radialDistortion2",
                                                             "tangentalDistortion1", "tangentalDistortion2")])
        fu, fvv = float(it["focalLengthU"]) / 64 / binning, float(it["focalLengthV"]) / 64 / binning
        cu = float(it["centerPointU"]) / 64 / binning - float(fv["left"])
        cv = float(it["centerPointV"]) / 64 / binning - float(fv["top"])
        K = np.array([fu, 0., cu, 0., fvv, cv, 0., 0., 1.]).reshape(3, 3)
        T = np.array([float(tr[k]) / 1000 for k in "xyz"])
        R = np.array([float(tr[f"r{i}{j}"]) for i in (1, 2, 3) for j in (1, 2, 3)]).reshape(3, 3).T
        r = R.T  # world_to_camera_persp
        t = -r @ T
        ang = np.pi  # rotate_cam(ang_x=pi)
        r_ax = np.array([1, 0, 0, 0, np.cos(ang), -np.sin(ang), 0, np.sin(ang), np.cos(ang)]).reshape(3, 3)
        rt = np.array(r_ax) @ np.block([[r, t.reshape(3, 1)], [np.zeros(3), 1]])[:3]
        out.append((a["camera"]["serial"], (w, h), K, d, cv2.Rodrigues(rt[:, :3])[0].ravel(), rt[:, 3]))
    key = lambda s: [int(c) if c.isdigit() else c.lower() for c in _re.split(r"(\d+)", str(s))]
    return sorted(out, key=lambda o: key(o[0]))


def _qca_attrs(path):
    import xml.etree.ElementTree as ET
    import re as _re
    root = ET.fromstring(_re.sub(r"\A\s*<\?xml[^>]*\?>", "", path.read_text()))
    return [{"camera": c.attrib, **{e.tag: e.attrib for e in c}} for c in root.findall("cameras/camera")]


def _write_qca(path, cams):
    """A QTM export by the published layout: cams = list of (serial, model, fov(l, t, r, b), transform dict,
    intrinsic dict)."""
    lines = ["<?xml version='1.0' encoding='ASCII'?>",
             '<calibration created="2024-01-01" qtm-version="2023.3" type="regular" wandLength="601.0">',
             '  <results min-max-diff="0.1" std-dev="0.05"/>', "  <cameras>"]
    for serial, model, (l, t, r, b), tr, it in cams:
        fov = f'bottom="{b}" left="{l}" right="{r}" top="{t}"'
        lines += [f'    <camera active="1" avg-residual="0.41" model="{model}" point-count="5000" serial="{serial}" '
                  'viewrotation="0">',
                  f"      <fov_marker {fov}/>", f"      <fov_marker_max {fov}/>", f"      <fov_video {fov}/>",
                  f"      <fov_video_max {fov}/>",
                  "      <transform " + " ".join(f'{k}="{float(v)!r}"' for k, v in tr.items()) + "/>",
                  "      <intrinsic " + " ".join(f'{k}="{float(v)!r}"' for k, v in it.items()) + "/>",
                  "    </camera>"]
    path.write_text("\n".join(lines + ["  </cameras>", "</calibration>", ""]))


def _random_qca_cams(rng):
    cams = []
    for serial, model, left in (("cam10", "Miqus Video", 0), ("cam2", "none", 16), ("m1", "Oqus 700+", 0),
                                ("cam1", "Miqus Video+", 8)):
        ang = rng.uniform(0, 2 * np.pi)
        pos = np.array([4000 * np.cos(ang), 4000 * np.sin(ang), rng.uniform(1200, 2500)])
        # a camera looking at the volume: M is Pose2Sim's world -> camera before its pi turn about x
        Rwc = Camera.look_at("x", 64, 48, pos, [0, 0, 1000], 100).R
        M = np.diag([1.0, -1.0, -1.0]) @ Rwc
        tr = {"x": pos[0], "y": pos[1], "z": pos[2], **{f"r{i + 1}{j + 1}": M[i, j] for i in range(3) for j in range(3)}}
        w, h = 1088, 1920
        it = {"focalLengthU": rng.uniform(1500, 1800) * 64, "focalLengthV": rng.uniform(1500, 1800) * 64,
              "centerPointU": (rng.uniform(500, 580) + left) * 64, "centerPointV": rng.uniform(900, 1000) * 64,
              "focallength": 9.3, "radialDistortion1": rng.normal(0, 3), "radialDistortion2": rng.normal(0, 3),
              "radialDistortion3": 0.0, "tangentalDistortion1": rng.normal(0, 0.05),
              "tangentalDistortion2": rng.normal(0, 0.05), "sensorMaxU": w * 64, "sensorMaxV": h * 64,
              "sensorMinU": 0.0, "sensorMinV": 0.0, "skew": 0.0}
        cams.append((serial, model, (left, 0, left + w - 1, h - 1), tr, it))
    return cams


def _assert_matches_oracle(cams, oracle, X_mm, tol=1e-6):
    assert [c.name for c in cams] == [o[0] for o in oracle]
    for cam, (name, (w, h), K, d, rvec, T) in zip(cams, oracle):
        assert (cam.width, cam.height) == (w, h)
        ref, _ = cv2.projectPoints(X_mm / 1000.0, rvec, T, K, d)  # Pose2Sim's TOML: metres
        uv, valid = cam.project(X_mm, return_valid=True)
        assert valid.all()
        assert np.max(np.abs(uv - ref[:, 0])) < tol


def test_qualisys_written_file_matches_pose2sim_conversion(tmp_path):
    rng = np.random.default_rng(SEED + 20)
    p = tmp_path / "Calib.qca.txt"
    _write_qca(p, _random_qca_cams(rng))
    cams = import_qualisys(p)
    assert [c.name for c in cams] == ["cam1", "cam2", "cam10"]  # video cameras, natural order; marker camera out
    _assert_matches_oracle(cams, _pose2sim_qca_oracle(_qca_attrs(p)), _scene(rng))
    assert [c.name for c in import_calibration(p)] == ["cam1", "cam2", "cam10"]  # dispatch by .qca.txt
    assert [c.name for c in import_qualisys(p, video_only=False)] == ["cam1", "cam2", "cam10", "m1"]
    # binning: half the pixels, Pose2Sim's formulas
    half = import_qualisys(p, binning_factor=2)
    _assert_matches_oracle(half, _pose2sim_qca_oracle(_qca_attrs(p), binning=2), _scene(rng))
    assert (half[0].width, half[0].height) == (544, 960)


def test_qualisys_pose2sim_demo_file():
    cams = import_qualisys(QCA_DEMO)
    assert [c.name for c in cams] == ["cam01", "cam02", "cam03", "cam04"]
    assert all((c.width, c.height) == (1088, 1920) for c in cams)
    assert cams[0].K[0, 0] == 107599.671875 / 64 and cams[0].K[1, 2] == 60680.792969 / 64
    # the camera centre is the transform's position (mm)
    np.testing.assert_allclose(cams[0].center, [1460.2323709212087, -1909.1590482454608, 1896.5058524092062],
                               atol=1e-9)
    X = _scene(np.random.default_rng(SEED + 21))
    _assert_matches_oracle(cams, _pose2sim_qca_oracle(_qca_attrs(QCA_DEMO)), X)
    # z up: a point above the origin is higher in every image; the origin is in every image
    uv = np.array([c.project(np.array([[0.0, 0, 0], [0, 0, 1000]])) for c in cams])
    assert np.all(uv[:, 1, 1] < uv[:, 0, 1])
    assert np.all((uv[:, 0] > 0) & (uv[:, 0] < [1088, 1920]))


def test_qualisys_matches_installed_pose2sim():
    """Pose2Sim's own calib_qca_fun, where the package (and its heavy dependencies) is installed."""
    try:
        from Pose2Sim.calibration import calib_qca_fun
    except Exception as e:  # noqa: BLE001 - ImportError or a dependency failing to load
        pytest.skip(f"Pose2Sim not importable: {type(e).__name__}")
    ret, C, S, D, K, R, T = calib_qca_fun(str(QCA_DEMO))
    cams = import_qualisys(QCA_DEMO)
    _assert_matches_oracle(cams, list(zip(C, [tuple(s) for s in S], K, D, R, T)), _scene(np.random.default_rng(1)))


def test_qualisys_errors(tmp_path):
    rng = np.random.default_rng(SEED + 22)
    good = _random_qca_cams(rng)
    p = tmp_path / "c.qca.txt"

    def err(cams_or_text, match, **kw):
        if isinstance(cams_or_text, str):
            p.write_text(cams_or_text)
        else:
            _write_qca(p, cams_or_text)
        with pytest.raises(CalibrationError, match=match) as e:
            import_qualisys(p, **kw)
        assert str(e.value).startswith(str(p)) and "\n" not in str(e.value)

    err("<calibration><cameras>", "not valid XML")
    err("<calibration></calibration>", "no <cameras><camera>")
    err([c for c in good if c[1].startswith("Oqus")], "no video camera")
    bad = [list(c) for c in good]
    del bad[0][4]["focalLengthV"]
    err([tuple(c) for c in bad], r"camera 'cam10'.*field 'intrinsic.focalLengthV': missing attribute")
    bad = [list(c) for c in good]
    bad[1][3] = {**bad[1][3], "r11": 2.0}
    err([tuple(c) for c in bad], r"camera 'cam2'.*transform.r11..r33.*orthonormal")
    bad = [list(c) for c in good]
    bad[3][4] = {**bad[3][4], "focalLengthU": -5.0}
    err([tuple(c) for c in bad], r"'intrinsic.focalLengthU': must be > 0")
    err(good, "binning_factor", binning_factor=0)
    err(good, "whole pixels", binning_factor=3)

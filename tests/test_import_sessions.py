"""Recording sessions in: Pose2Sim trials and anipose projects written by their published layouts (tiny 2-frame
64x48 videos), checked through load_sequence and against cv2.projectPoints with the files' own numbers; the
Pose2Sim demo recording where the pose2sim package is installed; the CLI commands and their one-line errors."""
from __future__ import annotations

import importlib.util
import json
import os
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from clpfpso.calib_import import import_toml
from clpfpso.camera import Camera
from clpfpso.cli import main
from clpfpso.sequence import load_sequence
from clpfpso.sessions import SessionError, import_anipose, import_pose2sim

SEED = 7301
W, H = 64, 48


def _rig(rng, n=3, names=None):
    """Our own camera model, 64x48, looking at a 2 m volume: (name, K, dist(5), rvec, t_mm)."""
    out = []
    for i in range(n):
        a = 2 * np.pi * i / n + rng.uniform(-0.2, 0.2)
        cam = Camera.look_at("c", W, H, [4000 * np.cos(a), 4000 * np.sin(a), rng.uniform(1200, 2500)],
                             rng.normal([0, 0, 1000], 100), rng.uniform(50, 70),
                             dist=rng.normal(0, [0.05, 0.01, 0.001, 0.001, 0.002]))
        K = cam.K.copy()
        K[0, 2] += rng.normal(0, 2)
        out.append(((names or [f"cam{i + 1:02d}" for i in range(n)])[i], K, cam.dist.copy(),
                    cv2.Rodrigues(cam.R)[0].ravel(), cam.t.copy()))
    return out


def _video(path: Path, frames=2, fps=30.0, size=(W, H)):
    path.parent.mkdir(parents=True, exist_ok=True)
    four = "mp4v" if path.suffix == ".mp4" else "MJPG"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*four), fps, size)
    assert w.isOpened()
    for i in range(frames):
        w.write(np.full((size[1], size[0], 3), 30 + 50 * i, np.uint8))
    w.release()
    return path


def _f(v):
    return repr(float(v))


def _pose2sim_toml(path: Path, rig, size=(W, H), key=lambda name: name):
    """Pose2Sim's toml_write layout (Pose2Sim/calibration.py): one table per camera named by it, 4 distortions,
    Rodrigues rotation, translation in metres, then [metadata]."""
    text = ""
    for name, K, d, rv, t in rig:
        tm = t / 1000.0
        text += (f"[{key(name)}]\nname = \"{key(name)}\"\nsize = [ {_f(size[0])}, {_f(size[1])}]\n"
                 f"matrix = [ [ {_f(K[0, 0])}, 0.0, {_f(K[0, 2])}], [ 0.0, {_f(K[1, 1])}, {_f(K[1, 2])}], "
                 "[ 0.0, 0.0, 1.0]]\n"
                 f"distortions = [ {_f(d[0])}, {_f(d[1])}, {_f(d[2])}, {_f(d[3])}]\n"
                 f"rotation = [ {_f(rv[0])}, {_f(rv[1])}, {_f(rv[2])}]\n"
                 f"translation = [ {_f(tm[0])}, {_f(tm[1])}, {_f(tm[2])}]\nfisheye = false\n\n")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text + "[metadata]\nadjusted = false\nerror = 0.0\n")
    return path


def _anipose_toml(path: Path, rig):
    """aniposelib's CameraGroup.dump layout: [cam_0].. with name, size, matrix, distortions (5), rotation,
    translation (the board's unit, here mm), and [metadata]."""
    text = ""
    for i, (name, K, d, rv, t) in enumerate(rig):
        text += (f"[cam_{i}]\nname = \"{name}\"\nsize = [ {W}, {H},]\n"
                 f"matrix = [ [ {_f(K[0, 0])}, 0.0, {_f(K[0, 2])},], [ 0.0, {_f(K[1, 1])}, {_f(K[1, 2])},], "
                 "[ 0.0, 0.0, 1.0,],]\n"
                 f"distortions = [ {', '.join(_f(x) for x in d)},]\n"
                 f"rotation = [ {', '.join(_f(x) for x in rv)},]\n"
                 f"translation = [ {', '.join(_f(x) for x in t)},]\n\n")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text + "[metadata]\nadjusted = false\nerror = 0.4\n")
    return path


def _assert_projects_like_source(seq, rig, scale_to_file=1.0, ndist=5):
    """Every camera of the sequence projects random points as cv2.projectPoints with the file's numbers."""
    X = np.random.default_rng(SEED + 99).uniform([-800, -800, 0], [800, 800, 1900], (200, 3))
    by_name = {c.name: c for c in seq.cameras}
    for name, K, d, rv, t in rig:
        cam = by_name[name]
        ref, _ = cv2.projectPoints(X * scale_to_file, rv, t * scale_to_file, K, d[:ndist])
        uv, valid = cam.project(X, return_valid=True)
        assert valid.all()
        assert np.max(np.abs(uv - ref[:, 0])) < 1e-6


def _no_videos_copied(out: Path):
    return not any(p.suffix in (".mp4", ".avi") for p in out.rglob("*"))


# ----- Pose2Sim --------------------------------------------------------------------------------------------
def _pose2sim_trial(root: Path, rig, ext=".mp4", calib_name="Calib_scene.toml", key=lambda n: n):
    _pose2sim_toml(root / "calibration" / calib_name, rig, key=key)
    for name, *_ in rig:
        _video(root / "videos" / f"{name}{ext}")
    return root


def test_pose2sim_trial(tmp_path):
    rig = _rig(np.random.default_rng(SEED))
    trial = _pose2sim_trial(tmp_path / "Session", rig)
    out = import_pose2sim(trial, tmp_path / "seq")
    seq = load_sequence(out, require_init=False, allow_outside=True)
    assert seq.camera_names == ["cam01", "cam02", "cam03"] and seq.n_frames == 2 and seq.fps == 30
    _assert_projects_like_source(seq, rig, scale_to_file=1e-3, ndist=4)
    obj = json.loads((out / "sequence.json").read_text())
    assert obj["views"][0] == {"camera": "cam01", "video": "../Session/videos/cam01.mp4"}  # relative, no copy
    assert _no_videos_copied(out) and obj["meta"]["source"] == "pose2sim"
    # the frames are the videos' frames
    np.testing.assert_array_equal(seq.frames(1)[2].shape, (H, W, 3))
    assert abs(int(seq.frames(1)[0].mean()) - 80) <= 3
    seq.close()
    # copied on request
    out2 = import_pose2sim(trial, tmp_path / "seq2", copy_videos=True)
    assert json.loads((out2 / "sequence.json").read_text())["views"][1]["video"] == "videos/cam02.mp4"
    assert load_sequence(out2, require_init=False, allow_outside=True).n_frames == 2


def test_pose2sim_batch_layout_and_intrinsics_names(tmp_path):
    """Batch: Config.toml and calibration/ in the session, videos in each trial; cameras named int_cam01_img
    (Pose2Sim's names from its intrinsics folders) matched to cam01.avi; the newest of two TOMLs is used."""
    rng = np.random.default_rng(SEED + 1)
    rig, old = _rig(rng), _rig(rng)
    session = tmp_path / "Batch"
    (session).mkdir()
    (session / "Config.toml").write_text("[project]\nframe_rate = 'auto'\n")
    _pose2sim_toml(session / "calibration" / "Calib_board.toml", old, key=lambda n: f"int_{n}_img")
    c = _pose2sim_toml(session / "calibration" / "Calib_scene.toml", rig, key=lambda n: f"int_{n}_img")
    os.utime(c, (c.stat().st_mtime + 10, c.stat().st_mtime + 10))
    for name, *_ in rig:
        _video(session / "Trial_1" / "videos" / f"{name}.avi")
    (session / "Trial_1" / "Config.toml").write_text("")
    with pytest.warns(UserWarning, match="using the newest, Calib_scene.toml"):
        out = import_pose2sim(session / "Trial_1", tmp_path / "seq")
    seq = load_sequence(out, require_init=False, allow_outside=True)
    assert seq.camera_names == ["cam01", "cam02", "cam03"]
    _assert_projects_like_source(seq, rig, scale_to_file=1e-3, ndist=4)
    # names spelt differently around the same numbers: matched by number
    for name, *_ in rig:
        (session / "Trial_1" / "videos" / f"{name}.avi").rename(session / "Trial_1" / "videos" /
                                                                 f"Cam_{int(name[3:])}.avi")
    seq = load_sequence(import_pose2sim(session / "Trial_1", tmp_path / "seq2",
                                        calibration=session / "calibration" / "Calib_scene.toml"), require_init=False, allow_outside=True)
    assert seq.camera_names == ["Cam_1", "Cam_2", "Cam_3"]
    _assert_projects_like_source(seq, [("Cam_" + str(int(r[0][3:])), *r[1:]) for r in rig], 1e-3, 4)
    with pytest.raises(SessionError, match="batch session: pass one of its trials \\(Trial_1\\)"):
        import_pose2sim(session, tmp_path / "x")


def test_pose2sim_qca_calibration_and_padded_video_size(tmp_path):
    """A trial whose calibration folder has only a Qualisys .qca.txt (as Pose2Sim's demos ship), videos 8 px
    narrower than calibrated (codec padding, as in the demo): K kept, the video's size taken, a warning."""
    trial = tmp_path / "Demo"
    qca = Path(__file__).parent / "data" / "pose2sim_demo_Calib.qca.txt"
    (trial / "calibration").mkdir(parents=True)
    (trial / "calibration" / "Calib.qca.txt").write_text(qca.read_text())
    from clpfpso.calib_import import import_qualisys
    src = import_qualisys(qca)
    # scaled 1/16 (68x120) cameras would not fit 64x48 videos; use the calibrated size minus 8 px in width
    for i, cam in enumerate(src):
        _video(trial / "videos" / f"{cam.name}.mp4", size=(cam.width - 8 * (i < 2), cam.height))
    with pytest.warns(UserWarning) as rec:
        out = import_pose2sim(trial, tmp_path / "seq")
    assert [str(r.message).split(": ", 1)[1][:58] for r in rec] == \
        [f"video is 1080x1920, calibrated camera 'cam0{i}' is 1088x1920" for i in (1, 2)]
    seq = load_sequence(out, require_init=False, allow_outside=True)
    assert [(c.width, c.height) for c in seq.cameras] == [(1080, 1920)] * 2 + [(1088, 1920)] * 2
    for a, b in zip(src, seq.cameras):
        np.testing.assert_array_equal(a.K, b.K)
        np.testing.assert_array_equal(a.R, b.R)


def test_pose2sim_scaled_video_gets_resized_camera(tmp_path):
    rig = _rig(np.random.default_rng(SEED + 2))
    trial = tmp_path / "T"
    _pose2sim_toml(trial / "calibration" / "Calib.toml", rig, size=(2 * W, 2 * H))
    for name, *_ in rig:
        _video(trial / "videos" / f"{name}.mp4")
    with pytest.warns(UserWarning, match="scaling the camera by 0.5"):
        seq = load_sequence(import_pose2sim(trial, tmp_path / "seq"), require_init=False, allow_outside=True)
    src = import_toml(trial / "calibration" / "Calib.toml", units="m")
    for a, b in zip(src, seq.cameras):
        np.testing.assert_allclose(b.K, a.resized(W, H).K)


def _err(fn, match, **kw):
    with pytest.raises(SessionError, match=match) as e:
        fn(**kw)
    assert "\n" not in str(e.value)
    return str(e.value)


def test_pose2sim_errors(tmp_path):
    rig = _rig(np.random.default_rng(SEED + 3))

    def fresh(name):
        return _pose2sim_trial(tmp_path / name, rig)

    t = fresh("a")
    (t / "videos" / "cam03.mp4").unlink()
    msg = _err(lambda: import_pose2sim(t, tmp_path / "o"), "camera 'cam03' has no video")
    assert "Calib_scene.toml" in msg and "cam01.mp4, cam02.mp4" in msg
    t = fresh("b")
    _video(t / "videos" / "cam04.mp4")
    _err(lambda: import_pose2sim(t, tmp_path / "o"), "video cam04.mp4 has no camera in .*cameras: cam01, cam02, cam03")
    t = fresh("c")
    _video(t / "videos" / "cam02.mp4", frames=3)
    msg = _err(lambda: import_pose2sim(t, tmp_path / "o"), "has 3 frames, cam01.mp4 \\(camera 'cam01'\\) has 2")
    assert msg.startswith(str(t / "videos" / "cam02.mp4"))
    t = fresh("d")
    _video(t / "videos" / "cam03.mp4", fps=25)
    _err(lambda: import_pose2sim(t, tmp_path / "o"), "cam03.mp4: runs at 25 fps, cam01.mp4 \\(camera 'cam01'\\) at 30")
    t = fresh("e")
    _video(t / "videos" / "cam01.avi")
    _err(lambda: import_pose2sim(t, tmp_path / "o"), "two videos for one camera: cam01.avi and cam01.mp4")
    t = fresh("f")
    (t / "calibration" / "Calib_scene.toml").unlink()
    _err(lambda: import_pose2sim(t, tmp_path / "o"), "calibration: no calibration file")
    t = fresh("g")
    (t / "calibration" / "Calib_scene.toml").rename(t / "elsewhere.toml")
    (t / "calibration").rmdir()
    _err(lambda: import_pose2sim(t, tmp_path / "o"), "no calibration folder")
    _err(lambda: import_pose2sim(tmp_path / "nope", tmp_path / "o"), "not a folder")
    (tmp_path / "empty" / "videos").mkdir(parents=True)
    _err(lambda: import_pose2sim(tmp_path / "empty", tmp_path / "o", calibration=t / "elsewhere.toml"),
         "no video files")
    t = fresh("h")
    _video(t / "videos" / "cam02.mp4", size=(W + 40, H))
    _err(lambda: import_pose2sim(t, tmp_path / "o"), "video is 104x48 but calibrated camera 'cam02' is 64x48")


# ----- anipose ---------------------------------------------------------------------------------------------
def _anipose_project(root: Path, rig, trials=("walk1", "walk2"), config="nesting = 1\nvideo_extension = 'avi'\n"
                     "[triangulation]\ncam_regex = '-cam([A-Z])$'\n", calib_at="session"):
    if config is not None:
        root.mkdir(parents=True, exist_ok=True)
        (root / "config.toml").write_text(config)
    session = root / "2024-01-10"
    _anipose_toml((session if calib_at == "session" else root) / "calibration" / "calibration.toml", rig)
    for trial in trials:
        for name, *_ in rig:
            _video(session / "videos-raw" / f"{trial}-cam{name}.avi")
    return session


def test_anipose_project_trials(tmp_path):
    rig = _rig(np.random.default_rng(SEED + 4), names=["A", "B", "C"])
    root = tmp_path / "proj"
    session = _anipose_project(root, rig)
    msg = _err(lambda: import_anipose(root, tmp_path / "o"), "2 trials here; choose one with --trial: "
                                                             "2024-01-10/walk1, 2024-01-10/walk2")
    assert msg.startswith(str(root))
    out = import_anipose(root, tmp_path / "seq", trial="walk2")
    seq = load_sequence(out, require_init=False, allow_outside=True)
    assert seq.camera_names == ["A", "B", "C"] and seq.n_frames == 2
    assert seq.meta["trial"] == "2024-01-10/walk2"
    assert json.loads((out / "sequence.json").read_text())["views"][0]["video"] == \
        "../proj/2024-01-10/videos-raw/walk2-camA.avi"
    _assert_projects_like_source(seq, rig)  # mm, 5 distortions
    assert _no_videos_copied(out)
    # the session folder itself, and a full SESSION/NAME trial; the config is found above the session
    assert load_sequence(import_anipose(session, tmp_path / "s2", trial="walk1"), require_init=False, allow_outside=True).n_frames == 2
    assert import_anipose(root, tmp_path / "s3", trial="2024-01-10/walk1").is_dir()
    _err(lambda: import_anipose(root, tmp_path / "o", trial="run"), "no trial named 'run'; trials: 2024-01-10/walk1")


def test_anipose_defaults_without_config_and_calibration_above_session(tmp_path):
    """No config.toml: the default cam_regex -cam([A-Z]), .avi and .mp4; calibration in the project folder; a
    calibrated camera without a video is left out with a warning, as anipose's subset_cameras_names does."""
    rig = _rig(np.random.default_rng(SEED + 5), n=4, names=["A", "B", "C", "D"])
    root = tmp_path / "proj"
    session = _anipose_project(root, rig[:3], trials=("t1",), config=None, calib_at="root")
    _anipose_toml(root / "calibration" / "calibration.toml", rig)
    (session / "videos-raw" / "t1-camC.avi").unlink()
    _video(session / "videos-raw" / "t1-camC.mp4")
    with pytest.warns(UserWarning, match="camera 'D' has no video"):
        out = import_anipose(session, tmp_path / "seq")
    seq = load_sequence(out, require_init=False, allow_outside=True)
    assert seq.camera_names == ["A", "B", "C"]
    _assert_projects_like_source(seq, rig[:3])


def test_anipose_errors(tmp_path):
    rig = _rig(np.random.default_rng(SEED + 6), names=["A", "B", "C"])
    root = tmp_path / "p1"
    session = _anipose_project(root, rig, trials=("t",))
    _video(session / "videos-raw" / "t-camE.avi")
    _err(lambda: import_anipose(root, tmp_path / "o"), "video t-camE.avi has no camera in .*cameras: A, B, C")
    root = tmp_path / "p2"
    session = _anipose_project(root, rig, trials=("t",))
    (session / "calibration" / "calibration.toml").unlink()
    _err(lambda: import_anipose(root, tmp_path / "o"), "no calibration/calibration.toml in the session")
    root = tmp_path / "p3"
    _anipose_project(root, rig, trials=("t",), config="[triangulation]\ncam_regex = '_view([0-9])'\n")
    _err(lambda: import_anipose(root, tmp_path / "o"), "field 'triangulation.cam_regex': no video .*'_view")
    (root / "config.toml").write_text("[triangulation]\ncam_regex = '-cam[A-Z]'\n")
    _err(lambda: import_anipose(root, tmp_path / "o"), "needs a group for the camera name")
    (root / "config.toml").write_text("[triangulation\n")
    _err(lambda: import_anipose(root, tmp_path / "o"), "config.toml: not valid TOML")
    (tmp_path / "bare").mkdir()
    _err(lambda: import_anipose(tmp_path / "bare", tmp_path / "o"), "no videos-raw/ folder")
    root = tmp_path / "p4"
    session = _anipose_project(root, rig, trials=("t",))
    _video(session / "videos-raw" / "t-camB.avi", frames=3)
    _err(lambda: import_anipose(root, tmp_path / "o"), "t-camB.avi: has 3 frames")


# ----- the CLI ---------------------------------------------------------------------------------------------
def test_cli_import_and_export_calibration(tmp_path, capsys):
    rig = _rig(np.random.default_rng(SEED + 7))
    trial = _pose2sim_trial(tmp_path / "S", rig)
    assert main(["import-pose2sim", str(trial), str(tmp_path / "seq")]) == 0
    assert "3 cameras (cam01, cam02, cam03), 2 frames at 30 fps" in capsys.readouterr().out
    # back to Pose2Sim's TOML (metres): the same projections as the source file's numbers
    assert main(["export-calibration", str(tmp_path / "seq"), "--allow-outside", "--format", "toml", "--units", "m",
                 "--out", str(tmp_path / "back.toml")]) == 0
    import tomllib
    doc = tomllib.loads((tmp_path / "back.toml").read_text())
    X = np.random.default_rng(1).uniform([-800, -800, 0], [800, 800, 1900], (100, 3)) / 1000.0
    for (name, K, d, rv, t), table in zip(rig, [v for k, v in doc.items() if k != "metadata"]):
        assert table["name"] == name
        a, _ = cv2.projectPoints(X, np.array(table["rotation"]), np.array(table["translation"]),
                                 np.array(table["matrix"]), np.array(table["distortions"]))
        b, _ = cv2.projectPoints(X, rv, t / 1000.0, K, d[:4])
        assert np.max(np.abs(a - b)) < 1e-6
    assert main(["export-calibration", str(tmp_path / "back.toml"), "--src-units", "m", "--format", "opencv",
                 "--out", str(tmp_path / "back.yml")]) == 0
    capsys.readouterr()
    # errors: one line, exit 2
    assert main(["import-anipose", str(trial), str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("clpfpso import-anipose: error:") and "no videos-raw/ folder" in err and "\n" not in err
    assert main(["import-pose2sim", str(trial), str(tmp_path / "o"), "--units", "furlong"]) == 2
    assert "unknown unit 'furlong'" in capsys.readouterr().err
    assert main(["export-calibration", str(tmp_path / "seq"), "--allow-outside", "--format", "opencv", "--out",
                 str(tmp_path / "x.txt")]) == 2
    assert "must end in .yml" in capsys.readouterr().err


# ----- the Pose2Sim package's own demo ---------------------------------------------------------------------
def _pose2sim_package_dir():
    spec = importlib.util.find_spec("Pose2Sim")  # finds the folder without importing its heavy dependencies
    if spec is None or not spec.submodule_search_locations:
        pytest.skip("the pose2sim package is not installed")
    return Path(list(spec.submodule_search_locations)[0])


@pytest.mark.parametrize("demo", ["Demo_SinglePerson", "Demo_Batch/Trial_2"])
def test_pose2sim_package_demo(tmp_path, demo):
    trial = _pose2sim_package_dir() / demo
    if not (trial / "videos").is_dir():
        pytest.skip(f"{demo} not in this pose2sim version")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Demo_SinglePerson's cam01/cam02 videos are 1080 wide, calibrated 1088
        seq = load_sequence(import_pose2sim(trial, tmp_path / "seq"), require_init=False, allow_outside=True)
    assert seq.camera_names == ["cam01", "cam02", "cam03", "cam04"] and seq.n_frames == 100 and seq.fps == 60
    assert all(c.height == 1920 and c.width in (1080, 1088) for c in seq.cameras)
    img = seq.frames(0)
    assert [im.shape[:2] for im in img] == [(c.height, c.width) for c in seq.cameras]
    # the subject stands near the calibrated origin: a point 1 m above it is inside every image
    uv = np.array([c.project(np.array([[0.0, 0.0, 1000.0]]))[0] for c in seq.cameras])
    assert np.all((uv > 0) & (uv < [[c.width, c.height] for c in seq.cameras]))
    seq.close()

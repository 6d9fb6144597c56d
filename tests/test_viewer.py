"""viewer.html (clpfpso.viewer): its data against the body model and the cameras, the result-folder loader and
``clpfpso export --format viewer``, and the page itself in a real headless browser (Debian's chromium, which
scripts/setup.sh installs when it can): it loads without console errors, draws, the slider changes the frame
(two screenshots differ), and a calibrated camera's view puts the body where Camera.project does.

Without a chromium the browser tests skip, except under CI (.ci/run sets CLPFPSO_REQUIRE_READERS=1), where
they fail."""
from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import time

import cv2
import numpy as np
import pytest

from clpfpso.body import DOF_NAMES, JOINT_NAMES, BodyModel
from clpfpso.camera import Camera, save_calibration
from clpfpso.cli import main
from clpfpso.errors import InputError
from clpfpso.output import ResultWriter
from clpfpso.viewer import frustum, viewer_data, viewer_from_result, write_viewer

FIRST = 7
BACKGROUND_BGR = np.array([242, 244, 244])  # the page's #f4f4f2
LETTERBOX_BGR = np.array([85, 85, 85])  # #555 around a camera's image
CURVE_PX = 111  # the page's error curve: 110 px and a 1 px border


def walk_states(body, n, x0=1500.0, y0=800.0):
    """A body walking along +x with swinging limbs (in-limit states), one NaN frame in the middle."""
    t = np.arange(n) / 25.0
    st = np.tile(body.neutral_state((x0, y0), 0.0), (n, 1))
    st[:, 0] += 800.0 * t
    st[:, 10] = 0.9 * np.sin(2 * math.pi * t)  # lshoulder
    st[:, 14] = -0.9 * np.sin(2 * math.pi * t)  # rshoulder
    st[:, 18] = 0.6 * np.sin(2 * math.pi * t)  # lhip
    st[:, 21] = 0.6 * (1 + np.sin(2 * math.pi * t))  # lknee
    st[n // 2] = np.nan
    return st


def rig(target=(1800.0, 800.0, 900.0)):
    cams = [Camera.look_at(f"c{k}", 320, 240, [target[0] + 4000 * math.cos(a), target[1] + 4000 * math.sin(a), 1800],
                           target, 300.0) for k, a in enumerate([0.3, 1.9, 3.5])]
    cams.append(Camera.tsai("tsai", 480, 640, 8.0, 0.0, 240.0, 320.0, 1.0, 0.01, 0.01,
                            Camera.look_at("x", 10, 10, [target[0] - 2500, target[1] - 2500, 1500], target, 1.0).R,
                            Camera.look_at("x", 10, 10, [target[0] - 2500, target[1] - 2500, 1500], target, 1.0).t))
    return cams


def page_data(html: str) -> dict:
    m = re.search(r'<script type="application/json" id="data">(.*?)</script>', html, re.S)
    assert m, "no data element in the page"
    return json.loads(m.group(1))


# ---- the data -------------------------------------------------------------------------------------------------
def test_frustum_corners_are_the_image_corners():
    """Oracle: Camera.project of the frustum's corners gives the image's corner pixel edges at that depth."""
    for cam in rig():
        c = frustum(cam, 700.0)
        np.testing.assert_allclose(cam.depth(c), 700.0, atol=1e-9)
        w, h = cam.width, cam.height
        np.testing.assert_allclose(cam.project(c), [[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]],
                                   atol=1e-6)


def test_data_holds_the_cones_cameras_and_errors(tmp_path):
    body = BodyModel({"hip_width": 190.0})
    n = 33
    st = walk_states(body, n)
    err = np.linspace(20, 80, n)
    err[3] = np.nan
    cams = rig()
    cams[0] = cams[0].renamed("</script><b>&")  # must not end the script element nor break the title
    p = write_viewer(tmp_path, body, cams, st, errors=err, fps=30, frames=np.arange(FIRST, FIRST + n),
                     flags={FIRST + 2: ["lost"], FIRST + 99: ["lost"]}, title="a </title> test")
    html = p.read_text()
    assert p.name == "viewer.html" and html.count("</script>") == 3 and "<title>a &lt;/title&gt; test" in html
    assert not re.search(r"<(script|link|img|iframe)[^>]+(src|href)=", html), "the page must load nothing"
    d = page_data(html)
    assert (d["first"], d["n"], d["fps"]) == (FIRST, n, 30.0)
    E = body.forward(np.nan_to_num(st))
    for i in range(n):
        if i == n // 2:
            assert d["endpoints"][i] is None
        else:
            np.testing.assert_allclose(np.reshape(d["endpoints"][i], (11, 2, 3)), E[i], atol=0.05 + 1e-9)
    np.testing.assert_allclose(d["radii"], body.radii, atol=0.05 + 1e-9)
    assert d["skirt_hem"] == 0.0  # no skirt panel to draw
    assert d["errors"][3] is None and abs(d["errors"][0] - 20.0) < 0.051 and len(d["errors"]) == n
    assert d["flags"] == {"2": ["lost"]}
    assert [c["name"] for c in d["cameras"]] == [c.name for c in cams]
    for c, cd in zip(cams, d["cameras"]):
        np.testing.assert_allclose(cd["center"], c.center, atol=0.05 + 1e-9)
        np.testing.assert_allclose(cd["R"], c.R, atol=1e-8)
        assert (cd["fx"], cd["cx"], cd["width"]) == (pytest.approx(c.fx, abs=1e-3), pytest.approx(c.cx, abs=1e-3), c.width)
        # the corners are those of frustum() at one depth in front of the camera
        depth = c.depth(np.asarray(cd["corners"]))
        assert np.ptp(depth) < 0.2 and 200 <= depth[0] <= 2000
    g = d["grid"]  # the ground grid covers the cameras and the path
    xy = np.array([c.center[:2] for c in cams])
    assert np.all(xy >= np.array(g["min"])) and np.all(xy <= np.array(g["max"]))
    # no ground truth: no curve
    d2 = page_data(write_viewer(tmp_path, body, [], st, errors=np.full(n, np.nan)).read_text())
    assert "errors" not in d2 and d2["cameras"] == []


def test_1000_frames_stay_small(tmp_path):
    body = BodyModel()
    rng = np.random.default_rng(5)
    st = walk_states(body, 1000) + rng.normal(0, 1e-3, (1000, 26))
    size = write_viewer(tmp_path, body, rig(), st, errors=rng.uniform(10, 90, 1000)).stat().st_size
    assert size < 1_000_000, size


def test_bad_input_is_one_line(tmp_path):
    body = BodyModel()
    st = walk_states(body, 4)
    with pytest.raises(InputError, match="contiguous"):
        write_viewer(tmp_path, body, [], st, frames=[0, 1, 3, 4])
    with pytest.raises(InputError, match="3 errors for 4 states"):
        write_viewer(tmp_path, body, [], st, errors=[1, 2, 3])
    (tmp_path / "viewer.html").mkdir()
    with pytest.raises(InputError, match="is a folder"):
        write_viewer(tmp_path, body, [], st)


# ---- from a result folder ---------------------------------------------------------------------------------------
def write_result(root, body, states, cams, used):
    """A sequence folder (sequence.json + calibration.json of ``cams``) and a result folder tracked from it as
    ResultWriter writes it, ``used`` cameras in settings, errors and a 'lost' flag per frame."""
    seq = root / "seq"
    seq.mkdir()
    save_calibration(cams, seq / "calib.json")
    (seq / "sequence.json").write_text(json.dumps({"calibration": "calib.json", "views": []}))
    res = root / "res"
    w = ResultWriter(res, JOINT_NAMES, DOF_NAMES, used, (8, 8), 25.0,
                     {"fps": 25.0, "sequence": str(seq), "cameras": used}, overlays=False, body=body)
    for k, s in enumerate(states):
        if np.all(np.isfinite(s)):
            w.add(FIRST + k, s, body.joints(s)[0], 0.9 if k == 4 else 0.2, 0.01, error=10.0 + k,
                  info={"lost": k == 4})
    w.close()
    return res


def test_export_format_viewer_from_a_result_folder(tmp_path, capsys):
    body = BodyModel({"torso_length": 520.0})
    st = walk_states(body, 9)
    cams = rig()
    res = write_result(tmp_path, body, st, cams, ["c2", "c0"])
    assert main(["export", str(res), "--format", "viewer"]) == 0
    assert "viewer.html: 9 frames, 2 cameras" in capsys.readouterr().out
    d = page_data((res / "viewer.html").read_text())
    assert [c["name"] for c in d["cameras"]] == ["c2", "c0"]
    assert d["first"] == FIRST and d["n"] == 9 and d["endpoints"][3] is not None and d["endpoints"][4] is None
    np.testing.assert_allclose(np.reshape(d["endpoints"][0], (11, 2, 3)), body.forward(st[0])[0], atol=0.05 + 1e-9)
    assert d["errors"][:4] == [10, 11, 12, 13] and d["errors"][4] is None  # index 4 is untracked (9 // 2)
    # without the sequence: no cameras, said on stderr; into another folder
    (tmp_path / "seq" / "sequence.json").unlink()
    out = viewer_from_result(res, out=tmp_path / "elsewhere")
    assert out == tmp_path / "elsewhere" / "viewer.html"
    assert page_data(out.read_text())["cameras"] == [] and "viewer shows no cameras" in capsys.readouterr().err


def test_flags_and_missing_states(tmp_path):
    body = BodyModel()
    st = walk_states(body, 6)
    st[3] = body.neutral_state((0, 0))  # no NaN frame here: frame FIRST+4 is 'lost'
    res = write_result(tmp_path, body, st, rig(), ["c1"])
    d = page_data(viewer_from_result(res).read_text())
    assert d["flags"]["4"][0] == "lost" and d["errors"] == [10, 11, 12, 13, 14, 15]
    (res / "states.csv").unlink()
    with pytest.raises(InputError, match="states.csv"):
        viewer_from_result(res)


# ---- in a real browser ------------------------------------------------------------------------------------------
def chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if exe is None:
        if os.environ.get("CLPFPSO_REQUIRE_READERS") == "1":
            pytest.fail("no chromium: scripts/setup.sh installs Debian's chromium (needs root or sudo)")
        pytest.skip("no chromium (scripts/setup.sh installs Debian's chromium when run as root or with sudo)")
    return exe


class Shot:
    """One page load in headless chromium: the DOM after load, a screenshot (BGR) and the console lines."""

    def __init__(self, exe, page, fragment, tmp, size=(800, 600), curve=True):
        png = tmp / f"shot_{abs(hash(fragment))}.png"
        cmd = [exe, "--headless=new", "--disable-gpu", "--no-first-run", "--no-default-browser-check",
               "--hide-scrollbars", f"--user-data-dir={tmp / 'profile'}", f"--window-size={size[0]},{size[1]}",
               "--enable-logging=stderr", "--v=0", "--dump-dom", f"--screenshot={png}", page.as_uri() + "#" + fragment]
        if hasattr(os, "geteuid") and os.geteuid() == 0:
            cmd.insert(1, "--no-sandbox")  # chromium refuses to run as root with its sandbox
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
        self.seconds = time.perf_counter() - t0
        self.image = cv2.imread(str(png)) if png.is_file() else None
        if p.returncode != 0 or self.image is None:
            msg = f"chromium could not load the page (exit {p.returncode}): {p.stderr[-300:]}"
            if os.environ.get("CLPFPSO_REQUIRE_READERS") == "1":
                pytest.fail(msg)
            pytest.skip(msg)
        self.dom = p.stdout
        self.console = [ln for ln in p.stderr.splitlines() if ":CONSOLE" in ln]
        m = re.search(r"<body([^>]*)>", self.dom)
        self.attrs = dict(re.findall(r'data-([a-z]+)="([^"]*)"', m.group(1))) if m else {}
        e = re.search(r'<pre id="errors"[^>]*>(.*?)</pre>', self.dom, re.S)
        self.errors = e.group(1) if e else "(no #errors element)"
        self.title = re.search(r"<title>(.*?)</title>", self.dom, re.S).group(1)
        # the 3D canvas at screenshot time: chromium dumps the DOM before it sizes the window for the
        # screenshot, so data-scene gives only its top (the bar's height); the curve below is CURVE_PX tall
        x, y, _, _ = (int(v) for v in self.attrs.get("scene", "0,0,0,0").split(","))
        h, w = self.image.shape[:2]
        self.scene_rect = (x, y, w - x, h - y - (CURVE_PX if curve else 0))
        x, y, w, h = self.scene_rect
        self.scene = self.image[y:y + h, x:x + w]


@pytest.fixture(scope="module")
def browser_page(tmp_path_factory):
    exe = chromium()
    tmp = tmp_path_factory.mktemp("viewer")
    body = BodyModel()
    n = 40
    st = walk_states(body, n)
    err = 30 + 20 * np.sin(np.arange(n) / 5.0)
    page = write_viewer(tmp, body, rig(), st, errors=err, fps=25, frames=np.arange(FIRST, FIRST + n),
                        flags={FIRST + 5: ["lost"]}, title="walk")
    return exe, page, tmp, body, st


def check_loaded(shot, frame):
    assert shot.errors == "" and "ERROR" not in shot.title, (shot.errors, shot.title)
    assert not [c for c in shot.console if "Uncaught" in c or "rror" in c], shot.console
    assert shot.attrs.get("ready") == "1" and shot.attrs.get("frame") == str(frame), shot.attrs


def test_page_loads_draws_and_the_slider_changes_the_frame(browser_page):
    exe, page, tmp, body, st = browser_page
    a = Shot(exe, page, f"frame={FIRST + 2}", tmp)
    b = Shot(exe, page, f"frame={FIRST + 12}", tmp)
    for shot, f in ((a, FIRST + 2), (b, FIRST + 12)):
        check_loaded(shot, f)
        assert int(shot.attrs["faces"]) > 11 * 5
        # it draws: much of the 3D view differs from the background, and both limb colours are there
        px = shot.scene.reshape(-1, 3).astype(int)
        assert np.mean(np.abs(px - BACKGROUND_BGR).max(axis=1) > 20) > 0.02
        assert np.sum(px[:, 0] > px[:, 2] + 60) > 200 and np.sum(px[:, 2] > px[:, 0] + 60) > 200  # blue, red
    # the slider moved the body (the frame was set through the slider's input event)
    diff = np.abs(a.scene.astype(int) - b.scene.astype(int)).max(axis=2) > 30
    assert diff.sum() > 500, diff.sum()
    print(f"chromium page loads: {a.seconds:.2f} s, {b.seconds:.2f} s")


@pytest.mark.parametrize("flare", [0.0, 300.0])
def test_a_skirt_panel_is_drawn_between_the_legs(browser_page, flare):
    """A body with a skirt panel draws one face more than the same body without it (the panel's side that
    faces the viewer; the other is culled like a back face), in the panel's colour; a skirt cone (flare > 0)
    draws its front sides and one end, in the same colour."""
    exe, page, tmp, body, st = browser_page
    skirt = body.with_skirt(1.5, flare)
    (tmp / f"skirt{flare:g}").mkdir(exist_ok=True)
    sp = write_viewer(tmp / f"skirt{flare:g}", skirt, rig(), st, fps=25, frames=np.arange(FIRST, FIRST + len(st)))
    assert page_data(sp.read_text())["skirt_hem"] == 1.5 and page_data(sp.read_text())["skirt_flare"] == flare
    plain = Shot(exe, page, f"frame={FIRST + 8}", tmp, curve=True)
    with_panel = Shot(exe, sp, f"frame={FIRST + 8}", tmp / f"skirt{flare:g}", curve=False)
    check_loaded(with_panel, FIRST + 8)
    extra = int(with_panel.attrs["faces"]) - int(plain.attrs["faces"])
    assert extra == 1 if not flare else 4 <= extra <= 12, extra

    def panel_coloured(shot):  # the panel's colour, RGB (120, 90, 150) times a shade: R - G = R / 4, B well over G
        px = shot.scene.reshape(-1, 3).astype(int)
        return int(np.sum((np.abs(px[:, 2] - px[:, 1] - px[:, 2] / 4) < 12) & (px[:, 0] > px[:, 1] + 25)))
    assert panel_coloured(with_panel) > panel_coloured(plain) + 50, (panel_coloured(with_panel), panel_coloured(plain))


def test_camera_view_matches_camera_project(browser_page):
    """A calibrated camera's view: the body is drawn where Camera.project puts its cones (the oracle: the
    convex hull of each cone's projected end circles), letterboxed into the 3D canvas."""
    exe, page, tmp, body, st = browser_page
    i = 14  # (index 20 is the untracked frame)
    shot = Shot(exe, page, f"view=c1&cams=0&frame={FIRST + i}", tmp)
    check_loaded(shot, FIRST + i)
    assert shot.attrs["view"] == "c1"
    cam = rig()[1]
    x0, y0, W, H = shot.scene_rect
    s = min(W / cam.width, H / cam.height)
    ox, oy = (W - s * cam.width) / 2, (H - s * cam.height) / 2
    # the letterbox is where it should be: the camera's image box starts at ox
    row = shot.image[y0 + H // 2].astype(int)
    assert np.all(row[:int(ox) - 1] == LETTERBOX_BGR) and np.all(row[int(ox) + 2:int(ox) + 9] != LETTERBOX_BGR)
    mask = np.zeros(shot.image.shape[:2], np.uint8)
    E = body.forward(st[i])[0]
    ang = np.linspace(0, 2 * math.pi, 48, endpoint=False)
    for (A, B), (r1, r2) in zip(E, body.radii):
        u = (B - A) / np.linalg.norm(B - A)
        e1 = np.cross(u, [0, 0, 1.0] if abs(u[2]) < 0.9 else [1.0, 0, 0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(u, e1)
        ring = np.concatenate([A + r1 * (np.outer(np.cos(ang), e1) + np.outer(np.sin(ang), e2)),
                               B + r2 * (np.outer(np.cos(ang), e1) + np.outer(np.sin(ang), e2))])
        uv = cam.project(ring)
        xy = np.stack([x0 + ox + (uv[:, 0] + 0.5) * s, y0 + oy + (uv[:, 1] + 0.5) * s], 1)
        cv2.fillConvexPoly(mask, cv2.convexHull(np.round(xy * 4).astype(np.int32)), 1, cv2.LINE_8, 2)
    inner = cv2.erode(mask, np.ones((5, 5), np.uint8)) > 0
    outer = cv2.dilate(mask, np.ones((7, 7), np.uint8)) > 0
    assert inner.sum() > 500
    img = shot.image.astype(int)
    drawn = np.abs(img - BACKGROUND_BGR).max(axis=2) > 30
    assert drawn[inner].mean() > 0.97, drawn[inner].mean()
    # and the limbs' colours (blue, red) near the body are inside the oracle's outline
    limb = (np.abs(img[..., 0] - img[..., 2]) > 60)
    ys, xs = np.nonzero(mask)
    box = np.zeros_like(limb)
    box[max(ys.min() - 20, 0):ys.max() + 20, max(xs.min() - 20, 0):xs.max() + 20] = True
    assert limb[box].sum() > 300 and (limb & box & ~outer).sum() <= 0.02 * limb[box].sum()

"""PARSEC ``bodytrack`` sequences -> clpfpso sequence folders, and bodytrack's body model.

Input layout (PARSEC 3.0 bodytrack input, e.g. ``sequenceB_2``)::

    CAM1..CAMn/imageNNNN.bmp     camera frames (8-bit grey, 640x480), NNNN from 0000
    FG1..FGn/imageNNNN.bmp       foreground masks {0, 255} from the authors' background subtraction
    CALIB/Camera1..n.cal         Bouguet calibration (25 numbers; world -> camera, mm, world z up)
    BodyShapeParameters.txt      10 x 4 cone parameters (bottom radius, top radius, x scale, y scale), then
                                 18 lengths (mm)
    InitialPose.txt              31 pose values: ZXY Euler angles (rad), values 3..5 the pelvis translation (mm)

:func:`import_parsec` writes ``sequence.json`` with views ``c1..cn`` as PNG frame patterns (``cN/%06d.png``,
frame i = imageNNNN with NNNN = i), masks from ``FGn`` (``mN/%06d.png``, {0, 255}), ``calibration.json``
(cameras ``c1..cn`` from the ``.cal`` files via :func:`clpfpso.calib_import.import_bouguet`), and the initial
pose ``init.csv`` at frame 0: bodytrack's own forward kinematics (:func:`bodytrack_joints`, a line-by-line
port of ``BodyGeometry::ComputeGeometry``) applied to ``InitialPose.txt`` and read off at the points that are
our 15 joints (cone ends and attachment points, see :func:`bodytrack_joints`).  No ``body.json`` is written:
the tracker sizes its body from these joints (bodytrack's cones differ from ours: its torso is one cone from
the pelvis to the neck with the hips offset sideways, and it has clavicles).  ``fps`` is not known for these
recordings and is left at the format default; ``meta`` records the source.
"""
from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np

from clpfpso.errors import InputError, read_text
from clpfpso.sequence import JOINT_NAMES, write_joints_csv

__all__ = ["read_body_shape", "read_pose", "bodytrack_joints", "bodytrack_cylinders", "import_parsec",
           "N_ANGLES"]

N_ANGLES = 31
N_PARTS, N_LENGTHS = 10, 18

# bodytrack's preset rotations (BodyGeometry.h), 3x3 row-major
_XROT90 = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)
_XROT180 = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]], float)
_XROT270 = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)
_YROT90 = np.array([[0, 0, -1], [0, 1, 0], [1, 0, 0]], float)
_YROT180 = np.array([[-1, 0, 0], [0, 1, 0], [0, 0, -1]], float)
_ZROT180 = np.array([[-1, 0, 0], [0, -1, 0], [0, 0, 1]], float)


def _numbers(path: Path, n: int, what: str) -> np.ndarray:
    text = read_text(path, what)
    vals = []
    for k, tok in enumerate(text.split()):
        try:
            vals.append(float(tok))
        except ValueError:
            raise InputError(f"value {k + 1} is not a number: {tok[:30]!r}", path) from None
        if len(vals) == n:
            break
    if len(vals) < n:
        raise InputError(f"{what} needs {n} numbers, got {len(vals)}", path)
    v = np.array(vals)
    if not np.all(np.isfinite(v)):
        raise InputError(f"value {int(np.argmax(~np.isfinite(v))) + 1} is not finite", path)
    return v


def read_body_shape(path) -> tuple[np.ndarray, np.ndarray]:
    """``(limbs (10, 4), lengths (18,))`` of a BodyShapeParameters.txt (bodytrack's reading order)."""
    v = _numbers(Path(path), N_PARTS * 4 + N_LENGTHS, "body shape file")
    return v[:N_PARTS * 4].reshape(N_PARTS, 4), v[N_PARTS * 4:]


def read_pose(path) -> np.ndarray:
    """The 31 values of a pose file (InitialPose.txt; also one line of bodytrack's poses.txt)."""
    return _numbers(Path(path), N_ANGLES, "pose file")


def _euler(theta: float, phi: float, tau: float) -> np.ndarray:
    """bodytrack's ``DMatrix(theta, phi, tau, ZXY)`` = Rz(tau) Rx(theta) Ry(phi)."""
    c, s = np.cos, np.sin
    Rx = np.array([[1, 0, 0], [0, c(theta), -s(theta)], [0, s(theta), c(theta)]])
    Ry = np.array([[c(phi), 0, s(phi)], [0, 1, 0], [-s(phi), 0, c(phi)]])
    Rz = np.array([[c(tau), -s(tau), 0], [s(tau), c(tau), 0], [0, 0, 1]])
    return Rz @ Rx @ Ry


class _T:
    """A displacement matrix (rotation R, translation t), composed like bodytrack's DMatrix."""

    def __init__(self, R, t=(0.0, 0.0, 0.0)):
        self.R, self.t = np.asarray(R, float), np.asarray(t, float)

    def __matmul__(self, o: "_T") -> "_T":
        return _T(self.R @ o.R, self.R @ o.t + self.t)

    def inv(self) -> "_T":
        return _T(self.R.T, -self.R.T @ self.t)

    def pretranslate(self, x, y, z) -> "_T":
        return _T(self.R, self.t + self.R @ np.array([x, y, z], float))

    def point(self, x, y, z) -> np.ndarray:
        return self.R @ np.array([x, y, z], float) + self.t


def _rot(R) -> _T:
    return _T(R)


def bodytrack_cylinders(pose, lengths) -> dict:
    """The frames (:class:`_T`) and lengths of bodytrack's cones and attachment points for one pose: a port of
    ``BodyGeometry::ComputeGeometry`` (PARSEC 3.0, Apache-2.0) without the radius scaling."""
    a = np.asarray(pose, float).reshape(N_ANGLES)
    L = np.asarray(lengths, float).reshape(N_LENGTHS)
    E = lambda th, ph, ta: _T(_euler(th, ph, ta))  # noqa: E731
    pelvis = _T(_euler(a[0], a[1], a[2]), a[3:6])
    out = {"pelvis": pelvis}
    lpelvis = (pelvis @ _rot(_YROT180)).pretranslate(0, L[1], 0)
    lthigh = lpelvis @ E(a[6], a[7], a[8]).inv()
    lthigh_end = lthigh.pretranslate(0, 0, L[2])
    ltibia = lthigh_end @ E(0, a[9], 0).inv()
    rpelvis = (pelvis @ _rot(_YROT180)).pretranslate(0, -L[5], 0)
    rthigh = rpelvis @ E(a[10], a[11], a[12]).inv()
    rthigh_end = rthigh.pretranslate(0, 0, L[6])
    rtibia = rthigh_end @ E(0, a[13], 0).inv()
    thorax = (pelvis @ _rot(_XROT180) @ E(0, a[26], a[27]).inv()).pretranslate(0, 0, -L[0])
    r = _rot(_XROT90 @ _ZROT180 @ _YROT90)
    lclav = (thorax @ _rot(_XROT90) @ E(a[14], a[15], 0.0).inv()).pretranslate(0, 0, -L[9])
    lshoulder = lclav @ r @ E(a[16], a[17], a[18]).inv()
    lelbow = lshoulder.pretranslate(0, 0, -L[10]) @ E(0.0, a[19], 0.0).inv()
    rclav = (thorax @ _rot(_XROT270) @ E(a[20], a[21], 0.0).inv()).pretranslate(0, 0, -L[13])
    rshoulder = rclav @ r @ E(a[22], a[23], a[24]).inv()
    relbow = rshoulder.pretranslate(0, 0, -L[14]) @ E(0.0, a[25], 0.0).inv()
    head = thorax @ _rot(_XROT180) @ E(a[28], a[29], a[30]).inv()
    out.update(lthigh=lthigh, ltibia=ltibia, rthigh=rthigh, rtibia=rtibia, thorax=thorax, lshoulder=lshoulder,
               lelbow=lelbow, rshoulder=rshoulder, relbow=relbow, head=head)
    out["_lengths"] = L
    return out


def bodytrack_joints(pose, lengths) -> np.ndarray:
    """Our 15 joints ``(15, 3)`` (mm, world) of a bodytrack pose: pelvis = midpoint of the two hip points
    (bodytrack's pelvis origin offset sideways by lengths 1 and 5); thorax = bodytrack's thorax frame origin
    (top of the torso cone, where head and clavicles attach); head = the far end of the head cone; shoulders =
    the clavicle ends; elbows, wrists, knees, ankles = the ends of the upper/lower arm and leg cones; hips = the
    thigh cone bases.  Left/right are bodytrack's own labels."""
    c = bodytrack_cylinders(pose, lengths)
    L = c["_lengths"]
    j = {
        "lhip": c["lthigh"].point(0, 0, 0), "lknee": c["ltibia"].point(0, 0, 0), "lankle": c["ltibia"].point(0, 0, L[3]),
        "rhip": c["rthigh"].point(0, 0, 0), "rknee": c["rtibia"].point(0, 0, 0), "rankle": c["rtibia"].point(0, 0, L[7]),
        "thorax": c["thorax"].point(0, 0, 0), "head": c["head"].point(0, 0, L[17]),
        "lshoulder": c["lshoulder"].point(0, 0, 0), "lelbow": c["lelbow"].point(0, 0, 0),
        "lwrist": c["lelbow"].point(0, 0, -L[11]),
        "rshoulder": c["rshoulder"].point(0, 0, 0), "relbow": c["relbow"].point(0, 0, 0),
        "rwrist": c["relbow"].point(0, 0, -L[15]),
    }
    j["pelvis"] = 0.5 * (j["lhip"] + j["rhip"])
    return np.stack([j[n] for n in JOINT_NAMES])


def _numbered(folder: Path) -> dict[int, Path]:
    out = {}
    if folder.is_dir():
        for p in folder.iterdir():
            m = re.fullmatch(r"image(\d+)\.bmp", p.name, flags=re.IGNORECASE)
            if m:
                out[int(m.group(1))] = p
    return out


def import_parsec(src, out, frames: int | None = None) -> Path:
    """Convert the PARSEC bodytrack sequence folder ``src`` into a clpfpso sequence folder ``out``
    (module docstring); ``frames`` limits the number of frames.  Returns ``out``."""
    import cv2

    from clpfpso.calib_import import import_bouguet
    from clpfpso.camera import save_calibration

    src, out = Path(src), Path(out)
    if not src.is_dir():
        raise InputError("PARSEC sequence folder not found", src)
    cams_dirs = sorted((p for p in src.iterdir() if re.fullmatch(r"CAM\d+", p.name)), key=lambda p: int(p.name[3:]))
    if not cams_dirs:
        raise InputError("no CAM1..CAMn folders (is this a PARSEC bodytrack sequence?)", src)
    ids = [int(p.name[3:]) for p in cams_dirs]
    if ids != list(range(1, len(ids) + 1)):
        raise InputError(f"camera folders must be CAM1..CAMn without gaps, got {[p.name for p in cams_dirs]}", src)
    n = None
    per_cam = []
    for k in ids:
        imgs, fgs = _numbered(src / f"CAM{k}"), _numbered(src / f"FG{k}")
        if not imgs:
            raise InputError("no imageNNNN.bmp files", src / f"CAM{k}")
        count = 0
        while count in imgs:
            count += 1
        if count == 0:
            raise InputError("the first frame image0000.bmp is missing", src / f"CAM{k}")
        n = count if n is None else min(n, count)
        per_cam.append((imgs, fgs))
    if frames is not None:
        if int(frames) < 1:
            raise InputError(f"must be >= 1, got {frames}", field="frames")
        n = min(n, int(frames))
    for k, (imgs, fgs) in zip(ids, per_cam):
        miss = [i for i in range(n) if i not in fgs]
        if miss:
            raise InputError(f"foreground mask image{miss[0]:04d}.bmp is missing", src / f"FG{k}")
    first = cv2.imread(str(per_cam[0][0][0]), cv2.IMREAD_GRAYSCALE)
    if first is None:
        raise InputError("cannot read image", per_cam[0][0][0])
    height, width = first.shape
    cal = [src / "CALIB" / f"Camera{k}.cal" for k in ids]
    cams = import_bouguet(cal, width=width, height=height, names=[f"c{k}" for k in ids])
    _limbs, lengths = read_body_shape(src / "BodyShapeParameters.txt")
    pose = read_pose(src / "InitialPose.txt")
    joints = bodytrack_joints(pose, lengths)

    out.mkdir(parents=True, exist_ok=True)
    for k, (imgs, fgs) in zip(ids, per_cam):
        for sub, files, kind in ((f"c{k}", imgs, "image"), (f"m{k}", fgs, "mask")):
            d = out / sub
            if d.exists():
                shutil.rmtree(d)
            d.mkdir()
            for i in range(n):
                img = cv2.imread(str(files[i]), cv2.IMREAD_GRAYSCALE)
                if img is None:
                    raise InputError(f"cannot read {kind}", files[i])
                if img.shape != (height, width):
                    raise InputError(f"{kind} is {img.shape[1]}x{img.shape[0]}, expected {width}x{height}", files[i])
                if kind == "mask":
                    img = np.where(img > 127, 255, 0).astype(np.uint8)
                cv2.imwrite(str(d / f"{i:06d}.png"), img)
    save_calibration(cams, out / "calibration.json")
    write_joints_csv(out / "init.csv", [0], joints[None])
    seq = {"calibration": "calibration.json",
           "views": [{"camera": f"c{k}", "frames": f"c{k}/%06d.png"} for k in ids],
           "masks": [{"camera": f"c{k}", "frames": f"m{k}/%06d.png"} for k in ids],
           "init": {"frame": 0, "joints": "init.csv"},
           "meta": {"source": "PARSEC 3.0 bodytrack input (Apache-2.0)", "imported_from": str(src),
                    "frames": n, "init": "InitialPose.txt through bodytrack's forward kinematics "
                                         "(clpfpso.parsec.bodytrack_joints)",
                    "fps": "unknown for this recording; the format default is used"}}
    (out / "sequence.json").write_text(json.dumps(seq, indent=2) + "\n", encoding="utf-8")
    return out

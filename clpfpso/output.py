"""Results on disk: poses.csv, states.csv, report.json, per-camera overlays, error.png.

Everything is written as frames complete (CSV rows flushed per frame, report.json replaced atomically per
frame, overlay videos appended), so an interrupted run keeps what it had done.

Files in the output folder:
  poses.csv    ``frame,joint,x,y,z`` (mm, world, z up; the sequence format's joint names)
  states.csv   ``frame`` + the 26 named DOF of the estimate
  body.json    the tracked body model (:meth:`clpfpso.body.BodyModel.save`), which ``clpfpso export`` needs for
               BVH offsets
  report.json  settings, device, per-frame fitness and time, and with ground truth the mean/std of the
               15-joint error in mm, per frame and overall; per frame ``flags`` (absent when none), kinds:
               "lost" (the tracker's lost-track test), "no overlap" (fitness 1: the model overlaps no
               silhouette in any camera) and those of clpfpso.observe.frame_quality ("no silhouette",
               "huge silhouette", "silhouette at border", "blank image"; their cameras in ``flag_cameras``),
               and ``flags_summary``: {kind: {"frames": count, "ranges": "3-5, 9", "cameras": [...]}}
  overlay_<camera>.mp4 (or overlay_<camera>/NNNNNN.png when no video codec works): the model outline drawn
               on the working-resolution frames
  error.png    error per frame (with ground truth)
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np

JOINT_ERROR_DEFINITION = ("mean over the 15 joints of the Euclidean distance (mm) between the estimated and "
                          "ground-truth joint; 'std' is the standard deviation of that per-frame error over frames")


def joint_error(est_joints: np.ndarray, gt_joints: np.ndarray) -> float:
    """Mean 15-joint Euclidean error in mm; NaN where ground truth has no finite joint."""
    d = np.linalg.norm(np.asarray(est_joints, float) - np.asarray(gt_joints, float), axis=-1)
    d = d[np.isfinite(d)]
    return float(d.mean()) if d.size else float("nan")


def error_summary(errors) -> dict:
    e = np.asarray([x for x in errors if x is not None and np.isfinite(x)], float)
    if e.size == 0:
        return {"frames": 0, "mean_mm": None, "std_mm": None, "median_mm": None, "max_mm": None}
    return {"frames": int(e.size), "mean_mm": float(e.mean()), "std_mm": float(e.std()),
            "median_mm": float(np.median(e)), "max_mm": float(e.max())}


def _atomic_json(path: Path, obj) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, allow_nan=False, default=_jsonable))
    os.replace(tmp, path)


def _jsonable(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


class OverlayWriter:
    """Per camera, the model outline drawn on the frame; an mp4 when a codec works, else PNG frames."""

    def __init__(self, out_dir: Path, names, size, fps: float, enabled: bool = True):
        self.out_dir, self.names, self.size, self.fps = out_dir, list(names), tuple(size), float(fps)
        self.enabled = enabled
        self.writers: dict = {}
        self.png = False

    def add(self, frame: int, images, masks) -> None:
        if not self.enabled:
            return
        for name, img, mask in zip(self.names, images, masks):
            canvas = img if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
            canvas = np.ascontiguousarray(canvas.copy())
            contours, _ = cv2.findContours((mask > 0).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(canvas, contours, -1, (0, 255, 0), 1, cv2.LINE_AA)
            cv2.putText(canvas, f"{name} #{frame}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 255, 255), 1,
                        cv2.LINE_AA)
            self._write(name, frame, canvas)

    def _write(self, name: str, frame: int, canvas) -> None:
        if not self.png and name not in self.writers:
            w = cv2.VideoWriter(str(self.out_dir / f"overlay_{name}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"),
                                self.fps, self.size)
            if w.isOpened():
                self.writers[name] = w
            else:
                self.png = True
        if self.png:
            d = self.out_dir / f"overlay_{name}"
            d.mkdir(exist_ok=True)
            cv2.imwrite(str(d / f"{frame:06d}.png"), canvas)
        else:
            self.writers[name].write(canvas)

    def close(self) -> None:
        for w in self.writers.values():
            w.release()
        self.writers.clear()


def plot_errors(path: Path, frames, errors, title: str = "") -> None:
    """error.png: joint error (mm) per frame, drawn with OpenCV (no plotting library needed)."""
    fr = np.asarray(frames, float)
    er = np.asarray(errors, float)
    ok = np.isfinite(er)
    W, H, L, R, T, B = 800, 360, 60, 20, 30, 40
    img = np.full((H, W, 3), 255, np.uint8)
    cv2.rectangle(img, (L, T), (W - R, H - B), (0, 0, 0), 1)
    if ok.any():
        ymax = max(10.0, float(np.nanmax(er[ok])) * 1.1)
        x0, x1 = float(fr.min()), float(max(fr.max(), fr.min() + 1))
        px = L + (fr - x0) / (x1 - x0) * (W - L - R)
        py = (H - B) - er / ymax * (H - B - T)
        pts = np.stack([px[ok], py[ok]], 1).astype(np.int32)
        cv2.polylines(img, [pts], False, (200, 60, 0), 2, cv2.LINE_AA)
        for q in range(5):
            v = ymax * q / 4
            y = int((H - B) - v / ymax * (H - B - T))
            cv2.line(img, (L - 4, y), (L, y), (0, 0, 0), 1)
            cv2.putText(img, f"{v:.0f}", (5, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        for q in range(5):
            v = x0 + (x1 - x0) * q / 4
            x = int(L + (v - x0) / (x1 - x0) * (W - L - R))
            cv2.putText(img, f"{v:.0f}", (x - 10, H - B + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                        cv2.LINE_AA)
        m = float(np.nanmean(er[ok]))
        ym = int((H - B) - m / ymax * (H - B - T))
        cv2.line(img, (L, ym), (W - R, ym), (0, 0, 200), 1, cv2.LINE_AA)
        cv2.putText(img, f"mean {m:.1f} mm", (W - R - 130, ym - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 200), 1,
                    cv2.LINE_AA)
    cv2.putText(img, title or "15-joint error [mm] per frame", (L, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1,
                cv2.LINE_AA)
    cv2.putText(img, "frame", (W // 2 - 20, H - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)


def frame_flags(fitness: float, info: dict | None, observation, camera_names) -> tuple[list, dict]:
    """(flags, {flag: [camera names]}) of one frame: see the module docstring for the kinds."""
    flags, cams = [], {}
    if info and info.get("lost"):
        flags.append("lost")
    if fitness is not None and fitness >= 1.0 - 1e-6:
        flags.append("no overlap")
    if observation is not None:
        from .observe import frame_quality
        for kind, idx in frame_quality(observation).items():
            flags.append(kind)
            cams[kind] = [camera_names[i] if i < len(camera_names) else str(i) for i in idx]
    return flags, cams


class FlagSummary:
    """Per flag kind: frame count, runs of consecutive frames and the cameras involved (O(1) per frame)."""

    MAX_RANGES = 8

    def __init__(self):
        self.kinds: dict = {}

    def add(self, frame: int, flags, cams: dict) -> None:
        for kind in flags:
            k = self.kinds.setdefault(kind, {"frames": 0, "runs": [], "cameras": []})
            k["frames"] += 1
            if k["runs"] and k["runs"][-1][1] == frame - 1:
                k["runs"][-1][1] = frame
            else:
                k["runs"].append([frame, frame])
            for c in cams.get(kind, []):
                if c not in k["cameras"]:
                    k["cameras"].append(c)

    def summary(self) -> dict:
        out = {}
        for kind, k in self.kinds.items():
            runs = [f"{a}" if a == b else f"{a}-{b}" for a, b in k["runs"][:self.MAX_RANGES]]
            if len(k["runs"]) > self.MAX_RANGES:
                runs.append(f"... {len(k['runs']) - self.MAX_RANGES} more")
            out[kind] = {"frames": k["frames"], "ranges": ", ".join(runs)}
            if k["cameras"]:
                out[kind]["cameras"] = list(k["cameras"])
        return out


class ResultWriter:
    """Writes one tracking run's results as frames complete."""

    def __init__(self, out_dir, joint_names, dof_names, camera_names, size, fps: float, settings: dict,
                 overlays: bool = True, body=None):
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        if body is not None:
            body.save(self.out / "body.json")
        self.joint_names, self.dof_names = list(joint_names), list(dof_names)
        self.report = {"settings": settings, "frames": [], "error_definition": JOINT_ERROR_DEFINITION,
                       "complete": False}
        self._poses = open(self.out / "poses.csv", "w", newline="")
        self._poses.write("frame,joint,x,y,z\n")
        self._states = open(self.out / "states.csv", "w", newline="")
        self._states.write("frame," + ",".join(self.dof_names) + "\n")
        self.overlay = OverlayWriter(self.out, camera_names, size, fps, overlays)
        self.camera_names = list(camera_names)
        self._errors: list = []
        self._flags = FlagSummary()
        self.report["flags_summary"] = {}

    def add(self, frame: int, state, joints, fitness: float, seconds: float, error: float | None = None,
            images=None, masks=None, info: dict | None = None, observation=None) -> None:
        """One finished frame; ``observation`` (the frame's clpfpso.observe.Observation), when given, is
        checked for degenerate data (frame_quality) and the findings go into the record's ``flags``."""
        for name, p in zip(self.joint_names, joints):
            self._poses.write(f"{frame},{name},{p[0]:.3f},{p[1]:.3f},{p[2]:.3f}\n")
        self._states.write(f"{frame}," + ",".join(f"{v:.6g}" for v in state) + "\n")
        self._poses.flush()
        self._states.flush()
        rec = {"frame": int(frame), "fitness": float(fitness), "seconds": float(seconds)}
        if error is not None and np.isfinite(error):
            rec["error_mm"] = float(error)
            self._errors.append((frame, error))
        if info:
            rec.update({k: v for k, v in info.items() if isinstance(v, (int, float, str))})
        flags, cams = frame_flags(fitness, info, observation, self.camera_names)
        if flags:
            rec["flags"] = flags
            if cams:
                rec["flag_cameras"] = cams
            self._flags.add(int(frame), flags, cams)
        self.report["frames"].append(rec)
        if images is not None and masks is not None:
            self.overlay.add(frame, images, masks)
        self._summarise()
        _atomic_json(self.out / "report.json", self.report)

    def _summarise(self) -> None:
        fr = self.report["frames"]
        secs = np.array([r["seconds"] for r in fr], float)
        self.report["frames_done"] = len(fr)
        if secs.size:
            self.report["time"] = {"mean_seconds_per_frame": float(secs.mean()),
                                   "median_seconds_per_frame": float(np.median(secs)),
                                   "frames_per_second": float(1.0 / secs.mean()) if secs.mean() > 0 else None}
        if self._errors:
            self.report["error"] = error_summary([e for _, e in self._errors])
        self.report["flags_summary"] = self._flags.summary()

    def close(self, extra: dict | None = None, complete: bool = True) -> dict:
        """Finish the files; ``complete`` False marks an interrupted run (what was done stays)."""
        self._poses.close()
        self._states.close()
        self.overlay.close()
        if extra:
            self.report.update(extra)
        self.report["complete"] = bool(complete)
        self._summarise()
        _atomic_json(self.out / "report.json", self.report)
        if self._errors:
            f, e = zip(*self._errors)
            plot_errors(self.out / "error.png", f, e)
        return self.report

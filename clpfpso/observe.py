"""Image observations (host, OpenCV): silhouettes, edges inside them, and normalised edge distance maps.

Pipeline of :meth:`Observer.observe` (one full-resolution frame per camera, BGR or grey uint8):

1. **Resize** to the working resolution: one scale factor for every camera, ``working_width`` over the
   widest camera's width (480 by default, as in the paper's 1920x1080 -> 480x270), so each camera gets
   ``round(width * s) x round(height * s)``, ``cv2.INTER_AREA``.  A rig may mix resolutions and aspect ratios
   (cameras of 1080x1920 and 1088x1920, a portrait phone beside landscape cameras): each camera keeps its own
   working size (:attr:`Observer.sizes`), and an :class:`Observation` holds every camera on one canvas of
   :attr:`Observer.working_size` = the largest width x the largest height, each image at the top left with
   padding beyond its own size (silhouette and edges 0, edge distance 1); the fitness reads each camera's
   size from its calibration block and never looks past it.  The cameras in :attr:`Observer.cameras` are the
   calibration's cameras :meth:`~clpfpso.camera.Camera.resized` to their working sizes.
2. **Foreground**, one of

   * a static background per camera (``background={name: image}`` or ``"median"`` fitted by
     :meth:`Observer.fit_background` from frames, see :func:`median_background`).  Both images are blurred
     (Gaussian, ``blur_px``) against sensor noise, a global gain ``median(frame_L / background_L)`` is
     divided out (automatic exposure and slow lighting changes; :attr:`Observer.gains` keeps the last frame's,
     and the colour classes are taken back to the background's light by it), and the difference is measured in
     CIE Lab with the lightness term weighted by ``luma_weight`` (0.5: shadows and shading change L far more
     than they change a, b) -- grey frames use the lightness difference alone.  A pixel is foreground when the
     difference exceeds ``max(threshold, noise_k * sigma)``, ``sigma`` a robust noise scale of this
     frame's difference image, ``median(d) / 0.6745`` (the median of ``|N(0, sigma)|``; valid while the
     person covers less than half the image), so a noisier camera gets a higher threshold by itself;
   * ``background="mog2"``: one ``cv2.createBackgroundSubtractorMOG2`` per camera (shadow detection on,
     shadows count as background), fed every observed frame;
   * ready-made masks via :meth:`Observer.observe_masks` (any nonzero pixel is foreground).
3. **Clean-up**: morphological opening (``open_px``) then closing (``close_px``) with elliptic kernels, keep
   connected components of at least ``min_area_frac`` of the image and ``keep_frac`` of the largest one,
   fill holes smaller than ``max_hole_frac`` of the image.  Result: ``silhouettes`` in {0, 1}.
4. **Edges**: Canny (``canny_low``, ``canny_high``) on the blurred grey working image, kept only inside the
   silhouette dilated by ``edge_margin_px``, united with the silhouette's own contour (its inner boundary
   pixels), so the edge map is never empty when a silhouette exists.  Edges are {0, 1}.
5. **Edge distance map**: ``cv2.distanceTransform`` (exact Euclidean, ``DIST_MASK_PRECISE``) to the nearest
   edge pixel, normalised as ``min(d, d_max) / d_max``: 0 on edges, 1 at ``d_max`` pixels and beyond.
   ``d_max`` defaults to 16 px at a working width of 480 and scales with it.

An **empty silhouette** gives empty edges and an edge distance map of all ones (as far from an edge as the
map can say), so a model projected anywhere scores as badly as possible rather than crashing.

Every pixel-size parameter left ``None`` is its 480-wide default scaled by ``working_width / 480``.

**Fast path** (``Observer(..., fast=True)``, the default; ``fast=False`` runs the reference implementation of
the steps above, which the fast path is tested against in ``tests/test_observe_fast.py``).  It computes the same
thing with less work, and its silhouettes, edges and images are bit-identical to the reference's:

* step 2 (static background): the background's blur and Lab conversion are done once per background image and
  cached (the reference redoes them every frame); the gain's median ratio is read off a 256 x 256 histogram of
  (frame, background) lightness pairs, every ratio being one of 65536 float32 values (exactly ``np.median``:
  the mean of the two middle values for an even count); the noise median is taken only when it can change the
  threshold: the noise term beats ``threshold`` only if ``median(d)`` exceeds ``threshold * m / noise_k`` (m
  the median factor of :meth:`Observer.threshold_for`), so one count of the pixels below that bound decides,
  every frame, and the median is computed (every frame) only for a camera that noisy;
* step 3: opening, closing and the component filter run on the foreground's bounding box grown by what the
  morphology can reach, and the hole fill on the kept components' bounding box (a hole is enclosed, so it lies
  inside it);
* step 5: the distance transform runs on the edges' bounding box grown by ``d_max`` + 2 pixels (every pixel
  beyond is 1).  On a crop OpenCV rounds a few distances one float32 ulp differently (measured at most 2^-20 px,
  2^-24 normalised): the one place the fast path is not bit-identical.

Steps 1 and 4 (resize, Canny) are the same calls in both paths; at 4 x 1920x1080 -> 480x270 the resize of the
full-resolution frames is the largest part of the fast path's time.  (Factor-4 area resizing as two halvings,
for which OpenCV has SIMD code, is 4x faster but rounds twice: measured silhouette IoU 0.984 against the
reference on the synthetic walk, under the 0.99 asked, so it is not used.)
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

import cv2
import numpy as np

from clpfpso.camera import Camera
from clpfpso.errors import InputError

__all__ = ["Observation", "Observer", "frame_quality", "median_background"]

_REF_WIDTH = 480.0


@dataclass
class Observation:
    """What the fitness reads for one time step, all at the working resolution ``H x W``.

    ``silhouettes`` (C, H, W) uint8 in {0, 1}; ``edges`` (C, H, W) uint8 in {0, 1}; ``edge_dist`` (C, H, W)
    float32 in [0, 1] (normalised distance to the nearest edge pixel); ``images`` (C, H, W) uint8 grey
    working-resolution frames when frames were observed (for overlays), else None; ``colour_bins`` (C, H, W)
    uint16 colour classes of the working-resolution frames (clpfpso.appearance.colour_bins; the fitness's
    colour term reads them) when frames were observed, else None -- with a static background taken back to
    the background's light by the frame's gain (:attr:`Observer.gains`), so a change of light or a camera's
    auto-exposure does not change them; ``sizes``: each camera's
    ``(width, height)`` when a rig mixes sizes (its image is the top left of the canvas, the rest padding:
    silhouette and edges 0, edge distance 1, colour class 0), else None.
    """

    silhouettes: np.ndarray
    edge_dist: np.ndarray
    edges: np.ndarray
    images: np.ndarray | None = field(default=None, repr=False)
    # each camera's (width, height) on the canvas when a rig mixes sizes (None: every camera fills it)
    sizes: tuple | None = None
    colour_bins: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        s, d, e = self.silhouettes, self.edge_dist, self.edges
        if s.ndim != 3 or s.dtype != np.uint8:
            raise InputError(f"silhouettes must be (C, H, W) uint8, got {s.shape} {s.dtype}", field="silhouettes")
        if d.shape != s.shape or d.dtype != np.float32:
            raise InputError(f"edge_dist must be {s.shape} float32, got {d.shape} {d.dtype}", field="edge_dist")
        if e.shape != s.shape or e.dtype != np.uint8:
            raise InputError(f"edges must be {s.shape} uint8, got {e.shape} {e.dtype}", field="edges")
        if self.images is not None and (self.images.shape != s.shape or self.images.dtype != np.uint8):
            raise InputError(f"images must be {s.shape} uint8, got {self.images.shape} {self.images.dtype}",
                             field="images")
        cb = self.colour_bins
        if cb is not None and (cb.shape != s.shape or cb.dtype != np.uint16):
            raise InputError(f"colour_bins must be {s.shape} uint16, got {cb.shape} {cb.dtype}", field="colour_bins")

    @property
    def n_cameras(self) -> int:
        return int(self.silhouettes.shape[0])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the working resolution."""
        return int(self.silhouettes.shape[2]), int(self.silhouettes.shape[1])

    width = property(lambda self: int(self.silhouettes.shape[2]))
    height = property(lambda self: int(self.silhouettes.shape[1]))


# thresholds of frame_quality (documented there)
HUGE_SILHOUETTE_FRAC = 0.5
BORDER_FRAC = 0.01
BLANK_STD = 2.0


def frame_quality(obs: Observation) -> dict[str, list[int]]:
    """Signs that a frame cannot be tracked, per camera, from sums over the observation's working-resolution
    arrays (well under a millisecond per camera): ``{kind: [camera indices]}``, kinds no camera shows left out.

    * ``"no silhouette"``: the silhouette is empty (a frame equal to the background, an empty mask, the
      subject out of view);
    * ``"huge silhouette"``: it covers more than :data:`HUGE_SILHOUETTE_FRAC` of the image (a lighting jump, an
      all-black or all-white frame against a background);
    * ``"silhouette at border"``: more than :data:`BORDER_FRAC` of its pixels lie on the image's outermost rows and
      columns (the subject is leaving the image);
    * ``"blank image"``: the grey working image is uniform to :data:`BLANK_STD` grey levels (standard
      deviation; a black, white or dead camera frame); only when the observation has images.
    """
    c, H, W = obs.silhouettes.shape
    sizes = obs.sizes or [(W, H)] * c                 # a mixed rig: each camera's own image on the canvas
    s = [x[:hh, :ww] for x, (ww, hh) in zip(obs.silhouettes, sizes)]
    nz = np.count_nonzero                             # far cheaper than sum() over uint8
    area = np.array([nz(x) for x in s])
    border = np.array([nz(x[0]) + nz(x[-1]) + nz(x[1:-1, 0]) + nz(x[1:-1, -1]) for x in s])
    pixels = np.array([ww * hh for ww, hh in sizes])
    out = {"no silhouette": np.flatnonzero(area == 0),
           "huge silhouette": np.flatnonzero(area > HUGE_SILHOUETTE_FRAC * pixels),
           "silhouette at border": np.flatnonzero((area > 0) & (border > BORDER_FRAC * area))}
    if obs.images is not None:                        # every 4th pixel each way is plenty for a std
        std = [img[:hh:4, :ww:4].astype(np.float32).std() for img, (ww, hh) in zip(obs.images, sizes)]
        out["blank image"] = np.flatnonzero(np.array(std) < BLANK_STD)
    return {k: [int(i) for i in v] for k, v in out.items() if len(v)}


def median_background(frames: Iterable[np.ndarray], max_frames: int | None = None, stride: int = 1) -> np.ndarray:
    """Per-pixel temporal median of ``frames`` (same shape, uint8): a background while the person moves.

    Takes every ``stride``-th frame, at most ``max_frames`` of them (memory is frames x image size).
    """
    if stride < 1:
        raise InputError(f"stride must be >= 1, got {stride}", field="stride")
    stack, shape = [], None
    for i, f in enumerate(frames):
        if i % stride:
            continue
        a = np.asarray(f)
        if a.dtype != np.uint8:
            raise InputError(f"frame {i} must be uint8, got {a.dtype}", field="frames")
        if shape is None:
            shape = a.shape
        elif a.shape != shape:
            raise InputError(f"frame {i} has shape {a.shape}, the first had {shape}", field="frames")
        stack.append(a)
        if max_frames is not None and len(stack) >= max_frames:
            break
    if not stack:
        raise InputError("no frames to take a median of", field="frames")
    # np.median of uint8 gives float (the mean of the two middle values for even counts): round back
    return np.clip(np.rint(np.median(np.stack(stack), axis=0)), 0, 255).astype(np.uint8)


# the gain's ratio (f + 1) / (b + 1) of every pair of 8-bit levels, as the reference computes it in float32, and
# the pairs in increasing order of it: the median ratio of an image pair from a histogram of its level pairs
_RATIO = ((np.arange(256, dtype=np.float32)[:, None] + np.float32(1.0))
          / (np.arange(256, dtype=np.float32)[None, :] + np.float32(1.0))).ravel()
_RATIO_ORDER = np.argsort(_RATIO, kind="stable")
_RATIO_SORTED = _RATIO[_RATIO_ORDER]


def _median_gain(f8: np.ndarray, b8: np.ndarray) -> float:
    """``Observer._gain`` of the uint8 planes ``f8``, ``b8`` as float32, exactly: ``np.median`` of the ratio
    (the mean of the two middle values for an even count) read off the cumulative histogram of level pairs."""
    idx = f8.astype(np.uint16).ravel() << 8
    idx |= b8.ravel()
    c = np.cumsum(np.bincount(idx, minlength=65536)[_RATIO_ORDER])
    n = int(c[-1])
    lo, hi = np.searchsorted(c, [(n - 1) // 2, n // 2], side="right")
    g = float(np.mean(np.array([_RATIO_SORTED[lo], _RATIO_SORTED[hi]], dtype=np.float32)))
    return g if np.isfinite(g) and g > 0 else 1.0


def _ellipse(px: int) -> np.ndarray:
    # odd sizes only: an even kernel has an off-centre anchor, and OpenCV's erode/dilate do not reflect it,
    # so an opening with it would shift the mask by a pixel
    px = _odd(px)
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (px, px))


def _odd(x: float) -> int:
    k = max(1, int(round(x)))
    return k if k % 2 else k + 1


def exact_distance_transform(mask: np.ndarray) -> np.ndarray:
    """Euclidean distance (float32, px) of every pixel to the nearest zero pixel of ``mask`` (uint8), exact.

    ``cv2.distanceTransform`` (DIST_MASK_PRECISE) returns the root of an integer (the squared distance between
    pixel centres) with a rounding that depends on where its buffer lies in memory (its SIMD loops' head and
    tail): the same frame's edge distances differed by one float32 ulp between runs, and a tracker's path with
    them (the same seed gave a 65 or a 70 mm run).  Rounding ``d^2`` to its integer and taking the float32 root
    of that gives the exact distance, the same bits every time (``d^2`` is within 1e-4 of its integer for the
    image sizes used here)."""
    d = cv2.distanceTransform(mask, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.sqrt(np.rint(d.astype(np.float64) ** 2)).astype(np.float32)


class Observer:
    """Turns full-resolution frames (or masks) of calibrated cameras into :class:`Observation` objects.

    Parameters (pixel sizes in working-resolution pixels; ``None`` = the 480-wide default scaled):
    ``cameras`` full-resolution calibration; ``working_width`` (None keeps the full width);
    ``background`` None (set later with :meth:`fit_background`, or use :meth:`observe_masks`), a dict
    camera name -> full-resolution background image, ``"median"`` (fit with :meth:`fit_background`) or
    ``"mog2"``; ``threshold`` minimum colour difference (Lab units of 8-bit images); ``noise_k`` multiple
    of the robust noise scale the difference must also exceed; ``luma_weight`` weight of the lightness
    difference; ``blur_px`` (default 3) Gaussian kernel; ``open_px`` (3) / ``close_px`` (7) morphology (kernel sizes
    are rounded to odd numbers);
    ``min_area_frac`` (0.001), ``keep_frac`` (0.1) component filter; ``max_hole_frac`` (0.002) hole fill;
    ``canny_low``, ``canny_high`` (30, 90); ``edge_margin_px`` (3); ``d_max`` (16); ``mog2_history`` (300),
    ``mog2_var_threshold`` (16); ``fast`` (True) the fast path of steps 2, 3 and 5 (see "Fast path" in the
    module docstring), False the reference implementation the fast path is tested against.
    """

    def __init__(self, cameras: Sequence[Camera], working_width: int | None = 480, background=None,
                 threshold: float = 18.0, *, noise_k: float = 4.0, luma_weight: float = 0.5,
                 blur_px: int | None = None, open_px: int | None = None, close_px: int | None = None,
                 min_area_frac: float = 0.001, keep_frac: float = 0.1, max_hole_frac: float = 0.002,
                 canny_low: float = 30.0, canny_high: float = 90.0, edge_margin_px: int | None = None,
                 d_max: float | None = None, mog2_history: int = 300, mog2_var_threshold: float = 16.0,
                 fast: bool = True):
        cams = list(cameras)
        self.fast = bool(fast)
        if not cams:
            raise InputError("an Observer needs at least one camera", field="cameras")
        names = [c.name for c in cams]
        if len(set(names)) != len(names):
            raise InputError(f"camera names must be unique, got {names}", field="cameras")
        self.full_cameras = cams
        if working_width is not None and int(working_width) <= 0:
            raise InputError(f"must be > 0, got {working_width}", field="working_width")
        widest = max(c.width for c in cams)
        scale = 1.0 if working_width is None else int(working_width) / widest
        work = []
        for c in cams:
            if working_width is None:
                ww, wh = c.width, c.height
            elif c.width == widest:  # exactly the working width (as before for a rig of one resolution)
                ww, wh = int(working_width), max(1, int(round(c.height * int(working_width) / c.width)))
            else:
                ww, wh = max(1, int(round(c.width * scale))), max(1, int(round(c.height * scale)))
            work.append(c if (ww, wh) == (c.width, c.height) else c.resized(ww, wh))
        self.cameras: list[Camera] = work
        self.sizes: list[tuple[int, int]] = [(c.width, c.height) for c in work]
        self.working_size = (max(w for w, _ in self.sizes), max(h for _, h in self.sizes))
        # pixel sizes of the clean-up scale with the working resolution of the widest camera
        q = self.working_size[0] / _REF_WIDTH
        self.threshold, self.noise_k, self.luma_weight = float(threshold), float(noise_k), float(luma_weight)
        self.blur_px = _odd(3 * q) if blur_px is None else _odd(blur_px)
        self.open_px = _odd(3 * q) if open_px is None else _odd(open_px)
        self.close_px = _odd(7 * q) if close_px is None else _odd(close_px)
        self.min_area_frac, self.keep_frac, self.max_hole_frac = min_area_frac, keep_frac, max_hole_frac
        self.canny_low, self.canny_high = float(canny_low), float(canny_high)
        self.edge_margin_px = max(1, round(3 * q)) if edge_margin_px is None else int(edge_margin_px)
        self.d_max = 16.0 * q if d_max is None else float(d_max)
        if self.d_max <= 0:
            raise InputError(f"must be > 0, got {self.d_max}", field="d_max")
        self._mog2_args = (int(mog2_history), float(mog2_var_threshold))
        self.gains = np.ones(len(cameras), np.float32)  # the last observed frame's light gains (to read, not shared)
        self._backgrounds: list[np.ndarray] | None = None
        self._bg_cache: dict = {}  # fast path: id(background) -> (background, its blurred Lab / grey, float32)
        self._mog2: list | None = None
        self.mode: str | None
        if background is None:
            self.mode = None
        elif isinstance(background, str):
            if background not in ("median", "mog2"):
                raise InputError(f"unknown background mode {background!r} (None, a dict, 'median', 'mog2')",
                                 field="background")
            self.mode = background
            if background == "mog2":
                self._mog2 = [self._new_mog2() for _ in cams]
        elif isinstance(background, Mapping):
            self.mode = "static"
            self.set_backgrounds(background)
        else:
            raise InputError(f"background must be None, a dict name -> image, 'median' or 'mog2', got "
                             f"{type(background).__name__}", field="background")

    # ----- background -------------------------------------------------------------------------------------
    def _new_mog2(self):
        history, var_threshold = self._mog2_args
        return cv2.createBackgroundSubtractorMOG2(history=history, varThreshold=var_threshold, detectShadows=True)

    def set_backgrounds(self, backgrounds: Mapping[str, np.ndarray]) -> None:
        """Static full-resolution background images, one per camera name (BGR or grey uint8)."""
        missing = [c.name for c in self.full_cameras if c.name not in backgrounds]
        if missing:
            raise InputError(f"no background image for camera(s) {missing}", field="background")
        self._backgrounds = [self._prepare(backgrounds[c.name], i, "background") for i, c in
                             enumerate(self.full_cameras)]
        self.mode = "static"

    def fit_background(self, frame_sets: Iterable[Sequence[np.ndarray] | Mapping[str, np.ndarray]],
                       max_frames: int | None = 200) -> None:
        """Learn the background from frames (an iterable of per-camera frame sets).

        Mode None, "median" or a static background: per-camera temporal median of the resized frames of at
        most ``max_frames`` sets, which becomes (or replaces) the static background.  Mode "mog2": every
        frame set trains the subtractors.
        """
        if self.mode == "mog2":
            n = 0
            for fs in frame_sets:
                for i, small in enumerate(self._frames(fs)):
                    self._mog2[i].apply(small)
                n += 1
            if n == 0:
                raise InputError("no frames to fit the background", field="frames")
            return
        per_cam: list[list[np.ndarray]] = [[] for _ in self.full_cameras]
        for t, fs in enumerate(frame_sets):
            for i, small in enumerate(self._frames(fs)):
                per_cam[i].append(small)
            if max_frames is not None and t + 1 >= max_frames:
                break
        if not per_cam[0]:
            raise InputError("no frames to fit the background", field="frames")
        self._backgrounds = [median_background(p) for p in per_cam]
        self.mode = "static"

    @property
    def backgrounds(self) -> list[np.ndarray] | None:
        """Working-resolution static backgrounds (None unless a static background is set)."""
        return None if self._backgrounds is None else list(self._backgrounds)

    # ----- inputs -----------------------------------------------------------------------------------------
    def _resize(self, img: np.ndarray, i: int, interp_down=cv2.INTER_AREA) -> np.ndarray:
        w, h = self.sizes[i]
        if img.shape[1] == w and img.shape[0] == h:
            return img
        interp = interp_down if w < img.shape[1] else cv2.INTER_LINEAR
        return cv2.resize(img, (w, h), interpolation=interp)

    def _prepare(self, img, i: int, what: str) -> np.ndarray:
        """Validate one full-resolution image of camera ``i`` and resize it to the working resolution."""
        return self._resize(self.validate_image(img, i, what), i)

    def validate_image(self, img, i: int, what: str) -> np.ndarray:
        """One full-resolution image of camera ``i``, checked: contiguous uint8 (H, W) grey or (H, W, 3) BGR."""
        cam = self.full_cameras[i]
        a = np.asarray(img)
        where = f"camera '{cam.name}' (#{i})"
        if a.dtype != np.uint8:
            raise InputError(f"{where}: {what} must be uint8, got {a.dtype}", field=what)
        if a.ndim == 3 and a.shape[2] == 1:
            a = a[:, :, 0]
        if a.ndim == 3 and a.shape[2] == 4:
            a = cv2.cvtColor(a, cv2.COLOR_BGRA2BGR)
        if not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 3)):
            raise InputError(f"{where}: {what} must be (H, W) grey or (H, W, 3) BGR, got shape {a.shape}", field=what)
        if (a.shape[1], a.shape[0]) != (cam.width, cam.height):
            raise InputError(f"{where}: {what} is {a.shape[1]}x{a.shape[0]}, the calibration says "
                             f"{cam.width}x{cam.height}", field=what)
        return np.ascontiguousarray(a)

    def _per_camera(self, items, what: str) -> list:
        n = len(self.full_cameras)
        if isinstance(items, Mapping):
            missing = [c.name for c in self.full_cameras if c.name not in items]
            if missing:
                raise InputError(f"no {what} for camera(s) {missing}", field=what)
            return [items[c.name] for c in self.full_cameras]
        if isinstance(items, np.ndarray):
            # a stacked array (C, H, W[, 3]): one image per camera along axis 0
            if items.ndim not in (3, 4):
                raise InputError(f"{what} as one array must be (C, H, W) or (C, H, W, 3), got shape {items.shape}",
                                 field=what)
        items = list(items)
        if len(items) != n:
            raise InputError(f"expected {n} {what} (one per camera: {[c.name for c in self.full_cameras]}), "
                             f"got {len(items)}", field=what)
        return items

    def _frames(self, frames) -> list[np.ndarray]:
        return [self._prepare(f, i, "frames") for i, f in enumerate(self._per_camera(frames, "frames"))]

    # ----- observation ------------------------------------------------------------------------------------
    def observe(self, frames) -> Observation:
        """An :class:`Observation` from one full-resolution frame per camera (a sequence in camera order
        or a dict name -> frame; BGR or grey uint8)."""
        smalls = self._frames(frames)
        if self.mode is None or (self.mode == "median" and self._backgrounds is None):
            raise InputError("no background model: give background=..., call fit_background(frames) first, "
                             "or use observe_masks()", field="background")
        sils, greys, gains = [], [], []
        for i, small in enumerate(smalls):
            grey = small if small.ndim == 2 else cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)
            if self.mode == "mog2":
                m = self._mog2[i].apply(small)
                fg, g = (m == 255).astype(np.uint8), 1.0  # 127 = shadow: background; MOG2 measures no light gain
            elif self.fast:
                fg, g = self._difference_fast(small, self._backgrounds[i], i)
            else:
                fg, g = self._difference(small, self._backgrounds[i])
            sils.append(self.clean(fg))
            greys.append(grey)
            gains.append(g)
        # each camera's light gain of this frame (its colour classes'); passed on, not read back from self, so
        # that frames observed in threads with one observer (bench/accuracy.py) never take another's gains
        gains = np.array(gains, np.float32)
        self.gains = gains
        return self._finish(sils, greys, smalls, gains)

    def observe_masks(self, masks, frames=None) -> Observation:
        """An :class:`Observation` from ready-made foreground masks (any nonzero pixel is foreground), at full
        or working resolution; with ``frames`` the Canny edges of the frames are used too, else the
        silhouette contours alone.  Masks get the same clean-up as computed ones.  No background, so no light
        gain: :attr:`gains` are 1 and the colour classes the frames' own."""
        masks = self._per_camera(masks, "masks")
        gains = self.gains = np.ones(len(self.full_cameras), np.float32)
        greys = smalls = None
        if frames is not None:
            smalls = self._frames(frames)
            greys = [f if f.ndim == 2 else cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in smalls]
        sils = []
        for i, m in enumerate(masks):
            cam = self.full_cameras[i]
            a = np.asarray(m)
            if a.ndim == 3 and a.shape[2] in (1, 3, 4):
                a = a.max(axis=2)
            if a.ndim != 2:
                raise InputError(f"camera '{cam.name}' (#{i}): mask must be (H, W), got shape {a.shape}", field="masks")
            if a.dtype == bool:
                a = a.astype(np.uint8)
            if not np.issubdtype(a.dtype, np.number):
                raise InputError(f"camera '{cam.name}' (#{i}): mask must be numeric, got {a.dtype}", field="masks")
            wsz = self.sizes[i]
            if (a.shape[1], a.shape[0]) not in ((cam.width, cam.height), wsz):
                raise InputError(f"camera '{cam.name}' (#{i}): mask is {a.shape[1]}x{a.shape[0]}, expected the "
                                 f"calibration's {cam.width}x{cam.height} or the working {wsz[0]}x{wsz[1]}",
                                 field="masks")
            fg = ((a != 0) * np.uint8(255)).astype(np.uint8)
            # area averaging then majority: a working pixel is foreground when most of its area is
            fg = (self._resize(fg, i) >= 128).astype(np.uint8)
            sils.append(self.clean(fg))
        return self._finish(sils, greys, smalls, gains)

    # ----- steps (public so callers and tests can run them alone) -----------------------------------------
    def _difference_mask(self, small: np.ndarray, bg: np.ndarray) -> np.ndarray:
        """The {0, 1} foreground of ``small`` against background ``bg`` (the reference of the fast path)."""
        return self._difference(small, bg)[0]

    def _difference(self, small: np.ndarray, bg: np.ndarray) -> tuple[np.ndarray, float]:
        """:meth:`_difference_mask` and the light gain it divided out (the frame's over the background's)."""
        k = (self.blur_px, self.blur_px)
        if small.ndim == 2 or bg.ndim == 2:
            f = small if small.ndim == 2 else cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)
            b = bg if bg.ndim == 2 else cv2.cvtColor(bg, cv2.COLOR_BGR2GRAY)
            f = cv2.GaussianBlur(f, k, 0).astype(np.float32)
            b = cv2.GaussianBlur(b, k, 0).astype(np.float32)
            g = self._gain(f, b)
            b *= g
            d = np.abs(f - b)
        else:
            f = cv2.cvtColor(cv2.GaussianBlur(small, k, 0), cv2.COLOR_BGR2LAB).astype(np.float32)
            b = cv2.cvtColor(cv2.GaussianBlur(bg, k, 0), cv2.COLOR_BGR2LAB).astype(np.float32)
            g = self._gain(f[..., 0], b[..., 0])
            b[..., 0] *= g
            diff = f - b
            diff[..., 0] *= self.luma_weight
            d = np.sqrt(np.sum(diff * diff, axis=2))
        fg = (d > self.threshold_for(d, 1 if small.ndim == 2 or bg.ndim == 2 else 3)).astype(np.uint8)
        return fg, float(np.float32(g))

    @staticmethod
    def _gain(f: np.ndarray, b: np.ndarray) -> float:
        # median ratio: the person is a minority of pixels, so it barely moves the median
        g = float(np.median((f + 1.0) / (b + 1.0)))
        return g if np.isfinite(g) and g > 0 else 1.0

    def threshold_for(self, d: np.ndarray, channels: int = 1) -> float:
        """The foreground threshold for difference image ``d``: ``max(threshold, noise_k * sigma)``.

        ``sigma`` is the per-channel noise scale estimated robustly from the median of ``d``: for one channel
        ``d = |N(0, sigma)|`` whose median is 0.6745 sigma; for the 3-channel colour distance ``d`` is chi
        distributed with 3 degrees of freedom, whose median is 1.5382 sigma.  (Dividing the colour median by
        0.6745 would overestimate sigma 2.3 times and lose low-contrast limbs.)
        """
        med = {1: 0.6745, 3: 1.5382}[channels]
        sigma = float(np.median(d)) / med
        return max(self.threshold, self.noise_k * sigma)

    def clean(self, fg: np.ndarray) -> np.ndarray:
        """Morphological clean-up of a {0, 1} uint8 foreground mask (module docstring step 3)."""
        if self.fast:
            return self._clean_fast(fg)
        m = (fg > 0).astype(np.uint8)
        if self.open_px > 1:
            m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _ellipse(self.open_px))
        if self.close_px > 1:
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _ellipse(self.close_px))
        return self.filter_components(m)

    def filter_components(self, m: np.ndarray) -> np.ndarray:
        """The component filter and hole fill of :meth:`clean` on a {0, 1} uint8 mask (after the morphology)."""
        h, w = m.shape
        if self.fast:  # on the bounding box of the mask (module docstring, "Fast path")
            m = np.ascontiguousarray(m, dtype=np.uint8)
            x, y, bw, bh = cv2.boundingRect(m)
            out = np.zeros((h, w), np.uint8)
            if bw:
                out[y:y + bh, x:x + bw] = self._filter_components_fast(np.ascontiguousarray(m[y:y + bh, x:x + bw]),
                                                                       h * w)
            return out
        n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        if n > 1:
            areas = stats[1:, cv2.CC_STAT_AREA]
            keep_min = max(self.min_area_frac * h * w, self.keep_frac * float(areas.max()))
            keep = np.zeros(n, dtype=np.uint8)
            keep[1:] = areas >= keep_min
            m = keep[labels]
        # holes: background components that do not touch the border
        inv = (1 - m).astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
        if n > 1:
            border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
            fill = np.zeros(n, dtype=bool)
            fill[1:] = stats[1:, cv2.CC_STAT_AREA] <= self.max_hole_frac * h * w
            fill[border] = False
            fill[0] = False
            m = m | fill[labels].astype(np.uint8)
        return m

    def edges_for(self, sil: np.ndarray, grey: np.ndarray | None) -> np.ndarray:
        """{0, 1} edges: Canny of ``grey`` inside the dilated silhouette, plus the silhouette contour."""
        if not sil.any():
            return np.zeros_like(sil)
        contour = sil & (1 - cv2.erode(sil, cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3)),
                                       borderType=cv2.BORDER_CONSTANT, borderValue=0))
        e = contour.astype(np.uint8)
        if grey is not None:
            g = cv2.GaussianBlur(grey, (self.blur_px, self.blur_px), 0)
            canny = cv2.Canny(g, self.canny_low, self.canny_high) > 0
            near = cv2.dilate(sil, _ellipse(2 * self.edge_margin_px + 1)) > 0
            e |= (canny & near).astype(np.uint8)
        return e

    def edge_distance(self, edges: np.ndarray) -> np.ndarray:
        """``min(d, d_max) / d_max`` with ``d`` the Euclidean distance to the nearest edge; all 1 if none."""
        if self.fast:
            return self._edge_distance_fast(edges)
        if not edges.any():
            return np.ones(edges.shape, dtype=np.float32)
        d = exact_distance_transform((edges == 0).astype(np.uint8))
        return (np.minimum(d, self.d_max) / self.d_max).astype(np.float32)

    # ----- fast path (module docstring "Fast path"); the methods above with fast=False are the reference -----
    def _background_planes(self, bg: np.ndarray, i: int, grey: bool) -> tuple:
        """Camera ``i``'s blurred background as float32 planes (grey: one, colour: L, a, b), computed once per
        background image (the reference blurs and converts it every frame) and its L (or grey) plane as uint8
        for the gain histogram.  Keyed by the background array's identity: a background changed in place is
        not seen; give it again with :meth:`set_backgrounds`."""
        hit = self._bg_cache.get((i, grey))
        if hit is not None and hit[0] is bg:
            return hit[1]
        k = (self.blur_px, self.blur_px)
        if grey:
            b8 = cv2.GaussianBlur(bg if bg.ndim == 2 else cv2.cvtColor(bg, cv2.COLOR_BGR2GRAY), k, 0)
            planes = (b8, b8.astype(np.float32))
        else:
            lab = cv2.split(cv2.cvtColor(cv2.GaussianBlur(bg, k, 0), cv2.COLOR_BGR2LAB))
            planes = (lab[0],) + tuple(p.astype(np.float32) for p in lab)
        self._bg_cache[(i, grey)] = (bg, planes)
        return planes

    def _difference_mask_fast(self, small: np.ndarray, bg: np.ndarray, i: int) -> np.ndarray:
        """:meth:`_difference_mask`, bit-identical: the background's blur and Lab conversion cached, the gain's
        median from a histogram of (frame, background) level pairs, and the noise median taken only when it
        can matter (see :meth:`_threshold_fast`)."""
        return self._difference_fast(small, bg, i)[0]

    def _difference_fast(self, small: np.ndarray, bg: np.ndarray, i: int) -> tuple[np.ndarray, float]:
        """:meth:`_difference_mask_fast` and its light gain (:meth:`_difference`'s, bit-identical)."""
        k = (self.blur_px, self.blur_px)
        grey = small.ndim == 2 or bg.ndim == 2
        planes = self._background_planes(bg, i, grey)
        if grey:
            f8 = cv2.GaussianBlur(small if small.ndim == 2 else cv2.cvtColor(small, cv2.COLOR_BGR2GRAY), k, 0)
            g = np.float32(_median_gain(f8, planes[0]))
            d = np.abs(f8.astype(np.float32) - planes[1] * g)
        else:
            fl, fa, fb = cv2.split(cv2.cvtColor(cv2.GaussianBlur(small, k, 0), cv2.COLOR_BGR2LAB))
            g = np.float32(_median_gain(fl, planes[0]))
            dl = (fl.astype(np.float32) - planes[1] * g) * np.float32(self.luma_weight)
            da = fa.astype(np.float32) - planes[2]
            db = fb.astype(np.float32) - planes[3]
            # (dl^2 + da^2) + db^2: the order numpy's sum over the channel axis adds them in the reference
            d = dl * dl
            d += da * da
            d += db * db
            d = np.sqrt(d, out=d)
        return (d > self._threshold_fast(d, 1 if grey else 3)).astype(np.uint8), float(g)

    def _threshold_fast(self, d: np.ndarray, channels: int) -> float:
        """:meth:`threshold_for`, exactly, without the median where it cannot matter: the noise term
        ``noise_k * median(d) / m`` only wins when the median exceeds ``threshold * m / noise_k``; when more than
        half the pixels lie below that (one count), ``threshold`` is the answer, else the median is taken."""
        med = {1: 0.6745, 3: 1.5382}[channels]
        # a hair below the exact bound, so float rounding of the comparison never decides for the threshold
        t0 = self.threshold * med / self.noise_k * (1.0 - 1e-6)
        if np.count_nonzero(d <= t0) > d.size // 2:
            return self.threshold
        return self.threshold_for(d, channels)

    def _clean_fast(self, fg: np.ndarray) -> np.ndarray:
        """:meth:`clean`, bit-identical, on the bounding box of the foreground grown by what the morphology can
        reach (opening: nothing beyond the mask; closing: its dilation, so twice the closing radius) instead of
        the whole image, and the hole fill on the bounding box of the kept components (a hole is enclosed, so
        it lies strictly inside it)."""
        m = (fg > 0).astype(np.uint8)
        h, w = m.shape
        x, y, bw, bh = cv2.boundingRect(m)
        out = np.zeros((h, w), np.uint8)
        if bw == 0:
            return out
        r = self.open_px // 2 + 2 * (self.close_px // 2) + 2
        x0, y0, x1, y1 = max(0, x - r), max(0, y - r), min(w, x + bw + r), min(h, y + bh + r)
        sub = m[y0:y1, x0:x1]
        if self.open_px > 1:
            sub = cv2.morphologyEx(sub, cv2.MORPH_OPEN, _ellipse(self.open_px))
        if self.close_px > 1:
            sub = cv2.morphologyEx(sub, cv2.MORPH_CLOSE, _ellipse(self.close_px))
        out[y0:y1, x0:x1] = self._filter_components_fast(np.ascontiguousarray(sub), h * w)
        return out

    def _filter_components_fast(self, m: np.ndarray, image_area: int) -> np.ndarray:
        """:meth:`filter_components` on a crop ``m`` of an image of ``image_area`` pixels holding all its
        foreground (the fractions are of the whole image)."""
        n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        if n <= 1:
            return m
        areas = stats[1:, cv2.CC_STAT_AREA]
        keep = areas >= max(self.min_area_frac * image_area, self.keep_frac * float(areas.max()))
        src = m                                   # never written: it may be a view of the caller's mask
        if not keep.all():
            lut = np.zeros(n, dtype=np.uint8)
            lut[1:] = keep
            m = lut[labels]
            if not keep.any():  # every component under min_area_frac: nothing left, no holes
                return m
        st = stats[1:][keep]
        x0, y0 = int(st[:, 0].min()), int(st[:, 1].min())
        x1 = int((st[:, 0] + st[:, 2]).max())
        y1 = int((st[:, 1] + st[:, 3]).max())
        box = m[y0:y1, x0:x1]
        inv = (1 - box).astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
        if n > 1:
            border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
            fill = np.zeros(n, dtype=bool)
            fill[1:] = stats[1:, cv2.CC_STAT_AREA] <= self.max_hole_frac * image_area
            fill[border] = False
            fill[0] = False
            if fill.any():
                if m is src:
                    m = m.copy()
                m[y0:y1, x0:x1] |= fill[labels].astype(np.uint8)
        return m

    def _edge_distance_fast(self, edges: np.ndarray) -> np.ndarray:
        """:meth:`edge_distance`, bit-identical, with the distance transform on the bounding box of the edges
        grown by ``d_max`` + 2 pixels (every pixel outside is farther than ``d_max`` from any edge: 1)."""
        h, w = edges.shape
        x, y, bw, bh = cv2.boundingRect((edges != 0).astype(np.uint8))
        out = np.ones((h, w), np.float32)
        if bw == 0:
            return out
        r = int(np.ceil(self.d_max)) + 2
        x0, y0, x1, y1 = max(0, x - r), max(0, y - r), min(w, x + bw + r), min(h, y + bh + r)
        sub = (edges[y0:y1, x0:x1] == 0).astype(np.uint8)
        d = exact_distance_transform(sub)
        out[y0:y1, x0:x1] = np.minimum(d, self.d_max) / self.d_max
        return out

    def _finish(self, sils: list[np.ndarray], greys: list[np.ndarray] | None,
                smalls: list[np.ndarray] | None, gains: np.ndarray) -> Observation:
        from .appearance import colour_bins
        edges = [self.edges_for(s, None if greys is None else greys[i]) for i, s in enumerate(sils)]
        dist = [self.edge_distance(e) for e in edges]
        pad = self.pad
        mixed = len(set(self.sizes)) > 1
        # the classes at the background's light (observe's gains; 1 for masks)
        bins = None if smalls is None else pad([colour_bins(f, gains[i]) for i, f in enumerate(smalls)], 0,
                                               np.uint16)
        return Observation(silhouettes=pad(sils, 0, np.uint8), edge_dist=pad(dist, 1.0, np.float32),
                           edges=pad(edges, 0, np.uint8), images=None if greys is None else pad(greys, 0, np.uint8),
                           sizes=tuple(self.sizes) if mixed else None, colour_bins=bins)

    def pad(self, images, value, dtype) -> np.ndarray:
        """``(C, H, W)`` on the canvas (:attr:`working_size`): camera i's image at the top left, ``value``
        beyond its own size (a rig of one resolution: just the stack)."""
        W, H = self.working_size
        out = np.full((len(images), H, W), value, dtype=dtype)
        for i, a in enumerate(images):
            out[i, :a.shape[0], :a.shape[1]] = a
        return out

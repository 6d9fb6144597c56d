"""Observations on the OpenCL device (issue 14 item 1): the OpenCV path of :mod:`clpfpso.observe` step for step.

:class:`DeviceObserver` wraps a configured :class:`~clpfpso.observe.Observer` (its parameters, cameras and
static background) and produces the same :class:`~clpfpso.observe.Observation` with the kernels of
``clpfpso/cl/observe.cl`` (numpy twins: :mod:`clpfpso.reference`, section "observe.cl"), all cameras of a
frame in one launch per step:

1. upload the full-resolution frames (uint8), ``cv2.INTER_AREA`` resize on the device (+ cv2's grey);
2. the blur (bit-exact with ``cv2.GaussianBlur`` for kernels 3/5/7), Lab (float formula of cv2's 8-bit Lab,
   rounded: within 1 unit of cv2's tables), the gain ``median((f_L + 1) / (b_L + 1))`` and the noise median of
   ``d`` from device histograms (1024 bins; the median is interpolated inside its bin: the gain to 0.07 % (bins centred on a ratio of exactly 1: unchanged lighting gives 1),
   ``d``'s median to 1/16 unit).  **Noise update:** the histograms are read back (2 x 4 KB per camera) every
   ``stats_every`` frames (default 1: every frame, as the reference); in between the last gain and threshold
   are reused and the frame needs no read-back before the clean-up;
3. threshold, opening and closing with cv2's elliptic elements on the device;
4. **host step**: the connected-component filter and hole fill (``Observer.filter_components``, cv2) run on
   the host on the 480x270 mask (one read-back and one upload of C x 0.5 MB; about 1 ms per camera): no
   device equivalent yet;
5. edges: the silhouette contour (erosion with a cross, outside = 0), Canny (Sobel with replicated borders,
   OpenCV's integer sector test, hysteresis by repeated monotone in-place sweeps until nothing changes)
   inside the dilated silhouette;
6. exact Euclidean distance transform (Felzenszwalb-Huttenlocher, two passes), normalised ``min(d, d_max) /
   d_max``; all ones for a camera without a silhouette;
7. with frames, the colour classes of the resized frames (``colour_bins``, the fitness's colour term; the float
   Lab above, so a pixel whose cv2 Lab lies within a unit of a class border may land in the neighbouring class),
   the lightness taken back to the background's light by the frame's gain (with a background model).

Device buffers of the last observation stay on the device (:attr:`DeviceObserver.d_silhouettes` uint32,
:attr:`DeviceObserver.d_edge_dist` float32, :attr:`DeviceObserver.d_bins` uint16 colour classes, all (C, H, W))
for a fitness that reads them without a round trip.
Supported: static / fitted median backgrounds and ready-made masks (MOG2 stays on the host path), working size
not larger than the frames.
"""
from __future__ import annotations

import numpy as np
import pyopencl as cl

from clpfpso.errors import InputError
from clpfpso.launch import Launch, copy, cover
from clpfpso.observe import Observation, Observer, _ellipse

__all__ = ["DeviceObserver", "program_defines", "srgb_table", "blur_weights", "hist_median", "RATIO_BINS",
           "DIFF_BINS", "DIFF_BIN_SCALE"]

RATIO_BINS = 1024        # observe.cl defaults (passed as -D so they cannot drift)
DIFF_BINS = 1024
DIFF_BIN_SCALE = 16.0
_FILES = ("observe.cl",)


def program_defines() -> dict:
    """The -D macros of observe.cl (from the Python constants, so the two cannot drift)."""
    from clpfpso.appearance import AB_BINS, L_BINS
    return {"RATIO_BINS": RATIO_BINS, "DIFF_BINS": DIFF_BINS, "DIFF_BIN_SCALE": f"{DIFF_BIN_SCALE}f",
            "COLOUR_L_BINS": L_BINS, "COLOUR_AB_BINS": AB_BINS}


def srgb_table() -> np.ndarray:
    """sRGB 8-bit -> linear (float32, 256 entries), the table obs_lab reads."""
    v = np.arange(256, dtype=np.float64) / 255.0
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4).astype(np.float32)


def blur_weights(k: int) -> tuple[np.ndarray, int]:
    """Integer separable weights of cv2's Gaussian kernel of size ``k`` (sigma 0) and their shift (sum 2^shift).

    Sizes 1, 3, 5, 7 are OpenCV's fixed dyadic tables (exact); larger ones are the float kernel rounded to
    1/256 (renormalised on the centre tap)."""
    tables = {1: ([1], 0), 3: ([1, 2, 1], 2), 5: ([1, 4, 6, 4, 1], 4), 7: ([2, 7, 14, 18, 14, 7, 2], 6)}
    if k in tables:
        w, s = tables[k]
        return np.array(w, np.int32), s
    sigma = 0.3 * ((k - 1) * 0.5 - 1) + 0.8
    x = np.arange(k) - (k - 1) / 2
    g = np.exp(-x * x / (2 * sigma * sigma))
    w = np.rint(g / g.sum() * 256).astype(np.int32)
    w[k // 2] += 256 - int(w.sum())
    return w, 8


def hist_median(hist: np.ndarray, lo: float, width: float, spread: bool = True) -> float:
    """np.median of the values a histogram counted (bins of ``width`` from ``lo``): each rank placed evenly
    inside its bin (``spread``) or at the bin's centre (for data piled on exact values, such as ratios of 1)."""
    h = np.asarray(hist, dtype=np.int64)
    n = int(h.sum())
    if n == 0:
        return float("nan")
    cum = np.cumsum(h)

    def at(r):  # value of rank r (0-based)
        b = int(np.searchsorted(cum, r, side="right"))
        before = cum[b - 1] if b else 0
        return lo + (b + ((r - before + 0.5) / h[b] if spread else 0.5)) * width

    return float(at((n - 1) // 2) + at(n // 2)) / 2.0


class DeviceObserver:
    """``DeviceObserver(observer, dev, stats_every=1, local=(64, 1))``: :meth:`observe` / :meth:`observe_masks`
    like ``observer``'s, on ``dev``.  ``local``: the work-group shape (x, y) of the image kernels."""

    def __getattr__(self, name):
        # everything else (cameras, sizes, working_size, full_cameras, ...) is the wrapped Observer's
        if name == "obs":
            raise AttributeError(name)
        return getattr(self.obs, name)

    def __init__(self, observer: Observer, dev, *, stats_every: int = 1, local=(64, 1)):
        if int(stats_every) < 1:
            raise InputError(f"must be >= 1, got {stats_every}", field="stats_every")
        self.obs, self.dev = observer, dev
        self.stats_every = int(stats_every)
        self.local = (int(local[0]), int(local[1]), 1)
        self.w, self.h = observer.working_size
        self.C = len(observer.full_cameras)
        full = {(c.width, c.height) for c in observer.full_cameras}
        if len(full) != 1:
            raise InputError(f"the device observer needs one frame size for all cameras, got {sorted(full)}",
                             field="cameras")
        self.fw, self.fh = full.pop()
        if self.w > self.fw or self.h > self.fh:
            raise InputError(f"the device observer only down-samples: working {self.w}x{self.h} is larger than "
                             f"the frames' {self.fw}x{self.fh}", field="working_width")
        self.prg = dev.program(_FILES, program_defines())
        C, w, h = self.C, self.w, self.h
        n = C * w * h
        f4 = 4
        self.d_frames = dev.empty(C * self.fw * self.fh * 3)
        self.d_small = dev.empty(n * 3 * f4)
        self.d_grey = dev.empty(n * f4)
        self.d_fblur = dev.empty(n * 3 * f4)
        self.d_flab = dev.empty(n * 3 * f4)
        self.d_bg = dev.empty(n * 3 * f4)            # background in the diff's space (Lab or blurred grey)
        self.d_gblur = dev.empty(n * f4)
        self.d_d = dev.empty(n * f4)
        self.d_m0, self.d_m1 = dev.empty(n * f4), dev.empty(n * f4)
        self.d_silhouettes = dev.empty(n * f4)
        self.d_canny, self.d_er, self.d_near = dev.empty(n * f4), dev.empty(n * f4), dev.empty(n * f4)
        self.d_edges = dev.empty(n * f4)
        self.d_g2, self.d_v, self.d_z = dev.empty(n * f4), dev.empty(n * f4), dev.empty(C * h * (w + 1) * f4)
        self.d_edge_dist = dev.empty(n * f4)
        self.d_bins = dev.empty(n * 2)              # ushort colour classes (clpfpso.appearance)
        self.d_rhist, self.d_dhist = dev.empty(C * RATIO_BINS * 4), dev.empty(C * DIFF_BINS * 4)
        self.d_gain, self.d_thr = dev.to_device(np.ones(C, np.float32)), dev.to_device(np.zeros(C, np.float32))
        self.d_has = dev.to_device(np.zeros(C, np.uint32))
        self.d_changed = dev.to_device(np.zeros(1, np.uint32))
        self.d_lin = dev.to_device(srgb_table())
        wk, self.blur_shift = blur_weights(observer.blur_px)
        self.d_wk = dev.to_device(wk.astype(np.int32))
        se = lambda px: dev.to_device(_ellipse(px).astype(np.uint32))  # noqa: E731
        self.d_se_open, self.d_se_close = se(observer.open_px), se(observer.close_px)
        self.d_se_cross = dev.to_device(np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint32))
        self.d_se_near = se(2 * observer.edge_margin_px + 1)
        g3, l3 = self._g3(), self.local
        i32, f32 = np.int32, np.float32
        P = self.prg
        self.k_resize = Launch(dev, P, "obs_resize_area", g3, l3, self.d_frames, i32(self.fw), i32(self.fh),
                               i32(3), i32(w), i32(h), i32(0), self.d_small, self.d_grey,
                               names=["src", "sw", "sh", "nch", "w", "h", "intf", "dst", "grey"])
        self.k_blur = Launch(dev, P, "obs_blur", g3, l3, self.d_small, i32(w), i32(h), i32(3), self.d_wk,
                             i32(len(wk)), i32(self.blur_shift), self.d_fblur,
                             names=["src", "w", "h", "nch", "wk", "k", "shift", "dst"])
        self.k_gblur = Launch(dev, P, "obs_blur", g3, l3, self.d_grey, i32(w), i32(h), i32(1), self.d_wk,
                              i32(len(wk)), i32(self.blur_shift), self.d_gblur, label="obs_blur_grey")
        self.k_lab = Launch(dev, P, "obs_lab", g3, l3, self.d_fblur, i32(w), i32(h), self.d_lin, self.d_flab,
                            names=["src", "w", "h", "lin", "dst"])
        self.k_bins = Launch(dev, P, "obs_colour_bins", g3, l3, self.d_small, i32(w), i32(h), i32(3), self.d_lin,
                             self.d_gain, i32(0), self.d_bins,
                             names=["src", "w", "h", "nch", "lin", "gain", "use_gain", "bins"])
        self.k_rhist = Launch(dev, P, "obs_ratio_hist", g3, l3, self.d_flab, self.d_bg, i32(w), i32(h), i32(3),
                              self.d_rhist, cl.LocalMemory(RATIO_BINS * 4),
                              names=["f", "b", "w", "h", "nch", "hist", "lh"])
        self.k_diff = Launch(dev, P, "obs_diff", g3, l3, self.d_flab, self.d_bg, i32(w), i32(h), i32(3),
                             self.d_gain, f32(observer.luma_weight), self.d_d, self.d_dhist,
                             cl.LocalMemory(DIFF_BINS * 4),
                             names=["f", "b", "w", "h", "nch", "gain", "lw", "d", "hist", "lh"])
        self.k_thr = Launch(dev, P, "obs_threshold", g3, l3, self.d_d, i32(w), i32(h), self.d_thr, i32(0),
                            self.d_m0, names=["d", "w", "h", "thr", "mode", "mask"])
        mk = lambda src, se, op, oz, dst, lb: Launch(dev, P, "obs_morph", g3, l3, src, i32(w), i32(h), se,  # noqa
                                                     i32(int(np.sqrt(se.size // 4))), i32(op), i32(oz), dst,
                                                     label=lb)
        self.k_morph = [mk(self.d_m0, self.d_se_open, 0, 0, self.d_m1, "obs_open_erode"),
                        mk(self.d_m1, self.d_se_open, 1, 0, self.d_m0, "obs_open_dilate"),
                        mk(self.d_m0, self.d_se_close, 1, 0, self.d_m1, "obs_close_dilate"),
                        mk(self.d_m1, self.d_se_close, 0, 0, self.d_m0, "obs_close_erode")]
        self.k_contour = mk(self.d_silhouettes, self.d_se_cross, 0, 1, self.d_er, "obs_contour_erode")
        self.k_near = mk(self.d_silhouettes, self.d_se_near, 1, 0, self.d_near, "obs_near_dilate")
        self.k_nms = Launch(dev, P, "obs_canny_nms", g3, l3, self.d_gblur, i32(w), i32(h),
                            i32(int(np.floor(observer.canny_low))), i32(int(np.floor(observer.canny_high))),
                            self.d_canny)
        self.k_hyst = Launch(dev, P, "obs_hysteresis", g3, l3, self.d_canny, i32(w), i32(h), self.d_changed)
        self.k_edges = Launch(dev, P, "obs_edges", g3, l3, self.d_silhouettes, self.d_er, self.d_near,
                              self.d_canny, i32(w), i32(h), i32(1), self.d_edges,
                              names=["sil", "er", "near", "canny", "w", "h", "use_canny", "edges"])
        lx = min(64, self.local[0] * self.local[1])
        self.k_cols = Launch(dev, P, "obs_edt_cols", (cover(w, lx), C), (lx, 1), self.d_edges, i32(w), i32(h),
                             self.d_g2)
        self.k_rows = Launch(dev, P, "obs_edt_rows", (cover(h, lx), C), (lx, 1), self.d_g2, i32(w), i32(h),
                             self.d_v, self.d_z, self.d_has, f32(observer.d_max), self.d_edge_dist)
        self._frame = 0
        self._bg_key = None
        self.hysteresis_sweeps = 0     # of the last frame (diagnostics)

    def _g3(self):
        return (cover(self.w, self.local[0]), cover(self.h, self.local[1]), self.C)

    # ----- inputs -------------------------------------------------------------------------------------------
    def _raw(self, items, what: str) -> tuple[list[np.ndarray], int]:
        """Validated full-resolution uint8 images, all with the same channel count (1 or 3)."""
        out = [self.obs.validate_image(a, i, what) for i, a in enumerate(self.obs._per_camera(items, what))]
        nch = {1 if a.ndim == 2 else 3 for a in out}
        if len(nch) != 1:
            raise InputError(f"the device observer needs all cameras' {what} grey or all BGR", field=what)
        return out, nch.pop()

    def _upload_resize(self, imgs: list[np.ndarray], nch: int):
        """Frames -> d_small (C, h, w, nch) and d_grey, on the device."""
        per = self.fw * self.fh * nch
        for i, a in enumerate(imgs):
            copy(self.dev, self.d_frames, a, label="obs_frame", dst_offset=i * per)
        k = self.k_resize
        k.set("nch", nch)
        k.set("intf", int(self.fw % self.w == 0 and self.fh % self.h == 0))
        k()

    def _set_background(self, nch: int):
        bgs = self.obs.backgrounds
        key = (id(self.obs._backgrounds), nch)
        if key == self._bg_key:
            return
        colour = nch == 3 and all(b.ndim == 3 for b in bgs)
        stack = np.stack([b if colour else _grey(b) for b in bgs])
        self._colour = colour
        ch = 3 if colour else 1
        # the background goes through the same blur (and Lab) kernels once, into d_bg
        d = self.dev.to_device(stack.astype(np.float32).reshape(-1))
        tmp = self.dev.empty(stack.size * 4)
        self.k_blur.rebind("src", d)
        self.k_blur.set("nch", ch)
        self.k_blur.rebind("dst", tmp if colour else self.d_bg)
        self.k_blur()
        if colour:
            self.k_lab.rebind("src", tmp)
            self.k_lab.rebind("dst", self.d_bg)
            self.k_lab()
            self.k_lab.rebind("src", self.d_fblur)
            self.k_lab.rebind("dst", self.d_flab)
        self.dev.finish()
        self._bg_key = key

    # ----- observation --------------------------------------------------------------------------------------
    def observe(self, frames) -> Observation:
        """Like :meth:`Observer.observe` (static or fitted median background)."""
        ob = self.obs
        if ob.mode == "mog2":
            raise InputError("the device observer supports static and median backgrounds, not 'mog2'",
                             field="background")
        if ob.mode is None or ob.backgrounds is None:
            raise InputError("no background model: give background=..., call fit_background(frames) first, "
                             "or use observe_masks()", field="background")
        imgs, nch = self._raw(frames, "frames")
        self._upload_resize(imgs, nch)
        self._set_background(nch)
        colour = self._colour and nch == 3
        if colour:
            self.k_blur.rebind("src", self.d_small)
            self.k_blur.set("nch", 3)
            self.k_blur.rebind("dst", self.d_fblur)
            self.k_blur()
            self.k_lab()
            f = self.d_flab
        else:
            self.k_gblur()
            f = self.d_gblur
        ch = 3 if colour else 1
        for k in (self.k_rhist, self.k_diff):
            k.rebind("f", f)
            k.set("nch", ch)
        update = self._frame % self.stats_every == 0
        if update:
            q = self.dev.queue
            cl.enqueue_fill_buffer(q, self.d_rhist, np.uint32(0), 0, self.C * RATIO_BINS * 4)
            cl.enqueue_fill_buffer(q, self.d_dhist, np.uint32(0), 0, self.C * DIFF_BINS * 4)
            self.k_rhist()
            rh = self.dev.from_device(self.d_rhist, (self.C, RATIO_BINS), np.uint32)
            step = 2.0 / RATIO_BINS   # bins centred on -1 + i * step
            gains = np.array([2.0 ** hist_median(r, -1.0 - step / 2, step, spread=False) for r in rh], np.float32)
            gains[~(np.isfinite(gains) & (gains > 0))] = 1.0
            self.gains = gains
            self.dev.write(self.d_gain, gains)
        self._colour_bins(nch, use_gain=True)   # the classes at the background's light, as the OpenCV path
        self.k_diff()
        if update:
            dh = self.dev.from_device(self.d_dhist, (self.C, DIFF_BINS), np.uint32)
            med = {1: 0.6745, 3: 1.5382}[ch]
            self.thresholds = np.array([max(ob.threshold, ob.noise_k * hist_median(x, 0.0, 1.0 / DIFF_BIN_SCALE)
                                            / med) for x in dh], np.float32)
            self.dev.write(self.d_thr, self.thresholds)
        self._frame += 1
        self.k_thr.rebind("d", self.d_d)
        self.k_thr.set("mode", 0)
        self.k_thr()
        return self._clean_and_finish(with_canny=True, with_bins=True)

    def observe_masks(self, masks, frames=None) -> Observation:
        """Like :meth:`Observer.observe_masks` (full-resolution masks are resized on the device)."""
        ms = self.obs._per_camera(masks, "masks")
        fg = []
        for i, m in enumerate(ms):
            cam = self.obs.full_cameras[i]
            a = np.asarray(m)
            if a.ndim == 3 and a.shape[2] in (1, 3, 4):
                a = a.max(axis=2)
            if a.ndim != 2 or not (a.dtype == bool or np.issubdtype(a.dtype, np.number)):
                raise InputError(f"camera '{cam.name}' (#{i}): mask must be (H, W) numeric, got shape {a.shape} "
                                 f"{a.dtype}", field="masks")
            if (a.shape[1], a.shape[0]) not in ((cam.width, cam.height), (self.w, self.h)):
                raise InputError(f"camera '{cam.name}' (#{i}): mask is {a.shape[1]}x{a.shape[0]}, expected the "
                                 f"calibration's {cam.width}x{cam.height} or the working {self.w}x{self.h}",
                                 field="masks")
            fg.append(((a != 0) * np.uint8(255)).astype(np.uint8))
        if all(f.shape == (self.fh, self.fw) for f in fg):
            self._upload_resize(fg, 1)                # the resized masks land in d_small (one channel)
        else:                                         # some at the working size already: cv2 as the reference
            small = np.stack([self.obs._resize(f, i) for i, f in enumerate(fg)]).astype(np.float32)
            self.dev.write(self.d_small, small)
        self.k_thr.rebind("d", self.d_small)
        self.k_thr.set("mode", 1)
        self.k_thr()
        use_frames = frames is not None
        if use_frames:
            imgs, nch = self._raw(frames, "frames")
            self._upload_resize(imgs, nch)            # d_grey: the frames' grey for the Canny of the edges
            self._colour_bins(nch, use_gain=False)  # no background: no light gain
        return self._clean_and_finish(with_canny=use_frames, with_bins=use_frames)

    def _colour_bins(self, nch: int, use_gain: bool):
        """d_small's colour classes (the frames as resized, before the blur, as the OpenCV path) -> d_bins,
        with ``use_gain`` at the background's light (the frame's gains, d_gain)."""
        self.k_bins.set("nch", nch)
        self.k_bins.set("use_gain", int(use_gain))
        self.k_bins()

    def _clean_and_finish(self, with_canny: bool, with_bins: bool) -> Observation:
        ob, C, h, w = self.obs, self.C, self.h, self.w
        if ob.open_px > 1:
            self.k_morph[0]()
            self.k_morph[1]()
        if ob.close_px > 1:
            self.k_morph[2]()
            self.k_morph[3]()
        m = self.dev.from_device(self.d_m0, (C, h, w), np.uint32).astype(np.uint8)
        sil = np.stack([ob.filter_components(x) for x in m]).astype(np.uint8)    # host step (module doc, 4)
        self.dev.write(self.d_silhouettes, sil.astype(np.uint32))
        has = sil.reshape(C, -1).any(axis=1).astype(np.uint32)
        self.dev.write(self.d_has, has)
        self.k_contour()
        self.k_edges.set("use_canny", int(with_canny))
        if with_canny:
            self.k_near()
            self.k_gblur()
            self.k_nms()
            self._hysteresis()
        self.k_edges()
        self.k_cols()
        self.k_rows()
        edges = self.dev.from_device(self.d_edges, (C, h, w), np.uint32).astype(np.uint8)
        dist = self.dev.from_device(self.d_edge_dist, (C, h, w), np.float32)
        images = None
        if with_canny:
            images = self.dev.from_device(self.d_grey, (C, h, w), np.float32).astype(np.uint8)
        bins = self.dev.from_device(self.d_bins, (C, h, w), np.uint16) if with_bins else None
        return Observation(silhouettes=sil, edge_dist=dist, edges=edges, images=images, colour_bins=bins)

    def _hysteresis(self, sweeps_per_check: int = 2):
        zero = np.zeros(1, np.uint32)
        n = 0
        while True:
            self.dev.write(self.d_changed, zero, is_blocking=False)
            for _ in range(sweeps_per_check):
                self.k_hyst()
            n += sweeps_per_check
            if not self.dev.from_device(self.d_changed, (1,), np.uint32)[0] or n > self.w * self.h:
                break
        self.hysteresis_sweeps = n


def _grey(img: np.ndarray) -> np.ndarray:
    """cv2's fixed-point BGR2GRAY of a uint8 image (identity for grey)."""
    if img.ndim == 2:
        return img
    b, g, r = (img[..., i].astype(np.uint32) for i in range(3))
    return ((r * 9798 + g * 19235 + b * 3735 + 16384) >> 15).astype(np.uint8)

"""Fitness of body poses against multi-camera observations, on the device (paper sec. 3-3.2, 4.1).

Pipeline per evaluation (3 launches, arguments set once):

1. ``fitness_project`` (clpfpso/cl/fitness_project.cl, fused with kinematics.cl and project.cl): one work-item
   per (particle, camera) on GPUs, per particle elsewhere (``fitness_project_particles``), computes the 11
   cone endpoints and projects every cone to an image trapezoid (corners ``A +- r1 n``, ``B -+ r2 n`` with
   ``n = normalize(AB x AC)``, ``C`` the camera centre), sorted front to back, with per-trapezoid column
   ranges and the model's bounding box; a trapezoid with a corner the camera cannot image (at/behind its near
   plane, or outside the lens model's one-to-one field) is dropped.  The record layout is documented in
   fitness_project.cl (:data:`REC_FLOATS` floats); trackers may write the same records from their own
   kernels with the device function ``project_particle`` and call :meth:`FitnessEvaluator.enqueue_raster`.
2. ``fitness_raster`` (clpfpso/cl/raster.cl): one work-group per (particle, camera), one work-item per image
   column of the model's bounding box (looping in chunks when the box is wider than the group), column masks
   painted a 32-bit word at a time in local memory, only over the box's rows; model area, model/silhouette
   overlap and outline counts are popcounts against the silhouette stored as per-column bitmasks, the edge
   term is summed one run of outline rows at a time from per-word prefix sums of the edge map; the sums are
   tree-reduced in local memory and the group writes the camera's fitness.  On CPUs every trapezoid's span
   in a column is computed at once in float16 arithmetic and OR-ed into the words (``vector_spans``); GPUs
   compute only the overlapping trapezoids, front to back.  Both give the same masks.
3. ``fitness_combine``: the (weighted) mean over cameras.

Fused launches (the trackers' default, tuning ``fused``; issue 11 item 4): :meth:`FitnessEvaluator.fused_project_launch`
runs a fused.cl kernel that moves the particles (a PSO update or a prediction, the same inline functions as the
trackers' own kernels) and writes their records in the same launch, and :meth:`FitnessEvaluator.fused_raster_launch`
runs the raster with an epilogue (raster.cl ``FIT_EPILOGUE``): the last camera group of each particle combines
the cameras in camera order (the bits of step 3) and then updates p_best and, the last particle of each swarm,
the swarm's g_best, or the particle's log-weight.  Two launches instead of 3 + the trackers' own; the same bits.

Definitions (the oracle is :func:`clpfpso.reference.fitness_reference`, section "fitness")
-----------------------------------------------------------------------------------------
* Pixel rule: pixel ``(x, y)`` belongs to the model ``M`` when its centre lies inside or on the boundary of a
  projected trapezoid.  Pixel centres are at integer coordinates (camera.py's / OpenCV's convention), so the
  centre of pixel ``(x, y)`` is the point ``(x, y)`` (the "(x + 0.5, y + 0.5)" of corner-based coordinates).
* ``S``: the silhouette (non-zero pixels of ``Observation.silhouettes``); ``|S|`` is counted on the host once
  per frame.
* Outline ``O``: model pixels with at least one 4-neighbour (left, right, up, down) *inside the image* that is
  not a model pixel.  Pixels outside the image count as model pixels, so the image border is not an outline.
  This is ``contours="outer"`` (:data:`DEFAULT_CONTOURS`).  ``contours="internal"`` adds the internal contours
  between visible parts: every model pixel is labelled with its *front-most* trapezoid (the first, in the
  record's front-to-back order, that covers it); a model pixel is also in ``O`` when a 4-neighbour inside the
  image is a model pixel labelled with a trapezoid that comes *later* in that order (a farther part).  So the
  boundary between two visible parts counts once, on the nearer part's side, as the outer outline counts on
  the model's side: an arm in front of the torso has an outline, and hiding it inside the torso's silhouette
  costs edge fitness.  Every pair of parts counts, also two that meet at a joint (where the nearer part's
  end line crosses the farther one: a short line, about a limb's width); the order is fitness_project.cl's
  (camera depth of each cone's centre, ties by segment), so it is the painting order, not a per-pixel depth.
  ``contours="internal_nonadjacent"``: the same, less the boundaries between two parts that meet at a joint
  (a segment and its parent, :data:`clpfpso.body.SEGMENT_PARENT`): no joint lines, but also no contour of an
  upper arm in front of the torso or of a forearm across its upper arm.
  ``contours="exposed"``: the outer outline less the pixels whose non-model 4-neighbours inside the image are
  all silhouette pixels (a garment, hair or a prop next to the model): an image edge is expected where the model
  says the person ends *and* the silhouette does not go on; what the cones do not describe is left to the
  overlap terms.
* ``f1 = b |M & S| / |M| + (1 - b) |M & S| / |S|``: the two-way overlap (model -> silhouette and silhouette ->
  model), in [0, 1]; ``b = balance`` in [0, 1] weighs the model side (0.5: the paper's symmetric form).
* ``f2 = 1 - mean(edge_dist over O)``: edge_dist is the normalised distance to the nearest image edge, in
  [0, 1]; 1 when every outline pixel lies on an image edge.
* ``f3``, the colour term (``w3 > 0``; clpfpso/appearance.py): over the model pixels inside the silhouette, each
  labelled with its front-most part, the mean of the part group's colour level of the pixel's colour class,
  divided by ``LEVELS``: in [0, 1], 1 when every visible part shows only its own colours (the colours the
  start pose's parts showed at the start frame); 0 when ``|M & S| = 0``.  Off (``w3 = 0``) by default.
* ``f_cam = 1 - f1^w1 * f2^w2 * f3^w3`` (paper sec. 4.1 with the colour term added), in [0, 1], lower is
  better; ``x^0 = 1``.
* ``f(x) = mean over cameras of f_cam`` (``sum / mean_over``, see below), or with camera weights
  (:meth:`FitnessEvaluator.set_camera_weights`, default all 1) ``sum w_c f_cam / mean_over``; weights that add
  up to ``mean_over`` keep f a weighted mean in [0, 1].

Edge cases (all finite, never NaN):

* empty model in a camera (every trapezoid dropped or outside the image, or a non-finite state) -> ``f_cam = 1``
  (worst);
* empty silhouette in a camera -> ``f1 = 0``, so ``f_cam = 1`` for every pose: that camera adds the same
  constant to every particle and cannot change their order (the mean keeps its denominator, so fitness values
  stay comparable between frames);
* a model with pixels but no outline (it covers the whole image) -> ``f2 = 0``, so ``f_cam = 1`` unless ``w2 = 0``.

Defaults ``w1 = w2 = 1`` (:data:`DEFAULT_W1`, :data:`DEFAULT_W2`): equal weight on both cues; the paper's
experimentally chosen values are not published.  ``balance = 0.5`` (:data:`DEFAULT_BALANCE`): ranking the truth
against PF-PSO's wrong estimates on the mismatched (loosely clothed) test set favoured a model-side weight
(0.8, with w2 0.5), but tracking with it was worse, since limbs can then hide inside the body's silhouette:
PF-PSO 300x10 over walk, turn, run, jump, 2 seeds, 2-core PoCL: 86.5 mm at 0.5, 112.0 at 0.8 / w2 0.5, 118.4
at 0.7 (run 111 -> 188 / 200 mm; bench/results/accuracy-balance-*).

Splitting cameras over devices: build one evaluator per device with that device's cameras, ``camera_index``
= their positions in the observation, and ``mean_over`` = the total number of cameras; each evaluator's
output is then its partial sum ``sum_c f_cam / mean_over`` and the host adds the partial results.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import pyopencl as cl

from clpfpso.appearance import LEVELS as COLOUR_LEVELS
from clpfpso.appearance import NBINS as COLOUR_NBINS
from clpfpso.appearance import NGROUPS as COLOUR_GROUPS
from clpfpso.errors import InputError
from clpfpso.launch import Launch, batched, cover

__all__ = [
    "FitnessEvaluator", "DEFAULT_W1", "DEFAULT_W2", "DEFAULT_W3", "DEFAULT_BALANCE", "DEFAULT_CONTOURS", "CONTOURS",
    "NSEG",
    "HDR_FLOATS", "TRAP_FLOATS", "REC_FLOATS",
    "words_per_column", "pack_columns", "unpack_columns", "edge_prefix", "default_work_group_size",
]

DEFAULT_W1 = 1.0
DEFAULT_W2 = 1.0
#: weight of the colour term f3 (clpfpso/appearance.py; 0: off, the paper's two-cue fitness)
DEFAULT_W3 = 0.0
DEFAULT_BALANCE = 0.5
#: outline of the edge term: "outer" (the model's outer outline only), "internal" (also the contours between
#: visible parts) or "internal_nonadjacent" (not those at joints); module docstring, "Outline".  Measured
#: (bench/accuracy.py, mismatched test set, PF-PSO 300x10, 2 seeds, 2-core PoCL 3.1 shared with other jobs,
#: bench/results/accuracy-contours3-*): mean error walk / turn / run / jump, mean of the four:
#: outer 78.9 / 72.0 / 111.2 / 83.8, 86.5 mm; internal 86.3 / 69.3 / 117.9 / 69.1, 85.7 mm; internal_nonadjacent
#: 79.3 / 73.3 / 124.9 / 67.4, 86.2 mm (seed std 2-14 mm per motion): no gain in tracking, so the default stays
#: "outer".  The fitness itself ranks better with internal contours: the outer runs' own estimates, where > 50 mm
#: off, lose to the truth at 31 / 60 / 74 / 50 % of the frames scored with "internal" against 28 / 20 / 74 / 38 %
#: scored with "outer" (the truth beats all 16 neighbours 50 mm away at 95-100 % of frames under all three).
#: Cost (one evaluate of 300 poses x 4 cameras at 480x270, 2-core PoCL, load ~3): outer / internal /
#: internal_nonadjacent 22 / 104 / 173 ms on the CPU's float16 span path, 100 / 126 / 219 ms on the GPUs' scalar
#: path (the per-lane front-to-back loop is not vectorised); tracking host time per frame 1.5-2x the outer's.
#: "exposed" (2026-12-17, twelfth session; the nine subjects, 2 seeds, bench/results/accuracy-s12*-exposed-*):
#: at the dressed run's 20 far frames (every 3rd of 60) the truth scores better than the default tracker's
#: estimates at 16 (0 with "outer"; the exposed edge term f2 0.94-0.99 truth / 0.95-0.98 estimate, against
#: 0.78-0.84 / 0.83-0.89), but tracking with it is no better: dressed 209.5 mm (outer 194.8; run 160 -> 141,
#: jump 160 -> 133, punch 140 -> 121, walk 70 -> 89, turn 96 -> 138, dance_b 180 -> 288), without loose clothes
#: 98.9 (92.1; dance_b 79 -> 65, spin 92 -> 125).  So "outer" stays the default.
DEFAULT_CONTOURS = "outer"
#: "exposed": the outer outline less the pixels whose non-model 4-neighbours are all silhouette (raster.cl
#: FIT_EXPOSED): where a garment or anything else the cones do not describe lies next to the model, no image
#: edge is to be expected, and the overlap terms already count that area.
CONTOURS = {"outer": 0, "internal": 1, "internal_nonadjacent": 2, "exposed": 0}  # raster.cl FIT_CONTOURS
RANK_BITS = 4  # raster.cl FIT_RANK_BITS: bit planes of the front-most trapezoid's rank
# fitness_raster's argument list: rec, silbits, edp, silarea, ncam, w1, w2, balance, w3, fcam, ...
RASTER_OUT_ARG = 9
#: raw terms per (particle, camera) of the debug raster: area, overlap, outline, edge, colour
N_TERMS = 5

# record layout of fitness_project.cl / raster.cl: one source, clpfpso/layout.py (also their -D defines)
from clpfpso.layout import CAMERA_FLOATS  # noqa: E402
from clpfpso.layout import FIT_HDR_FLOATS as HDR_FLOATS  # noqa: E402
from clpfpso.layout import FIT_NSEG as NSEG  # noqa: E402
from clpfpso.layout import FIT_REC_FLOATS as REC_FLOATS  # noqa: E402
from clpfpso.layout import FIT_TRAP_FLOATS as TRAP_FLOATS  # noqa: E402
from clpfpso.layout import NDOF as N_DOF  # noqa: E402

PROJECT_FILES = ("kinematics.cl", "project.cl", "fitness_project.cl")
RASTER_FILES = ("raster.cl",)
COLOUR_FILES = ("colour.cl",)
# fused launches (issue 11 item 4): particle moves + projection (fused.cl, which lists PROJECT_FILES among its
# requirements) and the raster with an epilogue (raster.cl's FIT_EPILOGUE after trackers.cl)
FUSED_PROJECT_FILES = ("fused.cl",)
FUSED_RASTER_FILES = ("trackers.cl", "raster.cl")
#: raster.cl FIT_EPILOGUE_* codes
EPILOGUES = {"combine": 1, "pbest": 2, "logw": 3}


def canvas_size(cameras) -> tuple[int, int]:
    """The working canvas that holds every camera's image at its top left: the largest width x the largest height
    (clpfpso.observe.Observer.working_size)."""
    cams = list(cameras)
    return max(c.width for c in cams), max(c.height for c in cams)


def _check_on_canvas(cams, W: int, H: int) -> None:
    """InputError naming the first camera larger than the ``W`` x ``H`` canvas."""
    for i, c in enumerate(cams):  # each camera at the canvas' top left, at its own size
        if c.size[0] > W or c.size[1] > H:
            raise InputError(f"camera {c.name!r} is {c.size[0]}x{c.size[1]}, larger than the working canvas "
                             f"{W}x{H}; pass camera.resized(...) to its working size", field=f"cameras[{i}]")


def words_per_column(height: int) -> int:
    """32-bit words per image column of a bitmask: ``ceil(height / 32)``."""
    return (int(height) + 31) // 32


def pack_columns(masks: np.ndarray) -> np.ndarray:
    """Per-column bitmasks of ``masks`` ``(..., H, W)`` (non-zero = set) -> ``(..., ceil(H/32), W)`` uint32.

    Bit ``b`` of word ``[..., w, x]`` is pixel ``(x, y = 32 w + b)``; rows past ``H`` are 0."""
    m = np.asarray(masks) != 0
    *lead, H, W = m.shape
    nw = words_per_column(H)
    pad = np.zeros(tuple(lead) + (nw * 32, W), dtype=bool)
    pad[..., :H, :] = m
    bits = pad.reshape(tuple(lead) + (nw, 32, W)).astype(np.uint32)
    shifts = np.arange(32, dtype=np.uint32).reshape(32, 1)
    return np.bitwise_or.reduce(bits << shifts, axis=-2).astype(np.uint32)


def unpack_columns(words: np.ndarray, height: int) -> np.ndarray:
    """Inverse of :func:`pack_columns`: ``(..., NW, W)`` uint32 -> ``(..., height, W)`` uint8 in {0, 1}."""
    w = np.asarray(words, dtype=np.uint32)
    *lead, nw, W = w.shape
    shifts = np.arange(32, dtype=np.uint32).reshape(32, 1)
    bits = (w[..., :, None, :] >> shifts) & np.uint32(1)
    return bits.reshape(tuple(lead) + (nw * 32, W))[..., :height, :].astype(np.uint8)


def edge_prefix(edge_dist: np.ndarray) -> np.ndarray:
    """Per-word inclusive prefix sums of edge distance maps ``(C, H, W)`` -> ``(C, W, ceil(H/32), 32)`` float32:
    ``P[c, x, w, b] = sum(edge_dist[c, 32 w : 32 w + b + 1, x])`` (rows past ``H`` count 0), summed in float64.
    raster.cl sums the map over a run of outline rows ``b0..b1`` of one word as ``P[b1] - P[b0 - 1]``."""
    e = np.asarray(edge_dist)
    C, H, W = e.shape
    nw = words_per_column(H)
    # summed in the maps' own row-major layout, one whole image row per add (the adds np.cumsum does, in its
    # order: the same bits), then transposed once; 4-7x faster at 4 x 480x270 than a cumsum over 32-long rows
    pad = np.zeros((C, nw * 32, W))
    pad[:, :H, :] = e
    p = pad.reshape(C, nw, 32, W)
    for b in range(1, 32):
        p[:, :, b] += p[:, :, b - 1]
    return np.ascontiguousarray(p.transpose(0, 3, 1, 2), dtype=np.float32)


def _local_bytes(wg: int, height: int, contours: str = DEFAULT_CONTOURS, colour: bool = False) -> int:
    """Local memory of one raster work-group: trapezoid constraints (at most 20 x 16 floats), the column
    masks (and with internal contours or the colour term RANK_BITS rank planes of the same size) and the 5
    reduction arrays."""
    planes = 1 + (RANK_BITS if CONTOURS[contours] or colour else 0)
    return 4 * (20 * 16 + planes * words_per_column(height) * wg + 5 * wg)


def default_work_group_size(dev, width: int, height: int, contours: str = DEFAULT_CONTOURS,
                            colour: bool = False) -> int:
    """The raster work-group size used when none is forced.

    GPUs: 64 (two warps / one wavefront; bounding boxes of a person at 480 px are ~50-200 columns, so wider
    groups mostly idle).  CPUs (PoCL runs a group's work-items as a loop on one core): 32, measured ~10 %
    faster than 64 and 25 % faster than 128 per core at 480x270 (bench/fitness.py).  Shrunk until the group's
    local memory fits the device."""
    wg = 64 if dev.is_gpu else 32
    wg = min(wg, max(3, int(dev.max_work_group_size)))
    while wg > 3 and _local_bytes(wg, height, contours, colour) > dev.local_mem_size:
        wg //= 2
    return max(wg, 3)


class FitnessEvaluator:
    """Fitness of ``(n, 26)`` states against one frame's observation, on one device.

    ``FitnessEvaluator(dev, body, cameras, size=None, w1=DEFAULT_W1, w2=DEFAULT_W2, max_particles=4096,
    work_group_size=None, mean_over=None, camera_index=None, project_per_camera=None, vector_spans=None,
    balance=DEFAULT_BALANCE, contours=DEFAULT_CONTOURS, batch=1, group_argmin=None, serial=None,
    w3=DEFAULT_W3)``

    * ``cameras``: :class:`clpfpso.camera.Camera` objects at their working resolutions, which may differ; ``size
      = (W, H)`` is the canvas holding them all (default: the largest width x the largest height), the size of
      the observation's arrays, each camera's image at its top left (clpfpso.observe.Observer pads so).
    * ``max_particles``: capacity of the device buffers for :meth:`enqueue` (host calls with more particles are
      processed in chunks).
    * ``work_group_size``: force the raster work-group size (>= 3; tests use small and odd sizes).
    * ``project_per_camera``: projection work-items per (particle, camera) (default on GPUs) or per particle
      (default elsewhere); the records are the same.  ``vector_spans``: compute every trapezoid's column span
      at once in float16 arithmetic (default on CPUs) or only the overlapping ones, one by one (default on
      GPUs); the results are the same.  ``serial``: one raster work-item per record walking its columns in
      one pass (raster.cl FIT_SERIAL; default on CPUs, where PoCL runs a group's items as a loop on one core
      anyway; needs the vector spans and the outer or exposed outline) or a work-group per record; the same
      bits for the same ``work_group_size``.
    * ``mean_over``: the fitness is ``sum over these cameras of f_cam / mean_over`` (default: the number of
      cameras, i.e. the mean); ``camera_index``: which cameras of the observation these are (default: all of
      them, in order).  See the module docstring for splitting cameras over devices.
    * ``contours``: the outline of the edge term, ``"outer"``, ``"internal"``, ``"internal_nonadjacent"`` or
      ``"exposed"``
      (module docstring, "Outline").
    * ``w3``: weight of the colour term (clpfpso/appearance.py; 0, the default: off).  With ``w3 > 0`` the
      evaluator needs a colour model (:meth:`set_colour_model`; until then the term is 1 for every pose) and
      observations with ``colour_bins``.
    * ``batch``: B sequences' observations (``set_observation(obs, seq)``), bodies (``set_body(body, seq)``),
      rigs (``set_cameras(cameras, seq)``) and records for a batched tracker's fused launches
      (clpfpso/cl/batch.cl, clpfpso.trackers.batch); ``group_argmin``: the default of
      :meth:`fused_raster_launch`'s (None: on GPUs).

    Host API: :meth:`set_observation` once per frame, then :meth:`evaluate` / :meth:`evaluate_per_camera` /
    :meth:`render` / :meth:`terms` / :meth:`records`.  Device API (no host round trip): :meth:`enqueue`,
    :meth:`enqueue_per_camera`, and for trackers that fuse ``project_particle`` into their own kernels
    :meth:`enqueue_raster` and :meth:`enqueue_combine`.
    """

    def __init__(self, dev, body, cameras, size: tuple[int, int] | None = None, w1: float = DEFAULT_W1,
                 w2: float = DEFAULT_W2, max_particles: int = 4096, work_group_size: int | None = None,
                 mean_over: int | None = None, camera_index: Sequence[int] | None = None,
                 project_per_camera: bool | None = None, vector_spans: bool | None = None,
                 balance: float = DEFAULT_BALANCE, contours: str = DEFAULT_CONTOURS, batch: int = 1,
                 group_argmin: bool | None = None, serial: bool | None = None, w3: float = DEFAULT_W3):
        from clpfpso.device import open_device

        self.dev = open_device(dev)
        self.body = body
        cams = list(cameras) if cameras is not None else []
        if not cams:
            raise InputError("at least one camera is needed", field="cameras")
        if size is None:
            size = canvas_size(cams)
        try:
            W, H = (int(v) for v in size)
        except (TypeError, ValueError):
            raise InputError(f"size must be (width, height), got {size!r}", field="size") from None
        if W < 1 or H < 1:
            raise InputError(f"size must be positive, got {size!r}", field="size")
        _check_on_canvas(cams, W, H)
        self.cameras = cams
        self.width, self.height = W, H
        self.ncam = len(cams)
        self.nwords = words_per_column(H)
        self.w1, self.w2 = self._weight(w1, "w1"), self._weight(w2, "w2")
        self.w3 = self._weight(w3, "w3")
        self.colour = self.w3 > 0.0  # raster.cl FIT_COLOUR
        self.balance = self._weight(balance, "balance")
        if self.balance > 1.0:
            raise InputError(f"must be in [0, 1], got {balance!r}", field="balance")
        if not isinstance(contours, str) or contours not in CONTOURS:
            raise InputError(f"must be one of {', '.join(CONTOURS)}, got {contours!r}", field="contours")
        self.contours = contours
        if isinstance(max_particles, bool) or int(max_particles) != max_particles or int(max_particles) < 1:
            raise InputError(f"must be a positive integer, got {max_particles!r}", field="max_particles")
        self.max_particles = int(max_particles)
        if mean_over is None:
            mean_over = self.ncam
        if isinstance(mean_over, bool) or int(mean_over) != mean_over or int(mean_over) < self.ncam:
            raise InputError(f"must be an integer >= the number of cameras ({self.ncam}), got {mean_over!r}",
                             field="mean_over")
        self.mean_over = int(mean_over)
        if camera_index is None:
            camera_index = range(self.ncam)
        ci = [int(i) for i in camera_index]
        if len(ci) != self.ncam or min(ci) < 0 or len(set(ci)) != len(ci):
            raise InputError(f"needs {self.ncam} distinct non-negative indices, got {list(camera_index)!r}",
                             field="camera_index")
        self.camera_index = ci

        dev_ = self.dev
        if work_group_size is None:
            wg = default_work_group_size(dev_, W, H, contours, self.colour)
        else:
            if isinstance(work_group_size, bool) or int(work_group_size) != work_group_size or work_group_size < 3:
                raise InputError(f"must be an integer >= 3, got {work_group_size!r}", field="work_group_size")
            wg = int(work_group_size)
            need = _local_bytes(wg, H, contours, self.colour)
            if wg > dev_.max_work_group_size or need > dev_.local_mem_size:
                raise InputError(f"{wg} does not fit device '{dev_.name}' (max work-group "
                                 f"{dev_.max_work_group_size}, local memory {dev_.local_mem_size} B, needed "
                                 f"{need} B)", field="work_group_size")
        self.work_group_size = wg
        self._size_defines = {"FIT_IMG_W": W, "FIT_IMG_H": H}
        # float16 span arithmetic for all trapezoids at once on CPUs, scalar per overlapping trapezoid on
        # GPUs (raster.cl FIT_VECTOR_SPANS; identical results)
        self.vector_spans = (not dev_.is_gpu) if vector_spans is None else bool(vector_spans)
        # one work-item per record on CPUs (raster.cl FIT_SERIAL: no halo columns, chunk barriers or group
        # reduction; the bits of the group of FIT_WG items); it is written for the vector spans and an outline
        # without internal contours, which the other cases keep as work-groups
        serial_ok = self.vector_spans and not CONTOURS[contours]
        if serial and not serial_ok:
            raise InputError("the serial raster needs vector_spans and the 'outer' or 'exposed' outline",
                             field="serial")
        self.serial = serial_ok and (not dev_.is_gpu if serial is None else bool(serial))
        self._raster_items = 1 if self.serial else wg  # work-items per record
        self._raster_defines = dict(self._size_defines, FIT_WG=wg, FIT_VECTOR_SPANS=int(self.vector_spans),
                                    FIT_SERIAL=int(self.serial))
        if CONTOURS[contours]:  # the outer outline's program keeps its defines (and its cached binary)
            self._raster_defines["FIT_CONTOURS"] = CONTOURS[contours]
        if contours == "exposed":
            self._raster_defines["FIT_EXPOSED"] = 1
        if self.colour:
            self._raster_defines["FIT_COLOUR"] = COLOUR_LEVELS
        # silhouette planes per camera: the silhouette, then the colour term's level planes (FIT_SIL_PLANES)
        self.sil_planes = 1 + (COLOUR_GROUPS * COLOUR_LEVELS if self.colour else 0)

        # one projection work-item per (particle, camera) on GPUs (parallelism), per particle elsewhere
        # (kinematics once for all cameras); both write the same records
        self.project_per_camera = dev_.is_gpu if project_per_camera is None else bool(project_per_camera)
        self._k_project = dev_.kernel(PROJECT_FILES, "fitness_project" if self.project_per_camera
                                      else "fitness_project_particles", self._size_defines)
        self._k_raster = dev_.kernel(RASTER_FILES, "fitness_raster", self._raster_defines)
        self._k_raster_pc = dev_.kernel(RASTER_FILES, "fitness_raster", self._raster_defines)
        self._k_combine_ext = dev_.kernel(RASTER_FILES, "fitness_combine", self._raster_defines)
        kwg = self._k_raster.get_work_group_info(cl.kernel_work_group_info.WORK_GROUP_SIZE, dev_.cl_device)
        if self._raster_items > kwg:
            raise InputError(f"the raster kernel runs at most {kwg} work-items per group on '{dev_.name}', "
                             f"{wg} requested", field="work_group_size")

        mp = self.max_particles
        # batch.cl: B sequences' observations and records, one block each; only the fused launches are batched
        if isinstance(batch, bool) or int(batch) != batch or int(batch) < 1:
            raise InputError(f"must be a positive integer, got {batch!r}", field="batch")
        self.batch = Bt = int(batch)
        self.group_argmin = group_argmin  # fused_raster_launch's default (None: on GPUs)
        self._batch_defines = {"CLPFPSO_BATCH": 1} if Bt > 1 else {}
        # one body and one rig block per sequence (a batched tracker's subjects and rigs: set_body / set_cameras
        # with seq); the un-batched launches read block 0
        self.bodies, self.rigs = [body] * Bt, [cams] * Bt
        self._d_body = dev_.to_device(np.ascontiguousarray(np.tile(body.packed(), Bt), dtype=np.float32),
                                      read_only=True)
        cam_block = self._camera_block(cams)
        self._d_cams = dev_.to_device(np.ascontiguousarray(np.tile(cam_block, (Bt, 1))), read_only=True)
        self._d_states = dev_.empty(mp * N_DOF * 4)
        self._d_rec = dev_.empty(Bt * mp * self.ncam * REC_FLOATS * 4)
        self._d_fcam = dev_.empty(Bt * mp * self.ncam * 4)
        self._d_fit = dev_.empty(mp * 4)
        self._d_sil = dev_.empty(Bt * self.ncam * self.sil_planes * self.nwords * W * 4)
        self.colour_models = [None] * Bt  # set_colour_model
        if self.colour:  # the colour planes are made on the device from the classes (colour.cl), per frame
            self._k_planes = dev_.kernel(COLOUR_FILES, "colour_planes", {"COLOUR_PLANES": self.sil_planes - 1,
                                                                         "COLOUR_NBINS": COLOUR_NBINS})
            # each block's classes (valid ones before any frame: zeros) and plane bits (all set: f3 = 1)
            self._d_bins = dev_.to_device(np.zeros(Bt * self.ncam * H * W, np.uint16))
            self._d_ctable = dev_.to_device(np.full(Bt * COLOUR_NBINS, 0xFFFFFFFF, np.uint32))
            self._planes = Launch(dev_, self._k_planes, "colour_planes", (W, self.nwords, self.ncam), None,
                                  self._d_bins, self._d_ctable, np.int32(W), np.int32(H), np.int32(self.nwords),
                                  np.int32(self.ncam), np.int32(0), np.int32(1), self._d_sil,
                                  names=("bins", "table", "W", "H", "nwords", "ncam", "first", "count",
                                         "silbits"))
        self._d_edt = dev_.empty(Bt * self.ncam * W * self.nwords * 32 * 4)
        self._d_silarea = dev_.empty(Bt * self.ncam * 4)
        self.camera_weights = np.ones(self.ncam, np.float32)
        self._d_camw = dev_.to_device(self.camera_weights)
        self._d_dummy = dev_.empty(4)  # the unused buffer arguments of a fused raster epilogue
        self.silhouette_area = None  # (ncam,) int64 once an observation is set

        # launches (clpfpso.launch): arguments set once; the particle count and buffers re-set when they change
        # projection work-groups: 64 items on GPUs; 4 on CPUs, where PoCL runs a group's items as one loop on
        # one core and 300 particles in groups of 64 gave 5 groups to 2 cores (one core did 3: ~1.2x the
        # time of even groups, bench/fused.py)
        self._project_ls = 64 if dev_.is_gpu else 4
        if dev_.max_work_group_size < self._project_ls:
            self._project_ls = None
        self._project = Launch(dev_, self._k_project, "fitness_project", 64, self._project_ls, self._d_states,
                               np.uint32(0), self._d_body, self._d_cams, np.uint32(self.ncam), self._d_rec,
                               names=("states", "n", "body", "cams", "ncam", "rec"))
        raster_args = (self._d_rec, self._d_sil, self._d_edt, self._d_silarea, np.uint32(self.ncam),
                       np.float32(self.w1), np.float32(self.w2), np.float32(self.balance), np.float32(self.w3),
                       self._d_fcam)
        raster_names = ("rec", "silbits", "edp", "silarea", "ncam", "w1", "w2", "balance", "w3", "fcam")
        assert raster_names.index("fcam") == RASTER_OUT_ARG
        ri = self._raster_items
        self._raster = Launch(dev_, self._k_raster, "fitness_raster", ri, ri, *raster_args, names=raster_names)
        self._raster_pc = Launch(dev_, self._k_raster_pc, "fitness_raster", ri, ri, *raster_args,
                                 names=raster_names)
        self._combine_ls = 64 if dev_.max_work_group_size >= 64 else 1
        self._combine = Launch(dev_, self._k_combine_ext, "fitness_combine", self._combine_ls, self._combine_ls,
                               self._d_fcam, np.uint32(0), np.uint32(self.ncam), np.float32(1.0 / self.mean_over),
                               self._d_camw, self._d_fit, names=("fcam", "n", "ncam", "scale", "camw", "fitness"))
        self._has_obs = False
        self.last_events: tuple = ()  # events of the last enqueue / enqueue_per_camera (profiling)

    # ----- helpers -----------------------------------------------------------------------------------------
    @staticmethod
    def _weight(w, field):
        try:
            v = float(w)
        except (TypeError, ValueError):
            raise InputError(f"must be a number, got {w!r}", field=field) from None
        if not (math.isfinite(v) and v >= 0.0):
            raise InputError(f"must be finite and >= 0, got {w!r}", field=field)
        return v

    def _check_n(self, n: int) -> int:
        n = int(n)
        if n < 0 or n > self.max_particles:
            raise InputError(f"n = {n} is outside 0..max_particles ({self.max_particles})", field="n")
        return n

    def _need_obs(self):
        if not self._has_obs:
            raise RuntimeError("FitnessEvaluator: call set_observation() before evaluating")

    def _raster_global(self, n: int) -> int:
        """The global size of a raster launch for ``n`` particles: ``_raster_items`` per (particle, camera)."""
        return n * self.ncam * self._raster_items

    def _launch_raster(self, launch: Launch, n: int, wait_for):
        return launch(wait_for, gsize=self._raster_global(n))

    def _project_items(self, n: int) -> int:
        """The global size of a projection launch for ``n`` particles: one item per (particle, camera) or per
        particle (:attr:`project_per_camera`), in whole groups of ``_project_ls``."""
        return cover(n * self.ncam if self.project_per_camera else n, self._project_ls or 64)

    def _launch_project(self, n: int, wait_for):
        self._project.set("n", n)
        return self._project(wait_for, gsize=self._project_items(n))

    def _launch_combine(self, n: int, wait_for):
        self._combine.set("n", n)
        return self._combine(wait_for, gsize=cover(n, self._combine_ls))

    # ----- body --------------------------------------------------------------------------------------------
    def set_body(self, body, seq: int | None = None) -> None:
        """Use ``body`` (a :class:`clpfpso.body.BodyModel`) from the next enqueue on: its packed block is
        copied into the existing device buffer, so the kernels' arguments stay bound.  In-order queue: work
        enqueued before this call still sees the old body.  Used to search body shapes (clpfpso.shape).
        ``seq``: only sequence s's block of a batched evaluator (its own subject); None: every block."""
        block = np.ascontiguousarray(body.packed(), dtype=np.float32)
        per = self._d_body.size // 4 // self.batch
        if block.shape != (per,):
            raise InputError(f"body block has {block.size} floats, the evaluator holds {per}", field="body")
        for s in self._write_blocks(self._d_body, block, seq):
            self.bodies[s] = body
        self.body = self.bodies[0]

    def set_cameras(self, cameras, seq: int | None = None) -> None:
        """Use the rig ``cameras`` (as many as the evaluator's, each within the working canvas) from the next
        enqueue on, for sequence ``seq``'s block of a batched evaluator (another trial's calibration) or, with
        None, for all; the kernels' arguments stay bound.  Only the fused launches read blocks other than 0."""
        cams = list(cameras)
        if len(cams) != self.ncam:
            raise InputError(f"{len(cams)} cameras for an evaluator of {self.ncam}", field="cameras")
        _check_on_canvas(cams, self.width, self.height)
        for s in self._write_blocks(self._d_cams, self._camera_block(cams), seq):
            self.rigs[s] = cams
        self.cameras = self.rigs[0]

    def _write_blocks(self, buf, block: np.ndarray, seq) -> list[int]:
        """Copy ``block`` (one sequence's) into sequence ``seq``'s block of ``buf``, or every block with None;
        returns the sequences written.  Blocking: the host array is a temporary."""
        if seq is None:
            seqs = list(range(self.batch))
        elif isinstance(seq, bool) or int(seq) != seq or not 0 <= int(seq) < self.batch:
            raise InputError(f"seq must be in 0..{self.batch - 1}, got {seq!r}", field="seq")
        else:
            seqs = [int(seq)]
        data = np.ascontiguousarray(np.concatenate([block] * len(seqs)))
        cl.enqueue_copy(self.dev.queue, buf, data, is_blocking=True, dst_offset=seqs[0] * block.nbytes)
        return seqs

    @staticmethod
    def _camera_block(cams) -> np.ndarray:
        block = np.stack([np.asarray(c.packed(), dtype=np.float32) for c in cams])
        if block.shape[1] != CAMERA_FLOATS:
            raise InputError(f"camera blocks have {block.shape[1]} floats, fitness_project.cl reads "
                             f"{CAMERA_FLOATS}", field="cameras")
        return np.ascontiguousarray(block)

    def set_camera_weights(self, weights) -> None:
        """Per-camera weights ``(ncam,)`` (finite, >= 0) of the combined fitness from the next enqueue on:
        ``f = sum_c w_c f_cam / mean_over``.  All 1 (the default) is the plain mean; trackers lower a camera
        whose view explains the subject much worse than the others (an occlusion, a bad silhouette)."""
        w = np.asarray(weights, dtype=np.float32).reshape(-1)
        if w.shape != (self.ncam,) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise InputError(f"camera weights must be {self.ncam} finite values >= 0, got {weights!r}",
                             field="camera_weights")
        self.camera_weights = w
        cl.enqueue_copy(self.dev.queue, self._d_camw, w, is_blocking=True)

    # ----- observation -------------------------------------------------------------------------------------
    def set_observation(self, obs, seq: int = 0, *, planes: bool = True) -> None:
        """Upload one frame: ``obs.silhouettes`` ``(C, H, W)`` (non-zero = person) and ``obs.edge_dist``
        ``(C, H, W)`` float in [0, 1], at the working size (an :class:`clpfpso.observe.Observation`, or a
        ``(silhouettes, edge_dist)`` tuple); this evaluator uses cameras ``camera_index`` of them.
        Silhouettes are packed to per-column bitmasks and the edge maps to per-word prefix sums
        (:func:`edge_prefix`) on the host, and the silhouette areas are counted once.  ``seq``: the sequence's
        block of a batched evaluator (``batch`` > 1; its fused launches read sequence s's block).  With the
        colour term the colour planes are made on the device (colour.cl, one launch); ``planes=False`` leaves
        them to :meth:`make_colour_planes` (a batch makes every block's in one launch)."""
        sil = np.asarray(getattr(obs, "silhouettes", None) if not isinstance(obs, tuple) else obs[0])
        edt = np.asarray(getattr(obs, "edge_dist", None) if not isinstance(obs, tuple) else obs[1])
        W, H = self.width, self.height
        need = max(self.camera_index) + 1
        for name, a in (("silhouettes", sil), ("edge_dist", edt)):
            if a.ndim != 3 or a.shape[1:] != (H, W) or a.shape[0] < need:
                raise InputError(f"expected shape (>= {need}, {H}, {W}) (cameras, height, width), got "
                                 f"{a.shape}", field=name)
            if a.dtype.kind not in "biuf":
                raise InputError(f"expected numbers, got dtype {a.dtype}", field=name)
        sil = sil[self.camera_index]
        edt = np.asarray(edt[self.camera_index], dtype=np.float32)
        if not np.all(np.isfinite(edt)) or edt.min() < 0.0 or edt.max() > 1.0:
            raise InputError("must be finite and within [0, 1] (normalised edge distance)", field="edge_dist")
        if not 0 <= int(seq) < self.batch:
            raise InputError(f"seq must be in 0..{self.batch - 1}, got {seq}", field="seq")
        bits = np.ascontiguousarray(pack_columns(sil))
        s = int(seq)
        colour = self._colour_inputs(obs, s) if self.colour else None  # checked before anything is uploaded
        self.silhouette_area = np.count_nonzero(sil.reshape(self.ncam, -1), axis=1).astype(np.int64)
        q = self.dev.queue
        edp = edge_prefix(edt)
        area = self.silhouette_area.astype(np.float32)
        cam_words = self.sil_planes * self.nwords * self.width  # one camera's planes
        if self.colour:  # plane 0 of each camera, then its colour planes from the classes on the device
            for c in range(self.ncam):
                cl.enqueue_copy(q, self._d_sil, bits[c], dst_offset=((s * self.ncam + c) * cam_words) * 4)
            bins, table = colour
            if bins is not None:
                cl.enqueue_copy(q, self._d_bins, bins, dst_offset=s * bins.nbytes)
            cl.enqueue_copy(q, self._d_ctable, table, dst_offset=s * table.nbytes)
            if planes:
                self.make_colour_planes(s, 1)
        else:
            cl.enqueue_copy(q, self._d_sil, bits, dst_offset=s * bits.nbytes)
        cl.enqueue_copy(q, self._d_edt, edp, dst_offset=s * edp.nbytes)
        cl.enqueue_copy(q, self._d_silarea, area, dst_offset=s * area.nbytes)
        self._has_obs = True

    def make_colour_planes(self, first: int = 0, count: int | None = None) -> None:
        """The colour planes of sequence blocks ``first .. first + count - 1`` (None: to the last) from their
        uploaded silhouettes, classes and plane bits, in one launch (colour.cl); nothing without the colour
        term."""
        if not self.colour:
            return
        n = self.batch - int(first) if count is None else int(count)
        if not (0 <= int(first) and n >= 1 and int(first) + n <= self.batch):
            raise InputError(f"blocks {first}..{int(first) + n - 1} are not within 0..{self.batch - 1}", field="seq")
        self._planes.set("first", int(first))
        self._planes.set("count", n)
        self._planes(gsize=(self.width, self.nwords, n * self.ncam))

    def set_colour_model(self, model, seq: int | None = None) -> None:
        """The colour model (:class:`clpfpso.appearance.ColourModel`) of the colour term, read by the next
        :meth:`set_observation` on (of sequence ``seq``'s block; None: every block).  None: no model, the term
        is 1 for every pose."""
        from clpfpso.appearance import ColourModel
        if not self.colour:
            raise InputError("this evaluator has no colour term (w3 = 0)", field="w3")
        if model is not None and not isinstance(model, ColourModel):
            raise InputError(f"expected a clpfpso.appearance.ColourModel, got {type(model).__name__}",
                             field="colour_model")
        seqs = range(self.batch) if seq is None else [int(seq)]
        for s in seqs:
            if not 0 <= s < self.batch:
                raise InputError(f"seq must be in 0..{self.batch - 1}, got {s}", field="seq")
            self.colour_models[s] = model

    def _colour_inputs(self, obs, seq: int):
        """``(classes, table)`` of the colour planes of ``obs`` (colour.cl; twin reference.colour_planes):
        the classes ``(ncam, H, W)`` uint16 of this evaluator's cameras and the model's plane bits
        (:attr:`clpfpso.appearance.ColourModel.plane_bits`); without a model (or with a neutral one) every bit
        set, so every plane is the silhouette (f3 = 1), and no classes needed (None: the buffer keeps valid
        classes of an earlier frame or zeros)."""
        model = self.colour_models[seq]
        if model is None or model.neutral_levels:  # every level at the top: no colour classes needed
            return None, np.full(COLOUR_NBINS, 0xFFFFFFFF, np.uint32)
        bins = None if isinstance(obs, tuple) else getattr(obs, "colour_bins", None)
        if bins is None:
            raise InputError("the colour term (w3 > 0) needs observations with colour_bins (colour frames); "
                             "this one has none", field="colour_bins")
        bins = np.asarray(bins)
        if bins.ndim != 3 or bins.shape[1:] != (self.height, self.width) or bins.shape[0] <= max(self.camera_index):
            raise InputError(f"expected shape (>= {max(self.camera_index) + 1}, {self.height}, {self.width}), got "
                             f"{bins.shape}", field="colour_bins")
        if bins.dtype.kind not in "iu":
            raise InputError(f"colour classes must be integers, got {bins.dtype}", field="colour_bins")
        bins = bins[self.camera_index]
        if bins.size and (int(bins.max()) >= COLOUR_NBINS or int(bins.min()) < 0):
            raise InputError(f"colour classes must be in 0..{COLOUR_NBINS - 1}, got {int(bins.min())}.."
                             f"{int(bins.max())}", field="colour_bins")
        return np.ascontiguousarray(bins, np.uint16), model.plane_bits

    # ----- device API --------------------------------------------------------------------------------------
    def enqueue(self, states_buf, n: int, out_fitness_buf, wait_for=None):
        """Fitness of the ``n`` states in ``states_buf`` (``(n, 26)`` float32) into ``out_fitness_buf``
        (``(n,)`` float32).  Three launches on ``dev.queue``; returns the last event."""
        n = self._check_n(n)
        self._need_obs()
        if n == 0:
            return cl.enqueue_marker(self.dev.queue, wait_for=wait_for)
        self._project.rebind("states", states_buf)
        self._combine.rebind("fitness", out_fitness_buf)
        e1 = self._launch_project(n, wait_for)
        e2 = self._launch_raster(self._raster, n, [e1])
        e3 = self._launch_combine(n, [e2])
        self.last_events = (e1, e2, e3)
        return e3

    def enqueue_per_camera(self, states_buf, n: int, out_buf, wait_for=None):
        """Per-camera fitness ``f_cam`` of the ``n`` states into ``out_buf`` (``(n, ncam)`` float32)."""
        n = self._check_n(n)
        self._need_obs()
        if n == 0:
            return cl.enqueue_marker(self.dev.queue, wait_for=wait_for)
        self._project.rebind("states", states_buf)
        self._raster_pc.rebind("fcam", out_buf)
        e1 = self._launch_project(n, wait_for)
        e2 = self._launch_raster(self._raster_pc, n, [e1])
        self.last_events = (e1, e2)
        return e2

    def enqueue_raster(self, records_buf, n: int, out_per_camera_buf, wait_for=None):
        """Raster stage only, for trackers that write the records themselves with ``project_particle``
        (``(n, ncam, REC_FLOATS)`` float32, program defines :attr:`project_defines`) -> ``(n, ncam)``."""
        n = self._check_n(n)
        self._need_obs()
        if n == 0:
            return cl.enqueue_marker(self.dev.queue, wait_for=wait_for)
        k = self._raster_pc
        k.rebind("rec", records_buf)
        k.rebind("fcam", out_per_camera_buf)
        e = self._launch_raster(k, n, wait_for)
        k.rebind("rec", self._d_rec)
        return e

    def enqueue_combine(self, per_camera_buf, n: int, out_fitness_buf, wait_for=None):
        """``out[p] = sum_c w_c per_camera[p, c] / mean_over`` for ``p < n`` (w: the camera weights)."""
        n = self._check_n(n)
        if n == 0:
            return cl.enqueue_marker(self.dev.queue, wait_for=wait_for)
        k = self._combine
        k.rebind("fcam", per_camera_buf)
        k.rebind("fitness", out_fitness_buf)
        e = self._launch_combine(n, wait_for)
        k.rebind("fcam", self._d_fcam)
        return e

    # ----- fused launches (the trackers' two-launch iterations, clpfpso.trackers.base) -------------------------
    def fused_kernel(self, files, name: str, defines=None):
        """Kernel ``name`` of a program over ``files`` (fused.cl or a file that requires it) built with this
        evaluator's projection defines, so that it writes the records :meth:`fused_raster_launch` reads, and
        ``defines``."""
        return self.dev.kernel(tuple(files), name, dict(self._size_defines,
                                                        FUSED_PER_CAMERA=int(self.project_per_camera),
                                                        **self._batch_defines, **(defines or {})))

    @property
    def fused_buffers(self) -> dict:
        """This evaluator's device buffers for kernels fused with it: ``body``, ``cams`` (the arguments after a
        fused move's own), ``rec`` (the records) and ``fcam`` (the per-camera fitness the fused raster writes,
        ``(n, ncam)`` per sequence for a launch over n particles)."""
        return {"body": self._d_body, "cams": self._d_cams, "rec": self._d_rec, "fcam": self._d_fcam}

    def fused_project_launch(self, name: str, n: int, *args, names, files=FUSED_PROJECT_FILES,
                             defines=None) -> Launch:
        """A launch of fused.cl kernel ``name`` (a particle move fused with the projection; or of a kernel of
        ``files`` built as :meth:`fused_kernel`) for ``n`` particles: its arguments are ``args`` (``names``),
        then this evaluator's body, cameras and records.  One work-item per (particle, camera) or per particle
        as :attr:`project_per_camera` (the raster of :meth:`fused_raster_launch` reads the same records)."""
        n = self._check_n(n)
        k = self.fused_kernel(files, name, defines)
        return Launch(self.dev, k, name, *self._grid(self._project_items(n), self._project_ls),
                      *args, self._d_body, self._d_cams, np.uint32(self.ncam), self._d_rec,
                      names=tuple(names) + ("body", "cams", "ncam", "rec"))

    def fused_raster_launch(self, epilogue: str, n: int, *, counts, f_out, xs=None, pbest=None, pbest_f=None,
                            gbest_idx=None, gbest_f=None, swarm_size: int = 1, lw=None, beta: float = 0.0,
                            lw_mode: int = 0, accumulate: bool = False, select=None,
                            group_argmin: bool | None = None, label: str | None = None) -> Launch:
        """The raster of the ``n`` particles' records with raster.cl's fused epilogue ``epilogue``
        (:data:`EPILOGUES`): the last camera group of each particle combines its cameras (the bits of
        :meth:`enqueue_combine`) into ``f_out`` and then, for ``"pbest"``, updates the p_best of the states
        ``xs`` and, the last particle of each swarm (``swarm_size`` consecutive particles), the swarm's g_best
        (``gbest_idx``, ``gbest_f``, segmented_argmin's rule); for ``"logw"`` the log-weights ``lw`` (trackers.cl
        log_weights with ``beta``, ``lw_mode``, ``accumulate``).  ``select = (nswarm, est_buf)`` (``"pbest"``
        only): the group that finishes the last swarm also writes the estimate record (trackers.cl select_best)
        into ``est_buf``.  ``counts``: ``n + nswarm + 1`` uint32 zeros, reset by the kernel after use.  Needs
        an observation (:meth:`set_observation`) before it runs.  ``group_argmin``: the swarm's arg-min by
        the whole work-group (default on GPUs) or by its work-item 0 (default elsewhere); the same answer."""
        n = self._check_n(n)
        mode = EPILOGUES[epilogue]
        # the swarm's arg-min by the whole group on GPUs, by work-item 0 on CPUs: PoCL (2-core Xeon, PF-PSO
        # 300x10, contended) ran the raster with the group-wide version ~1.6x slower than the plain raster
        k = self.dev.kernel(FUSED_RASTER_FILES, "fitness_raster",
                            dict(self._raster_defines, FIT_EPILOGUE=mode,
                                 FIT_GROUP_ARGMIN=int(self._group_argmin(group_argmin)),
                                 **self._batch_defines))
        def buf(b):
            return self._d_dummy if b is None else b
        return Launch(self.dev, k, "fitness_raster", *self._grid(self._raster_global(n), self._raster_items),
                      self._d_rec, self._d_sil, self._d_edt, self._d_silarea, np.uint32(self.ncam),
                      np.float32(self.w1), np.float32(self.w2), np.float32(self.balance), np.float32(self.w3),
                      self._d_fcam, self._d_camw, np.float32(1.0 / self.mean_over), counts, f_out, buf(xs), buf(pbest),
                      buf(pbest_f), buf(gbest_idx), buf(gbest_f), np.uint32(swarm_size), np.uint32(n), buf(lw),
                      np.float32(beta), np.int32(lw_mode), np.int32(bool(accumulate)),
                      np.uint32(select[0] if select else 0), buf(select[1] if select else None),
                      label=label or f"fitness_raster+{epilogue}")

    def _group_argmin(self, group_argmin) -> bool:
        if self.serial:  # a serial raster's group is its one work-item
            return False
        if group_argmin is not None:
            return bool(group_argmin)
        return self.dev.is_gpu if self.group_argmin is None else bool(self.group_argmin)

    def _grid(self, gsize: int, lsize):
        return batched(gsize, lsize, self.batch)

    @property
    def project_defines(self) -> dict:
        """The -D defines a fused program needs for ``project_particle`` (list PROJECT_FILES before the
        caller's file); the camera block is ``camera_blocks``, the body block ``body.packed()``."""
        return dict(self._size_defines)

    @property
    def combine_weights(self):
        """``(camw buffer, scale)`` of the combined fitness ``scale * sum_c camw[c] f_cam[c]`` (raster.cl
        fit_combine; scale = 1 / mean_over): for kernels that combine per-camera fitness themselves."""
        return self._d_camw, 1.0 / self.mean_over

    @property
    def camera_blocks(self) -> np.ndarray:
        """``(ncam, 32)`` float32 camera blocks in this evaluator's order (the ``cams`` argument)."""
        return np.stack([np.asarray(c.packed(), dtype=np.float32) for c in self.cameras])

    # ----- host API ----------------------------------------------------------------------------------------
    def _as_states(self, states) -> np.ndarray:
        x = np.asarray(states, dtype=np.float32)
        if x.ndim == 1:
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != N_DOF:
            raise InputError(f"states must have shape (n, {N_DOF}), got {np.shape(states)}", field="states")
        return np.ascontiguousarray(x)

    def _per_chunk(self, states, row_shape: tuple, out_buf, enqueue) -> np.ndarray:
        """Host API driver: upload ``states`` in chunks of ``max_particles``, run ``enqueue(m) -> event``
        (which writes ``out_buf``), read ``out_buf`` back into ``(n, *row_shape)`` float32."""
        x = self._as_states(states)
        out = np.empty((x.shape[0],) + row_shape, dtype=np.float32)
        q = self.dev.queue
        for i in range(0, x.shape[0], self.max_particles):
            xc = x[i:i + self.max_particles]
            m = xc.shape[0]
            cl.enqueue_copy(q, self._d_states, xc)
            e = enqueue(m)
            cl.enqueue_copy(q, out[i:i + m], out_buf, wait_for=[e])
        return out

    def evaluate(self, states) -> np.ndarray:
        """Fitness ``(n,)`` float32 of ``(n, 26)`` states (lower is better; in [0, 1])."""
        return self._per_chunk(states, (), self._d_fit, lambda m: self.enqueue(self._d_states, m, self._d_fit))

    def evaluate_per_camera(self, states) -> np.ndarray:
        """Per-camera fitness ``f_cam`` ``(n, ncam)`` float32."""
        return self._per_chunk(states, (self.ncam,), self._d_fcam,
                               lambda m: self.enqueue_per_camera(self._d_states, m, self._d_fcam))

    def records(self, states) -> np.ndarray:
        """The projection records ``(n, ncam, REC_FLOATS)`` float32 (layout in fitness_project.cl)."""
        def project(m):
            self._project.rebind("states", self._d_states)
            return self._launch_project(m, None)
        return self._per_chunk(states, (self.ncam, REC_FLOATS), self._d_rec, project)

    def _debug(self, states=None, records=None, batch: int = 64) -> dict:
        """Run the debug raster variant (terms + painted and outline masks) on states or on given records."""
        self._need_obs()
        dev, q, W, H, C = self.dev, self.dev.queue, self.width, self.height, self.ncam
        if records is None:
            records = self.records(states)
        rec = np.ascontiguousarray(records, dtype=np.float32).reshape(-1, C, REC_FLOATS)
        n = rec.shape[0]
        defines = dict(self._raster_defines, FIT_TERMS=1, FIT_RENDER=1)
        k = dev.kernel(RASTER_FILES, "fitness_raster", defines)
        ranked = bool(CONTOURS[self.contours]) or self.colour
        out = {"fcam": np.empty((n, C), np.float32), "terms": np.empty((n, C, N_TERMS), np.float32),
               "masks": np.empty((n, C, H, W), np.uint8), "outlines": np.empty((n, C, H, W), np.uint8)}
        if ranked:
            out["ranks"] = np.empty((n, C, H, W), np.int8)
        for i in range(0, n, batch):
            m = min(batch, n - i)
            words = m * C * self.nwords * W
            d_rec = dev.to_device(rec[i:i + m], read_only=True)
            d_f, d_t = dev.empty(m * C * 4), dev.empty(m * C * N_TERMS * 4)
            d_m, d_o = dev.empty(words * 4), dev.empty(words * 4)
            zero = np.zeros(1, np.uint32)
            cl.enqueue_fill_buffer(q, d_m, zero, 0, words * 4)
            cl.enqueue_fill_buffer(q, d_o, zero, 0, words * 4)
            extra = ()
            if ranked:
                d_r = dev.empty(RANK_BITS * words * 4)
                cl.enqueue_fill_buffer(q, d_r, zero, 0, RANK_BITS * words * 4)
                extra = (d_r,)
            launch = Launch(dev, k, "fitness_raster", self._raster_global(m), self._raster_items, d_rec,
                            self._d_sil, self._d_edt, self._d_silarea, np.uint32(C), np.float32(self.w1),
                            np.float32(self.w2), np.float32(self.balance), np.float32(self.w3), d_f, d_t, d_m,
                            d_o, *extra,
                            label="fitness_raster_debug")
            e = launch()
            out["fcam"][i:i + m] = dev.from_device(d_f, (m, C), np.float32, wait_for=[e])
            out["terms"][i:i + m] = dev.from_device(d_t, (m, C, N_TERMS), np.float32)
            out["masks"][i:i + m] = unpack_columns(dev.from_device(d_m, (m, C, self.nwords, W), np.uint32), H)
            out["outlines"][i:i + m] = unpack_columns(dev.from_device(d_o, (m, C, self.nwords, W), np.uint32), H)
            if ranked:  # rank of the front-most trapezoid per pixel, -1 off the model
                planes = unpack_columns(dev.from_device(d_r, (m, C, RANK_BITS, self.nwords, W), np.uint32), H)
                rank = sum(planes[:, :, b].astype(np.int8) << b for b in range(RANK_BITS))
                out["ranks"][i:i + m] = np.where(out["masks"][i:i + m] != 0, rank, -1)
        return out

    def render(self, states, outline: bool = False) -> np.ndarray:
        """Model masks ``(n, ncam, H, W)`` uint8 in {0, 1} as the raster kernel paints them (debug kernel;
        needs an observation only because it shares the fitness kernel); ``outline=True`` gives the outline
        pixels instead."""
        d = self._debug(states)
        return d["outlines"] if outline else d["masks"]

    def ranks(self, states) -> np.ndarray:
        """Rank (0 = nearest, in the record's front-to-back order) of each pixel's front-most trapezoid ``(n,
        ncam, H, W)`` int8, -1 off the model, as the raster kernel labels them (internal contours or the colour
        term only)."""
        if not CONTOURS[self.contours] and not self.colour:
            raise RuntimeError("FitnessEvaluator.ranks: only with contours='internal' or 'internal_nonadjacent' "
                               "or the colour term (w3 > 0)")
        return self._debug(states)["ranks"]

    def terms(self, states) -> dict:
        """The raw per-camera terms ``(n, ncam)``: ``area`` |M|, ``overlap`` |M & S|, ``outline`` |O| (int64),
        ``edge`` (sum of edge_dist over O, float64), ``colour`` (the colour term's level sum over M & S, int64;
        0 without it) and ``fcam`` (float32)."""
        d = self._debug(states)
        t = d["terms"].astype(np.float64)
        return {"area": t[..., 0].astype(np.int64), "overlap": t[..., 1].astype(np.int64),
                "outline": t[..., 2].astype(np.int64), "edge": t[..., 3], "colour": t[..., 4].astype(np.int64),
                "fcam": d["fcam"]}

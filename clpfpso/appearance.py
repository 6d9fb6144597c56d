"""The colour cue: which body part a pixel's colour says it shows (the fitness's third term, ``w3``).

Silhouettes and edges say where the person is, not which part is where: an arm held in front of the torso, or
legs under a skirt, fit the silhouette in many poses.  The person's colours do tell parts apart (a shirt and
trousers, bare forearms and a face, a skirt over tights), and they stay the same through a sequence.  So:

* **Colour classes** (:func:`colour_bins`): every working-resolution pixel gets one of :data:`NBINS` classes of
  CIE Lab, coarse in lightness (:data:`L_BINS`, shading changes it most) and finer in the two chroma axes
  (:data:`AB_BINS` each).  The observer computes them per frame (``Observation.colour_bins``), at the
  background's light: the frame's Lab is divided back by the light gain the background subtraction measures
  (:func:`relit_lab`), so a lighting change or a camera's auto-exposure leaves the classes as they were.
* **Part groups** (:data:`GROUPS`): the 11 segments and the skirt panel in 8 groups; a left and a right limb
  share a group (they are dressed alike, so colour cannot tell them apart, and pretending it could would
  pull limbs to the wrong side).
* **Colour model** (:class:`ColourModel`, learned once by :func:`learn` from the start frame and the start
  pose): a histogram of colour classes per group over the pixels of the start pose's visible parts inside
  the silhouette (off each part's border, where the cones and the person disagree most), and from it each
  group's likelihood ``P(class | group)`` relative to the likeliest group's for that class, quantised to
  ``LEVELS`` levels (``levels``, ``(8, NBINS)`` uint8 in 0..LEVELS): ``LEVELS`` where the group shows that
  colour as much as any group does, 0 where it never showed a colour that other parts did; a class no part
  showed is at the top level for every group (no evidence).  A group with fewer than :data:`MIN_PIXELS`
  pixels at the start (hidden, or the skirt panel of a body without one) is left out and takes the top level
  for every class: "some part of this person", neither favoured nor excluded.
* **Term** (raster.cl ``FIT_COLOUR``; oracle :func:`clpfpso.reference.fitness_colour`): over the model pixels
  inside the silhouette, each labelled with its front-most part, the mean of ``levels[group, class] /
  LEVELS``: ``f3`` in [0, 1], 1 when every visible part shows only colours it showed at the start.
  ``f_cam = 1 - f1^w1 f2^w2 f3^w3``.  On the device the levels arrive as bit planes ``levels[g, class] > j``
  for ``j < LEVELS``, already and-ed with the silhouette (made on the device from the classes and
  :attr:`ColourModel.plane_bits` by colour.cl; twin :func:`clpfpso.reference.colour_planes`), so the kernel
  sums popcounts.

The model is learned from the start pose and never updated: a model that followed the estimates would learn
the tracker's mistakes.  Measured (bench/colour_cue.py, the estimates of PF-PSO without the term on the
dressed test set, seed 0, bench/results/colour-cue-s19-*): at the frames where they are over 50 mm off, the
truth scores better at 16 of 172 frames without the term, at 99 with ``w3 = 1`` and 118 with ``w3 = 2``
(none of the run's: a dress, long sleeves and long hair leave every part one colour).
"""
from __future__ import annotations

import cv2
import numpy as np

from .errors import InputError
from .layout import FIT_COLOUR_GROUPS

#: part groups (index = group id); segments clpfpso.body.SEGMENT_NAMES, then the skirt panel slot
GROUPS = ("pelvis", "torso", "head", "upper_arms", "forearms", "thighs", "shins", "skirt")
#: group of each trapezoid slot: the 11 segments (pelvis, torso, head, luarm, llarm, ruarm, rlarm, luleg,
#: llleg, ruleg, rlleg) and the skirt panel (raster.cl FIT_SEG_GROUP; tests/test_appearance.py checks)
SEGMENT_GROUP = (0, 1, 2, 3, 4, 3, 4, 5, 6, 5, 6, 7)
NGROUPS = FIT_COLOUR_GROUPS
assert len(GROUPS) == NGROUPS and max(SEGMENT_GROUP) == NGROUPS - 1
#: colour classes: L_BINS lightness x AB_BINS x AB_BINS chroma bins of OpenCV's 8-bit Lab
L_BINS, AB_BINS = 4, 12
NBINS = L_BINS * AB_BINS * AB_BINS
#: quantisation of the relative likelihoods: raster.cl FIT_COLOUR (bit planes per group; NGROUPS * LEVELS = 32, one
#: word per pixel of ColourModel.plane_bits)
LEVELS = 4
assert NGROUPS * LEVELS == 32
#: a group needs this many start-frame pixels (all cameras) for its own histogram
MIN_PIXELS = 20
#: Dirichlet pseudo-count of every histogram, spread evenly over the classes: an unseen class has a small
#: likelihood; kept to a few pixels in all (one per class, 576, held a part of a few hundred pixels to half
#: its likelihood, so small parts' own colours came out below the large parts')
PRIOR_PIXELS = 5.0
PRIOR_COUNT = PRIOR_PIXELS / NBINS


def colour_bins(image: np.ndarray, gain: float = 1.0) -> np.ndarray:
    """Colour classes ``(H, W)`` uint16 in ``0..NBINS-1`` of a BGR (or grey) uint8 image.  Grey images give
    the lightness classes only (a and b at their neutral bins).  ``gain``: the frame's light relative to the
    background's (the observer's ``median((f_L + 1) / (b_L + 1))``); the lightness is taken back to the
    background's light (:func:`relit_lab`) before it is binned, so a global change of light (a cloud, a
    camera's auto-exposure) leaves the classes, and the colour model learned at the first frame, nearly as they
    were."""
    a = np.asarray(image)
    if a.dtype != np.uint8 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (1, 3)):
        raise InputError(f"expected an (H, W) or (H, W, 3) uint8 image, got {a.shape} {a.dtype}", field="image")
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim == 2:
        a = cv2.cvtColor(a, cv2.COLOR_GRAY2BGR)
    return lab_classes(*relit_lab(*cv2.split(cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_BGR2LAB)), gain))


def relit_lab(L, a, b, gain: float):
    """8-bit Lab planes taken back to the background's light: ``L' = rint((L + 1) / gain - 1)``, ``a' =
    rint((a - 128) / gain + 128)``, ``b'`` alike, clipped to 0..255, in float32 (observe.cl obs_colour_bins
    computes the same); the planes themselves for a gain of 1.  Why the chroma too: light scaled by k scales
    every cube root of Lab by k^(1/3), so L (nearly), a and b scale alike, and the observer's gain measures that
    factor on L."""
    g = np.float32(gain)
    if not np.isfinite(g) or g <= 0:
        raise InputError(f"gain must be a positive number, got {gain!r}", field="gain")
    planes = [np.asarray(p, np.uint8) for p in (L, a, b)]
    if g == 1:
        return tuple(planes)
    one, mid = np.float32(1), np.float32(128)
    out = [(planes[0].astype(np.float32) + one) / g - one] + [(p.astype(np.float32) - mid) / g + mid
                                                              for p in planes[1:]]
    return tuple(np.clip(np.rint(v), 0, 255).astype(np.uint8) for v in out)


def lab_classes(L, a, b) -> np.ndarray:
    """Colour classes (uint16) of 8-bit Lab planes (OpenCV's scaling: L * 255/100, a + 128, b + 128; integers
    0..255): ``(L L_BINS // 256 * AB_BINS + a AB_BINS // 256) * AB_BINS + b AB_BINS // 256`` (observe.cl
    obs_colour_bins computes the same on the device)."""
    out = np.take(_L_CLASS, np.asarray(L, np.uint8))  # table lookups: ~3x faster than the integer arithmetic
    out += np.take(_A_CLASS, np.asarray(a, np.uint8))
    out += np.take(_B_CLASS, np.asarray(b, np.uint8))
    return out


# per-channel parts of the class index ((L_bin * AB_BINS + a_bin) * AB_BINS + b_bin) of each 8-bit Lab value
_V = np.arange(256)
_L_CLASS = (_V * L_BINS // 256 * AB_BINS * AB_BINS).astype(np.uint16)
_A_CLASS = (_V * AB_BINS // 256 * AB_BINS).astype(np.uint16)
_B_CLASS = (_V * AB_BINS // 256).astype(np.uint16)


class ColourModel:
    """``levels`` ``(NGROUPS, NBINS)`` uint8 in ``0..LEVELS``: each group's likelihood of a colour class
    relative to the likeliest group's, quantised;
    ``counts`` ``(NGROUPS, NBINS)``: the start frame's pixel counts it was made from (``pooled``: the groups
    with too few pixels, which take the top level of each class)."""

    def __init__(self, levels, counts=None, pooled=()):
        lv = np.asarray(levels)
        if lv.shape != (NGROUPS, NBINS) or lv.dtype.kind not in "iu" or lv.min() < 0 or lv.max() > LEVELS:
            raise InputError(f"levels must be ({NGROUPS}, {NBINS}) integers in 0..{LEVELS}, got {lv.shape} "
                             f"{lv.dtype}", field="levels")
        self.levels = lv.astype(np.uint8)
        self.counts = None if counts is None else np.asarray(counts, np.float64)
        self.pooled = tuple(pooled)
        self.neutral_levels = bool(np.all(self.levels == LEVELS))  # f3 = 1 for every pose

    @classmethod
    def neutral(cls) -> "ColourModel":
        """Every level at the top: f3 = 1 for every pose (no colour evidence)."""
        return cls(np.full((NGROUPS, NBINS), LEVELS, np.uint8), None, tuple(range(NGROUPS)))

    @classmethod
    def from_counts(cls, counts) -> "ColourModel":
        """The model of per-group class counts ``(NGROUPS, NBINS)``: smoothed likelihoods of the groups with
        :data:`MIN_PIXELS` pixels or more, each relative to the likeliest group's for that class, rounded to
        ``LEVELS`` levels; the other groups take each class's highest level.  With no group seen, every level
        is the top one (f3 = 1 for every pose: the term is neutral)."""
        h = np.asarray(counts, np.float64)
        if h.shape != (NGROUPS, NBINS) or not np.all(np.isfinite(h)) or h.min() < 0:
            raise InputError(f"counts must be ({NGROUPS}, {NBINS}) finite and >= 0", field="counts")
        n = h.sum(1)
        pooled = [g for g in range(NGROUPS) if n[g] < MIN_PIXELS]
        if len(pooled) == NGROUPS:  # nothing seen (the subject out of view or tiny): a term of 1 for every pose
            return cls(cls.neutral().levels, counts, pooled)
        seen = [g for g in range(NGROUPS) if g not in pooled]
        lik = (h[seen] + PRIOR_COUNT) / (n[seen, None] + PRIOR_COUNT * NBINS)
        levels = np.zeros((NGROUPS, NBINS), np.uint8)
        # relative to the likeliest group of the class, not the posterior: a colour that several groups share
        # (a dress over the trunk and legs, a jacket with long sleeves) gives all of them the top level, so
        # the term only penalises a part labelling pixels of colours it did not show.  A posterior gave
        # each sharing group 1/k and so rewarded labelling pixels with the groups that share least: on the
        # dressed test set PF-PSO's run went 156 -> 285 mm and the punch 116 -> 257 with w3 = 1.
        levels[seen] = np.rint(lik / lik.max(0, keepdims=True) * LEVELS)
        # a class no part showed at the start (the background in a broken silhouette, a new shadow) is no
        # evidence for or against any part
        levels[:, h[seen].sum(0) == 0] = LEVELS
        levels[pooled] = levels[seen].max(0)
        return cls(levels, counts, pooled)

    @property
    def plane_bits(self) -> np.ndarray:
        """``(NBINS,)`` uint32: bit ``g * LEVELS + j`` of entry ``k`` set when ``levels[g, k] > j``."""
        j = np.arange(LEVELS)[None, :, None]
        on = (self.levels[:, None, :] > j).reshape(NGROUPS * LEVELS, NBINS).astype(np.uint32)
        return (on << np.arange(NGROUPS * LEVELS, dtype=np.uint32)[:, None]).sum(0, dtype=np.uint32)


def segment_maps(body, cameras, state, width: int, height: int) -> np.ndarray:
    """Front-most trapezoid slot per pixel ``(C, H, W)`` int64 (-1 off the model) of one ``state``, as the raster
    kernel labels its pixels (clpfpso.reference.fitness_segments)."""
    from .reference import fitness_segments
    return fitness_segments(body, cameras, np.asarray(state, np.float64).reshape(1, -1), width, height)[0]


def learn(body, cameras, state, observation, size=None) -> ColourModel:
    """The colour model of the start frame ``observation`` (its ``colour_bins`` and silhouettes) seen in the
    start pose ``state`` of ``body`` through ``cameras`` (at their working sizes; ``size``: the canvas, default
    the observation's): per group, the classes of its parts' pixels inside the silhouette and off the part's
    border (a 3 x 3 erosion of each part's visible area), or all its pixels inside the silhouette where the
    erosion leaves fewer than :data:`MIN_PIXELS` (parts 2-3 pixels wide: a small or distant subject)."""
    bins = getattr(observation, "colour_bins", None)
    if bins is None:
        raise InputError("the colour term (w3 > 0) needs colour frames: this observation has no colour_bins "
                         "(masks without frames, or an observer that keeps no colour)", field="colour_bins")
    sil = np.asarray(observation.silhouettes) != 0
    C, H, W = sil.shape
    if size is not None and tuple(size) != (W, H):
        raise InputError(f"observation is {W}x{H}, the canvas {size[0]}x{size[1]}", field="colour_bins")
    seg = segment_maps(body, cameras, state, W, H)
    grp = np.append(np.asarray(SEGMENT_GROUP), -1)[seg]  # seg -1 -> group -1
    kernel = np.ones((3, 3), np.uint8)
    b = np.asarray(bins).astype(np.int64)
    counts = np.zeros((2, NGROUPS, NBINS))  # [inner, all] pixels of each group
    for c in range(C):
        for g in range(NGROUPS):
            part = (grp[c] == g) & sil[c]
            inner = (cv2.erode((grp[c] == g).astype(np.uint8), kernel) > 0) & sil[c]
            for k, sel in enumerate((inner, part)):
                if sel.any():
                    counts[k, g] += np.bincount(b[c][sel], minlength=NBINS)[:NBINS]
    thin = counts[0].sum(1) < MIN_PIXELS
    return ColourModel.from_counts(np.where(thin[:, None], counts[1], counts[0]))

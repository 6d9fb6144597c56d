"""Shared device state and kernels of the trackers (PF, PSO, PF-PSO, APF).

The model (body, cameras, fitness, motion noise) is kept apart from the algorithms: an algorithm subclass
only orchestrates kernels over the buffers owned here. Contract common to all trackers:

* Everything per particle stays on the device. Per frame the host enqueues kernels without waiting and reads
  back one small estimate record (state, fitness) at the end: one synchronisation per frame.
* Randomness is Philox only, addressed by counter (dimension block, particle, frame * 64 + iteration, stream),
  key = the 64-bit ``seed``: the same seed on the same device gives bit-identical output.
* Fitness ``f`` is in [0, 1], 0 = perfect match (clpfpso.fitness). Lower is better everywhere.
* Positions always lie within the body's joint limits: moves are clamped into ``[lower, upper]``; a PSO
  velocity component that pushed a particle through a limit is set to zero (absorbing walls).
* The state of frame ``k`` is predicted from frame ``k-1`` with the motion model of
  :mod:`clpfpso.trackers.model` (a velocity term and a spread that follows the motion just seen; the paper's
  random walk ``x_k = x_{k-1} + N(0, diag(sigma))`` with ``motion_gain = motion_adapt = 0``), updated on the
  device at the start of every frame, ``sigma = body.motion_sigma(fps) * noise_scale``.
* A frame whose fitness jumps above the recent ones is flagged ``info["lost"]`` and the next frame searches
  wider (:class:`clpfpso.trackers.model.LostTrackDetector`).

Launches (issue 11 item 4): with tuning ``fused`` (default True) every move that is followed by an evaluation is
one launch with the fitness projection (fused.cl ``propagate_project``, ``pso_move_project``), the evaluation's
raster carries what follows it per particle (raster.cl's epilogue: combine over cameras, then p_best +
per-swarm g_best + the estimate, or the log-weight), and a resampling is 2 launches (Resampler(fused=True)):
a PSO iteration is 2 launches, PF-PSO 300x10 24 per frame (71 un-fused; tests/test_launch_counts.py).  The
fused path gives the same bits as ``fused=False`` (tests/test_fused.py).  It is off (``self.fused`` False)
where it cannot apply: cameras split over several devices (clpfpso.trackers.multi), a fitness evaluator
smaller than the particle count, and in the swarm stage partitioned searches and the motion prior (their
launches sit between the move and the evaluation); the resampler keeps its multi-launch path where its tree
does not fit the device's local memory.
Indexing for later batched trackers: particle -> swarm is trackers.cl ``trk_swarm_of``; the raster's group
``g`` is (particle ``g / ncam``, camera ``g % ncam``), as the records are written.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pyopencl as cl

from .. import launch as L
from ..device import DeviceSet, open_device
from ..errors import InputError
from ..layout import ITER_STRIDE, NDOF
from .propose import PROPOSE_TABLE, LimbProposer, propose_limbs
from .propose import evaluations as proposal_evaluations
from .refine import LIMB_SPREADS, DeviceLimbRefiner, refine_limbs, round_rows, trk_limb_share
from .model import LostTrackDetector, MotionModel, camera_weights

_PROGRAM = ("philox.cl", "trackers.cl")


@dataclass
class Estimate:
    """The tracker's answer for one frame."""

    frame: int
    state: np.ndarray          # (26,) float64
    joints: np.ndarray         # (15, 3) mm
    fitness: float             # fitness of ``state`` (0 best, 1 worst)
    info: dict = field(default_factory=dict)


class _Tuning(dict):
    """The ``**tuning`` keywords; remembers which keys an algorithm read, so unknown ones can be reported."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.used: set = set()

    def setdefault(self, key, default=None):
        self.used.add(key)
        return super().setdefault(key, default)


# tilt_refine's candidates: (pitch, roll) offsets of the pelvis [rad] under a torso and thighs that keep their
# world orientation (reference.trk_tilt_row), and the default fitness gain a candidate must bring to be adopted
# (tuning tilt_margin).  The kick's wrong mode sat 0.5-1.5 rad off in roll and 0.3-0.8 in pitch (README,
# Accuracy); 34 candidates cost ~1 % of a 300x10 frame.
RETILT_GRID = tuple((p, r) for p in (-0.6, -0.3, 0.0, 0.3, 0.6) for r in (-1.2, -0.6, -0.3, 0.0, 0.3, 0.6, 1.2)
                    if (p, r) != (0.0, 0.0))
RETILT_MARGIN = 0.002
# reacquire: the fitness gain a re-acquired pose must bring over the lost estimate (tuning reacquire_margin; at
# 0.005 a turn's run took a pose facing the other way, 48 -> 62 mm over 6 seeds; README, Accuracy), and the
# frames between two re-acquisitions (a track lost for longer is searched again every so many frames)
REACQUIRE_MARGIN = 0.02
REACQUIRE_GAP = 5
# limb_refine's default: candidates per limb and round (clpfpso.trackers.refine: 3 rounds x 4 limbs, ~390
# evaluations a frame, 13 % of PF-PSO 300x10).  PF-PSO 300x10, 2-core PoCL, nine subjects, 2 seeds (README,
# Accuracy): without loose clothes 139.8 -> 82.3 mm, dressed 194.9 -> 196.7 mm (within the runs' spread).
LIMB_REFINE = 32
# limb_propose: proposals per limb from the frame's silhouettes (clpfpso.trackers.propose; ~260 evaluations a
# frame and ~40 ms of host numpy on one core), the value measured: PF-PSO 100x30, 2-core PoCL, nine subjects
# (README, Accuracy, twenty-second session): without loose clothes (6 seeds) 54.0 -> 45.5 mm, dressed (4 seeds)
# 121.8 -> 110.8 mm.  Off by default (0): the stage runs on the host per sequence and is not batched, and a
# batch (BatchTracker, track_batch) gives each sequence the bits of its own Tracker run with the same settings.
LIMB_PROPOSE = 32
# particles x iterations of the swarm trackers when neither is given, both at the paper's budget of 3000
# evaluations a frame (the limb refinement's ~390 besides).  PF-PSO spends it on fewer particles and more
# iterations: without loose clothes (nine motions, 6 seeds, 2-core PoCL, 2026-12-18; README, Accuracy) 600x5
# 92.3 mm, 300x10 83.5, 150x20 79.2, 100x30 74.9, 60x50 73.0, every motion better at 100x30 than at 300x10;
# dressed (4 seeds) 300x10 196.1, 100x30 194.1.  PSO keeps the paper's 300x10.  Either value given alone keeps
# the other's default (no budget arithmetic: Tracker(particles=300) is 300 x SWARM_SPLIT's iterations).
# Moving PF-PSO evaluations from the swarm into the limb refinement (87 x 30 with limb_refine 64, 74 x 30 with
# 96, the same ~3390 in all) gained 2.7 and 3.7 mm without loose clothes, within the seeds' spread, and the
# second lost 12 mm dressed (README, Accuracy, eighteenth session), so both stay.
SWARM_SPLIT = {"pso": (300, 10), "pfpso": (100, 30)}
# PF and APF particles when not given (the CLI gives them the swarms' budget instead: clpfpso.commands.track)
PARTICLES = 300
# the trackers' default weight of the colour term (w3; clpfpso.appearance).  PF-PSO 100x30, nine subjects,
# 2-core PoCL (README, Accuracy, nineteenth session): without loose clothes (6 seeds) 74.9 -> 57.5 mm, every
# motion better; dressed (4 seeds) 194.1 -> 154.6 mm; w3 = 2 dressed 186.2 (the colours then outweigh the
# shape).  Without colour frames (masks alone) the default term is neutral (f3 = 1); a
# w3 given > 0 is then an error.
COLOUR_WEIGHT = 1.0


def algorithm_key(name) -> str:
    """An algorithm's name as the trackers key it: lower case, no hyphen ("PF-PSO" -> "pfpso")."""
    return str(name).lower().replace("-", "")


def default_split(algorithm, particles=None, iterations=None) -> tuple:
    """``(particles, iterations)`` of ``algorithm`` with the ones not given (None) from :data:`SWARM_SPLIT`
    (PF and APF: :data:`PARTICLES` and 1 iteration)."""
    n0, k0 = SWARM_SPLIT.get(algorithm_key(algorithm), (PARTICLES, 1))
    return (n0 if particles is None else particles), (k0 if iterations is None else iterations)


def limb_refine_default(swarm: bool, ncam: int, prior: bool) -> int:
    """``limb_refine`` when not given: :data:`LIMB_REFINE` for a swarm (PSO, PF-PSO) of one sequence over 3+
    cameras without the motion prior, else 0.  With 2 cameras there is no majority for the robust gain (and the
    2-camera test walk at 160 px tracked worse); with the prior the swarm compares p_best with the prior added,
    while the refinement scores bare fitness."""
    return LIMB_REFINE if swarm and ncam >= 3 and not prior else 0


class TrackerBase:
    """Device buffers, kernels and the frame loop skeleton shared by every algorithm.

    Subclasses set ``algorithm`` and implement ``_enqueue_frame(k)`` (enqueue everything for frame ``k``,
    leaving the estimate record in ``self.d_est``) and ``_reset(state)``.
    """

    algorithm = "base"

    def __init__(self, body, cameras, *, particles: int, iterations: int = 1, swarms: int = 1, seed: int = 0,
                 device=None, fps: float = 25.0, size=None, noise_scale: float = 1.0, fitness=None,
                 w1: float | None = None, w2: float | None = None, balance: float | None = None,
                 contours: str | None = None, batch: int = 1, w3: float | None = None, colour_model=None,
                 **tuning):
        """Common settings (all algorithms): ``noise_scale`` (at-rest spread of the motion model),
        ``motion_gain`` (velocity term, default 0; one number, or ``{DOF or group name: gain}`` with the others
        at 0), ``motion_smooth`` (velocity smoothing, 0.5),
        ``motion_adapt`` (spread from the velocity, default 0), ``motion_cap`` (spread at most this many sigma, 4);
        ``motion_rates`` (``{DOF or DOF group name: rate per second}``: those DOFs' at-rest spread instead of the
        body's walking rates, clpfpso.trackers.model.motion_rates; e.g. ``{"pelvis_yaw": 6.0}`` for spins);
        gain and adapt default to 0, the paper's random walk: with gain 0.5 and adapt 1 PF-PSO 300x10 was worse
        on the mismatched walk (91 vs 81 mm) and jump (139 vs 72 mm), 2 seeds each, bench/results/accuracy-ww960-*;
        ``lost_delta`` (fitness jump that flags a lost frame, 0.05; <= 0 off), ``lost_boost`` (spread factor
        after a lost frame, 2), ``recover_mm`` (after a lost frame, when the silhouettes' visual hull is this
        far, horizontally, from the estimated pelvis and the moved pose fits the frame better, the search is
        moved onto the hull: 250; <= 0 off),
        ``tilt_refine`` (PSO and PF-PSO, default off: after each frame the estimate with its pelvis re-tilted
        by each of :data:`RETILT_GRID`'s offsets while the torso and thighs keep their world orientation is
        scored (34 evaluations, one host round trip); when one fits better by ``tilt_margin``
        (:data:`RETILT_MARGIN`), it is the frame's estimate and a quarter of the swarms' p_best start the next
        frame from it; the frame's ``info["pelvis_retilt"]`` names the offset; not batched);
        ``reacquire`` (PSO and PF-PSO of one sequence, default off): at a frame flagged lost (``lost_delta``),
        at most every :data:`REACQUIRE_GAP` frames, the subject is searched for again as the automatic start
        does (clpfpso.autoinit.reacquire: headings x start poses around the visual hull, then a PSO refinement
        of the best headings on this frame, ~36,000 evaluations); when the pose found fits the frame better by
        ``reacquire_margin`` (:data:`REACQUIRE_MARGIN`), it is the frame's estimate and every p_best row starts
        the next frame from it (``info["reacquired"]``);
        ``limb_refine`` (PSO and PF-PSO: candidates per limb and round, default :data:`LIMB_REFINE` with 3+
        cameras and no motion prior, else 0 = off; 0 for PF and APF; ``clpfpso track --set limb_refine=0``
        switches it off): after each frame each
        limb (arm: shoulder + elbow, leg: hip + knee) is searched on its own with the rest of the body held,
        3 rounds from wide to narrow (clpfpso.trackers.refine); a move counts only when the cameras without the
        one that gains most still gain (a prop or a broken silhouette in one view does not pull a limb); the
        best pose, when it fits better by ``limb_margin`` (0), is the frame's estimate and a quarter of p_best
        start the next frame from it, and with ``limb_share`` (default on) every other p_best takes the limbs it
        changed, its trunk kept (PF-PSO predicts from every p_best: without it a fast arm found by the
        refinement reached only that quarter; no loose clothes, 6 seeds: 83.5 mm against 92.3, PSO 85.7);
        ``info["limb_gain"]`` is its fitness gain; the frame's device time
        includes these evaluations, ``evaluations_per_frame`` does not (it is the swarm's budget); the rounds
        run on the device (refine.cl) when one FitnessEvaluator holds the cameras, else on the host
        (``limb_on_device=False`` forces the host driver: the same rounds, one round trip per evaluation);
        ``limb_propose`` (PSO and PF-PSO of one sequence: proposals per limb, default 0 = off;
        :data:`LIMB_PROPOSE` is the value measured, see its comment for why it is not the default): after the limb
        refinement, each limb is also tried at ``limb_propose`` places that the frame's silhouettes suggest and
        the rest of the estimate does not explain, and the best few of them polished
        (clpfpso.trackers.propose; host round trips of about 8 limb_propose evaluations); the best, chosen by
        the same robust gain, is adopted as the limb refinement's is (``limb_margin``, ``limb_share``;
        ``info["limb_proposed"]`` is its fitness gain);
        ``camera_weighting`` (each frame, cameras whose view the predicted pose explains much worse than the
        others' count less: clpfpso.trackers.model.camera_weights; needs 3+ cameras; default off: it silenced
        the very view that showed an error, mismatched walk 94 vs 79 mm, jump 69 vs 68, 2 seeds, PoCL,
        bench/results/accuracy-camw-*);
        ``w1``, ``w2``, ``balance``, ``contours``: the fitness's settings (clpfpso.fitness; None: its
        defaults).  ``w3``: the weight of the colour term (clpfpso.appearance; None: :data:`COLOUR_WEIGHT`; 0:
        off); with it the colour model is ``colour_model`` when given, else learned at the first :meth:`step`
        from the initial pose and that frame's observation (a batch: each sequence's at its first step), and
        kept for the sequence.  That needs the observation's ``colour_bins`` (colour frames): without them a
        default ``w3`` leaves the term neutral (every pose's f3 = 1, ``colour_source`` says so), a given one is
        an error.

        ``batch`` (B, default 1; clpfpso.trackers.batch.BatchTracker sets it): every per-sequence buffer holds B
        blocks and every launch runs over (items, B) with batch.cl's define, B independent sequences in the
        same launches; only the fused path is batched."""
        if particles < 1:
            raise InputError(f"particles must be >= 1, got {particles}", field="particles")
        if iterations < 1 or iterations >= ITER_STRIDE:
            raise InputError(f"iterations must be in 1..{ITER_STRIDE - 1}, got {iterations}", field="iterations")
        if swarms < 1 or swarms > particles:
            raise InputError(f"swarms must be in 1..particles, got {swarms}", field="swarms")
        if not (0 <= int(seed) < 2**64):
            raise InputError(f"seed must be in 0..2^64-1, got {seed}", field="seed")
        self.B = int(batch)
        if self.B < 1:
            raise InputError(f"batch must be >= 1, got {batch}", field="batch")
        # batch.cl: B > 1 compiles the per-sequence shifts in; B = 1 builds exactly the single-sequence kernels
        self.batch_defines = {"CLPFPSO_BATCH": 1} if self.B > 1 else {}
        self.frame_words = 8 if self.B > 1 else 4  # batch.cl BATCH_FRAME_WORDS
        self.body, self.cameras = body, list(cameras)
        self.n, self.iterations, self.swarms, self.seed = int(particles), int(iterations), int(swarms), int(seed)
        self.key = (np.uint32(self.seed & 0xFFFFFFFF), np.uint32(self.seed >> 32))
        self.tuning = _Tuning(tuning)
        if isinstance(device, DeviceSet):
            self.devices = device
            self.dev = device[0]
        else:
            self.dev = open_device(device)
            self.devices = None
        self._colour_explicit = w3 is not None
        if w3 is None:
            w3 = COLOUR_WEIGHT
        if fitness is None:
            # room for a limb refinement's rows on the device (clpfpso.trackers.refine), whatever it is set to
            lr = tuning.get("limb_refine")
            lr = int(lr) if isinstance(lr, (int, np.integer)) and not isinstance(lr, bool) and lr > 0 else 0
            rows = round_rows(max(lr, LIMB_REFINE))
            fitness = make_fitness(self.dev if self.devices is None else self.devices, body, self.cameras,
                                   size=size, max_particles=max(self.n, rows), w1=w1, w2=w2,
                                   balance=balance, contours=contours, batch=self.B, w3=w3)
        if getattr(fitness, "batch", 1) != self.B:
            raise InputError(f"the fitness evaluator holds {getattr(fitness, 'batch', 1)} sequences, the tracker "
                             f"{self.B}", field="fitness")
        self.fitness = fitness
        self.colour = bool(getattr(self._evaluator(), "colour", False))  # the colour term (w3 > 0)
        if self.colour and self.B > 1 and colour_model is not None:
            raise InputError("a batch learns each sequence's colour model: colour_model is for one sequence",
                             field="colour_model")
        self.colour_model = None
        self._colour_given = colour_model is not None  # else learned at the first step after initialize()
        self.colour_source = "given" if colour_model is not None else None
        self._colour_note = None
        if colour_model is not None:
            self.set_colour_model(colour_model)
        self.lower = np.asarray(body.lower, np.float32)
        self.upper = np.asarray(body.upper, np.float32)
        t = self.tuning
        self.motion = MotionModel.for_body(body, fps, noise_scale, rates=t.setdefault("motion_rates", None),
                                           gain=t.setdefault("motion_gain", 0.0),
                                           smooth=t.setdefault("motion_smooth", 0.5),
                                           adapt=t.setdefault("motion_adapt", 0.0), cap=t.setdefault("motion_cap", 4.0))
        self.sigma = self.motion.sigma
        self.lost = LostTrackDetector(delta=t.setdefault("lost_delta", 0.05), boost=t.setdefault("lost_boost", 2.0))
        self.recover_mm = float(t.setdefault("recover_mm", 250.0))
        self.camera_weighting = bool(t.setdefault("camera_weighting", False))
        self.tilt_refine = bool(t.setdefault("tilt_refine", False))
        self.tilt_margin = float(t.setdefault("tilt_margin", RETILT_MARGIN))
        if not (math.isfinite(self.tilt_margin) and self.tilt_margin >= 0):
            raise InputError(f"tilt_margin must be >= 0, got {self.tilt_margin}", field="tilt_margin")
        self._retilted = None      # this frame's adopted RETILT_GRID offset
        self.reacquire = bool(t.setdefault("reacquire", False))
        self.reacquire_margin = float(t.setdefault("reacquire_margin", REACQUIRE_MARGIN))
        if not (math.isfinite(self.reacquire_margin) and self.reacquire_margin >= 0):
            raise InputError(f"reacquire_margin must be >= 0, got {self.reacquire_margin}", field="reacquire_margin")
        self._reacquired_at = -REACQUIRE_GAP   # the frame of the last re-acquisition tried
        self._observation = None   # the frame's observation while it is tracked (reacquire reads it)
        self._fps = float(fps)     # reacquire's one-frame PSO runs at the tracker's frame rate
        limb_refine = t.setdefault("limb_refine", None)   # None: the default, resolved after _build (below)
        self.limb_margin = float(t.setdefault("limb_margin", 0.0))
        if not (math.isfinite(self.limb_margin) and self.limb_margin >= 0):
            raise InputError(f"limb_margin must be >= 0, got {self.limb_margin}", field="limb_margin")
        self._limb_gain = None     # this frame's fitness gain from limb_refine
        limb_on_device = bool(t.setdefault("limb_on_device", True))
        self.limb_share = bool(t.setdefault("limb_share", True))
        limb_propose = t.setdefault("limb_propose", 0)
        self._proposed_gain = None  # this frame's fitness gain from limb_propose
        # fused launches (issue 11 item 4): moves fused with the projection, the raster with its epilogue; the
        # same bits as the un-fused launches.  Only over one FitnessEvaluator holding all particles (not with
        # cameras split over devices); algorithms switch it off where their stages cannot fuse.
        from ..fitness import FitnessEvaluator
        self.fused = (bool(t.setdefault("fused", True)) and type(self.fitness) is FitnessEvaluator
                      and self.fitness.max_particles >= self.n)
        self._camw = None          # this frame's camera weights, when camera_weighting is on
        self._boost, self._corr = 1.0, (0.0, 0.0)
        self.frame = 0
        self.initialized = False
        self._build()
        swarm = hasattr(self, "d_pbest")
        # the limb refinement runs on the device when one FitnessEvaluator holds all cameras (and its rows), else
        # on the host; batched sequences need the device (refine.cl is batched, the host driver is not)
        on_device = limb_on_device and type(self.fitness) is FitnessEvaluator
        limbs_ok = swarm and (self.B == 1 or on_device)
        prior = float(getattr(getattr(self, "swarm", None), "prior_weight", 0.0)) > 0
        if limb_refine is None:
            limb_refine = limb_refine_default(limbs_ok, len(self.cameras), prior)
        if isinstance(limb_refine, bool) or int(limb_refine) != limb_refine or int(limb_refine) < 0:
            raise InputError(f"limb_refine must be an integer >= 0, got {limb_refine!r}", field="limb_refine")
        self.limb_refine = t["limb_refine"] = int(limb_refine)
        if self.reacquire and not (swarm and self.B == 1):
            raise InputError("reacquire needs a swarm tracker (PSO, PF-PSO) of one sequence", field="reacquire")
        if self.tilt_refine and not (swarm and self.B == 1):
            raise InputError("tilt_refine needs a swarm tracker (PSO, PF-PSO) of one sequence", field="tilt_refine")
        if isinstance(limb_propose, bool) or int(limb_propose) != limb_propose \
                or not 0 <= int(limb_propose) <= PROPOSE_TABLE:
            raise InputError(f"limb_propose must be an integer in 0..{PROPOSE_TABLE}, got {limb_propose!r}",
                             field="limb_propose")
        self.limb_propose = t["limb_propose"] = int(limb_propose)
        if self.limb_propose and not (swarm and self.B == 1):
            raise InputError("limb_propose needs a swarm tracker (PSO, PF-PSO) of one sequence", field="limb_propose")
        if self.limb_propose and prior:
            raise InputError("limb_propose scores bare fitness, the motion prior (prior_weight) adds to the "
                             "swarm's: use one of them", field="limb_propose")
        ev = self._evaluator()
        self._proposer = (LimbProposer(self.body, self.cameras, (ev.width, ev.height), self.lower, self.upper,
                                       self.seed, self.limb_propose) if self.limb_propose else None)
        if self.limb_refine and not limbs_ok:
            raise InputError("limb_refine needs a swarm tracker (PSO, PF-PSO)" if not swarm else
                             "limb_refine in a batch runs on the device: it needs one FitnessEvaluator and "
                             "limb_on_device", field="limb_refine")
        if self.limb_refine and prior:
            raise InputError("limb_refine scores bare fitness, the motion prior (prior_weight) adds to the swarm's: "
                             "use one of them", field="limb_refine")
        rows_needed = round_rows(self.limb_refine)
        if self.limb_refine and self.B > 1 and self.fitness.max_particles < rows_needed:
            raise InputError(f"limb_refine={self.limb_refine} needs a fitness evaluator for {rows_needed} particles "
                             f"(it holds {self.fitness.max_particles})", field="limb_refine")
        self._limb_dev = None
        if self.limb_refine and on_device and self.fitness.max_particles >= rows_needed:
            self._limb_dev = DeviceLimbRefiner(self.fitness, self.limb_refine, lower=self.d_lower,
                                               upper=self.d_upper, key=self.key, frame_buf=self.d_frame,
                                               est=self.d_est, pbest=self.d_pbest, pbest_f=self.d_pbest_f,
                                               rows=self._adopt_rows(), npart=self.n,
                                               margin=self.limb_margin, batch=self.B,
                                               share_limbs=self.limb_share)
        unknown = sorted(set(tuning) - self.tuning.used)
        if unknown:
            raise InputError(f"unknown setting(s) {', '.join(unknown)} for {self.algorithm}; it takes "
                             f"{', '.join(sorted(self.tuning.used)) or 'none'}", field=unknown[0])

    # ----- construction ------------------------------------------------------------------------------------
    def _grid(self, gsize: int, lsize):
        return L.batched(gsize, lsize, self.B)

    def _build(self) -> None:
        dev, n, B = self.dev, self.n, self.B
        self._prg = dev.program(_PROGRAM, self.batch_defines)  # NDOF, ITER_STRIDE: clpfpso.layout's defines
        f4 = 4
        self.d_x = dev.empty(B * n * NDOF * f4)
        self.d_x2 = dev.empty(B * n * NDOF * f4)      # scratch states (prediction / resampling gathers)
        self.d_f = dev.empty(B * n * f4)
        self.d_f2 = dev.empty(B * n * f4)
        self.d_lw = dev.empty(B * n * f4)
        self.d_idx = dev.empty(B * n * 4)
        self.d_est = dev.empty(B * (NDOF + 3) * f4)
        # [frame number (uint), search boost, root x/y correction (floats)] (+ [key lo, key hi, 0, 0] batched)
        self.d_frame = dev.empty(B * self.frame_words * 4)
        ro = cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR
        self.d_sigma = cl.Buffer(dev.ctx, ro, hostbuf=self.sigma)   # at-rest spread
        self.d_gain = cl.Buffer(dev.ctx, ro, hostbuf=self.motion.gain)  # velocity gain per DOF
        self.d_lower = cl.Buffer(dev.ctx, ro, hostbuf=self.lower)
        self.d_upper = cl.Buffer(dev.ctx, ro, hostbuf=self.upper)
        self.d_zero_idx = dev.to_device(np.zeros(1, np.int32))
        self.d_zero_drift = dev.to_device(np.zeros(B * NDOF, np.float32))
        # counters of the fused raster's "last block done" epilogue: per particle, then per swarm; 0 between
        # launches (batched: a block of 2 n + 1 per sequence, batch.cl)
        self.d_counts = dev.to_device(np.zeros(n + self.swarms + 1 if B == 1 else B * (2 * n + 1), np.uint32))
        # motion model state (model.py): last estimate, velocity, drift, predicted pose, this frame's spread
        self.d_last, self.d_vel, self.d_drift, self.d_center, self.d_spread = (dev.empty(B * NDOF * f4)
                                                                               for _ in range(5))
        m = self.motion
        self._c_motion = self._call("motion_update", NDOF, self.d_est, self.d_last, self.d_vel, self.d_drift,
                                    self.d_center, self.d_spread, self.d_sigma, np.float32(m.smooth),
                                    self.d_gain, np.float32(m.adapt), np.float32(m.cap), self.d_lower,
                                    self.d_upper, self.d_frame)
        self._build_algorithm()

    def _build_algorithm(self) -> None:
        """Allocate algorithm-specific buffers, primitives and launches."""

    # ----- launches (arguments set once; clpfpso.launch) ---------------------------------------------------
    def _call(self, name: str, n: int, *args, local=None) -> L.Launch:
        """A launch of trackers.cl kernel ``name`` over ``n`` items (groups of ``local``, default 64)."""
        ls = local or max(1, min(64, self.dev.max_work_group_size))
        return L.Launch(self.dev, self._prg, name, *self._grid(L.cover(n, ls), ls), *args)

    def _propagate_call(self, dst, src, idx, src_rows: int, scale: float, iteration: int, stream: int,
                        drift: bool = False) -> L.Launch:
        """x_dst[i] = clamp(src[idx[i] or i % src_rows] (+ the motion drift) + scale * spread * N(0,1)), frame
        and spread from the device (d_frame, d_spread)."""
        use_idx = idx is not None
        return self._call("propagate", self.n, dst, src, idx if use_idx else self.d_zero_idx, np.int32(use_idx),
                          np.int32(src_rows), self.d_drift if drift else self.d_zero_drift, self.d_spread,
                          np.float32(scale), self.d_lower, self.d_upper, self.key[0], self.key[1], self.d_frame,
                          np.uint32(iteration), np.uint32(stream), np.uint32(self.n))

    def _swap_call(self, buf, swap) -> L.Launch | None:
        """Left/right limb swap, limb jump and pelvis tilt of a fraction of the particles in ``buf`` (trackers.cl
        swap_sides; ``swap`` = (frac_legs, frac_arms, frac_jump, jump_scale, frac_tilt, tilt_scale, iteration,
        stream)); None if all are off."""
        legs, arms, jump, jump_scale, tilt, tilt_scale, iteration, stream = swap
        if legs <= 0 and arms <= 0 and jump <= 0 and tilt <= 0:
            return None
        f32 = np.float32
        return self._call("swap_sides", self.n, buf, f32(legs), f32(arms), f32(jump), f32(jump_scale), f32(tilt),
                          f32(tilt_scale), self.d_spread, self.d_lower, self.d_upper, self.key[0], self.key[1],
                          self.d_frame, np.uint32(iteration), np.uint32(stream), np.uint32(self.n))

    def _gather_call(self, dst, src, dstf, srcf, idx) -> L.Launch:
        return self._call("gather_rows", self.n, dst, src, dstf, srcf, idx, np.int32(1), np.uint32(self.n))

    def _log_weights_call(self, f_buf, beta: float, mode: int, accumulate: bool) -> L.Launch:
        return self._call("log_weights", self.n, self.d_lw, f_buf, np.float32(beta), np.int32(mode),
                          np.int32(accumulate), np.uint32(self.n))

    def _weighted_mean_call(self, states_buf) -> L.Launch:
        return self._call("weighted_mean", 256, states_buf, self.d_lw, self.d_f, self.d_est, np.uint32(self.n),
                          local=256)

    # ----- fused launches (self.fused; clpfpso.fitness.FitnessEvaluator.fused_*_launch) ----------------------
    def _propagate_project_call(self, dst, src, idx, src_rows: int, scale: float, iteration: int, stream: int,
                                drift: bool = False, swap=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0)) -> L.Launch:
        """_propagate_call (+ _swap_call's swap, jump and tilt of ``swap``, the same tuple) fused
        with the fitness projection of the new rows (fused.cl propagate_project): the records for
        :meth:`_raster_call`."""
        use_idx = idx is not None
        u32, f32 = np.uint32, np.float32
        args = (dst, src, idx if use_idx else self.d_zero_idx, np.int32(use_idx), np.int32(src_rows),
                self.d_drift if drift else self.d_zero_drift, self.d_spread, f32(scale), self.d_lower, self.d_upper,
                self.key[0], self.key[1], self.d_frame, u32(iteration), u32(stream), f32(swap[0]), f32(swap[1]),
                f32(swap[2]), f32(swap[3]), f32(swap[4]), f32(swap[5]), u32(swap[6]), u32(swap[7]), u32(self.n))
        names = ("x", "src", "idx", "use_idx", "src_rows", "drift", "sigma", "scale", "lower", "upper", "key_lo",
                 "key_hi", "framep", "iter", "stream", "frac_legs", "frac_arms", "frac_jump", "jump_scale",
                 "frac_tilt", "tilt_scale", "swap_iter", "swap_stream", "n")
        return self.fitness.fused_project_launch("propagate_project", self.n, *args, names=names)

    def _raster_call(self, epilogue: str, f_out, **kw) -> L.Launch:
        """The fitness of the records of the last fused projection into ``f_out``, with raster.cl's epilogue
        ``epilogue`` (FitnessEvaluator.fused_raster_launch; counters: ``self.d_counts``)."""
        return self.fitness.fused_raster_launch(epilogue, self.n, counts=self.d_counts, f_out=f_out, **kw)

    def _copy_states(self, dst, src):
        return L.copy(self.dev, dst, src, self.n * NDOF * 4, label="states")

    def _evaluate(self, states_buf, out_buf):
        return self.fitness.enqueue(states_buf, self.n, out_buf)

    # ----- public API --------------------------------------------------------------------------------------
    def initialize(self, state=None, joints=None, frame: int = 0) -> np.ndarray:
        """Start tracking from a known pose: a 26-D ``state`` or 15 3D ``joints`` (mm), at ``frame``."""
        self._one_sequence()
        state = self._initial_state(state, joints)
        if self.colour and not self._colour_given:
            self.colour_model, self.colour_source = None, None  # a new start: its first frame's colours (step)
        self.frame = int(frame)
        self.state = state
        s32 = state.astype(np.float32)
        for buf in (self.d_center, self.d_last):
            self.dev.write(buf, s32)
        self.dev.write(self.d_est, np.concatenate([s32, np.zeros(3, np.float32)]))
        self.dev.write(self.d_vel, np.zeros(NDOF, np.float32))
        self.lost.reset()
        self._boost, self._corr = 1.0, (0.0, 0.0)
        self._write_frame()
        self._c_motion()          # spread and centre for _reset (velocity 0: centre = state)
        self._reset(state)
        self.initialized = True
        return state

    def _one_sequence(self) -> None:
        if self.B > 1:
            raise InputError(f"this tracker holds {self.B} sequences: drive it through "
                             "clpfpso.trackers.batch.BatchTracker", field="batch")

    def _initial_state(self, state=None, joints=None) -> np.ndarray:
        """The checked 26-D start state (clipped into the limits) of ``state`` or of 15 3D ``joints``."""
        if state is None and joints is None:
            raise InputError("initialize() needs a state or joints")
        if state is None:
            joints = np.asarray(joints, np.float64)
            if joints.shape != (15, 3) or not np.all(np.isfinite(joints)):
                raise InputError(f"initial joints must be a finite (15, 3) array, got shape {joints.shape}",
                                 field="joints")
            state = self.body.fit_state(joints)
        state = np.asarray(state, np.float64).reshape(-1)
        if state.shape != (NDOF,) or not np.all(np.isfinite(state)):
            raise InputError(f"initial state must be 26 finite numbers, got shape {state.shape}", field="state")
        return np.clip(state, self.body.lower, self.body.upper)

    def step(self, observation) -> Estimate:
        """Track one frame: upload ``observation``, run the algorithm, return the estimate."""
        if not self.initialized:
            raise InputError("call initialize() before step()")
        if self.colour and self.colour_model is None:
            model, self.colour_source = self._learn_colour(observation)
            self.set_colour_model(model)
            self._colour_note = self.colour_source  # reported in this frame's info
        self.fitness.set_observation(observation)
        if self.camera_weighting and len(self.cameras) >= 3:
            # the previous estimate's fit in each view of the new frame (one small host round trip)
            self._camw = camera_weights(self.fitness.evaluate_per_camera(self.state[None].astype(np.float32))[0])
            self.fitness.set_camera_weights(self._camw)
        if self._boost > 1.0 and self.recover_mm > 0:
            self._corr = self._hull_correction(observation)
        self._observation = observation
        try:
            return self.track_frame()
        finally:
            self._observation = None

    def _learn_colour(self, observation):
        """``(colour model, source)`` of the sequence at its first frame ``observation``: its initial pose
        (``self.state``) is this frame's, so its parts' colours are the model (clpfpso.appearance.learn);
        without colour frames a neutral model, unless ``w3`` was given (then an error)."""
        from ..appearance import ColourModel, learn
        if getattr(observation, "colour_bins", None) is None and not self._colour_explicit:
            return ColourModel.neutral(), "none: no colour frames (the term is 1 for every pose)"
        ev = self._evaluator()
        model = learn(self.body, self.cameras, self.state, observation, (ev.width, ev.height))
        return model, f"learned at frame {self.frame}"

    def _hull_correction(self, observation) -> tuple[float, float]:
        """After a lost frame: the horizontal move that puts the estimated pelvis on the centroid of the
        silhouettes' visual hull (clpfpso.hull), when they are more than ``recover_mm`` apart; else none.
        The hull's centroid is within about a hand's width of the pelvis for upright and bent poses alike, so
        only a track that left the subject is moved.

        The move is made only when the moved pose explains the new frame better than the unmoved one (the
        fitness, computed on the host by the numpy oracle: the same decision on every device and in a batch).
        The hull is not always the subject: a limb or a prop seen by some cameras only, or a subject leaving
        a view, can put its centroid half a metre from the pelvis (the spin's jump at frame 36: 474 mm), and
        moving the whole search there loses a track that was only slipping."""
        from ..hull import visual_hull
        sil = getattr(observation, "silhouettes", None)
        if sil is None or len(sil) != len(self.cameras) or not np.any(sil):
            return (0.0, 0.0)
        hull = visual_hull(self.cameras, sil)
        if hull.empty:
            return (0.0, 0.0)
        d = hull.centroid[:2] - self.state[:2]
        if float(np.hypot(*d)) <= self.recover_mm:
            return (0.0, 0.0)
        edt = getattr(observation, "edge_dist", None)
        if edt is not None:
            from ..reference import fitness_reference
            moved = self.state.copy()
            moved[:2] += d
            moved = np.clip(moved, self.body.lower, self.body.upper)
            f = fitness_reference(self.body, self.cameras, np.stack([self.state, moved]).astype(np.float32),
                                  np.asarray(sil) != 0, np.asarray(edt, np.float32), **self.fitness_weights(),
                                  contours=self._contours(), **self._reference_colour(observation))["fitness"]
            if not float(f[1]) < float(f[0]):
                return (0.0, 0.0)
        return (float(d[0]), float(d[1]))

    def track_frame(self) -> Estimate:
        """Run the algorithm on the observation already uploaded (``fitness.set_observation``).

        Enqueues every kernel of the frame without waiting, then reads back the estimate record: the one
        synchronisation of the frame. ``self.last_frame_events`` = (the frame-number write that starts the frame, read-back event),
        whose profiling times give the device time of the frame.
        """
        if not self.initialized:
            raise InputError("call initialize() before step()")
        self._one_sequence()
        q = self.dev.queue
        start = self._write_frame()
        self._c_motion()
        self._enqueue_frame(self.frame)
        limbs = self._limb_dev
        if limbs is not None and not self.tilt_refine:
            limbs.enqueue()              # the limbs searched on the device: still one read-back per frame
        rec = self._read_estimate()
        self.last_frame_events = (start, self._read_event)
        if self.tilt_refine:
            rec = self._retilt(rec)      # host round trip; written back to the device when adopted
            if limbs is not None:
                limbs.enqueue()
                rec = self._read_estimate()
                self.last_frame_events = (start, self._read_event)
        if self.limb_refine and limbs is None:
            rec = self._refine_limbs(rec)
        if limbs is not None:
            self._limb_gain = limbs.outcome()
        if self.limb_propose:
            rec = self._propose_limbs(rec)
        if self.tilt_refine or (self.limb_refine and limbs is None) or self.limb_propose:
            end = cl.enqueue_marker(q)   # the frame's device time includes the refinements' evaluations
            end.wait()
            self.last_frame_events = (start, end)
        return self._finish_frame(rec)

    def _read_estimate(self) -> np.ndarray:
        """Read the estimate record back (waits for every launch enqueued before; the event: ``_read_event``)."""
        rec = np.empty(NDOF + 3, np.float32)
        self._read_event = cl.enqueue_copy(self.dev.queue, rec, self.d_est, is_blocking=False)
        self._read_event.wait()
        return rec

    def _refine_limbs(self, rec: np.ndarray) -> np.ndarray:
        """limb_refine on the host (a fitness over several devices): the estimate record ``rec`` with each limb
        searched on its own (clpfpso.trackers.refine.refine_limbs, ``limb_refine`` candidates per limb and round)
        when that fits better by ``limb_margin``, else ``rec``.  On one device DeviceLimbRefiner does this."""
        s = rec[:NDOF]
        if not np.all(np.isfinite(s)):
            return rec
        best, _ = refine_limbs(s, self.fitness.evaluate_per_camera, self.lower, self.upper, self.seed, self.frame,
                               self.limb_refine)
        if np.array_equal(best, s):
            return rec
        rec, self._limb_gain = self._adopt_limbs(rec, best)
        return rec

    def _propose_limbs(self, rec: np.ndarray) -> np.ndarray:
        """limb_propose: the estimate record ``rec`` with the limbs that the frame's silhouettes propose
        (clpfpso.trackers.propose.propose_limbs) when that fits better by ``limb_margin``, else ``rec``; it needs
        the frame's silhouettes, so a frame run by :meth:`track_frame` alone (not :meth:`step`) skips it."""
        s = rec[:NDOF]
        if not np.all(np.isfinite(s)) or self._observation is None:
            return rec
        best, changed = propose_limbs(self._proposer, s, self._observation, self.fitness.evaluate_per_camera,
                                      self.seed, self.frame)
        if not changed:
            return rec
        rec, self._proposed_gain = self._adopt_limbs(rec, best)
        return rec

    def _adopt_limbs(self, rec: np.ndarray, best) -> tuple:
        """``(record, gain)`` for ``best``, the estimate of ``rec`` with some limbs moved (the host limb
        refinement's or the proposals'): adopted (:meth:`_adopt`, with ``limb_share`` the changed limbs into the
        other p_best rows) with its fitness gain when it fits better by ``limb_margin``, else ``(rec, None)``."""
        fb = float(self.fitness.evaluate(np.asarray(best, np.float32)[None])[0])
        if not fb < float(rec[NDOF]) - self.limb_margin:
            return rec, None
        share = rec[:NDOF] if self.limb_share else None
        return self._adopt(rec, best, fb, share_from=share), float(rec[NDOF]) - fb

    def _adopt_rows(self) -> int:
        """How many p_best rows take a refinement's adopted pose (the first quarter; refine.cl's limb_finish and
        :meth:`_adopt`)."""
        return max(1, self.n // 4)

    def _adopt(self, rec: np.ndarray, state: np.ndarray, f: float, share_from=None, rows=None) -> np.ndarray:
        """``rec`` with ``state`` (fitness ``f``) as the frame's estimate, written to the estimate and to the first
        ``rows`` rows of p_best on the device (default the first quarter, :meth:`_adopt_rows`; PF-PSO's next
        prediction starts from p_best, PSO's from the estimate); with ``share_from`` (the estimate before) the
        other p_best rows take the limbs in which ``state`` differs from it (reference.trk_limb_share, as
        refine.cl's limb_finish with LR_SHARE_LIMBS)."""
        rec = rec.copy()
        rec[:NDOF], rec[NDOF] = state, f
        rows = self._adopt_rows() if rows is None else int(rows)
        self.dev.write(self.d_est, rec)
        if share_from is None:
            self.dev.write(self.d_pbest, np.repeat(np.asarray(state, np.float32)[None], rows, axis=0))
        else:
            pb = self.dev.from_device(self.d_pbest, (self.n, NDOF), np.float32)
            self.dev.write(self.d_pbest, trk_limb_share(pb, share_from, state, rows, True))
        self.dev.write(self.d_pbest_f, np.full(rows, f, np.float32))
        return rec

    def _retilt(self, rec: np.ndarray) -> np.ndarray:
        """tilt_refine: the estimate record ``rec`` with the best re-tilted pelvis when it fits the frame better
        (written to the estimate and to the first quarter of p_best on the device: PF-PSO's next prediction
        starts from p_best, PSO's from the estimate), else ``rec``.

        In a kick or a dance the search can tilt the pelvis the wrong way while the torso's flexion or lateral
        bend makes up for it; moving the pelvis alone swings the whole body and scores worse, so the swarm does
        not leave that mode, but the compensated move does."""
        from ..reference import trk_tilt_rows
        s = rec[:NDOF].astype(np.float64)
        if not np.all(np.isfinite(s)):
            return rec
        cands = trk_tilt_rows(s, RETILT_GRID, self.lower, self.upper).astype(np.float32)
        f = self.fitness.evaluate(cands)
        k = int(np.argmin(f))
        if not float(f[k]) < float(rec[NDOF]) - self.tilt_margin:
            return rec
        self._retilted = RETILT_GRID[k]
        return self._adopt(rec, cands[k], f[k])

    def _reacquire(self, rec: np.ndarray):
        """reacquire: the estimate record with the pose clpfpso.autoinit.reacquire finds on this frame, written
        to the estimate and to every p_best row (the swarms' modes are the lost track's), when it fits better by
        ``reacquire_margin``; else None.  Seeded by the tracker's seed and the frame (the same result on the
        same device)."""
        from ..autoinit import reacquire
        ev = self._evaluator()
        found = reacquire(self.body, self.cameras, self._observation, self.fitness.evaluate, rec[:NDOF],
                          seed=(self.seed + 7919 * self.frame) % (2**64 - 64), device=self.dev, fps=self._fps,
                          size=(ev.width, ev.height),
                          fitness_kw={**self.fitness_weights(), "contours": self._contours(),
                                      **({"colour_model": self.colour_model} if self.colour else {})})
        if found is None or not found[0] < float(rec[NDOF]) - self.reacquire_margin:
            return None
        return self._adopt(rec, found[1], found[0], rows=self.n)

    def _finish_frame(self, rec) -> Estimate:
        """The host's part of a frame after the read-back of its estimate record ``rec``: the estimate, the
        lost-track detector, the search boost and correction for the next frame; advances ``self.frame``."""
        state = rec[:NDOF].astype(np.float64)
        if not np.all(np.isfinite(state)):
            raise FloatingPointError(f"{self.algorithm}: non-finite estimate at frame {self.frame}")
        self.state = state
        info = self._frame_info(rec)
        lost, self._boost = self.lost.update(float(rec[NDOF]))
        if lost and self.reacquire and self._observation is not None \
                and self.frame - self._reacquired_at >= REACQUIRE_GAP:
            self._reacquired_at = self.frame
            found = self._reacquire(rec)
            if found is not None:
                rec = found
                self.state = state = rec[:NDOF].astype(np.float64)
                info = self._frame_info(rec)
                info["reacquired"] = True
        info["lost"] = lost
        if self._corr != (0.0, 0.0):
            info["recovered_mm"] = float(np.hypot(*self._corr))
        if self._camw is not None and float(self._camw.min()) < 0.999:
            info["min_camera_weight"] = float(self._camw.min())
        self._corr = (0.0, 0.0)
        if self._retilted is not None:
            info["pelvis_retilt"] = list(self._retilted)
            self._retilted = None
        if self._limb_gain is not None:
            info["limb_gain"] = self._limb_gain
            self._limb_gain = None
        if self._proposed_gain is not None:
            info["limb_proposed"] = self._proposed_gain
            self._proposed_gain = None
        if self._colour_note is not None:  # the frame whose colours became the colour model (or why none did)
            info["colour_model"] = self._colour_note
            self._colour_note = None
        est = Estimate(frame=self.frame, state=state, joints=self.body.joints(state)[0],
                       fitness=float(rec[NDOF]), info=info)
        self.frame += 1
        return est

    def _write_frame(self):
        """Write [frame number, search boost] for the kernels (non-blocking; the host array is kept alive)."""
        self._frame_word = self._frame_words()
        return cl.enqueue_copy(self.dev.queue, self.d_frame, self._frame_word, is_blocking=False)

    def _frame_words(self) -> np.ndarray:
        """The frame word block [frame number, boost, corr x, corr y] (uint32; the floats' bits)."""
        return np.concatenate([[self.frame], np.array([self._boost, *self._corr], np.float32)
                               .view(np.uint32)]).astype(np.uint32)

    def device_seconds_of_last_frame(self) -> float:
        """Device time of the last frame from OpenCL profiling events (first command's start to read-back end)."""
        start, done = self.last_frame_events
        return (done.profile.end - start.profile.start) * 1e-9

    def _frame_info(self, rec) -> dict:
        return {}

    def settings(self) -> dict:
        return {"algorithm": self.algorithm, "particles": self.n, "iterations": self.iterations,
                "swarms": self.swarms, "seed": self.seed, "evaluations_per_frame": self.evaluations_per_frame,
                "limb_evaluations_per_frame": self.limb_evaluations_per_frame,
                "fitness_weights": self.fitness_weights(), **self._fitness_contours(),
                **{k: v for k, v in self.tuning.items()}}

    def _evaluator(self):
        """The FitnessEvaluator whose settings this tracker's fitness has (the first part of one spread over
        devices: every part has the same)."""
        return self.fitness.parts[0][1] if hasattr(self.fitness, "parts") else self.fitness

    def fitness_weights(self) -> dict:
        """``{"w1", "w2", "balance"}`` of the fitness this tracker evaluates (clpfpso.fitness), and ``"w3"``
        with the colour term (the settings of runs without it stay as they were)."""
        ev = self._evaluator()
        out = {k: float(getattr(ev, k)) for k in ("w1", "w2", "balance") if hasattr(ev, k)}
        if self.colour:
            out["w3"] = float(ev.w3)
        return out

    def set_colour_model(self, model) -> None:
        """The colour model (clpfpso.appearance.ColourModel) of the colour term from the next frame on."""
        if not self.colour:
            raise InputError("this tracker's fitness has no colour term (w3 = 0)", field="w3")
        self.fitness.set_colour_model(model)
        self.colour_model = model

    def _reference_colour(self, observation) -> dict:
        """clpfpso.reference.fitness_reference's colour arguments for this tracker's fitness on ``observation``
        ({} without the colour term; ``w3`` itself comes with :meth:`fitness_weights`)."""
        if not self.colour:
            return {}
        return {"colour_levels": None if self.colour_model is None else self.colour_model.levels,
                "colour_bins": getattr(observation, "colour_bins", None)}

    def _contours(self) -> str:
        """The outline the fitness uses (clpfpso.fitness ``contours``)."""
        from ..fitness import DEFAULT_CONTOURS
        return getattr(self._evaluator(), "contours", DEFAULT_CONTOURS)

    def _fitness_contours(self) -> dict:
        """``{"contours": ...}`` when the fitness does not use the default outline (clpfpso.fitness), else {}
        (the settings of runs with the default stay as they were)."""
        from ..fitness import DEFAULT_CONTOURS
        c = self._contours()
        return {} if c == DEFAULT_CONTOURS else {"contours": c}

    @property
    def evaluations_per_frame(self) -> int:
        return self.n * self.iterations

    @property
    def limb_evaluations_per_frame(self) -> int:
        """The limb refinement's and the limb proposals' evaluations a frame (at most), besides
        :attr:`evaluations_per_frame` (the swarm's budget): per refinement round the base, 4 limbs x
        ``limb_refine`` candidates and the combination (clpfpso.trackers.refine); the proposals, their polish,
        the combination and the pose adopted (clpfpso.trackers.propose.evaluations)."""
        k = getattr(self, "limb_refine", 0)
        return ((len(LIMB_SPREADS) * (round_rows(k) + 1) if k else 0)
                + proposal_evaluations(getattr(self, "limb_propose", 0)))

    # ----- to implement ------------------------------------------------------------------------------------
    def _reset(self, state: np.ndarray) -> None:
        raise NotImplementedError

    def _enqueue_frame(self, k: int) -> None:
        raise NotImplementedError


def make_fitness(device, body, cameras, *, size=None, max_particles: int, w1=None, w2=None, balance=None,
                 contours=None, batch: int = 1, w3=None):
    """A fitness evaluator on one device, or spread over a DeviceSet (cameras split between devices);
    ``w1``, ``w2``, ``balance``, ``contours``, ``w3``: FitnessEvaluator's settings (None: its defaults)."""
    from ..fitness import FitnessEvaluator
    kw = {k: v for k, v in (("w1", w1), ("w2", w2), ("balance", balance), ("contours", contours), ("w3", w3))
          if v is not None}
    if size is None:
        size = (cameras[0].width, cameras[0].height)
    if isinstance(device, DeviceSet) and len(device) > 1:
        from .multi import MultiDeviceFitness
        if batch > 1:
            raise InputError("a batched tracker runs on one device", field="batch")
        return MultiDeviceFitness(device, body, cameras, size=size, max_particles=max_particles, **kw)
    dev = device[0] if isinstance(device, DeviceSet) else device
    return FitnessEvaluator(dev, body, cameras, size=size, max_particles=max_particles, batch=batch, **kw)

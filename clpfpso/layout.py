"""One source for the layout constants shared by Python and the kernels.

Every program the package builds (:meth:`clpfpso.device.Device.program`) gets :data:`DEFINES` as ``-D``
options; each ``.cl`` file that uses one of these values keeps an ``#ifndef`` default and an ``#error`` when the
passed value disagrees with what the file is written for (tests/test_layout.py builds every file with them).
Python modules import the values from here (``primitives.STREAM_*``, ``fitness.REC_FLOATS``,
``trackers.base.NDOF`` are these objects).
"""
from __future__ import annotations

__all__ = [
    "NDOF", "NSEG", "ITER_STRIDE", "STREAMS", "RESAMPLE_SCHEMES", "FLAG_NAN", "FLAG_POSINF", "FLAG_ALL_NEGINF",
    "FIT_NSEG", "FIT_NTRAP", "FIT_HDR_FLOATS", "FIT_TRAP_FLOATS", "FIT_REC_FLOATS", "CAMERA_FLOATS",
    "FIT_COLOUR_GROUPS",
    "BODY_PACKED_FLOATS",
    "DEFINES",
]

# ---- body model -------------------------------------------------------------------------------------------
NDOF = 26                 # state length (CONTRIBUTING.md "Body model"; kinematics.cl, trackers.cl)
NSEG = 11                 # body segments (cones)
BODY_PACKED_FLOATS = 40   # BodyModel.packed() (kinematics.cl BODY_PACKED_SIZE)

# ---- randomness: Philox counter z = frame * ITER_STRIDE + iteration; w = stream id ---------------------------
ITER_STRIDE = 64
STREAM_FLAT = 0          # default of uniform()/normal() (tools, tests)
STREAM_RESAMPLE = 1      # resampling positions (Resampler)
STREAM_PF_NOISE = 2      # particle-filter propagation noise
STREAM_PSO_INIT = 3      # PSO particle initialisation around the prediction
STREAM_PSO_VELOCITY = 4  # PSO initial velocities (normals drawn each frame)
STREAM_PSO_R = 5         # PSO r1, r2 uniforms of the velocity update
STREAM_DIVERSIFY = 6     # diversification after resampling (PF-PSO)
STREAM_APF = 7           # annealed particle filter layer noise
STREAM_SYNTH = 8         # synthetic data generation (clpfpso.synth)
STREAM_SWAP = 9          # left/right limb swaps of predicted particles (trackers.cl swap_sides)
STREAM_PSO_STAGE = 10    # velocities at the start of a partitioned-search stage
STREAM_LIMB_REFINE = 11  # limb refinement candidates (refine.cl limb_candidates)
STREAM_LIMB_PROPOSE = 12  # the limb proposals' table of configurations (trackers/propose.py, host)
STREAMS = {k: v for k, v in dict(globals()).items() if k.startswith("STREAM_") and isinstance(v, int)}

# ---- resampling scheme codes (search.cl RESAMPLE_*) and weight flag bits (reduce.cl REDUCE_FLAG_*) ---------
RESAMPLE_SCHEMES = {"multinomial": 0, "stratified": 1, "systematic": 2}
FLAG_NAN, FLAG_POSINF, FLAG_ALL_NEGINF = 1, 2, 4

# ---- fitness records (fitness_project.cl writes, raster.cl reads) and camera blocks (project.cl) -----------
FIT_NSEG = NSEG
FIT_NTRAP = NSEG + 1      # trapezoid slots per record: the 11 cones and the skirt panel (fitness_project.cl)
FIT_HDR_FLOATS = 8        # nvalid, bx0, bx1, ndropped, by0, by1, camera width, camera height
FIT_TRAP_FLOATS = 12      # u0 v0 u1 v1 u2 v2 u3 v3, x0, x1 (column range), depth, segment
FIT_REC_FLOATS = FIT_HDR_FLOATS + FIT_NTRAP * FIT_TRAP_FLOATS
CAMERA_FLOATS = 32        # Camera.packed()
FIT_COLOUR_GROUPS = 8     # part groups of the colour term (clpfpso/appearance.py GROUPS; raster.cl FIT_SEG_GROUP)

#: the -D defines of every program build (name -> value; the kernels' macro names)
DEFINES = {
    "NDOF": NDOF,
    "ITER_STRIDE": ITER_STRIDE,
    "BODY_NSEG": NSEG,
    "BODY_PACKED_FLOATS": BODY_PACKED_FLOATS,
    "RESAMPLE_MULTINOMIAL": RESAMPLE_SCHEMES["multinomial"],
    "RESAMPLE_STRATIFIED": RESAMPLE_SCHEMES["stratified"],
    "RESAMPLE_SYSTEMATIC": RESAMPLE_SCHEMES["systematic"],
    "REDUCE_FLAG_NAN": FLAG_NAN,
    "REDUCE_FLAG_POSINF": FLAG_POSINF,
    "REDUCE_FLAG_ALL_NEGINF": FLAG_ALL_NEGINF,
    "FIT_NSEG": FIT_NSEG,
    "FIT_NTRAP": FIT_NTRAP,
    "FIT_HDR_FLOATS": FIT_HDR_FLOATS,
    "FIT_TRAP_FLOATS": FIT_TRAP_FLOATS,
    "FIT_REC_FLOATS": FIT_REC_FLOATS,
    "CAMERA_FLOATS": CAMERA_FLOATS,
    "FIT_COLOUR_GROUPS": FIT_COLOUR_GROUPS,
}

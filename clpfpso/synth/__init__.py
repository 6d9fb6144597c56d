"""Synthetic multi-camera sequences rendered from real motion capture (DeepMimic clips, see
clpfpso/data/PROVENANCE.md): :func:`make_sequence` writes a sequence folder in clpfpso's format.

Modules: :mod:`.deepmimic` (clip and skeleton loading, looping, clip lists, forward kinematics), :mod:`.rig`
(the four-camera studio, its jittered variant, calibration error), :mod:`.render` (the independent
renderer), :mod:`.mismatch` (body proportions, loose clothing and props the tracker's model lacks),
:mod:`.make` (the folder writer), :mod:`.quat` (quaternion helpers).
"""
from __future__ import annotations


def make_sequence(*args, **kwargs):
    """See :func:`clpfpso.synth.make.make_sequence` (imported lazily: it needs OpenCV)."""
    from clpfpso.synth.make import make_sequence as _make
    return _make(*args, **kwargs)


__all__ = ["make_sequence"]

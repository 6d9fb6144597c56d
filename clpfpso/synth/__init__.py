"""Synthetic multi-camera sequences rendered from real motion capture (DeepMimic clips, see
clpfpso/data/PROVENANCE.md): :func:`make_sequence` writes a sequence folder in clpfpso's format.

Modules: :mod:`.deepmimic` (clip and skeleton loading, looping, forward kinematics), :mod:`.rig` (the
four-camera studio, calibration error), :mod:`.render` (the independent renderer), :mod:`.make` (the folder
writer), :mod:`.quat` (quaternion helpers).
"""
from __future__ import annotations


def make_sequence(*args, **kwargs):
    """See :func:`clpfpso.synth.make.make_sequence` (imported lazily: it needs OpenCV)."""
    from clpfpso.synth.make import make_sequence as _make
    return _make(*args, **kwargs)


__all__ = ["make_sequence"]

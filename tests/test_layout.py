"""clpfpso/layout.py is the one source of the layout constants: every .cl builds with its -D defines, and a define
that disagrees with what a file is written for stops the build (the file's #error)."""
from __future__ import annotations

import pyopencl as cl
import pytest

from clpfpso import layout
from clpfpso.device import BuildError, kernel_files

# files whose optional kernels are behind a switch: build them with it on too
_SWITCHES = {"philox.cl": {"PHILOX_KERNELS": 1}, "kinematics.cl": {"KINEMATICS_KERNELS": 1}}


def test_every_kernel_file_builds_with_the_layout_defines(dev):
    files = kernel_files()
    assert len(files) >= 9  # the package's kernel files are found
    for f in files:
        prg = dev.program((f,), _SWITCHES.get(f))
        assert prg.get_info(cl.program_info.NUM_DEVICES) == 1


@pytest.mark.parametrize("f, name, wrong", [
    ("trackers.cl", "NDOF", 25), ("kinematics.cl", "NDOF", 27), ("fitness_project.cl", "NDOF", 25),
    ("project.cl", "CAMERA_FLOATS", 31), ("fitness_project.cl", "CAMERA_FLOATS", 33),
    ("kinematics.cl", "BODY_PACKED_FLOATS", 41), ("kinematics.cl", "BODY_NSEG", 10),
    ("raster.cl", "FIT_NSEG", 12), ("raster.cl", "FIT_REC_FLOATS", 100), ("fitness_project.cl", "FIT_TRAP_FLOATS", 11),
    ("raster.cl", "FIT_NTRAP", 11), ("fitness_project.cl", "FIT_NTRAP", 13), ("raster.cl", "FIT_COLOUR_GROUPS", 7),
    ("search.cl", "RESAMPLE_SYSTEMATIC", 3), ("reduce.cl", "REDUCE_FLAG_ALL_NEGINF", 8),
])
def test_a_disagreeing_define_stops_the_build(dev, f, name, wrong):
    assert layout.DEFINES[name] != wrong
    with pytest.raises(BuildError) as e:
        dev.program((f,), {name: wrong})
    assert "clpfpso/layout.py" in str(e.value) or "must be" in str(e.value)


def test_python_modules_use_the_layout_values():
    from clpfpso import body, camera, fitness, primitives, reference
    from clpfpso.trackers import base, model
    # the 11 cones and the skirt panel
    assert fitness.REC_FLOATS == layout.FIT_REC_FLOATS == layout.FIT_HDR_FLOATS + 12 * layout.FIT_TRAP_FLOATS
    assert fitness.NSEG == reference.FITNESS_NSEG == body.N_SEGMENTS == 11
    assert reference.FITNESS_NTRAP == layout.FIT_NTRAP == 12
    assert body.PACKED_HEM not in range(body.PACKED_RADII, body.PACKED_RADII + 2 * body.N_SEGMENTS)
    assert base.NDOF == model.NDOF == body.N_DOF == len(body.DOF_NAMES) == 26
    assert camera.CAMERA_FLOATS == layout.CAMERA_FLOATS
    assert primitives.RESAMPLE_SCHEMES is layout.RESAMPLE_SCHEMES is reference.RESAMPLE_SCHEMES
    assert (primitives.FLAG_NAN, primitives.FLAG_POSINF, primitives.FLAG_ALL_NEGINF) == (
        reference.REDUCE_FLAG_NAN, reference.REDUCE_FLAG_POSINF, reference.REDUCE_FLAG_ALL_NEGINF)
    assert reference.TRK_ITER_STRIDE == base.ITER_STRIDE == layout.ITER_STRIDE
    assert len(set(primitives.STREAMS.values())) == len(primitives.STREAMS) == 13  # no two uses share a stream


def test_camera_and_body_blocks_have_the_layout_sizes():
    from clpfpso.body import BodyModel
    from clpfpso.camera import Camera
    import numpy as np
    cam = Camera.opencv("c", 64, 48, np.array([[50.0, 0, 32], [0, 50, 24], [0, 0, 1]]), np.zeros(5), np.eye(3),
                        np.array([0.0, 0.0, 3000.0]))
    assert cam.packed().size == layout.CAMERA_FLOATS
    assert BodyModel().packed().size == layout.BODY_PACKED_FLOATS

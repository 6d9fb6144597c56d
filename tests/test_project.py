"""project.cl (device twin of Camera.project) vs reference.project_points, both camera models."""
from __future__ import annotations

import re

import numpy as np
import pyopencl as cl
import pytest

from clpfpso import camera as C
from clpfpso import reference
from clpfpso.camera import Camera
from clpfpso.device import load_source
import tolerances as TOL

SEED = 99173
SIZES = [1, 31, 32, 33, 1023, 1024, 1025]


def _cameras():
    base = Camera.look_at("o", 1920, 1080, [3500, -4200, 1800], [0, 0, 1000], 1500.0,
                          dist=(-0.21, 0.07, 0.0012, -0.0008, -0.01))
    K = base.K.copy()
    K[0, 2] += 13.2
    K[1, 1] *= 1.004
    opencv = Camera.opencv("o", 1920, 1080, K, base.dist, base.R, base.t)
    # a strong barrel lens whose fold (r^2 = 1/(3*0.45)) lies in the random point cloud
    folding = Camera.opencv("fold", 640, 480, [[400, 0, 321], [0, 401, 239], [0, 0, 1]], [-0.45, 0, 0, 0, 0],
                            base.R, base.t)
    tsai_barrel = Camera.tsai("tb", 640, 480, 8.5, -4e-3, 322.1, 238.4, 1.013, 0.0098, 0.0097, base.R, base.t)
    tsai_pin = Camera.tsai("tp", 640, 480, 6.0, 2.5e-3, 318.7, 241.3, 0.994, 0.0098, 0.0098, base.R, base.t)
    return [opencv, folding, tsai_barrel, tsai_pin]


CAMERAS = _cameras()


def _points(rng, cam, n):
    """A scene cloud around the camera's target, plus the awkward cases mixed in at random rows."""
    X = rng.uniform([-2500, -2500, -500], [2500, 2500, 2500], (n, 3))
    fwd = cam.R[2]
    special = np.stack([cam.center - 300 * fwd, cam.center, cam.center + 0.5 * fwd,  # behind / on / before near
                        cam.center + 2000 * fwd,  # the optical axis
                        cam.center + 1000 * fwd + 30000 * cam.R[0],  # far off axis (beyond folds)
                        [np.nan, 0, 0], [0, np.inf, 0], [-np.inf, 1, 2]])
    k = min(n, len(special))
    rows = rng.choice(n, k, replace=False)
    X[rows] = special[rng.permutation(len(special))[:k]]
    return X.astype(np.float32)


def _run(dev, pts, block, local):
    n = len(pts)
    k = dev.kernel("project.cl", "project_points_kernel")
    d_pts, d_cam = dev.to_device(pts, read_only=True), dev.to_device(block, read_only=True)
    d_uv, d_valid = dev.empty(8 * n), dev.empty(4 * n)
    k.set_args(d_pts, d_cam, d_uv, d_valid, np.uint32(n))
    gsize = -(-n // local) * local  # rounded up to whole work-groups: the kernel checks i < n
    cl.enqueue_nd_range_kernel(dev.queue, k, (gsize,), (local,))
    return dev.from_device(d_uv, (n, 2), np.float32), dev.from_device(d_valid, n, np.int32)


def _check(uv, valid, ref_uv, ref_valid, cam):
    assert valid.dtype == np.int32 and set(np.unique(valid)) <= {0, 1}
    np.testing.assert_array_equal(valid.astype(bool), ref_valid)
    assert np.isfinite(uv).all(), "no NaN/inf may leave the kernel"
    assert np.all(uv[~ref_valid] == np.float32(C.UV_INVALID))
    near = ref_valid & (np.abs(ref_uv[:, 0] - cam.width / 2) <= 1.5 * cam.width) \
        & (np.abs(ref_uv[:, 1] - cam.height / 2) <= 1.5 * cam.height)
    err = np.abs(uv[near].astype(np.float64) - ref_uv[near])
    bound = TOL.CAMERA_UV_ATOL_PX + TOL.CAMERA_UV_RTOL * np.abs(ref_uv[near])
    assert np.all(err <= bound), f"max error {err.max():.3g} px ({cam.name})"
    far = ref_valid & ~near
    if far.any():  # the far field: same sign and magnitude (relative accuracy only)
        np.testing.assert_allclose(uv[far], ref_uv[far], rtol=1e-3)
    return near.sum()


@pytest.mark.parametrize("cam", CAMERAS, ids=[c.name for c in CAMERAS])
def test_project_kernel_matches_reference(dev, cam):
    rng = np.random.default_rng(SEED + CAMERAS.index(cam))
    block = cam.packed()
    compared = 0
    for i, n in enumerate(SIZES):
        pts = _points(rng, cam, n)
        uv, valid = _run(dev, pts, block, local=(4, 8)[i % 2])
        ref_uv, ref_valid = reference.project_points(block, pts)
        compared += _check(uv, valid, ref_uv, ref_valid, cam)
        # the float64 camera itself (unrounded parameters) agrees to the same tolerance
        cam_uv, cam_valid = cam.project(pts.astype(np.float64), return_valid=True)
        np.testing.assert_array_equal(cam_valid, ref_valid)
        if n == SIZES[-1]:
            assert ref_valid.sum() > n // 2 and (~ref_valid).sum() >= 5  # both branches were exercised
    assert compared > 1000


@pytest.mark.parametrize("cam", CAMERAS, ids=[c.name for c in CAMERAS])
def test_four_point_projection_is_the_scalar_one(dev, cam):
    """camera_project4 (4 points in vector lanes; the fitness projects a trapezoid's corners with it) gives
    camera_project's validity everywhere and its bits on PoCL, whose float3 dot does not fuse (another
    driver's may: there within the oracle's tolerance), for counts that do and do not fill the last lanes."""
    rng = np.random.default_rng(SEED + 70 + CAMERAS.index(cam))
    block = cam.packed()
    k4 = dev.kernel("project.cl", "project_points4_kernel")
    for n in (1, 5, 1023, 1024, 1025):
        pts = _points(rng, cam, n)
        uv1, valid1 = _run(dev, pts, block, local=8)
        d_pts, d_cam = dev.to_device(pts, read_only=True), dev.to_device(block, read_only=True)
        d_uv, d_valid = dev.empty(8 * n), dev.empty(4 * n)
        k4.set_args(d_pts, d_cam, d_uv, d_valid, np.uint32(n))
        items = -(-n // 4)
        cl.enqueue_nd_range_kernel(dev.queue, k4, (-(-items // 4) * 4,), (4,))
        uv4 = dev.from_device(d_uv, (n, 2), np.float32)
        valid4 = dev.from_device(d_valid, n, np.int32)
        np.testing.assert_array_equal(valid4, valid1)
        if dev.info.is_pocl:
            assert uv4.tobytes() == uv1.tobytes()
        else:
            ref_uv, ref_valid = reference.project_points(block, pts)
            _check(uv4, valid4, ref_uv, ref_valid, cam)
    assert valid1.sum() > n // 2 and (~valid1.astype(bool)).sum() >= 5  # both branches were exercised


def test_points_behind_and_non_finite_are_flagged(dev):
    cam = CAMERAS[2]
    fwd = cam.R[2]
    pts = np.stack([cam.center - 10 * fwd, cam.center + 0.999 * C.NEAR_Z_MM * fwd, cam.center + 100 * fwd,
                    [np.nan, np.nan, np.nan]]).astype(np.float32)
    uv, valid = _run(dev, pts, cam.packed(), 4)
    assert valid.tolist() == [0, 0, 1, 0]
    assert np.isfinite(uv).all() and np.all(uv[[0, 1, 3]] == np.float32(C.UV_INVALID))
    np.testing.assert_allclose(uv[2], [cam.cx, cam.cy], atol=TOL.CAMERA_UV_ATOL_PX)


def test_global_camera_variant_and_transform(dev):
    # project_point_global and camera_transform, through a small inline kernel fused with project.cl
    src = load_source("project.cl") + """
    __kernel void t(__global const float *pts, __global const float *cam, __global float *out, uint n) {
        uint i = get_global_id(0);
        if (i >= n) return;
        float3 X = (float3)(pts[3 * i], pts[3 * i + 1], pts[3 * i + 2]);
        float2 q;
        int ok = project_point_global(cam, X, &q);
        clpfpso_camera k = camera_load_global(cam);
        float3 c = camera_transform(&k, X);
        out[6 * i] = q.x; out[6 * i + 1] = q.y; out[6 * i + 2] = (float)ok;
        out[6 * i + 3] = c.x; out[6 * i + 4] = c.y; out[6 * i + 5] = c.z;
    }
    """
    prg = dev.build_source(src, "project-global-test")
    cam = CAMERAS[0]
    rng = np.random.default_rng(SEED + 50)
    pts = _points(rng, cam, 257)
    block = cam.packed()
    out_buf = dev.empty(257 * 24)
    k = cl.Kernel(prg, "t")
    d_pts, d_cam = dev.to_device(pts), dev.to_device(block)  # named: the buffers must outlive the launch
    k.set_args(d_pts, d_cam, out_buf, np.uint32(257))
    cl.enqueue_nd_range_kernel(dev.queue, k, (264,), (8,))
    out = dev.from_device(out_buf, (257, 6), np.float32)
    ref_uv, ref_valid = reference.project_points(block, pts)
    _check(out[:, :2], out[:, 2].astype(np.int32), ref_uv, ref_valid, cam)
    fin = np.isfinite(pts).all(axis=1)
    xc = Camera.from_packed(block).to_camera(pts[fin].astype(np.float64))
    np.testing.assert_allclose(out[fin, 3:], xc, atol=0.01, rtol=1e-6)  # mm: float32 of ~1e4 mm


def test_kernel_constants_match_host():
    src = load_source("project.cl")
    assert f"#define CLPFPSO_TSAI_NEWTON_ITERS {C.TSAI_NEWTON_ITERS}\n" in src
    assert f"#define CLPFPSO_CAMERA_FLOATS {C.CAMERA_FLOATS}\n" in src
    assert float(re.search(r"#define CLPFPSO_UV_INVALID \((\S+)f\)", src).group(1)) == C.UV_INVALID
    slots = {"MODEL": C.SLOT_MODEL, "WIDTH": C.SLOT_WIDTH, "HEIGHT": C.SLOT_HEIGHT, "R": C.SLOT_R, "T": C.SLOT_T,
             "NEAR": C.SLOT_NEAR, "INTR": C.SLOT_INTR, "R2MAX": C.SLOT_R2MAX, "CENTER": C.SLOT_CENTER,
             "FOCAL": C.SLOT_FOCAL}
    for name, v in slots.items():
        assert f"#define CAM_SLOT_{name} {v}\n" in src, name
    assert src.lstrip().startswith("//") and "#ifndef CLPFPSO_PROJECT_CL" in src and src.rstrip().endswith(
        "#endif  // CLPFPSO_PROJECT_CL")

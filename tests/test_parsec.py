"""PARSEC bodytrack import: bodytrack's kinematics, and the real sequence's initial pose against its masks."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from clpfpso.errors import InputError
from clpfpso.parsec import bodytrack_joints, import_parsec, read_body_shape, read_pose
from clpfpso.sequence import JOINT_NAMES, load_sequence

IX = {n: i for i, n in enumerate(JOINT_NAMES)}


def test_bodytrack_zero_pose_geometry():
    """At zero angles bodytrack's cones are axis-aligned: check every segment length and direction."""
    rng = np.random.default_rng(21)
    L = rng.uniform(100, 500, 18)
    pose = np.zeros(31)
    pose[3:6] = [100.0, -200.0, 900.0]
    J = bodytrack_joints(pose, L)
    d = lambda a, b: np.linalg.norm(J[IX[a]] - J[IX[b]])  # noqa: E731
    np.testing.assert_allclose([d("lhip", "lknee"), d("lknee", "lankle"), d("rhip", "rknee"), d("rknee", "rankle")],
                               [L[2], L[3], L[6], L[7]], rtol=1e-12)
    np.testing.assert_allclose([d("lshoulder", "lelbow"), d("lelbow", "lwrist"), d("rshoulder", "relbow"),
                                d("relbow", "rwrist"), d("thorax", "head")], [L[10], L[11], L[14], L[15], L[17]],
                               rtol=1e-12)
    np.testing.assert_allclose(J[IX["thorax"]] - pose[3:6], [0, 0, L[0]], atol=1e-9)   # torso cone up +z
    np.testing.assert_allclose(J[IX["lhip"]] - pose[3:6], [0, L[1], 0], atol=1e-9)
    np.testing.assert_allclose(J[IX["rhip"]] - pose[3:6], [0, -L[5], 0], atol=1e-9)
    assert J[IX["lankle"], 2] < J[IX["lknee"], 2] < J[IX["lhip"], 2]                  # legs hang down
    assert J[IX["head"], 2] > J[IX["thorax"], 2]


def test_read_errors(tmp_path):
    p = tmp_path / "pose.txt"
    p.write_text("1 2 3")
    with pytest.raises(InputError, match="needs 31 numbers"):
        read_pose(p)
    p.write_text("1 2 x")
    with pytest.raises(InputError, match="not a number"):
        read_body_shape(p)
    with pytest.raises(InputError, match="no CAM1"):
        import_parsec(tmp_path, tmp_path / "out")


def test_import_sequence_b2_init_inside_masks(shared_data, tmp_path):
    src = shared_data / "parsec-bodytrack" / "sequenceB_2"
    if not src.is_dir():
        pytest.skip("sequenceB_2 not in shared data")
    out = import_parsec(src, tmp_path / "b2")
    seq = load_sequence(out)
    assert len(seq.cameras) == 4 and seq.n_frames == 2 and seq.has_masks and seq.init_frame == 0
    assert all((c.width, c.height) == (640, 480) for c in seq.cameras)
    J = seq.init_joints
    assert 1550 < J[IX["head"], 2] < 1900 and J[IX["lankle"], 2] < 150 and J[IX["rankle"], 2] < 150
    inside = total = 0
    for cam, mask in zip(seq.cameras, seq.masks(0)):
        grown = cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0   # 2 px: cone vs silhouette edge
        for u, v in cam.project(J):
            total += 1
            x, y = int(round(u)), int(round(v))
            inside += bool(0 <= x < cam.width and 0 <= y < cam.height and grown[y, x])
    assert inside / total >= 0.95, inside / total
    # a pose far off the subject does not: the check can fail
    off = J + np.array([600.0, 0.0, 0.0])
    miss = sum(not (0 <= int(round(u)) < 640 and 0 <= int(round(v)) < 480 and m[int(round(v)), int(round(u))])
               for cam, m in zip(seq.cameras, seq.masks(0)) for u, v in cam.project(off))
    assert miss > 0.3 * total

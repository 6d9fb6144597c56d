"""A ring of k pinhole cameras 4 m around the origin, 1 m up, looking at it (tests of launches and fused paths)."""
from __future__ import annotations

import numpy as np

from clpfpso.camera import Camera


def ring_cameras(k: int, width: int, height: int, focal: float, phase: float = 0.0) -> list:
    K = np.array([[focal, 0, width / 2], [0, focal, height / 2], [0, 0, 1]])
    cams = []
    for i, a in enumerate(np.linspace(0, 2 * np.pi, k, endpoint=False) + phase):
        c = np.array([4000 * np.cos(a), 4000 * np.sin(a), 1000.0])
        z = -c / np.linalg.norm(c)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        cams.append(Camera.opencv(f"c{i}", width, height, K, np.zeros(5), R, -R @ c))
    return cams

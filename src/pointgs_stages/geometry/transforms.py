"""4x4 similarity transforms ``x -> s R x + t`` taken apart, for the align stage that finds them and the transfer
stage that applies them."""

from __future__ import annotations

import numpy as np


def decompose_similarity(matrix: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """``(scale, R, t)`` of a 4x4 similarity ``x -> s R x + t`` (R the nearest rotation)."""
    linear = matrix[:3, :3]
    scale = float(np.cbrt(np.linalg.det(linear)))
    u, _, vt = np.linalg.svd(linear / scale)
    rotation = u @ vt
    if np.linalg.det(rotation) < 0:
        u[:, -1] *= -1
        rotation = u @ vt
    return scale, rotation, matrix[:3, 3].copy()

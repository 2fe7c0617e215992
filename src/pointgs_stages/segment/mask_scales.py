"""3D scale of a mask (GARField / SAGA): one mask at a time (reference) or every region of a partition at once.

``s = 2 * sqrt(var(X) + var(Y) + var(Z))`` of the world points of the mask's pixels left after a 3x3 erosion.
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit

from pointgs_stages.geometry.cameras import backproject, camera_to_world


def mask_scale(mask: np.ndarray, depth: np.ndarray, K: np.ndarray, world_to_camera: np.ndarray) -> float | None:
    """3D scale of one mask (reference implementation; GARField / SAGA).

    Erodes the mask with a 3x3 kernel (the image border does not erode, as in ``cv2.erode``), back-projects its
    pixels with depth > 0 to world coordinates and returns ``2 * sqrt(var(X) + var(Y) + var(Z))``.

    Args:
        mask: the mask. [H, W] bool.
        depth: rendered camera z (0 = none). [H, W].
        K: intrinsics. [3, 3].
        world_to_camera: camera pose. [4, 4].

    Returns:
        The scale, or None when no pixel with depth > 0 remains after erosion.
    """
    eroded = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    keep = eroded & (depth > 0)
    if not keep.any():
        return None
    world = camera_to_world(backproject(depth, K)[keep], world_to_camera)
    return float(2.0 * np.sqrt(np.sum(np.var(world, axis=0))))


def partition_scales(
    labels: np.ndarray, n_regions: int, depth: np.ndarray, world_points: np.ndarray
) -> np.ndarray:
    """3D scale of every region of a partition at once (fast path of :func:`mask_scale`).

    A pixel survives the 3x3 erosion of its region's mask exactly when every in-image pixel of its 3x3
    neighbourhood has the same label, so one pass over the label image erodes all regions together.

    Args:
        labels: region id per pixel, -1 = none. [H, W] int.
        n_regions: number of regions (ids 0..n_regions-1).
        depth: rendered camera z. [H, W].
        world_points: world coordinates of every pixel. [H, W, 3].

    Returns:
        Scale per region, NaN where no eroded pixel with depth > 0 remains. [n_regions] float64.
    """
    padded = np.pad(labels, 1, mode="edge")
    height, width = labels.shape
    interior = labels >= 0
    for dv in (0, 1, 2):
        for du in (0, 1, 2):
            if dv == 1 and du == 1:
                continue
            interior &= padded[dv : dv + height, du : du + width] == labels
    interior &= depth > 0
    ids = labels[interior]
    pts = world_points[interior]
    pts = pts - pts.mean(axis=0) if len(pts) else pts
    counts = np.bincount(ids, minlength=n_regions).astype(np.float64)
    total_var = np.zeros(n_regions)
    safe = np.maximum(counts, 1.0)
    for axis in range(3):
        s1 = np.bincount(ids, weights=pts[:, axis], minlength=n_regions)
        s2 = np.bincount(ids, weights=pts[:, axis] ** 2, minlength=n_regions)
        total_var += np.maximum(s2 / safe - (s1 / safe) ** 2, 0.0)
    scales = 2.0 * np.sqrt(total_var)
    scales[counts == 0] = np.nan
    return scales


@njit(cache=True)
def _partition_moments(labels, depth, world, n_regions, centre):
    """Fast path of :func:`partition_scales`: per-region count, sum and sum of squares of eroded pixels."""
    height, width = labels.shape
    counts = np.zeros(n_regions, np.float64)
    sums = np.zeros((n_regions, 3), np.float64)
    squares = np.zeros((n_regions, 3), np.float64)
    for r in range(height):
        for c in range(width):
            label = labels[r, c]
            if label < 0 or depth[r, c] <= 0:
                continue
            interior = True
            for dr in range(-1, 2):
                rr = min(max(r + dr, 0), height - 1)
                for dc in range(-1, 2):
                    cc = min(max(c + dc, 0), width - 1)
                    if labels[rr, cc] != label:
                        interior = False
            if not interior:
                continue
            counts[label] += 1.0
            for i in range(3):
                x = world[r, c, i] - centre[i]
                sums[label, i] += x
                squares[label, i] += x * x
    return counts, sums, squares


def partition_scales_fast(
    labels: np.ndarray, n_regions: int, depth: np.ndarray, world_points: np.ndarray
) -> np.ndarray:
    """Numba version of :func:`partition_scales` (same arguments and result)."""
    valid = (labels >= 0) & (depth > 0)
    centre = world_points[valid].mean(axis=0) if valid.any() else np.zeros(3)
    counts, sums, squares = _partition_moments(
        np.ascontiguousarray(labels, np.int32), np.ascontiguousarray(depth), np.ascontiguousarray(world_points),
        int(n_regions), centre.astype(np.float64),
    )  # fmt: skip
    safe = np.maximum(counts, 1.0)[:, None]
    total_var = np.maximum(squares / safe - (sums / safe) ** 2, 0.0).sum(axis=1)
    scales = 2.0 * np.sqrt(total_var)
    scales[counts == 0] = np.nan
    return scales

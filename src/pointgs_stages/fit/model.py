"""The fit's initialisation (voxel downsampling, the scene extent) and its position learning-rate schedule; the
trainable model itself, which the render stage renders with too, is :class:`pointgs_stages.splat.model.GaussianModel`.
"""

from __future__ import annotations

import math

import numpy as np


# ---------------------------------------------------------------------------------------------------------------
# Initialisation


def voxel_downsample(xyz: np.ndarray, rgb: np.ndarray, budget: int) -> tuple[np.ndarray, np.ndarray]:
    """Averages points per voxel with the smallest voxel size (within 2 %) that leaves at most ``budget`` voxels.

    Args:
        xyz: positions. [N, 3].
        rgb: colours. [N, 3].
        budget: maximum number of output points.

    Returns:
        (xyz, rgb) of the voxel means; the input itself when it already fits. [M, 3] each, M <= budget.
    """
    if len(xyz) <= budget:
        return xyz, rgb
    lo_corner = xyz.min(axis=0)
    extent = float(np.max(xyz.max(axis=0) - lo_corner)) or 1.0

    def voxelise(size: float) -> tuple[np.ndarray, int]:
        keys = np.floor((xyz - lo_corner) / size).astype(np.int64)
        _, inverse = np.unique(keys, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        return inverse, int(inverse.max()) + 1

    # the occupied-voxel count falls monotonically (up to grid aliasing) as the voxel grows: bisect on log size
    lo, hi = extent * 1e-6, extent
    inverse, count = voxelise(hi)
    best = (inverse, count)
    for _ in range(40):
        mid = math.sqrt(lo * hi)
        inverse, count = voxelise(mid)
        if count <= budget:
            hi, best = mid, (inverse, count)
        else:
            lo = mid
        if hi / lo < 1.02:
            break
    inverse, count = best
    weight = np.bincount(inverse, minlength=count).astype(np.float64)[:, None]
    mean = lambda values: np.stack(  # noqa: E731
        [np.bincount(inverse, values[:, i], minlength=count) for i in range(3)], axis=1
    ) / weight
    return mean(xyz), mean(rgb)


def scene_extent(world_to_camera: np.ndarray, xyz: np.ndarray) -> float:
    """3D-GS's ``cameras_extent``: 1.1 x the largest distance of a camera centre from their mean.

    Falls back to half the diagonal of the points' bounding box when the cameras coincide (one view).
    """
    rotation, translation = world_to_camera[:, :3, :3], world_to_camera[:, :3, 3]
    centres = -np.einsum("vji,vj->vi", rotation, translation)
    radius = float(np.linalg.norm(centres - centres.mean(axis=0), axis=1).max()) * 1.1
    if radius <= 1e-9:
        radius = 0.5 * float(np.linalg.norm(xyz.max(axis=0) - xyz.min(axis=0))) or 1.0
    return radius


def expon_lr(step: int, total: int, lr_init: float, lr_final: float) -> float:
    """3D-GS's log-linear interpolation from ``lr_init`` (step 0) to ``lr_final`` (step ``total``)."""
    t = min(max(step / max(total, 1), 0.0), 1.0)
    if lr_init <= 0 or lr_final <= 0:
        return lr_init * (1 - t) + lr_final * t
    return math.exp(math.log(lr_init) * (1 - t) + math.log(lr_final) * t)

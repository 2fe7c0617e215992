"""Surface normals of a rendered depth map: numpy reference and numba kernel.

Back-projection itself (:func:`~pointgs_stages.geometry.cameras.backproject`) is shared camera maths.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def depth_normals(points: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Unit normals from back-projected depth gradients, facing the camera.

    Each tangent uses the one-sided neighbour difference with the smaller depth change, so pixels next to an
    occlusion edge take their normal from their own surface.

    Args:
        points: camera-frame points. [H, W, 3].
        valid: pixels with a surface. [H, W] bool.

    Returns:
        Normals, zero where no tangent pair exists. [H, W, 3] float64.
    """
    height, width = valid.shape

    def tangent(axis: int) -> np.ndarray:
        diff = np.diff(points, axis=axis)
        both = valid[1:, :] & valid[:-1, :] if axis == 0 else valid[:, 1:] & valid[:, :-1]
        cost = np.where(both, np.abs(diff[..., 2]), np.inf)
        pad_shape = (1, width) if axis == 0 else (height, 1)
        inf_pad = np.full(pad_shape, np.inf)
        zero_pad = np.zeros(pad_shape + (3,))
        fwd_cost = np.concatenate([cost, inf_pad], axis=axis)
        bwd_cost = np.concatenate([inf_pad, cost], axis=axis)
        fwd = np.concatenate([diff, zero_pad], axis=axis)
        bwd = np.concatenate([zero_pad, diff], axis=axis)
        use_fwd = fwd_cost <= bwd_cost
        t = np.where(use_fwd[..., None], fwd, bwd)
        t[~np.isfinite(np.minimum(fwd_cost, bwd_cost))] = 0.0
        return t

    normals = np.cross(tangent(1), tangent(0))
    norm = np.linalg.norm(normals, axis=-1, keepdims=True)
    normals = np.where(norm > 0, normals / np.maximum(norm, 1e-300), 0.0)
    facing_away = np.sum(normals * points, axis=-1) > 0
    normals[facing_away] *= -1.0
    normals[~valid] = 0.0
    return normals


@njit(cache=True)
def _tangent(points, valid, r, c, dr, dc):
    """One-sided difference along (dr, dc) with the smaller depth change; ok=False when neither side exists."""
    height, width = valid.shape
    fwd_cost = np.inf
    bwd_cost = np.inf
    if r + dr < height and c + dc < width and valid[r + dr, c + dc]:
        fwd_cost = abs(points[r + dr, c + dc, 2] - points[r, c, 2])
    if r - dr >= 0 and c - dc >= 0 and valid[r - dr, c - dc]:
        bwd_cost = abs(points[r, c, 2] - points[r - dr, c - dc, 2])
    if fwd_cost == np.inf and bwd_cost == np.inf:
        return False, 0.0, 0.0, 0.0
    if fwd_cost <= bwd_cost:
        return (
            True,
            points[r + dr, c + dc, 0] - points[r, c, 0],
            points[r + dr, c + dc, 1] - points[r, c, 1],
            points[r + dr, c + dc, 2] - points[r, c, 2],
        )
    return (
        True,
        points[r, c, 0] - points[r - dr, c - dc, 0],
        points[r, c, 1] - points[r - dr, c - dc, 1],
        points[r, c, 2] - points[r - dr, c - dc, 2],
    )


@njit(cache=True)
def _depth_normals_kernel(points, valid, out):
    """Fast path of :func:`depth_normals` (same one-sided tangent choice, same orientation)."""
    height, width = valid.shape
    for r in range(height):
        for c in range(width):
            out[r, c, 0] = 0.0
            out[r, c, 1] = 0.0
            out[r, c, 2] = 0.0
            if not valid[r, c]:
                continue
            okx, tx0, tx1, tx2 = _tangent(points, valid, r, c, 0, 1)
            oky, ty0, ty1, ty2 = _tangent(points, valid, r, c, 1, 0)
            if not (okx and oky):
                continue
            n0 = tx1 * ty2 - tx2 * ty1
            n1 = tx2 * ty0 - tx0 * ty2
            n2 = tx0 * ty1 - tx1 * ty0
            norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            if norm == 0.0:
                continue
            if n0 * points[r, c, 0] + n1 * points[r, c, 1] + n2 * points[r, c, 2] > 0:
                norm = -norm
            out[r, c, 0] = n0 / norm
            out[r, c, 1] = n1 / norm
            out[r, c, 2] = n2 / norm


def depth_normals_fast(points: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Numba version of :func:`depth_normals`. points [H, W, 3], valid [H, W] bool -> [H, W, 3] float64."""
    out = np.empty(points.shape, np.float64)
    _depth_normals_kernel(np.ascontiguousarray(points, np.float64), np.ascontiguousarray(valid), out)
    return out

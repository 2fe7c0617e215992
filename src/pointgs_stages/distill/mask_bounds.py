"""Masks at sampled pixels: a view's masks as run-length boundaries, point look-ups without decoding a mask.

:func:`view_masks` builds a :class:`ViewMaskBounds` (masks finest first, with their scales and areas) from a
masks.h5's RLE arrays; :func:`covered_pixels` and :func:`membership` answer which pixels the masks hold.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit


@dataclass
class ViewMaskBounds:
    """One view's masks, finest first, as run-length boundaries (cheap point look-ups).

    Attributes:
        bounds: Per mask, the cumulative run ends (``np.cumsum(runs)``); pixel p is inside when
            ``searchsorted(bounds, p, 'right')`` is odd.
        scales: 3D scale of each mask, ascending. [m].
        areas: Pixel count of each mask. [m].
    """

    bounds: list[np.ndarray]
    scales: np.ndarray
    areas: np.ndarray
    flat_bounds: np.ndarray = field(init=False, repr=False)  # every mask's bounds end to end [B] int64
    bound_ptr: np.ndarray = field(init=False, repr=False)  # mask a's are flat_bounds[bound_ptr[a]:bound_ptr[a + 1]]

    def __post_init__(self) -> None:
        sizes = np.array([len(b) for b in self.bounds], dtype=np.int64)
        self.bound_ptr = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.flat_bounds = (np.concatenate(self.bounds).astype(np.int64) if self.bounds else np.zeros(0, np.int64))


def view_masks(runs: np.ndarray, offsets: np.ndarray, ids: np.ndarray, scales: np.ndarray, areas: np.ndarray) -> ViewMaskBounds:
    """Builds a :class:`ViewMaskBounds` from a masks.h5's RLE arrays for the masks ``ids`` of one view."""
    order = np.argsort(scales[ids], kind="stable")
    ids = ids[order]
    bounds = [np.cumsum(runs[offsets[i] : offsets[i + 1]].astype(np.int64)) for i in ids]
    return ViewMaskBounds(bounds, scales[ids].astype(np.float64), areas[ids].astype(np.float64))


def covered_pixels(masks: ViewMaskBounds, n_pixels: int) -> np.ndarray:
    """Pixels inside at least one of a view's masks, from the run boundaries (no mask is decoded). [n_pixels] bool."""
    starts = [bounds[0 : 2 * (len(bounds) // 2) : 2] for bounds in masks.bounds]  # runs alternate 0s, 1s, ...
    ends = [bounds[1 : 2 * (len(bounds) // 2) : 2] for bounds in masks.bounds]
    if not starts:
        return np.zeros(n_pixels, bool)
    depth = np.bincount(np.concatenate(starts), minlength=n_pixels + 1)
    depth -= np.bincount(np.concatenate(ends), minlength=n_pixels + 1)
    return np.cumsum(depth[:n_pixels]) > 0


def membership_reference(masks: ViewMaskBounds, pixels: np.ndarray) -> np.ndarray:
    """:func:`membership` by one ``searchsorted`` per mask (any pixel order). [m, P] bool."""
    out = np.zeros((len(masks.bounds), len(pixels)), dtype=bool)
    for a, bounds in enumerate(masks.bounds):
        out[a] = (np.searchsorted(bounds, pixels, side="right") & 1).astype(bool)
    return out


@njit(cache=True)
def _membership_sorted_kernel(flat_bounds, bound_ptr, pixels, out):  # pragma: no cover - compiled
    # pixels ascending: each mask's bounds are walked once beside them; the count of bounds <= p is odd inside
    for a in range(len(bound_ptr) - 1):
        lo, hi = bound_ptr[a], bound_ptr[a + 1]
        k = lo
        for j in range(len(pixels)):
            p = pixels[j]
            while k < hi and flat_bounds[k] <= p:
                k += 1
            out[a, j] = (k - lo) & 1


def membership(masks: ViewMaskBounds, pixels: np.ndarray) -> np.ndarray:
    """Which masks hold which pixels. pixels: flat indices [P]. Returns [m, P] bool (masks finest first).

    Pixels in ascending order (distill's sampled pool rows) take one merge walk per mask (numba); any other order
    takes :func:`membership_reference`. Both give the same array.
    """
    pixels = np.ascontiguousarray(pixels, dtype=np.int64)
    if len(pixels) > 1 and np.any(pixels[1:] < pixels[:-1]):
        return membership_reference(masks, pixels)
    out = np.zeros((len(masks.bounds), len(pixels)), dtype=np.uint8)
    _membership_sorted_kernel(masks.flat_bounds, masks.bound_ptr, pixels, out)
    return out.view(bool)

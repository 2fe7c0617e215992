"""Masks at sampled pixels: a view's masks as run-length boundaries, point look-ups without decoding a mask.

:func:`view_masks` builds a :class:`ViewMaskBounds` (masks finest first, with their scales and areas) from a
masks.h5's RLE arrays; :func:`covered_pixels` and :func:`membership` answer which pixels the masks hold.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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


def membership(masks: ViewMaskBounds, pixels: np.ndarray) -> np.ndarray:
    """Which masks hold which pixels. pixels: flat indices [P]. Returns [m, P] bool (masks finest first)."""
    out = np.zeros((len(masks.bounds), len(pixels)), dtype=bool)
    for a, bounds in enumerate(masks.bounds):
        out[a] = (np.searchsorted(bounds, pixels, side="right") & 1).astype(bool)
    return out

"""Sparse per-view compositing weights: a view's rasterizer weights kept over a pool of mask-covered pixels.

:func:`composite_view_weights` asks the rasterizer for every (pixel, Gaussian, weight) entry of a view;
:func:`pool_weights` (numba, tested against :func:`pool_weights_reference`) keeps each pool pixel's heaviest entries
as CSR rows (:class:`ViewWeights`); :func:`gather_rows` reads the entries of sampled rows.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numba import njit, prange


@dataclass
class ViewWeights:
    """One view's compositing weights over a pool of mask-covered pixels, as CSR rows.

    Attributes:
        pixels: Flat pixel index (row-major) of each pool row. [P] int32.
        row_ptr: Row r's entries are ``[row_ptr[r], row_ptr[r + 1])``. [P + 1] int64.
        gaussians: Gaussian index of each entry. [E] int32.
        weights: Compositing weight of each entry. [E] float32.
    """

    pixels: np.ndarray
    row_ptr: np.ndarray
    gaussians: np.ndarray
    weights: np.ndarray

    @property
    def nbytes(self) -> int:
        return self.pixels.nbytes + self.row_ptr.nbytes + self.gaussians.nbytes + self.weights.nbytes


def pool_weights_reference(
    pixel_index: np.ndarray,
    gaussian_index: np.ndarray,
    weight: np.ndarray,
    pool_pixels: np.ndarray,
    max_entries: int,
) -> ViewWeights:
    """Restricts a view's per-pixel compositing entries to a pool of pixels, keeping each pixel's heaviest ones.

    The plain numpy version (searchsorted + a global lexsort); :func:`pool_weights` computes the same faster and is
    tested against it.

    Args:
        pixel_index: Flat pixel of each entry. [E] int.
        gaussian_index: Gaussian of each entry. [E] int.
        weight: Compositing weight of each entry. [E] float.
        pool_pixels: The pixels to keep, sorted ascending, unique. [P] int.
        max_entries: At most this many entries per pixel (the heaviest).

    Returns:
        The pool's CSR rows in ``pool_pixels`` order (a pool pixel no Gaussian reaches has an empty row).
    """
    pixel_index = np.asarray(pixel_index, dtype=np.int64)
    pool_pixels = np.asarray(pool_pixels, dtype=np.int64)
    row = np.searchsorted(pool_pixels, pixel_index)
    row_clipped = np.minimum(row, max(len(pool_pixels) - 1, 0))
    keep = (row < len(pool_pixels)) & (pool_pixels[row_clipped] == pixel_index) if len(pool_pixels) else row < 0
    row, gauss, w = row[keep], np.asarray(gaussian_index)[keep], np.asarray(weight, dtype=np.float32)[keep]
    # sort by row, heaviest first within a row, then keep the first max_entries of every row
    order = np.lexsort((-w, row))
    row, gauss, w = row[order], gauss[order], w[order]
    counts = np.bincount(row, minlength=len(pool_pixels))
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]) if len(counts) else np.zeros(0, np.int64)
    rank = np.arange(len(row)) - np.repeat(starts, counts)
    keep = rank < max_entries
    row, gauss, w = row[keep], gauss[keep], w[keep]
    row_ptr = np.zeros(len(pool_pixels) + 1, np.int64)
    row_ptr[1:] = np.cumsum(np.bincount(row, minlength=len(pool_pixels)))
    return ViewWeights(pool_pixels.astype(np.int32), row_ptr, gauss.astype(np.int32), w.astype(np.float32))


@njit(cache=True)
def _bucket_by_row_kernel(pixel_index, row_of_pixel, n_rows):  # pragma: no cover - compiled
    # counting sort of the pool's entries by row; stable, so entries keep their input order within a row
    counts = np.zeros(n_rows, np.int64)
    for e in range(len(pixel_index)):
        r = row_of_pixel[pixel_index[e]]
        if r >= 0:
            counts[r] += 1
    starts = np.zeros(n_rows + 1, np.int64)
    for r in range(n_rows):
        starts[r + 1] = starts[r] + counts[r]
    entries = np.empty(starts[n_rows], np.int64)
    fill = starts[:n_rows].copy()
    for e in range(len(pixel_index)):
        r = row_of_pixel[pixel_index[e]]
        if r >= 0:
            entries[fill[r]] = e
            fill[r] += 1
    return starts, entries


@njit(parallel=True, cache=True)
def _heaviest_per_row_kernel(starts, entries, gaussian_index, weight, max_entries):  # pragma: no cover - compiled
    n_rows = len(starts) - 1
    row_ptr = np.zeros(n_rows + 1, np.int64)
    for r in range(n_rows):
        row_ptr[r + 1] = row_ptr[r] + min(starts[r + 1] - starts[r], max_entries)
    gauss_out = np.empty(row_ptr[n_rows], np.int32)
    weight_out = np.empty(row_ptr[n_rows], np.float32)
    for r in prange(n_rows):
        lo, hi = starts[r], starts[r + 1]
        n = hi - lo
        if n == 0:
            continue
        # the first m of a stable sort by descending weight (ties keep their input order, as the reference's
        # lexsort): an insertion sort into m slots for the usual few kept entries (an entry no heavier than the
        # m-th kept so far can never enter), a merge sort when many are kept
        m = row_ptr[r + 1] - row_ptr[r]
        if m <= 64:
            order = np.empty(m, np.int64)
            kept = 0
            for a in range(n):
                e = entries[lo + a]
                if kept < m:
                    b = kept
                    kept += 1
                elif weight[order[m - 1]] < weight[e]:
                    b = m - 1
                else:
                    continue
                while b > 0 and weight[order[b - 1]] < weight[e]:
                    order[b] = order[b - 1]
                    b -= 1
                order[b] = e
        else:
            order = entries[lo:hi][np.argsort(-weight[entries[lo:hi]], kind="mergesort")]
        out = row_ptr[r]
        for k in range(row_ptr[r + 1] - row_ptr[r]):
            gauss_out[out + k] = gaussian_index[order[k]]
            weight_out[out + k] = weight[order[k]]
    return row_ptr, gauss_out, weight_out


def pool_weights(
    pixel_index: np.ndarray,
    gaussian_index: np.ndarray,
    weight: np.ndarray,
    pool_pixels: np.ndarray,
    max_entries: int,
) -> ViewWeights:
    """Restricts a view's per-pixel compositing entries to a pool of pixels, keeping each pixel's heaviest ones.

    A pixel -> pool row look-up table and a counting sort by row replace a search and a global sort over all
    entries; each row is then sorted on its own (numba, rows in parallel). Equals :func:`pool_weights_reference`.

    Args:
        pixel_index: Flat pixel of each entry (>= 0). [E] int.
        gaussian_index: Gaussian of each entry. [E] int.
        weight: Compositing weight of each entry. [E] float.
        pool_pixels: The pixels to keep, sorted ascending, unique. [P] int.
        max_entries: At most this many entries per pixel (the heaviest; among equal weights the earlier entries).

    Returns:
        The pool's CSR rows in ``pool_pixels`` order (a pool pixel no Gaussian reaches has an empty row).
    """
    pixel_index = np.ascontiguousarray(pixel_index, dtype=np.int64)
    pool_pixels = np.asarray(pool_pixels, dtype=np.int64)
    n_pixels = int(max(pixel_index.max(initial=-1), pool_pixels.max(initial=-1))) + 1
    row_of_pixel = np.full(n_pixels, -1, np.int64)
    row_of_pixel[pool_pixels] = np.arange(len(pool_pixels))
    starts, entries = _bucket_by_row_kernel(pixel_index, row_of_pixel, len(pool_pixels))
    row_ptr, gauss, w = _heaviest_per_row_kernel(
        starts, entries, np.ascontiguousarray(gaussian_index, dtype=np.int64),
        np.ascontiguousarray(weight, dtype=np.float32), int(max_entries),
    )  # fmt: skip
    return ViewWeights(pool_pixels.astype(np.int32), row_ptr, gauss, w)


def gather_rows(view: ViewWeights, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The entries of some CSR rows: (output row of each entry, Gaussian, weight), rows renumbered 0..len(rows)-1."""
    starts, ends = view.row_ptr[rows], view.row_ptr[rows + 1]
    counts = ends - starts
    out_row = np.repeat(np.arange(len(rows)), counts)
    offsets = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    entries = np.repeat(starts, counts) + offsets
    return out_row, view.gaussians[entries].astype(np.int64), view.weights[entries]


def composite_view_weights(
    cloud_tensors: dict[str, torch.Tensor], camera: Any, backend: str, min_weight: float, pixels: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The compositing weights of some pixels of one view from the rasterizer: (pixel, gaussian, weight) arrays."""
    from pointgs_stages import splat

    projected = splat.project_gaussians(
        cloud_tensors["means"], cloud_tensors["quats"], cloud_tensors["log_scales"], camera
    )
    pixel, gauss, weight = splat.composite_weights(
        projected, cloud_tensors["opacities"], camera, backend=backend, min_weight=min_weight,
        pixels=torch.from_numpy(np.asarray(pixels, dtype=np.int64)),
    )
    as_np = lambda t: t.detach().cpu().numpy() if isinstance(t, torch.Tensor) else np.asarray(t)  # noqa: E731
    return as_np(pixel), as_np(gauss), as_np(weight)

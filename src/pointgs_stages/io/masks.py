"""Compact storage of many binary image masks: uncompressed run-length encoding (COCO's counts convention).

A mask of H×W pixels is flattened row-major and stored as alternating run lengths, starting with a run of zeros
(possibly of length 0). All masks of a file are concatenated into one int32 array with offsets, so a view's masks are
read with one slice and never as a dense [M, H, W] array.
"""

from __future__ import annotations

import numpy as np


def rle_encode(mask: np.ndarray) -> np.ndarray:
    """Run lengths of a binary mask, row-major, first run counts zeros.

    Args:
        mask: boolean mask. [H, W].

    Returns:
        Run lengths, summing to H*W. [R] int32.
    """
    flat = np.asarray(mask, dtype=bool).ravel()
    if flat.size == 0:
        return np.zeros(1, np.int32)
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    runs = np.diff(bounds)
    if flat[0]:
        runs = np.concatenate([[0], runs])
    return runs.astype(np.int32)


def rle_decode(runs: np.ndarray, height: int, width: int) -> np.ndarray:
    """Inverse of :func:`rle_encode`.

    Args:
        runs: run lengths, first run counts zeros. [R].
        height: image height H.
        width: image width W.

    Returns:
        Boolean mask. [H, W].
    """
    runs = np.asarray(runs, dtype=np.int64)
    if runs.sum() != height * width:
        raise ValueError(f"run lengths sum to {runs.sum()}, expected {height * width}")
    values = np.zeros(len(runs), dtype=bool)
    values[1::2] = True
    return np.repeat(values, runs).reshape(height, width)


def pack_masks(masks: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Encodes masks into one concatenated run array and offsets.

    Args:
        masks: boolean masks, each [H, W].

    Returns:
        ``(runs, offsets)``: concatenated runs [total] int32 and offsets [M + 1] int64; mask i is
        ``runs[offsets[i]:offsets[i + 1]]``.
    """
    encoded = [rle_encode(m) for m in masks]
    offsets = np.zeros(len(encoded) + 1, np.int64)
    offsets[1:] = np.cumsum([len(e) for e in encoded])
    runs = np.concatenate(encoded).astype(np.int32) if encoded else np.zeros(0, np.int32)
    return runs, offsets


def unpack_mask(runs: np.ndarray, offsets: np.ndarray, i: int, height: int, width: int) -> np.ndarray:
    """Decodes mask ``i`` of a :func:`pack_masks` result. [H, W] bool."""
    return rle_decode(runs[offsets[i] : offsets[i + 1]], height, width)

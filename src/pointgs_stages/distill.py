"""Stage distill: SAGA's scale-aware contrastive learning of an affinity feature per Gaussian (PointGS Sec. 3.3).

Geometry is frozen. Every Gaussian carries a learnable D-dimensional feature (D = 32). A scale gate
``S(q) = sigmoid(Linear(1, D)(q))`` multiplies the rendered features, where ``q`` is a mask's 3D scale put through a
uniform quantile transform fitted on all mask scales of the scene part, so gate inputs (and the paper's "scale gate
0.4" used by the cluster stage) are quantiles in [0, 1].

One iteration (facts from SAGA's ``train_contrastive_feature.py``; the code here is our own):

1. One view; ``pixels_per_iter`` pixels covered by at least one mask.
2. ``scales_per_iter`` scales: random masks' scales, each jittered towards the next smaller mask scale, plus the
   smallest mask's scale jittered towards 0 and one scale above the largest. With the view's masks sorted by scale
   (finest first) a sampled scale is a threshold ``t``: masks ``a < t`` are finer than the scale, masks ``a >= t``
   are coarse enough. At threshold ``t`` each pixel belongs to its tightest coarse-enough mask (smallest ``a >= t``);
   two pixels correspond (``Corr_m = 1``) when they share that tightest mask, or share any finer mask (being
   together at a fine scale implies being together at every coarser one). The scale above the largest has no
   coarse-enough mask, so it asks pixels that share any mask to agree.
3. ``Corr_f`` = cosine similarity of the gated, L2-normalised rendered features. Loss (the paper's Eq. 4):
   ``(1 - 2 Corr_m) max(Corr_f, 0)`` averaged separately over the positive and the negative sampled pairs and
   scales, each pair weighted by 1..10 (pairs of small masks weigh more: weight ~ 1 / (mean mask area of u1 x that
   of u2), min-max scaled to [1, 10]). Pairs that SAGA keeps: pairs whose correspondence differs across the sampled
   scales, hard positives (similarity < 0.75 at a positive scale), hard negatives (similarity > 0.5 at a negative
   scale), and a random share of the remaining consistent pairs (about half the inconsistent count each).
4. Plus ``norm_weight * (1 - mean_u ||F(u)||)^2`` on the rendered (ungated) features, with the per-Gaussian
   features normalised before rendering, which keeps rendered features of opaque surfaces near unit length.

Per-Gaussian features are smoothed before rendering: the mean of the L2-normalised raw features of the Gaussian's
``knn_smooth`` nearest Gaussians (centres, computed once), renormalised; during training a random half of the
neighbours is used each iteration (SAGA's dropout 0.5), the output uses all of them.

Rendering is a sparse product. Geometry is frozen, so every view's per-pixel compositing weights are computed once
by the rasterizer (``splat.composite_weights``) and kept as a CSR matrix over a pool of mask-covered pixels
(``pixel_pool_per_view`` pixels, at most ``max_entries_per_pixel`` heaviest entries each, float32). A sampled
pixel's feature is then a few dozen multiply-adds. Features are updated with lazy (sparse) Adam: only the rows of
Gaussians that reached a sampled pixel (and their smoothing neighbours) move in an iteration.

CLI::

    python -m pointgs_stages.distill --gaussians p0/gaussians.ply --renders p0/renders.h5 --masks p0/masks.h5 \
        --features p0/features.h5 --config '{"iterations": 1000}'
"""

from __future__ import annotations

import logging
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numba import njit, prange

from pointgs_stages.cli import Progress, config_to_dict, run_stage
from pointgs_stages.errors import ConfigError, InputError
from pointgs_stages.io import open_h5, read_gaussians_ply, read_h5, write_h5

log = logging.getLogger("pointgs.distill")


@dataclass
class DistillConfig:
    """Parameters of the distill stage.

    Attributes:
        feature_dim: D, the affinity feature's dimension (paper and SAGA: 32).
        iterations: Optimisation steps, one view each. The paper trains 10,000 on a GPU; the CPU default is 1,000
            (bench/distill.py, 100k Gaussians x 150 views of 256x256, 2 threads on an idle 2-core machine: 19 s
            of compositing-weight setup, 15 s of it the rasterizer, plus 0.092 s/iteration: 116 s for the stage,
            within the 5-minute goal; 217 s on the same machine loaded to about 4 by other jobs. The first run
            after an install also compiles the numba kernels once, about 15 s).
        lr: Adam learning rate of the features and the gate (SAGA: 0.0025).
        pixels_per_iter: Mask-covered pixels sampled per iteration (their pairs form the loss).
        scales_per_iter: Scales per iteration, including the smallest mask's and one above the largest.
        knn_smooth: Neighbours (including itself) over which each Gaussian's feature is averaged (SAGA: 16).
            1 disables smoothing.
        smooth_dropout: Fraction of the neighbours used per training iteration (SAGA: 0.5); the output uses all.
        norm_weight: Weight of the rendered-feature norm regulariser (1 - mean ||F(u)||)^2.
        seed: Seed of every random choice (initial features, views, pixels, scales, pair sampling).
        backend: Rasterizer backend for the compositing weights (``splat`` backends: "auto", "cpu", ...).
        quantile_bins: Q, the number of stored scale quantiles (scale at quantile i / (Q - 1)).
        pixel_pool_per_view: Mask-covered pixels per view whose compositing weights are kept (a random subset;
            all covered pixels when fewer). Bounds memory: about pool x entries x 8 bytes per view.
        max_entries_per_pixel: The heaviest compositing entries kept per pixel (the rest carry little weight).
        min_weight: Compositing weights below this are dropped by the rasterizer (1/255 as 3D-GS).
        init_std: Standard deviation of the initial random features.
        clamp_positive: The paper's Eq. 4 uses max(Corr_f, 0) for positive pairs too; False uses Corr_f for
            positives as SAGA's released code does (gradient also for positive pairs with negative similarity).
        hard_positive_below: Positive pairs with similarity below this at some scale are always kept (SAGA 0.75).
        hard_negative_above: Negative pairs with similarity above this at some scale are always kept (SAGA 0.5).
        max_pair_weight: Pair weights range over [1, max_pair_weight] (SAGA: 10); 1 disables the small-mask emphasis.
    """

    feature_dim: int = 32
    iterations: int = 1000
    lr: float = 0.0025
    pixels_per_iter: int = 1000
    scales_per_iter: int = 10
    knn_smooth: int = 16
    smooth_dropout: float = 0.5
    norm_weight: float = 1.0
    seed: int = 0
    backend: str = "auto"
    quantile_bins: int = 1001
    pixel_pool_per_view: int = 16384
    max_entries_per_pixel: int = 16
    min_weight: float = 1.0 / 255.0
    init_std: float = 0.1
    clamp_positive: bool = True
    hard_positive_below: float = 0.75
    hard_negative_above: float = 0.5
    max_pair_weight: float = 10.0

    def __post_init__(self) -> None:
        positive = ("feature_dim", "iterations", "pixels_per_iter", "knn_smooth", "quantile_bins",
                    "pixel_pool_per_view", "max_entries_per_pixel")  # fmt: skip
        for name in positive:
            if getattr(self, name) < 1:
                raise ConfigError(f"config key distill.{name} must be >= 1, got {getattr(self, name)}")
        if self.scales_per_iter < 2:
            raise ConfigError(f"config key distill.scales_per_iter must be >= 2, got {self.scales_per_iter}")
        if self.quantile_bins < 2:
            raise ConfigError(f"config key distill.quantile_bins must be >= 2, got {self.quantile_bins}")
        if not 0.0 < self.smooth_dropout <= 1.0:
            raise ConfigError(f"config key distill.smooth_dropout must be in (0, 1], got {self.smooth_dropout}")
        if self.lr <= 0:
            raise ConfigError(f"config key distill.lr must be > 0, got {self.lr}")
        if self.max_pair_weight < 1:
            raise ConfigError(f"config key distill.max_pair_weight must be >= 1, got {self.max_pair_weight}")
        from pointgs_stages.splat import BACKENDS

        if self.backend not in BACKENDS:
            raise ConfigError(f"config key distill.backend: {self.backend!r} is not one of {list(BACKENDS)}")


# --------------------------------------------------------------------------------------------------------------
# Scale quantiles and the scale gate


def quantile_table(mask_scales: np.ndarray, bins: int) -> np.ndarray:
    """The uniform quantile transform fitted on a scene's mask scales, stored as scale values at quantiles.

    Args:
        mask_scales: 3D scales of all masks of the scene part. [M].
        bins: Q, the number of quantiles.

    Returns:
        Scale at quantile ``i / (Q - 1)`` for i = 0..Q-1 (non-decreasing). [Q] float32.
    """
    scales = np.asarray(mask_scales, dtype=np.float64).ravel()
    if scales.size == 0:
        raise ValueError("no mask scales to fit a quantile transform on")
    return np.quantile(scales, np.linspace(0.0, 1.0, bins)).astype(np.float32)


def scale_to_quantile(scales: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Maps 3D scales to quantiles in [0, 1] through a :func:`quantile_table` (clipped outside its range).

    Ties in the table (many masks of one scale) are resolved as scikit-learn's QuantileTransformer does: the mean
    of interpolating upwards and downwards, so a scale shared by a block of quantiles maps to the block's middle.

    Args:
        scales: 3D scales. [N].
        table: Scales at evenly spaced quantiles. [Q].

    Returns:
        Quantiles. [N] float32.
    """
    xp = np.asarray(table, dtype=np.float64)
    fp = np.linspace(0.0, 1.0, len(xp))
    x = np.asarray(scales, dtype=np.float64)
    up = np.interp(x, xp, fp)
    down = -np.interp(-x, -xp[::-1], -fp[::-1])
    return (0.5 * (up + down)).astype(np.float32)


class ScaleGate(torch.nn.Module):
    """``S(q) = sigmoid(W q + b)``: a per-channel gate in (0, 1) from a scale quantile q."""

    def __init__(self, feature_dim: int):
        super().__init__()
        self.linear = torch.nn.Linear(1, feature_dim)

    def forward(self, quantiles: torch.Tensor) -> torch.Tensor:
        """Gates for each quantile. quantiles: [S]. Returns [S, D]."""
        return torch.sigmoid(self.linear(quantiles.reshape(-1, 1).to(self.linear.weight.dtype)))


def gated_features(features_h5_data: dict[str, np.ndarray], scale_gate_quantile: float) -> np.ndarray:
    """Per-Gaussian features gated at one scale quantile and L2-normalised (what the cluster stage clusters).

    Args:
        features_h5_data: The datasets of a features.h5 (``features``, ``gate_weight``, ``gate_bias``).
        scale_gate_quantile: The gate's input, a scale quantile in [0, 1] (paper: 0.4 S3DIS, 0.3 ScanNet).

    Returns:
        Gated, normalised features. [G, D] float32.
    """
    features = np.asarray(features_h5_data["features"], dtype=np.float32)
    weight = np.asarray(features_h5_data["gate_weight"], dtype=np.float64).ravel()
    bias = np.asarray(features_h5_data["gate_bias"], dtype=np.float64).ravel()
    gate = 1.0 / (1.0 + np.exp(-(weight * float(scale_gate_quantile) + bias)))
    gated = features * gate.astype(np.float32)[None, :]
    norms = np.linalg.norm(gated, axis=1, keepdims=True)
    return (gated / np.maximum(norms, 1e-12)).astype(np.float32)


# --------------------------------------------------------------------------------------------------------------
# Feature smoothing


def knn_table(means: np.ndarray, k: int) -> np.ndarray:
    """Indices of each Gaussian's k nearest Gaussians (itself first), from the centres. [G, k] int64."""
    from scipy.spatial import cKDTree

    k = int(min(k, len(means)))
    if k <= 1:
        return np.arange(len(means), dtype=np.int64)[:, None]
    _, index = cKDTree(np.asarray(means, dtype=np.float64)).query(means, k=k)
    return np.asarray(index, dtype=np.int64).reshape(len(means), k)


@njit(cache=True, fastmath={"reassoc"})
def _unit_rows_kernel(x):  # pragma: no cover - compiled
    # reassoc vectorises the row sums; the division is one per row
    n, dim = x.shape
    y = np.empty_like(x)
    norm = np.empty(n, x.dtype)
    for r in range(n):
        total = 0.0
        for c in range(dim):
            total += x[r, c] * x[r, c]
        norm[r] = max(np.sqrt(total), 1e-12)
        inverse = 1.0 / norm[r]
        for c in range(dim):
            y[r, c] = x[r, c] * inverse
    return y, norm


@njit(cache=True, fastmath={"reassoc"})
def _unit_rows_backward_kernel(grad, y, norm):  # pragma: no cover - compiled
    n, dim = grad.shape
    out = np.empty_like(grad)
    for r in range(n):
        dot = 0.0
        for c in range(dim):
            dot += grad[r, c] * y[r, c]
        inverse = 1.0 / norm[r]
        for c in range(dim):
            out[r, c] = (grad[r, c] - y[r, c] * dot) * inverse
    return out


class _Unit(torch.autograd.Function):
    """Row-wise L2 normalisation with a lean backward ``(g - y (g . y)) / |x|`` (torch's is several times slower).

    Serial numba loops: the tensors are small, and a few dozen torch ops per iteration, each a parallel region of
    torch's OpenMP pool next to numba's, cost more in thread hand-over than in arithmetic.
    """

    @staticmethod
    def forward(ctx, x):  # noqa: D102
        shape = x.shape
        y, norm = _unit_rows_kernel(np.ascontiguousarray(x.detach().numpy()).reshape(-1, shape[-1]))
        ctx.saved = (y, norm)
        return torch.from_numpy(y).reshape(shape)

    @staticmethod
    def backward(ctx, grad):  # noqa: D102
        y, norm = ctx.saved
        shape = grad.shape
        grad_np = np.ascontiguousarray(grad.detach().numpy(), dtype=y.dtype).reshape(-1, shape[-1])
        return torch.from_numpy(_unit_rows_backward_kernel(grad_np, y, norm)).reshape(shape)


def unit_rows(x: torch.Tensor) -> torch.Tensor:
    """L2-normalises the last dimension (as ``torch.nn.functional.normalize``, eps 1e-12), differentiably."""
    return _Unit.apply(x)


def smoothed_features(raw: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
    """Mean of the neighbours' L2-normalised raw features, renormalised.

    Args:
        raw: Raw per-Gaussian features (or the rows of them that ``neighbours`` indexes). [G, D].
        neighbours: For each output row, the raw rows to average. [N, k] int64.

    Returns:
        Smoothed unit features. [N, D].
    """
    normed = torch.nn.functional.normalize(raw[neighbours], dim=-1)
    return torch.nn.functional.normalize(normed.mean(dim=1), dim=-1)


@njit(cache=True)
def _bag_sum_kernel(table, bag_ptr, index, weight):  # pragma: no cover - compiled
    # serial: a few dozen thousand entries, less than a parallel region's hand-over costs on a busy machine
    n_bags, dim = len(bag_ptr) - 1, table.shape[1]
    out = np.zeros((n_bags, dim), np.float32)
    for b in range(n_bags):
        for e in range(bag_ptr[b], bag_ptr[b + 1]):
            w, row = weight[e], index[e]
            for c in range(dim):
                out[b, c] += w * table[row, c]
    return out


@njit(cache=True)
def _bag_sum_backward_kernel(grad, bag_ptr, index, weight, n_table):  # pragma: no cover - compiled
    # serial: entries of different bags scatter into the same table rows
    dim = grad.shape[1]
    out = np.zeros((n_table, dim), np.float32)
    for b in range(len(bag_ptr) - 1):
        for e in range(bag_ptr[b], bag_ptr[b + 1]):
            w, row = weight[e], index[e]
            for c in range(dim):
                out[row, c] += w * grad[b, c]
    return out


class _BagSum(torch.autograd.Function):
    """``out[b] = sum_e weight[e] table[index[e]]`` over the entries e of bag b (a CSR matrix times ``table``)."""

    @staticmethod
    def forward(ctx, table, bag_ptr, index, weight):  # noqa: D102
        ctx.bags = (bag_ptr, index, weight, table.shape[0])
        return torch.from_numpy(_bag_sum_kernel(table.detach().numpy(), bag_ptr, index, weight))

    @staticmethod
    def backward(ctx, grad):  # noqa: D102
        bag_ptr, index, weight, n_table = ctx.bags
        grad_np = np.ascontiguousarray(grad.detach().numpy(), dtype=np.float32)
        return torch.from_numpy(_bag_sum_backward_kernel(grad_np, bag_ptr, index, weight, n_table)), None, None, None


def bag_sum(table: torch.Tensor, bag_ptr: np.ndarray, index: np.ndarray, weight: np.ndarray) -> torch.Tensor:
    """Weighted sums of table rows, differentiable in ``table`` (numba; equals ``embedding_bag(mode="sum")``).

    Args:
        table: The rows to combine (contiguous float32). [T, D].
        bag_ptr: Bag b holds the entries ``[bag_ptr[b], bag_ptr[b + 1])``. [B + 1] int64.
        index: Table row of each entry. [E] int64.
        weight: Weight of each entry. [E] float32.

    Returns:
        The bag sums. [B, D] float32.
    """
    return _BagSum.apply(table, np.ascontiguousarray(bag_ptr, np.int64), np.ascontiguousarray(index, np.int64),
                         np.ascontiguousarray(weight, np.float32))  # fmt: skip


def unique_inverse(values: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(values, return_inverse=True)`` for integers in [0, size) through a presence table (no sort)."""
    present = np.zeros(size, bool)
    present[values] = True
    unique = np.flatnonzero(present)
    position = np.empty(size, np.int64)
    position[unique] = np.arange(len(unique))
    return unique, position[values]


class LazyAdam:
    """Adam on the rows of a dense table that received a gradient; the arithmetic of ``torch.optim.SparseAdam``.

    As SparseAdam, the step count (bias correction) is shared by all rows and rows without a gradient do not move,
    but the gradient arrives as dense values for given unique rows, so no sparse tensor is built or coalesced.
    """

    def __init__(self, table: torch.Tensor, lr: float, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        self.table, self.lr, self.betas, self.eps = table, lr, betas, eps
        self.exp_avg = torch.zeros_like(table)
        self.exp_avg_sq = torch.zeros_like(table)
        self.steps = 0

    def step(self, rows: torch.Tensor, grad: torch.Tensor) -> None:
        """One update of ``table[rows]`` with their gradient. rows: unique indices [R] int64; grad: [R, D]."""
        beta1, beta2 = self.betas
        self.steps += 1
        step_size = self.lr * math.sqrt(1 - beta2**self.steps) / (1 - beta1**self.steps)
        _lazy_adam_kernel(
            self.table.numpy(), self.exp_avg.numpy(), self.exp_avg_sq.numpy(), rows.numpy(),
            np.ascontiguousarray(grad.detach().numpy(), dtype=np.float32), beta1, beta2, self.eps, step_size,
        )  # fmt: skip


@njit(cache=True)
def _lazy_adam_kernel(table, exp_avg, exp_avg_sq, rows, grad, beta1, beta2, eps, step_size):  # pragma: no cover
    # float32 throughout, in SparseAdam's order of operations
    keep1, keep2 = np.float32(1 - beta1), np.float32(1 - beta2)
    eps32, step32 = np.float32(eps), np.float32(-step_size)
    for r in range(len(rows)):
        row = rows[r]
        for c in range(table.shape[1]):
            g = grad[r, c]
            old_avg, old_sq = exp_avg[row, c], exp_avg_sq[row, c]
            avg = old_avg + (g - old_avg) * keep1
            sq = old_sq + (g * g - old_sq) * keep2
            exp_avg[row, c] = avg
            exp_avg_sq[row, c] = sq
            table[row, c] = table[row, c] + step32 * (avg / (np.sqrt(sq) + eps32))


# --------------------------------------------------------------------------------------------------------------
# Sparse per-view compositing weights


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
        # stable sort of the row by descending weight (ties keep their input order, as the reference's lexsort):
        # insertion sort for the usual short rows, merge sort for long ones
        if n <= 64:
            order = np.empty(n, np.int64)
            for a in range(n):
                e = entries[lo + a]
                b = a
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
    cloud_tensors: dict[str, torch.Tensor], camera: Any, backend: str, min_weight: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All per-pixel compositing weights of one view from the rasterizer: (pixel, gaussian, weight) arrays."""
    from pointgs_stages import splat

    projected = splat.project_gaussians(
        cloud_tensors["means"], cloud_tensors["quats"], cloud_tensors["log_scales"], camera
    )
    pixel, gauss, weight = splat.composite_weights(
        projected, cloud_tensors["opacities"], camera, backend=backend, min_weight=min_weight
    )
    as_np = lambda t: t.detach().cpu().numpy() if isinstance(t, torch.Tensor) else np.asarray(t)  # noqa: E731
    return as_np(pixel), as_np(gauss), as_np(weight)


# --------------------------------------------------------------------------------------------------------------
# Masks at sampled pixels and the scale-conditioned correspondence


@dataclass
class ViewMasks:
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


def view_masks(runs: np.ndarray, offsets: np.ndarray, ids: np.ndarray, scales: np.ndarray, areas: np.ndarray) -> ViewMasks:
    """Builds a :class:`ViewMasks` from a masks.h5's RLE arrays for the masks ``ids`` of one view."""
    order = np.argsort(scales[ids], kind="stable")
    ids = ids[order]
    bounds = [np.cumsum(runs[offsets[i] : offsets[i + 1]].astype(np.int64)) for i in ids]
    return ViewMasks(bounds, scales[ids].astype(np.float64), areas[ids].astype(np.float64))


def covered_pixels(masks: ViewMasks, n_pixels: int) -> np.ndarray:
    """Pixels inside at least one of a view's masks, from the run boundaries (no mask is decoded). [n_pixels] bool."""
    starts = [bounds[0 : 2 * (len(bounds) // 2) : 2] for bounds in masks.bounds]  # runs alternate 0s, 1s, ...
    ends = [bounds[1 : 2 * (len(bounds) // 2) : 2] for bounds in masks.bounds]
    if not starts:
        return np.zeros(n_pixels, bool)
    depth = np.bincount(np.concatenate(starts), minlength=n_pixels + 1)
    depth -= np.bincount(np.concatenate(ends), minlength=n_pixels + 1)
    return np.cumsum(depth[:n_pixels]) > 0


def membership(masks: ViewMasks, pixels: np.ndarray) -> np.ndarray:
    """Which masks hold which pixels. pixels: flat indices [P]. Returns [m, P] bool (masks finest first)."""
    out = np.zeros((len(masks.bounds), len(pixels)), dtype=bool)
    for a, bounds in enumerate(masks.bounds):
        out[a] = (np.searchsorted(bounds, pixels, side="right") & 1).astype(bool)
    return out


def sample_scales(
    mask_scales: np.ndarray, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """SAGA's scale sampling for one view.

    Args:
        mask_scales: The view's mask scales, ascending. [m].
        count: Scales to draw (>= 2): the smallest mask's, one above the largest, and ``count - 2`` random masks'.
        rng: Random generator.

    Returns:
        ``(thresholds, scales)``: per sampled scale the threshold t (masks ``a >= t`` are coarse enough;
        ``t = m`` for the scale above the largest) and the jittered 3D scale. [S] int64, [S] float64.
    """
    m = len(mask_scales)
    picks = rng.permutation(m)[: max(count - 2, 0)]
    thresholds = np.concatenate([[m], picks, [0]]).astype(np.int64)
    largest = mask_scales[-1]
    below_largest = mask_scales[mask_scales < largest]
    second = float(below_largest.max()) if below_largest.size else 0.0
    scales = np.empty(len(thresholds))
    for i, t in enumerate(thresholds):
        jitter = rng.random()
        if t == m:  # above the largest mask, jittered back towards the largest scale below it (SAGA)
            above = largest * (1.0 + rng.random())
            scales[i] = above - (above - second) * jitter
        elif t > 0:  # between this mask's scale and the next finer one
            scales[i] = mask_scales[t] - (mask_scales[t] - mask_scales[t - 1]) * jitter
        else:
            scales[i] = mask_scales[0] * (1.0 - jitter)
    return thresholds, scales


def tightest_masks(member: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """Per threshold t and pixel, the finest mask ``a >= t`` holding the pixel, or m (none). [S, P] int32."""
    m, p = member.shape
    # first_from[a, u] = smallest a' >= a with member[a', u]; suffix minimum over a
    index = np.where(member, np.arange(m)[:, None], m)
    first_from = np.minimum.accumulate(index[::-1], axis=0)[::-1] if m else np.zeros((0, p), np.int64)
    first_from = np.concatenate([first_from, np.full((1, p), m)], axis=0)
    return first_from[np.asarray(thresholds)].astype(np.int32)


def scale_correspondence_reference(member: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """``Corr_m`` for every pair of sampled pixels at every sampled scale, the obviously-correct way (SAGA's vectors).

    At threshold t each coarse-enough mask (a >= t) keeps only the pixels no finer coarse-enough mask holds; finer
    masks (a < t) stay whole; two pixels correspond when some kept mask holds both. The fused kernel
    (:func:`fused_pair_loss`) computes the same through each pair's first shared mask.

    Args:
        member: Mask membership of the sampled pixels, masks finest first. [m, P] bool.
        thresholds: Per sampled scale, the first coarse-enough mask t (m: none). [S] int.

    Returns:
        Corr_m. [S, P, P] bool.
    """
    m, p = member.shape
    out = np.zeros((len(thresholds), p, p), dtype=bool)
    for s, t in enumerate(thresholds):
        vectors = member.copy()
        for a in range(t, m):  # a coarse-enough mask keeps only pixels that no finer coarse-enough mask holds
            vectors[a] = member[a] & ~member[t:a].any(axis=0)
        shared = vectors.astype(np.int64).T @ vectors.astype(np.int64)
        out[s] = shared > 0
    return out


def pair_weights(mean_mask_area: np.ndarray, max_weight: float) -> np.ndarray:
    """SAGA's pair weights: larger for pairs of pixels in small masks, min-max scaled to [1, max_weight].

    Args:
        mean_mask_area: Per sampled pixel, the mean pixel area of the masks holding it (> 0). [P].
        max_weight: The weight of the pair with the smallest area product.

    Returns:
        Pair weights. [P, P] float32.
    """
    area = np.asarray(mean_mask_area, dtype=np.float64)
    product = area[:, None] * area[None, :]
    ratio = np.maximum(product.max() / np.maximum(product, 1e-12), 1.0)
    low, high = ratio.min(), ratio.max()
    if high - low <= 1e-12:
        return np.ones_like(product, dtype=np.float32)
    return ((ratio - low) / (high - low) * (max_weight - 1.0) + 1.0).astype(np.float32)


def select_pairs(
    corr_m: torch.Tensor,
    corr_f: torch.Tensor,
    draw: torch.Tensor,
    hard_positive_below: float = 0.75,
    hard_negative_above: float = 0.5,
) -> tuple[torch.Tensor, torch.Tensor]:
    """SAGA's pair sampling: which pairs enter the positive and the negative term.

    Args:
        corr_m: Mask correspondence per scale (0/1). [S, P, P].
        corr_f: Feature similarity per scale (detached). [S, P, P].
        draw: Uniform [0, 1) numbers per pair deciding the random share of consistent pairs. [P, P].
        hard_positive_below: A pair positive at some scale with similarity below this is kept for the positive term.
        hard_negative_above: A pair negative at some scale with similarity above this is kept for the negative term.

    Returns:
        ``(positive_pairs, negative_pairs)``: upper-triangular (i < j) pair masks. [P, P] bool each.
    """
    s_count, p, _ = corr_m.shape
    positive_scales = corr_m.sum(dim=0)
    consistent_negative = positive_scales == 0
    consistent_positive = positive_scales == s_count
    inconsistent = ~(consistent_negative | consistent_positive)
    half_inconsistent = inconsistent.count_nonzero().item() / 2.0
    n_pos, n_neg = consistent_positive.count_nonzero().item(), consistent_negative.count_nonzero().item()
    random_positive = consistent_positive & (draw < half_inconsistent / max(n_pos, 1))
    random_negative = consistent_negative & (draw < half_inconsistent / max(n_neg, 1))
    corr_m_bool = corr_m > 0.5
    hard_positive = (corr_m_bool & (corr_f < hard_positive_below)).any(dim=0)
    hard_negative = (~corr_m_bool & (corr_f > hard_negative_above)).any(dim=0)
    upper = torch.ones((p, p), dtype=torch.bool).triu(diagonal=1)
    positive_pairs = (random_positive | hard_positive | inconsistent) & upper
    negative_pairs = (random_negative | hard_negative | inconsistent) & upper
    return positive_pairs, negative_pairs


def correspondence_loss(
    corr_f: torch.Tensor,
    corr_m: torch.Tensor,
    pair_weight: torch.Tensor,
    positive_pairs: torch.Tensor,
    negative_pairs: torch.Tensor,
    clamp_positive: bool = True,
) -> torch.Tensor:
    """The paper's Eq. 4, ``(1 - 2 Corr_m) max(Corr_f, 0)``, weighted, as SAGA averages it.

    The positive term ``-w Corr_m max(Corr_f, 0)`` is averaged over (scales x positive pairs) and the negative term
    ``w (1 - Corr_m) max(Corr_f, 0)`` over (scales x negative pairs); the loss is their sum. A pair selected for a
    term contributes 0 at scales where it is of the other kind (but counts in that term's mean).

    Args:
        corr_f: Feature cosine similarity per scale. [S, P, P].
        corr_m: Mask correspondence per scale (0/1). [S, P, P].
        pair_weight: Per-pair weight. [P, P].
        positive_pairs: Pairs of the positive term. [P, P] bool.
        negative_pairs: Pairs of the negative term. [P, P] bool.
        clamp_positive: Clamp positives' similarity at 0 as Eq. 4 does (False: SAGA's code, plain similarity).

    Returns:
        The loss (scalar tensor).
    """
    s_count = corr_f.shape[0]
    n_pos = positive_pairs.count_nonzero().item()
    n_neg = negative_pairs.count_nonzero().item()
    pos_coeff = pair_weight * positive_pairs / max(n_pos * s_count, 1)
    neg_coeff = pair_weight * negative_pairs / max(n_neg * s_count, 1)
    relu_f = torch.relu(corr_f)
    positive_sim = relu_f if clamp_positive else corr_f
    return (neg_coeff * (1.0 - corr_m) * relu_f).sum() - (pos_coeff * corr_m * positive_sim).sum()


# The fused kernels below compute Corr_m, SAGA's pair selection, the weighted loss and its gradient with respect to
# Corr_f in three passes over the pairs (i < j), without materialising [S, P, P] masks in torch. They reproduce
# scale_correspondence_reference + pair_weights + select_pairs + correspondence_loss (the reference, tested
# against them).


@njit(inline="always")
def _folded_row(task, which, p):  # pragma: no cover - compiled
    # Pair rows i and p - 1 - i in one parallel task: row i has p - 1 - i pairs (j > i), so every task has p - 1
    # pairs and the static schedule splits the triangle evenly. Returns -1 for the duplicate middle row.
    first = np.int64(task)  # prange indices may be unsigned; mixing them with signed ints gives floats
    if which == 0:
        return first
    last = np.int64(p) - 1 - first
    return last if last != first else np.int64(-1)


@njit(cache=True)
def _classify_row(i, member, tight, thresholds, corr_f, hard_pos_below, hard_neg_above, bits, kind, counts):  # pragma: no cover
    # the inner loops are branch-free (selects on 0/1 values) so they vectorise: the pair kinds are close to random
    m, p = member.shape
    s_count = len(thresholds)
    full = (1 << s_count) - 1
    first = np.full(p, m, dtype=np.int64)  # first (finest) mask shared with pixel j
    for a in range(m - 1, -1, -1):
        if member[a, i]:
            for j in range(i + 1, p):
                first[j] = a if member[a, j] else first[j]
    row_bits = np.zeros(p, dtype=np.int64)
    hard = np.zeros(p, dtype=np.uint8)
    # scale-major inner loops keep corr_f reads contiguous
    for s in range(s_count):
        t = thresholds[s]
        ti = tight[s, i]
        ti_valid = ti < m
        bit = np.int64(1) << s
        for j in range(i + 1, p):
            corresponds = (first[j] < t) | (ti_valid & (ti == tight[s, j]))
            c = corr_f[s, i, j]
            row_bits[j] |= bit * corresponds
            hard[j] |= np.uint8(4) * (corresponds & (c < hard_pos_below)) | np.uint8(8) * (
                (not corresponds) & (c > hard_neg_above)
            )
    for j in range(i + 1, p):
        b = row_bits[j]
        bits[i, j] = b
        if b == 0:
            kind[i, j] = 1 | hard[j]
            counts[i, 0] += 1
        elif b == full:
            kind[i, j] = 2 | hard[j]
            counts[i, 1] += 1
        else:
            kind[i, j] = 3 | hard[j]
            counts[i, 2] += 1


@njit(parallel=True, cache=True)
def _classify_pairs_kernel(member, tight, thresholds, corr_f, hard_pos_below, hard_neg_above):  # pragma: no cover
    p = member.shape[1]
    bits = np.zeros((p, p), dtype=np.int64)  # bit s set where the pair corresponds at scale s
    # kind: 1 consistent negative, 2 consistent positive, 3 inconsistent; +4 hard positive, +8 hard negative
    kind = np.zeros((p, p), dtype=np.uint8)
    counts = np.zeros((p, 3), dtype=np.int64)
    for task in prange((p + 1) // 2):
        for which in range(2):
            i = _folded_row(task, which, p)
            if i >= 0:
                _classify_row(i, member, tight, thresholds, corr_f, hard_pos_below, hard_neg_above, bits, kind, counts)
    return bits, kind, counts.sum(axis=0)


@njit(parallel=True, cache=True)
def _select_kernel(kind, draw, p_pos, p_neg):  # pragma: no cover - compiled
    p = kind.shape[0]
    selected = np.zeros((p, p), dtype=np.uint8)  # bit 1 positive term, bit 2 negative term
    counts = np.zeros((p, 2), dtype=np.int64)
    for task in prange((p + 1) // 2):
        for which in range(2):
            i = _folded_row(task, which, p)
            if i < 0:
                continue
            for j in range(i + 1, p):
                k = kind[i, j]
                base = k & 3
                sel = 0
                if base == 3 or (k & 4) or (base == 2 and draw[i, j] < p_pos):
                    sel |= 1
                    counts[i, 0] += 1
                if base == 3 or (k & 8) or (base == 1 and draw[i, j] < p_neg):
                    sel |= 2
                    counts[i, 1] += 1
                selected[i, j] = sel
    return selected, counts.sum(axis=0)


@njit(cache=True, fastmath={"reassoc", "nsz"})
def _loss_grad_row(i, bits, selected, corr_f, area, max_weight, pos_scale, neg_scale, clamp_positive, grad):  # pragma: no cover
    # reassoc lets the row's loss sum vectorise (it is only reported; the gradient does not depend on it)
    s_count, p, _ = corr_f.shape
    a_min, a_max = area.min(), area.max()
    ratio_max = (a_max * a_max) / (a_min * a_min)
    span = ratio_max - 1.0
    # per pair j: its gradient in the positive (negative) term at a scale where it is of that kind; 0 unselected
    pos_coeff = np.zeros(p, np.float32)
    neg_coeff = np.zeros(p, np.float32)
    for j in range(i + 1, p):
        ratio = max((a_max * a_max) / (area[i] * area[j]), 1.0)
        weight = 1.0 + (ratio - 1.0) / span * (max_weight - 1.0) if span > 1e-12 else 1.0
        sel = selected[i, j]
        pos_coeff[j] = -weight * pos_scale if sel & 1 else 0.0
        neg_coeff[j] = weight * neg_scale if sel & 2 else 0.0
    one = np.float32(1.0)
    total = 0.0
    # branch-free inner loop (the pair kinds are close to random, so branches were mispredicted)
    for s in range(s_count):
        row_total = np.float32(0.0)
        for j in range(i + 1, p):
            c = corr_f[s, i, j]
            positive = np.float32((bits[i, j] >> s) & 1)
            active = np.float32(c > 0)
            positive_gate = active if clamp_positive else one
            g = positive * positive_gate * pos_coeff[j] + (one - positive) * active * neg_coeff[j]
            grad[s, i, j] = g
            row_total += g * c
        total += row_total
    return total


@njit(parallel=True, cache=True)
def _loss_grad_kernel(bits, selected, corr_f, area, max_weight, pos_scale, neg_scale, clamp_positive, grad):  # pragma: no cover
    # writes every upper-triangle entry of grad (its other entries must be and stay 0)
    p = corr_f.shape[1]
    rows = np.zeros(p)
    for task in prange((p + 1) // 2):
        for which in range(2):
            i = _folded_row(task, which, p)
            if i >= 0:
                rows[i] = _loss_grad_row(
                    i, bits, selected, corr_f, area, max_weight, pos_scale, neg_scale, clamp_positive, grad
                )
    return rows.sum()


def fused_pair_loss(
    member: np.ndarray,
    thresholds: np.ndarray,
    mean_mask_area: np.ndarray,
    corr_f: np.ndarray,
    draw: np.ndarray,
    config: "DistillConfig",
    grad_out: np.ndarray | None = None,
) -> tuple[float, np.ndarray, dict[str, int]]:
    """Loss and gradient w.r.t. Corr_f of SAGA's sampled, weighted pairs (numba; equals the torch reference).

    Args:
        member: Mask membership of the sampled pixels, masks finest first. [m, P] bool.
        thresholds: Per sampled scale, the first coarse-enough mask. [S] int.
        mean_mask_area: Per pixel, the mean area of the masks holding it (> 0). [P].
        corr_f: Feature similarity per scale (detached values). [S, P, P] float32.
        draw: Uniform [0, 1) numbers per pair for the random share of consistent pairs. [P, P].
        config: Hard-pair thresholds, maximum pair weight and the positive clamp.
        grad_out: Optional reusable [S, P, P] float32 buffer for the gradient, zero outside the upper triangle
            (saves allocating and page-faulting 40 MB per iteration).

    Returns:
        ``(loss, grad, counts)``: the correspondence loss, d loss / d corr_f (non-zero for i < j only)
        [S, P, P] float32, and pair counts.
    """
    member = np.ascontiguousarray(member, dtype=np.bool_)
    thresholds = np.asarray(thresholds, dtype=np.int64)
    tight = tightest_masks(member, thresholds).astype(np.int64)
    corr_f = np.ascontiguousarray(corr_f, dtype=np.float32)
    if len(thresholds) > 62:
        raise ConfigError("config key distill.scales_per_iter must be <= 62")
    bits, kind, classes = _classify_pairs_kernel(
        member, tight, thresholds, corr_f, config.hard_positive_below, config.hard_negative_above
    )
    n_neg_c, n_pos_c, n_incons = (int(c) for c in classes)
    p_pos = (n_incons / 2.0) / max(n_pos_c, 1)
    p_neg = (n_incons / 2.0) / max(n_neg_c, 1)
    selected, chosen = _select_kernel(kind, np.ascontiguousarray(draw, dtype=np.float32), p_pos, p_neg)
    s_count = len(thresholds)
    pos_scale = 1.0 / max(int(chosen[0]) * s_count, 1)
    neg_scale = 1.0 / max(int(chosen[1]) * s_count, 1)
    grad = np.zeros(corr_f.shape, np.float32) if grad_out is None else grad_out
    loss = _loss_grad_kernel(
        bits, selected, corr_f, np.asarray(mean_mask_area, dtype=np.float64), float(config.max_pair_weight),
        pos_scale, neg_scale, bool(config.clamp_positive), grad,
    )  # fmt: skip
    counts = {"positive_pairs": int(chosen[0]), "negative_pairs": int(chosen[1]), "inconsistent": n_incons}
    return float(loss), grad, counts


class _Buffers:
    """Reusable [S, P, P] float32 buffers for Corr_f and its gradient (allocated once per shape)."""

    def __init__(self):
        self.shape: tuple[int, ...] | None = None

    def get(self, shape: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:
        if self.shape != shape:
            self.shape = shape
            self.corr = torch.empty(shape, dtype=torch.float32)
            self.grad = torch.zeros(shape, dtype=torch.float32)
        return self.corr, self.grad


class PairLoss(torch.autograd.Function):
    """The correspondence loss as a function of the gated, normalised rendered features G [S, P, D].

    Forward: ``Corr_f = G G^T`` (one batched matmul into a reused buffer), then :func:`fused_pair_loss`. Backward:
    with C = d loss / d Corr_f (upper triangular), ``d loss / d G = C G + C^T G``.
    """

    @staticmethod
    def forward(ctx, gated, member, thresholds, mean_area, draw, config, buffers):  # noqa: D102
        corr, grad = buffers.get((gated.shape[0], gated.shape[1], gated.shape[1]))
        torch.bmm(gated.detach(), gated.detach().transpose(1, 2), out=corr)
        loss, _, _ = fused_pair_loss(member, thresholds, mean_area, corr.numpy(), draw, config, grad.numpy())
        ctx.save_for_backward(gated.detach())
        ctx.grad = grad
        return gated.new_tensor(loss)

    @staticmethod
    def backward(ctx, grad_output):  # noqa: D102
        (gated,) = ctx.saved_tensors
        grad = ctx.grad
        grad_gated = torch.bmm(grad, gated) + torch.bmm(grad.transpose(1, 2), gated)
        return grad_gated * grad_output, None, None, None, None, None, None


def reference_pair_loss(
    member: np.ndarray,
    thresholds: np.ndarray,
    mean_mask_area: np.ndarray,
    corr_f: torch.Tensor,
    draw: np.ndarray,
    config: "DistillConfig",
) -> torch.Tensor:
    """The same loss as :func:`fused_pair_loss` from the plain functions (torch autograd); for tests."""
    corr_m = torch.from_numpy(scale_correspondence_reference(member, thresholds)).to(torch.float32)
    weight = torch.from_numpy(pair_weights(mean_mask_area, config.max_pair_weight))
    positive_pairs, negative_pairs = select_pairs(
        corr_m, corr_f.detach(), torch.from_numpy(np.asarray(draw, np.float32)), config.hard_positive_below,
        config.hard_negative_above,
    )  # fmt: skip
    return correspondence_loss(corr_f, corr_m, weight, positive_pairs, negative_pairs, config.clamp_positive)


# --------------------------------------------------------------------------------------------------------------
# Training


@dataclass
class DistillResult:
    """What :func:`train_features` learns.

    Attributes:
        features: Smoothed, normalised per-Gaussian features (all neighbours). [G, D] float32.
        gate_weight: The gate's linear weight. [D] float32.
        gate_bias: The gate's bias. [D] float32.
        scale_quantiles: Scale at quantile i/(Q-1). [Q] float32.
        loss: Loss per iteration. [iters] float32.
        timings: Seconds spent in setup (kNN, weights) and training.
    """

    features: np.ndarray
    gate_weight: np.ndarray
    gate_bias: np.ndarray
    scale_quantiles: np.ndarray
    loss: np.ndarray
    timings: dict[str, float]


def _select_pool(covered: np.ndarray, size: int, rng: np.random.Generator) -> np.ndarray:
    pixels = np.flatnonzero(covered)
    if len(pixels) > size:
        pixels = np.sort(rng.choice(pixels, size=size, replace=False))
    return pixels


def train_features(
    means: np.ndarray,
    view_weights: list[ViewWeights],
    masks_per_view: list[ViewMasks],
    all_mask_scales: np.ndarray,
    config: DistillConfig,
) -> DistillResult:
    """Optimises the per-Gaussian features and the scale gate (geometry and weights precomputed).

    Args:
        means: Gaussian centres (for the smoothing neighbours). [G, 3].
        view_weights: Per usable view, compositing weights over its pool of mask-covered pixels.
        masks_per_view: Per usable view (same order), its masks.
        all_mask_scales: Every mask scale of the scene part (fits the quantile transform). [M].
        config: The stage configuration.

    Returns:
        The learnt features, gate and per-iteration loss.
    """
    start = time.perf_counter()
    rng = np.random.default_rng(config.seed)
    generator = torch.Generator().manual_seed(config.seed)
    n_gaussians, dim = len(means), config.feature_dim
    table = quantile_table(all_mask_scales, config.quantile_bins)
    neighbours = knn_table(means, config.knn_smooth)
    k = neighbours.shape[1]
    k_train = max(1, int(k * config.smooth_dropout)) if k > 1 else 1
    knn_s = time.perf_counter() - start

    raw = torch.randn((n_gaussians, dim), generator=generator) * config.init_std
    gate = ScaleGate(dim)
    with torch.no_grad():  # deterministic gate initialisation from our generator
        bound = 1.0
        gate.linear.weight.copy_((torch.rand((dim, 1), generator=generator) * 2 - 1) * bound)
        gate.linear.bias.copy_((torch.rand(dim, generator=generator) * 2 - 1) * bound)
    feature_opt = LazyAdam(raw, config.lr)
    gate_opt = torch.optim.Adam(gate.parameters(), lr=config.lr)

    usable = [i for i, vw in enumerate(view_weights) if len(vw.pixels) and vw.row_ptr[-1] > 0]
    if not usable:
        raise InputError("no view has a mask-covered pixel that any Gaussian reaches; nothing to distill")
    losses = np.zeros(config.iterations, np.float32)
    buffers = _Buffers()
    progress = Progress(config.iterations, "distill iterations")
    view_order: list[int] = []
    train_start = time.perf_counter()
    for it in range(config.iterations):
        if not view_order:  # every view once per epoch, in random order (SAGA pops random cameras)
            view_order = list(rng.permutation(usable))
        v = int(view_order.pop())
        vw, vm = view_weights[v], masks_per_view[v]
        # pool rows that at least one Gaussian reaches
        filled = np.flatnonzero(np.diff(vw.row_ptr) > 0)
        rows = np.sort(rng.choice(filled, size=min(config.pixels_per_iter, len(filled)), replace=False))
        pixels = vw.pixels[rows].astype(np.int64)
        member = membership(vm, pixels)
        thresholds, scales = sample_scales(vm.scales, config.scales_per_iter, rng)
        covering = member.sum(axis=0)
        mean_area = np.maximum((member * vm.areas[:, None]).sum(axis=0) / np.maximum(covering, 1), 1.0)
        quantiles = torch.from_numpy(scale_to_quantile(scales, table))

        out_row, gauss, w = gather_rows(vw, rows)
        unique, inverse = unique_inverse(gauss, n_gaussians)
        columns = torch.randperm(k, generator=generator)[:k_train] if k_train < k else torch.arange(k)
        nbr = neighbours[unique][:, columns.numpy()]
        flat_nbr, nbr_inverse = unique_inverse(nbr.reshape(-1), n_gaussians)
        flat_rows = torch.from_numpy(flat_nbr)
        leaf = raw[flat_rows].requires_grad_(True)  # the only rows that get a gradient (lazy Adam)
        normed = unit_rows(leaf)
        # gather-mean (smoothing) and gather-weighted-sum (compositing); same maths as smoothed_features
        n_bags = len(unique)
        smooth = unit_rows(
            bag_sum(normed, np.arange(n_bags + 1) * nbr.shape[1], nbr_inverse, np.full(nbr.size, 1.0 / nbr.shape[1]))
        )
        rendered = bag_sum(smooth, np.searchsorted(out_row, np.arange(len(rows) + 1)), inverse, w)

        gates = gate(quantiles)  # [S, D]
        gated = unit_rows(rendered[None, :, :] * gates[:, None, :])
        draw = rng.random((len(rows), len(rows)), dtype=np.float32)
        loss = PairLoss.apply(gated, member, thresholds, mean_area, draw, config, buffers)
        norm_reg = (1.0 - rendered.norm(dim=-1).mean()) ** 2
        loss = loss + config.norm_weight * norm_reg

        gate_opt.zero_grad(set_to_none=True)
        loss.backward()
        feature_opt.step(flat_rows, leaf.grad)
        gate_opt.step()
        losses[it] = float(loss.detach())
        progress.update(it + 1, f"loss {losses[max(0, it - 49) : it + 1].mean():.4f}")
    train_s = time.perf_counter() - train_start

    with torch.no_grad():
        final = np.empty((n_gaussians, dim), np.float32)
        chunk = 65536
        for lo in range(0, n_gaussians, chunk):
            final[lo : lo + chunk] = smoothed_features(raw, torch.from_numpy(neighbours[lo : lo + chunk])).numpy()
    return DistillResult(
        features=final,
        gate_weight=gate.linear.weight.detach().numpy().reshape(-1).astype(np.float32),
        gate_bias=gate.linear.bias.detach().numpy().astype(np.float32),
        scale_quantiles=table,
        loss=losses,
        timings={"knn_s": knn_s, "train_s": train_s, "s_per_iter": train_s / max(config.iterations, 1)},
    )


# --------------------------------------------------------------------------------------------------------------
# Stage I/O


def load_masks(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Reads a masks.h5 and checks it; raises InputError naming the file when it holds no mask."""
    data, attrs = read_h5(path, "segment", ["runs", "offsets", "view", "scale", "area"])
    n_masks = len(data["view"])
    if n_masks == 0:
        raise InputError(f"{path}: holds no masks at all; the segment stage found nothing to learn features from")
    if len(data["offsets"]) != n_masks + 1 or len(data["scale"]) != n_masks or len(data["area"]) != n_masks:
        raise InputError(f"{path}: offsets/scale/area lengths do not match the {n_masks} masks")
    if not np.all(np.isfinite(data["scale"])):
        raise InputError(f"{path}: some masks have a NaN/inf scale")
    return data, attrs


def prepare_views(
    cloud_tensors: dict[str, torch.Tensor],
    cameras: list[Any],
    mask_data: dict[str, np.ndarray],
    width: int,
    height: int,
    config: DistillConfig,
    composite=composite_view_weights,
    source: str = "masks.h5",
) -> tuple[list[ViewWeights], list[ViewMasks]]:
    """Per view with masks: the pool of mask-covered pixels, their compositing weights, and the view's masks.

    Args:
        cloud_tensors: ``means``, ``quats``, ``log_scales``, ``opacities`` as float32 tensors.
        cameras: One ``splat.Camera`` per view.
        mask_data: The masks.h5 datasets (``runs``, ``offsets``, ``view``, ``scale``, ``area``).
        width: Image width.
        height: Image height.
        config: The stage configuration.
        composite: ``(cloud_tensors, camera, backend, min_weight) -> (pixel, gaussian, weight)`` (the rasterizer).
        source: The masks file's name, for error messages.

    Returns:
        Per view that has masks: its weights and masks, in view order.
    """
    rng = np.random.default_rng(config.seed + 1)
    runs, offsets = mask_data["runs"], mask_data["offsets"]
    mask_view, scales, areas = mask_data["view"].astype(np.int64), mask_data["scale"], mask_data["area"]
    weights_out, masks_out = [], []
    progress = Progress(len(cameras), "compositing weights of views")
    for v, camera in enumerate(cameras):
        ids = np.flatnonzero(mask_view == v)
        if len(ids) == 0:
            continue
        for i in ids:
            mask_runs = runs[offsets[i] : offsets[i + 1]].astype(np.int64)
            if (mask_runs < 0).any() or mask_runs.sum() != width * height:
                raise InputError(
                    f"{source}: mask {int(i)} of view {v} is not a {width}x{height} RLE mask "
                    f"(run lengths sum to {mask_runs.sum()}{', some negative' if (mask_runs < 0).any() else ''})"
                )
        vm = view_masks(runs, offsets, ids, scales, areas)
        pool = _select_pool(covered_pixels(vm, width * height), config.pixel_pool_per_view, rng)
        if len(pool) == 0:
            continue
        pixel, gauss, weight = composite(cloud_tensors, camera, config.backend, config.min_weight)
        weights_out.append(pool_weights(pixel, gauss, weight, pool, config.max_entries_per_pixel))
        masks_out.append(vm)
        progress.update(v + 1)
    return weights_out, masks_out


def run(config: DistillConfig, threads: int, gaussians: Path, renders: Path, masks: Path, features: Path) -> None:
    """Learns a scale-aware affinity feature per Gaussian from multi-view masks (SAGA contrastive distillation)."""
    from pointgs_stages import splat

    start = time.perf_counter()
    cloud = read_gaussians_ply(gaussians)
    with open_h5(renders, "render") as f:
        K = np.asarray(f["K"][()], np.float32)
        world_to_camera = np.asarray(f["world_to_camera"][()], np.float32)
        width, height = int(f.attrs["width"]), int(f.attrs["height"])
        n_render_gaussians = int(f.attrs.get("n_gaussians", len(cloud)))
    if n_render_gaussians != len(cloud):
        raise InputError(f"{renders}: rendered {n_render_gaussians} Gaussians but {gaussians} holds {len(cloud)}")
    mask_data, mask_attrs = load_masks(masks)
    if int(mask_attrs.get("width", width)) != width or int(mask_attrs.get("height", height)) != height:
        raise InputError(
            f"{masks}: masks are {mask_attrs.get('width')}x{mask_attrs.get('height')}, renders {width}x{height}"
        )
    n_views = len(world_to_camera)
    bad = (mask_data["view"] < 0) | (mask_data["view"] >= n_views)
    if bad.any():
        raise InputError(f"{masks}: {int(bad.sum())} masks name a view outside 0..{n_views - 1} of {renders}")
    log.info("%d Gaussians, %d views of %dx%d, %d masks", len(cloud), n_views, width, height, len(mask_data["view"]))

    tensors = {
        "means": torch.from_numpy(cloud.means.astype(np.float32)),
        "quats": torch.from_numpy(cloud.quats.astype(np.float32)),
        "log_scales": torch.from_numpy(cloud.log_scales.astype(np.float32)),
        "opacities": torch.sigmoid(torch.from_numpy(cloud.opacity_logits.astype(np.float32))),
    }
    cameras = [splat.Camera(torch.from_numpy(w2c), torch.from_numpy(K), width, height) for w2c in world_to_camera]
    with torch.no_grad():
        view_weights, masks_per_view = prepare_views(
            tensors, cameras, mask_data, width, height, config, source=str(masks)
        )
    if not view_weights:
        raise InputError(f"{masks}: no view has a mask with at least one pixel")
    weights_mb = sum(vw.nbytes for vw in view_weights) / 2**20
    setup_s = time.perf_counter() - start
    log.info("compositing weights of %d views: %.0f MiB, %.1f s", len(view_weights), weights_mb, setup_s)

    result = train_features(cloud.means, view_weights, masks_per_view, mask_data["scale"], config)
    write_h5(
        features,
        "distill",
        {
            "features": result.features,
            "gate_weight": result.gate_weight,
            "gate_bias": result.gate_bias,
            "scale_quantiles": result.scale_quantiles,
            "loss": result.loss,
        },
        params=config_to_dict(config),
        attrs={"n_gaussians": len(cloud), "views_used": len(view_weights), "weights_mib": weights_mb},
    )
    window = min(50, max(1, len(result.loss) // 10))  # mean loss of the first and last tenth (at most 50 iterations)
    log.info(
        "distilled %d iterations in %.1f s (%.3f s/iter), setup %.1f s; loss %.4f -> %.4f",
        config.iterations, result.timings["train_s"], result.timings["s_per_iter"], setup_s,
        float(result.loss[:window].mean()), float(result.loss[-window:].mean()),
    )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """``python -m pointgs_stages.distill --gaussians G --renders R --masks M --features F --config JSON``."""
    return run_stage(
        "distill", run, DistillConfig, inputs=["gaussians", "renders", "masks"], outputs=["features"], argv=argv
    )


if __name__ == "__main__":
    sys.exit(main())

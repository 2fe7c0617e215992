"""Training: the torch scale gate and the optimisation of the per-Gaussian features (:func:`train_features`)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from pointgs_stages.cli import Progress
from pointgs_stages.distill.config import DistillConfig
from pointgs_stages.distill.mask_bounds import ViewMaskBounds, membership
from pointgs_stages.distill.pair_loss import PairLoss, _Buffers, pixel_blocks, sample_scales
from pointgs_stages.geometry.scale_gate import quantile_table, scale_to_quantile
from pointgs_stages.distill.smoothing import knn_table, smoothed_features, unit_rows
from pointgs_stages.distill.sparse_rows import LazyAdam, bag_sum, unique_inverse
from pointgs_stages.distill.view_weights import ViewWeights, gather_rows
from pointgs_stages.errors import InputError
from pointgs_stages.optim import Adam


class ScaleGate(torch.nn.Module):
    """``S(q) = sigmoid(W q + b)``: a per-channel gate in (0, 1) from a scale quantile q."""

    def __init__(self, feature_dim: int):
        super().__init__()
        self.linear = torch.nn.Linear(1, feature_dim)

    def forward(self, quantiles: torch.Tensor) -> torch.Tensor:
        """Gates for each quantile. quantiles: [S]. Returns [S, D]."""
        return torch.sigmoid(self.linear(quantiles.reshape(-1, 1).to(self.linear.weight.dtype)))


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


def train_features(
    means: np.ndarray,
    view_weights: list[ViewWeights],
    masks_per_view: list[ViewMaskBounds],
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
    gate_opt = Adam(gate.parameters(), lr=config.lr)  # torch.optim.Adam's arithmetic, without importing torch._dynamo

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
        nbr = np.take(neighbours, unique, axis=0)[:, columns.numpy()]
        flat_nbr, nbr_inverse = unique_inverse(nbr.reshape(-1), n_gaussians)
        flat_rows = torch.from_numpy(flat_nbr)
        # the only rows that get a gradient (lazy Adam); index_select gathers rows ~5x faster than raw[flat_rows]
        leaf = raw.index_select(0, flat_rows).requires_grad_(True)
        normed = unit_rows(leaf)
        # gather-mean (smoothing) and gather-weighted-sum (compositing); same maths as smoothed_features
        n_bags = len(unique)
        smooth = unit_rows(
            bag_sum(normed, np.arange(n_bags + 1) * nbr.shape[1], nbr_inverse, np.full(nbr.size, 1.0 / nbr.shape[1]))
        )
        rendered = bag_sum(smooth, np.searchsorted(out_row, np.arange(len(rows) + 1)), inverse, w)

        gates = gate(quantiles)  # [S, D]
        gated = unit_rows(rendered[None, :, :] * gates[:, None, :])
        # pairs within random blocks of pixels: the pair terms cost P x block instead of P^2, every pixel still
        # gets a gradient; each block's loss is SAGA's over its pixels, and the blocks are averaged
        blocks = pixel_blocks(len(rows), config.pair_block_size, rng)
        loss = 0.0
        for block in blocks:
            draw = rng.random((len(block), len(block)), dtype=np.float32)
            block_loss = PairLoss.apply(
                gated.index_select(1, torch.from_numpy(block)), member[:, block], thresholds, mean_area[block], draw,
                config, buffers,
            )  # fmt: skip
            loss = loss + block_loss / len(blocks)
        norm_reg = (1.0 - rendered.norm(dim=-1).mean()) ** 2
        loss = loss + config.norm_weight * norm_reg

        gate_opt.zero_grad()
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

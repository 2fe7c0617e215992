"""Reference rasteriser: plain PyTorch autograd, one dense (pixel x Gaussian) block per 16x16 tile.

Slow but short enough to check by eye; it is the oracle the fast backends are tested against. Every rule that
decides which Gaussian contributes where is the one the cpu kernels follow (and 3D-GS / gsplat):

- a pixel sees the Gaussians whose 3-sigma tile box (``projection.tile_ranges``) covers its tile, front to back
  by depth (ties by index);
- alpha = min(0.99, o exp(-0.5 d^T Sigma^-1 d)); contributions with alpha < 1/255 (or a positive exponent) are
  skipped;
- the contribution that would bring transmittance under 1e-4 is dropped and so is everything behind it.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import torch

from pointgs_stages.splat.projection import TILE_SIZE, tile_ranges

ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.99
TRANSMITTANCE_MIN = 1e-4


def _tiles(
    means2d: torch.Tensor,
    conics: torch.Tensor,
    opacities: torch.Tensor,
    depths: torch.Tensor,
    radii: torch.Tensor,
    width: int,
    height: int,
) -> Iterator[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]]:
    """Yields, per tile, the compositing weights of every (pixel, Gaussian) pair in that tile.

    Yields:
        pixel_index: row * width + col of the tile's pixels. [P] int64.
        ids: The tile's Gaussians, front to back. [n] int64.
        weights: w = alpha T, differentiable, 0 where skipped. [P, n].
        transmittance: Final transmittance per pixel. [P].
    """
    device = means2d.device
    ranges = tile_ranges(means2d, radii, width, height)
    order = torch.sort(depths.detach(), stable=True).indices.cpu().numpy()
    ranges = ranges[order]
    tiles_x = (width + TILE_SIZE - 1) // TILE_SIZE
    tiles_y = (height + TILE_SIZE - 1) // TILE_SIZE
    for tile_y in range(tiles_y):
        for tile_x in range(tiles_x):
            rows = torch.arange(tile_y * TILE_SIZE, min(height, (tile_y + 1) * TILE_SIZE), device=device)
            cols = torch.arange(tile_x * TILE_SIZE, min(width, (tile_x + 1) * TILE_SIZE), device=device)
            grid_r, grid_c = torch.meshgrid(rows, cols, indexing="ij")
            pixel_index = (grid_r * width + grid_c).reshape(-1)
            pixel = torch.stack([grid_c.reshape(-1), grid_r.reshape(-1)], -1).to(means2d.dtype) + 0.5
            member = (
                (ranges[:, 0] <= tile_x) & (tile_x < ranges[:, 1]) & (ranges[:, 2] <= tile_y) & (tile_y < ranges[:, 3])
            )
            ids = torch.from_numpy(order[member]).to(device)
            if len(ids) == 0:
                yield pixel_index, ids, means2d.new_zeros(len(pixel_index), 0), means2d.new_ones(len(pixel_index))
                continue
            delta = pixel[:, None, :] - means2d[ids][None, :, :]
            dx, dy = delta[..., 0], delta[..., 1]
            a, b, c = conics[ids].unbind(-1)
            power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy
            alpha = torch.clamp(opacities[ids] * torch.exp(power.clamp(max=0.0)), max=ALPHA_MAX)
            alpha = torch.where((power <= 0) & (alpha >= ALPHA_MIN), alpha, torch.zeros_like(alpha))
            with torch.no_grad():
                keep = torch.cumprod(1.0 - alpha, dim=1) >= TRANSMITTANCE_MIN
            alpha = torch.where(keep, alpha, torch.zeros_like(alpha))
            transmittance = torch.cumprod(1.0 - alpha, dim=1)
            before = torch.cat([torch.ones_like(transmittance[:, :1]), transmittance[:, :-1]], dim=1)
            yield pixel_index, ids, alpha * before, transmittance[:, -1]


def rasterize(
    means2d: torch.Tensor,
    conics: torch.Tensor,
    opacities: torch.Tensor,
    colors: torch.Tensor,
    depths: torch.Tensor,
    radii: torch.Tensor,
    width: int,
    height: int,
    background: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """Front-to-back alpha compositing by torch autograd.

    Args:
        means2d: Projected centres. [N, 2].
        conics: Inverse 2D covariances (a, b, c). [N, 3].
        opacities: Opacities in (0, 1). [N].
        colors: Per-Gaussian features. [N, D].
        depths: Camera z. [N].
        radii: Screen radii, 0 = culled. [N] int32.
        width: Image width.
        height: Image height.
        background: Colour behind everything, or None for 0. [D].

    Returns:
        color [H, W, D], alpha [H, W], depth [H, W] (sum w z), contrib [N] (sum of w, detached), and the number of
        (pixel, Gaussian) pairs evaluated.
    """
    channels = colors.shape[1]
    pieces_index, pieces_color, pieces_alpha, pieces_depth = [], [], [], []
    contrib = torch.zeros(len(means2d), dtype=colors.dtype, device=colors.device)
    visited = 0
    for pixel_index, ids, weights, transmittance in _tiles(
        means2d, conics, opacities, depths, radii, width, height
    ):
        visited += weights.numel()
        color = weights @ colors[ids] if len(ids) else colors.new_zeros(len(pixel_index), channels)
        if background is not None:
            color = color + transmittance[:, None] * background
        pieces_index.append(pixel_index)
        pieces_color.append(color)
        pieces_alpha.append(1.0 - transmittance)
        pieces_depth.append(weights @ depths[ids] if len(ids) else depths.new_zeros(len(pixel_index)))
        if len(ids):
            contrib.index_add_(0, ids, weights.detach().sum(0).to(contrib.dtype))
    inverse = torch.argsort(torch.cat(pieces_index))
    color = torch.cat(pieces_color)[inverse].reshape(height, width, channels)
    alpha = torch.cat(pieces_alpha)[inverse].reshape(height, width)
    depth = torch.cat(pieces_depth)[inverse].reshape(height, width)
    return color, alpha, depth, contrib, visited


def composite_weights(
    means2d: torch.Tensor,
    conics: torch.Tensor,
    opacities: torch.Tensor,
    depths: torch.Tensor,
    radii: torch.Tensor,
    width: int,
    height: int,
    min_weight: float,
    pixels: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Every compositing weight >= ``min_weight`` (and > 0) as (pixel_index, gaussian_index, weight) triplets.

    With ``pixels`` (flat indices), only those pixels' triplets: all of them are computed, then filtered.
    """
    if pixels is not None:
        pixel_index, gaussian_index, weight = composite_weights(
            means2d, conics, opacities, depths, radii, width, height, min_weight
        )
        wanted = torch.zeros(width * height, dtype=torch.bool)
        wanted[torch.as_tensor(pixels, dtype=torch.int64)] = True
        keep = wanted[pixel_index.cpu()].to(pixel_index.device)
        return pixel_index[keep], gaussian_index[keep], weight[keep]
    pixels, gaussians, values = [], [], []
    with torch.no_grad():
        for pixel_index, ids, weights, _ in _tiles(means2d, conics, opacities, depths, radii, width, height):
            if len(ids) == 0:
                continue
            p, g = torch.nonzero((weights >= min_weight) & (weights > 0), as_tuple=True)
            pixels.append(pixel_index[p])
            gaussians.append(ids[g])
            values.append(weights[p, g])
    if not pixels:
        empty = torch.zeros(0, dtype=torch.int64)
        return empty, empty.clone(), torch.zeros(0, dtype=torch.float32)
    pixel_index = torch.cat(pixels)
    order = np.lexsort((torch.cat(gaussians).cpu().numpy(), pixel_index.cpu().numpy()))
    order = torch.from_numpy(order).to(pixel_index.device)
    return pixel_index[order], torch.cat(gaussians)[order], torch.cat(values)[order].to(torch.float32)

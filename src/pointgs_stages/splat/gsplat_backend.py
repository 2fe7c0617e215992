"""CUDA backend: gsplat's tile rasteriser (``isect_tiles`` + ``isect_offset_encode`` + ``rasterize_to_pixels``).

Only rasterisation is delegated: projection stays in ``projection.project_gaussians`` (torch, on the GPU) so that
``projected.means2d`` is the tensor whose gradient 3D-GS densification reads, exactly as with the cpu backend.
Depth is rendered as one extra feature channel (sum w z, what gsplat calls "D"); ``contrib`` (sum of w per
Gaussian) is the gradient of the rendered ones-channel summed over pixels, computed on detached inputs.

gsplat differs from the cpu backend in one documented detail: it clamps alpha at 0.999 instead of 0.99 (only
matters for opacities above 0.99).
"""

from __future__ import annotations

import torch

from pointgs_stages.splat.projection import TILE_SIZE


def _import_gsplat():
    try:
        import gsplat
    except ImportError as error:  # pragma: no cover - depends on the machine
        raise ImportError(
            "rasterizer backend 'gsplat' needs the gsplat package (pip install 'gsplat>=1.4', a CUDA build of torch "
            "and an NVIDIA GPU); use backend='cpu' otherwise"
        ) from error
    if not torch.cuda.is_available():  # pragma: no cover - depends on the machine
        raise RuntimeError("rasterizer backend 'gsplat' needs CUDA; use backend='cpu'")
    return gsplat


def _intersections(gsplat, means2d, radii, depths, width, height):
    """Depth-sorted tile intersections; gsplat >= 1.5 takes per-axis radii [C, N, 2], older ones [C, N]."""
    tiles_x = (width + TILE_SIZE - 1) // TILE_SIZE
    tiles_y = (height + TILE_SIZE - 1) // TILE_SIZE
    radii = radii.to(torch.int32).contiguous()
    try:
        _, isect_ids, flatten_ids = gsplat.isect_tiles(
            means2d[None], radii[None, :, None].expand(1, -1, 2).contiguous(), depths[None], TILE_SIZE,
            tiles_x, tiles_y,
        )  # fmt: skip
    except (AssertionError, RuntimeError, TypeError):
        _, isect_ids, flatten_ids = gsplat.isect_tiles(means2d[None], radii[None], depths[None], TILE_SIZE, tiles_x, tiles_y)
    offsets = gsplat.isect_offset_encode(isect_ids, 1, tiles_x, tiles_y)
    return offsets, flatten_ids


def rasterize(
    means2d, conics, opacities, colors, depths, radii, width, height, background=None, return_contrib=False
):
    """gsplat rasterisation; same arguments and returns as ``reference.rasterize`` (n_visited = -1: unknown)."""
    gsplat = _import_gsplat()
    device = means2d.device
    if device.type != "cuda":
        raise ValueError("rasterizer backend 'gsplat' needs the Gaussians on a CUDA device")
    with torch.no_grad():
        offsets, flatten_ids = _intersections(gsplat, means2d.detach(), radii, depths.detach(), width, height)
    channels = colors.shape[1]
    features = torch.cat([colors, depths[:, None].to(colors.dtype)], dim=1)
    backgrounds = None
    if background is not None:
        backgrounds = torch.cat([background, background.new_zeros(1)])[None]
    image, alpha = gsplat.rasterize_to_pixels(
        means2d[None].contiguous(), conics[None].contiguous(), features[None].contiguous(),
        opacities[None].contiguous(), width, height, TILE_SIZE, offsets, flatten_ids, backgrounds=backgrounds,
    )  # fmt: skip
    contrib = torch.zeros(len(means2d), dtype=colors.dtype, device=device)
    if return_contrib:
        with torch.enable_grad():
            ones = torch.ones(len(means2d), 1, dtype=colors.dtype, device=device, requires_grad=True)
            weights, _ = gsplat.rasterize_to_pixels(
                means2d.detach()[None].contiguous(), conics.detach()[None].contiguous(), ones[None],
                opacities.detach()[None].contiguous(), width, height, TILE_SIZE, offsets, flatten_ids,
            )  # fmt: skip
            (contrib,) = torch.autograd.grad(weights.sum(), ones)
        contrib = contrib[:, 0]
    return image[0, ..., :channels], alpha[0, ..., 0], image[0, ..., channels], contrib.detach(), -1

"""3D-GS's densification: clone small and split large high-gradient Gaussians, then prune."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from pointgs_stages.splat.model import GaussianModel


def quat_to_rotmat(quats: torch.Tensor) -> torch.Tensor:
    """Rotation matrices of (w, x, y, z) quaternions (normalised here). [N, 4] -> [N, 3, 3]."""
    w, x, y, z = F.normalize(quats, dim=-1).unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(-1, 3, 3)  # fmt: skip


@dataclass
class DensifyResult:
    """Counts of one densification step."""

    cloned: int = 0
    split: int = 0
    pruned: int = 0


def densify_and_prune(
    model: GaussianModel,
    mean_grad: torch.Tensor,
    grad_threshold: float,
    extent: float,
    percent_dense: float,
    max_gaussians: int,
    min_opacity: float,
    max_world_scale: float | None,
    generator: torch.Generator | None = None,
) -> DensifyResult:
    """3D-GS's ``densify_and_prune``: clone small and split large high-gradient Gaussians, then prune.

    A Gaussian with ``mean_grad >= grad_threshold`` is cloned (an exact copy that the next steps pull apart) when
    its largest scale is at most ``percent_dense * extent``, else split into two children drawn from its own
    distribution with scales divided by 1.6; the parent is removed. When the result would pass ``max_gaussians``,
    the largest gradients are taken first. Then Gaussians with opacity below ``min_opacity`` or (when given) a
    largest scale above ``max_world_scale`` are removed (split children are never pruned in the same step).

    Args:
        model: the Gaussians, modified in place.
        mean_grad: mean view-space positional gradient per Gaussian (NDC units; 0 when never visible). [N].
        grad_threshold: densification threshold.
        extent: scene extent.
        percent_dense: clone/split boundary as a fraction of ``extent``.
        max_gaussians: cap on the count after densification.
        min_opacity: opacity pruning threshold.
        max_world_scale: world-space size pruning threshold, or None.
        generator: random source of the split positions.

    Returns:
        The numbers cloned, split and pruned.
    """
    params = model.params
    n = len(model)
    with torch.no_grad():
        max_scale = params["log_scales"].exp().max(dim=1).values
        candidates = mean_grad >= grad_threshold
        large = max_scale > percent_dense * extent
        clone = candidates & ~large
        split = candidates & large
        # each clone adds one Gaussian, each split adds one net (two children replace the parent)
        room = max(max_gaussians - n, 0)
        if int(candidates.sum()) > room:
            order = torch.argsort(torch.where(candidates, mean_grad, torch.full_like(mean_grad, -1.0)), descending=True)
            chosen = torch.zeros(n, dtype=torch.bool)
            chosen[order[:room]] = True
            clone &= chosen
            split &= chosen
        n_clone, n_split = int(clone.sum()), int(split.sum())
        new = {k: v.detach()[clone] for k, v in params.items()}
        if n_split:
            stds = params["log_scales"].detach()[split].exp().repeat(2, 1)
            samples = torch.randn(stds.shape, generator=generator, dtype=stds.dtype) * stds
            rotations = quat_to_rotmat(params["quats"].detach()[split]).repeat(2, 1, 1)
            children = {k: v.detach()[split].repeat(2, *([1] * (v.dim() - 1))) for k, v in params.items()}
            children["means"] = children["means"] + torch.einsum("nij,nj->ni", rotations, samples)
            children["log_scales"] = children["log_scales"] - math.log(0.8 * 2)
            new = {k: torch.cat([new[k], children[k]]) for k in params}
        model.append(new)
        n_total = len(model)
        survivor = torch.ones(n_total, dtype=torch.bool)
        survivor[:n][split] = False
        opacity = torch.sigmoid(model.params["opacity_logits"].detach())
        prunable = opacity < min_opacity
        if max_world_scale is not None:
            prunable |= model.params["log_scales"].detach().exp().max(dim=1).values > max_world_scale
        prunable[n + n_clone:] = False  # never prune fresh split children
        pruned = int((prunable & survivor).sum())
        survivor &= ~prunable
        if not survivor.any():  # keep at least one Gaussian
            survivor[torch.argmax(opacity)] = True
        model.keep(survivor)
    return DensifyResult(cloned=n_clone, split=n_split, pruned=pruned)

"""Photometric losses of 3D Gaussian Splatting in torch: L1, SSIM / D-SSIM and PSNR (the reference of the fused
CPU SSIM in :mod:`pointgs_stages.fit.fused_ssim`, which fit's training loss uses on the CPU).

Images are float tensors in [0, 1], channels last as the rasterizer returns them (``[H, W, C]``) or batched
(``[B, H, W, C]``). SSIM follows the 3D-GS trainer (and Wang et al. 2004): an 11x11 Gaussian window of sigma 1.5,
``C1 = 0.01^2``, ``C2 = 0.03^2``, zero padding ("same" size output), averaged over pixels and channels.
"""

from __future__ import annotations

import functools
import math

import torch
import torch.nn.functional as F

SSIM_WINDOW = 11
SSIM_SIGMA = 1.5
SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2


def _as_nchw(image: torch.Tensor) -> torch.Tensor:
    """[H, W, C] or [B, H, W, C] -> [B, C, H, W]."""
    if image.dim() == 3:
        image = image.unsqueeze(0)
    if image.dim() != 4:
        raise ValueError(f"expected an image [H, W, C] or [B, H, W, C], got shape {tuple(image.shape)}")
    return image.permute(0, 3, 1, 2)


@functools.lru_cache(maxsize=8)
def _gaussian_window_1d(size: int, sigma: float, dtype: torch.dtype) -> torch.Tensor:
    coords = torch.arange(size, dtype=torch.float64) - (size - 1) / 2.0
    weights = torch.exp(-(coords**2) / (2.0 * sigma**2))
    return (weights / weights.sum()).to(dtype)


def _blur(x: torch.Tensor, size: int) -> torch.Tensor:
    """Separable zero-padded Gaussian blur of [B, C, H, W] per channel, same size out (two depthwise convs)."""
    channels = x.shape[1]
    window = _gaussian_window_1d(size, SSIM_SIGMA, x.dtype).to(x.device)
    horizontal = window.view(1, 1, 1, size).expand(channels, 1, 1, size)
    vertical = window.view(1, 1, size, 1).expand(channels, 1, size, 1)
    x = F.conv2d(x, horizontal, padding=(0, size // 2), groups=channels)
    return F.conv2d(x, vertical, padding=(size // 2, 0), groups=channels)


def ssim_map(image: torch.Tensor, target: torch.Tensor, window_size: int = SSIM_WINDOW) -> torch.Tensor:
    """Per-pixel, per-channel structural similarity.

    Args:
        image: rendered image in [0, 1]. [H, W, C] or [B, H, W, C].
        target: reference image, same shape.
        window_size: side of the Gaussian window (odd).

    Returns:
        SSIM values in [-1, 1]. [B, C, H, W].
    """
    if image.shape != target.shape:
        raise ValueError(f"image {tuple(image.shape)} and target {tuple(target.shape)} differ in shape")
    x, y = _as_nchw(image), _as_nchw(target)
    # one depthwise blur of all five moment images at once: [B, 5C, H, W]
    blurred = _blur(torch.cat([x, y, x * x, y * y, x * y], dim=1), window_size)
    mu_x, mu_y, e_xx, e_yy, e_xy = blurred.chunk(5, dim=1)
    mu_xx, mu_yy, mu_xy = mu_x * mu_x, mu_y * mu_y, mu_x * mu_y
    sigma_xx = e_xx - mu_xx
    sigma_yy = e_yy - mu_yy
    sigma_xy = e_xy - mu_xy
    numerator = (2.0 * mu_xy + SSIM_C1) * (2.0 * sigma_xy + SSIM_C2)
    denominator = (mu_xx + mu_yy + SSIM_C1) * (sigma_xx + sigma_yy + SSIM_C2)
    return numerator / denominator


def ssim(image: torch.Tensor, target: torch.Tensor, window_size: int = SSIM_WINDOW) -> torch.Tensor:
    """Mean SSIM over pixels and channels (a scalar tensor; 1 for identical images)."""
    return ssim_map(image, target, window_size).mean()


def d_ssim(image: torch.Tensor, target: torch.Tensor, window_size: int = SSIM_WINDOW) -> torch.Tensor:
    """Structural dissimilarity ``1 - SSIM`` as 3D-GS uses it in its loss (0 for identical images)."""
    return 1.0 - ssim(image, target, window_size)


def l1(image: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean absolute error over all pixels and channels."""
    return (image - target).abs().mean()


def photometric_loss(image: torch.Tensor, target: torch.Tensor, ssim_weight: float = 0.2, ssim_fn=None) -> torch.Tensor:
    """The 3D-GS training loss ``(1 - lambda) * L1 + lambda * D-SSIM`` with ``lambda = ssim_weight``.

    Args:
        image: Rendered image in [0, 1]. [H, W, C] or [B, H, W, C].
        target: Reference image, same shape.
        ssim_weight: lambda.
        ssim_fn: The mean-SSIM function, :func:`ssim` (the torch form) by default; fit's training passes
            :func:`pointgs_stages.fit.fused_ssim.ssim_for`'s choice (the fused numba SSIM on the CPU, faster with
            its gradient; it treats the target as a constant).

    Returns:
        The loss (a scalar tensor).
    """
    loss = l1(image, target)
    if ssim_weight > 0:
        mean_ssim = (ssim_fn or ssim)(image, target)
        loss = (1.0 - ssim_weight) * loss + ssim_weight * (1.0 - mean_ssim)
    return loss


def psnr(image: torch.Tensor, target: torch.Tensor) -> float:
    """Peak signal-to-noise ratio in dB for images in [0, 1] (``inf`` for identical images)."""
    mse = float(((image.detach().double() - target.detach().double()) ** 2).mean())
    if mse == 0.0:
        return math.inf
    return -10.0 * math.log10(mse)

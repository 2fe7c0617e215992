"""SSIM in two fused numba passes with its analytic gradient: the D-SSIM term of fit's loss on the CPU.

The torch form (:func:`pointgs_stages.fit.losses.ssim`, the reference this is tested against) runs five blurred
moment images through autograd: ~40 tensor ops and two depthwise convolutions per step, whose backward is a large
share of a CPU training iteration (docs/PERFORMANCE.md, "Figures behind the code"). Here the forward blurs the five moments
(separable 11-tap Gaussian, zero padding) and computes SSIM and its three partial derivatives per pixel; the
backward blurs the three partials scaled by the incoming gradient (the zero-padded symmetric blur is its own
adjoint) and combines them:

    S = A B / (C D),  A = 2 mu_x mu_y + C1,  B = 2 sigma_xy + C2,
                      C = mu_x^2 + mu_y^2 + C1,  D = sigma_xx + sigma_yy + C2
    dS/dmu_x = (2 mu_y (B - A) - 2 mu_x S (D - C)) / (C D),  dS/dE[x^2] = -S / D,  dS/dE[xy] = 2 A / (C D)
    dL/dx = blur(g dS/dmu_x) + 2 x blur(g dS/dE[x^2]) + y blur(g dS/dE[xy])

Every output row is computed by one task from fixed inputs, and the mean sums per-row totals in row order, so the
result does not depend on the thread count. The gradient flows to the image only (the target is a constant).
"""

from __future__ import annotations

import numpy as np
import torch
from numba import njit, prange

from pointgs_stages.fit import losses
from pointgs_stages.fit.losses import SSIM_C1, SSIM_C2, SSIM_SIGMA, SSIM_WINDOW, _gaussian_window_1d


@njit(cache=True)
def _blur_row(src, out, window, channels):  # pragma: no cover - compiled
    # out[f] = sum_k window[k] src[f + (k - radius) * channels] over the taps inside the row (zero padding)
    n = src.shape[0]
    radius = len(window) // 2
    out[:] = 0.0
    for k in range(len(window)):
        shift = (k - radius) * channels
        lo = max(0, -shift)
        hi = min(n, n - shift)
        w = window[k]
        shifted = src[lo + shift : hi + shift]  # slices: non-negative indices, so numba adds no wrap-around test
        part = out[lo:hi]
        for f in range(hi - lo):
            part[f] += w * shifted[f]


@njit(parallel=True, cache=True)
def _blur_columns(rows, window):  # pragma: no cover - compiled
    # rows: [maps, H, n] horizontally blurred rows; returns the vertical blur, same shape (zero padding)
    n_maps, height, n = rows.shape
    radius = len(window) // 2
    out = np.zeros_like(rows)
    for r in prange(height):
        for m in range(n_maps):
            target = out[m, r]
            for k in range(len(window)):
                source_row = r + k - radius
                if 0 <= source_row < height:
                    w = window[k]
                    source = rows[m, source_row]
                    for f in range(n):
                        target[f] += w * source[f]
    return out


@njit(parallel=True, cache=True)
def _moment_rows(x, y, window, channels):  # pragma: no cover - compiled
    # the five moment images x, y, x^2, y^2, xy, blurred along each row: [5, H, W * C]
    height, n = x.shape
    rows = np.empty((5, height, n), x.dtype)
    for r in prange(height):
        moments = np.empty((5, n), x.dtype)
        for f in range(n):
            a, b = x[r, f], y[r, f]
            moments[0, f] = a
            moments[1, f] = b
            moments[2, f] = a * a
            moments[3, f] = b * b
            moments[4, f] = a * b
        for m in range(5):
            _blur_row(moments[m], rows[m, r], window, channels)
    return rows


@njit(parallel=True, cache=True)
def _ssim_map_kernel(blurred, c1, c2):  # pragma: no cover - compiled
    # from the blurred moments [5, H, W * C]: the per-row sums of SSIM [H] and its partials d/dmu_x, d/dE[x^2],
    # d/dE[xy] per value [3, H, W * C]
    _, height, n = blurred.shape
    row_sums = np.zeros(height)
    partials = np.empty((3, height, n), blurred.dtype)
    for r in prange(height):
        total = 0.0
        for f in range(n):
            mu_x, mu_y = blurred[0, r, f], blurred[1, r, f]
            sigma_xx = blurred[2, r, f] - mu_x * mu_x
            sigma_yy = blurred[3, r, f] - mu_y * mu_y
            sigma_xy = blurred[4, r, f] - mu_x * mu_y
            a = 2.0 * mu_x * mu_y + c1
            b = 2.0 * sigma_xy + c2
            c = mu_x * mu_x + mu_y * mu_y + c1
            d = sigma_xx + sigma_yy + c2
            cd = c * d  # c >= C1 and d >= C2 up to rounding: no division by ~0
            s = a * b / cd
            total += s
            partials[0, r, f] = (2.0 * mu_y * (b - a) - 2.0 * mu_x * s * (d - c)) / cd
            partials[1, r, f] = -s / d
            partials[2, r, f] = 2.0 * a / cd
        row_sums[r] = total
    return row_sums, partials


@njit(parallel=True, cache=True)
def _scaled_rows(partials, scale, window, channels):  # pragma: no cover - compiled
    # the partials times dL/dS (= scale at every value), blurred along each row
    n_maps, height, n = partials.shape
    rows = np.empty_like(partials)
    for r in prange(height):
        scaled = np.empty(n, partials.dtype)
        for m in range(n_maps):
            for f in range(n):
                scaled[f] = partials[m, r, f] * scale
            _blur_row(scaled, rows[m, r], window, channels)
    return rows


@njit(parallel=True, cache=True)
def _combine_kernel(x, y, blurred):  # pragma: no cover - compiled
    # dL/dx from the blurred scaled partials (the blur is self-adjoint)
    height, n = x.shape
    grad = np.empty_like(x)
    for r in prange(height):
        for f in range(n):
            grad[r, f] = blurred[0, r, f] + 2.0 * x[r, f] * blurred[1, r, f] + y[r, f] * blurred[2, r, f]
    return grad


def _as_rows(image: torch.Tensor) -> np.ndarray:
    """[H, W, C] tensor -> contiguous [H, W * C] array (a view when already contiguous)."""
    height, width, channels = image.shape
    return np.ascontiguousarray(image.detach().numpy()).reshape(height, width * channels)


class _FusedSSIM(torch.autograd.Function):
    @staticmethod
    def forward(ctx, image, target, window_size):  # noqa: D102
        height, width, channels = image.shape
        window = _gaussian_window_1d(window_size, SSIM_SIGMA, image.dtype).numpy()
        x, y = _as_rows(image), _as_rows(target)
        blurred = _blur_columns(_moment_rows(x, y, window, channels), window)
        row_sums, partials = _ssim_map_kernel(blurred, SSIM_C1, SSIM_C2)
        count = height * width * channels
        ctx.saved = (x, y, partials, window, channels, count, image.shape)
        return image.new_tensor(float(np.sum(row_sums)) / count)

    @staticmethod
    def backward(ctx, grad_output):  # noqa: D102
        x, y, partials, window, channels, count, shape = ctx.saved
        scale = float(grad_output) / count
        grad = _combine_kernel(x, y, _blur_columns(_scaled_rows(partials, scale, window, channels), window))
        return torch.from_numpy(grad).reshape(shape), None, None


def _takes(image: torch.Tensor) -> bool:
    """Whether the kernels take this image's device and dtype (float32 or float64 on the CPU)."""
    return image.device.type == "cpu" and image.dtype in (torch.float32, torch.float64)


def fused_ssim(image: torch.Tensor, target: torch.Tensor, window_size: int = SSIM_WINDOW) -> torch.Tensor:
    """Mean SSIM of two CPU images, differentiable in ``image``; equals :func:`pointgs_stages.fit.losses.ssim`.

    Args:
        image: Rendered image (float32 or float64, CPU). [H, W, C].
        target: Reference image, same shape and dtype (treated as a constant).
        window_size: Side of the Gaussian window (odd).

    Returns:
        The mean SSIM over pixels and channels (a scalar tensor).
    """
    if image.shape != target.shape or image.dim() != 3:
        shapes = f"{tuple(image.shape)} and {tuple(target.shape)}"
        raise ValueError(f"expected two images [H, W, C] of one shape, got {shapes}")
    if not _takes(image):
        raise ValueError(f"fused_ssim takes float32/float64 CPU images, got {image.dtype} on {image.device}")
    return _FusedSSIM.apply(image, target.to(image.dtype), window_size)


def ssim_for(image: torch.Tensor):
    """The SSIM function for images like ``image``: :func:`fused_ssim` for one float CPU image [H, W, C], else the
    torch form :func:`pointgs_stages.fit.losses.ssim` (batches, CUDA tensors from gsplat, other dtypes)."""
    return fused_ssim if image.dim() == 3 and _takes(image) else losses.ssim

"""Feature smoothing: each Gaussian's feature as the mean of its nearest Gaussians' normalised features.

:func:`knn_table` finds the neighbours once (from the centres); :func:`unit_rows` is a differentiable row
normalisation (numba forward and backward); :func:`smoothed_features` is the plain torch smoothing the training loop
reproduces with :func:`pointgs_stages.distill.sparse_rows.bag_sum` and uses for the output.
"""

from __future__ import annotations

import numpy as np
import torch
from numba import njit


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

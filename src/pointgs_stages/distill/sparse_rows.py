"""Row-sparse operations on the per-Gaussian feature table (only the rows a sampled pixel reaches take part).

:func:`bag_sum` (weighted sums of table rows, a CSR matrix times the table, differentiable: the smoothing mean and the
compositing of sampled pixels), :func:`unique_inverse` (the distinct rows of an index array) and :class:`LazyAdam`
(Adam on the rows that received a gradient).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit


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

"""A dense Adam with ``torch.optim.Adam``'s arithmetic, for the stages' few small parameter sets.

``torch.optim.Optimizer`` imports ``torch._dynamo`` on its first call (its methods are wrapped in
``torch._disable_dynamo``), which every stage process that builds one pays, a gate of 64 numbers included
(docs/PERFORMANCE.md, "Figures behind the code"). :class:`Adam` does the same single-tensor update (``foreach=False``,
no weight decay, no amsgrad) in the same order of operations, so its results equal torch's bit for bit (tested).
"""

from __future__ import annotations

import math
from typing import Iterable

import torch


class Adam:
    """Adam over a list of parameters, as ``torch.optim.Adam(params, lr, betas, eps)`` on the CPU.

    Args:
        params: The tensors to update (their ``.grad`` is read; a parameter without one is skipped).
        lr: Step size.
        betas: Decay rates of the first and second moments.
        eps: Added to the root of the second moment.
    """

    def __init__(
        self, params: Iterable[torch.Tensor], lr: float, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8
    ):
        self.params = list(params)
        self.lr, self.betas, self.eps = lr, betas, eps
        self.exp_avg = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in self.params]
        self.steps = [0] * len(self.params)

    def zero_grad(self) -> None:
        """Drops every parameter's gradient (``set_to_none``, torch's default)."""
        for param in self.params:
            param.grad = None

    @torch.no_grad()
    def step(self) -> None:
        """One update of every parameter that has a gradient."""
        beta1, beta2 = self.betas
        for i, param in enumerate(self.params):
            if param.grad is None:
                continue
            grad = param.grad
            self.steps[i] += 1
            step = self.steps[i]
            exp_avg, exp_avg_sq = self.exp_avg[i], self.exp_avg_sq[i]
            exp_avg.lerp_(grad, 1 - beta1)
            exp_avg_sq.mul_(beta2).addcmul_(grad, grad.conj(), value=1 - beta2)
            bias_correction1 = 1 - beta1**step
            bias_correction2 = 1 - beta2**step
            step_size = self.lr / bias_correction1
            denom = (exp_avg_sq.sqrt() / math.sqrt(bias_correction2)).add_(self.eps)
            param.addcdiv_(exp_avg, denom, value=-step_size)

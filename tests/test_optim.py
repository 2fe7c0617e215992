"""The dense Adam against torch.optim.Adam: the same parameters, bit for bit."""

import pytest
import torch

from pointgs_stages.optim import Adam


@pytest.mark.parametrize("shapes", [[(3,)], [(5, 4), (7,)], [(64, 1), (64,)]])
@pytest.mark.parametrize("lr", [2.5e-3, 0.1])
def test_adam_equals_torch_adam_bit_for_bit(shapes, lr):
    generator = torch.Generator().manual_seed(len(shapes))
    theirs = [torch.randn(shape, generator=generator).requires_grad_(True) for shape in shapes]
    ours = [t.detach().clone().requires_grad_(True) for t in theirs]
    torch_adam, adam = torch.optim.Adam(theirs, lr=lr), Adam(ours, lr=lr)
    for step in range(30):
        for i, (a, b) in enumerate(zip(theirs, ours)):
            if step % 7 == 3 and i == 0:  # a parameter without a gradient is skipped, as torch skips it
                a.grad = b.grad = None
                continue
            grad = torch.randn(a.shape, generator=generator)
            a.grad, b.grad = grad.clone(), grad.clone()
        torch_adam.step()
        adam.step()
        for a, b in zip(theirs, ours):
            assert torch.equal(a, b)
    adam.zero_grad()
    assert all(p.grad is None for p in ours)

"""Tests of the photometric losses against direct definitions."""

import math

import numpy as np
import pytest
import torch

from pointgs_stages.fit import losses
from pointgs_stages.fit.fused_ssim import fused_ssim, ssim_for


def _ssim_brute_force(x: np.ndarray, y: np.ndarray, size: int = 11, sigma: float = 1.5) -> np.ndarray:
    """SSIM per pixel and channel by explicit weighted window sums over zero-padded images. [H, W, C]."""
    coords = np.arange(size) - (size - 1) / 2
    w1 = np.exp(-(coords**2) / (2 * sigma**2))
    w1 /= w1.sum()
    window = np.outer(w1, w1)
    half = size // 2
    h, w, c = x.shape
    xp = np.pad(x, ((half, half), (half, half), (0, 0)))
    yp = np.pad(y, ((half, half), (half, half), (0, 0)))
    out = np.zeros_like(x)
    for i in range(h):
        for j in range(w):
            for k in range(c):
                px = xp[i : i + size, j : j + size, k]
                py = yp[i : i + size, j : j + size, k]
                mx, my = (window * px).sum(), (window * py).sum()
                vx = (window * px * px).sum() - mx * mx
                vy = (window * py * py).sum() - my * my
                cxy = (window * px * py).sum() - mx * my
                c1, c2 = 0.01**2, 0.03**2
                out[i, j, k] = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
    return out


def test_ssim_matches_brute_force():
    rng = np.random.default_rng(0)
    x = rng.random((13, 9, 3))
    y = np.clip(x + 0.2 * rng.standard_normal(x.shape), 0, 1)
    expected = _ssim_brute_force(x, y)
    got = losses.ssim_map(torch.from_numpy(x), torch.from_numpy(y))[0].permute(1, 2, 0).numpy()
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-10)
    assert float(losses.ssim(torch.from_numpy(x), torch.from_numpy(y))) == pytest.approx(expected.mean())


def test_ssim_identical_and_dissimilar():
    rng = np.random.default_rng(1)
    x = torch.from_numpy(rng.random((20, 20, 3)))
    assert float(losses.ssim(x, x)) == pytest.approx(1.0)
    assert float(losses.d_ssim(x, x)) == pytest.approx(0.0, abs=1e-12)
    noise = torch.from_numpy(rng.random((20, 20, 3)))
    assert float(losses.d_ssim(x, noise)) > 0.5


def test_ssim_batched_equals_single():
    rng = np.random.default_rng(2)
    x = torch.from_numpy(rng.random((2, 16, 12, 3)))
    y = torch.from_numpy(rng.random((2, 16, 12, 3)))
    batched = losses.ssim_map(x, y)
    for b in range(2):
        torch.testing.assert_close(batched[b], losses.ssim_map(x[b], y[b])[0])


def test_l1_psnr_and_loss_mix():
    x = torch.zeros(4, 4, 3)
    y = torch.full((4, 4, 3), 0.1)
    assert float(losses.l1(x, y)) == pytest.approx(0.1)
    assert losses.psnr(x, y) == pytest.approx(20.0)  # mse 0.01
    assert losses.psnr(x, x) == math.inf
    mixed = losses.photometric_loss(x, y, ssim_weight=0.2)
    expected = 0.8 * 0.1 + 0.2 * float(losses.d_ssim(x, y))
    assert float(mixed) == pytest.approx(expected)
    assert float(losses.photometric_loss(x, y, ssim_weight=0.0)) == pytest.approx(0.1)


def test_loss_gradient_matches_finite_differences():
    rng = np.random.default_rng(3)
    x = torch.from_numpy(rng.random((6, 7, 2))).requires_grad_(True)
    y = torch.from_numpy(rng.random((6, 7, 2)))
    assert torch.autograd.gradcheck(lambda a: losses.d_ssim(a, y), (x,), eps=1e-6, atol=1e-5)


def test_shape_mismatch_is_refused():
    with pytest.raises(ValueError, match="differ in shape"):
        losses.ssim(torch.zeros(4, 4, 3), torch.zeros(4, 5, 3))


@pytest.mark.parametrize("shape", [(256, 256, 3), (37, 53, 1), (20, 9, 4), (4, 5, 3)])  # (4, 5): under the window
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fused_ssim_matches_the_torch_reference_and_its_gradient(shape, dtype):
    rng = np.random.default_rng(sum(shape))
    x = torch.from_numpy(rng.random(shape)).to(dtype).requires_grad_(True)
    y = torch.from_numpy(rng.random(shape)).to(dtype)
    reference = losses.ssim(x, y)
    (reference_grad,) = torch.autograd.grad(reference, x)
    fused = fused_ssim(x, y)
    (fused_grad,) = torch.autograd.grad(fused, x)
    tolerance = {"rtol": 1e-5, "atol": 1e-7} if dtype == torch.float32 else {"rtol": 1e-10, "atol": 1e-12}
    torch.testing.assert_close(fused, reference, **tolerance)
    torch.testing.assert_close(fused_grad, reference_grad, rtol=tolerance["rtol"] * 10, atol=tolerance["atol"])


def test_fused_ssim_gradient_matches_finite_differences_and_the_loss_uses_it():
    rng = np.random.default_rng(4)
    x = torch.from_numpy(rng.random((6, 13, 2))).requires_grad_(True)
    y = torch.from_numpy(rng.random((6, 13, 2)))
    assert torch.autograd.gradcheck(lambda a: fused_ssim(a, y), (x,), eps=1e-6, atol=1e-7)
    assert float(fused_ssim(x.detach(), x.detach())) == pytest.approx(1.0)
    # fit's loss takes the fused SSIM for a CPU image (the torch form for batches): the same value
    image = torch.from_numpy(rng.random((16, 16, 3), dtype=np.float32))
    target = torch.from_numpy(rng.random((16, 16, 3), dtype=np.float32))
    assert ssim_for(image) is fused_ssim and ssim_for(image[None]) is losses.ssim
    fused_loss = losses.photometric_loss(image, target, 0.2, ssim_for(image))
    assert float(fused_loss) == pytest.approx(float(losses.photometric_loss(image, target, 0.2)), rel=1e-6)
    assert float(fused_loss) != float(losses.photometric_loss(image, target, 0.5, ssim_for(image)))


def test_fused_ssim_refuses_what_it_cannot_take():
    with pytest.raises(ValueError, match="one shape"):
        fused_ssim(torch.zeros(4, 4, 3), torch.zeros(4, 5, 3))
    with pytest.raises(ValueError, match="one shape"):
        fused_ssim(torch.zeros(2, 4, 4, 3), torch.zeros(2, 4, 4, 3))
    with pytest.raises(ValueError, match="float32/float64"):
        fused_ssim(torch.zeros(4, 4, 3, dtype=torch.float16), torch.zeros(4, 4, 3, dtype=torch.float16))

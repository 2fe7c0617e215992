"""gsplat (CUDA) backend against the cpu backend; skipped without CUDA and gsplat."""

from __future__ import annotations

import math

import pytest
import torch

from pointgs_stages.splat import Camera, gsplat_available, project_gaussians, rasterize, resolve_backend

pytestmark = pytest.mark.gpu


requires_gsplat = pytest.mark.skipif(not gsplat_available(), reason="needs CUDA and gsplat")


def _scene(n: int, channels: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    means = torch.rand(n, 3, generator=g) * torch.tensor([1.6, 1.0, 2.0]) + torch.tensor([-0.8, -0.5, 1.0])
    quats = torch.randn(n, 4, generator=g)
    log_scales = torch.log(torch.rand(n, 3, generator=g) * 0.06 + 0.004)
    # opacities stay below 0.95 so gsplat's 0.999 alpha clamp and ours (0.99) never differ
    opacities = torch.rand(n, generator=g) * 0.85 + 0.05
    colors = torch.rand(n, channels, generator=g)
    return means, quats, log_scales, opacities, colors


def _render(params, camera, backend, device):
    leaves = [p.to(device).clone().requires_grad_() for p in params]
    means, quats, log_scales, opacities, colors = leaves
    cam = camera.to(device)
    projected = project_gaussians(means, quats, log_scales, cam)
    projected.means2d.retain_grad()
    raster = rasterize(projected, opacities, colors, cam, backend=backend, return_contrib=True)
    loss = raster.color.square().sum() + raster.alpha.sum() + 0.1 * raster.depth.sum()
    loss.backward()
    grads = [p.grad.detach().cpu() for p in leaves] + [projected.means2d.grad.detach().cpu()]
    return raster, grads


@requires_gsplat
def test_auto_picks_gsplat_with_cuda():
    assert resolve_backend("auto") == "gsplat"


@requires_gsplat
@pytest.mark.parametrize("channels", [3, 32])
def test_gsplat_matches_cpu(channels):
    width, height = 67, 45
    k = torch.tensor([[50.0, 0, width / 2], [0, 50.0, height / 2], [0, 0, 1]])
    camera = Camera(torch.eye(4), k, width, height)
    params = _scene(400, channels, seed=channels)
    cpu, cpu_grads = _render(params, camera, "cpu", "cpu")
    gpu, gpu_grads = _render(params, camera, "gsplat", "cuda")
    for name in ("color", "alpha", "depth", "contrib"):
        got, want = getattr(gpu, name).detach().cpu(), getattr(cpu, name).detach()
        # float32 CUDA vs float64 kernels: an occasional threshold flip (alpha ~ 1/255) moves a pixel slightly
        assert (got - want).abs().mean() < 1e-3 * max(1.0, float(want.abs().mean())), name
    for name, got, want in zip(("means", "quats", "log_scales", "opacities", "colors", "means2d"), gpu_grads, cpu_grads):
        error = float((got - want).norm() / want.norm().clamp_min(1e-12))
        assert error < 2e-2, f"{name}: relative gradient error {error:.2e}"


@requires_gsplat
def test_gsplat_single_gaussian_peak():
    width, height, focal, z = 41, 31, 50.0, 2.0
    camera = Camera(torch.eye(4), torch.tensor([[focal, 0, width / 2], [0, focal, height / 2], [0, 0, 1]]), width, height)
    x, y = (27.5 - width / 2) * z / focal, (9.5 - height / 2) * z / focal
    cam = camera.to("cuda")
    projected = project_gaussians(
        torch.tensor([[x, y, z]], device="cuda"), torch.tensor([[1.0, 0, 0, 0]], device="cuda"),
        torch.full((1, 3), math.log(0.04), device="cuda"), cam,
    )  # fmt: skip
    raster = rasterize(projected, torch.tensor([0.8], device="cuda"), torch.ones(1, 1, device="cuda"), cam, "gsplat")
    assert divmod(int(raster.alpha.argmax()), width) == (9, 27)
    assert float(raster.alpha.max()) == pytest.approx(0.8, rel=1e-4)

"""3D Gaussian Splatting rasteriser: EWA projection + tile-based front-to-back alpha compositing.

Rendering is split the way gsplat splits it: ``project_gaussians`` is differentiable (a numba kernel with a
hand-written backward on the cpu backend, plain torch otherwise; ``projected.means2d.retain_grad()`` gives the
screen-space gradients 3D-GS densification needs) and ``rasterize`` composites the projected Gaussians with one of
several backends:

- ``reference``: plain torch autograd, dense per tile; the oracle for tests, for small scenes only.
- ``cpu``: numba forward and hand-written backward kernels (Gaussian-major per tile) in a torch.autograd.Function.
- ``gsplat``: gsplat's CUDA tile rasteriser, when CUDA and gsplat are available.
- ``auto``: ``gsplat`` if CUDA and gsplat are usable, else ``cpu``.

Compositing rules (all backends): 16x16 tiles, per-tile depth order, alpha = min(0.99, o exp(-0.5 d^T Sigma^-1 d)),
alpha < 1/255 skipped, stop before transmittance falls under 1e-4; pixel centres at (col + 0.5, row + 0.5).

:mod:`~pointgs_stages.splat.model` holds the trainable Gaussians (``GaussianModel``, with their Adam state and
their colour seen from a camera) that the fit stage trains and the render stage renders.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import torch

from pointgs_stages.splat import projection
from pointgs_stages.splat.projection import TILE_SIZE, Camera, Projected, make_camera
from pointgs_stages.splat.sh import eval_sh

__all__ = [
    "TILE_SIZE",
    "Camera",
    "Projected",
    "Raster",
    "composite_weights",
    "gsplat_available",
    "make_camera",
    "project_gaussians",
    "rasterize",
    "render_gaussians",
    "resolve_backend",
]

BACKENDS = ("auto", "cpu", "reference", "gsplat")


@dataclass
class Raster:
    """A rendered image.

    Attributes:
        color: Composited features (background added where transmittance remains). [H, W, D].
        alpha: Accumulated opacity 1 - T_final. [H, W].
        depth: Weighted depth sum_i w_i z_i, not divided by alpha. [H, W].
        contrib: Per-Gaussian sum over pixels of w_i = alpha_i T_i (no gradient), or None unless asked for. [N].
        n_visited: Number of (pixel, Gaussian) pairs the backend evaluated (diagnostic; -1 if unknown).
    """

    color: torch.Tensor
    alpha: torch.Tensor
    depth: torch.Tensor
    contrib: torch.Tensor | None
    n_visited: int


@functools.lru_cache(maxsize=1)
def gsplat_available() -> bool:
    """True when CUDA and the gsplat package are both usable (what ``backend: auto`` picks gsplat on)."""
    if not torch.cuda.is_available():
        return False
    try:
        import gsplat  # noqa: F401
    except ImportError:
        return False
    return True


def resolve_backend(backend: str) -> str:
    """Maps ``auto`` to ``gsplat`` (CUDA and gsplat importable) or ``cpu``; checks the name otherwise.

    Args:
        backend: One of auto, cpu, reference, gsplat.

    Returns:
        The concrete backend name.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown rasterizer backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if backend == "auto":
        return "gsplat" if gsplat_available() else "cpu"
    return backend


def project_gaussians(
    means: torch.Tensor,
    quats: torch.Tensor,
    log_scales: torch.Tensor,
    camera: Camera,
    eps2d: float = 0.3,
    near: float = 0.01,
    backend: str = "auto",
) -> Projected:
    """EWA projection of 3D Gaussians to screen space, by the backend's projection.

    The cpu backend (CPU tensors, camera without gradient) runs ``cpu_projection``'s numba kernels; every other
    case runs ``projection.project_gaussians`` in torch (the reference, and on the GPU). Both give the same values
    and gradients; see ``projection.project_gaussians`` for the arguments and the culling rules.

    Args:
        means: Gaussian centres in world coordinates. [N, 3].
        quats: (w, x, y, z) rotation quaternions (normalised here). [N, 4].
        log_scales: Log standard deviations along the Gaussian's axes. [N, 3].
        camera: The camera.
        eps2d: Low-pass variance in pixels^2 added to the 2D covariance's diagonal (3D-GS: 0.3).
        near: Near-plane distance; Gaussians closer than this are culled.
        backend: auto | cpu | reference | gsplat.

    Returns:
        The screen-space Gaussians, differentiable w.r.t. means, quats and log_scales.
    """
    camera_grad = any(torch.is_tensor(t) and t.requires_grad for t in (camera.world_to_camera, camera.K))
    if resolve_backend(backend) == "cpu" and means.device.type == "cpu" and not camera_grad:
        from pointgs_stages.splat import cpu_projection

        return cpu_projection.project_gaussians(means, quats, log_scales, camera, eps2d, near)
    return projection.project_gaussians(means, quats, log_scales, camera, eps2d, near)


def _check_inputs(projected: Projected, opacities: torch.Tensor, colors: torch.Tensor) -> None:
    n = projected.means2d.shape[0]
    if colors.ndim != 2 or colors.shape[0] != n or colors.shape[1] < 1:
        raise ValueError(f"colors must be [N={n}, D>=1], got {tuple(colors.shape)}")
    if opacities.shape != (n,):
        raise ValueError(f"opacities must be [N={n}], got {tuple(opacities.shape)}")
    if projected.conics.shape != (n, 3) or projected.depths.shape != (n,) or projected.radii.shape != (n,):
        raise ValueError("projected fields must be means2d [N,2], conics [N,3], depths [N], radii [N]")


def rasterize(
    projected: Projected,
    opacities: torch.Tensor,
    colors: torch.Tensor,
    camera: Camera,
    backend: str = "auto",
    background: torch.Tensor | None = None,
    return_contrib: bool = False,
) -> Raster:
    """Composites projected Gaussians front to back.

    Args:
        projected: Output of ``project_gaussians``.
        opacities: Opacities in (0, 1) (already sigmoid-ed). [N].
        colors: Any per-Gaussian features, D >= 1. [N, D].
        camera: The camera the Gaussians were projected with (only width and height are read).
        backend: auto | cpu | reference | gsplat.
        background: Feature behind everything, None for zeros. [D].
        return_contrib: Also return each Gaussian's summed compositing weight.

    Returns:
        The raster; color, alpha and depth are differentiable w.r.t. means2d, conics, depths, opacities, colors
        (and background).
    """
    _check_inputs(projected, opacities, colors)
    name = resolve_backend(backend)
    width, height = int(camera.width), int(camera.height)
    if background is not None:
        background = torch.as_tensor(background, dtype=colors.dtype, device=colors.device).reshape(-1)
        if background.shape[0] != colors.shape[1]:
            raise ValueError(f"background must have D={colors.shape[1]} entries, got {background.shape[0]}")
    args = (
        projected.means2d, projected.conics, opacities, colors, projected.depths, projected.radii, width, height,
        background,
    )  # fmt: skip
    if name == "reference":
        from pointgs_stages.splat import reference

        color, alpha, depth, contrib, visited = reference.rasterize(*args)
    elif name == "cpu":
        from pointgs_stages.splat import cpu

        color, alpha, depth, contrib, visited = cpu.rasterize(*args, return_contrib=return_contrib)
    else:
        from pointgs_stages.splat import gsplat_backend

        color, alpha, depth, contrib, visited = gsplat_backend.rasterize(*args, return_contrib=return_contrib)
    return Raster(color, alpha, depth, contrib.detach() if return_contrib else None, visited)


def render_gaussians(
    means: torch.Tensor,
    quats: torch.Tensor,
    log_scales: torch.Tensor,
    opacity_logits: torch.Tensor,
    colors: torch.Tensor,
    camera: Camera,
    backend: str = "auto",
    background: torch.Tensor | None = None,
    return_contrib: bool = False,
    sh_degree: int | None = None,
) -> Raster:
    """Projects and rasterises in one call.

    Args:
        means: Centres. [N, 3].
        quats: (w, x, y, z) quaternions. [N, 4].
        log_scales: Log standard deviations. [N, 3].
        opacity_logits: Opacity logits (sigmoid applied here). [N].
        colors: Features [N, D], or SH coefficients [N, K, 3] when ``sh_degree`` is given.
        camera: The camera.
        backend: auto | cpu | reference | gsplat.
        background: Feature behind everything, None for zeros. [D].
        return_contrib: Also return per-Gaussian summed weights.
        sh_degree: If given, ``colors`` are SH coefficients evaluated at this degree for this camera.

    Returns:
        The raster.
    """
    projected = project_gaussians(means, quats, log_scales, camera, backend=backend)
    if sh_degree is not None:
        if colors.ndim != 3 or colors.shape[2] != 3:
            raise ValueError(f"with sh_degree, colors must be SH coefficients [N, K, 3], got {tuple(colors.shape)}")
        centre = camera.to(means.device, means.dtype).center()
        colors = eval_sh(sh_degree, colors, means - centre)
    return rasterize(
        projected, torch.sigmoid(opacity_logits), colors, camera, backend, background, return_contrib=return_contrib
    )


def composite_weights(
    projected: Projected,
    opacities: torch.Tensor,
    camera: Camera,
    backend: str = "auto",
    min_weight: float = 1.0 / 255.0,
    pixels: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """All per-pixel compositing weights w_i = alpha_i T_i >= ``min_weight``, as sparse triplets (no gradient).

    With ``min_weight=0`` the sparse [H*W, N] matrix W built from the triplets reproduces ``rasterize``:
    ``W @ features`` equals the rendered colour for any features (zero background).

    Args:
        projected: Output of ``project_gaussians``.
        opacities: Opacities in (0, 1). [N].
        camera: The camera (width and height).
        backend: auto | cpu | reference | gsplat (gsplat computes them with the cpu kernels).
        min_weight: Weights below this are dropped from the list (they still attenuate what lies behind).
        pixels: Only these pixels' triplets (flat indices row * W + col); None: every pixel. The cpu backend then
            composites only these pixels, so its cost falls with their share (distill asks for its pixel pool).
            [P] int.

    Returns:
        pixel_index (row * W + col) [E] int64, gaussian_index [E] int64, weight [E] float32, on the device of
        ``opacities``. Each (pixel, Gaussian) pair appears at most once; the order is deterministic but unspecified
        (the cpu backend groups by tile, front to back within a pixel).
    """
    name = resolve_backend(backend)
    width, height = int(camera.width), int(camera.height)
    with torch.no_grad():
        args = (
            projected.means2d.detach(), projected.conics.detach(), opacities.detach(), projected.depths.detach(),
            projected.radii, width, height, float(min_weight),
        )  # fmt: skip
        if name == "reference":
            from pointgs_stages.splat import reference

            return reference.composite_weights(*args, pixels=pixels)
        from pointgs_stages.splat import cpu

        device = opacities.device
        pixel_index, gaussian_index, weight = cpu.composite_weights(*args, pixels=pixels)
        return pixel_index.to(device), gaussian_index.to(device), weight.to(device)

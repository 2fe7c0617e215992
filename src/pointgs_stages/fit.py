"""Stage fit: 3D Gaussian Splatting fitted to the projected views of a point-cloud part, on the CPU or a GPU.

``python -m pointgs_stages.fit --points points.h5 --views p0/views.h5 --gaussians p0/gaussians.ply
--metrics p0/fit.json --config '{...}'``

What it does (paper Sec. 3.2-3.3, following the 3D-GS trainer of Kerbl et al. 2023):

1. Initialise one Gaussian per input point of the part (``views.h5 point_index`` into ``points.h5``), voxel-
   downsampled to at most ``max_init_gaussians`` (the voxel size is searched so that the number of occupied voxels
   fits; each voxel's points are averaged): colour from RGB (SH degree 0 unless ``sh_degree`` > 0), isotropic scale
   from the mean distance to the 3 nearest neighbours (log), opacity ``init_opacity`` (logit), identity rotation.
2. Optimise with Adam, one random training view per iteration (a fresh permutation each epoch), loss
   ``(1 - ssim_weight) * L1 + ssim_weight * D-SSIM``, per-parameter learning rates as 3D-GS with an exponentially
   decaying position rate scaled by the scene extent (3D-GS's: 1.1 x the largest camera-centre distance from the
   cameras' mean), densification (clone small / split large Gaussians whose mean view-space positional gradient
   exceeds ``densify_grad_threshold`` in 3D-GS's NDC units), opacity pruning and opacity resets on a schedule.
3. Multi-view consistency check (paper Sec. 3.3, after SuGaR): every view of the trajectory is rendered in
   trajectory order with per-Gaussian contributions; Gaussians that do not take part in rendering (contribution
   ``> consistency_min_contrib``) in at least ``consistency_window`` consecutive views are deleted.
4. Write ``gaussians.ply`` (INRIA layout) and ``fit.json``.

Background and holes. The projected views are sparse: pixels where no point landed have depth 0. Two kinds exist:
genuine background (nothing of the part behind the pixel) and holes between projected points on a surface.
Fitting holes as background would make the Gaussians shrink into a dotted copy of the projection; masking all
depth-0 pixels would let Gaussians drift into empty space unpunished. So the foreground mask (depth > 0) is closed
morphologically with a ``(2 * hole_close_px + 1)`` square; depth-0 pixels inside the closed mask are holes and are
left out of the loss (their target is replaced by the detached render), depth-0 pixels outside it are background
and are fitted to the fixed ``background`` colour. PSNR is measured on the same pixels (foreground + background,
holes excluded); ``fit.json`` also reports it over all pixels.

Known limitation: the project stage back-face culls the near walls per view (a "dollhouse" view), which no single
set of 3D Gaussians can reproduce: a wall must be opaque seen from inside and absent seen from outside. The fit
settles on half-transparent near walls (visible in renders.png). Culling Gaussians by an oriented normal in fit and
render, as the project stage culls points, would remove the conflict; it needs normals stored in the PLY.

Held-out views: every ``holdout_every``-th view of the trajectory (indices 0, 8, 16, ... as 3D-GS's ``llffhold``)
is never trained on; its PSNR is reported as ``psnr_heldout``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from pointgs_stages import losses
from pointgs_stages.cli import config_to_dict, peak_rss_mb, run_stage
from pointgs_stages.errors import ConfigError, InputError
from pointgs_stages.io import GaussianCloud, atomic_path, read_h5, write_gaussians_ply
from pointgs_stages.io.ply import SH_C0, rgb_to_sh_dc

log = logging.getLogger("pointgs.fit")


@dataclass
class FitConfig:
    """Parameters of the fit stage.

    Defaults are the CPU configuration, sized for a demo room (~100k points in 4 parts of ~25k, 150 views of 256x256
    each) in under 5 minutes on 2 cores (bench/fit.py --part all --threads 1 --jobs 2: 218 s, ~1.7 min per part on
    one thread): 700 iterations, densification every 100 from 150 to 500, no opacity reset (a reset
    needs ~1000 iterations to recover from, more than the whole CPU run). The input point cloud is a far denser
    initialisation than 3D-GS's SfM points, which is why so short a run suffices. The paper's GPU run is
    ``iterations=10000, densify_from=500, densify_until=5000, opacity_reset_every=3000, max_init_gaussians`` and
    ``max_gaussians`` large.

    Attributes:
        iterations: optimisation steps (one training view each).
        max_init_gaussians: budget of initial Gaussians; more input points are voxel-downsampled to it.
        sh_degree: degree of the view-dependent colour (0: one RGB per Gaussian). Higher degrees are trained from
            the start (no progressive degree schedule).
        init_opacity: opacity of every initial Gaussian. 3D-GS starts SfM points at 0.1; our points are dense
            samples of the surfaces themselves, and 0.5 lets pixels saturate after a few layers: on a demo part
            (bench/fit.py) it fitted to 26.09 dB held-out against 25.95 dB for 0.1, and at 450 iterations it ran
            2.3x as many iterations per second (fewer semi-transparent layers per pixel for the rasterizer).
        lr_means: initial learning rate of the positions, times the scene extent (3D-GS: 1.6e-4).
        lr_means_final: final position rate, times the scene extent, reached exponentially at the last iteration.
        lr_sh: learning rate of the degree-0 SH coefficient (higher degrees use lr_sh / 20 as 3D-GS).
        lr_opacity: learning rate of the opacity logits.
        lr_scales: learning rate of the log scales.
        lr_quats: learning rate of the rotations.
        ssim_weight: weight lambda of D-SSIM in the loss.
        densify_from: first iteration at which densification runs.
        densify_until: last iteration at which densification runs.
        densify_every: densification interval in iterations.
        densify_grad_threshold: mean view-space positional gradient, in 3D-GS's NDC units (pixel gradient times
            half the image size), above which a Gaussian is cloned or split.
        densify_percent_dense: Gaussians whose largest scale is above this fraction of the scene extent are split,
            the others cloned.
        max_gaussians: cap on the number of Gaussians; densification takes the largest gradients first.
        opacity_prune_threshold: Gaussians below this opacity are removed at each densification step.
        prune_max_scale_fraction: after the first opacity reset, Gaussians larger than this fraction of the scene
            extent are removed (3D-GS's big-point pruning in world space).
        opacity_reset_every: interval of the opacity reset (to at most 0.01); 0 disables it.
        holdout_every: every n-th view (0, n, 2n, ...) is held out of training for evaluation; 0 holds out none.
        hole_close_px: radius in pixels of the closing that tells holes (ignored) from background (fitted).
        consistency_check: run the multi-view consistency pruning (an ablation of the paper).
        consistency_window: number of consecutive views of the trajectory a Gaussian must contribute to.
        consistency_min_contrib: a Gaussian takes part in a view when its summed compositing weight there exceeds
            this (in pixels).
        backend: rasterizer backend ("auto", "cpu", "reference", "gsplat").
        seed: random seed (view order, split sampling).
        background: background colour RGB in [0, 1].
        log_every: log the loss every this many iterations (and at least every ~10 s).
    """

    iterations: int = 700
    max_init_gaussians: int = 60000
    sh_degree: int = 0
    init_opacity: float = 0.5
    lr_means: float = 1.6e-4
    lr_means_final: float = 1.6e-6
    lr_sh: float = 0.0025
    lr_opacity: float = 0.05
    lr_scales: float = 0.005
    lr_quats: float = 0.001
    ssim_weight: float = 0.2
    densify_from: int = 150
    densify_until: int = 500
    densify_every: int = 100
    densify_grad_threshold: float = 0.0002
    densify_percent_dense: float = 0.01
    max_gaussians: int = 100000
    opacity_prune_threshold: float = 0.005
    prune_max_scale_fraction: float = 0.1
    opacity_reset_every: int = 0
    holdout_every: int = 8
    hole_close_px: int = 2
    consistency_check: bool = True
    consistency_window: int = 3
    consistency_min_contrib: float = 0.0
    backend: str = "auto"
    seed: int = 0
    background: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    log_every: int = 100

    def __post_init__(self) -> None:
        positive = ("iterations", "max_init_gaussians", "densify_every", "max_gaussians", "consistency_window")
        for name in positive:
            if getattr(self, name) < 1:
                raise ConfigError(f"config key fit.{name} must be >= 1, got {getattr(self, name)}")
        if not 0 <= self.sh_degree <= 3:
            raise ConfigError(f"config key fit.sh_degree must be 0..3, got {self.sh_degree}")
        if not 0.0 < self.init_opacity < 1.0:
            raise ConfigError(f"config key fit.init_opacity must be in (0, 1), got {self.init_opacity}")
        if not 0.0 <= self.ssim_weight <= 1.0:
            raise ConfigError(f"config key fit.ssim_weight must be in [0, 1], got {self.ssim_weight}")
        if len(self.background) != 3:
            raise ConfigError(f"config key fit.background must hold 3 numbers, got {self.background}")
        for name in ("holdout_every", "opacity_reset_every", "hole_close_px", "densify_from", "densify_until"):
            if getattr(self, name) < 0:
                raise ConfigError(f"config key fit.{name} must be >= 0, got {getattr(self, name)}")


# ---------------------------------------------------------------------------------------------------------------
# Inputs


@dataclass
class ViewSet:
    """The training views of one part, as read from views.h5.

    Attributes:
        K: intrinsics. [3, 3].
        world_to_camera: extrinsics in trajectory order. [V, 4, 4].
        rgb: colours. [V, H, W, 3] uint8.
        depth: camera z of the visible point, 0 = no point. [V, H, W].
        point_index: indices of this part's points in points.h5. [M].
        width: image width.
        height: image height.
    """

    K: np.ndarray
    world_to_camera: np.ndarray
    rgb: np.ndarray
    depth: np.ndarray
    point_index: np.ndarray
    width: int
    height: int

    def __len__(self) -> int:
        return len(self.world_to_camera)


def check_cameras(path: Path, K: np.ndarray, world_to_camera: np.ndarray, width: int, height: int) -> None:
    """Refuses cameras of the wrong shape or with non-finite entries, naming ``path``."""
    if K.shape != (3, 3):
        raise InputError(f"{path}: K has shape {K.shape}, expected (3, 3)")
    if world_to_camera.ndim != 3 or world_to_camera.shape[1:] != (4, 4):
        raise InputError(f"{path}: world_to_camera has shape {world_to_camera.shape}, expected (V, 4, 4)")
    if len(world_to_camera) == 0:
        raise InputError(f"{path}: holds zero views")
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(world_to_camera))):
        raise InputError(f"{path}: K or world_to_camera holds NaN/inf")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"{path}: K has non-positive focal lengths {K[0, 0]}, {K[1, 1]}")
    if width < 1 or height < 1:
        raise InputError(f"{path}: image size {width}x{height} is empty")


def load_views(path: Path) -> ViewSet:
    """Reads and checks a project stage's views.h5.

    Raises:
        InputError / ArtifactError: naming the file, when datasets disagree in view count or image size.
    """
    data, attrs = read_h5(path, "project", ["K", "world_to_camera", "rgb", "depth", "point_index"])
    K = data["K"].astype(np.float64)
    world_to_camera = data["world_to_camera"].astype(np.float64)
    rgb, depth = data["rgb"], data["depth"]
    width, height = int(attrs.get("width", rgb.shape[2] if rgb.ndim == 4 else 0)), int(attrs.get("height", 0) or 0)
    if rgb.ndim != 4 or rgb.shape[3] != 3:
        raise InputError(f"{path}: rgb has shape {rgb.shape}, expected (V, H, W, 3)")
    height = height or rgb.shape[1]
    check_cameras(path, K, world_to_camera, width, height)
    n_views = len(world_to_camera)
    if len(rgb) != n_views or len(depth) != n_views:
        raise InputError(
            f"{path}: view counts disagree: world_to_camera has {n_views}, rgb {len(rgb)}, depth {len(depth)}"
        )
    if rgb.shape[1:3] != (height, width) or depth.shape[1:] != (height, width):
        raise InputError(
            f"{path}: image size disagrees with attrs {width}x{height}: rgb {rgb.shape[1:3]}, depth {depth.shape[1:]}"
        )
    if not np.all(np.isfinite(depth)):
        raise InputError(f"{path}: depth holds NaN/inf")
    return ViewSet(K, world_to_camera, rgb, depth.astype(np.float32), data["point_index"].astype(np.int64), width,
                   height)  # fmt: skip


def load_part_points(points_path: Path, point_index: np.ndarray, views_path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The xyz [M, 3] and rgb [M, 3] (float in [0, 1]) of the part's points."""
    data, _ = read_h5(points_path, "ingest", ["xyz", "rgb"])
    xyz, rgb = data["xyz"], data["rgb"]
    if len(point_index) == 0:
        raise InputError(f"{views_path}: point_index is empty (the part has no points)")
    if point_index.min() < 0 or point_index.max() >= len(xyz):
        raise InputError(
            f"{views_path}: point_index ranges {point_index.min()}..{point_index.max()} but {points_path} holds "
            f"{len(xyz)} points (views made from another points.h5?)"
        )
    xyz = xyz[point_index].astype(np.float64)
    if not np.all(np.isfinite(xyz)):
        raise InputError(f"{points_path}: xyz of the part's points holds NaN/inf")
    return xyz, rgb[point_index].astype(np.float64) / 255.0


def holdout_split(n_views: int, every: int) -> tuple[np.ndarray, np.ndarray]:
    """Training and held-out view indices: views 0, every, 2*every, ... are held out (none when every is 0).

    With a single view nothing can be held out and it trains on it.
    """
    index = np.arange(n_views)
    held = (index % every == 0) if every > 0 else np.zeros(n_views, bool)
    if held.all():
        held[:] = False
    return index[~held], index[held]


def fit_masks(depth: np.ndarray, hole_close_px: int) -> np.ndarray:
    """Which pixels enter the loss: foreground, and background outside the closed foreground. [V, H, W] bool."""
    import cv2

    foreground = depth > 0
    if hole_close_px <= 0:
        return np.ones_like(foreground)
    kernel = np.ones((2 * hole_close_px + 1,) * 2, np.uint8)
    closed = np.stack([cv2.morphologyEx(f.astype(np.uint8), cv2.MORPH_CLOSE, kernel) > 0 for f in foreground])
    return foreground | ~closed


# ---------------------------------------------------------------------------------------------------------------
# Initialisation


def voxel_downsample(xyz: np.ndarray, rgb: np.ndarray, budget: int) -> tuple[np.ndarray, np.ndarray]:
    """Averages points per voxel with the smallest voxel size (within 2 %) that leaves at most ``budget`` voxels.

    Args:
        xyz: positions. [N, 3].
        rgb: colours. [N, 3].
        budget: maximum number of output points.

    Returns:
        (xyz, rgb) of the voxel means; the input itself when it already fits. [M, 3] each, M <= budget.
    """
    if len(xyz) <= budget:
        return xyz, rgb
    lo_corner = xyz.min(axis=0)
    extent = float(np.max(xyz.max(axis=0) - lo_corner)) or 1.0

    def voxelise(size: float) -> tuple[np.ndarray, int]:
        keys = np.floor((xyz - lo_corner) / size).astype(np.int64)
        _, inverse = np.unique(keys, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        return inverse, int(inverse.max()) + 1

    # the occupied-voxel count falls monotonically (up to grid aliasing) as the voxel grows: bisect on log size
    lo, hi = extent * 1e-6, extent
    inverse, count = voxelise(hi)
    best = (inverse, count)
    for _ in range(40):
        mid = math.sqrt(lo * hi)
        inverse, count = voxelise(mid)
        if count <= budget:
            hi, best = mid, (inverse, count)
        else:
            lo = mid
        if hi / lo < 1.02:
            break
    inverse, count = best
    weight = np.bincount(inverse, minlength=count).astype(np.float64)[:, None]
    mean = lambda values: np.stack(  # noqa: E731
        [np.bincount(inverse, values[:, i], minlength=count) for i in range(3)], axis=1
    ) / weight
    return mean(xyz), mean(rgb)


def initial_log_scales(xyz: np.ndarray, neighbours: int = 3) -> np.ndarray:
    """Log of the mean distance to the ``neighbours`` nearest other points (3D-GS's init, floored at 1e-7). [N]."""
    from scipy.spatial import cKDTree

    if len(xyz) == 1:
        return np.zeros(1)
    k = min(neighbours, len(xyz) - 1) + 1
    dist, _ = cKDTree(xyz).query(xyz, k=k)
    # 3D-GS: sqrt(clamp(mean squared distance, 1e-7)); the mean of squared distances, as simple-knn computes it
    mean_sq = np.maximum((dist[:, 1:] ** 2).mean(axis=1), 1e-7)
    return 0.5 * np.log(mean_sq)


def inverse_sigmoid(x: np.ndarray | torch.Tensor):
    """logit(x)."""
    if isinstance(x, torch.Tensor):
        return torch.log(x / (1 - x))
    return np.log(x / (1 - x))


def scene_extent(world_to_camera: np.ndarray, xyz: np.ndarray) -> float:
    """3D-GS's ``cameras_extent``: 1.1 x the largest distance of a camera centre from their mean.

    Falls back to half the diagonal of the points' bounding box when the cameras coincide (one view).
    """
    rotation, translation = world_to_camera[:, :3, :3], world_to_camera[:, :3, 3]
    centres = -np.einsum("vji,vj->vi", rotation, translation)
    radius = float(np.linalg.norm(centres - centres.mean(axis=0), axis=1).max()) * 1.1
    if radius <= 1e-9:
        radius = 0.5 * float(np.linalg.norm(xyz.max(axis=0) - xyz.min(axis=0))) or 1.0
    return radius


# ---------------------------------------------------------------------------------------------------------------
# Model and optimiser


PARAM_NAMES = ("means", "sh_dc", "sh_rest", "opacity_logits", "log_scales", "quats")


class GaussianModel:
    """Trainable Gaussians with their Adam state, which densification and pruning keep row-aligned.

    Attributes:
        params: name -> leaf tensor requiring grad: ``means`` [N, 3], ``sh_dc`` [N, 3], ``sh_rest`` [N, K, 3],
            ``opacity_logits`` [N], ``log_scales`` [N, 3], ``quats`` [N, 4].
        exp_avg, exp_avg_sq: Adam moments per parameter (same shapes).
        step: Adam step count (shared, as every tensor is stepped together).
    """

    def __init__(self, params: dict[str, torch.Tensor], betas=(0.9, 0.999), eps: float = 1e-15):
        self.params = {k: params[k].detach().float().contiguous().requires_grad_(True) for k in PARAM_NAMES}
        self.exp_avg = {k: torch.zeros_like(v) for k, v in self.params.items()}
        self.exp_avg_sq = {k: torch.zeros_like(v) for k, v in self.params.items()}
        self.betas, self.eps, self.step = betas, eps, 0

    @classmethod
    def from_points(cls, xyz: np.ndarray, rgb: np.ndarray, sh_degree: int, init_opacity: float) -> "GaussianModel":
        n = len(xyz)
        rest = (sh_degree + 1) ** 2 - 1
        return cls({
            "means": torch.from_numpy(xyz),
            "sh_dc": torch.from_numpy(rgb_to_sh_dc(rgb)),
            "sh_rest": torch.zeros(n, rest, 3),
            "opacity_logits": torch.full((n,), float(inverse_sigmoid(np.float64(init_opacity)))),
            "log_scales": torch.from_numpy(np.repeat(initial_log_scales(xyz)[:, None], 3, axis=1)),
            "quats": torch.tensor([1.0, 0.0, 0.0, 0.0]).repeat(n, 1),
        })  # fmt: skip

    @classmethod
    def from_cloud(cls, cloud: GaussianCloud) -> "GaussianModel":
        return cls({k: torch.from_numpy(np.asarray(getattr(cloud, k), np.float32)) for k in PARAM_NAMES})

    def __len__(self) -> int:
        return len(self.params["means"])

    def to_cloud(self) -> GaussianCloud:
        p = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in self.params.items()}
        quats = p["quats"] / np.linalg.norm(p["quats"], axis=1, keepdims=True)
        return GaussianCloud(p["means"], p["sh_dc"], p["sh_rest"], p["opacity_logits"], p["log_scales"], quats)

    @property
    def sh_degree(self) -> int:
        return int(round(math.sqrt(self.params["sh_rest"].shape[1] + 1))) - 1

    def adam_step(self, lrs: dict[str, float]) -> None:
        """One Adam update of every parameter with a gradient (3D-GS uses torch Adam, eps 1e-15)."""
        self.step += 1
        beta1, beta2 = self.betas
        correction1 = 1 - beta1**self.step
        correction2 = 1 - beta2**self.step
        with torch.no_grad():
            for name, param in self.params.items():
                if param.grad is None or lrs[name] == 0:
                    continue
                grad = param.grad
                self.exp_avg[name].mul_(beta1).add_(grad, alpha=1 - beta1)
                self.exp_avg_sq[name].mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
                denom = (self.exp_avg_sq[name] / correction2).sqrt_().add_(self.eps)
                param.addcdiv_(self.exp_avg[name], denom, value=-lrs[name] / correction1)
                param.grad = None

    def keep(self, mask: torch.Tensor) -> None:
        """Keeps the Gaussians where ``mask`` is True, with their optimiser state. [N] bool."""
        for store in (self.exp_avg, self.exp_avg_sq):
            for name in store:
                store[name] = store[name][mask].contiguous()
        self.params = {k: v.detach()[mask].contiguous().requires_grad_(True) for k, v in self.params.items()}

    def append(self, new: dict[str, torch.Tensor]) -> None:
        """Adds Gaussians with fresh (zero) optimiser state. ``new`` holds every parameter name."""
        for name in PARAM_NAMES:
            self.exp_avg[name] = torch.cat([self.exp_avg[name], torch.zeros_like(new[name])])
            self.exp_avg_sq[name] = torch.cat([self.exp_avg_sq[name], torch.zeros_like(new[name])])
        self.params = {
            k: torch.cat([v.detach(), new[k].to(v.dtype)]).contiguous().requires_grad_(True)
            for k, v in self.params.items()
        }

    def reset_opacity(self, ceiling: float = 0.01) -> None:
        """Sets every opacity to at most ``ceiling`` and clears its Adam state, as 3D-GS's reset does."""
        with torch.no_grad():
            limit = float(inverse_sigmoid(np.float64(ceiling)))
            self.params["opacity_logits"].clamp_(max=limit)
        self.exp_avg["opacity_logits"].zero_()
        self.exp_avg_sq["opacity_logits"].zero_()

    def colors(self, world_to_camera: torch.Tensor) -> torch.Tensor:
        """Per-Gaussian RGB seen from a camera (degree 0: view-independent), clamped at 0 as 3D-GS. [N, 3]."""
        if self.sh_degree == 0:
            return torch.clamp_min(self.params["sh_dc"] * SH_C0 + 0.5, 0.0)
        from pointgs_stages.splat.sh import eval_sh

        rotation, translation = world_to_camera[:3, :3], world_to_camera[:3, 3]
        centre = (-rotation.T @ translation).to(self.params["means"].dtype)
        coeffs = torch.cat([self.params["sh_dc"][:, None, :], self.params["sh_rest"]], dim=1)
        return eval_sh(self.sh_degree, coeffs, self.params["means"] - centre)


def expon_lr(step: int, total: int, lr_init: float, lr_final: float) -> float:
    """3D-GS's log-linear interpolation from ``lr_init`` (step 0) to ``lr_final`` (step ``total``)."""
    t = min(max(step / max(total, 1), 0.0), 1.0)
    if lr_init <= 0 or lr_final <= 0:
        return lr_init * (1 - t) + lr_final * t
    return math.exp(math.log(lr_init) * (1 - t) + math.log(lr_final) * t)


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


# ---------------------------------------------------------------------------------------------------------------
# Multi-view consistency


def consistency_keep(contrib: np.ndarray, window: int, min_contrib: float = 0.0) -> np.ndarray:
    """The multi-view consistency rule: which Gaussians take part in at least ``window`` consecutive views.

    A Gaussian takes part in view ``v`` when its contribution there (sum of its compositing weights over the pixels)
    exceeds ``min_contrib``. Views are in trajectory order and the order is not wrapped around (the trajectory is an
    open sequence of rings). A Gaussian is kept when some run of ``window`` consecutive views all see it; the rest
    took part in rendering in at most ``window - 1`` adjacent views and are deleted.

    Args:
        contrib: per-view per-Gaussian contribution. [V, N].
        window: required number of consecutive views (3 in the paper).
        min_contrib: participation threshold.

    Returns:
        Keep mask. [N] bool. With fewer than ``window`` views, the Gaussians seen in every view are kept.
    """
    seen = np.asarray(contrib) > min_contrib
    n_views = len(seen)
    window = min(window, n_views)
    if window <= 1:
        return seen.any(axis=0)
    # run length of consecutive participation ending at each view; kept once any run reaches the window
    run = np.zeros(seen.shape[1], np.int32)
    keep = np.zeros(seen.shape[1], bool)
    for v in range(n_views):
        run = np.where(seen[v], run + 1, 0)
        keep |= run >= window
    return keep


# ---------------------------------------------------------------------------------------------------------------
# Rendering helpers


def make_camera(world_to_camera: np.ndarray, K: np.ndarray, width: int, height: int):
    """A rasterizer camera from numpy extrinsics/intrinsics."""
    from pointgs_stages.splat import Camera

    return Camera(
        world_to_camera=torch.as_tensor(world_to_camera, dtype=torch.float32),
        K=torch.as_tensor(K, dtype=torch.float32),
        width=int(width),
        height=int(height),
    )


def render_model(model: GaussianModel, camera, backend: str, background: torch.Tensor, return_contrib: bool = False):
    """Renders the model (no gradient) from one camera; returns the splat Raster."""
    from pointgs_stages.splat import project_gaussians, rasterize

    with torch.no_grad():
        p = model.params
        projected = project_gaussians(p["means"], F.normalize(p["quats"], dim=-1), p["log_scales"], camera, backend=backend)
        return rasterize(projected, torch.sigmoid(p["opacity_logits"]), model.colors(camera.world_to_camera), camera,
                         backend=backend, background=background, return_contrib=return_contrib)  # fmt: skip


def count_in_front(means: np.ndarray, world_to_camera: np.ndarray, near: float = 0.01) -> np.ndarray:
    """Number of centres in front of each camera (camera z > near). [V]."""
    z = np.einsum("vj,nj->vn", world_to_camera[:, 2, :3], means) + world_to_camera[:, 2, 3][:, None]
    return (z > near).sum(axis=1)


def check_in_front(means: np.ndarray, world_to_camera: np.ndarray, source: str) -> None:
    """Raises InputError naming ``source`` and the views where every Gaussian is behind the camera."""
    counts = count_in_front(means, world_to_camera)
    empty = np.flatnonzero(counts == 0)
    if len(empty):
        raise InputError(
            f"{source}: every Gaussian is behind the camera in {len(empty)} of {len(counts)} views "
            f"(first: view {int(empty[0])}); cameras and Gaussians do not belong together"
        )


# ---------------------------------------------------------------------------------------------------------------
# Training


@dataclass
class FitResult:
    """What :func:`fit_gaussians` returns."""

    model: GaussianModel
    metrics: dict
    losses: list[float]


def _psnr_from(sse: np.ndarray, count: np.ndarray) -> float | None:
    """PSNR of summed squared errors over a summed count of values (None without values)."""
    sse, count = float(np.sum(sse)), float(np.sum(count))
    if count == 0:
        return None
    mse = sse / count
    return math.inf if mse == 0 else -10.0 * math.log10(mse)


@dataclass
class Evaluation:
    """Per-view squared errors of a render pass, and optionally contributions.

    Attributes:
        sse_fit: summed squared error over the fitted pixels (holes excluded) per view. [V].
        count_fit: number of fitted values per view. [V].
        sse_all: summed squared error over all pixels per view. [V].
        count_all: number of values per view. [V].
        contrib: per-view per-Gaussian contribution, or None. [V, N].
    """

    sse_fit: np.ndarray
    count_fit: np.ndarray
    sse_all: np.ndarray
    count_all: np.ndarray
    contrib: np.ndarray | None

    def psnr(self, view_ids: np.ndarray, all_pixels: bool = False) -> float | None:
        if all_pixels:
            return _psnr_from(self.sse_all[view_ids], self.count_all[view_ids])
        return _psnr_from(self.sse_fit[view_ids], self.count_fit[view_ids])


def evaluate(model: GaussianModel, views: ViewSet, masks: np.ndarray, backend: str, background: torch.Tensor,
             cameras: list, with_contrib: bool = False) -> Evaluation:
    """Renders every view (in trajectory order) and measures it against the targets."""
    n_views = len(views)
    sse_fit, count_fit, sse_all, count_all = (np.zeros(n_views) for _ in range(4))
    contrib = np.zeros((n_views, len(model)), np.float32) if with_contrib else None
    for v in range(n_views):
        raster = render_model(model, cameras[v], backend, background, return_contrib=with_contrib)
        image = raster.color.clamp(0, 1)
        target = torch.from_numpy(views.rgb[v]).float() / 255.0
        squared = ((image - target) ** 2).sum(dim=-1)
        mask = torch.from_numpy(masks[v])
        sse_fit[v], count_fit[v] = float(squared[mask].sum()), float(mask.sum()) * 3
        sse_all[v], count_all[v] = float(squared.sum()), float(image.numel())
        if with_contrib:
            contrib[v] = raster.contrib.detach().cpu().numpy()
    return Evaluation(sse_fit, count_fit, sse_all, count_all, contrib)


def fit_gaussians(config: FitConfig, views: ViewSet, xyz: np.ndarray, rgb: np.ndarray, source: str = "views") -> FitResult:
    """Initialises, optimises and consistency-prunes Gaussians for one part.

    Args:
        config: the fit parameters.
        views: the training views (all of them; the hold-out split is taken here).
        xyz: the part's points. [M, 3].
        rgb: their colours in [0, 1]. [M, 3].
        source: name of the views file for error messages.

    Returns:
        The fitted model, the metrics of fit.json and the loss per iteration.
    """
    from pointgs_stages.splat import project_gaussians, rasterize, resolve_backend

    start = time.perf_counter()
    torch.manual_seed(config.seed)
    generator = torch.Generator().manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    backend = resolve_backend(config.backend)
    background = torch.tensor(config.background, dtype=torch.float32)

    init_xyz, init_rgb = voxel_downsample(xyz, rgb, config.max_init_gaussians)
    check_in_front(init_xyz, views.world_to_camera, source)
    model = GaussianModel.from_points(init_xyz, init_rgb, config.sh_degree, config.init_opacity)
    n_initial = len(model)
    extent = scene_extent(views.world_to_camera, xyz)
    log.info("fit: %d input points -> %d initial Gaussians, %d views of %dx%d, extent %.3g, backend %s",
             len(xyz), n_initial, len(views), views.width, views.height, extent, backend)  # fmt: skip

    train_ids, heldout_ids = holdout_split(len(views), config.holdout_every)
    masks = fit_masks(views.depth, config.hole_close_px)
    cameras = [make_camera(w2c, views.K, views.width, views.height) for w2c in views.world_to_camera]
    ndc_scale = torch.tensor([views.width / 2.0, views.height / 2.0])

    grad_accum = torch.zeros(len(model))
    grad_count = torch.zeros(len(model))
    n_cloned = n_split = n_pruned_opacity = 0
    loss_history: list[float] = []
    order: list[int] = []
    last_log = time.perf_counter()
    max_world_scale = None
    for iteration in range(1, config.iterations + 1):
        if not order:
            order = list(rng.permutation(train_ids))
        v = int(order.pop())
        camera = cameras[v]
        p = model.params
        projected = project_gaussians(p["means"], F.normalize(p["quats"], dim=-1), p["log_scales"], camera, backend=backend)
        projected.means2d.retain_grad()
        raster = rasterize(projected, torch.sigmoid(p["opacity_logits"]), model.colors(camera.world_to_camera), camera,
                           backend=backend, background=background)  # fmt: skip
        image = raster.color
        target = torch.from_numpy(views.rgb[v]).float() / 255.0
        mask = torch.from_numpy(masks[v])[..., None]
        # holes: the target is the render itself, so they neither pull colour nor push Gaussians away
        target = torch.where(mask, target, image.detach())
        loss = losses.photometric_loss(image, target, config.ssim_weight)
        loss.backward()
        loss_history.append(loss.item())

        lrs = {
            "means": expon_lr(iteration - 1, config.iterations, config.lr_means, config.lr_means_final) * extent,
            "sh_dc": config.lr_sh, "sh_rest": config.lr_sh / 20.0, "opacity_logits": config.lr_opacity,
            "log_scales": config.lr_scales, "quats": config.lr_quats,
        }  # fmt: skip
        with torch.no_grad():
            if iteration <= config.densify_until and projected.means2d.grad is not None:
                visible = projected.radii > 0
                grad_ndc = (projected.means2d.grad * ndc_scale).norm(dim=-1)
                grad_accum += torch.where(visible, grad_ndc, torch.zeros_like(grad_ndc))
                grad_count += visible.float()
        model.adam_step(lrs)

        if config.densify_from <= iteration <= config.densify_until and iteration % config.densify_every == 0:
            mean_grad = grad_accum / grad_count.clamp_min(1)
            result = densify_and_prune(
                model, mean_grad, config.densify_grad_threshold, extent, config.densify_percent_dense,
                config.max_gaussians, config.opacity_prune_threshold, max_world_scale, generator,
            )  # fmt: skip
            n_cloned += result.cloned
            n_split += result.split
            n_pruned_opacity += result.pruned
            grad_accum = torch.zeros(len(model))
            grad_count = torch.zeros(len(model))
        if (config.opacity_reset_every and iteration % config.opacity_reset_every == 0
                and iteration <= config.densify_until):  # fmt: skip
            model.reset_opacity()
            max_world_scale = config.prune_max_scale_fraction * extent
        now = time.perf_counter()
        if iteration % config.log_every == 0 or now - last_log >= 10.0 or iteration == config.iterations:
            last_log = now
            recent = loss_history[-config.log_every:]
            log.info("fit: iteration %d/%d loss %.4f, %d Gaussians, %.2f it/s", iteration, config.iterations,
                     float(np.mean(recent)), len(model), iteration / (now - start))  # fmt: skip
    train_seconds = time.perf_counter() - start

    before = evaluate(model, views, masks, backend, background, cameras, with_contrib=config.consistency_check)
    after = before
    n_pruned_consistency = 0
    if config.consistency_check:
        keep = consistency_keep(before.contrib, config.consistency_window, config.consistency_min_contrib)
        if not keep.any():
            raise InputError(
                f"{source}: the multi-view consistency check would remove all {len(model)} Gaussians (no Gaussian is "
                f"seen in {config.consistency_window} consecutive views); check the trajectory or disable "
                "fit.consistency_check"
            )
        n_pruned_consistency = int((~keep).sum())
        model.keep(torch.from_numpy(keep))
        log.info("fit: multi-view consistency check removed %d of %d Gaussians (window %d views)",
                 n_pruned_consistency, len(keep), config.consistency_window)  # fmt: skip
        if n_pruned_consistency:
            after = evaluate(model, views, masks, backend, background, cameras)
    seconds = time.perf_counter() - start
    metrics = {
        "psnr_heldout": after.psnr(heldout_ids),
        "psnr_train": after.psnr(train_ids),
        "psnr_heldout_all_pixels": after.psnr(heldout_ids, all_pixels=True),
        "psnr_heldout_before_consistency": before.psnr(heldout_ids) if config.consistency_check else None,
        "n_views": len(views),
        "n_heldout_views": len(heldout_ids),
        "n_input_points": len(xyz),
        "n_initial": n_initial,
        "n_final": len(model),
        "n_pruned_consistency": n_pruned_consistency,
        "n_pruned_opacity": n_pruned_opacity,
        "n_densified": n_cloned + n_split,
        "n_cloned": n_cloned,
        "n_split": n_split,
        "iterations": config.iterations,
        "iterations_per_second": config.iterations / max(train_seconds, 1e-9),
        "loss_first": float(np.mean(loss_history[: min(20, len(loss_history))])),
        "loss_last": float(np.mean(loss_history[-min(20, len(loss_history)):])),
        "scene_extent": extent,
        "train_seconds": train_seconds,
        "seconds": seconds,
        "peak_rss_mb": peak_rss_mb(),
        "backend": backend,
    }
    log.info("fit: PSNR held-out %s dB, train %.2f dB; %d -> %d Gaussians in %.1f s",
             "n/a" if metrics["psnr_heldout"] is None else f"{metrics['psnr_heldout']:.2f}", metrics["psnr_train"],
             n_initial, len(model), seconds)  # fmt: skip
    return FitResult(model, metrics, loss_history)


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    return value


def run(config: FitConfig, threads: int = 1, *, points: Path, views: Path, gaussians: Path, metrics: Path) -> dict:
    """Fits 3D Gaussians to a part's projected views and writes gaussians.ply and fit.json."""
    view_set = load_views(views)
    xyz, rgb = load_part_points(points, view_set.point_index, views)
    result = fit_gaussians(config, view_set, xyz, rgb, source=str(views))
    cloud = result.model.to_cloud()
    cloud.validate(f"fit of {views} (optimisation diverged)")
    out = _json_safe({**result.metrics, "config": config_to_dict(config), "threads": threads})
    write_gaussians_ply(gaussians, cloud)
    with atomic_path(metrics) as tmp:
        tmp.write_text(json.dumps(out, indent=2, sort_keys=True) + "\n")
    log.info("fit: wrote %s (%d Gaussians) and %s", gaussians, len(cloud), metrics)
    return out


def main(argv=None) -> int:
    return run_stage("fit", run, FitConfig, inputs=["points", "views"], outputs=["gaussians", "metrics"], argv=argv)


if __name__ == "__main__":
    sys.exit(main())

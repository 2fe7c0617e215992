"""The fit stage's parameters (:class:`FitConfig`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from pointgs_stages.bounds import bounded, check_bounds
from pointgs_stages.errors import ConfigError

# psnr_train is measured on this many training views spread over the trajectory (all of them would cost a render
# each, for a number that only says how well the fit fits what it saw); here, not in training, so that the report's
# column label reads it without importing torch
TRAIN_PSNR_VIEWS = 16


@dataclass
class FitConfig:
    """Parameters of the fit stage.

    Defaults are the CPU configuration, sized for a part of a room (~25-50k Gaussians, 150 views of 256x256) on one
    thread: at most 500 iterations, densification every 100 from 100 to 300, no opacity reset (a reset needs ~1000
    iterations to recover from, more than the whole CPU run), and a stop once the validation PSNR gains under
    0.05 dB in 50 iterations. The input point cloud is a far denser initialisation than 3D-GS's SfM points, which is
    why so short a run suffices; what the budget costs in held-out PSNR against longer schedules, and what was tried
    instead, is in docs/RESULTS.md ("Fit"). The paper's GPU run is ``iterations=10000, densify_from=500,
    densify_until=5000, opacity_reset_every=3000, max_init_gaussians`` and ``max_gaussians`` large (and
    ``validate_every=0``).

    Attributes:
        iterations: optimisation steps (one training view each), the most a fit runs: it stops earlier when the
            validation PSNR stops improving (``validate_every``, ``stop_min_gain_db``). The learning-rate schedule
            runs over all of them.
        max_init_gaussians: budget of initial Gaussians; more input points are voxel-downsampled to it.
        sh_degree: degree of the view-dependent colour (0: one RGB per Gaussian). Higher degrees are trained from
            the start (no progressive degree schedule).
        init_opacity: opacity of every initial Gaussian. 3D-GS starts SfM points at 0.1; our points are dense
            samples of the surfaces themselves, and 0.5 lets pixels saturate after a few layers, so the rasterizer
            composites fewer semi-transparent layers per pixel (docs/RESULTS.md, "Fit").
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
            With ``validate_every``, every second held-out view (n, 3n, ...) is the validation set of the stopping
            rule and ``psnr_heldout`` is measured on the others (0, 2n, ...).
        validate_every: after ``densify_until``, the validation views' PSNR is measured every this many iterations;
            0 measures none and runs all ``iterations``.
        stop_min_gain_db: the fit stops when the validation PSNR gained less than this (dB) since the previous
            measurement; 0 stops only when it fell.
        hole_close_px: radius in pixels of the closing that tells holes (ignored) from background (fitted).
        backend: rasterizer backend ("auto", "cpu", "reference", "gsplat").
        seed: random seed (view order, split sampling).
        background: background colour RGB in [0, 1].
        log_every: log the loss every this many iterations (and at least every ten seconds).
    """

    iterations: int = bounded(500, minimum=1)
    max_init_gaussians: int = bounded(60000, minimum=1)
    sh_degree: int = bounded(0, minimum=0, maximum=3)
    init_opacity: float = bounded(0.5, exclusive_minimum=0, exclusive_maximum=1)
    lr_means: float = bounded(1.6e-4, minimum=0)
    lr_means_final: float = 1.6e-6
    lr_sh: float = bounded(0.0025, minimum=0)
    lr_opacity: float = bounded(0.05, minimum=0)
    lr_scales: float = bounded(0.005, minimum=0)
    lr_quats: float = bounded(0.001, minimum=0)
    ssim_weight: float = bounded(0.2, minimum=0, maximum=1)
    densify_from: int = bounded(100, minimum=0)
    densify_until: int = bounded(300, minimum=0)
    densify_every: int = bounded(100, minimum=1)
    densify_grad_threshold: float = 0.0002
    densify_percent_dense: float = 0.01
    max_gaussians: int = bounded(100000, minimum=1)
    opacity_prune_threshold: float = 0.005
    prune_max_scale_fraction: float = 0.1
    opacity_reset_every: int = bounded(0, minimum=0)
    holdout_every: int = bounded(8, minimum=0)
    validate_every: int = bounded(50, minimum=0)
    stop_min_gain_db: float = bounded(0.05, minimum=0)
    hole_close_px: int = bounded(2, minimum=0)
    backend: str = "auto"
    seed: int = 0
    background: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    log_every: int = 100

    def __post_init__(self) -> None:
        check_bounds(self, "fit")
        if len(self.background) != 3:
            raise ConfigError(f"config key fit.background must hold 3 numbers, got {self.background}")

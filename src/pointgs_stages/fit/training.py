"""The optimisation loop of the fit stage (:func:`fit_gaussians`) and the evaluation of every view."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from pointgs_stages.cli import peak_rss_mb
from pointgs_stages.fit import losses
from pointgs_stages.fit.config import TRAIN_PSNR_VIEWS, FitConfig
from pointgs_stages.fit.densify import densify_and_prune
from pointgs_stages.fit.fused_ssim import ssim_for
from pointgs_stages.fit.model import expon_lr, scene_extent, voxel_downsample
from pointgs_stages.fit.views import ViewSet, fit_masks, holdout_split
from pointgs_stages.geometry.cameras import check_in_front
from pointgs_stages.splat.model import GaussianModel

log = logging.getLogger("pointgs.fit")


# ---------------------------------------------------------------------------------------------------------------
# Rendering helpers


def render_model(model: GaussianModel, camera, backend: str, background: torch.Tensor):
    """Renders the model (no gradient) from one camera; returns the splat Raster."""
    from pointgs_stages.splat import project_gaussians, rasterize

    with torch.no_grad():
        p = model.params
        projected = project_gaussians(p["means"], F.normalize(p["quats"], dim=-1), p["log_scales"], camera, backend=backend)
        return rasterize(projected, torch.sigmoid(p["opacity_logits"]), model.colors(camera.world_to_camera), camera,
                         backend=backend, background=background)  # fmt: skip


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
    """Per-view squared errors of a render pass.

    Attributes:
        sse_fit: summed squared error over the fitted pixels (holes excluded) per view. [V].
        count_fit: number of fitted values per view. [V].
        sse_all: summed squared error over all pixels per view. [V].
        count_all: number of values per view. [V].
    """

    sse_fit: np.ndarray
    count_fit: np.ndarray
    sse_all: np.ndarray
    count_all: np.ndarray

    def psnr(self, view_ids: np.ndarray, all_pixels: bool = False) -> float | None:
        if all_pixels:
            return _psnr_from(self.sse_all[view_ids], self.count_all[view_ids])
        return _psnr_from(self.sse_fit[view_ids], self.count_fit[view_ids])


def evaluate(model: GaussianModel, views: ViewSet, masks: np.ndarray, backend: str, background: torch.Tensor,
             cameras: list, view_ids: np.ndarray | None = None) -> Evaluation:
    """Renders every view (in trajectory order), or only ``view_ids``, and measures it against the targets.

    Views outside ``view_ids`` keep zero errors and counts (their PSNR is None).
    """
    n_views = len(views)
    sse_fit, count_fit, sse_all, count_all = (np.zeros(n_views) for _ in range(4))
    for v in range(n_views) if view_ids is None else (int(v) for v in view_ids):
        raster = render_model(model, cameras[v], backend, background)
        image = raster.color.clamp(0, 1)
        target = torch.from_numpy(views.rgb[v]).float() / 255.0
        squared = ((image - target) ** 2).sum(dim=-1)
        mask = torch.from_numpy(masks[v])
        sse_fit[v], count_fit[v] = float(squared[mask].sum()), float(mask.sum()) * 3
        sse_all[v], count_all[v] = float(squared.sum()), float(image.numel())
    return Evaluation(sse_fit, count_fit, sse_all, count_all)


def fit_gaussians(config: FitConfig, views: ViewSet, xyz: np.ndarray, rgb: np.ndarray, source: str = "views") -> FitResult:
    """Initialises and optimises the Gaussians of one part (the render stage runs the consistency check).

    Args:
        config: the fit parameters.
        views: the training views (all of them; the hold-out split is taken here).
        xyz: the part's points. [M, 3].
        rgb: their colours in [0, 1]. [M, 3].
        source: name of the views file for error messages.

    Returns:
        The fitted model, the metrics of fit.json and the loss per iteration.
    """
    from pointgs_stages.splat import make_camera, project_gaussians, rasterize, resolve_backend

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
    # The stopping rule reads every second held-out view (validation); psnr_heldout is measured on the others, so
    # the reported number is not the one the schedule was chosen on.
    validation_ids = heldout_ids[1::2] if config.validate_every and len(heldout_ids) >= 2 else heldout_ids[:0]
    test_ids = np.setdiff1d(heldout_ids, validation_ids)
    validation_curve: list[tuple[int, float]] = []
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
        loss = losses.photometric_loss(image, target, config.ssim_weight, ssim_for(image))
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
        if (len(validation_ids) and iteration > config.densify_until and iteration % config.validate_every == 0
                and iteration < config.iterations):  # fmt: skip
            check = evaluate(model, views, masks, backend, background, cameras, view_ids=validation_ids)
            validation_curve.append((iteration, check.psnr(validation_ids)))
            gain = validation_curve[-1][1] - validation_curve[-2][1] if len(validation_curve) > 1 else math.inf
            log.info("fit: iteration %d validation PSNR %.2f dB (%s)", iteration, validation_curve[-1][1],
                     f"{gain:+.2f}" if math.isfinite(gain) else "first")  # fmt: skip
            if gain < config.stop_min_gain_db:
                break
        now = time.perf_counter()
        if iteration % config.log_every == 0 or now - last_log >= 10.0 or iteration == config.iterations:
            last_log = now
            recent = loss_history[-config.log_every:]
            log.info("fit: iteration %d/%d loss %.4f, %d Gaussians, %.2f it/s", iteration, config.iterations,
                     float(np.mean(recent)), len(model), iteration / (now - start))  # fmt: skip
    train_seconds = time.perf_counter() - start
    iterations_run = iteration  # the last iteration trained: config.iterations, or where the stop rule broke off

    # The fit renders only the views its metrics read: the test views, a sample of the training views and the
    # validation views unless the stop rule has just rendered them from these very Gaussians. Every view is
    # rendered once, by the render stage, which also runs the multi-view consistency check.
    spread = np.linspace(0, len(train_ids) - 1, min(TRAIN_PSNR_VIEWS, len(train_ids)))
    train_sample = train_ids[np.unique(spread.round().astype(int))]
    validated_last = bool(validation_curve) and validation_curve[-1][0] == iterations_run
    rendered = [test_ids, train_sample] + ([] if validated_last else [validation_ids])
    final = evaluate(model, views, masks, backend, background, cameras, view_ids=np.concatenate(rendered))
    seconds = time.perf_counter() - start
    metrics = {
        "psnr_heldout": final.psnr(test_ids),
        "psnr_validation": (validation_curve[-1][1] if validated_last else final.psnr(validation_ids))
        if len(validation_ids) else None,
        "validation_curve": [list(point) for point in validation_curve],
        "iterations_run": iterations_run,
        "psnr_train": final.psnr(train_sample),
        "psnr_heldout_all_pixels": final.psnr(test_ids, all_pixels=True),
        "n_views": len(views),
        "n_heldout_views": len(test_ids),
        "n_validation_views": len(validation_ids),
        "n_train_psnr_views": len(train_sample),
        "n_input_points": len(xyz),
        "n_initial": n_initial,
        "n_final": len(model),
        "n_pruned_opacity": n_pruned_opacity,
        "n_densified": n_cloned + n_split,
        "n_cloned": n_cloned,
        "n_split": n_split,
        "iterations": config.iterations,
        "iterations_per_second": iterations_run / max(train_seconds, 1e-9),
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

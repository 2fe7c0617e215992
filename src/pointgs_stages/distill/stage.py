"""The distill stage's I/O, :func:`run` and :func:`main` (``python -m pointgs_stages.distill``)."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pointgs_stages.cli import Progress, config_to_dict, run_stage
from pointgs_stages.distill.config import DistillConfig
from pointgs_stages.distill.mask_bounds import ViewMaskBounds, covered_pixels, view_masks
from pointgs_stages.distill.training import train_features
from pointgs_stages.distill.view_weights import ViewWeights, composite_view_weights, pool_weights
from pointgs_stages.errors import InputError
from pointgs_stages.io import read_gaussians_ply, read_h5, write_h5
from pointgs_stages.io.renders import cameras_of_renders

log = logging.getLogger("pointgs.distill")


def load_masks(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Reads a masks.h5 and checks it; raises InputError naming the file when it holds no mask."""
    data, attrs = read_h5(path, "segment", ["runs", "offsets", "view", "scale", "area"])
    n_masks = len(data["view"])
    if n_masks == 0:
        raise InputError(f"{path}: holds no masks at all; the segment stage found nothing to learn features from")
    if len(data["offsets"]) != n_masks + 1 or len(data["scale"]) != n_masks or len(data["area"]) != n_masks:
        raise InputError(f"{path}: offsets/scale/area lengths do not match the {n_masks} masks")
    if not np.all(np.isfinite(data["scale"])):
        raise InputError(f"{path}: some masks have a NaN/inf scale")
    return data, attrs


def _select_pool(covered: np.ndarray, size: int, rng: np.random.Generator) -> np.ndarray:
    pixels = np.flatnonzero(covered)
    if len(pixels) > size:
        pixels = np.sort(rng.choice(pixels, size=size, replace=False))
    return pixels


def prepare_views(
    cloud_tensors: dict[str, torch.Tensor],
    cameras: list[Any],
    mask_data: dict[str, np.ndarray],
    width: int,
    height: int,
    config: DistillConfig,
    composite=composite_view_weights,
    source: str = "masks.h5",
) -> tuple[list[ViewWeights], list[ViewMaskBounds]]:
    """Per view with masks: the pool of mask-covered pixels, their compositing weights, and the view's masks.

    Args:
        cloud_tensors: ``means``, ``quats``, ``log_scales``, ``opacities`` as float32 tensors.
        cameras: One ``splat.Camera`` per view.
        mask_data: The masks.h5 datasets (``runs``, ``offsets``, ``view``, ``scale``, ``area``).
        width: Image width.
        height: Image height.
        config: The stage configuration.
        composite: ``(cloud_tensors, camera, backend, min_weight, pixels) -> (pixel, gaussian, weight)`` (the
            rasterizer, over the pool's pixels).
        source: The masks file's name, for error messages.

    Returns:
        Per view that has masks: its weights and masks, in view order.
    """
    rng = np.random.default_rng(config.seed + 1)
    runs, offsets = mask_data["runs"], mask_data["offsets"]
    mask_view, scales, areas = mask_data["view"].astype(np.int64), mask_data["scale"], mask_data["area"]
    weights_out, masks_out = [], []
    progress = Progress(len(cameras), "compositing weights of views")
    for v, camera in enumerate(cameras):
        ids = np.flatnonzero(mask_view == v)
        if len(ids) == 0:
            continue
        for i in ids:
            mask_runs = runs[offsets[i] : offsets[i + 1]].astype(np.int64)
            if (mask_runs < 0).any() or mask_runs.sum() != width * height:
                raise InputError(
                    f"{source}: mask {int(i)} of view {v} is not a {width}x{height} RLE mask "
                    f"(run lengths sum to {mask_runs.sum()}{', some negative' if (mask_runs < 0).any() else ''})"
                )
        vm = view_masks(runs, offsets, ids, scales, areas)
        pool = _select_pool(covered_pixels(vm, width * height), config.pixel_pool_per_view, rng)
        if len(pool) == 0:
            continue
        pixel, gauss, weight = composite(cloud_tensors, camera, config.backend, config.min_weight, pool)
        weights_out.append(pool_weights(pixel, gauss, weight, pool, config.max_entries_per_pixel))
        masks_out.append(vm)
        progress.update(v + 1)
    return weights_out, masks_out


def run(config: DistillConfig, threads: int, gaussians: Path, renders: Path, masks: Path, features: Path) -> None:
    """Learns a scale-aware affinity feature per Gaussian from multi-view masks (SAGA contrastive distillation)."""
    from pointgs_stages import splat

    start = time.perf_counter()
    cloud = read_gaussians_ply(gaussians)
    K, world_to_camera, width, height = cameras_of_renders(renders, gaussians, len(cloud))
    mask_data, mask_attrs = load_masks(masks)
    if int(mask_attrs.get("width", width)) != width or int(mask_attrs.get("height", height)) != height:
        raise InputError(
            f"{masks}: masks are {mask_attrs.get('width')}x{mask_attrs.get('height')}, renders {width}x{height}"
        )
    n_views = len(world_to_camera)
    bad = (mask_data["view"] < 0) | (mask_data["view"] >= n_views)
    if bad.any():
        raise InputError(f"{masks}: {int(bad.sum())} masks name a view outside 0..{n_views - 1} of {renders}")
    log.info("%d Gaussians, %d views of %dx%d, %d masks", len(cloud), n_views, width, height, len(mask_data["view"]))

    tensors = {
        "means": torch.from_numpy(cloud.means.astype(np.float32)),
        "quats": torch.from_numpy(cloud.quats.astype(np.float32)),
        "log_scales": torch.from_numpy(cloud.log_scales.astype(np.float32)),
        "opacities": torch.sigmoid(torch.from_numpy(cloud.opacity_logits.astype(np.float32))),
    }
    cameras = [splat.Camera(torch.from_numpy(w2c), torch.from_numpy(K), width, height) for w2c in world_to_camera]
    with torch.no_grad():
        view_weights, masks_per_view = prepare_views(
            tensors, cameras, mask_data, width, height, config, source=str(masks)
        )
    if not view_weights:
        raise InputError(f"{masks}: no view has a mask with at least one pixel")
    weights_mb = sum(vw.nbytes for vw in view_weights) / 2**20
    setup_s = time.perf_counter() - start
    log.info("compositing weights of %d views: %.0f MiB, %.1f s", len(view_weights), weights_mb, setup_s)

    result = train_features(cloud.means, view_weights, masks_per_view, mask_data["scale"], config)
    write_h5(
        features,
        "distill",
        {
            "features": result.features,
            "gate_weight": result.gate_weight,
            "gate_bias": result.gate_bias,
            "scale_quantiles": result.scale_quantiles,
            "loss": result.loss,
        },
        params=config_to_dict(config),
        attrs={"n_gaussians": len(cloud), "views_used": len(view_weights), "weights_mib": weights_mb},
    )
    window = min(50, max(1, len(result.loss) // 10))  # mean loss of the first and last tenth (at most 50 iterations)
    log.info(
        "distilled %d iterations in %.1f s (%.3f s/iter), setup %.1f s; loss %.4f -> %.4f",
        config.iterations, result.timings["train_s"], result.timings["s_per_iter"], setup_s,
        float(result.loss[:window].mean()), float(result.loss[-window:].mean()),
    )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """``python -m pointgs_stages.distill --gaussians G --renders R --masks M --features F --config JSON``."""
    return run_stage(
        "distill", run, DistillConfig, inputs=["gaussians", "renders", "masks"], outputs=["features"], argv=argv
    )

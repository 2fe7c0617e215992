"""The SAM masker: segment_anything's automatic mask generator (SAGA's settings) adapted to this stage's masks.

segment_anything and torch are imported only when a generator is built (:func:`make_sam_generator`).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from pointgs_stages.errors import ConfigError, InputError
from pointgs_stages.segment.config import UNKNOWN_LEVEL, SegmentConfig, ViewMasks, min_area_pixels, valid_pixels
from pointgs_stages.segment.mask_scales import mask_scale

log = logging.getLogger("pointgs.segment")


SAM_INSTALL_HINT = (
    "pip install segment-anything torchvision (torchvision must match the installed torch; on CUDA machines use "
    "the CUDA build), then download a checkpoint (e.g. sam_vit_h_4b8939.pth from "
    "https://github.com/facebookresearch/segment-anything#model-checkpoints) and set segment.sam_checkpoint to its "
    "path (and segment.sam_model_type to vit_h / vit_l / vit_b to match)"
)


class MaskGenerator(Protocol):
    """What the SAM adapter needs: SamAutomaticMaskGenerator's ``generate`` (RGB uint8 HxWx3 -> mask records)."""

    def generate(self, image: np.ndarray) -> list[dict[str, Any]]: ...


def make_sam_generator(config: SegmentConfig) -> MaskGenerator:
    """Builds segment_anything's automatic mask generator with the configured (SAGA) settings.

    Raises:
        ConfigError: segment_anything is not installed, no checkpoint is configured, or the model type is unknown.
        InputError: the configured checkpoint file does not exist or cannot be loaded.
    """
    try:
        # segment_anything first: without it, fail before paying for the torch import.
        from segment_anything import SamAutomaticMaskGenerator, sam_model_registry
        import torch
    except ImportError as exc:
        raise ConfigError(
            f"segment.masker is 'sam' but segment_anything cannot be imported ({exc}); {SAM_INSTALL_HINT}"
        ) from exc
    if config.sam_checkpoint is None:
        raise ConfigError(f"segment.masker is 'sam' but segment.sam_checkpoint is not set; {SAM_INSTALL_HINT}")
    checkpoint = Path(config.sam_checkpoint)
    if not checkpoint.is_file():
        raise InputError(f"{checkpoint}: SAM checkpoint (segment.sam_checkpoint) not found; {SAM_INSTALL_HINT}")
    if config.sam_model_type not in sam_model_registry:
        raise ConfigError(
            f"segment.sam_model_type {config.sam_model_type!r} unknown; one of {sorted(sam_model_registry)}"
        )
    device = config.sam_device
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        model = sam_model_registry[config.sam_model_type](checkpoint=str(checkpoint))
    except (RuntimeError, KeyError, OSError) as exc:
        raise InputError(
            f"{checkpoint}: cannot load as a SAM {config.sam_model_type} checkpoint "
            f"(segment.sam_checkpoint / segment.sam_model_type): {exc}"
        ) from exc
    model.to(device=device)
    log.info("SAM %s from %s on %s", config.sam_model_type, checkpoint, device)
    return SamAutomaticMaskGenerator(
        model,
        points_per_side=config.sam_points_per_side,
        pred_iou_thresh=config.sam_pred_iou_thresh,
        box_nms_thresh=config.sam_box_nms_thresh,
        stability_score_thresh=config.sam_stability_score_thresh,
        min_mask_region_area=config.sam_min_mask_region_area,
    )


def sam_view_masks(
    generator: MaskGenerator,
    rgb: np.ndarray,
    depth: np.ndarray,
    alpha: np.ndarray,
    K: np.ndarray,
    world_to_camera: np.ndarray,
    config: SegmentConfig,
) -> ViewMasks:
    """Converts SAM's automatic masks of one render into this stage's masks.

    Each record's ``segmentation`` (bool HxW) is restricted to pixels with a surface (a render's background
    belongs to no mask); masks then smaller than the minimum area are dropped, and masks without valid depth
    after erosion are dropped and counted. All masks get level -1 (unknown granularity; the 3D scale carries it).

    Args:
        generator: object with ``generate(image)`` taking an RGB uint8 HxWx3 image (SamAutomaticMaskGenerator).
        rgb: render, RGB order as stored in renders.h5. [H, W, 3] uint8.
        depth: camera z. [H, W].
        alpha: accumulated opacity. [H, W].
        K: intrinsics. [3, 3].
        world_to_camera: camera pose. [4, 4].
        config: the stage config.

    Returns:
        The view's masks, largest first.
    """
    height, width = depth.shape
    valid = valid_pixels(depth, alpha)
    records = generator.generate(np.ascontiguousarray(rgb, dtype=np.uint8))
    min_area = min_area_pixels(config, height, width)
    kept: list[tuple[int, np.ndarray, float]] = []
    dropped = 0
    for record in records:
        segmentation = np.asarray(record["segmentation"], dtype=bool)
        if segmentation.shape != (height, width):
            raise InputError(
                f"SAM returned a mask of shape {segmentation.shape} for a {height}x{width} render "
                "(only dense boolean 'segmentation' records are supported: output_mode='binary_mask')"
            )
        mask = segmentation & valid
        area = int(mask.sum())
        if area < min_area:
            continue
        scale = mask_scale(mask, depth, K, world_to_camera)
        if scale is None:
            dropped += 1
            continue
        kept.append((area, mask, scale))
    kept.sort(key=lambda item: -item[0])
    return ViewMasks(
        masks=np.array([m for _, m, _ in kept], bool).reshape(len(kept), height, width),
        levels=np.full(len(kept), UNKNOWN_LEVEL, np.int16),
        scales=np.array([s for _, _, s in kept], np.float32),
        dropped_no_depth=dropped,
    )

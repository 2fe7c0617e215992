"""The segment stage's config, its per-view result and the pixel rules both maskers share.

:class:`SegmentConfig` (config section ``segment``), :class:`ViewMasks` (the masks of one view), the level value of
SAM masks, and which pixels may belong to a mask (:func:`valid_pixels`, :func:`min_area_pixels`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from pointgs_stages.bounds import bounded, check_bounds


#: Pixel count at which ``SegmentConfig.levels`` are given; k scales with the image area (Felzenszwalb's k is a
#: region size in pixels, so the same objects need k * (H*W / 256^2) at another resolution).
REFERENCE_PIXELS = 256 * 256

#: Level written for masks whose granularity is unknown (SAM).
UNKNOWN_LEVEL = -1


@dataclass
class SegmentConfig:
    """Configuration of the segment stage (config section ``segment``).

    Attributes:
        masker: ``"graph"`` (built-in graph segmentation on colour + geometry, no weights) or ``"sam"``
            (segment_anything's automatic mask generator; optional extra, see ``sam_checkpoint``).
        levels: graph masker: Felzenszwalb ``k`` of each granularity level, finest first, strictly increasing,
            in pixels of a 256x256 render (scaled by H*W / 256^2). ``levels[0]`` is the pixel-graph segmentation;
            each further level merges adjacent regions of the previous level when the mean edge weight along their
            boundary is <= k / (size of the larger one), so masks are nested across levels. Edge weights are about
            "Lab distance / 100" plus the geometry terms: k = 256 merges two regions of up to 1000 pixels across
            a boundary of mean weight 0.256.
        colour_weight: weight of the colour term (Euclidean CIE Lab distance / 100 of the pre-blurred render).
        depth_weight: weight of the geometry term: the relative depth difference of two neighbours after removing
            the local plane (point-to-plane distance / depth; a slanted wall gives ~0, an occlusion edge ~ the
            relative depth gap), capped at 1.
        normal_weight: weight of the normal term ``1 - n_i . n_j`` (normals from back-projected depth gradients).
        depth_break: geometry term above which an edge is cut for good (never merged at any level), e.g. 0.1 = a
            10 % depth gap not explained by the local plane. None disables the hard cut.
        min_area_fraction: regions smaller than this share of the image are merged into a neighbour, and masks
            smaller than it are dropped (64 px at 256x256 = 1/1024).
        sigma: Gaussian pre-blur (pixels, at 256x256; scaled with resolution) of the render before the colour term.
        normal_sigma: spatial sigma (pixels at 256x256) of the bilateral smoothing of the depth before computing
            normals, which keeps rendering noise in the depth from turning into normal noise. 0 = raw depth.
        normal_depth_tolerance: range sigma of that bilateral filter, in log depth (0.02 = 2 % relative depth):
            pixels across a larger depth gap do not smooth each other.
        keep_duplicates: graph masker: also write a coarse-level mask identical to a finer one (a region that did
            not grow). False writes each distinct region once, at the finest level where it appears.
        sam_checkpoint: path of the SAM checkpoint (``.pth``); required for ``masker: sam``.
        sam_model_type: SAM backbone matching the checkpoint: ``vit_h``, ``vit_l`` or ``vit_b``.
        sam_points_per_side: SamAutomaticMaskGenerator ``points_per_side`` (SAGA: 32).
        sam_pred_iou_thresh: ``pred_iou_thresh`` (SAGA: 0.88).
        sam_box_nms_thresh: ``box_nms_thresh`` (SAGA: 0.7).
        sam_stability_score_thresh: ``stability_score_thresh`` (SAGA: 0.95).
        sam_min_mask_region_area: ``min_mask_region_area`` (SAGA: 100).
        sam_device: torch device for SAM; ``"auto"`` = CUDA when available, else CPU.
        max_views: segment only this many views, evenly spaced over the renders (None = all). Masks keep the
            renders' view indices.
        contact_sheet_views: number of views shown in the contact sheet PNG.
    """

    masker: Literal["graph", "sam"] = "graph"
    levels: list[float] = field(default_factory=lambda: [0.5, 16.0, 64.0, 256.0, 512.0, 1024.0])
    colour_weight: float = bounded(1.0, minimum=0)
    depth_weight: float = bounded(4.0, minimum=0)
    normal_weight: float = bounded(0.2, minimum=0)
    depth_break: float | None = bounded(0.1, exclusive_minimum=0)
    min_area_fraction: float = bounded(64.0 / REFERENCE_PIXELS, minimum=0, exclusive_maximum=1)
    sigma: float = bounded(0.8, minimum=0)
    normal_sigma: float = bounded(1.0, minimum=0)
    normal_depth_tolerance: float = bounded(0.02, exclusive_minimum=0)
    keep_duplicates: bool = False
    sam_checkpoint: str | None = None
    sam_model_type: str = "vit_h"
    sam_points_per_side: int = 32
    sam_pred_iou_thresh: float = 0.88
    sam_box_nms_thresh: float = 0.7
    sam_stability_score_thresh: float = 0.95
    sam_min_mask_region_area: int = 100
    sam_device: str = "auto"
    max_views: int | None = bounded(None, minimum=1)
    contact_sheet_views: int = bounded(4, minimum=0)

    def __post_init__(self) -> None:
        check_bounds(self, "segment")
        if not self.levels:
            raise ValueError("segment.levels must list at least one k value")
        if any(k <= 0 for k in self.levels) or any(b <= a for a, b in zip(self.levels, self.levels[1:])):
            raise ValueError(f"segment.levels must be positive and strictly increasing, got {self.levels}")


@dataclass
class ViewMasks:
    """The masks of one view.

    Attributes:
        masks: boolean masks. [m, H, W].
        levels: granularity level of each mask (0 = finest, -1 unknown). [m] int16.
        scales: 3D scale of each mask. [m] float32.
        dropped_no_depth: masks dropped because no pixel had valid depth after erosion.
    """

    masks: np.ndarray
    levels: np.ndarray
    scales: np.ndarray
    dropped_no_depth: int = 0

    @property
    def areas(self) -> np.ndarray:
        """Pixel count of each mask. [m] int32."""
        return self.masks.sum(axis=(1, 2)).astype(np.int32)


def valid_pixels(depth: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Pixels with a rendered surface: alpha >= 0.5 and finite depth > 0. [H, W] bool."""
    return (alpha >= 0.5) & np.isfinite(depth) & (depth > 0)


def min_area_pixels(config: SegmentConfig, height: int, width: int) -> int:
    """Smallest mask area in pixels at this resolution (at least 1)."""
    return max(1, int(round(config.min_area_fraction * height * width)))

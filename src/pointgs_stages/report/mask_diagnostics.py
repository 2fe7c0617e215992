"""Mask diagnostics for the report: how pure the segment stage's 2D masks are against ground truth.

Never read by the method. For one scene part, each mask's pixels are traced to the scene point visible there
(views.h5 ``index``; the renders share the views' cameras and resolution) and that point's ground-truth class
(gt.h5 ``labels``); pixels without a visible point or with an ignored label (-1) are skipped. A mask's purity is
the share of its scored pixels that carry its majority class. Reported per granularity level: the number of masks
(and per view), mean / median purity, area-weighted purity (sum of majority pixels / sum of scored pixels) and the
share of masks at least ``pure_threshold`` pure.

``python -m pointgs_stages.report.mask_diagnostics --masks p0/masks.h5 --views p0/views.h5 --gt gt.h5
--report p0/mask_diagnostics.json --config '{}'``
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pointgs_stages.cli import Progress, config_to_dict, exit_process, run_stage
from pointgs_stages.errors import InputError
from pointgs_stages.io.h5 import atomic_path, open_h5, read_h5
from pointgs_stages.segment.masks_file import MaskFile

log = logging.getLogger("pointgs.mask_diagnostics")


@dataclass
class MaskDiagnosticsConfig:
    """Configuration of the mask diagnostics (config section ``mask_diagnostics``).

    Attributes:
        pure_threshold: a mask counts as pure when its purity is at least this.
        max_views: score only this many of the segmented views, evenly spaced (None = all).
    """

    pure_threshold: float = 0.9
    max_views: int | None = None

    def __post_init__(self) -> None:
        if not 0 < self.pure_threshold <= 1:
            raise ValueError(f"mask_diagnostics.pure_threshold must be in (0, 1], got {self.pure_threshold}")
        if self.max_views is not None and self.max_views < 1:
            raise ValueError(f"mask_diagnostics.max_views must be >= 1 or null, got {self.max_views}")


def mask_purities(masks: np.ndarray, pixel_classes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Majority-class pixel count and scored pixel count of each mask.

    Args:
        masks: boolean masks. [m, H, W].
        pixel_classes: ground-truth class of the point visible at each pixel, -1 = none / ignored. [H, W].

    Returns:
        ``(majority, scored)``: pixels of the mask's majority class and pixels with a class, per mask. [m] int64
        each (purity = majority / scored where scored > 0).
    """
    m = len(masks)
    majority = np.zeros(m, np.int64)
    scored = np.zeros(m, np.int64)
    labelled = pixel_classes >= 0
    if m == 0 or not labelled.any():
        return majority, scored
    classes = pixel_classes[labelled]
    n_classes = int(classes.max()) + 1
    inside = masks[:, labelled]  # [m, P]
    for i in range(m):
        counts = np.bincount(classes[inside[i]], minlength=n_classes)
        majority[i] = counts.max() if counts.size else 0
        scored[i] = counts.sum()
    return majority, scored


def _summary(majority: np.ndarray, scored: np.ndarray, pure_threshold: float) -> dict[str, Any]:
    has = scored > 0
    purity = majority[has] / scored[has]
    return {
        "n_masks": int(len(scored)),
        "n_masks_scored": int(has.sum()),
        "n_masks_without_labels": int((~has).sum()),
        "area_weighted_purity": float(majority[has].sum() / scored[has].sum()) if has.any() else None,
        "mean_purity": float(purity.mean()) if has.any() else None,
        "median_purity": float(np.median(purity)) if has.any() else None,
        "share_pure": float(np.mean(purity >= pure_threshold)) if has.any() else None,
    }


def diagnose(
    masks_path: Path, views_path: Path, gt_path: Path, config: MaskDiagnosticsConfig
) -> dict[str, Any]:
    """Computes the diagnostics report (see the module docstring).

    Raises:
        InputError: the three files do not fit together (image size, view count, point count).
    """
    labels = read_h5(gt_path, "ingest_gt", names=["labels"])[0]["labels"].astype(np.int64)
    per_mask: list[tuple[int, int, int, int, float, int]] = []  # view, level, majority, scored, scale, area
    with MaskFile(masks_path) as masks, open_h5(views_path, "project") as views:
        if "index" not in views:
            raise InputError(f"{views_path}: dataset 'index' missing (expected the project stage's views.h5)")
        index = views["index"]
        if index.ndim != 3 or tuple(index.shape[1:]) != (masks.height, masks.width):
            raise InputError(
                f"{views_path}: index has shape {index.shape}, but {masks_path} has masks of "
                f"{masks.height}x{masks.width} (the renders must share the views' cameras and resolution)"
            )
        if index.shape[0] != masks.n_views:
            raise InputError(f"{views_path}: {index.shape[0]} views, but {masks_path} was made from {masks.n_views}")
        segmented = np.unique(masks.views).astype(np.int64)
        if config.max_views is not None and config.max_views < len(segmented):
            pick = np.unique(np.round(np.linspace(0, len(segmented) - 1, config.max_views)).astype(np.int64))
            segmented = segmented[pick]
        progress = Progress(len(segmented), "scored views")
        for done, view in enumerate(segmented, 1):
            visible = index[int(view)].astype(np.int64)
            if visible.max(initial=-1) >= len(labels):
                raise InputError(
                    f"{views_path}: view {view} shows point {visible.max()}, but {gt_path} labels only "
                    f"{len(labels)} points (views and gt from different scenes?)"
                )
            pixel_classes = np.where(visible >= 0, labels[np.maximum(visible, 0)], -1)
            dense, scales, levels = masks.view(int(view))
            majority, scored = mask_purities(dense, pixel_classes)
            areas = dense.sum(axis=(1, 2))
            for i in range(len(dense)):
                per_mask.append((int(view), int(levels[i]), int(majority[i]), int(scored[i]), float(scales[i]),
                                 int(areas[i])))  # fmt: skip
            progress.update(done)
        n_views = masks.n_views
        masker = masks.masker

    table = np.array(per_mask, dtype=np.float64).reshape(-1, 6)
    views_col, level_col = table[:, 0].astype(int), table[:, 1].astype(int)
    majority, scored = table[:, 2].astype(np.int64), table[:, 3].astype(np.int64)
    scales, areas = table[:, 4], table[:, 5].astype(np.int64)
    report: dict[str, Any] = {
        "masks": str(masks_path),
        "views": str(views_path),
        "gt": str(gt_path),
        "masker": masker,
        "n_views": int(n_views),
        "n_views_scored": int(len(segmented)),
        "pure_threshold": config.pure_threshold,
        "config": config_to_dict(config),
        "skipped_pixel_share": float(1.0 - scored.sum() / areas.sum()) if areas.sum() else None,
        "overall": _summary(majority, scored, config.pure_threshold),
        "per_level": {},
        "masks_per_view": {},
    }
    for level in sorted(set(level_col.tolist())):
        sel = level_col == level
        counts = np.array([np.sum(sel & (views_col == v)) for v in segmented])
        entry = _summary(majority[sel], scored[sel], config.pure_threshold)
        entry["masks_per_view"] = {"mean": float(counts.mean()), "min": int(counts.min()), "max": int(counts.max())}
        entry["median_area"] = float(np.median(areas[sel]))
        entry["median_scale"] = float(np.median(scales[sel]))
        report["per_level"][str(level)] = entry
    for v in segmented:
        sel = views_col == v
        report["masks_per_view"][str(int(v))] = {
            str(level): int(np.sum(sel & (level_col == level))) for level in sorted(set(level_col[sel].tolist()))
        }
    return report


def run(
    config: MaskDiagnosticsConfig,
    threads: int = 1,
    masks: Path | None = None,
    views: Path | None = None,
    gt: Path | None = None,
    report: Path | None = None,
) -> None:
    """Scores masks.h5 against ground truth through views.h5 and writes the JSON report."""
    start = time.perf_counter()
    result = diagnose(Path(masks), Path(views), Path(gt), config)
    with atomic_path(report) as tmp:
        tmp.write_text(json.dumps(result, indent=2, sort_keys=False) + "\n")
    for level, entry in result["per_level"].items():
        log.info(
            "level %s: %d masks (%.1f per view), area-weighted purity %s, share pure %s",
            level, entry["n_masks"], entry["masks_per_view"]["mean"], entry["area_weighted_purity"],
            entry["share_pure"],
        )  # fmt: skip
    log.info("wrote %s (%d views scored) in %.1f s", report, result["n_views_scored"], time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    """``python -m pointgs_stages.report.mask_diagnostics --masks M.h5 --views V.h5 --gt G.h5 --report R.json``."""
    return run_stage(
        "mask_diagnostics", run, MaskDiagnosticsConfig, inputs=["masks", "views", "gt"], outputs=["report"],
        argv=argv,
    )  # fmt: skip


if __name__ == "__main__":
    exit_process(main())

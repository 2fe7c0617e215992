"""The segment stage's ``run`` and ``main``: views to masks (SAM in process, graph masker over a worker pool),
masks.h5 and the contact sheet.
"""

from __future__ import annotations

import logging
import multiprocessing
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from pointgs_stages.cli import Progress, config_to_dict, run_stage
from pointgs_stages.io.h5 import write_h5
from pointgs_stages.segment.config import UNKNOWN_LEVEL, SegmentConfig
from pointgs_stages.segment.contact_sheet import write_contact_sheet
from pointgs_stages.segment.graph_masker import graph_view_masks
from pointgs_stages.segment.sam import MaskGenerator, make_sam_generator, sam_view_masks
from pointgs_stages.segment.views import (
    RenderInfo,
    _EncodedView,
    _encode,
    _read_view,
    read_render_info,
    selected_views,
)

log = logging.getLogger("pointgs.segment")


# Worker state of the multiprocessing pool (set once per worker by _init_worker).
_WORKER: dict[str, Any] = {}


def _init_worker(info: RenderInfo, config: SegmentConfig) -> None:
    _WORKER["info"] = info
    _WORKER["config"] = config


def _graph_worker(view: int) -> _EncodedView:
    info: RenderInfo = _WORKER["info"]
    start = time.perf_counter()
    rgb, depth, alpha = _read_view(info.path, view)
    masks = graph_view_masks(rgb, depth, alpha, info.K, info.world_to_camera[view], _WORKER["config"])
    return _encode(view, masks, time.perf_counter() - start)


def _warm_up_numba() -> None:
    """Compiles (or loads from the cache) every numba kernel once, before worker processes fork."""
    size = 16
    depth = np.full((size, size), 2.0, np.float32)
    depth[4:10, 4:10] = 1.0
    rgb = np.zeros((size, size, 3), np.uint8)
    rgb[:, : size // 2] = 200
    K = np.array([[20.0, 0, size / 2], [0, 20.0, size / 2], [0, 0, 1]])
    graph_view_masks(rgb, depth, np.ones_like(depth), K, np.eye(4), SegmentConfig(min_area_fraction=0.0))


def level_description(config: SegmentConfig) -> list[dict[str, Any]]:
    """The ``levels`` attribute of masks.h5: what each level value means for this masker."""
    if config.masker == "sam":
        return [{"level": UNKNOWN_LEVEL, "meaning": "SAM automatic mask, granularity unknown (use scale)"}]
    return [
        {"level": i, "felzenszwalb_k_at_256x256": k, "meaning": "graph partition, nested in coarser levels"}
        for i, k in enumerate(config.levels)
    ]


def run(
    config: SegmentConfig,
    threads: int = 1,
    renders: Path | None = None,
    masks: Path | None = None,
    contact_sheet: Path | None = None,
    generator: MaskGenerator | None = None,
) -> None:
    """Segments every render into multi-granularity masks with 3D scales (renders.h5 -> masks.h5 + PNG).

    Args:
        config: the stage config.
        threads: worker processes for the graph masker (views are independent).
        renders: renders.h5 of the render stage, or views.h5 of the project stage (projection-only ablation).
        masks: masks.h5 to write.
        contact_sheet: PNG to write (a few views with mask boundaries per level); None skips it.
        generator: SAM mask generator to use instead of building one from the config (tests inject stubs).
    """
    start = time.perf_counter()
    info = read_render_info(Path(renders))
    views = selected_views(info.n_views, config.max_views)
    log.info(
        "%s: %d views of %dx%d, segmenting %d with masker %s",
        renders, info.n_views, info.width, info.height, len(views), config.masker,
    )  # fmt: skip
    results: list[_EncodedView] = []
    progress = Progress(len(views), "segmented views")
    if config.masker == "sam":
        sam = generator if generator is not None else make_sam_generator(config)
        for done, view in enumerate(views, 1):
            t0 = time.perf_counter()
            rgb, depth, alpha = _read_view(info.path, int(view))
            vm = sam_view_masks(sam, rgb, depth, alpha, info.K, info.world_to_camera[view], config)
            results.append(_encode(int(view), vm, time.perf_counter() - t0))
            progress.update(done)
    else:
        _warm_up_numba()
        workers = max(1, min(int(threads), len(views)))
        if workers == 1:
            _init_worker(info, config)
            for done, view in enumerate(views, 1):
                results.append(_graph_worker(int(view)))
                progress.update(done)
        else:
            context = multiprocessing.get_context("fork" if sys.platform != "win32" else "spawn")
            with context.Pool(workers, initializer=_init_worker, initargs=(info, config)) as pool:
                for done, result in enumerate(pool.imap(_graph_worker, [int(v) for v in views]), 1):
                    results.append(result)
                    progress.update(done)

    n_levels = [UNKNOWN_LEVEL] if config.masker == "sam" else list(range(len(config.levels)))
    for result in results:
        counts = {lv: int(np.sum(result.levels == lv)) for lv in n_levels}
        log.info(
            "view %d: %d masks (per level %s), dropped without depth %d, %.3f s",
            result.view, len(result.runs), counts, result.dropped_no_depth, result.seconds,
        )  # fmt: skip

    all_runs = [r for result in results for r in result.runs]
    offsets = np.zeros(len(all_runs) + 1, np.int64)
    offsets[1:] = np.cumsum([len(r) for r in all_runs])
    runs = np.concatenate(all_runs).astype(np.int32) if all_runs else np.zeros(0, np.int32)
    view_of_mask = np.concatenate([np.full(len(r.runs), r.view, np.int32) for r in results] or [np.zeros(0, np.int32)])
    level = np.concatenate([r.levels for r in results]).astype(np.int16) if results else np.zeros(0, np.int16)
    area = np.concatenate([r.areas for r in results]).astype(np.int32) if results else np.zeros(0, np.int32)
    scale = np.concatenate([r.scales for r in results]).astype(np.float32) if results else np.zeros(0, np.float32)
    dropped = int(sum(r.dropped_no_depth for r in results))
    write_h5(
        masks,
        "segment",
        {"runs": runs, "offsets": offsets, "view": view_of_mask, "level": level, "area": area, "scale": scale},
        params=config_to_dict(config),
        attrs={
            "width": info.width,
            "height": info.height,
            "n_views": info.n_views,
            "segmented_views": [int(v) for v in views],
            "masker": config.masker,
            "source": str(renders),
            "dropped_no_depth": dropped,
            "levels": level_description(config),
        },
    )
    per_level = {lv: int(np.sum(level == lv)) for lv in n_levels}
    seconds = [r.seconds for r in results]
    log.info(
        "wrote %s: %d masks over %d views (per level %s), %d dropped without depth, %.3f s/view, %.1f s total",
        masks, len(all_runs), len(results), per_level, dropped, float(np.mean(seconds)) if seconds else 0.0,
        time.perf_counter() - start,
    )  # fmt: skip
    if contact_sheet is not None:
        write_contact_sheet(Path(contact_sheet), info.path, results, info, config)
        log.info("wrote contact sheet %s", contact_sheet)


def main(argv: list[str] | None = None) -> int:
    """``python -m pointgs_stages.segment --renders R.h5 --masks M.h5 --contact-sheet M.png --config JSON``."""
    return run_stage(
        "segment", run, SegmentConfig, inputs=["renders"], outputs=["masks", "contact_sheet"], argv=argv
    )

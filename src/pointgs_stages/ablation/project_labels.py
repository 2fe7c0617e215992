"""Projection-only ablation (paper Table 6, first row): segment the points without any 3D Gaussian Splatting.

``views.h5 (per part) + view_masks.h5 (per part, the segment stage run on views.h5) ──project_labels──►
point_labels.h5`` (stage ``transfer``, the transfer stage's layout, so group and evaluate run unchanged).

Each part's masks on its projected point images are lifted to the points through the visible-point index
(views.h5 ``index``): every pixel votes for the mask under it on behalf of the point it shows. The views' masks are
merged into 3D segments and each point takes its segment's majority vote with exactly the rule the ``vote`` stage
applies to Gaussians (:func:`pointgs_stages.ablation.vote.vote_labels`, points as the elements). Points seen in no view (or
left in a dissolved segment) take the label of their nearest labelled point of the same part. Segment ids become
scene-unique by offsetting each part's labels by the sum of ``max label + 1`` over the parts before it, as transfer
does.

CLI::

    python -m pointgs_stages.ablation.project_labels --points points.h5 --views p0/views.h5 --views p1/views.h5 \
        --masks p0/view_masks.h5 --masks p1/view_masks.h5 --point-labels projection_labels.h5 --config '{}'
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from pointgs_stages.cli import config_to_dict, exit_process, run_stage
from pointgs_stages.errors import InputError
from pointgs_stages.io import open_h5, read_h5, write_h5
from pointgs_stages.ablation.vote import VoteConfig, collect_votes, fill_nearest, point_contributions, views_with_masks, vote_labels

log = logging.getLogger("pointgs.project_labels")


def label_part(views: Path, masks: Path, xyz: np.ndarray, config: VoteConfig) -> tuple[np.ndarray, np.ndarray, dict]:
    """Labels one part's points from its projected views and their masks.

    Args:
        views: The part's views.h5.
        masks: The segment stage's masks of those views.
        xyz: All scene points (the index map refers to them). [N, 3].
        config: Voting thresholds.

    Returns:
        ``(point_index, labels, stats)``: the part's scene point indices [M], their labels ``0..n-1`` [M] int32,
        and the voting statistics.
    """
    from pointgs_stages.segment.masks_file import MaskFile

    with open_h5(views, "project") as f:
        point_index = f["point_index"][()].astype(np.int64)
        n_views, height, width = f["index"].shape
        if len(point_index) and (point_index.min() < 0 or point_index.max() >= len(xyz)):
            raise InputError(f"{views}: point_index refers to points outside 0..{len(xyz) - 1} of the scene")
        local_of = np.full(len(xyz), -1, np.int64)
        local_of[point_index] = np.arange(len(point_index))
        with MaskFile(masks) as mask_file:
            if (mask_file.n_views, mask_file.height, mask_file.width) != (n_views, height, width):
                raise InputError(
                    f"{masks}: {mask_file.n_views} views of {mask_file.width}x{mask_file.height}, "
                    f"{views} has {n_views} of {width}x{height}"
                )
            used = views_with_masks(mask_file)
            contributions = ((v, point_contributions(f["index"][v], local_of)) for v in used)
            votes, mask_view = collect_votes(mask_file, contributions, config, len(used))
    labels, stats = vote_labels(votes, mask_view, xyz[point_index].astype(np.float64), config)
    return point_index, labels, stats


def run(
    config: VoteConfig, threads: int, points: Path, views: list[Path], masks: list[Path], point_labels: Path
) -> None:
    """Labels every scene point by multi-view mask voting on the projected point images (no 3D-GS)."""
    start = time.perf_counter()
    if len(views) != len(masks):
        raise InputError(f"{len(views)} --views files but {len(masks)} --masks files (one each per part)")
    xyz = read_h5(points, "ingest", ["xyz"])[0]["xyz"].astype(np.float64)
    segments = np.full(len(xyz), -1, np.int64)
    offset, parts = 0, {}
    for view_path, mask_path in zip(views, masks):
        point_index, labels, stats = label_part(view_path, mask_path, xyz, config)
        if len(labels):
            segments[point_index] = labels + offset
            parts[str(view_path)] = {"offset": offset, "points": int(len(labels)), "segments": int(labels.max()) + 1,
                                     **stats}  # fmt: skip
            offset += int(labels.max()) + 1
        log.info("%s: %d points -> %d segments (%.1f %% seen in no view)", view_path, len(labels),
                 int(labels.max()) + 1 if len(labels) else 0, 100 * stats["unvoted"])  # fmt: skip
    outside = int(np.sum(segments < 0))
    if outside:
        # every point belongs to some part; only a partition that left points out gets here
        log.warning("%d points in no part's views: nearest labelled point's segment", outside)
    segments = fill_nearest(xyz, segments).astype(np.int32)
    n_segments = int(len(np.unique(segments)))
    write_h5(point_labels, "transfer", {"segments": segments}, params=config_to_dict(config),
             attrs={"n_segments": n_segments, "parts": parts, "method": "projection"})  # fmt: skip
    log.info("%d points -> %d segments in %.1f s", len(xyz), n_segments, time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    """``python -m pointgs_stages.ablation.project_labels --points P --views V... --masks M... --point-labels L``."""
    return run_stage(
        "vote", run, VoteConfig, inputs=["points", "views", "masks"], outputs=["point_labels"], argv=argv,
        multi=["views", "masks"],
    )  # fmt: skip


if __name__ == "__main__":
    exit_process(main())

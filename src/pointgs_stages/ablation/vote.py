"""Stage vote (ablation, paper Table 6): label Gaussians, or projected points, by direct multi-view mask voting.

The rows of the paper's ablation before "+ affinity features" do not learn features: every element takes the 3D
segment its 2D masks vote for. One merging function serves both element sources:

* Gaussians (``cluster.method: vote``): in each view a Gaussian's mask is the one that holds the largest share of its
  compositing weights ``w = alpha T`` (``splat.composite_weights``) over that view's pixels;
* points (the "projection only" row, :mod:`pointgs_stages.ablation.project_labels`): a point's mask is the one under the
  pixels where it is the visible point (views.h5 ``index``), each pixel weighing 1.

Per view, the masks of granularity ``level`` form a pixel partition (graph masker: the maximal masks among those of
level <= ``level``, i.e. a pixel takes the largest mask containing it; SAM masks, level -1: a pixel takes the
smallest mask containing it). An element votes in a view when the weight of its dominant mask there is at least
``min_view_weight``.

Merging rule (bidirectional overlap, as in SAM3D / Gaussian Grouping's cross-view association, but order-free):
masks m (view a) and n (view b != a) are the same 3D segment when they share at least ``min_overlap`` elements and
the shared elements are at least ``overlap_threshold`` of m's elements *that view b sees* and at least that share of
n's elements that view a sees. Counting only the elements the other view sees keeps occlusion and the image border
from vetoing a merge. Segments are the connected components of the merge graph (union-find). Each element's label is
the segment its masks vote for most (weights summed over views); segments with fewer than ``min_segment_size``
elements are dissolved, and every element without a label takes the label of its nearest labelled element (so every
Gaussian gets a label >= 0, as the cluster stage's contract asks). Labels are renumbered 0..n-1 by decreasing size.

``gaussians.ply + renders.h5 + masks.h5 ──vote──► gaussian_labels.h5`` (stage ``cluster``, the cluster stage's
layout: ``xyz`` = every PLY mean in PLY order, ``labels`` [G] int32 >= 0).

CLI::

    python -m pointgs_stages.ablation.vote --gaussians p0/gaussians.ply --renders p0/renders.h5 --masks p0/masks.h5 \
        --labels p0/gaussian_labels.h5 --config '{"level": 3}'
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Literal

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from pointgs_stages.bounds import bounded, check_bounds
from pointgs_stages.cli import Progress, config_to_dict, exit_process, run_stage
from pointgs_stages.errors import InputError
from pointgs_stages.io import read_gaussians_ply, write_h5
from pointgs_stages.io.renders import cameras_of_renders

log = logging.getLogger("pointgs.vote")

@dataclass
class VoteConfig:
    """Parameters of direct mask voting (config section ``vote``; used by ``cluster.method: vote`` and by the
    projection-only ablation path).

    Attributes:
        level: Mask granularity level whose per-view partition votes (graph masker: 0 = finest; a pixel takes the
            largest mask of level <= ``level``). SAM masks (level -1) are used whatever the value.
        overlap_threshold: Two masks of different views merge when their shared elements are at least this share
            of each mask's elements seen by the other view (bidirectional overlap ratio).
        min_overlap: ... and when they share at least this many elements.
        min_view_weight: An element votes in a view when its dominant mask holds at least this much of its
            compositing weight there (in pixel units; a projected point weighs 1 per pixel where it is visible).
            Dense Gaussians share each pixel's unit weight, so most hold well under one pixel per view: on the
            tiny dataset 0.5 / 0.05 / 0.01 left 85 / 39 / 14 % of the Gaussians without any vote.
        min_segment_size: Segments with fewer elements are dissolved; their elements take their nearest labelled
            neighbour's label.
        backend: Rasterizer backend for the Gaussians' compositing weights (``auto``, ``cpu``, ``reference``,
            ``gsplat``).
        min_weight: Compositing weights below this are ignored (1/255, as 3D-GS).
    """

    level: int = bounded(3, minimum=0)
    overlap_threshold: float = bounded(0.5, exclusive_minimum=0, maximum=1)
    min_overlap: int = bounded(5, minimum=1)
    min_view_weight: float = bounded(0.05, minimum=0)
    min_segment_size: int = bounded(10, minimum=1)
    backend: Literal["auto", "cpu", "reference", "gsplat"] = "auto"  # splat.BACKENDS
    min_weight: float = bounded(1.0 / 255.0, minimum=0)

    def __post_init__(self) -> None:
        check_bounds(self, "vote")


# ----------------------------------------------------------------------------------------------------------------
# Per view: pixel partition, element -> dominant mask
# ----------------------------------------------------------------------------------------------------------------


def pixel_partition(masks: np.ndarray, levels: np.ndarray, level: int) -> np.ndarray:
    """One view's pixel partition at a granularity level.

    Args:
        masks: The view's masks. [m, H, W] bool.
        levels: Their levels (0 = finest; -1 = unknown, SAM). [m].
        level: The granularity level.

    Returns:
        Per pixel (row-major) the index of its mask in ``masks``, -1 where no selected mask covers it. [H*W] int32.
    """
    levels = np.asarray(levels)
    flat = masks.reshape(len(masks), -1)
    out = np.full(flat.shape[1], -1, np.int32)
    if len(masks) == 0:
        return out
    areas = flat.sum(1)
    sam = levels < 0
    graph = np.flatnonzero(~sam & (levels <= level))
    # Painted in order, later masks win: graph masks smallest first (a pixel ends in the largest, i.e. the level's
    # maximal mask); then SAM masks largest first (a pixel ends in the smallest SAM mask holding it).
    order = list(graph[np.argsort(areas[graph], kind="stable")])
    unknown = np.flatnonzero(sam)
    order += list(unknown[np.argsort(-areas[unknown], kind="stable")])
    for i in order:
        out[flat[i]] = i
    return out


def dominant_masks(
    element: np.ndarray, pixel: np.ndarray, weight: np.ndarray, pixel_mask: np.ndarray, min_view_weight: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each element's dominant mask in one view: the mask holding the largest sum of its weights.

    Args:
        element: Element id of each (element, pixel) contribution. [E] int.
        pixel: Pixel (row * W + col) of each contribution. [E] int.
        weight: Weight of each contribution (compositing weight, or 1 for a visible point). [E].
        pixel_mask: The view's pixel partition (:func:`pixel_partition`). [H*W] int.
        min_view_weight: Elements whose dominant mask holds less weight do not vote in this view.

    Returns:
        ``(elements, masks, weights)``: each voting element once, its dominant mask (index into the view's masks)
        and the weight the mask holds. [k] each.
    """
    mask = pixel_mask[np.asarray(pixel, np.int64)]
    inside = mask >= 0
    element = np.asarray(element, np.int64)[inside]
    mask = mask[inside].astype(np.int64)
    weight = np.asarray(weight, np.float64)[inside]
    if len(element) == 0:
        empty = np.zeros(0, np.int64)
        return empty, empty.copy(), np.zeros(0)
    stride = int(mask.max()) + 1
    keys, inverse = np.unique(element * stride + mask, return_inverse=True)
    sums = np.bincount(inverse.ravel(), weights=weight)
    pair_element, pair_mask = keys // stride, keys % stride
    # best mask per element: sort by element, then by descending weight (ties: the lower mask index)
    order = np.lexsort((pair_mask, -sums, pair_element))
    first = order[np.r_[True, pair_element[order][1:] != pair_element[order][:-1]]]
    keep = sums[first] >= min_view_weight
    first = first[keep]
    return pair_element[first], pair_mask[first], sums[first]


# ----------------------------------------------------------------------------------------------------------------
# Across views: merge masks into 3D segments
# ----------------------------------------------------------------------------------------------------------------


@dataclass
class ViewVotes:
    """One view's votes: each voting element, the global id of its dominant mask, and the weight."""

    elements: np.ndarray
    masks: np.ndarray
    weights: np.ndarray


def merge_masks(votes: list[ViewVotes], mask_view: np.ndarray, n_elements: int, config: VoteConfig) -> np.ndarray:
    """Connected components of the bidirectional-overlap merge graph of all views' masks.

    Args:
        votes: Per view, its votes (mask ids global, i.e. indices into ``mask_view``).
        mask_view: The view of each mask. [M] int.
        n_elements: Number of elements (Gaussians or points).
        config: Thresholds.

    Returns:
        The segment (component) of every mask. [M] int64.
    """
    n_masks = len(mask_view)
    n_views = len(votes)
    if n_masks == 0:
        return np.zeros(0, np.int64)
    rows = np.concatenate([v.masks for v in votes]) if votes else np.zeros(0, np.int64)
    cols = np.concatenate([v.elements for v in votes]) if votes else np.zeros(0, np.int64)
    view_rows = np.concatenate([np.full(len(v.elements), i) for i, v in enumerate(votes)]) if votes else rows
    ones = np.ones(len(rows), np.float64)
    member = sp.csr_matrix((ones, (rows, cols)), shape=(n_masks, n_elements))
    seen = sp.csr_matrix((ones, (view_rows, cols)), shape=(n_views, n_elements))
    seen.data[:] = 1.0  # an element votes once per view; be safe against duplicates
    shared = sp.triu(member @ member.T, k=1).tocoo()
    # elements of each mask that each view sees: [M, V]
    seen_by = (member @ seen.T).tocsr()
    a, b, overlap = shared.row, shared.col, shared.data
    other_view = mask_view[a] != mask_view[b]
    a, b, overlap = a[other_view], b[other_view], overlap[other_view]
    base_a = np.asarray(seen_by[a, mask_view[b]]).ravel()
    base_b = np.asarray(seen_by[b, mask_view[a]]).ravel()
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.minimum(overlap / np.maximum(base_a, 1), overlap / np.maximum(base_b, 1))
    merge = (overlap >= config.min_overlap) & (ratio >= config.overlap_threshold)
    graph = sp.coo_matrix((np.ones(int(merge.sum())), (a[merge], b[merge])), shape=(n_masks, n_masks))
    _, component = connected_components(graph, directed=False)
    log.info("%d masks, %d overlapping pairs across views, %d merges -> %d segments",
             n_masks, len(overlap), int(merge.sum()), int(component.max()) + 1)  # fmt: skip
    return component.astype(np.int64)


def fill_nearest(xyz: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Gives every element with label -1 the label of its nearest labelled element.

    Args:
        xyz: Element positions. [N, 3].
        labels: Labels, -1 = none. [N].

    Returns:
        Labels with no -1 left (all 0 when no element has a label). [N] int64.
    """
    labels = np.asarray(labels, np.int64).copy()
    known = labels >= 0
    if not known.any():
        return np.zeros(len(labels), np.int64)
    if known.all():
        return labels
    _, nearest = cKDTree(xyz[known]).query(xyz[~known], k=1)
    labels[~known] = labels[known][nearest]
    return labels


def vote_labels(
    votes: list[ViewVotes], mask_view: np.ndarray, xyz: np.ndarray, config: VoteConfig
) -> tuple[np.ndarray, dict[str, float]]:
    """Labels elements by merged multi-view mask votes (the module docstring's rule); one function for both sources.

    Args:
        votes: Per view, each voting element's dominant mask (global mask ids) and weight.
        mask_view: The view of each mask. [M].
        xyz: Element positions, for the nearest-neighbour fill. [N, 3].
        config: Thresholds.

    Returns:
        ``(labels, stats)``: labels [N] int32, ``0..n-1`` by decreasing size; ``stats`` with ``unvoted`` (share of
        elements without any vote), ``filled`` (share labelled by the nearest-neighbour fill) and ``merged_segments``.
    """
    n = len(xyz)
    component = merge_masks(votes, np.asarray(mask_view, np.int64), n, config)
    labels = np.full(n, -1, np.int64)
    voted = np.zeros(n, bool)
    if votes and len(component):
        elements = np.concatenate([v.elements for v in votes])
        segments = component[np.concatenate([v.masks for v in votes])]
        weights = np.concatenate([v.weights for v in votes])
        voted[elements] = True
        if len(elements):
            stride = int(segments.max()) + 1
            keys, inverse = np.unique(elements * stride + segments, return_inverse=True)
            sums = np.bincount(inverse.ravel(), weights=weights)
            pair_element, pair_segment = keys // stride, keys % stride
            order = np.lexsort((pair_segment, -sums, pair_element))
            first = order[np.r_[True, pair_element[order][1:] != pair_element[order][:-1]]]
            labels[pair_element[first]] = pair_segment[first]
    ids, counts = np.unique(labels[labels >= 0], return_counts=True)
    small = ids[counts < config.min_segment_size]
    labels[np.isin(labels, small)] = -1
    filled = float(np.mean(labels < 0)) if n else 0.0
    labels = fill_nearest(xyz, labels)
    stats = {"unvoted": float(np.mean(~voted)) if n else 0.0, "filled": filled,
             "merged_segments": int(component.max()) + 1 if len(component) else 0}  # fmt: skip
    return relabel_by_size(labels), stats


def relabel_by_size(labels: np.ndarray) -> np.ndarray:
    """Renumbers labels 0..n-1 by decreasing size (ties by first occurrence). [N] int32."""
    if len(labels) == 0:
        return np.zeros(0, np.int32)
    ids, first, counts = np.unique(labels, return_index=True, return_counts=True)
    order = np.lexsort((first, -counts))
    mapping = np.zeros(int(ids.max()) + 1, np.int64)
    mapping[ids[order]] = np.arange(len(ids))
    return mapping[labels].astype(np.int32)


# ----------------------------------------------------------------------------------------------------------------
# Element sources
# ----------------------------------------------------------------------------------------------------------------


def point_contributions(index: np.ndarray, local_of: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points as elements: one contribution of weight 1 per pixel where a point is the visible one.

    Args:
        index: views.h5 ``index`` of one view: the visible point (scene index) per pixel, -1 none. [H, W].
        local_of: Scene point index -> element id (-1: not an element, e.g. another part's point). [N_scene].

    Returns:
        ``(element, pixel, weight)``. [E] each.
    """
    flat = np.asarray(index).reshape(-1).astype(np.int64)
    pixel = np.flatnonzero(flat >= 0)
    element = local_of[flat[pixel]]
    keep = element >= 0
    return element[keep], pixel[keep], np.ones(int(keep.sum()))


def gaussian_contributions(cloud_tensors: dict, camera, backend: str, min_weight: float):
    """Gaussians as elements: every compositing weight ``alpha_i T_i >= min_weight`` of one view.

    Returns:
        ``(element, pixel, weight)`` numpy arrays. [E] each.
    """
    from pointgs_stages import splat

    projected = splat.project_gaussians(
        cloud_tensors["means"], cloud_tensors["quats"], cloud_tensors["log_scales"], camera, backend=backend
    )
    pixel, gauss, weight = splat.composite_weights(
        projected, cloud_tensors["opacities"], camera, backend=backend, min_weight=min_weight
    )
    return gauss.cpu().numpy(), pixel.cpu().numpy(), weight.cpu().numpy()


def collect_votes(
    mask_file, contributions: Iterable[tuple[int, tuple[np.ndarray, np.ndarray, np.ndarray]]], config: VoteConfig,
    n_views: int,
) -> tuple[list[ViewVotes], np.ndarray]:
    """Votes of every view from its masks and its element contributions.

    Args:
        mask_file: An open :class:`pointgs_stages.segment.masks_file.MaskFile`.
        contributions: ``(view, (element, pixel, weight))`` for each view that has masks.
        config: Thresholds and level.
        n_views: Number of views (for progress).

    Returns:
        ``(votes, mask_view)``: per view its votes with global mask ids, and the view of each global mask.
    """
    votes, mask_view, next_id = [], [], 0
    progress = Progress(n_views, "voting views")
    for done, (view, (element, pixel, weight)) in enumerate(contributions, 1):
        masks, _, levels = mask_file.view(view)
        partition = pixel_partition(masks, levels, config.level)
        elements, local, weights = dominant_masks(element, pixel, weight, partition, config.min_view_weight)
        used, compact = np.unique(local, return_inverse=True)
        votes.append(ViewVotes(elements, next_id + compact.ravel().astype(np.int64), weights))
        mask_view.append(np.full(len(used), len(votes) - 1, np.int64))
        next_id += len(used)
        progress.update(done)
    return votes, (np.concatenate(mask_view) if mask_view else np.zeros(0, np.int64))


def views_with_masks(mask_file) -> list[int]:
    """The views of a masks.h5 that hold at least one mask."""
    return [v for v in range(mask_file.n_views) if np.diff(mask_file.view_range(v))[0] > 0]


# ----------------------------------------------------------------------------------------------------------------
# Stage
# ----------------------------------------------------------------------------------------------------------------


def run(config: VoteConfig, threads: int, gaussians: Path, renders: Path, masks: Path, labels: Path) -> None:
    """Labels every Gaussian by merged multi-view mask votes; writes gaussian_labels.h5 (the cluster layout)."""
    import torch

    from pointgs_stages import splat
    from pointgs_stages.segment.masks_file import MaskFile

    start = time.perf_counter()
    torch.set_num_threads(max(1, int(threads)))
    cloud = read_gaussians_ply(gaussians)
    K, world_to_camera, width, height = cameras_of_renders(renders, gaussians, len(cloud))
    tensors = {
        "means": torch.from_numpy(cloud.means.astype(np.float32)),
        "quats": torch.from_numpy(cloud.quats.astype(np.float32)),
        "log_scales": torch.from_numpy(cloud.log_scales.astype(np.float32)),
        "opacities": torch.sigmoid(torch.from_numpy(cloud.opacity_logits.astype(np.float32))),
    }
    with MaskFile(masks) as mask_file:
        if (mask_file.width, mask_file.height) != (width, height) or mask_file.n_views != len(world_to_camera):
            raise InputError(
                f"{masks}: {mask_file.n_views} views of {mask_file.width}x{mask_file.height}, "
                f"{renders} has {len(world_to_camera)} of {width}x{height}"
            )
        views = views_with_masks(mask_file)
        if not views:
            raise InputError(f"{masks}: holds no masks at all; nothing to vote with")
        log.info("%d Gaussians, %d views with masks of %dx%d, level %d",
                 len(cloud), len(views), width, height, config.level)  # fmt: skip

        def contributions():
            with torch.no_grad():
                for v in views:
                    camera = splat.Camera(torch.from_numpy(world_to_camera[v]), torch.from_numpy(K), width, height)
                    yield v, gaussian_contributions(tensors, camera, config.backend, config.min_weight)

        votes, mask_view = collect_votes(mask_file, contributions(), config, len(views))
    result, stats = vote_labels(votes, mask_view, cloud.means.astype(np.float64), config)
    n_clusters = int(result.max()) + 1 if len(result) else 0
    write_h5(
        labels,
        "cluster",
        {"xyz": cloud.means.astype(np.float32), "labels": result},
        params=config_to_dict(config),
        attrs={"n_clusters": n_clusters, "noise": stats["filled"], "fallback": False, "method": "vote",
               "unvoted": stats["unvoted"], "merged_segments": stats["merged_segments"], "n_masks": len(mask_view)},
    )  # fmt: skip
    log.info(
        "%d Gaussians -> %d segments (%.1f %% without a vote, %.1f %% filled by nearest) in %.1f s",
        len(cloud), n_clusters, 100 * stats["unvoted"], 100 * stats["filled"], time.perf_counter() - start,
    )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """``python -m pointgs_stages.ablation.vote --gaussians G --renders R --masks M --labels L --config JSON``."""
    return run_stage(
        "vote", run, VoteConfig, inputs=["gaussians", "renders", "masks"], outputs=["labels"], argv=argv
    )


if __name__ == "__main__":
    exit_process(main())

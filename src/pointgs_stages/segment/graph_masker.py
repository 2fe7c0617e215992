"""The graph masker: edge weights on colour and rendered geometry, nested partitions, the masks of one view.

Edges join 8-neighbour surface pixels; their weight combines the CIE Lab difference, a depth-discontinuity term and
a normal-change term (:func:`graph_edges`; numba kernel beside :func:`edge_weights_reference`). Level 0 is the
Felzenszwalb segmentation of the pixel graph (:mod:`pointgs_stages.geometry.felzenszwalb`), each coarser level a
region merge of the previous one (:mod:`pointgs_stages.segment.felzenszwalb`); :func:`graph_view_masks` turns the
levels into masks with 3D scales.
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit

from pointgs_stages.geometry.cameras import backproject, camera_to_world
from pointgs_stages.segment.config import (
    REFERENCE_PIXELS,
    SegmentConfig,
    ViewMasks,
    min_area_pixels,
    valid_pixels,
)
from pointgs_stages.segment.depth_geometry import depth_normals, depth_normals_fast
from pointgs_stages.geometry.felzenszwalb import felzenszwalb_levels
from pointgs_stages.segment.felzenszwalb import _compact_labels, merge_regions
from pointgs_stages.segment.mask_scales import partition_scales_fast


#: 8-neighbourhood as (row offset, column offset) of the second pixel; each undirected edge once.
_NEIGHBOUR_OFFSETS = ((0, 1), (1, 0), (1, 1), (1, -1))

#: Edge weights are bucket-sorted on this grid (weight * 8192 -> uint16 key): the merge criterion uses the exact
#: float weights, only the visiting order within one 1.2e-4 bucket follows the pixel order.
_SORT_RESOLUTION = 8192.0


def edge_features(
    rgb: np.ndarray, depth: np.ndarray, valid: np.ndarray, K: np.ndarray, config: SegmentConfig, fast: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pixel inputs of the edge weights.

    Args:
        rgb: render. [H, W, 3] uint8.
        depth: camera z. [H, W].
        valid: pixels with a surface. [H, W] bool.
        K: intrinsics. [3, 3].
        config: the stage config (sigma, normal_sigma).
        fast: use the numba normals (False: the numpy reference).

    Returns:
        ``(lab, points, normals)``: Lab / 100 of the pre-blurred render [H, W, 3] f32, camera-frame points
        [H, W, 3] f64, unit normals from the smoothed points [H, W, 3] f64 (0 where undefined).
    """
    height, width = depth.shape
    res = np.sqrt(height * width / REFERENCE_PIXELS)
    image = rgb.astype(np.float32) / 255.0
    if config.sigma > 0:
        image = cv2.GaussianBlur(image, (0, 0), config.sigma * res)
    lab = cv2.cvtColor(image, cv2.COLOR_RGB2Lab) / 100.0
    points = backproject(depth, K)
    smooth_points = points
    if config.normal_sigma > 0:
        # Bilateral smoothing of log depth: noise is averaged within a surface, but neighbours across an occlusion
        # (relative depth gap >> normal_depth_tolerance) or the background do not mix in, so pixels next to a
        # depth edge keep their own surface's normal and the point-to-plane term still sees the edge.
        background = np.float32(50.0)
        log_depth = np.where(valid, np.log(np.where(valid, depth, 1.0)), background).astype(np.float32)
        smooth_log = cv2.bilateralFilter(log_depth, -1, config.normal_depth_tolerance, config.normal_sigma * res)
        smooth_points = backproject(np.where(valid, np.exp(smooth_log.astype(np.float64)), 0.0), K)
    normals = depth_normals_fast(smooth_points, valid) if fast else depth_normals(smooth_points, valid)
    return np.ascontiguousarray(lab), points, normals


def edge_weights_reference(
    lab: np.ndarray, points: np.ndarray, normals: np.ndarray, valid: np.ndarray, config: SegmentConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Numpy reference of the edge weights (unsorted; see :func:`graph_edges` for the formula).

    Returns:
        ``(edge_a, edge_b, edge_w, barrier)``: flat pixel indices [E] int64, weights [E] float64 and whether the
        edge crosses a depth break [E] bool.
    """
    height, width = valid.shape
    flat_index = np.arange(height * width, dtype=np.int64).reshape(height, width)
    d = points[..., 2]
    edges_a, edges_b, edges_w, edges_barrier = [], [], [], []
    for dv, du in _NEIGHBOUR_OFFSETS:
        rows_a, rows_b = slice(0, height - dv), slice(dv, height)
        cols_a, cols_b = slice(max(0, -du), width - max(0, du)), slice(max(0, du), width + min(0, du))
        both = valid[rows_a, cols_a] & valid[rows_b, cols_b]
        colour = np.linalg.norm(lab[rows_a, cols_a].astype(np.float64) - lab[rows_b, cols_b], axis=-1)
        da, db = d[rows_a, cols_a], d[rows_b, cols_b]
        near = np.maximum(np.minimum(da, db), 1e-12)
        relative = np.abs(da - db) / near
        na, nb = normals[rows_a, cols_a], normals[rows_b, cols_b]
        delta = points[rows_b, cols_b] - points[rows_a, cols_a]
        plane = 0.5 * (np.abs(np.sum(na * delta, axis=-1)) + np.abs(np.sum(nb * delta, axis=-1))) / near
        has_normals = (np.sum(na * na, axis=-1) > 0) & (np.sum(nb * nb, axis=-1) > 0)
        geometry = np.where(has_normals, np.minimum(relative, plane), relative)
        normal_change = np.where(has_normals, 1.0 - np.sum(na * nb, axis=-1), 0.0)
        weight = (
            config.colour_weight * colour
            + config.depth_weight * np.minimum(geometry, 1.0)
            + config.normal_weight * np.clip(normal_change, 0.0, 2.0)
        )
        barrier = geometry > (np.inf if config.depth_break is None else config.depth_break)
        edges_a.append(flat_index[rows_a, cols_a][both])
        edges_b.append(flat_index[rows_b, cols_b][both])
        edges_w.append(weight[both])
        edges_barrier.append(barrier[both])
    return np.concatenate(edges_a), np.concatenate(edges_b), np.concatenate(edges_w), np.concatenate(edges_barrier)


@njit(cache=True)
def _edge_kernel(
    lab, points, normals, valid, colour_weight, depth_weight, normal_weight, depth_break,
    out_a, out_b, out_w, out_barrier,
):
    """Fast path of :func:`edge_weights_reference` (same formula, edges in pixel order); returns the edge count."""
    height, width = valid.shape
    n = 0
    for r in range(height):
        for c in range(width):
            if not valid[r, c]:
                continue
            na0, na1, na2 = normals[r, c, 0], normals[r, c, 1], normals[r, c, 2]
            for o in range(4):
                if o == 0:
                    r2, c2 = r, c + 1
                elif o == 1:
                    r2, c2 = r + 1, c
                elif o == 2:
                    r2, c2 = r + 1, c + 1
                else:
                    r2, c2 = r + 1, c - 1
                if r2 >= height or c2 < 0 or c2 >= width or not valid[r2, c2]:
                    continue
                l0 = np.float64(lab[r, c, 0]) - lab[r2, c2, 0]
                l1 = np.float64(lab[r, c, 1]) - lab[r2, c2, 1]
                l2 = np.float64(lab[r, c, 2]) - lab[r2, c2, 2]
                colour = np.sqrt(l0 * l0 + l1 * l1 + l2 * l2)
                da = points[r, c, 2]
                db = points[r2, c2, 2]
                near = max(min(da, db), 1e-12)
                relative = abs(da - db) / near
                nb0, nb1, nb2 = normals[r2, c2, 0], normals[r2, c2, 1], normals[r2, c2, 2]
                has_normals = (na0 * na0 + na1 * na1 + na2 * na2 > 0) and (nb0 * nb0 + nb1 * nb1 + nb2 * nb2 > 0)
                if has_normals:
                    e0 = points[r2, c2, 0] - points[r, c, 0]
                    e1 = points[r2, c2, 1] - points[r, c, 1]
                    e2 = db - da
                    plane = 0.5 * (abs(na0 * e0 + na1 * e1 + na2 * e2) + abs(nb0 * e0 + nb1 * e1 + nb2 * e2)) / near
                    geometry = min(relative, plane)
                    normal_change = min(max(1.0 - (na0 * nb0 + na1 * nb1 + na2 * nb2), 0.0), 2.0)
                else:
                    geometry = relative
                    normal_change = 0.0
                out_barrier[n] = geometry > depth_break
                out_a[n] = r * width + c
                out_b[n] = r2 * width + c2
                out_w[n] = colour_weight * colour + depth_weight * min(geometry, 1.0) + normal_weight * normal_change
                n += 1
    return n


@njit(cache=True)
def _bucket_order(weights, resolution):
    """Stable counting sort of weights quantised to uint16 buckets; returns the visiting order. [E] int64."""
    n_buckets = 65536
    keys = np.empty(weights.shape[0], np.int64)
    counts = np.zeros(n_buckets + 1, np.int64)
    for e in range(weights.shape[0]):
        key = int(weights[e] * resolution)
        key = min(max(key, 0), n_buckets - 1)
        keys[e] = key
        counts[key + 1] += 1
    for b in range(n_buckets):
        counts[b + 1] += counts[b]
    order = np.empty(weights.shape[0], np.int64)
    for e in range(weights.shape[0]):
        order[counts[keys[e]]] = e
        counts[keys[e]] += 1
    return order


def graph_edges(
    rgb: np.ndarray, depth: np.ndarray, valid: np.ndarray, K: np.ndarray, config: SegmentConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Weighted 8-neighbour edges between surface pixels, sorted by weight.

    weight = colour_weight * |Lab_i - Lab_j| / 100 + depth_weight * min(geometry, 1) + normal_weight * (1 - n_i.n_j)
    where geometry = min(relative depth difference, mean point-to-plane distance / depth). Edges with geometry >
    depth_break are flagged as barriers: pixels never merge across them, and region boundaries made mostly of
    them never merge either.

    Args:
        rgb: render. [H, W, 3] uint8.
        depth: camera z. [H, W].
        valid: pixels with a surface. [H, W] bool.
        K: intrinsics. [3, 3].
        config: the stage config.

    Returns:
        ``(edge_a, edge_b, edge_w, barrier)``: flat pixel indices [E] int64, weights [E] float32 ascending up to
        the bucket resolution (1/8192), barrier flags [E] bool.
    """
    lab, points, normals = edge_features(rgb, depth, valid, K, config)
    capacity = 4 * valid.size
    out_a = np.empty(capacity, np.int64)
    out_b = np.empty(capacity, np.int64)
    out_w = np.empty(capacity, np.float32)
    out_barrier = np.empty(capacity, np.bool_)
    depth_break = np.inf if config.depth_break is None else float(config.depth_break)
    n = _edge_kernel(
        lab, points, normals, np.ascontiguousarray(valid), float(config.colour_weight), float(config.depth_weight),
        float(config.normal_weight), depth_break, out_a, out_b, out_w, out_barrier,
    )  # fmt: skip
    order = _bucket_order(out_w[:n], _SORT_RESOLUTION)
    return out_a[:n][order], out_b[:n][order], out_w[:n][order], out_barrier[:n][order]


def graph_partitions(
    rgb: np.ndarray, depth: np.ndarray, alpha: np.ndarray, K: np.ndarray, config: SegmentConfig
) -> list[np.ndarray]:
    """Nested partitions of one render, finest first (region ids compact per level, -1 = no surface).

    Level 0 is Felzenszwalb's pixel graph segmentation with ``levels[0]`` (no merging across depth breaks,
    regions under the minimum area merged into a neighbour); each further level merges the previous level's
    regions with :func:`~pointgs_stages.segment.felzenszwalb.merge_regions` and ``levels[i]``.

    Args:
        rgb: render. [H, W, 3] uint8.
        depth: camera z (0 = none). [H, W].
        alpha: accumulated opacity. [H, W].
        K: intrinsics. [3, 3].
        config: the stage config.

    Returns:
        One label image per level. list of [H, W] int32.
    """
    height, width = depth.shape
    valid = valid_pixels(depth, alpha)
    edge_a, edge_b, edge_w, barrier = graph_edges(rgb, depth, valid, K, config)
    ks = [k * height * width / REFERENCE_PIXELS for k in config.levels]
    open_edges = ~barrier
    roots = felzenszwalb_levels(
        height * width, edge_a[open_edges], edge_b[open_edges], edge_w[open_edges], ks[:1],
        min_area_pixels(config, height, width),
    )[0]  # fmt: skip
    labels = _compact_labels(roots, valid.ravel())
    partitions = [labels]
    # Only edges between two regions matter for coarser levels.
    crossing = labels[edge_a] != labels[edge_b]
    edge_a, edge_b, edge_w, barrier = edge_a[crossing], edge_b[crossing], edge_w[crossing], barrier[crossing]
    for k in ks[1:]:
        labels = merge_regions(labels, edge_a, edge_b, edge_w, barrier, k)
        partitions.append(labels)
    return [p.reshape(height, width) for p in partitions]


def graph_view_masks(
    rgb: np.ndarray,
    depth: np.ndarray,
    alpha: np.ndarray,
    K: np.ndarray,
    world_to_camera: np.ndarray,
    config: SegmentConfig,
) -> ViewMasks:
    """Multi-granularity masks of one render with the graph masker.

    Args:
        rgb: render. [H, W, 3] uint8.
        depth: camera z (0 = none). [H, W].
        alpha: accumulated opacity. [H, W].
        K: intrinsics. [3, 3].
        world_to_camera: camera pose. [4, 4].
        config: the stage config.

    Returns:
        The view's masks (laminar across levels), their levels and 3D scales.
    """
    height, width = depth.shape
    partitions = graph_partitions(rgb, depth, alpha, K, config)
    world = camera_to_world(backproject(depth, K), world_to_camera)
    min_area = min_area_pixels(config, height, width)
    masks, levels, scales = [], [], []
    dropped = 0
    previous_area_at_pixel = None
    for level, labels in enumerate(partitions):
        n_regions = int(labels.max()) + 1 if labels.size and labels.max() >= 0 else 0
        flat = labels.ravel()
        inside = flat >= 0
        areas = np.bincount(flat[inside], minlength=n_regions)
        region_scales = partition_scales_fast(labels, n_regions, depth, world)
        area_at_pixel = np.zeros(flat.size, np.int64)
        area_at_pixel[inside] = areas[flat[inside]]
        # A region whose area equals that of the finer region at one of its pixels is that region (nesting).
        representative = np.full(n_regions, -1, np.int64)
        representative[flat[inside]] = np.flatnonzero(inside)
        for region in range(n_regions):
            if areas[region] < min_area:
                continue
            if (
                previous_area_at_pixel is not None
                and not config.keep_duplicates
                and previous_area_at_pixel[representative[region]] == areas[region]
            ):
                continue
            if not np.isfinite(region_scales[region]):
                dropped += 1
                continue
            masks.append(labels == region)
            levels.append(level)
            scales.append(region_scales[region])
        previous_area_at_pixel = area_at_pixel
    return ViewMasks(
        masks=np.array(masks, bool).reshape(len(masks), height, width),
        levels=np.asarray(levels, np.int16),
        scales=np.asarray(scales, np.float32),
        dropped_no_depth=dropped,
    )

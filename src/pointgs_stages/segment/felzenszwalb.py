"""The segment stage's region-level merge: adjacent regions of a partition merged along their boundaries.

The pixel-level partition is Felzenszwalb-Huttenlocher's union-find over the pixel graph
(:func:`~pointgs_stages.geometry.felzenszwalb.felzenszwalb_levels`, which the superpoints use too);
:func:`merge_regions` (numba pass; :func:`merge_regions_reference`) merges adjacent regions of a partition along
their boundaries (:func:`region_boundaries`) into the next coarser level.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from pointgs_stages.geometry.felzenszwalb import all_roots, find


@njit(cache=True)
def _compact_labels(roots, valid):
    """Region ids 0..n-1 in order of first pixel, -1 for pixels without surface. [N] int32."""
    lookup = np.full(roots.shape[0], -1, np.int64)
    labels = np.full(roots.shape[0], -1, np.int32)
    n = 0
    for i in range(roots.shape[0]):
        if not valid[i]:
            continue
        root = roots[i]
        if lookup[root] < 0:
            lookup[root] = n
            n += 1
        labels[i] = lookup[root]
    return labels


def _find_reference(parent: list[int], x: int) -> int:
    while parent[x] != x:
        x = parent[x]
    return x


def region_boundaries(
    labels: np.ndarray,
    edge_a: np.ndarray,
    edge_b: np.ndarray,
    edge_w: np.ndarray,
    barrier: np.ndarray,
    max_barrier_share: float = 0.5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Region adjacency graph of a partition, weighted by the mean pixel-edge weight along each boundary.

    Args:
        labels: region id per pixel (-1 none). [N] int32, ids 0..n-1.
        edge_a: first pixel of each edge. [E] int64.
        edge_b: second pixel of each edge. [E] int64.
        edge_w: edge weights. [E] float.
        barrier: depth-break flags. [E] bool.
        max_barrier_share: boundaries with a larger share of depth-break edges are left out (never merged).

    Returns:
        ``(region_a, region_b, mean_weight)`` of the mergeable boundaries, ascending by weight. [B] each.
    """
    n_regions = int(labels.max()) + 1 if labels.size and labels.max() >= 0 else 0
    la, lb = labels[edge_a], labels[edge_b]
    crossing = la != lb
    lo = np.minimum(la[crossing], lb[crossing]).astype(np.int64)
    hi = np.maximum(la[crossing], lb[crossing]).astype(np.int64)
    pairs, pair_of_edge = np.unique(lo * max(n_regions, 1) + hi, return_inverse=True)
    counts = np.bincount(pair_of_edge, minlength=len(pairs)).astype(np.float64)
    means = np.bincount(pair_of_edge, weights=edge_w[crossing].astype(np.float64), minlength=len(pairs))
    means = means / np.maximum(counts, 1.0)
    barrier_share = np.bincount(pair_of_edge, weights=barrier[crossing], minlength=len(pairs))
    barrier_share = barrier_share / np.maximum(counts, 1.0)
    mergeable = barrier_share <= max_barrier_share
    order = np.flatnonzero(mergeable)[np.argsort(means[mergeable], kind="stable")]
    return pairs[order] // max(n_regions, 1), pairs[order] % max(n_regions, 1), means[order]


@njit(cache=True)
def _merge_regions_pass(parent, size, region_a, region_b, weight, k):
    """Region-level merge over boundaries sorted by mean weight: merge when w <= k / max(|A|, |B|)."""
    for e in range(weight.shape[0]):
        a = find(parent, region_a[e])
        b = find(parent, region_b[e])
        if a == b:
            continue
        if weight[e] * max(size[a], size[b]) <= k:
            if size[a] < size[b]:
                a, b = b, a
            parent[b] = a
            size[a] += size[b]


def merge_regions_reference(
    labels: np.ndarray, region_a: np.ndarray, region_b: np.ndarray, weight: np.ndarray, k: float
) -> np.ndarray:
    """Pure-Python reference of the region merge in :func:`merge_regions` (same order, same rule)."""
    n_regions = int(labels.max()) + 1 if labels.size and labels.max() >= 0 else 0
    parent = list(range(n_regions))
    size = np.bincount(labels[labels >= 0], minlength=n_regions).tolist()
    for a0, b0, w in zip(region_a.tolist(), region_b.tolist(), weight.tolist()):
        a, b = _find_reference(parent, a0), _find_reference(parent, b0)
        if a != b and w * max(size[a], size[b]) <= k:
            if size[a] < size[b]:
                a, b = b, a
            parent[b] = a
            size[a] += size[b]
    roots = np.array([_find_reference(parent, r) for r in range(n_regions)], np.int64)
    return np.where(labels >= 0, roots[np.maximum(labels, 0)], -1)


def merge_regions(
    labels: np.ndarray,
    edge_a: np.ndarray,
    edge_b: np.ndarray,
    edge_w: np.ndarray,
    barrier: np.ndarray,
    k: float,
    max_barrier_share: float = 0.5,
) -> np.ndarray:
    """One coarser level: merges adjacent regions of a partition whose boundary is weak for their size.

    Boundaries are weighted with the MEAN weight of the pixel edges along them (robust where a boundary has a few
    weak pixels, unlike the pixel level's minimum) and visited in ascending order; two regions merge when
    ``mean <= k / max(|A|, |B|)``, Felzenszwalb's threshold tau = k/|C| on both sides. Unlike the pixel level,
    no internal-difference term is added: raising a region's Int with every boundary it absorbs lets merges chain
    (wall -> strip -> floor) and costs purity at the coarse levels (docs/RESULTS.md, "Figures behind the
    code"). Boundaries made mostly of depth-break edges never merge.

    Args:
        labels: region id per pixel (-1 none). [N] int32, ids 0..n-1.
        edge_a: first pixel of each edge. [E] int64.
        edge_b: second pixel of each edge. [E] int64.
        edge_w: edge weights. [E] float.
        barrier: depth-break flags. [E] bool.
        k: Felzenszwalb k in pixels.
        max_barrier_share: boundaries with a larger share of depth-break edges are never merged.

    Returns:
        Labels of the coarser partition (every new region a union of old ones), compact ids. [N] int32.
    """
    n_regions = int(labels.max()) + 1 if labels.size and labels.max() >= 0 else 0
    if n_regions == 0:
        return labels
    region_a, region_b, weight = region_boundaries(labels, edge_a, edge_b, edge_w, barrier, max_barrier_share)
    parent = np.arange(n_regions, dtype=np.int64)
    size = np.bincount(labels[labels >= 0], minlength=n_regions).astype(np.int64)
    _merge_regions_pass(parent, size, region_a, region_b, weight, float(k))
    roots = np.empty(n_regions, np.int64)
    all_roots(parent, roots)
    new_of_old = _compact_labels(roots, np.ones(n_regions, np.bool_))
    return np.where(labels >= 0, new_of_old[np.maximum(labels, 0)], -1).astype(np.int32)

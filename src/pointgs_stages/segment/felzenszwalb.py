"""Graph segmentation on a weighted edge list: Felzenszwalb-Huttenlocher union-find and the region-level merge.

:func:`felzenszwalb_levels` (numba; pure-Python :func:`felzenszwalb_levels_reference`) gives the pixel-level
partition; :func:`merge_regions` (numba pass; :func:`merge_regions_reference`) merges adjacent regions of a partition
along their boundaries (:func:`region_boundaries`) into the next coarser level.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _find(parent, x):
    root = x
    while parent[root] != root:
        root = parent[root]
    while parent[x] != root:
        nxt = parent[x]
        parent[x] = root
        x = nxt
    return root


@njit(cache=True)
def _union(parent, size, internal, a, b, w):
    if size[a] < size[b]:
        a, b = b, a
    parent[b] = a
    size[a] += size[b]
    internal[a] = max(internal[a], internal[b], w)


@njit(cache=True)
def _merge_pass(parent, size, internal, edge_a, edge_b, edge_w, k):
    """Felzenszwalb's criterion over edges sorted by weight: merge when w <= min_C(Int(C) + k/|C|)."""
    for e in range(edge_w.shape[0]):
        a = _find(parent, edge_a[e])
        b = _find(parent, edge_b[e])
        if a == b:
            continue
        w = edge_w[e]
        if w <= internal[a] + k / size[a] and w <= internal[b] + k / size[b]:
            _union(parent, size, internal, a, b, w)


@njit(cache=True)
def _merge_small(parent, size, internal, edge_a, edge_b, edge_w, min_size):
    """Merges every region smaller than min_size into the neighbour across its weakest edge."""
    for e in range(edge_w.shape[0]):
        a = _find(parent, edge_a[e])
        b = _find(parent, edge_b[e])
        if a != b and (size[a] < min_size or size[b] < min_size):
            # Absorbing a speck must not raise the internal difference, or the next level would merge across it.
            _union(parent, size, internal, a, b, 0.0)


@njit(cache=True)
def _drop_internal_edges(parent, edge_a, edge_b, edge_w, n_edges):
    """Moves the edges that still join two regions to the front (order kept); returns their count."""
    n = 0
    for e in range(n_edges):
        if _find(parent, edge_a[e]) != _find(parent, edge_b[e]):
            edge_a[n] = edge_a[e]
            edge_b[n] = edge_b[e]
            edge_w[n] = edge_w[e]
            n += 1
    return n


@njit(cache=True)
def _all_roots(parent, out):
    for i in range(parent.shape[0]):
        out[i] = _find(parent, i)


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


def felzenszwalb_levels_reference(
    n_pixels: int, edge_a: np.ndarray, edge_b: np.ndarray, edge_w: np.ndarray, ks: list[float], min_size: int
) -> list[np.ndarray]:
    """Pure-Python reference of :func:`felzenszwalb_levels` (same edge order, same merge rules, no numba).

    Returns:
        Root pixel of every pixel after each level. list of [n_pixels] int64.
    """
    parent = list(range(n_pixels))
    size = [1] * n_pixels
    internal = [0.0] * n_pixels

    def union(a: int, b: int, w: float) -> None:
        if size[a] < size[b]:
            a, b = b, a
        parent[b] = a
        size[a] += size[b]
        internal[a] = max(internal[a], internal[b], w)

    out = []
    for k in ks:
        for a0, b0, w in zip(edge_a.tolist(), edge_b.tolist(), edge_w.tolist()):
            a, b = _find_reference(parent, a0), _find_reference(parent, b0)
            if a != b and w <= internal[a] + k / size[a] and w <= internal[b] + k / size[b]:
                union(a, b, w)
        for a0, b0, w in zip(edge_a.tolist(), edge_b.tolist(), edge_w.tolist()):
            a, b = _find_reference(parent, a0), _find_reference(parent, b0)
            if a != b and (size[a] < min_size or size[b] < min_size):
                union(a, b, 0.0)
        out.append(np.array([_find_reference(parent, i) for i in range(n_pixels)], np.int64))
    return out


def felzenszwalb_levels(
    n_pixels: int, edge_a: np.ndarray, edge_b: np.ndarray, edge_w: np.ndarray, ks: list[float], min_size: int
) -> list[np.ndarray]:
    """Nested Felzenszwalb partitions: one union-find continued with increasing k.

    Args:
        n_pixels: number of graph nodes.
        edge_a: first pixel of each edge, edges sorted by weight. [E] int64.
        edge_b: second pixel of each edge. [E] int64.
        edge_w: edge weights, ascending. [E] float32.
        ks: k of each level, increasing.
        min_size: regions smaller than this are merged into a neighbour at every level.

    Returns:
        Root pixel of every pixel after each level (equal roots = same region). list of [n_pixels] int64.
    """
    parent = np.arange(n_pixels, dtype=np.int64)
    size = np.ones(n_pixels, np.int64)
    internal = np.zeros(n_pixels, np.float64)
    # Working copies: edges inside one region can never matter again, so each pass drops them (order kept).
    edge_a, edge_b, edge_w = edge_a.copy(), edge_b.copy(), edge_w.copy()
    n_edges = edge_w.shape[0]
    out = []
    for k in ks:
        _merge_pass(parent, size, internal, edge_a[:n_edges], edge_b[:n_edges], edge_w[:n_edges], float(k))
        n_edges = _drop_internal_edges(parent, edge_a, edge_b, edge_w, n_edges)
        _merge_small(parent, size, internal, edge_a[:n_edges], edge_b[:n_edges], edge_w[:n_edges], int(min_size))
        n_edges = _drop_internal_edges(parent, edge_a, edge_b, edge_w, n_edges)
        roots = np.empty(n_pixels, np.int64)
        _all_roots(parent, roots)
        out.append(roots)
    return out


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
        a = _find(parent, region_a[e])
        b = _find(parent, region_b[e])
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
    no internal-difference term is added: raising a region's Int with every boundary it absorbs let merges chain
    (wall -> strip -> floor) and cost about 0.1-0.2 of area-weighted purity at the coarse levels on real S3DIS
    renders. Boundaries made mostly of depth-break edges never merge.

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
    _all_roots(parent, roots)
    new_of_old = _compact_labels(roots, np.ones(n_regions, np.bool_))
    return np.where(labels >= 0, new_of_old[np.maximum(labels, 0)], -1).astype(np.int32)

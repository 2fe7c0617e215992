"""Felzenszwalb-Huttenlocher graph segmentation over a weighted edge list: one union-find kernel for every caller.

The segment stage runs it on a render's pixel graph (:mod:`pointgs_stages.segment.graph_masker`), the superpoints
on a scene's voxel graph (:mod:`pointgs_stages.geometry.superpoints`). :func:`felzenszwalb_levels` (numba) is the
kernel; :func:`felzenszwalb_levels_reference` (plain Python, explicit region sets, no union-find) is what it is
tested against, root for root. :func:`find` and :func:`all_roots` serve the segment stage's region-level merge too.

The rule, per level ``k`` (increasing): edges in the given order (ascending weight); an edge of weight ``w`` joins
its regions A and B when ``w <= Int(A) + k / |A|`` and ``w <= Int(B) + k / |B|``, ``Int`` being the largest weight
that joined the region (0 for one node); the larger region's root stays root (A's on a tie), and ``Int`` of the
union is the largest of ``Int(A)``, ``Int(B)`` and ``w``. Then a second pass over the same order joins every region
smaller than ``min_size`` to the neighbour across the edge, with ``w = 0`` (absorbing a speck must not raise the
internal difference, or the next level would merge across it). The next level continues from this partition.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def find(parent, x):
    """The root of ``x``, compressing the path to it."""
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
        a = find(parent, edge_a[e])
        b = find(parent, edge_b[e])
        if a == b:
            continue
        w = edge_w[e]
        if w <= internal[a] + k / size[a] and w <= internal[b] + k / size[b]:
            _union(parent, size, internal, a, b, w)


@njit(cache=True)
def _merge_small(parent, size, internal, edge_a, edge_b, edge_w, min_size):
    """Merges every region smaller than min_size into the neighbour across its weakest edge."""
    for e in range(edge_w.shape[0]):
        a = find(parent, edge_a[e])
        b = find(parent, edge_b[e])
        if a != b and (size[a] < min_size or size[b] < min_size):
            _union(parent, size, internal, a, b, 0.0)


@njit(cache=True)
def _drop_internal_edges(parent, edge_a, edge_b, edge_w, n_edges):
    """Moves the edges that still join two regions to the front (order kept); returns their count."""
    n = 0
    for e in range(n_edges):
        if find(parent, edge_a[e]) != find(parent, edge_b[e]):
            edge_a[n] = edge_a[e]
            edge_b[n] = edge_b[e]
            edge_w[n] = edge_w[e]
            n += 1
    return n


@njit(cache=True)
def all_roots(parent, out):
    """``out[i]`` = the root of ``i``, for every node."""
    for i in range(parent.shape[0]):
        out[i] = find(parent, i)


def felzenszwalb_levels(
    n_nodes: int, edge_a: np.ndarray, edge_b: np.ndarray, edge_w: np.ndarray, ks: list[float], min_size: int
) -> list[np.ndarray]:
    """Nested Felzenszwalb partitions: one union-find continued with increasing k (the module's rule).

    Args:
        n_nodes: number of graph nodes.
        edge_a: first node of each edge, edges sorted by weight. [E] int64.
        edge_b: second node of each edge. [E] int64.
        edge_w: edge weights, ascending. [E] float.
        ks: k of each level, increasing.
        min_size: regions smaller than this are merged into a neighbour at every level.

    Returns:
        Root node of every node after each level (equal roots = same region). list of [n_nodes] int64.
    """
    parent = np.arange(n_nodes, dtype=np.int64)
    size = np.ones(n_nodes, np.int64)
    internal = np.zeros(n_nodes, np.float64)
    # Working copies: edges inside one region can never matter again, so each pass drops them (order kept).
    edge_a, edge_b, edge_w = edge_a.copy(), edge_b.copy(), edge_w.copy()
    n_edges = edge_w.shape[0]
    out = []
    for k in ks:
        _merge_pass(parent, size, internal, edge_a[:n_edges], edge_b[:n_edges], edge_w[:n_edges], float(k))
        n_edges = _drop_internal_edges(parent, edge_a, edge_b, edge_w, n_edges)
        _merge_small(parent, size, internal, edge_a[:n_edges], edge_b[:n_edges], edge_w[:n_edges], int(min_size))
        n_edges = _drop_internal_edges(parent, edge_a, edge_b, edge_w, n_edges)
        roots = np.empty(n_nodes, np.int64)
        all_roots(parent, roots)
        out.append(roots)
    return out


def felzenszwalb_levels_reference(
    n_nodes: int, edge_a: np.ndarray, edge_b: np.ndarray, edge_w: np.ndarray, ks: list[float], min_size: int
) -> list[np.ndarray]:
    """The module's rule written out with explicit region sets, for tests of :func:`felzenszwalb_levels` on small
    graphs: every node holds the id of its region (the id of the node whose region absorbed the others, which is
    the kernel's root), every region its member list and ``Int``.

    Returns:
        Region id (= the kernel's root) of every node after each level. list of [n_nodes] int64.
    """
    region = list(range(n_nodes))
    members = {i: [i] for i in range(n_nodes)}
    internal = {i: 0.0 for i in range(n_nodes)}

    def join(a: int, b: int, w: float) -> None:
        if len(members[a]) < len(members[b]):
            a, b = b, a
        for node in members[b]:
            region[node] = a
        members[a] += members.pop(b)
        internal[a] = max(internal[a], internal.pop(b), w)

    edges = list(zip(edge_a.tolist(), edge_b.tolist(), edge_w.tolist()))
    out = []
    for k in ks:
        for a0, b0, w in edges:
            a, b = region[a0], region[b0]
            if a != b and w <= internal[a] + k / len(members[a]) and w <= internal[b] + k / len(members[b]):
                join(a, b, w)
        for a0, b0, _ in edges:
            a, b = region[a0], region[b0]
            if a != b and (len(members[a]) < min_size or len(members[b]) < min_size):
                join(a, b, 0.0)
        out.append(np.array(region, np.int64))
    return out

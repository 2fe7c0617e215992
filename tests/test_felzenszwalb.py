"""The one Felzenszwalb-Huttenlocher kernel (pointgs_stages.geometry.felzenszwalb) against its explicit-set
reference, and the superpoints it serves as they were before it served them."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from pointgs_stages.geometry.felzenszwalb import felzenszwalb_levels, felzenszwalb_levels_reference
from pointgs_stages.geometry.superpoints import felzenszwalb_segments


def _random_graph(rng: np.random.Generator, n_nodes: int, dtype, decimals: int):
    """Edges sorted by weight (stable), rounded weights so that ties are common."""
    edges = rng.integers(0, n_nodes, size=(int(rng.integers(0, 5 * n_nodes + 1)), 2))
    edges = edges[edges[:, 0] != edges[:, 1]].astype(np.int64)
    weights = rng.random(len(edges)).round(decimals).astype(dtype)
    order = np.argsort(weights, kind="stable")
    return edges[order, 0], edges[order, 1], weights[order]


@pytest.mark.parametrize("n_nodes", [1, 2, 3, 10, 60, 400])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_kernel_matches_reference(n_nodes, dtype):
    """Root for root, at every level, over several k sequences and minimum sizes (the segment stage passes float32
    weights and several levels, the superpoints float64 and one)."""
    rng = np.random.default_rng(n_nodes)
    for trial in range(6):
        edge_a, edge_b, edge_w = _random_graph(rng, n_nodes, dtype, decimals=1 + trial % 3)
        ks = sorted(rng.choice([0.0, 0.02, 0.3, 2.0, 20.0], size=1 + trial % 3).tolist())
        min_size = int(rng.choice([0, 1, 3, 8]))
        fast = felzenszwalb_levels(n_nodes, edge_a, edge_b, edge_w, ks, min_size)
        slow = felzenszwalb_levels_reference(n_nodes, edge_a, edge_b, edge_w, ks, min_size)
        assert len(fast) == len(slow) == len(ks)
        for level_fast, level_slow in zip(fast, slow):
            np.testing.assert_array_equal(level_fast, level_slow)


def test_levels_are_nested_and_min_size_holds():
    rng = np.random.default_rng(7)
    edge_a, edge_b, edge_w = _random_graph(rng, 300, np.float64, 2)
    levels = felzenszwalb_levels(300, edge_a, edge_b, edge_w, [0.01, 0.5, 5.0], 4)
    for finer, coarser in zip(levels, levels[1:]):
        # every finer region lies inside one coarser region
        assert all(len(np.unique(coarser[finer == r])) == 1 for r in np.unique(finer))
    assert len(np.unique(levels[0])) > len(np.unique(levels[-1]))
    # a region under min_size survives only where no edge leads out of it
    labels = levels[0]
    size = np.bincount(labels, minlength=300)
    crossing = labels[edge_a] != labels[edge_b]
    assert crossing.any() and size[labels[edge_a[crossing]]].min() >= 4 and size[labels[edge_b[crossing]]].min() >= 4


def test_the_reference_is_felzenszwalbs_rule_on_a_tiny_graph():
    """Two triangles of light edges joined by a heavy one: k small keeps them apart, k large joins them; a lone node
    joins its neighbour when min_size asks for it."""
    edge_a = np.array([0, 1, 0, 3, 4, 3, 2, 5])
    edge_b = np.array([1, 2, 2, 4, 5, 5, 3, 6])
    edge_w = np.array([0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.9, 0.95])
    apart, joined = felzenszwalb_levels_reference(7, edge_a, edge_b, edge_w, [0.5, 10.0], 1)
    assert apart.tolist() == [0, 0, 0, 3, 3, 3, 6]
    assert joined.tolist() == [0] * 7
    (absorbed,) = felzenszwalb_levels_reference(7, edge_a, edge_b, edge_w, [0.5], 2)
    assert absorbed.tolist() == [0, 0, 0, 3, 3, 3, 3]


def _seeded_graphs():
    rng = np.random.default_rng(49)
    for _ in range(60):
        n = int(rng.integers(1, 300))
        edges = rng.integers(0, n, size=(int(rng.integers(0, 5 * n + 1)), 2))
        edges = edges[edges[:, 0] != edges[:, 1]]
        weights = rng.random(len(edges)).round(int(rng.integers(1, 4)))
        threshold = float(rng.choice([0.0, 0.05, 0.5, 3.0]))
        min_size = int(rng.integers(0, 10))
        yield n, edges, weights, threshold, min_size


#: sha256 of felzenszwalb_segments' labels on _seeded_graphs() as the superpoints' own union-find kernel gave them
#: (geometry/superpoints.py at 6645134), before they became one level of felzenszwalb_levels.
SUPERPOINTS_DIGEST = "e1a660f159e932ba33cc256507fea1d5e29ebd5ad2e6a75755ab67e15b7f2ba5"


def test_superpoints_are_what_their_own_kernel_gave():
    digest = hashlib.sha256()
    for n, edges, weights, threshold, min_size in _seeded_graphs():
        digest.update(felzenszwalb_segments(n, edges, weights, threshold, min_size).astype("<i8").tobytes())
    assert digest.hexdigest() == SUPERPOINTS_DIGEST

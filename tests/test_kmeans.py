"""The parallel weighted k-means (geometry/kmeans.py) against its numpy reference and against scikit-learn."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from pointgs_stages.geometry.kmeans import kmeans, kmeans_reference


def blobs(n: int, dim: int, centres: int, spread: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    means = rng.normal(0.0, 1.0, (centres, dim)) * 4.0
    truth = rng.integers(0, centres, n)
    return means[truth] + rng.normal(0.0, spread, (n, dim)), truth


@pytest.mark.parametrize("n, dim, clusters, restarts", [(40, 2, 3, 4), (300, 8, 12, 6), (500, 33, 20, 3), (7, 3, 7, 2)])
@pytest.mark.parametrize("weighted", [False, True])
def test_kmeans_equals_the_reference(n, dim, clusters, restarts, weighted):
    data, _ = blobs(n, dim, max(2, clusters // 2), 1.5, seed=n + dim)
    weights = np.random.default_rng(1).uniform(0.5, 3.0, n) if weighted else None
    fast = kmeans(data, weights, clusters, restarts, seed=3)
    slow = kmeans_reference(data, weights, clusters, restarts, seed=3)
    assert fast.restart == slow.restart
    np.testing.assert_array_equal(fast.labels, slow.labels)
    np.testing.assert_allclose(fast.centers, slow.centers, rtol=1e-9, atol=1e-12)
    assert fast.inertia == pytest.approx(slow.inertia, rel=1e-9)


def test_kmeans_is_the_same_for_any_thread_count():
    data, _ = blobs(400, 16, 10, 2.0, seed=5)
    weights = np.sqrt(np.random.default_rng(2).integers(1, 500, 400))
    before = numba.get_num_threads()
    try:
        results = []
        for threads in sorted({1, min(2, numba.config.NUMBA_NUM_THREADS)}):
            numba.set_num_threads(threads)
            results.append(kmeans(data, weights, 12, 25, seed=7))
    finally:
        numba.set_num_threads(before)
    for other in results[1:]:
        np.testing.assert_array_equal(other.labels, results[0].labels)
        assert other.inertia == results[0].inertia and other.restart == results[0].restart


def test_kmeans_is_a_lloyd_fixed_point():
    # every row is labelled with its nearest centre, and every centre is the weighted mean of its rows
    data, _ = blobs(600, 5, 8, 2.5, seed=11)
    weights = np.random.default_rng(3).uniform(1.0, 4.0, 600)
    result = kmeans(data, weights, 8, 5, seed=0, tol=0.0)
    distances = ((data[:, None, :] - result.centers[None]) ** 2).sum(axis=2)
    np.testing.assert_array_equal(result.labels, distances.argmin(axis=1))
    for c in range(8):
        rows = result.labels == c
        np.testing.assert_allclose(result.centers[c], np.average(data[rows], axis=0, weights=weights[rows]), rtol=1e-9)
    assert result.inertia == pytest.approx(float(weights @ distances.min(axis=1)), rel=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kmeans_reaches_scikit_learns_inertia(seed):
    sklearn_cluster = pytest.importorskip("sklearn.cluster")
    data, _ = blobs(800, 24, 15, 3.0, seed=seed)  # overlapping blobs: many local optima
    weights = np.sqrt(np.random.default_rng(seed).integers(1, 2000, 800).astype(np.float64))
    ours = kmeans(data, weights, 15, 20, seed=seed)
    theirs = sklearn_cluster.KMeans(15, n_init=20, random_state=seed).fit(data, sample_weight=weights)
    assert ours.inertia <= theirs.inertia_ * 1.02


def test_kmeans_finds_well_separated_clusters():
    data, truth = blobs(500, 6, 9, 0.05, seed=4)
    result = kmeans(data, None, 9, 10, seed=0)
    # the same partition up to the cluster numbering: each true cluster maps to one label and back
    pairs = set(zip(truth.tolist(), result.labels.tolist()))
    assert len(pairs) == len(set(truth.tolist())) == len(set(result.labels.tolist()))


def test_kmeans_with_more_clusters_than_distinct_rows():
    # 3 distinct rows, 5 clusters: empty clusters take the farthest rows until none is left
    data = np.repeat(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), [10, 5, 1], axis=0)
    result = kmeans(data, None, 5, 3, seed=0)
    assert np.isfinite(result.centers).all() and result.inertia == pytest.approx(0.0, abs=1e-12)
    assert kmeans(data[:4], None, 10, 2, seed=0).labels.max() <= 3  # at most N clusters


@pytest.mark.parametrize(
    "data, weights, match",
    [
        (np.zeros((0, 3)), None, "non-empty"),
        (np.array([[0.0, np.nan], [1.0, 1.0]]), None, "NaN"),
        (np.ones((4, 2)), np.array([1.0, 0.0, 1.0, 1.0]), "positive"),
        (np.ones((4, 2)), np.ones(3), "one finite positive"),
    ],
)
def test_kmeans_rejects_bad_input(data, weights, match):
    with pytest.raises(ValueError, match=match):
        kmeans(data, weights, 2, 2, seed=0)

"""Weighted k-means with greedy k-means++ seeding, its restarts run side by side (numba).

The grouping clusters a few hundred to a few thousand segments with many restarts (the learned grouping's final
k-means 1000, its rounds 10 each): scikit-learn's ``KMeans`` runs them one after the other, with Python and OpenMP
overhead each, serially at the end of the DAG (docs/PERFORMANCE.md, "Figures behind the code"). :func:`kmeans` runs
the same algorithm with the restarts spread over the threads (bench/kmeans.py prints the two side by side):

* seeding: greedy k-means++ (Arthur and Vassilvitskii 2007, scikit-learn's variant): the first centre drawn with
  probability proportional to the weights, each next one the best of ``2 + int(log K)`` candidates drawn with
  probability proportional to weight times squared distance to the nearest centre so far, the best being the one
  that leaves the lowest potential;
* Lloyd iterations until no label changes, or the centres move less in total (sum of squared shifts) than
  ``tol`` times the mean variance of the columns (scikit-learn's tolerance), at most ``max_iter``; a cluster left
  empty takes the point farthest from its centre;
* the restart of lowest inertia (sum of weight times squared distance to the centre) wins, ties to the earliest.

Each restart's random numbers are drawn up front from ``numpy.random.default_rng(seed)`` and each restart runs on
one thread from start to end, so the result is the same for any thread count. It is not scikit-learn's bit for
bit (another random stream, distances summed directly rather than through the ``|x|^2 - 2 x.c + |c|^2``
expansion), so its optimum for a seed is another one of near-equal inertia; tests/test_kmeans.py checks it
against :func:`kmeans_reference` and scikit-learn's inertia.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import get_num_threads, njit, prange


@dataclass
class KMeansResult:
    """The best restart of a k-means.

    Attributes:
        labels: cluster of each row. [N] int64.
        centers: cluster centres (weighted means of their rows). [K, D] float64.
        inertia: sum of weight times squared distance of each row to its centre.
        restart: index of the winning restart.
    """

    labels: np.ndarray
    centers: np.ndarray
    inertia: float
    restart: int


def local_trials(clusters: int) -> int:
    """Candidates per k-means++ centre after the first (scikit-learn's ``2 + int(log K)``)."""
    return 2 + int(math.log(clusters))


def _checked(data: np.ndarray, weights: np.ndarray | None, clusters: int, restarts: int):
    data = np.ascontiguousarray(data, dtype=np.float64)
    if data.ndim != 2 or len(data) == 0:
        raise ValueError(f"k-means needs a non-empty [N, D] matrix, got shape {data.shape}")
    weights = np.ones(len(data)) if weights is None else np.ascontiguousarray(weights, dtype=np.float64)
    if weights.shape != (len(data),) or not np.all(weights > 0) or not np.all(np.isfinite(weights)):
        raise ValueError("k-means weights must be one finite positive number per row")
    if not np.all(np.isfinite(data)):
        raise ValueError("k-means data holds NaN or inf")
    if clusters < 1 or restarts < 1:
        raise ValueError(f"k-means needs clusters >= 1 and restarts >= 1, got {clusters} and {restarts}")
    return data, weights, min(int(clusters), len(data))


def _draws(seed: int, restarts: int, clusters: int) -> np.ndarray:
    """Every restart's uniforms: the first centre's, then ``local_trials`` per further centre. [R, 1 + (K-1) T]."""
    return np.random.default_rng(seed).random((restarts, 1 + (clusters - 1) * local_trials(clusters)))


def _tolerance(data: np.ndarray, tol: float) -> float:
    return float(np.mean(np.var(data, axis=0)) * tol)


# ---------------------------------------------------------------------------------------------------- reference


def kmeans_reference(
    data: np.ndarray, weights: np.ndarray | None, clusters: int, restarts: int, seed: int, max_iter: int = 300,
    tol: float = 1e-4,
) -> KMeansResult:  # fmt: skip
    """Obviously-correct :func:`kmeans`: the same algorithm and random numbers in plain numpy, a restart at a time."""
    data, weights, clusters = _checked(data, weights, clusters, restarts)
    draws = _draws(seed, restarts, clusters)
    trials = local_trials(clusters)
    tolerance = _tolerance(data, tol)
    best = None
    for r in range(restarts):
        u = draws[r]
        first = min(int(np.searchsorted(np.cumsum(weights) / weights.sum(), u[0], side="right")), len(data) - 1)
        centers = [data[first]]
        closest = ((data - data[first]) ** 2).sum(axis=1)
        for c in range(1, clusters):
            potential = float(weights @ closest)
            cumulative = np.cumsum(weights * closest)
            choices = []
            for t in range(trials):
                target = u[1 + (c - 1) * trials + t] * potential
                candidate = min(int(np.searchsorted(cumulative, target)), len(data) - 1)
                candidate_closest = np.minimum(closest, ((data - data[candidate]) ** 2).sum(axis=1))
                choices.append((float(weights @ candidate_closest), t, candidate, candidate_closest))
            _, _, candidate, closest = min(choices, key=lambda choice: (choice[0], choice[1]))
            centers.append(data[candidate])
        centers = np.array(centers)
        previous = None
        strict = False
        for _ in range(max_iter):
            distances = ((data[:, None, :] - centers[None, :, :]) ** 2).sum(axis=2)
            labels = distances.argmin(axis=1)
            sums = np.zeros_like(centers)
            np.add.at(sums, labels, data * weights[:, None])
            mass = np.bincount(labels, weights=weights, minlength=clusters)
            empty = np.flatnonzero(mass == 0)
            if len(empty):
                own = distances[np.arange(len(data)), labels]
                far = np.lexsort((np.arange(len(data)), -own))[: len(empty)]
                for cluster, row in zip(empty, far):
                    sums[labels[row]] -= data[row] * weights[row]
                    mass[labels[row]] -= weights[row]
                    sums[cluster] = data[row] * weights[row]
                    mass[cluster] = weights[row]
            new_centers = np.where(mass[:, None] > 0, sums / np.where(mass > 0, mass, 1.0)[:, None], centers)
            if previous is not None and np.array_equal(labels, previous):
                strict = True
                centers = new_centers
                break
            shift = float(((new_centers - centers) ** 2).sum())
            centers, previous = new_centers, labels
            if shift <= tolerance:
                break
        distances = ((data[:, None, :] - centers[None, :, :]) ** 2).sum(axis=2)
        if not strict:
            labels = distances.argmin(axis=1)
        inertia = float(weights @ distances[np.arange(len(data)), labels])
        if best is None or inertia < best.inertia:
            best = KMeansResult(labels.astype(np.int64), centers, inertia, r)
    return best


# ---------------------------------------------------------------------------------------------------- numba


@njit(cache=True, fastmath={"contract", "reassoc"})
def _squared_distance(data, i, centers, c):  # pragma: no cover - numba
    total = 0.0
    for j in range(data.shape[1]):
        diff = data[i, j] - centers[c, j]
        total += diff * diff
    return total


@njit(cache=True)
def _search(cumulative, value):  # pragma: no cover - numba
    # first index whose cumulative sum is >= value (numpy's searchsorted side="left"), clipped to the last row
    lo, hi = 0, len(cumulative)
    while lo < hi:
        mid = (lo + hi) // 2
        if cumulative[mid] < value:
            lo = mid + 1
        else:
            hi = mid
    return min(lo, len(cumulative) - 1)


@njit(cache=True)
def _seed_centers(data, weights, clusters, trials, u, centers, closest, candidate_closest, best_closest, cumulative):  # pragma: no cover - numba
    n = data.shape[0]
    total_weight = 0.0
    for i in range(n):
        total_weight += weights[i]
    # first centre: numpy's searchsorted(cumsum(w) / sum(w), u, side="right"), clipped
    running, first = 0.0, n - 1
    for i in range(n):
        running += weights[i]
        if running / total_weight > u[0]:
            first = i
            break
    centers[0, :] = data[first, :]
    for i in range(n):
        closest[i] = _squared_distance(data, i, centers, 0)
    for c in range(1, clusters):
        running = 0.0
        for i in range(n):
            running += weights[i] * closest[i]
            cumulative[i] = running
        potential = running
        best_potential, best_row = np.inf, -1
        for t in range(trials):
            row = _search(cumulative, u[1 + (c - 1) * trials + t] * potential)
            centers[c, :] = data[row, :]
            candidate_potential = 0.0
            for i in range(n):
                d = min(closest[i], _squared_distance(data, i, centers, c))
                candidate_closest[i] = d
                candidate_potential += weights[i] * d
            if candidate_potential < best_potential:
                best_potential, best_row = candidate_potential, row
                best_closest[:] = candidate_closest
        centers[c, :] = data[best_row, :]
        closest[:] = best_closest


@njit(cache=True)
def _assign(data, centers, labels, own):  # pragma: no cover - numba
    changed = False
    for i in range(data.shape[0]):
        best, best_c = np.inf, 0
        for c in range(centers.shape[0]):
            d = _squared_distance(data, i, centers, c)
            if d < best:
                best, best_c = d, c
        if labels[i] != best_c:
            changed = True
        labels[i] = best_c
        own[i] = best
    return changed


@njit(cache=True)
def _update(data, weights, labels, own, centers, new_centers, mass):  # pragma: no cover - numba
    n, dim = data.shape
    clusters = centers.shape[0]
    new_centers[:, :] = 0.0
    mass[:] = 0.0
    for i in range(n):
        c = labels[i]
        mass[c] += weights[i]
        for j in range(dim):
            new_centers[c, j] += weights[i] * data[i, j]
    n_empty = 0
    for c in range(clusters):
        if mass[c] == 0.0:
            n_empty += 1
    if n_empty:
        # the rows farthest from their centres (ties to the lower row) move to the empty clusters
        far = np.argsort(-own, kind="mergesort")[:n_empty]
        k = 0
        for c in range(clusters):
            if mass[c] == 0.0:
                row = far[k]
                k += 1
                old = labels[row]
                for j in range(dim):
                    new_centers[old, j] -= weights[row] * data[row, j]
                    new_centers[c, j] = weights[row] * data[row, j]
                mass[old] -= weights[row]
                mass[c] = weights[row]
    shift = 0.0
    for c in range(clusters):
        for j in range(dim):
            value = new_centers[c, j] / mass[c] if mass[c] > 0.0 else centers[c, j]
            new_centers[c, j] = value
            shift += (value - centers[c, j]) ** 2
    return shift


@njit(cache=True)
def _one_restart(data, weights, clusters, trials, u, max_iter, tolerance, labels, centers, work):  # pragma: no cover - numba
    n, dim = data.shape
    closest, candidate_closest, best_closest, cumulative, own, mass = work
    _seed_centers(data, weights, clusters, trials, u, centers, closest, candidate_closest, best_closest, cumulative)
    new_centers = np.empty((clusters, dim))
    labels[:] = -1
    strict = False
    for it in range(max_iter):
        changed = _assign(data, centers, labels, own)
        shift = _update(data, weights, labels, own, centers, new_centers, mass)
        centers[:, :] = new_centers
        if it > 0 and not changed:
            strict = True
            break
        if shift <= tolerance:
            break
    if not strict:
        _assign(data, centers, labels, own)
    else:
        for i in range(n):
            own[i] = _squared_distance(data, i, centers, labels[i])
    inertia = 0.0
    for i in range(n):
        inertia += weights[i] * own[i]
    return inertia


@njit(parallel=True, cache=True)
def _restarts_kernel(data, weights, clusters, trials, draws, max_iter, tolerance, slots):  # pragma: no cover - numba
    n, dim = data.shape
    restarts = draws.shape[0]
    best_labels = np.zeros((slots, n), np.int64)
    best_centers = np.zeros((slots, clusters, dim))
    best_inertia = np.full(slots, np.inf)
    best_restart = np.full(slots, -1, np.int64)
    # slot s runs restarts s, s + slots, ...: its best is the lowest inertia, ties to the earliest; so is the
    # best of the slots', whatever the number of slots
    for s in prange(slots):
        labels = np.empty(n, np.int64)
        centers = np.empty((clusters, dim))
        work = (np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(clusters))
        for r in range(s, restarts, slots):
            inertia = _one_restart(
                data, weights, clusters, trials, draws[r], max_iter, tolerance, labels, centers, work
            )
            if inertia < best_inertia[s]:
                best_inertia[s] = inertia
                best_restart[s] = r
                best_labels[s, :] = labels
                best_centers[s, :, :] = centers
    winner = 0
    for s in range(1, slots):
        if best_inertia[s] < best_inertia[winner] or (
            best_inertia[s] == best_inertia[winner] and best_restart[s] < best_restart[winner]
        ):
            winner = s
    return best_labels[winner], best_centers[winner], best_inertia[winner], best_restart[winner]


def kmeans(
    data: np.ndarray, weights: np.ndarray | None, clusters: int, restarts: int, seed: int, max_iter: int = 300,
    tol: float = 1e-4,
) -> KMeansResult:  # fmt: skip
    """Weighted k-means, the best of ``restarts`` k-means++ seedings (restarts in parallel on numba's threads).

    Args:
        data: rows to cluster. [N, D].
        weights: weight of each row (> 0); None weighs every row 1. [N].
        clusters: K; at most N clusters are made.
        restarts: seedings tried; the lowest inertia wins.
        seed: seeds every restart's random numbers.
        max_iter: Lloyd iterations per restart at most.
        tol: convergence when the centres' total squared shift is at most ``tol`` times the columns' mean variance.

    Returns:
        The winning restart's labels, centres and inertia; the same for any number of threads.

    Raises:
        ValueError: empty or non-finite data, non-positive weights, clusters or restarts below 1.
    """
    data, weights, clusters = _checked(data, weights, clusters, restarts)
    draws = _draws(seed, restarts, clusters)
    slots = max(1, min(restarts, get_num_threads()))
    labels, centers, inertia, restart = _restarts_kernel(
        data, weights, clusters, local_trials(clusters), draws, int(max_iter), _tolerance(data, tol), slots
    )
    return KMeansResult(labels, centers, float(inertia), int(restart))


def kmeans_with_fixed(
    data: np.ndarray, weights: np.ndarray | None, clusters: int, fixed: np.ndarray | None, restarts: int, seed: int
) -> KMeansResult:
    """k-means in which some rows come with their cluster: the rest fill the other clusters, or join a given one.

    The rows with a given cluster (``fixed >= 0``; its distinct values, R of them, become clusters ``0..R-1`` in
    increasing order) make R clusters whose centres are their weighted means. The other rows are clustered by
    :func:`kmeans` into the ``clusters - R`` left (clusters ``R..``), and then each of them takes the nearest of all
    the centres, so a row like the given ones joins them. With no given row, or too few clusters left (R >=
    ``clusters``), this is plain :func:`kmeans` of every row.

    Args:
        data: rows to cluster. [N, D].
        weights: weight of each row (> 0); None weighs every row 1. [N].
        clusters: K.
        fixed: given cluster id per row (any non-negative ints), -1 for a free row; None: none given. [N].
        restarts: k-means restarts of the free rows.
        seed: seeds every restart's random numbers.

    Returns:
        Labels [N] in ``0..K-1``, the K centres (the given clusters' first) and the inertia of those labels.
    """
    data = np.ascontiguousarray(data, dtype=np.float64)
    weights = np.ones(len(data)) if weights is None else np.asarray(weights, np.float64)
    fixed = np.full(len(data), -1, np.int64) if fixed is None else np.asarray(fixed, np.int64).reshape(-1)
    if len(fixed) != len(data):
        raise ValueError(f"fixed has {len(fixed)} entries for {len(data)} rows")
    given, given_cluster = np.unique(fixed[fixed >= 0], return_inverse=True)
    free = fixed < 0
    if len(given) == 0 or len(given) >= clusters:
        return kmeans(data, weights, clusters, restarts, seed)
    labels = np.empty(len(data), np.int64)
    labels[~free] = given_cluster
    given_weights = weights[~free]
    centers = np.array([
        np.average(data[~free][given_cluster == r], axis=0, weights=given_weights[given_cluster == r])
        for r in range(len(given))
    ])  # fmt: skip
    restart = 0
    if free.any():
        result = kmeans(data[free], weights[free], clusters - len(given), restarts, seed)
        centers, restart = np.concatenate([centers, result.centers]), result.restart
        distance = ((data[free][:, None, :] - centers[None, :, :]) ** 2).sum(axis=2)
        labels[free] = np.argmin(distance, axis=1)
    inertia = float(weights @ ((data - centers[labels]) ** 2).sum(axis=1))
    return KMeansResult(labels, centers, inertia, restart)

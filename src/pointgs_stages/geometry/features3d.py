"""Handcrafted geometric and colour features of points and of point segments (superpoints).

Library functions shared by the geometric ``baseline`` and by the ``group`` stage:

* local shape per point: PCA of the k nearest neighbours (:func:`local_pca`) giving normals and the eigenvalue
  features linearity / planarity / scattering (:func:`eigen_features`); or open3d's normal estimator
  (:func:`estimate_normals` with ``method="open3d"``);
* room height: a robust floor and ceiling estimate from the histogram of the up coordinate
  (:func:`estimate_floor_ceiling`) and the height normalised between them (:func:`normalised_height`);
* colour: sRGB -> CIE Lab (D65) (:func:`rgb_to_lab`);
* all per-point features at once: :func:`point_features`;
* voxels: :func:`voxelise` and per-point normals from the voxel grid (:func:`voxel_normals`);
* segments described by feature groups: column statistics under sample weights (:func:`weighted_mean_std`), the
  weighted matrix (:func:`feature_group_matrix`) and its k-means (:func:`kmeans_of_feature_groups`);
* per-segment statistics: means and standard deviations of any per-point values (:func:`segment_mean`,
  :func:`segment_std`) and the shape of each segment from its own covariance (:func:`segment_shape`: centroid,
  normal, extents, planarity, vertical range, size).

Conventions: coordinates in metres, the up axis is an argument (``up_axis``, default 2 = z as in S3DIS, ScanNet and
the synthetic rooms). Eigenvalues are sorted ascending (``l0 <= l1 <= l2``), so the normal is the eigenvector of
``l0``. All functions are vectorised numpy; none reads files.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy.spatial import cKDTree

#: Points per chunk in the kNN covariance computation (bounds memory to ~chunk * k * 3 doubles).
_CHUNK = 65536


def voxelise(xyz: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """Assigns every point to a voxel of a regular grid.

    Args:
        xyz: points. [N, 3].
        voxel_size: voxel edge (metres).

    Returns:
        ``(voxel_of_point [N] int64, number of occupied voxels)``; voxels are numbered in lexicographic order of
        their grid cell.
    """
    if len(xyz) == 0:
        return np.zeros(0, np.int64), 0
    cells = np.floor((xyz - xyz.min(axis=0)) / voxel_size).astype(np.int64)
    dims = cells.max(axis=0) + 1
    # One int64 key per cell (row-major over the grid): a 1-D unique is far faster than a row-wise one.
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    _, voxel_of_point = np.unique(keys, return_inverse=True)
    voxel_of_point = voxel_of_point.reshape(-1).astype(np.int64)
    return voxel_of_point, int(voxel_of_point.max()) + 1


def weighted_mean_std(features: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Column means and standard deviations under sample weights; a constant column gets std 1. [F] each."""
    weights = np.asarray(weights, np.float64) / max(float(np.sum(weights)), 1e-12)
    mean = weights @ features
    std = np.sqrt(np.maximum(weights @ (features - mean) ** 2, 0.0))
    return mean, np.where(std > 1e-9, std, 1.0)


def feature_group_matrix(
    features: np.ndarray, sizes: np.ndarray, groups: Sequence[str], group_weights: dict[str, float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Segment features as :func:`kmeans_of_feature_groups` clusters them.

    Args:
        features: raw features of every segment. [S, F].
        sizes: points per segment (the standardisation's sample weight). [S].
        groups: feature group of each column. [F].
        group_weights: weight of every group named in ``groups``.

    Returns:
        ``(data [S, F_kept], mean [F], std [F], column_weight [F])``: the standardised columns of non-zero weight,
        each times its group's weight over the square root of the group's column count.
    """
    mean, std = weighted_mean_std(features, np.asarray(sizes, np.float64))
    columns_of = {g: list(groups).count(g) for g in set(groups)}
    column_weight = np.array([float(group_weights[g]) / np.sqrt(columns_of[g]) for g in groups])
    keep = column_weight > 0
    return ((features - mean) / std)[:, keep] * column_weight[keep], mean, std, column_weight


def kmeans_of_feature_groups(
    features: np.ndarray, sizes: np.ndarray, groups: Sequence[str], group_weights: dict[str, float],
    num_clusters: int, restarts: int, seed: int, fixed: np.ndarray | None = None,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:  # fmt: skip
    """k-means of segments described by feature groups, each segment weighted by its point count.

    The columns are standardised under the point-count weights (so k-means optimises what a point-level metric
    counts), then scaled by their group's weight over the square root of the group's column count, so a
    four-column group (colour) does not outweigh a one-column one. Groups of weight 0 are dropped.

    Args:
        features: raw features of every segment. [S, F].
        sizes: points per segment (the sample weight). [S].
        groups: feature group of each column. [F].
        group_weights: weight of every group named in ``groups``.
        num_clusters: clusters (at most S are made).
        restarts: k-means restarts (the lowest inertia wins).
        seed: k-means random state.
        fixed: given cluster per segment, -1 for free ones (:func:`pointgs_stages.geometry.kmeans.kmeans_with_fixed`);
            None: every segment free. [S].

    Returns:
        ``(cluster per segment [S] int64, model)``: what classifies a new segment, ``descriptor_mean`` and
        ``descriptor_std`` [F], ``column_weight`` [F] (0 for dropped columns) and ``centroids`` over the kept
        columns [clusters, F_kept].
    """
    from pointgs_stages.geometry.kmeans import kmeans_with_fixed

    sizes = np.asarray(sizes, np.float64)
    data, mean, std, column_weight = feature_group_matrix(features, sizes, groups, group_weights)
    # restarts on numba's threads (the stage's); with no given cluster, the plain k-means of every segment
    result = kmeans_with_fixed(data, sizes, num_clusters, fixed, restarts, seed)
    model = {"descriptor_mean": mean, "descriptor_std": std, "column_weight": column_weight,
             "centroids": result.centers}  # fmt: skip
    return result.labels, model


def voxel_normals(xyz: np.ndarray, voxel_size: float, normal_k: int, up_axis: int = 2) -> np.ndarray:
    """Unit normal per point: the PCA normal of its voxel among the ``normal_k`` nearest voxel centroids.

    Voxels first, so a dense patch of the scan does not get a smaller neighbourhood than a sparse one.

    Args:
        xyz: points. [N, 3].
        voxel_size: voxel edge (metres).
        normal_k: voxels in each PCA neighbourhood.
        up_axis: index of the up coordinate; scenes of fewer than 3 voxels get the up vector.

    Returns:
        Normals. [N, 3].
    """
    voxel_of_point, num_voxels = voxelise(xyz, voxel_size)
    if num_voxels < 3:
        return np.tile(np.eye(3)[up_axis], (len(xyz), 1)).astype(np.float32)
    voxel_xyz = segment_mean(voxel_of_point, np.asarray(xyz, np.float64), num_voxels)
    return local_pca(voxel_xyz, normal_k)[0][voxel_of_point]


def knn_indices(xyz: np.ndarray, k: int, threads: int = 1) -> np.ndarray:
    """Indices of the k nearest neighbours of every point (the point itself included, first).

    Args:
        xyz: points. [N, 3].
        k: neighbours per point (clipped to N).
        threads: worker threads of the kd-tree query.

    Returns:
        Neighbour indices. [N, min(k, N)] int64.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    k = int(min(k, len(xyz)))
    _, index = cKDTree(xyz).query(xyz, k=k, workers=max(1, threads))
    return np.asarray(index, dtype=np.int64).reshape(len(xyz), k)


def covariances_from_neighbours(xyz: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
    """Covariance of each point's neighbourhood.

    Args:
        xyz: points. [N, 3].
        neighbours: neighbour indices per point. [N, k].

    Returns:
        Covariance matrices (normalised by k). [N, 3, 3] float64.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    out = np.empty((len(neighbours), 3, 3), dtype=np.float64)
    for start in range(0, len(neighbours), _CHUNK):
        block = xyz[neighbours[start : start + _CHUNK]]
        centred = block - block.mean(axis=1, keepdims=True)
        out[start : start + _CHUNK] = np.einsum("nki,nkj->nij", centred, centred) / block.shape[1]
    return out


def local_pca(xyz: np.ndarray, k: int = 16, threads: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Normals and covariance eigenvalues from PCA of the k nearest neighbours.

    Args:
        xyz: points. [N, 3].
        k: neighbourhood size (the point itself included).
        threads: kd-tree query threads.

    Returns:
        ``(normals, eigenvalues)``: unit normals, unoriented (sign arbitrary) [N, 3] float32; eigenvalues sorted
        ascending [N, 3] float32.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    if len(xyz) == 0:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
    covariances = covariances_from_neighbours(xyz, knn_indices(xyz, k, threads))
    eigenvalues, eigenvectors = np.linalg.eigh(covariances)
    normals = eigenvectors[:, :, 0]
    return normals.astype(np.float32), np.maximum(eigenvalues, 0.0).astype(np.float32)


def estimate_normals(xyz: np.ndarray, k: int = 16, method: str = "pca", threads: int = 1) -> np.ndarray:
    """Unit normals (unoriented) by PCA of the kNN or by open3d's estimator.

    Args:
        xyz: points. [N, 3].
        k: neighbourhood size.
        method: ``"pca"`` (:func:`local_pca`) or ``"open3d"`` (``estimate_normals`` with a kNN search).
        threads: kd-tree query threads (pca only).

    Returns:
        Normals. [N, 3] float32.
    """
    if method == "pca":
        return local_pca(xyz, k, threads)[0]
    if method == "open3d":
        import open3d as o3d

        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, dtype=np.float64)))
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(int(k)))
        return np.asarray(cloud.normals, dtype=np.float32)
    raise ValueError(f"unknown normal method {method!r} (pca or open3d)")


def eigen_features(eigenvalues: np.ndarray) -> dict[str, np.ndarray]:
    """Dimensionality features of covariance eigenvalues (Weinmann et al. 2015), each in [0, 1].

    With ``l2 >= l1 >= l0 >= 0``: linearity ``(l2 - l1) / l2``, planarity ``(l1 - l0) / l2``, scattering
    ``l0 / l2`` (these three sum to 1) and surface variation (curvature) ``l0 / (l0 + l1 + l2)``.

    Args:
        eigenvalues: sorted ascending. [..., 3].

    Returns:
        name -> values. Each [...] float32; degenerate (all-zero) neighbourhoods give 0 everywhere.
    """
    lam = np.asarray(eigenvalues, dtype=np.float64)
    l0, l1, l2 = lam[..., 0], lam[..., 1], lam[..., 2]
    largest = np.where(l2 > 0, l2, 1.0)
    total = np.where(lam.sum(axis=-1) > 0, lam.sum(axis=-1), 1.0)
    return {
        "linearity": ((l2 - l1) / largest).astype(np.float32),
        "planarity": ((l1 - l0) / largest).astype(np.float32),
        "scattering": (l0 / largest).astype(np.float32),
        "curvature": (l0 / total).astype(np.float32),
    }


def estimate_floor_ceiling(
    height: np.ndarray,
    verticality: np.ndarray | None = None,
    bin_size: float = 0.02,
    search_fraction: float = 0.25,
    min_peak_fraction: float = 0.01,
    outlier_quantile: float = 0.001,
) -> tuple[float, float]:
    """Floor and ceiling heights from the histogram of the up coordinate.

    The floor is the densest height bin in the lowest ``search_fraction`` of the (outlier-trimmed) height range and
    the ceiling the densest one in the highest ``search_fraction``. Horizontal surfaces dominate those bins, so
    when ``verticality`` (e.g. ``|n_z|``) is given each point counts with that weight, which keeps the peak off
    wall bottoms and furniture. A band without a clear peak (under ``min_peak_fraction`` of all weight, e.g. a
    scan without ceiling) falls back to the trimmed minimum / maximum.

    Args:
        height: the up coordinate of every point. [N].
        verticality: optional per-point weight in [0, 1], large for horizontal surfaces (``|n_up|``). [N].
        bin_size: histogram bin width (metres).
        search_fraction: fraction of the height range searched for each peak at its end.
        min_peak_fraction: the least fraction of the total weight in the peak bin to accept it.
        outlier_quantile: quantile trimmed at both ends before the range is taken.

    Returns:
        ``(floor, ceiling)``, ``floor < ceiling``.

    Raises:
        ValueError: no point given.
    """
    height = np.asarray(height, dtype=np.float64).reshape(-1)
    if height.size == 0:
        raise ValueError("no point to estimate the floor and ceiling from")
    weights = np.ones_like(height) if verticality is None else np.clip(np.asarray(verticality, np.float64), 0, 1)
    low, high = np.quantile(height, [outlier_quantile, 1.0 - outlier_quantile])
    if high - low < 2 * bin_size:
        return float(low), float(max(high, low + 2 * bin_size))
    edges = np.arange(low, high + bin_size, bin_size)
    counts, edges = np.histogram(height, bins=edges, weights=weights)
    centres = 0.5 * (edges[:-1] + edges[1:])
    band = max(1, int(round(search_fraction * len(counts))))
    total = max(counts.sum(), 1e-12)

    def peak(bins: np.ndarray, fallback: float) -> float:
        best = bins[np.argmax(counts[bins])]
        return float(centres[best]) if counts[best] >= min_peak_fraction * total else fallback

    floor = peak(np.arange(band), float(low))
    ceiling = peak(np.arange(len(counts) - band, len(counts)), float(high))
    if ceiling - floor < 2 * bin_size:
        floor, ceiling = float(low), float(high)
    return floor, ceiling


def weighted_median(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per column, the lower weighted median: the smallest value whose own and lower values hold at least half of
    the total weight.

    Args:
        values: samples. [N, C].
        weights: sample weights >= 0, not all 0. [N].

    Returns:
        The median of every column. [C] float64.
    """
    values = np.asarray(values, np.float64)
    weights = np.asarray(weights, np.float64)
    order = np.argsort(values, axis=0, kind="stable")
    cumulative = np.cumsum(weights[order], axis=0)
    middle = np.argmax(cumulative >= 0.5 * cumulative[-1], axis=0)
    return values[order[middle, np.arange(values.shape[1])], np.arange(values.shape[1])]


def weighted_median_reference(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """:func:`weighted_median` for integer weights, by repeating every sample its weight's times. [C]."""
    repeated = np.repeat(np.asarray(values, np.float64), np.asarray(weights, np.int64), axis=0)
    return np.sort(repeated, axis=0)[(len(repeated) - 1) // 2]


def normalised_height(height: np.ndarray, floor: float, ceiling: float) -> np.ndarray:
    """``(h - floor) / (ceiling - floor)``: 0 at the floor, 1 at the ceiling (not clipped). [N] float32."""
    span = max(float(ceiling) - float(floor), 1e-6)
    return ((np.asarray(height, dtype=np.float64) - floor) / span).astype(np.float32)


def rgb_to_lab(rgb: np.ndarray) -> np.ndarray:
    """sRGB to CIE L*a*b* (D65 white).

    Args:
        rgb: colours, uint8 0..255 or float in [0, 1]. [N, 3].

    Returns:
        ``L`` in [0, 100], ``a``, ``b`` roughly in [-128, 127]. [N, 3] float32.
    """
    rgb = np.asarray(rgb)
    c = rgb.astype(np.float64) / 255.0 if rgb.dtype == np.uint8 else np.clip(rgb.astype(np.float64), 0.0, 1.0)
    linear = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    to_xyz = np.array(
        [[0.4124564, 0.3575761, 0.1804375], [0.2126729, 0.7151522, 0.0721750], [0.0193339, 0.1191920, 0.9503041]]
    )
    xyz = linear @ to_xyz.T / np.array([0.95047, 1.0, 1.08883])
    delta = 6.0 / 29.0
    f = np.where(xyz > delta**3, np.cbrt(xyz), xyz / (3 * delta**2) + 4.0 / 29.0)
    lab = np.stack([116.0 * f[:, 1] - 16.0, 500.0 * (f[:, 0] - f[:, 1]), 200.0 * (f[:, 1] - f[:, 2])], axis=1)
    return lab.astype(np.float32)


def majority(groups: np.ndarray, values: np.ndarray, num_groups: int) -> np.ndarray:
    """The most frequent value per group (ties to the smallest value). [num_groups] int64 (-1 for empty groups)."""
    groups = np.asarray(groups, np.int64)
    values = np.asarray(values, np.int64)
    out = np.full(num_groups, -1, np.int64)
    if len(groups) == 0:
        return out
    span = int(values.max()) + 1
    pairs, counts = np.unique(groups * span + values, return_counts=True)
    group, value = pairs // span, pairs % span
    # per group, the pair with most points; np.lexsort's last key is the primary one
    order = np.lexsort((value, -counts, group))
    first = np.r_[True, group[order][1:] != group[order][:-1]]
    out[group[order][first]] = value[order][first]
    return out


def majority_reference(groups: np.ndarray, values: np.ndarray, num_groups: int) -> np.ndarray:
    """Obviously-correct :func:`majority`: one group at a time."""
    out = np.full(num_groups, -1, np.int64)
    for g in range(num_groups):
        members = np.asarray(values)[np.asarray(groups) == g]
        if len(members):
            counts = np.bincount(members)
            out[g] = int(np.argmax(counts))  # argmax takes the first (smallest) value among ties
    return out


def segment_sizes(segments: np.ndarray, num_segments: int | None = None) -> np.ndarray:
    """Points per segment. Segment ids must be in ``0..S-1``. [S] int64."""
    segments = np.asarray(segments, dtype=np.int64).reshape(-1)
    num_segments = int(segments.max()) + 1 if num_segments is None and segments.size else (num_segments or 0)
    return np.bincount(segments, minlength=num_segments).astype(np.int64)


def segment_mean(segments: np.ndarray, values: np.ndarray, num_segments: int | None = None) -> np.ndarray:
    """Mean of per-point values over each segment (empty segments give 0).

    Args:
        segments: segment id per point in ``0..S-1``. [N].
        values: per-point values. [N] or [N, D].
        num_segments: S; None = ``max(segments) + 1``.

    Returns:
        Per-segment means. [S] or [S, D] float64.
    """
    segments = np.asarray(segments, dtype=np.int64).reshape(-1)
    values = np.asarray(values, dtype=np.float64)
    flat = values.reshape(len(values), -1)
    num_segments = int(segments.max()) + 1 if num_segments is None and segments.size else (num_segments or 0)
    counts = np.bincount(segments, minlength=num_segments).astype(np.float64)
    sums = np.stack([np.bincount(segments, flat[:, d], minlength=num_segments) for d in range(flat.shape[1])], 1)
    means = sums / np.maximum(counts, 1.0)[:, None]
    return means.reshape((num_segments,) + values.shape[1:])


def segment_mean_std(
    segments: np.ndarray, values: np.ndarray, num_segments: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and population standard deviation of per-point values over each segment, from one pass each over the
    values and their squares. Shapes as :func:`segment_mean`."""
    mean = segment_mean(segments, values, num_segments)
    square = segment_mean(segments, np.asarray(values, dtype=np.float64) ** 2, num_segments)
    return mean, np.sqrt(np.maximum(square - mean**2, 0.0))


def segment_std(segments: np.ndarray, values: np.ndarray, num_segments: int | None = None) -> np.ndarray:
    """Population standard deviation of per-point values over each segment. Shapes as :func:`segment_mean`."""
    return segment_mean_std(segments, values, num_segments)[1]


def neighbourhood_context(xyz: np.ndarray, values: np.ndarray, scales: Sequence[float]) -> np.ndarray:
    """Mean and standard deviation of per-point values over the grid cell around each point, at several scales.

    What a point's surroundings hold (how high the stuff near it stands, how much of it is horizontal, its colours)
    at a few sizes, from a table leg (0.15 m) to a piece of furniture or a wall bay (1 m): the context that tells a
    vertical cabinet front from a wall. Cells are those of an axis-aligned grid of edge ``scale`` anchored at the
    cloud's minimum corner (a scene moved as a whole gets the same cells), one ``np.unique`` per scale.

    Args:
        xyz: points. [N, 3].
        values: per-point values. [N, D].
        scales: grid cell edges (metres). [L].

    Returns:
        Per point, for each scale in order, the D cell means then the D cell standard deviations (population).
        [N, 2 * D * L] float64.
    """
    xyz = np.asarray(xyz, np.float64)
    values = np.asarray(values, np.float64).reshape(len(xyz), -1)
    corner = xyz.min(axis=0) if len(xyz) else np.zeros(3)
    columns = []
    for scale in scales:
        _, cell = np.unique(np.floor((xyz - corner) / float(scale)).astype(np.int64), axis=0, return_inverse=True)
        cell = cell.reshape(-1)
        mean, std = segment_mean_std(cell, values)
        columns += [mean[cell], std[cell]]
    return np.concatenate(columns, axis=1) if columns else np.zeros((len(xyz), 0))


def neighbourhood_context_reference(xyz: np.ndarray, values: np.ndarray, scales: Sequence[float]) -> np.ndarray:
    """Obviously-correct :func:`neighbourhood_context`: for each point, the points of the same cell by comparison."""
    xyz = np.asarray(xyz, np.float64)
    values = np.asarray(values, np.float64).reshape(len(xyz), -1)
    out = []
    for i in range(len(xyz)):
        row = []
        for scale in scales:
            cells = np.floor((xyz - xyz.min(axis=0)) / float(scale))
            same = (cells == cells[i]).all(axis=1)
            row += [values[same].mean(axis=0), values[same].std(axis=0)]
        out.append(np.concatenate(row) if row else np.zeros(0))
    return np.array(out).reshape(len(xyz), -1)


def segment_shape(
    xyz: np.ndarray, segments: np.ndarray, num_segments: int | None = None, up_axis: int = 2
) -> dict[str, np.ndarray]:
    """Shape of each segment from the covariance of all its points.

    Args:
        xyz: points. [N, 3].
        segments: segment id per point in ``0..S-1``. [N].
        num_segments: S; None = ``max(segments) + 1``.
        up_axis: index of the up coordinate.

    Returns:
        name -> per-segment array: ``size`` [S] (points), ``centroid`` [S, 3], ``normal`` [S, 3] (unit, eigenvector
        of the smallest eigenvalue, sign arbitrary), ``verticality`` [S] (``|normal_up|``: 1 for horizontal
        surfaces, 0 for vertical ones), ``eigenvalues`` [S, 3] (ascending), ``extent`` [S, 3] (``2 * sqrt`` of the
        eigenvalues, ascending: thickness, width, length in metres), ``linearity`` / ``planarity`` /
        ``scattering`` / ``curvature`` [S] (:func:`eigen_features`), ``up_min`` / ``up_max`` [S] (lowest and
        highest up coordinate). Segments of fewer than 3 points have zero eigenvalues and an up normal.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    segments = np.asarray(segments, dtype=np.int64).reshape(-1)
    num_segments = int(segments.max()) + 1 if num_segments is None and segments.size else (num_segments or 0)
    size = segment_sizes(segments, num_segments)
    centroid = segment_mean(segments, xyz, num_segments).reshape(num_segments, 3)
    centred = xyz - centroid[segments]
    outer = (centred[:, :, None] * centred[:, None, :]).reshape(-1, 9)
    covariance = segment_mean(segments, outer, num_segments).reshape(num_segments, 3, 3)
    eigenvalues, eigenvectors = np.linalg.eigh(covariance)
    eigenvalues = np.maximum(eigenvalues, 0.0)
    normal = eigenvectors[:, :, 0].copy()
    small = size < 3
    eigenvalues[small] = 0.0
    normal[small] = np.eye(3)[up_axis]
    up_min = np.full(num_segments, np.inf)
    up_max = np.full(num_segments, -np.inf)
    np.minimum.at(up_min, segments, xyz[:, up_axis])
    np.maximum.at(up_max, segments, xyz[:, up_axis])
    empty = size == 0
    up_min[empty] = 0.0
    up_max[empty] = 0.0
    out = {
        "size": size,
        "centroid": centroid,
        "normal": normal,
        "verticality": np.abs(normal[:, up_axis]),
        "eigenvalues": eigenvalues,
        "extent": 2.0 * np.sqrt(eigenvalues),
        "up_min": up_min,
        "up_max": up_max,
    }
    out.update({k: v.astype(np.float64) for k, v in eigen_features(eigenvalues).items()})
    return out


def point_features(
    xyz: np.ndarray, rgb: np.ndarray, k: int = 16, up_axis: int = 2, threads: int = 1
) -> dict[str, np.ndarray]:
    """The usual per-point features in one call (PCA normals, eigen features, floor/ceiling height, Lab colour).

    Args:
        xyz: points (metres). [N, 3].
        rgb: colours, uint8 or float in [0, 1]. [N, 3].
        k: PCA neighbourhood size.
        up_axis: index of the up coordinate.
        threads: kd-tree query threads.

    Returns:
        name -> array: ``normal`` [N, 3], ``verticality`` [N] (``|n_up|``), ``linearity`` / ``planarity`` /
        ``scattering`` / ``curvature`` [N], ``height`` [N] (0 at the estimated floor, 1 at the ceiling), ``lab``
        [N, 3]; plus ``floor`` and ``ceiling`` as 0-d arrays.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    normals, eigenvalues = local_pca(xyz, k, threads)
    verticality = np.abs(normals[:, up_axis])
    floor, ceiling = estimate_floor_ceiling(xyz[:, up_axis], verticality)
    out = {"normal": normals, "verticality": verticality}
    out.update(eigen_features(eigenvalues))
    out["height"] = normalised_height(xyz[:, up_axis], floor, ceiling)
    out["lab"] = rgb_to_lab(rgb)
    out["floor"], out["ceiling"] = np.asarray(floor), np.asarray(ceiling)
    return out


def floor_plan(xyz: np.ndarray, up_axis: int = 2, cell: float = 0.1, closing: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """The scan seen from above: the grid of ``cell``-sized plan cells that hold a point, closed over ``closing``
    cells and with its holes filled (the floor under a bed the scanner did not see is still inside the room).

    Args:
        xyz: points (metres), at least one. [N, 3].
        up_axis: index of the up coordinate.
        cell: plan cell edge (metres).
        closing: binary closing of the plan, in cells (bridges the scan's gaps between neighbouring cells).

    Returns:
        ``(plan [H, W] bool, plan cell of every point [N, 2] int64)``; the plan has ``closing + 1`` empty cells
        around it, so the closing cannot touch its border.
    """
    from scipy import ndimage

    xyz = np.asarray(xyz, np.float64)
    plan_axes = [a for a in range(3) if a != up_axis]
    margin = closing + 1
    cells = np.floor((xyz[:, plan_axes] - xyz[:, plan_axes].min(axis=0)) / cell).astype(np.int64) + margin
    plan = np.zeros(cells.max(axis=0) + margin + 1, bool)
    plan[cells[:, 0], cells[:, 1]] = True
    if closing > 0:
        plan = ndimage.binary_closing(plan, structure=np.ones((3, 3), bool), iterations=closing)
    return ndimage.binary_fill_holes(plan), cells


def outline_distance(xyz: np.ndarray, up_axis: int = 2, cell: float = 0.1, closing: int = 2) -> np.ndarray:
    """Distance (metres) of every point from the outline of its scan's :func:`floor_plan`.

    A point's distance is that of its plan cell from the nearest cell outside the plan (Euclidean, in cells, times
    ``cell``). Walls lie on the outline, what stands against them within a metre of it, the middle of a room far
    from it: the room's structure in any indoor scan, whatever its size or colours.

    Args:
        xyz: points (metres). [N, 3].
        up_axis: index of the up coordinate.
        cell: plan cell edge (metres).
        closing: binary closing of the plan, in cells.

    Returns:
        Distance per point (metres). [N] float64.
    """
    from scipy import ndimage

    if len(xyz) == 0:
        return np.zeros(0)
    plan, cells = floor_plan(xyz, up_axis, cell, closing)
    return ndimage.distance_transform_edt(plan)[cells[:, 0], cells[:, 1]] * cell


def outline_distance_reference(xyz: np.ndarray, up_axis: int = 2, cell: float = 0.1, closing: int = 2) -> np.ndarray:
    """Obviously-correct :func:`outline_distance`: each point's cell's distance to the nearest outside cell by brute
    force."""
    if len(xyz) == 0:
        return np.zeros(0)
    plan, cells = floor_plan(xyz, up_axis, cell, closing)
    outside = np.argwhere(~plan)
    return np.array([np.sqrt(((outside - c) ** 2).sum(axis=1).min()) for c in cells]) * cell

"""Superpoints: Felzenszwalb-Huttenlocher segmentation of a scene's voxel graph (as the ScanNet segmentator, on a
kNN graph of 5 cm voxels instead of mesh edges).

The geometric baseline's segments, and what the learned grouping (:mod:`pointgs_stages.geometry.learned_grouping`)
trains on: hundreds of small, geometrically coherent regions per scene, each a pseudo-label target, as GrowSP trains
on its superpoints. Edge weight = ``1 - |n_i . n_j|`` (normal change) + ``colour_weight * ||Lab_i - Lab_j|| / 100``
(colour change); two regions merge when the edge is no heavier than either region's internal difference plus
``threshold / size``; regions under ``min_superpoint_voxels`` are then merged into a neighbour.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pointgs_stages.bounds import bounded
from pointgs_stages.geometry import features3d
from pointgs_stages.geometry.felzenszwalb import felzenszwalb_levels


@dataclass
class SuperpointParams:
    """Parameters of :func:`scene_superpoints` (the geometric baseline's config extends them).

    Attributes:
        voxel_size: voxel edge (metres) of the grid the superpoints are grown on.
        normal_k: voxels in the PCA neighbourhood of a voxel normal.
        graph_k: nearest voxels each voxel is linked to in the superpoint graph.
        colour_weight: weight of the Lab colour difference (per 100 Lab units) against the normal change
            ``1 - |cos|`` in an edge weight.
        threshold: Felzenszwalb-Huttenlocher constant k: larger gives larger superpoints.
        min_superpoint_voxels: superpoints smaller than this (in voxels) are merged into a neighbour.
        max_edge_length: graph edges longer than this (metres) are dropped, so separate objects are not linked.
        up_axis: index of the up coordinate (2: z up, as in S3DIS, ScanNet and the synthetic rooms).
    """

    voxel_size: float = bounded(0.05, exclusive_minimum=0)
    normal_k: int = bounded(16, minimum=3)
    graph_k: int = bounded(10, minimum=1)
    colour_weight: float = 1.0
    threshold: float = 1.0
    min_superpoint_voxels: int = 8
    max_edge_length: float = 0.15
    up_axis: int = 2


def felzenszwalb_segments(
    num_nodes: int, edges: np.ndarray, weights: np.ndarray, threshold: float, min_size: int
) -> np.ndarray:
    """Felzenszwalb-Huttenlocher graph segmentation, one level of
    :func:`pointgs_stages.geometry.felzenszwalb.felzenszwalb_levels` with ``k = threshold``.

    Edges are visited by increasing weight (stable order); an edge joins its two regions when its weight is at
    most ``internal(R) = max edge weight inside R + threshold / |R|`` of both. A second pass over the same order
    merges every region smaller than ``min_size`` into its neighbour across the lightest edge.

    Args:
        num_nodes: nodes V.
        edges: node pairs. [E, 2] int.
        weights: edge weights. [E].
        threshold: the constant k of the paper.
        min_size: smallest region kept (nodes).

    Returns:
        Region id per node, ``0..R-1`` in order of first appearance. [V] int64.
    """
    if num_nodes == 0:
        return np.zeros(0, np.int64)
    edges = np.ascontiguousarray(edges, dtype=np.int64).reshape(-1, 2)
    weights = np.ascontiguousarray(weights, dtype=np.float64).reshape(-1)
    order = np.argsort(weights, kind="mergesort")
    roots = felzenszwalb_levels(num_nodes, edges[order, 0], edges[order, 1], weights[order], [float(threshold)],
                                int(min_size))[0]  # fmt: skip
    _, first, inverse = np.unique(roots, return_index=True, return_inverse=True)
    rank = np.argsort(np.argsort(first))
    return rank[inverse].astype(np.int64)


def knn_graph(xyz: np.ndarray, k: int, max_length: float, threads: int = 1) -> np.ndarray:
    """Undirected edges ``i < j`` between each node and its k nearest neighbours, each pair once.

    Args:
        xyz: nodes. [V, 3].
        k: neighbours per node.
        max_length: longer edges are dropped (metres).
        threads: kd-tree query threads.

    Returns:
        Edges. [E, 2] int64, sorted.
    """
    from scipy.spatial import cKDTree

    if len(xyz) < 2:
        return np.zeros((0, 2), np.int64)
    k = min(k + 1, len(xyz))
    distance, index = cKDTree(xyz).query(xyz, k=k, distance_upper_bound=max_length, workers=max(1, threads))
    source = np.repeat(np.arange(len(xyz)), k).reshape(len(xyz), k)
    valid = np.isfinite(distance) & (index != source) & (index < len(xyz))
    pairs = np.stack([source[valid], index[valid]], axis=1)
    low, high = np.minimum(pairs[:, 0], pairs[:, 1]), np.maximum(pairs[:, 0], pairs[:, 1])
    keys = np.unique(low * len(xyz) + high)
    return np.stack([keys // len(xyz), keys % len(xyz)], axis=1).astype(np.int64)


@dataclass
class SceneGeometry:
    """Per-scene superpoints and the per-point / per-voxel quantities the features are computed from.

    Attributes:
        superpoint_of_point: superpoint id per point. [N].
        num_superpoints: S.
        normals: unit normal of each point's voxel. [N, 3].
        lab: Lab colour per point. [N, 3].
        floor: estimated floor height.
        ceiling: estimated ceiling height.
        voxel_of_point: voxel of each point on the ``voxel_size`` grid. [N] int64.
        voxel_xyz: voxel centroids. [V, 3] float64.
        voxel_cells: integer grid cell of each voxel. [V, 3] int64.
        voxel_lab: mean Lab colour per voxel. [V, 3].
        voxel_normals: unit PCA normal per voxel (sign arbitrary). [V, 3] float64.
        voxel_superpoint: superpoint of each voxel. [V] int64.
    """

    superpoint_of_point: np.ndarray
    num_superpoints: int
    normals: np.ndarray
    lab: np.ndarray
    floor: float
    ceiling: float
    voxel_of_point: np.ndarray
    voxel_xyz: np.ndarray
    voxel_cells: np.ndarray
    voxel_lab: np.ndarray
    voxel_normals: np.ndarray
    voxel_superpoint: np.ndarray


def scene_superpoints(xyz: np.ndarray, rgb: np.ndarray, config: SuperpointParams, threads: int = 1) -> SceneGeometry:
    """Voxel normals, FH superpoints and floor/ceiling of one scene.

    Args:
        xyz: points (metres, z up). [N, 3].
        rgb: colours uint8. [N, 3].
        config: the superpoint parameters (the baseline's config is one).
        threads: kd-tree threads.

    Returns:
        The scene's :class:`SceneGeometry`.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    voxel_of_point, num_voxels = features3d.voxelise(xyz, config.voxel_size)
    voxel_xyz = features3d.segment_mean(voxel_of_point, xyz, num_voxels)
    lab = features3d.rgb_to_lab(rgb)
    voxel_lab = features3d.segment_mean(voxel_of_point, lab, num_voxels)
    if num_voxels >= 3:
        voxel_normals = features3d.local_pca(voxel_xyz, config.normal_k, threads)[0].astype(np.float64)
    else:
        voxel_normals = np.tile(np.eye(3)[config.up_axis], (num_voxels, 1))
    edges = knn_graph(voxel_xyz, config.graph_k, config.max_edge_length, threads)
    normal_change = 1.0 - np.abs(np.einsum("ij,ij->i", voxel_normals[edges[:, 0]], voxel_normals[edges[:, 1]]))
    colour_change = np.linalg.norm(voxel_lab[edges[:, 0]] - voxel_lab[edges[:, 1]], axis=1) / 100.0
    weights = normal_change + config.colour_weight * colour_change
    voxel_superpoint = felzenszwalb_segments(
        num_voxels, edges, weights, config.threshold, config.min_superpoint_voxels
    )
    normals = voxel_normals[voxel_of_point].astype(np.float32)
    up = config.up_axis
    floor, ceiling = features3d.estimate_floor_ceiling(xyz[:, up], np.abs(normals[:, up]))
    superpoint_of_point = voxel_superpoint[voxel_of_point]
    return SceneGeometry(
        superpoint_of_point=superpoint_of_point,
        num_superpoints=int(voxel_superpoint.max()) + 1 if num_voxels else 0,
        normals=normals,
        lab=lab,
        floor=floor,
        ceiling=ceiling,
        voxel_of_point=voxel_of_point,
        voxel_xyz=voxel_xyz,
        # a centroid lies inside its voxel's cell (anchored at the points' minimum, as voxelise anchors it)
        voxel_cells=np.floor((voxel_xyz - xyz.min(axis=0)) / config.voxel_size).astype(np.int64) if num_voxels else np.zeros((0, 3), np.int64),
        voxel_lab=voxel_lab,
        voxel_normals=voxel_normals,
        voxel_superpoint=np.asarray(voxel_superpoint, np.int64),
    )

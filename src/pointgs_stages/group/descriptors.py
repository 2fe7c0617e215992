"""``method: descriptors``: handcrafted statistics of each segment, k-means of them across the dataset.

The descriptor's feature groups are listed in :mod:`pointgs_stages.group`; each is standardised over the dataset
under point-count weights, a group's columns sharing its weight.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from pointgs_stages.geometry import features3d
from pointgs_stages.group.config import GroupConfig


def point_normals(xyz: np.ndarray, config: GroupConfig) -> np.ndarray:
    """Unit normal per point from the ``voxel_size`` grid (:func:`pointgs_stages.geometry.features3d.voxel_normals`). [N, 3]."""
    return features3d.voxel_normals(xyz, config.voxel_size, config.normal_k, config.up_axis)


def segment_descriptors(
    xyz: np.ndarray, rgb: np.ndarray, segments: np.ndarray, config: GroupConfig
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Handcrafted descriptor of every segment of one scene.

    Args:
        xyz: points. [N, 3].
        rgb: colours uint8. [N, 3].
        segments: compact segment id per point, ``0..S-1``. [N].
        config: the stage parameters.

    Returns:
        ``(descriptors [S, F] float64, point counts [S], feature group of each column [F])``.
    """
    xyz = np.asarray(xyz, np.float64)
    up = config.up_axis
    count = int(segments.max()) + 1 if len(segments) else 0
    normals = point_normals(xyz, config)
    n_up = np.abs(normals[:, up]).astype(np.float64)
    floor, ceiling = features3d.estimate_floor_ceiling(xyz[:, up], n_up)
    height = lambda z: features3d.normalised_height(z, floor, ceiling)  # noqa: E731
    shape = features3d.segment_shape(xyz, segments, count, up_axis=up)
    lab = features3d.rgb_to_lab(rgb).astype(np.float64)
    mean_lab = features3d.segment_mean(segments, lab, count)
    std_l = features3d.segment_std(segments, lab[:, 0], count)
    orientation = np.stack([n_up > 0.8, (n_up >= 0.3) & (n_up <= 0.8), n_up < 0.3], axis=1).astype(np.float64)
    histogram = features3d.segment_mean(segments, orientation, count)
    # no grid cells are built for a group that takes no part (weight 0)
    context = np.zeros((count, 0))
    if config.weights["context"] > 0 and config.context_scales:
        surroundings = np.column_stack([xyz[:, up] - floor, n_up, lab / 100.0])
        context = features3d.segment_mean(
            segments, features3d.neighbourhood_context(xyz, surroundings, config.context_scales), count
        ).reshape(count, -1)
    columns = [
        ("verticality", shape["verticality"]),
        ("verticality", features3d.segment_mean(segments, n_up, count)),
        ("normals", histogram[:, 0]),
        ("normals", histogram[:, 1]),
        ("normals", histogram[:, 2]),
        ("height", height(shape["centroid"][:, up])),
        ("extent_up", height(shape["up_min"])),
        ("extent_up", height(shape["up_max"])),
        ("colour", mean_lab[:, 0] / 100.0),
        ("colour", mean_lab[:, 1] / 100.0),
        ("colour", mean_lab[:, 2] / 100.0),
        ("colour", std_l / 100.0),
        ("planarity", shape["planarity"]),
        ("size", np.log(shape["extent"][:, 1] + 0.02)),
        ("size", np.log(shape["extent"][:, 2] + 0.02)),
    ] + [("context", context[:, j]) for j in range(context.shape[1])]
    descriptors = np.stack([np.asarray(values, np.float64) for _, values in columns], axis=1)
    return descriptors, shape["size"], [group for group, _ in columns]


def group_segments(
    descriptors: np.ndarray, sizes: np.ndarray, groups: Sequence[str], config: GroupConfig,
    fixed: np.ndarray | None = None,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """k-means of the pooled segment descriptors into ``num_classes`` classes, weighted by point count.

    Args:
        descriptors: raw descriptors of every segment of every scene. [S, F].
        sizes: points per segment (k-means sample weight). [S].
        groups: feature group of each column. [F].
        config: the stage parameters.
        fixed: given class per segment (its boundary role), -1 for the k-means to name; None: none given
            (:func:`pointgs_stages.geometry.kmeans.kmeans_with_fixed`). [S].

    Returns:
        ``(class per segment in 0..num_classes-1 [S] int64, checkpoint)``
        (:func:`pointgs_stages.geometry.features3d.kmeans_of_feature_groups`).
    """
    return features3d.kmeans_of_feature_groups(
        descriptors, sizes, groups, config.weights, config.num_classes, config.kmeans_init, config.seed, fixed
    )

"""Stage group (beyond the paper): per-scene PointGS segments -> K dataset-level classes, without ground truth.

HDBSCAN ids are per scene and their number varies, while the standard unsupervised protocol (GrowSP, LogoSP,
PointDC) Hungarian-matches K dataset-level classes. This stage pools the segments of every scene of a dataset,
describes each by handcrafted statistics of its points, and clusters the descriptors into K = ``num_classes``
classes with k-means weighted by each segment's point count (so k-means optimises what the point-level metric
counts). Every point takes its segment's class.

That is ``method: descriptors``, the default. ``method: learned`` instead trains a small network across the
dataset's scenes on k-means pseudo-labels of the segments and clusters the segments' learned features
(:mod:`pointgs_stages.learned_grouping`). On the shared data (mean over 3 seeds) it wins on the ScanNet sample
(27.9 against 20.5 mIoU) and loses on the synthetic demo (40.5 against 50.6) and the S3DIS room (68.8 against
74.4), so it is not the default.

Descriptor of a segment (feature groups, each standardised over the dataset under point-count weights, a group's
columns sharing its weight; geometry from :mod:`pointgs_stages.features3d`, as the geometric baseline uses):

* ``verticality``: ``|n_up|`` of the segment's own PCA normal and the mean ``|n_up|`` of its points' normals;
* ``normals``: normal-orientation histogram, the fraction of the segment's points whose normal is horizontal-
  surface-like (``|n_up| > 0.8``), oblique, or wall-like (``|n_up| < 0.3``);
* ``height``: centroid height normalised between the scene's floor (0) and ceiling (1);
* ``extent_up``: normalised bottom and top of the segment;
* ``colour``: mean CIE Lab and the standard deviation of L;
* ``planarity``: of the segment's point covariance;
* ``size``: log of the segment's two largest extents;
* ``context``: what surrounds the segment's points: the mean over its points of the mean and standard deviation,
  in the grid cell around each point at every scale of ``context_scales``, of height above the floor (metres),
  ``|n_up|`` and Lab colour (:func:`pointgs_stages.features3d.neighbourhood_context`). A segment's own statistics
  cannot tell a cabinet front from the wall beside it, or a bed from a table top; what stands around it can.

Per-point normals are voxel normals (PCA of the ``normal_k`` nearest voxel centroids of a ``voxel_size`` grid),
floor and ceiling come from the histogram of heights weighted by ``|n_up|`` (both as in the baseline). Points with a
negative segment id (unassigned by transfer, if any) are grouped as one extra segment of their scene; their
``segments`` output keeps the raw id.

CLI (``--points`` and ``--point-labels`` repeated, one pair per scene in the same order)::

    python -m pointgs_stages.group --points a/points.h5 --points b/points.h5 \
        --point-labels a/point_labels.h5 --point-labels b/point_labels.h5 \
        --classes results/{ds}/classes.h5 --model results/{ds}/group_model.h5 --config '{"num_classes": 13}'

``--model`` receives the checkpoint: what classifies a new segment (:func:`group_dataset`).
"""

from __future__ import annotations

import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator, Literal, Sequence

import numpy as np

from pointgs_stages import features3d
from pointgs_stages.baseline import read_points
from pointgs_stages.cli import config_to_dict, run_stage
from pointgs_stages.errors import ConfigError, InputError
from pointgs_stages.io import read_h5, write_h5
from pointgs_stages.learned_grouping import LearnedConfig, learned_grouping, scene_voxels

log = logging.getLogger("pointgs.group")

#: Feature groups of a segment descriptor, in column order.
FEATURE_GROUPS = ("verticality", "normals", "height", "extent_up", "colour", "planarity", "size", "context")

#: Default weight of each group (the baseline's choices for the groups they share; normals and context added at 1).
DEFAULT_FEATURE_WEIGHTS = {
    "verticality": 2.0, "normals": 1.0, "height": 2.0, "extent_up": 2.0, "colour": 0.5, "planarity": 0.0,
    "size": 0.0, "context": 1.0,
}  # fmt: skip


@dataclass
class GroupConfig:
    """Parameters of the group stage.

    Attributes:
        num_classes: K, the dataset's number of classes (13 for S3DIS, 20 for ScanNet).
        seed: k-means random state.
        feature_weights: Multiplier of each standardised feature group (keys of ``FEATURE_GROUPS``); 0 drops a
            group; groups not named keep their default weight.
        kmeans_init: k-means restarts (the lowest inertia wins). A few hundred segments have many local optima of
            near-equal inertia but very different classes: with 10 restarts the group seed alone moved the demo's
            mIoU by 4.9 (std over seeds 0-2; descriptors without context), with 100 by 0.2; a restart costs ms.
        voxel_size: Voxel edge (metres) of the grid the point normals are estimated on.
        normal_k: Voxels in each voxel normal's PCA neighbourhood.
        up_axis: Index of the up coordinate (2 = z for S3DIS, ScanNet and the synthetic rooms).
        context_scales: Grid cell edges (metres) of the ``context`` feature group, from part of an object to a
            piece of furniture.
        method: ``descriptors`` (k-means of the handcrafted descriptors above) or ``learned`` (a network trained
            across the dataset's scenes, :mod:`pointgs_stages.learned_grouping`; it uses ``voxel_size``,
            ``normal_k``, ``up_axis`` and ``seed`` from here).
        learned: parameters of the learned grouping.
    """

    num_classes: int = 13
    seed: int = 0
    feature_weights: dict = field(default_factory=lambda: dict(DEFAULT_FEATURE_WEIGHTS))
    kmeans_init: int = 100
    voxel_size: float = 0.05
    normal_k: int = 16
    up_axis: int = 2
    context_scales: list = field(default_factory=lambda: [0.15, 0.4, 1.0])
    method: Literal["descriptors", "learned"] = "descriptors"
    learned: LearnedConfig = field(default_factory=LearnedConfig)

    @property
    def weights(self) -> dict[str, float]:
        """The weight of every feature group: the defaults with ``feature_weights`` applied."""
        return {**DEFAULT_FEATURE_WEIGHTS, **self.feature_weights}

    def __post_init__(self) -> None:
        if self.num_classes < 1:
            raise ConfigError(f"config key group.num_classes must be >= 1, got {self.num_classes}")
        if any(isinstance(v, bool) or not isinstance(v, (int, float)) or v <= 0 for v in self.context_scales):
            raise ConfigError(f"config key group.context_scales must be lengths > 0, got {self.context_scales!r}")
        if self.kmeans_init < 1:
            raise ConfigError(f"config key group.kmeans_init must be >= 1, got {self.kmeans_init}")
        if self.voxel_size <= 0 or self.normal_k < 3:
            raise ConfigError("config keys group.voxel_size must be > 0 and group.normal_k >= 3")
        if self.method not in ("descriptors", "learned"):
            raise ConfigError(f"config key group.method must be 'descriptors' or 'learned', got {self.method!r}")
        if self.up_axis not in (0, 1, 2):
            raise ConfigError(f"config key group.up_axis must be 0, 1 or 2, got {self.up_axis}")
        unknown = set(self.feature_weights) - set(FEATURE_GROUPS)
        if unknown:
            raise ConfigError(f"unknown config key group.feature_weights.{sorted(unknown)[0]}; known {list(FEATURE_GROUPS)}")
        for name, weight in self.feature_weights.items():
            if isinstance(weight, bool) or not isinstance(weight, (int, float)) or weight < 0:
                raise ConfigError(f"config key group.feature_weights.{name} must be a number >= 0, got {weight!r}")
        if not any(self.weights.values()):
            raise ConfigError("config key group.feature_weights: every group has weight 0, nothing to cluster on")


def point_normals(xyz: np.ndarray, config: GroupConfig) -> np.ndarray:
    """Unit normal per point from the ``voxel_size`` grid (:func:`pointgs_stages.features3d.voxel_normals`). [N, 3]."""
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
    descriptors: np.ndarray, sizes: np.ndarray, groups: Sequence[str], config: GroupConfig
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """k-means of the pooled segment descriptors into ``num_classes`` classes, weighted by point count.

    Args:
        descriptors: raw descriptors of every segment of every scene. [S, F].
        sizes: points per segment (k-means sample weight). [S].
        groups: feature group of each column. [F].
        config: the stage parameters.

    Returns:
        ``(class per segment in 0..num_classes-1 [S] int64, checkpoint)``
        (:func:`pointgs_stages.features3d.kmeans_of_feature_groups`).
    """
    return features3d.kmeans_of_feature_groups(
        descriptors, sizes, groups, config.weights, config.num_classes, config.kmeans_init, config.seed
    )


def compact_segments(segments: np.ndarray) -> tuple[np.ndarray, int]:
    """Maps raw segment ids (any integers; negatives all become one extra segment) to ``0..S-1``."""
    raw = np.asarray(segments, np.int64)
    raw = np.where(raw < 0, -1, raw)
    _, compact = np.unique(raw, return_inverse=True)
    return compact.reshape(-1), int(compact.max()) + 1 if compact.size else 0


def group_dataset(
    scenes: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]], config: GroupConfig
) -> tuple[list[np.ndarray], dict[str, np.ndarray]]:
    """The stage on scenes given one after the other.

    Each scene is reduced to its segments' descriptors (or, for ``learned``, to its voxels) before the next is
    taken, so a generator that reads one scene at a time holds one scene's points at a time.

    Args:
        scenes: ``(xyz [N_s, 3], rgb [N_s, 3] uint8, segments [N_s] int)`` per scene (any iterable).
        config: the stage parameters.

    Returns:
        ``(dataset-level class per point in 0..K-1 per scene [N_s] int32 each, checkpoint)``: the checkpoint's
        arrays are those of :func:`group_segments` (``descriptors``) or of
        :func:`pointgs_stages.learned_grouping.learned_grouping` (``learned``).
    """
    learned = config.method == "learned"
    with_descriptors = not learned or config.learned.descriptor_weight > 0
    compacts, counts, descriptors, sizes, voxels, groups = [], [], [], [], [], []
    for xyz, rgb, segments in scenes:
        compact, count = compact_segments(segments)
        compacts.append(compact.astype(np.int32))
        counts.append(count)
        if learned:
            voxels.append(scene_voxels(xyz, rgb, compact, count, config.voxel_size, config.normal_k,
                                       config.up_axis, config.learned))  # fmt: skip
        if with_descriptors:
            scene_descriptors, scene_sizes, groups = segment_descriptors(xyz, rgb, compact, config)
            descriptors.append(scene_descriptors)
            sizes.append(scene_sizes)
    if not compacts:
        raise InputError("no scene given to group")
    log.info("%d scene(s), %d segments, K = %d", len(compacts), sum(counts), config.num_classes)
    if learned:
        matrix = None
        if with_descriptors:
            matrix = features3d.feature_group_matrix(np.concatenate(descriptors), np.concatenate(sizes), groups, config.weights)[0]
        per_scene_classes, checkpoint = learned_grouping(voxels, config.num_classes, config.seed, config.learned, matrix)
    else:
        classes, checkpoint = group_segments(np.concatenate(descriptors), np.concatenate(sizes), groups, config)
        per_scene_classes = np.split(classes, np.cumsum(counts)[:-1])
    predictions = [scene_classes[compact].astype(np.int32) for scene_classes, compact in zip(per_scene_classes, compacts)]
    return predictions, checkpoint


def read_scenes(
    points: list[Path], point_labels: list[Path], names: list[str], raw_segments: list[np.ndarray]
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Reads ``(xyz, rgb, segments)`` one scene at a time, checking each pair; appends each scene's name and raw
    segment ids (int32, as the output keeps them) to ``names`` and ``raw_segments``."""
    seen: dict[str, Path] = {}
    for points_path, labels_path in zip(points, point_labels):
        scene, xyz, rgb = read_points(points_path)
        if scene in seen:
            raise InputError(f"{points_path}: scene {scene!r} given twice (also in {seen[scene]})")
        seen[scene] = points_path
        data, _ = read_h5(labels_path, "transfer", ["segments"])
        segments = np.asarray(data["segments"]).reshape(-1)
        if len(segments) != len(xyz):
            raise InputError(f"{labels_path}: {len(segments)} segment ids but {points_path} holds {len(xyz)} points")
        names.append(scene)
        raw_segments.append(segments.astype(np.int32))
        yield xyz, rgb, segments


def run(
    config: GroupConfig, threads: int, points: list[Path], point_labels: list[Path], classes: Path, model: Path
) -> None:
    """Groups every scene's segments into K dataset-level classes (k-means of descriptors, or learned)."""
    start = time.perf_counter()
    if not points:
        raise InputError("no --points file given")
    if len(points) != len(point_labels):
        raise InputError(f"{len(points)} --points files but {len(point_labels)} --point-labels files; give one pair per scene")
    names: list[str] = []
    raw_segments: list[np.ndarray] = []
    predictions, checkpoint = group_dataset(read_scenes(points, point_labels, names, raw_segments), config)
    datasets = {}
    for scene, pred, segments in zip(names, predictions, raw_segments):
        datasets[f"scenes/{scene}/pred"] = pred
        datasets[f"scenes/{scene}/segments"] = segments
        log.info("scene %s: %d points, %d segments -> %d classes", scene, len(pred), compact_segments(segments)[1],
                 len(np.unique(pred)))  # fmt: skip
    write_h5(
        classes, "group", datasets, params=config_to_dict(config),
        attrs={"scenes": names, "num_classes": config.num_classes},
    )  # fmt: skip
    write_h5(model, "group", checkpoint, params=config_to_dict(config), attrs={"method": config.method})
    log.info("wrote %s in %.1f s", classes, time.perf_counter() - start)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m pointgs_stages.group --points P --point-labels L [...] --classes C --model M --config JSON``."""
    return run_stage(
        "group", run, GroupConfig, inputs=["points", "point_labels"], outputs=["classes", "model"],
        multi=["points", "point_labels"], argv=argv,
    )  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())

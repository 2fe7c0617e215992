"""A purely geometric + colour unsupervised segmentation: the floor that PointGS must beat.

No 2D priors, no learning, no ground truth. Per scene:

1. Voxel grid (``voxel_size``): every point falls in one voxel; a voxel carries its points' centroid and mean
   CIE Lab colour.
2. Voxel normals by PCA of the ``normal_k`` nearest voxels (:func:`pointgs_stages.geometry.features3d.local_pca`).
3. Superpoints (:mod:`pointgs_stages.geometry.superpoints`): Felzenszwalb-Huttenlocher graph segmentation (as the
   ScanNet segmentator, on a kNN graph of the voxels instead of mesh edges). Edge weight = ``1 - |n_i . n_j|`` (normal change) + ``colour_weight *
   ||Lab_i - Lab_j|| / 100`` (colour change); two regions merge when the edge is no heavier than either region's
   internal difference plus ``threshold / size``; regions under ``min_superpoint_voxels`` are then merged into a
   neighbour. Each point takes its voxel's superpoint.
4. Robust floor and ceiling from the histogram of z weighted by ``|n_z|``
   (:func:`pointgs_stages.geometry.features3d.estimate_floor_ceiling`).
5. Handcrafted per-superpoint features: verticality of the superpoint's own normal and mean per-voxel ``|n_z|``,
   height of its centroid, bottom and top normalised between floor and ceiling, Lab colour, planarity, log
   extents. Standardised over the whole dataset, then scaled by ``feature_weights``.

Then over the whole dataset (all scenes' superpoints pooled): k-means (weighted by each superpoint's point count,
so the clustering optimises what the point-level metric counts) into ``num_classes`` classes (the workflow passes
the dataset's class count), with ``kmeans_init`` restarts of :mod:`pointgs_stages.geometry.kmeans` (1000 by
default, as the group stage's, so neither side's classes depend more on its seed). Deterministic for a fixed
``seed``. ``segments`` in the output are the per-scene superpoint ids.

CLI::

    python -m pointgs_stages.baseline --points a/points.h5 --points b/points.h5 \\
        --classes results/{ds}/baseline/classes.h5 --model results/{ds}/baseline/group_model.h5 \\
        --config '{"num_classes": 13}'

``grouping: learned`` replaces step 5 and the k-means by the group stage's learned grouping on the superpoints.
"""

from __future__ import annotations

import logging
import tempfile
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator, Literal, Sequence

import numpy as np
from pointgs_stages.bounds import bounded, check_bounds
from pointgs_stages.cli import config_to_dict, exit_process, run_stage
from pointgs_stages.errors import InputError
from pointgs_stages.geometry import features3d
from pointgs_stages.geometry.learned_config import LearnedConfig
from pointgs_stages.geometry.superpoints import SceneGeometry, SuperpointParams, scene_superpoints
from pointgs_stages.io import write_h5
from pointgs_stages.io.points import read_points

log = logging.getLogger("pointgs.baseline")

#: Feature groups of a superpoint, in the order of the feature matrix columns.
FEATURE_GROUPS = ("verticality", "height", "extent_up", "colour", "planarity", "size")

#: Default weight of each feature group; ``feature_weights`` entries override these one by one.
DEFAULT_FEATURE_WEIGHTS = {
    "verticality": 2.0, "height": 2.0, "extent_up": 2.0, "colour": 0.5, "planarity": 0.0, "size": 0.0,
}  # fmt: skip


@dataclass
class BaselineConfig(SuperpointParams):
    """Parameters of the geometric baseline: the superpoints' (:class:`SuperpointParams`: ``voxel_size``,
    ``normal_k``, ``graph_k``, ``colour_weight``, ``threshold``, ``min_superpoint_voxels``, ``max_edge_length``,
    ``up_axis``, with their defaults) and these.

    Attributes:
        num_classes: classes K of the dataset-level k-means, the dataset's ground-truth class count. Unless a
            dataset's overrides, a variant or the config set it, the workflow takes it from the dataset's class list
            (13 for S3DIS, 20 for ScanNet).
        feature_weights: multiplier of each standardised feature group (keys of ``FEATURE_GROUPS``):
            ``verticality`` (|n_z| of the superpoint normal and of its voxels), ``height`` (normalised centroid
            height), ``extent_up`` (normalised bottom and top), ``colour`` (Lab), ``planarity``, ``size`` (log
            extents). A weight of 0 drops the group; groups not named keep their default weight. The defaults
            were chosen on the real S3DIS room and two synthetic datasets together (planarity and size hurt on
            all three, so they are off).
        kmeans_init: k-means restarts (the best inertia wins); as many as the group stage's, so neither side's
            classes depend more on its seed than the other's.
        seed: random seed of k-means.
        grouping: how the superpoints become K classes: ``descriptors`` (k-means of the handcrafted features above)
            or ``learned`` (the group stage's learned grouping, :mod:`pointgs_stages.geometry.learned_grouping`, on
            these superpoints; beside PointGS with the same grouping, it shows what PointGS's segments contribute).
            With ``learned``, the workflow passes ``group.learned`` as ``baseline.learned`` unless the config sets
            ``baseline.learned`` itself.
        learned: parameters of the learned grouping (:class:`pointgs_stages.geometry.learned_config.LearnedConfig`)
            when ``grouping`` is ``learned``; the workflow passes the group stage's ``learned`` unless the config
            sets ``baseline.learned`` itself.
    """

    num_classes: int = bounded(13, minimum=2)
    feature_weights: dict = field(default_factory=lambda: dict(DEFAULT_FEATURE_WEIGHTS))
    kmeans_init: int = 1000
    seed: int = 0
    grouping: Literal["descriptors", "learned"] = "descriptors"
    learned: LearnedConfig = field(default_factory=LearnedConfig)

    def __post_init__(self) -> None:
        check_bounds(self, "baseline")
        unknown = set(self.feature_weights) - set(FEATURE_GROUPS)
        if unknown:
            raise ValueError(f"unknown feature_weights key(s) {sorted(unknown)}; known {list(FEATURE_GROUPS)}")
        for name, weight in self.feature_weights.items():
            if isinstance(weight, bool) or not isinstance(weight, (int, float)) or weight < 0:
                raise ValueError(f"feature_weights.{name} must be a number >= 0, got {weight!r}")
        if not any({**DEFAULT_FEATURE_WEIGHTS, **self.feature_weights}.values()):
            raise ValueError("feature_weights: every group has weight 0, nothing to cluster on")
        if self.up_axis not in (0, 1, 2):
            raise ValueError("up_axis must be 0, 1 or 2")
        if self.kmeans_init < 1:
            raise ValueError("kmeans_init must be >= 1")
        if self.grouping not in ("descriptors", "learned"):
            raise ValueError(f"grouping must be 'descriptors' or 'learned', got {self.grouping!r}")


# ---------------------------------------------------------------------------------------------------------------
# features of the superpoints (:mod:`pointgs_stages.geometry.superpoints`)


def superpoint_features(
    xyz: np.ndarray, geometry: SceneGeometry, up_axis: int = 2
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Raw (unstandardised) handcrafted features of each superpoint of a scene.

    Args:
        xyz: points. [N, 3].
        geometry: the scene's superpoints, normals, colours and floor/ceiling.
        up_axis: index of the up coordinate.

    Returns:
        ``(features [S, F], point counts [S], group of each column [F])``.
    """
    segments, count = geometry.superpoint_of_point, geometry.num_superpoints
    shape = features3d.segment_shape(xyz, segments, count, up_axis)
    height = lambda z: features3d.normalised_height(z, geometry.floor, geometry.ceiling)  # noqa: E731
    mean_verticality = features3d.segment_mean(segments, np.abs(geometry.normals[:, up_axis]), count)
    lab = features3d.segment_mean(segments, geometry.lab, count)
    columns = [
        ("verticality", shape["verticality"]),
        ("verticality", mean_verticality),
        ("height", height(shape["centroid"][:, up_axis])),
        ("extent_up", height(shape["up_min"])),
        ("extent_up", height(shape["up_max"])),
        ("colour", lab[:, 0] / 100.0),
        ("colour", lab[:, 1] / 100.0),
        ("colour", lab[:, 2] / 100.0),
        ("planarity", shape["planarity"]),
        ("size", np.log(shape["extent"][:, 1] + 0.02)),
        ("size", np.log(shape["extent"][:, 2] + 0.02)),
    ]
    features = np.stack([np.asarray(values, np.float64) for _, values in columns], axis=1)
    return features, shape["size"], [group for group, _ in columns]


def cluster_superpoints(
    features: np.ndarray, sizes: np.ndarray, groups: Sequence[str], config: BaselineConfig
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Dataset-level k-means of the pooled superpoints into ``num_classes`` classes.

    Args:
        features: raw features of every superpoint of every scene. [S, F].
        sizes: point count of each superpoint (k-means sample weight). [S].
        groups: the feature group of each column. [F].
        config: the baseline parameters.

    Returns:
        ``(class per superpoint in 0..num_classes-1 [S] int64, model)``
        (:func:`pointgs_stages.geometry.features3d.kmeans_of_feature_groups`).
    """
    return features3d.kmeans_of_feature_groups(
        features, sizes, groups, {**DEFAULT_FEATURE_WEIGHTS, **config.feature_weights}, config.num_classes,
        config.kmeans_init, config.seed,
    )  # fmt: skip


def segment_dataset(
    scenes: Iterable[tuple[np.ndarray, np.ndarray]], config: BaselineConfig, threads: int = 1
) -> tuple[list[tuple[np.ndarray, np.ndarray]], dict[str, np.ndarray]]:
    """The whole baseline on scenes given one after the other (a generator that reads one scene at a time holds
    one scene's points at a time).

    Args:
        scenes: ``(xyz [N_s, 3], rgb [N_s, 3] uint8)`` per scene (any iterable).
        config: the baseline parameters.
        threads: kd-tree threads.

    Returns:
        ``(per scene (pred [N_s] int32 in 0..K-1, superpoints [N_s] int32), model)``: the model is the grouping's
        (:func:`cluster_superpoints` or :func:`pointgs_stages.geometry.learned_grouping.learned_grouping`).
    """
    learned = config.grouping == "learned"
    if learned:  # torch only for the learned grouping (the default descriptors grouping runs without it)
        from pointgs_stages.geometry.learned_grouping import learned_grouping, scene_voxels
    with_features = not learned or config.learned.descriptor_weight > 0
    # the learned grouping's voxel inputs wait on disk, one scene's at a time in memory (group.learned.SceneVoxels);
    # the descriptors grouping keeps none
    spill = tempfile.TemporaryDirectory(prefix="pointgs-baseline-") if learned else nullcontext()
    with spill as spill_dir:
        # of each scene's geometry only its superpoints are kept: its voxels, normals and colours are GBs over
        # ScanNet val's 312 rooms
        superpoints_per_scene, counts, features, sizes, voxels = [], [], [], [], []
        groups: list[str] = []
        for index, (xyz, rgb) in enumerate(scenes):
            if len(xyz) == 0:
                raise ValueError(f"scene {index} has no points")
            geometry = scene_superpoints(xyz, rgb, config, threads)
            superpoints_per_scene.append(geometry.superpoint_of_point.astype(np.int32))
            counts.append(geometry.num_superpoints)
            if learned:
                voxels.append(scene_voxels(xyz, rgb, geometry.superpoint_of_point, geometry.num_superpoints,
                                           config.voxel_size, config.normal_k, config.up_axis, config.learned,
                                           spill_dir=Path(spill_dir)))  # fmt: skip
            if with_features:
                scene_features, scene_sizes, groups = superpoint_features(np.asarray(xyz, np.float64), geometry, config.up_axis)
                features.append(scene_features)
                sizes.append(scene_sizes)
        if not superpoints_per_scene:
            raise ValueError("no scene given")
        if learned:
            matrix = None
            if with_features:
                weights = {**DEFAULT_FEATURE_WEIGHTS, **config.feature_weights}
                matrix = features3d.feature_group_matrix(np.concatenate(features), np.concatenate(sizes), groups, weights)[0]
            per_scene, model = learned_grouping(voxels, config.num_classes, config.seed, config.learned, matrix)
        else:
            classes, model = cluster_superpoints(np.concatenate(features), np.concatenate(sizes), groups, config)
            per_scene = np.split(classes, np.cumsum(counts)[:-1])
    out = []
    for superpoints, scene_classes in zip(superpoints_per_scene, per_scene):
        out.append((scene_classes[superpoints].astype(np.int32), superpoints))
    return out, model


# ---------------------------------------------------------------------------------------------------------------
# stage


def run(config: BaselineConfig, threads: int, points: list[Path], classes: Path, model: Path) -> None:
    """Geometric + colour baseline: FH superpoints per scene, dataset-level k-means on handcrafted features."""
    start = time.perf_counter()
    if not points:
        raise InputError("no --points file given")
    names, sources = [], {}

    def scenes() -> Iterator[tuple[np.ndarray, np.ndarray]]:
        # one scene's points at a time: ScanNet val's 312 rooms hold ~45M points
        for path in points:
            scene, xyz, rgb = read_points(path)
            if scene in sources:
                raise InputError(f"{path}: scene {scene!r} given twice (also in {sources[scene]})")
            sources[scene] = path
            names.append(scene)
            yield xyz, rgb

    log.info("%d scene(s), K = %d", len(points), config.num_classes)
    results, checkpoint = segment_dataset(scenes(), config, threads)
    datasets = {}
    for scene, (pred, superpoints) in zip(names, results):
        datasets[f"scenes/{scene}/pred"] = pred
        datasets[f"scenes/{scene}/segments"] = superpoints
        log.info("scene %s: %d points, %d superpoints", scene, pred.size, int(superpoints.max()) + 1)
    write_h5(
        classes,
        "baseline",
        datasets,
        params=config_to_dict(config),
        attrs={"scenes": names, "num_classes": config.num_classes},
    )
    write_h5(model, "baseline", checkpoint, params=config_to_dict(config), attrs={"grouping": config.grouping})
    log.info("wrote %s in %.1f s", classes, time.perf_counter() - start)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m pointgs_stages.baseline``."""
    return run_stage(
        "baseline", run, BaselineConfig, inputs=["points"], outputs=["classes", "model"], multi=["points"], argv=argv
    )


if __name__ == "__main__":
    exit_process(main())

"""The group stage: every scene's segments in, K dataset-level classes and the grouping's checkpoint out."""

from __future__ import annotations

import logging
import sys
import tempfile
import time
from contextlib import nullcontext
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np

from pointgs_stages.cli import config_to_dict, run_stage
from pointgs_stages.errors import InputError
from pointgs_stages.geometry import features3d
from pointgs_stages.geometry.seams import merge_across_seams, part_of_segments
from pointgs_stages.geometry.superpoints import SuperpointParams, scene_superpoints
from pointgs_stages.geometry.surfaces import BOUNDARY_ROLES, whole_surfaces
from pointgs_stages.group.config import GroupConfig
from pointgs_stages.group.descriptors import group_segments, segment_descriptors
from pointgs_stages.geometry.learned_grouping import SceneVoxels, learned_grouping, scene_voxels
from pointgs_stages.io import read_h5, write_h5
from pointgs_stages.io.points import read_points

log = logging.getLogger("pointgs.group")


def compact_segments(segments: np.ndarray) -> tuple[np.ndarray, int]:
    """Maps raw segment ids (any integers; negatives all become one extra segment) to ``0..S-1``."""
    raw = np.asarray(segments, np.int64)
    raw = np.where(raw < 0, -1, raw)
    _, compact = np.unique(raw, return_inverse=True)
    return compact.reshape(-1), int(compact.max()) + 1 if compact.size else 0


def prepare_scene(
    xyz: np.ndarray, rgb: np.ndarray, compact: np.ndarray, count: int, config: GroupConfig,
    spill_dir: Path | None = None, point_part: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, SceneVoxels | None, tuple[np.ndarray, np.ndarray, list[str]] | None]:
    """What the grouping keeps of one scene: the units it names (the segments, those the seams between the
    scene's parts cut in two merged again when ``seams.enabled``, with the room's large planes whole when
    ``surfaces.enabled``) and their boundary roles, their voxels (``learned``; with the FH superpoints the network
    trains on when ``learned.train_on`` is ``superpoints``) and their handcrafted descriptors (``descriptors``, or
    ``learned`` with ``descriptor_weight`` above 0).

    Args:
        xyz: points. [N, 3].
        rgb: colours uint8. [N, 3].
        compact: compact segment id per point, ``0..count-1``. [N].
        count: segments S.
        config: the stage parameters.
        spill_dir: where the voxels' inputs are kept (:func:`pointgs_stages.geometry.learned_grouping.scene_voxels`); None
            keeps them in memory.
        point_part: the part of each point's segment (:func:`pointgs_stages.geometry.seams.part_of_segments`; -1
            for none); None: the scene's parts are not known, and nothing is merged across seams. [N] int.

    Returns:
        ``(unit per point [N] int64, boundary role per unit [U] int64 (an index into
        :data:`pointgs_stages.geometry.surfaces.BOUNDARY_ROLES`, -1 for none), voxels or None, (descriptors [U, F],
        point counts [U], group of each column [F]) or None)``.
    """
    learned = config.method == "learned"
    train_on_superpoints = learned and config.learned.train_on == "superpoints"
    merge_seams = config.seams.enabled and point_part is not None and count > 0
    geometry = None
    if config.surfaces.enabled or train_on_superpoints or merge_seams:
        params = SuperpointParams(voxel_size=config.voxel_size, normal_k=config.normal_k, up_axis=config.up_axis)
        geometry = scene_superpoints(xyz, rgb, params)
    if merge_seams:
        segment_part = np.full(count, -1, np.int64)
        segment_part[compact] = np.asarray(point_part, np.int64).reshape(-1)
        compact, count = merge_across_seams(compact, count, segment_part, geometry.voxel_of_point, geometry.voxel_cells,
                                            geometry.voxel_normals, config.seams)  # fmt: skip
    units, roles = compact, np.full(count, -1, np.int64)
    if config.surfaces.enabled and count:
        units, roles = whole_surfaces(compact, count, geometry, config.voxel_size, config.surfaces, config.up_axis)
    num_units = len(roles)
    voxels = descriptors = None
    if learned:
        train_segments = geometry.superpoint_of_point if train_on_superpoints else None
        voxels = scene_voxels(xyz, rgb, units, num_units, config.voxel_size, config.normal_k, config.up_axis,
                              config.learned, train_segments, spill_dir)  # fmt: skip
    if not learned or config.learned.descriptor_weight > 0:
        descriptors = segment_descriptors(xyz, rgb, units, config)
    return units, roles, voxels, descriptors


def group_dataset(
    scenes: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]], config: GroupConfig
) -> tuple[list[np.ndarray], list[np.ndarray], dict[str, np.ndarray]]:
    """The stage on scenes given one after the other.

    Each scene is reduced to its units' descriptors (or, for ``learned``, to its voxels) before the next is
    taken, so a generator that reads one scene at a time holds one scene's points at a time; the voxels' inputs
    are kept in a temporary folder (``TMPDIR``) until the grouping ends.

    Args:
        scenes: ``(xyz [N_s, 3], rgb [N_s, 3] uint8, segments [N_s] int, part of each point's segment [N_s] int or
            None)`` per scene (any iterable; :func:`read_scenes`).
        config: the stage parameters.

    Returns:
        ``(dataset-level class per point in 0..K-1 per scene [N_s] int32 each, the unit the grouping named per
        point per scene [N_s] int32 each, checkpoint)``: a unit is a segment (merged with its other half where a
        seam between the scene's parts cut it, :mod:`pointgs_stages.geometry.seams`) or one of the scene's whole
        surfaces (:func:`prepare_scene`); the checkpoint's arrays are those of :func:`group_segments`
        (``descriptors``) or of :func:`pointgs_stages.geometry.learned_grouping.learned_grouping` (``learned``).
    """
    # the voxels' inputs wait on disk (a scene's at a time in memory): at ScanNet val's 312 rooms they are GBs;
    # the descriptors grouping keeps no voxels, so it needs no folder
    spill = tempfile.TemporaryDirectory(prefix="pointgs-group-") if config.method == "learned" else nullcontext()
    with spill as spill_dir:
        spill_path = Path(spill_dir) if spill_dir else None
        units_per_scene, counts, roles, descriptors, sizes, voxels, groups = [], [], [], [], [], [], []
        for xyz, rgb, segments, point_part in scenes:
            compact, count = compact_segments(segments)
            prepared = prepare_scene(xyz, rgb, compact, count, config, spill_path, point_part)
            units, scene_roles, prepared_voxels, scene_descriptors = prepared
            units_per_scene.append(units.astype(np.int32))
            counts.append(len(scene_roles))
            roles.append(scene_roles)
            if prepared_voxels is not None:
                voxels.append(prepared_voxels)
            if scene_descriptors is not None:
                descriptors.append(scene_descriptors[0])
                sizes.append(scene_descriptors[1])
                groups = scene_descriptors[2]
        if not units_per_scene:
            raise InputError("no scene given to group")
        roles = np.concatenate(roles)
        log.info("%d scene(s), %d units (%s bound the room), K = %d", len(units_per_scene), sum(counts),
                 ", ".join(f"{np.sum(roles == r)} {name}" for r, name in enumerate(BOUNDARY_ROLES)), config.num_classes)  # fmt: skip
        # a boundary role is one class over the dataset: the k-means names the other units (geometry.kmeans_with_fixed,
        # the plain k-means when no unit has a role)
        if config.method == "learned":
            matrix = None
            if descriptors:
                matrix = features3d.feature_group_matrix(np.concatenate(descriptors), np.concatenate(sizes), groups, config.weights)[0]
            per_scene_classes, checkpoint = learned_grouping(voxels, config.num_classes, config.seed, config.learned, matrix,
                                                             roles)  # fmt: skip
        else:
            classes, checkpoint = group_segments(np.concatenate(descriptors), np.concatenate(sizes), groups, config, roles)
            per_scene_classes = np.split(classes, np.cumsum(counts)[:-1])
    predictions = [scene_classes[units].astype(np.int32) for scene_classes, units in zip(per_scene_classes, units_per_scene)]
    return predictions, units_per_scene, checkpoint


def read_scenes(
    points: list[Path], point_labels: list[Path], names: list[str], raw_segments: list[np.ndarray],
    warn_without_parts: bool = True,
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]]:
    """Reads ``(xyz, rgb, segments, part of each point's segment)`` one scene at a time, checking each pair;
    appends each scene's name and raw segment ids (int32, as the output keeps them) to ``names`` and
    ``raw_segments``. The parts come from the first segment id of each part in the labels' ``parts`` attribute
    (transfer's, and the projection ablation's); None where it is absent, with a warning unless
    ``warn_without_parts`` is False (the stage's when it merges nothing across seams anyway)."""
    seen: dict[str, Path] = {}
    for points_path, labels_path in zip(points, point_labels):
        scene, xyz, rgb = read_points(points_path)
        if scene in seen:
            raise InputError(f"{points_path}: scene {scene!r} given twice (also in {seen[scene]})")
        seen[scene] = points_path
        data, attrs = read_h5(labels_path, "transfer", ["segments"])
        segments = np.asarray(data["segments"]).reshape(-1)
        if len(segments) != len(xyz):
            raise InputError(f"{labels_path}: {len(segments)} segment ids but {points_path} holds {len(xyz)} points")
        parts = attrs.get("parts")
        try:
            offsets = [int(part["offset"]) for part in parts.values()] if isinstance(parts, dict) and parts else None
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{labels_path}: attribute 'parts' gives no integer 'offset' for every part") from None
        if offsets is None and warn_without_parts:
            log.warning("%s names no parts: nothing of %s is merged across the seams between parts", labels_path, scene)
        names.append(scene)
        raw_segments.append(segments.astype(np.int32))
        yield xyz, rgb, segments, None if offsets is None else part_of_segments(segments, offsets)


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
    scenes = read_scenes(points, point_labels, names, raw_segments, warn_without_parts=config.seams.enabled)
    predictions, units, checkpoint = group_dataset(scenes, config)
    datasets = {}
    for scene, pred, scene_units, segments in zip(names, predictions, units, raw_segments):
        datasets[f"scenes/{scene}/pred"] = pred
        datasets[f"scenes/{scene}/segments"] = segments
        if config.surfaces.enabled or config.seams.enabled:
            # what the grouping named: the segments merged across seams, with the room's planes whole (evaluate
            # reads the segments)
            datasets[f"scenes/{scene}/units"] = scene_units
        log.info("scene %s: %d points, %d segments, %d units -> %d classes", scene, len(pred),
                 compact_segments(segments)[1], compact_segments(scene_units)[1], len(np.unique(pred)))  # fmt: skip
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

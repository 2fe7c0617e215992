"""ScanNet v2 reader: the cleaned, decimated mesh's vertices are the points (the ScanNet benchmark convention).

Layout::

    root/scene0011_00/scene0011_00_vh_clean_2.ply          vertex x y z red green blue [alpha], face list
    root/scene0011_00/scene0011_00_vh_clean_2.labels.ply   same vertices with ``label`` = NYU40 id (optional)

NYU40 ids are mapped to the 20 benchmark classes (:data:`SCANNET20_NYU40_IDS` -> 0..19), all others to -1. A scene
without its labels file is read unlabelled (test split).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pointgs_stages.datasets.scene import (
    SCANNET20_CLASSES,
    SCANNET20_NYU40_IDS,
    Scene,
    check_points,
    remap_labels,
    require_properties,
)
from pointgs_stages.errors import InputError
from pointgs_stages.io.ply import read_ply

_NYU40_TO_SCANNET20 = np.full(41, -1, np.int32)
_NYU40_TO_SCANNET20[SCANNET20_NYU40_IDS] = np.arange(len(SCANNET20_NYU40_IDS), dtype=np.int32)


def nyu40_to_scannet20(nyu40: np.ndarray) -> np.ndarray:
    """Maps NYU40 ids to ScanNet-20 class ids 0..19 (everything else, including 0 and ids > 40, to -1). [N]."""
    nyu40 = np.asarray(nyu40, dtype=np.int64)
    valid = (nyu40 >= 0) & (nyu40 <= 40)
    return np.where(valid, _NYU40_TO_SCANNET20[np.where(valid, nyu40, 0)], -1).astype(np.int32)


def read_scannet_scene(root: Path, scene_id: str, class_names: list[str]) -> Scene:
    """Reads a ScanNet scene's mesh vertices, colours and (when present) labels.

    Args:
        root: folder holding the scene folders.
        scene_id: e.g. ``scene0011_00``.
        class_names: the class list labels index into (ScanNet-20 classes are matched by name).
    """
    folder = Path(root) / scene_id
    mesh_path = folder / f"{scene_id}_vh_clean_2.ply"
    labels_path = folder / f"{scene_id}_vh_clean_2.labels.ply"
    if not mesh_path.is_file():
        raise InputError(f"{mesh_path}: ScanNet mesh of scene {scene_id!r} not found")
    vertices = read_ply(mesh_path)
    require_properties(vertices, ["x", "y", "z", "red", "green", "blue"], mesh_path)
    if len(vertices) == 0:
        raise InputError(f"{mesh_path}: mesh has no vertices")
    xyz = np.stack([vertices[c] for c in "xyz"], axis=1)
    rgb = np.stack([vertices[c] for c in ("red", "green", "blue")], axis=1)
    xyz, rgb = check_points(xyz, rgb, str(mesh_path))
    labels = None
    if labels_path.exists():
        labelled = read_ply(labels_path)
        require_properties(labelled, ["label"], labels_path)
        if len(labelled) != len(vertices):
            raise InputError(
                f"{labels_path}: {len(labelled)} vertices, but the mesh {mesh_path.name} has {len(vertices)}"
            )
        labels = remap_labels(nyu40_to_scannet20(labelled["label"]), SCANNET20_CLASSES, class_names, str(labels_path))
    return Scene(xyz, rgb, labels, list(class_names), str(mesh_path))

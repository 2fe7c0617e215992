"""A user's own point clouds: one PLY per scene, ``root/<scene>.ply`` (binary either endianness, or ASCII).

Required vertex properties: ``x y z red green blue`` (integer colours 0..255; float colours are accepted in 0..1
and scaled). An optional integer property (``label`` by default) holds class ids into the configured class list,
negative = ignore. Other elements (faces) are ignored.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pointgs_stages.datasets.scene import Scene, check_points, require_properties
from pointgs_stages.errors import InputError
from pointgs_stages.io.ply import read_ply


def read_ply_scene(root: Path, scene_id: str, class_names: list[str], label_property: str = "label") -> Scene:
    """Reads ``root/<scene_id>.ply``.

    Args:
        root: folder of ``.ply`` files.
        scene_id: the file stem.
        class_names: the classes the label property's ids refer to.
        label_property: name of the integer per-vertex class id property; absent -> unlabelled scene.
    """
    path = Path(root) / f"{scene_id}.ply"
    if not path.is_file():
        matches = [p for p in Path(root).glob(f"{scene_id}.*") if p.suffix.lower() == ".ply"]
        if not matches:
            raise InputError(f"{path}: PLY of scene {scene_id!r} not found")
        path = matches[0]
    vertices = read_ply(path)
    require_properties(vertices, ["x", "y", "z", "red", "green", "blue"], path)
    if len(vertices) == 0:
        raise InputError(f"{path}: PLY has no vertices")
    xyz = np.stack([vertices[c] for c in "xyz"], axis=1)
    rgb = np.stack([vertices[c] for c in ("red", "green", "blue")], axis=1)
    if np.issubdtype(rgb.dtype, np.floating) and np.all(np.isfinite(rgb)) and rgb.size and rgb.max() <= 1.0:
        rgb = rgb * 255.0
    xyz, rgb = check_points(xyz, rgb, str(path))
    labels = None
    if label_property in vertices.dtype.names:
        raw = vertices[label_property]
        if not np.issubdtype(raw.dtype, np.integer):
            if not np.all(np.isfinite(raw)) or np.any(raw != np.round(raw)):
                raise InputError(f"{path}: property {label_property!r} must hold integer class ids")
        raw = raw.astype(np.int64)
        too_big = raw >= len(class_names)
        if too_big.any():
            raise InputError(
                f"{path}: {label_property} {int(raw[np.argmax(too_big)])} of vertex {int(np.argmax(too_big))} is not "
                f"a class id 0..{len(class_names) - 1} of class_names {class_names}"
            )
        labels = np.where(raw < 0, -1, raw).astype(np.int32)
    return Scene(xyz, rgb, labels, list(class_names), str(path))

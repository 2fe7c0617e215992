"""What every dataset reader shares: the :class:`Scene` record, the benchmark class lists, and the checks and
label remapping the readers apply (no reader is imported here, so the readers and the registry in
:mod:`pointgs_stages.datasets` both import from this module).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pointgs_stages.errors import InputError

S3DIS_CLASSES: list[str] = [
    "ceiling", "floor", "wall", "beam", "column", "window", "door", "table", "chair", "sofa", "bookcase", "board",
    "clutter",
]  # fmt: skip
SCANNET20_CLASSES: list[str] = [
    "wall", "floor", "cabinet", "bed", "chair", "sofa", "table", "door", "window", "bookshelf", "picture", "counter",
    "desk", "curtain", "refrigerator", "shower-curtain", "toilet", "sink", "bathtub", "otherfurniture",
]  # fmt: skip
#: The class sets a dataset names by ``classes:`` (config/datasets/*.yaml; workflow/schemas/dataset.schema.yaml).
CLASS_SETS: dict[str, list[str]] = {"s3dis": S3DIS_CLASSES, "scannet20": SCANNET20_CLASSES}
#: NYU40 ids of the ScanNet-20 benchmark classes, in the order of :data:`SCANNET20_CLASSES`.
SCANNET20_NYU40_IDS: list[int] = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 14, 16, 24, 28, 33, 34, 36, 39]


@dataclass
class Scene:
    """One point cloud with optional per-point class labels.

    Attributes:
        xyz: point positions in metres. [N, 3] float32.
        rgb: colours. [N, 3] uint8.
        labels: class id per point (index into ``class_names``, -1 = ignore), or None for an unlabelled scene.
            [N] int32.
        class_names: the dataset's classes, in class-id order.
        source: the file or folder the scene was read from.
    """

    xyz: np.ndarray
    rgb: np.ndarray
    labels: np.ndarray | None
    class_names: list[str]
    source: str

    def __len__(self) -> int:
        return len(self.xyz)


def remap_labels(labels: np.ndarray, source_classes: list[str], class_names: list[str], source: str) -> np.ndarray:
    """Re-expresses class ids given in ``source_classes`` order in ``class_names`` order, by class name.

    Args:
        labels: class ids into ``source_classes``, -1 = ignore. [N].
        source_classes: the class list the ids refer to.
        class_names: the target class list.
        source: the file named in errors.

    Returns:
        Class ids into ``class_names`` (-1 kept). [N] int32.

    Raises:
        InputError: a class that occurs in ``labels`` has no entry in ``class_names``.
    """
    labels = np.asarray(labels)
    if list(source_classes) == list(class_names):
        return labels.astype(np.int32)
    lookup = np.full(len(source_classes) + 1, -1, np.int32)  # last entry serves label -1
    present = np.unique(labels[labels >= 0])
    for i in present:
        name = source_classes[int(i)]
        if name not in class_names:
            raise InputError(f"{source}: class {name!r} occurs in the data but is not in class_names {class_names}")
        lookup[int(i)] = class_names.index(name)
    return lookup[np.where(labels >= 0, labels, len(source_classes))].astype(np.int32)


def check_points(xyz: np.ndarray, rgb: np.ndarray, source: str) -> tuple[np.ndarray, np.ndarray]:
    """Validates coordinates (finite) and colours (0..255) and returns them as float32 / uint8.

    Args:
        xyz: positions. [N, 3].
        rgb: colours in 0..255 (any numeric dtype). [N, 3].
        source: the file named in errors.

    Raises:
        InputError: NaN/inf coordinates or colours outside 0..255, with the first offending point's index.
    """
    xyz = np.asarray(xyz)
    rgb = np.asarray(rgb)
    bad = ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        raise InputError(f"{source}: {int(bad.sum())} points have NaN/inf coordinates (first: point {np.argmax(bad)})")
    bad = ~((rgb >= 0) & (rgb <= 255)).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(f"{source}: colour {rgb[i].tolist()} of point {i} is outside 0..255")
    if rgb.dtype != np.uint8:
        rgb = np.rint(rgb).astype(np.uint8)
    return xyz.astype(np.float32), rgb


def require_properties(vertices: np.ndarray, names: list[str], path: Path) -> None:
    """Raises InputError naming ``path`` when a vertex property is missing."""
    have = list(vertices.dtype.names or ())
    missing = [n for n in names if n not in have]
    if missing:
        raise InputError(f"{path}: PLY vertex element lacks properties {missing} (has {have})")

"""Dataset readers: every supported on-disk layout becomes one :class:`Scene` (points, colours, class labels).

Formats (the ``format`` argument of :func:`discover_scenes` and :func:`read_scene`):

* ``s3dis``: Stanford3dDataset_v1.2[_Aligned_Version], ``root/Area_X/<room>/Annotations/<class>_<i>.txt``;
  scene id ``<area>_<room>`` (``Area_5_conferenceRoom_1``). The synthetic ``demo`` dataset uses this layout too.
* ``s3dis_npy``: the common preprocessed layout ``root/Area_X/<room>/{coord,color,segment}.npy``; same scene ids.
* ``scannet``: ScanNet v2 scans, ``root/<scene>/<scene>_vh_clean_2.ply`` (+ ``_vh_clean_2.labels.ply``, NYU40 ids
  mapped to the 20 benchmark classes).
* ``ply``: a user's own point clouds, one ``root/<scene>.ply`` per scene (x y z red green blue, optional integer
  class id property).
"""

from __future__ import annotations

import fnmatch
import os
import re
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
#: NYU40 ids of the ScanNet-20 benchmark classes, in the order of :data:`SCANNET20_CLASSES`.
SCANNET20_NYU40_IDS: list[int] = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 14, 16, 24, 28, 33, 34, 36, 39]

FORMATS = ("s3dis", "s3dis_npy", "scannet", "ply")

#: The class list a format's labels are written in, used when the caller gives none.
DEFAULT_CLASSES: dict[str, list[str]] = {
    "s3dis": S3DIS_CLASSES, "s3dis_npy": S3DIS_CLASSES, "scannet": SCANNET20_CLASSES, "ply": S3DIS_CLASSES,
}  # fmt: skip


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


def _check_format(fmt: str) -> None:
    if fmt not in FORMATS:
        raise InputError(f"unknown dataset format {fmt!r}; known formats: {list(FORMATS)}")


def _check_root(root: Path) -> None:
    if not root.is_dir():
        raise InputError(f"{root}: dataset root folder not found")


_AREA = re.compile(r"^Area_\d+$")


def _list_scene_ids(fmt: str, root: Path) -> list[str]:
    """All scene ids under ``root`` (directory listing and stat calls only; nothing is parsed)."""
    ids = []
    if fmt in ("s3dis", "s3dis_npy"):
        marker = "Annotations" if fmt == "s3dis" else "coord.npy"
        for area in sorted(os.scandir(root), key=lambda e: e.name):
            if not (area.is_dir() and _AREA.match(area.name)):
                continue
            for room in sorted(os.scandir(area.path), key=lambda e: e.name):
                if room.is_dir() and os.path.exists(os.path.join(room.path, marker)):
                    ids.append(f"{area.name}_{room.name}")
    elif fmt == "scannet":
        for entry in sorted(os.scandir(root), key=lambda e: e.name):
            if entry.is_dir() and os.path.isfile(os.path.join(entry.path, f"{entry.name}_vh_clean_2.ply")):
                ids.append(entry.name)
    else:
        ids = sorted(p.stem for p in root.iterdir() if p.suffix.lower() == ".ply" and p.is_file())
    return ids


def discover_scenes(fmt: str, root: str | os.PathLike, scenes: str | list[str] | None = None) -> list[str]:
    """Lists the scene ids to process, quickly (directory listing only), for the workflow's parse time.

    Args:
        fmt: dataset format (see the module docstring).
        root: dataset root folder.
        scenes: explicit scene ids (kept in the given order), a glob pattern on scene ids (``"Area_5_*"``), for
            ``scannet`` the path of a split file with one scene id per line (``scannetv2_val.txt``, absolute or
            relative to the working directory or to ``root``), or None / ``"*"`` for every scene.

    Returns:
        Scene ids.

    Raises:
        InputError: unknown format, missing root, a listed scene that does not exist, or nothing matches; the
            message names the root.
    """
    _check_format(fmt)
    root = Path(root)
    _check_root(root)
    available = _list_scene_ids(fmt, root)
    if scenes is None:
        scenes = "*"
    if isinstance(scenes, str):
        split = _split_file(fmt, root, scenes)
        if split is not None:
            scenes = _read_split(split)
        else:
            chosen = [s for s in available if fnmatch.fnmatchcase(s, scenes)]
            if not chosen:
                raise InputError(
                    f"{root}: no {fmt} scene matches {scenes!r} ({len(available)} scenes found"
                    + (f", e.g. {available[:3]})" if available else ")")
                )
            return chosen
    scenes = [str(s) for s in scenes]
    if not scenes:
        raise InputError(f"{root}: empty list of scenes")
    known = set(available)
    missing = [s for s in scenes if s not in known]
    if missing:
        raise InputError(
            f"{root}: {len(missing)} requested {fmt} scene(s) not found: {missing[:5]}"
            + (f" ({len(available)} scenes found, e.g. {available[:3]})" if available else " (no scenes found)")
        )
    return scenes


def _split_file(fmt: str, root: Path, scenes: str) -> Path | None:
    if fmt != "scannet" or not scenes.endswith(".txt"):
        return None
    for candidate in (Path(scenes), root / scenes):
        if candidate.is_file():
            return candidate
    raise InputError(f"{scenes}: ScanNet split file not found (looked in the working directory and in {root})")


def _read_split(path: Path) -> list[str]:
    ids = [line.strip() for line in path.read_text().splitlines()]
    ids = [s for s in ids if s and not s.startswith("#")]
    if not ids:
        raise InputError(f"{path}: split file lists no scenes")
    return ids


def read_scene(fmt: str, root: str | os.PathLike, scene_id: str, class_names: list[str] | None = None, **options):
    """Reads one scene.

    Args:
        fmt: dataset format (see the module docstring).
        root: dataset root folder.
        scene_id: a scene id as :func:`discover_scenes` returns it.
        class_names: the classes labels are expressed in; None takes the format's own list
            (:data:`DEFAULT_CLASSES`). Source classes are matched by name, so a class present in the data but
            absent here is an error.
        **options: format-specific options (``label_property`` for ``ply``).

    Returns:
        The :class:`Scene`.

    Raises:
        InputError: the scene's files are missing or malformed; the message names the file (and line).
    """
    _check_format(fmt)
    root = Path(root)
    _check_root(root)
    names = list(DEFAULT_CLASSES[fmt] if class_names is None else class_names)
    if len(set(names)) != len(names) or not names:
        raise InputError(f"class_names must be a non-empty list of distinct names, got {names}")
    if fmt == "s3dis":
        from pointgs_stages.datasets.s3dis import read_s3dis_room

        scene = read_s3dis_room(root, scene_id, names)
    elif fmt == "s3dis_npy":
        from pointgs_stages.datasets.s3dis import read_s3dis_npy_room

        scene = read_s3dis_npy_room(root, scene_id, names)
    elif fmt == "scannet":
        from pointgs_stages.datasets.scannet import read_scannet_scene

        scene = read_scannet_scene(root, scene_id, names)
    else:
        from pointgs_stages.datasets.plyfile import read_ply_scene

        scene = read_ply_scene(root, scene_id, names, **options)
    if len(scene) == 0:
        raise InputError(f"{scene.source}: scene {scene_id!r} has no points")
    return scene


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


__all__ = [
    "S3DIS_CLASSES", "SCANNET20_CLASSES", "SCANNET20_NYU40_IDS", "DEFAULT_CLASSES", "FORMATS", "Scene",
    "discover_scenes", "read_scene", "remap_labels", "check_points",
]  # fmt: skip

"""Dataset readers: every supported on-disk layout becomes one :class:`Scene` (points, colours, class labels).

Formats (the ``format`` argument of :func:`discover_scenes` and :func:`read_scene`):

* ``s3dis``: Stanford3dDataset_v1.2[_Aligned_Version], ``root/Area_X/<room>/Annotations/<class>_<i>.txt``;
  scene id ``<area>_<room>`` (``Area_5_conferenceRoom_1``). The synthetic ``demo`` dataset uses this layout too.
* ``s3dis_npy``: the common preprocessed layout ``root/Area_X/<room>/{coord,color,segment}.npy``; same scene ids.
* ``scannet``: ScanNet v2 scans, ``root/<scene>/<scene>_vh_clean_2.ply`` (+ ``_vh_clean_2.labels.ply``, NYU40 ids
  mapped to the 20 benchmark classes).
* ``ply``: a user's own point clouds, one ``root/<scene>.ply`` per scene (x y z red green blue, optional integer
  class id property).

This module is the registry (:func:`discover_scenes`, :func:`read_scene`); what the readers share (:class:`Scene`,
the class lists, :func:`check_points`, :func:`remap_labels`) lives in :mod:`pointgs_stages.datasets.scene` and is
re-exported here. Readers: :mod:`~pointgs_stages.datasets.s3dis`, :mod:`~pointgs_stages.datasets.scannet`,
:mod:`~pointgs_stages.datasets.plyfile`; the ``demo`` generator: :mod:`pointgs_stages.datasets.synthetic`.
"""

from __future__ import annotations

import fnmatch
import os
import re
from pathlib import Path

from pointgs_stages.datasets.scene import (
    S3DIS_CLASSES,
    SCANNET20_CLASSES,
    SCANNET20_NYU40_IDS,
    Scene,
    check_points,
    remap_labels,
)
from pointgs_stages.errors import InputError

FORMATS = ("s3dis", "s3dis_npy", "scannet", "ply")

#: The class list a format's labels are written in, used when the caller gives none.
DEFAULT_CLASSES: dict[str, list[str]] = {
    "s3dis": S3DIS_CLASSES, "s3dis_npy": S3DIS_CLASSES, "scannet": SCANNET20_CLASSES, "ply": S3DIS_CLASSES,
}  # fmt: skip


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


__all__ = [
    "S3DIS_CLASSES", "SCANNET20_CLASSES", "SCANNET20_NYU40_IDS", "DEFAULT_CLASSES", "FORMATS", "Scene",
    "discover_scenes", "read_scene", "remap_labels", "check_points",
]  # fmt: skip

"""The synthetic dataset generator: presets, room sizes, rooms and the atomic writer of the dataset, and the
``python -m pointgs_stages.datasets.synthetic`` entry (:class:`SyntheticConfig`, :func:`run`, :func:`main`).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pointgs_stages.datasets.scene import S3DIS_CLASSES
from pointgs_stages.datasets.synthetic.room import _Room
from pointgs_stages.datasets.synthetic.text_format import _format_points
from pointgs_stages.errors import ConfigError

log = logging.getLogger("pointgs.synthetic")

GENERATOR_VERSION = 1
#: The fewest points a room may have, so that every class gets points (workflow/schemas/dataset.schema.yaml's
#: ``synthetic.points_per_room`` minimum; tests/test_synthetic.py ties the two).
MIN_POINTS_PER_ROOM = 3000

#: Per preset: number of rooms, points per room, and room size ranges in metres (length, width, height).
PRESETS: dict[str, dict] = {
    "default": {"rooms": 3, "points_per_room": 100_000, "length": (4.0, 7.0), "width": (3.0, 6.0),
                "height": (2.7, 3.3), "long_room": (7.2, 9.0)},
    "tiny": {"rooms": 1, "points_per_room": 10_000, "length": (4.0, 4.6), "width": (3.0, 3.5),
             "height": (2.7, 2.9), "long_room": None},
}  # fmt: skip


@dataclass
class SyntheticConfig:
    """Parameters of the synthetic dataset.

    Attributes:
        rooms: number of rooms; None takes the preset's (default 3, tiny 1).
        seed: random seed; the same seed gives byte-identical files.
        points_per_room: exact number of points in each room; None takes the preset's (default 100,000, tiny
            10,000). At least 3,000 so that every class gets points.
        preset: ``default`` (rooms 4-9 m long, the first longer than 7 m) or ``tiny`` (one smaller room).
    """

    rooms: int | None = None
    seed: int = 0
    points_per_room: int | None = None
    preset: str = "default"


def _preset(preset: str) -> dict:
    if preset not in PRESETS:
        raise ConfigError(f"config key synthetic.preset: {preset!r} is not one of {sorted(PRESETS)}")
    return PRESETS[preset]


def scene_ids(rooms: int | None = None, preset: str = "default") -> list[str]:
    """The scene ids a dataset will have, without generating it (for the workflow's parse time).

    Args:
        rooms: number of rooms; None takes the preset's.
        preset: ``default`` or ``tiny``.
    """
    count = _preset(preset)["rooms"] if rooms is None else rooms
    return [f"Area_1_room_{i}" for i in range(count)]


def room_size(preset: str, seed: int, index: int) -> tuple[float, float, float]:
    """The size (length, width, height) in metres of room ``index``; the first default room is longer than 7 m."""
    spec = _preset(preset)
    rng = np.random.default_rng([seed, index, 1])
    length_range = spec["long_room"] if index == 0 and spec["long_room"] else spec["length"]
    length = rng.uniform(*length_range)
    width = rng.uniform(spec["width"][0], min(spec["width"][1], length))
    height = rng.uniform(*spec["height"])
    return round(float(length), 3), round(float(width), 3), round(float(height), 3)


def generate_room(preset: str, seed: int, index: int, points: int) -> tuple[dict, list[tuple[str, np.ndarray]]]:
    """Builds and samples one room.

    Args:
        preset: ``default`` or ``tiny``.
        seed: dataset seed.
        index: room index (the room depends only on ``preset``, ``seed`` and ``index``).
        points: exact number of points.

    Returns:
        ``(info, files)``: the room's manifest entry (room coordinates; see :func:`generate_dataset`) and, per
        instance, ``(file name, [n, 6] array x y z r g b)`` in room coordinates.
    """
    size = room_size(preset, seed, index)
    room = _Room(np.random.default_rng([seed, index, 2]), size, tiny=preset == "tiny")
    room.build()
    xyz, rgb, instance = room.sample(points)
    files, counters, instances = [], {}, []
    order = np.argsort(instance, kind="stable")
    bounds = np.searchsorted(instance[order], np.arange(len(room.instances) + 1))
    class_points = {name: 0 for name in S3DIS_CLASSES}
    for i, meta in enumerate(room.instances):
        index_of_instance = order[bounds[i] : bounds[i + 1]]
        if len(index_of_instance) == 0:
            continue
        name = meta["class"]
        counters[name] = counters.get(name, 0) + 1
        file_name = f"{name}_{counters[name]}.txt"
        table = np.concatenate([xyz[index_of_instance], rgb[index_of_instance].astype(float)], axis=1)
        files.append((file_name, table))
        class_points[name] += len(index_of_instance)
        instances.append({"file": file_name, **meta, "points": int(len(index_of_instance))})
    missing = [name for name, n in class_points.items() if n < 10]
    if missing:  # the layout places every class; a failure here is a generator bug
        raise RuntimeError(f"synthetic room {index} (seed {seed}) has no points of {missing}")
    info = {"size": list(size), "points": int(points), "class_points": class_points, "instances": instances}
    return info, files



def generate_dataset(
    root: str | os.PathLike,
    rooms: int | None = None,
    seed: int = 0,
    points_per_room: int | None = None,
    preset: str = "default",
) -> dict:
    """Writes the synthetic dataset (S3DIS layout + ``manifest.json``) into ``root``, atomically.

    Everything is written into a temporary sibling folder first; the rooms' ``Area_1`` folder then replaces any
    previous one in ``root``, and ``manifest.json`` is moved in last, so a complete manifest means a complete
    dataset. Other files in ``root`` are left alone.

    Args:
        root: destination folder.
        rooms: number of rooms; None takes the preset's.
        seed: random seed.
        points_per_room: exact points per room; None takes the preset's.
        preset: ``default`` or ``tiny``.

    Returns:
        The manifest (also written to ``root/manifest.json``): ``rooms`` (scene id, folder, origin of the room in
        the Area frame, size, point counts per class, instances with their walls, wall planes in the Area frame),
        ``classes``, ``seed``, ``preset``, ``points_per_room``.
    """
    spec = _preset(preset)
    rooms = spec["rooms"] if rooms is None else rooms
    points_per_room = spec["points_per_room"] if points_per_room is None else points_per_room
    if isinstance(rooms, bool) or not isinstance(rooms, int) or rooms < 1:
        raise ConfigError(f"config key synthetic.rooms: must be a positive integer, got {rooms!r}")
    if isinstance(points_per_room, bool) or not isinstance(points_per_room, int) or points_per_room < MIN_POINTS_PER_ROOM:
        raise ConfigError(
            f"config key synthetic.points_per_room: must be an integer >= {MIN_POINTS_PER_ROOM}, got {points_per_room!r}"
        )
    root = Path(root)
    root.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    tmp = root.parent / f".{root.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    manifest = {
        "generator": "pointgs_stages.datasets.synthetic", "generator_version": GENERATOR_VERSION, "format": "s3dis",
        "preset": preset, "seed": seed, "points_per_room": points_per_room, "classes": list(S3DIS_CLASSES),
        "scenes": [], "rooms": [],
    }  # fmt: skip
    try:
        origin_x = 0.0
        for index in range(rooms):
            info, files = generate_room(preset, seed, index, points_per_room)
            origin = np.array([origin_x, 0.0, 0.0])
            origin_x = round(origin_x + info["size"][0] + 0.3, 3)  # rooms side by side in the Area, like S3DIS
            folder = tmp / "Area_1" / f"room_{index}" / "Annotations"
            folder.mkdir(parents=True)
            for file_name, table in files:
                (folder / file_name).write_bytes(_format_points(table, origin))
            for instance in info["instances"]:
                if "plane_point" in instance:
                    instance["plane_point"] = (np.asarray(instance["plane_point"]) + origin).round(6).tolist()
            scene = f"Area_1_room_{index}"
            manifest["scenes"].append(scene)
            manifest["rooms"].append({"scene": scene, "path": f"Area_1/room_{index}", "origin": origin.tolist(),
                                      **info})  # fmt: skip
            log.info("room %s: %.2f x %.2f x %.2f m, %d points, %d instances", scene, *info["size"],
                     info["points"], len(info["instances"]))  # fmt: skip
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
        root.mkdir(parents=True, exist_ok=True)
        (root / "manifest.json").unlink(missing_ok=True)
        old = root / f".Area_1.old-{os.getpid()}"
        if (root / "Area_1").exists():
            os.replace(root / "Area_1", old)
        os.replace(tmp / "Area_1", root / "Area_1")
        os.replace(tmp / "manifest.json", root / "manifest.json")
        if old.exists():
            shutil.rmtree(old)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    log.info("synthetic dataset %s: %d rooms x %d points in %.1f s", root, rooms, points_per_room,
             time.perf_counter() - start)  # fmt: skip
    return manifest


def run(config: SyntheticConfig, threads: int, manifest: Path) -> None:
    """Generates the synthetic dataset into the folder of ``manifest``."""
    generate_dataset(manifest.parent, config.rooms, config.seed, config.points_per_room, config.preset)


def main(argv=None) -> int:
    from pointgs_stages.cli import run_stage

    return run_stage("synthetic", run, SyntheticConfig, inputs=[], outputs=["manifest"], argv=argv)

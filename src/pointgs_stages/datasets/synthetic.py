"""Procedural indoor rooms in the S3DIS on-disk layout: the embedded ``demo`` dataset.

Each room is an axis-aligned box (z up, floor at z = 0) furnished with every S3DIS class: floor, ceiling, four walls
with doors and windows (separate instances in the wall plane) and boards hung flat on them (less than 1 cm in front
of the wall, another colour: the paper's motivating hard case), beams under the ceiling, columns in corners, tables
(top + legs) with chairs (seat, back, legs) around them, a sofa and bookcases (with shelves and books) against the
walls, and clutter on the tables and on the floor.

Points are sampled uniformly on visible surfaces only (area-proportional): surfaces inside or touching another solid
(the floor under a sofa, the wall behind a bookcase or board, the table top under a laptop) and faces pressed
against the room's shell or facing the floor are removed, then exactly ``points_per_room`` points are drawn.
Positions get scanner-like noise (4 mm along the normal, 1.5 mm isotropic); colours get texture (floor and ceiling
tiles, wood grain, board frames, window mullions), shading from a light under the ceiling, and noise.

Output (``root/Area_1/room_<i>/Annotations/<class>_<j>.txt``, lines ``x y z r g b`` in metres and 0-255) is read by
the ``s3dis`` reader with scene ids ``Area_1_room_<i>``; ``root/manifest.json`` lists rooms, sizes, wall planes,
instances, classes, seed, preset and point counts. Everything is deterministic given the seed: room ``i`` depends
only on ``(seed, i, preset)``, and the files are byte-identical across runs.

CLI::

    python -m pointgs_stages.datasets.synthetic --manifest data/demo/manifest.json \\
        --config '{"rooms": 3, "seed": 0, "points_per_room": 100000, "preset": "default"}'
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pointgs_stages.datasets import S3DIS_CLASSES
from pointgs_stages.errors import ConfigError

log = logging.getLogger("pointgs.synthetic")

GENERATOR_VERSION = 1

#: Per preset: number of rooms, points per room, and room size ranges in metres (length, width, height).
PRESETS: dict[str, dict] = {
    "default": {"rooms": 3, "points_per_room": 100_000, "length": (4.0, 7.0), "width": (3.0, 6.0),
                "height": (2.7, 3.3), "long_room": (7.2, 9.0)},
    "tiny": {"rooms": 1, "points_per_room": 10_000, "length": (4.0, 4.6), "width": (3.0, 3.5),
             "height": (2.7, 2.9), "long_room": None},
}  # fmt: skip

NORMAL_NOISE_M = 0.004  # scanner range noise, along the surface normal
ISOTROPIC_NOISE_M = 0.0015
CONTACT_EPS_M = 0.008  # a surface this close to another solid counts as touching it (hidden)
SHELL_CULL_M = 0.015  # furniture faces this close to the floor, ceiling or a wall are pressed against it
BOARD_OFFSET_M = 0.006  # boards stand this far in front of their wall (< 1 cm: same plane as the wall)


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


# --------------------------------------------------------------------------------------------------- geometry


@dataclass
class _Surface:
    """A sampled surface: ``rect`` (origin + a*u + b*v, normal u x v), ``cyl`` (side) or ``disk`` (top, facing +z)."""

    kind: str
    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    instance: int
    owner: int  # the occluder this surface bounds (never hidden by it); -1 for none
    colour: np.ndarray
    pattern: tuple = ()
    cull: bool = True  # hidden where pressed against the room shell

    def area(self) -> float:
        if self.kind == "rect":
            return float(np.linalg.norm(_cross(self.u, self.v)))
        radius, height = float(self.u[0]), float(self.u[1])
        return 2 * math.pi * radius * height if self.kind == "cyl" else math.pi * radius**2

    def sample(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Uniform points on the surface: positions [n, 3], normals [n, 3], local coordinates in metres [n, 2]."""
        a, b = rng.random(n), rng.random(n)
        if self.kind == "rect":
            points = self.origin + a[:, None] * self.u + b[:, None] * self.v
            normal = _cross(self.u, self.v)
            normals = np.broadcast_to(normal / np.linalg.norm(normal), (n, 3))
            local = np.stack([a * np.linalg.norm(self.u), b * np.linalg.norm(self.v)], axis=1)
            return points, normals, local
        radius, height = float(self.u[0]), float(self.u[1])
        theta = 2 * math.pi * a
        if self.kind == "cyl":
            normals = np.stack([np.cos(theta), np.sin(theta), np.zeros(n)], axis=1)
            points = self.origin + radius * normals + (b * height)[:, None] * np.array([0.0, 0.0, 1.0])
            return points, normals, np.stack([theta * radius, b * height], axis=1)
        r = radius * np.sqrt(b)
        offsets = np.stack([r * np.cos(theta), r * np.sin(theta), np.zeros(n)], axis=1)
        return self.origin + offsets, np.broadcast_to(np.array([0.0, 0.0, 1.0]), (n, 3)), offsets[:, :2]


    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned 3D bounds (lo, hi) of the surface."""
        if self.kind == "rect":
            corners = self.origin + np.array([[0, 0], [1, 0], [0, 1], [1, 1]], float) @ np.stack([self.u, self.v])
            return corners.min(axis=0), corners.max(axis=0)
        radius, height = float(self.u[0]), float(self.u[1])
        top = height if self.kind == "cyl" else 0.0
        return self.origin - [radius, radius, 0.0], self.origin + [radius, radius, top]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross is slow on single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@dataclass
class _Box:
    """An oriented solid box that hides other surfaces inside it (yaw about z)."""

    centre: np.ndarray
    half: np.ndarray
    yaw: float

    def axes(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])

    def contains(self, points: np.ndarray, eps: float) -> np.ndarray:
        local = np.abs((points - self.centre) @ self.axes().T)
        return np.all(local < self.half + eps, axis=1)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned 3D bounds (lo, hi)."""
        extent = np.abs(self.axes()).T @ self.half
        return self.centre - extent, self.centre + extent

    def footprint(self) -> tuple[float, float, float, float]:
        """Axis-aligned 2D bounds (xmin, ymin, xmax, ymax)."""
        ax = self.axes()
        ext = np.abs(ax[0, :2]) * self.half[0] + np.abs(ax[1, :2]) * self.half[1]
        return (self.centre[0] - ext[0], self.centre[1] - ext[1], self.centre[0] + ext[0], self.centre[1] + ext[1])


def _overlap(a, b, margin: float = 0.0) -> bool:
    return a[0] < b[2] + margin and b[0] < a[2] + margin and a[1] < b[3] + margin and b[1] < a[3] + margin


def _jitter(rng: np.random.Generator, colour, spread: float = 8.0) -> np.ndarray:
    return np.clip(np.asarray(colour, float) + rng.normal(0, spread, 3), 0, 255)


# palettes (RGB 0-255) of real indoor materials
_WALL = [(196, 188, 170), (176, 182, 186), (205, 196, 178), (186, 178, 160), (170, 175, 160)]
_FLOOR = [(96, 100, 112), (128, 118, 104), (150, 140, 120), (84, 92, 100), (118, 100, 84)]
_CEILING = [(214, 214, 208), (222, 220, 212), (204, 206, 204)]
_WOOD = [(168, 122, 80), (140, 96, 60), (186, 150, 108), (96, 70, 50), (204, 198, 186)]
_CHAIR = [(42, 42, 48), (52, 70, 128), (138, 44, 42), (92, 92, 98), (40, 90, 80)]
_SOFA = [(120, 62, 52), (62, 82, 112), (140, 132, 112), (72, 92, 72), (60, 60, 64)]
_DOOR = [(140, 96, 62), (118, 120, 126), (170, 130, 90), (200, 200, 196)]
_METAL = (150, 150, 156)
_BOARD = (234, 236, 238)
_BOARD_FRAME = (150, 156, 162)
_GLASS = (150, 172, 188)
_WINDOW_FRAME = (226, 226, 224)


class _Room:
    """Builds the surfaces and occluders of one room in room coordinates ([0, L] x [0, W] x [0, H])."""

    def __init__(self, rng: np.random.Generator, size: tuple[float, float, float], tiny: bool):
        self.rng = rng
        self.length, self.width, self.height = size
        self.tiny = tiny
        self.surfaces: list[_Surface] = []
        self.boxes: list[_Box] = []
        self.instances: list[dict] = []
        self.footprints: list[tuple] = []  # floor areas taken (2D AABBs)
        self.slots: dict[str, list[list[tuple[float, float]]]] = {"low": [[] for _ in range(4)],
                                                                    "high": [[] for _ in range(4)]}  # fmt: skip
        self.wall_colour = _jitter(rng, _WALL[rng.integers(len(_WALL))], 6)

    # ---- primitives

    def instance(self, cls: str, **meta) -> int:
        self.instances.append({"class": cls, **meta})
        return len(self.instances) - 1

    def rect(self, inst, origin, u, v, colour, pattern=(), owner=-1, cull=True) -> None:
        self.surfaces.append(_Surface("rect", np.asarray(origin, float), np.asarray(u, float), np.asarray(v, float),
                                      inst, owner, np.asarray(colour, float), pattern, cull))  # fmt: skip

    def box(self, inst, centre, size, colour, yaw=0.0, pattern=(), bottom=False, top=True, occlude=True) -> int:
        """Adds the faces of a solid box (bottom face only when ``bottom``); returns its occluder id (or -1)."""
        box = _Box(np.asarray(centre, float), np.asarray(size, float) / 2, yaw)
        owner = -1
        if occlude:
            self.boxes.append(box)
            owner = len(self.boxes) - 1
        ex, ey, ez = box.axes() * (2 * box.half)[:, None]
        c = box.centre - (ex + ey + ez) / 2  # the (-,-,-) corner
        faces = [
            (c + ex, ey, ez), (c, ez, ey),  # +x, -x
            (c + ey, ez, ex), (c, ex, ez),  # +y, -y
        ]
        if top:
            faces.append((c + ez, ex, ey))
        if bottom:
            faces.append((c, ey, ex))
        for origin, u, v in faces:
            self.rect(inst, origin, u, v, colour, pattern, owner)
        return owner

    def cylinder(self, inst, base_centre, radius, height, colour) -> None:
        box = _Box(np.asarray(base_centre, float) + [0, 0, height / 2], np.array([radius, radius, height / 2]), 0.0)
        self.boxes.append(box)
        owner = len(self.boxes) - 1
        params = np.array([radius, height, 0.0])
        base = np.asarray(base_centre, float)
        self.surfaces.append(_Surface("cyl", base, params, params, inst, owner, np.asarray(colour, float)))
        self.surfaces.append(_Surface("disk", base + [0, 0, height], params, params, inst, owner,
                                      np.asarray(colour, float) * 1.05))  # fmt: skip

    # ---- walls

    def wall_frame(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """Wall k: (corner where it starts, unit direction along it, inward unit normal, length), all 3D."""
        corners = [(0.0, 0.0), (self.length, 0.0), (self.length, self.width), (0.0, self.width)]
        start, end = np.array(corners[k]), np.array(corners[(k + 1) % 4])
        length = float(np.linalg.norm(end - start))
        d = (end - start) / length
        return np.array([*start, 0.0]), np.array([*d, 0.0]), np.array([-d[1], d[0], 0.0]), length

    def wall_point(self, k: int, s: float, depth: float, z: float) -> np.ndarray:
        origin, d, n, _ = self.wall_frame(k)
        return origin + s * d + depth * n + np.array([0.0, 0.0, z])

    def wall_rect(self, inst, k, s0, s1, z0, z1, depth, colour, pattern=(), owner=-1) -> None:
        """A rectangle parallel to wall k facing into the room (local coords: height, then along the wall)."""
        _, d, _, _ = self.wall_frame(k)
        self.rect(inst, self.wall_point(k, s0, depth, z0), [0, 0, z1 - z0], (s1 - s0) * d, colour, pattern, owner,
                  cull=False)  # fmt: skip

    def wall_box(self, k, s0, s1, d0, d1, z0, z1) -> _Box:
        """A box given in wall k's frame (along-wall s, inward depth, height)."""
        _, d, _, _ = self.wall_frame(k)
        centre = self.wall_point(k, (s0 + s1) / 2, (d0 + d1) / 2, (z0 + z1) / 2)
        return _Box(centre, np.array([s1 - s0, d1 - d0, z1 - z0]) / 2, math.atan2(d[1], d[0]))

    def slot_free(self, k, s0, s1, layers, margin=0.12) -> bool:
        length = self.wall_frame(k)[3]
        if s0 < 0.0 or s1 > length:
            return False
        return all(not (s0 < b + margin and a < s1 + margin) for layer in layers for a, b in self.slots[layer][k])

    def take_slot(self, k, s0, s1, layers) -> None:
        for layer in layers:
            self.slots[layer][k].append((s0, s1))

    def mark_touching_walls(self, footprint, layers) -> None:
        """Marks the wall intervals that a floor object touching the walls takes."""
        x0, y0, x1, y1 = footprint
        touch = 0.03
        if y0 < touch:
            self.take_slot(0, x0, x1, layers)
        if x1 > self.length - touch:
            self.take_slot(1, y0, y1, layers)
        if y1 > self.width - touch:
            self.take_slot(2, self.length - x1, self.length - x0, layers)
        if x0 < touch:
            self.take_slot(3, self.width - y1, self.width - y0, layers)

    def floor_free(self, footprint, margin=0.05) -> bool:
        x0, y0, x1, y1 = footprint
        if x0 < -1e-9 or y0 < -1e-9 or x1 > self.length + 1e-9 or y1 > self.width + 1e-9:
            return False
        return not any(_overlap(footprint, f, margin) for f in self.footprints)

    def find_wall_place(self, width, layers, depth=0.0, end_margin=0.15, tries=400):
        """A random free position (wall, start s) for an object ``width`` wide standing ``depth`` into the room."""
        for _ in range(tries):
            k = int(self.rng.integers(4))
            length = self.wall_frame(k)[3]
            if length - 2 * end_margin < width:
                continue
            s0 = float(self.rng.uniform(end_margin, length - end_margin - width))
            if not self.slot_free(k, s0, s0 + width, layers):
                continue
            if depth > 0 and not self.floor_free(self.wall_box(k, s0, s0 + width, 0, depth, 0, 1).footprint()):
                continue
            return k, s0
        return None

    # ---- the room

    def build(self) -> None:
        self.shell()
        self.columns()
        self.beams()
        for _ in range(2 if self.length > 7 else 1):
            self.place_required(self.door)
        for _ in range(1 if self.tiny else int(self.rng.integers(1, 3))):
            self.place_required(self.bookcase)
        for _ in range(2 if self.length > 7 else 1):
            self.place_required(self.board)
        for _ in range(1 if self.tiny else int(self.rng.integers(1, 4))):
            self.place_required(self.window)
        self.place_required(self.sofa)
        for _ in range(2 if self.length > 7 else 1):
            self.place_required(self.table_group)
        for _ in range(int(self.rng.integers(1, 4))):
            self.place_required(self.floor_clutter)

    def place_required(self, place) -> None:
        """Places an object, shrinking it when the room has no space left for it at full size."""
        for attempt in range(8):
            if place(0.88**attempt):
                return
        raise RuntimeError(f"synthetic room {self.length:.2f} x {self.width:.2f}: no space for {place.__name__}")

    def shell(self) -> None:
        rng, L, W, H = self.rng, self.length, self.width, self.height
        floor = self.instance("floor")
        tile = float(rng.choice([0.3, 0.5, 0.6]))
        self.rect(floor, [0, 0, 0], [L, 0, 0], [0, W, 0], _jitter(rng, _FLOOR[rng.integers(len(_FLOOR))], 6),
                  ("grid", tile, 0.006, 0.8), cull=False)  # fmt: skip
        ceiling = self.instance("ceiling")
        self.ceiling_colour = _jitter(rng, _CEILING[rng.integers(len(_CEILING))], 4)
        self.rect(ceiling, [0, 0, H], [0, W, 0], [L, 0, 0], self.ceiling_colour, ("grid", 0.6, 0.02, 0.86),
                  cull=False)  # fmt: skip
        for k in range(4):
            wall = self.instance("wall", wall=k)
            origin, d, n, length = self.wall_frame(k)
            self.instances[wall]["plane_point"] = origin.tolist()
            self.instances[wall]["plane_normal"] = n.tolist()
            self.wall_rect(wall, k, 0, length, 0, H, 0.0, self.wall_colour * rng.uniform(0.97, 1.03), ("smooth",))

    def columns(self) -> None:
        rng = self.rng
        corners = rng.permutation(4)[: 1 if self.tiny else int(rng.integers(1, 3))]
        signs = [(1, 1), (-1, 1), (-1, -1), (1, -1)]
        anchor = [(0, 0), (self.length, 0), (self.length, self.width), (0, self.width)]
        for corner in corners:
            sx, sy = rng.uniform(0.3, 0.55, 2)
            cx = anchor[corner][0] + signs[corner][0] * sx / 2
            cy = anchor[corner][1] + signs[corner][1] * sy / 2
            inst = self.instance("column")
            self.box(inst, [cx, cy, self.height / 2], [sx, sy, self.height], self.wall_colour * rng.uniform(0.93, 1.0),
                     pattern=("smooth",), top=False)  # fmt: skip
            footprint = self.boxes[-1].footprint()
            self.footprints.append(footprint)
            self.mark_touching_walls(footprint, ["low", "high"])

    def beams(self) -> None:
        rng = self.rng
        count = 1 if self.tiny or self.length < 5 else int(rng.integers(1, 3))
        positions = np.linspace(0, self.length, count + 2)[1:-1] + rng.uniform(-0.4, 0.4, count)
        for x in positions:
            width, depth = rng.uniform(0.25, 0.4), rng.uniform(0.25, 0.4)
            inst = self.instance("beam")
            self.box(inst, [x, self.width / 2, self.height - depth / 2], [width, self.width, depth],
                     _jitter(rng, self.ceiling_colour, 4) * 0.96, bottom=True, top=False)  # fmt: skip

    def door(self, scale: float) -> bool:
        rng = self.rng
        width, height = rng.uniform(0.88, 1.0), min(rng.uniform(2.02, 2.15), self.height - 0.5)
        place = self.find_wall_place(width, ["low", "high"], depth=0.9 * scale)
        if place is None:
            return False
        k, s0 = place
        s1 = s0 + width
        self.take_slot(k, s0, s1, ["low", "high"])
        self.footprints.append(self.wall_box(k, s0, s1, 0, 0.9 * scale, 0, 1).footprint())  # keep the door usable
        inst = self.instance("door", wall=k)
        self.boxes.append(self.wall_box(k, s0, s1, -0.2, 0.01, 0.0, height))  # cuts the opening out of the wall
        cut = len(self.boxes) - 1
        colour = _jitter(rng, _DOOR[rng.integers(len(_DOOR))])
        recess = 0.04
        self.wall_rect(inst, k, s0, s1, 0, height, -recess, colour, ("wood",), cut)
        frame = colour * 0.85
        _, d, n, _ = self.wall_frame(k)
        # the reveals of the opening (jambs and head), facing the opening
        self.rect(inst, self.wall_point(k, s0, -recess, 0), [0, 0, height], recess * n, frame, owner=cut, cull=False)
        self.rect(inst, self.wall_point(k, s1, -recess, 0), recess * n, [0, 0, height], frame, owner=cut, cull=False)
        self.rect(inst, self.wall_point(k, s0, -recess, height), width * d, recess * n, frame, owner=cut, cull=False)
        # a handle (part of the door instance)
        side = s0 + 0.08 if rng.random() < 0.5 else s1 - 0.08
        before = len(self.surfaces)
        self.box(inst, self.wall_point(k, side, -recess + 0.03, 1.0), [0.03, 0.05, 0.03], _METAL,
                 yaw=math.atan2(d[1], d[0]), occlude=False)  # fmt: skip
        for surface in self.surfaces[before:]:  # sits in the opening: neither cut away nor culled
            surface.owner, surface.cull = cut, False
        return True

    def window(self, scale: float) -> bool:
        rng = self.rng
        width = rng.uniform(0.9, 1.8) * scale
        sill = rng.uniform(0.8, 1.0)
        height = min(rng.uniform(1.0, 1.4), self.height - 0.5 - sill)
        place = self.find_wall_place(width, ["high"])
        if place is None:
            return False
        k, s0 = place
        s1 = s0 + width
        self.take_slot(k, s0, s1, ["high"])
        inst = self.instance("window", wall=k)
        self.boxes.append(self.wall_box(k, s0, s1, -0.2, 0.01, sill, sill + height))
        cut = len(self.boxes) - 1
        recess = 0.07
        glass = _jitter(rng, _GLASS, 12)
        self.wall_rect(inst, k, s0, s1, sill, sill + height, -recess, glass,
                       ("window", height, width, _WINDOW_FRAME, int(rng.integers(1, 3))), cut)  # fmt: skip
        frame = np.asarray(_WINDOW_FRAME, float) * 0.95
        _, d, n, _ = self.wall_frame(k)
        z0, z1 = sill, sill + height
        self.rect(inst, self.wall_point(k, s0, -recess, z0), [0, 0, height], recess * n, frame, owner=cut, cull=False)
        self.rect(inst, self.wall_point(k, s1, -recess, z0), recess * n, [0, 0, height], frame, owner=cut, cull=False)
        self.rect(inst, self.wall_point(k, s0, -recess, z1), width * d, recess * n, frame, owner=cut, cull=False)
        self.rect(inst, self.wall_point(k, s0, -recess, z0), recess * n, width * d, frame, owner=cut, cull=False)
        return True

    def board(self, scale: float) -> bool:
        rng = self.rng
        width = rng.uniform(1.0, 1.5) if self.tiny else rng.uniform(1.2, 2.4)
        width *= scale
        height, bottom = rng.uniform(0.9, 1.2), rng.uniform(0.85, 1.0)
        place = self.find_wall_place(width, ["high"])
        if place is None:
            return False
        k, s0 = place
        s1 = s0 + width
        self.take_slot(k, s0, s1, ["high"])
        inst = self.instance("board", wall=k)
        # hides the wall behind the board
        self.boxes.append(self.wall_box(k, s0, s1, -0.05, BOARD_OFFSET_M, bottom, bottom + height))
        self.wall_rect(inst, k, s0, s1, bottom, bottom + height, BOARD_OFFSET_M, _jitter(rng, _BOARD, 3),
                       ("frame", height, width, 0.03, _BOARD_FRAME), len(self.boxes) - 1)  # fmt: skip
        return True

    def bookcase(self, scale: float) -> bool:
        rng = self.rng
        width, depth = rng.uniform(0.8, 1.2) * scale, rng.uniform(0.32, 0.4)
        height = min(rng.uniform(1.8, 2.1), self.height - 0.6)
        place = self.find_wall_place(width, ["low", "high"], depth=depth + 0.01)
        if place is None:
            return False
        k, s0 = place
        s1 = s0 + width
        gap = 0.004
        self.take_slot(k, s0, s1, ["low", "high"])
        hull = self.wall_box(k, s0, s1, gap, gap + depth, 0.0, height)
        self.footprints.append(hull.footprint())
        inst = self.instance("bookcase", wall=k)
        self.boxes.append(hull)
        owner = len(self.boxes) - 1
        colour = _jitter(rng, _WOOD[rng.integers(len(_WOOD))])
        board = 0.02
        _, d, n, _ = self.wall_frame(k)
        yaw = math.atan2(d[1], d[0])

        def panel(sa, sb, da, db, za, zb, c=colour, top=True):
            centre = self.wall_point(k, (sa + sb) / 2, (da + db) / 2, (za + zb) / 2)
            before = len(self.surfaces)
            self.box(inst, centre, [sb - sa, db - da, zb - za], c, yaw=yaw, pattern=("wood",), top=top, occlude=False)
            for surface in self.surfaces[before:]:
                surface.owner = owner

        front = gap + depth
        panel(s0, s0 + board, gap, front, 0, height)
        panel(s1 - board, s1, gap, front, 0, height)
        panel(s0, s1, gap, gap + board, 0, height)  # back
        shelves = int(rng.integers(4, 6))
        levels = np.linspace(0.08, height, shelves + 1)  # the last one is the top
        for z in levels:
            panel(s0 + board, s1 - board, gap + board, front, z - board, z)
        for z_low, z_high in zip(levels[:-1], levels[1:]):
            s = s0 + board + 0.02
            while s < s1 - board - 0.06:  # a row of books, random widths, heights and colours
                book_width = rng.uniform(0.02, 0.06)
                book_height = min(rng.uniform(0.15, 0.3), z_high - z_low - board - 0.02)
                if rng.random() < 0.8:
                    book_depth = rng.uniform(0.15, depth - 0.06)
                    book = rng.uniform(30, 220, 3)
                    spine = gap + board + book_depth
                    self.wall_rect(inst, k, s, s + book_width, z_low, z_low + book_height, spine, book, owner=owner)
                    self.rect(inst, self.wall_point(k, s, gap + board, z_low + book_height), book_width * d,
                              book_depth * n, book * 1.05, owner=owner)  # fmt: skip
                s += book_width + rng.uniform(0.0, 0.02)
        return True

    def sofa(self, scale: float) -> bool:
        rng = self.rng
        length = (rng.uniform(1.4, 1.7) if self.tiny else rng.uniform(1.6, 2.2)) * scale
        depth = rng.uniform(0.8, 0.92)
        place = self.find_wall_place(length, ["low"], depth=depth + 0.02)
        if place is None:
            return False
        k, s0 = place
        s1 = s0 + length
        gap = 0.004
        self.take_slot(k, s0, s1, ["low"])
        inst = self.instance("sofa", wall=k)
        colour = _jitter(rng, _SOFA[rng.integers(len(_SOFA))])
        _, d, _, _ = self.wall_frame(k)
        yaw = math.atan2(d[1], d[0])
        arm, seat, back_depth = 0.16, rng.uniform(0.4, 0.45), 0.22
        parts = [  # (s0, s1, depth0, depth1, z0, z1)
            (s0, s1, gap, gap + depth, 0.0, seat),
            (s0, s1, gap, gap + back_depth, seat, seat + rng.uniform(0.35, 0.45)),
            (s0, s0 + arm, gap + back_depth, gap + depth, seat, seat + 0.2),
            (s1 - arm, s1, gap + back_depth, gap + depth, seat, seat + 0.2),
        ]
        for sa, sb, da, db, za, zb in parts:
            box = self.wall_box(k, sa, sb, da, db, za, zb)
            self.box(inst, box.centre, 2 * box.half, colour * rng.uniform(0.95, 1.05), yaw=yaw)
        self.footprints.append(self.wall_box(k, s0, s1, gap, gap + depth, 0, 1).footprint())
        return True

    def table_group(self, scale: float) -> bool:
        """A table with chairs along its long sides and clutter on top."""
        rng = self.rng
        if self.tiny:
            length, width = rng.uniform(0.9, 1.2), rng.uniform(0.6, 0.7)
        else:
            length, width = rng.uniform(1.2, 2.6), rng.uniform(0.7, 1.1)
        length, width = length * scale, width * scale
        height, thickness = rng.uniform(0.72, 0.76), 0.04
        along_x = self.length - 1.6 > length or rng.random() < 0.5
        reach = 0.55  # chairs stand this far beyond the long edges
        half_x = (length if along_x else width) / 2 + (0.1 if along_x else reach)
        half_y = (width if along_x else length) / 2 + (reach if along_x else 0.1)
        for _ in range(200):
            cx = rng.uniform(half_x + 0.1, self.length - half_x - 0.1) if self.length > 2 * half_x + 0.2 else None
            cy = rng.uniform(half_y + 0.1, self.width - half_y - 0.1) if self.width > 2 * half_y + 0.2 else None
            if cx is None or cy is None:
                return False
            footprint = (cx - half_x, cy - half_y, cx + half_x, cy + half_y)
            if self.floor_free(footprint, margin=0.1):
                break
        else:
            return False
        self.footprints.append(footprint)
        yaw = 0.0 if along_x else math.pi / 2
        axis = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        side = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
        centre = np.array([cx, cy, 0.0])
        table = self.instance("table")
        colour = _jitter(rng, _WOOD[rng.integers(len(_WOOD))])
        self.box(table, centre + [0, 0, height - thickness / 2], [length, width, thickness], colour, yaw=yaw,
                       pattern=("wood",))  # fmt: skip
        leg = 0.05
        legs_colour = colour * 0.8 if rng.random() < 0.5 else np.asarray(_METAL, float)
        for a in (-1, 1):
            for b in (-1, 1):
                foot = centre + a * (length / 2 - 0.06) * axis + b * (width / 2 - 0.06) * side
                self.box(table, foot + [0, 0, (height - thickness) / 2], [leg, leg, height - thickness], legs_colour,
                         yaw=yaw, top=False)  # fmt: skip
        per_side = max(1, int(length / 0.62))
        chair_colour = _jitter(rng, _CHAIR[rng.integers(len(_CHAIR))], 5)
        for b in (-1, 1):
            for i in range(per_side):
                if per_side > 1 and rng.random() < 0.15:
                    continue  # an empty place
                along = (i + 0.5) / per_side * length - length / 2 + rng.uniform(-0.05, 0.05)
                out = width / 2 + rng.uniform(0.12, 0.3)
                position = centre + along * axis + b * out * side
                facing = yaw + (math.pi / 2 if b < 0 else -math.pi / 2) + rng.uniform(-0.25, 0.25)
                self.chair(position, facing, chair_colour)
        for _ in range(int(rng.integers(2, 5))):
            self.table_clutter(centre, yaw, length, width, height)
        return True

    def chair(self, position: np.ndarray, facing: float, colour: np.ndarray) -> None:
        """A chair whose front points along ``facing`` (yaw of its +y axis is facing - pi/2)."""
        rng = self.rng
        inst = self.instance("chair")
        yaw = facing - math.pi / 2
        forward = np.array([math.cos(facing), math.sin(facing), 0.0])
        right = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        seat_w, seat_h, seat_t = 0.46, rng.uniform(0.43, 0.47), 0.06
        self.box(inst, position + [0, 0, seat_h - seat_t / 2], [seat_w, seat_w, seat_t], colour, yaw=yaw)
        back_h = rng.uniform(0.4, 0.5)
        back = position - (seat_w / 2 - 0.02) * forward + [0, 0, seat_h + back_h / 2 + 0.03]
        self.box(inst, back, [seat_w, 0.04, back_h], colour * 0.95, yaw=yaw)
        leg = 0.03
        for a in (-1, 1):
            for b in (-1, 1):
                foot = position + a * (seat_w / 2 - 0.03) * right + b * (seat_w / 2 - 0.03) * forward
                self.box(inst, foot + [0, 0, (seat_h - seat_t) / 2], [leg, leg, seat_h - seat_t], _METAL, yaw=yaw,
                         top=False)  # fmt: skip

    def table_clutter(self, centre, yaw, length, width, height) -> None:
        rng = self.rng
        inst = self.instance("clutter", on="table")
        axis = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        side = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
        spot = centre + rng.uniform(-0.3, 0.3) * length * axis + rng.uniform(-0.25, 0.25) * width * side
        spot = spot + [0, 0, height]
        colour = rng.uniform(20, 235, 3)
        kind = rng.choice(["laptop", "book", "cup", "bottle", "box"])
        if kind in ("cup", "bottle"):
            radius, tall = (0.045, 0.11) if kind == "cup" else (0.035, 0.24)
            self.cylinder(inst, spot, radius, tall, colour)
        else:
            size = {"laptop": [0.34, 0.24, 0.025], "book": [0.24, 0.17, 0.035], "box": rng.uniform(0.1, 0.25, 3)}[kind]
            self.box(inst, spot + [0, 0, size[2] / 2], size, colour, yaw=yaw + rng.uniform(-0.5, 0.5))

    def floor_clutter(self, scale: float) -> bool:
        rng = self.rng
        for _ in range(100):
            cylinder = rng.random() < 0.4
            size = (np.array([0.32, 0.32, rng.uniform(0.35, 0.5)]) if cylinder
                    else np.array([*rng.uniform(0.25, 0.5, 2), rng.uniform(0.2, 0.5)])) * scale  # fmt: skip
            x = rng.uniform(0.05 + size[0] / 2, self.length - 0.05 - size[0] / 2)
            y = rng.uniform(0.05 + size[1] / 2, self.width - 0.05 - size[1] / 2)
            footprint = (x - size[0] / 2, y - size[1] / 2, x + size[0] / 2, y + size[1] / 2)
            if self.floor_free(footprint, margin=0.05):
                break
        else:
            return False
        self.footprints.append(footprint)
        inst = self.instance("clutter", on="floor")
        colour = rng.uniform(20, 235, 3)
        if cylinder:
            self.cylinder(inst, [x, y, 0.0], size[0] / 2, size[2], colour)
        else:
            self.box(inst, [x, y, size[2] / 2], size, colour)
        return True

    # ---- sampling

    def sample(self, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exactly ``count`` visible surface points: positions [count, 3], colours [count, 3] u8, instances [count]."""
        rng = self.rng
        areas = np.array([s.area() for s in self.surfaces])
        oversample = 1.3
        for _ in range(6):
            density = count * oversample / areas.sum()
            points, normals, colours, instance = self._sample_visible(rng, density)
            if len(points) >= count:
                break
            oversample *= 1.1 * count / max(len(points), 1)
        else:  # pragma: no cover - only if nearly everything were hidden
            raise RuntimeError("synthetic room: too few visible points")
        keep = np.sort(rng.choice(len(points), count, replace=False))
        points, normals, colours, instance = points[keep], normals[keep], colours[keep], instance[keep]
        points = points + normals * rng.normal(0, NORMAL_NOISE_M, (count, 1))
        points = points + rng.normal(0, ISOTROPIC_NOISE_M, (count, 3))
        colours = colours * self._shading(points, normals)[:, None]
        colours = colours * rng.normal(1.0, 0.03, (count, 1)) + rng.normal(0, 4.0, (count, 3))
        return points, np.clip(np.rint(colours), 0, 255).astype(np.uint8), instance

    def _sample_visible(self, rng, density):
        """Samples every surface at ``density`` points/m^2 and drops the hidden points."""
        chunks, counts = [], []
        for surface in self.surfaces:
            n = int(math.ceil(surface.area() * density))
            points, normals, local = surface.sample(rng, n)
            chunks.append((points, np.array(normals), _texture(surface, local, rng),
                           np.full(n, surface.instance, np.int32), np.full(n, surface.cull, bool)))  # fmt: skip
            counts.append(n)
        points, normals, colours, instance, cull = (np.concatenate([c[i] for c in chunks]) for i in range(5))
        offsets = np.concatenate([[0], np.cumsum(counts)])
        visible = np.ones(len(points), bool)
        # each box is tested only against the points of surfaces whose bounds meet it (and that it does not own)
        surface_lo, surface_hi = (np.array(b) for b in zip(*(s.bounds() for s in self.surfaces)))
        owners = np.array([s.owner for s in self.surfaces])
        for i, box in enumerate(self.boxes):
            lo, hi = box.bounds()
            meets = np.all((surface_lo < hi + CONTACT_EPS_M) & (surface_hi > lo - CONTACT_EPS_M), axis=1)
            for j in np.flatnonzero(meets & (owners != i)):
                span = slice(offsets[j], offsets[j + 1])
                visible[span] &= ~box.contains(points[span], CONTACT_EPS_M)
        lo = np.full(3, SHELL_CULL_M)
        hi = np.array([self.length, self.width, self.height]) - SHELL_CULL_M
        visible &= ~cull | np.all((points > lo) & (points < hi), axis=1)
        return points[visible], normals[visible], colours[visible], instance[visible]

    def _shading(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        light = np.array([self.length / 2, self.width / 2, self.height - 0.3])
        to_light = light - points
        distance = np.linalg.norm(to_light, axis=1)
        lambert = np.abs(np.sum(normals * to_light, axis=1)) / np.maximum(distance, 1e-6)
        return (0.62 + 0.38 * lambert) * (1.0 - 0.03 * distance)


def _texture(surface: _Surface, local: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Base colour of points on a surface with its pattern applied. [n, 3] float."""
    n = len(local)
    colour = np.broadcast_to(surface.colour, (n, 3)).astype(float)
    if not surface.pattern:
        return colour
    kind = surface.pattern[0]
    if kind == "grid":
        period, line, darker = surface.pattern[1:]
        phase = np.mod(local, period)
        on_line = np.any((phase < line) | (phase > period - line), axis=1)
        tile = np.floor(local / period).astype(int).sum(axis=1) % 2
        colour = colour * (1.0 + 0.03 * (2 * tile - 1))[:, None]
        colour[on_line] *= darker
    elif kind == "wood":
        grain = 1.0 + 0.07 * np.sin(2 * math.pi * (local[:, 1] / 0.05 + 0.8 * np.sin(local[:, 0] / 0.3)))
        colour = colour * grain[:, None]
    elif kind == "smooth":
        phase = surface.colour.sum()  # a fixed, surface-specific phase
        colour = colour * (1.0 + 0.04 * np.sin(local[:, 0] * 1.3 + phase) * np.sin(local[:, 1] * 0.9 + phase))[:, None]
    elif kind == "frame":
        height, width, border, frame_colour = surface.pattern[1:]
        on_frame = (local[:, 0] < border) | (local[:, 0] > height - border)
        on_frame |= (local[:, 1] < border) | (local[:, 1] > width - border)
        colour[on_frame] = frame_colour
        # faint marker strokes on the white surface
        strokes = (np.abs(np.sin(local[:, 1] * 9.0 + 2.0 * np.sin(local[:, 0] * 5.0))) < 0.04) & ~on_frame
        colour[strokes] *= 0.55
    elif kind == "window":
        height, width, frame_colour, mullions = surface.pattern[1:]
        border = 0.05
        on_frame = (local[:, 0] < border) | (local[:, 0] > height - border)
        on_frame |= (local[:, 1] < border) | (local[:, 1] > width - border)
        for i in range(1, mullions + 1):
            on_frame |= np.abs(local[:, 1] - i * width / (mullions + 1)) < border / 2
        glass = ~on_frame
        # glass returns sparse, noisy colours (reflections of the sky and the room)
        colour[glass] = colour[glass] * (0.8 + 0.35 * local[glass, 0:1] / height) + rng.normal(0, 18, (glass.sum(), 3))
        colour[on_frame] = frame_colour
    return colour


# --------------------------------------------------------------------------------------------------- dataset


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


def format_rows(columns: list[tuple[np.ndarray, int]]) -> bytes:
    """Formats integer columns as space-separated text lines, vectorised (about 30x faster than ``%`` formatting).

    Args:
        columns: ``(values, decimals)`` per column: integers [N] int64 written as ``values / 10**decimals`` with
            exactly ``decimals`` digits after the point (``(-5, 3)`` -> ``-0.005``, ``(255, 0)`` -> ``255``).

    Returns:
        ASCII bytes, one line per row, ending with a newline.
    """
    n = len(columns[0][0])
    lengths, digits = [], []
    for values, decimals in columns:
        whole = np.abs(values) // 10**decimals
        count = np.ones(n, np.int64)
        rest = whole // 10
        while np.any(rest > 0):
            count += rest > 0
            rest //= 10
        digits.append(count)
        lengths.append((values < 0) + count + (decimals + 1 if decimals else 0))
    widths = np.stack(lengths, axis=1) + 1  # + the separator
    row_width = widths.sum(axis=1)
    row_start = np.concatenate([[0], np.cumsum(row_width)[:-1]])
    token_start = row_start[:, None] + np.concatenate([np.zeros((n, 1), np.int64), np.cumsum(widths, 1)[:, :-1]], 1)
    buffer = np.full(int(row_width.sum()), ord(" "), np.uint8)
    for c, (values, decimals) in enumerate(columns):
        start = token_start[:, c]
        negative = values < 0
        buffer[start[negative]] = ord("-")
        position = start + lengths[c] - 1  # the token's last character, written right to left
        remaining = np.abs(values)
        for _ in range(decimals):
            buffer[position] = ord("0") + remaining % 10
            remaining = remaining // 10
            position = position - 1
        if decimals:
            buffer[position] = ord(".")
            position = position - 1
        for k in range(int(digits[c].max())):
            active = k < digits[c]
            buffer[position[active]] = ord("0") + remaining[active] % 10
            remaining = remaining // 10
            position = position - 1
    buffer[row_start + row_width - 1] = ord("\n")
    return buffer.tobytes()


def format_rows_reference(columns: list[tuple[np.ndarray, int]]) -> bytes:
    """Obviously-correct (slow) version of :func:`format_rows`, for tests."""
    lines = []
    for row in zip(*(values.tolist() for values, _ in columns)):
        words = []
        for value, (_, decimals) in zip(row, columns):
            sign = "-" if value < 0 else ""
            whole, frac = divmod(abs(value), 10**decimals)
            words.append(f"{sign}{whole}.{frac:0{decimals}d}" if decimals else f"{sign}{whole}")
        lines.append(" ".join(words) + "\n")
    return "".join(lines).encode("ascii")


def _format_points(table: np.ndarray, origin: np.ndarray) -> bytes:
    """``x y z r g b`` lines (millimetre precision) of points given in room coordinates [n, 6]."""
    millimetres = np.rint((table[:, :3] + origin) * 1000).astype(np.int64)
    colours = table[:, 3:].astype(np.int64)
    return format_rows([(millimetres[:, i], 3) for i in range(3)] + [(colours[:, i], 0) for i in range(3)])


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
    if isinstance(points_per_room, bool) or not isinstance(points_per_room, int) or points_per_room < 3000:
        raise ConfigError(f"config key synthetic.points_per_room: must be an integer >= 3000, got {points_per_room!r}")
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


if __name__ == "__main__":
    sys.exit(main())

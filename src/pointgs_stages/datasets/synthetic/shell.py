"""The room shell of a synthetic room: surface primitives, wall frames and free-space bookkeeping, and the fixed
structure (floor, ceiling, four walls, columns in corners, beams under the ceiling).

:class:`_RoomShell` is the base of the room builder (:class:`pointgs_stages.datasets.synthetic.room._Room`); the
wall fixtures, furniture and sampling parts extend it.
"""

from __future__ import annotations

import math

import numpy as np

from pointgs_stages.datasets.synthetic.geometry import _Box, _overlap, _Surface
from pointgs_stages.datasets.synthetic.materials import _CEILING, _FLOOR, _WALL, _jitter


class _RoomShell:
    """The shell of one room in room coordinates ([0, L] x [0, W] x [0, H]): surfaces, occluders, instances, free
    space, and the fixed structure."""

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

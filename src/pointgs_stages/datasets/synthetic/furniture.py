"""Furniture and clutter of a synthetic room: bookcases (with shelves and books) and a sofa against the walls,
tables (top + legs) with chairs (seat, back, legs) around them, and clutter on the tables and on the floor.
"""

from __future__ import annotations

import math

import numpy as np

from pointgs_stages.datasets.synthetic.materials import _CHAIR, _METAL, _SOFA, _WOOD, _jitter
from pointgs_stages.datasets.synthetic.shell import _RoomShell


class _Furniture(_RoomShell):
    """Places furniture and clutter on free floor and wall space."""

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

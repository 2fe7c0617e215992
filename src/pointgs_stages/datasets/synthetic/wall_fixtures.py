"""What a synthetic room has in or on its walls: doors and windows (cut into the wall, separate instances in the
wall plane) and boards hung flat on the walls (less than 1 cm in front, another colour: the paper's motivating hard
case).
"""

from __future__ import annotations

import math

import numpy as np

from pointgs_stages.datasets.synthetic.materials import (
    _BOARD,
    _BOARD_FRAME,
    _DOOR,
    _GLASS,
    _METAL,
    _WINDOW_FRAME,
    _jitter,
)
from pointgs_stages.datasets.synthetic.shell import _RoomShell

BOARD_OFFSET_M = 0.006  # boards stand this far in front of their wall (< 1 cm: same plane as the wall)


class _WallFixtures(_RoomShell):
    """Places doors, windows and boards on free wall intervals."""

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

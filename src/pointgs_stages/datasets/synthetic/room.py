"""The builder of one synthetic room: the shell, wall fixtures, furniture and sampling parts put together."""

from __future__ import annotations

from pointgs_stages.datasets.synthetic.furniture import _Furniture
from pointgs_stages.datasets.synthetic.sampling import _Sampling
from pointgs_stages.datasets.synthetic.wall_fixtures import _WallFixtures


class _Room(_WallFixtures, _Furniture, _Sampling):
    """Builds the surfaces and occluders of one room in room coordinates ([0, L] x [0, W] x [0, H])."""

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

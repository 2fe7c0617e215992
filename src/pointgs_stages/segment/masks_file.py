"""Reading masks.h5, the segment stage's output: one view's masks at a time as dense booleans.

Layout (docs/ARTIFACTS.md): ``runs``/``offsets`` (RLE, io/masks.py), ``view``, ``level``, ``area``, ``scale`` per
mask, masks in view order (each view one contiguous range).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from pointgs_stages.io.h5 import open_h5
from pointgs_stages.io.masks import rle_decode


class MaskFile:
    """Lazy reader of masks.h5: one view's masks at a time, never the whole file as dense arrays.

    Use as a context manager::

        with MaskFile("p0/masks.h5") as masks:
            for v in range(masks.n_views):
                dense, scales, levels = masks.view(v)
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._context = open_h5(self.path, "segment")
        self._file = self._context.__enter__()
        try:
            self.height = int(self._file.attrs["height"])
            self.width = int(self._file.attrs["width"])
            self.n_views = int(self._file.attrs["n_views"])
            masker = self._file.attrs.get("masker", "")
            self.masker = masker.decode() if isinstance(masker, bytes) else str(masker)
            self.dropped_no_depth = int(self._file.attrs.get("dropped_no_depth", 0))
            self.views = self._file["view"][()]
            self.levels = self._file["level"][()]
            self.scales = self._file["scale"][()]
            self.areas = self._file["area"][()]
            self.offsets = self._file["offsets"][()]
        except KeyError as exc:
            self.close()
            from pointgs_stages.errors import ArtifactError

            raise ArtifactError(f"{self.path}: missing {exc} (not a masks.h5 of this schema?)") from exc
        # Masks are written in view order, so each view is one contiguous range.
        self._starts = np.searchsorted(self.views, np.arange(self.n_views + 1), side="left")

    def close(self) -> None:
        """Closes the file."""
        if self._context is not None:
            self._context.__exit__(None, None, None)
            self._context = None

    def __enter__(self) -> "MaskFile":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def view_range(self, view: int) -> tuple[int, int]:
        """Index range ``[start, stop)`` of the masks of ``view``."""
        if not 0 <= view < self.n_views:
            raise IndexError(f"{self.path}: view {view} out of range (n_views={self.n_views})")
        return int(self._starts[view]), int(self._starts[view + 1])

    def view(self, view: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Dense masks of one view: ``(masks [m,H,W] bool, scales [m] f32, levels [m] i16)``."""
        start, stop = self.view_range(view)
        masks = np.zeros((stop - start, self.height, self.width), bool)
        if stop > start:
            runs = self._file["runs"][self.offsets[start] : self.offsets[stop]]
            base = self.offsets[start]
            for j, i in enumerate(range(start, stop)):
                own = runs[self.offsets[i] - base : self.offsets[i + 1] - base]
                masks[j] = rle_decode(own, self.height, self.width)
        return masks, self.scales[start:stop], self.levels[start:stop]


def load_view_masks(masks_h5: str | os.PathLike, view: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One view's masks from masks.h5, read lazily (only that view's runs are read).

    Args:
        masks_h5: the segment stage's output.
        view: view index (as in renders.h5).

    Returns:
        ``(masks, scales, levels)``: [m, H, W] bool, [m] float32 3D scales, [m] int16 levels (0 = finest,
        -1 = unknown).
    """
    with MaskFile(masks_h5) as masks:
        return masks.view(view)

"""The project stage's parameters, :class:`ProjectConfig`: below the stages, since the render stage reads them too
(``render.trajectory``, to place its cameras with :func:`pointgs_stages.geometry.cameras.make_trajectory` where no
views.h5 comes with the Gaussians)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from pointgs_stages.bounds import bounded, check_bounds
from pointgs_stages.errors import ConfigError


@dataclass
class ProjectConfig:
    """Parameters of the project stage (also used by ``render`` to place its cameras via ``make_trajectory``).

    Attributes:
        trajectory: ``surround`` (spiral orbit, paper default) or ``tiled`` (grid of cameras over the part).
        num_views: number of views V (paper: 150).
        elevation_step_deg: elevation change per view (paper: 0.5).
        azimuth_step_deg: azimuth change per view (paper: 7.5).
        elevation_start_deg: first elevation when the part has none (partition mode ``none``).
        elevation_end_deg: elevation bound when the part has none; the sweep ping-pongs inside
            [start, end]; null = unbounded.
        up_axis: up direction for parts without a split axis: ``auto`` (shortest extent), ``x``, ``y`` or ``z``.
        width: image width in pixels (paper: 770; CPU default 256).
        height: image height in pixels.
        fov_deg: field of view across the smaller image side, degrees.
        fill_fraction: the part's bounding sphere spans this fraction of the field of view.
        radius_scale: extra factor on the orbit radius.
        tiled_tilt_deg: outward tilt of the tiled cameras at the grid border.
        tiled_overlap: footprint of one tiled camera on the far bound, in grid cells.
        splat_knn: the point spacing is the distance to this neighbour.
        splat_scale: disc radius in units of the point spacing.
        max_splat_px: cap on the disc radius in pixels.
        near_m: points closer to the camera than this are not drawn.
        backface_cull: cull points whose interior-oriented normal faces away from the camera.
        normal_knn: neighbours for the PCA normals (backface culling only).
        coverage_min_views: a point counts as covered when visible in at least this many views.
        views_per_chunk: views rendered together (z-buffer memory 12 bytes x pixels x chunk).
        contact_sheet_views: views shown on the contact sheet.
    """

    trajectory: Literal["surround", "tiled"] = "surround"
    num_views: int = bounded(150, minimum=1)
    elevation_step_deg: float = bounded(0.5, exclusive_minimum=0)
    azimuth_step_deg: float = 7.5
    elevation_start_deg: float = 0.0
    elevation_end_deg: float | None = 45.0
    up_axis: str = "auto"
    width: int = bounded(256, minimum=1)
    height: int = bounded(256, minimum=1)
    fov_deg: float = bounded(60.0, exclusive_minimum=0, exclusive_maximum=180)
    fill_fraction: float = bounded(0.95, maximum=1, exclusive_minimum=0)
    radius_scale: float = bounded(1.0, exclusive_minimum=0)
    tiled_tilt_deg: float = 30.0
    tiled_overlap: float = 1.5
    splat_knn: int = bounded(8, minimum=1)
    splat_scale: float = bounded(0.6, exclusive_minimum=0)
    max_splat_px: float = bounded(6.0, exclusive_minimum=0)
    near_m: float = bounded(0.05, exclusive_minimum=0)
    backface_cull: bool = False
    normal_knn: int = bounded(16, minimum=1)
    coverage_min_views: int = bounded(3, minimum=1)
    views_per_chunk: int = bounded(16, minimum=1)
    contact_sheet_views: int = bounded(12, minimum=0)

    def validate(self) -> None:
        """Raises ConfigError naming the first invalid key."""
        check_bounds(self, "project")
        for key in ("max_splat_px", "splat_scale", "radius_scale", "near_m", "elevation_step_deg"):
            if not math.isfinite(getattr(self, key)):
                raise ConfigError(f"config key project.{key}: must be finite, got {getattr(self, key)}")
        if self.up_axis not in ("auto", "x", "y", "z"):
            raise ConfigError(f"config key project.up_axis: {self.up_axis!r} is not one of auto, x, y, z")

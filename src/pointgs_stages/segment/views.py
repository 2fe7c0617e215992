"""The stage's input views and per-view results: renders.h5 / views.h5 cameras and images, the views to segment,
one view's masks encoded as RLE for masks.h5.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pointgs_stages.errors import InputError
from pointgs_stages.io.h5 import open_h5
from pointgs_stages.io.masks import rle_encode
from pointgs_stages.segment.config import ViewMasks


@dataclass
class RenderInfo:
    """What the stage needs of renders.h5 besides the per-view images."""

    path: Path
    K: np.ndarray
    world_to_camera: np.ndarray
    n_views: int
    height: int
    width: int


def read_render_info(path: Path) -> RenderInfo:
    """Reads and checks the cameras and image shapes of renders.h5 or views.h5 (images stay on disk).

    The projected point images of views.h5 (stage ``project``) are accepted too, for the ablation that segments
    them without any 3D-GS: they have no ``alpha``, a pixel is surface where its depth is > 0.

    Raises:
        InputError: datasets missing or of inconsistent shapes (e.g. render and camera counts differ).
    """
    with open_h5(path, IMAGE_STAGES) as f:
        needed = ("K", "world_to_camera", "rgb", "depth") + (("alpha",) if _stage_of(f) == "render" else ())
        for name in needed:
            if name not in f:
                raise InputError(f"{path}: dataset {name!r} missing (expected the {_stage_of(f)} stage's layout)")
        K = f["K"][()].astype(np.float64)
        world_to_camera = f["world_to_camera"][()].astype(np.float64)
        rgb_shape, depth_shape = f["rgb"].shape, f["depth"].shape
        alpha_shape = f["alpha"].shape if "alpha" in f else depth_shape
        attr_w, attr_h = f.attrs.get("width"), f.attrs.get("height")
    if K.shape != (3, 3):
        raise InputError(f"{path}: K has shape {K.shape}, expected (3, 3)")
    if len(rgb_shape) != 4 or rgb_shape[3] != 3:
        raise InputError(f"{path}: rgb has shape {rgb_shape}, expected [V, H, W, 3]")
    n_views, height, width = rgb_shape[:3]
    if world_to_camera.ndim != 3 or world_to_camera.shape[1:] != (4, 4):
        raise InputError(f"{path}: world_to_camera has shape {world_to_camera.shape}, expected [V, 4, 4]")
    if world_to_camera.shape[0] != n_views:
        raise InputError(
            f"{path}: {world_to_camera.shape[0]} cameras in world_to_camera but {n_views} rendered views in rgb"
        )
    for name, shape in (("depth", depth_shape), ("alpha", alpha_shape)):
        if tuple(shape) != (n_views, height, width):
            raise InputError(f"{path}: {name} has shape {tuple(shape)}, rgb has {n_views} views of {height}x{width}")
    if attr_w is not None and attr_h is not None and (int(attr_w), int(attr_h)) != (width, height):
        raise InputError(f"{path}: attrs width/height {attr_w}x{attr_h} differ from the images' {width}x{height}")
    return RenderInfo(path, K, world_to_camera, n_views, height, width)


def selected_views(n_views: int, max_views: int | None) -> np.ndarray:
    """Views to segment: all, or ``max_views`` evenly spaced. [n] int64."""
    if max_views is None or max_views >= n_views:
        return np.arange(n_views)
    return np.unique(np.round(np.linspace(0, n_views - 1, max_views)).astype(np.int64))


#: Stages whose images the segment stage reads: dense 3D-GS renders, or the projected point images (ablation).
IMAGE_STAGES = ("render", "project")


def _stage_of(f: Any) -> str:
    stage = f.attrs.get("stage", "")
    return stage.decode() if isinstance(stage, bytes) else str(stage)


def _read_view(path: Path, view: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    with open_h5(path, IMAGE_STAGES) as f:
        depth = f["depth"][view]
        # views.h5 has no alpha: a projected point covers its pixel fully, background has depth 0
        alpha = f["alpha"][view] if "alpha" in f else (depth > 0).astype(np.float32)
        return f["rgb"][view], depth, alpha


@dataclass
class _EncodedView:
    view: int
    runs: list[np.ndarray]
    levels: np.ndarray
    areas: np.ndarray
    scales: np.ndarray
    dropped_no_depth: int
    seconds: float


def _encode(view: int, masks: ViewMasks, seconds: float) -> _EncodedView:
    return _EncodedView(
        view=view,
        runs=[rle_encode(m) for m in masks.masks],
        levels=masks.levels,
        areas=masks.areas,
        scales=masks.scales,
        dropped_no_depth=masks.dropped_no_depth,
        seconds=seconds,
    )

"""The fit stage's inputs: views.h5 and the part's points, the hold-out split, the loss masks and camera checks."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pointgs_stages.errors import InputError
from pointgs_stages.geometry.cameras import check_cameras
from pointgs_stages.io import read_h5


@dataclass
class ViewSet:
    """The training views of one part, as read from views.h5.

    Attributes:
        K: intrinsics. [3, 3].
        world_to_camera: extrinsics in trajectory order. [V, 4, 4].
        rgb: colours. [V, H, W, 3] uint8.
        depth: camera z of the visible point, 0 = no point. [V, H, W].
        point_index: indices of this part's points in points.h5. [M].
        width: image width.
        height: image height.
    """

    K: np.ndarray
    world_to_camera: np.ndarray
    rgb: np.ndarray
    depth: np.ndarray
    point_index: np.ndarray
    width: int
    height: int

    def __len__(self) -> int:
        return len(self.world_to_camera)


def load_views(path: Path) -> ViewSet:
    """Reads and checks a project stage's views.h5.

    Raises:
        InputError / ArtifactError: naming the file, when datasets disagree in view count or image size.
    """
    data, attrs = read_h5(path, "project", ["K", "world_to_camera", "rgb", "depth", "point_index"])
    K = data["K"].astype(np.float64)
    world_to_camera = data["world_to_camera"].astype(np.float64)
    rgb, depth = data["rgb"], data["depth"]
    width, height = int(attrs.get("width", rgb.shape[2] if rgb.ndim == 4 else 0)), int(attrs.get("height", 0) or 0)
    if rgb.ndim != 4 or rgb.shape[3] != 3:
        raise InputError(f"{path}: rgb has shape {rgb.shape}, expected (V, H, W, 3)")
    height = height or rgb.shape[1]
    check_cameras(path, K, world_to_camera, width, height)
    n_views = len(world_to_camera)
    if len(rgb) != n_views or len(depth) != n_views:
        raise InputError(
            f"{path}: view counts disagree: world_to_camera has {n_views}, rgb {len(rgb)}, depth {len(depth)}"
        )
    if rgb.shape[1:3] != (height, width) or depth.shape[1:] != (height, width):
        raise InputError(
            f"{path}: image size disagrees with attrs {width}x{height}: rgb {rgb.shape[1:3]}, depth {depth.shape[1:]}"
        )
    if not np.all(np.isfinite(depth)):
        raise InputError(f"{path}: depth holds NaN/inf")
    return ViewSet(K, world_to_camera, rgb, depth.astype(np.float32), data["point_index"].astype(np.int64), width,
                   height)  # fmt: skip


def load_part_points(points_path: Path, point_index: np.ndarray, views_path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The xyz [M, 3] and rgb [M, 3] (float in [0, 1]) of the part's points."""
    data, _ = read_h5(points_path, "ingest", ["xyz", "rgb"])
    xyz, rgb = data["xyz"], data["rgb"]
    if len(point_index) == 0:
        raise InputError(f"{views_path}: point_index is empty (the part has no points)")
    if point_index.min() < 0 or point_index.max() >= len(xyz):
        raise InputError(
            f"{views_path}: point_index ranges {point_index.min()}..{point_index.max()} but {points_path} holds "
            f"{len(xyz)} points (views made from another points.h5?)"
        )
    xyz = xyz[point_index].astype(np.float64)
    if not np.all(np.isfinite(xyz)):
        raise InputError(f"{points_path}: xyz of the part's points holds NaN/inf")
    return xyz, rgb[point_index].astype(np.float64) / 255.0


def holdout_split(n_views: int, every: int) -> tuple[np.ndarray, np.ndarray]:
    """Training and held-out view indices: views 0, every, 2*every, ... are held out (none when every is 0).

    With a single view nothing can be held out and it trains on it.
    """
    index = np.arange(n_views)
    held = (index % every == 0) if every > 0 else np.zeros(n_views, bool)
    if held.all():
        held[:] = False
    return index[~held], index[held]


def fit_masks(depth: np.ndarray, hole_close_px: int) -> np.ndarray:
    """Which pixels enter the loss: foreground, and background outside the closed foreground. [V, H, W] bool."""
    import cv2

    foreground = depth > 0
    if hole_close_px <= 0:
        return np.ones_like(foreground)
    kernel = np.ones((2 * hole_close_px + 1,) * 2, np.uint8)
    closed = np.stack([cv2.morphologyEx(f.astype(np.uint8), cv2.MORPH_CLOSE, kernel) > 0 for f in foreground])
    return foreground | ~closed

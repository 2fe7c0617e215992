"""Pinhole cameras and the predefined viewpoint sequences of PointGS (paper Sec. 3.3, Tables 3-5).

Conventions (docs/ARTIFACTS.md): OpenCV camera axes, x right, y down, z forward; ``world_to_camera`` maps homogeneous
world points to camera coordinates; pixel column ``i`` covers ``[i, i+1)``, so the principal point of a centred camera
is ``(W/2, H/2)``.

Elevation and azimuth are measured about an "up" axis (a unit world vector). Azimuth 0 lies along the first
horizontal basis vector of :func:`horizontal_basis` (world +x when up is +z), increasing counter-clockwise seen from
above; elevation > 0 puts the camera above the centre, looking down.

:func:`make_trajectory` is the single entry point used by both the ``project`` stage (cameras around the points of one
scene part) and the ``render`` stage (the same cameras around Gaussians trained elsewhere, where no views exist), so
it depends only on the points and the :class:`~pointgs_stages.geometry.project_config.ProjectConfig`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from pointgs_stages.errors import ConfigError, InputError



class TrajectorySettings(Protocol):
    """What :func:`make_trajectory` reads from a config: the project stage's ``ProjectConfig`` has these fields.

    A protocol rather than the class itself: these fields are all :func:`make_trajectory` depends on.
    """

    trajectory: str
    num_views: int
    width: int
    height: int
    fov_deg: float
    fill_fraction: float
    radius_scale: float
    elevation_start_deg: float
    elevation_end_deg: float | None
    elevation_step_deg: float
    azimuth_step_deg: float
    tiled_overlap: float
    tiled_tilt_deg: float
    up_axis: str

AXIS_NAMES = ("x", "y", "z")


def _unit(vector: np.ndarray, what: str) -> np.ndarray:
    norm = float(np.linalg.norm(vector))
    if not np.isfinite(norm) or norm < 1e-12:
        raise InputError(f"{what} has zero length or is not finite: {vector.tolist()}")
    return vector / norm


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """The world-to-camera matrix of a camera at ``eye`` looking at ``target`` (OpenCV axes).

    The camera's y axis (down in the image) is ``-up`` projected onto the image plane. When ``up`` is parallel to the
    viewing direction (looking straight down or up) the world axis least aligned with the view replaces it, so the
    image keeps a well-defined orientation instead of becoming NaN.

    Args:
        eye: camera centre in world coordinates. [3] (or [V, 3] for several cameras).
        target: point the optical axis passes through. [3] (or [V, 3]).
        up: world direction that should appear up in the image. [3].

    Returns:
        world_to_camera: rows 0-2 of the rotation are the camera x (right), y (down), z (forward) axes in world
        coordinates; translation ``-R @ eye``. [4, 4] (or [V, 4, 4]) float64.
    """
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    single = eye.ndim == 1 and target.ndim == 1
    eyes, targets = np.broadcast_arrays(np.atleast_2d(eye), np.atleast_2d(target))
    up = _unit(np.asarray(up, dtype=np.float64), "look_at up vector")
    view = targets - eyes
    length = np.linalg.norm(view, axis=1)
    if not (np.isfinite(length).all() and (length > 1e-12).all()):
        bad = int(np.argmin(np.where(np.isfinite(length), length, -1.0)))
        raise InputError(
            f"look_at view direction (target - eye) has zero length or is not finite: {view[bad].tolist()}"
        )
    forward = view / length[:, None]
    right = np.cross(forward, up)
    parallel = np.linalg.norm(right, axis=1) < 1e-6
    if parallel.any():
        fallback = np.eye(3)[np.argmin(np.abs(forward[parallel]), axis=1)]
        right[parallel] = np.cross(forward[parallel], fallback)
    right /= np.linalg.norm(right, axis=1, keepdims=True)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward], axis=1)
    world_to_camera = np.tile(np.eye(4), (len(eyes), 1, 1))
    world_to_camera[:, :3, :3] = rotation
    world_to_camera[:, :3, 3] = -np.einsum("vij,vj->vi", rotation, eyes)
    return world_to_camera[0] if single else world_to_camera


def camera_centers(world_to_camera: np.ndarray) -> np.ndarray:
    """Camera centres in world coordinates, ``-R^T t``.

    Args:
        world_to_camera: [V, 4, 4] (or [4, 4]).

    Returns:
        [V, 3] (or [3]).
    """
    world_to_camera = np.asarray(world_to_camera, dtype=np.float64)
    rotation = world_to_camera[..., :3, :3]
    translation = world_to_camera[..., :3, 3]
    return -np.einsum("...ji,...j->...i", rotation, translation)


def intrinsics(width: int, height: int, fov_deg: float) -> np.ndarray:
    """Pinhole intrinsics with square pixels and a centred principal point.

    Args:
        width: image width in pixels.
        height: image height in pixels.
        fov_deg: field of view across the SMALLER image side, in degrees (for square images, both).

    Returns:
        K: ``[[f, 0, W/2], [0, f, H/2], [0, 0, 1]]`` with ``f = (min(W, H) / 2) / tan(fov / 2)``. [3, 3] float64.
    """
    if int(width) <= 0 or int(height) <= 0:
        raise ConfigError(f"config key project.width/height: image size must be positive, got {width}x{height}")
    if not 0.0 < float(fov_deg) < 180.0:
        raise ConfigError(f"config key project.fov_deg: must lie in (0, 180), got {fov_deg}")
    focal = (min(width, height) / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    return np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0], [0.0, 0.0, 1.0]])


def horizontal_basis(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane perpendicular to ``up`` (right-handed: ``e1 x e2 = up``).

    For a world axis as up the basis is the next two axes in cyclic order (up = z gives x, y).
    """
    up = _unit(np.asarray(up, dtype=np.float64), "up vector")
    helper = np.roll(np.eye(3)[int(np.argmax(np.abs(up)))], 1)
    first = helper - np.dot(helper, up) * up
    first = first / np.linalg.norm(first)
    second = np.cross(up, first)
    return first, second


def ping_pong(start: float, step: float, count: int, end: float | None) -> np.ndarray:
    """``start + i * step`` for i < count, folded back and forth inside ``[start, end]`` (a triangle wave).

    Reflection rather than clamping keeps the elevations spread over the range when ``count * step`` exceeds it
    (with clamping, most views of a long sequence would sit at the end angle).

    Args:
        start: first value.
        step: signed increment per item.
        count: number of values.
        end: other end of the allowed range (either side of start); None = no bound.

    Returns:
        [count] float64.
    """
    raw = start + step * np.arange(count, dtype=np.float64)
    if end is None or end == start:
        return raw if end is None else np.full(count, float(start))
    span = abs(end - start)
    direction = 1.0 if end > start else -1.0
    # distance travelled from start towards end, folded into [0, span]
    travelled = np.mod((raw - start) * direction, 2.0 * span)
    folded = np.where(travelled > span, 2.0 * span - travelled, travelled)
    return start + direction * folded


def surround_trajectory(
    center: np.ndarray,
    radius: float,
    n_views: int,
    elevation_start_deg: float,
    elevation_step_deg: float,
    azimuth_step_deg: float,
    elevation_end_deg: float | None = None,
    up: np.ndarray = (0.0, 0.0, 1.0),
    azimuth_start_deg: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The paper's "surround" spiral: an orbit around ``center`` whose elevation and azimuth advance per view.

    View i sits at elevation ``e_i`` and azimuth ``a_i = azimuth_start + i * azimuth_step``, at distance ``radius``
    from the centre, looking at the centre. ``e_i = start + i * step`` when ``elevation_end_deg`` is None; otherwise
    the elevation ping-pongs inside ``[start, end]`` (see :func:`ping_pong`); the sign of the step is taken from the
    direction of ``end`` relative to ``start`` so that ``0 -> -45`` sweeps downwards.

    Args:
        center: orbit centre (and look-at target). [3].
        radius: camera distance from the centre.
        n_views: number of views V.
        elevation_start_deg: elevation of view 0, degrees.
        elevation_step_deg: elevation change per view (its magnitude when ``elevation_end_deg`` is given).
        azimuth_step_deg: azimuth change per view.
        elevation_end_deg: optional other end of the elevation range.
        up: world up direction the angles refer to. [3].
        azimuth_start_deg: azimuth of view 0.

    Returns:
        ``(eyes [V, 3], world_to_camera [V, 4, 4], elevations_deg [V], azimuths_deg [V])``.
    """
    if int(n_views) <= 0:
        raise ConfigError(f"config key project.num_views: must be positive, got {n_views}")
    if not np.isfinite(radius) or radius <= 0:
        raise InputError(f"surround trajectory radius must be positive and finite, got {radius}")
    center = np.asarray(center, dtype=np.float64)
    up = _unit(np.asarray(up, dtype=np.float64), "up vector")
    step = float(elevation_step_deg)
    if elevation_end_deg is not None:
        step = math.copysign(abs(step), elevation_end_deg - elevation_start_deg)
    elevations = ping_pong(float(elevation_start_deg), step, int(n_views), elevation_end_deg)
    if np.any(np.abs(elevations) >= 90.0):
        raise ConfigError(
            "config keys project.elevation_*: the surround trajectory reaches |elevation| >= 90 deg "
            f"(max {np.abs(elevations).max():.1f}); give an elevation_end_deg or a smaller step"
        )
    azimuths = azimuth_start_deg + azimuth_step_deg * np.arange(int(n_views), dtype=np.float64)
    first, second = horizontal_basis(up)
    el, az = np.radians(elevations), np.radians(azimuths)
    directions = (
        (np.cos(el) * np.cos(az))[:, None] * first
        + (np.cos(el) * np.sin(az))[:, None] * second
        + np.sin(el)[:, None] * up
    )
    eyes = center + radius * directions
    world_to_camera = look_at(eyes, center[None], up)
    return eyes, world_to_camera, elevations, azimuths


def tiled_trajectory(
    bounds_min: np.ndarray,
    bounds_max: np.ndarray,
    n_views: int,
    fov_deg: float,
    up: np.ndarray = (0.0, 0.0, 1.0),
    look_down: bool = True,
    tilt_deg: float = 30.0,
    overlap: float = 1.5,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """The paper's "tiled" trajectory: a grid of cameras over the part, looking down (or up) at it.

    The grid covers the horizontal extent of the bounds with about ``n_views`` cells (rows x columns following the
    aspect ratio; the last row is filled from the start so exactly ``n_views`` cameras come back). Each camera hovers
    above the top (or below the bottom, ``look_down=False``) at a height where its view of the far bound spans
    ``overlap`` cells, and tilts outwards by up to ``tilt_deg`` at the border of the grid so the inner faces of walls
    are seen as well as the floor (or ceiling).

    Args:
        bounds_min: lower corner of the part's bounding box. [3].
        bounds_max: upper corner. [3].
        n_views: number of cameras.
        fov_deg: field of view (smaller image side), degrees; sets the hover height.
        up: world up direction. [3].
        look_down: cameras above looking down (True) or below looking up.
        tilt_deg: outward tilt at the grid border, degrees.
        overlap: footprint of one camera at the far bound, in grid cells.

    Returns:
        ``(eyes [V, 3], world_to_camera [V, 4, 4], info)`` with ``info`` the grid shape and hover height.
    """
    if int(n_views) <= 0:
        raise ConfigError(f"config key project.num_views: must be positive, got {n_views}")
    bounds_min = np.asarray(bounds_min, dtype=np.float64)
    bounds_max = np.asarray(bounds_max, dtype=np.float64)
    up = _unit(np.asarray(up, dtype=np.float64), "up vector")
    first, second = horizontal_basis(up)
    corners = np.array(np.meshgrid(*zip(bounds_min, bounds_max), indexing="ij")).reshape(3, -1).T
    along = [corners @ axis for axis in (first, second, up)]
    lows = np.array([a.min() for a in along])
    highs = np.array([a.max() for a in along])
    extent = np.maximum(highs - lows, 1e-6)
    aspect = extent[0] / extent[1]
    cols = max(1, int(round(math.sqrt(n_views * aspect))))
    rows = max(1, int(math.ceil(n_views / cols)))
    cell = max(extent[0] / cols, extent[1] / rows)
    hover = overlap * cell / (2.0 * math.tan(math.radians(fov_deg) / 2.0))
    grid_u = lows[0] + (np.arange(cols) + 0.5) * extent[0] / cols
    grid_v = lows[1] + (np.arange(rows) + 0.5) * extent[1] / rows
    uu, vv = np.meshgrid(grid_u, grid_v, indexing="xy")
    uu, vv = uu.ravel()[:n_views], vv.ravel()[:n_views]
    height = highs[2] + hover if look_down else lows[2] - hover
    far = lows[2] if look_down else highs[2]
    # outward offset of the look-at point: zero at the grid centre, tan(tilt) * depth at the border
    mid_u, mid_v = (lows[0] + highs[0]) / 2.0, (lows[1] + highs[1]) / 2.0
    depth = abs(height - far)
    tilt = math.tan(math.radians(tilt_deg)) * depth
    offset_u = (uu - mid_u) / (extent[0] / 2.0) * tilt
    offset_v = (vv - mid_v) / (extent[1] / 2.0) * tilt
    eyes = uu[:, None] * first + vv[:, None] * second + height * up
    targets = (uu + offset_u)[:, None] * first + (vv + offset_v)[:, None] * second + far * up
    # image "up" along the grid's second axis: looking straight down, the world up is parallel to the view
    world_to_camera = look_at(eyes, targets, second)
    info = {"rows": rows, "cols": cols, "hover_m": float(hover), "look_down": bool(look_down)}
    return eyes, world_to_camera, info


def resolve_up(xyz: np.ndarray, up_axis: str) -> np.ndarray:
    """The up direction for a config value: ``"x"``/``"y"``/``"z"`` or ``"auto"`` (the shortest extent axis).

    Args:
        xyz: points. [M, 3].
        up_axis: config value.

    Returns:
        Unit world axis (positive direction). [3].
    """
    if up_axis in AXIS_NAMES:
        return np.eye(3)[AXIS_NAMES.index(up_axis)]
    if up_axis == "auto":
        low, high = np.percentile(xyz, [0.5, 99.5], axis=0)
        return np.eye(3)[int(np.argmin(high - low))]
    raise ConfigError(f"config key project.up_axis: {up_axis!r} is not one of auto, x, y, z")


def check_points(xyz: np.ndarray, what: str) -> np.ndarray:
    """Refuses an empty or non-finite point array (the error names ``what``, e.g. the file)."""
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise InputError(f"{what}: expected points of shape [M, 3], got {list(xyz.shape)}")
    if len(xyz) == 0:
        raise InputError(f"{what}: the point cloud is empty")
    bad = ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        first = int(np.argmax(bad))
        raise InputError(f"{what}: {int(bad.sum())} points have NaN/inf coordinates (first at row {first})")
    return xyz


def make_trajectory(
    xyz: np.ndarray,
    config: TrajectorySettings,
    elevation_start_deg: float | None = None,
    elevation_end_deg: float | None = None,
    up: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """The cameras of one scene part: intrinsics, poses and a JSON-able description.

    The orbit centre is the centre of the points' robust bounding box (0.5-99.5 percentiles, so a few stray points do
    not move the cameras). The surround radius is the smallest at which all eight corners of that box stay within
    ``fill_fraction`` of the half image in every view (bisection, starting from the radius at which the box's
    bounding sphere fills ``fill_fraction`` of the field of view), times ``radius_scale``. So the part fills the
    frame in its tightest view.

    Args:
        xyz: the part's points (or Gaussian centres). [M, 3].
        config: the project stage's config (trajectory kind, V, steps, resolution, fov, fill).
        elevation_start_deg: first elevation; None = ``config.elevation_start_deg``.
        elevation_end_deg: elevation bound; None = ``config.elevation_end_deg`` (which may itself be None).
            For the tiled trajectory the sign decides looking down (>= 0) or up (< 0).
        up: world up direction [3]; None = from ``config.up_axis``.

    Returns:
        ``(K [3, 3], world_to_camera [V, 4, 4], info)``; ``info`` holds every parameter needed to recreate the
        cameras (kind, centre, radius, up, angles or grid) and is stored as the ``trajectory`` attribute.
    """
    xyz = check_points(np.asarray(xyz, dtype=np.float64), "make_trajectory points")
    if config.num_views <= 0:
        raise ConfigError(f"config key project.num_views: must be positive, got {config.num_views}")
    K = intrinsics(config.width, config.height, config.fov_deg)
    if not 0.0 < config.fill_fraction <= 1.0:
        raise ConfigError(f"config key project.fill_fraction: must lie in (0, 1], got {config.fill_fraction}")
    if config.radius_scale <= 0:
        raise ConfigError(f"config key project.radius_scale: must be positive, got {config.radius_scale}")
    start = config.elevation_start_deg if elevation_start_deg is None else float(elevation_start_deg)
    end = config.elevation_end_deg if elevation_end_deg is None else float(elevation_end_deg)
    up = resolve_up(xyz, config.up_axis) if up is None else _unit(np.asarray(up, dtype=np.float64), "up vector")
    low, high = np.percentile(xyz, [0.5, 99.5], axis=0)
    center = (low + high) / 2.0
    sphere = max(float(np.linalg.norm(high - low)) / 2.0, 1e-3)
    info: dict[str, Any] = {
        "kind": config.trajectory,
        "num_views": int(config.num_views),
        "up": up.tolist(),
        "center": center.tolist(),
        "bounds_min": low.tolist(),
        "bounds_max": high.tolist(),
        "fov_deg": float(config.fov_deg),
        "width": int(config.width),
        "height": int(config.height),
    }
    if config.trajectory == "surround":
        # the bounding sphere inside the cone of fill * fov always fits; shrink the orbit until the box's corners
        # touch the frame in the tightest view, so elongated or flat parts fill the images too
        sphere_radius = sphere / math.sin(math.radians(config.fill_fraction * config.fov_deg) / 2.0)
        corners = np.array(np.meshgrid(*zip(low, high), indexing="ij")).reshape(3, -1).T

        def fits(radius: float) -> bool:
            _, poses, _, _ = surround_trajectory(
                center, radius, config.num_views, start, config.elevation_step_deg, config.azimuth_step_deg, end, up
            )
            camera = np.einsum("vij,cj->vci", poses[:, :3, :3], corners) + poses[:, None, :3, 3]
            if np.any(camera[..., 2] <= 1e-6):
                return False
            u = K[0, 0] * camera[..., 0] / camera[..., 2]
            v = K[1, 1] * camera[..., 1] / camera[..., 2]
            return bool(np.all(np.abs(u) <= config.fill_fraction * K[0, 2])
                        and np.all(np.abs(v) <= config.fill_fraction * K[1, 2]))  # fmt: skip

        inside, outside = sphere_radius, sphere * 1e-3
        for _ in range(30):  # ~1e-9 relative
            middle = (inside + outside) / 2.0
            inside, outside = (middle, outside) if fits(middle) else (inside, middle)
        radius = config.radius_scale * inside
        _, world_to_camera, elevations, azimuths = surround_trajectory(
            center, radius, config.num_views, start, config.elevation_step_deg, config.azimuth_step_deg, end, up
        )
        info.update(
            radius=float(radius),
            elevation_start_deg=float(start),
            elevation_end_deg=None if end is None else float(end),
            elevation_step_deg=float(config.elevation_step_deg),
            azimuth_step_deg=float(config.azimuth_step_deg),
            elevation_range_deg=[float(elevations.min()), float(elevations.max())],
        )
    elif config.trajectory == "tiled":
        # the part is seen from the side the surround sweep would look from (lower part from above)
        look_down = (end if end is not None and end != 0 else start if start != 0 else 1.0) >= 0
        _, world_to_camera, grid = tiled_trajectory(
            low, high, config.num_views, config.fov_deg, up, look_down, config.tiled_tilt_deg, config.tiled_overlap
        )
        info.update(grid, tilt_deg=float(config.tiled_tilt_deg), overlap=float(config.tiled_overlap))
    else:
        raise ConfigError(f"config key project.trajectory: {config.trajectory!r} is not one of surround, tiled")
    return K, world_to_camera, info


# ----------------------------------------------------------------------------------------------------------------
# Checks of given cameras (the fit and render stages)
# ----------------------------------------------------------------------------------------------------------------


def check_cameras(path: Path, K: np.ndarray, world_to_camera: np.ndarray, width: int, height: int) -> None:
    """Refuses cameras of the wrong shape or with non-finite entries, naming ``path``."""
    if K.shape != (3, 3):
        raise InputError(f"{path}: K has shape {K.shape}, expected (3, 3)")
    if world_to_camera.ndim != 3 or world_to_camera.shape[1:] != (4, 4):
        raise InputError(f"{path}: world_to_camera has shape {world_to_camera.shape}, expected (V, 4, 4)")
    if len(world_to_camera) == 0:
        raise InputError(f"{path}: holds zero views")
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(world_to_camera))):
        raise InputError(f"{path}: K or world_to_camera holds NaN/inf")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"{path}: K has non-positive focal lengths {K[0, 0]}, {K[1, 1]}")
    if width < 1 or height < 1:
        raise InputError(f"{path}: image size {width}x{height} is empty")


def count_in_front(means: np.ndarray, world_to_camera: np.ndarray, near: float = 0.01) -> np.ndarray:
    """Number of centres in front of each camera (camera z > near). [V]."""
    z = np.einsum("vj,nj->vn", world_to_camera[:, 2, :3], means) + world_to_camera[:, 2, 3][:, None]
    return (z > near).sum(axis=1)


def check_in_front(means: np.ndarray, world_to_camera: np.ndarray, source: str) -> None:
    """Raises InputError naming ``source`` and the views where every Gaussian is behind the camera."""
    counts = count_in_front(means, world_to_camera)
    empty = np.flatnonzero(counts == 0)
    if len(empty):
        raise InputError(
            f"{source}: every Gaussian is behind the camera in {len(empty)} of {len(counts)} views "
            f"(first: view {int(empty[0])}); cameras and Gaussians do not belong together"
        )


# ----------------------------------------------------------------------------------------------------------------
# Back-projection of rendered depth (used by the segment stage)
# ----------------------------------------------------------------------------------------------------------------


def backproject(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame 3D points of every pixel centre (OpenCV, pixel centre at i + 0.5).

    Args:
        depth: camera z per pixel (0 = none). [H, W].
        K: intrinsics. [3, 3].

    Returns:
        Camera-frame points (zero where depth is 0). [H, W, 3] float64.
    """
    height, width = depth.shape
    d = depth.astype(np.float64)
    u = np.arange(width, dtype=np.float64) + 0.5
    v = np.arange(height, dtype=np.float64) + 0.5
    x = (u[None, :] - K[0, 2]) / K[0, 0] * d
    y = (v[:, None] - K[1, 2]) / K[1, 1] * d
    return np.stack([x, y, d], axis=-1)


def camera_to_world(points: np.ndarray, world_to_camera: np.ndarray) -> np.ndarray:
    """Maps camera-frame points to world coordinates. points [..., 3], world_to_camera [4, 4] -> [..., 3]."""
    rotation = world_to_camera[:3, :3].astype(np.float64)
    translation = world_to_camera[:3, 3].astype(np.float64)
    return (points - translation) @ rotation

"""Stage ``project``: render one scene part's points to V images from a predefined camera sequence (paper Sec. 3.3).

Each view holds RGB, depth (camera z, 0 = background) and the index of the visible point per pixel (into the scene's
points.h5, -1 = background), made by a z-buffer in which every point is a flat disc facing the camera: its world
radius is ``splat_scale`` times the distance to its ``splat_knn``-th neighbour (the local point spacing, so dense
surfaces come out closed), projected to pixels and capped at ``max_splat_px``. A pixel belongs to a point's disc when
the pixel centre lies inside it; the pixel containing the projected point is always drawn. Nearest point wins; equal
depths go to the smaller point index.

Occlusion: cameras orbiting outside a room look through its near walls. Besides the partition into halves seen from
above/below, ``backface_cull`` removes, per view, points whose normal (PCA of the ``normal_knn`` neighbours, oriented
towards the part's interior point) faces away from the camera, which opens the near walls like a dollhouse. It is
OFF by default, chosen by the coverage of ``bench/project.py`` (the fraction of points seen in at least
``coverage_min_views`` views), which culling lowers on the real S3DIS room: walls and boards are then seen only
from inside, from far away (docs/RESULTS.md, "Fit"). Culled views are also inconsistent with one opaque scene (a
wall shows from one side only), which 3D-GS cannot represent. At this resolution coverage is limited by points
competing for pixels more than by occlusion.

The z-buffer kernel is numba (parallel over views, projection fused in); :func:`render_depth_index_reference` (numpy)
is the plain version it is tested against.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit, prange
from scipy.spatial import cKDTree

from pointgs_stages.geometry.cameras import camera_centers, check_points, make_trajectory
from pointgs_stages.cli import Progress, config_to_dict, exit_process, run_stage
from pointgs_stages.errors import InputError
from pointgs_stages.geometry.project_config import ProjectConfig
from pointgs_stages.io import atomic_path, read_h5, write_h5

log = logging.getLogger("pointgs.project")


# ----------------------------------------------------------------------------------------------------------------
# geometry


def neighbour_geometry(
    xyz: np.ndarray, splat_knn: int, normal_knn: int | None, interior_point: np.ndarray | None, threads: int = 1
) -> tuple[np.ndarray, np.ndarray | None]:
    """Local point spacing and (optionally) interior-oriented normals from one kNN query.

    Args:
        xyz: points. [M, 3].
        splat_knn: spacing = distance to this neighbour (self excluded; clipped to M - 1).
        normal_knn: neighbours for PCA normals; None = no normals.
        interior_point: normals are flipped to point towards it (the room's inside). [3].
        threads: cKDTree workers.

    Returns:
        ``(spacing [M] float64, normals [M, 3] float32 or None)``. A single point has spacing 0.
    """
    count = len(xyz)
    if count < 2:
        return np.zeros(count), (np.tile(np.float32([0, 0, 1]), (count, 1)) if normal_knn else None)
    k_spacing = min(splat_knn, count - 1)
    k_normals = min(normal_knn or 0, count - 1)
    k = max(k_spacing, k_normals) + 1
    distances, neighbours = cKDTree(xyz).query(xyz, k=k, workers=max(1, threads))
    spacing = distances[:, k_spacing]
    normals = None
    if normal_knn:
        normals = np.empty((count, 3), dtype=np.float32)
        xyz32 = xyz.astype(np.float32)
        for begin in range(0, count, 65536):  # bounded memory: 65536 x k x 3 floats at a time
            block = neighbours[begin : begin + 65536, : k_normals + 1]
            local = xyz32[block]
            local = local - local.mean(axis=1, keepdims=True)
            covariance = np.einsum("mki,mkj->mij", local, local)
            _, vectors = np.linalg.eigh(covariance)
            normals[begin : begin + 65536] = vectors[:, :, 0]
        if interior_point is not None:
            towards = np.asarray(interior_point, dtype=np.float32) - xyz32
            flip = np.einsum("mi,mi->m", normals, towards) < 0
            normals[flip] *= -1.0
    return spacing, normals


def project_points(
    xyz: np.ndarray,
    world_to_camera: np.ndarray,
    K: np.ndarray,
    radius_world: np.ndarray,
    width: int,
    height: int,
    max_splat_px: float,
    near: float,
    normals: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pixel coordinates, depth and disc radius (pixels) of every point in one view (numpy reference).

    Written element by element in the same operation order as :func:`_render_kernel`, so both give bit-identical
    results (IEEE arithmetic, no BLAS reordering).

    Args:
        xyz: points. [M, 3] float64.
        world_to_camera: [4, 4].
        K: [3, 3].
        radius_world: disc radius per point, metres. [M].
        width, height: image size.
        max_splat_px: cap on the pixel radius.
        near: near plane (camera z).
        normals: interior-oriented normals for backface culling, or None. [M, 3].

    Returns:
        ``(u, v, z, r)`` each [M] float64; points that are not drawn (behind the near plane, disc wholly outside the
        image, or culled back faces) have ``z = -1`` and ``u = v = r = 0``.
    """
    rotation = np.asarray(world_to_camera, dtype=np.float64)[:3, :3]
    translation = np.asarray(world_to_camera, dtype=np.float64)[:3, 3]
    px, py, pz = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    x = rotation[0, 0] * px + rotation[0, 1] * py + rotation[0, 2] * pz + translation[0]
    y = rotation[1, 0] * px + rotation[1, 1] * py + rotation[1, 2] * pz + translation[1]
    z = rotation[2, 0] * px + rotation[2, 1] * py + rotation[2, 2] * pz + translation[2]
    safe_z = np.where(z > near, z, 1.0)
    u = K[0, 0] * x / safe_z + K[0, 2]
    v = K[1, 1] * y / safe_z + K[1, 2]
    r = np.minimum(K[0, 0] * radius_world / safe_z, max_splat_px)
    valid = (z > near) & (u > -r - 1.0) & (u < width + r + 1.0) & (v > -r - 1.0) & (v < height + r + 1.0)
    if normals is not None:
        eye = camera_centers(world_to_camera)
        # n . (eye - p) < 0: the surface's inside faces away from this camera
        facing = normals[:, 0] * (eye[0] - px) + normals[:, 1] * (eye[1] - py) + normals[:, 2] * (eye[2] - pz)
        valid &= facing >= 0.0
    return np.where(valid, u, 0.0), np.where(valid, v, 0.0), np.where(valid, z, -1.0), np.where(valid, r, 0.0)


# ----------------------------------------------------------------------------------------------------------------
# z-buffer: numba kernel and its numpy reference


@njit(parallel=True, cache=True)
def _render_kernel(
    xyz, rotations, translations, eyes, fx, fy, cx, cy, radius_world, max_px, near, width, height, normals, cull
):  # pragma: no cover - compiled; tested against render_reference
    views = rotations.shape[0]
    count = xyz.shape[0]
    depth = np.full((views, height, width), np.inf)
    index = np.full((views, height, width), -1, dtype=np.int32)
    for c in prange(views):
        rot = rotations[c]
        for i in range(count):
            px = xyz[i, 0]
            py = xyz[i, 1]
            pz = xyz[i, 2]
            zi = rot[2, 0] * px + rot[2, 1] * py + rot[2, 2] * pz + translations[c, 2]
            if not zi > near:
                continue
            if cull:
                facing = (normals[i, 0] * (eyes[c, 0] - px) + normals[i, 1] * (eyes[c, 1] - py)
                          + normals[i, 2] * (eyes[c, 2] - pz))  # fmt: skip
                if facing < 0.0:
                    continue
            xi = rot[0, 0] * px + rot[0, 1] * py + rot[0, 2] * pz + translations[c, 0]
            yi = rot[1, 0] * px + rot[1, 1] * py + rot[1, 2] * pz + translations[c, 1]
            ui = fx * xi / zi + cx
            vi = fy * yi / zi + cy
            ri = min(fx * radius_world[i] / zi, max_px)
            if not (ui > -ri - 1.0 and ui < width + ri + 1.0 and vi > -ri - 1.0 and vi < height + ri + 1.0):
                continue
            col0 = int(math.floor(ui))
            row0 = int(math.floor(vi))
            reach = int(math.ceil(ri))
            r2 = ri * ri
            for dy in range(-reach, reach + 1):
                row = row0 + dy
                if row < 0 or row >= height:
                    continue
                off_y = (row + 0.5) - vi
                for dx in range(-reach, reach + 1):
                    col = col0 + dx
                    if col < 0 or col >= width:
                        continue
                    off_x = (col + 0.5) - ui
                    if off_x * off_x + off_y * off_y <= r2 or (dx == 0 and dy == 0):
                        # strict < with ascending i: equal depths keep the smaller index
                        if zi < depth[c, row, col]:
                            depth[c, row, col] = zi
                            index[c, row, col] = i
    return depth, index


def render_depth_index(
    xyz: np.ndarray,
    world_to_camera: np.ndarray,
    K: np.ndarray,
    radius_world: np.ndarray,
    width: int,
    height: int,
    max_splat_px: float,
    near: float,
    normals: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Z-buffers every point as a disc into each view (numba, parallel over views).

    Args:
        xyz: points. [M, 3].
        world_to_camera: [C, 4, 4].
        K: [3, 3].
        radius_world: disc radius per point, metres. [M].
        width, height: image size.
        max_splat_px: cap on the disc radius in pixels.
        near: near plane.
        normals: interior-oriented normals to cull back faces with, or None. [M, 3].

    Returns:
        ``(depth [C, H, W] float64 with inf = background, index [C, H, W] int32 into xyz with -1 = background)``.
    """
    world_to_camera = np.asarray(world_to_camera, dtype=np.float64)
    cull = normals is not None
    return _render_kernel(
        np.ascontiguousarray(xyz, dtype=np.float64), np.ascontiguousarray(world_to_camera[:, :3, :3]),
        np.ascontiguousarray(world_to_camera[:, :3, 3]), np.ascontiguousarray(camera_centers(world_to_camera)),
        float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
        np.ascontiguousarray(radius_world, dtype=np.float64), float(max_splat_px), float(near), int(width),
        int(height), np.ascontiguousarray(normals if cull else np.zeros((1, 3)), dtype=np.float64), cull,
    )  # fmt: skip


def raster_reference(u: np.ndarray, v: np.ndarray, z: np.ndarray, r: np.ndarray, width: int, height: int):
    """The z-buffer of one view in plain numpy: expand every disc to its pixels, sort by (pixel, depth, point index)
    and keep the first entry of each pixel.

    Args:
        u, v: pixel coordinates of the disc centres. [M] float64.
        z: camera depth; <= 0 = not drawn. [M] float64.
        r: disc radius in pixels. [M] float64.
        width, height: image size.

    Returns:
        ``(depth [H, W] float64, inf = background; index [H, W] int32, -1 = background)``.
    """
    drawn = np.nonzero(z > 0)[0]
    u, v, z, r = u[drawn], v[drawn], z[drawn], r[drawn]
    reach = int(np.ceil(r.max())) if len(r) else 0
    col0, row0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    pixel_parts, depth_parts, point_parts = [np.zeros(0, np.int64)], [np.zeros(0)], [np.zeros(0, np.int64)]
    for dy in range(-reach, reach + 1):
        for dx in range(-reach, reach + 1):
            row, col = row0 + dy, col0 + dx
            off_y = (row.astype(np.float64) + 0.5) - v
            off_x = (col.astype(np.float64) + 0.5) - u
            inside = (off_x * off_x + off_y * off_y <= r * r) | (dx == 0 and dy == 0)
            inside &= (abs(dx) <= np.ceil(r)) & (abs(dy) <= np.ceil(r))
            inside &= (row >= 0) & (row < height) & (col >= 0) & (col < width)
            pixel_parts.append(row[inside] * width + col[inside])
            depth_parts.append(z[inside])
            point_parts.append(drawn[inside])
    pixels = np.concatenate(pixel_parts)
    depths = np.concatenate(depth_parts)
    points = np.concatenate(point_parts)
    order = np.lexsort((points, depths, pixels))
    pixels, depths, points = pixels[order], depths[order], points[order]
    first = np.ones(len(pixels), dtype=bool)
    first[1:] = pixels[1:] != pixels[:-1]
    depth = np.full(height * width, np.inf)
    index = np.full(height * width, -1, dtype=np.int32)
    depth[pixels[first]] = depths[first]
    index[pixels[first]] = points[first]
    return depth.reshape(height, width), index.reshape(height, width)


def render_depth_index_reference(
    xyz, world_to_camera, K, radius_world, width, height, max_splat_px, near, normals=None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`render_depth_index` from :func:`project_points` and :func:`raster_reference`, one view at a time."""
    results = [
        raster_reference(*project_points(np.asarray(xyz, dtype=np.float64), pose, K, radius_world, width, height,
                                         max_splat_px, near, normals), width, height)  # fmt: skip
        for pose in np.asarray(world_to_camera, dtype=np.float64)
    ]
    return np.stack([d for d, _ in results]), np.stack([i for _, i in results])


# ----------------------------------------------------------------------------------------------------------------
# views


@dataclass
class RenderedViews:
    """The rendered images of one part (indices local to the part's points).

    Attributes:
        rgb: [V, H, W, 3] uint8.
        depth: camera z, 0 = background. [V, H, W] float32.
        index: visible point (0..M-1), -1 = background. [V, H, W] int32.
        views_per_point: number of views in which each point wins at least one pixel. [M] int32.
    """

    rgb: np.ndarray
    depth: np.ndarray
    index: np.ndarray
    views_per_point: np.ndarray


def render_views(
    xyz: np.ndarray,
    rgb: np.ndarray,
    K: np.ndarray,
    world_to_camera: np.ndarray,
    config: ProjectConfig,
    interior_point: np.ndarray | None = None,
    threads: int = 1,
) -> RenderedViews:
    """Renders the points from every camera with splatted discs and a z-buffer.

    Args:
        xyz: the part's points. [M, 3].
        rgb: their colours. [M, 3] uint8.
        K: intrinsics. [3, 3].
        world_to_camera: [V, 4, 4].
        config: splat, culling and image-size parameters.
        interior_point: where normals are oriented for backface culling (default: the points' bounding-box
            centre). [3].
        threads: kNN workers.

    Returns:
        The views, indices local to ``xyz``.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    views, count = len(world_to_camera), len(xyz)
    width, height = config.width, config.height
    if interior_point is None:
        interior_point = (xyz.min(axis=0) + xyz.max(axis=0)) / 2.0
    spacing, normals = neighbour_geometry(
        xyz, config.splat_knn, config.normal_knn if config.backface_cull else None, interior_point, threads
    )
    radius_world = config.splat_scale * spacing
    out_depth = np.zeros((views, height, width), dtype=np.float32)
    out_index = np.full((views, height, width), -1, dtype=np.int32)
    views_per_point = np.zeros(count, dtype=np.int32)
    seen = np.zeros(count, dtype=bool)
    progress = Progress(views, "project: views")
    for begin in range(0, views, config.views_per_chunk):
        end = min(views, begin + config.views_per_chunk)
        depth, index = render_depth_index(xyz, world_to_camera[begin:end], K, radius_world, width, height,
                                          config.max_splat_px, config.near_m, normals)  # fmt: skip
        out_depth[begin:end] = np.where(np.isfinite(depth), depth, 0.0)
        out_index[begin:end] = index
        for local in index:
            seen[local[local >= 0]] = True
            views_per_point += seen
            seen[:] = False
        progress.update(end)
    out_rgb = np.zeros((views, height, width, 3), dtype=np.uint8)
    foreground = out_index >= 0
    out_rgb[foreground] = np.asarray(rgb, dtype=np.uint8)[out_index[foreground]]
    return RenderedViews(out_rgb, out_depth, out_index, views_per_point)


def coverage(views_per_point: np.ndarray, min_views: int) -> float:
    """Fraction of points visible in at least ``min_views`` views."""
    return float(np.mean(views_per_point >= min_views)) if len(views_per_point) else 0.0


def make_contact_sheet(
    rgb: np.ndarray, depth: np.ndarray, n_views: int, columns: int = 4, tile: int = 256
) -> np.ndarray:
    """A grid of ``n_views`` evenly spaced views, each as RGB beside its colour-mapped depth.

    Args:
        rgb: [V, H, W, 3] uint8.
        depth: [V, H, W] float32 (0 = background, drawn black).
        n_views: views on the sheet (at most V).
        columns: views per row.
        tile: longer side of each image on the sheet, pixels.

    Returns:
        The sheet as a BGR image for cv2. [rows * h, columns * 2 * w, 3] uint8.
    """
    import cv2

    views = len(rgb)
    chosen = np.unique(np.linspace(0, views - 1, max(1, min(n_views, views))).round().astype(int))
    height, width = rgb.shape[1:3]
    scale = min(1.0, tile / max(height, width))
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    valid = depth[depth > 0]
    near, far = (np.percentile(valid, [1, 99]) if len(valid) else (0.0, 1.0))
    tiles = []
    for view in chosen:
        color = cv2.cvtColor(rgb[view], cv2.COLOR_RGB2BGR)
        scaled = np.clip((depth[view] - near) / max(far - near, 1e-6), 0, 1)
        mapped = cv2.applyColorMap((255 * (1 - scaled)).astype(np.uint8), cv2.COLORMAP_TURBO)
        mapped[depth[view] <= 0] = 0
        pair = np.concatenate([cv2.resize(color, size, interpolation=cv2.INTER_AREA),
                               cv2.resize(mapped, size, interpolation=cv2.INTER_NEAREST)], axis=1)  # fmt: skip
        cv2.putText(pair, str(int(view)), (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
        tiles.append(pair)
    columns = min(columns, len(tiles))
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.concatenate(tiles[i : i + columns], axis=1) for i in range(0, len(tiles), columns)]
    return np.concatenate(rows, axis=0)


# ----------------------------------------------------------------------------------------------------------------
# stage


def select_part(parts_path: Path, part: str, num_points: int) -> tuple[np.ndarray, dict[str, Any]]:
    """The indices (into points.h5) and description of one part of parts.h5.

    Raises:
        InputError: the part is unknown, empty, or parts.h5 was made for another number of points.
    """
    data, attrs = read_h5(parts_path, "partition", ["part_of_point"])
    part_of_point = data["part_of_point"]
    if len(part_of_point) != num_points:
        raise InputError(
            f"{parts_path}: part_of_point has {len(part_of_point)} entries but the points file has {num_points} "
            "points (made from another scene?)"
        )
    descriptions = attrs.get("parts") or []
    names = [d["name"] for d in descriptions]
    if part not in names:
        raise InputError(f"{parts_path}: no part {part!r} (parts: {', '.join(names) or 'none'})")
    number = names.index(part)
    point_index = np.nonzero(part_of_point == number)[0].astype(np.int32)
    if len(point_index) == 0:
        raise InputError(f"{parts_path}: part {part!r} has no points")
    return point_index, descriptions[number]


def trajectory_for_part(xyz: np.ndarray, config: ProjectConfig, description: dict[str, Any]):
    """``make_trajectory`` with the part's elevation range and split axis (config values where the part has none).

    Args:
        xyz: the part's points (or Gaussian centres). [M, 3].
        config: project config.
        description: the part's dict from parts.h5's ``parts`` attribute.

    Returns:
        ``(K, world_to_camera, info)`` as :func:`~pointgs_stages.geometry.cameras.make_trajectory`.
    """
    start = description.get("elevation_start_deg")
    end = description.get("elevation_end_deg")
    if start is None:
        start, end = config.elevation_start_deg, config.elevation_end_deg
    axis = description.get("split_axis")
    up = None if axis is None else np.eye(3)[int(axis)]
    K, world_to_camera, info = make_trajectory(xyz, config, start, end, up)
    info.update(part=description.get("name"), role=description.get("role"))
    return K, world_to_camera, info


def run(
    config: ProjectConfig, threads: int, points: Path, parts: Path, views: Path, contact_sheet: Path, part: str
) -> None:
    """Renders one scene part's points to V views (RGB, depth, visible-point index) and a contact sheet."""
    import cv2

    start_time = time.perf_counter()
    config.validate()
    data, _ = read_h5(points, "ingest", ["xyz", "rgb"])
    xyz = check_points(data["xyz"], str(points))
    rgb = data["rgb"]
    if rgb.shape != xyz.shape:
        raise InputError(f"{points}: rgb has shape {list(rgb.shape)}, xyz {list(xyz.shape)}")
    point_index, description = select_part(parts, part, len(xyz))
    part_xyz = xyz[point_index].astype(np.float64)
    K, world_to_camera, info = trajectory_for_part(part_xyz, config, description)
    log.info(
        "%s part %s (%s): %d of %d points, %s trajectory, %d views %dx%d, elevation %s, radius %s m",
        points, part, description.get("role"), len(point_index), len(xyz), config.trajectory, config.num_views,
        config.width, config.height, info.get("elevation_range_deg"), round(info.get("radius", 0.0), 2),
    )  # fmt: skip
    interior = description.get("interior_point")
    rendered = render_views(part_xyz, rgb[point_index], K, world_to_camera, config,
                            None if interior is None else np.asarray(interior), threads)  # fmt: skip
    covered = coverage(rendered.views_per_point, config.coverage_min_views)
    foreground = float(np.mean(rendered.index >= 0))
    log.info(
        "part %s: coverage %.1f %% of points in >= %d views, %.1f %% never seen, foreground %.1f %% of pixels",
        part, 100 * covered, config.coverage_min_views, 100 * np.mean(rendered.views_per_point == 0),
        100 * foreground,
    )  # fmt: skip
    index = np.where(rendered.index >= 0, point_index[np.maximum(rendered.index, 0)], -1).astype(np.int32)
    if config.contact_sheet_views:
        sheet = make_contact_sheet(rendered.rgb, rendered.depth, config.contact_sheet_views)
    else:  # an empty sheet keeps the declared output
        sheet = np.zeros((1, 1, 3), np.uint8)
    ok, png = cv2.imencode(".png", sheet)
    if not ok:  # pragma: no cover - cv2 always encodes a uint8 image
        raise RuntimeError("could not encode the contact sheet")
    write_h5(
        views, "project",
        {"K": K.astype(np.float32), "world_to_camera": world_to_camera.astype(np.float32), "rgb": rendered.rgb,
         "depth": rendered.depth, "index": index, "point_index": point_index,
         "views_per_point": rendered.views_per_point},
        params=config_to_dict(config),
        attrs={"width": config.width, "height": config.height, "part": part, "trajectory": info,
               "coverage": covered, "coverage_min_views": config.coverage_min_views, "num_views": config.num_views,
               "foreground_fraction": foreground},
    )  # fmt: skip
    with atomic_path(contact_sheet) as tmp:
        tmp.write_bytes(png.tobytes())
    log.info("wrote %s and %s in %.1f s", views, contact_sheet, time.perf_counter() - start_time)


def main(argv: list[str] | None = None) -> int:
    return run_stage(
        "project", run, ProjectConfig, inputs=["points", "parts"], outputs=["views", "contact_sheet"],
        options=["part"], argv=argv,
    )  # fmt: skip


if __name__ == "__main__":
    exit_process(main())

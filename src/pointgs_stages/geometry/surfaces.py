"""Whole surfaces: the large planes of a room (floor, walls, ceiling), found in 3D and kept in one piece.

PointGS's segments are pure, but a large surface arrives in pieces: on real ScanNet rooms a floor comes as 17-28
segments of one part, cut where the 2D masks were cut (texture, a patch of light, a rug's edge), and some of its
points ride in segments of the furniture standing on it. The dataset-level grouping names each piece on its own,
and the pieces of one floor land in different classes. A floor or a wall is one plane of the room whatever its
colour does and whatever stands in front of it, which is what SAM's largest masks see in the paper. This module
finds those planes in 3D, on the geometric superpoints of one scene
(:mod:`pointgs_stages.geometry.superpoints`, which follow normals and colour and so are flat pieces):

1. Each superpoint's plane: the PCA of its voxel centroids weighted by their points (:func:`segment_planes`); its
   *thickness* is the standard deviation along the normal. A superpoint is flat when it has at least
   ``min_voxels`` voxels and is thinner than ``max_thickness``.
2. Room planes (:func:`room_planes`), greedily, largest flat superpoint first: a superpoint joins the first plane
   whose normal agrees with its own within ``max_angle_deg``, whose centroid it lies within ``max_offset`` of
   (along the plane's normal), and whose mean colour it is within ``colour_sigmas`` of the plane's colour spread
   (plus ``colour_slack``); otherwise it starts a plane of its own. Pieces of one plane need not touch: a floor
   seen between the furniture, a wall behind a wardrobe are one plane each. A table top 0.7 m above the floor
   or a cabinet front 0.3 m before the wall is a plane of its own.
   Only horizontal superpoints take part unless ``vertical`` is set (a wall's plane also holds the board that
   hangs flat on it).
3. A plane is part of the room's structure when its superpoints together cover at least ``min_area`` square
   metres (occupied voxels times a voxel face): a floor or a wall, not a shelf or a chair seat.
4. Each structural plane grows from its superpoints' voxels over the voxels that lie on it and touch it
   (:func:`grow_planes`, over :func:`voxel_adjacency`): the floor points that rode in a chair's segment come back.
5. The planes that bound the room, with nothing of the scan beyond them, get their role (:func:`boundary_roles`:
   floor, wall, ceiling).

The group stage gives every point of a structural plane that plane's surface id in place of its PointGS segment,
and each unit its role (:func:`whole_surfaces`); every other point keeps its segment. All lengths are in metres,
colour in CIE Lab.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from pointgs_stages.bounds import bounded, check_bounds
from pointgs_stages.errors import ConfigError
from pointgs_stages.geometry.superpoints import SceneGeometry


#: The 13 offsets that, with their negatives, make a voxel's 26 neighbours: each touching pair is met once.
_HALF_NEIGHBOURHOOD = np.array(
    [(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1) if (dx, dy, dz) > (0, 0, 0)],
    np.int64,
)


#: What a plane that bounds the room is, by its orientation and side (:func:`boundary_roles`); -1: none.
BOUNDARY_ROLES = ("floor", "wall", "ceiling")


@dataclass
class SurfaceParams:
    """Parameters of the whole-surface step (``group.surfaces``).

    Attributes:
        enabled: whether the room's large planes are kept whole before the grouping.
        min_area: least area (square metres) of a structural plane; rooms' walls and floors are several square
            metres, a table top or a shelf one or less.
        max_angle_deg: largest angle between a superpoint's (or a voxel's) normal and a plane's that still puts it
            on the plane.
        max_offset: largest distance (metres) from a plane, along its normal, of a superpoint's centroid or a voxel:
            about a voxel, below the 10-20 cm by which a cabinet front or a table stands off a wall or the floor.
        max_thickness: thickest superpoint (standard deviation along its normal, metres) that counts as flat; a
            scan's noise on a wall is 1-2 cm.
        min_voxels: fewest voxels a superpoint needs for its plane to be trusted.
        colour_sigmas: a superpoint or a voxel joins a plane only while its (mean) colour is within this many of the
            plane's colour standard deviations (Lab distance), so a picture or a board on a wall stays its own.
        colour_slack: Lab units always allowed beyond that (a plane of one even colour has a spread near 0).
        vertical: whether vertical and sloped planes (walls) are kept whole too, not only horizontal ones (floors,
            ceilings, table tops). Off by default: a wall's plane also holds what hangs flat on it, and a board or a
            door of the wall's own colour and texture joins it (docs/RESULTS.md: the shared S3DIS room's board and
            wall become one plane), while a floor's plane holds only floor and rugs.
        boundaries: the roles (of ``pointgs_stages.geometry.surfaces.BOUNDARY_ROLES``) whose structural planes,
            where they bound the room (nothing of the scan beyond them), are named by that role, one class per role
            over the dataset, instead of by the grouping's k-means; empty: none. Walls are left out by default: on
            real scans the vertical planes with nothing behind them are as often doors, windows and curtains as
            walls.
        boundary_margin: how far (metres) beyond a plane a voxel must lie to count as beyond it: above the noise of
            a wall, below the depth of the furniture behind a cabinet front or under a table top.
        boundary_leak: the share of a plane's points that may lie beyond it (a reflection, a doorway, the scan's
            noise) with the plane still bounding the room.
        boundary_cell: grid cell edge (metres) over a plane's own area that decides what lies beyond it: only what
            lies behind the plane itself counts, not behind its infinite extension.
        floor_layer: the floor is one surface by where it lies, whatever its colour or the scan's density: the
            voxels within ``max_offset`` of the largest floor plane's height that no plane took (a second material,
            which the planes' colour test cut off) join it, and where no structural plane bounds the room from below
            (in a sparse scan a 5 cm voxel holds one or two points, and the floor's superpoints are neither flat nor
            horizontal enough) the scan's lowest horizontal layer covering ``min_area`` is the floor.
    """

    enabled: bool = True
    min_area: float = bounded(1.5, exclusive_minimum=0)
    max_angle_deg: float = bounded(10.0, exclusive_minimum=0, exclusive_maximum=90)
    max_offset: float = bounded(0.05, exclusive_minimum=0)
    max_thickness: float = bounded(0.03, exclusive_minimum=0)
    min_voxels: int = bounded(10, minimum=3)
    colour_sigmas: float = bounded(2.0, minimum=0)
    colour_slack: float = bounded(10.0, minimum=0)
    vertical: bool = False
    boundaries: list = field(default_factory=lambda: ["floor", "ceiling"])
    boundary_margin: float = bounded(0.1, exclusive_minimum=0)
    boundary_leak: float = bounded(0.05, minimum=0, exclusive_maximum=1)
    boundary_cell: float = bounded(0.25, exclusive_minimum=0)
    floor_layer: bool = True

    def __post_init__(self) -> None:
        check_bounds(self, "group.surfaces")
        for name in ("enabled", "vertical", "floor_layer"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"config key group.surfaces.{name} must be true or false, got {getattr(self, name)!r}")
        if not isinstance(self.boundaries, list) or any(role not in BOUNDARY_ROLES for role in self.boundaries):
            raise ConfigError(
                f"config key group.surfaces.boundaries must be a list of {list(BOUNDARY_ROLES)}, got {self.boundaries!r}"
            )
        if isinstance(self.min_voxels, bool) or not isinstance(self.min_voxels, int):
            raise ConfigError(f"config key group.surfaces.min_voxels must be an integer, got {self.min_voxels!r}")


@dataclass
class SegmentPlanes:
    """The plane of every segment, from its voxels.

    Attributes:
        centroid: point-weighted mean of the segment's voxel centroids. [S, 3].
        normal: unit normal (the covariance's least eigenvector). [S, 3].
        thickness: standard deviation along the normal (metres; inf for an empty segment). [S].
        voxels: voxels of the segment. [S] int64.
        points: points of the segment. [S].
        lab: point-weighted mean Lab colour. [S, 3].
        lab_var: point-weighted variance of the voxels' Lab colours around that mean (summed over L, a, b). [S].
    """

    centroid: np.ndarray
    normal: np.ndarray
    thickness: np.ndarray
    voxels: np.ndarray
    points: np.ndarray
    lab: np.ndarray
    lab_var: np.ndarray


def segment_planes(
    voxel_xyz: np.ndarray, voxel_points: np.ndarray, voxel_lab: np.ndarray, voxel_segment: np.ndarray, num_segments: int
) -> SegmentPlanes:
    """Weighted PCA plane and colour of every segment's voxels.

    Args:
        voxel_xyz: voxel centroids. [V, 3].
        voxel_points: points per voxel (the weights). [V].
        voxel_lab: mean Lab colour per voxel. [V, 3].
        voxel_segment: segment of each voxel, ``0..num_segments-1``. [V].
        num_segments: S.

    Returns:
        The :class:`SegmentPlanes`.
    """
    weight = np.asarray(voxel_points, np.float64)
    segment = np.asarray(voxel_segment, np.int64)
    points = np.bincount(segment, weights=weight, minlength=num_segments)
    safe = np.maximum(points, 1e-12)

    def weighted_mean(values: np.ndarray) -> np.ndarray:
        return np.column_stack([
            np.bincount(segment, weights=weight * values[:, a], minlength=num_segments) for a in range(values.shape[1])
        ]) / safe[:, None]  # fmt: skip

    xyz = np.asarray(voxel_xyz, np.float64)
    lab = np.asarray(voxel_lab, np.float64)
    centroid, mean_lab = weighted_mean(xyz), weighted_mean(lab)
    centred = xyz - centroid[segment]
    covariance = np.zeros((num_segments, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            covariance[:, a, b] = covariance[:, b, a] = (
                np.bincount(segment, weights=weight * centred[:, a] * centred[:, b], minlength=num_segments) / safe
            )
    eigenvalues, eigenvectors = np.linalg.eigh(covariance)
    thickness = np.sqrt(np.maximum(eigenvalues[:, 0], 0.0))
    voxels = np.bincount(segment, minlength=num_segments)
    thickness[voxels == 0] = np.inf
    lab_var = np.bincount(segment, weights=weight * ((lab - mean_lab[segment]) ** 2).sum(axis=1), minlength=num_segments) / safe
    return SegmentPlanes(centroid=centroid, normal=eigenvectors[:, :, 0], thickness=thickness, voxels=voxels,
                         points=points, lab=mean_lab, lab_var=lab_var)  # fmt: skip


def room_planes(planes: SegmentPlanes, voxel_size: float, params: SurfaceParams, up_axis: int = 2) -> np.ndarray:
    """Greedy grouping of flat segments into the room's structural planes (module docstring, steps 2 and 3).

    A plane keeps the normal and offset of the segment that started it (the largest of its segments), and its colour
    mean and spread are those of its segments so far, pooled under their point counts.

    Args:
        planes: the segments' planes (:func:`segment_planes`).
        voxel_size: voxel edge (metres): a voxel stands for ``voxel_size ** 2`` square metres of surface.
        params: the thresholds.
        up_axis: index of the up coordinate (for ``vertical`` off: only segments whose normal is within
            ``max_angle_deg`` of it take part).

    Returns:
        Structural plane of every segment, ``0..P-1`` numbered by decreasing area, or -1 (not flat, or on a plane
        under ``min_area``). [S] int64.
    """
    num_segments = len(planes.voxels)
    flat = (planes.voxels >= params.min_voxels) & (planes.thickness <= params.max_thickness)
    if not params.vertical:
        flat &= np.abs(planes.normal[:, up_axis]) >= np.cos(np.deg2rad(params.max_angle_deg))
    order = np.flatnonzero(flat)[np.argsort(-planes.voxels[flat], kind="stable")]
    cos_limit = np.cos(np.deg2rad(params.max_angle_deg))
    normals, anchors, voxels, weights, lab_sums, lab_squares = [], [], [], [], [], []
    plane_of = np.full(num_segments, -1, np.int64)
    for s in order:
        normal, centroid = planes.normal[s], planes.centroid[s]
        chosen = -1
        for p in range(len(normals)):
            if abs(float(normals[p] @ normal)) < cos_limit or abs(float(normals[p] @ (centroid - anchors[p]))) > params.max_offset:
                continue
            mean = lab_sums[p] / weights[p]
            spread = np.sqrt(max(lab_squares[p] / weights[p] - float(mean @ mean), 0.0))
            if np.linalg.norm(planes.lab[s] - mean) <= params.colour_sigmas * spread + params.colour_slack:
                chosen = p
                break
        if chosen < 0:
            chosen = len(normals)
            normals.append(normal)
            anchors.append(centroid)
            voxels.append(0)
            weights.append(0.0)
            lab_sums.append(np.zeros(3))
            lab_squares.append(0.0)
        plane_of[s] = chosen
        w = float(planes.points[s])
        voxels[chosen] += int(planes.voxels[s])
        weights[chosen] += w
        lab_sums[chosen] = lab_sums[chosen] + w * planes.lab[s]
        # E[|x|^2] of the plane's voxels: each segment's own variance around its mean plus its mean's square
        lab_squares[chosen] += w * (float(planes.lab_var[s]) + float(planes.lab[s] @ planes.lab[s]))
    area = np.asarray(voxels, np.float64) * voxel_size**2
    structural = np.flatnonzero(area >= params.min_area)
    rank = np.full(len(area) + 1, -1, np.int64)  # the last entry maps -1 to -1
    rank[structural[np.argsort(-area[structural], kind="stable")]] = np.arange(len(structural))
    return rank[plane_of]


def voxel_adjacency(voxel_cells: np.ndarray) -> np.ndarray:
    """Pairs of 26-neighbouring voxels, each pair once.

    Args:
        voxel_cells: integer grid cell of every voxel, all different. [V, 3] int.

    Returns:
        ``(i, j)`` voxel index pairs, ``i != j``. [E, 2] int64.
    """
    cells = np.asarray(voxel_cells, np.int64).reshape(-1, 3)
    if len(cells) < 2:
        return np.zeros((0, 2), np.int64)
    # padded by one so that every neighbour's cell has non-negative coordinates and a key of its own
    cells = cells - cells.min(axis=0) + 1
    dims = cells.max(axis=0) + 2
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    pairs = []
    for offset in _HALF_NEIGHBOURHOOD:
        shifted = cells + offset
        neighbour = (shifted[:, 0] * dims[1] + shifted[:, 1]) * dims[2] + shifted[:, 2]
        position = np.minimum(np.searchsorted(sorted_keys, neighbour), len(keys) - 1)
        found = sorted_keys[position] == neighbour
        pairs.append(np.column_stack([np.flatnonzero(found), order[position[found]]]))
    return np.concatenate(pairs)


def voxel_adjacency_reference(voxel_cells: np.ndarray) -> np.ndarray:
    """Obviously-correct :func:`voxel_adjacency`: every pair of voxels whose cells differ by at most one per axis."""
    cells = np.asarray(voxel_cells, np.int64).reshape(-1, 3)
    pairs = [
        (i, j) for i in range(len(cells)) for j in range(i + 1, len(cells)) if np.abs(cells[i] - cells[j]).max() <= 1
    ]
    return np.array(pairs, np.int64).reshape(-1, 2)


def grow_planes(
    voxel_xyz: np.ndarray,
    voxel_normals: np.ndarray,
    voxel_lab: np.ndarray,
    seed_plane: np.ndarray,
    adjacency: np.ndarray,
    planes: SegmentPlanes,
    params: SurfaceParams,
) -> np.ndarray:
    """Grows every structural plane from its superpoints' voxels over the voxels that lie on it (module step 4).

    A voxel lies on plane ``p`` when its own normal agrees with the plane's within ``max_angle_deg``, it is within
    ``max_offset`` of the plane and its colour within the plane's colour bound; plane ``p`` takes the connected
    components (over ``adjacency``) of such voxels that hold one of its seed voxels. Planes grow in order, the
    largest first, and a voxel already taken stays with the first.

    Args:
        voxel_xyz: voxel centroids. [V, 3].
        voxel_normals: unit voxel normals. [V, 3].
        voxel_lab: Lab colour per voxel. [V, 3].
        seed_plane: structural plane of each voxel's superpoint, or -1. [V] int64.
        adjacency: touching voxel pairs (:func:`voxel_adjacency`). [E, 2].
        planes: the structural planes' own fits (:func:`segment_planes` of their seed voxels). [P].
        params: the thresholds.

    Returns:
        Structural plane of every voxel, or -1. [V] int64.
    """
    out = np.asarray(seed_plane, np.int64).copy()
    num_voxels = len(out)
    cos_limit = np.cos(np.deg2rad(params.max_angle_deg))
    colour_bound = params.colour_sigmas * np.sqrt(planes.lab_var) + params.colour_slack
    for p in range(len(planes.voxels)):
        on = (
            (np.abs(voxel_normals @ planes.normal[p]) >= cos_limit)
            & (np.abs((voxel_xyz - planes.centroid[p]) @ planes.normal[p]) <= params.max_offset)
            & (np.linalg.norm(voxel_lab - planes.lab[p], axis=1) <= colour_bound[p])
            & (out < 0)
        ) | (out == p)  # fmt: skip
        links = adjacency[on[adjacency[:, 0]] & on[adjacency[:, 1]]]
        graph = coo_matrix((np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(num_voxels, num_voxels))
        component = connected_components(graph, directed=False)[1]
        seeded = np.zeros(component.max() + 1, bool)
        seeded[component[out == p]] = True
        out[on & seeded[component]] = p
    return out


def boundary_roles(
    voxel_xyz: np.ndarray, voxel_points: np.ndarray, voxel_plane: np.ndarray, planes: SegmentPlanes, up_axis: int,
    params: SurfaceParams,
) -> np.ndarray:  # fmt: skip
    """Which structural planes bound the room, and as what.

    A plane bounds the room when, over its own area (the cells of a ``boundary_cell`` grid in the plane that hold
    its voxels), at most ``boundary_leak`` of its points' worth of the scan lies more than ``boundary_margin``
    beyond it. Beyond a horizontal plane (normal within ``max_angle_deg`` of up) is below it (then it is a
    ``floor``) or above it (a ``ceiling``; a plane with nothing on either side is a floor when it lies in the lower
    half of the scan's heights). Beyond a vertical plane (normal within ``max_angle_deg`` of horizontal) is the
    side away from most of the scan (a ``wall``). A table top has the floor below it and a cabinet front the wall
    behind it, so neither bounds the room; a room's walls, floor and ceiling do in any indoor scan.

    Args:
        voxel_xyz: voxel centroids. [V, 3].
        voxel_points: points per voxel. [V].
        voxel_plane: structural plane of each voxel, or -1. [V].
        planes: the structural planes' fits. [P].
        up_axis: index of the up coordinate.
        params: the thresholds.

    Returns:
        Role of every plane: an index into :data:`BOUNDARY_ROLES`, or -1. [P] int64.
    """
    xyz = np.asarray(voxel_xyz, np.float64)
    weight = np.asarray(voxel_points, np.float64)
    num_planes = len(planes.voxels)
    roles = np.full(num_planes, -1, np.int64)
    up = np.eye(3)[up_axis]
    sin_limit = np.sin(np.deg2rad(params.max_angle_deg))
    heights = xyz[:, up_axis]
    middle = 0.5 * (heights.min() + heights.max()) if len(heights) else 0.0
    for p in range(num_planes):
        normal = planes.normal[p] / np.linalg.norm(planes.normal[p])
        up_component = abs(float(normal @ up))
        horizontal = up_component >= np.sqrt(1 - sin_limit**2)
        if not horizontal and up_component > sin_limit:
            continue  # sloped: neither a floor nor a wall
        if horizontal:
            normal = normal if normal @ up > 0 else -normal
        distance = (xyz - planes.centroid[p]) @ normal
        if not horizontal and weight @ np.sign(distance) < 0:
            normal, distance = -normal, -distance  # the scan in front: the normal points into the room
        # the plane's own area: grid cells in its (u, v) coordinates that hold its voxels
        u = np.cross(normal, up if not horizontal else np.eye(3)[(up_axis + 1) % 3])
        u /= np.linalg.norm(u)
        v = np.cross(normal, u)
        cell = np.floor(np.column_stack([xyz @ u, xyz @ v]) / params.boundary_cell).astype(np.int64)
        key = cell[:, 0] * 1_000_003 + cell[:, 1]
        over_plane = np.isin(key, np.unique(key[voxel_plane == p]))
        own = float(weight[voxel_plane == p].sum())
        beyond = float(weight[over_plane & (distance < -params.boundary_margin)].sum())
        if not horizontal:
            if beyond <= params.boundary_leak * own:
                roles[p] = BOUNDARY_ROLES.index("wall")
            continue
        above = float(weight[over_plane & (distance > params.boundary_margin)].sum())
        lower, upper = beyond <= params.boundary_leak * own, above <= params.boundary_leak * own
        if lower and upper:
            lower = planes.centroid[p][up_axis] <= middle
            upper = not lower
        if lower:
            roles[p] = BOUNDARY_ROLES.index("floor")
        elif upper:
            roles[p] = BOUNDARY_ROLES.index("ceiling")
    return roles


def floor_layer(
    voxel_xyz: np.ndarray, voxel_points: np.ndarray, voxel_size: float, params: SurfaceParams, up_axis: int = 2,
    search: float = 0.5,
) -> np.ndarray:
    """The voxels of the scan's lowest horizontal layer that covers ``min_area``: the floor, found by where it lies.

    Levels are tried every ``voxel_size`` from a little below the scan's low end (its 1st height percentile, by
    points, less ``2 * max_offset``: a few stray points below the floor, a reflection, do not set it) up to ``search``
    metres above it; a level's layer is every voxel within ``max_offset`` of it, its area the number of distinct
    horizontal cells of ``voxel_size`` those voxels occupy (square metres, at any density: a cell counts once
    however many points it holds). The level whose layer covers the most area is the floor, the lowest on ties;
    none where no layer covers ``min_area``.

    Args:
        voxel_xyz: voxel centroids. [V, 3].
        voxel_points: points per voxel. [V].
        voxel_size: voxel edge (metres), also the horizontal cell's.
        params: ``min_area`` and ``max_offset``.
        up_axis: index of the up coordinate.
        search: height (metres) above the low end within which the floor is sought.

    Returns:
        Whether each voxel is on the floor layer. [V] bool.
    """
    xyz = np.asarray(voxel_xyz, np.float64).reshape(-1, 3)
    on_floor = np.zeros(len(xyz), bool)
    if not len(xyz):
        return on_floor
    heights = xyz[:, up_axis]
    weights = np.asarray(voxel_points, np.float64).reshape(-1)
    order = np.argsort(heights, kind="stable")
    cumulative = np.cumsum(weights[order])
    low = heights[order][np.searchsorted(cumulative, 0.01 * cumulative[-1])] - 2 * params.max_offset
    horizontal = [axis for axis in range(3) if axis != up_axis]
    cells = np.floor(xyz[:, horizontal] / voxel_size).astype(np.int64)
    cell_key = np.unique(cells, axis=0, return_inverse=True)[1].reshape(-1)
    best_area, best = 0.0, None
    for level in low + voxel_size * np.arange(int(np.ceil((search + 2 * params.max_offset) / voxel_size)) + 1):
        layer = np.abs(heights - level) <= params.max_offset
        area = len(np.unique(cell_key[layer])) * voxel_size**2
        if area > best_area:
            best_area, best = area, layer
    if best is not None and best_area >= params.min_area:
        on_floor = best
    return on_floor


def whole_surfaces(
    segments: np.ndarray, num_segments: int, geometry: SceneGeometry, voxel_size: float, params: SurfaceParams,
    up_axis: int = 2,
) -> tuple[np.ndarray, np.ndarray]:
    """The grouping's units of one scene: its structural planes whole, its PointGS segments elsewhere.

    Args:
        segments: compact PointGS segment per point, ``0..num_segments-1``. [N].
        num_segments: S.
        geometry: the scene's superpoints and voxels (:func:`pointgs_stages.geometry.superpoints.scene_superpoints`
            on the ``voxel_size`` grid).
        voxel_size: the grid's voxel edge (metres).
        params: the thresholds.
        up_axis: index of the up coordinate.

    Returns:
        ``(unit per point [N] int64, boundary role per unit [U] int64)``: the units are compact, the segments that
        keep points first (in segment order), then the structural planes (by decreasing area); a unit's role is an
        index into :data:`BOUNDARY_ROLES` for a plane that bounds the room in one of the ``boundaries`` roles, else
        -1.
    """
    segments = np.asarray(segments, np.int64).reshape(-1)
    voxel_points = np.bincount(geometry.voxel_of_point, minlength=len(geometry.voxel_xyz))
    voxel_lab = geometry.voxel_lab
    superpoint_planes = segment_planes(
        geometry.voxel_xyz, voxel_points, voxel_lab, geometry.voxel_superpoint, geometry.num_superpoints
    )
    seed_plane = room_planes(superpoint_planes, voxel_size, params, up_axis)[geometry.voxel_superpoint]
    num_planes = int(seed_plane.max()) + 1 if seed_plane.size else 0
    if num_planes:
        seeds = seed_plane >= 0
        planes = segment_planes(geometry.voxel_xyz[seeds], voxel_points[seeds], voxel_lab[seeds], seed_plane[seeds],
                                num_planes)  # fmt: skip
        adjacency = voxel_adjacency(geometry.voxel_cells)
        voxel_plane = grow_planes(geometry.voxel_xyz, geometry.voxel_normals, voxel_lab, seed_plane, adjacency, planes,
                                  params)  # fmt: skip
        plane_roles = np.full(num_planes, -1, np.int64)
        if params.boundaries:
            plane_roles = boundary_roles(geometry.voxel_xyz, voxel_points, voxel_plane, planes, up_axis, params)
            named = np.isin(plane_roles, [BOUNDARY_ROLES.index(role) for role in params.boundaries])
            plane_roles = np.where(named, plane_roles, -1)
    else:
        voxel_plane = np.full(len(geometry.voxel_xyz), -1, np.int64)
        plane_roles = np.zeros(0, np.int64)
    floor = BOUNDARY_ROLES.index("floor")
    if params.floor_layer and "floor" in params.boundaries:
        # the floor is one surface by where it lies, whatever its colour: the voxels of its layer that no plane took
        # join the largest floor plane (its other material, cut off by the planes' colour test), or, where no flat
        # superpoint found a floor at all, the scan's lowest horizontal layer is the floor, one more plane
        floors = np.flatnonzero(plane_roles == floor)
        if floors.size:
            target = int(floors[0])  # planes are numbered by decreasing area
            heights = geometry.voxel_xyz[:, up_axis]
            layer = np.abs(heights - planes.centroid[target, up_axis]) <= params.max_offset
        else:
            target = num_planes
            layer = floor_layer(geometry.voxel_xyz, voxel_points, voxel_size, params, up_axis)
        layer &= voxel_plane < 0
        if layer.any():
            voxel_plane = np.where(layer, target, voxel_plane)
            if not floors.size:
                plane_roles = np.append(plane_roles, floor)
    plane_of_point = voxel_plane[geometry.voxel_of_point]
    units = np.where(plane_of_point >= 0, num_segments + plane_of_point, segments)
    present, compact = np.unique(units, return_inverse=True)
    roles = np.full(len(present), -1, np.int64)
    is_plane = present >= num_segments
    roles[is_plane] = plane_roles[present[is_plane] - num_segments]
    return compact.reshape(-1).astype(np.int64), roles

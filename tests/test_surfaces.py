"""Whole surfaces (pointgs_stages.geometry.surfaces): the room's large planes found in 3D and kept in one piece."""

import numpy as np
import pytest

from pointgs_stages.errors import ConfigError
from pointgs_stages.geometry import surfaces
from pointgs_stages.geometry.superpoints import SuperpointParams, scene_superpoints
from pointgs_stages.geometry.surfaces import SurfaceParams


def _pairs(pairs: np.ndarray) -> set:
    return {tuple(sorted(p)) for p in pairs.tolist()}


@pytest.mark.parametrize("count", [0, 1, 2, 40, 300])
@pytest.mark.parametrize("extent", [3, 12])
def test_voxel_adjacency_matches_reference(count, extent):
    rng = np.random.default_rng(count + extent)
    cells = np.unique(rng.integers(-extent, extent, size=(count, 3)), axis=0)  # negative cells too
    fast = surfaces.voxel_adjacency(cells)
    assert len(fast) == len(_pairs(fast))  # each pair once
    assert _pairs(fast) == _pairs(surfaces.voxel_adjacency_reference(cells))


def test_voxel_adjacency_links_the_26_neighbours_only():
    cells = np.array([(x, y, z) for x in range(3) for y in range(3) for z in range(3)] + [(6, 0, 0)])
    pairs = _pairs(surfaces.voxel_adjacency(cells))
    centre = 13  # (1, 1, 1)
    assert len({i for i, j in pairs if j == centre} | {j for i, j in pairs if i == centre}) == 26
    assert len(cells) - 1 not in {i for p in pairs for i in p}


def test_segment_planes_fit_a_flat_patch_and_its_colour():
    rng = np.random.default_rng(0)
    flat = np.column_stack([rng.random(200) * 2, rng.random(200) * 2, 0.7 + 0.002 * rng.standard_normal(200)])
    blob = rng.standard_normal((100, 3)) * 0.3
    xyz = np.concatenate([flat, blob])
    points = rng.integers(1, 5, len(xyz))
    lab = rng.random((len(xyz), 3)) * 50
    segment = np.r_[np.zeros(200, np.int64), np.ones(100, np.int64)]
    planes = surfaces.segment_planes(xyz, points, lab, segment, 3)
    assert abs(planes.normal[0, 2]) > 0.999
    assert planes.thickness[0] < 0.005 and planes.thickness[1] > 0.1
    assert np.isinf(planes.thickness[2]) and planes.voxels.tolist() == [200, 100, 0]
    w = points[:200].astype(float)
    mean = (w[:, None] * lab[:200]).sum(0) / w.sum()
    np.testing.assert_allclose(planes.lab[0], mean)
    np.testing.assert_allclose(planes.lab_var[0], (w * ((lab[:200] - mean) ** 2).sum(1)).sum() / w.sum())
    np.testing.assert_allclose(planes.centroid[0], (w[:, None] * flat).sum(0) / w.sum())


def _planes(normals, centroids, voxels, lab, thickness=None):
    count = len(voxels)
    return surfaces.SegmentPlanes(
        centroid=np.asarray(centroids, float), normal=np.asarray(normals, float),
        thickness=np.full(count, 0.01) if thickness is None else np.asarray(thickness, float),
        voxels=np.asarray(voxels), points=np.asarray(voxels, float) * 2, lab=np.asarray(lab, float),
        lab_var=np.full(count, 25.0),
    )  # fmt: skip


def test_room_planes_join_separate_pieces_of_one_plane_and_keep_the_rest_apart():
    up, side = [0, 0, 1], [1, 0, 0]
    planes = _planes(
        normals=[up, up, [0, 0.05, 0.9987], up, side, side, side, up],
        centroids=[[1, 1, 0], [3, 3, 0.01], [2, 0, -0.02], [1, 1, 0.7], [0, 1, 1], [0.02, 3, 1.5], [0.01, 2, 1.2], [2, 2, 0]],
        # floor pieces 400 + 300 + 200 voxels (0.25 m2 each 100), a table top of 0.5 m2, a wall in two pieces and a
        # dark picture on it, a thick blob at floor height
        voxels=[400, 300, 200, 200, 500, 200, 150, 600],
        lab=[[60, 0, 0], [66, 2, 0], [55, 0, 3], [40, 0, 0], [80, 0, 0], [78, 0, 0], [20, 30, 0], [60, 0, 0]],
        thickness=[0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 0.2],
    )  # fmt: skip
    plane = surfaces.room_planes(planes, 0.05, SurfaceParams(min_area=1.0, vertical=True))
    floor, wall = plane[0], plane[4]
    assert floor >= 0 and wall >= 0 and floor != wall
    assert plane[1] == floor and plane[2] == floor  # apart, of another shade, tilted by 3 degrees: one floor
    assert plane[5] == wall
    assert plane[3] == -1  # the table top: its own plane, under min_area
    assert plane[6] == -1  # the picture: on the wall's plane but of another colour
    assert plane[7] == -1  # not flat
    assert floor == 0  # numbered by area: the floor's 900 voxels before the wall's 700


def test_grow_planes_takes_the_connected_voxels_on_the_plane():
    # a strip of voxels along x at z = 0 (the floor), a step up of 10 cm at x >= 1, then a gap and more floor
    x = np.repeat(np.arange(0, 2.0, 0.05) + 0.025, 2)
    y = np.tile([0.025, 0.075], len(x) // 2)
    xyz = np.column_stack([x, y, np.where((x > 1.0) & (x < 1.3), 0.125, 0.025)])
    gap = (x > 1.5) & (x < 1.6)
    xyz, x = xyz[~gap], x[~gap]
    normals = np.tile([0.0, 0.0, 1.0], (len(xyz), 1))
    lab = np.tile([50.0, 0.0, 0.0], (len(xyz), 1))
    lab[x < 0.2] = [95.0, 0.0, 0.0]  # a white patch: off the floor's colour
    seed = np.where((x > 0.4) & (x < 0.6), 0, -1)
    adjacency = surfaces.voxel_adjacency(np.floor(xyz / 0.05).astype(np.int64))
    plane = surfaces.segment_planes(xyz[seed == 0], np.ones(int((seed == 0).sum())), lab[seed == 0], seed[seed == 0], 1)
    grown = surfaces.grow_planes(xyz, normals, lab, seed, adjacency, plane, SurfaceParams())
    on_floor = (x > 0.2) & (x < 1.0)
    assert (grown[on_floor] == 0).all()
    assert (grown[(x > 1.0) & (x < 1.3)] == -1).all()  # 10 cm up: not the floor, and it cuts the path on
    assert (grown[x > 1.3] == -1).all()  # floor again, but not connected to the seed over floor voxels
    assert (grown[x < 0.2] == -1).all()  # the white patch


def _room(seed: int = 0):
    """A 4 x 3 m room: floor (cut into four PointGS segments of different shades), one wall with a dark picture,
    and a box standing on the floor whose segment also took a ring of floor points around its foot."""
    rng = np.random.default_rng(seed)
    floor = np.column_stack([rng.random(16000) * 4, rng.random(16000) * 3, 0.003 * rng.standard_normal(16000)])
    wall = np.column_stack([0.003 * rng.standard_normal(8000), rng.random(8000) * 3, rng.random(8000) * 2.5])
    picture = (wall[:, 1] > 1.0) & (wall[:, 1] < 1.8) & (wall[:, 2] > 1.2) & (wall[:, 2] < 1.8)
    faces = []
    for axis in range(3):
        for side in (0.0, 0.5):
            face = rng.random((600, 3)) * 0.5
            face[:, axis] = side
            faces.append(face)
    box = np.concatenate(faces) + [2.5, 1.2, 0.0]
    box = box[box[:, 2] > 0.02]  # the bottom face stands on the floor
    xyz = np.concatenate([floor, wall, box])
    rgb = np.concatenate([
        np.clip(130 + 10 * (floor[:, :1] // 1) + rng.normal(0, 3, (len(floor), 1)), 0, 255).repeat(3, axis=1),
        np.where(picture[:, None], [[30, 30, 160]], [[200, 200, 190]]) + rng.normal(0, 3, (len(wall), 3)),
        np.tile([[150, 60, 40]], (len(box), 1)) + rng.normal(0, 3, (len(box), 3)),
    ]).clip(0, 255).astype(np.uint8)  # fmt: skip
    truth = np.concatenate([np.zeros(len(floor)), np.where(picture, 2, 1), np.full(len(box), 3)]).astype(np.int64)
    # PointGS-like segments: the floor in four strips, the wall and the picture, the box plus floor around its foot
    foot = (np.abs(floor[:, 0] - 2.75) < 0.45) & (np.abs(floor[:, 1] - 1.45) < 0.45)
    segments = np.concatenate([
        np.where(foot, 6, np.minimum(floor[:, 0] // 1, 3)), np.where(picture, 5, 4), np.full(len(box), 6),
    ]).astype(np.int64)  # fmt: skip
    return xyz, rgb, segments, truth


def test_whole_surfaces_keep_the_floor_whole_and_the_objects_apart():
    xyz, rgb, segments, truth = _room()
    geometry = scene_superpoints(xyz, rgb, SuperpointParams())
    units, roles = surfaces.whole_surfaces(segments, 7, geometry, 0.05, SurfaceParams(vertical=True, boundaries=list(surfaces.BOUNDARY_ROLES)))
    count = len(roles)
    assert units.min() == 0 and units.max() == count - 1 and len(np.unique(units)) == count

    def largest_share(cls):
        return np.bincount(units[truth == cls]).max() / (truth == cls).sum()

    assert largest_share(0) > 0.95  # four strips and the ring around the box: one floor
    floor_unit = np.bincount(units[truth == 0]).argmax()
    # the box stays its own, but for its foot: points in the floor's lowest voxel layer go with the floor
    assert np.mean(units[truth == 3] == floor_unit) < 0.05
    assert np.mean(units[truth == 2] == np.bincount(units[truth == 2]).argmax()) > 0.95
    # the picture stays off the wall, but for voxels on its edge, whose colour is half the wall's
    assert np.mean(units[truth == 2] == np.bincount(units[truth == 1]).argmax()) < 0.1
    # every unit is pure
    for unit in range(count):
        assert np.bincount(truth[units == unit]).max() / (units == unit).sum() > 0.97
    # the floor and the wall bound the room (nothing of the scan below or behind them); the picture and the box not
    assert roles[floor_unit] == surfaces.BOUNDARY_ROLES.index("floor")
    assert roles[np.bincount(units[truth == 1]).argmax()] == surfaces.BOUNDARY_ROLES.index("wall")
    assert roles[np.bincount(units[truth == 3]).argmax()] == -1
    assert roles[np.bincount(units[truth == 2]).argmax()] == -1
    # the default keeps horizontal planes only, and names floors and ceilings only: the wall keeps its segment
    units, roles = surfaces.whole_surfaces(segments, 7, geometry, 0.05, SurfaceParams())
    assert sorted(set(roles.tolist())) == [-1, surfaces.BOUNDARY_ROLES.index("floor")]
    assert np.bincount(units[truth == 0]).max() / (truth == 0).sum() > 0.95
    wall_unit, picture_unit = (np.bincount(units[truth == c]).argmax() for c in (1, 2))
    assert wall_unit != picture_unit and wall_unit != np.bincount(units[truth == 0]).argmax()
    assert np.mean(units[truth == 1] == wall_unit) > 0.97  # but for its foot, in the floor's voxel layer
    assert np.all(units[truth == 2] == picture_unit)


def test_whole_surfaces_without_structural_planes_keep_the_segments():
    rng = np.random.default_rng(1)
    xyz = rng.random((3000, 3)) * 0.8  # a cloud with no plane of 1.5 m2
    rgb = rng.integers(0, 255, (3000, 3)).astype(np.uint8)
    segments = rng.integers(0, 5, 3000)
    geometry = scene_superpoints(xyz, rgb, SuperpointParams())
    units, roles = surfaces.whole_surfaces(segments, 5, geometry, 0.05, SurfaceParams(enabled=True))
    np.testing.assert_array_equal(units, segments)
    assert roles.tolist() == [-1] * 5


@pytest.mark.parametrize(
    "key, value",
    [("enabled", 1), ("vertical", "no"), ("boundaries", ["floor", "roof"]), ("boundaries", "floor"), ("boundary_leak", 1.0),
     ("boundary_margin", 0), ("boundary_cell", -1), ("min_area", 0), ("max_angle_deg", 90), ("max_offset", -1), ("max_thickness", 0),
     ("colour_sigmas", -0.1), ("colour_slack", -1), ("min_voxels", 2), ("min_voxels", 3.5), ("floor_layer", 1)],
)  # fmt: skip
def test_bad_surface_parameters_name_their_key(key, value):
    with pytest.raises(ConfigError, match=f"group.surfaces.{key}"):
        SurfaceParams(**{key: value})


def _box_room(with_table: bool):
    """Voxels of a 4 x 3 x 2.5 m box room (floor, ceiling, four walls) and optionally a table top 0.7 m up."""
    step = 0.05
    a, b = np.meshgrid(np.arange(0, 4, step), np.arange(0, 3, step), indexing="ij")
    floor = np.column_stack([a.ravel(), b.ravel(), np.zeros(a.size)])
    ceiling = floor + [0, 0, 2.5]
    x, z = np.meshgrid(np.arange(0, 4, step), np.arange(0, 2.5, step), indexing="ij")
    y, z2 = np.meshgrid(np.arange(0, 3, step), np.arange(0, 2.5, step), indexing="ij")
    walls = [np.column_stack([x.ravel(), np.full(x.size, side), z.ravel()]) for side in (0.0, 3.0)]
    walls += [np.column_stack([np.full(y.size, side), y.ravel(), z2.ravel()]) for side in (0.0, 4.0)]
    parts = [floor, ceiling, *walls]
    if with_table:
        t, u = np.meshgrid(np.arange(1.5, 2.5, step), np.arange(1.0, 2.0, step), indexing="ij")
        parts.append(np.column_stack([t.ravel(), u.ravel(), np.full(t.size, 0.7)]))
    xyz = np.concatenate(parts) + step / 2
    plane = np.concatenate([np.full(len(p), i) for i, p in enumerate(parts)])
    normals = [(0, 0, 1), (0, 0, 1), (0, 1, 0), (0, 1, 0), (1, 0, 0), (1, 0, 0)] + ([(0, 0, 1)] if with_table else [])
    centroids = np.array([xyz[plane == i].mean(axis=0) for i in range(len(parts))])
    planes = _planes(normals, centroids, np.bincount(plane), np.zeros((len(parts), 3)))
    return xyz, plane, planes


def test_boundary_roles_name_the_room_and_not_what_stands_in_it():
    xyz, plane, planes = _box_room(with_table=True)
    roles = surfaces.boundary_roles(xyz, np.ones(len(xyz)), plane, planes, 2, SurfaceParams())
    floor, wall, ceiling = (surfaces.BOUNDARY_ROLES.index(r) for r in ("floor", "wall", "ceiling"))
    assert roles.tolist() == [floor, ceiling, wall, wall, wall, wall, -1]  # the table top has the floor below it


def test_boundary_roles_tolerate_a_leak_up_to_boundary_leak():
    xyz, plane, planes = _box_room(with_table=False)
    # a few points seen through the floor (1 % of its voxels) do not stop it bounding the room; 10 % do
    floor_voxels = int((plane == 0).sum())
    for share, bounds in ((0.01, True), (0.10, False)):
        leak = xyz[plane == 0][: int(share * floor_voxels)] - [0, 0, 0.5]
        roles = surfaces.boundary_roles(np.concatenate([xyz, leak]), np.ones(len(xyz) + len(leak)),
                                        np.r_[plane, np.full(len(leak), -1)], planes, 2, SurfaceParams())  # fmt: skip
        assert (roles[0] == surfaces.BOUNDARY_ROLES.index("floor")) == bounds


def test_room_planes_without_vertical_keep_only_horizontal_planes():
    up, side = [0, 0, 1], [1, 0, 0]
    planes = _planes(normals=[up, side], centroids=[[1, 1, 0], [0, 1, 1]], voxels=[800, 800], lab=[[60, 0, 0]] * 2)
    assert surfaces.room_planes(planes, 0.05, SurfaceParams()).tolist() == [0, -1]
    assert surfaces.room_planes(planes, 0.05, SurfaceParams(vertical=True)).tolist() == [0, 1]


def _sparse_floor_room(seed: int = 0):
    """A sparse scan: a 4 x 3 m floor at z = 0 with one point per 5 cm cell or fewer, a 1 x 1 m table top at 0.7 m,
    a wall up to 2.5 m and a few stray points 0.3 m below the floor (a reflection). Returns (xyz, truth) with truth
    0 floor, 1 table, 2 wall, 3 stray."""
    rng = np.random.default_rng(seed)
    floor = np.column_stack([rng.uniform(0, 4, 3000), rng.uniform(0, 3, 3000), rng.normal(0, 0.01, 3000)])
    table = np.column_stack([rng.uniform(1, 2, 400), rng.uniform(1, 2, 400), 0.7 + rng.normal(0, 0.005, 400)])
    wall = np.column_stack([rng.uniform(0, 4, 2000), np.full(2000, 3.0), rng.uniform(0, 2.5, 2000)])
    stray = np.column_stack([rng.uniform(0, 1, 30), rng.uniform(0, 1, 30), np.full(30, -0.3)])
    xyz = np.concatenate([floor, table, wall, stray])
    truth = np.repeat([0, 1, 2, 3], [len(floor), len(table), len(wall), len(stray)])
    return xyz, truth


def test_floor_layer_is_the_lowest_large_horizontal_layer_at_any_density():
    for keep in (1.0, 0.3):  # the same room at a third of the density
        xyz, truth = _sparse_floor_room()
        rows = np.random.default_rng(1).random(len(xyz)) < keep
        xyz, truth = xyz[rows], truth[rows]
        # one voxel per point: a sparse scan's voxels hold one or two points
        on_floor = surfaces.floor_layer(xyz, np.ones(len(xyz)), 0.05, SurfaceParams())
        assert on_floor[truth == 0].mean() > 0.99
        assert not on_floor[truth == 1].any() and not on_floor[truth == 3].any()
        assert on_floor[truth == 2].mean() < 0.05  # the wall's foot only
    # no layer covers min_area: no floor
    assert not surfaces.floor_layer(xyz[truth == 1], np.ones(int((truth == 1).sum())), 0.05, SurfaceParams()).any()
    assert surfaces.floor_layer(np.zeros((0, 3)), np.zeros(0), 0.05, SurfaceParams()).shape == (0,)


def test_the_floor_is_one_unit_whatever_its_colour():
    """A 4 x 3 m floor, brown with a 1 x 1 m white end: the white end is too small for a plane of its own and too
    far in colour to join the brown one; floor_layer makes it floor."""
    step = 0.025
    a, b = np.meshgrid(np.arange(0, 4, step), np.arange(0, 3, step), indexing="ij")
    xyz = np.column_stack([a.ravel(), b.ravel(), np.zeros(a.size)])
    white = (xyz[:, 0] > 3) & (xyz[:, 1] > 2)
    rgb = np.where(white[:, None], [235, 240, 238], [166, 108, 57]).astype(np.uint8)
    segments = white.astype(np.int64)
    geometry = scene_superpoints(xyz, rgb, SuperpointParams())
    floor = surfaces.BOUNDARY_ROLES.index("floor")
    for layer, white_is_floor in ((False, False), (True, True)):
        units, roles = surfaces.whole_surfaces(segments, 2, geometry, 0.05, SurfaceParams(floor_layer=layer))
        floor_units = np.flatnonzero(roles == floor)
        assert len(floor_units) == 1
        assert np.isin(units[~white], floor_units).mean() > 0.99
        assert (np.isin(units[white], floor_units).mean() > 0.95) == white_is_floor

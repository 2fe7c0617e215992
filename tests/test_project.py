"""Project stage: z-buffer visibility, kernel vs reference, culling, coverage, views.h5 contents, CLI, bad input."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from pointgs_stages import partition, project
from pointgs_stages.geometry.cameras import intrinsics, look_at, surround_trajectory
from pointgs_stages.io import read_h5, write_h5
from pointgs_stages.project import ProjectConfig

SHARED = Path(__file__).resolve().parents[2] / "shared"
S3DIS_ROOM = SHARED / "data" / "s3dis_sample" / "Area_5" / "conferenceRoom_1" / "Annotations"


@pytest.fixture
def shared_room():
    if not S3DIS_ROOM.is_dir():
        pytest.skip("the shared S3DIS room is absent")
    table = np.concatenate([np.loadtxt(p) for p in sorted(S3DIS_ROOM.glob("*.txt"))])
    return table[:, :3].astype(np.float32), table[:, 3:].astype(np.uint8)


def grid(x_range, y_range, z, step):
    xs, ys = np.meshgrid(np.arange(*x_range, step), np.arange(*y_range, step), indexing="ij")
    return np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], axis=1)


def wall_box_probe():
    """A dense wall at z = 3 hiding a box at z = 5..6, and one probe point in front of the wall."""
    wall = grid((-2.8, 2.8), (-1.9, 1.9), 3.0, 0.02)
    box = np.concatenate([grid((-0.3, 0.3), (-0.3, 0.3), z, 0.02) for z in (5.0, 5.5, 6.0)])
    probe = np.array([[0.4, -0.2, 2.0]])
    xyz = np.concatenate([wall, box, probe])
    labels = np.concatenate([np.zeros(len(wall)), np.ones(len(box)), [2]]).astype(int)
    return xyz, labels


def identity_camera():
    # at the origin looking along +z with image down = +y: the world frame is the camera frame
    return look_at(np.zeros(3), np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0]))


def test_occluded_points_never_visible_and_probe_at_predicted_pixel():
    xyz, labels = wall_box_probe()
    pose = identity_camera()
    np.testing.assert_allclose(pose, np.eye(4), atol=1e-12)
    config = ProjectConfig(width=96, height=64, fov_deg=60.0)
    K = intrinsics(96, 64, 60.0)
    rgb = np.zeros((len(xyz), 3), np.uint8)
    rgb[labels == 2] = (255, 0, 0)
    views = project.render_views(xyz, rgb, K, pose[None], config)
    index = views.index[0]
    visible = np.unique(index[index >= 0])
    assert not np.isin(visible, np.nonzero(labels == 1)[0]).any()  # the box is behind the wall
    assert (index >= 0).all()  # the wall fills the frame without holes
    u = K[0, 0] * 0.4 / 2.0 + K[0, 2]
    v = K[1, 1] * -0.2 / 2.0 + K[1, 2]
    probe = len(xyz) - 1
    row, col = int(np.floor(v)), int(np.floor(u))
    assert index[row, col] == probe
    assert views.depth[0, row, col] == pytest.approx(2.0)
    assert tuple(views.rgb[0, row, col]) == (255, 0, 0)
    assert views.depth[0, index == np.nonzero(labels == 0)[0][0]].tolist() in ([], [3.0])
    # the wall's depth is its z everywhere it is visible
    wall_pixels = np.isin(index, np.nonzero(labels == 0)[0])
    np.testing.assert_allclose(views.depth[0][wall_pixels], 3.0, rtol=1e-6)
    # without the wall the box shows
    keep = labels != 0
    views = project.render_views(xyz[keep], rgb[keep], K, pose[None], config)
    assert np.isin(np.nonzero(labels[keep] == 1)[0], views.index).any()


@pytest.mark.parametrize("cull", [False, True])
def test_kernel_matches_reference(cull):
    rng = np.random.default_rng(1)
    xyz = rng.uniform(-1.0, 1.0, (2500, 3))
    xyz[:5] = [[0, 0, 2.9], [0.01, 0, 2.9], [0, 0, 3.5], [5, 5, 5], [0, 0, -3]]  # ties, near, outside, behind
    radius = rng.uniform(0.0, 0.08, len(xyz))
    normals = rng.normal(size=xyz.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    _, poses, _, _ = surround_trajectory(np.zeros(3), 3.0, 6, 10.0, 7.0, 55.0)
    K = intrinsics(40, 30, 70.0)
    args = (xyz, poses, K, radius, 40, 30, 4.5, 0.05, normals if cull else None)
    depth, index = project.render_depth_index(*args)
    depth_ref, index_ref = project.render_depth_index_reference(*args)
    np.testing.assert_array_equal(index, index_ref)
    np.testing.assert_array_equal(depth, depth_ref)
    assert 0.2 < (index >= 0).mean() < 1.0


def test_equal_depths_go_to_the_smaller_index():
    xyz = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 2.0], [0.0, 0.0, 2.0]])
    for function in (project.render_depth_index, project.render_depth_index_reference):
        _, index = function(xyz, identity_camera()[None], intrinsics(8, 8, 60.0), np.zeros(3), 8, 8, 3.0, 0.05)
        assert set(np.unique(index)) == {-1, 0}


def test_backface_culling_opens_the_near_wall():
    # two walls of a room, interior between them; camera outside behind the near wall
    near_wall = grid((-1.5, 1.5), (-1.5, 1.5), 3.0, 0.02)
    far_wall = grid((-3.0, 3.0), (-3.0, 3.0), 6.0, 0.04)
    xyz = np.concatenate([near_wall, far_wall])
    rgb = np.zeros((len(xyz), 3), np.uint8)
    pose = identity_camera()[None]
    K = intrinsics(32, 32, 40.0)
    interior = np.array([0.0, 0.0, 4.5])
    far = np.arange(len(near_wall), len(xyz))
    shown = project.render_views(xyz, rgb, K, pose, ProjectConfig(width=32, height=32), interior)
    assert not np.isin(shown.index, far).any()
    culled = project.render_views(xyz, rgb, K, pose, ProjectConfig(width=32, height=32, backface_cull=True), interior)
    assert np.isin(culled.index[culled.index >= 0], far).all() and (culled.index >= 0).any()


def test_normals_are_oriented_towards_the_interior():
    plane = grid((-1.0, 1.0), (-1.0, 1.0), 0.0, 0.05)
    _, normals = project.neighbour_geometry(plane, 4, 8, np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(normals, np.tile([0, 0, 1.0], (len(plane), 1)), atol=1e-5)
    _, normals = project.neighbour_geometry(plane, 4, 8, np.array([0.0, 0.0, -1.0]))
    assert (normals[:, 2] < -0.999).all()


def test_views_per_point_matches_index_maps():
    rng = np.random.default_rng(2)
    xyz = rng.uniform(0, 1, (3000, 3)) * [3, 2, 1]
    rgb = rng.integers(0, 255, (3000, 3), dtype=np.uint8)
    config = ProjectConfig(num_views=10, width=48, height=48, views_per_chunk=3)
    K, poses, _ = project.make_trajectory(xyz, config, 0.0, 45.0)
    views = project.render_views(xyz, rgb, K, poses, config)
    expected = np.zeros(len(xyz), int)
    for image in views.index:
        expected[np.unique(image[image >= 0])] += 1
    np.testing.assert_array_equal(views.views_per_point, expected)
    assert project.coverage(views.views_per_point, 3) == pytest.approx(np.mean(expected >= 3))
    foreground = views.index >= 0
    np.testing.assert_array_equal(views.rgb[foreground], rgb[views.index[foreground]])
    assert (views.depth[foreground] > 0).all() and (views.depth[~foreground] == 0).all()


def box_room(size=(5.0, 4.0, 3.0), count=20000, seed=0):
    rng = np.random.default_rng(seed)
    size = np.asarray(size)
    faces = [(axis, side, np.prod(np.delete(size, axis))) for axis in range(3) for side in (0.0, size[axis])]
    areas = np.array([f[2] for f in faces])
    which = rng.choice(len(faces), size=count, p=areas / areas.sum())
    xyz = rng.uniform(0, 1, (count, 3)) * size
    for number, (axis, side, _) in enumerate(faces):
        xyz[which == number, axis] = side
    table = (np.abs(xyz[:, 2] - 0.0) < 1e-9) & (np.linalg.norm(xyz[:, :2] - size[:2] / 2, axis=1) < 0.8)
    xyz[table, 2] = 0.75  # a round table top in the middle of the room
    rgb = (xyz / size * 255).astype(np.uint8)
    return xyz.astype(np.float32), rgb


def write_scene(folder, xyz, rgb):
    points = folder / "points.h5"
    write_h5(points, "ingest", {"xyz": xyz, "rgb": rgb}, attrs={"dataset": "test", "scene": "room"})
    parts = folder / "parts.h5"
    assert partition.main(["--points", str(points), "--parts", str(parts)]) == 0
    return points, parts


def project_cli(points, parts, part, folder, config='{"num_views": 12, "width": 48, "height": 40}'):
    views, sheet = folder / part / "views.h5", folder / part / "views.png"
    status = project.main(["--points", str(points), "--parts", str(parts), "--part", part, "--views", str(views),
                           "--contact-sheet", str(sheet), "--config", config])  # fmt: skip
    return status, views, sheet


def test_cli_end_to_end(tmp_path):
    xyz, rgb = box_room()
    points, parts = write_scene(tmp_path, xyz, rgb)
    part_of_point = read_h5(parts, "partition")[0]["part_of_point"]
    status, views, sheet = project_cli(points, parts, "p1", tmp_path)
    assert status == 0
    data, attrs = read_h5(views, "project")
    assert data["K"].shape == (3, 3) and data["K"].dtype == np.float32
    assert data["world_to_camera"].shape == (12, 4, 4) and data["world_to_camera"].dtype == np.float32
    assert data["rgb"].shape == (12, 40, 48, 3) and data["rgb"].dtype == np.uint8
    assert data["depth"].shape == (12, 40, 48) and data["depth"].dtype == np.float32
    assert data["index"].shape == (12, 40, 48) and data["index"].dtype == np.int32
    np.testing.assert_array_equal(data["point_index"], np.nonzero(part_of_point == 1)[0])
    index = data["index"]
    foreground = index >= 0
    assert np.isin(index[foreground], data["point_index"]).all()  # indices into the scene's points.h5
    np.testing.assert_array_equal(data["rgb"][foreground], rgb[index[foreground]])
    assert (data["depth"][foreground] > 0).all() and (data["depth"][~foreground] == 0).all()
    assert (attrs["width"], attrs["height"], attrs["part"]) == (48, 40, "p1")
    trajectory = attrs["trajectory"]
    assert trajectory["kind"] == "surround" and trajectory["role"] == "upper"
    assert trajectory["elevation_range_deg"] == [pytest.approx(-5.5), 0.0]  # 12 views of -0.5 deg from 0
    assert 0.0 < attrs["coverage"] <= 1.0
    assert attrs["coverage"] == pytest.approx(np.mean(data["views_per_point"] >= 3))
    # the depth of every foreground pixel is the camera z of its point
    K, poses = data["K"].astype(float), data["world_to_camera"].astype(float)
    view = 5
    rows, cols = np.nonzero(foreground[view])
    camera = xyz[index[view, rows, cols]] @ poses[view, :3, :3].T + poses[view, :3, 3]
    np.testing.assert_allclose(data["depth"][view, rows, cols], camera[:, 2], rtol=1e-5)
    image = cv2.imread(str(sheet))
    assert image is not None and image.shape[2] == 3 and image.max() > 0


@pytest.mark.parametrize(
    "config, key",
    [
        ('{"num_views": 0}', "project.num_views"),
        ('{"width": 0}', "project.width"),
        ('{"height": -5}', "project.height"),
        ('{"fov_deg": 0}', "project.fov_deg"),
        ('{"trajectory": "random"}', "project.trajectory"),
        ('{"splat_knn": "8"}', "project.splat_knn"),
    ],
)
def test_cli_bad_config(tmp_path, capsys, config, key):
    xyz, rgb = box_room(count=500)
    points, parts = write_scene(tmp_path, xyz, rgb)
    status, views, sheet = project_cli(points, parts, "p0", tmp_path, config)
    assert status == 2
    assert key in capsys.readouterr().err
    assert not views.exists() and not sheet.exists()


def test_cli_bad_input(tmp_path, capsys):
    xyz, rgb = box_room(count=500)
    points, parts = write_scene(tmp_path, xyz, rgb)
    status, views, sheet = project_cli(points, parts, "p9", tmp_path)
    assert status == 2 and "no part 'p9'" in capsys.readouterr().err and not views.exists()
    # NaN coordinates in points.h5
    xyz_nan = xyz.copy()
    xyz_nan[11] = np.nan
    nan_points = tmp_path / "nan.h5"
    write_h5(nan_points, "ingest", {"xyz": xyz_nan, "rgb": rgb})
    status, views, sheet = project_cli(nan_points, parts, "p0", tmp_path)
    err = capsys.readouterr().err
    assert status == 2 and "NaN" in err and str(nan_points) in err and not views.exists() and not sheet.exists()
    # an empty cloud
    empty = tmp_path / "empty.h5"
    write_h5(empty, "ingest", {"xyz": np.zeros((0, 3), np.float32), "rgb": np.zeros((0, 3), np.uint8)})
    status, views, _ = project_cli(empty, parts, "p0", tmp_path)
    err = capsys.readouterr().err
    assert status == 2 and "empty" in err and str(empty) in err and not views.exists()
    # parts.h5 of another scene
    other = tmp_path / "other.h5"
    write_h5(other, "ingest", {"xyz": xyz[:100], "rgb": rgb[:100]})
    status, views, _ = project_cli(other, parts, "p0", tmp_path)
    assert status == 2 and "another scene" in capsys.readouterr().err and not views.exists()
    assert not list(tmp_path.rglob("*.tmp"))


@pytest.mark.slow
def test_tiled_trajectory_end_to_end(tmp_path):
    xyz, rgb = box_room(count=5000)
    points, parts = write_scene(tmp_path, xyz, rgb)
    status, views, _ = project_cli(points, parts, "p0", tmp_path, '{"trajectory": "tiled", "num_views": 9, '
                                   '"width": 32, "height": 32}')  # fmt: skip
    assert status == 0
    data, attrs = read_h5(views, "project", ["world_to_camera", "index"])
    assert attrs["trajectory"]["kind"] == "tiled" and attrs["trajectory"]["look_down"]
    assert (data["index"] >= 0).mean() > 0.3


@pytest.mark.slow
@pytest.mark.shared
def test_shared_s3dis_room_coverage(shared_room):
    """The default config sees >= 90 % of the real room's points in >= 3 views (union over the parts)."""
    xyz, rgb = shared_room
    part_of_point, parts = partition.partition_points(xyz, partition.PartitionConfig())
    assert [p["role"] for p in parts] == ["lower", "upper"]  # 4.0 x 6.3 x 2.5 m: halves only
    config = ProjectConfig()
    covered = np.zeros(len(xyz), bool)
    for number, description in enumerate(parts):
        point_index = np.nonzero(part_of_point == number)[0]
        part_xyz = xyz[point_index].astype(np.float64)
        K, poses, _ = project.trajectory_for_part(part_xyz, config, description)
        views = project.render_views(part_xyz, rgb[point_index], K, poses, config,
                                     np.asarray(description["interior_point"]), threads=2)  # fmt: skip
        covered[point_index[views.views_per_point >= 3]] = True
    assert covered.mean() >= 0.90

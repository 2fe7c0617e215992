"""Cameras: look-at matrices, intrinsics, the surround and tiled trajectories, and make_trajectory's framing."""

import math

import numpy as np
import pytest

from pointgs_stages.geometry import cameras
from pointgs_stages.errors import ConfigError, InputError
from pointgs_stages.geometry.project_config import ProjectConfig


def _project(world_to_camera, K, point):
    camera = world_to_camera[:3, :3] @ point + world_to_camera[:3, 3]
    return K[0, 0] * camera[0] / camera[2] + K[0, 2], K[1, 1] * camera[1] / camera[2] + K[1, 2], camera[2]


def test_look_at_axes_follow_opencv_convention():
    pose = cameras.look_at(np.array([0.0, -5.0, 0.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    rotation = pose[:3, :3]
    np.testing.assert_allclose(rotation[0], [1, 0, 0], atol=1e-12)  # right = world +x
    np.testing.assert_allclose(rotation[1], [0, 0, -1], atol=1e-12)  # image down = world -z
    np.testing.assert_allclose(rotation[2], [0, 1, 0], atol=1e-12)  # forward towards the target
    np.testing.assert_allclose(pose[:3, :3] @ np.zeros(3) + pose[:3, 3], [0, 0, 5], atol=1e-12)
    np.testing.assert_allclose(cameras.camera_centers(pose), [0, -5, 0], atol=1e-12)
    # a point above the target appears above the image centre (smaller v)
    K = cameras.intrinsics(64, 64, 60)
    _, v_above, _ = _project(pose, K, np.array([0.0, 0.0, 1.0]))
    assert v_above < K[1, 2]


@pytest.mark.parametrize("eye", [[0.0, 0.0, 5.0], [0.0, 0.0, -3.0]])
def test_look_at_up_parallel_to_view_is_well_defined(eye):
    pose = cameras.look_at(np.array(eye), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    rotation = pose[:3, :3]
    assert np.isfinite(pose).all()
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(rotation[2], -np.array(eye) / np.linalg.norm(eye), atol=1e-12)


def test_look_at_rejects_eye_on_target():
    with pytest.raises(InputError, match="view direction"):
        cameras.look_at(np.ones(3), np.ones(3))


def test_intrinsics():
    K = cameras.intrinsics(256, 128, 60.0)
    assert K[0, 0] == K[1, 1] == pytest.approx(64.0 / math.tan(math.radians(30.0)))
    assert (K[0, 2], K[1, 2]) == (128.0, 64.0)
    for width, height in [(0, 10), (10, -1)]:
        with pytest.raises(ConfigError, match="width/height"):
            cameras.intrinsics(width, height, 60.0)
    with pytest.raises(ConfigError, match="fov_deg"):
        cameras.intrinsics(10, 10, 180.0)


def test_surround_angles_and_directions_match_the_formulas():
    center, radius = np.array([1.0, 2.0, 0.5]), 4.0
    eyes, poses, elevations, azimuths = cameras.surround_trajectory(center, radius, 20, 10.0, 0.5, 7.5)
    np.testing.assert_allclose(elevations, 10.0 + 0.5 * np.arange(20))
    np.testing.assert_allclose(azimuths, 7.5 * np.arange(20))
    el, az = np.radians(elevations), np.radians(azimuths)
    expected = center + radius * np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    np.testing.assert_allclose(eyes, expected, atol=1e-12)
    np.testing.assert_allclose(cameras.camera_centers(poses), eyes, atol=1e-9)
    forward = poses[:, 2, :3]
    np.testing.assert_allclose(forward, (center - eyes) / radius, atol=1e-12)
    # the orbit centre projects to the principal point of every view
    K = cameras.intrinsics(32, 32, 60)
    for pose in poses:
        u, v, z = _project(pose, K, center)
        assert (u, v, z) == (pytest.approx(16.0), pytest.approx(16.0), pytest.approx(radius))
    # the image's up is the world's up side: camera y of +z points is smaller than that of the centre
    assert (poses[:, 1, :3] @ np.array([0.0, 0.0, 1.0]) < 0).all()


def test_surround_elevation_ping_pongs_inside_the_range():
    _, _, elevations, _ = cameras.surround_trajectory(np.zeros(3), 1.0, 150, 0.0, 0.5, 7.5, elevation_end_deg=-45.0)
    expected = []
    value, step = 0.0, -0.5
    for _ in range(150):  # the reflection written as the obvious loop
        expected.append(value)
        if not -45.0 <= value + step <= 0.0:
            step = -step
        value += step
    np.testing.assert_allclose(elevations, expected, atol=1e-9)
    assert elevations.min() == pytest.approx(-45.0) and elevations.max() == 0.0
    assert elevations[90] == pytest.approx(-45.0) and elevations[149] == pytest.approx(-15.5)


def test_surround_other_up_axis():
    eyes, poses, _, _ = cameras.surround_trajectory(np.zeros(3), 2.0, 8, 30.0, 0.0, 45.0, up=np.array([1.0, 0, 0]))
    np.testing.assert_allclose(eyes[:, 0], 2.0 * math.sin(math.radians(30.0)))


def test_surround_bad_input():
    with pytest.raises(ConfigError, match="num_views"):
        cameras.surround_trajectory(np.zeros(3), 1.0, 0, 0.0, 0.5, 7.5)
    with pytest.raises(ConfigError, match="elevation"):
        cameras.surround_trajectory(np.zeros(3), 1.0, 200, 0.0, 0.5, 7.5)  # reaches 99.5 deg


def _room(size=(5.0, 4.0, 3.0), count=4000, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, 1, (count, 3)) * np.array(size)


@pytest.mark.parametrize("elevation", [(0.0, 45.0), (0.0, -45.0), (20.0, None)])
def test_make_trajectory_frames_the_part(elevation):
    xyz = _room()
    config = ProjectConfig(num_views=40, width=96, height=64)
    K, poses, info = cameras.make_trajectory(xyz, config, *elevation)
    assert K.shape == (3, 3) and poses.shape == (40, 4, 4)
    low, high = np.array(info["bounds_min"]), np.array(info["bounds_max"])
    corners = np.array(np.meshgrid(*zip(low, high), indexing="ij")).reshape(3, -1).T

    def worst(poses_):
        camera = np.einsum("vij,cj->vci", poses_[:, :3, :3], corners) + poses_[:, None, :3, 3]
        u = np.abs(K[0, 0] * camera[..., 0] / camera[..., 2]) / K[0, 2]
        v = np.abs(K[1, 1] * camera[..., 1] / camera[..., 2]) / K[1, 2]
        return max(u.max(), v.max())

    # every corner inside the fill frame, and a slightly closer orbit would leave it
    assert worst(poses) <= config.fill_fraction + 1e-6
    closer = cameras.surround_trajectory(
        np.array(info["center"]), info["radius"] * 0.98, 40, info["elevation_start_deg"], 0.5, 7.5,
        info["elevation_end_deg"], np.array(info["up"]),
    )[1]  # fmt: skip
    assert worst(closer) > config.fill_fraction
    assert info["up"] == [0.0, 0.0, 1.0]  # auto: the shortest extent


def test_tiled_trajectory_grid_looks_down_and_up():
    low, high = np.zeros(3), np.array([6.0, 3.0, 1.5])
    eyes, poses, info = cameras.tiled_trajectory(low, high, 18, 60.0, tilt_deg=0.0)
    assert len(eyes) == 18 and info["rows"] * info["cols"] >= 18
    assert (eyes[:, 2] > high[2]).all()
    np.testing.assert_allclose(poses[:, 2, :3], np.tile([0, 0, -1.0], (18, 1)), atol=1e-12)
    assert (eyes[:, 0] > 0).all() and (eyes[:, 0] < 6).all() and (eyes[:, 1] > 0).all() and (eyes[:, 1] < 3).all()
    eyes_up, poses_up, _ = cameras.tiled_trajectory(low, high, 5, 60.0, look_down=False, tilt_deg=20.0)
    assert (eyes_up[:, 2] < 0).all() and (poses_up[:, 2, 2] > 0).all()
    # tilted border cameras look outwards
    assert poses_up[np.argmin(eyes_up[:, 0]), 2, 0] < 0 < poses_up[np.argmax(eyes_up[:, 0]), 2, 0]


def test_make_trajectory_tiled():
    config = ProjectConfig(trajectory="tiled", num_views=12, width=32, height=32)
    _, poses, info = cameras.make_trajectory(_room(), config, 0.0, -45.0)
    assert poses.shape == (12, 4, 4) and info["kind"] == "tiled" and not info["look_down"]


def test_make_trajectory_bad_input():
    config = ProjectConfig(num_views=4, width=16, height=16)
    with pytest.raises(InputError, match="empty"):
        cameras.make_trajectory(np.zeros((0, 3)), config)
    xyz = _room(count=10)
    xyz[3, 1] = np.nan
    with pytest.raises(InputError, match="NaN"):
        cameras.make_trajectory(xyz, config)
    with pytest.raises(ConfigError, match="num_views"):
        cameras.make_trajectory(_room(count=10), ProjectConfig(num_views=0))
    with pytest.raises(ConfigError, match="width/height"):
        cameras.make_trajectory(_room(count=10), ProjectConfig(width=-4))

"""Tests of the shared geometric / colour features against direct computations on shapes with known answers."""

import numpy as np
import pytest

from pointgs_stages.geometry import features3d


def _plane(rng, n=2000, z=0.0, noise=0.001):
    xy = rng.uniform(0, 2, size=(n, 2))
    return np.column_stack([xy, np.full(n, z) + noise * rng.standard_normal(n)])


def test_covariances_match_numpy_cov():
    rng = np.random.default_rng(0)
    xyz = rng.standard_normal((300, 3))
    neighbours = features3d.knn_indices(xyz, 12)
    assert neighbours.shape == (300, 12)
    np.testing.assert_array_equal(neighbours[:, 0], np.arange(300))  # the point itself comes first
    covariances = features3d.covariances_from_neighbours(xyz, neighbours)
    for i in (0, 17, 299):
        expected = np.cov(xyz[neighbours[i]].T, bias=True)
        np.testing.assert_allclose(covariances[i], expected, atol=1e-12)


def test_plane_normals_and_planarity():
    rng = np.random.default_rng(1)
    xyz = _plane(rng)
    normals, eigenvalues = features3d.local_pca(xyz, k=16)
    assert normals.shape == (2000, 3) and eigenvalues.shape == (2000, 3)
    assert np.all(np.diff(eigenvalues, axis=1) >= 0)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
    assert np.median(np.abs(normals[:, 2])) > 0.99
    shape = features3d.eigen_features(eigenvalues)
    assert np.median(shape["planarity"]) > 0.5
    assert np.median(shape["scattering"]) < 0.05
    total = shape["linearity"] + shape["planarity"] + shape["scattering"]
    np.testing.assert_allclose(total, 1.0, atol=1e-5)


def test_line_is_linear():
    rng = np.random.default_rng(2)
    t = rng.uniform(0, 3, 1000)
    xyz = np.column_stack([t, 0.001 * rng.standard_normal(1000), 0.001 * rng.standard_normal(1000)])
    _, eigenvalues = features3d.local_pca(xyz, k=16)
    assert np.median(features3d.eigen_features(eigenvalues)["linearity"]) > 0.9


def test_pca_and_open3d_normals_agree_up_to_sign():
    rng = np.random.default_rng(3)
    directions = rng.standard_normal((3000, 3))
    sphere = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    pca = features3d.estimate_normals(sphere, k=12, method="pca")
    o3d = features3d.estimate_normals(sphere, k=12, method="open3d")
    cosine = np.abs(np.einsum("ij,ij->i", pca, o3d))
    assert np.median(cosine) > 0.999
    # and both are radial on the sphere
    assert np.median(np.abs(np.einsum("ij,ij->i", pca, sphere))) > 0.99
    with pytest.raises(ValueError):
        features3d.estimate_normals(sphere, method="magic")


def test_empty_input():
    normals, eigenvalues = features3d.local_pca(np.zeros((0, 3)))
    assert normals.shape == (0, 3) and eigenvalues.shape == (0, 3)
    with pytest.raises(ValueError):
        features3d.estimate_floor_ceiling(np.zeros(0))


def _room_heights(rng, floor=0.3, ceiling=3.1, with_ceiling=True):
    """Up coordinates of a box room with a table and wall points, and |n_z| per point."""
    parts = [(np.full(20000, floor), 1.0), (rng.uniform(floor, ceiling, 30000), 0.0)]  # floor, walls
    parts.append((np.full(3000, floor + 0.75), 1.0))  # table top
    parts.append((np.full(2000, floor + 0.45), 1.0))  # chair seats
    if with_ceiling:
        parts.append((np.full(15000, ceiling), 1.0))
    z = np.concatenate([p for p, _ in parts]) + 0.004 * rng.standard_normal(sum(len(p) for p, _ in parts))
    verticality = np.concatenate([np.full(len(p), v) for p, v in parts])
    return z, verticality


def test_floor_and_ceiling_from_histogram():
    rng = np.random.default_rng(4)
    z, verticality = _room_heights(rng)
    for weights in (None, verticality):
        floor, ceiling = features3d.estimate_floor_ceiling(z, weights)
        assert floor == pytest.approx(0.3, abs=0.02)
        assert ceiling == pytest.approx(3.1, abs=0.02)
    height = features3d.normalised_height(np.array([0.3, 1.7, 3.1]), 0.3, 3.1)
    np.testing.assert_allclose(height, [0.0, 0.5, 1.0], atol=1e-6)


def test_floor_ceiling_without_ceiling_falls_back_to_the_top():
    rng = np.random.default_rng(5)
    z, verticality = _room_heights(rng, with_ceiling=False)
    floor, ceiling = features3d.estimate_floor_ceiling(z, verticality)
    assert floor == pytest.approx(0.3, abs=0.02)
    # no horizontal surface at the top: the trimmed maximum, near the top of the walls
    assert ceiling == pytest.approx(3.1, abs=0.05)


def test_rgb_to_lab_reference_colours():
    rgb = np.array([[255, 255, 255], [0, 0, 0], [255, 0, 0], [0, 255, 0], [0, 0, 255], [128, 128, 128]], np.uint8)
    lab = features3d.rgb_to_lab(rgb)
    expected = [
        [100.0, 0.0, 0.0], [0.0, 0.0, 0.0], [53.24, 80.09, 67.20], [87.73, -86.18, 83.18], [32.30, 79.19, -107.86],
        [53.59, 0.0, 0.0],
    ]  # fmt: skip
    np.testing.assert_allclose(lab, expected, atol=0.05)
    np.testing.assert_allclose(features3d.rgb_to_lab(rgb / 255.0), lab, atol=1e-4)


def test_segment_statistics_match_loops():
    rng = np.random.default_rng(6)
    segments = rng.integers(0, 7, size=500)
    segments[segments == 4] = 5  # segment 4 empty
    values = rng.standard_normal((500, 2))
    mean = features3d.segment_mean(segments, values, 8)
    std = features3d.segment_std(segments, values, 8)
    assert mean.shape == (8, 2)
    for s in range(8):
        sel = segments == s
        if sel.any():
            np.testing.assert_allclose(mean[s], values[sel].mean(axis=0), atol=1e-12)
            np.testing.assert_allclose(std[s], values[sel].std(axis=0), atol=1e-9)
        else:
            np.testing.assert_array_equal(mean[s], 0.0)
    np.testing.assert_array_equal(features3d.segment_sizes(segments, 8), np.bincount(segments, minlength=8))
    assert features3d.segment_mean(segments, values[:, 0]).shape == (7,)


def test_segment_shape_of_a_floor_a_wall_and_a_pole():
    rng = np.random.default_rng(7)
    floor = _plane(rng, 1000, z=0.0)
    wall = np.column_stack([np.full(1000, 0.0), rng.uniform(0, 2, 1000), rng.uniform(0, 3, 1000)])
    pole = np.column_stack([np.full(300, 1.0), np.full(300, 1.0), rng.uniform(0.2, 1.2, 300)])
    xyz = np.concatenate([floor, wall, pole, [[5.0, 5.0, 5.0]]])
    segments = np.repeat([0, 1, 2, 3], [1000, 1000, 300, 1])
    shape = features3d.segment_shape(xyz, segments)
    np.testing.assert_array_equal(shape["size"], [1000, 1000, 300, 1])
    assert shape["verticality"][0] > 0.99 and shape["verticality"][1] < 0.01
    # planarity (l1 - l0) / l2: a 2 x 2 m square gives 1, a 2 x 3 m rectangle (2/3)^2 = 4/9
    assert shape["planarity"][0] == pytest.approx(1.0, abs=0.1)
    assert shape["planarity"][1] == pytest.approx(4 / 9, abs=0.05)
    assert shape["linearity"][2] > 0.95
    assert shape["up_min"][2] == pytest.approx(0.2, abs=0.01) and shape["up_max"][2] == pytest.approx(1.2, abs=0.01)
    # a uniform segment of length L has standard deviation L / sqrt(12): extent 2 sigma = L / sqrt(3)
    assert shape["extent"][2, 2] == pytest.approx(1.0 / np.sqrt(3), rel=0.1)
    np.testing.assert_allclose(shape["centroid"][1], xyz[1000:2000].mean(axis=0), atol=1e-9)
    # a single point: no shape, an up normal
    np.testing.assert_array_equal(shape["eigenvalues"][3], 0.0)
    np.testing.assert_array_equal(shape["normal"][3], [0.0, 0.0, 1.0])


def test_point_features_of_a_floor_and_a_ceiling():
    rng = np.random.default_rng(8)
    xyz = np.concatenate([_plane(rng, 3000, z=0.2), _plane(rng, 3000, z=2.9)])
    rgb = np.concatenate([np.full((3000, 3), 40, np.uint8), np.full((3000, 3), 250, np.uint8)])
    features = features3d.point_features(xyz, rgb, k=12)
    assert float(features["floor"]) == pytest.approx(0.2, abs=0.02)
    assert float(features["ceiling"]) == pytest.approx(2.9, abs=0.02)
    assert np.median(features["verticality"]) > 0.99
    assert np.median(features["height"][:3000]) == pytest.approx(0.0, abs=0.01)
    assert np.median(features["height"][3000:]) == pytest.approx(1.0, abs=0.01)
    assert features["lab"][0, 0] < features["lab"][-1, 0]
    assert features["planarity"].shape == (6000,)


@pytest.mark.parametrize("n, dims, scales", [(1, 1, [0.5]), (200, 3, [0.15, 0.4, 1.0]), (500, 5, [0.3])])
def test_neighbourhood_context_matches_reference(n, dims, scales):
    rng = np.random.default_rng(n)
    xyz = rng.uniform(-1.0, 2.0, (n, 3))
    values = rng.normal(size=(n, dims))
    fast = features3d.neighbourhood_context(xyz, values, scales)
    assert fast.shape == (n, 2 * dims * len(scales))
    np.testing.assert_allclose(fast, features3d.neighbourhood_context_reference(xyz, values, scales), atol=1e-9)


def test_neighbourhood_context_moves_with_the_scene():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(0, 3, (300, 3))
    values = rng.normal(size=(300, 2))
    np.testing.assert_allclose(features3d.neighbourhood_context(xyz + 10.37, values, [0.4]),
                               features3d.neighbourhood_context(xyz, values, [0.4]), atol=1e-9)  # fmt: skip
    # a cell holding one point has its own value as mean and no spread
    single = features3d.neighbourhood_context(np.array([[0.0, 0, 0], [5.0, 5, 5]]), np.array([[1.0], [3.0]]), [1.0])
    np.testing.assert_allclose(single, [[1.0, 0.0], [3.0, 0.0]])


@pytest.mark.parametrize("rows", [1, 2, 7, 200])
@pytest.mark.parametrize("columns", [1, 3])
def test_weighted_median_matches_reference(rows, columns):
    rng = np.random.default_rng(rows * 10 + columns)
    values = rng.normal(size=(rows, columns))
    values[rng.random((rows, columns)) < 0.2] = 0.5  # ties
    weights = rng.integers(0, 5, rows)
    weights[0] = max(weights[0], 1)
    np.testing.assert_array_equal(
        features3d.weighted_median(values, weights), features3d.weighted_median_reference(values, weights)
    )


def test_weighted_median_follows_the_weight_not_the_count():
    values = np.array([[0.0], [1.0], [2.0]])
    assert features3d.weighted_median(values, np.array([1, 1, 10]))[0] == 2.0
    assert features3d.weighted_median(values, np.array([10, 1, 1]))[0] == 0.0
    assert features3d.weighted_median(values, np.array([1, 1, 1]))[0] == 1.0

"""The room's structure in the grouping: k-means with given clusters, the floor plan's outline distance, and the
group stage naming whole floors."""

import numpy as np
import pytest

from pointgs_stages.geometry import features3d
from pointgs_stages.geometry.kmeans import kmeans, kmeans_with_fixed


def _blobs(rng, centres, count):
    return np.concatenate([c + 0.1 * rng.standard_normal((count, len(c))) for c in centres])


def test_kmeans_with_fixed_keeps_the_given_clusters_and_fills_the_rest():
    rng = np.random.default_rng(0)
    data = _blobs(rng, [(0, 0), (5, 0), (0, 5), (5, 5)], 30)
    fixed = np.full(len(data), -1)
    fixed[:20] = 7  # most of the first blob given as one cluster (any id), the rest of it free
    result = kmeans_with_fixed(data, None, 4, fixed, restarts=5, seed=0)
    assert (result.labels[:20] == 0).all()  # given ids become 0..R-1
    assert (result.labels[20:30] == 0).all()  # the free rows of that blob join the given cluster
    # the other three blobs are the free k-means' three clusters, one each
    assert sorted(len(set(result.labels[30 * b : 30 * (b + 1)])) for b in range(1, 4)) == [1, 1, 1]
    assert len(set(result.labels[30:])) == 3 and 0 not in set(result.labels[30:])
    np.testing.assert_allclose(result.centers[0], data[result.labels == 0].mean(axis=0), atol=0.05)
    inertia = ((data - result.centers[result.labels]) ** 2).sum()
    assert result.inertia == pytest.approx(inertia)


def test_kmeans_with_fixed_without_given_rows_is_kmeans():
    rng = np.random.default_rng(1)
    data = rng.standard_normal((80, 3))
    weights = rng.random(80) + 0.5
    plain = kmeans(data, weights, 5, 8, 3)
    for fixed in (None, np.full(80, -1)):
        result = kmeans_with_fixed(data, weights, 5, fixed, 8, 3)
        np.testing.assert_array_equal(result.labels, plain.labels)
        np.testing.assert_allclose(result.centers, plain.centers)


def test_kmeans_with_fixed_with_too_few_clusters_left_is_kmeans():
    rng = np.random.default_rng(2)
    data = rng.standard_normal((40, 2))
    fixed = np.r_[np.zeros(10, np.int64), np.ones(10, np.int64), np.full(20, -1)]
    result = kmeans_with_fixed(data, None, 2, fixed, 4, 0)  # two given clusters, K = 2: nothing left to fill
    np.testing.assert_array_equal(result.labels, kmeans(data, None, 2, 4, 0).labels)


def test_kmeans_with_fixed_refuses_a_wrong_length():
    with pytest.raises(ValueError, match="fixed has 3 entries for 4 rows"):
        kmeans_with_fixed(np.zeros((4, 2)), None, 2, np.zeros(3, np.int64), 1, 0)


@pytest.mark.parametrize("count", [1, 50, 2000])
@pytest.mark.parametrize("closing", [0, 2])
def test_outline_distance_matches_reference(count, closing):
    rng = np.random.default_rng(count)
    xyz = rng.random((count, 3)) * [3.0, 2.0, 2.5]
    np.testing.assert_allclose(
        features3d.outline_distance(xyz, 2, 0.1, closing), features3d.outline_distance_reference(xyz, 2, 0.1, closing)
    )


def test_outline_distance_is_zero_on_the_walls_and_grows_inwards():
    step = 0.05
    a, b = np.meshgrid(np.arange(0, 4, step), np.arange(0, 3, step), indexing="ij")
    floor = np.column_stack([a.ravel(), b.ravel(), np.zeros(a.size)])
    floor = floor[~((np.abs(floor[:, 0] - 2) < 0.5) & (np.abs(floor[:, 1] - 1.5) < 0.5))]  # unseen under a bed
    wall = np.column_stack([np.zeros(60), np.linspace(0, 3, 60), np.linspace(0, 2.5, 60)])
    centre = np.array([[2.0, 1.5, 0.7]])  # on the bed, over the hole
    distance = features3d.outline_distance(np.concatenate([floor, wall, centre]), up_axis=2, cell=0.1)
    assert distance[len(floor) : len(floor) + 60].max() <= 0.1 + 1e-9  # the wall: on the outline
    assert distance[-1] == pytest.approx(1.5, abs=0.1)  # the middle of the room: 1.5 m from the nearest wall
    assert features3d.outline_distance(np.zeros((0, 3))).shape == (0,)


def _scene(seed: int, floor_shade: int):
    """A 4 x 3 m room: a floor cut into three segments of different shades, two walls, and a box on the floor."""
    rng = np.random.default_rng(seed)
    floor = np.column_stack([rng.random(9000) * 4, rng.random(9000) * 3, 0.003 * rng.standard_normal(9000)])
    walls = np.concatenate([
        np.column_stack([0.003 * rng.standard_normal(4000), rng.random(4000) * 3, rng.random(4000) * 2.5]),
        np.column_stack([rng.random(4000) * 4, 3 + 0.003 * rng.standard_normal(4000), rng.random(4000) * 2.5]),
    ])  # fmt: skip
    box = rng.random((3000, 3)) * [0.6, 0.6, 0.8] + [2.0, 1.0, 0.02]
    xyz = np.concatenate([floor, walls, box])
    grey = np.concatenate([floor_shade + 15 * (floor[:, 0] // 1.4), np.full(len(walls), 200), np.full(len(box), 90)])
    rgb = np.clip(grey[:, None] + rng.normal(0, 3, (len(xyz), 3)), 0, 255).astype(np.uint8)
    segments = np.concatenate([floor[:, 0] // 1.4, np.full(4000, 3), np.full(4000, 4), np.full(len(box), 5)])
    truth = np.concatenate([np.zeros(len(floor)), np.ones(len(walls)), np.full(len(box), 2)]).astype(np.int64)
    return xyz, rgb, segments.astype(np.int64), truth


@pytest.mark.parametrize("method", ["descriptors", "learned"])
def test_group_names_every_scene_s_whole_floor_as_one_class(method):
    from pointgs_stages.cli import config_from_dict
    from pointgs_stages.group.config import GroupConfig
    from pointgs_stages.group.stage import group_dataset

    scenes = [_scene(seed, shade) for seed, shade in ((0, 60), (1, 110), (2, 160))]
    config = config_from_dict(GroupConfig, {
        "num_classes": 4, "method": method, "kmeans_init": 20, "surfaces": {"enabled": True},
        "learned": {"rounds": 1, "steps_per_round": 5, "kmeans_init": 20, "max_train_voxels": 2000},
    }, "group")  # fmt: skip
    predictions, units, checkpoint = group_dataset([(x, c, s, None) for x, c, s, _ in scenes], config)
    floor_classes = {int(np.bincount(pred[truth == 0]).argmax()) for pred, (_, _, _, truth) in zip(predictions, scenes)}
    assert len(floor_classes) == 1  # three shades of floor, cut in three segments each: one class
    for pred, scene_units, (_, _, _, truth) in zip(predictions, units, scenes):
        assert np.mean(pred[truth == 0] == next(iter(floor_classes))) > 0.95
        assert np.mean(scene_units[truth == 0] == np.bincount(scene_units[truth == 0]).argmax()) > 0.95  # one unit
        assert np.mean(pred[truth == 2] == next(iter(floor_classes))) < 0.1  # the box is not floor, but for its foot
    assert len(checkpoint["centroids"]) == 4

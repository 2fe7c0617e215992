"""Tests of the geometric baseline: FH kernel vs reference, superpoints, pooled k-means, CLI, no ground truth read."""

from pathlib import Path

import h5py
import numpy as np
import pytest

from pointgs_stages import baseline, evaluate
from pointgs_stages.geometry.features3d import voxelise
from pointgs_stages.geometry.felzenszwalb import felzenszwalb_levels_reference
from pointgs_stages.geometry.superpoints import felzenszwalb_segments, knn_graph
from pointgs_stages.io import labels, read_h5, write_h5

SHARED = Path(__file__).resolve().parents[2] / "shared"
BOX_CLASSES = ["ceiling", "floor", "wall", "table"]


def _sample_rectangle(rng, origin, u, v, density):
    """Points uniformly on the rectangle origin + s*u + t*v, s, t in [0, 1]. [n, 3]."""
    area = np.linalg.norm(np.cross(u, v))
    n = max(int(area * density), 1)
    s, t = rng.random((2, n))
    return np.asarray(origin) + s[:, None] * np.asarray(u) + t[:, None] * np.asarray(v)


def box_room(seed=0, density=300.0, offset=(0.0, 0.0, 0.0)):
    """A 5 x 4 x 3 m room with known planes: ceiling, floor, 4 walls, a table top. Returns xyz, rgb, gt."""
    rng = np.random.default_rng(seed)
    length, width, height = 5.0, 4.0, 3.0
    planes = [
        (0, (0, 0, height), (length, 0, 0), (0, width, 0), (235, 235, 230)),
        (1, (0, 0, 0), (length, 0, 0), (0, width, 0), (120, 90, 60)),
        (2, (0, 0, 0), (length, 0, 0), (0, 0, height), (190, 185, 175)),
        (2, (0, width, 0), (length, 0, 0), (0, 0, height), (190, 185, 175)),
        (2, (0, 0, 0), (0, width, 0), (0, 0, height), (190, 185, 175)),
        (2, (length, 0, 0), (0, width, 0), (0, 0, height), (190, 185, 175)),
        (3, (2.0, 1.5, 0.75), (1.2, 0, 0), (0, 0.8, 0), (60, 40, 30)),
    ]
    xyz, rgb, gt = [], [], []
    for label, origin, u, v, colour in planes:
        points = _sample_rectangle(rng, origin, u, v, density)
        xyz.append(points + 0.002 * rng.standard_normal(points.shape))
        rgb.append(np.clip(np.asarray(colour) + 6 * rng.standard_normal(points.shape), 0, 255))
        gt.append(np.full(len(points), label))
    xyz = np.concatenate(xyz) + np.asarray(offset)
    return xyz, np.concatenate(rgb).astype(np.uint8), np.concatenate(gt)


def _config(**kwargs):
    return baseline.BaselineConfig(num_classes=4, kmeans_init=3, **kwargs)


def test_felzenszwalb_segments_are_one_level_of_the_reference():
    """The superpoints' segmentation: one level of the shared kernel on the edges sorted stably by weight, its roots
    numbered in order of first appearance."""
    rng = np.random.default_rng(0)
    for trial in range(12):
        nodes = int(rng.integers(5, 60))
        edges = rng.integers(0, nodes, size=(int(rng.integers(nodes, 4 * nodes)), 2))
        edges = edges[edges[:, 0] != edges[:, 1]]
        weights = rng.random(len(edges)).round(2)  # ties exercise the stable order
        threshold = float(rng.choice([0.05, 0.5, 3.0]))
        min_size = int(rng.integers(1, 6))
        fast = felzenszwalb_segments(nodes, edges, weights, threshold, min_size)
        order = np.argsort(weights, kind="stable")
        (roots,) = felzenszwalb_levels_reference(nodes, edges[order, 0], edges[order, 1], weights[order], [threshold],
                                                 min_size)  # fmt: skip
        first_seen = {root: i for i, root in reversed(list(enumerate(roots.tolist())))}
        rank = {root: r for r, root in enumerate(sorted(first_seen, key=first_seen.get))}
        np.testing.assert_array_equal(fast, [rank[root] for root in roots.tolist()])


def test_felzenszwalb_separates_two_cliques():
    # two triangles joined by one heavy edge: two regions at a small threshold, one at a huge one
    edges = np.array([[0, 1], [1, 2], [0, 2], [3, 4], [4, 5], [3, 5], [2, 3]])
    weights = np.array([0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 0.9])
    np.testing.assert_array_equal(felzenszwalb_segments(6, edges, weights, 0.1, 1), [0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(felzenszwalb_segments(6, edges, weights, 100.0, 1), [0] * 6)
    # min_size 4 forces the merge of the two 3-node regions
    np.testing.assert_array_equal(felzenszwalb_segments(6, edges, weights, 0.1, 4), [0] * 6)


def test_voxelise_and_knn_graph():
    rng = np.random.default_rng(1)
    xyz = rng.uniform(0, 1, size=(2000, 3))
    voxel_of_point, count = voxelise(xyz, 0.25)
    cells = np.floor((xyz - xyz.min(axis=0)) / 0.25).astype(int)
    assert count == len(np.unique(cells, axis=0))
    for v in range(count):
        assert len(np.unique(cells[voxel_of_point == v], axis=0)) == 1
    edges = knn_graph(xyz, 6, 0.1)
    assert np.all(edges[:, 0] < edges[:, 1])
    assert len(np.unique(edges, axis=0)) == len(edges)
    assert np.linalg.norm(xyz[edges[:, 0]] - xyz[edges[:, 1]], axis=1).max() <= 0.1


def _trivial_scores(gt):
    """Metrics of predicting one class for every point."""
    return evaluate.evaluate_labels(gt, np.zeros_like(gt), BOX_CLASSES, 4)


def test_beats_a_trivial_predictor_on_known_planes():
    xyz, rgb, gt = box_room()
    [(pred, superpoints)], _ = baseline.segment_dataset([(xyz, rgb)], _config())
    assert pred.shape == gt.shape and superpoints.shape == gt.shape
    ours = evaluate.evaluate_labels(gt, pred, BOX_CLASSES, 4)
    trivial = _trivial_scores(gt)
    assert ours["miou"] > trivial["miou"] + 30
    assert ours["oacc"] > trivial["oacc"] + 20
    # floor and ceiling are the easy horizontal planes
    assert ours["per_class_iou"]["floor"] > 90 and ours["per_class_iou"]["ceiling"] > 90


def test_deterministic_and_k_classes():
    xyz, rgb, _ = box_room(seed=2)
    first, _ = baseline.segment_dataset([(xyz, rgb)], _config(seed=5))
    second, _ = baseline.segment_dataset([(xyz, rgb)], _config(seed=5))
    np.testing.assert_array_equal(first[0][0], second[0][0])
    np.testing.assert_array_equal(first[0][1], second[0][1])
    pred = first[0][0]
    assert pred.min() >= 0 and pred.max() < 4
    assert len(np.unique(pred)) == 4
    superpoints = first[0][1]
    assert superpoints.min() == 0 and len(np.unique(superpoints)) == superpoints.max() + 1


def test_pooled_scenes_share_classes():
    # the second room is somewhere else (another floor of the building): the normalised height makes its floor
    # and ceiling fall into the same classes as those of the first room
    a = box_room(seed=3)
    b = box_room(seed=4, offset=(20.0, -7.0, 6.5))
    results, _ = baseline.segment_dataset([(a[0], a[1]), (b[0], b[1])], _config())
    assert [len(r[0]) for r in results] == [len(a[0]), len(b[0])]
    for label in (0, 1):  # ceiling, floor
        class_a = np.bincount(results[0][0][a[2] == label]).argmax()
        class_b = np.bincount(results[1][0][b[2] == label]).argmax()
        assert class_a == class_b
    metrics, _, _, _ = evaluate.evaluate_dataset(
        {"a": a[2], "b": b[2]}, {"a": results[0][0], "b": results[1][0]}, BOX_CLASSES, 4
    )
    assert metrics["miou"] > 60


def test_empty_and_bad_config():
    with pytest.raises(ValueError):
        baseline.segment_dataset([(np.zeros((0, 3)), np.zeros((0, 3), np.uint8))], _config())
    with pytest.raises(ValueError):
        baseline.segment_dataset([], _config())
    with pytest.raises(ValueError):
        baseline.BaselineConfig(feature_weights={"shininess": 1.0})
    with pytest.raises(ValueError):
        baseline.BaselineConfig(feature_weights={g: 0.0 for g in baseline.FEATURE_GROUPS})


# ------------------------------------------------------------------------------------------------------ CLI


def _write_points(path, xyz, rgb, scene):
    write_h5(path, "ingest", {"xyz": np.asarray(xyz, np.float32), "rgb": rgb},
             attrs={"dataset": "test", "scene": scene, "source": "test"})  # fmt: skip
    return path


@pytest.mark.slow
def test_cli_writes_classes_and_never_opens_ground_truth(tmp_path, monkeypatch):
    a = box_room(seed=5, density=150)
    b = box_room(seed=6, density=150, offset=(10.0, 0.0, 0.0))
    paths = []
    for name, (xyz, rgb, gt) in (("room_a", a), ("room_b", b)):
        paths.append(_write_points(tmp_path / name / "points.h5", xyz, rgb, name))
        write_h5(tmp_path / name / "gt.h5", "ingest_gt", {"labels": gt.astype(np.int32)},
                 attrs={"class_names": BOX_CLASSES, "scene": name})  # fmt: skip
    opened = []
    real_file = h5py.File

    def recording_file(name, *args, **kwargs):
        opened.append(Path(name).name)
        return real_file(name, *args, **kwargs)

    monkeypatch.setattr(h5py, "File", recording_file)
    out = tmp_path / "baseline" / "classes.h5"
    argv = ["--points", str(paths[0]), "--points", str(paths[1]), "--classes", str(out), "--model", str(out.with_name("model.h5"))]
    assert baseline.main(argv + ["--config", '{"num_classes": 4, "kmeans_init": 2}']) == 0
    monkeypatch.setattr(h5py, "File", real_file)
    assert opened and not any(name.startswith("gt") for name in opened)
    _, attrs = read_h5(out, "baseline", [])
    assert attrs["scenes"] == ["room_a", "room_b"] and attrs["num_classes"] == 4
    assert attrs["params"]["num_classes"] == 4
    pred, segments, num_classes = labels.read_classes(out, ["room_a", "room_b"])
    assert num_classes == 4
    assert pred["room_a"].shape == (len(a[0]),) and segments["room_b"].shape == (len(b[0]),)
    assert max(p.max() for p in pred.values()) < 4


def test_cli_bad_input(tmp_path, capsys):
    empty = _write_points(tmp_path / "e" / "points.h5", np.zeros((0, 3)), np.zeros((0, 3), np.uint8), "empty")
    out = tmp_path / "classes.h5"
    assert baseline.main(["--points", str(empty), "--classes", str(out), "--model", str(out.with_name("model.h5"))]) == 2
    assert str(empty) in capsys.readouterr().err
    assert not out.exists()
    xyz, rgb, _ = box_room(density=50)
    good = _write_points(tmp_path / "g" / "points.h5", xyz, rgb, "g")
    assert baseline.main(["--points", str(good), "--classes", str(out), "--model", str(out.with_name("model.h5")), "--config", '{"num_clases": 4}']) == 2
    assert "num_clases" in capsys.readouterr().err
    assert baseline.main(["--points", str(good), "--points", str(good), "--classes", str(out), "--model", str(out.with_name("model.h5"))]) == 2
    assert "twice" in capsys.readouterr().err
    assert not out.exists()


# ------------------------------------------------------------------------------------------------ real data


@pytest.fixture
def shared_room():
    root = SHARED / "data" / "s3dis_sample"
    if not root.is_dir():
        pytest.skip(f"shared data absent ({root})")
    from pointgs_stages.datasets import S3DIS_CLASSES, read_scene

    return read_scene("s3dis", root, "Area_5_conferenceRoom_1", S3DIS_CLASSES), S3DIS_CLASSES


@pytest.mark.shared
@pytest.mark.slow
def test_beats_the_kmeans_yardstick_on_the_shared_room(shared_room):
    room, names = shared_room
    [(pred, superpoints)], _ = baseline.segment_dataset([(room.xyz, room.rgb)], baseline.BaselineConfig(), threads=2)
    metrics = evaluate.evaluate_labels(room.labels, pred, names, 13)
    # per-point k-means on |n_z| + height: mIoU 48.0 at best over seeds (mean about 41)
    assert metrics["miou"] >= 48.0
    assert metrics["num_classes_present"] == 9
    assert len(np.unique(superpoints)) > 13


def test_up_axis_option():
    xyz, rgb, gt = box_room(seed=7)
    y_up = xyz[:, [0, 2, 1]]
    [(pred, _)], _ = baseline.segment_dataset([(y_up, rgb)], _config(up_axis=1))
    metrics = evaluate.evaluate_labels(gt, pred, BOX_CLASSES, 4)
    assert metrics["per_class_iou"]["floor"] > 90 and metrics["per_class_iou"]["ceiling"] > 90
    with pytest.raises(ValueError):
        baseline.BaselineConfig(up_axis=3)

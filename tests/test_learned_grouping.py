"""Tests of the learned grouping: kernels against their references, K classes, determinism, the stage wiring."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import torch

from pointgs_stages import baseline
from pointgs_stages.group import config as group_config
from pointgs_stages.group import stage as group_stage
from pointgs_stages.errors import ConfigError
from pointgs_stages.geometry import features3d
from pointgs_stages.geometry import learned_grouping
from pointgs_stages.geometry.superpoints import SuperpointParams, scene_superpoints
from pointgs_stages.geometry.learned_config import LearnedConfig

from helpers import box_room, run_group, write_segment_scene

#: Small and fast: the tests check behaviour, not accuracy.
FAST = {"rounds": 2, "steps_per_round": 5, "hidden": 16, "embedding_dim": 8, "kmeans_init": 4, "round_kmeans_init": 3}


@pytest.mark.parametrize("groups,values_max,size", [(1, 1, 5), (7, 3, 200), (50, 20, 3000)])
def test_majority_matches_reference(groups, values_max, size):
    rng = np.random.default_rng(groups)
    index = rng.integers(0, groups, size)
    values = rng.integers(0, values_max + 1, size)
    np.testing.assert_array_equal(
        features3d.majority(index, values, groups + 2),  # two empty groups at the end
        features3d.majority_reference(index, values, groups + 2),
    )


def test_column_mean_std_over_blocks_matches_the_concatenation():
    rng = np.random.default_rng(9)
    blocks = [rng.normal(3.0, 2.0, (n, 4)).astype(np.float32) for n in (5, 1, 300)]
    blocks[1][:, 2] = blocks[0][0, 2]
    whole = np.concatenate(blocks).astype(np.float64)
    mean, std = learned_grouping._column_mean_std(blocks)
    np.testing.assert_allclose(mean, whole.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(std, whole.std(axis=0), rtol=1e-10)


def test_majority_breaks_ties_to_the_smallest_value():
    assert features3d.majority(np.array([0, 0, 1, 1]), np.array([5, 2, 7, 3]), 2).tolist() == [2, 3]


@pytest.mark.parametrize("rows,channels,count", [(1, 1, 1), (40, 3, 7), (500, 16, 60)])
def test_pool_mean_matches_reference_values_and_gradients(rows, channels, count):
    generator = torch.Generator().manual_seed(rows)
    values = torch.randn(rows, channels, generator=generator, dtype=torch.float64)
    index = torch.randint(0, count, (rows,), generator=generator)
    weights = torch.randn(rows, channels, generator=generator, dtype=torch.float64)
    fast_in = values.clone().requires_grad_(True)
    reference_in = values.clone().requires_grad_(True)
    fast = learned_grouping.pool_mean(fast_in, index, count)
    reference = learned_grouping.pool_mean_reference(reference_in, index, count)
    torch.testing.assert_close(fast, reference)
    (fast * weights).sum().backward()
    (reference * weights).sum().backward()
    torch.testing.assert_close(fast_in.grad, reference_in.grad)


@pytest.mark.parametrize("rows,in_channels,hidden,pools", [(1, 1, 4, 1), (50, 5, 8, 2), (400, 12, 16, 3)])
def test_grouping_net_per_cell_decode_matches_reference_values_and_gradients(rows, in_channels, hidden, pools):
    torch.manual_seed(rows)
    net = learned_grouping.GroupingNet(in_channels, hidden, 6, pools).double()
    inputs = torch.randn(rows, in_channels, dtype=torch.float64)
    cells = []
    for s in range(pools):
        count = max(1, rows // (3 * (s + 1)))
        cells.append((torch.randint(0, count, (rows,)), count + 2))  # two cells stay empty
    weights = torch.randn(rows, 6, dtype=torch.float64)
    fast = net(inputs, cells)
    fast_grads = torch.autograd.grad((fast * weights).sum(), list(net.parameters()))
    reference = net.forward_reference(inputs, cells)
    reference_grads = torch.autograd.grad((reference * weights).sum(), list(net.parameters()))
    torch.testing.assert_close(fast, reference)
    for fast_grad, reference_grad in zip(fast_grads, reference_grads):
        torch.testing.assert_close(fast_grad, reference_grad)


def _voxels(xyz, rgb, segments, config):
    compact, count = group_stage.compact_segments(segments)
    return learned_grouping.scene_voxels(xyz, rgb, compact, count, 0.05, 16, 2, config)


def test_scene_voxels_inputs_are_translation_invariant_and_segments_majority():
    rng = np.random.default_rng(3)
    xyz, rgb, segments = box_room(rng, n=600)
    # scan noise, so no point sits exactly on a height-histogram bin edge (where rounding picks the bin)
    xyz = xyz + rng.normal(0.0, 0.003, xyz.shape).astype(np.float32)
    config = LearnedConfig(**FAST)
    a = _voxels(xyz, rgb, segments, config)
    b = _voxels(xyz.astype(np.float64) + 8.0, rgb, segments, config)  # exact: the same relative positions
    np.testing.assert_allclose(a.inputs, b.inputs, atol=1e-4)
    assert a.inputs.shape[1] == len(learned_grouping.input_columns(config)) == 6 + 2 * 5 * len(config.input_scales)
    assert sum(map(learned_grouping.is_colour, learned_grouping.input_columns(config))) == 3 + 2 * 3 * 3
    assert np.isfinite(a.inputs).all()
    np.testing.assert_array_equal(a.segment_sizes, np.bincount(segments))
    assert a.voxel_points.sum() == len(xyz) and a.voxel_segment.min() >= 0


def test_scene_colour_reference_measures_colour_from_the_scenes_median():
    rng = np.random.default_rng(4)
    xyz, rgb, segments = box_room(rng, n=600)
    relative = _voxels(xyz, rgb, segments, LearnedConfig(**FAST))
    absolute = _voxels(xyz, rgb, segments, LearnedConfig(**FAST, colour_reference="absolute"))
    columns = learned_grouping.input_columns(LearnedConfig(**FAST))
    lab = [columns.index(name) for name in ("L", "a", "b")]
    # the scene's median voxel (by points) sits at colour 0; every colour value and cell mean moves by one constant
    median = features3d.weighted_median(relative.inputs[:, lab], relative.voxel_points)
    np.testing.assert_allclose(median, 0.0, atol=1e-6)
    shift = absolute.inputs - relative.inputs
    for i, name in enumerate(columns):
        value = name.split("@")[0].split("_")[-1]
        if name in ("L", "a", "b") or (name.startswith("mean_") and value in ("L", "a", "b")):
            np.testing.assert_allclose(shift[:, i], shift[0, lab[("L", "a", "b").index(value)]], atol=1e-5)
        else:  # geometry and the colour's cell spreads do not move
            np.testing.assert_allclose(shift[:, i], 0.0, atol=1e-5)
    assert np.abs(shift[:, lab]).max() > 0.05  # the box room's median colour is not black


def test_learned_grouping_k_classes_deterministic_identical_scenes_agree():
    rng = np.random.default_rng(0)
    xyz, rgb, segments = box_room(rng, n=800)
    config = LearnedConfig(**FAST)
    scenes = [_voxels(xyz, rgb, segments, config), _voxels(xyz + np.float32(10.0), rgb, segments, config)]
    torch.set_num_threads(1)
    classes, checkpoint = learned_grouping.learned_grouping(scenes, 3, 0, config)
    again, _ = learned_grouping.learned_grouping(scenes, 3, 0, config)
    assert [c.tolist() for c in classes] == [c.tolist() for c in again]
    np.testing.assert_array_equal(classes[0], classes[1])  # the same room twice: the same classes
    assert len(np.unique(np.concatenate(classes))) == 3
    assert checkpoint["centroids"].shape[0] == 3 and any(k.startswith("model/") for k in checkpoint)


def test_inputs_kept_on_disk_give_the_same_values_and_the_same_grouping(tmp_path):
    rng = np.random.default_rng(1)
    xyz, rgb, segments = box_room(rng, n=800)
    config = LearnedConfig(**FAST)
    compact, count = group_stage.compact_segments(segments)
    in_memory = [learned_grouping.scene_voxels(xyz + np.float32(shift), rgb, compact, count, 0.05, 16, 2, config)
                 for shift in (0.0, 10.0)]  # fmt: skip
    on_disk = [learned_grouping.scene_voxels(xyz + np.float32(shift), rgb, compact, count, 0.05, 16, 2, config,
                                             spill_dir=tmp_path) for shift in (0.0, 10.0)]  # fmt: skip
    assert all(scene.inputs is None for scene in on_disk) and len({s.inputs_file for s in on_disk}) == 2
    rows = np.array([3, 0, 7])
    for memory, disk in zip(in_memory, on_disk):
        np.testing.assert_array_equal(disk.load_inputs(), memory.inputs)
        np.testing.assert_array_equal(disk.load_inputs(rows), memory.inputs[rows])
        assert disk.num_voxels == len(memory.inputs)
    torch.set_num_threads(1)
    classes, checkpoint = learned_grouping.learned_grouping(in_memory, 3, 0, config)
    spilled, spilled_checkpoint = learned_grouping.learned_grouping(on_disk, 3, 0, config)
    assert [c.tolist() for c in classes] == [c.tolist() for c in spilled]
    np.testing.assert_array_equal(checkpoint["centroids"], spilled_checkpoint["centroids"])


def test_worker_count_one_per_scene_of_a_step_from_two_threads_on():
    assert learned_grouping.worker_count(1, 3, 8) == 1  # one core: extra threads would only time-slice it
    assert learned_grouping.worker_count(2, 3, 8) == 3  # a 3-scene step on 2 cores: 1.5 scene-times, not 2
    assert learned_grouping.worker_count(2, 312, 8) == 8  # a step holds at most scenes_per_step scenes
    assert learned_grouping.worker_count(4, 2, 8) == 4
    assert learned_grouping.worker_count(2, 1, 8) == 2


def test_learned_grouping_same_bits_on_one_and_on_two_threads():
    rng = np.random.default_rng(1)
    config = LearnedConfig(**FAST)
    scenes = []
    for shift in (0.0, 10.0, 20.0):  # three scenes: one worker, or (two threads) one worker per scene
        xyz, rgb, segments = box_room(rng, n=700)
        scenes.append(_voxels(xyz + np.float32(shift), rgb, segments, config))
    results = []
    for threads in (1, 2):
        torch.set_num_threads(threads)
        results.append(learned_grouping.learned_grouping(scenes, 3, 0, config))
    torch.set_num_threads(1)
    (one, one_checkpoint), (two, two_checkpoint) = results
    assert [c.tolist() for c in one] == [c.tolist() for c in two]
    assert one_checkpoint.keys() == two_checkpoint.keys()
    for name in one_checkpoint:
        np.testing.assert_array_equal(one_checkpoint[name], two_checkpoint[name], err_msg=name)


def test_learned_grouping_round_ensemble_clusters_every_rounds_features():
    rng = np.random.default_rng(2)
    xyz, rgb, segments = box_room(rng, n=700)
    torch.set_num_threads(1)
    checkpoints = {}
    for ensemble in (False, True):
        config = LearnedConfig(**{**FAST, "rounds": 3, "ensemble_rounds": ensemble})
        scenes = [_voxels(xyz, rgb, segments, config), _voxels(xyz + np.float32(10.0), rgb, segments, config)]
        classes, checkpoints[ensemble] = learned_grouping.learned_grouping(scenes, 3, 0, config)
        assert len(np.unique(np.concatenate(classes))) == 3
        np.testing.assert_array_equal(classes[0], classes[1])
    statistics = checkpoints[False]["centroids"].shape[1] - FAST["embedding_dim"]
    # the final k-means sees three rounds' features (3 x embedding_dim) beside the same input statistics
    assert checkpoints[True]["centroids"].shape[1] == 3 * FAST["embedding_dim"] + statistics
    # the network itself trains the same way either way
    np.testing.assert_array_equal(
        checkpoints[False]["model/encode.0.weight"], checkpoints[True]["model/encode.0.weight"]
    )
    with pytest.raises(ConfigError, match="group.learned.ensemble_rounds"):
        LearnedConfig(ensemble_rounds="yes")


def test_learned_grouping_network_ensemble_clusters_every_networks_features():
    rng = np.random.default_rng(3)
    xyz, rgb, segments = box_room(rng, n=700)
    torch.set_num_threads(1)
    checkpoints = {}
    for networks in (1, 3):
        config = LearnedConfig(**{**FAST, "networks": networks})
        scenes = [_voxels(xyz, rgb, segments, config), _voxels(xyz + np.float32(10.0), rgb, segments, config)]
        classes, checkpoints[networks] = learned_grouping.learned_grouping(scenes, 3, 0, config)
        assert len(np.unique(np.concatenate(classes))) == 3
        np.testing.assert_array_equal(classes[0], classes[1])
    single, ensemble = checkpoints[1], checkpoints[3]
    statistics = single["centroids"].shape[1] - FAST["embedding_dim"]
    # the final k-means sees three networks' features beside the same input statistics
    assert ensemble["centroids"].shape[1] == 3 * FAST["embedding_dim"] + statistics
    # the first network is the single one, bit for bit; the others start and train differently
    for name in [k for k in single if k.startswith("model/")]:
        np.testing.assert_array_equal(single[name], ensemble[name.replace("model/", "model/0/")], err_msg=name)
    first, second = ensemble["model/0/encode.0.weight"], ensemble["model/1/encode.0.weight"]
    assert first.shape == second.shape and not np.array_equal(first, second)
    assert sum(k.startswith("model/2/") for k in ensemble) == sum(k.startswith("model/") for k in single)
    with pytest.raises(ConfigError, match="group.learned.networks"):
        LearnedConfig(networks=0)


def test_scene_voxels_train_on_other_segments():
    rng = np.random.default_rng(4)
    xyz, rgb, segments = box_room(rng, n=600)
    config = LearnedConfig(**FAST)
    own = _voxels(xyz, rgb, segments, config)
    assert own.train_segment is own.voxel_segment and own.num_train == own.num_segments  # None: train on the segments
    # finer training segments: each segment cut in two by the sign of x
    finer = group_stage.compact_segments(segments * 2 + (xyz[:, 0] > np.median(xyz[:, 0])))[0]
    compact, count = group_stage.compact_segments(segments)
    other = learned_grouping.scene_voxels(xyz, rgb, compact, count, 0.05, 16, 2, config, finer)
    np.testing.assert_array_equal(other.voxel_segment, own.voxel_segment)  # the grouped segments are unchanged
    np.testing.assert_array_equal(other.inputs, own.inputs)
    np.testing.assert_array_equal(other.train_sizes, np.bincount(finer))
    assert other.num_train == len(np.unique(finer)) > own.num_segments
    np.testing.assert_array_equal(other.train_segment, features3d.majority_reference(
        features3d.voxelise(xyz.astype(np.float64), 0.05)[0], finer, len(other.inputs)))


def test_learned_grouping_trained_on_superpoints_classes_the_grouped_segments():
    rng = np.random.default_rng(1)
    xyz, rgb, segments = box_room(rng, n=800)
    config = LearnedConfig(**FAST)
    compact, count = group_stage.compact_segments(segments)
    superpoints = scene_superpoints(xyz, rgb, SuperpointParams()).superpoint_of_point
    assert len(np.unique(superpoints)) > count  # more training targets than grouped segments
    scenes = [learned_grouping.scene_voxels(xyz + np.float32(shift), rgb, compact, count, 0.05, 16, 2, config,
                                            superpoints) for shift in (0.0, 10.0)]  # fmt: skip
    torch.set_num_threads(1)
    classes, checkpoint = learned_grouping.learned_grouping(scenes, 3, 0, config)
    again, _ = learned_grouping.learned_grouping(scenes, 3, 0, config)
    assert [len(c) for c in classes] == [count, count]  # one class per grouped segment, not per superpoint
    assert [c.tolist() for c in classes] == [c.tolist() for c in again]
    np.testing.assert_array_equal(classes[0], classes[1])
    own = [learned_grouping.scene_voxels(xyz, rgb, compact, count, 0.05, 16, 2, config)] * 2
    assert learned_grouping.learned_grouping(own, 3, 0, config)[1]["model/encode.0.weight"].tolist() != \
        checkpoint["model/encode.0.weight"].tolist()  # the superpoints, not the segments, trained the network


def test_learned_config_refuses_bad_values():
    with pytest.raises(ConfigError, match="group.learned.train_on"):
        LearnedConfig(train_on="objects")
    with pytest.raises(ConfigError, match="group.learned.rounds"):
        LearnedConfig(rounds=0)
    with pytest.raises(ConfigError, match="group.learned.pool_scales"):
        LearnedConfig(pool_scales=[0.3, -1.0])
    with pytest.raises(ConfigError, match="group.learned.colour_reference"):
        LearnedConfig(colour_reference="room")
    with pytest.raises(ConfigError, match="group.method"):
        group_config.GroupConfig(method="spectral")


def test_group_stage_learned_writes_classes_and_checkpoint(tmp_path, capsys):
    rng = np.random.default_rng(5)
    xyz, rgb, segments = box_room(rng, n=500)
    a = write_segment_scene(tmp_path, "room_a", xyz, rgb, segments)
    b = write_segment_scene(tmp_path, "room_b", xyz + np.float32(5.0), rgb, segments + 7)
    out = tmp_path / "classes.h5"
    assert run_group([a, b], out, num_classes=3, method="learned", learned=FAST) == 0
    with h5py.File(out) as f:
        pred_a, pred_b = f["scenes/room_a/pred"][()], f["scenes/room_b/pred"][()]
    np.testing.assert_array_equal(pred_a, pred_b)
    for s in np.unique(segments):
        assert len(np.unique(pred_a[segments == s])) == 1
    with h5py.File(tmp_path / "classes_model.h5") as f:
        assert f.attrs["method"] == "learned"
        assert "model" in f and f["centroids"].shape[0] == 3
        assert json.loads(f.attrs["params"])["learned"]["rounds"] == FAST["rounds"]
    assert run_group([a, b], tmp_path / "c.h5", num_classes=3, method="learned", learned={"nope": 1}) == 2
    assert "group.learned.nope" in capsys.readouterr().err


def test_baseline_learned_grouping():
    rng = np.random.default_rng(6)
    xyz, rgb, _ = box_room(rng, n=500)
    config = baseline.BaselineConfig(num_classes=3, grouping="learned", learned=LearnedConfig(**FAST))
    [(pred, superpoints)], model = baseline.segment_dataset([(xyz, rgb)], config)
    assert pred.shape == (len(xyz),) and pred.min() >= 0 and pred.max() < 3
    for s in np.unique(superpoints):  # one class per superpoint
        assert len(np.unique(pred[superpoints == s])) == 1
    assert "centroids" in model and any(k.startswith("model/") for k in model)

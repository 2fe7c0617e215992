"""Tests of the group stage: K classes, determinism, identical segments in two scenes share a class, bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

from pointgs_stages.group import descriptors as group_descriptors
from pointgs_stages.group import stage
from pointgs_stages.group.config import GroupConfig
from pointgs_stages.io import read_h5

from helpers import box_room, run_group, write_segment_scene



@pytest.mark.slow
def test_k_classes_identical_segments_share_a_class_and_deterministic(tmp_path):
    rng = np.random.default_rng(0)
    xyz, rgb, segments = box_room(rng)
    # scene b: the same room (the same points, shifted, ids renumbered +100): identical descriptors
    a = write_segment_scene(tmp_path, "room_a", xyz, rgb, segments)
    b = write_segment_scene(tmp_path, "room_b", xyz + np.float32(10.0), rgb, segments + 100)
    out = tmp_path / "classes.h5"
    assert run_group([a, b], out, num_classes=3, method="descriptors") == 0
    data_a, attrs = read_h5(out, "group", [])
    assert attrs["scenes"] == ["room_a", "room_b"] and attrs["num_classes"] == 3
    import h5py

    with h5py.File(out) as f:
        pred_a, pred_b = f["scenes/room_a/pred"][()], f["scenes/room_b/pred"][()]
        seg_b = f["scenes/room_b/segments"][()]
        units_a = f["scenes/room_a/units"][()]
    np.testing.assert_array_equal(seg_b, segments + 100)
    assert pred_a.dtype == np.int32 and pred_a.min() >= 0 and pred_a.max() < 3
    assert len(np.unique(np.concatenate([pred_a, pred_b]))) == 3
    np.testing.assert_array_equal(pred_a, pred_b)  # identical segments, same class
    for unit in np.unique(units_a):  # one class per unit the grouping named (a segment, or a whole floor)
        assert len(np.unique(pred_a[units_a == unit])) == 1

    def majority(segment):
        return np.bincount(pred_a[segments == segment]).argmax()

    # floor and ceiling are horizontal but at opposite heights: different classes; the two walls alike: same
    assert majority(0) != majority(1)
    assert majority(2) == majority(3)
    out2 = tmp_path / "classes2.h5"
    assert run_group([a, b], out2, num_classes=3, method="descriptors") == 0
    with h5py.File(out2) as f:
        np.testing.assert_array_equal(f["scenes/room_a/pred"][()], pred_a)


def test_more_classes_than_segments_and_negative_ids(tmp_path):
    rng = np.random.default_rng(1)
    xyz, rgb, segments = box_room(rng, n=300)
    segments = segments.copy()
    segments[:10] = -1  # unassigned points form one extra segment
    out = tmp_path / "classes.h5"
    assert run_group([write_segment_scene(tmp_path, "r", xyz, rgb, segments)], out, num_classes=13) == 0
    import h5py

    with h5py.File(out) as f:
        pred = f["scenes/r/pred"][()]
        np.testing.assert_array_equal(f["scenes/r/segments"][()], segments)
    assert pred.min() >= 0 and pred.max() < 13 and len(pred) == len(xyz)


def test_bad_inputs(tmp_path, capsys):
    rng = np.random.default_rng(2)
    xyz, rgb, segments = box_room(rng, n=100)
    points, labels = write_segment_scene(tmp_path, "r", xyz, rgb, segments)
    _, short = write_segment_scene(tmp_path, "s", xyz[:10], rgb[:10], segments[:10])
    assert run_group([(points, short)], tmp_path / "c.h5") == 2
    assert "segment ids but" in capsys.readouterr().err
    assert run_group([(points, labels), (points, labels)], tmp_path / "c.h5") == 2
    assert "given twice" in capsys.readouterr().err
    argv = ["--points", str(points), "--points", str(points), "--point-labels", str(labels)]
    assert stage.main(argv + ["--classes", str(tmp_path / "c.h5"), "--model", str(tmp_path / "m.h5")]) == 2
    assert "pair per scene" in capsys.readouterr().err
    with pytest.raises(Exception, match="feature_weights"):
        GroupConfig(feature_weights={"nope": 1.0})


def test_segments_cut_by_the_seam_between_parts_are_named_as_one_unit(tmp_path, capsys):
    import h5py

    rng = np.random.default_rng(3)
    xyz, rgb, segments = box_room(rng)
    # the room cut at 1.5 m into a lower part (ids 0..4) and an upper part (ids 5..9), as partition and transfer
    # number them: every wall is two segments, one each side of the seam
    upper = xyz[:, 2] > 1.5
    segments = np.where(upper, segments + 5, segments).astype(np.int32)
    wall_x = np.isin(segments, [2, 7])
    for name, offsets in (("parts", [0, 5]), ("no_parts", None)):
        paths = write_segment_scene(tmp_path, name, xyz, rgb, segments, offsets)
        out = tmp_path / f"{name}.h5"
        assert run_group([paths], out, num_classes=3, method="descriptors", surfaces={"enabled": False}) == 0
        with h5py.File(out) as f:
            units = f[f"scenes/{name}/units"][()]
            np.testing.assert_array_equal(f[f"scenes/{name}/segments"][()], segments)  # the raw ids stay
        merged = len(np.unique(units[wall_x])) == 1
        assert merged == (offsets is not None), name
    assert "names no parts" in capsys.readouterr().err
    # with the merge off a scene without parts loses nothing, and nothing is said of it
    paths = write_segment_scene(tmp_path, "quiet", xyz, rgb, segments, None)
    assert run_group([paths], tmp_path / "quiet.h5", num_classes=3, method="descriptors", seams={"enabled": False}) == 0
    assert "names no parts" not in capsys.readouterr().err
    paths = write_segment_scene(tmp_path, "bad", xyz, rgb, segments, [0, 5])
    with h5py.File(paths[1], "r+") as f:
        f.attrs["parts"] = '{"p0": {"points": 3}}'
    assert run_group([paths], tmp_path / "bad.h5", num_classes=3, method="descriptors") == 2
    assert "no integer 'offset'" in capsys.readouterr().err


def test_context_columns_tell_identical_segments_by_their_surroundings():
    """Two identical white panels, one with a red box beside it: only the context columns differ."""
    rng = np.random.default_rng(4)
    def panel(x0):
        p = rng.uniform([x0, 1.0, 0.0], [x0 + 0.4, 1.0, 0.8], (400, 3))
        return p
    floor = rng.uniform([0, 0, 0], [6, 3, 0], (3000, 3))
    box = rng.uniform([1.05, 1.02, 0.0], [1.35, 1.3, 0.8], (400, 3))
    xyz = np.concatenate([floor, panel(1.0), panel(4.0), box])
    rgb = np.concatenate([np.full((3000, 3), 100), np.full((800, 3), 240), np.tile([220, 20, 20], (400, 1))])
    segments = np.repeat([0, 1, 2, 3], [3000, 400, 400, 400])
    config = GroupConfig(context_scales=[0.4])
    descriptors, sizes, groups = group_descriptors.segment_descriptors(xyz, rgb.astype(np.uint8), segments, config)
    context = np.array(groups) == "context"
    assert context.sum() == 2 * 5  # mean and std of height, |n_up| and Lab at one scale
    own = ~context & ~np.isin(groups, ["verticality", "normals"])  # normals differ slightly near the box
    np.testing.assert_allclose(descriptors[1, own], descriptors[2, own], atol=0.05)
    # the panel beside the red box sees red around it: its context colour (a*) is far from the other panel's
    assert np.abs(descriptors[1, context] - descriptors[2, context]).max() > 0.1
    # weight 0 builds no context columns at all
    _, _, groups_off = group_descriptors.segment_descriptors(xyz, rgb.astype(np.uint8), segments,
                                                 GroupConfig(feature_weights={"context": 0.0}))  # fmt: skip
    assert "context" not in groups_off

"""Tests of evaluate's fragmentation diagnostics (completeness, segments holding 90 %) on scenes built by hand."""

import json
import math

import numpy as np
import pytest

from pointgs_stages import evaluate
from pointgs_stages.io import write_h5

NAMES = ["floor", "wall", "chair", "sofa"]
FLOOR, WALL, CHAIR, IGNORE = 0, 1, 2, -1


def _block(gt, segment, pred, n):
    """n points of one class, one segment and one predicted class: three columns of length n."""
    return [np.full(n, gt), np.full(n, segment), np.full(n, pred)]


def _scene(*blocks):
    """(gt, segments, pred) of a scene made of ``(gt, segment, pred, n)`` blocks."""
    columns = [_block(*block) for block in blocks]
    return tuple(np.concatenate([c[i] for c in columns]).astype(np.int64) for i in range(3))


def hand_scenes():
    """Two scenes whose fragmentation is known exactly.

    Scene A: the floor's 1000 points lie in 4 segments of 400 / 300 / 200 / 100, sent to predicted classes 0, 1, 0, 0
    (700 / 300); the wall's 200 points are one segment in class 1; 50 ignored points share the floor's largest
    segment but go to class 1 (they must count nowhere); no chair.
    Scene B: the floor's 500 points lie in 2 segments of 250 sent to classes 1 and 2; the chair's 100 points are a
    segment of 60 plus 40 points without a segment, 90 of them in class 3 and 10 without a class; no wall.
    """
    a = _scene((FLOOR, 10, 0, 400), (FLOOR, 11, 1, 300), (FLOOR, 12, 0, 200), (FLOOR, 13, 0, 100),
               (WALL, 14, 1, 200), (IGNORE, 10, 1, 50))  # fmt: skip
    b = _scene((FLOOR, 0, 1, 250), (FLOOR, 1, 2, 250), (CHAIR, 2, 3, 60), (CHAIR, -1, 3, 30), (CHAIR, -1, -1, 10))
    gt = {"A": a[0], "B": b[0]}
    segments = {"A": a[1], "B": b[1]}
    pred = {"A": a[2], "B": b[2]}
    return gt, segments, pred


def test_floor_in_four_segments_and_two_classes():
    gt, segments, pred = hand_scenes()
    counts = evaluate.fragment_counts(gt["A"], segments["A"], len(NAMES))
    np.testing.assert_array_equal(counts["points"], [1000, 200, 0, 0])
    np.testing.assert_array_equal(counts["largest"], [400, 200, 0, 0])
    # 400 + 300 = 700 < 900; + 200 = 900: three segments
    np.testing.assert_array_equal(counts["cover"], [3, 1, 0, 0])
    by_class = evaluate.fragment_counts(gt["A"], pred["A"], len(NAMES))
    np.testing.assert_array_equal(by_class["largest"], [700, 200, 0, 0])


def test_hand_scenes_per_scene_and_dataset():
    gt, segments, pred = hand_scenes()
    dataset, per_scene = evaluate.fragmentation(gt, pred, segments, NAMES)
    floor_a = per_scene["A"]["per_class"]["floor"]
    assert floor_a == pytest.approx({"completeness": 70.0, "segments_for_90": 3, "largest_segment_share": 40.0,
                                     "points": 1000})  # fmt: skip
    assert per_scene["A"]["per_class"]["wall"] == pytest.approx(
        {"completeness": 100.0, "segments_for_90": 1, "largest_segment_share": 100.0, "points": 200}
    )
    # the chair is absent from scene A: no figure, not a zero
    chair_a = per_scene["A"]["per_class"]["chair"]
    assert chair_a["points"] == 0 and all(math.isnan(chair_a[k]) for k in ("completeness", "segments_for_90"))
    assert per_scene["B"]["per_class"]["floor"] == pytest.approx(
        {"completeness": 50.0, "segments_for_90": 2, "largest_segment_share": 50.0, "points": 500}
    )
    # chair of B: 90 of 100 in class 3; the segment of 60 and then one-point pieces: 60 + 30 reach 90
    assert per_scene["B"]["per_class"]["chair"] == pytest.approx(
        {"completeness": 90.0, "segments_for_90": 31, "largest_segment_share": 60.0, "points": 100}
    )
    floor = dataset["per_class"]["floor"]
    # weighted by points over the two scenes: (700 + 250) / 1500; pooled: class 0 holds 700 of all 1500 (class 1
    # holds 300 + 250); segments: the plain mean of 3 and 2; largest segment: (400 + 250) / 1500
    assert floor == pytest.approx({"completeness": 100 * 950 / 1500, "completeness_pooled": 100 * 700 / 1500,
                                   "segments_for_90": 2.5, "largest_segment_share": 100 * 650 / 1500,
                                   "points": 1500, "scenes": 2})  # fmt: skip
    assert dataset["per_class"]["wall"] == pytest.approx({"completeness": 100.0, "completeness_pooled": 100.0,
                                                          "segments_for_90": 1.0, "largest_segment_share": 100.0,
                                                          "points": 200, "scenes": 1})  # fmt: skip
    assert dataset["per_class"]["chair"]["segments_for_90"] == pytest.approx(31.0)
    sofa = dataset["per_class"]["sofa"]
    assert sofa["points"] == 0 and sofa["scenes"] == 0 and math.isnan(sofa["completeness"])
    assert dataset["mean_completeness"] == pytest.approx((100 * 950 / 1500 + 100.0 + 90.0) / 3)
    assert dataset["mean_completeness_pooled"] == pytest.approx((100 * 700 / 1500 + 100.0 + 90.0) / 3)


def test_one_predicted_class_per_room_is_whole_per_scene_but_not_pooled():
    # each room's floor is whole in one class, but a different one per room: per-scene completeness 100, pooled 50
    gt = {"A": np.zeros(100, np.int64), "B": np.zeros(100, np.int64)}
    pred = {"A": np.zeros(100, np.int64), "B": np.ones(100, np.int64)}
    dataset, _ = evaluate.fragmentation(gt, pred, None, ["floor"])
    floor = dataset["per_class"]["floor"]
    assert floor["completeness"] == pytest.approx(100.0) and floor["completeness_pooled"] == pytest.approx(50.0)
    # without segments the segment figures are unknown, not zero
    assert math.isnan(floor["segments_for_90"]) and math.isnan(floor["largest_segment_share"])


def test_completeness_weighted_by_points_not_by_scene():
    # a scene of 900 floor points at 90 % and one of 100 at 10 %: weighted by points (810 + 10) / 1000, not 50
    gt = {"big": np.zeros(900, np.int64), "small": np.zeros(100, np.int64)}
    pred = {"big": (np.arange(900) >= 810).astype(np.int64), "small": np.arange(100) % 10}
    dataset, per_scene = evaluate.fragmentation(gt, pred, None, ["floor"])
    assert per_scene["big"]["per_class"]["floor"]["completeness"] == pytest.approx(90.0)
    assert per_scene["small"]["per_class"]["floor"]["completeness"] == pytest.approx(10.0)
    assert dataset["per_class"]["floor"]["completeness"] == pytest.approx(82.0)


@pytest.mark.parametrize("size", [0, 1, 7, 200, 5000])
def test_fragment_counts_equal_the_loop_reference(size):
    rng = np.random.default_rng(size)
    for trial in range(6):
        num_classes = int(rng.integers(1, 6))
        gt = rng.integers(-1, num_classes, size)
        span = [3, 40, 10**6][trial % 3]  # few, many and sparse huge ids
        ids = rng.integers(0, span, size)
        ids[rng.random(size) < 0.15] = -1
        if trial == 5:
            ids[:] = -1  # nothing assigned: only one-point pieces
        for percent in (90, 50, 100, 1):
            fast = evaluate.fragment_counts(gt, ids, num_classes, percent)
            slow = evaluate.fragment_counts_reference(gt, ids, num_classes, percent)
            for key in ("points", "largest", "cover"):
                np.testing.assert_array_equal(fast[key], slow[key], err_msg=f"{key}, {percent} %, trial {trial}")


def test_fragment_counts_reference_on_the_hand_scene():
    gt, segments, _ = hand_scenes()
    slow = evaluate.fragment_counts_reference(gt["B"], segments["B"], len(NAMES))
    np.testing.assert_array_equal(slow["cover"], [2, 0, 31, 0])
    np.testing.assert_array_equal(slow["largest"], [250, 0, 60, 0])


def test_evaluate_dataset_and_cli_write_fragmentation(tmp_path):
    gt, segments, pred = hand_scenes()
    metrics, per_scene, *_ = evaluate.evaluate_dataset(gt, pred, NAMES, 4, segments)
    assert metrics["fragmentation"]["per_class"]["floor"]["segments_for_90"] == pytest.approx(2.5)
    assert per_scene["scenes"]["A"]["fragmentation"]["per_class"]["floor"]["completeness"] == pytest.approx(70.0)
    gts = []
    for scene in gt:
        path = tmp_path / scene / "gt.h5"
        labels = {"labels": gt[scene].astype(np.int32)}
        write_h5(path, "ingest_gt", labels, attrs={"class_names": NAMES, "scene": scene})
        gts += ["--gt", str(path)]
    datasets = {f"scenes/{s}/pred": pred[s].astype(np.int32) for s in gt}
    datasets.update({f"scenes/{s}/segments": segments[s].astype(np.int32) for s in gt})
    classes = write_h5(tmp_path / "classes.h5", "group", datasets, attrs={"scenes": list(gt), "num_classes": 4})
    out = tmp_path / "out"
    status = evaluate.main(["--classes", str(classes), *gts, "--metrics", str(out / "miou.json"), "--per-scene",
                            str(out / "per_scene.json"), "--confusion", str(out / "confusion.png")])  # fmt: skip
    assert status == 0
    written = json.loads((out / "miou.json").read_text())
    assert written["labelled"] is True
    fragmentation = written["fragmentation"]
    assert fragmentation["per_class"]["floor"] == {"completeness": 63.33, "completeness_pooled": 46.67,
                                                   "segments_for_90": 2.5, "largest_segment_share": 43.33,
                                                   "points": 1500, "scenes": 2}  # fmt: skip
    assert fragmentation["per_class"]["sofa"]["completeness"] is None
    # the scene spread reads the predictions only: classes 0, 2 and 3 lie in one scene, class 1 in both
    spread = written["scene_spread"]
    assert spread["classes_in_one_scene"] == 3 and spread["per_class"]["1"]["largest_scene_share"] == 68.75
    # beside the true classes' own: the floor in both scenes, the wall in A, the chair in B (ignored points left out)
    assert spread["ground_truth"]["classes_in_one_scene"] == 2
    scene_shares = (1200 / 1800, 600 / 1800)
    expected = math.exp(-sum(p * math.log(p) for p in scene_shares))
    assert spread["ground_truth"]["effective_scenes"] == pytest.approx(expected, abs=0.01)
    scenes = json.loads((out / "per_scene.json").read_text())["scenes"]
    assert scenes["B"]["fragmentation"]["per_class"]["chair"]["segments_for_90"] == 31
    assert scenes["B"]["fragmentation"]["per_class"]["wall"]["completeness"] is None

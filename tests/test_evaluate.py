"""Tests of the Hungarian-matched evaluation protocol (dataset level and per-scene variants) and its CLI."""

import itertools
import json
import math

import numpy as np
import pytest

from pointgs_stages import evaluate
from pointgs_stages.io import write_h5

NAMES3 = ["a", "b", "c"]


def _hand_example():
    """gt x pred histogram [[1, 2, 0], [0, 0, 2], [3, 1, 0]] (rows: classes a, b, c; columns: ids 0, 1, 2)."""
    gt = np.array([0, 0, 0, 1, 1, 2, 2, 2, 2])
    pred = np.array([1, 1, 0, 2, 2, 0, 0, 0, 1])
    return gt, pred


def test_hand_computed_example():
    gt, pred = _hand_example()
    hist = evaluate.confusion_histogram(gt, pred, 3, 3)
    np.testing.assert_array_equal(hist, [[1, 2, 0], [0, 0, 2], [3, 1, 0]])
    # Best one-to-one match: a<-1 (2 points), b<-2 (2), c<-0 (3): 7 of 9 points.
    np.testing.assert_array_equal(evaluate.hungarian_match(hist), [2, 0, 1])
    m = evaluate.metrics_from_histogram(hist, NAMES3)
    assert m["oacc"] == pytest.approx(7 / 9 * 100)
    # recalls 2/3, 2/2, 3/4
    assert m["macc"] == pytest.approx((2 / 3 + 1 + 3 / 4) / 3 * 100)
    # IoU a: tp 2, gt 3, pred(id 1) 3 -> 2/4; b: 2/(2+2-2) = 1; c: tp 3, gt 4, pred(id 0) 4 -> 3/5
    assert m["per_class_iou"] == pytest.approx({"a": 50.0, "b": 100.0, "c": 60.0})
    assert m["miou"] == pytest.approx((0.5 + 1.0 + 0.6) / 3 * 100)
    assert m["matching"] == {0: "c", 1: "a", 2: "b"}
    assert m["num_points"] == 9


def test_hungarian_matches_brute_force():
    rng = np.random.default_rng(3)
    for trial in range(20):
        classes, ids = 4, int(rng.integers(4, 7))
        hist = rng.integers(0, 50, size=(classes, ids))
        mapping = evaluate.hungarian_match(hist)
        matched = sum(hist[c, p] for p, c in enumerate(mapping) if c >= 0)
        best = max(sum(hist[c, p] for c, p in enumerate(perm)) for perm in itertools.permutations(range(ids), classes))
        assert matched == best
        assert sorted(c for c in mapping if c >= 0) == list(range(classes))


def test_permutation_invariance():
    rng = np.random.default_rng(0)
    gt = rng.integers(-1, 5, size=2000)
    pred = np.where(rng.random(2000) < 0.7, np.clip(gt, 0, None), rng.integers(0, 5, size=2000))
    names = list("abcde")
    reference = evaluate.evaluate_labels(gt, pred, names, 5)
    for _ in range(5):
        permutation = rng.permutation(5)
        relabelled = evaluate.evaluate_labels(gt, permutation[pred], names, 5)
        for key in ("miou", "oacc", "macc"):
            assert relabelled[key] == pytest.approx(reference[key])
        assert relabelled["per_class_iou"] == pytest.approx(reference["per_class_iou"])


def test_ignore_label_dropped_and_unassigned_counted_as_error():
    gt, pred = _hand_example()
    reference = evaluate.evaluate_labels(gt, pred, NAMES3, 3)
    with_ignored = evaluate.evaluate_labels(np.r_[gt, [-1] * 5], np.r_[pred, [0, 1, 2, 0, 1]], NAMES3, 3)
    assert with_ignored["num_points"] == 9
    for key in ("miou", "oacc", "macc"):
        assert with_ignored[key] == pytest.approx(reference[key])
    # one extra point of class c without a prediction: an error, c has 5 points now
    unassigned = evaluate.evaluate_labels(np.r_[gt, 2], np.r_[pred, -1], NAMES3, 3)
    assert unassigned["num_points"] == 10
    assert unassigned["oacc"] == pytest.approx(70.0)
    assert unassigned["per_class_iou"]["c"] == pytest.approx(3 / 6 * 100)


def test_rectangular_unmatched_ids_are_errors():
    gt = np.array([0, 0, 0, 1, 1, 1])
    pred = np.array([0, 0, 2, 1, 1, 2])
    m = evaluate.evaluate_labels(gt, pred, ["a", "b"], 3)
    assert m["matching"] == {0: "a", 1: "b"}
    assert m["oacc"] == pytest.approx(4 / 6 * 100)
    assert m["per_class_iou"] == pytest.approx({"a": 200 / 3, "b": 200 / 3})
    assert m["macc"] == pytest.approx(200 / 3)


def test_class_absent_from_ground_truth_is_excluded():
    gt = np.array([0, 0, 1, 1])
    pred = np.array([0, 2, 1, 1])
    m = evaluate.evaluate_labels(gt, pred, NAMES3, 3)
    assert math.isnan(m["per_class_iou"]["c"]) and math.isnan(m["per_class_acc"]["c"])
    assert m["num_classes_present"] == 2
    # a: tp 1, gt 2, pred 1 -> 1/2; b: 1; the point of id 2 stays an error of class a
    assert m["miou"] == pytest.approx(75.0)
    assert m["oacc"] == pytest.approx(75.0)
    assert m["macc"] == pytest.approx(75.0)


def test_drop_clutter():
    names = ["floor", "clutter", "wall"]
    gt = np.array([0, 1, 2, 2, 1, -1])
    dropped, kept = evaluate.drop_class(gt, names, "clutter")
    assert kept == ["floor", "wall"]
    np.testing.assert_array_equal(dropped, [0, -1, 1, 1, -1, -1])
    with pytest.raises(KeyError):
        evaluate.drop_class(gt, names, "beam")


def test_compact_ids():
    compact, count = evaluate.compact_ids(np.array([7, 3, 7, -1, 100]))
    np.testing.assert_array_equal(compact, [1, 0, 1, -1, 2])
    assert count == 3


def test_per_scene_variants():
    gt = {"A": np.array([0, 0, 1, 1]), "B": np.array([0, 0, 1, 1])}
    pred = {"A": np.array([0, 0, 1, 1]), "B": np.array([1, 1, 0, 0])}
    segments = {"A": np.array([5, 6, 7, 7]), "B": np.array([1, 1, 2, 2])}
    metrics, per_scene, hist, mapping = evaluate.evaluate_dataset(gt, pred, ["a", "b"], 2, segments)
    # dataset level: the two scenes' labellings contradict each other, one match gets half the points
    np.testing.assert_array_equal(hist, [[2, 2], [2, 2]])
    assert metrics["oacc"] == pytest.approx(50.0)
    # per scene on pred: both scenes are perfect once matched separately
    assert per_scene["scenes"]["A"]["pred"]["oacc"] == pytest.approx(100.0)
    assert per_scene["scenes"]["B"]["pred"]["miou"] == pytest.approx(100.0)
    assert metrics["per_scene_matched"]["pred"]["miou"] == pytest.approx(100.0)
    # per scene on segments: class a of scene A is split over two segments, only one is matched
    seg_a = per_scene["scenes"]["A"]["segments"]
    assert seg_a["num_pred"] == 3
    assert seg_a["oacc"] == pytest.approx(75.0)
    assert seg_a["per_class_iou"] == pytest.approx({"a": 50.0, "b": 100.0})
    assert per_scene["scenes"]["B"]["segments"]["oacc"] == pytest.approx(100.0)
    assert metrics["per_scene_matched"]["segments"]["oacc"] == pytest.approx(87.5)
    assert metrics["per_scene_matched"]["segments"]["miou"] == pytest.approx((75.0 + 100.0) / 2)
    assert per_scene["mean"]["num_scenes"] == 2
    # strict per scene: the dataset's one match (ties: identity) fits scene A and names scene B the wrong way round
    strict = {scene: per_scene["scenes"][scene]["pred_strict"]["oacc"] for scene in "AB"}
    assert sorted(strict.values()) == pytest.approx([0.0, 100.0])
    assert metrics["per_scene_miou"]["A"]["matched"] == metrics["per_scene_miou"]["B"]["matched"] == pytest.approx(100.0)
    assert {metrics["per_scene_miou"][scene]["strict"] for scene in "AB"} == {0.0, 100.0}


def test_per_scene_table_names_each_room():
    from pointgs_stages.report.metrics_table import per_scene_rows

    pointgs = {"per_scene_miou": {"r1": {"strict": 10.0, "matched": 40.0}, "r2": {"strict": 30.0, "matched": 35.0}}}
    baseline = {"per_scene_miou": {"r1": {"strict": 5.0, "matched": 20.0}}}
    rows = per_scene_rows((("PointGS", pointgs), ("baseline", baseline)), 1)
    assert rows[0] == ["scene", "PointGS strict", "PointGS matched per scene", "baseline strict",
                       "baseline matched per scene"]  # fmt: skip
    assert rows[1] == ["r1", "10.0", "40.0", "5.0", "20.0"]
    assert rows[2][:3] == ["r2", "30.0", "35.0"] and len(rows) == 3


def test_oracle_grouping_hand_example():
    # scene A: segment 5 holds {a, a, b} -> a; segment 6 holds {b} -> b; segment 9 only ignore points -> no class.
    # scene B: segment 0 holds {a, b} (a tie, goes to the lower id a); segment -1 is unassigned (an error).
    gt = {"A": np.array([0, 0, 1, 1, -1, -1]), "B": np.array([0, 1, 1])}
    segments = {"A": np.array([5, 5, 5, 6, 9, 9]), "B": np.array([0, 0, -1])}
    oracle = evaluate.oracle_grouping(gt, segments, ["a", "b"])
    # predictions: A -> [a, a, a, b], B -> [a, a, unassigned]; tp a = 3, tp b = 1 of 7 evaluated points
    assert oracle["oacc"] == pytest.approx(100 * 4 / 7)
    # IoU a = 3 / (3 gt + 5 pred - 3); IoU b = 1 / (4 gt + 1 pred - 1)
    assert oracle["per_class_iou"] == pytest.approx({"a": 60.0, "b": 25.0})
    assert oracle["macc"] == pytest.approx(100 * (3 / 3 + 1 / 4) / 2)
    assert oracle["segments_per_scene"] == pytest.approx((3 + 1) / 2)
    assert "ground truth" in oracle["diagnostic"]


def test_oracle_grouping_bounds_the_dataset_result():
    rng = np.random.default_rng(3)
    gt = {s: rng.integers(0, 4, 300) for s in "AB"}
    segments = {s: rng.integers(0, 25, 300) for s in "AB"}
    pred = {s: segments[s] % 4 for s in "AB"}
    metrics, *_ = evaluate.evaluate_dataset(gt, pred, list("abcd"), 4, segments)
    # a grouping maps each segment to one class, so it cannot get more points right than the majority vote
    assert metrics["oracle_grouping"]["oacc"] >= metrics["oacc"]
    # segments equal to the classes make the oracle perfect
    perfect = evaluate.oracle_grouping(gt, {s: gt[s] + 10 for s in gt}, list("abcd"))
    assert perfect["miou"] == pytest.approx(100.0) and perfect["oacc"] == pytest.approx(100.0)


# ------------------------------------------------------------------------------------------------------ CLI


def _write_gt(path, scene, labels, names):
    write_h5(path, "ingest_gt", {"labels": np.asarray(labels, np.int32)}, attrs={"class_names": names, "scene": scene})
    return path


def _write_classes(path, preds, segments, num_classes, stage="baseline"):
    datasets = {}
    for scene in preds:
        datasets[f"scenes/{scene}/pred"] = np.asarray(preds[scene], np.int32)
        datasets[f"scenes/{scene}/segments"] = np.asarray(segments[scene], np.int32)
    write_h5(path, stage, datasets, attrs={"scenes": list(preds), "num_classes": num_classes})
    return path


def _cli_files(tmp_path):
    names = ["ceiling", "floor", "wall", "clutter"]
    gt_a = _write_gt(tmp_path / "a" / "gt.h5", "room_a", [0, 0, 1, 1, 2, 3, -1], names)
    gt_b = _write_gt(tmp_path / "b" / "gt.h5", "room_b", [2, 2, 1, 3], names)
    classes = _write_classes(
        tmp_path / "classes.h5",
        {"room_a": [1, 1, 0, 0, 2, 3, 3], "room_b": [2, 2, 0, 1]},
        {"room_a": [0, 0, 1, 1, 2, 3, 3], "room_b": [4, 4, 5, 6]},
        4,
    )
    return gt_a, gt_b, classes


def _run_cli(tmp_path, gts, classes, config="{}"):
    out = tmp_path / "out"
    argv = ["--classes", str(classes)]
    for gt in gts:
        argv += ["--gt", str(gt)]
    argv += ["--metrics", str(out / "miou.json"), "--per-scene", str(out / "per_scene.json")]
    argv += ["--confusion", str(out / "confusion.png"), "--config", config]
    return evaluate.main(argv), out


@pytest.mark.slow
def test_cli_end_to_end(tmp_path):
    gt_a, gt_b, classes = _cli_files(tmp_path)
    status, out = _run_cli(tmp_path, [gt_a, gt_b], classes)
    assert status == 0
    metrics = json.loads((out / "miou.json").read_text())
    # pooled histogram over 10 evaluated points: ceiling {id1: 2}, floor {id0: 3}, wall {id2: 3},
    # clutter {id3: 1, id1: 1}; match 0->floor, 1->ceiling, 2->wall, 3->clutter: 9 of 10 (room_b's clutter point,
    # id 1, is the only error).
    assert metrics["oacc"] == pytest.approx(90.0)
    assert metrics["num_points"] == 10
    assert metrics["num_classes"] == 4
    assert set(metrics["per_class_iou"]) == {"ceiling", "floor", "wall", "clutter"}
    assert metrics["matching"] == {"0": "floor", "1": "ceiling", "2": "wall", "3": "clutter"}
    assert set(metrics["per_scene_matched"]) == {"num_scenes", "segments", "pred", "pred_strict"}
    # room_b's clutter point (id 1) is wrong under the dataset's match and right under the scene's own
    assert metrics["per_scene_miou"]["room_b"]["matched"] == pytest.approx(100.0)
    assert metrics["per_scene_miou"]["room_b"]["strict"] < 100.0
    # segments: room_a [0,0 | 1,1 | 2 | 3,3(ignore)] and room_b [4,4 | 5 | 6] are each pure: the oracle is perfect
    assert metrics["oracle_grouping"]["oacc"] == pytest.approx(100.0)
    assert metrics["oracle_grouping"]["segments_per_scene"] == pytest.approx(3.5)
    assert "Hungarian" in metrics["protocol"]
    per_scene = json.loads((out / "per_scene.json").read_text())
    assert set(per_scene["scenes"]) == {"room_a", "room_b"}
    assert per_scene["scenes"]["room_b"]["pred"]["oacc"] == pytest.approx(100.0)
    assert (out / "confusion.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_drop_clutter(tmp_path):
    gt_a, gt_b, classes = _cli_files(tmp_path)
    status, out = _run_cli(tmp_path, [gt_a, gt_b], classes, '{"drop_clutter": true}')
    assert status == 0
    metrics = json.loads((out / "miou.json").read_text())
    assert "clutter" not in metrics["per_class_iou"] and metrics["num_classes"] == 3
    # the two clutter points are ignored; the 8 left are all matched correctly (id 3 is unmatched, holds none)
    assert metrics["num_points"] == 8
    assert metrics["oacc"] == pytest.approx(100.0)
    status, _ = _run_cli(tmp_path, [gt_a], classes, '{"drop_clutter": true, "clutter_class": "beam"}')
    assert status == 2


def test_cli_length_mismatch_names_both_files(tmp_path, capsys):
    gt_a, _, classes = _cli_files(tmp_path)
    short = _write_gt(tmp_path / "c" / "gt.h5", "room_a", [0, 1, 2], ["ceiling", "floor", "wall", "clutter"])
    status, out = _run_cli(tmp_path, [short], classes)
    assert status == 2
    err = capsys.readouterr().err
    assert str(classes) in err and str(short) in err and "room_a" in err
    assert not (out / "miou.json").exists()


def test_cli_missing_scene(tmp_path, capsys):
    _, _, classes = _cli_files(tmp_path)
    other = _write_gt(tmp_path / "d" / "gt.h5", "room_z", [0, 1], ["ceiling", "floor", "wall", "clutter"])
    status, out = _run_cli(tmp_path, [other], classes)
    assert status == 2
    err = capsys.readouterr().err
    assert "room_z" in err and str(classes) in err
    assert not (out / "miou.json").exists()


def test_cli_refuses_other_stage_and_mismatched_class_lists(tmp_path, capsys):
    gt_a, _, classes = _cli_files(tmp_path)
    wrong = tmp_path / "wrong.h5"
    write_h5(wrong, "ingest", {"xyz": np.zeros((3, 3), np.float32)})
    assert _run_cli(tmp_path, [gt_a], wrong)[0] == 2
    other_names = _write_gt(tmp_path / "e" / "gt.h5", "room_b", [0, 1, 0, 1], ["x", "y"])
    assert _run_cli(tmp_path, [gt_a, other_names], classes)[0] == 2
    assert "class_names" in capsys.readouterr().err


def test_no_labelled_point_gives_nan_and_json_null(tmp_path):
    m = evaluate.evaluate_labels(np.full(3, -1), np.array([0, 1, 2]), NAMES3, 3)
    assert math.isnan(m["miou"]) and math.isnan(m["oacc"]) and m["num_points"] == 0
    evaluate.write_json(tmp_path / "m.json", m)
    assert json.loads((tmp_path / "m.json").read_text())["miou"] is None


def test_unlabelled_dataset_scores_nothing_and_says_so_once(tmp_path, capsys):
    names = ["ceiling", "floor", "wall", "clutter"]
    gts = [_write_gt(tmp_path / s / "gt.h5", s, [-1] * n, names) for s, n in (("scan_a", 5), ("scan_b", 3))]
    classes = _write_classes(
        tmp_path / "classes.h5", {"scan_a": [0, 0, 2, 2, -1], "scan_b": [2, 1, 1]},
        {"scan_a": [0, 0, 1, 1, 2], "scan_b": [0, 1, 1]}, 4, stage="group",
    )  # fmt: skip
    status, out = _run_cli(tmp_path, gts, classes)
    assert status == 0
    metrics = json.loads((out / "miou.json").read_text())
    assert metrics["labelled"] is False and metrics["scenes"] == ["scan_a", "scan_b"]
    assert metrics["points"] == 8 and metrics["num_pred"] == 4 and metrics["unassigned_points"] == 1
    # classes 0, 1, 2 hold points, class 3 none
    assert metrics["classes_predicted"] == 3
    assert metrics["points_per_class"] == {"0": 2, "1": 2, "2": 3, "3": 0}
    # no metric at all, so no null one
    assert not {"miou", "oacc", "macc", "per_class_iou", "matching", "fragmentation"} & set(metrics)

    def nulls(value):
        if isinstance(value, dict):
            return any(nulls(v) for v in value.values())
        return value is None

    per_scene = json.loads((out / "per_scene.json").read_text())
    spread = metrics.pop("scene_spread")
    assert not nulls(metrics) and not nulls(per_scene)
    # the scene spread needs no labels: class 0 lies in scan_a, class 1 in scan_b, class 2 in both, class 3 nowhere
    assert spread["classes_in_one_scene"] == 2 and spread["per_class"]["3"]["effective_scenes"] is None
    assert spread["per_class"]["2"]["largest_scene"] == "scan_a"
    assert per_scene["scenes"]["scan_b"] == {"points": 3, "classes_predicted": 2,
                                             "points_per_class": {"0": 0, "1": 2, "2": 1, "3": 0},
                                             "unassigned_points": 0}  # fmt: skip
    assert (out / "confusion.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = [line for line in capsys.readouterr().err.splitlines() if "pointgs.evaluate" in line]
    scored = [line for line in lines if "nothing to score" in line]
    assert len(scored) == 1 and "8 points" in scored[0]
    others = [line for line in lines if line not in scored]
    assert len(others) == 1 and "scene spread" in others[0]


def test_labelled_dataset_with_an_unlabelled_scene_still_warns_about_it(tmp_path, capsys):
    gt_a, _, classes = _cli_files(tmp_path)
    empty = _write_gt(tmp_path / "b" / "gt.h5", "room_b", [-1] * 4, ["ceiling", "floor", "wall", "clutter"])
    status, out = _run_cli(tmp_path, [gt_a, empty], classes)
    assert status == 0
    metrics = json.loads((out / "miou.json").read_text())
    assert metrics["labelled"] is True and metrics["num_points"] == 6
    err = capsys.readouterr().err
    assert "room_b has no labelled point" in err and "nothing to score" not in err

"""Regrouping a finished run in one process (pointgs_stages.report.regroup): its own figures again, and errors."""

from __future__ import annotations

import json
import math

import pytest

from pointgs_stages.errors import ConfigError, InputError
from pointgs_stages.report import regroup


def test_regroup_gives_the_runs_figures_again(tiny_run):
    """With the run's parameters and seed 0, the group stage and the baseline regrouped in-process score what the
    DAG's evaluate wrote (miou.json rounds to two decimals), and the oracle is miou.json's."""
    run_dir = tiny_run / "results" / "tiny"
    result = regroup.regroup(run_dir, [0], baseline=True, per_class=["floor", "wall"])
    for method, metrics_file in (("pointgs", run_dir / "miou.json"), ("baseline", run_dir / "baseline" / "miou.json")):
        written = json.loads(metrics_file.read_text())
        (row,) = result[method]["rows"]
        assert row["seed"] == 0
        for key in ("miou", "oacc", "macc"):
            assert round(row[key], 2) == pytest.approx(written[key], abs=0.006), (method, key)
        for name in ("floor", "wall"):
            assert round(row[name], 2) == pytest.approx(written["per_class_iou"][name], abs=0.006), (method, name)
        mean, std = result[method]["summary"]["miou"]
        assert mean == row["miou"] and math.isnan(std)  # one seed: no spread
    oracle = json.loads((run_dir / "miou.json").read_text())["oracle_grouping"]
    assert round(result["oracle"]["miou"], 2) == pytest.approx(oracle["miou"], abs=0.006)
    assert result["scenes"] == json.loads((run_dir / "miou.json").read_text())["scenes"]
    table = regroup.format_table(result, ["floor", "wall"])
    assert table.splitlines()[0].split() == ["method", "seed", "miou", "oacc", "macc", "floor", "wall"]
    assert [line.split()[0] for line in table.splitlines()[1:]] == ["pointgs"] * 2 + ["baseline"] * 2 + ["oracle"]
    assert "nan" not in table  # one seed: the mean row gives the mean alone


def test_regroup_overrides_reach_the_grouping(tiny_run):
    """An override changes what is grouped (the tiny run's few segments, not its whole surfaces), over two seeds."""
    run_dir = tiny_run / "results" / "tiny"
    learned = regroup.regroup(run_dir, [0])
    segments = regroup.regroup(run_dir, [0, 1], group_overrides={"surfaces": {"enabled": False}})
    assert [row["seed"] for row in segments["pointgs"]["rows"]] == [0, 1]
    assert segments["pointgs"]["rows"][0]["miou"] != learned["pointgs"]["rows"][0]["miou"]
    mean, std = segments["pointgs"]["summary"]["miou"]
    values = [row["miou"] for row in segments["pointgs"]["rows"]]
    assert mean == pytest.approx(sum(values) / 2) and std == pytest.approx(abs(values[0] - values[1]) / math.sqrt(2))


def test_regroup_refuses_what_the_run_does_not_hold(tiny_run, tmp_path, capsys):
    run_dir = tiny_run / "results" / "tiny"
    with pytest.raises(InputError, match="no scene 'nowhere'"):
        regroup.regroup(run_dir, [0], scenes=["nowhere"])
    with pytest.raises(InputError, match="--classes: no class 'lamp'"):
        regroup.regroup(run_dir, [0], per_class=["lamp"])
    with pytest.raises(ConfigError, match="group.learned.no_such_key"):
        regroup.regroup(run_dir, [0], group_overrides={"learned": {"no_such_key": 1}})
    assert regroup.main([str(tmp_path), "--seeds", "0"]) == 2
    assert "classes.h5: no such file" in capsys.readouterr().err
    assert regroup.main([str(run_dir), "--group", "[1]"]) == 2
    assert "--group must be a JSON object" in capsys.readouterr().err


def test_regroup_refuses_unlabelled_scenes(tiny_run, monkeypatch):
    """A run of unlabelled scans has nothing to score: one error, before any grouping."""
    from pointgs_stages.evaluate import stage as evaluate_stage

    real_read_gt = evaluate_stage.read_gt

    def unlabelled(path):
        scene, labels, names = real_read_gt(path)
        return scene, labels * 0 - 1, names

    monkeypatch.setattr(evaluate_stage, "read_gt", unlabelled)
    with pytest.raises(InputError, match="has a labelled point"):
        regroup.regroup(tiny_run / "results" / "tiny", [0])


def test_select_scenes_keeps_the_runs_order():
    listed = ["scene_b", "scene_a", "scene_c"]
    assert regroup.select_scenes(listed, None) == listed
    assert regroup.select_scenes(listed, ["scene_c", "scene_b"]) == ["scene_b", "scene_c"]
    with pytest.raises(InputError, match="no scene 'scene_d'"):
        regroup.select_scenes(listed, ["scene_a", "scene_d"])


def test_rooms_curve_regroups_nested_subsets_in_the_given_order(tiny_run, monkeypatch, capsys):
    """Each subset is regrouped on its own: the curve's row for a subset is regroup() on those scenes."""
    run_dir = tiny_run / "results" / "tiny"
    (scene,) = json.loads((run_dir / "miou.json").read_text())["scenes"]
    calls = []

    def fake_regroup(run_dir_, seeds, scenes, overrides, baseline, per_class):
        calls.append(list(scenes))
        summary = {key: (float(len(scenes)), 0.5) for key in regroup.METRICS}
        return {"scenes": sorted(scenes), "oracle": {key: 50.0 for key in regroup.METRICS},
                "pointgs": {"rows": [], "summary": summary}}  # fmt: skip

    # the run holds one scene: pretend it holds three, in the run's order c, a, b
    monkeypatch.setattr(regroup, "run_parameters", lambda path, stage: ({}, ["c", "a", "b"]))
    monkeypatch.setattr(regroup, "regroup", fake_regroup)
    curve = regroup.rooms_curve(run_dir, [3, 1, 2], [0], scenes=["b", "c", "a"])
    assert calls == [["b"], ["b", "c"], ["b", "c", "a"]]
    assert [row["size"] for row in curve] == [1, 2, 3] and curve[1]["scenes"] == ["b", "c"]
    table = regroup.format_curve(curve, [])
    assert table.splitlines()[1].split()[:4] == ["1", "1.00", "±", "0.50"]
    with pytest.raises(InputError, match="subset size 4 outside 1..3"):
        regroup.rooms_curve(run_dir, [4], [0])
    with pytest.raises(InputError, match="names a scene twice"):
        regroup.rooms_curve(run_dir, [1], [0], scenes=["a", "a"])
    monkeypatch.undo()
    assert regroup.main([str(run_dir), "--seeds", "0", "--curve", "1", "--scenes", scene]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[:2] == ["rooms", "pointgs"] and lines[1].split()[0] == "1"

"""Regrouping a finished run: the group stage (and the baseline) again on the run's cached segments, in one process.

A grouping setting is judged by its mean and spread over seeds, and the group stage is the only stage that the
setting changes, so its comparisons need not go through the DAG's files: this reads a run's ``points.h5``,
``point_labels.h5`` and ``gt.h5``, takes the group stage's own parameters from the run's ``classes.h5`` (dataset
overrides included) with the overrides given here on top, and scores :func:`~pointgs_stages.group.stage.
group_dataset` for every seed as ``evaluate`` does. With the run's parameters and its seed it gives the run's
``miou.json`` figures again (``tests/test_regroup.py``).

It can also group a subset of the run's scenes (``--scenes``): the ScanNet sample's three scans of one room and
one of another, taken as pairs of one scan of each room, are two rooms the grouping meets once each, as rooms it
has never seen are (docs/RESULTS.md). With ``--baseline`` the geometric baseline is regrouped beside it (its
parameters from the run's ``baseline/classes.h5``), and the oracle over the PointGS segments of the same scenes
is printed once::

    python -m pointgs_stages.report.regroup results/scannet_sample --seeds 0 1 2 --baseline \\
        --scenes scene0000_00 scene0451_01 --group '{"learned": {"input_weight": 0.5}}' --classes floor wall

With ``--curve 2 4 6 8 10`` it gives the rooms curve: the same on nested subsets of the scenes (the first 2, 4, ...
in the order of ``--scenes``, or the run's), one row per subset, so that a grouping whose figure falls as rooms are
added shows it (docs/RESULTS.md, "Ten rooms").
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pointgs_stages.cli import config_from_dict, set_threads
from pointgs_stages.errors import ConfigError, InputError, PointGSError
from pointgs_stages.evaluate.metrics import evaluate_dataset, oracle_grouping
from pointgs_stages.evaluate.stage import EvaluateConfig, drop_clutter, read_ground_truth
from pointgs_stages.io import read_h5
from pointgs_stages.io.points import read_points
from pointgs_stages.pipeline.variants import deep_merge

#: The figures of every row, in print order (per-class IoUs of ``--classes`` follow them).
METRICS = ("miou", "oacc", "macc")


def run_parameters(classes: Path, stage: str) -> tuple[dict[str, Any], list[str]]:
    """The parameters a run's stage wrote into its ``classes.h5``, and the scenes it grouped, in order."""
    if not classes.is_file():
        raise InputError(f"{classes}: no such file (is the run finished? its group stage writes it)")
    _, attrs = read_h5(classes, stage, [])
    params = attrs.get("params")
    if not isinstance(params, dict):
        raise InputError(f"{classes}: attribute 'params' is missing or not a JSON object")
    return params, [str(s) for s in attrs.get("scenes", [])]


def select_scenes(listed: Sequence[str], wanted: Sequence[str] | None) -> list[str]:
    """``wanted`` in the run's order (all of ``listed`` when None); a scene the run does not hold is refused."""
    if not wanted:
        return list(listed)
    unknown = sorted(set(wanted) - set(listed))
    if unknown:
        raise InputError(f"--scenes: the run holds no scene {unknown[0]!r}; it holds {list(listed)}")
    wanted = set(wanted)
    return [scene for scene in listed if scene in wanted]


def scene_files(run_dir: Path, scenes: Sequence[str]) -> dict[str, dict[str, Path]]:
    """``points``, ``point_labels`` and ``gt`` of every scene; a missing file is refused by name."""
    files = {}
    for scene in scenes:
        paths = {name: run_dir / scene / f"{name}.h5" for name in ("points", "point_labels", "gt")}
        for path in paths.values():
            if not path.is_file():
                raise InputError(f"{path}: no such file (regrouping needs the run's transfer and ingest outputs)")
        files[scene] = paths
    return files


def score(gt_by_scene: dict[str, np.ndarray], pred_by_scene: dict[str, np.ndarray], class_names: list[str],
          num_pred: int, per_class: Sequence[str]) -> dict[str, float]:  # fmt: skip
    """mIoU, oAcc, mAcc and the IoU of each class of ``per_class`` (the dataset-level match of ``evaluate``)."""
    metrics = evaluate_dataset(gt_by_scene, pred_by_scene, class_names, num_pred)[0]
    return {**{key: metrics[key] for key in METRICS}, **{name: metrics["per_class_iou"][name] for name in per_class}}


def summary(rows: Sequence[dict[str, float]], keys: Sequence[str]) -> dict[str, tuple[float, float]]:
    """``key -> (mean, sample std)`` over the rows (std NaN for one row)."""
    out = {}
    for key in keys:
        values = np.array([row[key] for row in rows], np.float64)
        out[key] = (float(np.mean(values)), float(np.std(values, ddof=1)) if len(values) > 1 else math.nan)
    return out


def regroup(
    run_dir: Path, seeds: Sequence[int], scenes: Sequence[str] | None = None, group_overrides: dict | None = None,
    baseline: bool = False, per_class: Sequence[str] = (),
) -> dict[str, Any]:  # fmt: skip
    """Regroups a run's cached segments for every seed and scores them.

    Args:
        run_dir: the run's dataset folder (``results/<dataset>``, or a variant's).
        seeds: group (and baseline) seeds.
        scenes: the scenes to group (None: all the run grouped).
        group_overrides: group parameters over the run's own (as in ``config.yaml``'s ``group:``).
        baseline: also regroup the geometric baseline (its parameters from ``baseline/classes.h5``).
        per_class: classes whose IoU each row also gives.

    Returns:
        ``scenes``, ``oracle`` (the oracle over the PointGS segments of these scenes) and per method
        (``pointgs``, ``baseline``) its ``rows`` (one per seed, with ``seed``) and ``summary`` (mean, std).
    """
    from pointgs_stages.baseline import BaselineConfig, segment_dataset
    from pointgs_stages.group.config import GroupConfig
    from pointgs_stages.group.stage import group_dataset, read_scenes

    group_params, listed = run_parameters(run_dir / "classes.h5", "group")
    chosen = select_scenes(listed, scenes)
    files = scene_files(run_dir, chosen)
    metrics_file = run_dir / "miou.json"
    evaluate_params = json.loads(metrics_file.read_text()).get("config", {}) if metrics_file.is_file() else {}
    gt_by_file, class_names, _ = read_ground_truth([files[scene]["gt"] for scene in chosen])
    # keyed by the run's scene folders in the run's order, as the predictions and segments below are
    gt_by_scene = dict(zip(chosen, gt_by_file.values()))
    gt_by_scene, class_names = drop_clutter(
        gt_by_scene, class_names, config_from_dict(EvaluateConfig, evaluate_params, "evaluate")
    )
    if not any((labels >= 0).any() for labels in gt_by_scene.values()):
        raise InputError(f"{run_dir}: no scene of {chosen} has a labelled point (unlabelled gt.h5): nothing to score")
    unknown = sorted(set(per_class) - set(class_names))
    if unknown:
        raise InputError(f"--classes: no class {unknown[0]!r} among {class_names}")
    group_params = deep_merge(group_params, group_overrides)
    methods: dict[str, Any] = {"pointgs": {"rows": []}}
    points = [files[scene]["points"] for scene in chosen]
    labels = [files[scene]["point_labels"] for scene in chosen]
    raw_segments: list[np.ndarray] = []  # the PointGS segments, as read_scenes reads them (kept once, for the oracle)
    for seed in seeds:
        config = config_from_dict(GroupConfig, {**group_params, "seed": seed}, "group")
        read_segments: list[np.ndarray] = []
        preds = group_dataset(read_scenes(points, labels, [], read_segments, warn_without_parts=False), config)[0]
        raw_segments = raw_segments or read_segments
        row = score(gt_by_scene, dict(zip(chosen, preds)), class_names, config.num_classes, per_class)
        methods["pointgs"]["rows"].append({"seed": seed, **row})
    if baseline:
        baseline_params, _ = run_parameters(run_dir / "baseline" / "classes.h5", "baseline")
        methods["baseline"] = {"rows": []}
        for seed in seeds:
            config = config_from_dict(BaselineConfig, {**baseline_params, "seed": seed}, "baseline")
            results = segment_dataset((read_points(path)[1:] for path in points), config)[0]
            preds = {scene: pred for scene, (pred, _) in zip(chosen, results)}
            row = score(gt_by_scene, preds, class_names, config.num_classes, per_class)
            methods["baseline"]["rows"].append({"seed": seed, **row})
    keys = [*METRICS, *per_class]
    for method in methods.values():
        method["summary"] = summary(method["rows"], keys)
    oracle = oracle_grouping(gt_by_scene, dict(zip(chosen, raw_segments)), class_names)
    return {
        "scenes": chosen,
        "oracle": {**{key: oracle[key] for key in METRICS}, **{n: oracle["per_class_iou"][n] for n in per_class}},
        **methods,
    }


def rooms_curve(
    run_dir: Path, sizes: Sequence[int], seeds: Sequence[int], scenes: Sequence[str] | None = None,
    group_overrides: dict | None = None, baseline: bool = False, per_class: Sequence[str] = (),
) -> list[dict[str, Any]]:  # fmt: skip
    """:func:`regroup` on nested subsets: the first ``n`` scenes for each ``n`` of ``sizes``.

    The order is ``scenes`` as given (the run's own order when None), so each subset holds the one before it: a
    grouping whose classes hold as rooms are added keeps its figure from one subset to the next.

    Returns:
        One :func:`regroup` result per size, with ``size``.
    """
    _, listed = run_parameters(run_dir / "classes.h5", "group")
    order = list(scenes) if scenes else list(listed)
    select_scenes(listed, order)  # refuses an unknown scene by name
    if len(set(order)) != len(order):
        raise InputError(f"--scenes names a scene twice: {order}")
    bad = [n for n in sizes if not 1 <= n <= len(order)]
    if bad:
        raise InputError(f"--curve: subset size {bad[0]} outside 1..{len(order)} (the scenes in the curve's order)")
    results = []
    for size in sorted(set(sizes)):
        result = regroup(run_dir, seeds, order[:size], group_overrides, baseline, per_class)
        result["scenes"] = order[:size]  # the curve's order, not the run's
        results.append({"size": size, **result})
    return results


def format_curve(results: Sequence[dict[str, Any]], per_class: Sequence[str]) -> str:
    """One row per subset: its size, each method's mean ± std of every figure, and the oracle."""
    keys = [*METRICS, *per_class]
    methods = [method for method in ("pointgs", "baseline") if method in results[0]]
    header = "rooms  " + "".join(f"{f'{m} {k}':>20}" for m in methods for k in keys)
    lines = [header + "".join(f"{f'oracle {k}':>16}" for k in keys)]
    for result in results:
        cells = []
        for method in methods:
            for key in keys:
                mean, std = result[method]["summary"][key]
                cells.append(f"{f'{mean:.2f}' + ('' if math.isnan(std) else f' ± {std:.2f}'):>20}")
        oracle = "".join(f"{result['oracle'][k]:>16.2f}" for k in keys)
        lines.append(f"{result['size']:>5}  " + "".join(cells) + oracle)
    return "\n".join(lines)


def format_table(result: dict[str, Any], per_class: Sequence[str]) -> str:
    """The rows, each method's mean ± std and the oracle as a plain-text table."""
    keys = [*METRICS, *per_class]
    lines = ["method    seed  " + "".join(f"{key:>16}" for key in keys)]
    for method in ("pointgs", "baseline"):
        if method not in result:
            continue
        for row in result[method]["rows"]:
            lines.append(f"{method:<9} {row['seed']:>4}  " + "".join(f"{row[k]:>16.2f}" for k in keys))
        spreads = (result[method]["summary"][key] for key in keys)
        # one seed has no spread: its mean alone
        cells = "".join(f"{f'{mean:.2f}' + ('' if math.isnan(std) else f' ± {std:.2f}'):>16}" for mean, std in spreads)
        lines.append(f"{method:<9} {'mean':>4}  " + cells)
    lines.append(f"{'oracle':<9} {'':>4}  " + "".join(f"{result['oracle'][k]:>16.2f}" for k in keys))
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m pointgs_stages.report.regroup RUN_DIR --seeds ...``: prints the table (or JSON with ``--json``)."""
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("run_dir", type=Path, help="a finished run's dataset folder, e.g. results/scannet_sample")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="group (and baseline) seeds")
    parser.add_argument("--scenes", nargs="+", help="group these of the run's scenes only (with --curve: in this order)")
    parser.add_argument("--curve", type=int, nargs="+", metavar="N",
                        help="the rooms curve: group the first N scenes for each N (nested subsets)")
    parser.add_argument("--group", default="{}", help="JSON of group parameters over the run's own")
    parser.add_argument("--baseline", action="store_true", help="regroup the geometric baseline beside it")
    parser.add_argument("--classes", nargs="*", default=[], help="classes whose IoU to print")
    parser.add_argument("--threads", type=int, default=2, help="threads (2, as the workflow's group rule)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    args = parser.parse_args(argv)
    try:
        try:
            overrides = json.loads(args.group)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"--group is not JSON: {exc}") from None
        if not isinstance(overrides, dict):
            raise ConfigError(f"--group must be a JSON object of group parameters, got {args.group!r}")
        set_threads(args.threads)
        if args.curve:
            curve = rooms_curve(args.run_dir, args.curve, args.seeds, args.scenes, overrides, args.baseline,
                                args.classes)  # fmt: skip
            print(json.dumps(curve, indent=1) if args.json else format_curve(curve, args.classes))
            return 0
        result = regroup(args.run_dir, args.seeds, args.scenes, overrides, args.baseline, args.classes)
    except PointGSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=1) if args.json else format_table(result, args.classes))
    return 0

if __name__ == "__main__":
    from pointgs_stages.cli import exit_process

    exit_process(main())

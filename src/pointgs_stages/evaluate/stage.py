"""The evaluate stage: ``classes.h5`` and every scene's ``gt.h5`` in; ``miou.json``, ``per_scene.json`` and the
confusion PNG out (or, without any label, the predicted classes' sizes and their bar chart)."""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from pointgs_stages import numerics
from pointgs_stages.cli import config_to_dict, run_stage
from pointgs_stages.errors import ConfigError, InputError
from pointgs_stages.evaluate.metrics import drop_class, evaluate_dataset, matched_histogram
from pointgs_stages.evaluate.scene_spread import ONE_SCENE_PERCENT, SPREAD_KEYS, scene_spread
from pointgs_stages.io import atomic_path
from pointgs_stages.io.labels import read_classes, read_gt

log = logging.getLogger("pointgs.evaluate")


PROTOCOL = (
    "GrowSP/LogoSP unsupervised protocol: one confusion histogram over all evaluated points of all scenes "
    "(ignore label -1 dropped), one Hungarian match maximising matched points (one-to-one; unmatched predicted "
    "ids count as errors), oAcc = matched/all, mAcc = mean per-class recall, mIoU = nanmean of per-class IoU "
    "(classes without ground-truth points are NaN and excluded)."
)


@dataclass
class EvaluateConfig:
    """Parameters of the evaluation.

    Attributes:
        drop_clutter: evaluate without the class named ``clutter_class``: its points become the ignore label and
            the remaining classes are renumbered (12 S3DIS classes, as GrowSP and LogoSP report).
        clutter_class: the name of the class dropped by ``drop_clutter``.
    """

    drop_clutter: bool = False
    clutter_class: str = "clutter"


def unlabelled_summary(pred_by_scene: dict[str, np.ndarray], num_pred: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """What ``miou.json`` and ``per_scene.json`` hold for data without any ground truth: no metric, the classes' sizes.

    Args:
        pred_by_scene: scene -> predicted class per point, negative = none. {scene: [N_s] int}.
        num_pred: number of predicted classes K.

    Returns:
        ``(dataset, per_scene)``: ``{"labelled": False, "note", "scenes", "points", "num_pred",
        "classes_predicted", "points_per_class", "unassigned_points"}`` (``classes_predicted``: the predicted classes
        holding at least one point; ``points_per_class``: predicted id -> points, all K ids) and ``{"labelled":
        False, "scenes": {scene: {"points", "classes_predicted", "points_per_class", "unassigned_points"}}}``.
    """

    def sizes(pred: np.ndarray) -> dict[str, Any]:
        pred = np.asarray(pred).reshape(-1)
        counts = np.bincount(pred[pred >= 0], minlength=num_pred)
        return {
            "points": int(pred.size),
            "classes_predicted": int((counts > 0).sum()),
            "points_per_class": {str(k): int(n) for k, n in enumerate(counts)},
            "unassigned_points": int((pred < 0).sum()),
        }

    scenes = sorted(pred_by_scene)
    everything = sizes(np.concatenate([np.asarray(pred_by_scene[s]).reshape(-1) for s in scenes] or [np.zeros(0, int)]))
    dataset = {
        "labelled": False,
        "note": "no scene has ground-truth labels: nothing to score (no mIoU, oAcc or mAcc)",
        "scenes": scenes,
        "num_pred": int(num_pred),
        **everything,
    }
    return dataset, {"labelled": False, "scenes": {scene: sizes(pred_by_scene[scene]) for scene in scenes}}


def log_scene_spread(spread: dict[str, Any], num_pred: int) -> None:
    """One log line of :func:`pointgs_stages.evaluate.scene_spread.scene_spread`'s summary."""
    if spread["mean_effective_scenes"] is None:
        return
    in_one = spread["classes_in_one_scene"]
    log.info("scene spread (needs no ground truth): %s of %d classes hold >= %d %% of their points in one scene; "
             "%.2f effective scenes per class, of the data's %.2f", "-" if in_one is None else in_one, num_pred,
             ONE_SCENE_PERCENT, spread["mean_effective_scenes"], spread["effective_scenes"])  # fmt: skip


def plot_class_sizes(path: Path, points_per_class: dict[str, int], title: str) -> None:
    """Writes a bar chart of the points per predicted class as a PNG (atomically): the picture of unlabelled data.

    Args:
        path: destination ``.png``.
        points_per_class: predicted id (string) -> points. {K}.
        title: figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ids = list(points_per_class)
    counts = np.array([points_per_class[k] for k in ids], np.float64)
    total = counts.sum()
    fig, ax = plt.subplots(figsize=(0.35 * max(len(ids), 8) + 2.0, 3.6))
    ax.bar(range(len(ids)), counts / total * 100 if total > 0 else counts, color="#4c72b0")
    ax.set_xticks(range(len(ids)), ids, fontsize=7)
    ax.set_xlabel("predicted class")
    ax.set_ylabel("points (%)")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)


def plot_confusion(path: Path, hist: np.ndarray, mapping: np.ndarray, class_names: Sequence[str], title: str) -> None:
    """Writes the row-normalised confusion matrix in the matched order as a PNG (atomically).

    Rows are ground-truth classes, columns the predicted ids renamed to their matched classes in the same order,
    plus an ``unmatched`` column when some predicted ids have no class.

    Args:
        path: destination ``.png``.
        hist: classes x predicted ids. [C, P].
        mapping: class per predicted id, -1 unmatched. [P].
        class_names: class names. [C].
        title: figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    merged = matched_histogram(hist, mapping).astype(np.float64)
    columns = list(class_names)
    if not merged[:, -1].any() and not (mapping < 0).any():
        merged = merged[:, :-1]
    else:
        columns.append("unmatched")
    rows = merged.sum(axis=1, keepdims=True)
    normalised = np.divide(merged, rows, out=np.zeros_like(merged), where=rows > 0)
    size = 0.45 * max(len(columns), 6) + 2.5
    fig, ax = plt.subplots(figsize=(size, size * 0.9))
    image = ax.imshow(normalised, cmap="Blues", vmin=0.0, vmax=1.0)
    ax.set_xticks(range(len(columns)), columns, rotation=60, ha="right")
    ax.set_yticks(range(len(class_names)), [f"{n} ({int(r)})" for n, r in zip(class_names, rows[:, 0])])
    ax.set_xlabel("prediction (matched class)")
    ax.set_ylabel("ground truth (points)")
    for i in range(normalised.shape[0]):
        for j in range(normalised.shape[1]):
            if normalised[i, j] >= 0.005:
                colour = "white" if normalised[i, j] > 0.5 else "black"
                ax.text(j, i, f"{normalised[i, j] * 100:.0f}", ha="center", va="center", fontsize=7, color=colour)
    ax.set_title(title, fontsize=9)
    fig.colorbar(image, ax=ax, fraction=0.046, pad=0.04)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------------------------
# artifacts


def read_ground_truth(gt: Sequence[Path]) -> tuple[dict[str, np.ndarray], list[str], dict[str, Path]]:
    """Reads every ``gt.h5``: ``(scene -> labels [N_s], class_names, scene -> its file)``; a scene given twice or
    class names that differ from the first file's are refused, naming the file."""
    gt_by_scene: dict[str, np.ndarray] = {}
    class_names: list[str] | None = None
    source: dict[str, Path] = {}
    for path in gt:
        scene, labels, names = read_gt(path)
        if scene in gt_by_scene:
            raise InputError(f"{path}: scene {scene!r} given twice (also in {source[scene]})")
        if class_names is None:
            class_names = names
        elif names != class_names:
            raise InputError(f"{path}: class_names {names} differ from those of {gt[0]}: {class_names}")
        gt_by_scene[scene], source[scene] = labels, path
    assert class_names is not None
    return gt_by_scene, class_names, source


def drop_clutter(
    gt_by_scene: dict[str, np.ndarray], class_names: list[str], config: EvaluateConfig
) -> tuple[dict[str, np.ndarray], list[str]]:
    """The labels and class names as scored: with ``config.drop_clutter``, class ``config.clutter_class`` turned
    into the ignore label in every scene (:func:`drop_class`); otherwise as given."""
    if not config.drop_clutter:
        return gt_by_scene, class_names
    if config.clutter_class not in class_names:
        raise ConfigError(
            f"config key evaluate.drop_clutter: no class {config.clutter_class!r} among {class_names} "
            "(set evaluate.clutter_class)"
        )
    dropped, names_kept = {}, class_names
    for scene, labels in gt_by_scene.items():
        dropped[scene], names_kept = drop_class(labels, class_names, config.clutter_class)
    return dropped, names_kept


def _json_ready(value: Any) -> Any:
    """Rounds floats to 2 decimals and turns NaN into null, recursively."""
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return None if not math.isfinite(float(value)) else round(float(value), 2)
    if isinstance(value, np.integer):
        return int(value)
    return value


def write_json(path: Path, value: Any) -> None:
    """Writes ``value`` as indented JSON, atomically (NaN -> null, floats to 2 decimals)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(_json_ready(value), indent=2) + "\n")


def run(
    config: EvaluateConfig,
    threads: int,
    classes: Path,
    gt: list[Path],
    metrics: Path,
    per_scene: Path,
    confusion: Path,
) -> dict[str, Any]:
    """Scores dataset-level classes (and per-scene segments) against the ground truth with Hungarian matching.

    Without any labelled point in any scene it scores nothing: it logs one line saying so and writes the
    predicted classes' sizes (:func:`unlabelled_summary`) and their bar chart in place of the metrics and the
    confusion matrix, so the workflow's outputs exist.
    """
    start = time.perf_counter()
    if not gt:
        raise InputError("no --gt file given")
    gt_by_scene, class_names, source = read_ground_truth(gt)
    labelled = {scene: bool((labels >= 0).any()) for scene, labels in gt_by_scene.items()}
    if any(labelled.values()):
        for scene in sorted(s for s, has in labelled.items() if not has):
            log.warning("%s: scene %s has no labelled point (has_labels false?); it adds nothing", source[scene], scene)
    pred_by_scene, segments_by_scene, num_pred = read_classes(classes, list(gt_by_scene))
    for scene, labels in gt_by_scene.items():
        for what, table in (("pred", pred_by_scene), ("segments", segments_by_scene)):
            if scene in table and table[scene].size != labels.size:
                raise InputError(
                    f"scene {scene!r}: {classes} scenes/{scene}/{what} has {table[scene].size} points but "
                    f"{source[scene]} has {labels.size} labels"
                )
        if pred_by_scene[scene].size and pred_by_scene[scene].max() >= num_pred:
            raise InputError(
                f"{classes}: scenes/{scene}/pred holds id {int(pred_by_scene[scene].max())} >= num_classes {num_pred}"
            )
    spread_over_scenes = scene_spread(pred_by_scene, num_pred)
    log_scene_spread(spread_over_scenes, num_pred)
    if not any(labelled.values()):
        result, per_scene_result = unlabelled_summary(pred_by_scene, num_pred)
        result["scene_spread"] = spread_over_scenes
        result["config"] = config_to_dict(config)
        result["numerics"] = numerics.STATE.describe()
        write_json(metrics, result)
        write_json(per_scene, per_scene_result)
        plot_class_sizes(confusion, result["points_per_class"], f"{len(gt_by_scene)} scene(s), {result['points']} "
                         "points, no labels: points per predicted class")  # fmt: skip
        log.info(
            "%d scene(s), %d points, no ground-truth labels (gt.h5 has_labels false): nothing to score; %d of %d "
            "predicted classes hold points; %s lists their sizes; %.1f s", len(gt_by_scene), result["points"],
            result["classes_predicted"], num_pred, metrics, time.perf_counter() - start,
        )  # fmt: skip
        return result
    gt_by_scene, class_names = drop_clutter(gt_by_scene, class_names, config)
    have_segments = len(segments_by_scene) == len(gt_by_scene)
    if segments_by_scene and not have_segments:
        log.warning("%s: some scenes lack 'segments'; the per-scene segment match is skipped", classes)
    result, per_scene_result, hist, mapping = evaluate_dataset(
        gt_by_scene, pred_by_scene, class_names, num_pred, segments_by_scene if have_segments else None
    )
    result = {"labelled": True, **result}
    per_scene_result = {"labelled": True, **per_scene_result}
    result["protocol"] = PROTOCOL + (f" Class {config.clutter_class!r} ignored." if config.drop_clutter else "")
    result["scenes"] = sorted(gt_by_scene)
    # the true classes' own spread is what a grouping that names things, not rooms, would come near
    truth = scene_spread(gt_by_scene, len(class_names))
    result["scene_spread"] = {**spread_over_scenes, "ground_truth": {key: truth[key] for key in SPREAD_KEYS}}
    result["config"] = config_to_dict(config)
    result["numerics"] = numerics.STATE.describe()
    write_json(metrics, result)
    write_json(per_scene, per_scene_result)
    title = (
        f"{len(gt_by_scene)} scene(s), {result['num_points']} points: mIoU {result['miou']:.1f}  "
        f"oAcc {result['oacc']:.1f}  mAcc {result['macc']:.1f}"
    )
    plot_confusion(confusion, hist, mapping, class_names, title)
    psm = result["per_scene_matched"]
    if "oracle_grouping" in result:
        oracle = result["oracle_grouping"]
        log.info("oracle grouping (diagnostic, reads the ground truth; %.1f segments per scene): mIoU %.2f oAcc %.2f "
                 "mAcc %.2f", oracle["segments_per_scene"], oracle["miou"], oracle["oacc"], oracle["macc"])  # fmt: skip
    spread = result["fragmentation"]
    log.info("fragmentation (diagnostic, reads the ground truth): mean completeness %.1f (pooled %.1f)",
             spread["mean_completeness"], spread["mean_completeness_pooled"])  # fmt: skip
    log.info(
        "%d scenes, %d points, %d classes (%d present), %d predicted ids: mIoU %.2f oAcc %.2f mAcc %.2f; "
        "per-scene matched: segments %s, pred %s; %.1f s",
        len(gt_by_scene), result["num_points"], len(class_names), result["num_classes_present"], num_pred,
        result["miou"], result["oacc"], result["macc"], psm.get("segments"), psm.get("pred"),
        time.perf_counter() - start,
    )  # fmt: skip
    return result


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m pointgs_stages.evaluate``."""
    return run_stage(
        "evaluate",
        run,
        EvaluateConfig,
        inputs=["classes", "gt"],
        outputs=["metrics", "per_scene", "confusion"],
        multi=["gt"],
        argv=argv,
    )

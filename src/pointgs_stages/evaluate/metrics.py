"""The Hungarian-matched protocol: confusion histograms, the match, the metrics, the oracle grouping and the
dataset-level evaluation with its per-scene variants (see :mod:`pointgs_stages.evaluate`)."""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from pointgs_stages.evaluate.fragments import fragmentation


def confusion_histogram(gt: np.ndarray, pred: np.ndarray, num_classes: int, num_pred: int) -> np.ndarray:
    """Counts ground-truth class x predicted id pairs.

    Args:
        gt: ground-truth class per point, -1 (or any negative value) = ignore; points with it are dropped. [N].
        pred: predicted id per point, in ``0..num_pred-1``; negative = unassigned (counted in no column, so the
            point is an error of its true class). [N].
        num_classes: number of ground-truth classes C.
        num_pred: number of predicted ids P.

    Returns:
        ``hist[c, p]``: number of points of class c with predicted id p. [C, P] int64. Unassigned points are not
        in it; :func:`metrics_from_histogram` takes their per-class count separately (see
        :func:`unassigned_per_class`).

    Raises:
        ValueError: lengths differ, or a label/id is out of range.
    """
    gt = np.asarray(gt).reshape(-1)
    pred = np.asarray(pred).reshape(-1)
    if gt.shape != pred.shape:
        raise ValueError(f"ground truth has {gt.size} points, prediction {pred.size}")
    keep = (gt >= 0) & (pred >= 0)
    gt, pred = gt[keep].astype(np.int64), pred[keep].astype(np.int64)
    if gt.size and gt.max() >= num_classes:
        raise ValueError(f"ground-truth label {int(gt.max())} out of range for {num_classes} classes")
    if pred.size and pred.max() >= num_pred:
        raise ValueError(f"predicted id {int(pred.max())} out of range for {num_pred} predicted ids")
    counts = np.bincount(gt * num_pred + pred, minlength=num_classes * num_pred)
    return counts.reshape(num_classes, num_pred).astype(np.int64)


def unassigned_per_class(gt: np.ndarray, pred: np.ndarray, num_classes: int) -> np.ndarray:
    """Per ground-truth class, the number of evaluated points with no predicted id (pred < 0). [C] int64."""
    gt = np.asarray(gt).reshape(-1)
    pred = np.asarray(pred).reshape(-1)
    sel = (gt >= 0) & (pred < 0)
    return np.bincount(gt[sel].astype(np.int64), minlength=num_classes).astype(np.int64)


def hungarian_match(hist: np.ndarray) -> np.ndarray:
    """One-to-one match of predicted ids to classes maximising the number of matched points.

    Args:
        hist: confusion histogram, classes x predicted ids. [C, P].

    Returns:
        ``mapping[p]``: the class matched to predicted id p, or -1 when p is unmatched (only when P > C). [P] int64.
    """
    hist = np.asarray(hist)
    num_pred = hist.shape[1]
    mapping = np.full(num_pred, -1, dtype=np.int64)
    if hist.size == 0:
        return mapping
    rows, cols = linear_sum_assignment(hist, maximize=True)
    mapping[cols] = rows
    return mapping


def matched_histogram(hist: np.ndarray, mapping: np.ndarray) -> np.ndarray:
    """Columns of ``hist`` merged into class columns through ``mapping``; unmatched ids go to a last column.

    Args:
        hist: classes x predicted ids. [C, P].
        mapping: class per predicted id, -1 = unmatched. [P].

    Returns:
        ``out[c, c']`` = points of class c whose id is matched to class c'; ``out[c, C]`` = points of class c whose
        id is unmatched. [C, C+1] int64.
    """
    hist = np.asarray(hist, dtype=np.int64)
    num_classes = hist.shape[0]
    target = np.where(mapping >= 0, mapping, num_classes)
    out = np.zeros((num_classes, num_classes + 1), dtype=np.int64)
    np.add.at(out.T, target, hist.T)
    return out


def metrics_from_histogram(
    hist: np.ndarray,
    class_names: Sequence[str],
    mapping: np.ndarray | None = None,
    unassigned: np.ndarray | None = None,
) -> dict[str, Any]:
    """mIoU / oAcc / mAcc and per-class IoU and accuracy after a one-to-one match (see :mod:`pointgs_stages.evaluate`).

    Args:
        hist: confusion histogram, classes x predicted ids. [C, P].
        class_names: name of each class. [C].
        mapping: class per predicted id (-1 unmatched); None solves the Hungarian match on ``hist``. [P].
        unassigned: per class, evaluated points without any predicted id (errors); None = none. [C].

    Returns:
        A dict with ``miou``, ``oacc``, ``macc`` (percent; NaN when there is no evaluated point),
        ``per_class_iou`` and ``per_class_acc`` (name -> percent, NaN for classes without ground-truth points),
        ``matching`` (predicted id -> class name, matched ids only), ``num_points``, ``num_classes`` (C),
        ``num_classes_present`` and ``num_pred`` (P).
    """
    hist = np.asarray(hist, dtype=np.int64)
    num_classes, num_pred = hist.shape
    if len(class_names) != num_classes:
        raise ValueError(f"{len(class_names)} class names for a histogram of {num_classes} classes")
    if mapping is None:
        mapping = hungarian_match(hist)
    mapping = np.asarray(mapping, dtype=np.int64)
    unassigned = np.zeros(num_classes, np.int64) if unassigned is None else np.asarray(unassigned, np.int64)
    merged = matched_histogram(hist, mapping)
    tp = np.diag(merged[:, :num_classes]).astype(np.float64)
    gt_count = hist.sum(axis=1).astype(np.float64) + unassigned
    pred_count = merged[:, :num_classes].sum(axis=0).astype(np.float64)
    present = gt_count > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(present, tp / (gt_count + pred_count - tp), np.nan)
        acc = np.where(present, tp / gt_count, np.nan)
    total = gt_count.sum()
    has_points = bool(present.any())
    return {
        "miou": float(np.nanmean(iou) * 100) if has_points else math.nan,
        "oacc": float(tp.sum() / total * 100) if total > 0 else math.nan,
        "macc": float(np.nanmean(acc) * 100) if has_points else math.nan,
        "per_class_iou": {name: float(v * 100) for name, v in zip(class_names, iou)},
        "per_class_acc": {name: float(v * 100) for name, v in zip(class_names, acc)},
        "matching": {int(p): class_names[int(c)] for p, c in enumerate(mapping) if c >= 0},
        "num_points": int(total),
        "num_classes": int(num_classes),
        "num_classes_present": int(present.sum()),
        "num_pred": int(num_pred),
    }


def evaluate_labels(
    gt: np.ndarray, pred: np.ndarray, class_names: Sequence[str], num_pred: int | None = None
) -> dict[str, Any]:
    """Histogram + Hungarian match + metrics for one labelling (one scene or all scenes concatenated).

    Args:
        gt: class per point, -1 = ignore. [N].
        pred: predicted id per point in ``0..num_pred-1``, negative = unassigned. [N].
        class_names: class names. [C].
        num_pred: number of predicted ids; None = ``max(pred) + 1``.

    Returns:
        The dict of :func:`metrics_from_histogram`.
    """
    pred = np.asarray(pred)
    if num_pred is None:
        num_pred = int(pred.max()) + 1 if pred.size else 0
    num_classes = len(class_names)
    hist = confusion_histogram(gt, pred, num_classes, num_pred)
    return metrics_from_histogram(hist, class_names, unassigned=unassigned_per_class(gt, pred, num_classes))


def compact_ids(ids: np.ndarray) -> tuple[np.ndarray, int]:
    """Renumbers arbitrary non-negative ids to ``0..S-1`` (negative ids stay -1, unassigned).

    Args:
        ids: raw ids (e.g. per-scene segment ids, not necessarily contiguous). [N].

    Returns:
        ``(compact, S)``: the renumbered ids [N] int64 and the number S of distinct non-negative ids.
    """
    ids = np.asarray(ids).reshape(-1)
    out = np.full(ids.shape, -1, dtype=np.int64)
    valid = ids >= 0
    uniques, inverse = np.unique(ids[valid], return_inverse=True)
    out[valid] = inverse
    return out, int(uniques.size)


def drop_class(gt: np.ndarray, class_names: Sequence[str], name: str) -> tuple[np.ndarray, list[str]]:
    """Turns class ``name`` into the ignore label and renumbers the classes after it.

    Args:
        gt: class per point, -1 = ignore. [N].
        class_names: class names. [C].
        name: the class to drop.

    Returns:
        ``(gt', names')`` with C-1 classes.

    Raises:
        KeyError: ``name`` is not a class.
    """
    names = list(class_names)
    if name not in names:
        raise KeyError(name)
    dropped = names.index(name)
    gt = np.asarray(gt).astype(np.int64).copy()
    gt[gt == dropped] = -1
    gt[gt > dropped] -= 1
    return gt, names[:dropped] + names[dropped + 1 :]


def oracle_grouping(
    gt_by_scene: dict[str, np.ndarray], segments_by_scene: dict[str, np.ndarray], class_names: Sequence[str]
) -> dict[str, Any]:
    """The metrics when every per-scene segment takes its majority ground-truth class (a diagnostic bound).

    Args:
        gt_by_scene: scene -> class per point (-1 ignore). {scene: [N_s]}.
        segments_by_scene: scene -> raw per-scene segment id per point (negative = unassigned, an error).
            {scene: [N_s]}.
        class_names: class names. [C].

    Returns:
        The dict of :func:`metrics_from_histogram` (identity matching: predicted id c is class c) plus
        ``segments_per_scene`` (mean number of segments) and ``diagnostic`` (what it is). Ties between classes go
        to the lower class id; a segment without labelled points holds no evaluated point and takes no class.
    """
    num_classes = len(class_names)
    hist = np.zeros((num_classes, num_classes), np.int64)
    unassigned = np.zeros(num_classes, np.int64)
    segment_counts = []
    for scene, gt in gt_by_scene.items():
        gt = np.asarray(gt).reshape(-1).astype(np.int64)
        segments, num_segments = compact_ids(segments_by_scene[scene])
        segment_counts.append(num_segments)
        labelled = (gt >= 0) & (segments >= 0)
        votes = np.bincount(segments[labelled] * num_classes + gt[labelled], minlength=num_segments * num_classes)
        # one extra "class" -1 at index S for unassigned points (segments == -1 indexes it)
        majority = np.append(votes.reshape(num_segments, num_classes).argmax(axis=1), -1)
        pred = majority[segments]
        hist += confusion_histogram(gt, pred, num_classes, num_classes)
        unassigned += unassigned_per_class(gt, pred, num_classes)
    metrics = metrics_from_histogram(hist, class_names, np.arange(num_classes), unassigned)
    metrics["segments_per_scene"] = float(np.mean(segment_counts)) if segment_counts else 0.0
    metrics["diagnostic"] = (
        "reads the ground truth: each per-scene segment takes its majority true class (no matching); the bound a "
        "grouping of these segments can reach, not a result"
    )
    return metrics


def evaluate_dataset(
    gt_by_scene: dict[str, np.ndarray],
    pred_by_scene: dict[str, np.ndarray],
    class_names: Sequence[str],
    num_pred: int,
    segments_by_scene: dict[str, np.ndarray] | None = None,
) -> tuple[dict[str, Any], dict[str, Any], np.ndarray, np.ndarray]:
    """The dataset-level protocol plus the per-scene matched variants.

    Args:
        gt_by_scene: scene -> class per point (-1 ignore). {scene: [N_s]}.
        pred_by_scene: scene -> dataset-level predicted class per point. {scene: [N_s]}.
        class_names: class names. [C].
        num_pred: number of dataset-level predicted ids K.
        segments_by_scene: scene -> raw per-scene segment id per point; None skips the per-scene segment match.

    Returns:
        ``(metrics, per_scene, hist, mapping)``: the dataset-level dict of :func:`metrics_from_histogram` with an
        added ``per_scene_matched`` summary, ``per_scene_miou`` (scene -> its ``strict`` mIoU under the dataset's
        match and its ``matched`` mIoU under its own), ``fragmentation`` (:func:`~pointgs_stages.evaluate.fragments.fragmentation`) and, with segments,
        ``oracle_grouping`` (:func:`oracle_grouping`); the per-scene dict (``scenes`` -> {``pred`` (the scene's
        own match), ``pred_strict`` (the dataset's match), ``segments``} metrics and ``fragmentation``, ``mean`` ->
        averages); the dataset histogram [C, K] and its matching [K].
    """
    num_classes = len(class_names)
    hist = np.zeros((num_classes, num_pred), np.int64)
    unassigned = np.zeros(num_classes, np.int64)
    scenes: dict[str, Any] = {}
    scene_counts: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for scene, gt in gt_by_scene.items():
        pred = pred_by_scene[scene]
        scene_hist = confusion_histogram(gt, pred, num_classes, num_pred)
        scene_counts[scene] = (scene_hist, unassigned_per_class(gt, pred, num_classes))
        hist += scene_counts[scene][0]
        unassigned += scene_counts[scene][1]
        entry = {"pred": evaluate_labels(gt, pred, class_names, num_pred)}
        if segments_by_scene is not None:
            segments, num_segments = compact_ids(segments_by_scene[scene])
            entry["segments"] = evaluate_labels(gt, segments, class_names, num_segments)
        scenes[scene] = entry
    mapping = hungarian_match(hist)
    metrics = metrics_from_histogram(hist, class_names, mapping, unassigned)
    # strict per scene: the dataset's one match applied to the scene's points, what the dataset figure is made of;
    # beside the scene's own match ("pred"), it names the room whose classes the others' names do not fit
    for scene, (scene_hist, scene_unassigned) in scene_counts.items():
        scenes[scene]["pred_strict"] = metrics_from_histogram(scene_hist, class_names, mapping, scene_unassigned)
    metrics["per_scene_miou"] = {
        scene: {"strict": entry["pred_strict"]["miou"], "matched": entry["pred"]["miou"]}
        for scene, entry in scenes.items()
    }
    mean: dict[str, Any] = {"num_scenes": len(scenes)}
    for variant in ("segments", "pred", "pred_strict"):
        rows = [entry[variant] for entry in scenes.values() if variant in entry]
        if not rows:
            continue
        mean[variant] = {
            key: float(np.nanmean([row[key] for row in rows])) if any(np.isfinite(r[key]) for r in rows) else math.nan
            for key in ("miou", "oacc", "macc")
        }
        if variant == "segments":
            mean[variant]["mean_num_segments"] = float(np.mean([row["num_pred"] for row in rows]))
    metrics["per_scene_matched"] = mean
    if segments_by_scene is not None:
        metrics["oracle_grouping"] = oracle_grouping(gt_by_scene, segments_by_scene, class_names)
    metrics["fragmentation"], scene_fragmentation = fragmentation(
        gt_by_scene, pred_by_scene, segments_by_scene, class_names
    )
    for scene, entry in scene_fragmentation.items():
        scenes[scene]["fragmentation"] = entry
    return metrics, {"scenes": scenes, "mean": mean}, hist, mapping

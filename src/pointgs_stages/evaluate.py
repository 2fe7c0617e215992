"""Evaluation of unsupervised semantic segmentation: the Hungarian-matched protocol of GrowSP / LogoSP / PointDC.

Protocol (dataset level, the headline numbers):

1. One confusion histogram ``hist[c, p]`` = number of points of ground-truth class ``c`` predicted as id ``p``,
   accumulated over every evaluated point of every scene of the dataset. Points whose ground truth is the ignore
   label (-1) are dropped before counting. With ``drop_clutter`` the S3DIS ``clutter`` class is turned into the
   ignore label as well and the remaining 12 classes are renumbered (as GrowSP and LogoSP evaluate S3DIS).
2. One Hungarian match over that histogram (``scipy.optimize.linear_sum_assignment``, maximising the number of
   matched points): each ground-truth class receives at most one predicted id and each predicted id at most one
   class. With more predicted ids than classes (a rectangular histogram) the extra ids stay unmatched and every
   point they hold counts as an error. Predicted ids < 0 (unassigned points) are errors too.
3. Metrics, with ``tp_c`` the points of class ``c`` carrying the id matched to ``c``, ``gt_c`` the class's points
   and ``pred_c`` the points carrying the id matched to ``c``:

   * ``oAcc = sum_c tp_c / sum_c gt_c`` (matched points over all evaluated points);
   * ``acc_c = tp_c / gt_c`` and ``mAcc`` the mean of ``acc_c`` over classes present in the ground truth;
   * ``IoU_c = tp_c / (gt_c + pred_c - tp_c)``;
   * ``mIoU`` = nanmean of ``IoU_c``, where ``IoU_c`` is NaN (and so excluded) for every class that has no
     ground-truth point among the evaluated points. A class that is present but received no predicted id (more
     classes than ids) has IoU 0 and counts. A predicted id matched to an absent class is not scored as a class,
     but its points are still errors of the classes they truly belong to (they lower those classes' IoU and
     accuracy, and oAcc). So a partial scene with 9 of the 13 S3DIS classes is scored over its 9 classes.

The per-scene matched variant (``per_scene_matched``; a diagnostic, not the headline): the same metrics, but the
Hungarian match is solved separately for each scene, either on the raw per-scene ``segments`` (many segments vs K
classes, one-to-one, so every segment beyond the K matched ones is an error) or on the dataset-level ``pred``
(an upper bound showing how much the dataset-level grouping loses against a per-scene oracle grouping). Both are
reported per scene and averaged over scenes (the plain mean of the per-scene mIoU / oAcc / mAcc).

The oracle grouping (``oracle_grouping``; a diagnostic that reads the ground truth, never a result): every per-scene
segment takes the majority ground-truth class of its labelled points, and the same metrics are computed with no
match (the segment's class is its prediction). It bounds what any grouping of these segments into classes can reach,
so ``miou`` against ``oracle_grouping.miou`` says how much the grouping loses and how much the segments allow.

Fragmentation (``fragmentation``; a diagnostic that reads the ground truth): per true class, the share of its points
in the predicted class holding most of them (``completeness``) and how many per-scene segments, largest first, hold
90 % of them (``segments_for_90``), per scene in per_scene.json and over the dataset in miou.json (see
:func:`fragmentation` for the averaging). A floor that lands in three classes has a low completeness even where the
Hungarian match gives it a fair IoU; a floor in 25 segments shows why.

Unlabelled data (no scene has a labelled point: a user's own ``format: ply`` scan without a label column, the
ScanNet test split): nothing is scored. ``miou.json`` says ``"labelled": false`` and holds the predicted classes'
sizes (:func:`unlabelled_summary`), no metric; the confusion PNG is a bar chart of those sizes. A labelled dataset's
files say ``"labelled": true``.

CLI::

    python -m pointgs_stages.evaluate --classes results/{ds}/classes.h5 --gt a/gt.h5 --gt b/gt.h5 \
        --metrics results/{ds}/miou.json --per-scene results/{ds}/per_scene.json \
        --confusion results/{ds}/confusion.png --config '{"drop_clutter": false}'
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from pointgs_stages.cli import config_to_dict, exit_process, run_stage
from pointgs_stages.errors import ArtifactError, ConfigError, InputError
from pointgs_stages.io import atomic_path, open_h5, read_h5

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


# ---------------------------------------------------------------------------------------------------------------
# library functions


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
    """mIoU / oAcc / mAcc and per-class IoU and accuracy after a one-to-one match (see the module docstring).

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


#: Share of a class's points (percent) that ``segments_for_90`` counts segments up to.
COVER_PERCENT = 90


def fragment_counts(gt: np.ndarray, ids: np.ndarray, num_classes: int, cover_percent: int = COVER_PERCENT) -> dict:
    """Per true class, how its points spread over the ids of one labelling (vectorised; see the reference).

    Points whose ground truth is the ignore label (< 0) are left out. A point with id < 0 (unassigned) counts in its
    class's points but in no id: it lowers ``largest``, and for ``cover`` it is a piece of its own (one point).

    Args:
        gt: true class per point, negative = ignore. [N] int.
        ids: id per point (dataset-level class, or per-scene segment; any non-negative ints), negative =
            unassigned. [N] int.
        num_classes: number of true classes C.
        cover_percent: the share of a class's points, in percent, that ``cover`` counts ids up to.

    Returns:
        ``{"points": [C], "largest": [C], "cover": [C]}``, int64: the class's evaluated points, the points of the id
        holding most of them, and the fewest ids (largest first) holding ``cover_percent`` % of them (at least
        ``ceil(cover_percent / 100 * points)`` points); all 0 for a class without points.
    """
    gt = np.asarray(gt).reshape(-1).astype(np.int64)
    ids = np.asarray(ids).reshape(-1).astype(np.int64)
    if gt.shape != ids.shape:
        raise ValueError(f"ground truth has {gt.size} points, ids {ids.size}")
    evaluated = gt >= 0
    if evaluated.any() and gt.max() >= num_classes:
        raise ValueError(f"ground-truth label {int(gt.max())} out of range for {num_classes} classes")
    points = np.bincount(gt[evaluated], minlength=num_classes)
    assigned = evaluated & (ids >= 0)
    cls, idx = gt[assigned], ids[assigned]
    span = int(idx.max()) + 1 if idx.size else 1
    pairs, counts = np.unique(cls * span + idx, return_counts=True)
    pair_class = pairs // span
    # by class, then by size, largest first
    order = np.lexsort((-counts, pair_class))
    pair_class, counts = pair_class[order], counts[order]
    starts = np.flatnonzero(np.r_[True, pair_class[1:] != pair_class[:-1]]) if counts.size else np.zeros(0, np.int64)
    sizes = np.diff(np.r_[starts, counts.size])
    largest = np.zeros(num_classes, np.int64)
    largest[pair_class[starts]] = counts[starts]
    cumulative = np.cumsum(counts)
    within = cumulative - np.repeat(cumulative[starts] - counts[starts], sizes)  # running total inside the class
    need = -(-points * cover_percent // 100)  # ceil, in integers
    total = np.bincount(pair_class, weights=counts, minlength=num_classes).astype(np.int64)
    ids_per_class = np.bincount(pair_class, minlength=num_classes)
    below = np.bincount(pair_class[within < need[pair_class]], minlength=num_classes)
    # reached by the ids: the ids below the target and the one reaching it; else every id and one-point pieces
    cover = np.where(total >= need, below + 1, ids_per_class + need - total)
    cover = np.where(points > 0, cover, 0).astype(np.int64)
    return {"points": points.astype(np.int64), "largest": largest, "cover": cover}


def fragment_counts_reference(
    gt: np.ndarray, ids: np.ndarray, num_classes: int, cover_percent: int = COVER_PERCENT
) -> dict:
    """:func:`fragment_counts` by loops over classes and points (the obviously correct version, for the tests)."""
    out = {key: np.zeros(num_classes, np.int64) for key in ("points", "largest", "cover")}
    for c in range(num_classes):
        members = [int(i) for g, i in zip(np.asarray(gt).tolist(), np.asarray(ids).tolist()) if g == c]
        if not members:
            continue
        sizes: dict[int, int] = {}
        for i in members:
            if i >= 0:
                sizes[i] = sizes.get(i, 0) + 1
        pieces = sorted(sizes.values(), reverse=True) + [1] * sum(1 for i in members if i < 0)
        covered, count = 0, 0
        while covered * 100 < cover_percent * len(members):
            covered += pieces[count]
            count += 1
        out["points"][c] = len(members)
        out["largest"][c] = max(sizes.values(), default=0)
        out["cover"][c] = count
    return out


FRAGMENTATION_NOTE = (
    "per true class, ignored points left out: completeness = share of its points in the predicted class holding "
    "most of them, per scene, over scenes weighted by points (completeness_pooled: over all points pooled, the "
    "predicted classes being dataset-level); segments_for_90 = fewest per-scene segments, largest first, holding "
    f"{COVER_PERCENT} % of its points in a scene (mean over scenes holding the class); largest_segment_share = share "
    "of its points in its largest segment, per scene, over scenes weighted by points; percent"
)


def _share(part: np.ndarray, whole: np.ndarray) -> np.ndarray:
    """``100 * part / whole``, NaN where ``whole`` is 0. [C] float64."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(whole > 0, 100.0 * part / np.maximum(whole, 1), math.nan)


def _class_entries(class_names: Sequence[str], columns: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    """``{class: {column: value}}`` from per-class columns [C]; integer columns stay ints."""
    return {
        name: {key: int(v[c]) if v.dtype.kind in "iu" else float(v[c]) for key, v in columns.items()}
        for c, name in enumerate(class_names)
    }


def fragmentation(
    gt_by_scene: dict[str, np.ndarray],
    pred_by_scene: dict[str, np.ndarray],
    segments_by_scene: dict[str, np.ndarray] | None,
    class_names: Sequence[str],
    count: Any = fragment_counts,
) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """How whole each true class arrives: in one predicted class (completeness) and in few segments.

    Per scene and class present (``points`` > 0; ignored points, gt < 0, are left out as the metrics leave them):

    * ``completeness``: percent of the class's points in the dataset-level predicted class holding most of them
      (points without a predicted class count in no class);
    * ``largest_segment_share``: percent of its points in the per-scene segment holding most of them;
    * ``segments_for_90``: the fewest segments, largest first, holding 90 % of its points (an unassigned point is a
      piece of its own).

    Dataset level, per class: ``completeness`` and ``largest_segment_share`` are the per-scene values averaged over
    the scenes holding the class **weighted by the class's points** in each scene (so a scene counts as much as it
    holds); ``completeness_pooled`` is the share in the one predicted class holding most of the class's points of
    all scenes pooled (the predicted classes are dataset-level, so a room whose floor lands in another class than
    the other rooms' floors lowers it); ``segments_for_90`` is the **plain mean** over the scenes holding the class;
    ``scenes`` counts those scenes. ``mean_completeness`` (``_pooled``) is the mean over classes present. Classes
    without points have NaN (null in the JSON); without segments the segment figures are NaN.

    Args:
        gt_by_scene: scene -> true class per point, -1 = ignore. {scene: [N_s] int}.
        pred_by_scene: scene -> dataset-level predicted class per point, negative = none. {scene: [N_s] int}.
        segments_by_scene: scene -> per-scene segment per point (the ``segments`` of classes.h5), negative = none;
            None when classes.h5 has none. {scene: [N_s] int}.
        class_names: class names. [C].
        count: the per-scene kernel, :func:`fragment_counts` or :func:`fragment_counts_reference`.

    Returns:
        ``(dataset, per_scene)``: ``{"per_class": {class: {"completeness", "completeness_pooled",
        "segments_for_90", "largest_segment_share", "points", "scenes"}}, "mean_completeness",
        "mean_completeness_pooled", "definition"}`` and ``{scene: {"per_class": {class: {"completeness",
        "segments_for_90", "largest_segment_share", "points"}}}}``.
    """
    num_classes = len(class_names)
    with_segments = segments_by_scene is not None
    unknown = np.full(num_classes, math.nan)
    points_sum, in_class_sum, in_segment_sum, cover_sum, present = (np.zeros(num_classes, np.int64) for _ in range(5))
    per_scene: dict[str, dict[str, Any]] = {}
    for scene, gt in gt_by_scene.items():
        by_class = count(gt, pred_by_scene[scene], num_classes)
        points = by_class["points"]
        has = points > 0
        points_sum += points
        in_class_sum += by_class["largest"]
        present += has
        scene_columns = {"completeness": _share(by_class["largest"], points)}
        if with_segments:
            by_segment = count(gt, segments_by_scene[scene], num_classes)
            in_segment_sum += by_segment["largest"]
            cover_sum += by_segment["cover"]
            scene_columns["segments_for_90"] = np.where(has, by_segment["cover"], math.nan)
            scene_columns["largest_segment_share"] = _share(by_segment["largest"], points)
        else:
            scene_columns["segments_for_90"] = scene_columns["largest_segment_share"] = unknown
        scene_columns["points"] = points
        per_scene[scene] = {"per_class": _class_entries(class_names, scene_columns)}
    scenes = list(gt_by_scene)
    pooled = count(
        np.concatenate([np.asarray(gt_by_scene[s]).reshape(-1) for s in scenes] or [np.zeros(0, np.int64)]),
        np.concatenate([np.asarray(pred_by_scene[s]).reshape(-1) for s in scenes] or [np.zeros(0, np.int64)]),
        num_classes,
    )
    completeness = _share(in_class_sum, points_sum)
    completeness_pooled = _share(pooled["largest"], pooled["points"])
    columns = {"completeness": completeness, "completeness_pooled": completeness_pooled}
    if with_segments:
        with np.errstate(invalid="ignore", divide="ignore"):
            columns["segments_for_90"] = np.where(present > 0, cover_sum / np.maximum(present, 1), math.nan)
        columns["largest_segment_share"] = _share(in_segment_sum, points_sum)
    else:
        columns["segments_for_90"] = columns["largest_segment_share"] = unknown
    columns.update(points=points_sum, scenes=present)
    have = points_sum > 0
    dataset = {
        "per_class": _class_entries(class_names, columns),
        "mean_completeness": float(completeness[have].mean()) if have.any() else math.nan,
        "mean_completeness_pooled": float(completeness_pooled[have].mean()) if have.any() else math.nan,
        "definition": FRAGMENTATION_NOTE,
    }
    return dataset, per_scene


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
        added ``per_scene_matched`` summary, ``fragmentation`` (:func:`fragmentation`) and, with segments,
        ``oracle_grouping`` (:func:`oracle_grouping`); the per-scene dict (``scenes`` -> {``pred``, ``segments``}
        metrics and ``fragmentation``, ``mean`` -> averages); the dataset histogram [C, K] and its matching [K].
    """
    num_classes = len(class_names)
    hist = np.zeros((num_classes, num_pred), np.int64)
    unassigned = np.zeros(num_classes, np.int64)
    scenes: dict[str, Any] = {}
    for scene, gt in gt_by_scene.items():
        pred = pred_by_scene[scene]
        hist += confusion_histogram(gt, pred, num_classes, num_pred)
        unassigned += unassigned_per_class(gt, pred, num_classes)
        entry = {"pred": evaluate_labels(gt, pred, class_names, num_pred)}
        if segments_by_scene is not None:
            segments, num_segments = compact_ids(segments_by_scene[scene])
            entry["segments"] = evaluate_labels(gt, segments, class_names, num_segments)
        scenes[scene] = entry
    mapping = hungarian_match(hist)
    metrics = metrics_from_histogram(hist, class_names, mapping, unassigned)
    mean: dict[str, Any] = {"num_scenes": len(scenes)}
    for variant in ("segments", "pred"):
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


def read_gt(path: Path) -> tuple[str, np.ndarray, list[str]]:
    """Reads one ``gt.h5``: ``(scene, labels [N] int64, class_names)``."""
    data, attrs = read_h5(path, "ingest_gt", ["labels"])
    if "scene" not in attrs:
        raise ArtifactError(f"{path}: attribute 'scene' missing (needed to pair it with classes.h5)")
    names = attrs.get("class_names")
    if not isinstance(names, list) or not names:
        raise ArtifactError(f"{path}: attribute 'class_names' missing or not a list")
    labels = np.asarray(data["labels"]).reshape(-1).astype(np.int64)
    if labels.size and labels.max() >= len(names):
        raise InputError(f"{path}: label {int(labels.max())} out of range for {len(names)} classes")
    return str(attrs["scene"]), labels, [str(n) for n in names]


def read_classes(path: Path, scenes: Sequence[str]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], int]:
    """Reads ``pred`` and ``segments`` of the named scenes from a ``classes.h5`` (stage group or baseline).

    Returns:
        ``(pred_by_scene, segments_by_scene, num_classes)``.
    """
    pred, segments = {}, {}
    with open_h5(path, ("group", "baseline")) as f:
        num_classes = int(f.attrs.get("num_classes", -1))
        if num_classes <= 0:
            raise ArtifactError(f"{path}: attribute 'num_classes' missing or not positive")
        listed = f.attrs.get("scenes", "[]")
        listed = json.loads(listed) if isinstance(listed, str) else [str(s) for s in listed]
        for scene in scenes:
            group = f"scenes/{scene}"
            if group not in f or "pred" not in f[group]:
                raise InputError(
                    f"{path}: scene {scene!r} (from its gt.h5) is missing; classes.h5 holds {sorted(listed)}"
                )
            pred[scene] = f[group]["pred"][()].reshape(-1).astype(np.int64)
            if "segments" in f[group]:
                segments[scene] = f[group]["segments"][()].reshape(-1).astype(np.int64)
        extra = sorted(set(listed) - set(scenes))
    if extra:
        log.warning("%s: %d scene(s) without a gt.h5 are not evaluated: %s", path, len(extra), extra[:10])
    return pred, segments, num_classes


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
    if not any(labelled.values()):
        result, per_scene_result = unlabelled_summary(pred_by_scene, num_pred)
        result["config"] = config_to_dict(config)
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
    if config.drop_clutter:
        if config.clutter_class not in class_names:
            raise ConfigError(
                f"config key evaluate.drop_clutter: no class {config.clutter_class!r} among {class_names} "
                "(set evaluate.clutter_class)"
            )
        names_kept = class_names
        for scene in gt_by_scene:
            gt_by_scene[scene], names_kept = drop_class(gt_by_scene[scene], class_names, config.clutter_class)
        class_names = names_kept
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
    result["config"] = config_to_dict(config)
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


if __name__ == "__main__":
    exit_process(main())

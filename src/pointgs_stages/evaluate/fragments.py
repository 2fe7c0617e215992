"""Fragmentation diagnostics (they read the ground truth): how whole each true class arrives, in one predicted
class (completeness) and in few per-scene segments (``segments_for_90``)."""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np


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

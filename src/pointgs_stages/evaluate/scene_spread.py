"""How the predicted classes spread over the scenes: a diagnostic that needs no ground truth.

A dataset-level class should name one kind of thing in every room that holds it. A grouping can instead tell the
rooms apart and give each room classes of its own: on the ScanNet sample (two rooms, four scans) every class but the
floor's held the points of one room only (docs/RESULTS.md). The metrics show that only as low IoUs; this counts it,
on labelled and unlabelled data alike (a user's own scans, the ScanNet test split), for PointGS and the baseline.

Per predicted class: its points, the scene holding most of them and that scene's share, and the *effective number
of scenes* ``exp(H)``, ``H`` the entropy of the class's points over the scenes (1 for a class in one scene, ``n``
for one spread evenly over ``n``). The dataset's own effective number of scenes, that of its assigned points, is the
most a class spread like the data reaches. ``classes_in_one_scene`` counts the classes holding at least
:data:`ONE_SCENE_PERCENT` % of their points in one scene; with fewer than two scenes holding points it is not
defined (null). Scans of one room count as scenes of their own: a class spread over three scans of one room and
absent from every other room is not in one scene, so read it beside the scene names. For labelled data the
evaluate stage adds the true classes' own figures (``ground_truth``), which a grouping that names things, not rooms,
comes near.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pointgs_stages.evaluate.fragments import _share

#: A class holding at least this share (percent) of its points in one scene counts as a class of that scene.
ONE_SCENE_PERCENT = 90

#: The dataset-level figures of :func:`scene_spread` (also given for the true classes of labelled data).
SPREAD_KEYS = ("effective_scenes", "mean_effective_scenes", "classes_in_one_scene")

SCENE_SPREAD_NOTE = (
    "per predicted class: points, largest_scene (the scene holding most of them) and largest_scene_share (percent), "
    "effective_scenes = exp(entropy of its points over the scenes); effective_scenes of the dataset: that of all "
    f"assigned points; classes_in_one_scene: classes with >= {ONE_SCENE_PERCENT} % of their points in one scene "
    "(null with fewer than two scenes holding points); needs no ground truth; ground_truth: the same figures of the "
    "true classes, for labelled data"
)


def class_scene_points(pred_by_scene: dict[str, np.ndarray], num_pred: int) -> tuple[list[str], np.ndarray]:
    """Points of every predicted class in every scene (unassigned points, negative ids, left out).

    Args:
        pred_by_scene: scene -> predicted class per point, negative = none. {scene: [N_s] int}.
        num_pred: number of predicted classes K.

    Returns:
        ``(scenes sorted by name, counts [K, S] int64)``.
    """
    scenes = sorted(pred_by_scene)
    counts = np.zeros((num_pred, len(scenes)), np.int64)
    for column, scene in enumerate(scenes):
        pred = np.asarray(pred_by_scene[scene]).reshape(-1).astype(np.int64)
        if pred.size and pred.max() >= num_pred:
            raise ValueError(f"scene {scene!r}: predicted id {int(pred.max())} >= {num_pred} classes")
        counts[:, column] = np.bincount(pred[pred >= 0], minlength=num_pred)
    return scenes, counts


def class_scene_points_reference(pred_by_scene: dict[str, np.ndarray], num_pred: int) -> tuple[list[str], np.ndarray]:
    """Obviously-correct :func:`class_scene_points`: one point at a time."""
    scenes = sorted(pred_by_scene)
    counts = np.zeros((num_pred, len(scenes)), np.int64)
    for column, scene in enumerate(scenes):
        for label in np.asarray(pred_by_scene[scene]).reshape(-1).tolist():
            if label >= 0:
                counts[int(label), column] += 1
    return scenes, counts


def effective_number(counts: np.ndarray) -> np.ndarray:
    """``exp`` of the entropy of each row's distribution (NaN for an empty row). [R] float64 from [R, S]."""
    counts = np.asarray(counts, np.float64)
    totals = counts.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = counts / totals
        entropy = -np.sum(np.where(share > 0, share * np.log(share), 0.0), axis=1)
    return np.where(totals[:, 0] > 0, np.exp(entropy), math.nan)


def scene_spread(pred_by_scene: dict[str, np.ndarray], num_pred: int) -> dict[str, Any]:
    """How each predicted class spreads over the scenes (module docstring).

    Args:
        pred_by_scene: scene -> predicted class per point, negative = none. {scene: [N_s] int}.
        num_pred: number of predicted classes K.

    Returns:
        ``{"per_class": {id: {"points", "largest_scene", "largest_scene_share", "effective_scenes"}},
        "effective_scenes", "mean_effective_scenes", "classes_in_one_scene", "definition"}``: ids as strings, all K
        of them (an empty class has null figures); ``mean_effective_scenes`` is the mean over the classes holding
        points.
    """
    scenes, counts = class_scene_points(pred_by_scene, num_pred)
    points = counts.sum(axis=1)
    held = points > 0
    effective = effective_number(counts)
    largest = counts.argmax(axis=1) if scenes else np.zeros(num_pred, np.int64)
    largest_share = _share(counts.max(axis=1, initial=0), points)
    scenes_with_points = int((counts.sum(axis=0) > 0).sum())
    per_class = {
        str(k): {
            "points": int(points[k]),
            "largest_scene": scenes[largest[k]] if held[k] else None,
            "largest_scene_share": float(largest_share[k]) if held[k] else None,
            "effective_scenes": float(effective[k]) if held[k] else None,
        }
        for k in range(num_pred)
    }
    in_one = int(np.sum(held & (largest_share >= ONE_SCENE_PERCENT))) if scenes_with_points >= 2 else None
    return {
        "per_class": per_class,
        "effective_scenes": float(effective_number(counts.sum(axis=0, keepdims=True))[0]) if held.any() else None,
        "mean_effective_scenes": float(effective[held].mean()) if held.any() else None,
        "classes_in_one_scene": in_one,
        "definition": SCENE_SPREAD_NOTE,
    }

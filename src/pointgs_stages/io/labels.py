"""Reading the labels of a scene: the ingest stage's ground truth (``gt.h5``) and the predicted classes of the
group stage or the baseline (``classes.h5``), checked, for the evaluation and the report's figures and viewer."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Sequence

import numpy as np

from pointgs_stages.errors import ArtifactError, InputError
from pointgs_stages.io.h5 import open_h5, read_h5

log = logging.getLogger("pointgs.io")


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

"""Stage ingest: one scene of a dataset on disk -> ``points.h5`` (xyz, rgb) and ``gt.h5`` (class labels).

``python -m pointgs_stages.ingest --points results/{ds}/{sc}/points.h5 --gt results/{ds}/{sc}/gt.h5 --scene {sc}
--config '{"format": "s3dis", "root": "data/demo", "class_names": [...]}'``

The method never sees the labels: ``points.h5`` holds only positions and colours; ``gt.h5`` is read only by the
evaluation. A scene without labels (ScanNet test split, a user's unlabelled PLY) gets ``labels`` all -1 and the
attribute ``has_labels = False``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from pointgs_stages.cli import config_to_dict, exit_process, run_stage
from pointgs_stages.datasets import DEFAULT_CLASSES, read_scene
from pointgs_stages.errors import ConfigError
from pointgs_stages.io import write_h5

log = logging.getLogger("pointgs.ingest")


@dataclass
class IngestConfig:
    """Parameters of the ingest stage.

    Attributes:
        format: dataset layout: ``s3dis`` (Annotations text files; also the synthetic demo dataset), ``s3dis_npy``
            (coord/color/segment.npy), ``scannet`` (``_vh_clean_2.ply`` + ``.labels.ply``) or ``ply`` (a folder of
            the user's own PLY files).
        root: dataset root folder.
        class_names: the dataset's classes in class-id order; empty takes the format's own list (the 13 S3DIS
            classes for s3dis, s3dis_npy and ply; the 20 ScanNet benchmark classes for scannet).
        label_property: (``ply`` only) the integer vertex property holding class ids; absent -> unlabelled.
    """

    format: Literal["s3dis", "s3dis_npy", "scannet", "ply"] = "s3dis"
    root: str = ""
    class_names: list[str] = field(default_factory=list)
    label_property: str = "label"

    def classes(self) -> list[str]:
        """The effective class list."""
        return list(self.class_names) if self.class_names else list(DEFAULT_CLASSES[self.format])


def run(config: IngestConfig, threads: int, points: Path, gt: Path, scene: str) -> None:
    """Reads one scene of the dataset and writes its points and ground-truth labels."""
    start = time.perf_counter()
    if not config.root:
        raise ConfigError("config key ingest.root: the dataset root folder must be given")
    if len(set(config.class_names)) != len(config.class_names):
        raise ConfigError(f"config key ingest.class_names: duplicate names in {config.class_names}")
    class_names = config.classes()
    options = {"label_property": config.label_property} if config.format == "ply" else {}
    data = read_scene(config.format, config.root, scene, class_names, **options)
    has_labels = data.labels is not None
    labels = data.labels if has_labels else np.full(len(data), -1, np.int32)
    lo, hi = data.xyz.min(axis=0), data.xyz.max(axis=0)
    log.info("scene %s: %d points from %s, extent %s m, read in %.1f s", scene, len(data), data.source,
             np.round((hi - lo).astype(float), 2).tolist(), time.perf_counter() - start)  # fmt: skip
    if has_labels:
        counts = np.bincount(labels[labels >= 0], minlength=len(class_names))
        histogram = ", ".join(f"{name} {count}" for name, count in zip(class_names, counts) if count)
        log.info("classes (%d of %d present, %d ignored points): %s", int((counts > 0).sum()), len(class_names),
                 int((labels < 0).sum()), histogram)  # fmt: skip
    else:
        log.info("scene %s has no labels: gt.h5 is all -1 (has_labels = False)", scene)
    params = config_to_dict(config)
    write_h5(points, "ingest", {"xyz": data.xyz, "rgb": data.rgb}, params=params,
             attrs={"scene": scene, "source": data.source, "format": config.format})  # fmt: skip
    write_h5(gt, "ingest_gt", {"labels": labels.astype(np.int32)}, params=params,
             attrs={"scene": scene, "class_names": class_names, "has_labels": has_labels})  # fmt: skip


def main(argv=None) -> int:
    return run_stage("ingest", run, IngestConfig, inputs=[], outputs=["points", "gt"], options=["scene"], argv=argv)


if __name__ == "__main__":
    exit_process(main())

"""Reading the ingest stage's ``points.h5``, checked, for the stages that need a scene's coloured points."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pointgs_stages.errors import InputError
from pointgs_stages.io.h5 import read_h5


def read_points(path: Path) -> tuple[str, np.ndarray, np.ndarray]:
    """Reads one ``points.h5`` (stage ingest): ``(scene, xyz [N, 3] f64, rgb [N, 3] u8)``."""
    data, attrs = read_h5(path, "ingest", ["xyz", "rgb"])
    xyz = np.asarray(data["xyz"], np.float64)
    rgb = np.asarray(data["rgb"])
    if xyz.ndim != 2 or xyz.shape[1] != 3 or rgb.shape != xyz.shape:
        raise InputError(f"{path}: xyz {xyz.shape} / rgb {rgb.shape} are not both [N, 3]")
    if len(xyz) == 0:
        raise InputError(f"{path}: the point cloud is empty")
    if not np.isfinite(xyz).all():
        raise InputError(f"{path}: xyz holds non-finite coordinates")
    if rgb.dtype != np.uint8:
        rgb = np.clip(rgb, 0, 255).astype(np.uint8)
    scene = str(attrs.get("scene", path.parent.name))
    return scene, xyz, rgb

"""The fit stage's :func:`run` (views.h5 + points.h5 -> gaussians.ply + fit.json) and its CLI :func:`main`."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

from pointgs_stages.cli import config_to_dict, run_stage
from pointgs_stages.fit.config import FitConfig
from pointgs_stages.fit.training import fit_gaussians
from pointgs_stages.fit.views import load_part_points, load_views
from pointgs_stages.io import atomic_path, write_gaussians_ply

log = logging.getLogger("pointgs.fit")


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    return value


def run(config: FitConfig, threads: int = 1, *, points: Path, views: Path, gaussians: Path, metrics: Path) -> dict:
    """Fits 3D Gaussians to a part's projected views and writes gaussians.ply and fit.json."""
    view_set = load_views(views)
    xyz, rgb = load_part_points(points, view_set.point_index, views)
    result = fit_gaussians(config, view_set, xyz, rgb, source=str(views))
    cloud = result.model.to_cloud()
    cloud.validate(f"fit of {views} (optimisation diverged)")
    out = _json_safe({**result.metrics, "config": config_to_dict(config), "threads": threads})
    write_gaussians_ply(gaussians, cloud)
    with atomic_path(metrics) as tmp:
        tmp.write_text(json.dumps(out, indent=2, sort_keys=True) + "\n")
    log.info("fit: wrote %s (%d Gaussians) and %s", gaussians, len(cloud), metrics)
    return out


def main(argv=None) -> int:
    return run_stage("fit", run, FitConfig, inputs=["points", "views"], outputs=["gaussians", "metrics"], argv=argv)

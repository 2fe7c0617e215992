"""Reading the render stage's cameras from ``renders.h5``, checked, for the stages that read the renders beside
the Gaussians."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pointgs_stages.errors import InputError
from pointgs_stages.io.h5 import open_h5


def cameras_of_renders(renders: Path, gaussians: Path, n_gaussians: int) -> tuple[np.ndarray, np.ndarray, int, int]:
    """The cameras of a renders.h5, checked to have rendered the ``n_gaussians`` Gaussians of ``gaussians``.

    What the stages that read the renders beside the Gaussians (distill, the ablation's mask voting) need.

    Returns:
        ``(K [3, 3] float32, world_to_camera [V, 4, 4] float32, width, height)``.
    """
    with open_h5(renders, "render") as f:
        K = np.asarray(f["K"][()], np.float32)
        world_to_camera = np.asarray(f["world_to_camera"][()], np.float32)
        width, height = int(f.attrs["width"]), int(f.attrs["height"])
        n_render_gaussians = int(f.attrs.get("n_gaussians", n_gaussians))
    if n_render_gaussians != n_gaussians:
        raise InputError(f"{renders}: rendered {n_render_gaussians} Gaussians but {gaussians} holds {n_gaussians}")
    return K, world_to_camera, width, height

"""The multi-view consistency check (paper Sec. 3.3, after SuGaR): which Gaussians to keep.

The render stage runs it (:mod:`pointgs_stages.render`): the check needs every view rendered from the fitted
Gaussians, which is the render stage's pass over the views, so the views are rendered once for both.
"""

from __future__ import annotations

import numpy as np


def consistency_keep(seen: np.ndarray, window: int) -> np.ndarray:
    """The multi-view consistency rule: which Gaussians take part in at least ``window`` consecutive views.

    A Gaussian takes part in view ``v`` when its contribution there (sum of its compositing weights over the pixels)
    exceeds the participation threshold (``render.consistency_min_contrib``; the caller applies it, so the render
    stage holds one bool per view and Gaussian, not a float). Views are in trajectory order and the order is not
    wrapped around (the trajectory is an open sequence of rings). A Gaussian is kept when some run of ``window``
    consecutive views all see it; the rest took part in rendering in at most ``window - 1`` adjacent views and are
    deleted.

    Args:
        seen: whether each Gaussian takes part in each view, views in trajectory order. [V, N] bool.
        window: required number of consecutive views (3 in the paper).

    Returns:
        Keep mask. [N] bool. With fewer than ``window`` views, the Gaussians seen in every view are kept.
    """
    seen = np.asarray(seen, bool)
    n_views = len(seen)
    window = min(window, n_views)
    if window <= 1:
        return seen.any(axis=0)
    # run length of consecutive participation ending at each view; kept once any run reaches the window
    run = np.zeros(seen.shape[1], np.int32)
    keep = np.zeros(seen.shape[1], bool)
    for v in range(n_views):
        run = np.where(seen[v], run + 1, 0)
        keep |= run >= window
    return keep

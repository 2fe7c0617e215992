"""PointGS: unsupervised 3D point cloud segmentation through 3D Gaussian Splatting.

One module or package per stage, in data-flow order: ``ingest``, ``partition``, ``project``, ``fit``, ``render``,
``segment``, ``distill``, ``cluster``, ``align``, ``transfer``, ``group``, ``evaluate``, and the geometric
``baseline``; each runs as ``python -m pointgs_stages.<stage>``. Below them: ``geometry`` (camera maths, point-cloud
geometry), ``splat`` (rasterizer backends), ``datasets`` (readers, the synthetic generator), ``io`` (artifacts),
``optim`` (a dense Adam without torch.optim's import cost), ``cli``, ``provenance``, ``errors``. Above them:
``report`` (figures, tables) and ``ablation`` (Table 6's extra paths). ``docs/ARCHITECTURE.md`` draws the layers and where new code goes.
"""

import os

__version__ = "0.1.0"

# Stages alternate torch ops and numba kernels: two thread pools whose idle threads spin for a while after every
# parallel region and, on a machine other jobs also use, take the cores from each other (measured in
# docs/PERFORMANCE.md, "Figures behind the code"). The OpenMP runtimes read the policy when they load, so it is set
# here, before any stage module imports torch (`python -m pointgs_stages.<stage>` runs this first). A user's own
# setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# numba keeps its default (OpenMP) threading layer: with the passive policy its launches are cheap, and it runs the
# fit faster than the workqueue layer.

# Portable numerics (pointgs_stages.numerics): every numeric library reads its instruction-set switch when it loads,
# so the mode is applied here, before any stage module imports numpy, numba or torch.
from pointgs_stages import numerics as _numerics  # noqa: E402

_numerics.apply()

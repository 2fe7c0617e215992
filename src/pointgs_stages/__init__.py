"""PointGS: unsupervised 3D point cloud segmentation through 3D Gaussian Splatting.

One module per paper stage (``project``, ``fit``, ``render``, ``segment``, ``distill``, ``cluster``, ``group``,
``align``, ``transfer``, ``evaluate``) plus ``datasets`` (ingest), ``baseline``, the rasterizer backends in
``splat`` and the artifact readers/writers in ``io``. Every stage module is runnable as
``python -m pointgs_stages.<stage>``.
"""

__version__ = "0.1.0"

"""Stages that exist only for the ablation (paper Table 6), not for the PointGS pipeline itself.

- :mod:`~pointgs_stages.ablation.vote`: labels Gaussians by direct multi-view mask voting, without affinity
  features (``cluster.method: vote``, the rows before "+ affinity features").
- :mod:`~pointgs_stages.ablation.project_labels`: the projection-only path: masks on the projected point images,
  merged by the same voting, no 3D-GS.
"""

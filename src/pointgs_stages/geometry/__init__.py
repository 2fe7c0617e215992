"""Geometry shared by several stages, below them all: nothing here imports a stage.

- :mod:`~pointgs_stages.geometry.cameras`: camera maths (look-at poses, intrinsics, camera centres, back-projection
  of depth maps), the camera trajectories of the project stage and the checks of given cameras (fit, render).
- :mod:`~pointgs_stages.geometry.project_config`: the project stage's parameters, which the render stage reads to
  place its cameras.
- :mod:`~pointgs_stages.geometry.felzenszwalb`: Felzenszwalb-Huttenlocher's union-find over a weighted edge list,
  one kernel (beside its explicit-set reference) for the segment stage's pixel graphs and the superpoints.
- :mod:`~pointgs_stages.geometry.features3d`: point-cloud geometry (k-NN, local PCA, normals, floor/ceiling,
  per-segment statistics, neighbourhood context) used by the grouping and the geometric baseline.
- :mod:`~pointgs_stages.geometry.learned_grouping`: the learned dataset-level grouping (a network trained across
  the scenes, no labels) of the group stage and the baseline, with its torch-free parameters in
  :mod:`~pointgs_stages.geometry.learned_config`.
- :mod:`~pointgs_stages.geometry.scale_gate`: the scale quantile transform of mask scales and the scale gate
  applied to distilled features, in numpy (distill fits the one, cluster applies the other).
- :mod:`~pointgs_stages.geometry.transforms`: 4x4 similarity transforms taken apart (align and transfer).
"""

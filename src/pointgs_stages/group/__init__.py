"""Stage group (beyond the paper): per-scene PointGS segments -> K dataset-level classes, without ground truth.

HDBSCAN ids are per scene and their number varies, while the standard unsupervised protocol (GrowSP, LogoSP,
PointDC) Hungarian-matches K dataset-level classes. This stage pools the segments of every scene of a dataset,
describes each by handcrafted statistics of its points, and clusters the descriptors into K = ``num_classes``
classes with k-means weighted by each segment's point count (so k-means optimises what the point-level metric
counts). Every point takes its segment's class.

That is ``method: descriptors``, the default. ``method: learned`` instead trains a small network across the
dataset's scenes on k-means pseudo-labels of the segments and clusters the segments' learned features
(:mod:`pointgs_stages.group.learned`). On the shared data (mean over 3 seeds) it wins on the ScanNet sample
(26.6 against 19.2 mIoU) and loses on the synthetic demo (42.4 against 50.6) and the S3DIS room (71.2 against
74.4), so it is not the default.

Descriptor of a segment (feature groups, each standardised over the dataset under point-count weights, a group's
columns sharing its weight; geometry from :mod:`pointgs_stages.geometry.features3d`, as the geometric baseline uses):

* ``verticality``: ``|n_up|`` of the segment's own PCA normal and the mean ``|n_up|`` of its points' normals;
* ``normals``: normal-orientation histogram, the fraction of the segment's points whose normal is horizontal-
  surface-like (``|n_up| > 0.8``), oblique, or wall-like (``|n_up| < 0.3``);
* ``height``: centroid height normalised between the scene's floor (0) and ceiling (1);
* ``extent_up``: normalised bottom and top of the segment;
* ``colour``: mean CIE Lab and the standard deviation of L;
* ``planarity``: of the segment's point covariance;
* ``size``: log of the segment's two largest extents;
* ``context``: what surrounds the segment's points: the mean over its points of the mean and standard deviation,
  in the grid cell around each point at every scale of ``context_scales``, of height above the floor (metres),
  ``|n_up|`` and Lab colour (:func:`pointgs_stages.geometry.features3d.neighbourhood_context`). A segment's own statistics
  cannot tell a cabinet front from the wall beside it, or a bed from a table top; what stands around it can.

Per-point normals are voxel normals (PCA of the ``normal_k`` nearest voxel centroids of a ``voxel_size`` grid),
floor and ceiling come from the histogram of heights weighted by ``|n_up|`` (both as in the baseline). Points with a
negative segment id (unassigned by transfer, if any) are grouped as one extra segment of their scene; their
``segments`` output keeps the raw id.

CLI (``--points`` and ``--point-labels`` repeated, one pair per scene in the same order)::

    python -m pointgs_stages.group --points a/points.h5 --points b/points.h5 \
        --point-labels a/point_labels.h5 --point-labels b/point_labels.h5 \
        --classes results/{ds}/classes.h5 --model results/{ds}/group_model.h5 --config '{"num_classes": 13}'

``--model`` receives the checkpoint: what classifies a new segment (:func:`pointgs_stages.group.stage.group_dataset`).

Modules:

- :mod:`~pointgs_stages.group.config`: :class:`GroupConfig`, the feature groups and their default weights.
- :mod:`~pointgs_stages.group.descriptors`: ``method: descriptors``, the segment descriptors and their k-means.
- :mod:`~pointgs_stages.group.learned`: ``method: learned``, the network trained across the dataset (also used by
  the geometric baseline's ``grouping: learned``).
- :mod:`~pointgs_stages.group.stage`: reading the scenes one at a time, :func:`group_dataset`, ``run`` and ``main``.
"""

"""Stage group (beyond the paper): per-scene PointGS segments -> K dataset-level classes, without ground truth.

HDBSCAN ids are per scene and their number varies, while the standard unsupervised protocol (GrowSP, LogoSP,
PointDC) Hungarian-matches K dataset-level classes. This stage pools the scenes of a dataset and names every
scene's *units* with one of K = ``num_classes`` classes; every point takes its unit's class.

Units (``seams``, :mod:`pointgs_stages.geometry.seams`): every room is cut into parts before it is projected (a
lower and an upper half at least) and each part is segmented on its own, so a wall, a door or a wardrobe the cut
runs through arrives as two segments, which the grouping would name apart. Two segments of different parts that
continue one surface across the seam, and meet mostly each other there, are merged back into one unit first.

Units (``surfaces``, :mod:`pointgs_stages.geometry.surfaces`): PointGS's segments are pure but a large surface
arrives in pieces (a real ScanNet floor in 17-28 segments of one part, cut where the 2D masks were cut, some of it
riding in the segments of the furniture on it), and the pieces of one floor would be named apart. So each scene's
large horizontal planes (floors, ceilings, large table tops), found from its flat geometric superpoints
(:mod:`pointgs_stages.geometry.superpoints`) and grown over the voxels that lie on them, replace the segments they
cut through; every other point keeps its segment. Vertical planes stay off by default (``surfaces.vertical``): a
wall's plane also holds the board or door that hangs flat on it. The planes that bound the room (nothing of the scan
below a floor, above a ceiling) are named by that role, one class per role over the dataset
(``surfaces.boundaries``), and the k-means names the rest, each free unit then taking the nearest of all the
classes' centres (:func:`pointgs_stages.geometry.kmeans.kmeans_with_fixed`).

Naming the units (``method``):

* ``learned`` (the default, :mod:`pointgs_stages.geometry.learned_grouping`): a small network trained across the dataset's
  scenes on k-means pseudo-labels of their geometric superpoints (GrowSP-style), then k-means of the units' learned
  features beside their own input statistics;
* ``descriptors``: k-means of handcrafted unit descriptors (below), weighted by point count.

Descriptor of a unit (feature groups, each standardised over the dataset under point-count weights, a group's
columns sharing its weight; geometry from :mod:`pointgs_stages.geometry.features3d`, as the geometric baseline uses):

* ``verticality``: ``|n_up|`` of the unit's own PCA normal and the mean ``|n_up|`` of its points' normals;
* ``normals``: normal-orientation histogram, the fraction of the unit's points whose normal is horizontal-
  surface-like (``|n_up| > 0.8``), oblique, or wall-like (``|n_up| < 0.3``);
* ``height``: centroid height normalised between the scene's floor (0) and ceiling (1);
* ``extent_up``: normalised bottom and top of the unit;
* ``colour``: mean CIE Lab and the standard deviation of L;
* ``planarity``: of the unit's point covariance;
* ``size``: log of the unit's two largest extents;
* ``context``: what surrounds the unit's points: the mean over its points of the mean and standard deviation,
  in the grid cell around each point at every scale of ``context_scales``, of height above the floor (metres),
  ``|n_up|`` and Lab colour (:func:`pointgs_stages.geometry.features3d.neighbourhood_context`).

Per-point normals are voxel normals (PCA of the ``normal_k`` nearest voxel centroids of a ``voxel_size`` grid),
floor and ceiling come from the histogram of heights weighted by ``|n_up|`` (both as in the baseline). Points with a
negative segment id (unassigned by transfer, if any) are grouped as one extra segment of their scene; their
``segments`` output keeps the raw id, and ``units`` holds what was named.

CLI (``--points`` and ``--point-labels`` repeated, one pair per scene in the same order)::

    python -m pointgs_stages.group --points a/points.h5 --points b/points.h5 \
        --point-labels a/point_labels.h5 --point-labels b/point_labels.h5 \
        --classes results/{ds}/classes.h5 --model results/{ds}/group_model.h5 --config '{"num_classes": 13}'

``--model`` receives the checkpoint: what classifies a new segment (:func:`pointgs_stages.group.stage.group_dataset`).

Modules:

- :mod:`~pointgs_stages.group.config`: :class:`GroupConfig` (with ``surfaces``, ``learned``), the feature groups and
  their default weights.
- :mod:`~pointgs_stages.group.descriptors`: ``method: descriptors``, the segment descriptors and their k-means.
- ``method: learned``, the network trained across the dataset, is :mod:`pointgs_stages.geometry.learned_grouping`
  (with its parameters in :mod:`pointgs_stages.geometry.learned_config`), below the stages, since the geometric
  baseline's ``grouping: learned`` uses it too.
- :mod:`~pointgs_stages.group.stage`: reading the scenes one at a time, :func:`group_dataset`, ``run`` and ``main``.
"""

"""Segment stage: automatic multi-granularity 2D masks on every dense render, each with a 3D scale.

``renders.h5 ──segment──► masks.h5``. The distill stage lifts these masks into 3D (SAGA / GARField style): every
mask carries the 3D scale of the surface it covers, so the affinity features can learn at which scale two pixels
belong together.

Two maskers (``segment.masker``):

* ``graph`` (default, no weights): a Felzenszwalb-Huttenlocher graph segmentation of each render on 8-neighbour
  edges whose weight combines the colour difference (CIE Lab), a depth-discontinuity term and a normal-change term
  computed from the rendered depth. Level 0 is the pixel-graph segmentation (union-find with the internal-difference
  criterion) with the finest ``k``; each coarser level merges the previous level's regions on their adjacency graph
  (mean edge weight along each boundary <= k / region size, see
  :func:`~pointgs_stages.segment.felzenszwalb.merge_regions`) with a larger ``k``, so coarser masks are unions of finer
  ones (the masks of a view form a laminar family: nested or disjoint). Pixels never merge across a strong depth
  discontinuity (``depth_break``) and regions never merge across a boundary made mostly of such edges, so an object
  in front of a wall never joins the wall directly; a board on a wall (same plane, other colour) is cut by the
  colour term.
* ``sam``: segment_anything's ``SamAutomaticMaskGenerator`` with SAGA's settings. SAM masks get level ``-1``
  (unknown granularity): their granularity is carried by the 3D scale, and levels by area quantiles would invent an
  ordering SAM does not give.

Mask scale (GARField / SAGA): erode the mask with a 3x3 kernel, back-project the remaining pixels with the rendered
depth into world coordinates, ``s = 2 * sqrt(std(X)^2 + std(Y)^2 + std(Z)^2)``. A mask with no pixel of valid depth
after erosion is dropped and counted (``dropped_no_depth``).

masks.h5 (docs/ARTIFACTS.md): ``runs``/``offsets`` (RLE, io/masks.py), ``view``, ``level``, ``area``, ``scale`` per
mask, masks in view order (each view one contiguous range). Graph masks: a region that does not grow from one level
to the next is stored once, at its finest level (``keep_duplicates`` stores it again), so level ``l``'s partition is
the maximal masks among those with level <= l. Every mask lies on surface pixels only (alpha >= 0.5, depth > 0).
Attributes: ``width``, ``height``, ``n_views`` (of renders.h5), ``segmented_views`` (list), ``masker``,
``dropped_no_depth``, ``levels`` (JSON list describing each level value).

Readers: :func:`~pointgs_stages.segment.masks_file.load_view_masks` (or
:class:`~pointgs_stages.segment.masks_file.MaskFile` for many views) give one view's masks as dense booleans.

Modules:

- :mod:`~pointgs_stages.segment.config`: ``SegmentConfig``, ``ViewMasks``, the surface and minimum-area rules both
  maskers share.
- :mod:`~pointgs_stages.segment.depth_geometry`: normals of the rendered depth (numpy reference, numba kernel).
- :mod:`~pointgs_stages.segment.mask_scales`: the 3D scale of a mask, or of every region of a partition at once.
- :mod:`~pointgs_stages.segment.felzenszwalb`: the region-level merge of the coarser levels (numba kernel beside its
  pure-Python reference); the pixel level's union-find is :mod:`pointgs_stages.geometry.felzenszwalb`, the kernel the
  superpoints share.
- :mod:`~pointgs_stages.segment.graph_masker`: edge weights on colour and geometry, the nested partitions of a view
  and its masks (``masker: graph``).
- :mod:`~pointgs_stages.segment.sam`: the SAM adapter (``masker: sam``).
- :mod:`~pointgs_stages.segment.masks_file`: ``MaskFile`` and ``load_view_masks``, readers of masks.h5.
- :mod:`~pointgs_stages.segment.views`: the input views (renders.h5 or views.h5) and one view's masks as RLE.
- :mod:`~pointgs_stages.segment.contact_sheet`: the contact sheet PNG.
- :mod:`~pointgs_stages.segment.stage`: the worker pool, ``run`` and ``main``.

Back-projection (:func:`~pointgs_stages.geometry.cameras.backproject`,
:func:`~pointgs_stages.geometry.cameras.camera_to_world`) is shared camera maths in :mod:`pointgs_stages.geometry`.
"""

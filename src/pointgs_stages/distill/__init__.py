"""Stage distill: SAGA's scale-aware contrastive learning of an affinity feature per Gaussian (PointGS Sec. 3.3).

Geometry is frozen. Every Gaussian carries a learnable D-dimensional feature (D = 32). A scale gate
``S(q) = sigmoid(Linear(1, D)(q))`` multiplies the rendered features, where ``q`` is a mask's 3D scale put through a
uniform quantile transform fitted on all mask scales of the scene part, so gate inputs (and the paper's "scale gate
0.4" used by the cluster stage) are quantiles in [0, 1].

One iteration (facts from SAGA's ``train_contrastive_feature.py``; the code here is our own):

1. One view; ``pixels_per_iter`` pixels covered by at least one mask (1000 by default,
   :class:`~pointgs_stages.distill.config.DistillConfig`), split at random into blocks of at most
   ``pair_block_size`` (250): pairs are formed within each block and the blocks' losses averaged, so the pair terms
   cost ``P x block x S`` instead of SAGA's all pairs, ``P^2 x S``, while every sampled pixel still gets a gradient
   (``pair_block_size >= pixels_per_iter`` forms all pairs, as SAGA does).
2. ``scales_per_iter`` scales: random masks' scales, each jittered towards the next smaller mask scale, plus the
   smallest mask's scale jittered towards 0 and one scale above the largest. With the view's masks sorted by scale
   (finest first) a sampled scale is a threshold ``t``: masks ``a < t`` are finer than the scale, masks ``a >= t``
   are coarse enough. At threshold ``t`` each pixel belongs to its tightest coarse-enough mask (smallest ``a >= t``);
   two pixels correspond (``Corr_m = 1``) when they share that tightest mask, or share any finer mask (being
   together at a fine scale implies being together at every coarser one). The scale above the largest has no
   coarse-enough mask, so it asks pixels that share any mask to agree.
3. ``Corr_f`` = cosine similarity of the gated, L2-normalised rendered features, within each pixel block (its
   upper triangle, by BLAS ``ssyrk``; the feature gradient by ``ssymm``). Loss (the paper's Eq. 4):
   ``(1 - 2 Corr_m) max(Corr_f, 0)`` averaged separately over the positive and the negative pairs of a block and
   the scales, each pair weighted by 1..10 (pairs of small masks weigh more: weight ~ 1 / (mean mask area of u1 x that
   of u2), min-max scaled to [1, 10]). Pairs that SAGA keeps: pairs whose correspondence differs across the sampled
   scales, hard positives (similarity < 0.75 at a positive scale), hard negatives (similarity > 0.5 at a negative
   scale), and a random share of the remaining consistent pairs (about half the inconsistent count each).
4. Plus ``norm_weight * (1 - mean_u ||F(u)||)^2`` on the rendered (ungated) features, with the per-Gaussian
   features normalised before rendering, which keeps rendered features of opaque surfaces near unit length.

Per-Gaussian features are smoothed before rendering: the mean of the L2-normalised raw features of the Gaussian's
``knn_smooth`` nearest Gaussians (centres, computed once), renormalised; during training a random half of the
neighbours is used each iteration (SAGA's dropout 0.5), the output uses all of them.

Rendering is a sparse product. Geometry is frozen, so every view's per-pixel compositing weights are computed once
by the rasterizer (``splat.composite_weights``) and kept as a CSR matrix over a pool of mask-covered pixels
(``pixel_pool_per_view`` pixels, at most ``max_entries_per_pixel`` heaviest entries each, float32). A sampled
pixel's feature is then a few dozen multiply-adds. Features are updated with lazy (sparse) Adam: only the rows of
Gaussians that reached a sampled pixel (and their smoothing neighbours) move in an iteration.

CLI::

    python -m pointgs_stages.distill --gaussians p0/gaussians.ply --renders p0/renders.h5 --masks p0/masks.h5 \\
        --features p0/features.h5 --config '{"iterations": 1000}'

Modules:

- :mod:`~pointgs_stages.distill.config`: :class:`DistillConfig`, the stage's parameters.
- :mod:`~pointgs_stages.distill.smoothing`: kNN smoothing of the per-Gaussian features and ``unit_rows``.
- :mod:`~pointgs_stages.distill.sparse_rows`: row-sparse operations on the feature table: ``bag_sum`` (weighted
  row sums, the smoothing mean and the compositing), ``unique_inverse`` and ``LazyAdam``.
- :mod:`~pointgs_stages.distill.view_weights`: a view's compositing weights from the rasterizer, pooled over
  mask-covered pixels as CSR rows (``pool_weights`` beside ``pool_weights_reference``).
- :mod:`~pointgs_stages.distill.mask_bounds`: a view's masks as run-length boundaries (``ViewMaskBounds``,
  ``view_masks``), covered pixels and mask membership of sampled pixels.
- :mod:`~pointgs_stages.distill.pair_loss`: scale sampling, the scale-conditioned correspondence, SAGA's pair
  selection and the pair loss (the fused numba kernels, ``PairLoss``, beside their references).
- :mod:`~pointgs_stages.distill.training`: the torch scale gate and ``train_features``, the optimisation loop.
  The gate's numpy half (the scale quantile transform and the gate applied), which the cluster stage uses too, is
  :mod:`pointgs_stages.geometry.scale_gate`.
- :mod:`~pointgs_stages.distill.stage`: the stage's I/O, ``run`` and ``main``.
"""

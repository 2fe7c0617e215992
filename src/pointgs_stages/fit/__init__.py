"""Stage fit: 3D Gaussian Splatting fitted to the projected views of a point-cloud part, on the CPU or a GPU.

``python -m pointgs_stages.fit --points points.h5 --views p0/views.h5 --gaussians p0/gaussians_fit.ply
--metrics p0/fit.json --config '{...}'``

What it does (paper Sec. 3.2-3.3, following the 3D-GS trainer of Kerbl et al. 2023):

1. Initialise one Gaussian per input point of the part (``views.h5 point_index`` into ``points.h5``), voxel-
   downsampled to at most ``max_init_gaussians`` (the voxel size is searched so that the number of occupied voxels
   fits; each voxel's points are averaged): colour from RGB (SH degree 0 unless ``sh_degree`` > 0), isotropic scale
   from the mean distance to the 3 nearest neighbours (log), opacity ``init_opacity`` (logit), identity rotation.
2. Optimise with Adam, one random training view per iteration (a fresh permutation each epoch), loss
   ``(1 - ssim_weight) * L1 + ssim_weight * D-SSIM``, per-parameter learning rates as 3D-GS with an exponentially
   decaying position rate scaled by the scene extent (3D-GS's: 1.1 x the largest camera-centre distance from the
   cameras' mean), densification (clone small / split large Gaussians whose mean view-space positional gradient
   exceeds ``densify_grad_threshold`` in 3D-GS's NDC units) and opacity pruning at each densification step, and a
   stop, after ``densify_until``, once the validation views' PSNR gains under ``stop_min_gain_db`` in
   ``validate_every`` iterations. 3D-GS's
   opacity reset (and the big-Gaussian pruning that follows it) runs only with ``opacity_reset_every`` > 0; the
   default, 0 (:class:`~pointgs_stages.fit.config.FitConfig`), leaves it out because a reset needs more iterations
   to recover from than the CPU budget holds.
3. Write ``gaussians_fit.ply`` (INRIA layout) and ``fit.json``. The paper's multi-view consistency check (Sec. 3.3)
   follows in the render stage (:mod:`pointgs_stages.render`), on the pass over every view that stage makes
   anyway, with its rule (:func:`pointgs_stages.render.consistency_keep`).

Background and holes. The projected views are sparse: pixels where no point landed have depth 0. Two kinds exist:
genuine background (nothing of the part behind the pixel) and holes between projected points on a surface.
Fitting holes as background would make the Gaussians shrink into a dotted copy of the projection; masking all
depth-0 pixels would let Gaussians drift into empty space unpunished. So the foreground mask (depth > 0) is closed
morphologically with a ``(2 * hole_close_px + 1)`` square; depth-0 pixels inside the closed mask are holes and are
left out of the loss (their target is replaced by the detached render), depth-0 pixels outside it are background
and are fitted to the fixed ``background`` colour. PSNR is measured on the same pixels (foreground + background,
holes excluded); ``fit.json`` also reports it over all pixels.

Back-face culling: with ``project.backface_cull: true`` (off by default, ``ProjectConfig.backface_cull``) the
project stage culls the near walls per view (a "dollhouse" view), which no single set of 3D Gaussians can reproduce:
a wall must be opaque seen from inside and absent seen from outside, and the fit settles on half-transparent near
walls (visible in renders.png). With the default every view is a plain z-buffer of the points, consistent with one
opaque scene (a near wall hides what lies behind it). Culling Gaussians by an oriented normal in fit and render
would remove the conflict; it needs normals stored in the PLY.

Held-out views: every ``holdout_every``-th view of the trajectory (indices 0, 8, 16, ... as 3D-GS's ``llffhold``)
is never trained on; its PSNR is reported as ``psnr_heldout``, and ``psnr_train`` over 16 training views spread
over the trajectory.

Modules:

- ``config``: :class:`FitConfig`, the stage's parameters.
- ``views``: loading views.h5 and the part's points, the hold-out split, the hole/background masks (the camera
  checks it shares with the render stage are in :mod:`pointgs_stages.geometry.cameras`, the rasterizer camera
  from numpy matrices is :func:`pointgs_stages.splat.make_camera`).
- ``model``: initialisation (voxel downsampling, scene extent) and the position learning-rate schedule
  (:func:`expon_lr`); the trainable :class:`~pointgs_stages.splat.model.GaussianModel` with its Adam state and
  neighbour scales, which the render stage renders with too, is in :mod:`pointgs_stages.splat.model`.
- ``densify``: 3D-GS's clone / split / prune step (:func:`densify_and_prune`).
- ``losses``: the photometric losses (L1, SSIM / D-SSIM, PSNR) in torch.
- ``fused_ssim``: SSIM and its analytic gradient in fused numba passes (the training loss's D-SSIM on the CPU),
  tested against ``losses.ssim``.
- ``training``: the optimisation loop (:func:`fit_gaussians`) and the per-view evaluation.
- ``stage``: :func:`run` and :func:`main`, the CLI of ``python -m pointgs_stages.fit``.
"""

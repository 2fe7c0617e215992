$schema: https://json-schema.org/draft/2020-12/schema
description: PointGS workflow configuration (config/config.yaml). The stage sections' keys, types, defaults, bounds and
  descriptions are written from the stages' config dataclasses (each key's description from its entry in the dataclass
  docstring) by workflow/scripts/config_schema.py; tests/test_config_schema.py and tests/test_config_bounds.py fail where
  they differ.
type: object
additionalProperties: false
properties:
  default_dataset:
    type: string
    default: demo
    description: dataset run by `snakemake` with no target
  numerics:
    type: string
    enum:
    - portable
    - native
    default: portable
    description: instruction set of every numeric library in every job. `portable` pins numba, torch (ATen, MKL, oneDNN),
      OpenBLAS, numpy and OpenCV to x86-64-v3 (AVX2 + FMA), so the same commit and config give the same bits on any x86-64
      machine that has it; `native` lets each library use the host's widest instructions (AVX-512 where present), whose
      results differ from machine to machine in the last bits and, through the grouping, in the labels. On a CPU without
      x86-64-v3 (or not x86-64) portable falls back to native with a warning. See docs/WORKFLOW.md, Reproducibility.
  datasets_dir:
    type: string
    default: config/datasets
    description: folder of dataset declarations, one <name>.yaml each
  s3dis_root:
    type: string
    default: data/s3dis/Stanford3dDataset_v1.2_Aligned_Version
    description: S3DIS root, referenced by config/datasets/s3dis_area5.yaml as {s3dis_root}
  scannet_root:
    type: string
    default: data/scannet
    description: ScanNet v2 root (holding scans/ and scannetv2_val.txt), referenced as {scannet_root}
  scannet_sample_root:
    type: string
    default: ../shared/data/scannet_sample
    description: the four real ScanNet v2 scans of two rooms shipped beside the project (scans/ and scenes.txt), referenced
      by config/datasets/scannet_sample.yaml as {scannet_sample_root}
  datasets:
    type: object
    default: {}
    description: dataset declarations (merged from datasets_dir; entries given here win); each validated against dataset.schema.yaml
    additionalProperties:
      type: object
  partition:
    type: object
    additionalProperties: false
    default: {}
    description: Parameters of the partition stage.
    properties:
      mode:
        enum:
        - auto
        - halves
        - none
        default: auto
        description: '``auto`` (pieces along the longest axis, then halves), ``halves`` (median split of the shortest
          axis only) or ``none`` (one part).'
      max_length_m:
        type: number
        default: 7.0
        description: rooms longer than this (longest axis) are cut into pieces (auto mode).
        exclusiveMinimum: 0
      min_piece_m:
        type: number
        default: 4.0
        description: shortest allowed piece.
        exclusiveMinimum: 0
      max_piece_m:
        type: number
        default: 7.0
        description: longest allowed piece.
        exclusiveMinimum: 0
      half_elevation_deg:
        type: number
        default: 45.0
        description: 'elevation range of the halves: the lower part is viewed from 0 to +this, the upper part from 0 to
          -this.'
        exclusiveMinimum: 0
        exclusiveMaximum: 90
      robust_percentile:
        type: number
        default: 0.1
        description: extents are measured between this percentile and its complement, so a few stray points do not change
          the number of pieces or the split axis.
        minimum: 0
        exclusiveMaximum: 50
  project:
    type: object
    additionalProperties: false
    default: {}
    description: Parameters of the project stage (also used by ``render`` to place its cameras via ``make_trajectory``).
    properties:
      trajectory:
        enum:
        - surround
        - tiled
        default: surround
        description: '``surround`` (spiral orbit, paper default) or ``tiled`` (grid of cameras over the part).'
      num_views:
        type: integer
        default: 150
        description: 'number of views V (paper: 150).'
        minimum: 1
      elevation_step_deg:
        type: number
        default: 0.5
        description: 'elevation change per view (paper: 0.5).'
        exclusiveMinimum: 0
      azimuth_step_deg:
        type: number
        default: 7.5
        description: 'azimuth change per view (paper: 7.5).'
      elevation_start_deg:
        type: number
        default: 0.0
        description: first elevation when the part has none (partition mode ``none``).
      elevation_end_deg:
        type:
        - number
        - 'null'
        default: 45.0
        description: elevation bound when the part has none; the sweep ping-pongs inside [start, end]; null = unbounded.
      up_axis:
        type: string
        default: auto
        description: 'up direction for parts without a split axis: ``auto`` (shortest extent), ``x``, ``y`` or ``z``.'
      width:
        type: integer
        default: 256
        description: 'image width in pixels (paper: 770; CPU default 256).'
        minimum: 1
      height:
        type: integer
        default: 256
        description: image height in pixels.
        minimum: 1
      fov_deg:
        type: number
        default: 60.0
        description: field of view across the smaller image side, degrees.
        exclusiveMinimum: 0
        exclusiveMaximum: 180
      fill_fraction:
        type: number
        default: 0.95
        description: the part's bounding sphere spans this fraction of the field of view.
        maximum: 1
        exclusiveMinimum: 0
      radius_scale:
        type: number
        default: 1.0
        description: extra factor on the orbit radius.
        exclusiveMinimum: 0
      tiled_tilt_deg:
        type: number
        default: 30.0
        description: outward tilt of the tiled cameras at the grid border.
      tiled_overlap:
        type: number
        default: 1.5
        description: footprint of one tiled camera on the far bound, in grid cells.
      splat_knn:
        type: integer
        default: 8
        description: the point spacing is the distance to this neighbour.
        minimum: 1
      splat_scale:
        type: number
        default: 0.6
        description: disc radius in units of the point spacing.
        exclusiveMinimum: 0
      max_splat_px:
        type: number
        default: 6.0
        description: cap on the disc radius in pixels.
        exclusiveMinimum: 0
      near_m:
        type: number
        default: 0.05
        description: points closer to the camera than this are not drawn.
        exclusiveMinimum: 0
      backface_cull:
        type: boolean
        default: false
        description: cull points whose interior-oriented normal faces away from the camera.
      normal_knn:
        type: integer
        default: 16
        description: neighbours for the PCA normals (backface culling only).
        minimum: 1
      coverage_min_views:
        type: integer
        default: 3
        description: a point counts as covered when visible in at least this many views.
        minimum: 1
      views_per_chunk:
        type: integer
        default: 16
        description: views rendered together (z-buffer memory 12 bytes x pixels x chunk).
        minimum: 1
      contact_sheet_views:
        type: integer
        default: 12
        description: views shown on the contact sheet.
        minimum: 0
  fit:
    type: object
    additionalProperties: false
    default: {}
    description: Parameters of the fit stage.
    properties:
      iterations:
        type: integer
        default: 500
        description: 'optimisation steps (one training view each), the most a fit runs: it stops earlier when the validation
          PSNR stops improving (``validate_every``, ``stop_min_gain_db``). The learning-rate schedule runs over all of
          them.'
        minimum: 1
      max_init_gaussians:
        type: integer
        default: 60000
        description: budget of initial Gaussians; more input points are voxel-downsampled to it.
        minimum: 1
      sh_degree:
        type: integer
        default: 0
        description: 'degree of the view-dependent colour (0: one RGB per Gaussian). Higher degrees are trained from the
          start (no progressive degree schedule).'
        minimum: 0
        maximum: 3
      init_opacity:
        type: number
        default: 0.5
        description: opacity of every initial Gaussian. 3D-GS starts SfM points at 0.1; our points are dense samples of
          the surfaces themselves, and 0.5 lets pixels saturate after a few layers, so the rasterizer composites fewer
          semi-transparent layers per pixel (docs/RESULTS.md, "Fit").
        exclusiveMinimum: 0
        exclusiveMaximum: 1
      lr_means:
        type: number
        default: 0.00016
        description: 'initial learning rate of the positions, times the scene extent (3D-GS: 1.6e-4).'
        minimum: 0
      lr_means_final:
        type: number
        default: 1.6e-06
        description: final position rate, times the scene extent, reached exponentially at the last iteration.
      lr_sh:
        type: number
        default: 0.0025
        description: learning rate of the degree-0 SH coefficient (higher degrees use lr_sh / 20 as 3D-GS).
        minimum: 0
      lr_opacity:
        type: number
        default: 0.05
        description: learning rate of the opacity logits.
        minimum: 0
      lr_scales:
        type: number
        default: 0.005
        description: learning rate of the log scales.
        minimum: 0
      lr_quats:
        type: number
        default: 0.001
        description: learning rate of the rotations.
        minimum: 0
      ssim_weight:
        type: number
        default: 0.2
        description: weight lambda of D-SSIM in the loss.
        minimum: 0
        maximum: 1
      densify_from:
        type: integer
        default: 100
        description: first iteration at which densification runs.
        minimum: 0
      densify_until:
        type: integer
        default: 300
        description: last iteration at which densification runs.
        minimum: 0
      densify_every:
        type: integer
        default: 100
        description: densification interval in iterations.
        minimum: 1
      densify_grad_threshold:
        type: number
        default: 0.0002
        description: mean view-space positional gradient, in 3D-GS's NDC units (pixel gradient times half the image size),
          above which a Gaussian is cloned or split.
      densify_percent_dense:
        type: number
        default: 0.01
        description: Gaussians whose largest scale is above this fraction of the scene extent are split, the others cloned.
      max_gaussians:
        type: integer
        default: 100000
        description: cap on the number of Gaussians; densification takes the largest gradients first.
        minimum: 1
      opacity_prune_threshold:
        type: number
        default: 0.005
        description: Gaussians below this opacity are removed at each densification step.
      prune_max_scale_fraction:
        type: number
        default: 0.1
        description: after the first opacity reset, Gaussians larger than this fraction of the scene extent are removed
          (3D-GS's big-point pruning in world space).
      opacity_reset_every:
        type: integer
        default: 0
        description: interval of the opacity reset (to at most 0.01); 0 disables it.
        minimum: 0
      holdout_every:
        type: integer
        default: 8
        description: every n-th view (0, n, 2n, ...) is held out of training for evaluation; 0 holds out none. With ``validate_every``,
          every second held-out view (n, 3n, ...) is the validation set of the stopping rule and ``psnr_heldout`` is measured
          on the others (0, 2n, ...).
        minimum: 0
      validate_every:
        type: integer
        default: 50
        description: after ``densify_until``, the validation views' PSNR is measured every this many iterations; 0 measures
          none and runs all ``iterations``.
        minimum: 0
      stop_min_gain_db:
        type: number
        default: 0.05
        description: the fit stops when the validation PSNR gained less than this (dB) since the previous measurement;
          0 stops only when it fell.
        minimum: 0
      hole_close_px:
        type: integer
        default: 2
        description: radius in pixels of the closing that tells holes (ignored) from background (fitted).
        minimum: 0
      backend:
        type: string
        default: auto
        description: rasterizer backend ("auto", "cpu", "reference", "gsplat").
      seed:
        type: integer
        default: 0
        description: random seed (view order, split sampling).
      background:
        type: array
        items:
          type: number
        default:
        - 0.0
        - 0.0
        - 0.0
        description: background colour RGB in [0, 1].
      log_every:
        type: integer
        default: 100
        description: log the loss every this many iterations (and at least every ten seconds).
  render:
    type: object
    additionalProperties: false
    default: {}
    description: Parameters of the render stage.
    properties:
      backend:
        type: string
        default: auto
        description: rasterizer backend ("auto", "cpu", "reference", "gsplat").
      background:
        type: array
        items:
          type: number
        default:
        - 0.0
        - 0.0
        - 0.0
        description: background colour RGB in [0, 1] (use the fit stage's).
      sh_degree:
        type:
        - integer
        - 'null'
        default: null
        description: SH degree to evaluate; None = the file's degree (view-dependent colour), 0 = base colour only.
        minimum: 0
        maximum: 3
      depth_alpha_threshold:
        type: number
        default: 0.5
        description: pixels with accumulated alpha below this get depth 0 (no surface).
        maximum: 1
        exclusiveMinimum: 0
      contact_sheet_views:
        type: integer
        default: 8
        description: number of views (evenly spread over the trajectory) on the contact sheet.
        minimum: 1
      consistency_check:
        type: boolean
        default: true
        description: run the multi-view consistency pruning (an ablation row of the paper).
      consistency_window:
        type: integer
        default: 3
        description: number of consecutive views of the trajectory a Gaussian must contribute to (3 in the paper).
        minimum: 1
      consistency_min_contrib:
        type: number
        default: 0.0
        description: a Gaussian takes part in a view when its summed compositing weight there exceeds this (in pixels).
        minimum: 0
      trajectory:
        type: object
        default: {}
        description: the project stage's config, used to place cameras when no views.h5 is given.
  segment:
    type: object
    additionalProperties: false
    default: {}
    description: Configuration of the segment stage (config section ``segment``).
    properties:
      masker:
        enum:
        - graph
        - sam
        default: graph
        description: '``"graph"`` (built-in graph segmentation on colour + geometry, no weights) or ``"sam"`` (segment_anything''s
          automatic mask generator; optional extra, see ``sam_checkpoint``).'
      levels:
        type: array
        items:
          type: number
        default:
        - 0.5
        - 16.0
        - 64.0
        - 256.0
        - 512.0
        - 1024.0
        description: 'graph masker: Felzenszwalb ``k`` of each granularity level, finest first, strictly increasing, in
          pixels of a 256x256 render (scaled by H*W / 256^2). ``levels[0]`` is the pixel-graph segmentation; each further
          level merges adjacent regions of the previous level when the mean edge weight along their boundary is <= k /
          (size of the larger one), so masks are nested across levels. Edge weights are about "Lab distance / 100" plus
          the geometry terms: k = 256 merges two regions of up to 1000 pixels across a boundary of mean weight 0.256.'
      colour_weight:
        type: number
        default: 1.0
        description: weight of the colour term (Euclidean CIE Lab distance / 100 of the pre-blurred render).
        minimum: 0
      depth_weight:
        type: number
        default: 4.0
        description: 'weight of the geometry term: the relative depth difference of two neighbours after removing the
          local plane (point-to-plane distance / depth; a slanted wall gives ~0, an occlusion edge ~ the relative depth
          gap), capped at 1.'
        minimum: 0
      normal_weight:
        type: number
        default: 0.2
        description: weight of the normal term ``1 - n_i . n_j`` (normals from back-projected depth gradients).
        minimum: 0
      depth_break:
        type:
        - number
        - 'null'
        default: 0.1
        description: geometry term above which an edge is cut for good (never merged at any level), e.g. 0.1 = a 10 %
          depth gap not explained by the local plane. None disables the hard cut.
        exclusiveMinimum: 0
      min_area_fraction:
        type: number
        default: 0.0009765625
        description: regions smaller than this share of the image are merged into a neighbour, and masks smaller than
          it are dropped (64 px at 256x256 = 1/1024).
        minimum: 0
        exclusiveMaximum: 1
      sigma:
        type: number
        default: 0.8
        description: Gaussian pre-blur (pixels, at 256x256; scaled with resolution) of the render before the colour term.
        minimum: 0
      normal_sigma:
        type: number
        default: 1.0
        description: spatial sigma (pixels at 256x256) of the bilateral smoothing of the depth before computing normals,
          which keeps rendering noise in the depth from turning into normal noise. 0 = raw depth.
        minimum: 0
      normal_depth_tolerance:
        type: number
        default: 0.02
        description: 'range sigma of that bilateral filter, in log depth (0.02 = 2 % relative depth): pixels across a
          larger depth gap do not smooth each other.'
        exclusiveMinimum: 0
      keep_duplicates:
        type: boolean
        default: false
        description: 'graph masker: also write a coarse-level mask identical to a finer one (a region that did not grow).
          False writes each distinct region once, at the finest level where it appears.'
      sam_checkpoint:
        type:
        - string
        - 'null'
        default: null
        description: 'path of the SAM checkpoint (``.pth``); required for ``masker: sam``.'
      sam_model_type:
        type: string
        default: vit_h
        description: 'SAM backbone matching the checkpoint: ``vit_h``, ``vit_l`` or ``vit_b``.'
      sam_points_per_side:
        type: integer
        default: 32
        description: 'SamAutomaticMaskGenerator ``points_per_side`` (SAGA: 32).'
      sam_pred_iou_thresh:
        type: number
        default: 0.88
        description: '``pred_iou_thresh`` (SAGA: 0.88).'
      sam_box_nms_thresh:
        type: number
        default: 0.7
        description: '``box_nms_thresh`` (SAGA: 0.7).'
      sam_stability_score_thresh:
        type: number
        default: 0.95
        description: '``stability_score_thresh`` (SAGA: 0.95).'
      sam_min_mask_region_area:
        type: integer
        default: 100
        description: '``min_mask_region_area`` (SAGA: 100).'
      sam_device:
        type: string
        default: auto
        description: torch device for SAM; ``"auto"`` = CUDA when available, else CPU.
      max_views:
        type:
        - integer
        - 'null'
        default: null
        description: segment only this many views, evenly spaced over the renders (None = all). Masks keep the renders'
          view indices.
        minimum: 1
      contact_sheet_views:
        type: integer
        default: 4
        description: number of views shown in the contact sheet PNG.
        minimum: 0
  distill:
    type: object
    additionalProperties: false
    default: {}
    description: Parameters of the distill stage.
    properties:
      feature_dim:
        type: integer
        default: 32
        description: 'D, the affinity feature''s dimension (paper and SAGA: 32).'
        minimum: 1
      iterations:
        type: integer
        default: 1000
        description: 'Optimisation steps, one view each. The paper trains 10,000 on a GPU; the CPU default is 1,000 of
          1,000 pixels at lr 0.0025: every smaller budget measured (``config/sweeps/distill_budget.yaml``, ``distill_blocks.yaml``)
          gave coarser segments and a lower mIoU (docs/RESULTS.md, "Distill").'
        minimum: 1
      lr:
        type: number
        default: 0.0025
        description: 'Adam learning rate of the features and the gate (SAGA: 0.0025 over 10,000 iterations).'
        exclusiveMinimum: 0
      pixels_per_iter:
        type: integer
        default: 1000
        description: Mask-covered pixels sampled per iteration (their pairs form the loss).
        minimum: 2
      scales_per_iter:
        type: integer
        default: 10
        description: Scales per iteration, including the smallest mask's and one above the largest.
        minimum: 2
      pair_block_size:
        type: integer
        default: 250
        description: The iteration's pixels are split at random into blocks of at most this many, and pairs are formed
          within each block (the blocks' losses averaged). ``>= pixels_per_iter`` forms all pairs (SAGA). The pair terms
          (two [S, P, P] BLAS products and the fused loss kernels) cost P x block x S instead of P^2 x S, while every
          sampled pixel still gets a gradient.
        minimum: 1
      knn_smooth:
        type: integer
        default: 16
        description: 'Neighbours (including itself) over which each Gaussian''s feature is averaged (SAGA: 16). 1 disables
          smoothing.'
        minimum: 1
      smooth_dropout:
        type: number
        default: 0.5
        description: 'Fraction of the neighbours used per training iteration (SAGA: 0.5); the output uses all.'
        maximum: 1
        exclusiveMinimum: 0
      norm_weight:
        type: number
        default: 1.0
        description: Weight of the rendered-feature norm regulariser (1 - mean ||F(u)||)^2.
      seed:
        type: integer
        default: 0
        description: Seed of every random choice (initial features, views, pixels, scales, pair sampling).
      backend:
        type: string
        default: auto
        description: 'Rasterizer backend for the compositing weights (``splat`` backends: "auto", "cpu", ...).'
      quantile_bins:
        type: integer
        default: 1001
        description: Q, the number of stored scale quantiles (scale at quantile i / (Q - 1)).
        minimum: 2
      pixel_pool_per_view:
        type: integer
        default: 8192
        description: 'Mask-covered pixels per view whose compositing weights are kept (a random subset; all covered pixels
          when fewer). Bounds memory, about pool x entries x 8 bytes per view, and the setup: the rasterizer composites
          only the pool''s pixels. 1000 iterations of 1000 pixels over ~150 views draw ~6,700 pixels per view, under the
          default''s 8,192; a smaller pool lost accuracy (``config/sweeps/distill_pool_scales.yaml``, docs/RESULTS.md).'
        minimum: 1
      max_entries_per_pixel:
        type: integer
        default: 16
        description: The heaviest compositing entries kept per pixel (the rest carry little weight).
        minimum: 1
      min_weight:
        type: number
        default: 0.00392156862745098
        description: Compositing weights below this are dropped by the rasterizer (1/255 as 3D-GS).
      init_std:
        type: number
        default: 0.1
        description: Standard deviation of the initial random features.
      clamp_positive:
        type: boolean
        default: true
        description: The paper's Eq. 4 uses max(Corr_f, 0) for positive pairs too; False uses Corr_f for positives as
          SAGA's released code does (gradient also for positive pairs with negative similarity).
      hard_positive_below:
        type: number
        default: 0.75
        description: Positive pairs with similarity below this at some scale are always kept (SAGA 0.75).
      hard_negative_above:
        type: number
        default: 0.5
        description: Negative pairs with similarity above this at some scale are always kept (SAGA 0.5).
      max_pair_weight:
        type: number
        default: 10.0
        description: 'Pair weights range over [1, max_pair_weight] (SAGA: 10); 1 disables the small-mask emphasis.'
        minimum: 1
  cluster:
    type: object
    additionalProperties: false
    default: {}
    description: Parameters of the cluster stage.
    properties:
      scale_gate:
        type: number
        default: 0.4
        description: 'Scale quantile in [0, 1] at which features are gated (paper: 0.4 S3DIS, 0.3 ScanNet).'
        minimum: 0
        maximum: 1
      min_cluster_size:
        type: integer
        default: 40
        description: 'HDBSCAN''s smallest cluster, in samples (SAGA: 10 on its 2 % subset). 40 on our subset of at least
          12000 samples keeps the smallest cluster near the share of the sample that 10 was of the 3000 samples we drew
          before (1/300).'
        minimum: 2
      cluster_selection_epsilon:
        type: number
        default: 0.01
        description: 'HDBSCAN''s merge distance (SAGA: 0.01).'
        minimum: 0
      sample_fraction:
        type: number
        default: 0.02
        description: 'Fraction of the Gaussians HDBSCAN clusters (SAGA: 2 %).'
        maximum: 1
        exclusiveMinimum: 0
      min_samples_count:
        type: integer
        default: 12000
        description: 'At least this many samples (or all Gaussians when fewer). The subset is what makes the segments
          depend on the cluster seed: with fewer samples the seed alone decides them, and 12000 keeps it from deciding
          them (docs/RESULTS.md, "Seeds").'
        minimum: 1
      max_samples_count:
        type:
        - integer
        - 'null'
        default: 50000
        description: 'At most this many samples (None: no cap); bounds HDBSCAN''s time on huge scenes.'
      seed:
        type: integer
        default: 0
        description: Seed of the subset.
      method:
        type: string
        enum:
        - affinity
        - vote
        default: affinity
        description: 'Which labeller the workflow''s cluster rule runs: ``affinity`` (PointGS: HDBSCAN on the distilled
          features) or ``vote`` (``pointgs_stages.ablation.vote``, direct multi-view mask voting without features or distill,
          the ablation rows before "+ affinity features"; its parameters are the ``vote`` section).'
  vote:
    type: object
    additionalProperties: false
    default: {}
    description: Direct multi-view mask voting (pointgs_stages.ablation.vote), used by cluster.method=vote and by the
      projection-only ablation path (pointgs_stages.ablation.project_labels).
    properties:
      level:
        type: integer
        default: 3
        description: 'Mask granularity level whose per-view partition votes (graph masker: 0 = finest; a pixel takes the
          largest mask of level <= ``level``). SAM masks (level -1) are used whatever the value.'
        minimum: 0
      overlap_threshold:
        type: number
        default: 0.5
        description: Two masks of different views merge when their shared elements are at least this share of each mask's
          elements seen by the other view (bidirectional overlap ratio).
        maximum: 1
        exclusiveMinimum: 0
      min_overlap:
        type: integer
        default: 5
        description: '... and when they share at least this many elements.'
        minimum: 1
      min_view_weight:
        type: number
        default: 0.05
        description: 'An element votes in a view when its dominant mask holds at least this much of its compositing weight
          there (in pixel units; a projected point weighs 1 per pixel where it is visible). Dense Gaussians share each
          pixel''s unit weight, so most hold well under one pixel per view: on the tiny dataset 0.5 / 0.05 / 0.01 left
          85 / 39 / 14 % of the Gaussians without any vote.'
        minimum: 0
      min_segment_size:
        type: integer
        default: 10
        description: Segments with fewer elements are dissolved; their elements take their nearest labelled neighbour's
          label.
        minimum: 1
      backend:
        type: string
        enum:
        - auto
        - cpu
        - reference
        - gsplat
        default: auto
        description: Rasterizer backend for the Gaussians' compositing weights (``auto``, ``cpu``, ``reference``, ``gsplat``).
      min_weight:
        type: number
        default: 0.00392156862745098
        description: Compositing weights below this are ignored (1/255, as 3D-GS).
        minimum: 0
  align:
    type: object
    additionalProperties: false
    default: {}
    description: Parameters of the alignment of labelled Gaussians to the raw points.
    properties:
      enabled:
        type: boolean
        default: true
        description: run the alignment. False writes the identity transform and keeps every Gaussian (the ablation row
          "3D-GS without alignment").
      kde_bandwidth:
        type:
        - number
        - 'null'
        default: null
        description: kernel bandwidth ``h`` of the density (Eq. 7) in the Gaussians' own units; None = auto, ``kde_bandwidth_factor``
          x the median nearest-neighbour spacing of the centres.
        exclusiveMinimum: 0
      kde_bandwidth_factor:
        type: number
        default: 2.0
        description: the auto bandwidth in median nearest-neighbour spacings.
        exclusiveMinimum: 0
      density_threshold:
        type:
        - number
        - 'null'
        default: null
        description: absolute density threshold ``tau``; None = auto, ``density_threshold_factor`` x the median density.
        minimum: 0
      density_threshold_factor:
        type: number
        default: 0.1
        description: the auto threshold as a fraction of the median density. Edges have about half and corners a quarter
          of the median; lone floaters nearly zero.
        minimum: 0
      diameter_samples:
        type: integer
        default: 1024
        description: farthest-point samples per cloud for the diameters (Eq. 8).
        minimum: 2
      icp_voxel:
        type: number
        default: 0.02
        description: voxel size of the copies used for the coarse ICP and the 24 orientation candidates, as a fraction
          of the target's diameter.
        exclusiveMinimum: 0
      icp_refine_voxel:
        type: number
        default: 0.005
        description: voxel size of the copies used to refine the winner, as a fraction of the diameter.
        exclusiveMinimum: 0
      icp_max_correspondence:
        type: number
        default: 0.1
        description: ICP correspondence distance of the candidates, as a fraction of the diameter; also the clip distance
          of the score. A second ICP round runs at a third of it.
        exclusiveMinimum: 0
      icp_refine_max_correspondence:
        type: number
        default: 0.015
        description: correspondence distance of the refinement, as a fraction of the diameter.
        exclusiveMinimum: 0
      icp_iterations:
        type: integer
        default: 30
        description: ICP iterations per round.
        minimum: 1
      orientations:
        type: integer
        default: 24
        description: how many of the 24 cube rotations to try (1 = only the coarse ICP's own orientation).
        minimum: 1
        maximum: 24
      icp_finalists:
        type: integer
        default: 4
        description: orientations (best first-round scores) that get the second ICP round at a third of the correspondence
          distance; the others keep their first-round result and score.
        minimum: 1
      refine_scale:
        type: boolean
        default: true
        description: let the refinement adjust the scale too (point-to-point ICP with scaling), correcting the diameter
          ratio where the two clouds' extents differ slightly.
      identity_tolerance:
        type: number
        default: 0.05
        description: keep the exact identity when its score is at most ``(1 + identity_tolerance)`` x the refined winner's.
        minimum: 0
      seed:
        type: integer
        default: 0
        description: seed of the farthest-point samples' start points.
  transfer:
    type: object
    additionalProperties: false
    default: {}
    description: Parameters of the label transfer from Gaussians to points.
    properties:
      filter:
        type: boolean
        default: true
        description: run the label-consistency filter before the transfer.
      filter_knn:
        type: integer
        default: 20
        description: neighbours whose labels are compared with a Gaussian's own.
        minimum: 1
      filter_min_agreement:
        type: number
        default: 0.8
        description: fraction of those neighbours that must share its label for it to stay.
        minimum: 0
        maximum: 1
      component_knn:
        type: integer
        default: 50
        description: neighbours per Gaussian in the graph whose same-label components are measured.
        minimum: 1
      min_component_size:
        type: integer
        default: 30
        description: Gaussians in a same-label component for it to stay.
        minimum: 1
      export_segments:
        type: boolean
        default: false
        description: also write one 3D-GS PLY per segment, ``<point_labels dir>/segments/segment_<id>.ply``.
  group:
    type: object
    additionalProperties: false
    default: {}
    description: Parameters of the group stage.
    properties:
      num_classes:
        type: integer
        default: 13
        description: K, the dataset's number of classes. Unless a dataset's overrides, a variant or the config set it,
          the workflow takes it from the dataset's class list (13 for S3DIS, 20 for ScanNet); this default is the stage's
          own, for direct calls.
        minimum: 2
      seed:
        type: integer
        default: 0
        description: k-means random state.
      feature_weights:
        type: object
        default:
          verticality: 2.0
          normals: 1.0
          height: 2.0
          extent_up: 2.0
          colour: 0.5
          planarity: 0.0
          size: 0.0
          context: 1.0
        description: Multiplier of each standardised feature group (keys of ``FEATURE_GROUPS``); 0 drops a group; groups
          not named keep their default weight.
      kmeans_init:
        type: integer
        default: 1000
        description: k-means restarts (the lowest inertia wins). A few hundred segments have many local optima of near-equal
          inertia but very different classes, so with few restarts the group seed alone moves the result; 1000 reach the
          same optimum from most seeds, and a restart costs milliseconds (docs/RESULTS.md, "Seeds").
        minimum: 1
      voxel_size:
        type: number
        default: 0.05
        description: Voxel edge (metres) of the grid the point normals are estimated on.
        exclusiveMinimum: 0
      normal_k:
        type: integer
        default: 16
        description: Voxels in each voxel normal's PCA neighbourhood.
        minimum: 3
      up_axis:
        type: integer
        default: 2
        description: Index of the up coordinate (2 = z for S3DIS, ScanNet and the synthetic rooms).
        minimum: 0
        maximum: 2
      context_scales:
        type: array
        items:
          type: number
          exclusiveMinimum: 0
        default:
        - 0.15
        - 0.4
        - 1.0
        description: Grid cell edges (metres) of the ``context`` feature group (what surrounds a segment's points), from
          part of an object to a piece of furniture.
      method:
        type: string
        enum:
        - descriptors
        - learned
        default: learned
        description: 'How segments become the dataset''s K classes: ``learned`` (the default), a small network trained
          across all the dataset''s scenes on k-means pseudo-labels of their superpoints (GrowSP-style, ``group.learned``,
          ``pointgs_stages.geometry.learned_grouping``; it uses ``voxel_size``, ``normal_k``, ``up_axis`` and ``seed``
          from here), then k-means of the segments'' learned features beside their own input statistics; or ``descriptors``,
          k-means of the handcrafted segment descriptors (the feature groups above), which loses to it on real and synthetic
          scans alike (docs/RESULTS.md).'
      seams:
        type: object
        additionalProperties: false
        description: the merge across the seams between a room's parts (``pointgs_stages.geometry.seams``). Each part
          is segmented on its own, so the cut between two parts splits every wall, door or wardrobe it runs through into
          two segments; before the whole surfaces and the grouping, two segments of different parts merge again where
          the cut is the only thing between them (their touching voxels across the seam continue one surface and are most
          of each one's contacts there). ``classes.h5`` keeps what was named as ``units``.
        default:
          enabled: true
          max_angle_deg: 30.0
          min_share: 0.5
          min_contacts: 3
        properties:
          enabled:
            type: boolean
            description: whether segments cut in two by the seam between two parts are merged before the grouping.
          max_angle_deg:
            type: number
            description: largest angle between two touching voxels' normals across the seam for their contact to continue
              one surface. Wide, since a real scan's voxel normals are noisy by 10-20 degrees; a surface meeting another
              at a corner (a table top and a chair's back, a floor and a wall) is at 60-90.
            exclusiveMinimum: 0
            exclusiveMaximum: 90
          min_share:
            type: number
            description: 'least share of each segment''s seam contacts (the larger segment''s included) that must be continuous
              contacts with the other for the two to merge: an object cut by the seam meets its own other half there more
              than anything else, on both sides, while what merely touches across the seam (a chair under a table top,
              a board on a wall) is a small share of the larger one''s.'
            maximum: 1
            exclusiveMinimum: 0
          min_contacts:
            type: integer
            description: fewest continuous contacts for a merge, so that two specks touching at a voxel stay apart.
            minimum: 1
      surfaces:
        type: object
        additionalProperties: false
        description: whole surfaces (``pointgs_stages.geometry.surfaces``). Before the grouping, each scene's large horizontal
          planes (floor, ceiling; walls too with ``vertical``), found from its flat geometric superpoints and grown over
          the voxels on them, replace the PointGS segments they cut through, so a floor is named as one unit; those that
          bound the room are named by their role. ``classes.h5`` keeps the named units as ``units`` beside the PointGS
          ``segments``.
        default:
          enabled: true
          min_area: 1.5
          max_angle_deg: 10.0
          max_offset: 0.05
          max_thickness: 0.03
          min_voxels: 10
          colour_sigmas: 2.0
          colour_slack: 10.0
          vertical: false
          boundaries:
          - floor
          - ceiling
          boundary_margin: 0.1
          boundary_leak: 0.05
          boundary_cell: 0.25
          floor_layer: true
        properties:
          enabled:
            type: boolean
            description: whether the room's large planes are kept whole before the grouping.
          min_area:
            type: number
            description: least area (square metres) of a structural plane; rooms' walls and floors are several square
              metres, a table top or a shelf one or less.
            exclusiveMinimum: 0
          max_angle_deg:
            type: number
            description: largest angle between a superpoint's (or a voxel's) normal and a plane's that still puts it on
              the plane.
            exclusiveMinimum: 0
            exclusiveMaximum: 90
          max_offset:
            type: number
            description: 'largest distance (metres) from a plane, along its normal, of a superpoint''s centroid or a voxel:
              about a voxel, below the 10-20 cm by which a cabinet front or a table stands off a wall or the floor.'
            exclusiveMinimum: 0
          max_thickness:
            type: number
            description: thickest superpoint (standard deviation along its normal, metres) that counts as flat; a scan's
              noise on a wall is 1-2 cm.
            exclusiveMinimum: 0
          min_voxels:
            type: integer
            description: fewest voxels a superpoint needs for its plane to be trusted.
            minimum: 3
          colour_sigmas:
            type: number
            description: a superpoint or a voxel joins a plane only while its (mean) colour is within this many of the
              plane's colour standard deviations (Lab distance), so a picture or a board on a wall stays its own.
            minimum: 0
          colour_slack:
            type: number
            description: Lab units always allowed beyond that (a plane of one even colour has a spread near 0).
            minimum: 0
          vertical:
            type: boolean
            description: 'whether vertical and sloped planes (walls) are kept whole too, not only horizontal ones (floors,
              ceilings, table tops). Off by default: a wall''s plane also holds what hangs flat on it, and a board or
              a door of the wall''s own colour and texture joins it (docs/RESULTS.md: the shared S3DIS room''s board and
              wall become one plane), while a floor''s plane holds only floor and rugs.'
          boundaries:
            type: array
            items:
              type: string
              enum:
              - floor
              - wall
              - ceiling
            description: 'the roles (of ``pointgs_stages.geometry.surfaces.BOUNDARY_ROLES``) whose structural planes,
              where they bound the room (nothing of the scan beyond them), are named by that role, one class per role
              over the dataset, instead of by the grouping''s k-means; empty: none. Walls are left out by default: on
              real scans the vertical planes with nothing behind them are as often doors, windows and curtains as walls.'
          boundary_margin:
            type: number
            description: 'how far (metres) beyond a plane a voxel must lie to count as beyond it: above the noise of a
              wall, below the depth of the furniture behind a cabinet front or under a table top.'
            exclusiveMinimum: 0
          boundary_leak:
            type: number
            description: the share of a plane's points that may lie beyond it (a reflection, a doorway, the scan's noise)
              with the plane still bounding the room.
            minimum: 0
            exclusiveMaximum: 1
          boundary_cell:
            type: number
            description: 'grid cell edge (metres) over a plane''s own area that decides what lies beyond it: only what
              lies behind the plane itself counts, not behind its infinite extension.'
            exclusiveMinimum: 0
          floor_layer:
            type: boolean
            description: 'the floor is one surface by where it lies, whatever its colour or the scan''s density: the voxels
              within ``max_offset`` of the largest floor plane''s height that no plane took (a second material, which
              the planes'' colour test cut off) join it, and where no structural plane bounds the room from below (in
              a sparse scan a 5 cm voxel holds one or two points, and the floor''s superpoints are neither flat nor horizontal
              enough) the scan''s lowest horizontal layer covering ``min_area`` is the floor.'
      learned:
        type: object
        additionalProperties: false
        description: Parameters of the learned grouping (``pointgs_stages.geometry.learned_config.LearnedConfig``), also
          used by the baseline with ``grouping`` set to ``learned``.
        default:
          rounds: 3
          steps_per_round: 100
          primitives_per_class: 3
          hidden: 64
          embedding_dim: 32
          input_scales:
          - 0.15
          - 0.4
          - 1.0
          pool_scales:
          - 0.3
          - 1.0
          learning_rate: 0.003
          temperature: 1.0
          max_train_voxels: 10000
          scenes_per_step: 8
          input_weight: 1.0
          descriptor_weight: 0.0
          network_colour: false
          kmeans_init: 1000
          round_kmeans_init: 10
          train_on: superpoints
          ensemble_rounds: false
          networks: 1
          outline_distance: false
          colour_reference: scene
        properties:
          rounds:
            type: integer
            description: pseudo-label rounds (k-means of the segment features, then training on the primitives).
            minimum: 1
          steps_per_round:
            type: integer
            description: Adam steps per round.
            minimum: 1
          primitives_per_class:
            type: integer
            description: 'pseudo-classes per dataset class in each round (P = this * K): more than K, so that a round''s
              k-means need not merge two classes yet (GrowSP clusters into 300 primitives for 20 classes).'
            minimum: 1
          hidden:
            type: integer
            description: width of the network's layers.
            minimum: 1
          embedding_dim:
            type: integer
            description: size of the learned (unit-length) feature per voxel.
            minimum: 1
          input_scales:
            type: array
            items:
              type: number
              exclusiveMinimum: 0
            description: grid cell edges (metres) of the input context statistics.
          pool_scales:
            type: array
            items:
              type: number
              exclusiveMinimum: 0
            description: grid cell edges (metres) the network mean-pools its hidden features over.
          learning_rate:
            type: number
            description: Adam step size.
            exclusiveMinimum: 0
          temperature:
            type: number
            description: temperature of the cosine classifier's logits.
            exclusiveMinimum: 0
          max_train_voxels:
            type: integer
            description: per scene, the voxels a round trains on (a fixed random sample per scene); all voxels are embedded
              for the clustering. 10000 is about a fifth of a 100k-point room's 5 cm voxels; what it costs and gives against
              more is in docs/RESULTS.md and CHANGELOG.md (1a8d9bc).
            minimum: 1
          scenes_per_step:
            type: integer
            description: scenes in each step's batch (a random subset when the dataset has more).
            minimum: 1
          input_weight:
            type: number
            description: weight of the standardised input statistics beside the learned features in the final k-means
              (0 clusters the learned features alone).
            minimum: 0
          descriptor_weight:
            type: number
            description: 'weight of the calling stage''s handcrafted segment descriptors (``group.feature_weights``, or
              the baseline''s) beside the learned features in the final k-means (0: none; the descriptors are computed
              only when it is above 0).'
            minimum: 0
          network_colour:
            type: boolean
            description: whether the network sees the colour inputs. Without them it learns from geometry alone, and colour
              enters the grouping only through the segments' input statistics (``input_weight``).
          kmeans_init:
            type: integer
            description: restarts of the final k-means; see ``group.kmeans_init`` for why so many.
            minimum: 1
          round_kmeans_init:
            type: integer
            description: restarts of each round's k-means into primitives. A round's pseudo-labels need not be the best
              optimum (the network only learns which superpoints are alike), so few restarts do.
            minimum: 1
          train_on:
            type: string
            enum:
            - superpoints
            - segments
            description: 'what the network''s pseudo-labels are made of: ``superpoints`` (each scene''s FH superpoints,
              ``pointgs_stages.geometry.superpoints.SuperpointParams`` defaults on this stage''s voxel grid; many more
              targets than PointGS''s segments) or ``segments`` (the segments being grouped). The baseline''s segments
              are its superpoints, so for it the two are the same.'
          ensemble_rounds:
            type: boolean
            description: 'whether the final k-means clusters every round''s learned features of the grouped segments side
              by side (each round''s network after its training, the blocks over the square root of the rounds, so together
              they keep a total variance of about 1), a snapshot ensemble over the pseudo-label rounds; False (the default)
              clusters the last round''s alone: the ensemble helped on the synthetic demo and hurt on the real ScanNet
              sample, where it widened the group seeds'' spread (docs/RESULTS.md, "Grouping").'
          networks:
            type: integer
            description: 'independently trained grouping networks (each its own initialisation, training samples and pseudo-label
              k-means; the first seeded as a single network is) whose final features the last k-means clusters side by
              side, each block over the square root of their count: an ensemble against the training''s seed-to-seed variance,
              at a cost linear in it. The default is one: three came out no better (docs/RESULTS.md).'
            minimum: 1
          outline_distance:
            type: boolean
            description: 'whether the network''s inputs (and so the segments'' input statistics) carry each voxel''s distance
              from the outline of the scan''s floor plan (``pointgs_stages.geometry.features3d.outline_distance``): walls
              lie on it, what stands against them within a metre, the middle of a room far from it; the network''s pooling
              cells (1 m at most) cannot see that far.'
          colour_reference:
            type: string
            enum:
            - scene
            - absolute
            description: 'what the colour inputs are measured from: ``scene`` (the default) subtracts each scene''s median
              CIE Lab (over its voxels, weighted by their points) from its voxels'' Lab, so the segments'' colour statistics
              say how a segment differs from its own room; ``absolute`` keeps the raw Lab. A scan''s colours shift as
              a whole with its paint, light and the camera''s white balance and exposure, and with absolute colour the
              final k-means gives one room''s walls a class and another room''s walls another.'
  evaluate:
    type: object
    additionalProperties: false
    default: {}
    description: Parameters of the evaluation.
    properties:
      drop_clutter:
        type: boolean
        default: false
        description: 'evaluate without the class named ``clutter_class``: its points become the ignore label and the remaining
          classes are renumbered (12 S3DIS classes, as GrowSP and LogoSP report).'
      clutter_class:
        type: string
        default: clutter
        description: the name of the class dropped by ``drop_clutter``.
  baseline:
    type: object
    additionalProperties: false
    default: {}
    description: Parameters of the geometric baseline.
    properties:
      num_classes:
        type: integer
        default: 13
        description: classes K of the dataset-level k-means, the dataset's ground-truth class count. Unless a dataset's
          overrides, a variant or the config set it, the workflow takes it from the dataset's class list (13 for S3DIS,
          20 for ScanNet).
        minimum: 2
      voxel_size:
        type: number
        default: 0.05
        description: voxel edge (metres) of the grid the superpoints are grown on.
        exclusiveMinimum: 0
      normal_k:
        type: integer
        default: 16
        description: voxels in the PCA neighbourhood of a voxel normal.
        minimum: 3
      graph_k:
        type: integer
        default: 10
        description: nearest voxels each voxel is linked to in the superpoint graph.
        minimum: 1
      colour_weight:
        type: number
        default: 1.0
        description: weight of the Lab colour difference (per 100 Lab units) against the normal change ``1 - |cos|`` in
          an edge weight.
      threshold:
        type: number
        default: 1.0
        description: 'Felzenszwalb-Huttenlocher constant k: larger gives larger superpoints.'
      min_superpoint_voxels:
        type: integer
        default: 8
        description: superpoints smaller than this (in voxels) are merged into a neighbour.
      max_edge_length:
        type: number
        default: 0.15
        description: graph edges longer than this (metres) are dropped, so separate objects are not linked.
      feature_weights:
        type: object
        default:
          verticality: 2.0
          height: 2.0
          extent_up: 2.0
          colour: 0.5
          planarity: 0.0
          size: 0.0
        description: 'multiplier of each standardised feature group (keys of ``FEATURE_GROUPS``): ``verticality`` (|n_z|
          of the superpoint normal and of its voxels), ``height`` (normalised centroid height), ``extent_up`` (normalised
          bottom and top), ``colour`` (Lab), ``planarity``, ``size`` (log extents). A weight of 0 drops the group; groups
          not named keep their default weight. The defaults were chosen on the real S3DIS room and two synthetic datasets
          together (planarity and size hurt on all three, so they are off).'
      kmeans_init:
        type: integer
        default: 1000
        description: k-means restarts (the best inertia wins); as many as the group stage's, so neither side's classes
          depend more on its seed than the other's.
      seed:
        type: integer
        default: 0
        description: random seed of k-means.
      up_axis:
        type: integer
        default: 2
        description: 'index of the up coordinate (2: z up, as in S3DIS, ScanNet and the synthetic rooms).'
      grouping:
        type: string
        enum:
        - descriptors
        - learned
        default: descriptors
        description: 'how the superpoints become K classes: ``descriptors`` (k-means of the handcrafted features above)
          or ``learned`` (the group stage''s learned grouping, ``pointgs_stages.geometry.learned_grouping``, on these
          superpoints; beside PointGS with the same grouping, it shows what PointGS''s segments contribute). With ``learned``,
          the workflow passes ``group.learned`` as ``baseline.learned`` unless the config sets ``baseline.learned`` itself.'
      learned:
        type: object
        additionalProperties: false
        description: parameters of the learned grouping (``pointgs_stages.geometry.learned_config.LearnedConfig``) when
          ``grouping`` is ``learned``; the workflow passes the group stage's ``learned`` unless the config sets ``baseline.learned``
          itself.
        default:
          rounds: 3
          steps_per_round: 100
          primitives_per_class: 3
          hidden: 64
          embedding_dim: 32
          input_scales:
          - 0.15
          - 0.4
          - 1.0
          pool_scales:
          - 0.3
          - 1.0
          learning_rate: 0.003
          temperature: 1.0
          max_train_voxels: 10000
          scenes_per_step: 8
          input_weight: 1.0
          descriptor_weight: 0.0
          network_colour: false
          kmeans_init: 1000
          round_kmeans_init: 10
          train_on: superpoints
          ensemble_rounds: false
          networks: 1
          outline_distance: false
          colour_reference: scene
        properties:
          rounds:
            type: integer
            description: pseudo-label rounds (k-means of the segment features, then training on the primitives).
            minimum: 1
          steps_per_round:
            type: integer
            description: Adam steps per round.
            minimum: 1
          primitives_per_class:
            type: integer
            description: 'pseudo-classes per dataset class in each round (P = this * K): more than K, so that a round''s
              k-means need not merge two classes yet (GrowSP clusters into 300 primitives for 20 classes).'
            minimum: 1
          hidden:
            type: integer
            description: width of the network's layers.
            minimum: 1
          embedding_dim:
            type: integer
            description: size of the learned (unit-length) feature per voxel.
            minimum: 1
          input_scales:
            type: array
            items:
              type: number
              exclusiveMinimum: 0
            description: grid cell edges (metres) of the input context statistics.
          pool_scales:
            type: array
            items:
              type: number
              exclusiveMinimum: 0
            description: grid cell edges (metres) the network mean-pools its hidden features over.
          learning_rate:
            type: number
            description: Adam step size.
            exclusiveMinimum: 0
          temperature:
            type: number
            description: temperature of the cosine classifier's logits.
            exclusiveMinimum: 0
          max_train_voxels:
            type: integer
            description: per scene, the voxels a round trains on (a fixed random sample per scene); all voxels are embedded
              for the clustering. 10000 is about a fifth of a 100k-point room's 5 cm voxels; what it costs and gives against
              more is in docs/RESULTS.md and CHANGELOG.md (1a8d9bc).
            minimum: 1
          scenes_per_step:
            type: integer
            description: scenes in each step's batch (a random subset when the dataset has more).
            minimum: 1
          input_weight:
            type: number
            description: weight of the standardised input statistics beside the learned features in the final k-means
              (0 clusters the learned features alone).
            minimum: 0
          descriptor_weight:
            type: number
            description: 'weight of the calling stage''s handcrafted segment descriptors (``group.feature_weights``, or
              the baseline''s) beside the learned features in the final k-means (0: none; the descriptors are computed
              only when it is above 0).'
            minimum: 0
          network_colour:
            type: boolean
            description: whether the network sees the colour inputs. Without them it learns from geometry alone, and colour
              enters the grouping only through the segments' input statistics (``input_weight``).
          kmeans_init:
            type: integer
            description: restarts of the final k-means; see ``group.kmeans_init`` for why so many.
            minimum: 1
          round_kmeans_init:
            type: integer
            description: restarts of each round's k-means into primitives. A round's pseudo-labels need not be the best
              optimum (the network only learns which superpoints are alike), so few restarts do.
            minimum: 1
          train_on:
            type: string
            enum:
            - superpoints
            - segments
            description: 'what the network''s pseudo-labels are made of: ``superpoints`` (each scene''s FH superpoints,
              ``pointgs_stages.geometry.superpoints.SuperpointParams`` defaults on this stage''s voxel grid; many more
              targets than PointGS''s segments) or ``segments`` (the segments being grouped). The baseline''s segments
              are its superpoints, so for it the two are the same.'
          ensemble_rounds:
            type: boolean
            description: 'whether the final k-means clusters every round''s learned features of the grouped segments side
              by side (each round''s network after its training, the blocks over the square root of the rounds, so together
              they keep a total variance of about 1), a snapshot ensemble over the pseudo-label rounds; False (the default)
              clusters the last round''s alone: the ensemble helped on the synthetic demo and hurt on the real ScanNet
              sample, where it widened the group seeds'' spread (docs/RESULTS.md, "Grouping").'
          networks:
            type: integer
            description: 'independently trained grouping networks (each its own initialisation, training samples and pseudo-label
              k-means; the first seeded as a single network is) whose final features the last k-means clusters side by
              side, each block over the square root of their count: an ensemble against the training''s seed-to-seed variance,
              at a cost linear in it. The default is one: three came out no better (docs/RESULTS.md).'
            minimum: 1
          outline_distance:
            type: boolean
            description: 'whether the network''s inputs (and so the segments'' input statistics) carry each voxel''s distance
              from the outline of the scan''s floor plan (``pointgs_stages.geometry.features3d.outline_distance``): walls
              lie on it, what stands against them within a metre, the middle of a room far from it; the network''s pooling
              cells (1 m at most) cannot see that far.'
          colour_reference:
            type: string
            enum:
            - scene
            - absolute
            description: 'what the colour inputs are measured from: ``scene`` (the default) subtracts each scene''s median
              CIE Lab (over its voxels, weighted by their points) from its voxels'' Lab, so the segments'' colour statistics
              say how a segment differs from its own room; ``absolute`` keeps the raw Lab. A scan''s colours shift as
              a whole with its paint, light and the camera''s white balance and exposure, and with absolute colour the
              final k-means gives one room''s walls a class and another room''s walls another.'
  figures:
    type: object
    additionalProperties: false
    default: {}
    description: Pictures of the segmented clouds for the report (pointgs_stages.report.figures).
    properties:
      method:
        type: string
        default: PointGS
        description: name of the method shown in the title (``PointGS``, ``geometric baseline``).
      panel_width:
        type: integer
        default: 360
        description: width of one panel in pixels.
        minimum: 1
      panel_height:
        type: integer
        default: 280
        description: height of one panel in pixels.
        minimum: 1
      fov_deg:
        type: number
        default: 40.0
        description: field of view of the cameras (across the smaller panel side), degrees.
        exclusiveMinimum: 0
        exclusiveMaximum: 180
      up_axis:
        default: z
        description: 'height axis: ``x``, ``y``, ``z`` or ``auto`` (shortest extent).'
        enum:
        - auto
        - x
        - y
        - z
      cut_height_fraction:
        type: number
        default: 0.8
        description: points higher than this fraction of the robust height range are removed (ceiling).
        maximum: 1
        exclusiveMinimum: 0
      oblique_elevation_deg:
        type: number
        default: 50.0
        description: elevation of the oblique camera above the horizontal.
        exclusiveMinimum: 0
        exclusiveMaximum: 90
      oblique_azimuth_deg:
        type: number
        default: 225.0
        description: azimuth of the oblique camera around the up axis (0 = along the first horizontal axis).
      fill_fraction:
        type: number
        default: 0.95
        description: the cloud's bounding circle spans this fraction of the field of view.
        maximum: 1
        exclusiveMinimum: 0
      splat_knn:
        type: integer
        default: 8
        description: disc radius from the distance to this neighbour (as in ``project``).
        minimum: 1
      splat_scale:
        type: number
        default: 0.7
        description: disc radius in units of the point spacing.
        exclusiveMinimum: 0
      max_splat_px:
        type: number
        default: 5.0
        description: cap on the disc radius in pixels.
        exclusiveMinimum: 0
      max_points:
        type: integer
        default: 400000
        description: clouds with more points are subsampled (evenly, deterministic) to this many for drawing.
        minimum: 1
      dpi:
        type: integer
        default: 100
        description: resolution of the text (the panels are drawn 1:1 whatever the dpi).
        minimum: 1
  viewer:
    type: object
    additionalProperties: false
    default: {}
    description: The 3D viewer page of a dataset, results/{ds}/viewer/index.html (pointgs_stages.report.viewer).
    properties:
      dataset:
        type: string
        default: ''
        description: the dataset's name in the page's title (the workflow sets it).
      max_points:
        type: integer
        default: 200000
        description: most points drawn of one scene; a larger scene is drawn with a random subsample of this many, and
          the page says so (scores count every point).
        minimum: 1
      max_page_points:
        type: integer
        default: 2000000
        description: most points of the whole page (each scene gets at most this over the number of scenes), which keeps
          a page under ~50 MB (~20 bytes a point).
        minimum: 1
      seed:
        type: integer
        default: 0
        description: seed of the random subsample.
      point_size:
        type: number
        default: 2.0
        description: the points' size on screen when the page opens, CSS pixels (a slider changes it).
        exclusiveMinimum: 0
      cut_height_fraction:
        type: number
        default: 0.8
        description: points higher than this fraction of a scene's robust height range (1st to 99th percentile) are hidden
          when the page opens, the ceiling, as in the pictures; a slider changes it, and 1 hides nothing.
        maximum: 1
        exclusiveMinimum: 0
required:
- default_dataset

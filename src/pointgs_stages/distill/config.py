"""The distill stage's parameters (:class:`DistillConfig`)."""

from __future__ import annotations

from dataclasses import dataclass

from pointgs_stages.bounds import bounded, check_bounds
from pointgs_stages.errors import ConfigError


@dataclass
class DistillConfig:
    """Parameters of the distill stage.

    Attributes:
        feature_dim: D, the affinity feature's dimension (paper and SAGA: 32).
        iterations: Optimisation steps, one view each. The paper trains 10,000 on a GPU; the CPU default is 1,000
            of 1,000 pixels at lr 0.0025: every smaller budget measured (``config/sweeps/distill_budget.yaml``,
            ``distill_blocks.yaml``) gave coarser segments and a lower mIoU (docs/RESULTS.md, "Distill").
        lr: Adam learning rate of the features and the gate (SAGA: 0.0025 over 10,000 iterations).
        pixels_per_iter: Mask-covered pixels sampled per iteration (their pairs form the loss).
        scales_per_iter: Scales per iteration, including the smallest mask's and one above the largest.
        pair_block_size: The iteration's pixels are split at random into blocks of at most this many, and pairs are
            formed within each block (the blocks' losses averaged). ``>= pixels_per_iter`` forms all pairs (SAGA).
            The pair terms (two [S, P, P] BLAS products and the fused loss kernels) cost P x block x S instead of
            P^2 x S, while every sampled pixel still gets a gradient.
        knn_smooth: Neighbours (including itself) over which each Gaussian's feature is averaged (SAGA: 16).
            1 disables smoothing.
        smooth_dropout: Fraction of the neighbours used per training iteration (SAGA: 0.5); the output uses all.
        norm_weight: Weight of the rendered-feature norm regulariser (1 - mean ||F(u)||)^2.
        seed: Seed of every random choice (initial features, views, pixels, scales, pair sampling).
        backend: Rasterizer backend for the compositing weights (``splat`` backends: "auto", "cpu", ...).
        quantile_bins: Q, the number of stored scale quantiles (scale at quantile i / (Q - 1)).
        pixel_pool_per_view: Mask-covered pixels per view whose compositing weights are kept (a random subset;
            all covered pixels when fewer). Bounds memory, about pool x entries x 8 bytes per view, and the setup:
            the rasterizer composites only the pool's pixels. 1000 iterations of 1000 pixels over ~150 views draw
            ~6,700 pixels per view, under the default's 8,192; a smaller pool lost accuracy
            (``config/sweeps/distill_pool_scales.yaml``, docs/RESULTS.md).
        max_entries_per_pixel: The heaviest compositing entries kept per pixel (the rest carry little weight).
        min_weight: Compositing weights below this are dropped by the rasterizer (1/255 as 3D-GS).
        init_std: Standard deviation of the initial random features.
        clamp_positive: The paper's Eq. 4 uses max(Corr_f, 0) for positive pairs too; False uses Corr_f for
            positives as SAGA's released code does (gradient also for positive pairs with negative similarity).
        hard_positive_below: Positive pairs with similarity below this at some scale are always kept (SAGA 0.75).
        hard_negative_above: Negative pairs with similarity above this at some scale are always kept (SAGA 0.5).
        max_pair_weight: Pair weights range over [1, max_pair_weight] (SAGA: 10); 1 disables the small-mask emphasis.
    """

    feature_dim: int = bounded(32, minimum=1)
    iterations: int = bounded(1000, minimum=1)
    lr: float = bounded(0.0025, exclusive_minimum=0)
    # two: a pixel forms pairs with the others of its iteration (one pixel has none)
    pixels_per_iter: int = bounded(1000, minimum=2)
    # two: the smallest mask's scale and one above the largest are always drawn (pair_loss.sample_scales)
    scales_per_iter: int = bounded(10, minimum=2)
    pair_block_size: int = bounded(250, minimum=1)
    knn_smooth: int = bounded(16, minimum=1)
    smooth_dropout: float = bounded(0.5, exclusive_minimum=0, maximum=1)
    norm_weight: float = 1.0
    seed: int = 0
    backend: str = "auto"
    quantile_bins: int = bounded(1001, minimum=2)
    pixel_pool_per_view: int = bounded(8192, minimum=1)
    max_entries_per_pixel: int = bounded(16, minimum=1)
    min_weight: float = 1.0 / 255.0
    init_std: float = 0.1
    clamp_positive: bool = True
    hard_positive_below: float = 0.75
    hard_negative_above: float = 0.5
    max_pair_weight: float = bounded(10.0, minimum=1)

    def __post_init__(self) -> None:
        check_bounds(self, "distill")
        from pointgs_stages.splat import BACKENDS

        if self.backend not in BACKENDS:
            raise ConfigError(f"config key distill.backend: {self.backend!r} is not one of {list(BACKENDS)}")

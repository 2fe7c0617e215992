"""Parameters of the group stage: :class:`GroupConfig`, the descriptor's feature groups and their weights."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from pointgs_stages.errors import ConfigError
from pointgs_stages.group.learned import LearnedConfig

#: Feature groups of a segment descriptor, in column order.
FEATURE_GROUPS = ("verticality", "normals", "height", "extent_up", "colour", "planarity", "size", "context")

#: Default weight of each group (the baseline's choices for the groups they share; normals and context added at 1).
DEFAULT_FEATURE_WEIGHTS = {
    "verticality": 2.0, "normals": 1.0, "height": 2.0, "extent_up": 2.0, "colour": 0.5, "planarity": 0.0,
    "size": 0.0, "context": 1.0,
}  # fmt: skip


@dataclass
class GroupConfig:
    """Parameters of the group stage.

    Attributes:
        num_classes: K, the dataset's number of classes (13 for S3DIS, 20 for ScanNet).
        seed: k-means random state.
        feature_weights: Multiplier of each standardised feature group (keys of ``FEATURE_GROUPS``); 0 drops a
            group; groups not named keep their default weight.
        kmeans_init: k-means restarts (the lowest inertia wins). A few hundred segments have many local optima of
            near-equal inertia but very different classes: with 10 restarts the group seed alone moved the demo's
            mIoU by 4.9 (std over seeds 0-2; descriptors without context), with 100 by 0.2. With context columns
            and the finer, steadier segments of ``cluster.min_samples_count`` 12000, 100 restarts still end in
            different optima (demo: 49.7 / 50.6 / 46.4 over group seeds 0-2) and 1000 reach the same one from every
            seed (50.6 three times); on the ScanNet sample's ~800 segments and K = 20 they do not quite (std 0.4-1.2
            over group seeds). A restart costs ms.
        voxel_size: Voxel edge (metres) of the grid the point normals are estimated on.
        normal_k: Voxels in each voxel normal's PCA neighbourhood.
        up_axis: Index of the up coordinate (2 = z for S3DIS, ScanNet and the synthetic rooms).
        context_scales: Grid cell edges (metres) of the ``context`` feature group, from part of an object to a
            piece of furniture.
        method: ``learned`` (a network trained across the dataset's scenes, :mod:`pointgs_stages.group.learned`;
            it uses ``voxel_size``, ``normal_k``, ``up_axis`` and ``seed`` from here) or ``descriptors`` (k-means of
            the handcrafted descriptors above). ``learned`` is the default: over group seeds 0-2 on the same
            segments it gave 30.5 +- 0.7 mIoU on the ScanNet sample and 57.1 +- 1.8 on the demo, against 19.2 +- 1.2
            and 50.6 +- 0.0 with the descriptors.
        learned: parameters of the learned grouping.
    """

    num_classes: int = 13
    seed: int = 0
    feature_weights: dict = field(default_factory=lambda: dict(DEFAULT_FEATURE_WEIGHTS))
    kmeans_init: int = 1000
    voxel_size: float = 0.05
    normal_k: int = 16
    up_axis: int = 2
    context_scales: list = field(default_factory=lambda: [0.15, 0.4, 1.0])
    method: Literal["descriptors", "learned"] = "learned"
    learned: LearnedConfig = field(default_factory=LearnedConfig)

    @property
    def weights(self) -> dict[str, float]:
        """The weight of every feature group: the defaults with ``feature_weights`` applied."""
        return {**DEFAULT_FEATURE_WEIGHTS, **self.feature_weights}

    def __post_init__(self) -> None:
        if self.num_classes < 1:
            raise ConfigError(f"config key group.num_classes must be >= 1, got {self.num_classes}")
        if any(isinstance(v, bool) or not isinstance(v, (int, float)) or v <= 0 for v in self.context_scales):
            raise ConfigError(f"config key group.context_scales must be lengths > 0, got {self.context_scales!r}")
        if self.kmeans_init < 1:
            raise ConfigError(f"config key group.kmeans_init must be >= 1, got {self.kmeans_init}")
        if self.voxel_size <= 0 or self.normal_k < 3:
            raise ConfigError("config keys group.voxel_size must be > 0 and group.normal_k >= 3")
        if self.method not in ("descriptors", "learned"):
            raise ConfigError(f"config key group.method must be 'descriptors' or 'learned', got {self.method!r}")
        if self.up_axis not in (0, 1, 2):
            raise ConfigError(f"config key group.up_axis must be 0, 1 or 2, got {self.up_axis}")
        unknown = set(self.feature_weights) - set(FEATURE_GROUPS)
        if unknown:
            raise ConfigError(f"unknown config key group.feature_weights.{sorted(unknown)[0]}; known {list(FEATURE_GROUPS)}")
        for name, weight in self.feature_weights.items():
            if isinstance(weight, bool) or not isinstance(weight, (int, float)) or weight < 0:
                raise ConfigError(f"config key group.feature_weights.{name} must be a number >= 0, got {weight!r}")
        if not any(self.weights.values()):
            raise ConfigError("config key group.feature_weights: every group has weight 0, nothing to cluster on")

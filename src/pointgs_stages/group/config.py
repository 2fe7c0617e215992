"""Parameters of the group stage: :class:`GroupConfig` (its ``learned`` section is
:class:`pointgs_stages.geometry.learned_config.LearnedConfig`), the descriptor's feature groups and their weights.

Torch-free, so that a process that only reads or validates these (the workflow's schema checks) does not import
torch through the learned grouping.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from pointgs_stages.bounds import bounded, check_bounds
from pointgs_stages.errors import ConfigError
from pointgs_stages.geometry.learned_config import LearnedConfig
from pointgs_stages.geometry.seams import SeamParams
from pointgs_stages.geometry.surfaces import SurfaceParams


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
        num_classes: K, the dataset's number of classes. Unless a dataset's overrides, a variant or the config set
            it, the workflow takes it from the dataset's class list (13 for S3DIS, 20 for ScanNet); this default is
            the stage's own, for direct calls.
        seed: k-means random state.
        feature_weights: Multiplier of each standardised feature group (keys of ``FEATURE_GROUPS``); 0 drops a
            group; groups not named keep their default weight.
        kmeans_init: k-means restarts (the lowest inertia wins). A few hundred segments have many local optima of
            near-equal inertia but very different classes, so with few restarts the group seed alone moves the
            result; 1000 reach the same optimum from most seeds, and a restart costs milliseconds (docs/RESULTS.md,
            "Seeds").
        voxel_size: Voxel edge (metres) of the grid the point normals are estimated on.
        normal_k: Voxels in each voxel normal's PCA neighbourhood.
        up_axis: Index of the up coordinate (2 = z for S3DIS, ScanNet and the synthetic rooms).
        context_scales: Grid cell edges (metres) of the ``context`` feature group (what surrounds a segment's
            points), from part of an object to a piece of furniture.
        method: How segments become the dataset's K classes: ``learned`` (the default), a small network trained
            across all the dataset's scenes on k-means pseudo-labels of their superpoints (GrowSP-style,
            ``group.learned``, :mod:`pointgs_stages.geometry.learned_grouping`; it uses ``voxel_size``,
            ``normal_k``, ``up_axis`` and ``seed`` from here), then k-means of the segments' learned features beside
            their own input statistics; or ``descriptors``, k-means of the handcrafted segment descriptors (the
            feature groups above), which loses to it on real and synthetic scans alike (docs/RESULTS.md).
        learned: Parameters of the learned grouping (:class:`pointgs_stages.geometry.learned_config.LearnedConfig`),
            also used by the baseline with ``grouping`` set to ``learned``.
        seams: the merge across the seams between a room's parts (:mod:`pointgs_stages.geometry.seams`). Each part
            is segmented on its own, so the cut between two parts splits every wall, door or wardrobe it runs
            through into two segments; before the whole surfaces and the grouping, two segments of different parts
            merge again where the cut is the only thing between them (their touching voxels across the seam continue
            one surface and are most of each one's contacts there). ``classes.h5`` keeps what was named as
            ``units``.
        surfaces: whole surfaces (:mod:`pointgs_stages.geometry.surfaces`). Before the grouping, each scene's large
            horizontal planes (floor, ceiling; walls too with ``vertical``), found from its flat geometric
            superpoints and grown over the voxels on them, replace the PointGS segments they cut through, so a floor
            is named as one unit; those that bound the room are named by their role. ``classes.h5`` keeps the named
            units as ``units`` beside the PointGS ``segments``.
    """

    num_classes: int = bounded(13, minimum=2)
    seed: int = 0
    feature_weights: dict = field(default_factory=lambda: dict(DEFAULT_FEATURE_WEIGHTS))
    kmeans_init: int = bounded(1000, minimum=1)
    voxel_size: float = bounded(0.05, exclusive_minimum=0)
    normal_k: int = bounded(16, minimum=3)
    up_axis: int = bounded(2, minimum=0, maximum=2)
    context_scales: list = bounded(default_factory=lambda: [0.15, 0.4, 1.0], exclusive_minimum=0, items=True)
    method: Literal["descriptors", "learned"] = "learned"
    learned: LearnedConfig = field(default_factory=LearnedConfig)
    seams: SeamParams = field(default_factory=SeamParams)
    surfaces: SurfaceParams = field(default_factory=SurfaceParams)

    @property
    def weights(self) -> dict[str, float]:
        """The weight of every feature group: the defaults with ``feature_weights`` applied."""
        return {**DEFAULT_FEATURE_WEIGHTS, **self.feature_weights}

    def __post_init__(self) -> None:
        check_bounds(self, "group")
        if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in self.context_scales):
            raise ConfigError(f"config key group.context_scales must be lengths, got {self.context_scales!r}")
        unknown = set(self.feature_weights) - set(FEATURE_GROUPS)
        if unknown:
            raise ConfigError(f"unknown config key group.feature_weights.{sorted(unknown)[0]}; known {list(FEATURE_GROUPS)}")
        for name, weight in self.feature_weights.items():
            if isinstance(weight, bool) or not isinstance(weight, (int, float)) or weight < 0:
                raise ConfigError(f"config key group.feature_weights.{name} must be a number >= 0, got {weight!r}")
        if not any(self.weights.values()):
            raise ConfigError("config key group.feature_weights: every group has weight 0, nothing to cluster on")

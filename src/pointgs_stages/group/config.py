"""Parameters of the group stage: :class:`GroupConfig`, the learned grouping's :class:`LearnedConfig`, the
descriptor's feature groups and their weights.

Torch-free, so that a process that only reads or validates these (the geometric baseline with its default
descriptors grouping, the workflow's schema checks) does not import torch (1.4-2 CPU-s) through
:mod:`pointgs_stages.group.learned`, which re-exports :class:`LearnedConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from pointgs_stages.errors import ConfigError
from pointgs_stages.geometry.seams import SeamParams
from pointgs_stages.geometry.surfaces import SurfaceParams


@dataclass
class LearnedConfig:
    """Parameters of the learned grouping (``group.learned``; the baseline's learned grouping uses the same).

    Attributes:
        rounds: pseudo-label rounds (k-means of the segment features, then training on the primitives).
        steps_per_round: Adam steps per round.
        primitives_per_class: pseudo-classes per dataset class in each round (P = this * K): more than K, so that
            a round's k-means need not merge two classes yet (GrowSP clusters into 300 primitives for 20 classes).
        hidden: width of the network's layers.
        embedding_dim: size of the learned (unit-length) feature per voxel.
        input_scales: grid cell edges (metres) of the input context statistics.
        pool_scales: grid cell edges (metres) the network mean-pools its hidden features over.
        learning_rate: Adam step size.
        temperature: of the cosine classifier's logits.
        max_train_voxels: per scene, the voxels a round trains on (a fixed random sample per scene); all voxels are
            embedded for the clustering. 10000, about a fifth of a 100k-point room's 5 cm voxels, trains in a third
            of the time of 30000 and varies less from seed to seed (docs/RESULTS.md).
        scenes_per_step: scenes in each step's batch (a random subset when the dataset has more).
        input_weight: weight of the standardised input statistics beside the learned features in the final
            k-means (0 clusters the learned features alone).
        descriptor_weight: weight of the calling stage's handcrafted segment descriptors beside the learned
            features in the final k-means (0: none; the descriptors are computed only when it is above 0).
        network_colour: whether the network sees the colour inputs. Without them it learns from geometry alone,
            and colour enters the grouping only through the segments' input statistics (``input_weight``).
        kmeans_init: restarts of the final k-means; see ``group.kmeans_init`` for why so many.
        round_kmeans_init: restarts of each round's k-means into primitives. A round's pseudo-labels need not be
            the best optimum (the network only learns which superpoints are alike); on the ScanNet sample a
            round's 10 restarts over its 1,594 superpoints into 60 primitives take 0.1-0.3 s.
        train_on: what the network's pseudo-labels are made of: ``superpoints`` (the scene's FH superpoints,
            :class:`pointgs_stages.geometry.superpoints.SuperpointParams` defaults on this stage's voxel grid) or
            ``segments`` (the segments being grouped, as before). The baseline's segments are its superpoints, so
            for it the two are the same.
        ensemble_rounds: the final k-means clusters every round's learned features of the grouped segments side by
            side (each round's network after its training, the blocks over the square root of the rounds, so
            together they keep a total variance of about 1), a snapshot ensemble over the pseudo-label rounds;
            False (the default) clusters the last round's alone: the ensemble helped on the synthetic demo and hurt
            on the real ScanNet sample (docs/RESULTS.md).
        networks: independently trained networks (each its own initialisation, training samples and pseudo-label
            k-means; the first seeded as a single network is) whose final features the last k-means clusters side
            by side, each block over the square root of their count: an ensemble against the training's
            seed-to-seed variance, at a cost linear in it. One: three came out no better (docs/RESULTS.md).
        outline_distance: whether the network's inputs (and so the segments' input statistics) carry each voxel's
            distance from the outline of the scan's floor plan (:func:`pointgs_stages.geometry.features3d.
            outline_distance`): walls lie on it, what stands against them within a metre, the middle of a room far
            from it; the network's pooling cells (1 m at most) cannot see that far.
        colour_reference: what the colour inputs are measured from: ``scene`` (the default) subtracts each scene's
            median CIE Lab (over its voxels, weighted by their points) from its voxels' Lab, so the segments' colour
            statistics say how a segment differs from its own room; ``absolute`` keeps the raw Lab. A scan's
            colours shift as a whole with its paint, light and the camera's white balance and exposure, and with
            absolute colour the final k-means gives one room's walls a class and another room's walls another.
    """

    rounds: int = 3
    steps_per_round: int = 100
    primitives_per_class: int = 3
    hidden: int = 64
    embedding_dim: int = 32
    input_scales: list = field(default_factory=lambda: [0.15, 0.4, 1.0])
    pool_scales: list = field(default_factory=lambda: [0.3, 1.0])
    learning_rate: float = 3e-3
    temperature: float = 1.0
    max_train_voxels: int = 10000
    scenes_per_step: int = 8
    input_weight: float = 1.0
    descriptor_weight: float = 0.0
    network_colour: bool = False
    kmeans_init: int = 1000
    round_kmeans_init: int = 10
    train_on: Literal["superpoints", "segments"] = "superpoints"
    ensemble_rounds: bool = False
    networks: int = 1
    outline_distance: bool = False
    colour_reference: Literal["scene", "absolute"] = "scene"

    def __post_init__(self) -> None:
        for name in ("rounds", "steps_per_round", "primitives_per_class", "hidden", "embedding_dim",
                     "max_train_voxels", "scenes_per_step", "kmeans_init", "round_kmeans_init", "networks"):  # fmt: skip
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"config key group.learned.{name} must be an integer >= 1, got {value!r}")
        for name in ("input_scales", "pool_scales"):
            value = getattr(self, name)
            if any(isinstance(v, bool) or not isinstance(v, (int, float)) or v <= 0 for v in value):
                raise ConfigError(f"config key group.learned.{name} must be lengths > 0, got {value!r}")
        if self.learning_rate <= 0 or self.temperature <= 0:
            raise ConfigError("config keys group.learned.learning_rate and group.learned.temperature must be > 0")
        for name in ("input_weight", "descriptor_weight"):
            if getattr(self, name) < 0:
                raise ConfigError(f"config key group.learned.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("ensemble_rounds", "outline_distance"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"config key group.learned.{name} must be true or false, got {getattr(self, name)!r}")
        if self.colour_reference not in ("scene", "absolute"):
            raise ConfigError(
                f"config key group.learned.colour_reference must be 'scene' or 'absolute', got {self.colour_reference!r}"
            )
        if self.train_on not in ("superpoints", "segments"):
            raise ConfigError(f"config key group.learned.train_on must be 'superpoints' or 'segments', got {self.train_on!r}")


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
            near-equal inertia but very different classes, so the group seed alone moves the result with few
            restarts; 1000 reach the same optimum from most seeds, and a restart costs milliseconds.
        voxel_size: Voxel edge (metres) of the grid the point normals are estimated on.
        normal_k: Voxels in each voxel normal's PCA neighbourhood.
        up_axis: Index of the up coordinate (2 = z for S3DIS, ScanNet and the synthetic rooms).
        context_scales: Grid cell edges (metres) of the ``context`` feature group, from part of an object to a
            piece of furniture.
        method: ``learned`` (the default: a network trained across the dataset's scenes,
            :mod:`pointgs_stages.group.learned`; it uses ``voxel_size``, ``normal_k``, ``up_axis`` and ``seed`` from
            here) or ``descriptors`` (k-means of the handcrafted descriptors above), which loses to it on real and
            synthetic scans alike (docs/RESULTS.md).
        learned: parameters of the learned grouping.
        seams: the merge of each scene's segments that the cut between two of its parts split in two
            (:mod:`pointgs_stages.geometry.seams`), before the whole surfaces; ``classes.h5`` keeps what was named
            as ``units``.
        surfaces: the merge of each scene's touching coplanar segments into whole surfaces before the grouping
            (:mod:`pointgs_stages.geometry.surfaces`); the grouping then names those units, which ``classes.h5``
            keeps as ``units`` beside the PointGS ``segments``.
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
    seams: SeamParams = field(default_factory=SeamParams)
    surfaces: SurfaceParams = field(default_factory=SurfaceParams)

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

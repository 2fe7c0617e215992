"""Parameters of the learned grouping (:mod:`pointgs_stages.geometry.learned_grouping`), :class:`LearnedConfig`: the
group stage's ``group.learned`` and the baseline's ``baseline.learned``.

Torch-free, so that a process that only reads or validates these (the geometric baseline with its default
descriptors grouping, the workflow's schema checks) does not import torch through the learned grouping.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pointgs_stages.bounds import bounded, check_bounds
from pointgs_stages.errors import ConfigError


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
        temperature: temperature of the cosine classifier's logits.
        max_train_voxels: per scene, the voxels a round trains on (a fixed random sample per scene); all voxels are
            embedded for the clustering. 10000 is about a fifth of a 100k-point room's 5 cm voxels; what it costs and
            gives against more is in docs/RESULTS.md and CHANGELOG.md (1a8d9bc).
        scenes_per_step: scenes in each step's batch (a random subset when the dataset has more).
        input_weight: weight of the standardised input statistics beside the learned features in the final
            k-means (0 clusters the learned features alone).
        descriptor_weight: weight of the calling stage's handcrafted segment descriptors (``group.feature_weights``,
            or the baseline's) beside the learned features in the final k-means (0: none; the descriptors are
            computed only when it is above 0).
        network_colour: whether the network sees the colour inputs. Without them it learns from geometry alone,
            and colour enters the grouping only through the segments' input statistics (``input_weight``).
        kmeans_init: restarts of the final k-means; see ``group.kmeans_init`` for why so many.
        round_kmeans_init: restarts of each round's k-means into primitives. A round's pseudo-labels need not be
            the best optimum (the network only learns which superpoints are alike), so few restarts do.
        train_on: what the network's pseudo-labels are made of: ``superpoints`` (each scene's FH superpoints,
            :class:`pointgs_stages.geometry.superpoints.SuperpointParams` defaults on this stage's voxel grid; many
            more targets than PointGS's segments) or ``segments`` (the segments being grouped). The baseline's
            segments are its superpoints, so for it the two are the same.
        ensemble_rounds: whether the final k-means clusters every round's learned features of the grouped segments
            side by side (each round's network after its training, the blocks over the square root of the rounds, so
            together they keep a total variance of about 1), a snapshot ensemble over the pseudo-label rounds; False
            (the default) clusters the last round's alone: the ensemble helped on the synthetic demo and hurt on the
            real ScanNet sample, where it widened the group seeds' spread (docs/RESULTS.md, "Grouping").
        networks: independently trained grouping networks (each its own initialisation, training samples and
            pseudo-label k-means; the first seeded as a single network is) whose final features the last k-means
            clusters side by side, each block over the square root of their count: an ensemble against the
            training's seed-to-seed variance, at a cost linear in it. The default is one: three came out no better
            (docs/RESULTS.md).
        outline_distance: whether the network's inputs (and so the segments' input statistics) carry each voxel's
            distance from the outline of the scan's floor plan
            (:func:`pointgs_stages.geometry.features3d.outline_distance`): walls lie on it, what stands against them
            within a metre, the middle of a room far from it; the network's pooling cells (1 m at most) cannot see
            that far.
        colour_reference: what the colour inputs are measured from: ``scene`` (the default) subtracts each scene's
            median CIE Lab (over its voxels, weighted by their points) from its voxels' Lab, so the segments' colour
            statistics say how a segment differs from its own room; ``absolute`` keeps the raw Lab. A scan's
            colours shift as a whole with its paint, light and the camera's white balance and exposure, and with
            absolute colour the final k-means gives one room's walls a class and another room's walls another.
    """

    rounds: int = bounded(3, minimum=1)
    steps_per_round: int = bounded(100, minimum=1)
    primitives_per_class: int = bounded(3, minimum=1)
    hidden: int = bounded(64, minimum=1)
    embedding_dim: int = bounded(32, minimum=1)
    input_scales: list = bounded(default_factory=lambda: [0.15, 0.4, 1.0], exclusive_minimum=0, items=True)
    pool_scales: list = bounded(default_factory=lambda: [0.3, 1.0], exclusive_minimum=0, items=True)
    learning_rate: float = bounded(3e-3, exclusive_minimum=0)
    temperature: float = bounded(1.0, exclusive_minimum=0)
    max_train_voxels: int = bounded(10000, minimum=1)
    scenes_per_step: int = bounded(8, minimum=1)
    input_weight: float = bounded(1.0, minimum=0)
    descriptor_weight: float = bounded(0.0, minimum=0)
    network_colour: bool = False
    kmeans_init: int = bounded(1000, minimum=1)
    round_kmeans_init: int = bounded(10, minimum=1)
    train_on: Literal["superpoints", "segments"] = "superpoints"
    ensemble_rounds: bool = False
    networks: int = bounded(1, minimum=1)
    outline_distance: bool = False
    colour_reference: Literal["scene", "absolute"] = "scene"

    def __post_init__(self) -> None:
        check_bounds(self, "group.learned")
        for name in ("rounds", "steps_per_round", "primitives_per_class", "hidden", "embedding_dim",
                     "max_train_voxels", "scenes_per_step", "kmeans_init", "round_kmeans_init", "networks"):  # fmt: skip
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"config key group.learned.{name} must be an integer, got {value!r}")
        for name in ("input_scales", "pool_scales"):
            value = getattr(self, name)
            if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
                raise ConfigError(f"config key group.learned.{name} must be lengths, got {value!r}")
        for name in ("ensemble_rounds", "outline_distance"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"config key group.learned.{name} must be true or false, got {getattr(self, name)!r}")

"""Stage cluster: HDBSCAN over the scale-gated affinity features gives every Gaussian a segment id (PointGS Sec. 3.3).

1. Each Gaussian's distilled feature is gated at ``scale_gate`` (a scale quantile in [0, 1]: the paper uses 0.4
   on S3DIS and 0.3 on ScanNet; the workflow sets it per dataset) and L2-normalised again
   (:func:`pointgs_stages.geometry.scale_gate.gated_features`).
2. HDBSCAN (``sklearn.cluster.HDBSCAN``, Euclidean distance between unit vectors, ``min_cluster_size`` 40,
   ``cluster_selection_epsilon`` 0.01, the :class:`ClusterConfig` defaults; SAGA's 10 on its 2 % subset, scaled to
   our larger one; refitted with epsilon 0 where scikit-learn's epsilon code hits its NumPy-2 bug, see
   :func:`run_hdbscan`) runs on a seeded random subset: ``sample_fraction`` of the Gaussians,
   at least ``min_samples_count`` (or all of them when fewer), at most ``max_samples_count``.
3. Every Gaussian, sampled or not, takes the cluster whose mean (normalised) feature has the highest cosine
   similarity with its own.

Noise: samples HDBSCAN calls noise do not form a cluster and do not enter any cluster mean; like every other
Gaussian they are then assigned to the most similar cluster, so every Gaussian gets a label >= 0. The attribute
``noise`` is the fraction of the sample HDBSCAN called noise. Labels are renumbered 0..n-1 by decreasing size
(ties by the cluster's first Gaussian) and clusters that end up with no Gaussian are dropped.

All noise: when HDBSCAN finds no cluster at all (e.g. features that carry no structure), the stage does not fail:
it logs a warning and puts every Gaussian in one cluster (``n_clusters`` 1, attribute ``fallback`` true), so the
downstream stages still run and the evaluation shows the failure as one segment.

CLI::

    python -m pointgs_stages.cluster --features p0/features.h5 --gaussians p0/gaussians.ply \\
        --labels p0/gaussian_labels.h5 --config '{"scale_gate": 0.4}'
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from pointgs_stages.bounds import bounded, check_bounds
from pointgs_stages.cli import config_to_dict, exit_process, run_stage
from pointgs_stages.errors import ConfigError, InputError
from pointgs_stages.geometry.scale_gate import gated_features
from pointgs_stages.io import read_gaussians_ply, read_h5, write_h5

log = logging.getLogger("pointgs.cluster")


@dataclass
class ClusterConfig:
    """Parameters of the cluster stage.

    Attributes:
        scale_gate: Scale quantile in [0, 1] at which features are gated (paper: 0.4 S3DIS, 0.3 ScanNet).
        min_cluster_size: HDBSCAN's smallest cluster, in samples (SAGA: 10 on its 2 % subset). 40 on our subset
            of at least 12000 samples keeps the smallest cluster near the share of the sample that 10 was of the
            3000 samples we drew before (1/300).
        cluster_selection_epsilon: HDBSCAN's merge distance (SAGA: 0.01).
        sample_fraction: Fraction of the Gaussians HDBSCAN clusters (SAGA: 2 %).
        min_samples_count: At least this many samples (or all Gaussians when fewer). The subset is what makes the
            segments depend on the cluster seed: with fewer samples the seed alone decides them, and 12000 keeps it
            from deciding them (docs/RESULTS.md, "Seeds").
        max_samples_count: At most this many samples (None: no cap); bounds HDBSCAN's time on huge scenes.
        seed: Seed of the subset.
        method: Which labeller the workflow's cluster rule runs: ``affinity`` (PointGS: HDBSCAN on the distilled
            features) or ``vote`` (:mod:`pointgs_stages.ablation.vote`, direct multi-view mask voting without
            features or distill, the ablation rows before "+ affinity features"; its parameters are the ``vote``
            section).
    """

    scale_gate: float = bounded(0.4, minimum=0, maximum=1)
    min_cluster_size: int = bounded(40, minimum=2)
    cluster_selection_epsilon: float = bounded(0.01, minimum=0)
    sample_fraction: float = bounded(0.02, maximum=1, exclusive_minimum=0)
    min_samples_count: int = bounded(12000, minimum=1)
    max_samples_count: int | None = 50000
    seed: int = 0
    method: Literal["affinity", "vote"] = "affinity"

    def __post_init__(self) -> None:
        check_bounds(self, "cluster")
        if self.max_samples_count is not None and self.max_samples_count < self.min_cluster_size:
            raise ConfigError("config key cluster.max_samples_count must be >= cluster.min_cluster_size")


def sample_size(n: int, config: ClusterConfig) -> int:
    """How many Gaussians HDBSCAN sees: the fraction, raised to ``min_samples_count``, capped, at most n."""
    count = max(int(round(config.sample_fraction * n)), config.min_samples_count)
    if config.max_samples_count is not None:
        count = min(count, config.max_samples_count)
    return int(min(count, n))


def assign_to_clusters(features: np.ndarray, sample_labels: np.ndarray, sample_index: np.ndarray) -> np.ndarray:
    """Every row takes the cluster whose normalised mean feature is most similar (cosine) to it.

    Args:
        features: Unit features of all Gaussians. [G, D].
        sample_labels: HDBSCAN labels of the samples (-1 = noise, not a cluster). [S].
        sample_index: Rows of ``features`` that were sampled. [S].

    Returns:
        Cluster ids in ``0..n-1`` (the non-negative sample labels' order), one per row. [G] int64.
    """
    ids = np.unique(sample_labels[sample_labels >= 0])
    centres = np.stack([features[sample_index[sample_labels == c]].mean(axis=0) for c in ids])
    centres /= np.maximum(np.linalg.norm(centres, axis=1, keepdims=True), 1e-12)
    out = np.empty(len(features), np.int64)
    chunk = 65536
    for lo in range(0, len(features), chunk):
        out[lo : lo + chunk] = np.argmax(features[lo : lo + chunk] @ centres.T, axis=1)
    return out


def relabel_by_size(labels: np.ndarray) -> np.ndarray:
    """Renumbers ids 0..n-1 by decreasing count (ties by first occurrence), dropping unused ids. [G] int32."""
    ids, first, counts = np.unique(labels, return_index=True, return_counts=True)
    order = np.lexsort((first, -counts))
    mapping = np.empty(ids.max() + 1 if len(ids) else 0, np.int64)
    mapping[ids[order]] = np.arange(len(ids))
    return mapping[labels].astype(np.int32)


def run_hdbscan(sample: np.ndarray, config: ClusterConfig) -> np.ndarray:
    """HDBSCAN labels of the samples (-1 = noise).

    scikit-learn <= 1.9.1 with NumPy 2 raises ``TypeError: only 0-dimensional arrays can be converted to Python
    scalars`` in ``traverse_upwards`` whenever a non-zero ``cluster_selection_epsilon`` meets tied distances in
    the condensed tree (scikit-learn issue #33219, fix pending). Then this refits with epsilon 0 and logs a
    warning: epsilon 0.01 between unit vectors only merges clusters closer than 0.01, so the difference is small.
    """
    from sklearn.cluster import HDBSCAN

    def fit(epsilon: float) -> np.ndarray:
        model = HDBSCAN(min_cluster_size=config.min_cluster_size, cluster_selection_epsilon=epsilon, copy=True)
        return model.fit_predict(sample)

    if config.cluster_selection_epsilon > 0:
        try:
            return fit(config.cluster_selection_epsilon)
        except TypeError as exc:
            if "0-dimensional" not in str(exc):
                raise
            log.warning(
                "scikit-learn HDBSCAN failed with cluster_selection_epsilon=%g (scikit-learn issue #33219); "
                "refitting with epsilon 0", config.cluster_selection_epsilon,
            )  # fmt: skip
    return fit(0.0)


def cluster_features(features: np.ndarray, config: ClusterConfig) -> tuple[np.ndarray, float, bool]:
    """HDBSCAN on a subset of unit features, then nearest-mean assignment of all.

    Args:
        features: Gated, normalised per-Gaussian features. [G, D].
        config: The stage configuration.

    Returns:
        ``(labels, noise_fraction, fallback)``: labels [G] int32 >= 0; fraction of samples HDBSCAN called noise;
        whether HDBSCAN found no cluster and everything went into one.
    """
    n = len(features)
    rng = np.random.default_rng(config.seed)
    count = sample_size(n, config)
    sample_index = np.sort(rng.choice(n, size=count, replace=False)) if count < n else np.arange(n)
    sample = features[sample_index].astype(np.float64)
    if count < config.min_cluster_size:
        sample_labels = np.full(count, -1)
    else:
        sample_labels = run_hdbscan(sample, config)
    noise = float(np.mean(sample_labels < 0)) if count else 1.0
    if not np.any(sample_labels >= 0):
        log.warning(
            "HDBSCAN found no cluster in %d samples (all noise); every Gaussian goes into one cluster", count
        )
        return np.zeros(n, np.int32), noise, True
    labels = assign_to_clusters(features, sample_labels, sample_index)
    return relabel_by_size(labels), noise, False


def run(config: ClusterConfig, threads: int, features: Path, gaussians: Path, labels: Path) -> None:
    """Clusters Gaussians by their scale-gated affinity features with HDBSCAN; writes one segment id each."""
    if config.method != "affinity":
        raise ConfigError("config key cluster.method: vote is run by pointgs_stages.ablation.vote, not by the cluster module")
    start = time.perf_counter()
    data, _ = read_h5(features, "distill", ["features", "gate_weight", "gate_bias"])
    cloud = read_gaussians_ply(gaussians)
    if len(data["features"]) != len(cloud):
        raise InputError(f"{features}: {len(data['features'])} feature rows but {gaussians} holds {len(cloud)} Gaussians")
    if not np.all(np.isfinite(data["features"])):
        raise InputError(f"{features}: features hold NaN/inf")
    gated = gated_features(data, config.scale_gate)
    result, noise, fallback = cluster_features(gated, config)
    n_clusters = int(result.max()) + 1
    write_h5(
        labels,
        "cluster",
        {"xyz": cloud.means.astype(np.float32), "labels": result},
        params=config_to_dict(config),
        attrs={"n_clusters": n_clusters, "noise": noise, "fallback": bool(fallback), "n_samples": sample_size(len(cloud), config)},
    )
    log.info(
        "%d Gaussians -> %d clusters (noise %.1f %% of %d samples) in %.1f s",
        len(cloud), n_clusters, 100 * noise, sample_size(len(cloud), config), time.perf_counter() - start,
    )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """``python -m pointgs_stages.cluster --features F --gaussians G --labels L --config JSON``."""
    return run_stage(
        "cluster", run, ClusterConfig, inputs=["features", "gaussians"], outputs=["labels"], argv=argv
    )


if __name__ == "__main__":
    exit_process(main())

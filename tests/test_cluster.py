"""Tests of the cluster stage: blobs give their clusters, noise handling, all-noise fallback, determinism, inputs."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from pointgs_stages import cluster
from pointgs_stages.cluster import ClusterConfig
from pointgs_stages.io import GaussianCloud, read_h5, write_gaussians_ply, write_h5


def _cloud(n: int) -> GaussianCloud:
    rng = np.random.default_rng(0)
    return GaussianCloud(
        means=rng.normal(size=(n, 3)).astype(np.float32), sh_dc=np.zeros((n, 3), np.float32),
        sh_rest=np.zeros((n, 0, 3), np.float32), opacity_logits=np.zeros(n, np.float32),
        log_scales=np.full((n, 3), -3.0, np.float32), quats=np.tile(np.float32([1, 0, 0, 0]), (n, 1)),
    )  # fmt: skip


def _blobs(n_per: int, centres: int, spread: float, dim: int = 8, seed: int = 0):
    rng = np.random.default_rng(seed)
    axes = np.eye(dim)[:centres]
    truth = np.repeat(np.arange(centres), n_per)
    feats = axes[truth] + rng.normal(scale=spread, size=(len(truth), dim))
    feats /= np.linalg.norm(feats, axis=1, keepdims=True)
    return feats.astype(np.float32), truth


def _write(tmp_path, feats, gate_bias=10.0):
    dim = feats.shape[1]
    features = tmp_path / "features.h5"
    write_h5(
        features, "distill",
        {"features": feats, "gate_weight": np.zeros(dim, np.float32), "gate_bias": np.full(dim, gate_bias, np.float32),
         "scale_quantiles": np.linspace(0, 1, 5).astype(np.float32), "loss": np.zeros(1, np.float32)},
    )  # fmt: skip
    gaussians = tmp_path / "gaussians.ply"
    write_gaussians_ply(gaussians, _cloud(len(feats)))
    return features, gaussians


def _run(features, gaussians, out, **config):
    argv = ["--features", str(features), "--gaussians", str(gaussians), "--labels", str(out)]
    return cluster.main(argv + ["--config", json.dumps(config)])


def test_three_blobs_three_clusters_every_gaussian_labelled(tmp_path):
    feats, truth = _blobs(400, 3, 0.05)
    features, gaussians = _write(tmp_path, feats)
    out = tmp_path / "labels.h5"
    assert _run(features, gaussians, out, sample_fraction=0.5, min_samples_count=100) == 0
    data, attrs = read_h5(out, "cluster")
    assert attrs["n_clusters"] == 3 and not attrs["fallback"] and 0.0 <= attrs["noise"] < 0.2
    labels = data["labels"]
    assert labels.dtype == np.int32 and labels.min() == 0 and data["xyz"].shape == (len(feats), 3)
    for c in range(3):  # each blob one label, labels differ between blobs
        assert len(np.unique(labels[truth == c])) == 1
    assert len(np.unique(labels)) == 3


def test_noise_samples_are_assigned_like_every_other_gaussian():
    feats, truth = _blobs(200, 2, 0.03)
    rng = np.random.default_rng(3)
    outliers = rng.normal(size=(5, feats.shape[1])).astype(np.float32)
    outliers[:, :2] = 0.0  # away from both blobs
    outliers /= np.linalg.norm(outliers, axis=1, keepdims=True)
    labels, noise, fallback = cluster.cluster_features(np.concatenate([feats, outliers]), ClusterConfig(sample_fraction=1.0))
    assert not fallback and noise > 0 and labels.min() >= 0 and len(np.unique(labels)) == 2


def test_all_noise_falls_back_to_one_cluster(tmp_path, caplog):
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(30, 16)).astype(np.float32)  # structureless, fewer points than two clusters need
    feats /= np.linalg.norm(feats, axis=1, keepdims=True)
    features, gaussians = _write(tmp_path, feats)
    out = tmp_path / "labels.h5"
    assert _run(features, gaussians, out, min_cluster_size=20) == 0
    data, attrs = read_h5(out, "cluster")
    assert attrs["fallback"] and attrs["n_clusters"] == 1 and attrs["noise"] == 1.0
    np.testing.assert_array_equal(data["labels"], 0)


def test_deterministic_and_seed_changes_sample(monkeypatch):
    """The same seed draws the same subset and gives the same labels; another seed draws another subset (of the
    same size), which on blobs this far apart finds the same four clusters."""
    feats, truth = _blobs(300, 4, 0.08, seed=1)
    samples = []
    hdbscan = cluster.run_hdbscan

    def recording(sample, config):
        samples.append(sample.copy())
        return hdbscan(sample, config)

    monkeypatch.setattr(cluster, "run_hdbscan", recording)
    config = ClusterConfig(sample_fraction=0.2, min_samples_count=50)
    a = cluster.cluster_features(feats, config)[0]
    b = cluster.cluster_features(feats, config)[0]
    other = cluster.cluster_features(feats, dataclasses.replace(config, seed=config.seed + 1))[0]
    np.testing.assert_array_equal(a, b)
    assert len(samples) == 3 and len(samples[0]) == 240 < len(feats)
    np.testing.assert_array_equal(samples[0], samples[1])
    assert samples[2].shape == samples[0].shape and not np.array_equal(samples[2], samples[0])
    for labels in (a, other):  # each blob one cluster, four clusters
        pairs = np.unique(np.stack([labels, truth], 1), axis=0)
        assert len(pairs) == len(np.unique(labels)) == 4


def test_sample_size_rules():
    config = ClusterConfig(sample_fraction=0.02, min_samples_count=3000, max_samples_count=50000)
    assert cluster.sample_size(100_000, config) == 3000
    assert cluster.sample_size(1000, config) == 1000
    assert cluster.sample_size(10_000_000, config) == 50000
    assert cluster.sample_size(10_000_000, ClusterConfig(max_samples_count=None)) == 200_000


def test_relabel_by_size():
    np.testing.assert_array_equal(cluster.relabel_by_size(np.array([5, 2, 2, 9, 5, 2])), [1, 0, 0, 2, 1, 0])


def test_gate_is_applied(tmp_path):
    # two groups differ only in channel 1; a gate that closes channel 1 makes them one cluster
    rng = np.random.default_rng(0)
    base = np.zeros((600, 4), np.float32)
    base[:, 0] = 1.0
    base[300:, 1] = 1.0
    base += rng.normal(scale=0.01, size=base.shape).astype(np.float32)
    features, gaussians = _write(tmp_path, base)
    data = {"features": base, "gate_weight": np.array([0, -40, 0, 0.0]), "gate_bias": np.array([10, 20, 10, 10.0])}
    from pointgs_stages.geometry.scale_gate import gated_features

    config = ClusterConfig(sample_fraction=1.0)
    open_gate = cluster.cluster_features(gated_features(data, 0.0), config)[0]
    assert len(np.unique(open_gate)) == 2 and len(np.unique(open_gate[:300])) == 1
    closed = gated_features(data, 1.0)
    assert float(closed[:300].mean(0) @ closed[300:].mean(0)) > 0.99  # the groups became indistinguishable


def test_hdbscan_epsilon_bug_is_worked_around(caplog):
    # tied distances (exact duplicates): scikit-learn <= 1.9.1 raises in its epsilon search (issue #33219)
    feats = np.repeat(np.eye(4, dtype=np.float32)[:2], 300, axis=0)
    labels = cluster.run_hdbscan(feats, ClusterConfig())
    assert set(labels) <= {-1, 0, 1} and len(labels) == 600


def test_mismatched_inputs_and_bad_config(tmp_path, capsys):
    feats, _ = _blobs(20, 2, 0.05)
    features, _ = _write(tmp_path, feats)
    other = tmp_path / "other.ply"
    write_gaussians_ply(other, _cloud(7))
    assert _run(features, other, tmp_path / "l.h5") == 2
    assert "feature rows" in capsys.readouterr().err
    with pytest.raises(Exception, match="scale_gate"):
        ClusterConfig(scale_gate=1.5)

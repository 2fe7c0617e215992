"""Benchmark of the geometric baseline against the plain k-means yardsticks, with the evaluate protocol.

Prints one table per dataset: the real S3DIS room of ../shared (skipped with a message when absent) and, when the
synthetic generator is importable, a 3-room synthetic dataset (pooled, dataset-level matching). Rows:

* ``kmeans |n_z|+h``: plain per-point k-means (K = 13) on |normal_z| (open3d, 16 NN) and min-max normalised height;
* ``kmeans |n_z|+h+rgb``: the same with RGB in [0, 1] appended;
* ``baseline``: :mod:`pointgs_stages.baseline` with its defaults.

k-means lands in different local optima, so each row runs several seeds and prints mean, min and max of mIoU.
Columns: mIoU / oAcc / mAcc (percent, mean over seeds), mIoU min..max, and the wall time of one run.

Usage: ``.venv/bin/python bench/baseline.py [--seeds 5] [--threads 2]``
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from sklearn.cluster import KMeans

from pointgs_stages import baseline
from pointgs_stages.geometry import features3d
from pointgs_stages.geometry.superpoints import felzenszwalb_segments
from pointgs_stages.datasets import S3DIS_CLASSES, read_scene
from pointgs_stages.evaluate import evaluate_dataset

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "s3dis_sample"
ROOM = "Area_5_conferenceRoom_1"


def kmeans_yardstick(xyz: np.ndarray, rgb: np.ndarray, with_colour: bool, seed: int) -> np.ndarray:
    """Per-point k-means (K = 13) on |n_z| and min-max normalised height (and RGB). [N] labels."""
    normals = features3d.estimate_normals(xyz, k=16, method="open3d")
    z = xyz[:, 2]
    columns = [np.abs(normals[:, 2]), (z - z.min()) / (z.max() - z.min())]
    if with_colour:
        columns += list((rgb / 255.0).T)
    return KMeans(13, random_state=seed).fit_predict(np.stack(columns, axis=1))


def score(scenes, predictions) -> tuple[float, float, float]:
    gt = {i: labels for i, (_, _, labels) in enumerate(scenes)}
    pred = {i: p for i, p in enumerate(predictions)}
    metrics = evaluate_dataset(gt, pred, S3DIS_CLASSES, 13)[0]
    return metrics["miou"], metrics["oacc"], metrics["macc"]


def bench(name: str, scenes, seeds: int, threads: int) -> None:
    print(f"\n{name}: {len(scenes)} scene(s), {sum(len(s[0]) for s in scenes)} points, K = 13")
    print(f"{'method':<22} {'mIoU':>6} {'oAcc':>6} {'mAcc':>6}   {'mIoU min..max':>14} {'time/run':>9}")
    methods = {
        "kmeans |n_z|+h": lambda seed: [kmeans_yardstick(x, c, False, seed) for x, c, _ in scenes],
        "kmeans |n_z|+h+rgb": lambda seed: [kmeans_yardstick(x, c, True, seed) for x, c, _ in scenes],
        "baseline": lambda seed: [
            pred
            for pred, _ in baseline.segment_dataset(
                [(x, c) for x, c, _ in scenes], baseline.BaselineConfig(seed=seed), threads
            )[0]
        ],
    }
    for method, predict in methods.items():
        rows, times = [], []
        for seed in range(seeds):
            start = time.perf_counter()
            predictions = predict(seed)
            times.append(time.perf_counter() - start)
            rows.append(score(scenes, predictions))
        values = np.array(rows)
        mean = values.mean(axis=0)
        print(
            f"{method:<22} {mean[0]:6.1f} {mean[1]:6.1f} {mean[2]:6.1f}   "
            f"{values[:, 0].min():6.1f}..{values[:, 0].max():<6.1f} {np.median(times):8.1f}s"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    # Compile the numba kernel outside the timed runs.
    felzenszwalb_segments(3, np.array([[0, 1], [1, 2]]), np.array([0.1, 0.2]), 1.0, 1)
    if SHARED.is_dir():
        room = read_scene("s3dis", SHARED, ROOM, S3DIS_CLASSES)
        bench(f"real S3DIS {ROOM} (partial)", [(room.xyz.astype(np.float64), room.rgb, room.labels)], args.seeds,
              args.threads)  # fmt: skip
    else:
        print(f"shared room absent ({SHARED}); skipping the real-data table")
    try:
        from pointgs_stages.datasets.synthetic import generate as synthetic
    except ImportError:
        print("synthetic generator not available; skipping the synthetic table")
        return
    scenes = []
    for index in range(3):
        _, files = synthetic.generate_room("default", 0, index, 100_000)
        table = np.concatenate([points for _, points in files])
        labels = np.concatenate([np.full(len(p), S3DIS_CLASSES.index(f.rsplit("_", 1)[0])) for f, p in files])
        scenes.append((table[:, :3], table[:, 3:6].astype(np.uint8), labels))
    bench("synthetic default preset, seed 0, 3 rooms pooled", scenes, args.seeds, args.threads)


if __name__ == "__main__":
    main()

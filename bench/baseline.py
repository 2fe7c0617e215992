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

import sys
from pathlib import Path

import numpy as np
from sklearn.cluster import KMeans

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import Column, bench_parser, emit, machine, table, timed  # noqa: E402

from pointgs_stages import baseline  # noqa: E402
from pointgs_stages.geometry import features3d  # noqa: E402
from pointgs_stages.geometry.superpoints import felzenszwalb_segments  # noqa: E402
from pointgs_stages.datasets import S3DIS_CLASSES, read_scene  # noqa: E402
from pointgs_stages.evaluate import evaluate_dataset  # noqa: E402

COLUMNS = [
    Column("method", "method", "<22"), Column("miou", "mIoU", ">6.1f"), Column("oacc", "oAcc", ">6.1f"),
    Column("macc", "mAcc", ">6.1f"), Column("miou_range", "  mIoU min..max", ">16"),
    Column("seconds_per_run", "time/run s", ">10.1f"),
]  # fmt: skip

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


def bench(name: str, scenes, seeds: int, threads: int) -> dict:
    """One table: per method the mean mIoU / oAcc / mAcc over the seeds, the mIoU range and the median wall time."""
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
    rows = []
    for method, predict in methods.items():
        scores, times = [], []
        for seed in range(seeds):
            with timed() as t:
                predictions = predict(seed)
            times.append(t.wall)
            scores.append(score(scenes, predictions))
        values = np.array(scores)
        mean = values.mean(axis=0)
        rows.append({"method": method, "miou": mean[0], "oacc": mean[1], "macc": mean[2],
                     "miou_min": values[:, 0].min(), "miou_max": values[:, 0].max(),
                     "miou_range": f"{values[:, 0].min():6.1f}..{values[:, 0].max():<6.1f}",
                     "seconds_per_run": float(np.median(times))})  # fmt: skip
    return {"dataset": name, "scenes": len(scenes), "points": sum(len(s[0]) for s in scenes), "rows": rows}


def text(result: dict) -> str:
    return f"\n{result['dataset']}: {result['scenes']} scene(s), {result['points']} points, K = 13\n" + table(
        COLUMNS, result["rows"]
    )


def main() -> int:
    parser = bench_parser(__doc__)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    felzenszwalb_segments(3, np.array([[0, 1], [1, 2]]), np.array([0.1, 0.2]), 1.0, 1)
    tables, notes = [], []
    if SHARED.is_dir():
        room = read_scene("s3dis", SHARED, ROOM, S3DIS_CLASSES)
        tables.append(bench(f"real S3DIS {ROOM} (partial)", [(room.xyz.astype(np.float64), room.rgb, room.labels)],
                            args.seeds, args.threads))  # fmt: skip
    else:
        notes.append(f"shared room absent ({SHARED}); skipping the real-data table")
    try:
        from pointgs_stages.datasets.synthetic import generate as synthetic
    except ImportError:
        notes.append("synthetic generator not available; skipping the synthetic table")
        synthetic = None
    if synthetic is not None:
        scenes = []
        for index in range(3):
            _, files = synthetic.generate_room("default", 0, index, 100_000)
            table_rows = np.concatenate([points for _, points in files])
            labels = np.concatenate([np.full(len(p), S3DIS_CLASSES.index(f.rsplit("_", 1)[0])) for f, p in files])
            scenes.append((table_rows[:, :3], table_rows[:, 3:6].astype(np.uint8), labels))
        tables.append(bench("synthetic default preset, seed 0, 3 rooms pooled", scenes, args.seeds, args.threads))
    result = {"seeds": args.seeds, "threads": args.threads, "machine": machine(), "tables": tables, "notes": notes}
    return emit(args, result, lambda: "\n".join(notes + [text(t) for t in tables]))


if __name__ == "__main__":
    sys.exit(main())

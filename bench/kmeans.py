"""Benchmark of the grouping's weighted k-means: scikit-learn's ``KMeans`` against ``geometry.kmeans`` side by side.

The shapes are the grouping's (segments x columns, K, restarts): the learned grouping's final k-means of the
ScanNet sample (232 segments of 104 columns, K = 20, 1000 restarts) and of a larger dataset, a round's k-means into
primitives (1,600 training superpoints, 72 columns, K = 60, 10 restarts) and the baseline's descriptors k-means
(3,000 superpoints, 20 columns, K = 13, 1000 restarts). The data are overlapping Gaussian blobs (many local optima,
as real segment features have) weighted by the square root of a segment size. Per row: wall time and the winning
inertia of scikit-learn (its default threads) and of ours on 1 and 2 threads (the group rule's two); lower inertia
is the better optimum. Random blobs need more Lloyd iterations than real segment features: on the real
superpoints of the ScanNet sample the baseline job (its k-means on one thread) took 6.5-7.0 s with ours against
20-23 s with scikit-learn's. The machine may be shared: the load average is printed.

    .venv/bin/python bench/kmeans.py [--rows small|all] [--repeats 3]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import bench_parser, best_of, emit, machine  # noqa: E402

SHAPES = {
    "learned final, ScanNet sample": (232, 104, 20, 1000),
    "learned round": (1600, 72, 60, 10),
    "baseline descriptors": (3000, 20, 13, 1000),
    "learned final, 10x the segments": (2320, 104, 20, 1000),
}


def make_data(rows: int, columns: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    centres = rng.normal(0.0, 1.0, (max(4, rows // 12), columns))
    data = centres[rng.integers(0, len(centres), rows)] + rng.normal(0.0, 0.7, (rows, columns))
    weights = np.sqrt(rng.lognormal(6.0, 1.5, rows))
    return data, weights


def main() -> int:
    parser = bench_parser(__doc__)
    parser.add_argument("--rows", choices=["small", "all"], default="all")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    import numba
    from sklearn.cluster import KMeans

    from pointgs_stages.geometry.kmeans import kmeans

    kmeans(np.random.default_rng(0).normal(size=(50, 3)), None, 3, 2, 0)  # compile / load the cache first
    shapes = dict(list(SHAPES.items())[:3]) if args.rows == "small" else SHAPES
    lines = [f"load average {machine()['load_average']:.2f}; best of {args.repeats}; inertia: the winning restart's"]
    header = f"{'k-means':34s} {'N x D':>10s} {'K':>3s} {'restarts':>8s} | {'sklearn s':>9s} {'inertia':>12s} |"
    header += f" {'ours 1t s':>9s} {'ours 2t s':>9s} {'inertia':>12s} | {'speed-up 2t':>11s}"
    lines += [header, "-" * len(header)]
    results = []
    for name, (rows, columns, clusters, restarts) in shapes.items():
        data, weights = make_data(rows, columns, seed=rows)
        sk_time, sk_inertia = best_of(
            args.repeats,
            lambda: KMeans(clusters, n_init=restarts, random_state=0).fit(data, sample_weight=weights).inertia_,
        )
        ours = {}
        for threads in (1, 2):
            numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
            ours[threads] = best_of(args.repeats, lambda: kmeans(data, weights, clusters, restarts, 0).inertia)
        lines.append(
            f"{name:34s} {f'{rows}x{columns}':>10s} {clusters:3d} {restarts:8d} | {sk_time:9.2f} {sk_inertia:12.1f} |"
            f" {ours[1][0]:9.2f} {ours[2][0]:9.2f} {ours[2][1]:12.1f} | {sk_time / ours[2][0]:10.1f}x"
        )
        results.append({"shape": name, "rows": rows, "columns": columns, "k": clusters, "restarts": restarts,
                        "sklearn_s": sk_time, "sklearn_inertia": sk_inertia, "ours_1t_s": ours[1][0],
                        "ours_2t_s": ours[2][0], "ours_inertia": ours[2][1]})  # fmt: skip
    return emit(args, {"machine": machine(), "repeats": args.repeats, "rows": results}, "\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())

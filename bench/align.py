"""Benchmark of stages align + transfer: 1M points, 300k Gaussians (goal: <= 60 s on 2 cores).

A synthetic labelled room (tests/helpers.py's generator) is sampled with ``--points`` points; the Gaussians are a
noisy subsample with 5 % floaters, moved into their own frame by a random similarity (scale 0.2-5, a cube rotation
plus up to 10 degrees, translation up to two rooms). Both stages run in-process through their ``run`` functions on
real files; the table shows each step's wall time and process CPU time (all threads), and the load average (the
machine may be shared: under load, CPU time is the better measure), and the label accuracy against the ground truth.

    .venv/bin/python bench/align.py [--points 1000000] [--gaussians 300000] [--seed 0] [--threads 2] [--no-filter]
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))

from pointgs_stages import align, transfer  # noqa: E402
from pointgs_stages.cli import set_threads  # noqa: E402
from pointgs_stages.io import GaussianCloud, read_h5, write_gaussians_ply  # noqa: E402
from helpers import make_gaussians, make_room, random_similarity, write_labels, write_scene  # noqa: E402
from _timing import Column, bench_parser, emit, machine, table, timed  # noqa: E402

COLUMNS = [Column("step", "step", "<52"), Column("wall_s", "wall s", ">8.2f"), Column("cpu_s", "CPU s", ">8.2f")]


def main() -> int:
    parser = bench_parser(__doc__)
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--gaussians", type=int, default=300_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--no-filter", action="store_true", help="transfer without the consistency filter")
    args = parser.parse_args()
    set_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    xyz, labels = make_room(args.points, args.seed)
    centres, gaussian_labels, _ = make_gaussians(xyz, labels, rng, int(round(args.gaussians / 1.05)))
    truth = random_similarity(rng)
    own = align.apply_transform(truth, centres)
    n = len(own)
    cloud = GaussianCloud(own.astype(np.float32), rng.normal(size=(n, 3)).astype(np.float32),
                          np.zeros((n, 15, 3), np.float32), np.zeros(n, np.float32),
                          np.full((n, 3), -4.0, np.float32), np.tile(np.float32([1, 0, 0, 0]), (n, 1)))  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        points, parts = write_scene(tmp, xyz)
        label_path = write_labels(tmp / "p0" / "gaussian_labels.h5", own, gaussian_labels)
        write_gaussians_ply(tmp / "p0" / "gaussians.ply", cloud)
        with timed() as aligning:
            align.run(align.AlignConfig(), args.threads, gaussians=tmp / "p0" / "gaussians.ply", points=points,
                      parts=parts, part="p0", alignment=tmp / "p0" / "alignment.json",
                      aligned=tmp / "p0" / "aligned.h5")  # fmt: skip
        with timed() as transferring:
            transfer.run(transfer.TransferConfig(filter=not args.no_filter), args.threads, points=points,
                         parts=parts, aligned=[tmp / "p0" / "aligned.h5"], labels=[label_path],
                         gaussians=[tmp / "p0" / "gaussians.ply"],
                         point_labels=tmp / "point_labels.h5", segmented=tmp / "segmented.ply",
                         labelled_gaussians=tmp / "gaussians_labelled.ply")  # fmt: skip
        wall_align, wall_transfer, cpu = aligning.wall, transferring.wall, aligning.cpu + transferring.cpu
        report = json.loads((tmp / "p0" / "alignment.json").read_text())
        data, attrs = read_h5(tmp / "point_labels.h5", "transfer")
        _, aligned_attrs = read_h5(tmp / "p0" / "aligned.h5", "align", names=[])
    found = np.asarray(aligned_attrs["transform"])
    error = float(np.abs(found @ truth - np.eye(4))[:3].max())
    accuracy = float((data["segments"] == labels).mean())
    a, t = report["timings_s"], attrs["timings_s"]
    rows = [
        (f"align: KDE denoising ({report['denoise']['n_kept']} of {n} kept)", a["kde"], a["cpu_kde"]),
        ("align: diameters (hull + FPS)", a["diameters"], a["cpu_diameters"]),
        (f"align: ICP, {len(report['candidates'])} candidates + refine", a["icp"], a["cpu_icp"]),
        ("align total, incl. read/write", wall_align, a["cpu_total"]),
        ("transfer: consistency filter" + (" (off)" if args.no_filter else ""), t["filter"], t["cpu_filter"]),
        ("transfer: 1-NN", t["nearest_neighbour"], t["cpu_nearest_neighbour"]),
        ("transfer: move Gaussians", t["transform_gaussians"], t["cpu_transform_gaussians"]),
        ("transfer: write PLYs", t["write_ply"], t["cpu_write_ply"]),
        ("transfer total, incl. read/write", wall_transfer, t["cpu_total"]),
        ("align + transfer", wall_align + wall_transfer, cpu),
    ]
    rows = [{"step": name, "wall_s": wall, "cpu_s": cpu_seconds} for name, wall, cpu_seconds in rows]
    load = machine()
    head = (f"points {len(xyz)}, Gaussians {n}, threads {args.threads}, load average {load['load_average']:.1f} "
            f"on {load['cpus']} CPUs")  # fmt: skip
    tail = (f"winner {report['winner']}, transform error {error:.2e}, label accuracy vs ground truth {accuracy:.4f}, "
            f"{attrs['n_segments']} segments")  # fmt: skip
    result = {"points": len(xyz), "gaussians": n, "threads": args.threads, "machine": load, "rows": rows,
              "winner": report["winner"], "transform_error": error, "label_accuracy": accuracy,
              "segments": attrs["n_segments"]}  # fmt: skip
    return emit(args, result, lambda: "\n".join([head, table(COLUMNS, rows), tail]))


if __name__ == "__main__":
    sys.exit(main())

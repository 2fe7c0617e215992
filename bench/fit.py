"""Benchmark of the fit stage at its default CPU configuration on a synthetic demo room.

Builds a synthetic room (``datasets.synthetic``, default preset, 100,000 points), partitions it, projects the lower
part to the default 150 views of 256x256 with the project stage, then runs ``fit`` with the default FitConfig and
prints a table: iterations/s, wall time, peak RSS, held-out and train PSNR, Gaussian counts.

    .venv/bin/python bench/fit.py [--points 100000] [--threads 2] [--workdir /tmp/bench_fit] [--config '{...}']

The inputs are cached in ``--workdir``; the fit runs in a fresh subprocess so its peak RSS is its own.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def prepare(workdir: Path, n_points: int, threads: int, part: str) -> tuple[Path, Path]:
    """points.h5, parts.h5 and the part's views.h5 of synthetic room 0 (made once)."""
    from pointgs_stages import project
    from pointgs_stages.datasets.synthetic import generate_room
    from pointgs_stages.io import write_h5
    from pointgs_stages.partition import PartitionConfig, partition_points

    points, parts, views = workdir / "points.h5", workdir / "parts.h5", workdir / part / "views.h5"
    if views.exists():
        return points, views
    workdir.mkdir(parents=True, exist_ok=True)
    _, files = generate_room("default", 0, 0, n_points)
    table = np.concatenate([rows for _, rows in files])
    write_h5(points, "ingest", {"xyz": table[:, :3].astype(np.float32), "rgb": table[:, 3:].astype(np.uint8)},
             attrs={"dataset": "synthetic", "scene": "room_0", "source": "bench/fit.py"})  # fmt: skip
    part_of_point, descriptions = partition_points(table[:, :3], PartitionConfig())
    write_h5(parts, "partition", {"part_of_point": part_of_point}, attrs={"parts": descriptions})
    start = time.perf_counter()
    project.run(project.ProjectConfig(), threads, points=points, parts=parts, views=views,
                contact_sheet=workdir / part / "views.png", part=part)  # fmt: skip
    print(f"prepared {views} in {time.perf_counter() - start:.1f} s", file=sys.stderr)
    return points, views


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--part", default="p0")
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/bench_fit"))
    parser.add_argument("--config", default="{}", help="fit config overrides as JSON")
    args = parser.parse_args()

    points, views = prepare(args.workdir, args.points, args.threads, args.part)
    out = args.workdir / args.part
    metrics = out / "fit.json"
    command = [sys.executable, "-m", "pointgs_stages.fit", "--points", str(points), "--views", str(views),
               "--gaussians", str(out / "gaussians.ply"), "--metrics", str(metrics), "--config", args.config,
               "--threads", str(args.threads), "--log", str(out / "fit.log")]  # fmt: skip
    start = time.perf_counter()
    subprocess.run(command, check=True, cwd=REPO)
    wall = time.perf_counter() - start
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_seconds = usage.ru_utime + usage.ru_stime
    m = json.loads(metrics.read_text())
    rows = [
        ("input points (part)", f"{m['n_input_points']:,}"),
        ("views (held out)", f"{m['n_views']} ({m['n_heldout_views']})"),
        ("iterations", f"{m['iterations']}"),
        ("iterations/s", f"{m['iterations_per_second']:.2f}"),
        ("train time (s)", f"{m['train_seconds']:.1f}"),
        ("wall time, process (s)", f"{wall:.1f}"),
        ("CPU time, process (s)", f"{cpu_seconds:.1f} (contention-independent; / threads = wall on idle cores)"),
        ("peak RSS (MiB)", f"{m['peak_rss_mb']:.0f}"),
        ("PSNR held-out (dB)", f"{m['psnr_heldout']:.2f}"),
        ("PSNR held-out, all pixels (dB)", f"{m['psnr_heldout_all_pixels']:.2f}"),
        ("PSNR train (dB)", f"{m['psnr_train']:.2f}"),
        ("Gaussians initial", f"{m['n_initial']:,}"),
        ("densified (cloned + split)", f"{m['n_densified']:,} ({m['n_cloned']:,} + {m['n_split']:,})"),
        ("pruned: opacity / consistency", f"{m['n_pruned_opacity']:,} / {m['n_pruned_consistency']:,}"),
        ("Gaussians final", f"{m['n_final']:,}"),
        ("backend, threads", f"{m['backend']}, {args.threads}"),
    ]
    width = max(len(k) for k, _ in rows)
    print(f"fit benchmark: synthetic room 0, {args.points:,} points, part {args.part}, config {args.config}")
    for key, value in rows:
        print(f"  {key:<{width}}  {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

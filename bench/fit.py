"""Benchmark of the fit stage at its default CPU configuration on a synthetic demo room.

Builds a synthetic room (``datasets.synthetic``, default preset, 100,000 points), partitions it, projects the lower
part to the default 150 views of 256x256 with the project stage, then runs ``fit`` with the default FitConfig and
prints a table: iterations/s, wall time, peak RSS, held-out and train PSNR, Gaussian counts.

    .venv/bin/python bench/fit.py [--points 100000] [--threads 2] [--workdir /tmp/bench_fit] [--config '{...}']
    .venv/bin/python bench/fit.py --part all     # every part of the room in turn, and the room's total

The inputs are cached in ``--workdir`` (rebuilt when the generator, partition or project code changes); the fit
runs in a fresh subprocess so its peak RSS is its own.
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import bench_parser, emit, machine, timed  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def prepare(workdir: Path, n_points: int, threads: int, part: str) -> tuple[Path, Path]:
    """points.h5, parts.h5 and the part's views.h5 of synthetic room 0 (made once)."""
    from pointgs_stages import project
    from pointgs_stages.datasets.synthetic.generate import generate_room
    from pointgs_stages.io import write_h5
    from pointgs_stages.partition import PartitionConfig, partition_points

    from pointgs_stages.provenance import module_hash

    points, parts, views = workdir / "points.h5", workdir / "parts.h5", workdir / part / "views.h5"
    # cached inputs are reused only while the code that made them is unchanged (views made by an older project
    # stage once gave p0 26.1 dB where fresh ones give 31.9)
    room_key = {"points": n_points, **{m: module_hash(m) for m in ("pointgs_stages.datasets.synthetic", "partition")}}
    views_key = {**room_key, "project": module_hash("project")}
    room_stamp, views_stamp = workdir / "inputs.json", workdir / part / "inputs.json"
    if views.exists() and _stamp_matches(views_stamp, views_key):
        return points, views
    if not (points.exists() and parts.exists() and _stamp_matches(room_stamp, room_key)):
        # the room and its partition serve every part
        workdir.mkdir(parents=True, exist_ok=True)
        _, files = generate_room("default", 0, 0, n_points)
        table = np.concatenate([rows for _, rows in files])
        write_h5(points, "ingest", {"xyz": table[:, :3].astype(np.float32), "rgb": table[:, 3:].astype(np.uint8)},
                 attrs={"dataset": "synthetic", "scene": "room_0", "source": "bench/fit.py"})  # fmt: skip
        part_of_point, descriptions = partition_points(table[:, :3], PartitionConfig())
        write_h5(parts, "partition", {"part_of_point": part_of_point}, attrs={"parts": descriptions})
        room_stamp.write_text(json.dumps(room_key))
    with timed() as t:
        project.run(project.ProjectConfig(), threads, points=points, parts=parts, views=views,
                    contact_sheet=workdir / part / "views.png", part=part)  # fmt: skip
    views_stamp.write_text(json.dumps(views_key))
    print(f"prepared {views} in {t.wall:.1f} s", file=sys.stderr)
    return points, views


def _stamp_matches(stamp: Path, key: dict) -> bool:
    try:
        return json.loads(stamp.read_text()) == key
    except (OSError, ValueError):
        return False


def fit_command(args, points: Path, views: Path, part: str) -> list[str]:
    out = args.workdir / part
    return [sys.executable, "-m", "pointgs_stages.fit", "--points", str(points), "--views", str(views),
            "--gaussians", str(out / "gaussians.ply"), "--metrics", str(out / "fit.json"), "--config", args.config,
            "--threads", str(args.threads), "--log", str(out / "fit.log")]  # fmt: skip


def fit_parts(args, inputs: list[tuple[str, Path, Path]]) -> tuple[list[tuple[str, dict, float]], float]:
    """Fits the parts in fresh subprocesses, ``args.jobs`` at a time (as ``snakemake -j`` would).

    Returns:
        Per part (name, fit.json, wall s), and the wall time of the whole batch.
    """
    pending = list(inputs)
    running: dict = {}
    results = []
    batch_start = time.perf_counter()
    while pending or running:
        while pending and len(running) < args.jobs:
            part, points, views = pending.pop(0)
            running[part] = (subprocess.Popen(fit_command(args, points, views, part), cwd=REPO), time.perf_counter())
        time.sleep(0.2)
        for part, (process, start) in list(running.items()):
            if process.poll() is None:
                continue
            if process.returncode:
                raise SystemExit(f"fit of {part} failed with status {process.returncode}")
            del running[part]
            m = json.loads((args.workdir / part / "fit.json").read_text())
            results.append((part, m, time.perf_counter() - start))
    return sorted(results), time.perf_counter() - batch_start


def main() -> int:
    parser = bench_parser(__doc__)
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--part", default="p0", help="the part to fit, or 'all': every part of the room in turn")
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/bench_fit"))
    parser.add_argument("--config", default="{}", help="fit config overrides as JSON")
    parser.add_argument("--jobs", type=int, default=1, help="parts fitted at the same time (with --part all)")
    args = parser.parse_args()

    if args.part == "all":
        from pointgs_stages.io import read_h5

        prepare(args.workdir, args.points, args.threads, "p0")
        n_parts = int(read_h5(args.workdir / "parts.h5", "partition", ["part_of_point"])[0]["part_of_point"].max()) + 1
        parts = [f"p{i}" for i in range(n_parts)]
    else:
        parts = [args.part]
    inputs = [(part, *prepare(args.workdir, args.points, args.threads, part)) for part in parts]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    results, batch_wall = fit_parts(args, inputs)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    batch_cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)

    def rows_of(m: dict, wall: float) -> list[tuple[str, str]]:
        return [
            ("input points (part)", f"{m['n_input_points']:,}"),
            ("views (held out)", f"{m['n_views']} ({m['n_heldout_views']})"),
            ("iterations", f"{m['iterations']}"),
            ("iterations/s", f"{m['iterations_per_second']:.2f}"),
            ("train time (s)", f"{m['train_seconds']:.1f}"),
            ("wall time, process (s)", f"{wall:.1f}"),
            ("peak RSS (MiB)", f"{m['peak_rss_mb']:.0f}"),
            ("PSNR held-out (dB)", f"{m['psnr_heldout']:.2f}"),
            ("PSNR held-out, all pixels (dB)", f"{m['psnr_heldout_all_pixels']:.2f}"),
            ("PSNR train (dB)", f"{m['psnr_train']:.2f}"),
            ("Gaussians initial", f"{m['n_initial']:,}"),
            ("densified (cloned + split)", f"{m['n_densified']:,} ({m['n_cloned']:,} + {m['n_split']:,})"),
            ("pruned by opacity", f"{m['n_pruned_opacity']:,}"),
            ("Gaussians final", f"{m['n_final']:,}"),
            ("backend, threads", f"{m['backend']}, {args.threads}"),
        ]

    load = machine()["load_average"]
    lines = [f"fit benchmark: synthetic room 0, {args.points:,} points, parts {', '.join(parts)}, config {args.config}, "
             f"{args.jobs} at a time, load average {load:.1f} at the end"]  # fmt: skip
    table = [rows_of(m, wall) for _, m, wall in results]
    names = [name for name, _ in table[0]]
    width = max(len(name) for name in names)
    lines.append(f"  {'':<{width}}  " + "  ".join(f"{part:>14}" for part, *_ in results))
    for i, name in enumerate(names):
        lines.append(f"  {name:<{width}}  " + "  ".join(f"{rows[i][1]:>14}" for rows in table))
    lines.append(f"  all parts: {batch_wall:.1f} s wall, {batch_cpu:.1f} CPU s (processes), peak RSS per process "
                 f"{max(m['peak_rss_mb'] for _, m, _ in results):.0f} MiB")  # fmt: skip
    result = {"points": args.points, "config": json.loads(args.config), "jobs": args.jobs, "threads": args.threads,
              "machine": machine(), "batch_wall_s": batch_wall, "batch_cpu_s": batch_cpu,
              "parts": {part: {**m, "process_wall_s": wall} for part, m, wall in results}}  # fmt: skip
    return emit(args, result, "\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())

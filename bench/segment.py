"""Benchmark of the segment stage's graph masker: seconds per view (goal: <= 0.2 s per 256x256 view, one core).

Renders are ray-cast synthetic rooms (wall, floor, board, sign, chair; the test suite's ray caster) at several
yaws. Prints one table row per resolution: masks per view, wall and CPU seconds per view (CPU time is the
process's own, so it stays meaningful on a shared machine), and a phase breakdown at 256x256.

Run: ``.venv/bin/python bench/segment.py [--views 8] [--sizes 128 256 512]``
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from pointgs_stages.segment import graph_masker as graph  # noqa: E402
from pointgs_stages.segment import stage  # noqa: E402
from pointgs_stages.segment.config import SegmentConfig, valid_pixels  # noqa: E402
from helpers import BOX_ROOM, look_camera, raycast, write_renders  # noqa: E402
from _timing import bench_parser, emit, machine, timed  # noqa: E402


def make_views(size: int, n_views: int) -> list[dict]:
    yaws = np.linspace(-35, 35, n_views)
    cameras = [look_camera(size, size, yaw_deg=float(y)) for y in yaws]
    return [raycast(K, world_to_camera, size, size, BOX_ROOM, seed=i) for i, (K, world_to_camera) in enumerate(cameras)]


def time_views(views: list[dict], config: SegmentConfig) -> tuple[float, float, float]:
    walls, cpus, counts = [], [], []
    for view in views:
        with timed() as t:
            result = graph.graph_view_masks(
                view["rgb"], view["depth"], view["alpha"], view["K"].astype(np.float64),
                view["world_to_camera"].astype(np.float64), config,
            )  # fmt: skip
        walls.append(t.wall)
        cpus.append(t.cpu)
        counts.append(len(result.masks))
    return float(np.median(walls)), float(np.median(cpus)), float(np.mean(counts))


def phase_breakdown(view: dict, config: SegmentConfig, repeats: int = 5) -> dict[str, float]:
    K = view["K"].astype(np.float64)
    valid = valid_pixels(view["depth"], view["alpha"])
    phases: dict[str, list[float]] = {"edges (features, weights, sort)": [], "partitions (all levels)": [],
                                      "masks + scales": []}  # fmt: skip
    for _ in range(repeats):
        t0 = time.process_time()
        graph.graph_edges(view["rgb"], view["depth"], valid, K, config)
        t1 = time.process_time()
        graph.graph_partitions(view["rgb"], view["depth"], view["alpha"], K, config)
        t2 = time.process_time()
        graph.graph_view_masks(view["rgb"], view["depth"], view["alpha"], K, view["world_to_camera"].astype(np.float64),
                               config)  # fmt: skip
        t3 = time.process_time()
        phases["edges (features, weights, sort)"].append(t1 - t0)
        phases["partitions (all levels)"].append(t2 - t1 - (t1 - t0))
        phases["masks + scales"].append(t3 - t2 - (t2 - t1))
    return {k: float(np.median(v)) for k, v in phases.items()}


def main() -> int:
    parser = bench_parser(__doc__)
    parser.add_argument("--views", type=int, default=8)
    parser.add_argument("--sizes", type=int, nargs="+", default=[128, 256, 512])
    args = parser.parse_args()
    config = SegmentConfig()
    stage._warm_up_numba()
    warm = make_views(64, 1)[0]
    graph.graph_view_masks(warm["rgb"], warm["depth"], warm["alpha"], warm["K"].astype(np.float64),
                           warm["world_to_camera"].astype(np.float64), config)  # fmt: skip  (compile / load cache)
    load = machine()["load_average"]
    lines = [f"graph masker, levels k={config.levels}, {args.views} views per size, one core, load average {load:.1f}",
             f"{'size':>9} | {'masks/view':>10} | {'wall s/view':>11} | {'cpu s/view':>10} | goal", "-" * 62]
    sizes = []
    for size in args.sizes:
        views = make_views(size, args.views)
        wall, cpu, masks = time_views(views, config)
        goal = 0.2 * size * size / 65536
        sizes.append({"size": size, "masks_per_view": masks, "wall_s_per_view": wall, "cpu_s_per_view": cpu,
                      "goal_s": goal})  # fmt: skip
        lines.append(f"{size:>4}x{size:<4} | {masks:>10.1f} | {wall:>11.3f} | {cpu:>10.3f} | "
                     f"<= {goal:.3f} s (0.2 s at 256^2, scaled by area)")  # fmt: skip
    phases = phase_breakdown(make_views(256, 1)[0], config)
    lines.append("\nphase breakdown at 256x256 (CPU s, median of 5):")
    lines += [f"  {phase:<34} {seconds:.4f}" for phase, seconds in phases.items()]
    # The stage end to end (h5 read, RLE, h5 write, contact sheet) with 1 and 2 worker processes.
    views = make_views(256, args.views)
    stage_walls = {}
    with tempfile.TemporaryDirectory() as tmp:
        renders = write_renders(Path(tmp) / "renders.h5", views)
        lines.append(f"\nstage end to end, {args.views} views of 256x256:")
        for threads in (1, 2):
            with timed() as t:
                stage.run(config, threads=threads, renders=renders, masks=Path(tmp) / "masks.h5",
                          contact_sheet=Path(tmp) / "masks.png")  # fmt: skip
            stage_walls[threads] = t.wall
            lines.append(f"  threads={threads}: {t.wall:.2f} s wall ({t.wall / args.views:.3f} s/view)")
    result = {"views": args.views, "machine": machine(), "sizes": sizes, "phases_cpu_s": phases,
              "stage_wall_s": stage_walls}  # fmt: skip
    return emit(args, result, "\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())

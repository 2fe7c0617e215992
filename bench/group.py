"""Benchmark of the group stage: wall time and peak memory per dataset size, for both grouping methods.

Synthetic rooms (the demo's generator, 100,000 points each) whose instances are cut into 0.5 m cells stand in for
the per-scene segments (about 1,000-1,300 per room: more than the 70-200 that PointGS gives, so the k-means part is
not flattered). Each row runs in a fresh process, so its peak RSS is the stage's own (inputs included): method,
scenes x points, segments, wall time of ``group_dataset``, the per-scene preparation part of it (descriptors, or
the learned grouping's voxels, inputs and training superpoints), and the peak RSS. Two threads, as the workflow's group rule.

    .venv/bin/python bench/group.py [--rooms 1 3 10] [--points 100000] [--methods descriptors learned]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import Column, bench_parser, emit, machine, progress, table, timed  # noqa: E402

COLUMNS = [
    Column("method", "method", "<12"), Column("scenes", "scenes", ">6"), Column("points", "points", ">10"),
    Column("segments", "segments", ">9"), Column("seconds", "group s", ">8.1f"),
    Column("preparation_seconds", "prep. s", ">8.1f"), Column("peak_rss_mib", "peak RSS MiB", ">13.0f"),
]  # fmt: skip


def make_scenes(rooms: int, points: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    from pointgs_stages.datasets.synthetic.generate import generate_room

    scenes = []
    for index in range(rooms):
        _, files = generate_room("default", 0, index, points)
        table = np.concatenate([t for _, t in files])
        instance = np.concatenate([np.full(len(t), i) for i, (_, t) in enumerate(files)])
        cells = np.floor(table[:, :3] / 0.5).astype(np.int64)
        _, segments = np.unique(np.column_stack([instance, cells]), axis=0, return_inverse=True)
        scenes.append((table[:, :3].astype(np.float32), table[:, 3:6].astype(np.uint8), segments.reshape(-1), None))
    return scenes


def child(method: str, rooms: int, points: int) -> dict:
    from pointgs_stages.group import config as group_config
    from pointgs_stages.group import stage
    from pointgs_stages.cli import set_threads

    set_threads(2)
    scenes = make_scenes(rooms, points)
    config = group_config.GroupConfig(num_classes=13, method=method)
    with timed() as preparation:
        for xyz, rgb, segments, _ in scenes:
            stage.prepare_scene(xyz, rgb, *stage.compact_segments(segments), config)
    with timed() as grouping:
        stage.group_dataset(scenes, config)
    return {
        "method": method, "scenes": rooms, "points": sum(len(s[0]) for s in scenes),
        "segments": sum(stage.compact_segments(s[2])[1] for s in scenes), "seconds": grouping.wall,
        "preparation_seconds": preparation.wall, "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }  # fmt: skip


def main() -> int:
    parser = bench_parser(__doc__)
    parser.add_argument("--rooms", type=int, nargs="+", default=[1, 3, 10])
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--methods", nargs="+", default=["descriptors", "learned"], choices=["descriptors", "learned"])
    parser.add_argument("--child", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--method", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        print(json.dumps(child(args.method, args.child, args.points)))
        return 0
    rows = []
    for method in args.methods:
        for rooms in args.rooms:
            command = [sys.executable, __file__, "--child", str(rooms), "--points", str(args.points), "--method", method]
            out = subprocess.run(command, capture_output=True, text=True, check=True).stdout
            rows.append(json.loads(out.strip().splitlines()[-1]))
            progress(args, f"{method}, {rooms} scene(s): {rows[-1]['seconds']:.1f} s")
    return emit(args, {"machine": machine(), "rows": rows}, lambda: table(COLUMNS, rows))


if __name__ == "__main__":
    sys.exit(main())

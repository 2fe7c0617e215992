"""Benchmark of the partition + project stages: time, views/s and coverage on the real S3DIS room and synthetic rooms.

For every scene: partition (default ``auto``), then every part rendered with the default ProjectConfig
(V = 150, 256x256) and, for comparison, with back-face culling switched on. Prints one row per scene and setting:
points, parts, wall and CPU time of rendering (kNN + z-buffer, all parts), views/s, wall and CPU time of a full
``project.run`` per part (read, render, gzip write of views.h5, contact sheet), and the coverage (fraction of
points in >= 3 views) per part and over the scene (union over parts).

    .venv/bin/python bench/project.py [--threads 2] [--width 256] [--synthetic 3] [--no-cull-compare]

Run it with ``taskset -c 0,1`` to pin it to two cores. CPU time (all threads of the process) is the number to
compare on a shared machine, where wall time mostly measures the other jobs.
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import Column, bench_parser, emit, machine, table, timed  # noqa: E402

from pointgs_stages import partition as partition_stage  # noqa: E402
from pointgs_stages import project as project_stage  # noqa: E402
from pointgs_stages.cli import set_threads  # noqa: E402
from pointgs_stages.io import write_h5  # noqa: E402

COLUMNS = [
    Column("scene", "scene", "36s"), Column("setting", "setting", "8s"), Column("points", "points", ">7d"),
    Column("parts", "parts", ">5d"), Column("wall_s", "render s", ">8.1f"), Column("cpu_s", "cpu s", ">6.1f"),
    Column("views_per_s", "views/s", ">7.1f"), Column("run_s", "run s", ">6.1f"),
    Column("run_cpu_s", "run cpu", ">7.1f"), Column("coverage", "cover %", ">7.1f"), Column("per_part", " per part %"),
]  # fmt: skip

SHARED_ROOM = Path(__file__).resolve().parents[2] / "shared" / "data" / "s3dis_sample"


def load_scenes(synthetic_rooms: int, synthetic_points: int) -> list[tuple[str, np.ndarray, np.ndarray]]:
    scenes = []
    if SHARED_ROOM.is_dir():
        try:
            from pointgs_stages.datasets import read_scene

            scene = read_scene("s3dis", SHARED_ROOM, "Area_5_conferenceRoom_1")
            scenes.append(("s3dis Area_5_conferenceRoom_1", scene.xyz, scene.rgb))
        except ImportError:  # the dataset readers are another module; parse the files directly without them
            files = sorted((SHARED_ROOM / "Area_5/conferenceRoom_1/Annotations").glob("*.txt"))
            table = np.concatenate([np.loadtxt(p) for p in files])
            xyz, rgb = table[:, :3].astype(np.float32), table[:, 3:].astype(np.uint8)
            scenes.append(("s3dis Area_5_conferenceRoom_1", xyz, rgb))
    if synthetic_rooms:
        from pointgs_stages.datasets.synthetic.generate import generate_room

        for index in range(synthetic_rooms):
            info, files = generate_room("default", 0, index, synthetic_points)
            table = np.concatenate([t for _, t in files])
            size = "x".join(f"{s:.1f}" for s in info["size"])
            scenes.append((f"synthetic room_{index} ({size} m)", table[:, :3].astype(np.float32),
                           table[:, 3:].astype(np.uint8)))  # fmt: skip
    return scenes


def bench_scene(name, xyz, rgb, config, threads, workdir: Path, full_run: bool):
    part_of_point, parts = partition_stage.partition_points(xyz, partition_stage.PartitionConfig())
    wall = cpu = 0.0
    covered = np.zeros(len(xyz), dtype=bool)
    per_part = []
    for number, description in enumerate(parts):
        point_index = np.nonzero(part_of_point == number)[0]
        part_xyz = xyz[point_index].astype(np.float64)
        K, world_to_camera, _ = project_stage.trajectory_for_part(part_xyz, config, description)
        with timed() as t:
            rendered = project_stage.render_views(part_xyz, rgb[point_index], K, world_to_camera, config,
                                                  np.asarray(description["interior_point"]), threads)  # fmt: skip
        wall += t.wall
        cpu += t.cpu
        seen = rendered.views_per_point >= config.coverage_min_views
        covered[point_index[seen]] = True
        per_part.append(f"{description['name']}:{description['role'][0]}={100 * seen.mean():.1f}")
    run_s = run_cpu_s = float("nan")
    if full_run:
        points_path = workdir / "points.h5"
        parts_path = workdir / "parts.h5"
        write_h5(points_path, "ingest", {"xyz": xyz, "rgb": rgb}, attrs={"dataset": "bench", "scene": name})
        partition_stage.run(partition_stage.PartitionConfig(), threads, points=points_path, parts=parts_path)
        with timed() as t:
            for description in parts:
                part = description["name"]
                project_stage.run(config, threads, points=points_path, parts=parts_path, part=part,
                                  views=workdir / part / "views.h5",
                                  contact_sheet=workdir / part / "views.png")  # fmt: skip
        run_s, run_cpu_s = t.wall, t.cpu
    views = config.num_views * len(parts)
    return {
        "scene": name, "points": len(xyz), "parts": len(parts), "wall_s": wall, "cpu_s": cpu,
        "views_per_s": views / wall, "run_s": run_s, "run_cpu_s": run_cpu_s, "coverage": 100 * covered.mean(),
        "per_part": " ".join(per_part),
    }  # fmt: skip


def main() -> int:
    parser = bench_parser(__doc__)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--width", type=int, default=256, help="image width = height")
    parser.add_argument("--synthetic", type=int, default=3, help="synthetic rooms (default preset)")
    parser.add_argument("--synthetic-points", type=int, default=250_000)
    parser.add_argument("--no-cull-compare", action="store_true", help="skip the back-face culling rows")
    parser.add_argument("--no-full-run", action="store_true", help="skip the full project.run (with file writes)")
    args = parser.parse_args()
    set_threads(args.threads)
    base = project_stage.ProjectConfig(width=args.width, height=args.width)
    settings = [("default", base)]
    if not args.no_cull_compare:
        settings.append(("cull=on" if not base.backface_cull else "cull=off",
                         dataclasses.replace(base, backface_cull=not base.backface_cull)))  # fmt: skip
    # warm the numba cache so the first scene does not pay for compilation
    warm = project_stage.ProjectConfig(num_views=2, width=16, height=16)
    project_stage.render_views(np.random.default_rng(0).random((50, 3)), np.zeros((50, 3), np.uint8),
                               *project_stage.make_trajectory(np.random.default_rng(0).random((50, 3)), warm)[:2],
                               warm)  # fmt: skip
    scenes = load_scenes(args.synthetic, args.synthetic_points)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, xyz, rgb in scenes:
            for setting, config in settings:
                full = not args.no_full_run and setting == "default"
                row = bench_scene(name, xyz, rgb, config, args.threads, Path(tmp) / f"{len(xyz)}", full)
                rows.append({**row, "setting": setting})
    title = f"V = {base.num_views}, {base.width}x{base.height}, threads = {args.threads}"
    result = {"views": base.num_views, "width": base.width, "threads": args.threads, "rows": rows, "machine": machine()}
    return emit(args, result, lambda: title + "\n" + table(COLUMNS, rows))


if __name__ == "__main__":
    sys.exit(main())

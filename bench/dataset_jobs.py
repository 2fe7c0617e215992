"""Dataset-level jobs at full scale: the grouping, evaluate and the metrics page over N rooms (default 312).

The per-room stages are the cluster's work and scale out; the jobs that read every room at once (``group``, the
geometric ``baseline``, ``evaluate``, ``evaluate_baseline``, ``metrics_table``) run on one machine, so their time and
memory at ScanNet val's 312 rooms decide whether the dataset fits it. This script builds N synthetic rooms
(``--points`` points each, the generator's ``default`` preset: rooms 4-9 m long, 13 S3DIS classes), ingests them,
gives every room PointGS-like segments, and then runs each dataset-level job as the workflow does (the stage's own
command line, default config, ``--threads`` as in its rule) and prints per job: wall seconds, CPU seconds, peak
RSS (the job process's own ``ru_maxrss`` from ``wait4``) and, for the grouping, the per-scene preparation and the
training and clustering times from its log.

The segments stand in for the transfer stage's ``point_labels.h5``: each room's ground-truth classes cut by a 2 m
grid in plan, so a floor or a wall comes in several pieces as on real rooms (20-60 segments per room). Only the cost
is measured here; the accuracy on such segments says nothing about PointGS.

    .venv/bin/python bench/dataset_jobs.py                     # 312 rooms of 20,000 points
    .venv/bin/python bench/dataset_jobs.py --rooms 68 --points 50000
    .venv/bin/python bench/dataset_jobs.py --rooms 8 --keep /tmp/rooms8   # keep the working folder
"""

from __future__ import annotations

import json
import re
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import Column, bench_parser, emit, machine, progress, run_measured, table, timed  # noqa: E402

from pointgs_stages.datasets.scene import CLASS_SETS  # noqa: E402
from pointgs_stages.datasets.synthetic.generate import generate_dataset  # noqa: E402
from pointgs_stages.ingest import IngestConfig  # noqa: E402
from pointgs_stages.ingest import run as ingest  # noqa: E402
from pointgs_stages.io import read_h5, write_h5  # noqa: E402

GRID_M = 2.0  # the plan grid that cuts each class into segments


def fake_segments(xyz: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Segment ids per point: the ground-truth class cut by a ``GRID_M`` grid in plan. [N] int32."""
    cells = np.floor((xyz[:, :2] - xyz[:, :2].min(axis=0)) / GRID_M).astype(np.int64)
    keys = (labels.astype(np.int64) + 1) * 1_000_000 + cells[:, 0] * 1000 + cells[:, 1]
    return np.unique(keys, return_inverse=True)[1].astype(np.int32)


def prepare(work: Path, rooms: int, points: int) -> tuple[list[str], dict]:
    """Generates and ingests the rooms and writes their segments; the scene ids and the seconds of each step."""
    seconds = {}
    with timed() as t:
        manifest = generate_dataset(work / "source", rooms, 0, points, "default")
    seconds["generate"] = t.wall
    scenes = manifest["scenes"]
    config = IngestConfig(format="s3dis", root=str(work / "source"), class_names=list(CLASS_SETS["s3dis"]))
    with timed() as t:
        for scene in scenes:
            ingest(config, 1, work / scene / "points.h5", work / scene / "gt.h5", scene)
            xyz = read_h5(work / scene / "points.h5", "ingest")[0]["xyz"]
            labels = read_h5(work / scene / "gt.h5", "ingest_gt")[0]["labels"]
            # one part, as transfer names a room's parts: nothing to merge across seams, and no warning per room
            write_h5(work / scene / "point_labels.h5", "transfer", {"segments": fake_segments(xyz, labels)},
                     attrs={"parts": {"p0": {"offset": 0}}})  # fmt: skip
    seconds["ingest_and_segments"] = t.wall
    return scenes, seconds


def run_job(name: str, args: list[str], log: Path) -> dict:
    """Runs one stage's command line; its wall, CPU (user + system of it and its children) and peak RSS."""
    cpu, wall, rss = run_measured([sys.executable, "-m", f"pointgs_stages.{args[0]}", *args[1:], "--log", str(log)])
    return {"job": name, "wall_s": wall, "cpu_s": cpu, "peak_rss_mb": rss}


def _seconds(line: str) -> int:
    hours, minutes, seconds = (int(x) for x in line[:8].split(":"))
    return hours * 3600 + minutes * 60 + seconds


def group_phases(log: Path) -> dict:
    """The group job's phases from its log's time stamps (whole seconds): the scenes read and prepared one after
    the other (superpoints, surfaces, voxels), then the dataset-level grouping and the writing of classes.h5."""
    lines = [line for line in log.read_text().splitlines() if re.match(r"\d\d:\d\d:\d\d ", line)]
    prepared = next(line for line in lines if " units (" in line)
    start, end = _seconds(lines[0]), _seconds(lines[-1])
    return {"prepare_s": (_seconds(prepared) - start) % 86400, "group_and_write_s": (end - _seconds(prepared)) % 86400}


def main() -> int:
    parser = bench_parser(__doc__)
    parser.add_argument("--rooms", type=int, default=312, help="number of rooms (default 312, ScanNet val)")
    parser.add_argument("--points", type=int, default=20_000, help="points per room (default 20,000)")
    parser.add_argument("--threads", type=int, default=2, help="threads of the group job, as in its rule (2)")
    parser.add_argument("--keep", type=Path, help="working folder to use and keep (default: a temporary one)")
    args = parser.parse_args()

    work = args.keep or Path(tempfile.mkdtemp(prefix="dataset_jobs_"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        progress(args, f"preparing {args.rooms} rooms of {args.points} points in {work}")
        scenes, seconds = prepare(work, args.rooms, args.points)
        progress(args, f"prepared in {seconds}")
        points = [str(work / sc / "points.h5") for sc in scenes]
        labels = [str(work / sc / "point_labels.h5") for sc in scenes]
        gts = [str(work / sc / "gt.h5") for sc in scenes]
        k = json.dumps({"num_classes": len(CLASS_SETS["s3dis"])})
        out = work / "out"
        (out / "baseline").mkdir(parents=True, exist_ok=True)
        jobs = [
            ("group", ["group", "--points", *points, "--point-labels", *labels, "--classes", f"{out}/classes.h5",
                       "--model", f"{out}/group_model.h5", "--config", k, "--threads", str(args.threads)]),
            ("baseline", ["baseline", "--points", *points, "--classes", f"{out}/baseline/classes.h5",
                          "--model", f"{out}/baseline/group_model.h5", "--config", k, "--threads", "1"]),
            ("evaluate", ["evaluate", "--classes", f"{out}/classes.h5", "--gt", *gts, "--metrics", f"{out}/miou.json",
                          "--per-scene", f"{out}/per_scene.json", "--confusion", f"{out}/confusion.png",
                          "--config", "{}"]),
            ("evaluate_baseline", ["evaluate", "--classes", f"{out}/baseline/classes.h5", "--gt", *gts,
                                   "--metrics", f"{out}/baseline/miou.json", "--per-scene",
                                   f"{out}/baseline/per_scene.json", "--confusion", f"{out}/baseline/confusion.png",
                                   "--config", "{}"]),
            ("metrics_table", ["report.metrics_table", "--metrics", f"{out}/miou.json", "--baseline",
                               f"{out}/baseline/miou.json", "--table", f"{out}/metrics.html", "--summary",
                               f"{out}/metrics.tsv", "--config", json.dumps({"dataset": f"synthetic_{args.rooms}"})]),
        ]  # fmt: skip
        rows = []
        for name, job in jobs:
            progress(args, f"running {name}")
            log = out / f"{name}.log"
            row = run_job(name, job, log)
            if name == "group":
                row.update(group_phases(log))
            rows.append(row)
            progress(args, f"{name}: {row['wall_s']:.1f} s wall, {row['peak_rss_mb']:.0f} MB")
        with open(out / "miou.json") as fh:
            miou = json.load(fh)["miou"]
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)

    result = {"rooms": args.rooms, "points_per_room": args.points, "preparation_s": seconds, "jobs": rows,
              "miou_on_stand_in_segments": miou, **machine()}  # fmt: skip
    columns = [Column("job", "job", "<18s"), Column("wall_s", "wall s", ">8.1f"), Column("cpu_s", "CPU s", ">8.1f"),
               Column("peak_rss_mb", "peak RSS MB", ">12.0f"), Column("prepare_s", "scenes prepared s", ">18.0f"),
               Column("group_and_write_s", "grouped + written s", ">20.0f")]  # fmt: skip

    def text() -> str:
        lines = [f"{args.rooms} rooms x {args.points} points; load {result['load_average']:.2f} on "
                 f"{result['cpus']} CPUs; preparation {', '.join(f'{k} {v:.0f} s' for k, v in seconds.items())}",
                 table(columns, rows)]  # fmt: skip
        return "\n".join(lines)

    return emit(args, result, text)


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark of the dataset layer: S3DIS text parsing and synthetic dataset generation.

Prints a table of wall times for: parsing the shared real S3DIS room (246,417 points in 9 Annotations files; skipped
without ../shared), parsing a 1,000,000-line ``x y z r g b`` file, generating the default synthetic dataset
(3 rooms x 100,000 points, text files included) and reading one generated room back.

    .venv/bin/python bench/datasets.py [--workdir /tmp/bench_datasets]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import Column, bench_parser, best_of, emit, machine, table  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
S3DIS_SAMPLE = REPO.parent / "shared" / "data" / "s3dis_sample"
COLUMNS = [Column("operation", "operation", "<48"), Column("points", "points", ">10,"),
           Column("seconds", "seconds", ">8.2f"), Column("mpoints_per_s", "Mpoints/s", ">10.2f")]  # fmt: skip


def main() -> int:
    parser = bench_parser(__doc__)
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/bench_datasets"))
    args = parser.parse_args()
    args.workdir.mkdir(parents=True, exist_ok=True)

    import pandas  # noqa: F401  (imported once here so that no row pays its import time)

    from pointgs_stages.datasets import read_scene
    from pointgs_stages.datasets.s3dis import read_points_txt
    from pointgs_stages.datasets.synthetic.generate import generate_dataset
    from pointgs_stages.datasets.synthetic.text_format import format_rows

    rows = []
    if S3DIS_SAMPLE.is_dir():
        seconds, scene = best_of(3, read_scene, "s3dis", S3DIS_SAMPLE, "Area_5_conferenceRoom_1")
        rows.append(("parse shared S3DIS room (9 files)", len(scene), seconds))
    else:
        rows.append(("parse shared S3DIS room: ../shared absent", 0, float("nan")))

    big = args.workdir / "million.txt"
    if not big.exists():
        rng = np.random.default_rng(0)
        millimetres = rng.integers(-20_000, 20_000, (1_000_000, 3))
        colours = rng.integers(0, 256, (1_000_000, 3))
        columns = [(millimetres[:, i], 3) for i in range(3)] + [(colours[:, i], 0) for i in range(3)]
        big.write_bytes(format_rows(columns))
    seconds, (xyz, _) = best_of(3, read_points_txt, big)
    rows.append(("parse 1M-line x y z r g b file", len(xyz), seconds))

    seconds, manifest = best_of(2, generate_dataset, args.workdir / "demo", seed=0)
    rows.append(("generate default synthetic dataset (3 rooms)", sum(r["points"] for r in manifest["rooms"]), seconds))
    seconds, scene = best_of(3, read_scene, "s3dis", args.workdir / "demo", "Area_1_room_0")
    rows.append(("read one generated room back", len(scene), seconds))

    rows = [{"operation": name, "points": points, "seconds": seconds, "mpoints_per_s": points / seconds / 1e6}
            for name, points, seconds in rows]  # fmt: skip
    return emit(args, {"machine": machine(), "rows": rows}, lambda: table(COLUMNS, rows))


if __name__ == "__main__":
    sys.exit(main())

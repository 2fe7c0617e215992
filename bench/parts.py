"""Side-by-side benchmark of the fit or distill stage on real parts of a finished run, one config against another.

Runs the stage's command line (``python -m pointgs_stages.<stage>``, imports and file I/O included, exactly as a
Snakemake job does) once per (part, config) in a fresh process, one at a time, and prints per row: CPU seconds
(user + system of that process, from ``wait4``), wall seconds, peak RSS and the stage's own quality figure (fit:
held-out PSNR from fit.json; distill: mean loss of the last 50 iterations, which says nothing across configs of
different pixel counts: compare distill settings by ``config/sweeps/distill_budget.yaml``).

A part directory is ``results/<ds>/<scene>/<part>`` of a finished run: fit reads its ``views.h5`` and the scene's
``points.h5``; distill its ``gaussians.ply``, ``renders.h5`` and ``masks.h5``. The outputs go to a temporary folder.

    .venv/bin/python bench/parts.py fit --parts results/demo/Area_1_room_0/p0 results/scannet_sample/scene0000_00/p0 \\
        --configs 'before={"iterations": 700, "densify_from": 150, "densify_until": 500}' 'now={}'
    .venv/bin/python bench/parts.py distill --parts results/demo/Area_1_room_0/p0 \\
        --configs 'before={"pair_block_size": 1000}' 'now={}'
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import Column, bench_parser, emit, machine, run_measured, table  # noqa: E402

COLUMNS = [
    Column("part", "part", "<24"), Column("config", "config", "<10"), Column("cpu_s", "CPU-s", ">7.1f"),
    Column("wall_s", "wall-s", ">7.1f"), Column("peak_mib", "peak MiB", ">9.0f"), Column("quality", " quality"),
]  # fmt: skip


def stage_command(stage: str, part: Path, out: Path, config: str, threads: int) -> list[str]:
    """The stage's command line on one part directory, writing into ``out``."""
    common = ["--config", config, "--threads", str(threads), "--log", str(out / f"{stage}.log")]
    if stage == "fit":
        return [sys.executable, "-m", "pointgs_stages.fit", "--points", str(part.parent / "points.h5"), "--views",
                str(part / "views.h5"), "--gaussians", str(out / "gaussians.ply"), "--metrics", str(out / "fit.json"),
                *common]  # fmt: skip
    return [sys.executable, "-m", "pointgs_stages.distill", "--gaussians", str(part / "gaussians.ply"), "--renders",
            str(part / "renders.h5"), "--masks", str(part / "masks.h5"), "--features", str(out / "features.h5"),
            *common]  # fmt: skip


def quality(stage: str, out: Path) -> str:
    if stage == "fit":
        metrics = json.loads((out / "fit.json").read_text())
        return f"{metrics['psnr_heldout']:.2f} dB held-out, {metrics['n_final']} Gaussians"
    import h5py

    with h5py.File(out / "features.h5", "r") as fh:
        loss = np.asarray(fh["loss"])
    return f"loss {loss[-50:].mean():.4f}"


def main() -> int:
    parser = bench_parser(__doc__)
    parser.add_argument("stage", choices=["fit", "distill"])
    parser.add_argument("--parts", nargs="+", type=Path, required=True, help="part directories of a finished run")
    parser.add_argument("--configs", nargs="+", required=True, help="NAME=JSON stage config overrides")
    parser.add_argument("--threads", type=int, default=1, help="as the workflow's rules (1 per part)")
    args = parser.parse_args()
    configs = []
    for item in args.configs:
        name, _, text = item.partition("=")
        json.loads(text)  # refuse a malformed config before anything runs
        configs.append((name, text))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for part in args.parts:
            for name, text in configs:
                out = Path(tmp) / f"{part.parent.name}_{part.name}_{name}"
                out.mkdir()
                try:
                    cpu, wall, rss = run_measured(stage_command(args.stage, part, out, text, args.threads))
                except RuntimeError as failure:
                    sys.exit(str(failure))
                rows.append({"part": f"{part.parent.name}/{part.name}", "config": name, "cpu_s": cpu, "wall_s": wall,
                             "peak_mib": rss, "quality": " " + quality(args.stage, out)})  # fmt: skip
                print(f"{rows[-1]['part']} {name}: {cpu:.1f} CPU-s", file=sys.stderr, flush=True)
    title = (f"\n{args.stage} on real parts, {args.threads} thread(s), one process at a time; load average now "
             f"{machine()['load_average']:.1f}")  # fmt: skip
    result = {"stage": args.stage, "threads": args.threads, "machine": machine(), "rows": rows}
    return emit(args, result, lambda: title + "\n" + table(COLUMNS, rows))


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark of the whole DAG: wall time, CPU-seconds per stage and how busy the cores were.

Runs ``snakemake -j CORES`` on a dataset's PointGS, baseline and figures targets in a fresh working directory (cold: nothing
cached but numba's on-disk kernel cache) and then reads the rules' benchmark TSVs (Snakemake's ``benchmark:``
files: wall seconds per job) and each job's process CPU-s and peak RSS from its log's last line (``cli.logged_usage``;
Snakemake's sampled ``cpu_time`` and ``max_rss``, marked ``*``, where a job's log has none). Prints one
row per rule (jobs, wall-s summed over its jobs, CPU-s, CPU-s per job, the most of one job, peak RSS of one job)
and the totals:

- ``busy``: sum of the jobs' CPU-s / (cores x wall time of the run). 1.0 means both cores were working all the
  time; what is missing is idle time (serial phases inside two-thread jobs, one job at a time, start-up, scheduling).
- ``CPU-s / 100k points``: the run's CPU-s per 100,000 input points, the unit a user can scale with.
- ``machine speed``: ``bench/probe.py`` (the hot kernels on fixed inputs, one thread) just before and just after the
  run, 1.00 being the reference VM; CPU-s x speed estimates the run's CPU-s at the reference speed. The 2-core VMs
  change speed within minutes (the probe alone reads 0.9-1.16 over ten minutes), so the two readings bracket the
  run rather than measure it: compare code by running both versions in turn, in both orders.

With ``--summarise DIR`` it only reads a finished run's benchmarks (e.g. the repository's own ``results``), with the
wall time taken from the earliest job start to the latest job end of its benchmark files when not given.

    .venv/bin/python bench/dag.py --dataset demo                      # cold run of the README's main job
    .venv/bin/python bench/dag.py --dataset scannet_sample --config scannet_sample_root=../shared/data/scannet_sample
    .venv/bin/python bench/dag.py --dataset demo --summarise . --wall 1540
"""

from __future__ import annotations

import argparse
import csv
import json
import resource
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from pointgs_stages.cli import logged_usage

REPO = Path(__file__).resolve().parents[1]


def run_cold(dataset: str, cores: int, workdir: Path, config: list[str]) -> tuple[float, float]:
    """Runs the dataset's PointGS, baseline and figures targets in ``workdir`` (what ``snakemake -j2`` runs for the
    default dataset); returns the wall seconds and the CPU seconds of snakemake and all its jobs (rusage)."""
    targets = [f"results/{dataset}/miou.json", f"results/{dataset}/baseline/miou.json",
               f"results/{dataset}/figures.done"]  # fmt: skip
    cmd = [sys.executable, "-m", "snakemake", "-s", str(REPO / "Snakefile"), "-d", str(workdir), "-j", str(cores),
           *targets]  # fmt: skip
    if config:
        cmd += ["--config", *config]
    # the package's byte code up to date, as workflow/scripts/env.sh leaves it before the README's command (outside
    # the timing: with PYTHONDONTWRITEBYTECODE set every job would otherwise compile the sources it imports)
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(REPO / "src" / "pointgs_stages")], check=True,
                   capture_output=True)  # fmt: skip
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        sys.exit(f"snakemake failed ({proc.returncode}):\n{proc.stderr[-4000:]}")
    return wall, (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)


def job_benchmarks(workdir: Path, dataset: str) -> list[tuple[str, Path, dict[str, float]]]:
    """``(rule, file, {s, cpu_time, max_rss, cpu, peak, sampled})`` per job from ``benchmarks/<dataset>/<rule>/**.tsv``
    and the job's log (``cpu`` and ``peak``: the log's own counts, or the sampled ``cpu_time`` and ``max_rss`` with
    ``sampled`` 1 where it has none)."""
    root = workdir / "benchmarks" / dataset
    if not root.is_dir():
        sys.exit(f"{root}: no benchmarks (did the run write any?)")
    found = []
    for path in sorted(root.rglob("*.tsv")):
        parts = path.relative_to(root).parts
        rule = parts[0] if len(parts) > 1 else path.stem  # per-dataset rules write benchmarks/<ds>/<rule>.tsv
        with open(path) as fh:
            rows = list(csv.DictReader(fh, delimiter="\t"))
        if rows:  # the last row is the last run's measurement
            row = rows[-1]
            values = {key: float(row[key]) if row.get(key) not in (None, "", "NA") else 0.0
                      for key in ("s", "cpu_time", "max_rss")}  # fmt: skip
            # the stage's own counts (the whole process) where its log has them; else snakemake's samples
            logged = logged_usage(workdir / "logs" / dataset / path.relative_to(root).with_suffix(".log"))
            values["cpu"], values["peak"] = (values["cpu_time"], values["max_rss"]) if logged is None else logged
            values["sampled"] = float(logged is None)
            found.append((rule, path, values))
    return found


def jobs_by_rule(benchmarks: list[tuple[str, Path, dict[str, float]]]) -> dict[str, list[dict[str, float]]]:
    jobs: dict[str, list[dict[str, float]]] = defaultdict(list)
    for rule, _, row in benchmarks:
        jobs[rule].append(row)
    return jobs


def input_points(workdir: Path, dataset: str) -> int:
    import h5py

    total = 0
    for path in (workdir / "results" / dataset).glob("*/points.h5"):
        with h5py.File(path, "r") as fh:
            total += int(fh["xyz"].shape[0])
    return total


def machine_speed() -> float:
    """bench/probe.py's speed (1.00: the reference VM), in its own process as a stage job runs."""
    proc = subprocess.run([sys.executable, str(REPO / "bench" / "probe.py"), "--json"], capture_output=True,
                          text=True, cwd=REPO)  # fmt: skip
    if proc.returncode != 0:
        sys.exit(f"bench/probe.py failed ({proc.returncode}):\n{proc.stderr[-4000:]}")
    return float(json.loads(proc.stdout.strip().splitlines()[-1])["speed"])


def table(jobs: dict[str, list[dict[str, float]]], wall: float, cores: int, points: int,
          run_cpu: float | None = None, speeds: list[float] | None = None) -> str:
    lines = [f"{'rule':<20} {'jobs':>5} {'wall-s':>9} {'CPU-s':>9} {'CPU-s/job':>10} {'max/job':>8} {'peak MB':>8}"]
    total_cpu = total_wall = 0.0
    any_sampled = False
    for rule, rows in sorted(jobs.items(), key=lambda kv: -sum(r["cpu"] for r in kv[1])):
        cpu = sum(r["cpu"] for r in rows)
        seconds = sum(r["s"] for r in rows)
        total_cpu += cpu
        total_wall += seconds
        sampled = any(r["sampled"] for r in rows)
        any_sampled |= sampled
        lines.append(f"{rule:<20} {len(rows):>5} {seconds:>9.1f} {cpu:>9.1f}{'*' if sampled else ' '}"
                     f"{cpu / len(rows):>9.1f} {max(r['cpu'] for r in rows):>8.1f} "
                     f"{max(r['peak'] for r in rows):>8.0f}")  # fmt: skip
    lines.append(f"{'total':<20} {sum(map(len, jobs.values())):>5} {total_wall:>9.1f} {total_cpu:>9.1f}")
    note = "; * snakemake's sampled cpu_time and max_rss, for jobs whose log has none" if any_sampled else ""
    lines.append("CPU-s and peak MB: user + system CPU and peak RSS of each job's process as its log's last line states"
                 " (start-up and imports included)" + note)
    lines.append(f"wall {wall:.1f} s ({wall / 60:.1f} min) on {cores} cores; busy {total_cpu / (cores * wall):.2f} "
                 f"(sum of CPU-s / (cores x wall)); ideal wall at full use {total_cpu / cores / 60:.1f} min")
    if run_cpu is not None:
        # the benchmark files' cpu_time is sampled by snakemake and misses short phases; rusage counts everything
        lines.append(f"CPU-s of the whole run (rusage, snakemake itself included): {run_cpu:.0f}; busy "
                     f"{run_cpu / (cores * wall):.2f}")
    if points:
        lines.append(f"{points} input points: {total_cpu / points * 1e5:.0f} CPU-s and "
                     f"{wall / points * 1e5 / 60:.2f} min wall per 100k points")
    if speeds:
        speed = sum(speeds) / len(speeds)
        readings = " before, ".join(f"{v:.2f}" for v in speeds) + (" after" if len(speeds) > 1 else "")
        per_points = f" ({total_cpu * speed / points * 1e5:.0f} per 100k points)" if points else ""
        lines.append(f"machine speed (bench/probe.py, 1.00 = the reference VM): {readings}; at the reference speed "
                     f"~{total_cpu * speed:.0f} CPU-s{per_points}")  # fmt: skip
    return "\n".join(lines)


def wall_from_benchmarks(benchmarks: list[tuple[str, Path, dict[str, float]]]) -> float:
    """Earliest job start to latest job end, from the benchmark files' modification times and durations."""
    if not benchmarks:
        sys.exit("no benchmark files to take the wall time from")
    ends = [path.stat().st_mtime for _, path, _ in benchmarks]
    return max(ends) - min(end - row["s"] for end, (_, _, row) in zip(ends, benchmarks))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="demo")
    parser.add_argument("--cores", type=int, default=2)
    parser.add_argument("--config", nargs="*", default=[], help="passed to snakemake --config (e.g. roots)")
    parser.add_argument("--workdir", type=Path, help="run here instead of a fresh temporary directory")
    parser.add_argument("--summarise", type=Path, help="only read the benchmarks of a finished run in this folder")
    parser.add_argument("--wall", type=float, help="with --summarise: the run's wall seconds")
    parser.add_argument("--no-probe", action="store_true", help="skip bench/probe.py before and after the run")
    args = parser.parse_args()
    speeds: list[float] = []
    if args.summarise:
        workdir = args.summarise
    else:
        workdir = args.workdir or Path(tempfile.mkdtemp(prefix=f"dag_{args.dataset}_"))
        speeds += [] if args.no_probe else [machine_speed()]
        print(f"cold run of {args.dataset} in {workdir} with -j{args.cores} ...", flush=True)
        args.wall, run_cpu = run_cold(args.dataset, args.cores, workdir, args.config)
        speeds += [] if args.no_probe else [machine_speed()]
    benchmarks = job_benchmarks(workdir, args.dataset)
    wall = args.wall or wall_from_benchmarks(benchmarks)
    print(table(jobs_by_rule(benchmarks), wall, args.cores, input_points(workdir, args.dataset),
                None if args.summarise else run_cpu, speeds))  # fmt: skip


if __name__ == "__main__":
    main()

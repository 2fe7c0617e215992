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

With ``--summarise DIR`` it only reads a finished run's benchmarks (e.g. the repository's own ``results``), with the
wall time taken from the earliest job start to the latest job end of its benchmark files when not given.

    .venv/bin/python bench/dag.py --dataset demo                      # cold run of the README's main job
    .venv/bin/python bench/dag.py --dataset scannet_sample --config scannet_sample_root=../shared/data/scannet_sample
    .venv/bin/python bench/dag.py --dataset demo --summarise . --wall 1540
    .venv/bin/python bench/dag.py --dataset scannet_sample --config ... --against main --pairs 2

With ``--modes portable native`` it compares the working tree's two numerics modes the same way (below).

With ``--against REV`` it compares the working tree's code with git revision REV side by side, the way a speed
claim on this machine has to be made: REV is checked out in a temporary worktree, each code first runs the tiny
dataset once (numba compiles a fresh checkout's kernels into its own cache), then the cold runs alternate, REV and
the working tree, then the working tree and REV (``--pairs``), so neither code always runs first while the
machine drifts. Every run's table is printed, then one row per rule with each code's CPU-s per run and the ratio
of their sums, the walls per run, and whether the results (PointGS and baseline mIoU) agree.
"""

from __future__ import annotations

import argparse
import atexit
import csv
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import bench_parser, emit, progress, timed  # noqa: E402

from pointgs_stages.cli import logged_usage  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def code_env(code: Path) -> dict[str, str]:
    """The environment in which snakemake and its jobs import the package of the checkout ``code`` (PYTHONPATH comes
    before the editable install's path entry)."""
    paths = [str(code / "src"), os.environ.get("PYTHONPATH")]
    return {**os.environ, "PYTHONPATH": os.pathsep.join(path for path in paths if path)}


def run_cold(dataset: str, cores: int, workdir: Path, config: list[str], code: Path = REPO) -> tuple[float, float]:
    """Runs the dataset's PointGS, baseline and figures targets in ``workdir`` (what ``snakemake -j2`` runs for the
    default dataset) with the Snakefile and package of the checkout ``code``; returns the wall seconds and the CPU
    seconds of snakemake and all its jobs (rusage)."""
    targets = [f"results/{dataset}/miou.json", f"results/{dataset}/baseline/miou.json",
               f"results/{dataset}/figures.done"]  # fmt: skip
    cmd = [sys.executable, "-m", "snakemake", "-s", str(code / "Snakefile"), "-d", str(workdir), "-j", str(cores),
           *targets]  # fmt: skip
    if config:
        cmd += ["--config", *config]
    # the package's byte code up to date, as workflow/scripts/env.sh leaves it before the README's command (outside
    # the timing: with PYTHONDONTWRITEBYTECODE set every job would otherwise compile the sources it imports)
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(code / "src" / "pointgs_stages")], check=True,
                   capture_output=True)  # fmt: skip
    env = code_env(code)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with timed() as run:
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        sys.exit(f"snakemake failed ({proc.returncode}):\n{proc.stderr[-4000:]}")
    return run.wall, (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)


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


def rule_summary(jobs: dict[str, list[dict[str, float]]]) -> dict[str, dict[str, float]]:
    """Per rule (most CPU-s first): jobs, wall-s and CPU-s summed over its jobs, the most CPU-s and peak MB of one
    job, and whether any of its figures are snakemake's samples."""
    summary = {}
    for rule, rows in sorted(jobs.items(), key=lambda kv: -sum(r["cpu"] for r in kv[1])):
        summary[rule] = {
            "jobs": len(rows), "wall_s": sum(r["s"] for r in rows), "cpu_s": sum(r["cpu"] for r in rows),
            "max_cpu_s": max(r["cpu"] for r in rows), "peak_mb": max(r["peak"] for r in rows),
            "sampled": any(r["sampled"] for r in rows),
        }  # fmt: skip
    return summary


def table(jobs: dict[str, list[dict[str, float]]], wall: float, cores: int, points: int,
          run_cpu: float | None = None) -> str:
    lines = [f"{'rule':<20} {'jobs':>5} {'wall-s':>9} {'CPU-s':>9} {'CPU-s/job':>10} {'max/job':>8} {'peak MB':>8}"]
    total_cpu = total_wall = 0.0
    any_sampled = False
    for rule, row in rule_summary(jobs).items():
        cpu, seconds, sampled = row["cpu_s"], row["wall_s"], row["sampled"]
        total_cpu += cpu
        total_wall += seconds
        any_sampled |= sampled
        lines.append(f"{rule:<20} {row['jobs']:>5} {seconds:>9.1f} {cpu:>9.1f}{'*' if sampled else ' '}"
                     f"{cpu / row['jobs']:>9.1f} {row['max_cpu_s']:>8.1f} {row['peak_mb']:>8.0f}")  # fmt: skip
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
    return "\n".join(lines)


def wall_from_benchmarks(benchmarks: list[tuple[str, Path, dict[str, float]]]) -> float:
    """Earliest job start to latest job end, from the benchmark files' modification times and durations."""
    if not benchmarks:
        sys.exit("no benchmark files to take the wall time from")
    ends = [path.stat().st_mtime for _, path, _ in benchmarks]
    return max(ends) - min(end - row["s"] for end, (_, _, row) in zip(ends, benchmarks))


def checkout(rev: str) -> Path:
    """A detached git worktree of ``rev`` in a temporary directory, removed when the bench exits."""
    path = Path(tempfile.mkdtemp(prefix="dag_code_")) / "code"
    proc = subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(path), rev],
                          capture_output=True, text=True)  # fmt: skip
    if proc.returncode != 0:
        sys.exit(f"--against {rev}: git worktree add failed: {proc.stderr.strip()}")
    atexit.register(remove_checkout, path)
    return path


def remove_checkout(path: Path) -> None:
    """Removes a :func:`checkout` worktree and its temporary directory (nothing happens if it is already gone)."""
    subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(path)], capture_output=True)
    shutil.rmtree(path.parent, ignore_errors=True)


def run_order(pairs: int) -> list[int]:
    """Which code runs when (0: the ``--against`` revision, 1: the working tree): 0 1, then 1 0, then 0 1, ..., so
    that neither code always runs first while the machine's speed drifts."""
    return [code for pair in range(pairs) for code in ((0, 1) if pair % 2 == 0 else (1, 0))]


def results_of(workdir: Path, dataset: str) -> tuple[float, float]:
    """PointGS and baseline mIoU of a finished run."""
    found = []
    for path in (workdir / "results" / dataset / "miou.json", workdir / "results" / dataset / "baseline" / "miou.json"):
        with open(path) as fh:
            found.append(float(json.load(fh)["miou"]))
    return found[0], found[1]


def rule_cpu(run: dict, rule: str) -> float:
    """The CPU-s of a run's jobs of one rule (``run["jobs"]``: ``jobs_by_rule``; 0 where the rule ran no job)."""
    return sum(row["cpu"] for row in run["jobs"].get(rule, []))


def jobs_cpu(run: dict) -> float:
    """The CPU-s of all of a run's jobs."""
    return sum(rule_cpu(run, rule) for rule in run["jobs"])


def comparison(labels: tuple[str, str], runs: list[dict]) -> str:
    """Side by side: per rule each code's CPU-s per run and the ratio of their sums, then the walls and results.

    ``runs``: per run in the order they ran, ``code`` (0 or 1), ``jobs`` (``jobs_by_rule``), ``wall``, ``cpu``
    (rusage) and ``results`` (PointGS and baseline mIoU).
    """
    by_code = [[run for run in runs if run["code"] == code] for code in (0, 1)]
    rules = sorted({rule for run in runs for rule in run["jobs"]},
                   key=lambda rule: -sum(rule_cpu(run, rule) for run in runs))  # fmt: skip
    lines = [f"{'rule':<20} {labels[0] + ' CPU-s per run':>28} {labels[1] + ' CPU-s per run':>28} {'ratio':>7}"]

    def per_run(code: int, value) -> tuple[str, float]:
        values = [value(run) for run in by_code[code]]
        return " / ".join(f"{v:.1f}" for v in values), sum(values)

    for rule in rules:
        cells = [per_run(code, lambda run: rule_cpu(run, rule)) for code in (0, 1)]
        ratio = f"{cells[1][1] / cells[0][1]:.3f}" if cells[0][1] > 0 else "-"
        lines.append(f"{rule:<20} {cells[0][0]:>28} {cells[1][0]:>28} {ratio:>7}")
    for name, value in (("jobs' CPU-s", jobs_cpu), ("rusage CPU-s", lambda run: run["cpu"]),
                        ("wall s", lambda run: run["wall"])):  # fmt: skip
        cells = [per_run(code, value) for code in (0, 1)]
        lines.append(f"{name:<20} {cells[0][0]:>28} {cells[1][0]:>28} {cells[1][1] / cells[0][1]:>7.3f}")
    order = ", ".join(labels[run["code"]] for run in runs)
    lines.append(f"runs in the order {order}; ratio = {labels[1]} / {labels[0]} of the sums over their runs")
    # each pair's own ratio: a difference both pairs agree on is a change, one they split on is the machine (every
    # pair holds one run of each code, so the i-th runs of the two codes form pair i)
    pair_ratios = [jobs_cpu(tree) / jobs_cpu(against) for against, tree in zip(*by_code)]
    if pair_ratios:
        lines.append("jobs' CPU-s ratio per pair of runs: " + ", ".join(f"{ratio:.3f}" for ratio in pair_ratios))
    results = {run["results"] for run in runs}
    if len(results) == 1:
        pointgs, baseline = results.pop()
        lines.append(f"results: PointGS {pointgs:.2f}, baseline {baseline:.2f} mIoU in every run")
    else:
        lines.append("results DIFFER: " + "; ".join(
            f"{labels[run['code']]} PointGS {run['results'][0]:.2f} / baseline {run['results'][1]:.2f}"
            for run in runs))  # fmt: skip
    return "\n".join(lines)


def run_result(jobs: dict[str, list[dict[str, float]]], wall: float, cores: int, points: int,
               run_cpu: float | None = None) -> dict:
    """What :func:`table` prints, as data (``--json``)."""
    rules = rule_summary(jobs)
    total_cpu = sum(row["cpu_s"] for row in rules.values())
    return {"wall_s": wall, "cores": cores, "rules": rules, "jobs_cpu_s": total_cpu, "busy": total_cpu / (cores * wall),
            "run_cpu_s": run_cpu, "points": points}  # fmt: skip


def compare_codes(args: argparse.Namespace) -> int:
    """``--against`` or ``--modes``: warm both variants' kernel caches on the tiny dataset, run the dataset cold in
    ABBA order and print every run's table and the side-by-side comparison.

    ``--against REV``: the revision's code against the working tree's. ``--modes A B``: the working tree in numerics
    mode A against B (``--config numerics=...``; each mode compiles numba for its own target, hence its own warming).
    """
    if args.modes:
        codes, labels = (REPO, REPO), tuple(args.modes)
        configs = tuple([*args.config, f"numerics={mode}"] for mode in args.modes)
    else:
        codes, labels = (checkout(args.against), REPO), (args.against, "working tree")
        configs = (args.config, args.config)
    root = args.workdir or Path(tempfile.mkdtemp(prefix=f"dag_{args.dataset}_ab_"))
    names = ("against", "tree")
    for code, label, name, config in zip(codes, labels, names, configs):
        progress(args, f"warming {label}'s kernel caches on the tiny dataset ...")
        run_cold("tiny", args.cores, root / f"warm_{name}", [c for c in config if c.startswith("numerics=")], code)
    runs = []
    for number, code in enumerate(run_order(args.pairs)):
        workdir = root / f"run{number}_{names[code]}"
        progress(args, f"cold run {number + 1} ({labels[code]}) of {args.dataset} in {workdir} ...")
        wall, cpu = run_cold(args.dataset, args.cores, workdir, configs[code], codes[code])
        benchmarks = job_benchmarks(workdir, args.dataset)
        jobs = jobs_by_rule(benchmarks)
        points = input_points(workdir, args.dataset)
        if not args.json:
            print(table(jobs, wall, args.cores, points, cpu), flush=True)
        runs.append(dict(code=code, jobs=jobs, wall=wall, cpu=cpu, results=results_of(workdir, args.dataset),
                         points=points))  # fmt: skip
    result = {"labels": labels, "runs": [
        {"code": labels[run["code"]], **run_result(run["jobs"], run["wall"], args.cores, run["points"], run["cpu"]),
         "miou": {"pointgs": run["results"][0], "baseline": run["results"][1]}} for run in runs
    ]}  # fmt: skip
    return emit(args, result, lambda: "\n" + comparison(labels, runs))


def main() -> int:
    parser = bench_parser(__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="demo")
    parser.add_argument("--cores", type=int, default=2)
    parser.add_argument("--config", nargs="*", default=[], help="passed to snakemake --config (e.g. roots)")
    parser.add_argument("--workdir", type=Path, help="run here instead of a fresh temporary directory")
    parser.add_argument("--summarise", type=Path, help="only read the benchmarks of a finished run in this folder")
    parser.add_argument("--wall", type=float, help="with --summarise: the run's wall seconds")
    parser.add_argument("--against", metavar="REV", help="compare the working tree with this git revision (ABBA)")
    parser.add_argument("--pairs", type=int, default=2, help="with --against: pairs of runs (orders alternate)")
    parser.add_argument("--modes", nargs=2, metavar=("A", "B"), choices=("portable", "native"),
                        help="compare the working tree in numerics mode A against B, ABBA (e.g. portable native)")
    args = parser.parse_args()
    if args.against and args.modes:
        sys.exit("--against and --modes compare different things: give one")
    if args.against or args.modes:
        if args.pairs < 1:
            sys.exit("--pairs must be >= 1")
        return compare_codes(args)
    if args.summarise:
        workdir = args.summarise
    else:
        workdir = args.workdir or Path(tempfile.mkdtemp(prefix=f"dag_{args.dataset}_"))
        progress(args, f"cold run of {args.dataset} in {workdir} with -j{args.cores} ...")
        args.wall, run_cpu = run_cold(args.dataset, args.cores, workdir, args.config)
    benchmarks = job_benchmarks(workdir, args.dataset)
    wall = args.wall or wall_from_benchmarks(benchmarks)
    summary = (jobs_by_rule(benchmarks), wall, args.cores, input_points(workdir, args.dataset),
               None if args.summarise else run_cpu)  # fmt: skip
    return emit(args, {"dataset": args.dataset, **run_result(*summary)}, lambda: table(*summary))


if __name__ == "__main__":
    sys.exit(main())

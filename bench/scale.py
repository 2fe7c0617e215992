"""Scale benchmark: the scheduler's own cost on datasets of many small rooms.

For each N (``--rooms``, default 8 32 128) it declares a synthetic dataset of N rooms of 3000 points (the generator's
minimum, preset ``tiny``) with the tiny dataset's budgets (config/datasets/tiny.yaml), so the stages are cheap and
Snakemake's own cost shows, and in a fresh working directory:

1. times a dry run of ``results/scale_N/miou.json`` (the DAG Snakemake builds before any job ran);
2. runs it cold with ``-j CORES`` (default 2) and reports the jobs, the wall time, the Snakemake main process's own CPU
   (user + system of that one process, all its threads, read from /proc/<pid>/stat while it runs, so not its jobs,
   which run as child processes), that CPU per job, its peak RSS (VmHWM), and the jobs' CPU (the rusage of the
   process's waited-for descendants, less its own);

and, for each N of ``--dry-rooms`` (default 68 312: S3DIS Area 5 and ScanNet val), runs only the synthesize, ingest
and partition jobs of such a dataset and then times the dry run of its metrics with the partitions present.

    .venv/bin/python bench/scale.py                       # N = 8, 32, 128; dry runs at 68 and 312
    .venv/bin/python bench/scale.py --rooms 8 32 --dry-rooms 68 --json
    .venv/bin/python bench/scale.py --rooms 8 --dry-rooms   # no dry-run-only datasets
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import Column, bench_parser, emit, machine, progress, table, timed  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
POINTS_PER_ROOM = 3000  # pointgs_stages.datasets.synthetic.generate.MIN_POINTS_PER_ROOM
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def dataset_config(rooms: int) -> dict:
    """The ``datasets`` entry of an N-room dataset: the tiny dataset's overrides, N rooms of 3000 points."""
    with open(REPO / "config" / "datasets" / "tiny.yaml") as fh:
        tiny = yaml.safe_load(fh)["tiny"]
    tiny["synthetic"] = {**tiny["synthetic"], "rooms": rooms, "points_per_room": POINTS_PER_ROOM, "preset": "tiny"}
    return {"datasets": {f"scale_{rooms}": tiny}}


def snakemake_cmd(workdir: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "snakemake", "-s", str(REPO / "Snakefile"), "-d", str(workdir),
            "--configfile", str(workdir / "scale.yaml"), *args]  # fmt: skip


def own_cpu(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` itself (all threads, no children), or None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # utime, stime (fields 14, 15 of proc(5))


def peak_rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as fh:
            match = re.search(r"^VmHWM:\s+(\d+) kB", fh.read(), re.M)
    except (FileNotFoundError, ProcessLookupError):
        return None
    return int(match.group(1)) / 1024 if match else None


def run_measured(cmd: list[str], log: Path, poll_s: float = 0.2) -> dict:
    """Runs ``cmd``; its wall seconds, own CPU-s and peak RSS (sampled every ``poll_s``) and its descendants' CPU-s."""
    with open(log, "w") as out:
        wall0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
        cpu, rss = 0.0, 0.0
        while True:
            sample, peak = own_cpu(proc.pid), peak_rss_mb(proc.pid)
            # a zombie's /proc/<pid>/stat still holds its final times; /proc/<pid>/status its VmHWM until reaped
            cpu = sample if sample is not None else cpu
            rss = max(rss, peak or 0.0)
            if proc.poll() is not None:
                break
            time.sleep(poll_s)
        wall = time.perf_counter() - wall0
    # its descendants' CPU: the caller's RUSAGE_CHILDREN difference around this call (Popen reaped it)
    return {"returncode": proc.returncode, "wall": wall, "own_cpu": cpu, "peak_rss_mb": rss}


def children_cpu() -> float:
    import resource

    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def finished_jobs(log: Path) -> int:
    """Jobs the run finished, from its log ('N of M steps (100%) done')."""
    counts = re.findall(r"(\d+) of (\d+) steps", log.read_text())
    return int(counts[-1][0]) if counts else 0


def dry_run(workdir: Path, target: str, log: Path) -> dict:
    """Wall and own CPU of ``snakemake -n target`` and the jobs it plans."""
    before = children_cpu()
    with timed() as t:
        proc = subprocess.run(snakemake_cmd(workdir, "-n", target), capture_output=True,
                              text=True)  # fmt: skip
    log.write_text(proc.stdout + proc.stderr)
    if proc.returncode != 0:
        raise RuntimeError(f"dry run of {target} failed:\n{proc.stderr[-3000:]}")
    planned = re.findall(r"^total\s+(\d+)", proc.stdout + proc.stderr, re.M)
    return {"wall": t.wall, "cpu": children_cpu() - before, "planned": int(planned[-1]) if planned else 0}


def scale_row(rooms: int, cores: int, root: Path, keep: bool) -> dict:
    workdir = root / f"scale_{rooms}"
    workdir.mkdir(parents=True)
    (workdir / "scale.yaml").write_text(yaml.safe_dump(dataset_config(rooms)))
    target = f"results/scale_{rooms}/miou.json"
    dry = dry_run(workdir, target, workdir / "dry_run.log")
    before = children_cpu()
    run = run_measured(snakemake_cmd(workdir, "-j", str(cores), target), workdir / "run.log")
    descendants = children_cpu() - before
    if run["returncode"] != 0:
        raise RuntimeError(f"the {rooms}-room run failed; see {workdir / 'run.log'}")
    jobs = finished_jobs(workdir / "run.log")
    updates = (workdir / "run.log").read_text().count("Updating checkpoint dependencies")
    row = {"rooms": rooms, "jobs": jobs, "wall_s": run["wall"], "smk_cpu_s": run["own_cpu"],
           "smk_cpu_per_job_s": run["own_cpu"] / max(jobs, 1), "smk_peak_rss_mb": run["peak_rss_mb"],
           "jobs_cpu_s": descendants - run["own_cpu"], "dry_run_s": dry["wall"], "dry_run_jobs": dry["planned"],
           "checkpoint_updates": updates}  # fmt: skip
    if not keep:
        shutil.rmtree(workdir)
    return row


def dry_row(rooms: int, cores: int, root: Path, keep: bool) -> dict:
    """The dry run of an N-room dataset's metrics once its partitions exist (the partitions made first, untimed)."""
    from pointgs_stages.datasets.synthetic.generate import scene_ids

    workdir = root / f"dry_{rooms}"
    workdir.mkdir(parents=True)
    (workdir / "scale.yaml").write_text(yaml.safe_dump(dataset_config(rooms)))
    ds = f"scale_{rooms}"
    parts = [f"results/{ds}/{sc}/parts.h5" for sc in scene_ids(rooms=rooms, preset="tiny")]
    rules = subprocess.run(snakemake_cmd(workdir, "--list-rules"), capture_output=True, text=True).stdout.split()
    if "partitions" in rules:  # the dataset's partitions checkpoint (since it replaced one checkpoint per room)
        parts.append(f"results/{ds}/partitions.done")
    with timed() as t:
        proc = subprocess.run(snakemake_cmd(workdir, "-j", str(cores), *parts), capture_output=True, text=True)
    (workdir / "partition.log").write_text(proc.stdout + proc.stderr)
    if proc.returncode != 0:
        raise RuntimeError(f"partitioning the {rooms} rooms failed; see {workdir / 'partition.log'}")
    dry = dry_run(workdir, f"results/{ds}/miou.json", workdir / "dry_run.log")
    row = {"rooms": rooms, "partition_wall_s": t.wall, "dry_run_s": dry["wall"], "dry_run_cpu_s": dry["cpu"],
           "dry_run_jobs": dry["planned"]}  # fmt: skip
    if not keep:
        shutil.rmtree(workdir)
    return row


SCALE_COLUMNS = [
    Column("rooms", "rooms", ">5d"), Column("jobs", "jobs", ">5d"), Column("wall_s", "wall s", ">8.1f"),
    Column("smk_cpu_s", "smk CPU s", ">9.1f"), Column("smk_cpu_per_job_s", "per job s", ">9.3f"),
    Column("smk_peak_rss_mb", "smk RSS MB", ">10.0f"), Column("jobs_cpu_s", "jobs CPU s", ">10.1f"),
    Column("dry_run_s", "dry run s", ">9.2f"), Column("checkpoint_updates", "ckpt updates", ">12d"),
]  # fmt: skip
DRY_COLUMNS = [
    Column("rooms", "rooms", ">5d"), Column("dry_run_jobs", "planned", ">7d"),
    Column("dry_run_s", "dry run s", ">9.2f"),
    Column("dry_run_cpu_s", "dry CPU s", ">9.2f"), Column("partition_wall_s", "partitions made in s", ">20.1f"),
]  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = bench_parser(__doc__)
    parser.add_argument("--rooms", type=int, nargs="*", default=[8, 32, 128], help="room counts of the cold runs")
    parser.add_argument("--dry-rooms", type=int, nargs="*", default=[68, 312],
                        help="room counts of the dry runs with partitions present (none: skip)")  # fmt: skip
    parser.add_argument("--cores", type=int, default=2, help="snakemake -j")
    parser.add_argument("--workdir", type=Path, help="where the runs go (default: a temporary folder, removed)")
    parser.add_argument("--keep", action="store_true", help="keep each run's working directory")
    args = parser.parse_args(argv)
    root = args.workdir or Path(tempfile.mkdtemp(prefix="pointgs-scale-"))
    root.mkdir(parents=True, exist_ok=True)
    try:
        rows, dry_rows = [], []
        for rooms in args.rooms:
            progress(args, f"cold run, {rooms} rooms ...")
            rows.append(scale_row(rooms, args.cores, root, args.keep))
            progress(args, table(SCALE_COLUMNS, rows[-1:]).splitlines()[-1])
        for rooms in args.dry_rooms:
            progress(args, f"dry run with partitions present, {rooms} rooms ...")
            dry_rows.append(dry_row(rooms, args.cores, root, args.keep))
    finally:
        if args.workdir is None and not args.keep:
            shutil.rmtree(root, ignore_errors=True)
    result = {"machine": machine(), "cores": args.cores, "runs": rows, "dry_runs": dry_rows}
    text = "\n\n".join(table(columns, found) for columns, found in ((SCALE_COLUMNS, rows), (DRY_COLUMNS, dry_rows))
                         if found)  # fmt: skip
    return emit(args, result, text)


if __name__ == "__main__":
    sys.exit(main())

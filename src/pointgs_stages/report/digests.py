"""Digests of a finished run's artifacts: a record to compare runs made on other machines or days with.

``python -m pointgs_stages.report.digests results/tiny --write tests/golden/tiny.json`` records a SHA-256 of every
HDF5 dataset (its dtype, shape and values; attributes, which hold timings, are left out), of every PLY's bytes
(its header's comments left out) and of each ``miou.json``'s metrics (but its ``numerics``). ``--check FILE`` compares a run with a record and names the first artifact, in
data-flow order, that differs: the stage where two machines part. ``tests/test_golden.py`` checks ``tiny``'s
portable-mode record this way.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import sys
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from pointgs_stages import numerics
from pointgs_stages.errors import InputError, PointGSError

#: Data-flow order of the artifacts by the stage that writes them; a PLY or JSON file by its name.
STAGE_ORDER = ("ingest", "partition", "project", "fit", "render", "segment", "distill", "cluster", "align",
               "transfer", "group", "baseline", "evaluate")  # fmt: skip
FILE_STAGE = {
    "gaussians_fit.ply": "fit", "gaussians.ply": "render", "segmented.ply": "transfer",
    "gaussians_labelled.ply": "transfer", "miou.json": "evaluate",
}  # fmt: skip
#: miou.json keys that say how a run was made, not what it measured
PROVENANCE_KEYS = ("numerics",)


def _array_digest(array: np.ndarray) -> str:
    digest = hashlib.sha256(f"{array.dtype.str}{array.shape}".encode())
    digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def _h5_digests(path: Path) -> tuple[str, dict[str, str]]:
    """(writing stage, {dataset name: digest}) of an HDF5 artifact."""
    found: dict[str, str] = {}
    with h5py.File(path, "r") as fh:
        stage = str(fh.attrs.get("stage", ""))

        def visit(name, node):
            if isinstance(node, h5py.Dataset):
                found[name] = _array_digest(node[()] if node.shape != () else np.asarray(node[()]))

        fh.visititems(visit)
    return stage, found


def _ply_digest(path: Path) -> str:
    """SHA-256 of a PLY's bytes but for its header's comment lines (which say how the file was made)."""
    data = path.read_bytes()
    end = data.find(b"end_header\n")
    if end < 0:
        raise InputError(f"{path}: no PLY header end")
    header = b"".join(line + b"\n" for line in data[:end].split(b"\n") if not line.startswith(b"comment "))
    return hashlib.sha256(header + data[end:]).hexdigest()


def _metrics_digest(path: Path) -> dict[str, Any]:
    metrics = json.loads(path.read_text())
    kept = {key: value for key, value in metrics.items() if key not in PROVENANCE_KEYS}
    canonical = json.dumps(kept, sort_keys=True, separators=(",", ":"))
    headline = {key: metrics[key] for key in ("miou", "oacc", "macc") if key in metrics}
    return {"all": hashlib.sha256(canonical.encode()).hexdigest(), **headline}


def run_digests(dataset_dir: str | Path) -> list[dict[str, Any]]:
    """One entry per artifact of ``dataset_dir`` (``results/<ds>``), in data-flow order.

    Args:
        dataset_dir: a finished run's dataset folder.

    Returns:
        ``[{"file": relative path, "stage": writer, "digests": {part: sha256}}]``; an HDF5 file's parts are its
        datasets, a PLY's its bytes (``bytes``), a ``miou.json``'s its metrics (``all``, with the headline figures).
    """
    root = Path(dataset_dir)
    if not root.is_dir():
        raise InputError(f"{root}: no such run folder")
    entries = []
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root).as_posix()
        if not path.is_file() or rel.startswith("source/") or "/figures" in f"/{rel}":
            continue
        if path.suffix == ".h5":
            stage, digests = _h5_digests(path)
        elif path.suffix == ".ply":
            stage, digests = FILE_STAGE.get(path.name, ""), {"bytes": _ply_digest(path)}
        elif path.name == "miou.json":
            stage, digests = "evaluate", _metrics_digest(path)
        else:
            continue
        if rel.startswith("baseline/") and stage in ("group", "evaluate"):
            stage = "baseline" if stage == "group" else stage
        entries.append({"file": rel, "stage": stage, "digests": digests})
    rank = {stage: i for i, stage in enumerate(STAGE_ORDER)}
    entries.sort(key=lambda e: (rank.get(e["stage"], len(rank)), e["file"].startswith("baseline/"), e["file"]))
    return entries


def make_record(dataset_dir: str | Path, commit: str = "") -> dict[str, Any]:
    """A golden record of a run: its artifacts' digests, the numerics mode and where it was made."""
    return {
        "dataset": Path(dataset_dir).name,
        "numerics": numerics.STATE.describe(),
        "commit": commit,
        "made_on": f"{platform.machine()} {_cpu_model()}",
        "artifacts": run_digests(dataset_dir),
    }


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def compare(record: dict[str, Any], entries: list[dict[str, Any]]) -> list[str]:
    """What differs between a record and a run's digests, the first artifact in data-flow order first.

    Returns:
        One line per differing or missing artifact (naming its differing parts), [] when the run matches.
    """
    have = {entry["file"]: entry for entry in entries}
    problems = []
    for want in record["artifacts"]:
        got = have.get(want["file"])
        if got is None:
            problems.append(f"{want['file']} ({want['stage']}): missing from the run")
            continue
        parts = sorted(k for k in set(want["digests"]) | set(got["digests"])
                       if want["digests"].get(k) != got["digests"].get(k))  # fmt: skip
        if parts:
            problems.append(f"{want['file']} ({want['stage']}): differs in {', '.join(parts)}")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pointgs_stages.report.digests", description=__doc__.split("\n")[0])
    parser.add_argument("dataset_dir", type=Path, help="a finished run's results/<ds> folder")
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--write", type=Path, help="write the record here")
    group.add_argument("--check", type=Path, help="compare the run with this record")
    parser.add_argument("--commit", default="", help="with --write: the commit the run was made at")
    args = parser.parse_args(argv)
    try:
        if args.write:
            record = make_record(args.dataset_dir, args.commit)
            args.write.parent.mkdir(parents=True, exist_ok=True)
            args.write.write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
            print(f"{args.write}: {len(record['artifacts'])} artifacts of {args.dataset_dir} ({record['numerics']})")
            return 0
        if not args.check.is_file():
            raise InputError(f"{args.check}: no such record")
        record = json.loads(args.check.read_text())
        problems = compare(record, run_digests(args.dataset_dir))
    except PointGSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if problems:
        print(f"{args.dataset_dir} differs from {args.check} ({record['numerics']}, made at {record['commit']} on "
              f"{record['made_on']}); first: {problems[0]}")  # fmt: skip
        print("\n".join(problems[1:]))
        return 1
    print(f"{args.dataset_dir}: all {len(record['artifacts'])} artifacts match {args.check}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

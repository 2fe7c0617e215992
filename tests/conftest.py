"""Shared fixtures: the real data beside the repository, and the workflow runner."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data (a real partial S3DIS room, a real trained 3D-GS PLY); skips the test when absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is absent (a fresh clone has no shared data)")
    return SHARED_DATA


def run_snakemake(workdir: Path, *args: str, check: bool = True, timeout: int = 1200, env: dict | None = None):
    """Runs this repository's Snakefile with the test interpreter's environment in `workdir`."""
    full_env = dict(os.environ, **(env or {}))
    full_env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + full_env.get("PATH", "")
    cmd = [sys.executable, "-m", "snakemake", "-s", str(REPO / "Snakefile"), "-d", str(workdir), *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=full_env)
    if check and proc.returncode != 0:
        raise AssertionError(f"snakemake {' '.join(args)} failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-8000:]}")
    return proc


TINY_TARGETS = ("results/tiny/miou.json", "results/tiny/baseline/miou.json")


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory) -> Path:
    """The whole tiny DAG (PointGS and the baseline), run locally once per session."""
    workdir = tmp_path_factory.mktemp("tiny_run")
    run_snakemake(workdir, "-j2", *TINY_TARGETS)
    return workdir

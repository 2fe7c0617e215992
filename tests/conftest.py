"""Shared fixtures: the real data beside the repository, the workflow runner, and the Slurm run started early."""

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


def snakemake_command(workdir: Path, *args: str, env: dict | None = None) -> tuple[list[str], dict]:
    """The command line and environment that run this repository's Snakefile in `workdir` with this interpreter."""
    full_env = dict(os.environ, **(env or {}))
    full_env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + full_env.get("PATH", "")
    cmd = [sys.executable, "-m", "snakemake", "-s", str(REPO / "Snakefile"), "-d", str(workdir), *args]
    return cmd, full_env


def run_snakemake(workdir: Path, *args: str, check: bool = True, timeout: int = 1200, env: dict | None = None):
    """Runs this repository's Snakefile with the test interpreter's environment in `workdir`."""
    cmd, full_env = snakemake_command(workdir, *args, env=env)
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=full_env)
    if check and proc.returncode != 0:
        raise AssertionError(f"snakemake {' '.join(args)} failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-8000:]}")
    return proc


TINY_TARGETS = ("results/tiny/miou.json", "results/tiny/baseline/miou.json")


def rule_memory_mb() -> dict[str, int]:
    """MEM_MB of workflow/rules/common.smk: the MB each rule's jobs ask for on their first attempt."""
    import ast

    tree = ast.parse((REPO / "workflow" / "rules" / "common.smk").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and [getattr(t, "id", None) for t in node.targets] == ["MEM_MB"]:
            return ast.literal_eval(node.value)
    raise AssertionError("workflow/rules/common.smk defines no MEM_MB")


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory) -> Path:
    """The whole tiny DAG (PointGS and the baseline), run locally once per session."""
    workdir = tmp_path_factory.mktemp("tiny_run")
    run_snakemake(workdir, "-j2", *TINY_TARGETS)
    return workdir


# Defined in tests/slurm_cluster.py (which imports the helpers above), shared here so the fixture below can start
# them before any test asks for them.
from slurm_cluster import slurm_cluster, slurm_run  # noqa: E402, F401


def pytest_collection_modifyitems(config, items):
    """Slurm tests go last, so the Slurm run (started with the session, below) overlaps every other test."""
    items.sort(key=lambda item: item.get_closest_marker("slurm") is not None)


@pytest.fixture(scope="session", autouse=True)
def _slurm_run_in_background(request):
    """Where the Slurm test is selected, starts its Slurm run with the session, to run beside the other tests.

    The run is mostly one busy core for minutes (see tests/slurm_cluster.py); started here it overlaps the rest of
    the suite instead of following it. Nothing starts under `-m "not slow"` or any selection without that test. A
    skip or a failure to start is kept by pytest (session fixtures cache their outcome) and raised in the Slurm
    test when it asks for `slurm_run`, not here, where it would hit whichever test happens to come first.
    """
    if any(item.get_closest_marker("slurm") for item in request.session.items):
        try:
            request.getfixturevalue("slurm_run")
        except (Exception, pytest.skip.Exception, pytest.fail.Exception):
            pass

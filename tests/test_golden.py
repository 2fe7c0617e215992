"""The golden record: ``tiny`` in portable numerics gives the same bits on every x86-64-v3 machine.

``tests/golden/tiny.json`` holds the digests of every artifact of the tiny DAG (every HDF5 dataset, the PLYs'
bytes, ``miou.json``'s metrics), made in portable mode (``pointgs_stages.numerics``) at the commit it names. A
failure names the first artifact in data-flow order that differs: the stage where this machine parts from the
record. Remake it (after a change that is meant to move the numbers) with::

    python -m pointgs_stages.report.digests RUN/results/tiny --write tests/golden/tiny.json --commit REV
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from helpers import REPO, run_snakemake

from pointgs_stages import numerics
from pointgs_stages.report import digests

RECORD = REPO / "tests" / "golden" / "tiny.json"
TARGETS = ("results/tiny/miou.json", "results/tiny/baseline/miou.json")

#: The host's dispatch taken away from outside, below even x86-64-v3: what a narrower machine, or a user's own
#: settings, would make each library pick. Portable mode must not hear any of it.
NARROWED_DISPATCH = {
    "ATEN_CPU_CAPABILITY": "default",
    "NUMBA_CPU_NAME": "nehalem",
    "NUMBA_CPU_FEATURES": "",
    "MKL_CBWR": "COMPATIBLE",
    "MKL_ENABLE_INSTRUCTIONS": "SSE4_2",
    "ONEDNN_MAX_CPU_ISA": "SSE41",
    "OPENBLAS_CORETYPE": "Nehalem",
    "NPY_DISABLE_CPU_FEATURES": "X86_V3",
    "OPENCV_CPU_DISABLE": "AVX2,FMA3,AVX,FP16",
    "OPENCV_IPP": "sse42",
    # no pins of this test process to restore first: the narrowed values reach Snakemake's process as they are
    numerics.ENV_SAVED: "{}",
}

portable_only = pytest.mark.skipif(
    bool(numerics.host_support()), reason=f"portable numerics unavailable here: {numerics.host_support()}"
)


def _check(dataset_dir: Path) -> None:
    record = json.loads(RECORD.read_text())
    problems = digests.compare(record, digests.run_digests(dataset_dir))
    assert not problems, (
        f"{len(problems)} of {len(record['artifacts'])} artifacts differ from {RECORD.name} (made at "
        f"{record['commit']} on {record['made_on']}); first: {problems[0]}\n" + "\n".join(problems[1:])
    )


def test_the_record_covers_every_stage():
    record = json.loads(RECORD.read_text())
    assert record["numerics"] == "portable (x86-64-v3)"
    stages = {entry["stage"] for entry in record["artifacts"]}
    assert set(digests.STAGE_ORDER) <= stages, set(digests.STAGE_ORDER) - stages
    files = [entry["file"] for entry in record["artifacts"]]
    assert {"classes.h5", "miou.json", "baseline/miou.json"} <= set(files)
    assert all(entry["digests"] for entry in record["artifacts"])


@portable_only
@pytest.mark.slow
def test_tiny_matches_the_golden_record(tiny_run):
    _check(tiny_run / "results" / "tiny")


@portable_only
@pytest.mark.slow
def test_portable_mode_ignores_the_hosts_dispatch(tmp_path):
    """The same digests with every library's dispatch narrowed from outside: the pins, not the host, decide."""
    run_snakemake(tmp_path, "-j2", *TARGETS, "--config", "numerics=portable", env=NARROWED_DISPATCH)
    _check(tmp_path / "results" / "tiny")


def test_a_difference_is_named_in_data_flow_order(tmp_path):
    """compare() names the earliest differing artifact first, with the dataset that differs."""
    record = {"artifacts": [
        {"file": "s/p0/views.h5", "stage": "project", "digests": {"rgb": "a"}},
        {"file": "s/p0/gaussians_fit.ply", "stage": "fit", "digests": {"bytes": "b"}},
        {"file": "miou.json", "stage": "evaluate", "digests": {"all": "c", "miou": 1.0}},
    ]}  # fmt: skip
    run = [
        {"file": "s/p0/views.h5", "stage": "project", "digests": {"rgb": "a"}},
        {"file": "s/p0/gaussians_fit.ply", "stage": "fit", "digests": {"bytes": "B"}},
    ]
    assert digests.compare(record, run) == [
        "s/p0/gaussians_fit.ply (fit): differs in bytes",
        "miou.json (evaluate): missing from the run",
    ]

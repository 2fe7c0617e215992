"""The ablation target (paper Table 6): its DAG reuses variants and skips distill for the mask-voting rows."""

from __future__ import annotations


import json

import h5py
import pytest
from helpers import planned_rules, run_snakemake


def test_ablation_dry_run_plans_every_row(tmp_path):
    proc = run_snakemake(tmp_path, "-n", "results/tiny/ablation.tsv")
    counts = planned_rules(proc)
    # four 3D-GS rows (the last one is the plain run) and the projection-only row
    assert counts["evaluate"] == 4 and counts["evaluate_projection"] == 1 and counts["ablation"] == 1
    assert counts["group_projection"] == 1 and counts["project_labels"] == 1


@pytest.mark.slow
def test_vote_rows_run_no_distill(tmp_path):
    """Once the parts are known: distill only for the two affinity rows, segment_views once per part."""
    run_snakemake(tmp_path, "-j2", "results/tiny/partitions.done")  # the dataset's partitions checkpoint
    with h5py.File(tmp_path / "results/tiny/Area_1_room_0/parts.h5", "r") as fh:
        n_parts = len(json.loads(fh.attrs["parts"]))
    counts = planned_rules(run_snakemake(tmp_path, "-n", "results/tiny/ablation.tsv"))
    assert counts["distill"] == 2 * n_parts  # PointGS and "+ affinity features"; the vote rows need none
    assert counts["cluster"] == 3 * n_parts  # ... and the two vote rows share one cluster (vote) job per part
    # the consistency check runs in render: its rows on and off share one fit per part and differ from render on
    assert counts["fit"] == n_parts and counts["render"] == 2 * n_parts
    # align reads the Gaussians only: "+ two-step ICP" and "+ affinity features" share the render's Gaussians and so
    # the alignment; "w/o alignment" has its own (disabled) and PointGS its own (the check on)
    assert counts["segment_views"] == n_parts and counts["align"] == 3 * n_parts

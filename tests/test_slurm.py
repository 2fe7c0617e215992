"""The tiny DAG submitted through the shipped Slurm profile to a real single-node Slurm, compared with a local run.

The cluster and the run are session fixtures in tests/conftest.py: Debian's slurmctld, slurmd, slurm-client
and munge (`.ci/run` installs them where it can), started and stopped by the fixtures, run as root. The Slurm run
starts with the session (conftest's `_slurm_run_in_background`) and runs beside the other tests; this test, sorted
to the end of the session, waits for it and checks it. Skipped, with the reason, where Slurm is not installed; never
passed without running.
"""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from helpers import SHIPPED_PROFILE, TINY_TARGETS, rule_memory_mb

pytestmark = [pytest.mark.slurm, pytest.mark.slow]


def _h5_arrays(path: Path) -> dict[str, np.ndarray]:
    out = {}
    with h5py.File(path, "r") as fh:
        fh.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
    return out


def _field(job: str, name: str) -> str:
    """A field of one `scontrol show job -o` line."""
    match = re.search(rf"\b{name}=(\S+)", job)
    assert match, (name, job)
    return match.group(1)


def test_tiny_dag_through_slurm_matches_local_run(slurm_run, tiny_run):
    proc = slurm_run.wait()
    cluster, workdir = slurm_run.cluster, slurm_run.workdir
    log = cluster["root"] / "log" / "slurmctld.log"
    assert proc.returncode == 0, f"{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}\n{log.read_text()[-3000:]}"
    # jobs really went through Slurm: the controller saw them, GPU stages with a GPU allocated
    jobs = subprocess.run(["scontrol", "show", "job", "-o"], env=cluster["env"], capture_output=True,
                          text=True, check=True).stdout.splitlines()  # fmt: skip
    assert all("JobState=COMPLETED" in job for job in jobs), [j for j in jobs if "COMPLETED" not in j]
    shipped = yaml.safe_load(SHIPPED_PROFILE.read_text())
    members = {}  # the profile's job groups: group -> its rules
    for rule, group in shipped["groups"].items():
        members.setdefault(group, []).append(rule)
    # one sbatch per job or job group: the tiny dataset (one room of one part) is synthesize, its room's group
    # (ingest, partition), its scene's group (project, fit, render, segment, distill, cluster, align, transfer),
    # and group, evaluate, baseline, evaluate_baseline; the partitions checkpoint runs in snakemake's own process.
    # Ungrouped it was 15 submissions.
    submitted = re.findall(r"has been submitted with SLURM jobid", proc.stdout + proc.stderr)
    assert len(jobs) == len(submitted) == 7, (len(jobs), len(submitted), jobs)
    # the plugin names the rule in the job comment, a group job by the group and its rules (`rule_room_ingest_...`)
    names = {}
    for job in jobs:
        name = re.search(r"\brule_(\w+?)_wildcards", job) or re.search(r"\brule_(\w+)", job)
        assert name, job
        name = name.group(1)
        group = name.split("_", 1)[0]
        names[group if group in members else name] = job
    assert set(names) == {"synthesize", "room", "scene", "group", "evaluate", "baseline", "evaluate_baseline"}, names
    # the scene's job runs fit, render and distill, so it carries the GPU request (gres/gpu) of set-resources
    scene_job = names["scene"]
    assert "gpu" in scene_job.split("Comment=")[0] + scene_job.split("Comment=")[-1].split(" ", 1)[-1], scene_job
    # each job asked for its rule's threads as CPUs (the profile sets no cpus_per_task, which would override them) and
    # for its rule's memory: MEM_MB, or the profile's set-resources for the GPU jobs; a group job of one part's chain
    # runs its jobs one after the other, so it asks for the most of them, except that align (which needs render's
    # Gaussians, not the labels) can run beside segment, distill and cluster: the scene's job asks for two CPUs
    memory = rule_memory_mb()
    memory.update({rule: res["mem_mb"] for rule, res in shipped["set-resources"].items() if "mem_mb" in res})
    for name, job in names.items():
        assert _field(job, "NumCPUs") == ("2" if name in ("group", "scene") else "1"), job
        expected = max(memory[rule] for rule in members.get(name, [name]))
        assert _field(job, "MinMemoryNode") == f"{expected}M", job
    for target in TINY_TARGETS:
        local = json.loads((tiny_run / target).read_text())
        remote = json.loads((workdir / target).read_text())
        for key in ("miou", "oacc", "macc"):
            assert remote[key] == pytest.approx(local[key], abs=1e-6), (target, key)
    for scene in sorted((tiny_run / "results/tiny").glob("Area_*")):
        for name in ("points.h5", "gt.h5", "point_labels.h5"):
            a = _h5_arrays(scene / name)
            b = _h5_arrays(workdir / "results/tiny" / scene.name / name)
            assert a.keys() == b.keys()
            for key in a:
                np.testing.assert_array_equal(a[key], b[key], err_msg=f"{scene.name}/{name}:{key}")

"""The workflow's patches of Snakemake (pointgs_stages.pipeline.snakemake_patches): the Snakefile applies each, each
keeps the property it exists for, and a Snakemake without a patched name fails with one clear line."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import pytest
import snakemake
import snakemake.benchmark as smk_benchmark
from helpers import REPO
from snakemake.scheduling import job_scheduler

from pointgs_stages.pipeline import snakemake_patches as patches

UPSTREAM_REEVALUATION = job_scheduler.JobScheduler._schedule_reevalutation


@pytest.fixture
def undo(monkeypatch):
    """What a test patches in Snakemake is put back after it (the patches change Snakemake's own module and class)."""
    monkeypatch.setattr(smk_benchmark, "BENCHMARK_INTERVAL_SHORT", smk_benchmark.BENCHMARK_INTERVAL_SHORT)
    monkeypatch.setattr(job_scheduler.JobScheduler, "_schedule_reevalutation", UPSTREAM_REEVALUATION)
    return monkeypatch


class Scheduler:
    """The part of JobScheduler that _schedule_reevalutation touches: the semaphore its wake-ups release."""

    def __init__(self):
        self._open_jobs = threading.Semaphore(0)

    def wake_ups(self, expected: int, timeout: float = 5.0) -> int:
        """The wake-ups released within `timeout` (waiting for at least `expected`, then a moment for any more)."""
        count, deadline = 0, time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self._open_jobs.acquire(timeout=0.05):
                count += 1
            elif count >= expected:
                break
        time.sleep(0.2)  # a wake-up too many would arrive right after the first
        while self._open_jobs.acquire(blocking=False):
            count += 1
        return count


def test_the_snakefile_applies_every_patch(tmp_path):
    """Parsing the Snakefile (here for --list-rules, in a fresh interpreter) leaves both patches in place."""
    script = (
        "import snakemake.benchmark as b\n"
        "from snakemake.cli import main\n"
        "from snakemake.scheduling import job_scheduler as js\n"
        "try:\n"
        f"    main(['-s', {str(REPO / 'Snakefile')!r}, '-d', {str(tmp_path)!r}, '--list-rules'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "patched = getattr(js.JobScheduler._schedule_reevalutation, 'pointgs_patch', None)\n"
        "print('PATCHED', b.BENCHMARK_INTERVAL_SHORT, patched)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=tmp_path, env=dict(os.environ)
    )
    lines = [line for line in proc.stdout.splitlines() if line.startswith("PATCHED ")]
    assert lines, proc.stdout[-2000:] + proc.stderr[-4000:]
    assert lines[-1].split()[1:] == [str(patches.BENCHMARK_SAMPLE_S), "one_pending_wakeup"]


def test_benchmarked_jobs_are_sampled_every_benchmark_sample_s(undo):
    """The constant is raised, and Snakemake's timer still reads it when it arms a job's next sample: a release that
    stopped reading it would silently bring back the fine default sampling."""
    assert patches.BENCHMARK_SAMPLE_S >= 1.0
    patches.sample_benchmarks_every()
    assert smk_benchmark.BENCHMARK_INTERVAL_SHORT == patches.BENCHMARK_SAMPLE_S

    class Idle(smk_benchmark.ScheduledPeriodicTimer):
        def work(self):
            pass

    timer = Idle(smk_benchmark.BENCHMARK_INTERVAL)
    timer.start()  # samples once now, then arms the next sample
    try:
        assert timer._timer.interval == patches.BENCHMARK_SAMPLE_S
    finally:
        timer.cancel()


def test_upstream_scheduler_wakes_once_per_request():
    """Without the patch every request arms its own timer: this is what the patch exists for (and what would show
    if a Snakemake release changed it)."""
    scheduler = Scheduler()
    for _ in range(5):
        UPSTREAM_REEVALUATION(scheduler, 0.02)
    assert scheduler.wake_ups(expected=5) == 5


def test_scheduler_keeps_one_pending_wakeup(undo):
    """With the patch, requests while a wake-up is pending arm nothing: one wake-up, then a new request arms again."""
    patches.one_pending_wakeup()
    schedule = job_scheduler.JobScheduler._schedule_reevalutation
    assert schedule is not UPSTREAM_REEVALUATION
    scheduler = Scheduler()
    for _ in range(5):
        schedule(scheduler, 0.02)
    assert scheduler._wakeup_pending
    assert scheduler.wake_ups(expected=1) == 1
    assert not scheduler._wakeup_pending
    schedule(scheduler, 0.02)
    assert scheduler.wake_ups(expected=1) == 1


def test_patches_apply_once(undo):
    patches.apply()
    applied = job_scheduler.JobScheduler._schedule_reevalutation
    patches.apply()  # the Snakefile parsed again in the same process
    assert job_scheduler.JobScheduler._schedule_reevalutation is applied
    assert smk_benchmark.BENCHMARK_INTERVAL_SHORT == patches.BENCHMARK_SAMPLE_S


@pytest.mark.parametrize(
    "owner, name, patch",
    [
        (smk_benchmark, "BENCHMARK_INTERVAL_SHORT", "sample_benchmarks_every"),
        (smk_benchmark, "ScheduledPeriodicTimer", "sample_benchmarks_every"),
        (job_scheduler, "JobScheduler", "one_pending_wakeup"),
        (job_scheduler.JobScheduler, "_schedule_reevalutation", "one_pending_wakeup"),
    ],
)
def test_a_missing_name_fails_with_one_line(undo, owner, name, patch):
    """A Snakemake without the patched name stops the workflow with one line: the version and the missing name."""
    undo.delattr(owner, name)
    with pytest.raises(patches.SnakemakePatchError) as error:
        getattr(patches, patch)()
    message = str(error.value)
    assert "\n" not in message
    assert f"Snakemake {snakemake.__version__} has no " in message and f".{name}," in message and patch in message

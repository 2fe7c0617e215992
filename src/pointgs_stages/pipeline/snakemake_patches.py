"""Every patch this workflow makes to the installed Snakemake, in one place; ``workflow/rules/common.smk`` applies
them (:func:`apply`) while the Snakefile is parsed, before any job is planned.

Each patch replaces a name inside Snakemake that no option sets. So each first checks that the name is still there
(:func:`require`): a Snakemake release that renames or drops it stops the workflow with one line naming the
Snakemake version and the missing attribute (:class:`SnakemakePatchError`), instead of the patch silently doing
nothing. ``tests/test_snakemake_patches.py`` checks that each patch is applied and keeps its property, and that the
check fails that way. What the patches saved is measured in docs/PERFORMANCE.md (Scale; How it is measured).

The patches:

* :func:`sample_benchmarks_every`: the sampling interval of ``benchmark:`` files.
* :func:`one_pending_wakeup`: one pending wake-up of the job scheduler at a time.
"""

from __future__ import annotations

import threading
from types import ModuleType
from typing import Any

#: Seconds between two samples of a benchmarked job's memory and CPU (Snakemake's own default samples far more
#: often at a job's start; see :func:`sample_benchmarks_every`).
BENCHMARK_SAMPLE_S = 5.0


class SnakemakePatchError(RuntimeError):
    """The installed Snakemake lacks a name that one of these patches replaces."""


def snakemake_version() -> str:
    import snakemake

    return str(getattr(snakemake, "__version__", "(unknown version)"))


def require(owner: ModuleType | type, name: str, patch: str) -> Any:
    """``owner.name``, or :class:`SnakemakePatchError` with one line naming the version and the missing attribute."""
    if not hasattr(owner, name):
        where = getattr(owner, "__module__", None) if isinstance(owner, type) else None
        qualified = f"{where}.{owner.__qualname__}" if where else owner.__name__
        raise SnakemakePatchError(
            f"Snakemake {snakemake_version()} has no {qualified}.{name}, which the patch {patch} of "
            f"pointgs_stages.pipeline.snakemake_patches replaces: update the patch for this Snakemake"
        )
    return getattr(owner, name)


def sample_benchmarks_every(seconds: float = BENCHMARK_SAMPLE_S) -> None:
    """Sample benchmarked jobs at most every ``seconds`` (``snakemake.benchmark.BENCHMARK_INTERVAL_SHORT``).

    Why: Snakemake samples a benchmarked job every ``BENCHMARK_INTERVAL_SHORT`` for its first
    ``BENCHMARK_INTERVAL`` samples, then every ``BENCHMARK_INTERVAL``; no option or directive sets either. Each
    sample reads ``/proc/<pid>/smaps_rollup`` of every process of the job, which for a job that has loaded torch is
    costly, and it is paid in Snakemake's own process, on the cores the jobs share. The stages need no fine
    sampling: each stage's log ends with the process's exact CPU time and peak RSS (``pointgs_stages.cli``'s
    ``DONE_LINE``, which ``bench/dag.py`` reads). So the benchmark files keep their exact wall time (their ``s``
    column) and take their sampled columns every ``seconds``. ``BENCHMARK_INTERVAL`` is left as it is: Snakemake
    binds it as a default argument when the module is imported, so a new value would not reach its timers anyway.

    Upstream: https://github.com/snakemake/snakemake/issues/851 (the sampling interval cannot be configured; that
    issue asks for finer sampling, this workflow needs coarser).
    """
    import snakemake.benchmark as smk_benchmark

    name = "sample_benchmarks_every"
    require(smk_benchmark, "ScheduledPeriodicTimer", name)  # the timer class that reads the constant
    current = require(smk_benchmark, "BENCHMARK_INTERVAL_SHORT", name)
    smk_benchmark.BENCHMARK_INTERVAL_SHORT = max(current, seconds)


def one_pending_wakeup() -> None:
    """Let Snakemake's job scheduler hold one pending timed wake-up at a time (``JobScheduler._schedule_reevalutation``,
    Snakemake's spelling).

    Why: after every scheduling round the scheduler arms a ``threading.Timer`` that wakes it again after
    ``--max-jobs-per-timespan``'s timespan, by releasing a counting semaphore (``JobScheduler._open_jobs``), which
    each job's end releases too. Every wake-up that is not the timer's own therefore starts one more chain of timed
    wake-ups that never ends: after K finished jobs the scheduler runs about K rounds per timespan, and every round
    stats every input of every ready job (``JobScheduler.update_input_sizes``). The head process's CPU grows with
    jobs x ready jobs x wall time. Arming a timer only when none is pending keeps one chain: the rate limit is still
    checked every timespan, and a job's end still wakes the scheduler at once.

    Upstream: no issue reporting this was found in Snakemake's tracker. The nearest is
    https://github.com/snakemake/snakemake/pull/3744 (open), which sees the main loop rerun more often than the rate
    limit's timespan and proposes not releasing the semaphore when a job finishes.
    """
    from snakemake.scheduling import job_scheduler

    name = "one_pending_wakeup"
    scheduler = require(job_scheduler, "JobScheduler", name)
    original = require(scheduler, "_schedule_reevalutation", name)
    if getattr(original, "pointgs_patch", None) == name:
        return  # applied already: the Snakefile is parsed more than once in one process (the tests, the API)

    def schedule_reevaluation(self, delay):
        if getattr(self, "_wakeup_pending", False):
            return
        self._wakeup_pending = True

        def wake():
            self._wakeup_pending = False
            self._open_jobs.release()

        threading.Timer(delay, wake).start()

    schedule_reevaluation.pointgs_patch = name
    scheduler._schedule_reevalutation = schedule_reevaluation


def apply() -> None:
    """Every patch, each after its check of the installed Snakemake."""
    sample_benchmarks_every(BENCHMARK_SAMPLE_S)
    one_pending_wakeup()

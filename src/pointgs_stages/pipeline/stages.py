"""The stages in data-flow order, one record each: the section of the config it reads (and the dataclass that types
it), the stages its artifacts are computed from, and its rules' threads, memory, run time and priority.

One declaration, read by the rule files (``workflow/rules/common.smk`` and each rule's ``threads:``,
``priority:`` and ``resources:``: which overrides reach which artifact, the order of a variant's overrides in its
directory name) and by the tests (``tests/test_layout.py``: what a stage may import; ``tests/test_workflow.py``:
each stage's rule file and config dataclass; ``tests/test_stage_registry.py``: that every rule Snakemake loads
asks for what its record says). A stage's config dataclass is named by its module path, not imported: this
package imports no stage (editing it reruns no job), and planning a DAG imports no stage's dependencies.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Literal

#: Threads of every per-part and per-scene job (project, fit, render, segment, distill, cluster, align, transfer):
#: one, so that `-j2` runs two parts side by side and no job's serial phase leaves a core idle. Two such jobs slow
#: each other through the shared cache about as much as one job loses on two threads, so the gain is in the serial
#: phases (measured: docs/PERFORMANCE.md, Scheduling). `--set-threads <rule>=2` for a dataset of one single-part
#: scene.
PART_THREADS = 1


@dataclass(frozen=True)
class Rule:
    """What one rule's jobs ask the scheduler for.

    Attributes:
        name: the rule's name in ``workflow/rules/<stage>.smk``.
        mem_mb: the ``mem_mb`` resource in MB on the first attempt (twice that on the retry, which the Slurm
            profile makes once: ``common.smk``'s ``memory_mb``), or None for a rule that asks for none (the
            partitions checkpoint, which runs nothing).
        runtime: the ``runtime`` resource in minutes (Slurm's --time), or None for none.
        threads: the rule's ``threads``.
        priority: the rule's ``priority`` (0: Snakemake's default).
    """

    name: str
    mem_mb: int | None
    runtime: int | None
    threads: int = 1
    priority: int = 0


@dataclass(frozen=True)
class Stage:
    """One stage of the workflow.

    Attributes:
        name: the stage's name: its module or package under ``pointgs_stages``, its rule file
            ``workflow/rules/<name>.smk`` (where it has rules of its own) and its config section.
        kind: ``ingest`` (no config section: it reads what the dataset declares), ``chain`` (a stage of the
            per-part chain, in data-flow order), ``side`` (a method stage outside the chain: the baseline) or
            ``report`` (figures, tables, sweeps and the ablation, read by no method stage).
        inputs: for a chain stage, the chain stages whose artifacts it is computed from (direct inputs; the rest
            follows transitively).
        config: ``"module:Class"`` of the dataclass that types its config section, the module relative to
            ``pointgs_stages``; None for a stage without a section.
        rules: its rules, each with what its jobs ask for.
    """

    name: str
    kind: Literal["ingest", "chain", "side", "report"]
    inputs: tuple[str, ...] = ()
    config: str | None = None
    rules: tuple[Rule, ...] = field(default_factory=tuple)


# Priorities: about the CPU time on a rule's longest path to the dataset's metrics (from the per-job CPU time of the
# demo's cold run, docs/PERFORMANCE.md, Scheduling), so that with 2 cores the long per-part chains start first
# (longest path first). Without them Snakemake started the ScanNet sample's last fit after other parts' distills, and
# that part's whole chain (fit, render, segment, distill, cluster) ran alone at the end.
#
# Memory (mem_mb; Slurm's --mem, locally only with `--resources mem_mb=N`): about twice the largest peak RSS the
# stages' logs state in cold runs of the demo and the ScanNet sample and at the sizes of the benches
# (bench/distill.py at fit's max_gaussians, bench/align.py; the peaks: docs/PERFORMANCE.md, Memory budgets). The
# Gaussian stages (fit, render, segment, distill, cluster) are bounded by fit's caps on the Gaussians and by the
# views' count and size; project, align and transfer grow with a part's or a scene's raw points, and ingest,
# partition and the dataset-level rules with data sizes no run here measured, so they keep wider budgets. A CUDA
# process holds more host memory: the Slurm profile's set-resources asks for more for the GPU jobs.
#
# The chain's inputs: an override of a stage's section affects that stage and every stage downstream of it here, and
# nothing else: align reads the Gaussians that render kept (after the consistency check), not the clusters, so a
# variant of segment, distill or cluster (or of their seeds) reuses the alignment, and a variant of render (the
# check off) reuses the fit. ``vote`` (direct mask voting, cluster.method=vote; its code is in
# ``pointgs_stages.ablation``) feeds cluster: its parameters change the labels; it has no rule of its own (the
# cluster rule runs it).
STAGES: tuple[Stage, ...] = (
    Stage("ingest", "ingest", rules=(Rule("synthesize", 2000, 10), Rule("ingest", 4000, 20))),
    Stage("partition", "chain", (), "partition:PartitionConfig",
          (Rule("partition", 4000, 10), Rule("partitions", None, None))),
    # project.smk holds partition and the partitions checkpoint too (the projection's cameras follow the parts).
    # Projections first: one scheduled between fits leaves a part's fit to run alone at the end (seen on a 4-part
    # demo room when projections took both cores: p1's projection waited for p0's fit, then p1 fitted alone).
    Stage("project", "chain", ("partition",), "project:ProjectConfig",
          (Rule("project", 2000, 20, PART_THREADS, 180),)),
    # PART_THREADS: two parts at once beat one part on two threads (bench/fit.py --part all)
    Stage("fit", "chain", ("project",), "fit.config:FitConfig", (Rule("fit", 2000, 120, PART_THREADS, 175),)),
    Stage("render", "chain", ("fit",), "render:RenderConfig", (Rule("render", 2000, 30, PART_THREADS, 125),)),
    Stage("segment", "chain", ("render",), "segment.config:SegmentConfig",
          (Rule("segment", 1000, 30, PART_THREADS, 112), Rule("mask_diagnostics", 4000, 10))),
    Stage("distill", "chain", ("segment",), "distill.config:DistillConfig",
          (Rule("distill", 2500, 60, PART_THREADS, 102),)),
    Stage("vote", "chain", ("segment",), "ablation.vote:VoteConfig"),
    Stage("cluster", "chain", ("distill", "vote"), "cluster:ClusterConfig",
          (Rule("cluster", 1000, 30, PART_THREADS, 58),)),
    Stage("align", "chain", ("render",), "align:AlignConfig", (Rule("align", 2000, 20, PART_THREADS, 56),)),
    Stage("transfer", "chain", ("align", "cluster"), "transfer:TransferConfig",
          (Rule("transfer", 4000, 20, PART_THREADS, 50),)),
    # two threads: the learned grouping trains the scenes of a step on its threads, one worker per scene (the same
    # bits as on one thread), and it runs at the end of the DAG with nothing beside it
    Stage("group", "chain", ("transfer",), "group.config:GroupConfig", (Rule("group", 8000, 30, 2, 47),)),
    Stage("evaluate", "chain", ("group",), "evaluate:EvaluateConfig", (Rule("evaluate", 4000, 10, 1, 3),)),
    # the baseline depends on ingest only (and, with ``grouping: learned``, on ``group.learned``)
    Stage("baseline", "side", (), "baseline:BaselineConfig",
          (Rule("baseline", 8000, 30, 1, 18), Rule("evaluate_baseline", 4000, 10, 1, 3))),
    Stage("figures", "report", (), "report.figures:FiguresConfig",
          (Rule("figures_scene", 4000, 10), Rule("figures", 500, 1))),
    Stage("viewer", "report", (), "report.viewer:ViewerConfig", (Rule("viewer", 4000, 10),)),
    Stage("metrics_table", "report", rules=(Rule("metrics_table", 1000, 5),)),
    Stage("sweep", "report", rules=(Rule("sweep", 1000, 5), Rule("seed_spread", 500, 5))),
    # the projection-only path of the ablation (PROJECTION_CHAIN) runs its own rules of the stages' code
    Stage("ablation", "report", rules=(
        Rule("ablation", 1000, 5), Rule("segment_views", 1000, 30, 2), Rule("project_labels", 4000, 20),
        Rule("group_projection", 8000, 30, 2), Rule("evaluate_projection", 4000, 10),
    )),
)  # fmt: skip

STAGE_BY_NAME: dict[str, Stage] = {stage.name: stage for stage in STAGES}
#: Every rule of every stage (the Snakefile's ``all`` aside), by name.
RULES: dict[str, Rule] = {rule.name: rule for stage in STAGES for rule in stage.rules}

#: The chain's stages in data-flow order, each with the stages its artifacts are computed from (direct inputs).
STAGE_INPUTS: dict[str, tuple[str, ...]] = {stage.name: stage.inputs for stage in STAGES if stage.kind == "chain"}
#: Sections that form no part of the chain: the baseline.
SIDE_STAGES: tuple[str, ...] = tuple(stage.name for stage in STAGES if stage.kind == "side")
#: The stages whose sections a variant may override, in the order a variant's overrides take in its name.
VARIANT_STAGES: tuple[str, ...] = (*STAGE_INPUTS, *SIDE_STAGES)
#: Every stage in data-flow order: ingest (which has no config section; it reads what the dataset declares), the
#: chain, the side stages. No stage module imports another stage's (tests/test_layout.py); what two share lies below
#: them.
STAGE_ORDER: tuple[str, ...] = ("ingest", *VARIANT_STAGES)
#: Config section -> ``"module:Class"`` of its dataclass, for every stage that has a section.
CONFIG_CLASSES: dict[str, str] = {stage.name: stage.config for stage in STAGES if stage.config}

#: The ``mem_mb`` (first attempt), ``priority`` and ``threads`` of every rule, as ``common.smk`` hands them out.
MEM_MB: dict[str, int] = {rule.name: rule.mem_mb for rule in RULES.values() if rule.mem_mb is not None}
PRIORITY: dict[str, int] = {rule.name: rule.priority for rule in RULES.values()}
THREADS: dict[str, int] = {rule.name: rule.threads for rule in RULES.values()}
RUNTIME: dict[str, int] = {rule.name: rule.runtime for rule in RULES.values() if rule.runtime is not None}


def config_class(section: str) -> type:
    """The config dataclass of a section (imported on first use: this package imports no stage at load time)."""
    module, _, name = CONFIG_CLASSES[section].partition(":")
    return getattr(importlib.import_module(f"pointgs_stages.{module}"), name)


def upstream_stages(stage: str) -> set[str]:
    """``stage`` and every chain stage whose artifacts it is computed from, directly or not."""
    found, todo = set(), [stage]
    while todo:
        current = todo.pop()
        if current not in found:
            found.add(current)
            todo.extend(STAGE_INPUTS[current])
    return found


#: The stages of the ablation's projection-only path (no 3D-GS): masks on the projected point images, labels by the
#: vote stage's rule, grouped and scored (workflow/rules/ablation.smk).
PROJECTION_CHAIN: tuple[str, ...] = ("partition", "project", "segment", "vote", "group", "evaluate")

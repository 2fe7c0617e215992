"""The stage records (pointgs_stages.pipeline.stages) and the copies read from them: every rule that Snakemake loads
asks for the threads, priority, memory and run time of its record, and the records hang together."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from pointgs_stages.pipeline import stages

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def loaded_rules(tmp_path_factory):
    """Rule name -> Snakemake's rule object, the repository's Snakefile parsed as a run would (no DAG built)."""
    from snakemake.api import SnakemakeApi
    from snakemake.settings.types import (
        ConfigSettings, OutputSettings, ResourceSettings, StorageSettings, WorkflowSettings,
    )  # fmt: skip

    with SnakemakeApi(OutputSettings()) as api:
        workflow_api = api.workflow(
            resource_settings=ResourceSettings(), config_settings=ConfigSettings(),
            storage_settings=StorageSettings(), workflow_settings=WorkflowSettings(),
            snakefile=REPO / "Snakefile", workdir=tmp_path_factory.mktemp("workdir"),
        )  # fmt: skip
        yield {rule.name: rule for rule in workflow_api._workflow.rules}


def _resource(rule, name):
    """A rule's resource as its jobs get it: a function's value at attempts 1 and 2, or the plain value; None if
    the rule sets none."""
    if name not in rule.resources:
        return None
    resource = rule.resources[name]
    if resource.is_evaluable():
        return resource._evaluator(None, 1), resource._evaluator(None, 2)
    return resource.value


def test_every_rule_has_a_record(loaded_rules):
    assert set(loaded_rules) - {"all"} == set(stages.RULES)


def test_every_rule_asks_for_what_its_record_says(loaded_rules):
    """threads, priority, mem_mb (doubled on the retry) and runtime of each rule are its record's."""
    for name, record in stages.RULES.items():
        rule = loaded_rules[name]
        assert rule.priority == record.priority, name
        assert _resource(rule, "_cores") == record.threads, name
        expected_mem = None if record.mem_mb is None else (record.mem_mb, 2 * record.mem_mb)
        assert _resource(rule, "mem_mb") == expected_mem, name
        assert _resource(rule, "runtime") == record.runtime, name


def test_records_hang_together():
    names = [stage.name for stage in stages.STAGES]
    assert len(names) == len(set(names))
    rules = [rule.name for stage in stages.STAGES for rule in stage.rules]
    assert len(rules) == len(set(rules)), "a rule belongs to one stage"
    chain = [stage.name for stage in stages.STAGES if stage.kind == "chain"]
    for stage in stages.STAGES:
        if stage.kind == "chain":  # data-flow order: a stage's inputs come before it
            assert all(chain.index(i) < chain.index(stage.name) for i in stage.inputs), stage.name
        else:
            assert not stage.inputs, stage.name
        for rule in stage.rules:
            assert rule.threads >= 1 and (rule.mem_mb is None or rule.mem_mb > 0), rule.name
    assert stages.STAGE_ORDER[0] == "ingest" and stages.STAGE_BY_NAME["ingest"].config is None
    assert set(stages.VARIANT_STAGES) <= set(stages.CONFIG_CLASSES)


@pytest.mark.parametrize("section", sorted(stages.CONFIG_CLASSES))
def test_config_classes_are_dataclasses(section):
    cls = stages.config_class(section)
    assert dataclasses.is_dataclass(cls) and cls.__name__ == stages.CONFIG_CLASSES[section].split(":")[1]

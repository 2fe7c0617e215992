"""The workflow's glue (pointgs_stages.pipeline): the variant mini-language, merged sections, stage directories,
sweep and ablation rows, and the schema checks of their files, on the real config and schemas."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from snakemake.utils import validate

from pointgs_stages.datasets.scene import CLASS_SETS, S3DIS_CLASSES
from pointgs_stages.pipeline import stages, sweeps
from pointgs_stages.pipeline.variants import (
    Variants,
    deep_merge,
    format_value,
    split_overrides,
    stage_keys,
    variant_name,
)

REPO = Path(__file__).resolve().parents[1]
SCHEMAS = REPO / "workflow" / "schemas"
SWEEP_SCHEMA = yaml.safe_load((SCHEMAS / "sweep.schema.yaml").read_text())
ABLATION_SCHEMA = yaml.safe_load((SCHEMAS / "ablation.schema.yaml").read_text())
TINY = yaml.safe_load((REPO / "config" / "datasets" / "tiny.yaml").read_text())["tiny"]


def make_variants(extra: dict | None = None, datasets: dict | None = None) -> Variants:
    """Variants of config/config.yaml (+ ``extra``) and ``datasets`` (default: the shipped tiny), checked and
    completed with the schemas' defaults as common.smk does."""
    config = deep_merge(yaml.safe_load((REPO / "config" / "config.yaml").read_text()), extra or {})
    config["datasets"] = deep_merge({}, datasets or {"tiny": TINY})
    explicit = set(stage_keys(config))
    validate(config, str(SCHEMAS / "config.schema.yaml"))
    sections = yaml.safe_load((SCHEMAS / "config.schema.yaml").read_text())["properties"]
    variants = Variants(config, sections, explicit, CLASS_SETS)
    for name, settings in config["datasets"].items():
        validate(settings, str(SCHEMAS / "dataset.schema.yaml"))
        variants.check_dataset(name, settings)
    return variants


@pytest.fixture(scope="module")
def tiny() -> Variants:
    return make_variants()


# ------------------------------------------------------------------ the mini-language


def test_parse_numbers_bools_strings_and_null(tiny):
    base, overrides = tiny.parse(
        "tiny~cluster.scale_gate=0.3,fit.iterations=500,render.consistency_check=false,cluster.method=vote,"
        "segment.max_views=null"
    )
    assert base == "tiny"
    assert overrides == {
        ("cluster", "scale_gate"): 0.3, ("fit", "iterations"): 500, ("render", "consistency_check"): False,
        ("cluster", "method"): "vote", ("segment", "max_views"): None,
    }  # fmt: skip
    assert isinstance(overrides[("fit", "iterations")], int)
    assert tiny.parse("tiny") == ("tiny", {})


def test_parse_lists_and_nested_mappings_keep_their_commas(tiny):
    _, overrides = tiny.parse("tiny~segment.levels=[1, 4.5, 16],group.learned={rounds: 2, steps_per_round: 5}")
    assert overrides == {("segment", "levels"): [1, 4.5, 16], ("group", "learned"): {"rounds": 2, "steps_per_round": 5}}


def test_a_nested_key_is_set_through_its_mapping_not_a_dotted_name(tiny):
    """``group.learned={rounds: 2}`` sets the nested key; ``group.learned.rounds=2`` names no config key."""
    assert tiny.stage_config("tiny~group.learned={rounds: 2}", "group")["learned"] == {"rounds": 2}
    with pytest.raises(ValueError, match=r"unknown config key group\.learned\.rounds"):
        tiny.parse("tiny~group.learned.rounds=2")


def test_quoted_strings_stay_strings(tiny):
    _, overrides = tiny.parse("tiny~segment.sam_checkpoint=\"0.5\",evaluate.clutter_class='a,b'")
    assert overrides == {("segment", "sam_checkpoint"): "0.5", ("evaluate", "clutter_class"): "a,b"}


@pytest.mark.parametrize(
    "overrides",
    [
        {("cluster", "scale_gate"): 0.3, ("project", "num_views"): 8},
        {("render", "consistency_check"): False, ("cluster", "method"): "vote"},
        {("segment", "levels"): [1.0, 4.0], ("group", "learned"): {"rounds": 2, "steps_per_round": 5}},
        {("segment", "sam_checkpoint"): "0.5", ("evaluate", "clutter_class"): "true"},
        {("evaluate", "clutter_class"): "a,b"}, {("segment", "max_views"): None}, {("baseline", "seed"): 3},
    ],
)
def test_variant_names_round_trip(tiny, overrides):
    name = variant_name("tiny", overrides)
    assert tiny.parse(name) == ("tiny", overrides)
    assert variant_name(*tiny.parse(name)) == name


def test_variant_name_is_canonical_stage_order_then_key():
    name = variant_name("tiny", {("baseline", "seed"): 1, ("cluster", "seed"): 2, ("cluster", "scale_gate"): 0.3,
                                 ("project", "num_views"): 8})  # fmt: skip
    assert name == "tiny~project.num_views=8,cluster.scale_gate=0.3,cluster.seed=2,baseline.seed=1"
    assert variant_name("tiny", {}) == "tiny"


def test_plain_strings_are_written_bare_others_quoted():
    assert format_value("vote") == "vote" and format_value("surround") == "surround"
    assert format_value("0.5") == '"0.5"' and format_value("true") == '"true"' and format_value("a,b") == '"a,b"'
    assert format_value(False) == "false" and format_value(None) == "null" and format_value([1, 2]) == "[1, 2]"


@pytest.mark.parametrize(
    "ds, message",
    [
        ("nope~cluster.seed=1", r"unknown dataset 'nope'; declared: \['tiny'\]"),
        ("tiny~clusterx", r"'clusterx' is not <stage>\.<key>=<value> with a known stage"),
        ("tiny~cluster.seed", r"'cluster\.seed' is not <stage>\.<key>=<value>"),
        ("tiny~ingest.root=x", r"'ingest\.root=x' is not <stage>\.<key>=<value> with a known stage"),
        ("tiny~cluster.no_such_key=1", r"'tiny~cluster\.no_such_key=1': unknown config key cluster\.no_such_key"),
        ("tiny~cluster.scale_gate=abc", r"invalid config cluster\.scale_gate: 'abc' is not of type 'number'"),
        ("tiny~segment.levels=[1, x]", r"invalid config segment\.levels\[1\]: 'x' is not of type 'number'"),
        ("tiny~segment.levels=[1, 2", r"unclosed '\]'"),
        ("tiny~segment.levels=1, 2]", r"unbalanced '\]'"),
        ("tiny~cluster.method=\"vote", r"unclosed '\"'"),
        ("tiny~cluster.scale_gate=: x: y", r"cluster\.scale_gate: ': x: y' is no YAML value"),
        ("tiny~fit.consistency_check=false", r"config key fit\.consistency_check moved to render\.consistency_check"),
    ],
)
def test_bad_variants_name_the_variant_and_the_key(tiny, ds, message):
    with pytest.raises(ValueError, match=message):
        tiny.parse(ds)


def test_split_keeps_empty_items_out():
    assert split_overrides("x", "a=1,,b=[1,2],") == ["a=1", "b=[1,2]"]


# ------------------------------------------------------------------ merged sections


def test_dataset_overrides_merge_into_nested_sections_and_variants_win(tiny):
    group = tiny.stage_config("tiny", "group")
    assert group["learned"]["steps_per_round"] == 20  # tiny's override
    assert group["learned"]["rounds"] == tiny.config["group"]["learned"]["rounds"]  # the config's, kept by the merge
    assert tiny.stage_config("tiny", "cluster")["min_cluster_size"] == 10
    assert tiny.stage_config("tiny~cluster.min_cluster_size=5", "cluster")["min_cluster_size"] == 5
    assert tiny.stage_config("tiny~cluster.min_cluster_size=5", "fit") == tiny.stage_config("tiny", "fit")
    assert tiny.config["cluster"]["min_cluster_size"] != 10  # the merge copies, the config is untouched


def test_number_of_classes_comes_from_the_dataset_unless_set():
    own = {**TINY, "classes": ["floor", "wall", "other"]}
    variants = make_variants(datasets={"tiny": TINY, "own": own})
    assert variants.stage_config("tiny", "group")["num_classes"] == len(S3DIS_CLASSES)
    assert variants.stage_config("own", "baseline")["num_classes"] == 3
    assert variants.class_names("own~cluster.seed=1") == ["floor", "wall", "other"]
    assert variants.stage_config("own~group.num_classes=7", "group")["num_classes"] == 7
    overridden = {**own, "overrides": {"group": {"num_classes": 5}}}
    assert make_variants(datasets={"own": overridden}).stage_config("own", "group")["num_classes"] == 5
    explicit = make_variants({"group": {"num_classes": 4}}, datasets={"own": own})
    assert explicit.stage_config("own", "group")["num_classes"] == 4
    assert explicit.stage_config("own", "baseline")["num_classes"] == 3


def test_learned_grouping_params_reach_only_the_stages_that_learn(tiny):
    assert "learned" in tiny.stage_config("tiny", "group")  # group.method: learned, the default
    assert "learned" not in tiny.stage_config("tiny~group.method=descriptors", "group")
    assert "learned" not in tiny.stage_config("tiny", "baseline")  # baseline.grouping: descriptors
    learned_baseline = tiny.stage_config("tiny~baseline.grouping=learned", "baseline")
    assert learned_baseline["learned"] == tiny.stage_config("tiny", "group")["learned"]
    own = tiny.stage_config("tiny~baseline.grouping=learned,baseline.learned={rounds: 1}", "baseline")
    assert own["learned"] == {"rounds": 1}


def test_dataset_root_takes_the_config_strings():
    settings = {"format": "ply", "classes": "s3dis", "root": "{scannet_root}/mine"}
    variants = make_variants({"scannet_root": "/data/scans"}, datasets={"mine": settings})
    assert variants.dataset("mine~cluster.seed=2")["root"] == "/data/scans/mine"


@pytest.mark.parametrize(
    "name, settings, message",
    [
        ("a~b", {}, r"dataset name 'a~b': '~' and '/' are reserved"),
        ("bad", {"overrides": {"clusters": {"seed": 1}}}, r"dataset bad: overrides name unknown stage 'clusters'"),
        ("bad", {"overrides": {"cluster": {"min_cluster_size": -3}}},
         r"dataset bad overrides: invalid config cluster\.min_cluster_size"),
        ("bad", {"overrides": {"fit": {"consistency_window": 3}}}, r"fit\.consistency_window moved to render"),
    ],
)  # fmt: skip
def test_bad_dataset_declarations_name_the_key(name, settings, message):
    with pytest.raises(ValueError, match=message):
        make_variants(datasets={name: {**TINY, **settings}})


# ------------------------------------------------------------------ which stages a variant touches


def test_a_variant_reuses_the_directories_upstream_of_what_it_changes(tiny):
    ds = "tiny~cluster.scale_gate=0.3"
    assert {stage: tiny.stage_dir(ds, stage) for stage in ("ingest", "partition", "fit", "distill", "align")} == {
        stage: "results/tiny" for stage in ("ingest", "partition", "fit", "distill", "align")
    }
    for stage in ("cluster", "transfer", "group", "evaluate"):
        assert tiny.stage_dir(ds, stage) == f"results/{ds}"
    assert tiny.stage_dir(ds, "baseline") == "results/tiny"


def test_a_render_variant_reuses_the_fit_and_keeps_only_upstream_overrides(tiny):
    ds = "tiny~render.consistency_check=false,cluster.seed=3"
    assert tiny.stage_dir(ds, "fit") == "results/tiny"
    assert tiny.stage_dir(ds, "segment") == tiny.stage_dir(ds, "align") == "results/tiny~render.consistency_check=false"
    assert tiny.stage_dir(ds, "transfer") == f"results/{ds}"
    # a variant spelt in another order lands in the canonical directory
    assert tiny.stage_dir("tiny~cluster.seed=3,render.consistency_check=false", "group") == f"results/{ds}"


def test_the_baseline_is_a_side_stage_reached_by_group_learned_only_when_it_learns(tiny):
    assert tiny.stage_dir("tiny~baseline.seed=2,cluster.seed=1", "baseline") == "results/tiny~baseline.seed=2"
    assert tiny.stage_dir("tiny~baseline.seed=2", "group") == "results/tiny"
    assert tiny.stage_dir("tiny~group.learned={rounds: 2}", "baseline") == "results/tiny"
    learned = "tiny~group.learned={rounds: 2},baseline.grouping=learned"
    assert tiny.stage_dir(learned, "baseline") == 'results/tiny~group.learned={"rounds": 2},baseline.grouping=learned'


def test_the_projection_path_keeps_only_the_overrides_of_its_own_stages(tiny):
    ds = "tiny~render.consistency_check=false,segment.levels=[1.0],cluster.method=vote,group.seed=4"
    assert tiny.projection_dir(ds, "segment") == "results/tiny~segment.levels=[1.0]"
    assert tiny.projection_dir(ds, "group") == "results/tiny~segment.levels=[1.0],group.seed=4"


def test_upstream_stages_follow_the_graph():
    assert stages.upstream_stages("align") == {"align", "render", "fit", "project", "partition"}
    assert stages.upstream_stages("cluster") >= {"distill", "vote", "segment"}
    assert "align" not in stages.upstream_stages("cluster")


def test_every_stage_section_of_the_schema_is_a_variant_stage():
    sections = yaml.safe_load((SCHEMAS / "config.schema.yaml").read_text())["properties"]
    with_keys = {name for name, section in sections.items() if "properties" in section}
    # figures and viewer: sections of the report pages, no stage of the method
    assert with_keys - {"datasets", "figures", "viewer"} == set(stages.VARIANT_STAGES)
    assert stages.STAGE_ORDER[0] == "ingest" and set(stages.PROJECTION_CHAIN) <= set(stages.VARIANT_STAGES)


def test_class_sets_are_those_the_dataset_schema_names():
    schema = yaml.safe_load((SCHEMAS / "dataset.schema.yaml").read_text())
    names = [option["enum"] for option in schema["properties"]["classes"]["oneOf"] if "enum" in option]
    assert names == [list(CLASS_SETS)]


# ------------------------------------------------------------------ sweeps and the ablation


def sweep(variants: Variants, spec: dict, ds: str = "tiny") -> list[dict]:
    sweeps.check_spec(spec, SWEEP_SCHEMA, "test.yaml")
    return sweeps.sweep_rows(variants, ds, spec, "test.yaml")


def test_grid_crosses_the_value_lists(tiny):
    rows = sweep(tiny, {"parameters": {"cluster.scale_gate": [0.2, 0.3], "project.num_views": [8, 16, 24]}})
    assert [r["values"] for r in rows] == [
        {"cluster.scale_gate": g, "project.num_views": v} for g in (0.2, 0.3) for v in (8, 16, 24)
    ]
    assert rows[0]["label"] == rows[0]["setting"] == "cluster.scale_gate=0.2, project.num_views=8"
    # tiny's own num_views is 16: that override is dropped, so the row reuses the plain run's upstream
    assert rows[1]["ds"] == "tiny~cluster.scale_gate=0.2"
    assert rows[0]["ds"] == "tiny~project.num_views=8,cluster.scale_gate=0.2"


def test_zip_pairs_the_value_lists_and_a_scalar_is_one_value(tiny):
    spec = {"mode": "zip", "parameters": {"project.elevation_step_deg": [0.1, 0.3], "fit.seed": [1, 2]}}
    rows = sweep(tiny, spec)
    assert [r["values"] for r in rows] == [
        {"project.elevation_step_deg": 0.1, "fit.seed": 1}, {"project.elevation_step_deg": 0.3, "fit.seed": 2},
    ]  # fmt: skip
    assert rows[0]["setting"] == "project.elevation_step_deg=0.1" and rows[0]["label"].endswith("fit.seed=1")
    assert [r["values"] for r in sweep(tiny, {"parameters": {"cluster.seed": 4}})] == [{"cluster.seed": 4}]


def test_zip_refuses_lists_of_different_lengths(tiny):
    spec = {"mode": "zip", "parameters": {"cluster.seed": [1, 2], "fit.seed": [1, 2, 3]}}
    with pytest.raises(ValueError, match=r"test\.yaml: mode zip needs value lists of one length, got \[2, 3\]"):
        sweep(tiny, spec)


def test_seed_rows_are_repeats_of_one_setting(tiny):
    spec, path = sweeps.load_spec("config/sweeps/seeds.yaml", REPO, SWEEP_SCHEMA)
    rows = sweeps.sweep_rows(tiny, "tiny", spec, str(path))
    assert [r["label"] for r in rows] == [
        f"seed={s} (fit, distill, cluster, align, group, baseline)" for s in (0, 1, 2)
    ]
    assert {r["setting"] for r in rows} == {""}
    assert rows[0]["ds"] == "tiny"  # seed 0 is every stage's default: the plain run
    assert rows[1]["ds"] == "tiny~fit.seed=1,distill.seed=1,cluster.seed=1,align.seed=1,group.seed=1,baseline.seed=1"


def test_sweep_rows_of_a_variant_add_to_its_overrides(tiny):
    rows = sweep(tiny, {"parameters": {"cluster.seed": [0, 1]}}, ds="tiny~cluster.scale_gate=0.3")
    assert [r["ds"] for r in rows] == ["tiny~cluster.scale_gate=0.3", "tiny~cluster.scale_gate=0.3,cluster.seed=1"]


@pytest.mark.parametrize("path", sorted((REPO / "config" / "sweeps").glob("*.yaml")), ids=lambda p: p.stem)
def test_every_shipped_sweep_validates_and_expands(tiny, path):
    spec, found = sweeps.load_spec(f"config/sweeps/{path.name}", REPO, SWEEP_SCHEMA)
    rows = sweeps.sweep_rows(tiny, "tiny", spec, str(found))
    assert rows and all(tiny.parse(r["ds"])[0] == "tiny" for r in rows)


@pytest.mark.parametrize(
    "text, message",
    [
        ("parameters: {cluster.seed: [1]}\nmodes: zip\n", r"Additional properties are not allowed \('modes'"),
        ("mode: diagonal\nparameters: {cluster.seed: [1]}\n", r"mode: 'diagonal' is not one of \['grid', 'zip'\]"),
        ("baseline: yes please\nparameters: {cluster.seed: [1]}\n", r"baseline: 'yes please' is not of type"),
        ("description: none\n", r"'parameters' is a required property"),
        ("parameters: {}\n", r"parameters: \{\} should be non-empty"),
        ("parameters: {cluster.seed: []}\n", r"parameters\.cluster\.seed: \[\] "),
        ("parameters: {cluster.seeds: [1]}\n", r"unknown parameter 'cluster\.seeds' \(expected <stage>\.<key>"),
        ("parameters: {ingest.root: [a]}\n", r"unknown parameter 'ingest\.root'"),
    ],
)
def test_a_bad_sweep_file_is_refused_naming_the_file_and_the_key(tiny, tmp_path, monkeypatch, text, message):
    monkeypatch.chdir(tmp_path)  # the file is looked up in the working directory first
    (tmp_path / "config" / "sweeps").mkdir(parents=True)
    (tmp_path / "config" / "sweeps" / "bad.yaml").write_text(text)
    with pytest.raises(ValueError, match=r"config/sweeps/bad\.yaml: .*" + message):
        spec, path = sweeps.load_spec("config/sweeps/bad.yaml", REPO, SWEEP_SCHEMA)
        sweeps.sweep_rows(tiny, "tiny", spec, str(path))


def test_a_missing_sweep_file_is_named(tmp_path):
    with pytest.raises(ValueError, match=r"config/sweeps/nothing\.yaml: file not found"):
        sweeps.load_spec("config/sweeps/nothing.yaml", tmp_path, SWEEP_SCHEMA)


def test_the_shipped_ablation_has_its_rows_and_columns(tiny):
    spec, path = sweeps.load_spec("config/ablation.yaml", REPO, ABLATION_SCHEMA)
    rows = sweeps.ablation_rows(tiny, "tiny", spec, str(path))
    assert [r["label"] for r in rows][-1] == "+ multi-view consistency (PointGS)"
    assert rows[-1]["metrics"] == "results/tiny/miou.json"  # no override: the plain run
    projection = rows[0]
    assert projection["metrics"] == "results/tiny~render.consistency_check=false/projection/miou.json"
    # render, cluster and align are no part of the projection-only path: '' in its row
    assert projection["values"] == {"path": "projection", "render.consistency_check": "", "cluster.method": "",
                                    "align.enabled": ""}  # fmt: skip
    assert rows[1]["values"] == {"path": "gaussians", "render.consistency_check": False, "cluster.method": "vote",
                                 "align.enabled": False}  # fmt: skip
    assert rows[-1]["values"]["cluster.method"] == tiny.stage_config("tiny", "cluster")["method"]


@pytest.mark.parametrize(
    "text, message",
    [
        ("rows: []\n", r"rows: \[\] should be non-empty"),
        ("rows: [{overrides: {}}]\n", r"rows\[0\]: 'label' is a required property"),
        ("rows: [{label: a, path: sideways}]\n", r"rows\[0\]\.path: 'sideways' is not one of"),
        ("rows: [{label: a, overide: {}}]\n", r"rows\[0\]: Additional properties are not allowed \('overide'"),
        ("rows: [{label: a, overrides: {fit.iters: 3}}]\n", r"unknown parameter 'fit\.iters'"),
    ],
)
def test_a_bad_ablation_file_is_refused_naming_the_file_and_the_key(tiny, tmp_path, monkeypatch, text, message):
    monkeypatch.chdir(tmp_path)  # the file is looked up in the working directory first (the shipped one is in REPO)
    (tmp_path / "config").mkdir()
    (tmp_path / "config" / "ablation.yaml").write_text(text)
    with pytest.raises(ValueError, match=r"config/ablation\.yaml: .*" + message):
        spec, path = sweeps.load_spec("config/ablation.yaml", REPO, ABLATION_SCHEMA)
        sweeps.ablation_rows(tiny, "tiny", spec, str(path))

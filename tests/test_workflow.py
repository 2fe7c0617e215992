"""The Snakemake workflow: config validation, the DAG, variants, partial reruns, and the tiny end-to-end run."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from helpers import REPO, load_script, planned_rules, rule_memory_mb, run_snakemake

from pointgs_stages.pipeline import stages


# stage section -> "module:Class" of its config dataclass: the stage records' (pointgs_stages.pipeline.stages)
STAGE_CONFIGS = stages.CONFIG_CLASSES


def snakemake(workdir: Path, *args: str, check: bool = True, timeout: int = 900):
    return run_snakemake(workdir, *args, check=check, timeout=timeout)


# ------------------------------------------------------------------ config


def _schema():
    with open(REPO / "workflow" / "schemas" / "config.schema.yaml") as fh:
        return yaml.safe_load(fh)


def test_every_stage_section_has_its_dataclass_here():
    """Every stage section of the schema has its stage record's dataclass: each section a variant may override
    (pointgs_stages.pipeline.stages), figures and the viewer."""
    sections = {name for name, prop in _schema()["properties"].items() if "properties" in prop}
    assert sections == set(STAGE_CONFIGS)
    assert set(STAGE_CONFIGS) == set(stages.VARIANT_STAGES) | {"figures", "viewer"}


@pytest.mark.parametrize("section", sorted(STAGE_CONFIGS))
def test_schema_defaults_match_stage_dataclasses(section):
    """The schema's defaults and keys are the stage dataclass's: one source of truth, checked."""
    cls = stages.config_class(section)
    cls_name = cls.__name__
    schema = _schema()["properties"][section]
    assert schema.get("additionalProperties") is False, f"{section}: unknown keys must be refused"
    fields = {f.name: f for f in dataclasses.fields(cls)}
    assert set(schema["properties"]) == set(fields), f"{section}: schema keys differ from {cls_name}"
    defaults = dataclasses.asdict(cls())
    for name, prop in schema["properties"].items():
        assert "default" in prop, f"{section}.{name} has no default in the schema"
        expected = json.loads(json.dumps(defaults[name]))  # tuples -> lists
        assert prop["default"] == expected, f"{section}.{name}: schema {prop['default']!r} != dataclass {expected!r}"
        assert prop.get("description"), f"{section}.{name} is undocumented in the schema"


def test_config_yaml_only_sets_known_keys():
    with open(REPO / "config" / "config.yaml") as fh:
        cfg = yaml.safe_load(fh)
    schema = _schema()
    for key, value in cfg.items():
        assert key in schema["properties"], key
        if isinstance(value, dict) and key in STAGE_CONFIGS:
            assert set(value) <= set(schema["properties"][key]["properties"]), key


def test_bad_config_key_fails_before_any_job(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("cluster:\n  scale_gatee: 0.3\n")
    proc = snakemake(tmp_path, "-n", "results/tiny/miou.json", "--configfile", str(bad), check=False)
    assert proc.returncode != 0
    assert "scale_gatee" in proc.stdout + proc.stderr


def test_bad_config_type_names_the_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("fit:\n  iterations: many\n")
    proc = snakemake(tmp_path, "-n", "results/tiny/miou.json", "--configfile", str(bad), check=False)
    assert proc.returncode != 0
    assert "iterations" in proc.stdout + proc.stderr


def test_bad_dataset_override_names_the_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("datasets:\n  tiny:\n    overrides:\n      cluster: {min_cluster_size: -3}\n")
    proc = snakemake(tmp_path, "-n", "results/tiny/miou.json", "--configfile", str(bad), check=False)
    assert proc.returncode != 0
    assert "min_cluster_size" in proc.stdout + proc.stderr


@pytest.mark.parametrize("where", ["config", "variant"])
def test_moved_key_names_where_it_went(tmp_path, where):
    """fit.consistency_check moved to the render stage: an older config or variant is told where."""
    if where == "config":
        old = tmp_path / "old.yaml"
        old.write_text("fit:\n  consistency_check: false\n")
        proc = snakemake(tmp_path, "-n", "results/tiny/miou.json", "--configfile", str(old), check=False)
    else:
        proc = snakemake(tmp_path, "-n", "results/tiny~fit.consistency_check=false/miou.json", check=False)
    assert proc.returncode != 0
    assert "config key fit.consistency_check moved to render.consistency_check" in proc.stdout + proc.stderr


def test_unknown_variant_key_is_refused(tmp_path):
    proc = snakemake(tmp_path, "-n", "results/tiny~cluster.no_such_key=1/miou.json", check=False)
    assert proc.returncode != 0
    assert "cluster.no_such_key" in proc.stdout + proc.stderr


# ------------------------------------------------------------------ DAG


def _rules_by_file() -> dict[str, set[str]]:
    """workflow/rules/<file>.smk -> the rules (and checkpoints) it defines; "Snakefile" for the top-level file."""
    files = {"Snakefile": REPO / "Snakefile"}
    files.update((path.stem, path) for path in sorted((REPO / "workflow" / "rules").glob("*.smk")))
    pattern = re.compile(r"^(?:rule|checkpoint) (\w+):", re.M)
    return {name: set(pattern.findall(path.read_text())) for name, path in files.items()}


def test_each_stage_has_its_rule_file():
    """One rule file per stage, named for it (workflow/rules/<stage>.smk holds rule <stage>), and the Snakefile only
    includes the rule files and declares the default target. partition is project.smk's (the projection's cameras
    follow the parts); vote is no rule of its own (cluster.method=vote runs it in the cluster rule)."""
    from pointgs_stages.pipeline.stages import STAGE_ORDER

    rules = _rules_by_file()
    assert rules.pop("Snakefile") == {"all"}
    assert "partition" in rules["project"] and "cluster" in rules["cluster"]
    for stage in STAGE_ORDER:
        if stage not in ("partition", "vote"):
            assert stage in rules.get(stage, set()), f"rule {stage} is not in workflow/rules/{stage}.smk"
    names = [rule for defined in rules.values() for rule in defined]
    assert len(names) == len(set(names))
    included = re.findall(r'^include: "workflow/rules/(\w+)\.smk"$', (REPO / "Snakefile").read_text(), re.M)
    assert included[0] == "common" and sorted(included) == sorted(rules)


def test_dry_run_plans_the_whole_dag(tmp_path):
    proc = snakemake(tmp_path, "-n", "results/tiny/miou.json", "results/tiny/baseline/miou.json")
    rules = planned_rules(proc)
    # the per-part jobs are planned once the partitions checkpoint has run
    for rule in ("synthesize", "ingest", "partition", "baseline", "evaluate_baseline", "group", "evaluate"):
        assert rule in rules, (rule, rules)


def test_dry_run_s3dis_needs_its_root(tmp_path):
    proc = snakemake(tmp_path, "-n", "results/s3dis_area5/miou.json", "--config", "s3dis_root=/nonexistent/s3dis",
                     check=False)  # fmt: skip
    assert proc.returncode != 0
    assert "/nonexistent/s3dis" in proc.stdout + proc.stderr


def _fake_roots(tmp_path: Path) -> list[str]:
    """Folders that scene discovery accepts for scannet_val and s3dis_area5 (a dry run reads no file)."""
    scan = tmp_path / "scannet" / "scans" / "scene0011_00"
    scan.mkdir(parents=True)
    (scan / "scene0011_00_vh_clean_2.ply").touch()
    (tmp_path / "scannet" / "scannetv2_val.txt").write_text("scene0011_00\n")
    room = tmp_path / "s3dis" / "Area_5" / "office_1" / "Annotations"
    room.mkdir(parents=True)
    (room / "wall_1.txt").touch()
    return [f"scannet_root={tmp_path / 'scannet'}", f"s3dis_root={tmp_path / 's3dis'}"]


def planned_num_classes(proc: subprocess.CompletedProcess) -> dict[tuple[str, str], int]:
    """(stage, dataset) -> the num_classes in the params of its planned group / baseline job (dry run with -p)."""
    found = {}
    pattern = r"pointgs_stages\.(group|baseline) .*?--classes results/(\S+?)/(?:baseline/)?classes\.h5.*?\"num_classes\": (\d+)"
    for stage, ds, k in re.findall(pattern, proc.stdout + proc.stderr):
        found[(stage, ds)] = int(k)
    return found


def test_dry_run_k_comes_from_the_dataset(tmp_path):
    """K is the dataset's class count (ScanNet 20, S3DIS 13): the schema's default 13 must not shadow it."""
    targets = [f"results/{ds}/{m}miou.json" for ds in ("scannet_val", "s3dis_area5") for m in ("", "baseline/")]
    proc = snakemake(tmp_path, "-n", "-p", *targets, "--config", *_fake_roots(tmp_path))
    assert planned_num_classes(proc) == {
        ("group", "scannet_val"): 20, ("baseline", "scannet_val"): 20,
        ("group", "s3dis_area5"): 13, ("baseline", "s3dis_area5"): 13,
    }  # fmt: skip


def test_dry_run_explicit_k_wins(tmp_path):
    """A dataset override or a variant that sets K explicitly beats the class count."""
    extra = tmp_path / "k.yaml"
    extra.write_text("datasets:\n  scannet_val:\n    overrides:\n      baseline: {num_classes: 30}\n")
    targets = ["results/scannet_val~group.num_classes=25/miou.json", "results/scannet_val/baseline/miou.json"]
    proc = snakemake(tmp_path, "-n", "-p", *targets, "--configfile", str(extra), "--config", *_fake_roots(tmp_path))
    found = planned_num_classes(proc)
    assert found[("group", "scannet_val~group.num_classes=25")] == 25
    assert found[("baseline", "scannet_val")] == 30


def planned_params(proc: subprocess.CompletedProcess, stage: str) -> dict[str, dict]:
    """dataset (variant) -> the --config JSON of its planned `stage` job (group or baseline; dry run with -p)."""
    found = {}
    pattern = rf"pointgs_stages\.{stage} .*?--classes results/(\S+?)/(?:baseline/)?classes\.h5.*?--config '(.*?)'"
    for ds, params in re.findall(pattern, proc.stdout + proc.stderr):
        found[ds] = json.loads(params)
    return found


def test_dry_run_learned_grouping_params_reach_only_the_stages_that_learn(tmp_path):
    """group.learned is in the group job's params only with method learned, and the baseline's learned grouping
    is the group stage's unless baseline.learned is set; a descriptors baseline does not see it."""
    targets = ["results/tiny/miou.json", "results/tiny~group.method=descriptors/miou.json",
               "results/tiny~baseline.grouping=learned/baseline/miou.json", "results/tiny/baseline/miou.json"]
    extra = tmp_path / "learned.yaml"
    extra.write_text("group:\n  learned: {rounds: 2}\n")
    proc = snakemake(tmp_path, "-n", "-p", *targets, "--configfile", str(extra))
    group_params, baseline_params = planned_params(proc, "group"), planned_params(proc, "baseline")
    assert group_params["tiny"]["method"] == "learned"  # the default
    assert group_params["tiny"]["learned"]["rounds"] == 2
    assert "learned" not in group_params["tiny~group.method=descriptors"]
    assert baseline_params["tiny~baseline.grouping=learned"]["learned"]["rounds"] == 2
    assert "learned" not in baseline_params["tiny"]


@pytest.mark.shared
def test_dry_run_scannet_sample_plans_its_four_scans(tmp_path, shared_data):
    targets = ["results/scannet_sample/miou.json", "results/scannet_sample/baseline/miou.json"]
    proc = snakemake(tmp_path, "-n", "-p", *targets, "--config", f"scannet_sample_root={shared_data / 'scannet_sample'}")
    assert planned_rules(proc)["ingest"] == 4
    assert planned_num_classes(proc) == {("group", "scannet_sample"): 20, ("baseline", "scannet_sample"): 20}


@pytest.mark.shared
def test_dry_run_scannet_rooms_plans_its_ten_rooms(tmp_path, shared_data):
    """The README's main ScanNet row: the ten distinct rooms of rooms.txt, one scan each, K = 20."""
    rooms = (shared_data / "scannet_sample" / "rooms.txt").read_text().split()
    targets = ["results/scannet_rooms/miou.json", "results/scannet_rooms/baseline/miou.json"]
    proc = snakemake(tmp_path, "-n", "-p", *targets, "--config", f"scannet_sample_root={shared_data / 'scannet_sample'}")
    assert len(rooms) == len(set(rooms)) == 10
    assert planned_rules(proc)["ingest"] == 10
    assert planned_num_classes(proc) == {("group", "scannet_rooms"): 20, ("baseline", "scannet_rooms"): 20}


def test_dry_run_seed_sweeps_reuse_what_they_may(tmp_path):
    """seeds_group reruns only group and evaluate per extra seed; the whole-pipeline sweep refits."""
    group_only = planned_rules(snakemake(tmp_path, "-n", "results/tiny/sweeps/seeds_group.tsv"))
    assert group_only["group"] == 3 and group_only["evaluate"] == 3 and group_only["transfer"] == 1
    assert "baseline" not in group_only
    whole = planned_rules(snakemake(tmp_path, "-n", "results/tiny/sweeps/seeds.tsv"))
    # three seeds of both methods: three transfers (fit onwards is per seed), one ingest, three baselines
    assert whole["transfer"] == 3 and whole["baseline"] == 3 and whole["evaluate_baseline"] == 3
    assert whole["ingest"] == 1 and whole["sweep"] == 1


def _two_rooms(tmp_path: Path) -> Path:
    """A config file declaring `two_rooms`: the tiny dataset's budgets, two tiny rooms of 3000 points (seed 0: 4.27 and
    4.51 m long), cut at 4.4 m, so that the first room is only halved (2 parts) and the second cut in two pieces,
    each halved (4 parts)."""
    tiny = yaml.safe_load((REPO / "config" / "datasets" / "tiny.yaml").read_text())["tiny"]
    tiny["synthetic"].update(rooms=2, points_per_room=3000)
    tiny["overrides"]["partition"] = {"mode": "auto", "max_length_m": 4.4, "min_piece_m": 2.0, "max_piece_m": 4.4}
    path = tmp_path / "two_rooms.yaml"
    path.write_text(yaml.safe_dump({"datasets": {"two_rooms": tiny}}))
    return path


def test_partitions_checkpoint_plans_every_rooms_own_parts(tmp_path):
    """One partitions checkpoint per dataset: once it has run, the per-part jobs of every room are planned from that
    room's parts.h5: several parts for a room too long for one piece, one part per room for the `none` variant
    (a room that needs no cut); the rooms' partitions are not replanned."""
    import h5py

    config = _two_rooms(tmp_path)
    uncut = "two_rooms~partition.mode=none"
    cold = planned_rules(snakemake(tmp_path, "-n", f"--configfile={config}", "results/two_rooms/miou.json"))
    # before the checkpoint has run: the rooms' partitions and the one checkpoint, no per-part job yet
    assert cold["ingest"] == 2 and cold["partition"] == 2 and cold["partitions"] == 1, cold
    assert "project" not in cold and "align" not in cold, cold
    proc = snakemake(tmp_path, "-j2", f"--configfile={config}", "results/two_rooms/partitions.done",
                     f"results/{uncut}/partitions.done")  # fmt: skip
    # the variant reuses the base dataset's points (ingest once per room) and cuts its own partitions
    assert planned_rules(proc) == {"synthesize": 1, "ingest": 2, "partition": 4, "partitions": 2}, planned_rules(proc)
    counts = {}
    for ds in ("two_rooms", uncut):
        for parts in sorted((tmp_path / "results" / ds).glob("*/parts.h5")):
            with h5py.File(parts, "r") as fh:
                counts.setdefault(ds, []).append(len(json.loads(fh.attrs["parts"])))
    assert counts == {"two_rooms": [2, 4], uncut: [1, 1]}, counts
    for ds, parts in (("two_rooms", 6), (uncut, 2)):
        warm = planned_rules(snakemake(tmp_path, "-n", f"--configfile={config}", f"results/{ds}/miou.json"))
        assert not {"synthesize", "ingest", "partition", "partitions"} & set(warm), (ds, warm)
        assert warm["project"] == warm["fit"] == warm["align"] == parts and warm["transfer"] == 2, (ds, warm)


@pytest.mark.shared
def test_dry_run_shared_s3dis_room(tmp_path, shared_data):
    proc = snakemake(tmp_path, "-n", "results/s3dis_area5/baseline/miou.json", "--config",
                     f"s3dis_root={shared_data / 's3dis_sample'}")  # fmt: skip
    assert planned_rules(proc)["ingest"] == 1


# ------------------------------------------------------------------ end to end


@pytest.mark.slow
def test_end_to_end_tiny(tiny_run):
    for method in ("", "baseline/"):
        metrics = json.loads((tiny_run / f"results/tiny/{method}miou.json").read_text())
        for key in ("miou", "oacc", "macc"):
            assert 0.0 <= metrics[key] <= 100.0
        assert metrics["num_classes"] == 13
        assert (tiny_run / f"results/tiny/{method}confusion.png").stat().st_size > 0
    scene_dirs = [p for p in (tiny_run / "results/tiny").iterdir() if p.is_dir() and p.name.startswith("Area_")]
    assert scene_dirs
    for scene in scene_dirs:
        for name in ("points.h5", "gt.h5", "parts.h5", "point_labels.h5", "segmented.ply", "gaussians_labelled.ply"):
            assert (scene / name).is_file(), name
        parts = [p for p in scene.iterdir() if p.is_dir() and re.fullmatch(r"p\d+", p.name)]
        assert parts
        for part in parts:
            for name in ("views.h5", "gaussians.ply", "fit.json", "renders.h5", "masks.h5", "features.h5",
                         "gaussian_labels.h5", "alignment.json", "aligned.h5"):  # fmt: skip
                assert (part / name).is_file(), (part, name)
    # every rule wrote its benchmark and log
    assert list((tiny_run / "benchmarks/tiny").rglob("*.tsv"))
    assert list((tiny_run / "logs/tiny").rglob("*.log"))
    # and bench/dag.py reads each job's process CPU and peak RSS off its log's last line (not snakemake's samples)
    bench_dag = load_script("bench/dag.py")
    measured = bench_dag.job_benchmarks(tiny_run, "tiny")
    assert {"fit", "distill", "group", "evaluate"} <= {rule for rule, _, _ in measured}
    for rule, path, row in measured:
        if path.name == "figures.tsv":  # the figures.done collector is a shell echo, no stage process
            assert row["sampled"]
            continue
        assert not row["sampled"] and row["cpu"] > 0 and row["peak"] > 10, path
        # what the rule asks for (MEM_MB: about twice the peaks measured) holds twice this job's peak
        budget = rule_memory_mb()["figures_scene" if rule == "figures" else rule]
        assert 2 * row["peak"] * 1.048576 <= budget, (path, row["peak"], budget)  # MiB against MB
    # nothing half-written is left behind
    assert not list((tiny_run / "results").rglob("*.tmp"))
    # and a second run has nothing to do
    proc = snakemake(tiny_run, "-n", "results/tiny/miou.json", "results/tiny/baseline/miou.json")
    assert planned_rules(proc) == {}


def _h5_datasets(path: Path) -> dict:
    import h5py
    import numpy as np

    out = {}
    with h5py.File(path, "r") as fh:
        fh.visititems(lambda name, item: out.__setitem__(name, np.asarray(item[()])) if isinstance(item, h5py.Dataset) else None)
    return out


@pytest.mark.slow
def test_rerun_from_scratch_is_identical(tiny_run, tmp_path):
    """Same commit, config and machine: a second run from scratch gives the same artifacts and the same metrics
    (every HDF5 dataset equal, PLYs byte-identical; only the timing attributes differ)."""
    import numpy as np

    run_snakemake(tmp_path, "-j2", "results/tiny/miou.json", "results/tiny/baseline/miou.json")
    first, second = tiny_run / "results/tiny", tmp_path / "results/tiny"
    for method in ("", "baseline/"):
        a = json.loads((first / f"{method}miou.json").read_text())
        b = json.loads((second / f"{method}miou.json").read_text())
        assert a == b, method
    compared = 0
    # the fresh run holds exactly the two targets' artifacts; other tests may add more (figures) to tiny_run
    for other in sorted(second.rglob("*")):
        path = first / other.relative_to(second)
        if path.suffix == ".ply":
            assert path.read_bytes() == other.read_bytes(), path
        elif path.suffix == ".h5":
            left, right = _h5_datasets(path), _h5_datasets(other)
            assert left.keys() == right.keys(), path
            for name in left:
                np.testing.assert_array_equal(left[name], right[name], err_msg=f"{path}:{name}")
        else:
            continue
        compared += 1
    assert compared >= 10


@pytest.mark.slow
def test_cluster_parameter_change_reruns_cluster_onwards_only(tiny_run):
    override = tiny_run / "cluster_override.yaml"
    override.write_text("cluster:\n  scale_gate: 0.3\n")
    proc = snakemake(tiny_run, "-n", "results/tiny/miou.json", "--configfile", str(override))
    rules = planned_rules(proc)
    assert set(rules) == {"cluster", "transfer", "group", "evaluate"}, rules  # align reads the Gaussians only


@pytest.mark.slow
def test_fit_parameter_change_never_reruns_ingest_or_project(tiny_run):
    override = tiny_run / "fit_override.yaml"
    override.write_text("datasets:\n  tiny:\n    overrides:\n      fit: {iterations: 121}\n")
    proc = snakemake(tiny_run, "-n", "results/tiny/miou.json", "--configfile", str(override))
    rules = planned_rules(proc)
    assert "fit" in rules and "evaluate" in rules
    assert not {"synthesize", "ingest", "partition", "project", "baseline"} & set(rules), rules


@pytest.mark.slow
def test_module_edit_reruns_its_stage(tiny_run, tmp_path):
    """Editing a stage's library module (not a rule file) reruns that stage: its source hash is a param."""
    from pointgs_stages import provenance

    before = provenance.module_hash("cluster")
    copy = tmp_path / "pkg"
    shutil.copytree(REPO / "src" / "pointgs_stages", copy / "pointgs_stages")
    (copy / "pointgs_stages" / "cluster.py").write_text(
        (copy / "pointgs_stages" / "cluster.py").read_text() + "\n# an edit\n"
    )
    code = (
        "import sys; sys.path.insert(0, %r); from pointgs_stages import provenance; "
        "print(provenance.module_hash('cluster'), provenance.module_hash('fit'))" % str(copy)
    )
    after_cluster, after_fit = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                              check=True).stdout.split()  # fmt: skip
    assert after_cluster != before
    assert after_fit == provenance.module_hash("fit")


@pytest.mark.slow
def test_variant_reuses_upstream_artifacts(tiny_run):
    proc = snakemake(tiny_run, "-n", "results/tiny~cluster.scale_gate=0.3/miou.json")
    rules = planned_rules(proc)
    assert set(rules) == {"cluster", "transfer", "group", "evaluate"}, rules  # align reads the Gaussians only

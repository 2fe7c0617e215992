# Input functions, config handling and path helpers shared by every rule file.
#
# Variants. A dataset directory name may carry parameter overrides after a "~", e.g.
#     results/demo~cluster.scale_gate=0.3,cluster.min_cluster_size=5/miou.json
# Every stage reads its params from `stage_config(ds, stage)`, which applies the dataset's own `overrides` and then the
# variant's. Each artifact is looked up in the *canonical* directory of its stage: the base dataset plus only those
# overrides that touch that stage or a stage upstream of it (STAGE_INPUTS). So a variant of `cluster` reuses the base
# dataset's views, Gaussians, renders, masks, features and alignments, and computes only cluster -> transfer ->
# group -> evaluate. Sweeps and ablations (workflow/rules/sweep.smk) are lists of such variants.

import copy
import glob
import json
import os
import shlex
import sys
from pathlib import Path

import h5py
import yaml
from snakemake.utils import validate

from pointgs_stages.provenance import module_hash

# libyaml's loader where PyYAML has it: the same documents, ~5x faster to read than the pure-Python one
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

# How often Snakemake samples a benchmarked job. It samples every 0.5 s for a job's first 15 s, then every 30 s
# (snakemake.benchmark's BENCHMARK_INTERVAL_SHORT and BENCHMARK_INTERVAL; no option sets them, snakemake issue
# #851). Each sample reads /proc/<pid>/smaps_rollup of every process of the job. For a job that has loaded torch
# that costs ~12 ms of CPU, paid in Snakemake's own process on the cores the jobs share. On the ScanNet sample it
# came to ~15 of Snakemake's ~29 CPU-s, against ~710 CPU-s for all the jobs. Every stage's log ends with the
# process's exact CPU-s and peak RSS (pointgs_stages.cli.DONE_LINE; bench/dag.py reads those). So the benchmark files
# keep their exact wall time `s`, and their sampled columns are taken every BENCHMARK_SAMPLE_S seconds.
BENCHMARK_SAMPLE_S = 5.0


def _sample_benchmarks_every(seconds):
    import snakemake.benchmark as smk_benchmark

    if hasattr(smk_benchmark, "BENCHMARK_INTERVAL_SHORT"):
        smk_benchmark.BENCHMARK_INTERVAL_SHORT = max(smk_benchmark.BENCHMARK_INTERVAL_SHORT, seconds)


_sample_benchmarks_every(BENCHMARK_SAMPLE_S)

# The stages in data-flow order, each with the stages its artifacts are computed from (direct inputs; the rest
# follows transitively). The order is that of a variant's overrides in its directory name. An override
# of a stage's section affects that stage and every stage downstream of it here, and nothing else: align reads the
# Gaussians that render kept (after the consistency check), not the clusters, so a variant of segment, distill or
# cluster (or of their seeds) reuses the alignment, and a variant of render (the check off) reuses the fit.
# `vote` (direct mask voting, cluster.method=vote) feeds cluster: its parameters change the labels.
STAGE_INPUTS = {
    "partition": [], "project": ["partition"], "fit": ["project"], "render": ["fit"], "segment": ["render"],
    "distill": ["segment"], "vote": ["segment"], "cluster": ["distill", "vote"], "align": ["render"],
    "transfer": ["align", "cluster"], "group": ["transfer"], "evaluate": ["group"],
}  # fmt: skip
STAGE_ORDER = list(STAGE_INPUTS)


def upstream_stages(stage):
    """`stage` and every stage whose artifacts it is computed from, directly or not."""
    found, todo = set(), [stage]
    while todo:
        current = todo.pop()
        if current not in found:
            found.add(current)
            todo.extend(STAGE_INPUTS[current])
    return found


# Sections that form no part of the PointGS chain: baseline depends on ingest only.
SIDE_STAGES = ["baseline"]
CLASS_SETS = {
    "s3dis": [
        "ceiling", "floor", "wall", "beam", "column", "window", "door", "table", "chair", "sofa", "bookcase", "board",
        "clutter",
    ],
    "scannet20": [
        "wall", "floor", "cabinet", "bed", "chair", "sofa", "table", "door", "window", "bookshelf", "picture",
        "counter", "desk", "curtain", "refrigerator", "shower-curtain", "toilet", "sink", "bathtub", "otherfurniture",
    ],
}

WORKFLOW_ROOT = Path(workflow.basedir) / "workflow"


def _deep_merge(base, extra):
    out = copy.deepcopy(base)
    for key, value in (extra or {}).items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _load_dataset_files():
    """Declared datasets: config/datasets/*.yaml, each holding `name: {...}`; --config/--configfile entries win."""
    declared = {}
    folder = Path(config.get("datasets_dir", "config/datasets"))
    if not folder.is_absolute() and not folder.is_dir():
        folder = WORKFLOW_ROOT.parent / folder  # relative to the repository when run with -d elsewhere
    for path in sorted(glob.glob(str(folder / "*.yaml"))):
        with open(path) as fh:
            content = yaml.load(fh, Loader=_YAML_LOADER) or {}
        if not isinstance(content, dict):
            raise ValueError(f"{path}: expected a mapping of dataset name -> settings")
        declared.update(content)
    for name, settings in (config.get("datasets") or {}).items():
        declared[name] = _deep_merge(declared.get(name, {}), settings or {})
    config["datasets"] = declared


_load_dataset_files()

# Keys that moved to another section: named in the error, so an older config fails with where the key went.
MOVED_KEYS = {
    # the multi-view consistency check runs on the render stage's pass over every view (pointgs_stages.render)
    ("fit", "consistency_check"): "render", ("fit", "consistency_window"): "render",
    ("fit", "consistency_min_contrib"): "render",
}  # fmt: skip


def check_moved(section, key, where):
    if (section, key) in MOVED_KEYS:
        raise ValueError(f"{where}: config key {section}.{key} moved to {MOVED_KEYS[section, key]}.{key}")


for _section, _values in config.items():
    for _key in _values if isinstance(_values, dict) and _section != "datasets" else ():
        check_moved(_section, _key, "config")
# The stage keys the user's config really sets (config.yaml, --configfile, --config), taken before validation fills
# in the schema's defaults: a key that a dataset decides (DATASET_DECIDED) must not be shadowed by a schema default.
EXPLICIT_KEYS = {
    (section, key)
    for section, values in config.items()
    if isinstance(values, dict) and section != "datasets"
    for key in values
}
validate(config, str(WORKFLOW_ROOT / "schemas" / "config.schema.yaml"))
with open(WORKFLOW_ROOT / "schemas" / "config.schema.yaml") as _fh:
    _SECTION_SCHEMAS = yaml.load(_fh, Loader=_YAML_LOADER)["properties"]


def check_section(stage, section, where):
    """Validates a (merged) stage section against the schema, so bad overrides fail before any job runs."""
    import jsonschema

    try:
        jsonschema.validate(section, _SECTION_SCHEMAS[stage])
    except jsonschema.ValidationError as exc:
        key = ".".join(str(k) for k in exc.absolute_path)
        raise ValueError(f"{where}: invalid config {stage}{'.' + key if key else ''}: {exc.message}") from None


for _name, _settings in config["datasets"].items():
    validate(_settings, str(WORKFLOW_ROOT / "schemas" / "dataset.schema.yaml"))
    if "~" in _name or "/" in _name:
        raise ValueError(f"dataset name {_name!r}: '~' and '/' are reserved (variants, paths)")
    for _stage, _section in (_settings.get("overrides") or {}).items():
        if _stage not in _SECTION_SCHEMAS or _stage in ("datasets",):
            raise ValueError(f"dataset {_name}: overrides name unknown stage {_stage!r}")
        for _key in _section or {}:
            check_moved(_stage, _key, f"dataset {_name} overrides")
        check_section(_stage, {**config[_stage], **_section}, f"dataset {_name} overrides")


def parse_variant(ds):
    """'demo~cluster.scale_gate=0.3,fit.iterations=500' -> ('demo', {('cluster', 'scale_gate'): 0.3, ...})."""
    base, _, spec = ds.partition("~")
    if base not in config["datasets"]:
        raise ValueError(f"unknown dataset {base!r}; declared: {sorted(config['datasets'])}")
    overrides = {}
    for item in filter(None, spec.split(",")):
        key, sep, value = item.partition("=")
        section, _, name = key.partition(".")
        if not sep or not name or (section not in STAGE_ORDER and section not in SIDE_STAGES):
            raise ValueError(f"variant {ds!r}: {item!r} is not <stage>.<key>=<value> with a known stage")
        if name not in _SECTION_SCHEMAS[section]["properties"]:
            check_moved(section, name, f"variant {ds!r}")
            raise ValueError(f"variant {ds!r}: unknown config key {section}.{name}")
        overrides[(section, name)] = yaml.safe_load(value)
        check_section(section, {**config[section], name: overrides[(section, name)]}, f"variant {ds!r}")
    return base, overrides


def variant_name(base, overrides):
    """Canonical directory name of a variant: overrides sorted by stage order, then key."""
    if not overrides:
        return base
    order = {s: i for i, s in enumerate(STAGE_ORDER + SIDE_STAGES)}
    items = sorted(overrides.items(), key=lambda kv: (order[kv[0][0]], kv[0][1]))
    return base + "~" + ",".join(f"{s}.{k}={json.dumps(v) if not isinstance(v, str) else v}" for (s, k), v in items)


def stage_dir(ds, stage):
    """The directory holding `stage`'s artifacts for dataset (variant) `ds`: results/<canonical name>."""
    base, overrides = parse_variant(ds)
    if stage == "ingest":
        return f"results/{base}"
    if stage in SIDE_STAGES:
        kept = {k: v for k, v in overrides.items() if k[0] == stage}
        if stage == "baseline" and stage_config(ds, "baseline").get("grouping") == "learned":
            # the baseline's learned grouping takes group.learned: a variant of it is a variant of the baseline
            kept.update({k: v for k, v in overrides.items() if k == ("group", "learned")})
    else:
        upstream = upstream_stages(stage)
        kept = {k: v for k, v in overrides.items() if k[0] in upstream}
    return f"results/{variant_name(base, kept)}"


def dataset(ds):
    """The settings of the base dataset of `ds`, with its root resolved."""
    base, _ = parse_variant(ds)
    settings = dict(config["datasets"][base])
    if "root" in settings:
        settings["root"] = settings["root"].format(**{k: v for k, v in config.items() if isinstance(v, str)})
    return settings


def class_names(ds):
    classes = dataset(ds).get("classes", "s3dis")
    return CLASS_SETS[classes] if isinstance(classes, str) else list(classes)


# Stage keys whose value the dataset decides: (stage, key) -> value for a dataset variant. They take the schema's
# default only in direct calls of a stage; in the workflow the dataset's value wins unless the config, the dataset's
# overrides or a variant set the key explicitly.
DATASET_DECIDED = {
    ("group", "num_classes"): lambda ds: len(class_names(ds)),
    ("baseline", "num_classes"): lambda ds: len(class_names(ds)),
}


def _merged_section(ds, stage):
    """`stage`'s section for `ds`: defaults <- dataset-decided values <- the config's explicit keys <- dataset
    overrides <- variant overrides; with the dataset's and the variant's overrides of it."""
    dataset_overrides = dataset(ds).get("overrides", {}).get(stage, {})
    variant_overrides = {key: value for (s, key), value in parse_variant(ds)[1].items() if s == stage}
    section = _deep_merge(config.get(stage, {}), dataset_overrides)
    for (s, key), value_of in DATASET_DECIDED.items():
        explicit = (s, key) in EXPLICIT_KEYS or key in dataset_overrides or key in variant_overrides
        if s == stage and not explicit:
            section[key] = value_of(ds)
    section.update(variant_overrides)
    return section, dataset_overrides, variant_overrides


def stage_config(ds, stage):
    """The config section of `stage` for dataset variant `ds` (:func:`_merged_section`), holding the learned
    grouping's parameters only where the stage uses them (:func:`_grouping_params`)."""
    return _grouping_params(ds, stage, *_merged_section(ds, stage))


# The stages whose grouping of segments into classes may be the learned one: (stage, key naming the method).
GROUPING_METHOD = {"group": "method", "baseline": "grouping"}


def _grouping_params(ds, stage, section, dataset_overrides, variant_overrides):
    """The learned grouping's parameters reach a stage's params only where that stage uses them, so editing
    group.learned reruns neither a descriptors grouping nor a baseline that does not learn; the baseline's learned
    grouping is the group stage's (group.learned, as merged for `ds`) unless baseline.learned itself is set."""
    if stage not in GROUPING_METHOD:
        return section
    if section.get(GROUPING_METHOD[stage], "descriptors") != "learned":
        section.pop("learned", None)
    elif stage == "baseline":
        explicit = ("baseline", "learned") in EXPLICIT_KEYS or "learned" in dataset_overrides or "learned" in variant_overrides
        if not explicit:
            section["learned"] = _merged_section(ds, "group")[0]["learned"]
    return section


def stage_json(ds, stage, **extra):
    return json.dumps({**stage_config(ds, stage), **extra}, sort_keys=True)


def code(stage):
    """Hash of a stage module and the package modules it imports: editing them reruns the stage."""
    return module_hash(stage)


# ---------------------------------------------------------------- scenes


_SCENES = {}


def scenes(ds):
    """Scene ids of a dataset, discovered from its root (only when a target of that dataset is asked for)."""
    base, _ = parse_variant(ds)
    if base not in _SCENES:
        settings = dataset(base)
        if settings["format"] == "synthetic":
            from pointgs_stages.datasets.synthetic.generate import scene_ids

            synthetic = settings.get("synthetic", {})
            _SCENES[base] = scene_ids(synthetic.get("rooms"), synthetic.get("preset", "default"))
        else:
            from pointgs_stages.datasets import discover_scenes

            spec = settings.get("scenes", "*")
            if isinstance(spec, str):
                spec = spec.format(**{k: v for k, v in config.items() if isinstance(v, str)})
            _SCENES[base] = discover_scenes(settings["format"], settings["root"], spec)
    return _SCENES[base]


def external_gaussians(ds, sc):
    """Path of a 3D-GS scene trained elsewhere for this scene, or None (then project/fit run)."""
    return (dataset(ds).get("gaussians_ply") or {}).get(sc)


def ingest_source(ds):
    """Where ingest reads a dataset from: the generated folder for synthetic datasets, else its root."""
    settings = dataset(ds)
    base, _ = parse_variant(ds)
    if settings["format"] == "synthetic":
        return f"results/{base}/source"
    return settings["root"]


# ---------------------------------------------------------------- per-stage artifact paths


def scene_path(ds, stage, sc, name):
    return f"{stage_dir(ds, stage)}/{sc}/{name}"


def part_path(ds, stage, sc, p, name):
    return f"{stage_dir(ds, stage)}/{sc}/{p}/{name}"


def parts(ds, sc):
    """Part names of a scene, read from the partition checkpoint's output."""
    path = checkpoints.partition.get(ds=stage_dir(ds, "partition").split("/", 1)[1], sc=sc).output.parts
    with h5py.File(path, "r") as fh:
        return [p["name"] for p in json.loads(fh.attrs["parts"])]


def fitted_gaussians_ply(ds, sc, p):
    """The Gaussians the render stage reads: the fit's, or those trained elsewhere for the scene."""
    external = external_gaussians(ds, sc)
    return external if external else part_path(ds, "fit", sc, p, "gaussians_fit.ply")


def gaussians_ply(ds, sc, p):
    """The Gaussians every stage after render reads: those its renders show (after the consistency check)."""
    return part_path(ds, "render", sc, p, "gaussians.ply")


def log_path(rule, per_part=False):
    return f"logs/{{ds}}/{rule}/{{sc}}/{{p}}.log" if per_part else f"logs/{{ds}}/{rule}/{{sc}}.log"


def bench_path(rule, per_part=False):
    return f"benchmarks/{{ds}}/{rule}/{{sc}}/{{p}}.tsv" if per_part else f"benchmarks/{{ds}}/{rule}/{{sc}}.tsv"


# The interpreter running Snakemake runs the stages too: no reliance on which `python` comes first on PATH.
PY = f"{shlex.quote(sys.executable)} -m pointgs_stages"

# Threads of every per-part and per-scene job (project, fit, render, segment, distill, cluster, align, transfer):
# one, so that `-j2` runs two parts side by side and no job's serial phase leaves a core idle (a cold demo run kept
# both cores busy 96 % of its wall time, bench/dag.py). Two such jobs slow each other about 1.4x through the
# shared cache, about what one job loses on two threads (distill: 1.47x faster on two than on one), so the gain
# is in the serial phases. `--set-threads <rule>=2` for a dataset of one single-part scene.
PART_THREADS = 1

# Scheduling priority of a rule's jobs: about the CPU-s on its longest path to the dataset's metrics (per-job CPU-s
# of the demo's cold run: fit 48, render 13, segment 10, distill 44, cluster 8, align 6, transfer 3, group 20 on two
# threads, 44 s wall), so that with 2 cores the long per-part chains start first (longest path first). Without it
# Snakemake started the ScanNet sample's last fit after other parts' distills, and its whole chain (fit, render,
# segment, distill, cluster) ran alone at the end: 130 s of the 650 s run with one job on the machine.
PRIORITY = {
    "project": 180, "fit": 175, "render": 125, "segment": 112, "distill": 102, "cluster": 58, "align": 56,
    "transfer": 50, "group": 47, "baseline": 18, "evaluate": 3, "evaluate_baseline": 3,
}  # fmt: skip

# Memory a job asks for, in MB (the `mem_mb` resource: Slurm's --mem; locally only with `--resources mem_mb=N`),
# times the attempt, so that a retry after running out asks for twice as much (the Slurm profile retries once).
# About twice the largest peak RSS the stages' logs state in cold runs of the demo and the ScanNet sample: project
# 447, fit 781, render 656, segment 321, distill 957, cluster 215, align 465, transfer 335, group 1002 MiB (three
# scans), and at the sizes of the benches: distill 970 MiB at 100k Gaussians (bench/distill.py, fit's max_gaussians),
# align and transfer 1,190 MiB for 1M points and 300k Gaussians in one process (bench/align.py). The Gaussian
# stages (fit, render, segment, distill, cluster) are bounded by fit's caps on the Gaussians and by the views'
# count and size; project, align and transfer grow with a part's or a scene's raw points, and ingest, partition
# and the dataset-level rules with data sizes no run here measured, so they keep wider budgets. A CUDA process
# holds more host memory: the Slurm profile's set-resources asks for more for the GPU jobs.
MEM_MB = {
    "synthesize": 2000, "ingest": 4000, "partition": 4000, "project": 2000, "fit": 2000, "render": 2000,
    "segment": 1000, "mask_diagnostics": 4000, "distill": 2500, "cluster": 1000, "align": 2000, "transfer": 4000,
    "group": 8000, "baseline": 8000, "evaluate": 4000, "evaluate_baseline": 4000, "figures_scene": 4000,
    "metrics_table": 1000, "figures": 500, "sweep": 1000, "seed_spread": 500, "ablation": 1000,
    "segment_views": 1000, "project_labels": 4000, "group_projection": 8000, "evaluate_projection": 4000,
}  # fmt: skip


def memory_mb(rule):
    """The `mem_mb` resource of a rule's jobs: MEM_MB[rule] on the first attempt, twice that on a retry."""
    base = MEM_MB[rule]
    return lambda wildcards, attempt: base * attempt


def cli_flags(files, names):
    """' --name PATH [PATH ...]' for each of `names` present in a job's input or output (a params function's value).

    For rules whose input names depend on the config or on the partition checkpoint: a shell: command cannot name
    absent inputs, and run: is no way out, because Snakemake runs a run: job in a child process that re-parses the
    job's wildcards split at commas, which variant names (`demo~a.b=1,c.d=2`) contain.
    """
    out = []
    for name in names:
        if name not in files.keys():
            continue
        paths = getattr(files, name)
        paths = [paths] if isinstance(paths, str) else list(paths)
        out.append(f"--{name.replace('_', '-')} " + " ".join(shlex.quote(str(p)) for p in paths))
    return " ".join(out)


_CUDA = None


def gpu_resource(ds, stage):
    """1 when the stage will run its GPU backend here (so `--resources gpu=1` serialises GPU jobs), else 0.

    On a cluster whose submit host has no GPU, the slurm profile asks for GPUs through set-resources instead.
    """
    global _CUDA
    backend = stage_config(ds, stage).get("backend", "auto")
    if backend == "gsplat":
        return 1
    if backend != "auto":
        return 0
    if _CUDA is None:
        import importlib.util

        # `auto` picks gsplat only where gsplat is installed (splat.gsplat_available): without it, no torch import
        # (~2.5 s in each snakemake process that plans a fit, render or distill job)
        if importlib.util.find_spec("gsplat") is None:
            _CUDA = False
        else:
            import torch

            _CUDA = bool(torch.cuda.is_available())
    return int(_CUDA)

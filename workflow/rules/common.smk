# Input functions, config handling and path helpers shared by every rule file.
#
# Variants. A dataset directory name may carry parameter overrides after a "~", e.g.
#     results/demo~cluster.scale_gate=0.3,cluster.min_cluster_size=5/miou.json
# Every stage reads its params from `stage_config(ds, stage)`, which applies the dataset's own `overrides` and then the
# variant's, and each artifact is looked up in the canonical directory of its stage, `stage_dir(ds, stage)`: so a
# variant of `cluster` reuses the base dataset's views, Gaussians, renders, masks, features and alignments. The logic
# is pointgs_stages.pipeline (variants, sweeps; the stage graph in its `stages`); this file holds thin calls into it.
# Sweeps and ablations (workflow/rules/sweep.smk, ablation.smk) are lists of such variants.

import glob
import json
import os
import shlex
import sys
from pathlib import Path

import h5py
import yaml
from snakemake.logging import logger
from snakemake.utils import validate

# The numerics mode goes into the environment before anything imports the package (its __init__ applies it) and
# into every job's command (PY below), so each job pins its numeric libraries whatever the executor passes on.
os.environ["POINTGS_NUMERICS"] = str(config.get("numerics", "portable"))
from pointgs_stages import numerics

NUMERICS = numerics.check_mode(config.get("numerics", "portable"))
if numerics.STATE.reason:
    logger.warning(f"numerics: portable asked, running native: {numerics.STATE.reason}")

from pointgs_stages.datasets.scene import CLASS_SETS
from pointgs_stages.provenance import module_hash
from pointgs_stages.pipeline import snakemake_patches, stages
from pointgs_stages.pipeline.variants import Variants, check_moved, deep_merge, stage_keys

# libyaml's loader where PyYAML has it: the same documents, read faster than by the pure-Python one
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

# The workflow's patches of Snakemake (the benchmark sampling interval, one pending wake-up of the scheduler), each
# checked against the installed Snakemake first: pointgs_stages.pipeline.snakemake_patches says why each exists.
snakemake_patches.apply()

WORKFLOW_ROOT = Path(workflow.basedir) / "workflow"
SCHEMAS = WORKFLOW_ROOT / "schemas"
with open(SCHEMAS / "config.schema.yaml") as _fh:
    _CONFIG_SCHEMA = yaml.load(_fh, Loader=_YAML_LOADER)


def _load_dataset_files():
    """Declared datasets: config/datasets/*.yaml, each holding `name: {...}`; --config/--configfile entries win."""
    declared = {}
    # read before validation fills in the schema's defaults: the default is the schema's
    folder = Path(config.get("datasets_dir", _CONFIG_SCHEMA["properties"]["datasets_dir"]["default"]))
    if not folder.is_absolute() and not folder.is_dir():
        folder = WORKFLOW_ROOT.parent / folder  # relative to the repository when run with -d elsewhere
    for path in sorted(glob.glob(str(folder / "*.yaml"))):
        with open(path) as fh:
            content = yaml.load(fh, Loader=_YAML_LOADER) or {}
        if not isinstance(content, dict):
            raise ValueError(f"{path}: expected a mapping of dataset name -> settings")
        declared.update(content)
    for name, settings in (config.get("datasets") or {}).items():
        declared[name] = deep_merge(declared.get(name, {}), settings or {})
    config["datasets"] = declared


_load_dataset_files()
for _section, _key in stage_keys(config):
    check_moved(_section, _key, "config")
# The stage keys the user's config really sets (config.yaml, --configfile, --config), taken before validation fills
# in the schema's defaults: a key that a dataset decides must not be shadowed by a schema default.
_EXPLICIT_KEYS = set(stage_keys(config))
validate(config, str(SCHEMAS / "config.schema.yaml"))
# Variants, merged sections and stage directories: pointgs_stages.pipeline.variants (unit-tested there).
VARIANTS = Variants(config, _CONFIG_SCHEMA["properties"], _EXPLICIT_KEYS, CLASS_SETS)
for _name, _settings in config["datasets"].items():
    validate(_settings, str(SCHEMAS / "dataset.schema.yaml"))
    VARIANTS.check_dataset(_name, _settings)

parse_variant = VARIANTS.parse
stage_dir = VARIANTS.stage_dir
dataset = VARIANTS.dataset
class_names = VARIANTS.class_names
stage_config = VARIANTS.stage_config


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

            synthetic = settings.get("synthetic", {})  # the generator's own defaults where the dataset sets none
            _SCENES[base] = scene_ids(**{key: synthetic[key] for key in ("rooms", "preset") if key in synthetic})
        else:
            from pointgs_stages.datasets import discover_scenes

            spec = settings.get("scenes", "*")
            if isinstance(spec, str):
                spec = spec.format(**VARIANTS.string_settings())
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


_PART_NAMES = {}


def parts(ds, sc):
    """Part names of a scene, read from its parts.h5 once the dataset's partitions checkpoint has run."""
    checkpoints.partitions.get(ds=stage_dir(ds, "partition").split("/", 1)[1])
    path = scene_path(ds, "partition", sc, "parts.h5")
    key = (path, os.stat(path).st_mtime_ns)  # input functions ask again and again: each file read once
    if key not in _PART_NAMES:
        with h5py.File(path, "r") as fh:
            _PART_NAMES[key] = [p["name"] for p in json.loads(fh.attrs["parts"])]
    return _PART_NAMES[key]


def fitted_gaussians_ply(ds, sc, p):
    """The Gaussians the render stage reads: the fit's, or those trained elsewhere for the scene."""
    external = external_gaussians(ds, sc)
    return external if external else part_path(ds, "fit", sc, p, "gaussians_fit.ply")


def gaussians_ply(ds, sc, p):
    """The Gaussians every stage after render reads: those its renders show (after the consistency check)."""
    return part_path(ds, "render", sc, p, "gaussians.ply")


def gt_files(w):
    """Every scene's gt.h5: the rules that score classes, the figures and the viewer read it; no method stage does."""
    return [scene_path(w.ds, "ingest", sc, "gt.h5") for sc in scenes(w.ds)]


def log_path(rule, per_part=False):
    return f"logs/{{ds}}/{rule}/{{sc}}/{{p}}.log" if per_part else f"logs/{{ds}}/{rule}/{{sc}}.log"


def bench_path(rule, per_part=False):
    return f"benchmarks/{{ds}}/{rule}/{{sc}}/{{p}}.tsv" if per_part else f"benchmarks/{{ds}}/{rule}/{{sc}}.tsv"


# The interpreter running Snakemake runs the stages too: no reliance on which `python` comes first on PATH.
PY = f"POINTGS_NUMERICS={NUMERICS} {shlex.quote(sys.executable)} -m pointgs_stages"

# What each rule's jobs ask for (threads, priority, mem_mb, runtime) is its record in pointgs_stages.pipeline.stages,
# one per stage, with why each figure is what it is; the rule files read these tables, tests/test_stage_registry.py
# checks that every rule Snakemake loads asks for what its record says.
THREADS = stages.THREADS
PRIORITY = stages.PRIORITY
MEM_MB = stages.MEM_MB
RUNTIME = stages.RUNTIME


def memory_mb(rule):
    """The `mem_mb` resource of a rule's jobs: MEM_MB[rule] on the first attempt, twice that on a retry."""
    base = MEM_MB[rule]
    return lambda wildcards, attempt: base * attempt


def cli_flags(files, names):
    """' --name PATH [PATH ...]' for each of `names` present in a job's input or output (a params function's value).

    For rules whose input names depend on the config or on the partitions checkpoint: a shell: command cannot name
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
    backend = stage_config(ds, stage)["backend"]
    if backend == "gsplat":
        return 1
    if backend != "auto":
        return 0
    if _CUDA is None:
        import importlib.util

        # `auto` picks gsplat only where gsplat is installed (splat.gsplat_available): without it, no torch import
        # (a noticeable share of each snakemake process that plans a fit, render or distill job)
        if importlib.util.find_spec("gsplat") is None:
            _CUDA = False
        else:
            import torch

            _CUDA = bool(torch.cuda.is_available())
    return int(_CUDA)

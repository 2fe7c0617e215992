"""Sweeps and the ablation as rows of variants (:mod:`pointgs_stages.pipeline.variants`).

A sweep file (``config/sweeps/<name>.yaml``, checked against ``workflow/schemas/sweep.schema.yaml``) lists values
per parameter; ``mode: grid`` (the default) crosses the value lists, ``mode: zip`` pairs them. Rows that differ only
in ``*.seed`` keys share a ``setting`` and are repeats (the table and plot give their mean ± std). The ablation
(``config/ablation.yaml``, ``ablation.schema.yaml``) lists rows of overrides, each on the 3D-GS path or the
projection-only one. Each row is a variant of the dataset; an override equal to the dataset's own value is dropped,
so the row that repeats the default reuses the default run.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import jsonschema
import yaml

from pointgs_stages.pipeline.stages import PROJECTION_CHAIN
from pointgs_stages.pipeline.variants import Overrides, Variants, json_path


def load_spec(relpath: str, repo: Path, schema: dict) -> tuple[dict, Path]:
    """A sweep or ablation file and where it was found: ``relpath`` in the working directory, else in the
    repository (the workflow may run with -d elsewhere). Validated against ``schema``; an error names the file and
    the key."""
    path = Path(relpath)
    if not path.is_file():
        path = Path(repo) / relpath
    if not path.is_file():
        raise ValueError(f"{relpath}: file not found")
    with open(path) as fh:
        spec = yaml.safe_load(fh) or {}
    check_spec(spec, schema, str(path))
    return spec, path


def check_spec(spec: Any, schema: dict, where: str) -> None:
    try:
        jsonschema.validate(spec, schema)
    except jsonschema.ValidationError as exc:
        key = json_path(exc.absolute_path)
        raise ValueError(f"{where}: {key + ': ' if key else ''}{exc.message}") from None


def describe(overrides: Overrides) -> str:
    """A row's label: ``stage.key=value, ...``; seeds that all take one value read ``seed=N (stage, stage, ...)``."""
    seeds = {k: v for k, v in overrides.items() if k[1] == "seed"}
    others = [f"{s}.{k}={v}" for (s, k), v in overrides.items() if k != "seed"]
    if len(seeds) > 1 and len(set(seeds.values())) == 1:
        others.append(f"seed={next(iter(seeds.values()))} ({', '.join(s for s, _ in seeds)})")
    else:
        others += [f"{s}.seed={v}" for (s, _), v in seeds.items()]
    return ", ".join(others)


def sweep_rows(variants: Variants, ds: str, spec: dict, where: str) -> list[dict]:
    """Per row of a sweep (a file checked by :func:`load_spec`) its label, swept values, setting and variant name."""
    params = spec["parameters"]
    keys = [variants.split_key(k, where) for k in params]
    values = [v if isinstance(v, list) else [v] for v in params.values()]
    zipped = spec.get("mode", "grid") == "zip"
    if zipped and len({len(v) for v in values}) > 1:
        raise ValueError(f"{where}: mode zip needs value lists of one length, got {[len(v) for v in values]}")
    rows = []
    for combo in zip(*values) if zipped else itertools.product(*values):
        overrides = dict(zip(keys, combo))
        rows.append({
            "label": describe(overrides),
            "values": {f"{s}.{k}": v for (s, k), v in overrides.items()},
            "setting": describe({key: v for key, v in overrides.items() if key[1] != "seed"}),
            "ds": variants.variant_of(ds, overrides),
        })  # fmt: skip
    return rows


def ablation_rows(variants: Variants, ds: str, spec: dict, where: str) -> list[dict]:
    """Per row of the ablation (a file checked by :func:`load_spec`) its label, the metrics file, and one value per
    override key (the same columns for every row; '' where the key is no part of the row's path)."""
    parsed = []
    for row in spec["rows"]:
        overrides = {variants.split_key(k, where): v for k, v in (row.get("overrides") or {}).items()}
        parsed.append((row["label"], row.get("path", "gaussians"), overrides))
    keys = []
    for _, _, overrides in parsed:
        keys += [k for k in overrides if k not in keys]
    rows = []
    for label, kind, overrides in parsed:
        variant = variants.variant_of(ds, overrides)
        metrics = f"results/{variant}/{'projection/' if kind == 'projection' else ''}miou.json"
        values = {"path": kind}
        for section, name in keys:
            relevant = kind == "gaussians" or section in PROJECTION_CHAIN
            current = variants.stage_config(ds, section).get(name)
            values[f"{section}.{name}"] = overrides.get((section, name), current) if relevant else ""
        rows.append({"label": label, "values": values, "metrics": metrics})
    return rows

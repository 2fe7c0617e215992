"""Dataset variants: a dataset name with parameter overrides, and the config section each stage sees for it.

A dataset directory name may carry overrides after a ``~``::

    results/demo~cluster.scale_gate=0.3,cluster.min_cluster_size=5/miou.json

Each override is ``<stage>.<key>=<value>``; the value is YAML (``0.3``, ``true``, ``vote``, ``[1, 2]``,
``{rounds: 2}``), and commas inside brackets, braces or quotes do not separate overrides. A stage's section for a
variant is the config's, then the dataset's own ``overrides`` (merged key by key into nested mappings), then the
variant's (each replacing the key's whole value). Each artifact is looked up in the *canonical* directory of its
stage: the base dataset plus only those overrides that touch that stage or a stage upstream of it
(:data:`~pointgs_stages.pipeline.stages.STAGE_INPUTS`), overrides sorted by stage order, then key. So a variant of
``cluster`` reuses the base dataset's views, Gaussians, renders, masks, features and alignments.

Bad input fails while the workflow is planned, before any job runs, with a ``ValueError`` that names the variant
(or the dataset) and the key.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Iterable, Mapping
from typing import Any

import jsonschema
import yaml

from pointgs_stages.pipeline.stages import PROJECTION_CHAIN, SIDE_STAGES, VARIANT_STAGES, upstream_stages

#: Keys that moved to another section: named in the error, so an older config fails with where the key went.
MOVED_KEYS: dict[tuple[str, str], str] = {
    # the multi-view consistency check runs on the render stage's pass over every view (pointgs_stages.render)
    ("fit", "consistency_check"): "render", ("fit", "consistency_window"): "render",
    ("fit", "consistency_min_contrib"): "render",
}  # fmt: skip
#: The stages whose grouping of segments into classes may be the learned one: stage -> the key naming the method.
GROUPING_METHOD: dict[str, str] = {"group": "method", "baseline": "grouping"}

Overrides = dict[tuple[str, str], Any]


def deep_merge(base: Mapping, extra: Mapping | None) -> dict:
    """A copy of ``base`` with ``extra``'s keys; where both hold a mapping, merged key by key."""
    out = copy.deepcopy(dict(base))
    for key, value in (extra or {}).items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def check_moved(section: str, key: str, where: str) -> None:
    """Refuses a key that moved to another section, naming where it went."""
    if (section, key) in MOVED_KEYS:
        raise ValueError(f"{where}: config key {section}.{key} moved to {MOVED_KEYS[section, key]}.{key}")


def stage_keys(config: Mapping) -> Iterable[tuple[str, str]]:
    """(section, key) of every key the stage sections of ``config`` set (``datasets`` is no stage section)."""
    for section, values in config.items():
        if isinstance(values, dict) and section != "datasets":
            yield from ((section, key) for key in values)


def json_path(parts: Iterable) -> str:
    """``['rows', 2, 'path']`` -> ``rows[2].path``: where in a document a schema error is."""
    out = ""
    for part in parts:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def split_overrides(ds: str, spec: str) -> list[str]:
    """The items of a variant's override list: split at the commas outside brackets, braces and quotes."""
    items, current, closers, quote = [], "", [], None
    pairs = {"[": "]", "{": "}"}
    for char in spec:
        if quote:
            quote = None if char == quote else quote
        elif char in "\"'":
            quote = char
        elif char in pairs:
            closers.append(pairs[char])
        elif char in "]}":
            if not closers or closers.pop() != char:
                raise ValueError(f"variant {ds!r}: unbalanced {char!r} in {spec!r}")
        elif char == "," and not closers:
            items.append(current)
            current = ""
            continue
        current += char
    if quote or closers:
        raise ValueError(f"variant {ds!r}: unclosed {quote or closers[-1]!r} in {spec!r}")
    return [item for item in items + [current] if item]


def format_value(value: Any) -> str:
    """A value as written in a variant name: a string bare where YAML reads it back as that string, else JSON."""
    if isinstance(value, str) and not any(c in value for c in ",[]{}\"'"):
        try:
            if yaml.safe_load(value) == value:
                return value
        except yaml.YAMLError:
            pass
    return json.dumps(value)


def variant_name(base: str, overrides: Overrides) -> str:
    """Canonical directory name of a variant: overrides sorted by stage order, then key."""
    if not overrides:
        return base
    order = {s: i for i, s in enumerate(VARIANT_STAGES)}
    items = sorted(overrides.items(), key=lambda kv: (order[kv[0][0]], kv[0][1]))
    return base + "~" + ",".join(f"{s}.{k}={format_value(v)}" for (s, k), v in items)


class Variants:
    """The workflow's config, the stage sections' schemas and the datasets' class sets; answers per variant.

    Args:
        config: the workflow config after validation against ``config.schema.yaml`` (its defaults filled in), with
            ``datasets`` holding every declared dataset.
        section_schemas: the schema of each config section (``config.schema.yaml``'s ``properties``).
        explicit_keys: (section, key) of the stage keys the user's config sets, taken before validation filled in
            the schema's defaults (:func:`stage_keys`): a key that the dataset decides (:meth:`dataset_decided`)
            yields to these only.
        class_sets: class-set name -> class names (``pointgs_stages.datasets.scene.CLASS_SETS``).
    """

    def __init__(self, config: dict, section_schemas: Mapping, explicit_keys: Iterable, class_sets: Mapping):
        self.config = config
        self.schemas = section_schemas
        self.explicit_keys = set(explicit_keys)
        self.class_sets = class_sets
        self._parsed: dict[str, tuple[str, Overrides]] = {}

    # ------------------------------------------------------------ checks

    def check_section(self, stage: str, section: Mapping, where: str) -> None:
        """Validates a (merged) stage section against the schema, so bad overrides fail before any job runs."""
        try:
            jsonschema.validate(section, self.schemas[stage])
        except jsonschema.ValidationError as exc:
            key = json_path(exc.absolute_path)
            raise ValueError(f"{where}: invalid config {stage}{'.' + key if key else ''}: {exc.message}") from None

    def check_dataset(self, name: str, settings: Mapping) -> None:
        """A declared dataset's name and its ``overrides`` (each stage known, each merged section valid)."""
        if "~" in name or "/" in name:
            raise ValueError(f"dataset name {name!r}: '~' and '/' are reserved (variants, paths)")
        for stage, section in (settings.get("overrides") or {}).items():
            if stage not in self.schemas or stage in ("datasets",):
                raise ValueError(f"dataset {name}: overrides name unknown stage {stage!r}")
            for key in section or {}:
                check_moved(stage, key, f"dataset {name} overrides")
            self.check_section(stage, {**self.config[stage], **section}, f"dataset {name} overrides")

    def split_key(self, key: str, where: str) -> tuple[str, str]:
        """``'cluster.scale_gate'`` -> ``('cluster', 'scale_gate')``; refuses a key no variant may set."""
        section, _, name = key.partition(".")
        if section not in VARIANT_STAGES or name not in self.schemas[section]["properties"]:
            raise ValueError(f"{where}: unknown parameter {key!r} (expected <stage>.<key> of config.yaml)")
        return section, name

    # ------------------------------------------------------------ names and directories

    def parse(self, ds: str) -> tuple[str, Overrides]:
        """``'demo~cluster.scale_gate=0.3,fit.iterations=500'`` -> ``('demo', {('cluster', 'scale_gate'): 0.3,
        ('fit', 'iterations'): 500})``, each override checked against the schema."""
        if ds not in self._parsed:
            self._parsed[ds] = self._parse(ds)
        base, overrides = self._parsed[ds]
        return base, copy.deepcopy(overrides)

    def _parse(self, ds: str) -> tuple[str, Overrides]:
        base, _, spec = ds.partition("~")
        if base not in self.config["datasets"]:
            raise ValueError(f"unknown dataset {base!r}; declared: {sorted(self.config['datasets'])}")
        overrides = {}
        for item in split_overrides(ds, spec):
            key, sep, value = item.partition("=")
            section, _, name = key.partition(".")
            if not sep or not name or section not in VARIANT_STAGES:
                raise ValueError(f"variant {ds!r}: {item!r} is not <stage>.<key>=<value> with a known stage")
            if name not in self.schemas[section]["properties"]:
                check_moved(section, name, f"variant {ds!r}")
                raise ValueError(f"variant {ds!r}: unknown config key {section}.{name}")
            try:
                overrides[(section, name)] = yaml.safe_load(value)
            except yaml.YAMLError as exc:
                raise ValueError(f"variant {ds!r}: {key}: {value!r} is no YAML value ({exc.problem})") from None
            self.check_section(section, {**self.config[section], name: overrides[(section, name)]}, f"variant {ds!r}")
        return base, overrides

    def stage_dir(self, ds: str, stage: str) -> str:
        """The directory holding ``stage``'s artifacts for dataset (variant) ``ds``: results/<canonical name>."""
        base, overrides = self.parse(ds)
        if stage == "ingest":
            return f"results/{base}"
        if stage in SIDE_STAGES:
            kept = {k: v for k, v in overrides.items() if k[0] == stage}
            if stage == "baseline" and self.stage_config(ds, "baseline").get("grouping") == "learned":
                # the baseline's learned grouping takes group.learned: a variant of it is a variant of the baseline
                kept.update({k: v for k, v in overrides.items() if k == ("group", "learned")})
        else:
            upstream = upstream_stages(stage)
            kept = {k: v for k, v in overrides.items() if k[0] in upstream}
        return f"results/{variant_name(base, kept)}"

    def projection_dir(self, ds: str, stage: str) -> str:
        """The directory of ``stage``'s artifacts on the ablation's projection-only path: the base dataset plus the
        overrides of the stages of that path up to ``stage`` (fit, render, distill, cluster, align... do not touch
        it)."""
        base, overrides = self.parse(ds)
        allowed = PROJECTION_CHAIN[: PROJECTION_CHAIN.index(stage) + 1]
        return f"results/{variant_name(base, {k: v for k, v in overrides.items() if k[0] in allowed})}"

    def variant_of(self, ds: str, overrides: Overrides) -> str:
        """The variant name of ``ds`` with extra overrides; overrides equal to the base dataset's value are dropped,
        so the row that repeats the default reuses the default run."""
        base, current = self.parse(ds)
        merged = {**current, **overrides}
        effective = {k: value for k, value in merged.items() if value != self.stage_config(base, k[0]).get(k[1])}
        return variant_name(base, effective)

    # ------------------------------------------------------------ the dataset and the stage sections

    def dataset(self, ds: str) -> dict:
        """The settings of the base dataset of ``ds``, with its root resolved (``{s3dis_root}`` and the like)."""
        base, _ = self.parse(ds)
        settings = dict(self.config["datasets"][base])
        if "root" in settings:
            settings["root"] = settings["root"].format(**self.string_settings())
        return settings

    def string_settings(self) -> dict[str, str]:
        """The config's top-level string settings, which a dataset's ``root`` and ``scenes`` may name."""
        return {k: v for k, v in self.config.items() if isinstance(v, str)}

    def class_names(self, ds: str) -> list[str]:
        """The classes of the base dataset of ``ds``: a class set's (by name) or its own list."""
        classes = self.dataset(ds)["classes"]
        return list(self.class_sets[classes]) if isinstance(classes, str) else list(classes)

    def dataset_decided(self, ds: str) -> dict[tuple[str, str], Any]:
        """Stage keys whose value the dataset decides. They take the schema's default only in direct calls of a
        stage; in the workflow the dataset's value wins unless the config, the dataset's overrides or a variant
        set the key explicitly."""
        k = len(self.class_names(ds))
        return {("group", "num_classes"): k, ("baseline", "num_classes"): k}

    def _merged_section(self, ds: str, stage: str) -> tuple[dict, dict, dict]:
        """``stage``'s section for ``ds``: defaults <- dataset-decided values <- the config's explicit keys <-
        dataset overrides <- variant overrides; with the dataset's and the variant's overrides of it."""
        dataset_overrides = self.dataset(ds).get("overrides", {}).get(stage, {})
        variant_overrides = {key: value for (s, key), value in self.parse(ds)[1].items() if s == stage}
        section = deep_merge(self.config.get(stage, {}), dataset_overrides)
        for (s, key), value in self.dataset_decided(ds).items():
            explicit = (s, key) in self.explicit_keys or key in dataset_overrides or key in variant_overrides
            if s == stage and not explicit:
                section[key] = value
        section.update(variant_overrides)
        return section, dataset_overrides, variant_overrides

    def stage_config(self, ds: str, stage: str) -> dict:
        """The config section of ``stage`` for dataset variant ``ds``. The learned grouping's parameters reach a
        stage only where it uses them, so editing group.learned reruns neither a descriptors grouping nor a baseline
        that does not learn; the baseline's learned grouping is the group stage's (group.learned, as merged for
        ``ds``) unless baseline.learned itself is set."""
        section, dataset_overrides, variant_overrides = self._merged_section(ds, stage)
        if stage not in GROUPING_METHOD:
            return section
        if section[GROUPING_METHOD[stage]] != "learned":
            section.pop("learned", None)
        elif stage == "baseline":
            explicit = (
                ("baseline", "learned") in self.explicit_keys
                or "learned" in dataset_overrides
                or "learned" in variant_overrides
            )
            if not explicit:
                section["learned"] = self._merged_section(ds, "group")[0]["learned"]
        return section

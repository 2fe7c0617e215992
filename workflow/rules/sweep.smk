# Sweeps and ablations: lists of variants (see common.smk), each reusing every artifact upstream of what it changes.
#   snakemake -j2 results/demo/sweeps/scale_gate.tsv      # config/sweeps/scale_gate.yaml
#   snakemake -j2 results/demo/sweeps/seeds.tsv           # the whole pipeline over 3 seeds: mean ± std
#   snakemake -j2 results/demo/ablation.tsv               # config/ablation.yaml (paper Table 6)

import functools
import itertools


def _read_yaml(relpath):
    path = Path(relpath)
    if not path.is_file():
        path = WORKFLOW_ROOT.parent / relpath
    if not path.is_file():
        raise ValueError(f"{relpath}: file not found")
    with open(path) as fh:
        return yaml.safe_load(fh) or {}, path


def _split_key(key, where):
    section, _, name = key.partition(".")
    if section not in STAGE_ORDER + SIDE_STAGES or name not in _SECTION_SCHEMAS[section]["properties"]:
        raise ValueError(f"{where}: unknown parameter {key!r} (expected <stage>.<key> of config.yaml)")
    return section, name


def variant_of(ds, overrides):
    """The variant directory name of `ds` with extra overrides; overrides equal to the current value are dropped,
    so the row that repeats the default reuses the default run."""
    base, current = parse_variant(ds)
    merged = dict(current)
    for (section, name), value in overrides.items():
        merged[(section, name)] = value
    effective = {
        key: value
        for key, value in merged.items()
        if value != stage_config(base, key[0]).get(key[1])
    }
    return variant_name(base, effective)


def _describe(overrides):
    """A row's label: `stage.key=value, ...`; seeds that all take one value read `seed=N` (stage, stage, ...)."""
    seeds = {k: v for k, v in overrides.items() if k[1] == "seed"}
    others = [f"{s}.{k}={v}" for (s, k), v in overrides.items() if k != "seed"]
    if len(seeds) > 1 and len(set(seeds.values())) == 1:
        others.append(f"seed={next(iter(seeds.values()))} ({', '.join(s for s, _ in seeds)})")
    else:
        others += [f"{s}.seed={v}" for (s, _), v in seeds.items()]
    return ", ".join(others)


@functools.lru_cache(maxsize=None)
def sweep_rows(ds, name):
    """(spec, rows) of config/sweeps/<name>.yaml: per row its label, swept values, setting and variant name.

    A row's `setting` names its non-seed values: rows that differ only in `*.seed` keys share it and are repeats
    (the table and plot give their mean ± std). `mode: zip` pairs the value lists, the default `grid` crosses them
    (e.g. a parameter crossed with seeds). `baseline: true` also gathers each row's baseline metrics. Cached: the
    rule's input and params functions ask for it several times per job.
    """
    spec, path = _read_yaml(f"config/sweeps/{name}.yaml")
    params = spec.get("parameters") or {}
    if not params:
        raise ValueError(f"{path}: no parameters")
    unknown = set(spec) - {"description", "parameters", "mode", "baseline"}
    if unknown:
        raise ValueError(f"{path}: unknown key {sorted(unknown)[0]!r} (known: description, parameters, mode, baseline)")
    if spec.get("mode", "grid") not in ("grid", "zip"):
        raise ValueError(f"{path}: mode must be grid or zip, got {spec['mode']!r}")
    keys = [_split_key(k, str(path)) for k in params]
    values = [v if isinstance(v, list) else [v] for v in params.values()]
    if spec.get("mode", "grid") == "zip" and len({len(v) for v in values}) > 1:
        raise ValueError(f"{path}: mode zip needs value lists of one length, got {[len(v) for v in values]}")
    combos = zip(*values) if spec.get("mode", "grid") == "zip" else itertools.product(*values)
    rows = []
    for combo in combos:
        overrides = dict(zip(keys, combo))
        rows.append({
            "label": _describe(overrides),
            "values": {f"{s}.{k}": v for (s, k), v in overrides.items()},
            "setting": _describe({key: v for key, v in overrides.items() if key[1] != "seed"}),
            "ds": variant_of(ds, overrides),
        })  # fmt: skip
    return spec, rows


def sweep_inputs(w):
    spec, rows = sweep_rows(w.ds, w.name)
    files = {"metrics": [f"results/{row['ds']}/miou.json" for row in rows]}
    if spec.get("baseline"):
        files["baseline"] = [f"results/{row['ds']}/baseline/miou.json" for row in rows]
    return files


rule sweep:
    # seed_spread.tsv (below) is no sweep of its own: without the constraint the DAG would also try this rule for it
    # and print a file-not-found error for config/sweeps/seed_spread.yaml before picking seed_spread.
    wildcard_constraints:
        name=r"(?!seed_spread\.)[^/]+",
    input:
        unpack(sweep_inputs),
    output:
        table="results/{ds}/sweeps/{name}.tsv",
        plot=report(
            "results/{ds}/sweeps/{name}.png",
            category="Sweeps",
            subcategory="{ds}",
            caption="../report/sweep.rst",
            labels={"dataset": "{ds}", "sweep": "{name}"},
        ),
    params:
        cfg=lambda w: json.dumps(
            {
                "name": w.name,
                "description": sweep_rows(w.ds, w.name)[0].get("description", ""),
                "rows": [
                    {"label": r["label"], "values": r["values"], "setting": r["setting"]}
                    for r in sweep_rows(w.ds, w.name)[1]
                ],
            }
        ),
        files=lambda w, input: cli_flags(input, ["metrics", "baseline"]),
        code=code("report.sweep"),
    log:
        "logs/{ds}/sweep/{name}.log",
    benchmark:
        "benchmarks/{ds}/sweep/{name}.tsv"
    threads: 1
    resources:
        mem_mb=memory_mb("sweep"),
        runtime=5,
    shell:
        "{PY}.report.sweep {params.files} --table {output.table} --plot {output.plot} --config {params.cfg:q} --log {log}"


# The seed sweeps whose spreads the decomposition puts side by side: the whole pipeline, then one stage at a time.
SEED_SWEEPS = ["seeds", "seeds_fit", "seeds_distill", "seeds_cluster", "seeds_group"]


rule seed_spread:
    input:
        tables=expand("results/{{ds}}/sweeps/{name}.tsv", name=SEED_SWEEPS),
    output:
        spread="results/{ds}/sweeps/seed_spread.tsv",
    params:
        cfg=json.dumps({"names": SEED_SWEEPS}),
        code=code("report.sweep"),
    log:
        "logs/{ds}/sweep/seed_spread.log",
    benchmark:
        "benchmarks/{ds}/sweep/seed_spread.tsv"
    threads: 1
    resources:
        mem_mb=memory_mb("seed_spread"),
        runtime=5,
    shell:
        "{PY}.report.sweep spread --tables {input.tables} --spread {output.spread} --config {params.cfg:q} --log {log}"

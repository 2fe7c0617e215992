# Sweeps and ablations: lists of variants (see common.smk), each reusing every artifact upstream of what it changes.
#   snakemake -j2 results/demo/sweeps/scale_gate.tsv      # config/sweeps/scale_gate.yaml
#   snakemake -j2 results/demo/ablation.tsv               # config/ablation.yaml (paper Table 6)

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
        if value != _deep_merge(config[key[0]], dataset(base).get("overrides", {}).get(key[0], {})).get(key[1])
    }
    return variant_name(base, effective)


def sweep_rows(ds, name):
    spec, path = _read_yaml(f"config/sweeps/{name}.yaml")
    params = spec.get("parameters") or {}
    if not params:
        raise ValueError(f"{path}: no parameters")
    keys = [_split_key(k, str(path)) for k in params]
    values = [v if isinstance(v, list) else [v] for v in params.values()]
    combos = zip(*values) if spec.get("mode", "grid") == "zip" else itertools.product(*values)
    rows = []
    for combo in combos:
        overrides = dict(zip(keys, combo))
        label = ", ".join(f"{s}.{k}={v}" for (s, k), v in overrides.items())
        rows.append({"label": label, "values": {f"{s}.{k}": v for (s, k), v in overrides.items()}, "ds": variant_of(ds, overrides)})
    return spec, rows


rule sweep:
    input:
        metrics=lambda w: [f"results/{row['ds']}/miou.json" for row in sweep_rows(w.ds, w.name)[1]],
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
                "rows": [{"label": r["label"], "values": r["values"]} for r in sweep_rows(w.ds, w.name)[1]],
            }
        ),
        code=code("sweep"),
    log:
        "logs/{ds}/sweep/{name}.log",
    benchmark:
        "benchmarks/{ds}/sweep/{name}.tsv"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    shell:
        "{PY}.sweep --metrics {input.metrics} --table {output.table} --plot {output.plot} --config {params.cfg:q} --log {log}"

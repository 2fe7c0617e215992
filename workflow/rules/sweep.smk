# Sweeps and ablations: lists of variants (see common.smk), each reusing every artifact upstream of what it changes.
#   snakemake -j2 results/demo/sweeps/scale_gate.tsv      # config/sweeps/scale_gate.yaml
#   snakemake -j2 results/demo/sweeps/seeds.tsv           # the whole pipeline over 3 seeds: mean ± std
#   snakemake -j2 results/demo/ablation.tsv               # config/ablation.yaml (paper Table 6)

import functools

from pointgs_stages.pipeline import sweeps

SWEEP_SCHEMA = yaml.safe_load((SCHEMAS / "sweep.schema.yaml").read_text())


@functools.lru_cache(maxsize=None)
def sweep_rows(ds, name):
    """(spec, rows) of config/sweeps/<name>.yaml (pointgs_stages.pipeline.sweeps.sweep_rows): per row its label,
    swept values, setting and variant name. Cached: the rule's input and params functions ask for it several times
    per job."""
    spec, path = sweeps.load_spec(f"config/sweeps/{name}.yaml", WORKFLOW_ROOT.parent, SWEEP_SCHEMA)
    return spec, sweeps.sweep_rows(VARIANTS, ds, spec, str(path))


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
    priority: PRIORITY["sweep"]
    threads: THREADS["sweep"]
    resources:
        mem_mb=memory_mb("sweep"),
        runtime=RUNTIME["sweep"],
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
    priority: PRIORITY["seed_spread"]
    threads: THREADS["seed_spread"]
    resources:
        mem_mb=memory_mb("seed_spread"),
        runtime=RUNTIME["seed_spread"],
    shell:
        "{PY}.report.sweep spread --tables {input.tables} --spread {output.spread} --config {params.cfg:q} --log {log}"

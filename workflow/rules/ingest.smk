# Datasets -> points.h5 (+ gt.h5, which no method stage reads: the evaluate rules, segment.smk's mask_diagnostics
# and report.smk's figures and viewer do). Synthetic datasets are generated first, in the S3DIS layout.


rule synthesize:
    output:
        manifest="results/{ds}/source/manifest.json",
    params:
        cfg=lambda w: json.dumps(dataset(w.ds).get("synthetic", {}), sort_keys=True),
        code=code("datasets.synthetic"),
    log:
        "logs/{ds}/synthesize.log",
    benchmark:
        "benchmarks/{ds}/synthesize.tsv"
    priority: PRIORITY["synthesize"]
    threads: THREADS["synthesize"]
    resources:
        mem_mb=memory_mb("synthesize"),
        runtime=RUNTIME["synthesize"],
    shell:
        "{PY}.datasets.synthetic --manifest {output.manifest} --config {params.cfg:q} --log {log}"


def ingest_inputs(w):
    if dataset(w.ds)["format"] == "synthetic":
        return {"manifest": f"results/{w.ds}/source/manifest.json"}
    return {}


def ingest_config(w):
    settings = dataset(w.ds)
    fmt = "s3dis" if settings["format"] == "synthetic" else settings["format"]
    extra = {k: v for k, v in settings.items() if k in ("label_property",)}
    return json.dumps({"format": fmt, "root": ingest_source(w.ds), "class_names": class_names(w.ds), **extra})


rule ingest:
    input:
        unpack(ingest_inputs),
    output:
        points="results/{ds}/{sc}/points.h5",
        gt="results/{ds}/{sc}/gt.h5",
    params:
        cfg=ingest_config,
        code=code("ingest"),
    log:
        log_path("ingest"),
    benchmark:
        bench_path("ingest")
    wildcard_constraints:
        ds=r"[^/~]+",
    priority: PRIORITY["ingest"]
    threads: THREADS["ingest"]
    resources:
        mem_mb=memory_mb("ingest"),
        runtime=RUNTIME["ingest"],
    shell:
        "{PY}.ingest --points {output.points} --gt {output.gt} --scene {wildcards.sc} --config {params.cfg:q}"
        " --log {log}"

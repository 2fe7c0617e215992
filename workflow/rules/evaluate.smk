# classes + gt -> miou.json (one Hungarian match over the whole dataset), per-scene json, confusion PNG.
# EVALUATE_SHELL is the command of every rule that scores classes: evaluate here, evaluate_baseline (baseline.smk)
# and evaluate_projection (ablation.smk).


EVALUATE_SHELL = (
    "{PY}.evaluate --classes {input.classes} --gt {input.gt} --metrics {output.metrics}"
    " --per-scene {output.per_scene} --confusion {output.confusion} --config {params.cfg:q} --log {log}"
)


rule evaluate:
    input:
        classes=lambda w: f"{stage_dir(w.ds, 'group')}/classes.h5",
        gt=gt_files,
    output:
        metrics="results/{ds}/miou.json",
        per_scene="results/{ds}/per_scene.json",
        confusion=report(
            "results/{ds}/confusion.png",
            category="Metrics",
            subcategory="{ds}",
            caption="../report/confusion.rst",
            labels={"dataset": "{ds}", "method": "PointGS", "figure": "confusion matrix"},
        ),
    params:
        cfg=lambda w: stage_json(w.ds, "evaluate"),
        code=code("evaluate"),
    log:
        "logs/{ds}/evaluate.log",
    benchmark:
        "benchmarks/{ds}/evaluate.tsv"
    priority: PRIORITY["evaluate"]
    threads: THREADS["evaluate"]
    resources:
        mem_mb=memory_mb("evaluate"),
        runtime=RUNTIME["evaluate"],
    shell:
        EVALUATE_SHELL

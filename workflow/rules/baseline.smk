# points -> the geometric baseline's classes (results/{ds}/baseline/classes.h5), scored by the same evaluation
# (EVALUATE_SHELL of evaluate.smk).


rule baseline:
    input:
        points=lambda w: [scene_path(w.ds, "ingest", sc, "points.h5") for sc in scenes(w.ds)],
    output:
        classes="results/{ds}/baseline/classes.h5",
        model="results/{ds}/baseline/group_model.h5",
    params:
        cfg=lambda w: stage_json(w.ds, "baseline"),
        code=code("baseline"),
    log:
        "logs/{ds}/baseline.log",
    benchmark:
        "benchmarks/{ds}/baseline.tsv"
    # one: its default descriptors grouping runs its k-means restarts on one thread, and a sweep runs two baselines
    # side by side
    priority: PRIORITY["baseline"]
    threads: THREADS["baseline"]
    resources:
        mem_mb=memory_mb("baseline"),
        runtime=RUNTIME["baseline"],
    shell:
        "{PY}.baseline --points {input.points} --classes {output.classes} --model {output.model}"
        " --config {params.cfg:q}"
        " --threads {threads} --log {log}"


rule evaluate_baseline:
    input:
        classes=lambda w: f"{stage_dir(w.ds, 'baseline')}/baseline/classes.h5",
        gt=gt_files,
    output:
        metrics="results/{ds}/baseline/miou.json",
        per_scene="results/{ds}/baseline/per_scene.json",
        confusion=report(
            "results/{ds}/baseline/confusion.png",
            category="Metrics",
            subcategory="{ds}",
            caption="../report/confusion.rst",
            labels={"dataset": "{ds}", "method": "geometric baseline", "figure": "confusion matrix"},
        ),
    params:
        cfg=lambda w: stage_json(w.ds, "evaluate"),
        code=code("evaluate"),
    log:
        "logs/{ds}/evaluate_baseline.log",
    benchmark:
        "benchmarks/{ds}/evaluate_baseline.tsv"
    priority: PRIORITY["evaluate_baseline"]
    threads: THREADS["evaluate_baseline"]
    resources:
        mem_mb=memory_mb("evaluate_baseline"),
        runtime=RUNTIME["evaluate_baseline"],
    shell:
        EVALUATE_SHELL

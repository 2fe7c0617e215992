# all scenes' points + point labels -> the dataset's classes (classes.h5) and the grouping's model.


def group_inputs(w):
    return {
        "points": [scene_path(w.ds, "ingest", sc, "points.h5") for sc in scenes(w.ds)],
        "point_labels": [scene_path(w.ds, "transfer", sc, "point_labels.h5") for sc in scenes(w.ds)],
    }


rule group:
    input:
        unpack(group_inputs),
    output:
        classes="results/{ds}/classes.h5",
        model="results/{ds}/group_model.h5",
    params:
        cfg=lambda w: stage_json(w.ds, "group"),
        code=code("group"),
    log:
        "logs/{ds}/group.log",
    benchmark:
        "benchmarks/{ds}/group.tsv"
    priority: PRIORITY["group"]
    threads: THREADS["group"]
    resources:
        mem_mb=memory_mb("group"),
        runtime=RUNTIME["group"],
    shell:
        "{PY}.group --points {input.points} --point-labels {input.point_labels} --classes {output.classes}"
        " --model {output.model}"
        " --config {params.cfg:q} --threads {threads} --log {log}"

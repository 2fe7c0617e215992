# gaussians + renders + masks -> features.h5 (SAGA's scale-aware contrastive affinity features)
# features -> gaussian_labels.h5 (HDBSCAN at a scale gate; cluster.method=vote: masks -> labels directly, no
# features); all scenes' point labels -> dataset classes (group).


rule distill:
    input:
        gaussians=lambda w: gaussians_ply(w.ds, w.sc, w.p),
        renders=lambda w: part_path(w.ds, "render", w.sc, w.p, "renders.h5"),
        masks=lambda w: part_path(w.ds, "segment", w.sc, w.p, "masks.h5"),
    output:
        features="results/{ds}/{sc}/{p}/features.h5",
    params:
        cfg=lambda w: stage_json(w.ds, "distill"),
        code=code("distill"),
    log:
        log_path("distill", per_part=True),
    benchmark:
        bench_path("distill", per_part=True)
    priority: PRIORITY["distill"]
    threads: PART_THREADS
    resources:
        mem_mb=memory_mb("distill"),
        runtime=60,
        gpu=lambda w: gpu_resource(w.ds, "distill"),
    shell:
        "{PY}.distill --gaussians {input.gaussians} --renders {input.renders} --masks {input.masks}"
        " --features {output.features} --config {params.cfg:q} --threads {threads} --log {log}"


def cluster_method(w):
    return stage_config(w.ds, "cluster").get("method", "affinity")


def cluster_module(w):
    """The module the cluster rule runs: HDBSCAN on the features, or the ablation's direct mask voting."""
    return "ablation.vote" if cluster_method(w) == "vote" else "cluster"


def cluster_inputs(w):
    # cluster.method=vote (ablation): labels from the masks directly, so distill is not run for such variants
    inputs = {"gaussians": gaussians_ply(w.ds, w.sc, w.p)}
    if cluster_method(w) == "vote":
        inputs["renders"] = part_path(w.ds, "render", w.sc, w.p, "renders.h5")
        inputs["masks"] = part_path(w.ds, "segment", w.sc, w.p, "masks.h5")
    else:
        inputs["features"] = part_path(w.ds, "distill", w.sc, w.p, "features.h5")
    return inputs


rule cluster:
    input:
        unpack(cluster_inputs),
    output:
        labels="results/{ds}/{sc}/{p}/gaussian_labels.h5",
    params:
        module=lambda w: cluster_module(w),
        files=lambda w, input, output: cli_flags(input, ["features", "gaussians", "renders", "masks"])
        + " "
        + cli_flags(output, ["labels"]),
        cfg=lambda w: stage_json(w.ds, "vote" if cluster_method(w) == "vote" else "cluster"),
        code=lambda w: code(cluster_module(w)),
    log:
        log_path("cluster", per_part=True),
    benchmark:
        bench_path("cluster", per_part=True)
    priority: PRIORITY["cluster"]
    threads: PART_THREADS
    resources:
        mem_mb=memory_mb("cluster"),
        runtime=30,
    shell:
        "{PY}.{params.module} {params.files} --config {params.cfg:q} --threads {threads} --log {log}"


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
    # two: the learned grouping trains the scenes of a step on its threads, one worker per scene (the same bits as on
    # one thread), and it runs at the end of the DAG with nothing beside it
    priority: PRIORITY["group"]
    threads: 2
    resources:
        mem_mb=memory_mb("group"),
        runtime=30,
    shell:
        "{PY}.group --points {input.points} --point-labels {input.point_labels} --classes {output.classes}"
        " --model {output.model}"
        " --config {params.cfg:q} --threads {threads} --log {log}"

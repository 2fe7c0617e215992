# features -> gaussian_labels.h5 (HDBSCAN at a scale gate; cluster.method=vote: masks -> labels directly, no
# features).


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
    threads: THREADS["cluster"]
    resources:
        mem_mb=memory_mb("cluster"),
        runtime=RUNTIME["cluster"],
    shell:
        "{PY}.{params.module} {params.files} --config {params.cfg:q} --threads {threads} --log {log}"
